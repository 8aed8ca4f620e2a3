"""Search helpers beside the GA: mirror-pair case reduction and coordinate descent.

Mirror pairs
    The 88 training cases are 44 mirror-image pairs (``docs/conventions.md §3``; see
    :mod:`gflqr_cas.genome`). A mirror-symmetric tree (``odd`` or ``even``) treats both
    cases of a pair alike, so its cost on one is its cost on the other (to rounding:
    measured 3e-15 for settled runs): the search needs one case per pair (40 of the
    88, as some pairs are also shifts of each other), under half the closed-loop runs.
    :func:`mirror_classes` finds the classes from the cases themselves and checks the
    baseline agrees, so nothing is assumed about the case grid.
Coordinate descent
    :func:`coordinate_sweep` visits each gene in a given order, tries all its
    alternatives in one batch and keeps the best if it lowers the score: the memetic
    step of the default search and the ``polish`` command's loop
    (:func:`local_search`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING

import numpy as np

from .fuzzy import TreeShape
from .genome import Genome, n_genes
from .scenarios import Case

if TYPE_CHECKING:
    from .baseline import Baseline

Score = Callable[[np.ndarray], np.ndarray]

#: Steps a bound gene (an index into the fine bounds grid) tries around its value.
BOUND_STEPS = (-10, -5, -2, -1, 1, 2, 5, 10)
#: A consequent gene with more levels than this (the ``fine`` tree's 1,001) tries
#: :data:`FINE_STEPS` around its value instead of every level.
FINE_LEVELS = 64
#: Steps of such a gene, and of a bound gene on a grid finer than the paper's.
FINE_STEPS = (-100, -30, -10, -3, -1, 1, 3, 10, 30, 100)
#: The paper's bound grid (81 points); a finer one steps by :data:`FINE_STEPS`.
_PAPER_BOUND_GRID = TreeShape().bound_grid


def mirror_classes(
    cases: Sequence[Case], reference: np.ndarray | None = None, rtol: float = 1e-9
) -> np.ndarray:
    """Per case, the first case that is the same problem under the mirror map or a shift.

    The dynamics and the tree see joint 1 only through its error, so two cases are the
    same problem when their joint-1 moves are equal and their joint-2 start and target
    are too (a shift of joint 1), and a mirror-symmetric tree also treats alike the
    image under ``x → −x`` (every one of the three negated). In the default grid that
    makes 36 mirror pairs and 4 classes of four (the cases that do not move joint 1).
    With ``reference`` (per-case baseline costs), a class whose costs differ by more
    than ``rtol`` is not used (each of its cases stands alone).
    """
    n = len(cases)
    lead = np.arange(n)
    if n == 0:
        return lead
    # (joint-1 move, start and target of every other joint): for two joints
    # (Δθ1, θ2, θ2*), the paper's arm.
    key = np.array(
        [[c.target[0] - c.start[0], *c.start[1:], *c.target[1:]] for c in cases], dtype=float
    )
    for i in range(n):
        same = np.isclose(key, key[i], atol=1e-9, rtol=0.0).all(axis=1)
        same |= np.isclose(key, -key[i], atol=1e-9, rtol=0.0).all(axis=1)
        group = np.flatnonzero(same)
        if reference is not None and not np.allclose(
            reference[group], reference[i], rtol=rtol, atol=0.0
        ):
            continue
        lead[i] = group.min()
    return lead


def representatives(lead: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Cases to run (one per class) and, per case, its class's column among them."""
    rep, column = np.unique(lead, return_inverse=True)
    return rep, column


def alternatives(value: int, card: int, is_bound: bool) -> list[int]:
    """Values a local search tries for one gene: every level, or nearby grid points.

    A consequent gene tries every other level; a bound gene, and a consequent gene of
    more than :data:`FINE_LEVELS` levels, try the grid points a few steps away
    (:data:`BOUND_STEPS` on the paper's bound grid, :data:`FINE_STEPS` on finer ones).
    """
    if not is_bound and card <= FINE_LEVELS:
        return [v for v in range(card) if v != value]
    steps = BOUND_STEPS if is_bound and card <= _PAPER_BOUND_GRID else FINE_STEPS
    return sorted({min(max(value + s, 0), card - 1) for s in steps} - {value})


