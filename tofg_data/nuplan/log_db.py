"""Read and validate one nuPlan log database (``.db``) without the devkit.

Whole tables are read at once into polars DataFrames (memory is bounded by one log). Bulk reads
go through ADBC's SQLite driver, which builds Arrow columns in C: a 1.3 M-row ``lidar_box`` takes
about 2.3 s raw, against about 12 s for ``sqlite3`` ``fetchall`` + pyarrow (2-core machine).
ADBC infers one Arrow type per column and silently coerces values of another SQLite
storage class (TEXT into a BLOB column, INTEGER into REAL), so every bulk query also returns a
per-row flag of non-BLOB values in BLOB columns, and any column of an unexpected Arrow type is
diagnosed with a ``typeof()`` query on the plain ``sqlite3`` connection, which also serves the
schema checks. Errors are NuPlanFormatError naming file, table, column and row (the row's token
as hex, or its SQLite rowid where the token itself is unusable).

Files are opened with ``mode=ro``, not ``immutable=1``: immutable skips locking and change
detection, so a log rewritten in place (or left with a hot journal by an interrupted writer)
would be read torn without any error; ``mode=ro`` costs a shared lock per query, which is
nothing next to whole-table reads.
"""

from __future__ import annotations

import sqlite3
import struct
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import cast

import adbc_driver_sqlite.dbapi as adbc_sqlite
import polars as pl

from tofg_data.nuplan import schema
from tofg_data.nuplan.calibration import load_calibration_blob
from tofg_data.nuplan.errors import NuPlanFormatError
from tofg_data.nuplan.locations import LOCATIONS_BY_MAP_NAME
from tofg_data.nuplan.quaternion import yaw_from_quaternion

_ROWID = "__rowid"  # fetched with every bulk read, to name rows whose token is unusable
_NONBLOB = "__nonblob"  # per row: 1 when a BLOB column holds a value of another storage class
_SQLITE_MAGIC = b"SQLite format 3\x00"
_EXPECTED_STORAGE = {"blob": "an 8-byte BLOB", "integer": "INTEGER", "real": "REAL (FLOAT)", "text": "TEXT"}
_LIDAR_PERIOD_TOLERANCE = 0.2  # median lidar_pc spacing must be within 20 % of 50 ms
_BOX_FINITE = ("x", "y", "yaw", "width", "length", "height")


@dataclass(frozen=True)
class LogInfo:
    """The one row of the ``log`` table."""

    token: str
    vehicle_name: str | None
    date: str | None
    timestamp_us: int
    logfile: str
    location: str | None
    map_version: str  # the map name, e.g. "us-nv-las-vegas-strip" (not a "9.x.y" version)


@dataclass(frozen=True)
class LidarInfo:
    """The ``MergedPointCloud`` lidar row with its decoded lidar-to-ego extrinsic."""

    token: str
    log_token: str
    channel: str
    model: str | None
    translation: tuple[float, float, float]  # metres
    rotation: tuple[float, float, float, float]  # quaternion (w, x, y, z)


