"""The Table IV writers on hand-made records of known numbers: simulate.md's spread over the drives,
the drives that lost their score and why, and reproduce's table over seeds with the seed spread
and the drives' spread beside it."""

from __future__ import annotations

from tofg_model.simulation.report import (SLOW_MPS, TABLE_IV, across_seeds, controller_text, correction_mode, markdown,
                                         score_losses, time_row_label)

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
    assert controller_text({"controller": "perfect"}) == "perfect tracking"
    assert time_row_label({"config": {"plan_rollout": "bicycle"}, "hardware": HARDWARE}) == (
        f"CPU rebuild + model inference + bicycle roll-out per replan, s ({HARDWARE})")
    assert controller_text({"controller": "perfect", "plan_rollout": "bicycle"}) == (
        "perfect tracking, the learned planners handing over their plans as the tracker and bicycle drive them")


def _scored_run(score: float, collision_step: int | None = None, direction: float = 1.0, progress: float = 1.0,
                stops: int = 0) -> dict:
    collisions = [] if collision_step is None else [
        {"step": 0, "at_fault": False}, {"step": collision_step, "at_fault": True}]
    return {"nuplan": {"score": score, "no_ego_at_fault_collisions": {"score": 0.0 if collisions else 1.0,
                                                                       "collisions": collisions},
                       "drivable_area_compliance": {"score": 1.0},
                       "driving_direction_compliance": {"score": direction},
                       "ego_is_making_progress": {"score": progress}},
            "stops": stops, "ego": {"speed_mps": [3.0, 0.2, 5.0]}}


def test_score_losses_counts_each_multiplier_and_the_collisions_of_a_slow_ego():
    runs = [_scored_run(1.0), _scored_run(0.9),  # a perfect drive; one that loses only in the weighted part
            _scored_run(0.0, collision_step=1, stops=2),  # the first at-fault collision at 0.2 m/s: creeping
            _scored_run(0.0, collision_step=2),  # at 5 m/s
            _scored_run(0.4, direction=0.5), _scored_run(0.0, progress=0.0, stops=1)]
    assert SLOW_MPS == 0.5
    assert score_losses(runs) == {
        "drives run": 6, "score below 1 (any metric)": 5, "at-fault collision": 2, "of which the ego below 0.5 m/s": 1,
        "off the drivable area": 0, "against the driving direction": 1, "not making progress": 1,
        "stopped by the auto-correction": 2}
    # a record without the metric (a hand-made or older one) loses nothing to it
    assert score_losses([{"nuplan": {"score": 1.0}, "stops": 0, "ego": {"speed_mps": []}}])["at-fault collision"] == 0


def test_simulate_md_has_the_table_of_where_the_score_is_lost():
    text = markdown(_record((2.0, 4.0)))
    lines = text[text.index("## Where the score is lost"):].splitlines()
    assert "| drives | idm | tofg-gat (run) |" in lines and "| drives run | 2 | 2 |" in lines
    # the hand-made scores are M_L2 / 10: idm's 0.1 and 0.3, the model's 0.2 and 0.4, all below 1
    assert "| score below 1 (any metric) | 2 | 2 |" in lines


def test_simulate_md_groups_the_drives_by_how_they_start():
    record = _record((2.0, 4.0))
    # drive 0 starts moving; drive 1 standing, and the expert ends 6 m on: it drives off
    for i, (speed, end_x) in enumerate(((3.0, 40.0), (0.2, 6.0))):
        record["results"][i]["expert"] = {"x": [0.0, end_x], "y": [0.0, 0.0], "yaw": [0.0, 0.0]}
        for run in record["results"][i]["runs"]:
            run["ego"] = {"speed_mps": [speed, speed]}
    lines = markdown(record).splitlines()
    at = lines.index("## By how the drive starts")
    table = lines[at + 4:at + 9]
    assert table[0] == "| start | drives | idm | tofg-gat (run) |"
    # score / progress / corrections: idm's scores are its M_L2 / 10 (0.1, 0.3), the model's 0.2 and 0.4
    assert table[2:] == ["| moving | 1 | 0.100 / 1.000 / 1.0 | 0.200 / 1.000 / 2.0 |",
                         "| standing, the expert drives off | 1 | 0.300 / 1.000 / 1.0 | 0.400 / 1.000 / 2.0 |",
                         "| standing, the expert stays | 0 | n/a / n/a / n/a | n/a / n/a / n/a |"]
    # an expert that ends 5 m or less from where it stood stays
    record["results"][1]["expert"]["x"] = [0.0, 5.0]
    assert "| standing, the expert stays | 1 | 0.300 / 1.000 / 1.0 | 0.400 / 1.000 / 2.0 |" in markdown(record)
    # a record without the driven states has no such table
    assert "## By how the drive starts" not in markdown(_record((2.0, 4.0)))
