"""Training: determinism, resume after a checkpoint, a real signal, and Dask equivalence."""

from __future__ import annotations

import csv
import dataclasses
import itertools
import json
import os
import re
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from gflqr_cas.cli import main

# The GA alone (--cma-evaluations 0): these tests are about the GA and its run files.
SMALL = ["--cases", "3", "--pop-size", "4", "--islands", "2", "--baseline-generations", "3"]
SMALL += ["--cma-evaluations", "0"]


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
    import gflqr_cas.baseline as baseline

    def refuse(*args: object, **kwargs: object) -> None:
        raise AssertionError("resume recomputed the baseline")

    monkeypatch.setattr(baseline, "compute_baseline", refuse)
    assert main(["train", "--resume", str(run), "--generations", "6"]) == 0
    assert _history(run) == straight


# Runs `gflqr-cas train` with the checkpoint writer wrapped: once generation K is on
# disk it prints READY and sleeps, so the test's SIGTERM lands at a known generation
# instead of racing a fast run.
_PAUSED_TRAIN = """
import sys, time
import gflqr_cas.training as training
from gflqr_cas.cli import main
K = int(sys.argv[1])
original = training.save_checkpoint
def save(state, run_dir, settings=None):
    original(state, run_dir, settings)
    if state.generation == K:
        print("\\nREADY", flush=True)
        time.sleep(300)
training.save_checkpoint = save
sys.exit(main(sys.argv[2:]))
"""


def test_killed_run_resumes(straight, tmp_path) -> None:
    """SIGTERM mid-run leaves a valid checkpoint; resuming completes the same run."""
    total, at = 12, 4
    run = tmp_path / "killed"
    cmd = [
        sys.executable,
        "-c",
        _PAUSED_TRAIN,
        str(at),
        "train",
        *SMALL,
        "--generations",
        str(total),
        "--seed",
        "5",
        "--out",
        str(run),
    ]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    assert proc.stdout is not None
    seen = []
    for line in proc.stdout:
        seen.append(line)
        if line.rstrip().endswith("READY"):  # after a progress bar's carriage return
            break
    else:
        proc.wait(timeout=60)
        pytest.fail(f"the run never reached generation {at}:\n{''.join(seen)}")
    proc.send_signal(signal.SIGTERM)
    out, _ = proc.communicate(timeout=120)
    assert proc.returncode == 130, "".join(seen) + out
    assert "resume with" in out
    assert f"interrupted at generation {at}/{total}" in out
    assert len(_history(run)) - 1 == at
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


@pytest.mark.skipif(os.environ.get("GFLQR_SKIP_DASK") == "1", reason="disabled by GFLQR_SKIP_DASK")
def test_dask_map_sends_a_repeated_argument_once() -> None:
    """The engine of every task goes to the workers once, not with each task of each map."""
    from distributed import LocalCluster

    from gflqr_cas.distributed import dask_map

    big = np.arange(200_000.0)  # stands in for an engine: one object, every task
    with LocalCluster(
        n_workers=1, threads_per_worker=2, processes=False, dashboard_address=None
    ) as cluster:
        fmap, client = dask_map(cluster.scheduler_address)
        calls: list[int] = []
        scatter = client.scatter

        def counted(*args, **kwargs):
            calls.append(1)
            return scatter(*args, **kwargs)

        client.scatter = counted
        try:
            for _ in range(3):
                got = fmap(_weighted_sum, [big] * 4, [1.0, 2.0, 3.0, 4.0])
                assert got == [w * float(big.sum()) for w in (1.0, 2.0, 3.0, 4.0)]
            # A one-off argument list of distinct objects is not scattered.
            assert fmap(_weighted_sum, [big, big.copy()], [1.0, 1.0])[1] == float(big.sum())
        finally:
            client.close()
    assert len(calls) == 1


def _weighted_sum(values: np.ndarray, weight: float) -> float:
    return weight * float(values.sum())


