"""The one error type every nuPlan reader raises for bad input."""

from __future__ import annotations

from pathlib import Path


class NuPlanFormatError(ValueError):
    """A nuPlan file that does not satisfy what our readers rely on.

    The message names the file and, where known, the table (or map layer), column and row, so a
    user with hundreds of logs can find the broken one without a debugger.
    """

    def __init__(
        self,
        path: Path | str,
        reason: str,
        table: str | None = None,
        column: str | None = None,
        row: int | str | None = None,
    ) -> None:
        self.path = str(path)
        self.reason = reason
        self.table = table
        self.column = column
        self.row = row
        where = [self.path]
        if table is not None:
            where.append(f"table {table}")
        if column is not None:
            where.append(f"column {column}")
        if row is not None:
            where.append(f"row {row}")
        super().__init__(", ".join(where) + f": {reason}")

    def __reduce__(self):  # keep the fields when the error crosses a process pool
        return (type(self), (self.path, self.reason, self.table, self.column, self.row))
