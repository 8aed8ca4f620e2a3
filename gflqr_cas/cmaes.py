"""CMA-ES on the tree's genes: the first stage of the default search (docs/design.md).

The GA's integer genes index grids (``gflqr_cas.genome``). Here each searched gene is
relaxed to a real number in index units, CMA-ES (the ``cma`` package) moves the
relaxed vector, and every candidate is *rounded to the grid before it is scored*, so
each score belongs to a chromosome the controller file can hold. Genes with few
levels (the paper's 3 bid and 7 Q levels) are declared integer variables, for which
``cma`` keeps a floor on the step size so that the search does not freeze between
two grid points; genes on fine grids (the bounds, or a ``fine`` tree) need no floor.

Why a continuous optimiser on an integer problem: the score is a smooth-ish function
of the Q levels and bounds between the jumps of the settling time, the genes are
strongly coupled (every rule of a Q system acts on the same weight), and CMA-ES learns
that coupling, where the GA's per-gene mutations do not. Measured on the paper's arm
(docs/design.md, "Training search"): 60,000 evaluations of this stage reach 0.880
where the island GA needed 150,000 for 0.903.

The stage restarts with a doubled population when a strategy stops (IPOP), and returns
its best distinct chromosomes, which seed the GA's islands.

A stage of 400,000 evaluations takes most of a default run (12 to 25 minutes on 2
cores, by machine; about an hour under the hold rule with a delay). So that a stop
inside it loses at most a minute, the stage keeps a journal (:class:`StageJournal`) of
every batch it scored, and a resumed run replays it: the stage is a deterministic
function of its settings and of the scores it is told, so feeding the recorded scores
back reproduces its state bit for bit, at the cost of ``cma``'s own arithmetic only
(docs/conventions.md §6).
"""

from __future__ import annotations

import hashlib
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from .errors import ArtifactError

if TYPE_CHECKING:
    from .training import GAState, GeneticAlgorithm

__all__ = [
    "INTEGER_LEVELS",
    "CMAOutcome",
    "JournalledScores",
    "StageJournal",
    "cma_search",
    "seed_islands",
]

#: Genes with at most this many levels are ``cma`` integer variables (a step-size floor).
INTEGER_LEVELS = 64
#: What a converged instance does (``GASettings.cma_restart``): "ipop", start again
#: from the stage's start with a doubled population; "local", start again at its own
#: best chromosome with step :data:`LOCAL_RESTART_SIGMA` and the same population.
CMA_RESTARTS = ("ipop", "local")
#: Step of a local restart, as a fraction of each gene's range: the step of a
#: specialist refined from a trained tree (docs/design.md, "Training search").
LOCAL_RESTART_SIGMA = 0.05


@dataclass
class CMAOutcome:
    """What the stage found: its best distinct chromosomes (searched genes), best first."""

    genes: np.ndarray  # (k, n_searched) int64
    scores: np.ndarray  # (k,)
    evaluations: int
    restarts: int
    #: ``(evaluations, best score)`` after every CMA iteration.
    history: list[tuple[int, float]] = field(default_factory=list)
    #: ``(evaluations, what happened)``: each restart and each cut of the race, in order
    #: (the evaluations done when it happened), to read a stage's trajectory by.
    events: list[tuple[int, str]] = field(default_factory=list)


@dataclass
class StageJournal:
    """The batches the CMA-ES stage has scored so far, in order (saved as a checkpoint).

    Batch ``i`` had ``sizes[i]`` chromosomes whose bytes hash to ``digests[i]``
    (BLAKE2b, 8 bytes); its scores and ranking values are the next ``sizes[i]``
    entries of ``scores`` and ``order``. ``seconds``: wall time the stage has spent,
    over every session.
    """

    sizes: np.ndarray  # (batches,) int64
    digests: np.ndarray  # (batches,) uint64
    scores: np.ndarray  # (sum(sizes),) float64
    order: np.ndarray  # (sum(sizes),) float64
    seconds: float = 0.0

    @classmethod
    def empty(cls) -> StageJournal:
        """A journal of no batch."""
        return cls(
            np.zeros(0, np.int64), np.zeros(0, np.uint64), np.zeros(0), np.zeros(0), 0.0
        )

    def check(self, where: str) -> None:
        """Refuse a journal whose arrays do not fit together, naming the file."""
        ok = (
            self.sizes.ndim == 1
            and self.digests.shape == self.sizes.shape
            and self.sizes.dtype.kind in "iu"
            and self.digests.dtype == np.uint64
            and bool(np.all(self.sizes > 0))
            and self.scores.shape == (int(self.sizes.sum()),)
            and self.order.shape == self.scores.shape
            and self.scores.dtype.kind == "f"
            and self.order.dtype.kind == "f"
            and isinstance(self.seconds, float)
            and np.isfinite(self.seconds)
        )
        if not ok:
            raise ArtifactError(f"{where} is not a consistent CMA-ES journal")