class LogDB:
    """A read-only, validating view of one nuPlan log DB. Use as a context manager."""

    def __init__(self, path: Path | str) -> None:
        self.path = Path(path)
        self._sql: sqlite3.Connection | None = None
        self._adbc: adbc_sqlite.Connection | None = None
        self._token_cache: dict[str, pl.Series] = {}
        _check_file(self.path)
        uri = self.path.resolve().as_uri() + "?mode=ro"
        try:
            self._sql = sqlite3.connect(uri, uri=True)
            self._check_schema()
        except sqlite3.DatabaseError as exc:
            self._close_sql()
            raise NuPlanFormatError(self.path, f"not a readable SQLite database ({exc})") from None
        except BaseException:
            self._close_sql()
            raise
        try:
            # autocommit: no read transaction (and lock) is held between calls
            self._adbc = adbc_sqlite.connect(uri, autocommit=True)
        except (adbc_sqlite.Error, OSError) as exc:
            self._close_sql()
            raise NuPlanFormatError(self.path, f"SQLite could not open the file ({exc})") from None

    # ---- lifecycle ---------------------------------------------------------------------------

    def close(self) -> None:
        """Close both connections; safe to call twice."""
        self._close_sql()
        if self._adbc is not None:
            self._adbc.close()
            self._adbc = None

    def _close_sql(self) -> None:
        if self._sql is not None:
            self._sql.close()
            self._sql = None

    def __enter__(self) -> LogDB:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    # ---- public readers ----------------------------------------------------------------------

    def read_table(self, name: str, columns: Sequence[str] | None = None) -> pl.DataFrame:
        """One table as stored, in rowid order: tokens as 16-char lowercase hex, pickles as bytes.

        Column types are checked against the schema (tokens must be 8-byte BLOBs, INTEGER
        columns integers, REAL timestamps accepted when integral) and unique primary keys.
        """
        return self._read(name, columns).drop(_ROWID)

    def log(self) -> LogInfo:
        """The log row; exactly one must exist and its ``map_version`` must name a nuPlan map."""
        df = self._read("log")
        if df.height != 1:
            raise self._error(f"expected exactly one log row, found {df.height}", "log")
        row = df.row(0, named=True)
        for column in ("timestamp", "logfile", "map_version"):
            if row[column] is None:
                raise self._error("is NULL", "log", column, row["token"])
        if row["map_version"] not in LOCATIONS_BY_MAP_NAME:
            names = ", ".join(LOCATIONS_BY_MAP_NAME)
            raise self._error(
                f"unknown map name {row['map_version']!r}; expected one of {names}", "log", "map_version", row["token"]
            )
        return LogInfo(
            token=row["token"],
            vehicle_name=row["vehicle_name"],
            date=row["date"],
            timestamp_us=row["timestamp"],
            logfile=row["logfile"],
            location=row["location"],
            map_version=row["map_version"],
        )

    def ego_poses(self) -> pl.DataFrame:
        """``ego_pose`` sorted by ``timestamp_us``, plus ``yaw`` (radians, [-pi, pi)).

        Validated: non-NULL timestamps, finite x, y, z and quaternion, non-zero quaternion norm,
        ``log_token`` is the log's token.
        """
        df = self._read("ego_pose")
        self._require_not_null(df, "ego_pose", ["timestamp"])
        self._require_finite(df, "ego_pose", ["x", "y", "z", "qw", "qx", "qy", "qz"])
        norm2 = pl.col("qw") ** 2 + pl.col("qx") ** 2 + pl.col("qy") ** 2 + pl.col("qz") ** 2
        self._fail_first(
            df, "ego_pose", "qw", df.select(norm2 == 0).to_series(), "quaternion (qw, qx, qy, qz) has zero norm"
        )
        self._require_fk(df, "ego_pose", "log_token", "log")
        yaw = yaw_from_quaternion(*(df[c].to_numpy() for c in ("qw", "qx", "qy", "qz")))
        return (
            df.with_columns(pl.Series("yaw", yaw, dtype=pl.Float64))
            .rename({"timestamp": "timestamp_us"})
            .sort("timestamp_us", maintain_order=True)
            .drop(_ROWID)
        )

    def lidar_pcs(self) -> pl.DataFrame:
        """``lidar_pc`` sorted by ``timestamp_us``.

        Validated: non-NULL timestamps, strictly increasing along the ``next_token`` chain and
        unique, median spacing about 50 ms (20 Hz, which the devkit assumes), ``ego_pose``,
        ``scene`` and ``lidar`` rows exist, and ``prev_token``/``next_token`` form one chain in
        time order (NULL at the ends).
        """
        table = "lidar_pc"
        df = self._read(table)
        self._require_not_null(df, table, ["timestamp"])
        self._require_fk(df, table, "ego_pose_token", "ego_pose")
        self._require_fk(df, table, "scene_token", "scene")
        self._require_fk(df, table, "lidar_token", "lidar")
        self._require_fk(df, table, "next_token", table)
        self._require_fk(df, table, "prev_token", table)
        df = df.sort("timestamp", maintain_order=True)
        self._check_time_along_chain(df)
        self._check_chain(df)
        if df.height > 1:
            period = float(df["timestamp"].diff().median())
            nominal = schema.LIDAR_PERIOD_US
            if abs(period - nominal) > _LIDAR_PERIOD_TOLERANCE * nominal:
                raise self._error(
                    f"median lidar_pc spacing is {period:.0f} us; nuPlan logs are 20 Hz ({nominal} us), "
                    "which the devkit assumes without reading it",
                    table,
                    "timestamp",
                )
        return df.rename({"timestamp": "timestamp_us"}).drop(_ROWID)

    def lidar(self) -> LidarInfo:
        """The single ``MergedPointCloud`` lidar, with translation/rotation decoded."""
        df = self._read("lidar")
        merged = df.filter(pl.col("channel") == schema.LIDAR_CHANNEL)
        if merged.height != 1:
            raise self._error(
                f"expected exactly one lidar with channel {schema.LIDAR_CHANNEL!r}, found {merged.height}",
                "lidar",
                "channel",
                None if merged.height == 0 else merged["token"][1],
            )
        self._require_fk(merged, "lidar", "log_token", "log")
        row = merged.row(0, named=True)
        translation = self._calibration(merged, "lidar", "translation", 0)
        rotation = self._calibration(merged, "lidar", "rotation", 0)
        return LidarInfo(
            token=row["token"],
            log_token=row["log_token"],
            channel=row["channel"],
            model=row["model"],
            translation=(translation[0], translation[1], translation[2]),
            rotation=(rotation[0], rotation[1], rotation[2], rotation[3]),
        )

    def cameras(self) -> pl.DataFrame:
        """``camera`` with decoded calibration: ``translation`` [3], ``rotation`` [4] (w, x, y, z),
        ``intrinsic`` [3, 3] and ``distortion`` [5] as fixed-size float arrays. May be empty."""
        table = "camera"
        df = self._read(table)
        self._require_fk(df, table, "log_token", "log")
        decoded = {
            column: [self._calibration(df, table, column, i) for i in range(df.height)]
            for column in ("translation", "rotation", "intrinsic", "distortion")
        }
        dtypes = {
            "translation": pl.Array(pl.Float64, 3),
            "rotation": pl.Array(pl.Float64, 4),
            "intrinsic": pl.Array(pl.Float64, (3, 3)),
            "distortion": pl.Array(pl.Float64, 5),
        }
        return df.with_columns(
            pl.Series(column, values, dtype=dtypes[column]) for column, values in decoded.items()
        ).drop(_ROWID)

    def categories(self) -> pl.DataFrame:
        """``category``; every name must be one of the 7 nuPlan names (the devkit raises otherwise)."""
        df = self._read("category")
        bad = ~pl.col("name").is_in(schema.CATEGORIES) | pl.col("name").is_null()
        i = _first_true(df.select(bad).to_series())
        if i is not None:
            raise self._error(
                f"unknown category name {df['name'][i]!r}; expected one of {', '.join(schema.CATEGORIES)}",
                "category",
                "name",
                self._row_label(df, i),
            )
        return df.drop(_ROWID)

    def tracks(self) -> pl.DataFrame:
        """``track`` plus ``category`` (its category's name); ``category_token`` must exist."""
        df = self._read("track")
        categories = self.categories()
        self._require_fk(df, "track", "category_token", "category", categories["token"])
        names = pl.col("category_token").replace_strict(categories["token"], categories["name"], return_dtype=pl.Utf8)
        return df.with_columns(names.alias("category")).drop(_ROWID)

    def boxes(self, columns: Sequence[str] | None = None) -> pl.DataFrame:
        """``lidar_box`` in rowid order plus ``category`` (through its track); ``columns`` (all by
        default) are those wanted besides the validated ones, which are always read.

        Validated: ``lidar_pc`` and ``track`` rows exist (a NULL track is an error: the devkit
        silently drops such boxes), finite x, y, yaw, width, length, height.
        """
        table = "lidar_box"
        if columns is not None:
            order = schema.TABLES_BY_NAME[table].column_names
            wanted = set(columns) | {"token", "lidar_pc_token", "track_token", *_BOX_FINITE}
            # in schema order; an unknown name sorts last and is refused by _read
            columns = sorted(wanted, key=lambda c: order.index(c) if c in order else len(order))
        df = self._read(table, columns)
        tracks = self.tracks()
        self._require_not_null(df, table, ["track_token"], reason="is NULL (the devkit silently drops such boxes)")
        self._require_fk(df, table, "lidar_pc_token", "lidar_pc")
        self._require_fk(df, table, "track_token", "track", tracks["token"])
        self._require_finite(df, table, _BOX_FINITE)
        names = pl.col("track_token").replace_strict(tracks["token"], tracks["category"], return_dtype=pl.Utf8)
        return df.with_columns(names.alias("category")).drop(_ROWID)

    def scenes(self) -> pl.DataFrame:
        """``scene`` sorted by name (the devkit's order), ``roadblock_ids`` split on single spaces
        into a list of strings.

        Validated: ``roadblock_ids`` not NULL (the devkit would read ['None']) and without empty
        ids; ``goal_ego_pose_token`` may be NULL but must exist when set; ``log_token`` is the log's.
        """
        table = "scene"
        df = self._read(table)
        self._require_not_null(df, table, ["roadblock_ids"], reason="is NULL (the devkit would read it as ['None'])")
        ids = df["roadblock_ids"].str.split(" ")
        empty = ids.list.eval(pl.element() == "").list.any()
        i = _first_true(empty)
        if i is not None:
            raise self._error(
                f"roadblock_ids {df['roadblock_ids'][i]!r} has an empty id (ids are separated by single spaces)",
                table,
                "roadblock_ids",
                self._row_label(df, i),
            )
        self._require_fk(df, table, "goal_ego_pose_token", "ego_pose")
        self._require_fk(df, table, "log_token", "log")
        return df.with_columns(ids.alias("roadblock_ids")).sort("name", maintain_order=True).drop(_ROWID)

    def scenario_tags(self) -> pl.DataFrame:
        """``scenario_tag``; its ``lidar_pc`` must exist. ``agent_track_token`` may dangle (real
        files do)."""
        df = self._read("scenario_tag")
        self._require_fk(df, "scenario_tag", "lidar_pc_token", "lidar_pc")
        return df.drop(_ROWID)

    def traffic_lights(self) -> pl.DataFrame:
        """``traffic_light_status``; ``status`` exactly one of green/yellow/red/unknown (the devkit
        matches case-sensitively), ``lane_connector_id`` set, its ``lidar_pc`` exists."""
        table = "traffic_light_status"
        df = self._read(table)
        self._require_not_null(df, table, ["lane_connector_id"])
        bad = ~pl.col("status").is_in(schema.TRAFFIC_LIGHT_STATUSES) | pl.col("status").is_null()
        i = _first_true(df.select(bad).to_series())
        if i is not None:
            raise self._error(
                f"traffic light status {df['status'][i]!r} is not one of {', '.join(schema.TRAFFIC_LIGHT_STATUSES)} "
                "(matched case-sensitively by the devkit)",
                table,
                "status",
                self._row_label(df, i),
            )
        self._require_fk(df, table, "lidar_pc_token", "lidar_pc")
        return df.drop(_ROWID)

    def validate(self) -> None:
        """Run every check of every reader above; raise the first NuPlanFormatError found."""
        self.log()
        self.ego_poses()
        self.lidar()
        self.cameras()
        self.categories()
        self.tracks()
        self.scenes()
        self.lidar_pcs()
        self.boxes()
        self.scenario_tags()
        self.traffic_lights()

    # ---- reading and type normalisation -------------------------------------------------------

    def _read(self, name: str, columns: Sequence[str] | None = None) -> pl.DataFrame:
        """A table with checked, normalised types, plus the ``__rowid`` column."""
        table = schema.TABLES_BY_NAME.get(name)
        if table is None:
            raise ValueError(f"unknown nuPlan table {name!r}; expected one of {', '.join(schema.TABLES_BY_NAME)}")
        wanted = list(table.column_names if columns is None else columns)
        for column in wanted:
            if column not in table.column_names:
                raise ValueError(f"table {name} has no column {column!r}")
        blob_columns = [c for c in wanted if table.column(c).sql_type == schema.TOKEN]
        select = [f'rowid AS "{_ROWID}"', *(f'"{c}"' for c in wanted)]
        if blob_columns:
            # SQLite orders every NULL < INTEGER/REAL < TEXT < BLOB value, and x'' is the smallest
            # BLOB: a value is of another storage class exactly when it is < x'' (NULLs give NULL).
            # One comparison opcode per value, no function call: a third of the cost of typeof().
            nonblob = " OR ".join(f"\"{c}\" < x''" for c in blob_columns)
            select.append(f'({nonblob}) AS "{_NONBLOB}"')
        query = f'SELECT {", ".join(select)} FROM "{name}" ORDER BY rowid'
        try:
            (rows,) = self._sql.execute(f'SELECT count(*) FROM "{name}"').fetchone()
            with self._adbc.cursor() as cur:
                # one batch: ADBC infers each column's type from the whole table, not its first rows
                cur.adbc_statement.set_options(**{"adbc.sqlite.query.batch_rows": str(max(rows, 1))})
                cur.execute(query)
                arrow = cur.fetch_arrow_table()
        except (sqlite3.DatabaseError, adbc_sqlite.Error, OSError) as exc:
            raise self._error(f"SQLite could not read the table ({exc})", name) from None
        df = cast(pl.DataFrame, pl.from_arrow(arrow))
        if blob_columns and df.height and (df[_NONBLOB].max() or 0) > 0:
            for column in blob_columns:
                problem = self._storage_problem(table, column, ("blob", "null"))
                if problem is not None:
                    raise problem
        if blob_columns:
            df = df.drop(_NONBLOB)
        raw_key = df[table.primary_key] if table.primary_key in wanted else None
        # the primary key first, so that later errors can name rows by token
        order = sorted(wanted, key=lambda c: c != table.primary_key)
        for column in order:
            df = df.with_columns(self._normalise(table, table.column(column), df))
        if raw_key is not None and not self._key_is_unique_indexed(table):
            # normalising checked every key is 8 bytes: compare them as integers (2x faster than hex)
            dup = raw_key.cast(pl.Binary).bin.reinterpret(dtype=pl.UInt64).is_duplicated()
            i = _first_true(dup)
            if i is not None:
                raise self._error("duplicate token", name, table.primary_key, df[table.primary_key][i])
        return df.select(_ROWID, *wanted)

    def _normalise(self, table: schema.Table, column: schema.Column, df: pl.DataFrame) -> pl.Series:
        """One column in its exposed type: hex tokens, bytes, Int64, Float64 or Utf8."""
        s = df[column.name]
        all_null = s.null_count() == s.len()
        if not column.nullable and s.null_count():
            i = _first_true(s.is_null())
            row = int(df[_ROWID][i]) if column.name == table.primary_key else self._row_label(df, i)
            raise self._error("is NULL, but the column is NOT NULL", table.name, column.name, row)

        if column.sql_type == schema.TOKEN:  # tokens and pickles: BLOB storage checked above
            if all_null:
                s = s.cast(pl.Binary)
            if s.dtype != pl.Binary:
                raise self._storage_error(table, column.name, ("blob", "null"))
            if not column.is_token:
                return s
            size = s.bin.size()
            i = _first_true(size != schema.TOKEN_BYTES)
            if i is not None:
                row = int(df[_ROWID][i]) if column.name == table.primary_key else self._row_label(df, i)
                raise self._error(
                    f"token has {size[i]} bytes ({s[i].hex()}), expected {schema.TOKEN_BYTES}",
                    table.name,
                    column.name,
                    row,
                )
            return s.bin.encode("hex")

        if column.sql_type == schema.INT:
            if all_null or s.dtype == pl.Int64:
                return s.cast(pl.Int64)
            if s.dtype == pl.Float64 and column.name == "timestamp":
                # the devkit tolerates REAL timestamps; accept them when they are whole microseconds
                integral = s.is_finite() & (s == s.round()) & (s.abs() < 2.0**63)
                i = _first_true(~integral.fill_null(True))
                if i is not None:
                    raise self._error(
                        f"REAL timestamp {s[i]!r} is not a whole number of microseconds",
                        table.name,
                        column.name,
                        self._row_label(df, i),
                    )
                return s.cast(pl.Int64)
            raise self._storage_error(table, column.name, ("integer", "null"))

        if column.sql_type == schema.FLOAT:
            if all_null or s.dtype in (pl.Float64, pl.Int64):
                return s.cast(pl.Float64)
            raise self._storage_error(table, column.name, ("real", "integer", "null"))

        # TEXT and VARCHAR(n)
        if all_null or s.dtype == pl.Utf8:
            return s.cast(pl.Utf8)
        raise self._storage_error(table, column.name, ("text", "null"))

    def _key_is_unique_indexed(self, table: schema.Table) -> bool:
        """Whether SQLite itself keeps the primary key unique: a full (not partial) UNIQUE index on
        exactly that column, as nuPlan's ``PRIMARY KEY (token)`` creates. Its keys, checked to be
        8-byte BLOBs, then cannot repeat, and the duplicate check is skipped."""
        for _, index, unique, _, partial in self._sql.execute(f'PRAGMA index_list("{table.name}")'):
            if unique and not partial:
                columns = [row[2] for row in self._sql.execute(f'PRAGMA index_info("{index}")')]
                if columns == [table.primary_key]:
                    return True
        return False

    def _storage_error(self, table: schema.Table, column: str, allowed: tuple[str, ...]) -> NuPlanFormatError:
        """The error for a column whose Arrow type shows values of a storage class outside ``allowed``."""
        problem = self._storage_problem(table, column, allowed)
        if problem is None:  # not expected: an odd Arrow type comes from some odd value
            problem = self._error(f"values of unexpected type (expected {', '.join(allowed)})", table.name, column)
        return problem

    def _storage_problem(self, table: schema.Table, column: str, allowed: tuple[str, ...]) -> NuPlanFormatError | None:
        """The error for the first row whose value has a storage class outside ``allowed``, if any."""
        classes = ", ".join(f"'{a}'" for a in allowed)
        pk = table.primary_key
        query = (
            f'SELECT rowid, "{pk}", typeof("{column}"), "{column}" FROM "{table.name}" '
            f'WHERE typeof("{column}") NOT IN ({classes}) ORDER BY rowid LIMIT 1'
        )
        found = self._sql.execute(query).fetchone()
        if found is None:
            return None
        rowid, token, storage, value = found
        row = token.hex() if isinstance(token, bytes) and len(token) == schema.TOKEN_BYTES else rowid
        return self._error(
            f"value {_short_repr(value)} is stored as {storage.upper()}, expected {_EXPECTED_STORAGE[allowed[0]]}",
            table.name,
            column,
            row,
        )

    # ---- checks -------------------------------------------------------------------------------

    def _tokens(self, name: str) -> pl.Series:
        """The (checked) primary keys of a table, cached: the targets of foreign keys."""
        if name not in self._token_cache:
            self._token_cache[name] = self._read(name, ["token"])["token"]
        return self._token_cache[name]

    def _require_fk(
        self, df: pl.DataFrame, table: str, column: str, target: str, target_tokens: pl.Series | None = None
    ) -> None:
        """Every non-NULL value of ``column`` must be a token of table ``target``."""
        tokens = self._tokens(target) if target_tokens is None else target_tokens
        s = df[column]
        i = _first_true(s.is_not_null() & ~s.is_in(tokens.implode()))
        if i is not None:
            raise self._error(f"{s[i]} is not a token of table {target}", table, column, self._row_label(df, i))

    def _require_not_null(self, df: pl.DataFrame, table: str, columns: Sequence[str], reason: str = "is NULL") -> None:
        for column in columns:
            self._fail_first(df, table, column, df[column].is_null(), reason)

    def _require_finite(self, df: pl.DataFrame, table: str, columns: Sequence[str]) -> None:
        for column in columns:
            s = df[column]
            i = _first_true(~s.is_finite().fill_null(False))
            if i is not None:
                value = "NULL" if s[i] is None else repr(s[i])
                raise self._error(f"{value} is not a finite number", table, column, self._row_label(df, i))

    def _fail_first(self, df: pl.DataFrame, table: str, column: str, mask: pl.Series, reason: str) -> None:
        i = _first_true(mask)
        if i is not None:
            raise self._error(reason, table, column, self._row_label(df, i))

    def _check_time_along_chain(self, df: pl.DataFrame) -> None:
        """Each lidar_pc's next (by ``next_token``) must be later, and no two may share a time."""
        ts = df["timestamp"]
        same = ts.diff().fill_null(1) == 0
        i = _first_true(same)
        if i is not None:
            raise self._error(
                f"timestamp {ts[i]} is not after timestamp {ts[i - 1]} of lidar_pc {df['token'][i - 1]} "
                "(timestamps must be strictly increasing)",
                "lidar_pc",
                "timestamp",
                df["token"][i],
            )
        next_ts = df["next_token"].replace_strict(df["token"], ts, default=None, return_dtype=pl.Int64)
        i = _first_true((next_ts <= ts).fill_null(False))
        if i is not None:
            raise self._error(
                f"timestamp {ts[i]} is not before timestamp {next_ts[i]} of its next lidar_pc "
                f"{df['next_token'][i]} (timestamps must be strictly increasing along the chain)",
                "lidar_pc",
                "timestamp",
                df["token"][i],
            )

    def _check_chain(self, df: pl.DataFrame) -> None:
        """``next_token``/``prev_token`` link each lidar_pc to its neighbours in time."""
        tokens = df["token"]
        for column, neighbour, word in (
            ("next_token", tokens.shift(-1), "next"),
            ("prev_token", tokens.shift(1), "previous"),
        ):
            actual = df[column]
            wrong = ~actual.eq_missing(neighbour)
            i = _first_true(wrong)
            if i is not None:
                expected = "NULL (it is the " + ("last" if word == "next" else "first") + " lidar_pc)"
                if neighbour[i] is not None:
                    expected = f"{neighbour[i]}, the {word} lidar_pc in time"
                raise self._error(f"is {actual[i] or 'NULL'}, expected {expected}", "lidar_pc", column, tokens[i])

    def _calibration(self, df: pl.DataFrame, table: str, column: str, i: int) -> list:
        blob = df[column][i]
        row = self._row_label(df, i)
        if blob is None:
            raise self._error("calibration blob is NULL", table, column, row)
        return load_calibration_blob(blob, path=self.path, table=table, column=column, row=row)

    # ---- schema and file checks ---------------------------------------------------------------

    def _check_schema(self) -> None:
        present = {
            name for (name,) in self._sql.execute("SELECT name FROM sqlite_master WHERE type IN ('table', 'view')")
        }
        for table in schema.TABLES:
            if table.name not in present:
                raise self._error("table is missing", table.name)
            columns = {row[1] for row in self._sql.execute(f'PRAGMA table_info("{table.name}")')}
            for column in table.column_names:
                if column not in columns:
                    raise self._error("column is missing", table.name, column)

    def _row_label(self, df: pl.DataFrame, i: int) -> str | int:
        """A row's token hex when the frame has a valid one, else its SQLite rowid."""
        if "token" in df.columns and df["token"].dtype == pl.Utf8 and df["token"][i] is not None:
            return df["token"][i]
        return int(df[_ROWID][i])

    def _error(
        self, reason: str, table: str | None = None, column: str | None = None, row: int | str | None = None
    ) -> NuPlanFormatError:
        return NuPlanFormatError(self.path, reason, table=table, column=column, row=row)


