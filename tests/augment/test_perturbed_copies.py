"""`tofg-data perturb`: split tables joined, perturbed copies of the training rows only, drawn per
row (stable when rows are added), every bad input refused naming the file or flag; build reads the
column and plans a table without it exactly as before."""

from __future__ import annotations

import numpy as np
import polars as pl
import pytest
from typer.testing import CliRunner

from tofg_cli.data import app
from tofg_data.augment import PerturbConfig, with_perturbed_copies
from tofg_data.augment.perturbed_copies import PERTURBATION_COLUMN
from tofg_data.dataset.plan import plan_shards, read_scenarios


def table(log_splits: dict[str, str], kind: str = "random", per_log: int = 4) -> pl.DataFrame:
    rows = [(log, "sg-one-north", kind, f"{log}-{kind}-{i:02d}", 1_000_000 * i, split)
            for log, split in log_splits.items() for i in range(per_log)]
    return pl.DataFrame(rows, orient="row", schema={"log": pl.String, "location": pl.String, "kind": pl.String,
                                                   "anchor_token": pl.String, "anchor_timestamp_us": pl.Int64,
                                                   "split": pl.String})


SPLITS = {"a": "train", "b": "train", "c": "val", "d": "test"}


def test_training_rows_get_their_copies_and_the_rest_is_kept() -> None:
    config = PerturbConfig(copies=2, min_lateral_m=0.5, max_lateral_m=1.5)
    out, report = with_perturbed_copies([("lc", table(SPLITS, "lane-change")), ("rnd", table(SPLITS))], config)
    assert report.rows_in == 32 and report.duplicates == 0 and report.perturbed == 2 * 16
    assert report.per_split == {"train": (16, 32), "val": (8, 0), "test": (8, 0)}
    lateral = out[PERTURBATION_COLUMN].to_numpy()
    copies = out.filter(pl.col(PERTURBATION_COLUMN) != 0)
    assert set(copies["split"]) == {"train"} and len(copies) == 32 and (lateral == 0).sum() == 32
    size = np.abs(copies[PERTURBATION_COLUMN].to_numpy())
    assert size.min() >= 0.5 and size.max() <= 1.5 and (copies[PERTURBATION_COLUMN] > 0).any() \
        and (copies[PERTURBATION_COLUMN] < 0).any()
    assert report.mean_abs_lateral_m == pytest.approx(size.mean())
    # every original row is there once, and each has two copies
    assert copies.group_by("anchor_token").len()["len"].to_list() == [2] * 16


def test_a_rows_copies_do_not_change_when_other_rows_are_added() -> None:
    config = PerturbConfig(seed=3)
    small, _ = with_perturbed_copies([("t", table({"a": "train"}))], config)
    big, _ = with_perturbed_copies([("t", table({"a": "train", "b": "train", "e": "train"}))], config)
    pick = lambda df: df.filter(pl.col("log") == "a").sort("anchor_token", PERTURBATION_COLUMN)  # noqa: E731
    assert pick(small).equals(pick(big))
    other_seed, _ = with_perturbed_copies([("t", table({"a": "train"}))], PerturbConfig(seed=4))
    assert not pick(small).equals(pick(other_seed))


def test_rows_in_two_tables_are_kept_once() -> None:
    out, report = with_perturbed_copies([("x", table(SPLITS)), ("y", table(SPLITS))], PerturbConfig())
    assert report.duplicates == 16 and report.rows_in == 16 and len(out) == 16 + 8


@pytest.mark.parametrize("tables, message", [
    ([("x", table(SPLITS).drop("split"))], "x: scenario table lacks column.*split.*run tofg-data split"),
    ([("x", table(SPLITS)), ("y", table({"a": "test"}))], "y: log a is in split test, but in train in x"),
    ([("x", table(SPLITS).with_columns(pl.lit(0.0).alias(PERTURBATION_COLUMN)))], "x: has a perturb_lateral_m"),
])
def test_bad_tables_are_refused_naming_them(tables, message) -> None:
    with pytest.raises(ValueError, match=message):
        with_perturbed_copies(tables, PerturbConfig())


@pytest.mark.parametrize("fields, flag", [({"copies": 0}, "--copies"), ({"copies": 17}, "--copies"),
                                          ({"min_lateral_m": 2.0}, "--min-lateral-m"),
                                          ({"max_lateral_m": 5.5}, "--max-lateral-m"),
                                          ({"splits": ("train", "dev")}, "--splits"), ({"splits": ()}, "--splits")])
def test_bad_settings_are_refused_naming_the_flag(fields, flag) -> None:
    with pytest.raises(ValueError, match=f"^{flag}"):
        PerturbConfig(**fields)


