"""What a read raises (BvhError, with the file, line and column) or warns of."""

from __future__ import annotations

import os

from ..errors import InvalidArgument


class BvhError(InvalidArgument):
    """A BVH file that cannot be read; names the file, the line and what was expected."""

    def __init__(
        self,
        message: str,
        *,
        path: str | os.PathLike[str] | None = None,
        line: int | None = None,
        column: int | None = None,
    ) -> None:
        self.path = None if path is None else str(path)
        self.line = line
        self.column = column
        self.reason = message
        where = self.path or "<string>"
        if line is not None:
            where += f", line {line}"
            if column is not None:
                where += f", column {column}"
        super().__init__(f"{where}: {message}")


class BvhWarning(UserWarning):
    """Something a non-strict read repaired (row count, trailing partial row...)."""
