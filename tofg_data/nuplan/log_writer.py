"""Write a nuPlan log database (``.db``) from Arrow tables: all 12 tables, schema-identical DDL.

Rows go in through ADBC's SQLite bulk ingest, which binds Arrow columns in C: 2.5 M ``lidar_box``
rows take about 15 s, against about 33 s for ``sqlite3.executemany`` over column lists (2-core
machine). What remains is SQLite's B-tree insert into the primary-key index, in random order of
the 8-byte tokens (about 4 us a row even in ``:memory:``; without the key the same ingest runs at
about 1 M rows/s), and the schema-identical DDL requires that key. The file is built under a
temporary name with journalling and syncing off, committed, fsynced and renamed into place, so a
crash never leaves a half-written log under the final name; the result is an ordinary
rollback-journal file (journal_mode=OFF belongs to the connection, not to the file).
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import adbc_driver_sqlite.dbapi as adbc_sqlite
import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from tofg_data.atomic_files import atomic_output
from tofg_data.nuplan import schema


def write_log_db(path: Path, tables: Mapping[str, pa.Table]) -> None:
    """Write a log DB with every table of ``schema.TABLES``; those not in ``tables`` stay empty.

    Each given table must have exactly the schema's columns (any order). Types: tokens as
    ``pa.binary(8)`` or ``pa.binary()`` of 8-byte values (NULL only where the column is
    nullable), pickles as binary, INTEGER as integers, FLOAT as floats (no NaN: SQLite would
    store NULL), text as strings. Rows are stored in the given order. Raises ValueError naming
    the table and column for any mismatch; nothing is left behind on error. Identical inputs
    give byte-identical files (same SQLite library).
    """
    path = Path(path)
    unknown = sorted(set(tables) - set(schema.TABLES_BY_NAME))
    if unknown:
        raise ValueError(f"unknown nuPlan table {unknown[0]!r}; expected one of {', '.join(schema.TABLES_BY_NAME)}")
    prepared = {name: _prepare(schema.TABLES_BY_NAME[name], table) for name, table in tables.items()}
    if not path.parent.is_dir():
        raise FileNotFoundError(f"{path}: parent directory does not exist")

    with atomic_output(path) as tmp, adbc_sqlite.connect(tmp.resolve().as_uri(), autocommit=True) as conn, \
            conn.cursor() as cur:
        # safe only because the file is renamed into place after commit + fsync
        cur.execute("PRAGMA journal_mode=OFF")
        cur.execute("PRAGMA synchronous=OFF")
        # the random-token primary-key index is the bulk load's bottleneck; a large page
        # cache (allocated only as pages are touched) keeps it in memory
        cur.execute("PRAGMA cache_size=-524288")
        cur.execute("BEGIN")
        for table in schema.TABLES:
            cur.execute(table.ddl())
        for table in schema.TABLES:
            data = prepared.get(table.name)
            if data is not None and data.num_rows:
                try:
                    cur.adbc_ingest(table.name, data, mode="append")
                except Exception as exc:  # e.g. a duplicate primary key
                    raise ValueError(f"table {table.name}: SQLite refused the rows: {exc}") from exc
        cur.execute("COMMIT")


def _prepare(table: schema.Table, data: pa.Table) -> pa.Table:
    """Check ``data`` against the table's schema; return it in schema column order, ingest types."""
    names = data.column_names
    for name in names:
        if name not in table.column_names:
            raise ValueError(f"table {table.name}: unexpected column {name!r} (not in the nuPlan schema)")
        if names.count(name) > 1:
            raise ValueError(f"table {table.name}: column {name!r} given twice")
    for column in table.columns:
        if column.name not in names:
            raise ValueError(f"table {table.name}: missing column {column.name!r}")
    arrays = [_prepare_column(table, column, data.column(column.name)) for column in table.columns]
    return pa.table(arrays, names=list(table.column_names))


def _prepare_column(table: schema.Table, column: schema.Column, values: pa.ChunkedArray) -> pa.ChunkedArray:
    where = f"table {table.name}, column {column.name}"
    kind = values.type
    if column.is_token or column.is_pickle:
        target = pa.binary()
        accepted = pa.types.is_binary(kind) or pa.types.is_large_binary(kind) or pa.types.is_fixed_size_binary(kind)
    elif column.sql_type == schema.INT:
        target = pa.int64()
        accepted = pa.types.is_integer(kind)
    elif column.sql_type == schema.FLOAT:
        target = pa.float64()
        accepted = pa.types.is_floating(kind)
    else:  # TEXT and VARCHAR(n)
        target = pa.string()
        accepted = pa.types.is_string(kind) or pa.types.is_large_string(kind)
    if pa.types.is_null(kind):
        accepted = True  # an all-NULL column of no particular type
    if not accepted:
        raise ValueError(f"{where}: Arrow type {kind} cannot hold SQL {column.sql_type}")

    if not column.nullable and values.null_count:
        raise ValueError(f"{where}: NULL at row {_first(values.is_null())}, but the column is NOT NULL")
    if column.is_token and not pa.types.is_fixed_size_binary(kind) and not pa.types.is_null(kind):
        wrong = pc.not_equal(pc.binary_length(values), schema.TOKEN_BYTES)
        if pc.any(wrong).as_py():
            row = _first(wrong)
            raise ValueError(
                f"{where}: token at row {row} has {len(values[row].as_py())} bytes, expected {schema.TOKEN_BYTES}"
            )
    if column.is_token and pa.types.is_fixed_size_binary(kind) and kind.byte_width != schema.TOKEN_BYTES:
        raise ValueError(f"{where}: tokens are {kind.byte_width} bytes wide, expected {schema.TOKEN_BYTES}")
    if pa.types.is_floating(kind) and pc.any(pc.is_nan(values)).as_py():
        raise ValueError(
            f"{where}: NaN at row {_first(pc.is_nan(values))}; SQLite stores NaN as NULL, pass a null instead"
        )
    # tokens stay fixed_size_binary(8) when given so: ADBC binds both as BLOB
    if pa.types.is_fixed_size_binary(kind):
        return values
    try:
        return values.cast(target)
    except (pa.ArrowInvalid, pa.ArrowNotImplementedError) as exc:  # e.g. a uint64 beyond int64
        raise ValueError(f"{where}: cannot store as SQL {column.sql_type}: {exc}") from exc


def _first(mask: pa.ChunkedArray | pa.Array) -> int:
    """Index of the first true value of a boolean mask (nulls count as false)."""
    return int(np.flatnonzero(pc.fill_null(mask, False).to_numpy(zero_copy_only=False))[0])