def test_bad_train_arguments_give_one_line_errors(tmp_path, capsys) -> None:
    assert main(["train", "--pop-size", "2", "--out", str(tmp_path / "x")]) != 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "pop_size must be at least 4" in err[0]
    assert main(["train", "--resume", str(tmp_path / "nowhere")]) != 0
    assert "not a training run directory" in capsys.readouterr().err


def test_default_preset_is_the_default() -> None:
    from gflqr_cas.jobs.presets import DEFAULT_PRESET, PRESETS
    from gflqr_cas.jobs.train import resolve_settings
    from gflqr_cas.training import GASettings

    assert DEFAULT_PRESET == "default"
    assert resolve_settings(None, {}, None) == GASettings(**PRESETS["default"])
    assert resolve_settings("quick", {}, None) == GASettings(**PRESETS["quick"])
    paper = GASettings(**PRESETS["paper"])
    assert paper.local_every == 0 and not paper.mirror_cases
    paper = resolve_settings("paper", {}, None)
    assert (paper.pop_size, paper.islands, paper.generations) == (112, 4, 1500)
    assert resolve_settings("paper", {"generations": 10}, None).generations == 10
    assert resolve_settings("quick", {"symmetry": "none"}, None).symmetry == "none"


def test_local_search_finds_a_separable_optimum() -> None:
    """On a separable score the greedy sweep reaches the optimum of every gene."""
    from gflqr_cas.fuzzy import TreeShape
    from gflqr_cas.genome import random_genes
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


def test_local_search_in_a_mirror_symmetric_space_stays_in_it() -> None:
    """``symmetry='odd'`` moves only the odd genome's genes: the result is odd-symmetric,
    each searched consequent gene at its own optimum (the score stays separable in
    them); a start outside the space is refused."""
    from gflqr_cas.fuzzy import TreeShape
    from gflqr_cas.genome import Genome, random_genes
    from gflqr_cas.training import local_search

    shape = TreeShape()
    genome = Genome(shape, "odd")
    target = random_genes(shape, np.random.default_rng(1))
    start = genome.expand(genome.random(np.random.default_rng(2)))[0]
    calls: list[np.ndarray] = []

    def score(genes: np.ndarray) -> np.ndarray:
        g = np.atleast_2d(genes)
        calls.append(g)
        return np.abs(g - target).astype(float).sum(axis=1)

    genes, best, history = local_search(shape, score, start, sweeps=10, symmetry="odd")
    assert genome.holds(genes) and all(genome.holds(c) for c in calls)
    assert best == score(genes)[0] and all(b <= a for a, b in itertools.pairwise(history))
    # No single move of a searched consequent gene lowers the score any more.
    card, bound = genome.gene_cardinality, genome.is_bound
    reduced = genome.reduce(genes)[0]
    for k in np.flatnonzero(~bound):
        trial = np.repeat(reduced[None], card[k], axis=0)
        trial[:, k] = np.arange(card[k])
        assert score(genome.expand(trial)).min() == best
    with pytest.raises(ValueError, match="not odd-symmetric"):
        local_search(shape, score, random_genes(shape, np.random.default_rng(3)), symmetry="odd")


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


