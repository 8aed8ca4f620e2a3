"""Training: determinism, resume after a checkpoint, a real signal, and Dask equivalence."""

from __future__ import annotations

import csv
import itertools
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from gflqr_cas.cli import main

SMALL = ["--cases", "3", "--pop-size", "4", "--islands", "2", "--baseline-generations", "3"]


def _history(run_dir: Path) -> list[dict[str, str]]:
    with (run_dir / "history.csv").open() as fh:
        return list(csv.DictReader(fh))


def _train(run_dir: Path, generations: int, *extra: str) -> int:
    return main(
        [
            "train",
            *SMALL,
            "--generations",
            str(generations),
            "--seed",
            "5",
            "--out",
            str(run_dir),
            *extra,
        ]
    )


@pytest.fixture(scope="module")
def straight(tmp_path_factory) -> list[dict[str, str]]:
    run = tmp_path_factory.mktemp("straight")
    assert _train(run, 6) == 0
    assert (run / "best_controller.json").is_file()
    assert (run / "summary.json").is_file()
    return _history(run)


def test_same_seed_same_history(straight, tmp_path) -> None:
    assert _train(tmp_path / "again", 6) == 0
    assert _history(tmp_path / "again") == straight
    assert len(straight) == 7  # generation 0 (initial population) to 6
    best = [float(r["best"]) for r in straight]
    assert all(b2 <= b1 for b1, b2 in itertools.pairwise(best))


def test_three_plus_resume_three_equals_six(straight, tmp_path) -> None:
    run = tmp_path / "split"
    assert _train(run, 3) == 0
    assert len(_history(run)) == 4
    assert main(["train", "--resume", str(run), "--generations", "6"]) == 0
    assert _history(run) == straight


def test_killed_run_resumes(straight, tmp_path) -> None:
    """SIGTERM mid-run leaves a valid checkpoint; resuming completes the same run."""
    run = tmp_path / "killed"
    cmd = [
        sys.executable,
        "-m",
        "gflqr_cas.cli",
        "train",
        *SMALL,
        "--generations",
        "6",
        "--seed",
        "5",
        "--out",
        str(run),
    ]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        if (run / "history.csv").is_file() and len(_history(run)) >= 3:
            break
        time.sleep(0.05)
    else:
        proc.kill()
        pytest.fail("the training run never reached generation 2")
    proc.send_signal(signal.SIGTERM)
    out, _ = proc.communicate(timeout=120)
    assert proc.returncode == 130, out.decode()
    assert b"resume with" in out
    done = len(_history(run)) - 1
    assert done < 6
    assert main(["train", "--resume", str(run)]) == 0
    assert _history(run) == straight


@pytest.mark.skipif(os.environ.get("GFLQR_SKIP_DASK") == "1", reason="disabled by GFLQR_SKIP_DASK")
def test_dask_local_cluster_gives_same_history(straight, tmp_path) -> None:
    from distributed import LocalCluster

    with LocalCluster(
        n_workers=2,
        threads_per_worker=1,
        host="127.0.0.1",
        dashboard_address=None,
        processes=True,
    ) as cluster:
        assert _train(tmp_path / "dask", 6, "--dask", cluster.scheduler_address) == 0
    assert _history(tmp_path / "dask") == straight


def test_bad_train_arguments_give_one_line_errors(tmp_path, capsys) -> None:
    assert main(["train", "--pop-size", "2", "--out", str(tmp_path / "x")]) != 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "pop_size must be at least 4" in err[0]
    assert main(["train", "--resume", str(tmp_path / "nowhere")]) != 0
    assert "not a training run directory" in capsys.readouterr().err


def test_quick_preset_is_the_default() -> None:
    from gflqr_cas.pipeline import resolve_settings
    from gflqr_cas.training import PRESETS

    assert resolve_settings(None, {}, None) == PRESETS["quick"]
    paper = resolve_settings("paper", {}, None)
    assert (paper.pop_size, paper.islands, paper.generations) == (112, 4, 1500)
    assert resolve_settings("paper", {"generations": 10}, None).generations == 10
    assert np.isfinite(PRESETS["quick"].generations)
