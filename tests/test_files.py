"""The safe-output layer: atomic replace, no writes through links or over non-files, locks."""

from __future__ import annotations

import os
import stat
import subprocess
import sys
from pathlib import Path

import pytest

from gflqr_cas.errors import ArtifactError
from gflqr_cas.files import (
    LOCK_NAME,
    DirectoryLock,
    atomic_write_json,
    atomic_write_text,
    atomic_writer,
    check_output_path,
)


def test_atomic_write_replaces_and_leaves_no_temporary(tmp_path: Path) -> None:
    target = tmp_path / "out.json"
    target.write_text("old")
    atomic_write_json(target, {"a": 1})
    assert target.read_text() == '{\n "a": 1\n}\n'
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.json"]
    mode = stat.S_IMODE(target.stat().st_mode)
    assert mode == 0o666 & ~_umask()


def _umask() -> int:
    old = os.umask(0o022)
    os.umask(old)
    return old


def test_failed_write_keeps_the_old_file(tmp_path: Path) -> None:
    target = tmp_path / "out.txt"
    target.write_text("old")
    with pytest.raises(RuntimeError, match="boom"), atomic_writer(target, "w") as fh:
        fh.write("half")
        raise RuntimeError("boom")
    assert target.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.txt"]


def test_symlink_target_is_refused_and_its_file_untouched(tmp_path: Path) -> None:
    victim = tmp_path / "victim.txt"
    victim.write_text("precious")
    link = tmp_path / "out.txt"
    link.symlink_to(victim)
    with pytest.raises(ArtifactError, match="symbolic link"):
        atomic_write_text(link, "x")
    assert victim.read_text() == "precious"
    assert link.is_symlink()


def test_planted_link_at_the_old_temporary_name_is_not_followed(tmp_path: Path) -> None:
    victim = tmp_path / "victim.txt"
    victim.write_text("precious")
    (tmp_path / "config.json.tmp").symlink_to(victim)
    atomic_write_text(tmp_path / "config.json", "{}")
    assert victim.read_text() == "precious"
    assert (tmp_path / "config.json").read_text() == "{}"


@pytest.mark.parametrize("kind", ["dir", "fifo", "devnull"])
def test_non_regular_targets_are_refused(tmp_path: Path, kind: str) -> None:
    if kind == "dir":
        target = tmp_path / "d"
        target.mkdir()
    elif kind == "fifo":
        target = tmp_path / "p"
        os.mkfifo(target)
    else:
        target = Path("/dev/null")
    before = os.lstat(target).st_mode
    with pytest.raises(ArtifactError, match=r"not a regular file|names a folder"):
        atomic_write_text(target, "x")
    assert os.lstat(target).st_mode == before
    if kind == "devnull":
        assert stat.S_ISCHR(os.lstat("/dev/null").st_mode)
        assert not Path("/dev/null.tmp").exists()


def test_missing_folder_is_named(tmp_path: Path) -> None:
    with pytest.raises(ArtifactError, match="does not exist"):
        check_output_path(tmp_path / "no" / "such.txt")


def test_json_refuses_nan(tmp_path: Path) -> None:
    with pytest.raises(ArtifactError, match=r"out\.json"):
        atomic_write_json(tmp_path / "out.json", {"x": float("nan")})
    assert not (tmp_path / "out.json").exists()


def test_directory_lock_excludes_another_process(tmp_path: Path) -> None:
    code = (
        "import sys\n"
        "from gflqr_cas.files import DirectoryLock\n"
        "from gflqr_cas.errors import ArtifactError\n"
        "try:\n"
        "    DirectoryLock(sys.argv[1]).acquire()\n"
        "except ArtifactError as e:\n"
        "    print(e); sys.exit(3)\n"
    )
    with DirectoryLock(tmp_path):
        proc = subprocess.run(
            [sys.executable, "-c", code, str(tmp_path)], capture_output=True, text=True
        )
        assert proc.returncode == 3, proc.stderr
        assert "in use by another gflqr-cas process" in proc.stdout
    # Released: another process gets it now.
    proc = subprocess.run(
        [sys.executable, "-c", code, str(tmp_path)], capture_output=True, text=True
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr


def test_lock_file_planted_as_link_is_refused(tmp_path: Path) -> None:
    victim = tmp_path / "victim"
    victim.write_text("precious")
    run = tmp_path / "run"
    run.mkdir()
    (run / LOCK_NAME).symlink_to(victim)
    with pytest.raises(ArtifactError, match="symbolic link"):
        DirectoryLock(run).acquire()
    assert victim.read_text() == "precious"
