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
def straight_run(tmp_path_factory) -> Path:
    run = tmp_path_factory.mktemp("straight")
    assert _train(run, 6) == 0
    assert (run / "best_controller.json").is_file()
    assert (run / "summary.json").is_file()
    return run


@pytest.fixture(scope="module")
def straight(straight_run) -> list[dict[str, str]]:
    return _history(straight_run)


def test_same_seed_same_history(straight, tmp_path) -> None:
    assert _train(tmp_path / "again", 6) == 0
    assert _history(tmp_path / "again") == straight
    assert len(straight) == 7  # generation 0 (initial population) to 6
    best = [float(r["best"]) for r in straight]
    assert all(b2 <= b1 for b1, b2 in itertools.pairwise(best))


def test_three_plus_resume_three_equals_six(straight, tmp_path, monkeypatch) -> None:
    run = tmp_path / "split"
    assert _train(run, 3) == 0
    assert len(_history(run)) == 4
    # Resuming scores against the run's own baseline.json, never a recomputed one
    # (the default baseline may have changed since the run started).
    import gflqr_cas.pipeline as pipeline

    def refuse(*args: object, **kwargs: object) -> None:
        raise AssertionError("resume recomputed the baseline")

    monkeypatch.setattr(pipeline, "compute_baseline", refuse)
    assert main(["train", "--resume", str(run), "--generations", "6"]) == 0
    assert _history(run) == straight


