"""The command line as a user runs it: output format, plots, and one-line errors."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from gflqr_cas.cli import main

SIM = ["simulate", "--start", "180,0", "--target", "90,45", "--q", "100,100,1,1"]


def test_simulate_prints_name_value_lines(capsys) -> None:
    assert main(SIM) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    values = dict(line.split(" = ", 1) for line in lines)
    assert {"Ts", "IAC1", "IAC2", "J", "success"} <= values.keys()
    assert values["success"] == "True"
    # Values carry their units: seconds for Ts and J, N·m·s for the IACs.
    assert values["Ts"].endswith(" s") and values["IAC1"].endswith(" N·m·s")
    ts, iac1, iac2, j = (float(values[k].split()[0]) for k in ("Ts", "IAC1", "IAC2", "J"))
    assert j == pytest.approx(ts + iac1 / 400 + iac2 / 150, rel=1e-5)


def test_simulate_json_and_plot(capsys, tmp_path: Path) -> None:
    png = tmp_path / "run.png"
    assert main([*SIM, "--json", "--plot", str(png)]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["success"] is True and data["steps"] > 0
    assert data["units"]["IAC1"] == "N·m·s"
    assert png.stat().st_size > 20_000


@pytest.mark.parametrize(
    ("args", "match"),
    [
        (["simulate", "--start", "180", "--target", "9,4", "--q", "1,1,1,1"], "--start must be 2"),
        (["simulate", "--start", "a,b", "--target", "9,4", "--q", "1,1,1,1"], "--start must be 2"),
        (["simulate", "--start", "0,0", "--target", "9,4", "--q", "1,1,1"], "--q must be 4"),
        (
            ["simulate", "--start", "0,0", "--target", "9,4", "--q", "1,-1,1,1"],
            "finite and positive",
        ),
        ([*SIM, "--urdf", "/no/such.urdf"], "does not exist"),
        (["simulate", "--start", "0,0"], "Missing option"),
        (["nosuchcommand"], "No such command"),
    ],
)
def test_bad_arguments_give_one_line_error(args, match, capsys) -> None:
    assert main(args) != 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert match in err[0]
    assert err[0].startswith("gflqr-cas: error:")


def test_broken_urdf_through_console_script(tmp_path: Path) -> None:
    bad = tmp_path / "bad.urdf"
    bad.write_text("<robot name='x'><link name='a'>")
    proc = subprocess.run(
        [sys.executable, "-m", "gflqr_cas.cli", *SIM, "--urdf", str(bad)],
        capture_output=True,
        text=True,
    )
    assert proc.returncode != 0
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "not well-formed XML" in lines[0], proc.stderr
