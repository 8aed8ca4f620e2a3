"""The genetic algorithm (docs/conventions.md §6): islands of integer chromosomes tuning the tree.

The user sets population size (per island), number of islands and generations;
everything else adapts itself while the run goes:

- **mutation rate**, per individual, self-adapted (log-normal, inherited from the
  parent: Bäck's scheme): rates that produce good children survive with them;
- **crossover**, chosen per child among none / uniform / two-point / whole-system
  blocks by adaptive probability matching on the improvement each operator brought;
- **selection pressure**, the tournament size, follows the island's diversity (more
  pressure while the island is diverse, less when it converges);
- **elitism**, the elite fraction, grows while the island improves and shrinks when
  it stagnates;
- **migration**, ring-wise (best to the neighbour, replacing its worst), comes less
  often when the islands have become alike (so they can diverge again) and more
  often while they differ;
- **restarts**: an island whose best has not improved for ``patience`` generations
  keeps its best and refills the rest with heavily mutated copies of it and fresh
  random chromosomes, with raised mutation rates (self-adaptation alone lets rates
  collapse once an island converges).

Selection and variation operators are DEAP's (``tools.selTournament``,
``cxUniform``, ``cxTwoPoint``, ``mutUniformInt``). DEAP draws from Python's
``random``; each generation seeds a private state of it from the run's numpy
``Generator``, so a run is reproducible and resumes bit-identically from its
checkpoint. Fitness (the docs/conventions.md §2 score, lower is better) is evaluated for all
islands' children in one batch of the compiled engine, through an injectable ``map``
(a Dask client's with ``--dask``).
"""

from __future__ import annotations

import random
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from deap import base, creator, tools

from .baseline import Baseline
from .cmaes import CMA_RESTARTS
from .dynamics import System
from .engine import Engine
from .fitness import Evaluator, Map
from .fuzzy import TreeShape
from .genome import Genome, check_symmetry
from .loop import ClosedLoop

# The run-directory files (checkpoint, history) live in runfiles; the names stay
# importable from here.
from .runfiles import CHECKPOINT as CHECKPOINT
from .runfiles import HISTORY as HISTORY
from .runfiles import LEGACY_CHECKPOINT as LEGACY_CHECKPOINT
from .runfiles import (
    append_history,
    checkpoint_settings,
    load_checkpoint,
    load_journal,
    remove_journal,
    save_checkpoint,
    save_journal,
    write_cma_history,
    write_history,
)
from .runfiles import dump_json as dump_json
from .scenarios import Case
from .search import coordinate_sweep, local_search
from .search import seed_chromosomes as seed_chromosomes

if TYPE_CHECKING:
    from .cmaes import CMAOutcome, StageJournal

__all__ = ["Evaluator", "GASettings", "GAState", "GeneticAlgorithm", "local_search"]

if not hasattr(creator, "GflqrFitness"):
    creator.create("GflqrFitness", base.Fitness, weights=(-1.0,))
    creator.create("GflqrIndividual", list, fitness=creator.GflqrFitness)


OPERATORS = ("none", "uniform", "two_point", "block")


