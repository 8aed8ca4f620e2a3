"""The CMA-ES stage of the search: on integer problems with known optima, and in a run."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from gflqr_cas.artifacts import load_controller
from gflqr_cas.cli import main
from gflqr_cas.cmaes import cma_search

CARD = np.array([3, 3, 7, 7, 7, 7, 81, 81])
TARGET = np.array([0, 2, 1, 6, 3, 5, 17, 64])


def _coupled(g: np.ndarray) -> np.ndarray:
    """A non-separable integer bowl with its minimum 0 at TARGET (scaled per range)."""
    d = (np.atleast_2d(g) - TARGET) / (CARD - 1)
    mix = d + 0.8 * np.roll(d, 1, axis=1)
    return (mix**2).sum(axis=1) * 100.0


def test_finds_the_integer_optimum_of_a_coupled_bowl() -> None:
    calls: list[int] = []

    def evaluate(g: np.ndarray) -> np.ndarray:
        assert g.dtype == np.int64 and g.ndim == 2
        assert ((g >= 0) & (g < CARD)).all()  # every candidate is on the grid
        calls.append(len(g))
        return _coupled(g)

    out = cma_search(evaluate, CARD, evaluations=4000, seed=3, keep=5)
    assert np.array_equal(out.genes[0], TARGET) and out.scores[0] == 0.0
    # The budget is met and overrun by less than one (possibly doubled) population.
    assert out.evaluations == sum(calls) >= 4000
    assert out.evaluations - 4000 < max(calls)
    # Distinct chromosomes, best first, their scores the true ones.
    assert len({g.tobytes() for g in out.genes}) == len(out.genes) == 5
    assert np.all(np.diff(out.scores) >= 0)
    np.testing.assert_array_equal(out.scores, _coupled(out.genes))
    best = [b for _, b in out.history]
    assert best == sorted(best, reverse=True) and best[-1] == 0.0


def test_same_seed_same_result_another_seed_another_path() -> None:
    a = cma_search(_coupled, CARD, evaluations=600, seed=1)
    b = cma_search(_coupled, CARD, evaluations=600, seed=1)
    c = cma_search(_coupled, CARD, evaluations=600, seed=2)
    assert np.array_equal(a.genes, b.genes) and a.history == b.history
    assert a.history != c.history


def test_a_start_is_scored_kept_and_refined() -> None:
    """From a start, the search begins there, keeps it, and can only end better."""
    start = np.array([0, 0, 0, 6, 0, 6, 5, 75])
    middle = (CARD - 1) / 2.0
    seen: list[np.ndarray] = []

    def evaluate(g: np.ndarray) -> np.ndarray:
        seen.append(np.atleast_2d(g).copy())
        return _coupled(g)

    out = cma_search(evaluate, CARD, evaluations=60, seed=0, start=start, sigma=0.05)
    assert np.array_equal(seen[0], start[None])  # the start itself, scored first
    assert out.scores[0] <= _coupled(start)[0]
    # The first population is sampled round the start, not round the middle.
    first = seen[1][:, 6:].astype(float)
    assert np.abs(first - start[6:]).mean() < 0.25 * np.abs(first - middle[6:]).mean()
    # A start that is no chromosome of this genome is refused.
    bad = np.array([5, 0, 0, 0, 0, 0, 0, 0])
    with pytest.raises(ValueError, match="start must be a chromosome"):
        cma_search(_coupled, CARD, evaluations=10, seed=0, start=bad)
    with pytest.raises(ValueError, match="start must be a chromosome"):
        cma_search(_coupled, CARD, evaluations=10, seed=0, start=start[:3])


def test_rank_steers_the_search_while_the_archive_keeps_true_scores() -> None:
    """Ranking by another function moves the search there; archived scores stay true."""
    other = np.array([2, 0, 5, 0, 6, 1, 70, 3])

    def rank(g: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        d = (np.atleast_2d(g) - other) / (CARD - 1)
        return _coupled(g), (d**2).sum(axis=1)

    out = cma_search(_coupled, CARD, evaluations=3000, seed=4, rank=rank)
    np.testing.assert_array_equal(out.scores, _coupled(out.genes))
    # The search went to ``other`` (its rank's optimum) and so passed it.
    assert any(np.array_equal(g, other) for g in out.genes) or out.scores[0] <= _coupled(
        other[None]
    )[0]


def test_non_finite_scores_count_as_bad_not_as_a_crash() -> None:
    def evaluate(g: np.ndarray) -> np.ndarray:
        s = _coupled(g)
        s[np.atleast_2d(g)[:, 0] == 2] = np.nan  # a third of the space "does not run"
        return s

    out = cma_search(evaluate, CARD, evaluations=2000, seed=5)
    assert np.isfinite(out.scores).all() and out.genes[0][0] != 2


# -- in a training run ----------------------------------------------------------------

SMALL = ["--cases", "3", "--pop-size", "4", "--islands", "2", "--baseline-generations", "3"]


def _history(run: Path) -> list[dict[str, str]]:
    with (run / "history.csv").open() as fh:
        return list(csv.DictReader(fh))


@pytest.fixture(scope="module")
def cma_toml(tmp_path_factory) -> Path:
    p = tmp_path_factory.mktemp("cfg") / "cma.toml"
    p.write_text("[train]\nsymmetry = 'odd'\ncma_evaluations = 120\ncma_popsize = 8\n")
    return p


def _train(run: Path, generations: int, toml: Path, *extra: str) -> int:
    args = ["--generations", str(generations), "--seed", "2", "--out", str(run)]
    return main(["train", *SMALL, *args, "--config", str(toml), *extra])


def test_stage_seeds_the_run_and_is_counted(cma_toml, tmp_path) -> None:
    run = tmp_path / "run"
    assert _train(run, 2, cma_toml) == 0
    summary = json.loads((run / "summary.json").read_text())
    cma = summary["cma"]
    assert cma["evaluations"] >= 120 and cma["seconds"] > 0
    rows = _history(run)
    assert len(rows) == 3
    # Generation 0 holds the 8 random/seeded chromosomes plus the stage's evaluations;
    # its best is no worse than the stage's (the stage's best is in the islands).
    assert int(rows[0]["evaluations"]) == 8 + cma["evaluations"]
    # (history.csv holds 10 significant digits)
    assert float(rows[0]["best"]) <= cma["score"] * (1 + 1e-9)
    assert summary["score"] <= cma["score"] + 1e-12
    assert summary["evaluations"] == int(rows[-1]["evaluations"])
    # The stage's trajectory stays in the run: it never rises, it ends at the stage's
    # count and score, and its plateau lies inside it; the figure is drawn.
    from gflqr_cas.runfiles import read_cma_history

    evals, best, _ = read_cma_history(run / "cma_history.csv")
    assert np.all(np.diff(evals) > 0) and np.all(np.diff(best) <= 0)
    assert evals[-1] == cma["evaluations"] and best[-1] == float(f"{cma['score']:.10g}")
    assert 0 < cma["plateau_evaluations"] <= cma["evaluations"]
    assert (run / "cma_stage.png").stat().st_size > 10_000


def test_interrupted_stage_resumes_to_the_same_run(cma_toml, tmp_path, monkeypatch) -> None:
    """A run stopped inside the CMA-ES stage replays its journal on resume, scores only
    what the journal lacks, and ends identically; the finished stage's journal goes."""
    import gflqr_cas.cmaes as cmaes
    from gflqr_cas.runfiles import JOURNAL
    from gflqr_cas.training import GeneticAlgorithm

    whole, split = tmp_path / "whole", tmp_path / "split"
    assert _train(whole, 3, cma_toml) == 0
    assert not (whole / JOURNAL).exists()
    real = cmaes.cma_search

    def stopped(*a, **kw):  # Ctrl-C after a few CMA-ES iterations
        def progress(done: int, total: int, best: float) -> None:
            if done >= 40:
                raise KeyboardInterrupt

        kw["progress"] = progress
        return real(*a, **kw)

    monkeypatch.setattr(cmaes, "cma_search", stopped)
    assert _train(split, 3, cma_toml) == 130
    # The interrupted stage left what it had scored (flushed on the way out).
    journal = np.load(split / JOURNAL)
    assert journal["scores.npy"].size >= 40
    monkeypatch.setattr(cmaes, "cma_search", real)

    scored: list[int] = []
    live = GeneticAlgorithm.evaluate

    def counting(self, genes):  # chromosomes scored by simulation on resume
        scored.append(len(genes))
        return live(self, genes)

    monkeypatch.setattr(GeneticAlgorithm, "evaluate", counting)
    assert main(["train", "--resume", str(split)]) == 0
    assert _history(split) == _history(whole)
    # The replayed stage writes the trajectory of the uninterrupted one.
    assert (split / "cma_history.csv").read_bytes() == (whole / "cma_history.csv").read_bytes()
    a = load_controller(whole / "best_controller.json")
    b = load_controller(split / "best_controller.json")
    assert np.array_equal(a.genes, b.genes)
    # The resumed stage scored only its remaining ~80 (not the ~40 replayed), then
    # the GA's generations (2 islands x 4).
    cma_total = json.loads((whole / "summary.json").read_text())["cma"]["evaluations"]
    assert sum(scored) <= cma_total - 40 + 3 * 8
    assert not (split / JOURNAL).exists()


