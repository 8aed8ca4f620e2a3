"""Where a CMA-ES stage's time goes: scoring against ``cma``, and the runs that never settle.

Run by hand (not in CI)::

    OPENBLAS_NUM_THREADS=1 python benchmarks/stage.py [--evaluations 12000]
        [--strategies 1] [--start models/gflqr_planar2dof_default.json --sigma 0.05]

This runs a short stage of the default search (`gflqr_cas.cmaes.cma_search`, the odd
genome, local restarts, one case per mirror class) on the paper's arm. It scores each
batch through the same Evaluator calls as training.

It prints two things:

- **The split of an iteration's wall time**, all measured in the same run: scoring the
  batch (the engine and the Evaluator's arrays), and the rest (`cma`'s `ask` and
  `tell`, the rounding, the archive).
- **The closed-loop steps**: the share spent in runs that end unsettled (at `t_max`),
  and, for a cap of K steps on a run that has not yet settled, the share of steps the
  cap would save and how many settled runs it would cut short.

The second is an estimate of a lever (docs/design.md, "Keeping both cores busy"). It
would change the search: capped runs cost less, and so rank differently. That is why it
is measured here and not built.

Started from ``--start`` (a controller file, centre of the stage at step ``--sigma``)
it measures the converged regime of the stage's second half. Without a start it
measures the first iterations from the middle of the gene ranges.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from gflqr_cas.artifacts import load_controller
from gflqr_cas.baseline import compute_baseline
from gflqr_cas.cmaes import cma_search
from gflqr_cas.dynamics import build_system
from gflqr_cas.fitness import Evaluator
from gflqr_cas.fuzzy import tree_shape
from gflqr_cas.genome import Genome
from gflqr_cas.scenarios import training_cases

CAPS = (200, 300, 400)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--evaluations", type=int, default=12000)
    ap.add_argument("--strategies", type=int, default=1, help="instances raced (1 or 2)")
    ap.add_argument("--start", default=None, help="controller file to start from")
    ap.add_argument("--sigma", type=float, default=0.3)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    system = build_system()
    cases = training_cases()
    ctrl = load_controller(args.start, system) if args.start else None
    shape = ctrl.shape if ctrl is not None else tree_shape("paper")
    genome = Genome(shape, "odd")
    start = None if ctrl is None else genome.reduce(np.asarray(ctrl.genes, dtype=np.int64))[0]
    ev = Evaluator(system, shape, cases, compute_baseline(system, cases), mirror=True)
    steps: list[np.ndarray] = []
    settled: list[np.ndarray] = []
    scoring = [0.0]

    def evaluate(genes: np.ndarray) -> np.ndarray:
        t0 = time.perf_counter()
        parts = ev._condition_costs(genome.expand(genes))
        scores = ev._mean_score(ev._ratios(parts))
        scoring[0] += time.perf_counter() - t0
        for res, _column, _n in parts:
            steps.append(np.asarray(res.steps, dtype=np.int64))
            settled.append(res.success)
        return scores

    # The split path must score as the Evaluator does, bit for bit.
    card = genome.gene_cardinality
    probe = (start if start is not None else (card - 1) // 2)[None]
    same = ev(genome.expand(probe)).tobytes() == evaluate(probe).tobytes()
    if not same:
        raise SystemExit("the benchmark's scoring differs from the Evaluator's")
    steps.clear()
    settled.clear()
    scoring[0] = 0.0

    t0 = time.perf_counter()
    out = cma_search(
        evaluate,
        card,
        evaluations=args.evaluations,
        seed=args.seed,
        strategies=args.strategies,
        restart="local",
        start=start,
        sigma=args.sigma,
    )
    wall = time.perf_counter() - t0
    iterations = len(out.history)
    rest = wall - scoring[0]
    print(
        f"{out.evaluations} evaluations in {iterations} iterations, {wall:.1f} s "
        f"({out.evaluations / wall:.0f} evaluations/s, {os.cpu_count()} cores, "
        f"{ev.engine.threads} engine threads); best {out.scores[0]:.4f}"
    )
    print(
        f"per iteration: {wall / iterations * 1e3:.1f} ms, scoring "
        f"{scoring[0] / iterations * 1e3:.1f} ms ({scoring[0] / wall:.1%}), cma and the "
        f"rest {rest / iterations * 1e3:.1f} ms ({rest / wall:.1%})"
    )
    st = np.concatenate(steps)
    ok = np.concatenate(settled)
    total = int(st.sum())
    print(
        f"{st.size} runs, mean {st.mean():.0f} steps (median {int(np.median(st))}); "
        f"{(~ok).mean():.1%} of runs end unsettled and take {st[~ok].sum() / total:.1%} "
        "of the steps"
    )
    for k in CAPS:
        saved = int(np.maximum(st[~ok] - k, 0).sum())
        cut = int((ok & (st > k)).sum())
        print(
            f"cap at {k} steps: saves {saved / total:.1%} of the steps; cuts short "
            f"{cut} settled runs ({cut / st.size:.2%})"
        )


if __name__ == "__main__":
    main()