def test_killed_run_resumes(straight, tmp_path) -> None:
    """SIGTERM mid-run leaves a valid checkpoint; resuming completes the same run.

    The run is long (40 generations of a few milliseconds each) so that the signal,
    sent once generation 2 is on disk, always lands before the end.
    """
    total = 40
    run = tmp_path / "killed"
    cmd = [
        sys.executable,
        "-m",
        "gflqr_cas.cli",
        "train",
        *SMALL,
        "--generations",
        str(total),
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
        time.sleep(0.01)
    else:
        proc.kill()
        pytest.fail("the training run never reached generation 2")
    proc.send_signal(signal.SIGTERM)
    out, _ = proc.communicate(timeout=120)
    assert proc.returncode == 130, out.decode()
    assert b"resume with" in out
    done = len(_history(run)) - 1
    assert done < total
    assert main(["train", "--resume", str(run)]) == 0
    resumed = _history(run)
    assert len(resumed) == total + 1
    assert _train(tmp_path / "whole", total) == 0
    assert resumed == _history(tmp_path / "whole")
    assert resumed[: len(straight)] == straight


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


def test_default_preset_is_the_default() -> None:
    from gflqr_cas.pipeline import resolve_settings
    from gflqr_cas.training import PRESETS

    assert resolve_settings(None, {}, None) == PRESETS["default"]
    assert resolve_settings("quick", {}, None) == PRESETS["quick"]
    assert PRESETS["paper"].local_every == 0 and not PRESETS["paper"].mirror_cases
    paper = resolve_settings("paper", {}, None)
    assert (paper.pop_size, paper.islands, paper.generations) == (112, 4, 1500)
    assert resolve_settings("paper", {"generations": 10}, None).generations == 10
    assert np.isfinite(PRESETS["quick"].generations)


def test_local_search_finds_a_separable_optimum() -> None:
    """On a separable score the greedy sweep reaches the optimum of every gene."""
    from gflqr_cas.fuzzy import TreeShape, random_genes
    from gflqr_cas.training import local_search

    shape = TreeShape()
    target = random_genes(shape, np.random.default_rng(1))
    start = random_genes(shape, np.random.default_rng(2))
    bounds = shape.param_slices["bounds"]

    def score(genes: np.ndarray) -> np.ndarray:
        d = np.abs(np.atleast_2d(genes) - target).astype(float)
        return d.sum(axis=1)

    genes, best, history = local_search(shape, score, start, sweeps=10)
    assert np.array_equal(genes[: bounds.start], target[: bounds.start])
    assert best <= history[0] and all(b <= a for a, b in itertools.pairwise(history))
    assert best == score(genes)[0]
    again, _, _ = local_search(shape, score, start, sweeps=10)
    assert np.array_equal(again, genes)


def test_polish_command_never_makes_a_controller_worse(straight_run, tmp_path, capsys) -> None:
    import json

    out = tmp_path / "polished.json"
    assert (
        main(
            ["polish", str(straight_run / "best_controller.json"), "-o", str(out), "--sweeps", "1"]
        )
        == 0
    )
    text = capsys.readouterr().out
    before, after = (float(v) for v in text.split("score = ")[1].split(" after")[0].split(" -> "))
    assert after <= before
    data = json.loads(out.read_text())
    assert data["training"]["polish"]["scores"][0] == pytest.approx(before, abs=1e-4)


def test_resume_of_a_run_that_predates_symmetry(tmp_path) -> None:
    """A config.json without 'symmetry' (older runs) resumes as the full-tree run it was."""
    import json

    run, ref = tmp_path / "old", tmp_path / "ref"
    assert _train(ref, 3, "--symmetry", "none") == 0
    assert _train(run, 2, "--symmetry", "none") == 0
    meta = json.loads((run / "config.json").read_text())
    del meta["ga"]["symmetry"]
    (run / "config.json").write_text(json.dumps(meta))
    assert main(["train", "--resume", str(run), "--generations", "3"]) == 0
    assert _history(run) == _history(ref)


def test_mirror_classes_of_the_training_cases() -> None:
    """(0,0)->(a,b) is (180,0)->(180-a,-b) mirrored; with a = 0 also (0,0)->(0,-b)."""
    from gflqr_cas.baseline import Baseline
    from gflqr_cas.scenarios import training_cases
    from gflqr_cas.search import mirror_classes, representatives

    cases = training_cases()
    lead = mirror_classes(cases)
    label = {c.label: c.index for c in cases}
    for c in cases[:44]:
        s, t = np.degrees(c.start), np.degrees(c.target)
        assert (s == 0).all()
        twin = label[f"(180,0)->({180 - t[0]:g},{-t[1] + 0:g})"]
        assert lead[twin] == lead[c.index] == min(lead[twin], c.index)
        if t[0] == 0:
            assert lead[label[f"(0,0)->(0,{-t[1] + 0:g})"]] == lead[c.index]
    rep, column = representatives(lead)
    assert len(rep) == 36 + 4
    assert np.array_equal(rep[column], lead)
    # The shipped baseline (found without any symmetry assumed) agrees within classes.
    import json
    from importlib import resources

    table = json.loads(
        (resources.files("gflqr_cas") / "data" / "baseline_planar2dof.json").read_text()
    )
    cost = np.asarray(Baseline.from_json(table).cost)
    np.testing.assert_allclose(cost, cost[lead], rtol=1e-9)
    assert np.array_equal(mirror_classes(cases, cost), lead)
    broken = cost.copy()
    broken[0] *= 1.1
    alone = mirror_classes(cases, broken)
    assert alone[0] == 0 and (alone == 0).sum() == 1
    assert np.array_equal(alone[lead != 0], lead[lead != 0])


def test_mirror_cases_score_a_symmetric_tree_as_all_cases_do() -> None:
    """Half the runs, the same ratios: a mirror-symmetric tree on one case per pair."""
    from gflqr_cas.baseline import compute_baseline
    from gflqr_cas.dynamics import build_system
    from gflqr_cas.fuzzy import TreeShape
    from gflqr_cas.genome import Genome
    from gflqr_cas.scenarios import training_cases
    from gflqr_cas.training import Evaluator, seed_chromosomes

    system = build_system()
    cases = training_cases()
    base = compute_baseline(system, cases)
    shape = TreeShape()
    genome = Genome(shape, "odd")
    genes = genome.expand(genome.reduce(seed_chromosomes(shape, base, 2)))
    full = Evaluator(system, shape, cases, base)
    half = Evaluator(system, shape, cases, base, engine=full.engine, mirror=True)
    assert len(half.rep) == 40
    got, want = half.ratios(genes), full.ratios(genes)
    # Runs that settle agree to rounding; runs that never settle (ratio > 3 here) run
    # all 599 steps and amplify the rounding of the mirrored start to ~1e-8.
    settled = want < 3.0
    np.testing.assert_allclose(got[settled], want[settled], rtol=1e-12)
    np.testing.assert_allclose(got, want, rtol=1e-6)


def test_memetic_run_resumes_bit_identically(tmp_path) -> None:
    """The local-search step (its trigger and 'polished' marks) survives a checkpoint."""
    toml = tmp_path / "meme.toml"
    toml.write_text("[train]\nlocal_every = 1\nsymmetry = 'odd'\n")
    whole, split = tmp_path / "whole", tmp_path / "split"
    assert _train(whole, 8, "--config", str(toml)) == 0
    assert _train(split, 4, "--config", str(toml)) == 0
    assert main(["train", "--resume", str(split), "--generations", "8"]) == 0
    rows = _history(whole)
    assert rows == _history(split)
    best = [float(r["best"]) for r in rows]
    assert all(b2 <= b1 for b1, b2 in itertools.pairwise(best))
    # Children alone are 2 islands x 3 per generation; the sweeps add to that.
    steps = np.diff([int(r["evaluations"]) for r in rows])
    assert steps.min() >= 6 and steps.max() > 6


def test_coordinate_sweep_takes_first_improvements_in_order() -> None:
    """On a separable score one sweep reaches every gene's optimum; it never worsens."""
    from gflqr_cas.search import coordinate_sweep

    rng = np.random.default_rng(3)
    card = np.array([3, 7, 7, 81, 81])
    is_bound = np.array([False, False, False, True, True])
    target = np.array([2, 0, 6, 40, 12])
    start = np.array([0, 3, 3, 45, 14])

    def score(g: np.ndarray) -> np.ndarray:
        return np.abs(np.atleast_2d(g) - target).sum(axis=1).astype(float)

    genes, s, n_eval = coordinate_sweep(
        score, start, float(score(start)[0]), card, is_bound, rng.permutation(5)
    )
    assert np.array_equal(genes, target) and s == 0.0
    # Consequent genes try every other level, a bound gene its 8 grid steps.
    assert n_eval == 2 + 6 + 6 + 8 + 8


def test_sweeps_polish_the_best_without_changing_the_islands() -> None:
    """With sweeps the islands evolve exactly as without; the run's best is never worse."""
    from gflqr_cas.fuzzy import TreeShape
    from gflqr_cas.genome import Genome
    from gflqr_cas.training import GASettings, GeneticAlgorithm

    shape = TreeShape()
    genome = Genome(shape, "odd")
    target = genome.expand(genome.random(np.random.default_rng(7)))[0]

    def score(full: np.ndarray) -> np.ndarray:
        return np.abs(np.atleast_2d(full) - target).sum(axis=1).astype(float)

    def run(local_every: int) -> object:
        s = GASettings(
            pop_size=6,
            islands=2,
            generations=8,
            symmetry="odd",
            local_every=local_every,
            local_stall=float("inf"),
        )
        ga = GeneticAlgorithm(shape, s, score)
        state = ga.initial_state()
        while state.generation < s.generations:
            state = ga.step(state)
        return state

    plain, swept = run(0), run(2)
    for a, b in zip(plain.islands, swept.islands, strict=True):
        assert np.array_equal(a.genes, b.genes) and np.array_equal(a.scores, b.scores)
    assert swept.evaluations > plain.evaluations
    # Four sweeps of first improvements on a separable score: far below the GA alone.
    assert swept.best_score < plain.best_score
    assert swept.best_score == score(genome.expand(swept.best_genes))[0]
