"""The Table IV writers on hand-made records of known numbers: simulate.md's spread over the drives,
and reproduce's table over seeds with the seed spread and the drives' spread beside it."""

from __future__ import annotations

from tofg_model.simulation.report import TABLE_IV, across_seeds, correction_mode, markdown, time_row_label

HARDWARE = "CPU Test 9000, 2 logical cores, 1 torch thread(s) per scenario"


def _run(spec: str, l2: float, reasons: list[str]) -> dict:
    table = {key: l2 for _, _, key in TABLE_IV}
    return {"planner": spec, "table_iv": table, "corrections": sum(r != "" for r in reasons), "stops": 0,
            "nuplan": {"score": l2 / 10, "ego_progress_along_expert_route": {"score": 1.0, "ego_progress_m": l2}},
            "replans": {"build_s": [0.01], "inference_s": [0.02], "reason": reasons}, "wall_s": 1.0,
            "simulated_s": 2.0}


def _record(model_l2: tuple[float, float]) -> dict:
    """Two drives; the reference planner's M_L2 is 1 and 3 in every record, the model's ``model_l2``."""
    return {"config": {"num": 2, "duration_s": 2.0, "step_s": 0.1, "replan_s": 0.5, "seed": 0, "threads": 1,
                       "goal": "mission", "correction": {"mode": "causal"}},
            "hardware": HARDWARE, "split": "test", "scenarios": "s.parquet",
            "planners": [{"spec": "idm", "label": "idm"}, {"spec": "ckpt", "label": "tofg-gat (run)"}],
            "results": [{"scenario": f"s{i}", "goal": {"kind": "mission"},
                         "runs": [_run("idm", 1.0 + 2 * i, ["", "agent"]),
                                  _run("ckpt", model_l2[i], ["road", "agent+road"])]} for i in range(2)]}


def test_across_seeds_gives_the_seed_spread_and_the_drives_spread_beside_it():
    table = across_seeds([_record((2.0, 4.0)), _record((4.0, 8.0))])
    lines = table.splitlines()
    assert lines[0] == "| metric | | idm | tofg-gat |"
    # idm: 2 in both seeds (seed spread 0), drives 1 and 3 (spread 1); the model: 3 and 6 (1.5), drives 1 and 2
    assert lines[2] == ("| M_L2 (lower is better) | max | 2.000 ± 0.000 [drives ± 1.000] | "
                        "4.500 ± 1.500 [drives ± 1.500] |")
    assert f"| {time_row_label(_record((2.0, 4.0)))} | mean | 0.0300 ± 0.0000 | 0.0300 ± 0.0000 |" in lines
    # per drive, idm fired once for an agent; the model once for an agent and twice for the road
    assert "|  | for an agent / for the road | 1.00 ± 0.00 / 0.00 ± 0.00 | 1.00 ± 0.00 / 2.00 ± 0.00 |" in lines
    assert lines[-1] == ("| nuPlan scenario score (higher) | mean | 0.200 ± 0.000 [drives ± 0.100] | "
                         "0.450 ± 0.150 [drives ± 0.150] |")


def test_simulate_md_says_which_correction_and_goal_and_what_the_time_row_measures():
    text = markdown(_record((2.0, 4.0)))
    assert "auto-correction causal; Table IV's goal: the scene's mission goal" in text
    assert "± their standard deviation over the drives" in text
    assert f"| {time_row_label(_record((2.0, 4.0)))} | mean |" in text
    assert "nuplan-devkit v1.2's definitions and thresholds" in text
    # a record from before the modes: its correction was the oracle
    assert correction_mode({"correction": {"enabled": True}}) == "oracle"
    assert correction_mode({"correction": {"enabled": False}}) == "off"