@dataclass(frozen=True)
class GASettings:
    """What the user sets (docs/conventions.md §6): sizes, generations, seed."""

    pop_size: int = 24
    islands: int = 4
    generations: int = 60
    seed: int = 0
    # The search space: the full chromosome, or a mirror-symmetric tree
    # (:mod:`gflqr_cas.genome`).
    symmetry: str = "none"
    # With a symmetric genome, run one case of each mirror pair (the other's cost is
    # the same): half the closed-loop runs per evaluation. Off for the paper's GA;
    # ignored with symmetry "none" (a full tree treats mirror cases differently).
    mirror_cases: bool = False
    # Memetic step: once the run's best has improved by less than ``local_stall``
    # (relative) over the last ``local_every`` generations, one coordinate-descent sweep
    # (:func:`gflqr_cas.search.coordinate_sweep`) on the best island best not yet known
    # to be a local optimum, at most one every ``local_every`` generations; 0 = never.
    # ``local_stall = inf`` sweeps every ``local_every`` generations.
    local_every: int = 0
    local_stall: float = 1e-3
    # First stage (:mod:`gflqr_cas.cmaes`): restarted CMA-ES on the relaxed genes for
    # this many evaluations; its best chromosomes then seed the islands. 0 = none (the
    # paper's GA). ``cma_popsize`` 0 is cma's default; ``cma_smooth`` ranks CMA-ES
    # candidates by the smoothed cost (``cost_smooth``).
    cma_evaluations: int = 0
    cma_popsize: int = 0
    cma_smooth: bool = False
    # Independent CMA-ES instances raced by successive halving (a power of two).
    cma_strategies: int = 1
    # The stage's initial step size, as a fraction of each gene's range; smaller when
    # the run starts from a trained controller (``run_training(start=)``).
    cma_sigma: float = 0.3
    # What an instance does when it has converged (``cma``'s stop conditions):
    # "ipop" restarts it from the start with a doubled population; "local" restarts
    # it at its own best chromosome with step LOCAL_RESTART_SIGMA and the same
    # population (gflqr_cas.cmaes; docs/design.md, "Training search").
    cma_restart: str = "ipop"

    def __post_init__(self) -> None:
        check_symmetry(self.symmetry)
        for name in ("pop_size", "islands", "generations"):
            v = getattr(self, name)
            if not isinstance(v, int) or v < 1:
                raise ValueError(f"{name} must be a positive integer, got {v!r}")
        if not isinstance(self.local_every, int) or self.local_every < 0:
            raise ValueError(
                f"local_every must be a non-negative integer, got {self.local_every!r}"
            )
        for name in ("cma_evaluations", "cma_popsize"):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < 0:
                raise ValueError(f"{name} must be a non-negative integer, got {v!r}")
        s = self.cma_strategies
        if not isinstance(s, int) or isinstance(s, bool) or s < 1 or s & (s - 1):
            raise ValueError(f"cma_strategies must be a power of two, got {s!r}")
        if not isinstance(self.cma_smooth, bool):
            raise ValueError(f"cma_smooth must be true or false, got {self.cma_smooth!r}")
        sig = self.cma_sigma
        if isinstance(sig, bool) or not isinstance(sig, (int, float)) or not 0 < sig <= 1:
            raise ValueError(f"cma_sigma must be a number in (0, 1], got {sig!r}")
        if self.cma_restart not in CMA_RESTARTS:
            raise ValueError(
                f"cma_restart must be one of {', '.join(CMA_RESTARTS)}, got {self.cma_restart!r}"
            )
        if not self.local_stall >= 0:
            raise ValueError(f"local_stall must be >= 0, got {self.local_stall!r}")
        if not isinstance(self.mirror_cases, bool):
            raise ValueError(f"mirror_cases must be true or false, got {self.mirror_cases!r}")
        if self.pop_size < 4:
            raise ValueError(f"pop_size must be at least 4, got {self.pop_size}")


# The presets (sizes per named run) are data in gflqr_cas/jobs/presets.py.


@dataclass
class IslandState:
    """One island: chromosomes, their scores and mutation rates, and its adaptation state."""

    genes: np.ndarray  # (pop, n_genes) int
    scores: np.ndarray  # (pop,)
    rates: np.ndarray  # (pop,) per-gene mutation probability of each individual
    op_prob: np.ndarray = field(default_factory=lambda: np.full(len(OPERATORS), 1 / len(OPERATORS)))
    tournament: int = 3
    elite_frac: float = 0.1
    best_history: list[float] = field(default_factory=list)
    stagnant: int = 0  # generations since the island's best last improved by > 1e-5
    stagnant_ref: float = float("inf")  # the best score at that improvement
    # Score of the island's best when a sweep last started from it (sweeping it again
    # would repeat that sweep's work).
    polished: float = float("inf")