def test_polish_within_the_odd_genome_keeps_the_tree_mirror_symmetric(
    straight_run, tmp_path, capsys
) -> None:
    """``--symmetry odd``: the polished tree is still odd-symmetric, its file score is
    the nominal all-case score, and a tree outside that space is refused by name
    before any work."""
    import json

    from gflqr_cas.artifacts import load_controller
    from gflqr_cas.baseline import compute_baseline
    from gflqr_cas.dynamics import build_system
    from gflqr_cas.genome import Genome
    from gflqr_cas.scenarios import training_cases
    from gflqr_cas.training import Evaluator

    src = straight_run / "best_controller.json"
    ctrl = load_controller(src)
    genome = Genome(ctrl.shape, "odd")
    assert genome.holds(ctrl.genes)
    out = tmp_path / "odd.json"
    assert main(["polish", str(src), "-o", str(out), "--sweeps", "1", "--symmetry", "odd"]) == 0
    polished = load_controller(out)
    assert genome.holds(polished.genes)
    record = json.loads(out.read_text())["training"]["polish"]
    assert record["symmetry"] == "odd"
    from gflqr_cas.jobs.report import _polish_sentence

    assert "1 sweeps within the odd-symmetric genes" in _polish_sentence(record)
    cases = training_cases()[: ctrl.training["n_cases"]]
    system = build_system(ctrl.config)
    nominal = Evaluator(system, ctrl.shape, cases, compute_baseline(system, cases))
    assert polished.training["score"] == float(nominal(polished.genes[None, :])[0])
    assert polished.training["score"] <= float(nominal(ctrl.genes[None, :])[0])
    capsys.readouterr()
    other = Path(__file__).parents[1] / "models" / "gflqr_planar2dof_hold_delay1.json"
    assert not genome.holds(load_controller(other).genes)
    refused = tmp_path / "refused.json"
    assert main(["polish", str(other), "-o", str(refused), "--symmetry", "odd"]) != 0
    err = capsys.readouterr().err
    assert "gflqr_planar2dof_hold_delay1.json is not odd-symmetric" in err and not refused.exists()


def test_polish_on_scaled_arms_scores_them_and_keeps_the_nominal_score(
    straight_run, tmp_path, capsys
) -> None:
    """``--plant``: the objective adds the cases on the scaled arm, run by the engine with
    those factors; with unit factors it is the plain polish exactly; the file's score
    is the nominal one; a wrong vector is refused by name."""
    import json

    from gflqr_cas.artifacts import load_controller
    from gflqr_cas.baseline import compute_baseline
    from gflqr_cas.scenarios import case_arrays, training_cases
    from gflqr_cas.training import Evaluator

    src = straight_run / "best_controller.json"
    ctrl = load_controller(src)
    from gflqr_cas.dynamics import build_system

    system = build_system(ctrl.config)
    cases = training_cases()[: ctrl.training["n_cases"]]
    base = compute_baseline(system, cases)
    light = np.array([0.9, 0.9, 0.9, 0.9])
    nominal = Evaluator(system, ctrl.shape, cases, base)
    both = Evaluator(
        system,
        ctrl.shape,
        cases,
        None,
        conditions=[(nominal.engine, base)] * 2,
        plants=[np.ones(4), light],
    )
    x0, xs = case_arrays(cases)
    on_light = nominal.engine.run(x0, xs, ctrl.vector, light).cost / base.cost
    got = both.condition_ratios(ctrl.genes[None, :])
    np.testing.assert_array_equal(got[1][0], on_light)
    np.testing.assert_array_equal(got[0][0], nominal.ratios(ctrl.genes[None, :])[0])

    plain, unit = tmp_path / "plain.json", tmp_path / "unit.json"
    assert main(["polish", str(src), "-o", str(plain), "--sweeps", "1"]) == 0
    assert main(["polish", str(src), "-o", str(unit), "--sweeps", "1", "--plant", "1,1,1,1"]) == 0
    a, b = (json.loads(p.read_text()) for p in (plain, unit))
    assert a["chromosome"] == b["chromosome"] and b["training"]["polish"]["plants"] == [[1.0] * 4]
    lit = tmp_path / "light.json"
    capsys.readouterr()
    assert (
        main(["polish", str(src), "-o", str(lit), "--sweeps", "1", "--plant", "0.9,0.9,0.9,0.9"])
        == 0
    )
    out = capsys.readouterr().out
    polished = load_controller(lit)
    score = float(nominal(polished.genes[None, :])[0])
    assert polished.training["score"] == score
    assert f"-> {score:.4f}" in out
    # A polish of a polished tree keeps the earlier record, and the report says both.
    again = tmp_path / "again.json"
    assert main(["polish", str(lit), "-o", str(again), "--sweeps", "1"]) == 0
    record = json.loads(again.read_text())["training"]["polish"]
    assert "plants" not in record and record["previous"]["plants"] == [[0.9] * 4]
    from gflqr_cas.jobs.report import _polish_sentence

    said = _polish_sentence(record)
    assert said.count("`gflqr-cas polish`") == 2 and "(0.9, 0.9, 0.9, 0.9)" in said
    assert _polish_sentence(None) == ""
    for bad in ("0.9,0.9,0.9", "0.9,0.9,0.9,-1", "a,b,c,d"):
        assert main(["polish", str(src), "-o", str(tmp_path / "x.json"), "--plant", bad]) == 1
        assert "--plant takes 4 positive factors" in capsys.readouterr().err
    assert not (tmp_path / "x.json").exists()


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


