"""`tofg-data split`: disjoint groups, ratio bound per stratum, stability, determinism, errors."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import polars as pl
import pyarrow.parquet as pq
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tofg_data.split import SPLITS, SplitConfig, assign_splits, split_file, split_report
from tofg_data.split import assign as A
from tofg_data.split.report import count_test_overlapping_train

LOCATIONS = ("us-nv-las-vegas-strip", "sg-one-north", "us-pa-pittsburgh-hazelwood")
KINDS = ("lane-change", "random", "tag:stationary_in_traffic")
RATIOS = ((0.7, 0.15, 0.15), (0.8, 0.1, 0.1), (0.5, 0.25, 0.25), (0.6, 0.4, 0.0), (1 / 3, 1 / 3, 1 / 3))
T0 = 1_620_000_000_000_000  # microseconds
SETTINGS = settings(max_examples=60, deadline=None)


def _token(*parts: object) -> str:
    return hashlib.sha256("/".join(map(str, parts)).encode()).hexdigest()[:16]


def scenarios(logs: list[tuple[str, str, list[str]]]) -> pl.DataFrame:
    """A scenario table: per (log, location, kinds) one scenario per kind listed, anchors 3 s
    apart, each window 2 s of history + 8 s of future (so neighbours in a log overlap)."""
    rows = []
    for log, location, kinds in logs:
        for i, kind in enumerate(kinds):
            anchor = T0 + i * 3_000_000
            rows.append((log, location, kind, _token(log, i), anchor, anchor - 2_000_000, anchor + 8_000_000))
    return pl.DataFrame(rows, orient="row", schema={
        "log": pl.String, "location": pl.String, "kind": pl.String, "anchor_token": pl.String,
        "anchor_timestamp_us": pl.Int64, "window_start_us": pl.Int64, "window_end_us": pl.Int64})


def stratum_logs(location: int, kind: int, n: int, tag: str = "") -> list[tuple[str, str, list[str]]]:
    """n logs whose dominant kind is KINDS[kind]: 2 or 3 scenarios of it, one of another kind."""
    other = KINDS[(kind + 1) % len(KINDS)]
    return [(f"{LOCATIONS[location]}-{KINDS[kind]}-{tag}{j:03d}", LOCATIONS[location],
             [KINDS[kind]] * (2 + j % 2) + [other]) for j in range(n)]


strata_spec = st.lists(st.tuples(st.integers(0, 2), st.integers(0, 2), st.integers(1, 25)), min_size=1, max_size=5,
                       unique_by=lambda t: (t[0], t[1]))


def build(spec: list[tuple[int, int, int]], tag: str = "") -> list[tuple[str, str, list[str]]]:
    return [log for loc, kind, n in spec for log in stratum_logs(loc, kind, n, tag)]


def log_splits(df: pl.DataFrame) -> dict[str, str]:
    pairs = df.select("log", "split").unique()
    assert pairs["log"].is_unique().all(), "a log is in several splits"
    return dict(pairs.iter_rows())


def squared_error(counts: np.ndarray, ratios: np.ndarray) -> float:
    return float(((counts - ratios * counts.sum()) ** 2).sum())


def best_squared_error(kept: np.ndarray, units: int, ratios: np.ndarray) -> float:
    """Brute force: the least sum (F_s - r_s n)^2 over F >= kept adding up to kept + units."""
    return min(squared_error(kept + np.array([a, b, units - a - b]), ratios)
               for a in range(units + 1) for b in range(units + 1 - a))


# --- configuration and bad input -------------------------------------------------------------


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"ratios": (0.7, 0.2, 0.2)}, "sum to 1"),
    ({"ratios": (0.7, 0.3)}, "3 numbers"),
    ({"ratios": (1.2, -0.1, -0.1)}, ">= 0"),
    ({"ratios": (float("nan"), 0.5, 0.5)}, "finite"),
    ({"group_by": "location"}, "group_by must be one of log, scenario"),
])
def test_bad_config(kwargs: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        SplitConfig(**kwargs)


def test_bad_tables() -> None:
    good = scenarios(stratum_logs(0, 0, 3))
    config = SplitConfig()
    with pytest.raises(ValueError, match=r"^scenarios: missing column\(s\) location, kind \(has log, "):
        assign_splits(good.drop("location", "kind"), config)
    with pytest.raises(ValueError, match="^scenarios: empty table"):
        assign_splits(good.head(0), config)
    with pytest.raises(ValueError, match="column log must be text, is Int64"):
        assign_splits(good.with_columns(pl.int_range(pl.len()).alias("log")), config)
    nulls = good.with_columns(pl.when(pl.int_range(pl.len()) == 4).then(None).otherwise(pl.col("kind")).alias("kind"))
    with pytest.raises(ValueError, match=r"column kind has 1 null value\(s\), first in row 4"):
        assign_splits(nulls, config)
    dup = pl.concat([good, good.slice(2, 1)])
    with pytest.raises(ValueError, match=rf"1 duplicate row\(s\) by \(log, anchor_token, kind\), "
                                         rf"e.g. log={good['log'][2]}, anchor_token={good['anchor_token'][2]}, kind=random$"):
        assign_splits(dup, config)
    moved = good.with_columns(pl.when(pl.int_range(pl.len()) == 0).then(pl.lit("sg-one-north"))
                              .otherwise(pl.col("location")).alias("location"))
    with pytest.raises(ValueError, match=rf"1 log\(s\) have scenarios in several locations, e.g. log {good['log'][0]} "
                                         r"in sg-one-north, us-nv-las-vegas-strip"):
        assign_splits(moved, config)
    bad_token = good.with_columns(pl.when(pl.int_range(pl.len()) == 1).then(pl.lit("xyz"))
                                  .otherwise(pl.col("anchor_token")).alias("anchor_token"))
    assign_splits(bad_token, config)  # tokens are only hashed per scenario
    with pytest.raises(ValueError, match=r"1 anchor_token\(s\) are not 16 hex digits, e.g. 'xyz'"):
        assign_splits(bad_token, SplitConfig(group_by="scenario"))


def test_bad_previous() -> None:
    table = scenarios(stratum_logs(0, 0, 10))
    by_scenario = assign_splits(table, SplitConfig(group_by="scenario"))
    torn = by_scenario.group_by("log").agg(pl.col("split").n_unique()).filter(pl.col("split") > 1)["log"].sort()
    with pytest.raises(ValueError, match=rf"^previous split: log {torn[0]} is in several splits; was it split with"):
        assign_splits(table, SplitConfig(), previous=by_scenario)
    with pytest.raises(ValueError, match=r"^previous split: column split must hold train, val, test, has \['dev'\]"):
        assign_splits(table, SplitConfig(), previous=by_scenario.with_columns(pl.lit("dev").alias("split")))
    with pytest.raises(ValueError, match=r"^previous split: missing column\(s\) split"):
        assign_splits(table, SplitConfig(), previous=table)
    conflicting = pl.concat([by_scenario.head(1), by_scenario.head(1).with_columns(pl.lit("test").alias("split")),
                             by_scenario.head(1).with_columns(pl.lit("val").alias("split"))])
    with pytest.raises(ValueError, match=r"1 scenario\(s\) \(log, anchor_token, kind\) are in several splits"):
        assign_splits(table, SplitConfig(group_by="scenario"), previous=conflicting)


def test_bad_report_input() -> None:
    table = assign_splits(scenarios(stratum_logs(0, 0, 10)), SplitConfig(group_by="scenario"))
    with pytest.raises(ValueError, match=r"^scenarios: missing column\(s\) window_end_us"):
        split_report(table.drop("window_end_us"), SplitConfig())
    backwards = table.with_columns(pl.when(pl.int_range(pl.len()) == 3).then(pl.col("window_start_us") - 1)
                                   .otherwise(pl.col("window_end_us")).alias("window_end_us"))
    with pytest.raises(ValueError, match=r"1 scenario\(s\) end before they start .*first in row 3"):
        split_report(backwards, SplitConfig(group_by="scenario"))
    with pytest.raises(ValueError, match=r"log\(s\) are in several splits, e.g. .*; not a split by log"):
        split_report(table, SplitConfig(group_by="log"))


def test_split_file_errors_name_the_file(tmp_path: Path) -> None:
    src = tmp_path / "scenarios.parquet"
    out = tmp_path / "out.parquet"
    scenarios(stratum_logs(0, 0, 5)).drop("kind").write_parquet(src)
    with pytest.raises(ValueError, match=rf"^{src}: missing column\(s\) kind"):
        split_file(src, out, SplitConfig())
    scenarios(stratum_logs(0, 0, 5)).head(0).write_parquet(src)
    with pytest.raises(ValueError, match=rf"^{src}: empty table"):
        split_file(src, out, SplitConfig())
    src.write_bytes(b"not parquet at all")
    with pytest.raises(ValueError, match=rf"^{src}: not a readable Parquet file"):
        split_file(src, out, SplitConfig())
    good = tmp_path / "good.parquet"
    scenarios(stratum_logs(0, 0, 5)).write_parquet(good)
    prev = tmp_path / "previous.parquet"
    scenarios(stratum_logs(0, 0, 5)).write_parquet(prev)  # no split column
    with pytest.raises(ValueError, match=rf"^{prev}: missing column\(s\) split"):
        split_file(good, out, SplitConfig(), previous=prev)
    with pytest.raises(FileNotFoundError):
        split_file(tmp_path / "absent.parquet", out, SplitConfig())
    assert sorted(p.name for p in tmp_path.iterdir()) == ["good.parquet", "previous.parquet", "scenarios.parquet"]


# --- exact behaviour on small tables -----------------------------------------------------------


def test_dominant_kind_and_strata() -> None:
    table = scenarios([
        ("a", "sg-one-north", ["random", "lane-change", "lane-change"]),
        ("b", "sg-one-north", ["tag:z", "random"]),  # tie: alphabetically first
        ("c", "us-nv-las-vegas-strip", ["tag:z"]),
    ])
    groups = A.group_table(table, "log")
    assert groups.rows() == [("a", "sg-one-north", "lane-change", 3), ("b", "sg-one-north", "random", 2),
                             ("c", "us-nv-las-vegas-strip", "tag:z", 1)]
    per_scenario = A.group_table(table, "scenario")
    assert per_scenario.select(A.STRATUM).rows() == table.select("location", "kind").rows()
    assert per_scenario["scenarios"].to_list() == [1] * table.height


def test_twenty_logs_split_14_3_3_and_report_counts() -> None:
    logs = [(f"log{i:02d}", "sg-one-north", ["lane-change"] * (1 + i % 3)) for i in range(20)]
    table = scenarios(logs)
    config = SplitConfig()
    out = assign_splits(table, config)
    assert out.columns == [*table.columns, "split"]
    assert out.drop("split").equals(table)
    splits = log_splits(out)
    assert [list(splits.values()).count(s) for s in SPLITS] == [14, 3, 3]
    report = split_report(out, config)
    per_split = out.group_by("split").len()
    scen = dict(per_split.iter_rows())
    assert [(s.split, s.groups, s.scenarios) for s in report.splits] == [
        ("train", 14, scen["train"]), ("val", 3, scen["val"]), ("test", 3, scen["test"])]
    assert [s.group_ratio for s in report.splits] == [0.7, 0.15, 0.15]
    assert [s.scenario_ratio for s in report.splits] == [scen[s] / table.height for s in SPLITS]
    assert len(report.strata) == 1
    stratum = report.strata[0]
    assert (stratum.location, stratum.kind, stratum.groups) == ("sg-one-north", "lane-change", (14, 3, 3))
    assert stratum.group_ratios == (0.7, 0.15, 0.15)
    assert stratum.scenarios == tuple(scen[s] for s in SPLITS)
    assert stratum.deviation == pytest.approx(0.0, abs=1e-12)
    assert (report.groups, report.scenarios, report.test_overlapping_train) == (20, table.height, 0)


def test_seeded_assignment_is_pinned() -> None:
    """Known answers: a change of hash, domain string or rule would reshuffle published splits."""
    x = A._digest64(0, "log", pl.Series(["2021.05.12.22.00.38_veh-35_01008_01013"]))
    assert int(x[0]) == int.from_bytes(hashlib.sha256(
        b"tofg-split/v1\x000\x00log\x002021.05.12.22.00.38_veh-35_01008_01013").digest()[:8], "big")
    table = scenarios([(f"log{i}", "sg-one-north", ["random"]) for i in range(10)])
    out = assign_splits(table, SplitConfig(seed=0))
    assert out["split"].to_list() == PINNED_SEED0


PINNED_SEED0 = ["train", "train", "train", "val", "train", "val", "train", "test", "train", "train"]


def test_existing_split_column_is_replaced_and_categoricals_work() -> None:
    table = scenarios(build([(0, 0, 12), (1, 2, 7)]))
    reference = assign_splits(table, SplitConfig(seed=5))
    dressed = table.with_columns(pl.lit("val").alias("split"), pl.col("location").cast(pl.Categorical),
                                 pl.col("kind").cast(pl.Categorical))
    out = assign_splits(dressed, SplitConfig(seed=5))
    assert out["split"].to_list() == reference["split"].to_list()
    assert out.schema["location"] == pl.Categorical()
    assert out.columns.count("split") == 1


def test_ties_in_u_are_broken_by_key(monkeypatch: pytest.MonkeyPatch) -> None:
    table = scenarios(build([(0, 0, 9)]))
    monkeypatch.setattr(A, "group_numbers", lambda groups, *args: np.zeros(groups.height))
    out = assign_splits(table, SplitConfig())
    shuffled = assign_splits(table.sample(fraction=1.0, shuffle=True, seed=1), SplitConfig())
    assert log_splits(out) == log_splits(shuffled)
    by_name = sorted(log_splits(out).items())
    # targets 6.3 / 1.35 / 1.35: floors 6, 1, 1, the last log to the first largest remainder (val)
    assert [s for _, s in by_name] == ["train"] * 6 + ["val"] * 2 + ["test"]  # keys in order fill the cuts


# --- properties ----------------------------------------------------------------------------


@SETTINGS
@given(spec=strata_spec, ratios=st.sampled_from(RATIOS), seed=st.integers(0, 2**40))
def test_logs_disjoint_and_within_one_group_per_stratum(spec, ratios, seed) -> None:
    table = scenarios(build(spec))
    config = SplitConfig(ratios=ratios, seed=seed)
    out = assign_splits(table, config)
    splits = log_splits(out)  # asserts each log in one split
    assert out["split"].null_count() == 0
    r = np.asarray(ratios) / sum(ratios)
    for loc, kind, n in spec:
        names = [name for name, _, _ in stratum_logs(loc, kind, n)]
        counts = np.array([sum(splits[x] == s for x in names) for s in SPLITS])
        assert (np.abs(counts - r * n) < 1 + 1e-9).all(), (counts, r * n)
    report = split_report(out, config)
    assert report.test_overlapping_train == 0
    assert report.max_deviation < 1 + 1e-9
    assert sorted((s.location, s.kind) for s in report.strata) == sorted((LOCATIONS[a], KINDS[b]) for a, b, _ in spec)


@SETTINGS
@given(n=st.integers(1, 60), ratios=st.sampled_from(RATIOS), seed=st.integers(0, 2**40))
def test_splits_are_runs_in_u_that_leave_the_thresholds_only_near_the_cuts(n, ratios, seed) -> None:
    table = scenarios(stratum_logs(0, 0, n))
    config = SplitConfig(ratios=ratios, seed=seed)
    groups = A.group_table(table, "log")
    u = dict(zip(groups["log"], A.group_numbers(groups, "log", seed), strict=True))
    splits = log_splits(assign_splits(table, config))
    order = [splits[log] for log in sorted(u, key=u.get)]
    assert order == sorted(order, key=SPLITS.index)  # splits are contiguous runs in u
    r = np.asarray(ratios) / sum(ratios)
    threshold = {log: SPLITS[int(np.searchsorted(np.cumsum(r)[:2], v, side="right"))] for log, v in u.items()}
    below = [sum(threshold[x] in SPLITS[:k] for x in u) for k in (1, 2)]  # ranks of the thresholds
    cuts = [sum(splits[x] in SPLITS[:k] for x in u) for k in (1, 2)]
    for rank, log in enumerate(sorted(u, key=u.get)):
        if splits[log] != threshold[log]:  # only between a threshold and its cut
            assert any(min(b, c) <= rank < max(b, c) for b, c in zip(below, cuts, strict=True))
    for rank, log in enumerate(sorted(u, key=u.get)):
        assert splits[log] == SPLITS[sum(rank >= c for c in cuts)]


@SETTINGS
@given(spec=strata_spec, ratios=st.sampled_from(RATIOS), seed=st.integers(0, 2**40))
def test_scenario_split_within_one_scenario_per_stratum(spec, ratios, seed) -> None:
    table = scenarios(build(spec))
    config = SplitConfig(ratios=ratios, seed=seed, group_by="scenario")
    out = assign_splits(table, config)
    r = np.asarray(ratios) / sum(ratios)
    counts = out.group_by("location", "kind", "split").len()
    for (loc, kind), part in out.group_by("location", "kind"):
        got = dict(counts.filter((pl.col("location") == loc) & (pl.col("kind") == kind)).select("split", "len").rows())
        c = np.array([got.get(s, 0) for s in SPLITS])
        assert (np.abs(c - r * part.height) < 1 + 1e-9).all()
    report = split_report(out, config)
    assert report.groups == report.scenarios == table.height
    assert report.max_deviation < 1 + 1e-9


@SETTINGS
@given(base=strata_spec, extra=strata_spec, ratios=st.sampled_from(RATIOS), seed=st.integers(0, 2**40))
def test_adding_logs_never_moves_existing_ones(base, extra, ratios, seed) -> None:
    config = SplitConfig(ratios=ratios, seed=seed)
    old = assign_splits(scenarios(build(base)), config)
    grown = scenarios(build(base) + build(extra, tag="new"))
    new = assign_splits(grown.sample(fraction=1.0, shuffle=True, seed=seed % 1000), config, previous=old)
    before, after = log_splits(old), log_splits(new)
    assert {log: after[log] for log in before} == before
    assert assign_splits(scenarios(build(base)), config, previous=old).equals(old)  # nothing new: nothing moves
    # among what could still move, the counts are the best possible
    r = np.asarray(ratios) / sum(ratios)
    groups = A.group_table(grown, "log")
    for _, part in groups.group_by(A.STRATUM):
        logs = part["log"].to_list()
        kept = np.array([sum(before.get(x) == s for x in logs) for s in SPLITS])
        final = np.array([sum(after[x] == s for x in logs) for s in SPLITS])
        assert squared_error(final, r) == pytest.approx(best_squared_error(kept, len(logs) - int(kept.sum()), r))


@settings(max_examples=300, deadline=None)
@given(kept=st.tuples(*[st.integers(0, 6)] * 3), units=st.integers(0, 12), ratios=st.sampled_from(RATIOS))
def test_share_out_is_the_greedy_and_optimal(kept, units, ratios) -> None:
    r = np.asarray(ratios) / sum(ratios)
    kept_ = np.asarray(kept)
    deficits = r * (kept_.sum() + units) - kept_
    got = A.share_out(deficits, units)
    greedy = np.zeros(3, dtype=np.int64)
    for _ in range(units):
        greedy[int(np.argmax(deficits - greedy))] += 1
    assert got.tolist() == greedy.tolist()
    assert squared_error(kept_ + got, r) == pytest.approx(best_squared_error(kept_, units, r))


def test_share_out_at_scale_matches_the_greedy() -> None:
    r = np.array([0.7, 0.15, 0.15])
    kept = np.array([3, 900, 17])
    units = 30_001
    deficits = r * (kept.sum() + units) - kept
    greedy = [0, 0, 0]
    for _ in range(units):
        current = [d - g for d, g in zip(deficits, greedy, strict=True)]
        greedy[current.index(max(current))] += 1
    assert A.share_out(deficits, units).tolist() == greedy


@settings(max_examples=40, deadline=None)
@given(spec=strata_spec, seed=st.integers(0, 2**40), group_by=st.sampled_from(A.GROUP_BYS))
def test_deterministic_and_independent_of_row_order(spec, seed, group_by) -> None:
    table = scenarios(build(spec))
    config = SplitConfig(seed=seed, group_by=group_by)
    first = assign_splits(table, config)
    assert assign_splits(table, config).equals(first)
    shuffled = assign_splits(table.sample(fraction=1.0, shuffle=True, seed=seed % 1000), config)
    key = list(A.SCENARIO_KEY)
    assert shuffled.sort(key).equals(first.sort(key))


def test_seed_changes_the_assignment() -> None:
    table = scenarios(build([(0, 0, 100)]))
    a, b = (log_splits(assign_splits(table, SplitConfig(seed=s))) for s in (0, 1))
    assert a != b
    assert sorted(a.values()) == sorted(b.values())  # same counts, other logs


# --- the paper's random split and its leakage ------------------------------------------------


def test_overlap_count_exact() -> None:
    def row(log: str, i: int, split: str, start: int, end: int) -> tuple:
        return (log, "sg-one-north", "random", _token(log, i), start, start, end, split)

    rows = [
        row("A", 0, "train", 0, 10), row("A", 1, "train", 20, 30),
        row("A", 2, "test", 10, 15),    # touches [0, 10] at 10: closed intervals overlap
        row("A", 3, "test", 11, 19),    # between the two train windows
        row("A", 4, "test", 25, 26),    # inside [20, 30]
        row("A", 5, "test", -5, 0),     # touches [0, 10] at 0
        row("A", 6, "test", 31, 40),    # after every train window
        row("A", 7, "val", 0, 100),     # val does not count, as test or train
        row("B", 0, "test", 0, 10),     # no train scenario in log B, though A's overlap in time
        row("C", 0, "train", 0, 100), row("C", 1, "train", 5, 6),
        row("C", 2, "test", 50, 60),    # the last train start <= 60 ends at 6, an earlier one at 100
        row("D", 0, "train", 0, 5), row("D", 1, "train", 0, 50),
        row("D", 2, "test", 40, 45),    # equal starts: the longer window counts
    ]
    df = pl.DataFrame(rows, orient="row", schema=["log", "location", "kind", "anchor_token", "anchor_timestamp_us",
                                                   "window_start_us", "window_end_us", "split"])
    assert count_test_overlapping_train(df) == 5
    assert split_report(df, SplitConfig(group_by="scenario")).test_overlapping_train == 5


@settings(max_examples=80, deadline=None)
@given(st.lists(st.tuples(st.sampled_from("ab"), st.integers(0, 60), st.integers(0, 20), st.sampled_from(SPLITS)),
                min_size=1, max_size=40))
def test_overlap_count_matches_brute_force(intervals) -> None:
    df = pl.DataFrame([(log, "x", "random", _token(log, i), s, s, s + d, split)
                       for i, (log, s, d, split) in enumerate(intervals)], orient="row",
                      schema=["log", "location", "kind", "anchor_token", "anchor_timestamp_us",
                              "window_start_us", "window_end_us", "split"])
    expected = sum(
        any(l2 == log and sp2 == "train" and s2 <= s + d and s2 + d2 >= s for l2, s2, d2, sp2 in intervals)
        for log, s, d, split in intervals if split == "test")
    assert count_test_overlapping_train(df) == expected


def test_random_split_leaks_and_log_split_does_not() -> None:
    table = scenarios([(f"log{i}", "sg-one-north", ["random"] * 12) for i in range(10)])
    leaky = split_report(assign_splits(table, SplitConfig(group_by="scenario")), SplitConfig(group_by="scenario"))
    test = next(s for s in leaky.splits if s.split == "test")
    assert (test.scenarios, leaky.test_overlapping_train) == (18, 18)  # 120 * 0.15; windows overlap neighbours
    clean = split_report(assign_splits(table, SplitConfig()), SplitConfig())
    assert clean.test_overlapping_train == 0


# --- the file ------------------------------------------------------------------------------


def test_split_file_writes_atomically_and_reproducibly(tmp_path: Path) -> None:
    table = scenarios(build([(0, 0, 20), (1, 1, 8), (2, 2, 3)]))
    src = tmp_path / "scenarios.parquet"
    table.write_parquet(src)
    out = tmp_path / "split" / "scenarios.parquet"
    config = SplitConfig(seed=3)
    report = split_file(src, out, config)
    written = pl.read_parquet(out)
    assert written.equals(assign_splits(table, config))
    assert written.schema["split"] == pl.String
    meta = pq.ParquetFile(out).metadata
    assert {meta.row_group(g).column(c).compression for g in range(meta.num_row_groups)
            for c in range(meta.num_columns)} == {"ZSTD"}
    assert report == split_report(written, config)
    assert sorted(p.name for p in out.parent.iterdir()) == ["scenarios.parquet"]  # no temporary left
    first = out.read_bytes()
    split_file(src, out, config)
    assert out.read_bytes() == first

    # grown table, earlier split passed: old logs stay; in place over the input works too
    grown = scenarios(build([(0, 0, 20), (1, 1, 8), (2, 2, 3)]) + build([(0, 0, 9), (1, 2, 4)], tag="new"))
    grown.write_parquet(src)
    split_file(src, src, config, previous=out)
    before, after = log_splits(written), log_splits(pl.read_parquet(src))
    assert {log: after[log] for log in before} == before
    assert len(after) == len(before) + 13


def test_large_stratum_gets_largest_remainder() -> None:
    """Targets 700.7 / 150.15 / 150.15: floors give 1000, the last log goes to the largest remainder."""
    table = scenarios([(f"log{i:04d}", "sg-one-north", ["random"]) for i in range(1001)])
    report = split_report(assign_splits(table, SplitConfig()), SplitConfig())
    assert [s.groups for s in report.splits] == [701, 150, 150]