def _first_true(mask: pl.Series) -> int | None:
    """Index of the first true value (nulls are false), or None."""
    idx = mask.fill_null(False).arg_true()
    return int(idx[0]) if idx.len() else None


def _short_repr(value: object, limit: int = 40) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _check_file(path: Path) -> None:
    """Fail early and clearly on a missing, non-SQLite or truncated file (before SQLite does)."""
    if not path.exists():
        raise NuPlanFormatError(path, "file not found")
    if not path.is_file():
        raise NuPlanFormatError(path, "not a regular file")
    size = path.stat().st_size
    with path.open("rb") as f:
        header = f.read(100)
    if len(header) < 100 or not header.startswith(_SQLITE_MAGIC):
        raise NuPlanFormatError(path, f"not an SQLite database (no SQLite header; {size} bytes)")
    (page_size,) = struct.unpack(">H", header[16:18])
    page_size = 65536 if page_size == 1 else page_size
    if page_size < 512 or page_size & (page_size - 1):
        raise NuPlanFormatError(path, f"not an SQLite database (page size {page_size} in header)")
    change_counter, pages = struct.unpack(">II", header[24:32])
    (valid_for,) = struct.unpack(">I", header[92:96])
    # the in-header page count is trusted only when written by the last writer (valid_for); a WAL
    # file beside it may hold pages the main file does not have yet
    if pages and change_counter == valid_for and not path.with_name(path.name + "-wal").exists():
        expected = pages * page_size
        if size < expected:
            raise NuPlanFormatError(
                path,
                f"truncated SQLite file: the header says {pages} pages of {page_size} bytes "
                f"({expected} bytes), the file has {size}",
            )
    if size % page_size:
        raise NuPlanFormatError(
            path, f"truncated SQLite file: {size} bytes is not a multiple of the page size {page_size}"
        )