def _batch_digest(genes: np.ndarray) -> int:
    blob = np.ascontiguousarray(genes, dtype=np.int64).tobytes()
    return int.from_bytes(hashlib.blake2b(blob, digest_size=8).digest(), "little")


class JournalledScores:
    """``score(genes) -> (scores, ranking values)`` through a :class:`StageJournal`.

    The first calls are answered from ``journal`` (each batch must be the one recorded,
    or the journal belongs to another stage and is refused); later ones are scored by
    ``score`` and recorded. ``save(journal)`` is called at most every ``every`` seconds
    of new scoring, and by :meth:`flush`.
    """

    def __init__(
        self,
        score: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]],
        journal: StageJournal | None = None,
        save: Callable[[StageJournal], None] | None = None,
        *,
        every: float = 60.0,
        where: str = "the CMA-ES journal",
    ) -> None:
        old = journal if journal is not None else StageJournal.empty()
        old.check(where)
        self._score, self._save, self._every, self._where = score, save, every, where
        self._old = old
        self._ends = np.cumsum(old.sizes)
        self._sizes: list[int] = old.sizes.tolist()
        self._digests: list[int] = old.digests.tolist()
        self._scores: list[np.ndarray] = [old.scores]
        self._order: list[np.ndarray] = [old.order]
        self._next = 0
        self._t0 = time.monotonic()
        self._saved = self._t0

    @property
    def seconds(self) -> float:
        """Wall time of the stage so far, over every session."""
        return float(self._old.seconds + time.monotonic() - self._t0)

    def __call__(self, genes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        i, n, digest = self._next, len(genes), _batch_digest(genes)
        if i < len(self._old.sizes):
            if self._sizes[i] != n or self._digests[i] != digest:
                raise ArtifactError(
                    f"{self._where} does not replay: batch {i} differs from the one it "
                    "recorded (another version of the search wrote it); delete it to "
                    "redo the stage"
                )
            self._next += 1
            lo = int(self._ends[i]) - n
            return self._old.scores[lo : lo + n].copy(), self._old.order[lo : lo + n].copy()
        scores, order = (np.asarray(a, dtype=float).reshape(n) for a in self._score(genes))
        self._sizes.append(n)
        self._digests.append(digest)
        self._scores.append(scores.copy())
        self._order.append(order.copy())
        self._next += 1
        if self._save is not None and time.monotonic() - self._saved >= self._every:
            self.flush()
        return scores, order

    def journal(self) -> StageJournal:
        """Everything scored so far, the replayed batches included."""
        return StageJournal(
            np.asarray(self._sizes, dtype=np.int64),
            np.asarray(self._digests, dtype=np.uint64),
            np.concatenate(self._scores),
            np.concatenate(self._order),
            self.seconds,
        )

    def flush(self) -> None:
        """Save the journal now (if there is a ``save`` and something new to save)."""
        if self._save is not None and len(self._sizes) > len(self._old.sizes):
            self._save(self.journal())
        self._saved = time.monotonic()


class _Archive:
    """The ``keep`` best distinct chromosomes seen so far."""

    def __init__(self, keep: int) -> None:
        self.keep = keep
        self.items: dict[bytes, tuple[float, np.ndarray]] = {}

    def add(self, genes: np.ndarray, scores: np.ndarray) -> None:
        for g, s in zip(genes, scores, strict=True):
            key = g.tobytes()
            if key not in self.items:
                self.items[key] = (float(s), g.copy())
        if len(self.items) > 4 * self.keep:
            self._trim()

    def _trim(self) -> None:
        # Stable order (score, then bytes) keeps the stage deterministic under ties.
        best = sorted(self.items.items(), key=lambda kv: (kv[1][0], kv[0]))[: self.keep]
        self.items = dict(best)

    def best(self) -> tuple[np.ndarray, np.ndarray]:
        self._trim()
        rows = list(self.items.values())
        return np.array([g for _, g in rows], dtype=np.int64), np.array([s for s, _ in rows])


#: ``make(seed_offset, popsize, mean, sigma)``: a new ``cma`` instance (``mean`` None
#: for the stage's start, ``sigma`` None for its step).
_Make = Callable[[int, int, "np.ndarray | None", "float | None"], Any]


class _Strategy:
    """One CMA-ES instance of the race, restarted when it stops: with a doubled
    population from the start (``ipop``), or at its best so far (``local``)."""

    def __init__(self, make: _Make, index: int, popsize: int, restart: str = "ipop") -> None:
        self.make = make
        self.index = index
        self.restart = restart
        self.restarts = 0
        self.best = np.inf
        #: The instance's best chromosome so far (over its restarts).
        self.best_genes: np.ndarray | None = None
        self.es = make(index * 100 + 1, popsize, None, None)

    def ask(self) -> np.ndarray:
        if self.es.stop():
            self.restarts += 1
            offset = self.index * 100 + self.restarts + 1
            pop = int(self.es.popsize)
            if self.restart == "local" and self.best_genes is not None:
                self.es = self.make(offset, pop, self.best_genes, LOCAL_RESTART_SIGMA)
            else:
                self.es = self.make(offset, 2 * pop, None, None)
        return np.array(self.es.ask())

    def tell(self, x: np.ndarray, order: np.ndarray, genes: np.ndarray, scores: np.ndarray) -> None:
        """Pass the ranking values on to ``cma``; keep the best finite score's genes."""
        self.es.tell(list(x), order.tolist())
        ok = np.flatnonzero(np.isfinite(scores))
        if ok.size:
            j = ok[int(np.argmin(scores[ok]))]
            if scores[j] < self.best:
                self.best, self.best_genes = float(scores[j]), genes[j].copy()


def cma_search(
    evaluate: Callable[[np.ndarray], np.ndarray],
    cardinality: np.ndarray,
    *,
    evaluations: int,
    seed: int,
    popsize: int = 0,
    sigma: float = 0.3,
    keep: int = 8,
    strategies: int = 1,
    rank: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]] | None = None,
    progress: Callable[[int, int, float], None] | None = None,
    start: np.ndarray | None = None,
    restart: str = "ipop",
) -> CMAOutcome:
    """Minimise ``evaluate`` over integer chromosomes with raced, restarted CMA-ES.

    ``strategies`` independent CMA-ES instances start together (their candidates
    scored in one batch); the budget is cut into ``log2(strategies) + 1`` equal phases,
    and after each phase the worse half of the instances (by their best score so far)
    stops: successive halving, so that one unlucky start does not decide the run.

    Parameters
    ----------
    evaluate : callable
        Scores (lower is better) of a batch of chromosomes (rows of integers,
        gene ``k`` in ``[0, cardinality[k])``).
    cardinality : numpy.ndarray of int
        Levels per gene.
    evaluations : int
        Budget: chromosomes scored in all (the last iteration may end past it by
        less than one batch).
    seed : int
        Seeds ``cma``'s samplers (instance ``i``'s restart ``r`` uses
        ``seed * 1000 + 100 i + r + 1``): the stage is a deterministic function of its
        arguments.
    popsize : int
        Population of each instance; 0 for ``cma``'s default, which with integer
        variables is ``6 + 3 (ln n + ln n_int)`` (34 for the odd genome's 116 genes,
        108 of them integer).
    sigma : float
        Initial step size, as a fraction of each gene's range.
    keep : int
        Chromosomes returned.
    strategies : int
        Instances raced (a power of two; 1 = one restarted CMA-ES).
    rank : callable, optional
        ``rank(genes) -> (scores, ranking_values)``: CMA-ES ranks candidates by the
        second array (e.g. a smoothed cost) while the archive keeps the first.
    progress : callable, optional
        ``progress(evaluations_done, budget, best_score)`` after every iteration.
    start : numpy.ndarray of int, optional
        A chromosome to start every instance from (default: the middle of every
        gene's range), e.g. a trained tree that a specialist refines.
    restart : str
        A stopped instance starts again from ``start`` with a doubled population
        (``"ipop"``) or at its own best chromosome with step
        :data:`LOCAL_RESTART_SIGMA` and the same population (``"local"``).

    Returns
    -------
    CMAOutcome
    """
    import cma
    from threadpoolctl import threadpool_limits

    if strategies < 1 or strategies & (strategies - 1):
        raise ValueError(f"strategies must be a power of two, got {strategies}")
    if restart not in CMA_RESTARTS:
        raise ValueError(f"restart must be one of {', '.join(CMA_RESTARTS)}, got {restart!r}")
    card = np.asarray(cardinality, dtype=np.int64)
    top = (card - 1).astype(float)
    integer = [int(i) for i in np.flatnonzero(card <= INTEGER_LEVELS)]
    if start is None:
        mean0 = top / 2.0
    else:
        mean0 = np.asarray(start, dtype=float).reshape(-1)
        if mean0.shape != top.shape or np.any(mean0 < 0) or np.any(mean0 > top):
            raise ValueError("start must be a chromosome of this genome (one gene per level)")

    def make(offset: int, pop: int, mean: np.ndarray | None, step: float | None) -> Any:
        opts: dict[str, object] = {
            # Half a level beyond each end, so the end levels are as wide as the rest.
            "bounds": [list(-0.49 + 0 * top), list(top + 0.49)],
            "CMA_stds": list(np.maximum(top, 1.0)),
            "integer_variables": integer,
            "seed": int(seed) * 1000 + offset,
            # No output files and no printing: the job owns progress and outputs.
            "verbose": -9,
            "verb_log": 0,
            "verb_disp": 0,
        }
        if pop:
            opts["popsize"] = pop
        centre = mean0 if mean is None else np.asarray(mean, dtype=float)
        return cma.CMAEvolutionStrategy(
            list(centre), float(sigma if step is None else step), opts
        )

    def snap(x: np.ndarray) -> np.ndarray:
        return np.clip(np.rint(x), 0, top).astype(np.int64)

    # CMA-ES decomposes its covariance (an eigh of n_genes²) every iteration. Threaded
    # BLAS buys nothing at this size and, when the cores are busy (the engine's threads,
    # other jobs), costs up to 15x (25 ms against 1.8 ms for 116 genes on this project's
    # 2-core machine); one thread also makes the stage independent of the core count.
    with threadpool_limits(limits=1, user_api="blas"):
        archive = _Archive(keep)
        done, best = 0, np.inf
        if start is not None:
            # The start is scored and kept: a refinement never ends worse than it began.
            first = snap(mean0)[None]
            score0 = np.asarray(evaluate(first), dtype=float)
            if np.isfinite(score0[0]):
                archive.add(first, score0)
                best = float(score0[0])
            done = 1
        return _race(
            make,
            snap,
            evaluate,
            rank,
            progress,
            evaluations,
            strategies,
            int(popsize),
            archive,
            done,
            best,
            restart,
        )


