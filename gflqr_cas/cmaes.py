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
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

__all__ = ["INTEGER_LEVELS", "CMAOutcome", "cma_search"]

#: Genes with at most this many levels are ``cma`` integer variables (a step-size floor).
INTEGER_LEVELS = 64


@dataclass
class CMAOutcome:
    """What the stage found: its best distinct chromosomes (searched genes), best first."""

    genes: np.ndarray  # (k, n_searched) int64
    scores: np.ndarray  # (k,)
    evaluations: int
    restarts: int
    #: ``(evaluations, best score)`` after every CMA iteration.
    history: list[tuple[int, float]] = field(default_factory=list)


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


def cma_search(
    evaluate: Callable[[np.ndarray], np.ndarray],
    cardinality: np.ndarray,
    *,
    evaluations: int,
    seed: int,
    popsize: int = 0,
    sigma: float = 0.3,
    keep: int = 8,
    rank: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]] | None = None,
    progress: Callable[[int, int, float], None] | None = None,
) -> CMAOutcome:
    """Minimise ``evaluate`` over integer chromosomes with restarted CMA-ES.

    Parameters
    ----------
    evaluate : callable
        Scores (lower is better) of a batch of chromosomes (rows of integers,
        gene ``k`` in ``[0, cardinality[k])``).
    cardinality : numpy.ndarray of int
        Levels per gene.
    evaluations : int
        Budget: chromosomes scored in all (the last iteration may end past it by
        less than one population).
    seed : int
        Seeds ``cma``'s sampler (restart ``r`` uses ``seed * 1000 + r + 1``): the
        stage is a deterministic function of its arguments.
    popsize : int
        Population of the first strategy; 0 for ``cma``'s default ``4 + 3 ln n``.
    sigma : float
        Initial step size, as a fraction of each gene's range.
    keep : int
        Chromosomes returned.
    rank : callable, optional
        ``rank(genes) -> (scores, ranking_values)``: CMA-ES ranks candidates by the
        second array (e.g. a smoothed cost) while the archive keeps the first.
    progress : callable, optional
        ``progress(evaluations_done, budget, best_score)`` after every iteration.

    Returns
    -------
    CMAOutcome
    """
    import cma

    card = np.asarray(cardinality, dtype=np.int64)
    top = (card - 1).astype(float)
    integer = [int(i) for i in np.flatnonzero(card <= INTEGER_LEVELS)]
    archive = _Archive(keep)
    done = 0
    restarts = 0
    history: list[tuple[int, float]] = []
    best = np.inf
    pop = int(popsize)

    def snap(x: np.ndarray) -> np.ndarray:
        return np.clip(np.rint(x), 0, top).astype(np.int64)

    while done < evaluations:
        opts: dict[str, object] = {
            # Half a level beyond each end, so the end levels are as wide as the rest.
            "bounds": [list(-0.49 + 0 * top), list(top + 0.49)],
            "CMA_stds": list(np.maximum(top, 1.0)),
            "integer_variables": integer,
            "seed": int(seed) * 1000 + restarts + 1,
            # No output files and no printing: the job owns progress and outputs.
            "verbose": -9,
            "verb_log": 0,
            "verb_disp": 0,
        }
        if pop:
            opts["popsize"] = pop
        es = cma.CMAEvolutionStrategy(list(top / 2.0), float(sigma), opts)
        pop = int(es.popsize)
        while done < evaluations and not es.stop():
            x = np.array(es.ask())
            genes = snap(x)
            if rank is None:
                scores = np.asarray(evaluate(genes), dtype=float)
                order = scores
            else:
                scores, order = (np.asarray(a, dtype=float) for a in rank(genes))
            # A non-finite score (a run that could not finish) ranks last and is
            # never kept.
            ok = np.isfinite(scores)
            order = np.where(ok & np.isfinite(order), order, np.inf)
            es.tell(list(x), order.tolist())
            archive.add(genes[ok], scores[ok])
            done += len(genes)
            if ok.any():
                best = min(best, float(scores[ok].min()))
            history.append((done, best))
            if progress:
                progress(min(done, evaluations), evaluations, best)
        restarts += 1
        pop *= 2
    genes, scores = archive.best()
    return CMAOutcome(genes, scores, done, restarts - 1, history)