@dataclass
class GAState:
    """Everything a checkpoint holds: resuming from it continues bit-identically."""

    generation: int
    islands: list[IslandState]
    rng_state: dict[str, Any]
    migration_interval: int
    since_migration: int
    history: list[dict[str, float]]
    best_genes: np.ndarray
    best_score: float
    evaluations: int
    # Wall time spent in generations, over every session of the run (checkpoints from
    # before this field read the class default).
    seconds: float = 0.0
    # Generations since the last memetic sweep (or the start).
    since_local: int = 0
    # Whether ``best_genes`` came out of a sweep that found no further improvement.
    best_polished: bool = False
    # The CMA-ES stage (GASettings.cma_evaluations): done yet, its evaluations, its
    # best score and wall time (also counted in ``evaluations`` and ``seconds``).
    cma_done: bool = False
    cma_evaluations: int = 0
    cma_score: float = float("inf")
    cma_seconds: float = 0.0
    # The searched genes of the controller the run started from (``run_training(
    # start=)``; empty: none). The CMA-ES stage centres on it; generation 0 holds it.
    start_genes: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))


def _diversity(genes: np.ndarray) -> float:
    """Mean fraction of genes differing from the island's modal chromosome."""
    mode = np.array([np.bincount(col).argmax() for col in genes.T])
    return float(np.mean(genes != mode))


def _block_crossover(
    a: list[int], b: list[int], blocks: Sequence[slice], rng: random.Random
) -> None:
    """Swap whole systems' rule bases (and bounds) between two parents, in place."""
    for sl in blocks:
        if rng.random() < 0.5:
            a[sl], b[sl] = b[sl], a[sl]


