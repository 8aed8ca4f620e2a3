"""Every shell command in the README's ``sh`` blocks runs as written (a stated subset).

The suite itself runs in the environment the README's test command made (CI runs exactly
that command in a fresh clone), so the commands here run as a new user runs them after
``source .venv/bin/activate``: the environment's ``bin`` first on ``PATH``, in a fresh
working folder that has the repository's ``models/`` beside it, one command after the
other in README order. Commands left out, each
with its reason, are in ``LEFT_OUT``; a README line that is neither run nor left out
fails the test, so a new line cannot slip past unchecked. The README's Python example
is run too.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text(encoding="utf-8")

#: Commands not run here, by a prefix of the command, with the reason.
LEFT_OUT: dict[str, str] = {
    "python3 -m venv .venv && .venv/bin/pip install -q -e . && .venv/bin/gflqr-cas train": (
        "the main job (about 10 minutes of training); its install half is the test "
        "command's, and `train` itself is run below with --generations 2"
    ),
    "python3 -m venv .venv && .venv/bin/pip install -q -e '.[test]'": (
        "the test command: it made the environment this suite runs in"
    ),
    "gflqr-cas train --preset paper": "about an hour of training",
    "gflqr-cas robustness models/gflqr_planar2dof.json --preset paper": (
        "the paper-size study: two million runs"
    ),
    "python benchmarks/": "benchmarks take minutes each and are run by hand",
    "source .venv/bin/activate": "this suite's environment is already first on PATH",
    "gflqr-cas train --config models/planar3dof.toml": (
        "the shipped 3-joint controller's training (its [train] budget, about 30 minutes)"
    ),
    "gflqr-cas robustness models/gflqr_planar3dof.json": (
        "the 3-joint robustness study (minutes of 3-joint runs)"
    ),
    "gflqr-cas report models --controller models/gflqr_planar3dof.json": (
        "needs the 3-joint study above"
    ),
    "gflqr-cas simulate --config models/ur5.toml": (
        "compiles the UR5's static-LQR C once (7 MB, about 1.5 minutes on a free core)"
    ),
    "gflqr-cas export-fmu models/gflqr_ur5.json": (
        "compiles the UR5's GF-LQR controller FMU (tens of minutes on a loaded machine)"
    ),
    "gflqr-cas train --config models/ur5.toml": (
        "compiles the UR5's GF-LQR C once (18.5 MB, about 20 minutes) before training"
    ),
}

#: Commands whose documented exit status is not 0 (the README says why).
EXPECTED_EXIT: dict[str, int] = {
    "gflqr-cas verify models/gflqr_planar2dof.json": 1,  # an enforced check fails
}

#: Extra commands standing in for left-out ones (shortened forms).
STAND_INS = [
    "gflqr-cas train --generations 2 --pop-size 8 --islands 2 --cma-evaluations 200 "
    "--out runs/readme"
]


def _blocks(lang: str) -> list[str]:
    return re.findall(rf"```{lang}\n(.*?)```", README, flags=re.S)


def readme_commands() -> list[str]:
    """The README's shell commands, one per logical line (continuations joined)."""
    out: list[str] = []
    for block in _blocks("sh"):
        text = block.replace("\\\n", " ")
        for line in text.splitlines():
            line = line.split("  #", 1)[0].strip()
            if line and not line.startswith("#"):
                out.append(line)
    return out


def _left_out(cmd: str) -> str | None:
    return next((why for pre, why in LEFT_OUT.items() if cmd.startswith(pre)), None)


def _env(work: Path) -> dict[str, str]:
    env = dict(os.environ)
    env["PATH"] = f"{Path(sys.executable).parent}{os.pathsep}{env.get('PATH', '')}"
    env["MPLBACKEND"] = "Agg"
    return env


@pytest.fixture(scope="module")
def work(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One working folder for all commands, run in README order: as in one user's shell,
    a later command may use what an earlier one wrote (an FMU, a study)."""
    path = tmp_path_factory.mktemp("readme")
    (path / "models").symlink_to(ROOT / "models")
    return path


def test_readme_has_commands() -> None:
    cmds = readme_commands()
    assert len(cmds) >= 8, cmds
    assert sum(_left_out(c) is None for c in cmds) >= 5


@pytest.mark.parametrize(
    "cmd", [c for c in readme_commands() if _left_out(c) is None] + STAND_INS
)
def test_readme_command_runs(cmd: str, work: Path) -> None:
    proc = subprocess.run(
        ["bash", "-c", "set -eo pipefail; " + cmd],
        cwd=work,
        env=_env(work),
        capture_output=True,
        text=True,
        timeout=600,
    )
    want = next((code for pre, code in EXPECTED_EXIT.items() if cmd.startswith(pre)), 0)
    assert proc.returncode == want, f"{cmd}\n{proc.stdout[-2000:]}\n{proc.stderr[-2000:]}"
    assert "Traceback" not in proc.stderr


def test_readme_python_example_runs(work: Path) -> None:
    blocks = _blocks("python")
    assert blocks, "the README has no Python example"
    proc = subprocess.run(
        [sys.executable, "-c", blocks[0]],
        cwd=work,
        env=_env(work),
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    assert len(blocks[0].strip().splitlines()) <= 15
