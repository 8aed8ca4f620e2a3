"""Shipped files hold no path of the machine they were made on (a user's copy would show it)."""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
# An absolute POSIX path into a typical machine-specific tree, or a Windows drive path.
MACHINE_PATH = re.compile(
    r"(?<![\w.~])(/(?:work|tmp|root|home|Users|var|opt|mnt)/[\w.-]+|[A-Z]:\\\\)"
)


def _shipped_files() -> list[Path]:
    try:
        out = subprocess.run(
            ["git", "ls-files", "models", "docs"],
            cwd=ROOT,
            capture_output=True,
            text=True,
            check=True,
        ).stdout.split()
    except (OSError, subprocess.CalledProcessError):
        # Not a git checkout (an sdist): every file under the two folders.
        return [p for d in ("models", "docs") for p in (ROOT / d).rglob("*") if p.is_file()]
    return [ROOT / f for f in out]


def test_pattern_finds_what_it_should() -> None:
    assert MACHINE_PATH.search('"from": "/work/runs/p_odd/best_controller.json"')
    assert MACHINE_PATH.search("C:\\\\Users\\\\me")
    assert not MACHINE_PATH.search("see docs/report/report.md and models/planar2dof.urdf")


@pytest.mark.parametrize("path", _shipped_files(), ids=lambda p: str(p.relative_to(ROOT)))
def test_no_machine_path(path: Path) -> None:
    data = path.read_bytes()
    if b"\0" in data[:4096]:  # binary (PNG): paths would be in text chunks; skip the pixels
        text = data.decode("latin-1")
    else:
        text = data.decode("utf-8", errors="replace")
    found = MACHINE_PATH.search(text)
    assert found is None, f"{path.relative_to(ROOT)} holds a machine path: {found.group(0)!r}"