class GeneticAlgorithm:
    """Self-adaptive island GA over the tree's integer chromosome.

    It searches ``settings.symmetry``'s genome; ``evaluate`` and ``seeds`` are in full
    chromosomes. ``GAState.best_genes`` holds the searched genes
    (``Genome.expand`` gives the full chromosome).
    """

    def __init__(
        self,
        shape: TreeShape,
        settings: GASettings,
        evaluate: Callable[[np.ndarray], np.ndarray],
        seeds: np.ndarray | None = None,
    ) -> None:
        self.shape = shape
        self.settings = settings
        self.genome = Genome(shape, settings.symmetry)
        #: Scores full (expanded) chromosomes: the Evaluator, or any callable.
        self.full_evaluator = evaluate
        self.card = self.genome.gene_cardinality
        self.n_genes = self.genome.n_genes
        self.blocks = self.genome.blocks()
        self.seeds = None if seeds is None else self.genome.reduce(seeds)
        self.tau = 1.0 / np.sqrt(2.0 * self.n_genes)
        # Floor of the per-gene mutation rate: about one gene per child.
        self.rate_min = 1.0 / self.n_genes
        self.patience = 25
        self.is_bound = self.genome.is_bound

    def evaluate(self, genes: np.ndarray) -> np.ndarray:
        """Scores of searched chromosomes (rows)."""
        return self.full_evaluator(self.genome.expand(genes))

    # -- setup -----------------------------------------------------------------------
    def initial_state(self) -> GAState:
        """Random islands (plus any seed chromosomes), evaluated."""
        s = self.settings
        rng = np.random.default_rng(s.seed)
        genes = np.array(
            [self.genome.random(rng) for _ in range(s.islands * s.pop_size)], dtype=np.int64
        )
        if self.seeds is not None:
            k = min(len(self.seeds), len(genes))
            genes[:k] = self.seeds[:k]
        scores = self.evaluate(genes)
        rates = np.exp(rng.uniform(np.log(self.rate_min), np.log(0.05), len(genes)))
        islands = []
        for i in range(s.islands):
            sl = slice(i * s.pop_size, (i + 1) * s.pop_size)
            islands.append(IslandState(genes[sl].copy(), scores[sl].copy(), rates[sl].copy()))
        best = int(np.argmin(scores))
        state = GAState(
            generation=0,
            islands=islands,
            rng_state=dict(rng.bit_generator.state),
            migration_interval=10,
            since_migration=0,
            history=[],
            best_genes=genes[best].copy(),
            best_score=float(scores[best]),
            evaluations=len(genes),
        )
        self.record_history(state)
        return state

    # -- one generation -------------------------------------------------------------
    def _offspring(
        self, isl: IslandState, pyrng: random.Random
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Children of one island: genes, mutation rates, operator used, parents' mean score."""
        pop = len(isl.genes)
        n_elite = max(1, round(isl.elite_frac * pop))
        n_child = pop - n_elite
        inds: list[Any] = []
        for g, sc in zip(isl.genes, isl.scores, strict=True):
            ind = creator.GflqrIndividual(g.tolist())
            ind.fitness.values = (float(sc),)
            ind.index = len(inds)
            inds.append(ind)
        children: list[list[int]] = []
        rates: list[float] = []
        ops: list[int] = []
        parent_means: list[float] = []
        state = random.getstate()
        random.setstate(pyrng.getstate())
        try:
            while len(children) < n_child:
                p1, p2 = tools.selTournament(inds, 2, isl.tournament)
                a, b = creator.GflqrIndividual(p1), creator.GflqrIndividual(p2)
                op = int(
                    np.searchsorted(np.cumsum(isl.op_prob), random.random() * isl.op_prob.sum())
                )
                op = min(op, len(OPERATORS) - 1)
                if OPERATORS[op] == "uniform":
                    tools.cxUniform(a, b, 0.5)
                elif OPERATORS[op] == "two_point":
                    tools.cxTwoPoint(a, b)
                elif OPERATORS[op] == "block":
                    _block_crossover(a, b, self.blocks, random)  # type: ignore[arg-type]
                mean_parent = 0.5 * (p1.fitness.values[0] + p2.fitness.values[0])
                for child, parent in ((a, p1), (b, p2)):
                    if len(children) >= n_child:
                        break
                    # Self-adaptation: the child inherits its parent's rate, perturbed.
                    rate = float(isl.rates[parent.index]) * float(
                        np.exp(self.tau * random.gauss(0.0, 1.0))
                    )
                    rate = min(max(rate, self.rate_min), 0.3)
                    tools.mutUniformInt(child, [0] * self.n_genes, (self.card - 1).tolist(), rate)
                    children.append(list(child))
                    rates.append(rate)
                    ops.append(op)
                    parent_means.append(mean_parent)
            pyrng.setstate(random.getstate())
        finally:
            random.setstate(state)
        return (
            np.array(children, dtype=np.int64),
            np.array(rates),
            np.array(ops),
            np.array(parent_means),
        )

    def step(self, state: GAState) -> GAState:
        """Advance one generation (pure function of the state: resumable)."""
        rng = np.random.default_rng()
        rng.bit_generator.state = state.rng_state
        pyrng = random.Random(int(rng.integers(2**62)))
        kids = [self._offspring(isl, pyrng) for isl in state.islands]
        all_genes = np.concatenate([k[0] for k in kids])
        all_scores = self.evaluate(all_genes)
        pos = 0
        for isl, (genes, rates, ops, pmean) in zip(state.islands, kids, strict=True):
            n = len(genes)
            scores = all_scores[pos : pos + n]
            pos += n
            self._adapt_operators(isl, ops, scores, pmean)
            pop = len(isl.genes)
            n_elite = pop - n
            elite = np.argsort(isl.scores, kind="stable")[:n_elite]
            isl.genes = np.concatenate([isl.genes[elite], genes])
            isl.scores = np.concatenate([isl.scores[elite], scores])
            isl.rates = np.concatenate([isl.rates[elite], rates])
            self._adapt_island(isl)
        state.evaluations += len(all_genes)
        restarted = [isl for isl in state.islands if isl.stagnant >= self.patience]
        if restarted:
            fresh = np.concatenate([self._restart_genes(isl, rng) for isl in restarted])
            fresh_scores = self.evaluate(fresh)
            state.evaluations += len(fresh)
            pos = 0
            for isl in restarted:
                n = len(isl.genes) - 1
                keep = int(np.argmin(isl.scores))
                isl.genes = np.concatenate([isl.genes[keep : keep + 1], fresh[pos : pos + n]])
                isl.scores = np.concatenate(
                    [isl.scores[keep : keep + 1], fresh_scores[pos : pos + n]]
                )
                isl.rates = np.concatenate(
                    [isl.rates[keep : keep + 1], np.exp(rng.uniform(np.log(0.01), np.log(0.1), n))]
                )
                isl.stagnant = 0
                isl.tournament = 2
                pos += n
        state.generation += 1
        state.since_migration += 1
        if len(state.islands) > 1 and state.since_migration >= state.migration_interval:
            self._migrate(state)
        self._adapt_migration(state)
        self.update_best(state)
        state.since_local += 1
        every = self.settings.local_every
        if every and state.since_local >= every and len(state.history) >= every:
            # Only once the GA crawls: sweeping while it still moves fast makes one
            # chromosome far better than the rest, migration spreads it and the islands
            # collapse onto it (docs/design.md, "Training search").
            before = state.history[-every]["best"]  # ``every`` generations ago
            if before - state.best_score < self.settings.local_stall * state.best_score:
                self._local_step(state)
                state.since_local = 0
        state.rng_state = rng.bit_generator.state
        self.record_history(state)
        return state

    def cma_stage(
        self,
        state: GAState,
        progress: Callable[[int, int, float], None] | None = None,
        *,
        journal: StageJournal | None = None,
        save_journal: Callable[[StageJournal], None] | None = None,
    ) -> CMAOutcome:
        """Run the CMA-ES stage and seed the islands (:func:`gflqr_cas.cmaes.seed_islands`)."""
        from .cmaes import seed_islands

        return seed_islands(self, state, progress, journal=journal, save_journal=save_journal)

    @staticmethod
    def update_best(state: GAState) -> None:
        """Take the islands' best into the run's best if it is better."""
        isl = min(state.islands, key=lambda i: float(i.scores.min()))
        j = int(np.argmin(isl.scores))
        if isl.scores[j] < state.best_score:
            state.best_score = float(isl.scores[j])
            state.best_genes = isl.genes[j].copy()
            state.best_polished = False

    def _local_step(self, state: GAState) -> None:
        """Polish step: one coordinate-descent sweep on the best unpolished island best.

        The swept chromosome becomes the run's best if it beats it, but does not go
        back into the island: fed back, it is far better than its island-mates,
        migration carries it everywhere and all islands collapse onto that one local
        optimum (docs/design.md, "Training search"). The island's best is marked as
        swept, so the next sweep waits for the GA to find a new one.
        """
        ga_best = min(float(isl.scores.min()) for isl in state.islands)
        if state.best_score < ga_best and not state.best_polished:
            # The run's best is a swept chromosome that may still improve: go on.
            start, start_score = state.best_genes, state.best_score
        else:
            open_ = [isl for isl in state.islands if isl.scores.min() != isl.polished]
            if not open_:
                return
            isl = min(open_, key=lambda i: float(i.scores.min()))
            j = int(np.argmin(isl.scores))
            start, start_score = isl.genes[j], float(isl.scores[j])
            isl.polished = start_score
        genes, score, n_eval = coordinate_sweep(
            self.evaluate,
            start,
            start_score,
            self.card,
            self.is_bound,
            # Its own stream, so the islands evolve exactly as without sweeps.
            np.random.default_rng([self.settings.seed, state.generation]).permutation(self.n_genes),
        )
        state.evaluations += n_eval
        if score < state.best_score:
            state.best_score, state.best_genes, state.best_polished = score, genes, False
        elif start_score == state.best_score:
            state.best_polished = True

    def _restart_genes(self, isl: IslandState, rng: np.random.Generator) -> np.ndarray:
        """Refill for a stagnant island: mutated copies of its best, a quarter random."""
        n = len(isl.genes) - 1
        best = isl.genes[int(np.argmin(isl.scores))]
        out = np.repeat(best[None, :], n, axis=0)
        n_random = max(1, n // 4)
        for i in range(n):
            if i < n_random:
                out[i] = self.genome.random(rng)
                continue
            rate = float(np.exp(rng.uniform(np.log(0.02), np.log(0.15))))
            mask = rng.random(self.n_genes) < rate
            out[i, mask] = rng.integers(0, self.card[mask])
        return out

    # -- adaptation ------------------------------------------------------------------
    @staticmethod
    def _adapt_operators(
        isl: IslandState, ops: np.ndarray, scores: np.ndarray, pmean: np.ndarray
    ) -> None:
        """Probability matching: operators earn credit by the improvement they bring."""
        gain = np.maximum(0.0, pmean - scores)
        n_ops = len(OPERATORS)
        reward = np.array(
            [gain[ops == k].mean() if np.any(ops == k) else 0.0 for k in range(n_ops)]
        )
        if reward.sum() > 0:
            target = reward / reward.sum()
            p_min = 0.05
            isl.op_prob = 0.8 * isl.op_prob + 0.2 * (p_min + (1 - n_ops * p_min) * target)
            isl.op_prob /= isl.op_prob.sum()

    @staticmethod
    def _adapt_island(isl: IslandState) -> None:
        """Tournament size from diversity; elite fraction from progress."""
        best = float(isl.scores.min())
        improved = not isl.best_history or best < isl.best_history[-1] - 1e-12
        isl.best_history.append(best)
        # Improvements below 1e-5 do not count as progress for the restart rule.
        if best < isl.stagnant_ref - 1e-5:
            isl.stagnant, isl.stagnant_ref = 0, best
        else:
            isl.stagnant += 1
        div = _diversity(isl.genes)
        if div > 0.25:
            isl.tournament = min(isl.tournament + 1, 8)
        elif div < 0.08:
            isl.tournament = max(isl.tournament - 1, 2)
        if improved:
            isl.elite_frac = min(isl.elite_frac * 1.1, 0.25)
        else:
            isl.elite_frac = max(isl.elite_frac * 0.9, 0.04)
        isl.best_history = isl.best_history[-50:]

    @staticmethod
    def _migrate(state: GAState) -> None:
        """Ring migration: each island's best replaces its neighbour's worst."""
        migrants = [
            (
                isl.genes[np.argmin(isl.scores)].copy(),
                float(isl.scores.min()),
                float(isl.rates[np.argmin(isl.scores)]),
            )
            for isl in state.islands
        ]
        for i, (g, s, r) in enumerate(migrants):
            dst = state.islands[(i + 1) % len(state.islands)]
            worst = int(np.argmax(dst.scores))
            dst.genes[worst], dst.scores[worst], dst.rates[worst] = g, s, r
        state.since_migration = 0

    @staticmethod
    def _adapt_migration(state: GAState) -> None:
        """Migrate less often when the islands' bests have become alike, more when they differ."""
        bests = np.array([isl.scores.min() for isl in state.islands])
        alike = float(bests.max() - bests.min()) < 1e-4 * float(bests.min())
        if alike:
            state.migration_interval = min(50, state.migration_interval + 2)
        else:
            state.migration_interval = max(5, state.migration_interval - 1)

    def record_history(self, state: GAState) -> None:
        """Append the generation's row (best, per-island best/mean/worst, evaluations)."""
        row: dict[str, float] = {"generation": float(state.generation), "best": state.best_score}
        for i, isl in enumerate(state.islands):
            row[f"island{i}_best"] = float(isl.scores.min())
            row[f"island{i}_mean"] = float(isl.scores.mean())
            row[f"island{i}_worst"] = float(isl.scores.max())
        allscores = np.concatenate([isl.scores for isl in state.islands])
        row["mean"] = float(allscores.mean())
        row["evaluations"] = float(state.evaluations)
        state.history.append(row)


@dataclass
class TrainOutcome:
    """What a finished (or interrupted) run leaves."""

    run_dir: Path
    state: GAState
    interrupted: bool
    seconds: float


def run_training(
    system: System,
    shape: TreeShape,
    cases: list[Case],
    baseline: Baseline,
    settings: GASettings,
    run_dir: Path,
    *,
    resume: bool = False,
    map: Map | None = None,
    progress: Callable[[GAState, GASettings, int], None] | None = None,
    on_generation: Callable[[GAState], None] | None = None,
    conditions: Sequence[tuple[ClosedLoop | Engine, Baseline]] | None = None,
    cma_progress: Callable[[int, int, float, int], None] | None = None,
    start: np.ndarray | None = None,
) -> TrainOutcome:
    """Train, checkpointing after every generation; Ctrl-C/SIGTERM stop cleanly.

    With ``resume`` the run continues from ``run_dir``'s checkpoint (to
    ``settings.generations`` in total) and goes on exactly as if never stopped.
    ``conditions`` (see :class:`Evaluator`) scores under several run settings at once;
    ``baseline`` then seeds the start. With ``settings.cma_evaluations`` the CMA-ES
    stage runs after generation 0 (``cma_progress`` shows it) and is checkpointed when
    done. ``start`` (a full chromosome of ``shape``, symmetric under
    ``settings.symmetry``) is the first chromosome of generation 0 and the centre of
    the CMA-ES stage (a new run only: a resumed run keeps its own). ``progress(state,
    settings, steps)`` is called before every generation and at the end, with the
    closed-loop steps simulated so far in this session (what a generation's time
    follows); ``cma_progress(done, budget, best, steps)`` likewise after every
    CMA-ES iteration.
    """
    import signal
    import time

    run_dir.mkdir(parents=True, exist_ok=True)
    evaluator = Evaluator(
        system,
        shape,
        cases,
        baseline,
        map=map,
        mirror=settings.mirror_cases and settings.symmetry != "none",
        conditions=conditions,
    )
    seeds = seed_chromosomes(shape, baseline, count=min(settings.islands, 4))
    if start is not None:
        seeds = np.vstack([np.asarray(start, dtype=np.int64).reshape(1, -1), seeds])
    ga = GeneticAlgorithm(shape, settings, evaluator, seeds=seeds)
    t0 = time.monotonic()

    def _term(signum: int, frame: Any) -> None:
        raise KeyboardInterrupt

    previous = signal.getsignal(signal.SIGTERM)
    try:
        signal.signal(signal.SIGTERM, _term)
    except ValueError:  # not the main thread: leave signals alone
        previous = None
    interrupted = False
    ckpt_settings = checkpoint_settings(system, shape, baseline, settings)
    sizes = (settings.islands, settings.pop_size, ga.n_genes)

    def reload() -> GAState:
        return load_checkpoint(run_dir, ckpt_settings, shape=sizes, cardinality=ga.card)

    try:
        if resume:
            state = reload()
            # Rows past the checkpoint (a kill between the two writes) are dropped.
            write_history(state, run_dir)
        else:
            state = ga.initial_state()
            if start is not None:
                state.start_genes = ga.seeds[0].copy()  # type: ignore[index]
            write_history(state, run_dir)
            save_checkpoint(state, run_dir, ckpt_settings)
            if on_generation:
                on_generation(state)
        if settings.cma_evaluations and not state.cma_done:
            stage = ga.cma_stage(
                state,
                None
                if cma_progress is None
                else lambda d, t, b: cma_progress(d, t, b, evaluator.steps_run),
                journal=load_journal(run_dir, ckpt_settings),
                save_journal=lambda j: save_journal(j, run_dir, ckpt_settings),
            )
            # The stage's result replaces generation 0's row and checkpoint; then its
            # journal has served (its trajectory stays, in cma_history.csv).
            write_cma_history(stage, run_dir)
            write_history(state, run_dir)
            save_checkpoint(state, run_dir, ckpt_settings)
            remove_journal(run_dir)
            if on_generation:
                on_generation(state)
        while state.generation < settings.generations:
            if progress:
                progress(state, settings, evaluator.steps_run)
            t_gen = time.monotonic()
            state = ga.step(state)
            state.seconds += time.monotonic() - t_gen
            # History first: a kill before the checkpoint leaves one extra row, which
            # resume drops; the checkpoint never runs ahead of the history.
            append_history(state, run_dir)
            save_checkpoint(state, run_dir, ckpt_settings)
            if on_generation:
                on_generation(state)
        if progress:
            progress(state, settings, evaluator.steps_run)
    except KeyboardInterrupt:
        interrupted = True
        state = reload()
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)
    return TrainOutcome(run_dir, state, interrupted, time.monotonic() - t0)
