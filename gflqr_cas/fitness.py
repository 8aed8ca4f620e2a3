"""Fitness of a GF-LQR tree: mean ``J / J_LQR*`` over the cases, on the compiled engine.

:class:`Evaluator` is what the GA, the local search, ``polish`` and the reports call to
score chromosomes; one or more run conditions (e.g. delays), each against its own
baseline, and optionally one case per mirror class (docs/conventions.md §6, §9).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence

import numpy as np

from .baseline import Baseline
from .dynamics import System
from .engine import Engine
from .fuzzy import TreeShape
from .genome import decode_vectors
from .loop import BatchResult, ClosedLoop
from .scenarios import Case, case_arrays
from .search import mirror_classes, representatives

#: An injectable ``map(function, chunks)`` (a Dask client's, for instance).
Map = Callable[..., Iterable[BatchResult]]


#: Engine pieces per thread in a batch (:meth:`Evaluator._piece_size`).
PIECES_PER_THREAD = 4


class Evaluator:
    """Scores chromosomes: mean over cases of ``J / J_LQR*`` on the compiled engine.

    With ``conditions``, a list of ``(loop, baseline)`` pairs (a
    :class:`~gflqr_cas.loop.ClosedLoop` or its engine, and the baseline optimised under
    the same run settings, e.g. one per ``delay_steps``), every chromosome runs the
    cases under each condition against that condition's own ``J_LQR*``; the score is
    the mean over conditions of their mean ratios (docs/conventions.md §9), which is
    the mean of all ratios, as every condition has the same cases. Without them the
    one condition is ``(engine or the system's GF-LQR loop, baseline)``.

    ``plants`` gives each condition its plant scale factors (``[k_m1..k_mn,
    k_l1..k_ln]``, default ones): the same law on a lighter or heavier arm, against
    that condition's baseline, e.g. the nominal one, so that training sees where a
    one-sample delay's margin is smallest (docs/conventions.md §9).

    With ``mirror`` (mirror-symmetric trees on a plant without gravity), each
    condition runs one case per mirror class and gives every case its class's ratio
    (docs/conventions.md §6, ``mirror_cases``).
    """

    def __init__(
        self,
        system: System,
        shape: TreeShape,
        cases: list[Case],
        baseline: Baseline | None,
        *,
        engine: Engine | None = None,
        map: Map | None = None,
        chunk: int = 1024,
        mirror: bool = False,
        conditions: Sequence[tuple[ClosedLoop | Engine, Baseline]] | None = None,
        plants: Sequence[Sequence[float] | np.ndarray] | None = None,
    ) -> None:
        self.shape = shape
        if conditions is None:
            if baseline is None:
                raise ValueError("an Evaluator needs a baseline or conditions")
            conditions = [(engine or ClosedLoop.gflqr(system, shape).engine(), baseline)]
        self.x0, self.xs = case_arrays(cases)
        # Only where the mirror map is a symmetry of the plant (no gravity).
        mirror = mirror and not any(g != 0.0 for g in system.cfg.plant.gravity)
        self.conditions: list[tuple[Engine, np.ndarray, np.ndarray, np.ndarray]] = []
        for loop, table in conditions:
            ref = np.asarray(table.cost, dtype=float)
            if ref.shape != (len(cases),):
                raise ValueError("the baseline does not match the cases")
            eng = loop.engine() if isinstance(loop, ClosedLoop) else loop
            if mirror:
                rep, column = representatives(mirror_classes(cases, ref))
            else:
                rep, column = np.arange(len(cases)), np.arange(len(cases))
            self.conditions.append((eng, ref, rep, column))
        # Plant scale factors per condition ([k_m1..k_mn, k_l1..k_ln], as the
        # robustness study draws them); the nominal arm unless given.
        if plants is None:
            self.plants = [np.ones(eng.nplant) for eng, *_ in self.conditions]
        else:
            self.plants = [np.asarray(k, dtype=float) for k in plants]
            if len(self.plants) != len(self.conditions) or any(
                k.shape != (eng.nplant,) or not np.all(np.isfinite(k) & (k > 0))
                for k, (eng, *_) in zip(self.plants, self.conditions, strict=False)
            ):
                raise ValueError(
                    "plants: one vector of positive plant factors per condition, "
                    f"{self.conditions[0][0].nplant} each"
                )
        # The first condition's, for callers that score one condition.
        self.engine, self.ref, self.rep, self.column = self.conditions[0]
        self.map = map
        self.chunk = chunk
        #: Closed-loop steps simulated by this evaluator so far (all conditions): the
        #: work a generation did, which a progress bar's time left is predicted from.
        self.steps_run = 0

    def _condition_costs(self, genes: np.ndarray) -> list[tuple[BatchResult, np.ndarray, int]]:
        """Per condition: the engine's results (chromosome-major), the case columns
        and the chromosome count."""
        g = np.atleast_2d(genes)
        vecs = decode_vectors(self.shape, g)
        n_ind = len(g)
        out = []
        for (engine, _ref, rep, column), plant in zip(self.conditions, self.plants, strict=True):
            n_cases = len(rep)
            n_runs = n_ind * n_cases
            chunk = self._piece_size(n_runs, engine.threads)
            res = engine.run(
                np.tile(self.x0[rep], (n_ind, 1)),
                np.tile(self.xs[rep], (n_ind, 1)),
                np.repeat(vecs, n_cases, axis=0),
                plant,
                chunk=chunk,
                map=self.map,
            )
            self.steps_run += int(res.steps.sum())
            out.append((res, column, n_ind))
        return out

    def _piece_size(self, n_runs: int, threads: int) -> int:
        """Runs per engine piece; results do not depend on it (runs are independent).

        On the engine's threads: equal pieces, a multiple of the threads in number and
        at least ``PIECES_PER_THREAD`` per thread. Pieces of at most ``chunk`` runs
        split ``n`` runs unevenly (1,024 + 1,024 + 832 runs over two threads left one
        idle for a fifth of each CMA-ES batch), and runs differ in length (a hopeless
        tree runs to ``t_max``, ten times a good one), so several smaller pieces per
        thread, taken as threads free up, even the load out. With an injected ``map``
        (a Dask cluster) each piece is a task: at most ``chunk`` runs, split over at
        least ``threads`` pieces, as before.
        """
        t = max(1, threads)
        if self.map is not None:
            return max(1, min(self.chunk, -(-n_runs // t)))
        pieces = t * max(PIECES_PER_THREAD, -(-n_runs // (t * self.chunk)))
        return max(1, -(-n_runs // pieces))

    def _ratios(
        self, parts: list[tuple[BatchResult, np.ndarray, int]], field: str = "cost"
    ) -> list[np.ndarray]:
        """``field / J_LQR*`` per (chromosome, case) from :meth:`_condition_costs`."""
        return [
            getattr(res, field).reshape(n_ind, -1)[:, column] / cond[1]
            for (res, column, n_ind), cond in zip(parts, self.conditions, strict=True)
        ]

    @staticmethod
    def _mean_score(ratios: list[np.ndarray]) -> np.ndarray:
        """Mean over the cases, then over the conditions (one score per chromosome)."""
        if len(ratios) == 1:
            return ratios[0].mean(axis=1)
        return np.mean(np.stack([r.mean(axis=1) for r in ratios]), axis=0)

    def condition_ratios(self, genes: np.ndarray) -> list[np.ndarray]:
        """``J / J_LQR*`` per (chromosome, case), one array per condition."""
        return self._ratios(self._condition_costs(genes))

    def with_smooth(self, genes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Scores of a batch and the same mean with ``cost_smooth`` (the cost with the
        interpolated settling time, without ``dt`` steps: a ranking aid for CMA-ES),
        from one set of runs."""
        parts = self._condition_costs(genes)
        return (
            self._mean_score(self._ratios(parts)),
            self._mean_score(self._ratios(parts, "cost_smooth")),
        )

    def ratios(self, genes: np.ndarray) -> np.ndarray:
        """``J / J_LQR*`` per (chromosome, case), the conditions side by side."""
        return np.concatenate(self.condition_ratios(genes), axis=1)

    def __call__(self, genes: np.ndarray) -> np.ndarray:
        """Scores (lower is better) of a batch of chromosomes."""
        return self._mean_score(self.condition_ratios(genes))
