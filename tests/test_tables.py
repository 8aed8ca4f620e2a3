"""The CSV table module: fixed formats on write, types on read, errors naming the file."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest

from gflqr_cas.errors import ArtifactError
from gflqr_cas.tables import Column, read_table, write_table

COLUMNS = (Column("case", int), Column("label", str), Column("J", float, ".4f"), Column("ok", bool))


def test_round_trip_with_fixed_formats(tmp_path: Path) -> None:
    rows = [
        {"case": 0, "label": "(180,0)->(90,45)", "J": 1.23456789, "ok": True},
        {"case": 1, "label": 'a, "quoted" label', "J": 2.0, "ok": False},
    ]
    path = write_table(tmp_path / "t.csv", COLUMNS, rows)
    # An independent reader sees the formatted text, RFC 4180 quoting included.
    with path.open(newline="") as fh:
        raw = list(csv.reader(fh))
    assert raw[0] == ["case", "label", "J", "ok"]
    assert raw[1] == ["0", "(180,0)->(90,45)", "1.2346", "1"]
    assert raw[2] == ["1", 'a, "quoted" label', "2.0000", "0"]
    back = read_table(path, COLUMNS)
    assert back == [
        {"case": 0, "label": "(180,0)->(90,45)", "J": 1.2346, "ok": True},
        {"case": 1, "label": 'a, "quoted" label', "J": 2.0, "ok": False},
    ]


def test_read_errors_name_file_line_and_column(tmp_path: Path) -> None:
    bad = tmp_path / "bad.csv"
    bad.write_text("case,label,J,ok\n0,x,notanumber,1\n")
    with pytest.raises(ArtifactError, match=r"bad.csv', line 2, column 'J'"):
        read_table(bad, COLUMNS)
    with pytest.raises(ArtifactError, match="has no column ok"):
        bad.write_text("case,label,J\n")
        read_table(bad, COLUMNS)
    with pytest.raises(ArtifactError, match="cannot read table"):
        read_table(tmp_path / "missing.csv", COLUMNS)


def test_write_refuses_a_device(tmp_path: Path) -> None:
    with pytest.raises(ArtifactError, match="not a regular file"):
        write_table("/dev/null", COLUMNS, [])