def test_build_plans_the_column_and_a_table_without_it_as_before(tmp_path) -> None:
    plain = tmp_path / "plain.parquet"
    table(SPLITS).write_parquet(plain)
    rows = read_scenarios(plain, ("train", "val", "test"))
    assert rows.columns == ["log", "location", "anchor_token", "anchor_timestamp_us", "kind", "split"]
    perturbed = tmp_path / "perturbed.parquet"
    with_perturbed_copies([("p", table(SPLITS))], PerturbConfig())[0].write_parquet(perturbed)
    rows_p = read_scenarios(perturbed, ("train",))
    assert PERTURBATION_COLUMN in rows_p.columns and len(rows_p) == 16
    # an anchor's rows are next to each other, by displacement: the order build writes them in
    assert 0.0 in rows_p[PERTURBATION_COLUMN][:2].to_list()
    assert rows_p["anchor_token"][0] == rows_p["anchor_token"][1]
    # the plan keys of a table without the column do not mention it (sets built before stay valid)
    assert all(PERTURBATION_COLUMN not in row for plan in plan_shards(rows, 4) for row in plan.rows)


def test_the_command_writes_the_table_and_refuses_bad_input(tmp_path) -> None:
    a, b = tmp_path / "lc.parquet", tmp_path / "rnd.parquet"
    table(SPLITS, "lane-change").write_parquet(a)
    table(SPLITS).write_parquet(b)
    out = tmp_path / "planning.parquet"
    result = CliRunner().invoke(app, ["perturb", str(a), str(b), "--out", str(out), "--copies", "2"])
    assert result.exit_code == 0, result.output
    text = " ".join(result.output.split())  # rich wraps the title
    assert "32 scenarios (0 duplicates dropped) + 32 perturbed copies" in text
    assert len(pl.read_parquet(out)) == 64
    missing = CliRunner().invoke(app, ["perturb", str(tmp_path / "none.parquet"), "--out", str(tmp_path / "o.parquet")])
    assert missing.exit_code == 2 and "none.parquet" in missing.output
    (tmp_path / "junk.parquet").write_text("not parquet")
    junk = CliRunner().invoke(app, ["perturb", str(tmp_path / "junk.parquet"), "--out", str(tmp_path / "o.parquet")])
    assert junk.exit_code == 2 and "junk.parquet: not a readable Parquet file" in junk.output
    flipped = CliRunner().invoke(app, ["perturb", str(a), "--out", str(tmp_path / "o.parquet"),
                                       "--min-lateral-m", "2", "--max-lateral-m", "1"])
    assert flipped.exit_code == 2 and "--min-lateral-m" in flipped.output
    splits = CliRunner().invoke(app, ["perturb", str(a), "--out", str(tmp_path / "o.parquet"), "--splits", "dev"])
    assert splits.exit_code == 2 and "--splits" in splits.output
    assert not (tmp_path / "o.parquet").exists()


def test_build_displaces_the_copies_and_inspect_counts_them(exact_scenes, tmp_path) -> None:
    """End to end: mine, split, perturb, build; each copy is its original's sample with the ego moved."""
    from tofg_data.dataset.inspection import inspect_shards
    from tofg_data.dataset.run import BuildConfig, build_shards
    from tofg_data.mining.mine import MineConfig, mine
    from tofg_data.shards.shard_set import ShardSet
    from tofg_data.tofg.config import preset
    from tofg_data.tofg.sample import decode_provenance

    rows = mine(exact_scenes, MineConfig(kind="random", spacing_s=10.0, seed=2)).scenarios.with_columns(
        pl.lit("train").alias("split"))
    out, report = with_perturbed_copies([("random", rows)], PerturbConfig())
    path = tmp_path / "planning.parquet"
    out.write_parquet(path)
    summary = build_shards(exact_scenes, path, tmp_path / "shards", BuildConfig(tofg=preset("fast"), splits=("train",)))
    assert summary.failures == 0 and sum(s.samples for s in summary.shards) == 2 * rows.height
    stats = inspect_shards(tmp_path / "shards").splits[0]
    applied = out.filter(pl.col(PERTURBATION_COLUMN) != 0)
    with ShardSet.open(tmp_path / "shards") as shards:
        samples = [shards.get("train", i) for i in range(len(shards))]
    provenance = [decode_provenance(s["provenance"]) for s in samples]
    moved = [p for p in provenance if p.get(PERTURBATION_COLUMN)]
    # a copy of a standing ego is not displaced (perturbation.py): it counts as a plain sample
    assert 0 < len(moved) <= applied.height and stats.kinds == {"random": len(samples) - len(moved),
                                                                 "random perturbed": len(moved)}
    by_token = {}
    for p, s in zip(provenance, samples):
        by_token.setdefault(p["anchor_token"], []).append((p.get(PERTURBATION_COLUMN, 0.0), s))
    for pairs in by_token.values():
        (plain_d, plain), (moved_d, copy) = sorted(pairs, key=lambda pair: abs(pair[0]))
        if moved_d:
            assert plain_d == 0 and not np.array_equal(plain["target"], copy["target"])