# -- checkpoint format and run directories ------------------------------------------


def _toy_ga(islands: int = 2, pop: int = 6):
    """A GA on a cheap separable score (no engine): enough to exercise every state field."""
    from gflqr_cas.fuzzy import TreeShape
    from gflqr_cas.training import GASettings, GeneticAlgorithm

    shape = TreeShape()

    def score(genes: np.ndarray) -> np.ndarray:
        return np.abs(np.atleast_2d(genes) - 1).sum(axis=1).astype(float) + 1.0

    settings = GASettings(pop_size=pop, islands=islands, generations=10, seed=3, symmetry="odd")
    return GeneticAlgorithm(shape, settings, score), settings


def _states_equal(a, b) -> None:
    import dataclasses

    for f in dataclasses.fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if f.name == "history":
            continue
        if f.name == "islands":
            for ia, ib in zip(x, y, strict=True):
                _states_equal(ia, ib)
        elif isinstance(x, np.ndarray):
            assert x.dtype == y.dtype and np.array_equal(x, y), f.name
        else:
            assert x == y, f.name


def _start(tmp_path: Path, steps: int = 3):
    from gflqr_cas.training import append_history, save_checkpoint, write_history

    ga, _ = _toy_ga()
    state = ga.initial_state()
    write_history(state, tmp_path)
    for _ in range(steps):
        state = ga.step(state)
        append_history(state, tmp_path)
    save_checkpoint(state, tmp_path, {"run": "toy"})
    return ga, state


def test_checkpoint_round_trip_continues_bit_identically(tmp_path) -> None:
    from gflqr_cas.training import load_checkpoint

    ga, state = _start(tmp_path)
    loaded = load_checkpoint(tmp_path, {"run": "toy"}, shape=(2, 6, ga.n_genes))
    _states_equal(state, loaded)
    assert [r["generation"] for r in loaded.history] == [0.0, 1.0, 2.0, 3.0]
    # Both go on identically (the RNG states, rates and adaptation all came back).
    for _ in range(3):
        state, loaded = ga.step(state), ga.step(loaded)
    _states_equal(state, loaded)
    # Nothing in the file can run code: no pickle in any member.
    import zipfile

    with zipfile.ZipFile(tmp_path / "checkpoint.npz") as zf:
        names = zf.namelist()
        assert "state.json" in names and all(n.endswith(".npy") or n == "state.json" for n in names)
        meta = json.loads(zf.read("state.json"))
    assert meta["settings"] == {"run": "toy"} and len(meta["sha256"]) == 64
    assert "history" not in meta["fields"]