def coordinate_sweep(
    evaluate: Score,
    genes: np.ndarray,
    score: float,
    card: np.ndarray,
    is_bound: np.ndarray,
    order: np.ndarray,
    progress: Callable[[int, float], None] | None = None,
) -> tuple[np.ndarray, float, int]:
    """One greedy sweep over the genes in ``order``; first improvement per gene.

    Returns the chromosome, its score and the number of chromosomes evaluated.
    """
    best = np.array(genes, dtype=np.int64).copy()
    evaluations = 0
    for pos, k in enumerate(order):
        alts = alternatives(int(best[k]), int(card[k]), bool(is_bound[k]))
        if alts:
            cands = np.repeat(best[None, :], len(alts), axis=0)
            cands[:, k] = alts
            scores = evaluate(cands)
            evaluations += len(alts)
            j = int(np.argmin(scores))
            if scores[j] < score - 1e-12:
                best, score = cands[j].copy(), float(scores[j])
        if progress:
            progress(pos + 1, score)
    return best, score, evaluations


def local_search(
    shape: TreeShape,
    evaluate: Score,
    genes: np.ndarray,
    *,
    sweeps: int = 3,
    seed: int = 0,
    symmetry: str = "none",
    progress: Callable[[int, int, float], None] | None = None,
) -> tuple[np.ndarray, float, list[float]]:
    """Greedy coordinate descent on a chromosome (the ``polish`` command).

    Each sweep visits every searched gene in a seeded random order, evaluates all of
    its alternative values in one batch (every level of a consequent gene, nearby grid
    points of a bound gene) and keeps the best if it lowers the score. Stops early
    when a sweep improves nothing. ``evaluate`` scores full chromosomes and ``genes``
    is one; with ``symmetry`` ``odd`` or ``even`` the search moves only the genes of
    that mirror-symmetric space (:class:`~gflqr_cas.genome.Genome`), so the result
    stays in it, and ``genes`` must lie in it (``ValueError`` otherwise). Returns the
    full chromosome, its score and the score after each sweep.
    """
    genome = Genome(shape, symmetry)
    full = np.array(genes, dtype=np.int64).reshape(1, -1)
    if full.shape[1] != n_genes(shape):
        raise ValueError(f"expected {n_genes(shape)} genes, got {full.shape[1]}")
    if not genome.holds(full):
        raise ValueError(f"the chromosome is not {symmetry}-symmetric")

    def score_searched(g: np.ndarray) -> np.ndarray:
        return evaluate(genome.expand(g))

    rng = np.random.default_rng(seed)
    best = genome.reduce(full)[0]
    best_score = float(score_searched(best[None, :])[0])
    history = [best_score]
    n = len(best)
    for sweep in range(sweeps):
        before = best_score

        def report(done: int, s: float, sweep: int = sweep) -> None:
            if progress:
                progress(sweep * n + done, sweeps * n, s)

        best, best_score, _ = coordinate_sweep(
            score_searched,
            best,
            best_score,
            genome.gene_cardinality,
            genome.is_bound,
            rng.permutation(n),
            report,
        )
        history.append(best_score)
        if not best_score < before:
            break
    return genome.expand(best)[0], best_score, history


def seed_chromosomes(shape: TreeShape, baseline: Baseline, count: int) -> np.ndarray:
    """Chromosomes that reproduce typical optimal static LQR weights (a warm start).

    Each puts every Q-rule consequent at the middle level and centres the bounds on
    a quantile of the per-case optimal ``log10 q``; the GA then learns where to depart
    from constant weights. Bids start at zero.
    """
    from .fuzzy import TreeParams
    from .genome import bid_level_values, bound_values, encode, q_level_values

    grid = bound_values(shape)
    out = []
    quantiles = np.linspace(0.2, 0.8, max(count, 1))
    for qt in quantiles[:count]:
        centre = np.quantile(baseline.log10_q, qt, axis=0)
        lo = np.clip(centre - 1.0, shape.log10_min, shape.log10_max)
        hi = np.clip(centre + 1.0, shape.log10_min, shape.log10_max)
        lo_g = grid[np.abs(grid[:, None] - lo[None, :]).argmin(axis=0)]
        hi_g = grid[np.abs(grid[:, None] - hi[None, :]).argmin(axis=0)]
        bid_levels = bid_level_values(shape)
        q_levels = q_level_values(shape)
        params = TreeParams(
            bid_consequents=np.full(
                (shape.n_joints, shape.bid_rules), bid_levels[len(bid_levels) // 2]
            ),
            q_consequents=np.full((shape.n_q, shape.q_rules), q_levels[len(q_levels) // 2]),
            log10_bounds=np.stack([lo_g, hi_g], axis=1),
        )
        out.append(encode(shape, params))
    return np.array(out, dtype=np.int64)
