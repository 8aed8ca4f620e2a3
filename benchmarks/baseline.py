"""Is the per-case optimal static LQR really optimal? Re-optimise with 10x the budget.

Run by hand: ``python benchmarks/baseline.py [--cases 10] [--factor 10]``. Computes the
default baseline, then re-optimises ``--cases`` evenly spread cases with ``--factor``
times the budget of every stage (grid scan, CMA-ES, polish) under other seeds, and
prints how much each improved. The baseline is trusted when no case improves by more
than 1 %.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace

import numpy as np

from gflqr_cas.baseline import BaselineSettings, compute_baseline, optimise, static_lqr_engine
from gflqr_cas.dynamics import build_system
from gflqr_cas.scenarios import training_cases


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--cases", type=int, default=10)
    ap.add_argument("--factor", type=int, default=10)
    args = ap.parse_args()
    system = build_system()
    cases = training_cases()
    default = BaselineSettings()
    t0 = time.perf_counter()
    base = compute_baseline(system, cases, default)
    print(
        f"default baseline: mean J {base.cost.mean():.5f} ({time.perf_counter() - t0:.1f} s, "
        f"budget {default.budget} runs per case)"
    )
    pick = np.linspace(0, len(cases) - 1, args.cases).round().astype(int)
    sub = [cases[i] for i in pick]
    eng = static_lqr_engine(system)
    worst = 0.0
    for seed in (11, 12):
        # Every stage gets `factor` times its runs: the grid scan too (its points per
        # axis grow by factor^(1/4)), since the grid is what finds the basins.
        big = replace(
            default,
            grid=round(default.grid * args.factor**0.25),
            generations=default.generations * args.factor,
            polish_generations=default.polish_generations * args.factor,
            seed=seed,
        )
        t0 = time.perf_counter()
        _z, j = optimise(system, sub, big, eng)
        dt = time.perf_counter() - t0
        gain = (base.cost[pick] - j) / base.cost[pick]
        worst = max(worst, float(gain.max()))
        print(f"seed {seed}: budget {big.budget} runs per case, {dt:.1f} s")
        for i, g in zip(pick, gain, strict=True):
            print(
                f"  case {i:2d} {cases[i].label:<20} J* {base.cost[i]:.5f} -> "
                f"{base.cost[i] * (1 - g):.5f}  improvement {100 * g:+.3f} %"
            )
    print(f"largest improvement: {100 * worst:.3f} % ({'OK' if worst <= 0.01 else 'ABOVE 1 %'})")


if __name__ == "__main__":
    main()