def test_checkpoint_refuses_other_settings_shapes_and_edits(tmp_path) -> None:
    from gflqr_cas import checkpoint
    from gflqr_cas.errors import ArtifactError
    from gflqr_cas.training import load_checkpoint

    ga, state = _start(tmp_path)
    with pytest.raises(ArtifactError, match=r"other settings: run \(checkpoint: 'toy', run: 'x'\)"):
        load_checkpoint(tmp_path, {"run": "x"})
    with pytest.raises(ArtifactError, match="islands = 2; the run has 4"):
        load_checkpoint(tmp_path, shape=(4, 6, ga.n_genes))
    with pytest.raises(ArtifactError, match="pop_size = 6; the run has 8"):
        load_checkpoint(tmp_path, shape=(2, 8, ga.n_genes))
    # Edited JSON without a new checksum.
    path = tmp_path / "checkpoint.npz"
    import zipfile

    with zipfile.ZipFile(path) as zf:
        members = {n: zf.read(n) for n in zf.namelist()}
    meta = json.loads(members["state.json"])
    meta["fields"]["generation"] = 1
    members["state.json"] = json.dumps(meta).encode()
    with zipfile.ZipFile(path, "w") as zf:
        for n, data in members.items():
            zf.writestr(n, data)
    with pytest.raises(ArtifactError, match="SHA-256"):
        load_checkpoint(tmp_path)
    # A consistent checksum but genes out of range.
    state.islands[0].genes[0, 0] = 10_000
    checkpoint.save(path, state, {"run": "toy"}, exclude=frozenset({"history"}))
    with pytest.raises(ArtifactError, match="genes out of range"):
        load_checkpoint(tmp_path, cardinality=ga.card)
    # A start chromosome (train --start-from) that cannot be one of the run's.
    state.islands[0].genes[0, 0] = 0
    state.start_genes = np.full(ga.n_genes + 1, 0, dtype=np.int64)
    checkpoint.save(path, state, {"run": "toy"}, exclude=frozenset({"history"}))
    with pytest.raises(ArtifactError, match="start chromosome"):
        load_checkpoint(tmp_path, cardinality=ga.card)
    path.write_bytes(b"PK\x03\x04 not really")
    with pytest.raises(ArtifactError, match="damaged"):
        load_checkpoint(tmp_path)


def test_history_is_appended_and_truncated_to_the_checkpoint(tmp_path) -> None:
    from gflqr_cas.errors import ArtifactError
    from gflqr_cas.training import append_history, load_checkpoint, write_history

    ga, state = _start(tmp_path)
    hist = tmp_path / "history.csv"
    size = hist.stat().st_size
    # A kill after the append but before the checkpoint: one row past it, and a
    # half-written line after that.
    nxt = ga.step(state)
    append_history(nxt, tmp_path)
    assert hist.stat().st_size > size
    with hist.open("a") as fh:
        fh.write("5,1.0,")
    loaded = load_checkpoint(tmp_path)
    assert loaded.generation == 3 and len(loaded.history) == 4
    write_history(loaded, tmp_path)  # what a resume does: drop the rows past it
    assert len(_history(tmp_path)) == 4
    # Two rows past the checkpoint: it was replaced by an older one.
    nxt = ga.step(loaded)
    append_history(nxt, tmp_path)
    append_history(ga.step(nxt), tmp_path)
    with pytest.raises(ArtifactError, match="older than its run"):
        load_checkpoint(tmp_path)