def test_journal_replays_exactly_and_refuses_another_stage(tmp_path) -> None:
    """cma_search through a journal: a stop and a replay give the uninterrupted stage
    bit for bit; a journal of other settings or other batches is refused by name."""
    from gflqr_cas.cmaes import JournalledScores, StageJournal
    from gflqr_cas.errors import ArtifactError
    from gflqr_cas.runfiles import load_journal, save_journal

    def pair(g: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        s = _coupled(g)
        return s, s

    ref = cma_search(_coupled, CARD, evaluations=1500, seed=4, strategies=2)
    settings = {"stage": "test", "seed": 4}
    rec = JournalledScores(pair, None, lambda j: save_journal(j, tmp_path, settings))

    def stop_at_600(done: int, total: int, best: float) -> None:
        if done >= 600:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        kw = {"evaluations": 1500, "seed": 4, "strategies": 2, "progress": stop_at_600}
        cma_search(lambda g: rec(g)[0], CARD, rank=rec, **kw)  # type: ignore[arg-type]
    rec.flush()
    saved = load_journal(tmp_path, settings)
    assert saved is not None and 600 <= saved.scores.size < 700

    calls: list[int] = []

    def counted(g: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        calls.append(len(g))
        return pair(g)

    again = JournalledScores(counted, saved)
    out = cma_search(
        lambda g: again(g)[0], CARD, evaluations=1500, seed=4, strategies=2, rank=again
    )
    assert out.history == ref.history
    assert np.array_equal(out.genes, ref.genes) and np.array_equal(out.scores, ref.scores)
    assert sum(calls) == ref.evaluations - saved.scores.size

    # Another stage (seed) asks for other batches: the journal does not replay.
    other = JournalledScores(pair, saved)
    with pytest.raises(ArtifactError, match="does not replay"):
        cma_search(lambda g: other(g)[0], CARD, evaluations=1500, seed=5, rank=other)
    # Another run's settings: refused before any replay, naming what differs.
    with pytest.raises(ArtifactError, match="seed"):
        load_journal(tmp_path, {"stage": "test", "seed": 5})
    # Arrays that do not fit together.
    bad = StageJournal(saved.sizes, saved.digests, saved.scores[:-1], saved.order, 1.0)
    with pytest.raises(ArtifactError, match="consistent"):
        JournalledScores(pair, bad)
    assert load_journal(tmp_path / "nowhere", settings) is None


def test_runs_from_before_the_stage_keep_their_checkpoint_settings() -> None:
    """A checkpoint written before the CMA-ES fields existed still matches its run."""
    from dataclasses import asdict

    from gflqr_cas.runfiles import ga_record
    from gflqr_cas.training import GASettings

    old = {k: v for k, v in asdict(GASettings()).items() if not k.startswith("cma_")}
    old.pop("generations")
    assert ga_record(GASettings()) == old
    assert ga_record(GASettings(cma_evaluations=10))["cma_evaluations"] == 10


def test_fine_tree_run_records_its_shape(cma_toml, tmp_path) -> None:
    run = tmp_path / "fine"
    # (A small CMA-ES stage: the default preset's would take minutes.)
    assert _train(run, 1, cma_toml, "--tree", "fine") == 0
    ctrl = load_controller(run / "best_controller.json")
    shape = ctrl.shape
    assert (shape.bid_levels, shape.q_levels, shape.bound_grid) == (1001, 1001, 8001)
    assert ctrl.genes.max() < 8001 and len(ctrl.genes) == 222
    # --tree cannot change a run on resume (a usage error of the job: exit 1).
    assert main(["train", "--resume", str(run), "--tree", "paper"]) == 1


def test_cli_tree_choices_are_the_package_trees() -> None:
    from gflqr_cas.cli import train
    from gflqr_cas.fuzzy import TREES

    opt = next(p for p in train.params if p.name == "tree")
    assert list(opt.type.choices) == list(TREES)  # type: ignore[attr-defined]


def test_sweep_steps_on_fine_grids_and_every_level_on_the_papers() -> None:
    from gflqr_cas.search import BOUND_STEPS, FINE_STEPS, alternatives

    assert alternatives(3, 7, False) == [0, 1, 2, 4, 5, 6]
    assert alternatives(40, 81, True) == sorted(40 + s for s in BOUND_STEPS)
    assert alternatives(500, 1001, False) == sorted(500 + s for s in FINE_STEPS)
    assert alternatives(4000, 8001, True) == sorted(4000 + s for s in FINE_STEPS)
    assert alternatives(0, 1001, False) == [1, 3, 10, 30, 100]


def test_racing_halves_the_instances_and_keeps_the_best() -> None:
    """Four instances, then two, then one: each phase a third of the budget."""
    sizes: list[int] = []

    def evaluate(g: np.ndarray) -> np.ndarray:
        sizes.append(len(g))
        return _coupled(g)

    out = cma_search(evaluate, CARD, evaluations=3000, seed=6, strategies=4, popsize=10)
    assert np.array_equal(out.genes[0], TARGET)
    # Batches of 40, then 20, then 10 (until a restart doubles a population).
    done = np.cumsum(sizes)
    assert set(np.array(sizes)[done <= 1000]) == {40}
    assert 20 in np.array(sizes)[(done > 1040) & (done <= 2000)]
    assert np.array(sizes)[-1] in (10, 20, 40, 80)
    # With one instance the race is the plain restarted CMA-ES of before.
    a = cma_search(_coupled, CARD, evaluations=500, seed=1)
    b = cma_search(_coupled, CARD, evaluations=500, seed=1, strategies=1)
    assert a.history == b.history
    with pytest.raises(ValueError, match="power of two"):
        cma_search(_coupled, CARD, evaluations=10, seed=1, strategies=3)


def test_report_labels_a_tree_that_is_not_the_papers() -> None:
    from gflqr_cas.fuzzy import TreeShape, tree_shape
    from gflqr_cas.jobs.report import _tree_line

    assert _tree_line(tree_shape("paper")) == []
    assert "beyond the paper" in _tree_line(tree_shape("fine"))[0]
    assert "1,001 levels" in _tree_line(tree_shape("fine"))[0]
    assert _tree_line(TreeShape(q_mfs=5))[0].startswith("Tree: not the paper's")


def test_a_run_starts_from_a_trained_controller(cma_toml, tmp_path, monkeypatch) -> None:
    """--start-from: the run keeps a copy, scores the start in generation 0, centres its
    CMA-ES stage on it (also after a stop inside the stage) and ends no worse."""
    import gflqr_cas.cmaes as cmaes

    first = tmp_path / "first"
    assert _train(first, 1, cma_toml) == 0
    ctrl = first / "best_controller.json"
    score = json.loads((first / "summary.json").read_text())["score"]

    centres: list[np.ndarray] = []
    real = cmaes.cma_search

    def spy(*a, **kw):
        centres.append(kw["start"])
        assert kw["sigma"] == 0.05
        return real(*a, **kw)

    monkeypatch.setattr(cmaes, "cma_search", spy)
    whole = tmp_path / "whole"
    assert _train(whole, 2, cma_toml, "--start-from", str(ctrl), "--cma-sigma", "0.05") == 0
    start = load_controller(ctrl)
    assert np.array_equal(load_controller(whole / "start_controller.json").genes, start.genes)
    # The stage was centred on the start's searched genes (its odd-symmetric half).
    from gflqr_cas.genome import Genome

    genome = Genome(start.shape, "odd")
    assert np.array_equal(centres[-1], genome.reduce(np.asarray(start.genes)[None])[0])
    summary = json.loads((whole / "summary.json").read_text())
    assert summary["score"] <= score + 1e-12

    # Stopped inside the stage and resumed: the same run (the start is in the checkpoint).
    def stopped(*a, **kw):
        def progress(done: int, total: int, best: float) -> None:
            if done >= 40:
                raise KeyboardInterrupt

        kw["progress"] = progress
        return real(*a, **kw)

    split = tmp_path / "split"
    monkeypatch.setattr(cmaes, "cma_search", stopped)
    assert _train(split, 2, cma_toml, "--start-from", str(ctrl), "--cma-sigma", "0.05") == 130
    monkeypatch.setattr(cmaes, "cma_search", real)
    assert main(["train", "--resume", str(split)]) == 0
    assert _history(split) == _history(whole)
    # The replayed stage writes the trajectory of the uninterrupted one.
    assert (split / "cma_history.csv").read_bytes() == (whole / "cma_history.csv").read_bytes()

    # Refused by name, before a run directory is made: another tree, a tree the
    # symmetric search cannot hold, and a start on resume.
    for extra, bad in (
        (["--tree", "fine"], "fine"),
        (["--symmetry", "even"], "even"),
    ):
        out = tmp_path / f"refused-{bad}"
        assert _train(out, 1, cma_toml, "--start-from", str(ctrl), *extra) == 1
        assert not (out / "config.json").exists()
    assert main(["train", "--resume", str(split), "--start-from", str(ctrl)]) == 1


def test_a_small_raced_run_is_pinned(tmp_path) -> None:
    """The scores of a small two-instance run, computed before the stage had a journal
    (commit cad54d8): the journal and the start option change no number."""
    toml = tmp_path / "cma.toml"
    toml.write_text(
        "[train]\npreset = 'default'\nsymmetry = 'odd'\ncma_evaluations = 300\n"
        "cma_popsize = 8\ncma_strategies = 2\n"
    )
    run = tmp_path / "run"
    assert _train(run, 2, toml) == 0
    summary = json.loads((run / "summary.json").read_text())
    assert summary["cma"]["evaluations"] == 304
    assert summary["cma"]["score"] == 1.0873568615674634
    assert summary["score"] == 1.0449697075566968


def test_a_local_restart_starts_again_at_the_instance_best() -> None:
    """``restart="local"``: a converged instance starts again at its best with a small
    step and the same population, where ``"ipop"`` starts again from the middle with a
    doubled one; both keep the optimum."""
    seen: dict[str, list[np.ndarray]] = {"ipop": [], "local": []}
    found = {}
    for mode, batches in seen.items():

        def evaluate(g: np.ndarray, batches: list[np.ndarray] = batches) -> np.ndarray:
            batches.append(_coupled(g))
            return batches[-1]

        found[mode] = cma_search(evaluate, CARD, evaluations=6000, seed=3, restart=mode)
        assert found[mode].restarts >= 2 and found[mode].scores[0] == 0.0
    sizes = {mode: {len(b) for b in batches} for mode, batches in seen.items()}
    assert sizes["local"] == {17} and sizes["ipop"] >= {17, 34, 68}
    # After the optimum is found, every local batch stays near it; an ipop restart's
    # batches come back from the middle of the ranges (score about 500 there).
    for mode, batches in seen.items():
        first = next(i for i, b in enumerate(batches) if b.min() == 0.0)
        worst = max(float(np.median(b)) for b in batches[first:])
        assert (worst < 20.0) if mode == "local" else (worst > 100.0)
    with pytest.raises(ValueError, match="restart must be one of"):
        cma_search(_coupled, CARD, evaluations=10, seed=1, restart="bipop")


def test_the_stage_records_its_restarts_and_race_cuts(tmp_path) -> None:
    """``events`` say when an instance restarted (with the population it restarted
    with) and when the race cut one; ``cma_history.csv`` holds them beside the best
    per iteration, and reads back to the same trajectory."""
    from gflqr_cas.errors import ArtifactError
    from gflqr_cas.runfiles import read_cma_history, stage_plateau, write_cma_history

    sizes: list[tuple[int, int]] = []  # (evaluations before the batch, its size)
    done = [0]

    def evaluate(g: np.ndarray) -> np.ndarray:
        sizes.append((done[0], len(g)))
        done[0] += len(g)
        return _coupled(g)

    out = cma_search(evaluate, CARD, evaluations=6000, seed=3, strategies=2)
    cuts = [(d, e) for d, e in out.events if "race cut" in e]
    restarts = [(d, e) for d, e in out.events if "restarts" in e]
    # One cut, at the first batch boundary at or past half the budget.
    assert len(cuts) == 1 and cuts[0][0] == min(d for d, _ in sizes if d >= 3000)
    assert restarts and out.restarts >= 1
    # An ipop restart doubles the population (17 for 8 genes), and the batch scored
    # right after it holds the restarted instance's whole population.
    batch = dict(sizes)
    for d, e in restarts:
        n = int(e.rsplit("popsize ", 1)[1].rstrip(")"))
        assert n % 17 == 0 and n >= 34 and batch[d] >= n
    write_cma_history(out, tmp_path)
    evals, best, events = read_cma_history(tmp_path / "cma_history.csv")
    assert [(int(e), b) for e, b in zip(evals, best, strict=True)] == [
        (d, float(f"{b:.10g}")) for d, b in out.history
    ]
    assert events == out.events
    flat = stage_plateau(evals, best, 1e-4)
    assert best[-1] == 0.0 and flat == int(evals[np.argmax(best <= 1e-4)])
    bad = tmp_path / "bad.csv"
    bad.write_text("evaluations,best,event\n12,not-a-number,\n")
    with pytest.raises(ArtifactError, match=r"bad\.csv' line 2"):
        read_cma_history(bad)
    bad.write_text("generation,best\n")
    with pytest.raises(ArtifactError, match="not a CMA-ES stage history"):
        read_cma_history(bad)