def _race(
    make: _Make,
    snap: Callable[[np.ndarray], np.ndarray],
    evaluate: Callable[[np.ndarray], np.ndarray],
    rank: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]] | None,
    progress: Callable[[int, int, float], None] | None,
    evaluations: int,
    strategies: int,
    popsize: int,
    archive: _Archive,
    done: int,
    best: float,
    restart: str = "ipop",
) -> CMAOutcome:
    """The successive-halving race of :func:`cma_search` (its arguments, prepared)."""
    alive = [_Strategy(make, i, popsize, restart) for i in range(strategies)]
    phases = strategies.bit_length()  # log2(strategies) + 1
    history: list[tuple[int, float]] = []
    events: list[tuple[int, str]] = []
    while done < evaluations:
        # Successive halving: phase k (log2 of the instances stopped so far) ends at
        # (k + 1) / phases of the budget, and then the worse half stops.
        k = strategies.bit_length() - len(alive).bit_length()
        if len(alive) > 1 and done >= evaluations * (k + 1) // phases:
            ranked = sorted(alive, key=lambda st: (st.best, st.index))
            alive = ranked[: len(alive) // 2]
            for st in ranked[len(alive) :]:
                events.append((done, f"instance {st.index} stops (race cut, best {st.best:.6g})"))
            continue
        before = [st.restarts for st in alive]
        xs = [st.ask() for st in alive]
        for st, r0, xi in zip(alive, before, xs, strict=True):
            if st.restarts != r0:
                what = f"instance {st.index} restarts ({st.restart}, popsize {len(xi)})"
                events.append((done, what))
        x = np.concatenate(xs)
        genes = snap(x)
        if rank is None:
            scores = np.asarray(evaluate(genes), dtype=float)
            order = scores
        else:
            scores, order = (np.asarray(a, dtype=float) for a in rank(genes))
        # A non-finite score (a run that could not finish) ranks last and is never kept.
        ok = np.isfinite(scores)
        order = np.where(ok & np.isfinite(order), order, np.inf)
        pos = 0
        for st, xi in zip(alive, xs, strict=True):
            sl = slice(pos, pos + len(xi))
            st.tell(xi, order[sl], genes[sl], scores[sl])
            pos += len(xi)
        archive.add(genes[ok], scores[ok])
        done += len(genes)
        if ok.any():
            best = min(best, float(scores[ok].min()))
        history.append((done, best))
        if progress:
            progress(min(done, evaluations), evaluations, best)
    genes, scores = archive.best()
    restarts = sum(st.restarts for st in alive)
    return CMAOutcome(genes, scores, done, restarts, history, events)


def seed_islands(
    ga: GeneticAlgorithm,
    state: GAState,
    progress: Callable[[int, int, float], None] | None = None,
    *,
    journal: StageJournal | None = None,
    save_journal: Callable[[StageJournal], None] | None = None,
) -> CMAOutcome:
    """Run the CMA-ES stage of ``ga``'s settings and seed its islands with what it found.

    The stage's best distinct chromosomes (two per island) are dealt round the islands,
    each replacing an island's worst; the run's best follows. A pure function of the
    settings (the samplers are seeded from ``settings.seed``) and of the scores, so a
    run killed during the stage goes on exactly as if never stopped: with
    ``save_journal`` every scored batch is recorded (saved about once a minute and when
    the stage ends or is interrupted), and a ``journal`` so saved is replayed first.
    Returns the stage's outcome (its trajectory: ``history`` and ``events``).
    """
    s = ga.settings
    with_smooth = None
    if s.cma_smooth:
        with_smooth = getattr(ga.full_evaluator, "with_smooth", None)
        if with_smooth is None:
            raise ValueError("cma_smooth needs an Evaluator (its with_smooth scores)")

    def score(g: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if with_smooth is not None:
            a, b = with_smooth(ga.genome.expand(g))
            return np.asarray(a, dtype=float), np.asarray(b, dtype=float)
        scores = np.asarray(ga.evaluate(g), dtype=float)
        return scores, scores

    rec = JournalledScores(score, journal, save_journal)
    try:
        found = cma_search(
            lambda g: rec(g)[0],
            ga.card,
            evaluations=s.cma_evaluations,
            seed=s.seed,
            popsize=s.cma_popsize,
            keep=2 * s.islands,
            strategies=s.cma_strategies,
            # Without cma_smooth the ranking values are the scores themselves, which
            # is what cma_search does without ``rank``: the same stage either way.
            rank=rec,
            progress=progress,
            start=state.start_genes if state.start_genes.size else None,
            sigma=float(s.cma_sigma),
            restart=s.cma_restart,
        )
    finally:
        # Also on Ctrl-C or SIGTERM: the next session replays what was scored.
        rec.flush()
    for k, (g, sc) in enumerate(zip(found.genes, found.scores, strict=True)):
        isl = state.islands[k % len(state.islands)]
        worst = int(np.argmax(isl.scores))
        isl.genes[worst] = g
        isl.scores[worst] = sc
    state.evaluations += found.evaluations
    state.cma_done = True
    state.cma_evaluations = found.evaluations
    state.cma_score = float(found.scores[0]) if len(found.scores) else float("inf")
    # Over every session of the stage (a replayed journal brings its own time).
    state.cma_seconds = rec.seconds
    state.seconds += state.cma_seconds
    ga.update_best(state)
    # Generation 0's row now describes the seeded islands.
    state.history.pop()
    ga.record_history(state)
    return found