def test_resume_run_refuses_changes_and_names_them(straight_run, tmp_path) -> None:
    import shutil

    from gflqr_cas.config import Config, PlantConfig
    from gflqr_cas.errors import ArtifactError, ConfigError
    from gflqr_cas.rundir import create_run, resume_run

    run = tmp_path / "run"
    shutil.copytree(straight_run, run)
    before = (run / "config.json").read_bytes()
    cases = [
        ({"seed": 3}, "seed 5 (asked: 3)"),
        ({"islands": 3}, "islands 2 (asked: 3)"),
        ({"symmetry": "none"}, "symmetry"),
        ({"preset": "paper"}, "preset"),
        ({"n_cases": 5}, "n_cases 3 (asked: 5)"),
        ({"baseline_generations": 9}, "baseline_generations 3 (asked: 9)"),
        ({"plant.tau_max": (5.0, 5.0)}, "[plant] tau_max None (asked: (5.0, 5.0))"),
        ({"plant.gravity": (0.0, -9.81, 0.0)}, "[plant] gravity"),
        ({"generations": 4}, "already at generation 6; --generations 4 is below it"),
    ]
    for requested, message in cases:
        with pytest.raises(ConfigError, match=re.escape(message)):
            resume_run(run, requested=requested)
    other = Config(plant=PlantConfig(gravity=(0.0, 0.0, -1.0)))
    with pytest.raises(
        ConfigError, match=re.escape("[plant] gravity (0.0, 0.0, 0.0) (asked: (0.0, 0.0, -1.0))")
    ):
        resume_run(run, config=other)
    assert (run / "config.json").read_bytes() == before
    with resume_run(run, requested={"generations": 8, "seed": 5}) as opened:
        assert opened.generation == 6 and opened.settings.generations == 8
        assert opened.n_cases == 3 and opened.baseline_generations == 3
        assert opened.baseline() is not None
        # The lock: no second holder while it is open.
        with pytest.raises(ArtifactError, match="in use by another gflqr-cas process"):
            resume_run(run)
    assert json.loads((run / "config.json").read_text())["ga"]["generations"] == 8
    with pytest.raises(ConfigError, match="already holds a run"):
        create_run(run, settings=opened.settings, config=opened.config)
    (tmp_path / "file").write_text("x")
    with pytest.raises(ArtifactError, match="exists and is not a folder"):
        create_run(tmp_path / "file", settings=opened.settings, config=opened.config)
    with create_run(
        tmp_path / "new" / "run", settings=opened.settings, config=opened.config
    ) as new:
        assert json.loads((new.path / "config.json").read_text())["ga"]["seed"] == 5


@dataclasses.dataclass
class _NewSearchState:
    """A state another search might add: Python random's state, arrays, non-finite floats."""

    py_random: tuple[int, tuple[int, ...], float | None]
    sigma: np.ndarray
    rows: list[np.ndarray]
    ref: float = float("inf")


def test_checkpoint_codec_is_generic_over_fields(tmp_path) -> None:
    import random

    from gflqr_cas import checkpoint

    rng = random.Random(11)
    rng.random()
    state = _NewSearchState(rng.getstate(), np.eye(3, dtype=np.float32), [np.arange(4)] * 2)
    checkpoint.save(tmp_path / "c.npz", state, {"k": 1})
    back, meta = checkpoint.load(tmp_path / "c.npz", _NewSearchState, {"k": 1})
    again = random.Random()
    again.setstate(back.py_random)
    assert [again.random() for _ in range(3)] == [rng.random() for _ in range(3)]
    assert back.sigma.dtype == np.float32 and np.array_equal(back.sigma, state.sigma)
    assert [r.tolist() for r in back.rows] == [[0, 1, 2, 3]] * 2
    assert back.ref == float("inf") and meta["type"] == "_NewSearchState"


# Like _PAUSED_TRAIN, but it pauses between the two writes of generation K: the
# history row is appended, the checkpoint is still generation K - 1.
_PAUSED_BETWEEN_WRITES = """
import sys, time
import gflqr_cas.training as training
from gflqr_cas.cli import main
K = int(sys.argv[1])
original = training.append_history
def append(state, run_dir):
    path = original(state, run_dir)
    if state.generation == K:
        print("\\nREADY", flush=True)
        time.sleep(300)
    return path
training.append_history = append
sys.exit(main(sys.argv[2:]))
"""


def test_kill_9_between_history_and_checkpoint_resumes_identically(straight, tmp_path) -> None:
    """SIGKILL after the history row of generation 3 but before its checkpoint."""
    run = tmp_path / "kill9"
    cmd = [sys.executable, "-c", _PAUSED_BETWEEN_WRITES, "3", "train", *SMALL]
    cmd += ["--generations", "6", "--seed", "5", "--out", str(run)]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    assert proc.stdout is not None
    for line in proc.stdout:
        if line.rstrip().endswith("READY"):
            break
    else:
        proc.wait(timeout=60)
        pytest.fail("the run never reached generation 3")
    proc.kill()
    proc.communicate(timeout=60)
    from gflqr_cas import checkpoint

    assert [r["generation"] for r in _history(run)] == ["0", "1", "2", "3"]
    assert checkpoint.read(run / "checkpoint.npz")[0]["fields"]["generation"] == 2
    assert main(["train", "--resume", str(run)]) == 0
    assert _history(run) == straight


