"""Which split each scenario goes to: leak-free groups, stratified, deterministic, stable.

1. Groups. With ``group_by="log"`` (the default) a log is a group; with ``"scenario"`` every
   scenario, keyed by (log, anchor_token, kind), is one (the paper's random split). All
   scenarios of a group get the same split, so scenarios of one log, which overlap in time and
   place, never straddle train and test.
2. Strata. A group's stratum is (location, kind). A log holds scenarios of several kinds but
   goes to one split, so it is stratified by its *dominant* kind: the kind with most scenarios
   in the log, ties to the alphabetically first.
3. Numbers. Each group gets u in [0, 1) from SHA-256 of (seed, log), for scenarios further mixed
   with the anchor token and kind (splitmix64, vectorised). The stratum is left out on purpose:
   a log's number must not change when re-mining changes its dominant kind.
4. Kept groups. Groups found in ``previous`` (an earlier split of a smaller table) keep their
   split whatever else changes. That is the stability contract: adding logs never moves an
   existing one, provided the earlier split is passed. Without it every group is new, and
   adding groups may move a group whose u lies next to a cut (step 6).
5. Counts, in groups (logs for ``group_by="log"``, not their scenarios). In a stratum of n
   groups of which p_s are kept in split s, the new groups are shared out so the final counts
   F_s minimise sum_s (F_s - r_s n)^2 subject to F_s >= p_s. With nothing kept this gives
   |F_s - r_s n| < 1 for every split: ratios within one group of the target, in every stratum.
6. Which groups. The new groups of a stratum, ordered by u, fill train, then val, then test.
   This is the threshold rule (u < r_train -> train, u < r_train + r_val -> val, else test)
   with its two cuts moved to hit the counts: a group's split differs from that rule only if
   its u lies between a threshold and the cut that replaced it.

Nothing depends on row order, and every step but the per-stratum count (step 5) is vectorised.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass

import numpy as np
import polars as pl

SPLITS = ("train", "val", "test")
GROUP_BYS = ("log", "scenario")
SCENARIO_KEY = ("log", "anchor_token", "kind")
GROUP_KEYS = {"log": ("log",), "scenario": SCENARIO_KEY}
STRATUM = ("stratum_location", "stratum_kind")  # columns of group_table()
TEXT_COLUMNS = ("log", "location", "kind", "anchor_token")
_TEXT_DTYPES = (pl.String, pl.Categorical, pl.Enum)
_HASH_DOMAIN = "tofg-split/v1"  # changing it reshuffles every split ever made: don't
_RATIO_TOLERANCE = 1e-6


@dataclass(frozen=True)
class SplitConfig:
    """How to split: target ratios (train, val, test), the seed, and what one group is."""

    ratios: tuple[float, float, float] = (0.7, 0.15, 0.15)
    seed: int = 0
    group_by: str = "log"

    def __post_init__(self) -> None:
        if self.group_by not in GROUP_BYS:
            raise ValueError(f"group_by must be one of {', '.join(GROUP_BYS)}, got {self.group_by!r}")
        if len(self.ratios) != len(SPLITS):
            raise ValueError(f"ratios must be 3 numbers (train, val, test), got {self.ratios!r}")
        if not all(math.isfinite(r) and r >= 0 for r in self.ratios):
            raise ValueError(f"ratios must be finite and >= 0, got {self.ratios!r}")
        if abs(sum(self.ratios) - 1.0) > _RATIO_TOLERANCE:
            raise ValueError(f"ratios must sum to 1, got {self.ratios!r} (sum {sum(self.ratios):g})")

    @property
    def normalised_ratios(self) -> np.ndarray:
        """The ratios scaled to sum to exactly 1 (they are only checked to within 1e-6)."""
        r = np.asarray(self.ratios, dtype=np.float64)
        return r / r.sum()


def check_columns(df: pl.DataFrame, name: str, text: tuple[str, ...], integer: tuple[str, ...] = ()) -> None:
    """Raise ``ValueError`` naming ``name`` unless ``df`` has rows and the columns ``text``
    (String, Categorical or Enum) and ``integer``, all without nulls."""
    missing = [c for c in (*text, *integer) if c not in df.columns]
    if missing:
        raise ValueError(f"{name}: missing column(s) {', '.join(missing)} "
                         f"(has {', '.join(df.columns) or 'no columns'})")
    if df.height == 0:
        raise ValueError(f"{name}: empty table, no scenarios to split")
    for col in text:
        if not isinstance(df.schema[col], _TEXT_DTYPES):
            raise ValueError(f"{name}: column {col} must be text, is {df.schema[col]}")
    for col in integer:
        if not df.schema[col].is_integer():
            raise ValueError(f"{name}: column {col} must be an integer, is {df.schema[col]}")
    for col in (*text, *integer):
        nulls = df[col].null_count()
        if nulls:
            first = int(df[col].is_null().arg_true()[0])
            raise ValueError(f"{name}: column {col} has {nulls} null value(s), first in row {first}")


def check_unique(df: pl.DataFrame, name: str) -> None:
    """Raise ``ValueError`` naming ``name`` if two rows share (log, anchor_token, kind)."""
    dup = df.select(SCENARIO_KEY).is_duplicated()
    if dup.any():
        first = df.filter(dup).row(0, named=True)
        key = ", ".join(f"{c}={first[c]}" for c in SCENARIO_KEY)
        extra = df.height - df.select(SCENARIO_KEY).n_unique()
        raise ValueError(f"{name}: {extra} duplicate row(s) by (log, anchor_token, kind), e.g. {key}")


def group_table(scenarios: pl.DataFrame, group_by: str, name: str = "scenarios") -> pl.DataFrame:
    """One row per group: its key columns, its stratum (``stratum_location``, ``stratum_kind``)
    and ``scenarios`` (how many it holds); rows in table order for ``group_by="scenario"``, by
    log for ``"log"``. ``scenarios`` must be checked already."""
    text = scenarios.select(pl.col(TEXT_COLUMNS).cast(pl.String))
    if group_by == "scenario":
        return text.select(*SCENARIO_KEY, pl.col("location").alias(STRATUM[0]), pl.col("kind").alias(STRATUM[1]),
                           pl.lit(1, dtype=pl.UInt32).alias("scenarios"))
    places = text.group_by("log").agg(pl.col("location").unique().sort())
    spread = places.filter(pl.col("location").list.len() > 1).sort("log")
    if spread.height:
        log, locs = spread.row(0)
        raise ValueError(f"{name}: {spread.height} log(s) have scenarios in several locations, "
                         f"e.g. log {log} in {', '.join(locs)}")
    kinds = (text.group_by("log", "kind").len()
             .sort(["log", "len", "kind"], descending=[False, True, False])
             .group_by("log", maintain_order=True)
             .agg(pl.col("kind").first().alias(STRATUM[1]), pl.col("len").sum().alias("scenarios")))
    return (places.select("log", pl.col("location").list.first().alias(STRATUM[0]))
            .join(kinds, on="log").select("log", *STRATUM, "scenarios").sort("log"))


def _digest64(seed: int, field: str, values: pl.Series) -> np.ndarray:
    """SHA-256 of (domain, seed, field, value) as uint64, hashed once per distinct value."""
    distinct = values.unique().to_list()
    digests = [int.from_bytes(hashlib.sha256(f"{_HASH_DOMAIN}\0{seed}\0{field}\0{v}".encode()).digest()[:8], "big")
               for v in distinct]
    return values.replace_strict(distinct, digests, return_dtype=pl.UInt64).to_numpy()


def _mix64(x: np.ndarray) -> np.ndarray:
    """splitmix64's finaliser: a bijection of uint64 that scatters any input bit over all bits."""
    x = (x ^ (x >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    x = (x ^ (x >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return x ^ (x >> np.uint64(31))


def group_numbers(groups: pl.DataFrame, group_by: str, seed: int, name: str = "scenarios") -> np.ndarray:
    """Each group's u in [0, 1): a function of (seed, group key) only."""
    x = _digest64(seed, "log", groups["log"])
    if group_by == "scenario":
        bad = ~groups["anchor_token"].str.contains(r"^[0-9a-fA-F]{16}$")
        if bad.any():
            raise ValueError(f"{name}: {int(bad.sum())} anchor_token(s) are not 16 hex digits, "
                             f"e.g. {groups.filter(bad)['anchor_token'][0]!r}")
        token = groups["anchor_token"].str.to_integer(base=16, dtype=pl.UInt64).to_numpy()
        x = _mix64(x ^ _mix64(token ^ _digest64(seed, "kind", groups["kind"])))
    return (x >> np.uint64(11)).astype(np.float64) * 2.0**-53  # top 53 bits: exact in a float64


def share_out(deficits: np.ndarray, units: int) -> np.ndarray:
    """Units per split when ``units`` are given one at a time, each to the split whose deficit
    (target minus count so far) is largest, ties to the earlier split.

    That greedy minimises sum_s (count_s - target_s)^2 over counts >= those already there (the
    cost is separable and convex). It is computed in closed form up to the last few units, as
    ``units`` can be every scenario of a stratum: split s's j-th unit is taken while its deficit
    is ``deficits[s] - j``, so the greedy hands out the ``units`` largest of these bids. Bisection
    finds a level with at most ``units`` bids above it; each split is given its bids above that
    level but one (so float rounding cannot swap near-equal bids of two splits), and the few
    left go by the greedy rule itself.
    """
    d = [float(v) for v in deficits]

    def above(level: float) -> int:
        return sum(max(0, math.ceil(v - level)) for v in d)

    lo, hi = max(d) - units - 1.0, max(d)  # above(lo) > units >= above(hi) = 0
    for _ in range(64):
        mid = (lo + hi) / 2
        if not lo < mid < hi:
            break
        lo, hi = (lo, mid) if above(mid) <= units else (mid, hi)
    counts = np.array([max(0, math.ceil(v - hi) - 1) for v in d], dtype=np.int64)
    for _ in range(units - int(counts.sum())):
        counts[int(np.argmax(np.asarray(d) - counts))] += 1
    return counts


def kept_splits(previous: pl.DataFrame, group_by: str, name: str = "previous split") -> pl.DataFrame:
    """The (group key, split) pairs of an earlier split, checked: known split names, and for
    ``group_by="log"`` one split per log."""
    keys = GROUP_KEYS[group_by]
    check_columns(previous, name, (*keys, "split"))
    check_splits(previous, name)
    pairs = previous.select(pl.col(*keys, "split").cast(pl.String)).unique()
    torn = pairs.filter(pl.len().over(keys) > 1)
    if torn.height:
        if group_by == "log":
            log = torn.sort("log")["log"][0]
            raise ValueError(f"{name}: log {log} is in several splits; was it split with group_by=scenario?")
        raise ValueError(f"{name}: {torn.select(keys).n_unique()} scenario(s) (log, anchor_token, kind) "
                         "are in several splits")
    return pairs


def check_splits(df: pl.DataFrame, name: str) -> None:
    """Raise ``ValueError`` naming ``name`` if column ``split`` holds anything but SPLITS."""
    unknown = df.filter(~pl.col("split").cast(pl.String).is_in(SPLITS))
    if unknown.height:
        raise ValueError(f"{name}: column split must hold {', '.join(SPLITS)}, "
                         f"has {unknown['split'].cast(pl.String).unique().sort().to_list()}")


def assign_splits(scenarios: pl.DataFrame, config: SplitConfig, previous: pl.DataFrame | None = None,
                  *, name: str = "scenarios", previous_name: str = "previous split") -> pl.DataFrame:
    """``scenarios`` with a column ``split`` (train, val or test; an existing one is replaced),
    rows in their order. Groups in ``previous`` (an earlier output) keep their split; the others
    are balanced per stratum as the module docstring says. Errors are ``ValueError`` naming
    ``name`` / ``previous_name``: missing columns, an empty table, nulls, duplicate rows, a log
    in several locations, bad tokens (group_by=scenario), a previous split torn across a group."""
    check_columns(scenarios, name, TEXT_COLUMNS)
    check_unique(scenarios, name)
    keys = list(GROUP_KEYS[config.group_by])
    groups = group_table(scenarios, config.group_by, name)
    groups = groups.with_columns(pl.Series("u", group_numbers(groups, config.group_by, config.seed, name)))
    kept = kept_splits(previous, config.group_by, previous_name) if previous is not None and previous.height else None
    groups = groups.join(kept, on=keys, how="left") if kept is not None else groups.with_columns(
        pl.lit(None, dtype=pl.String).alias("split"))

    strata = (groups.group_by(STRATUM)
              .agg(pl.len().alias("n"), *((pl.col("split") == s).sum().alias(s) for s in SPLITS))
              .sort(STRATUM))
    ratios = config.normalised_ratios
    cuts = []
    for row in strata.iter_rows(named=True):  # one small allocation per stratum
        have = np.array([row[s] for s in SPLITS], dtype=np.int64)
        added = share_out(ratios * row["n"] - have, row["n"] - int(have.sum()))
        cuts.append((int(added[0]), int(added[0] + added[1])))
    strata = strata.with_columns(pl.Series("cut_val", [c[0] for c in cuts], dtype=pl.Int64),
                                 pl.Series("cut_test", [c[1] for c in cuts], dtype=pl.Int64))

    new = groups.filter(pl.col("split").is_null())
    # ties in u are all but impossible; keys break them, but sorting on strings costs 10x, so only then
    order = ["u"] if new["u"].n_unique() == new.height else ["u", *keys]
    new = (new.sort(order).with_columns(pl.int_range(pl.len()).over(STRATUM).alias("rank"))
           .join(strata, on=list(STRATUM))
           .select(*keys, pl.when(pl.col("rank") < pl.col("cut_val")).then(pl.lit(SPLITS[0]))
                   .when(pl.col("rank") < pl.col("cut_test")).then(pl.lit(SPLITS[1]))
                   .otherwise(pl.lit(SPLITS[2])).alias("split")))
    assigned = pl.concat([groups.filter(pl.col("split").is_not_null()).select(*keys, "split"), new])
    key_text = scenarios.select(pl.col(keys).cast(pl.String))
    split = key_text.join(assigned, on=keys, how="left", maintain_order="left")["split"]
    return scenarios.drop("split", strict=False).with_columns(split)
