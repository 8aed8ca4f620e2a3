"""CSV tables: one writer and one reader for every table the jobs write.

A table is a list of :class:`Column` (name, type, float format) and rows given as
mappings. The writer renders each cell with its column's format (so a file is the
same byte for byte for the same numbers) and writes atomically through
:mod:`gflqr_cas.files`; the reader checks the header and gives each cell back as its
column's type. Booleans are written ``1``/``0`` (what spreadsheet and pandas users
read as numbers).
"""

from __future__ import annotations

import csv
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .errors import ArtifactError
from .files import atomic_writer

Cell = int | float | str | bool


@dataclass(frozen=True)
class Column:
    """One column: its header ``name``, the Python ``kind`` of its cells, a float format."""

    name: str
    kind: type = float
    fmt: str = ".6g"

    def render(self, value: Any) -> str:
        """The cell text of ``value``."""
        if self.kind is bool:
            return "1" if bool(value) else "0"
        if self.kind is int:
            return str(int(value))
        if self.kind is float:
            return format(float(value), self.fmt)
        return str(value)

    def parse(self, text: str) -> Cell:
        """The value of a cell's ``text`` (inverse of :meth:`render` up to the format)."""
        if self.kind is bool:
            if text not in ("0", "1", "True", "False"):
                raise ValueError(f"not a boolean: {text!r}")
            return text in ("1", "True")
        if self.kind is int:
            return int(text)
        if self.kind is float:
            return float(text)
        return text


def write_table(
    path: str | Path, columns: Sequence[Column], rows: Iterable[Mapping[str, Any]]
) -> Path:
    """Write ``rows`` (one mapping per row, keyed by column name) as CSV, atomically.

    Raises :class:`~gflqr_cas.errors.ArtifactError` when ``path`` cannot be written
    (see :func:`gflqr_cas.files.check_output_path`) and :class:`KeyError` when a row
    lacks a column.
    """
    with atomic_writer(path, "w") as fh:
        w = csv.writer(fh)
        w.writerow([c.name for c in columns])
        for row in rows:
            w.writerow([c.render(row[c.name]) for c in columns])
    return Path(path)


def read_table(path: str | Path, columns: Sequence[Column]) -> list[dict[str, Cell]]:
    """Read a table written by :func:`write_table`; each cell as its column's type.

    Columns of the file that ``columns`` does not name are returned as text. Raises
    :class:`~gflqr_cas.errors.ArtifactError` naming the file (and row and column)
    when it is missing, lacks a column or holds a cell of the wrong type.
    """
    p = Path(path)
    by_name = {c.name: c for c in columns}
    try:
        with p.open(newline="", encoding="utf-8") as fh:
            reader = csv.DictReader(fh)
            header = reader.fieldnames or []
            missing = [name for name in by_name if name not in header]
            if missing:
                raise ArtifactError(f"table '{p}' has no column {', '.join(missing)}")
            out: list[dict[str, Cell]] = []
            for i, raw in enumerate(reader, start=2):
                row: dict[str, Cell] = {}
                for name, text in raw.items():
                    col = by_name.get(name, Column(str(name), str))
                    try:
                        row[str(name)] = col.parse(text if text is not None else "")
                    except ValueError as exc:
                        raise ArtifactError(
                            f"table '{p}', line {i}, column '{name}': {exc}"
                        ) from exc
                out.append(row)
    except OSError as exc:
        raise ArtifactError(f"cannot read table '{p}': {exc.strerror or exc}") from exc
    except (UnicodeDecodeError, csv.Error) as exc:
        raise ArtifactError(f"table '{p}' is not a UTF-8 CSV file: {exc}") from exc
    return out