def test_run_directory_refuses_planted_links(tmp_path) -> None:
    from gflqr_cas.config import Config
    from gflqr_cas.errors import ArtifactError
    from gflqr_cas.rundir import create_run
    from gflqr_cas.training import GASettings

    victim = tmp_path / "victim.txt"
    victim.write_text("keep")
    run = tmp_path / "run"
    run.mkdir()
    (run / "config.json").symlink_to(victim)
    with pytest.raises(ArtifactError, match="symbolic link"):
        create_run(run, settings=GASettings(), config=Config())
    assert victim.read_text() == "keep"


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


def test_engine_pieces_are_balanced_and_do_not_change_scores() -> None:
    """Equal pieces, several per thread; the scores of one thread and of two alike."""
    from gflqr_cas.baseline import compute_baseline
    from gflqr_cas.dynamics import build_system
    from gflqr_cas.fitness import PIECES_PER_THREAD
    from gflqr_cas.fuzzy import TreeShape
    from gflqr_cas.loop import ClosedLoop
    from gflqr_cas.scenarios import training_cases
    from gflqr_cas.training import Evaluator, seed_chromosomes

    system = build_system()
    cases = training_cases()[::11]
    base = compute_baseline(system, cases)
    shape = TreeShape()
    loop = ClosedLoop.gflqr(system, shape)
    two = Evaluator(system, shape, cases, base, engine=loop.engine(threads=2), chunk=1024)
    for n_runs in (1, 7, 40, 1440, 2880, 20_000):
        size = two._piece_size(n_runs, 2)
        pieces = -(-n_runs // size)
        assert size <= 1024 and pieces * size >= n_runs
        # Every thread gets work and the pieces are as even as sizes allow.
        assert pieces >= min(n_runs, 2 * PIECES_PER_THREAD)
        assert (pieces - 1) * size < n_runs
    # 2,880 runs (a CMA-ES batch of 72 trees on 40 cases) no longer make 1,024 + 1,024 +
    # 832 over two threads: eight pieces of 360.
    assert two._piece_size(2880, 2) == 360
    genes = seed_chromosomes(shape, base, 4)
    one = Evaluator(system, shape, cases, base, engine=loop.engine(threads=1))
    np.testing.assert_array_equal(one.ratios(genes), two.ratios(genes))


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


def test_checkpoint_with_a_broken_deflate_stream_is_damaged_not_a_traceback(tmp_path) -> None:
    """A flip that makes a member's deflated data invalid raises zlib.error inside
    zipfile (not an OSError); the loader must still name the file as damaged."""
    import struct
    import zipfile

    from gflqr_cas.errors import ArtifactError
    from gflqr_cas.training import load_checkpoint

    _start(tmp_path)
    p = tmp_path / "checkpoint.npz"
    data = bytearray(p.read_bytes())
    with zipfile.ZipFile(p) as zf:
        info = max(zf.infolist(), key=lambda i: i.compress_size)
    assert info.compress_type == zipfile.ZIP_DEFLATED
    name_len, extra_len = struct.unpack(
        "<HH", data[info.header_offset + 26 : info.header_offset + 30]
    )
    # The first byte of a deflate stream holds the block type; 0b11 is reserved: invalid.
    data[info.header_offset + 30 + name_len + extra_len] |= 0b110
    p.write_bytes(bytes(data))
    with pytest.raises(ArtifactError, match="damaged"):
        load_checkpoint(tmp_path)
