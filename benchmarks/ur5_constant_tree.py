"""The shipped UR5 controller (models/gflqr_ur5.json): a constant tree at tuned static weights.

Run by hand from the repository root (not in CI; about 15 minutes on a loaded 2-core
machine, most of it building the 6-joint GF-LQR engine's C, which is then cached)::

    python benchmarks/ur5_constant_tree.py [--iterations 40] [-o models/gflqr_ur5.json]

What a GA run could not afford on the shared machine (docs/design.md, "Six joints: the
UR5 end to end"), made in two cheap steps:

1. CMA-ES (``cma``, seed 1, population 12) over one weight vector ``log10 q`` for all
   14 reach cases of ``models/ur5.toml``, minimising the mean ``J / J*`` of static LQR
   (``J*``: the shipped baseline), started from the inertia-scaled weights
   (``scenarios.inertia_scaled_log10_q`` at 6 rad/s), inside the tree's bound range;
2. the best, rounded to the tree's bound grid, as a constant GF-LQR tree (bounds
   ``lo = hi``, every Q consequent at the middle level, bids 0: ``Q`` is the same in
   every state), scored with the compiled GF-LQR engine and saved as a controller file.
"""

from __future__ import annotations

import argparse
import time

import cma
import numpy as np

from gflqr_cas.artifacts import make_controller, save_controller
from gflqr_cas.baseline import compute_baseline, static_lqr_engine
from gflqr_cas.config import load_config
from gflqr_cas.dynamics import build_system
from gflqr_cas.fitness import Evaluator
from gflqr_cas.fuzzy import TreeParams
from gflqr_cas.genome import bound_values, encode
from gflqr_cas.jobs.train import TrainRequest, run_tree_shape
from gflqr_cas.scenarios import case_arrays, inertia_scaled_log10_q, training_cases

CONFIG = "models/ur5.toml"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--iterations", type=int, default=40, help="CMA-ES generations [40]")
    ap.add_argument("-o", "--out", default="models/gflqr_ur5.json", help="controller file")
    args = ap.parse_args()
    t0 = time.time()
    cfg = load_config(CONFIG)
    system = build_system(cfg)
    shape = run_tree_shape(TrainRequest(config_path=CONFIG), system.n)
    cases = training_cases(cfg.cases, n_joints=system.n)
    base = compute_baseline(system, cases)
    x0, xs = case_arrays(cases)
    eng = static_lqr_engine(system, threads=1)
    plant = np.ones(eng.nplant)

    def mean_ratio(zs: np.ndarray) -> np.ndarray:
        """Mean J / J* of static LQR at each row of ``zs`` (log10 q), all cases."""
        zs = np.atleast_2d(zs)
        k, m = len(zs), len(cases)
        res = eng.run(np.tile(x0, (k, 1)), np.tile(xs, (k, 1)), np.repeat(10.0**zs, m, 0), plant)
        return (res.cost.reshape(k, m) / base.cost).mean(axis=1)

    z0 = inertia_scaled_log10_q(system, 6.0)
    print(f"inertia-scaled weights: mean J/J* = {mean_ratio(z0)[0]:.4f}", flush=True)
    es = cma.CMAEvolutionStrategy(
        z0,
        0.3,
        {
            "seed": 1,
            "popsize": 12,
            "maxiter": args.iterations,
            "bounds": [shape.log10_min, shape.log10_max],
            "verbose": -9,
        },
    )
    while not es.stop():
        cand = es.ask()
        es.tell(cand, mean_ratio(np.array(cand)).tolist())
    grid = bound_values(shape)
    z = grid[np.abs(grid[:, None] - es.result.xbest[None, :]).argmin(axis=0)]
    print(
        f"CMA-ES: {es.result.evaluations} evaluations, mean J/J* = {es.result.fbest:.4f}, "
        f"on the bound grid {mean_ratio(z)[0]:.4f}; log10 q = {np.round(z, 1).tolist()}",
        flush=True,
    )
    params = TreeParams(
        bid_consequents=np.zeros((shape.n_joints, shape.bid_rules)),
        q_consequents=np.full((shape.n_q, shape.q_rules), 0.5),
        log10_bounds=np.stack([z, z], axis=1),
    )
    genes = encode(shape, params)
    ratios = Evaluator(system, shape, cases, base).ratios(genes)[0]
    settled = int(np.sum(ratios * base.cost < cfg.sim.t_max))
    print(
        f"GF-LQR, constant tree: score {ratios.mean():.4f}, {int(np.sum(ratios < 1))} of "
        f"{len(cases)} below 1, {settled} settled ({time.time() - t0:.0f} s)",
        flush=True,
    )
    training = {
        "method": "constant tree at common static weights (CMA-ES on the mean J/J* of "
        "static LQR, rounded to the bound grid); not trained by the GA",
        "score": float(ratios.mean()),
        "cases_below_one": int(np.sum(ratios < 1)),
        "cma_evaluations": int(es.result.evaluations),
        "baseline_key": base.key,
    }
    print("saved", save_controller(make_controller(system, shape, genes, training), args.out))


if __name__ == "__main__":
    main()
