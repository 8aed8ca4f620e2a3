"""Training throughput on a Dask ``LocalCluster`` against one process (issue 17).

Run by hand (not in CI), from the repository root::

    python benchmarks/cluster.py [--arm planar3dof|paper|ur5] [--population 48] [--workers 2]

It scores the same batch of chromosomes (the GA's unit of work: one
chromosome over the training cases, one case per mirror class where
``search.mirror_classes`` finds them, as the presets' ``mirror_cases`` does) three
ways, each timed after one warm-up batch:

* one process, one engine thread (the cost of one worker);
* one process, the engine's default threads (the machine's cores);
* ``gflqr_cas.distributed.dask_map`` on a ``LocalCluster`` of ``--workers`` worker
  processes of one thread each (the path of ``train --dask``), which pickles the
  engine as its C source and ships chunks of runs to the workers.

The batch is the arm's shipped controller (``models/gflqr_<arm>.json``; the paper's
arm: ``gflqr_planar2dof``) with a few genes of each copy redrawn
(``--mutations``; a late GA population, whose runs settle in about 100 steps), or with
``--random`` uniformly random chromosomes (most run to ``t_max``: several times slower).
It prints evaluations/s of each, checks that the three give the same scores (bit for
bit: runs are independent), and from the one-thread rate and the cluster's measured
efficiency states what the full runs would take on a cluster of N workers.
"""

from __future__ import annotations

import argparse
import os
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from gflqr_cas.baseline import compute_baseline
from gflqr_cas.config import Config, load_config
from gflqr_cas.dynamics import System, build_system
from gflqr_cas.fitness import Evaluator
from gflqr_cas.fuzzy import TreeShape
from gflqr_cas.genome import random_genes
from gflqr_cas.jobs.presets import PRESETS
from gflqr_cas.jobs.train import TrainRequest, run_tree_shape
from gflqr_cas.loop import ClosedLoop
from gflqr_cas.robot import PLANAR3DOF_URDF
from gflqr_cas.scenarios import training_cases

ROOT = Path(__file__).resolve().parents[1]


def arm(name: str) -> tuple[System, TreeShape]:
    """The paper's arm, or an arm with its shipped cases and tree (``models/<name>.toml``).

    ``planar3dof``: the 3-joint arm; ``ur5``: the 6-joint UR5 with its 14 reach cases
    and the tree's widened bound range (its ``[train]`` table).
    """
    if name == "paper":
        return build_system(Config()), TreeShape()
    toml = ROOT / "models" / f"{name}.toml"
    cfg = load_config(toml)
    # The toml names the URDF relative to the repository root; the package's copy is it.
    if name == "planar3dof" and not Path(str(cfg.plant.urdf)).is_file():
        cfg = replace(cfg, plant=replace(cfg.plant, urdf=str(PLANAR3DOF_URDF)))
    system = build_system(cfg)
    return system, run_tree_shape(TrainRequest(config_path=str(toml)), system.n)


def timed(evaluator: Evaluator, genes: np.ndarray, repeats: int) -> tuple[float, np.ndarray]:
    """Best wall time of ``repeats`` scorings of ``genes`` (after one warm-up), and the scores."""
    scores = evaluator(genes)
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        again = evaluator(genes)
        best = min(best, time.perf_counter() - t0)
        if not np.array_equal(again, scores):
            raise SystemExit("scores changed between repeats")
    return best, scores


def evaluations(preset: str) -> int:
    """Chromosome evaluations of a preset: its CMA-ES stage's, if any, and its GA's
    (islands x population x generations; the coordinate-descent sweeps are not counted)."""
    p = PRESETS[preset]
    ga = int(p["islands"]) * int(p["pop_size"]) * int(p["generations"])
    return int(p.get("cma_evaluations", 0)) + ga


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--arm", default="planar3dof", choices=("planar3dof", "paper", "ur5"))
    ap.add_argument("--population", type=int, default=48, help="chromosomes per batch")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--mutations", type=int, default=5, help="genes redrawn per copy")
    ap.add_argument("--random", action="store_true", help="random chromosomes instead")
    args = ap.parse_args()

    from distributed import LocalCluster

    from gflqr_cas.distributed import dask_map

    system, shape = arm(args.arm)
    cases = training_cases(system.cfg.cases, n_joints=system.n)
    base = compute_baseline(system, cases)
    rng = np.random.default_rng(args.seed)
    genes = np.array([random_genes(shape, rng) for _ in range(args.population)])
    shipped = ROOT / "models" / f"gflqr_{args.arm if args.arm != 'paper' else 'planar2dof'}.json"
    if not args.random and shipped.is_file():
        from gflqr_cas.artifacts import load_controller

        base_genes = load_controller(shipped).genes
        mutants = np.tile(base_genes, (args.population, 1))
        for row, fresh in zip(mutants, genes, strict=True):
            pick = rng.choice(len(row), size=args.mutations, replace=False)
            row[pick] = fresh[pick]
        genes = mutants
    loop = ClosedLoop.gflqr(system, shape)
    kind = "random" if args.random or not shipped.is_file() else f"{shipped.name} mutant"
    one = Evaluator(system, shape, cases, base, engine=loop.engine(threads=1), mirror=True)
    print(
        f"arm {args.arm}: {system.n} joints, {len(cases)} cases, {len(one.rep)} runs per "
        f"chromosome (one per mirror class search.mirror_classes finds); batch of "
        f"{args.population} {kind} chromosomes; {os.cpu_count()} cores on this machine"
    )
    rows = []
    t1, s1 = timed(one, genes, args.repeats)
    rows.append(("1 process, 1 engine thread", t1))
    local = Evaluator(system, shape, cases, base, engine=loop.engine(), mirror=True)
    tl, sl = timed(local, genes, args.repeats)
    rows.append((f"1 process, {local.engine.threads} engine threads", tl))
    with LocalCluster(
        n_workers=args.workers, threads_per_worker=1, processes=True, dashboard_address=None
    ) as cluster:
        dmap, client = dask_map(cluster.scheduler_address)
        try:
            # Chunks of about a quarter of a worker's share: enough to balance, few
            # enough that a task is not dominated by its transfer.
            per = -(-args.population * len(one.rep) // (4 * args.workers))
            dask = Evaluator(
                system,
                shape,
                cases,
                base,
                engine=loop.engine(threads=1),
                map=dmap,
                chunk=per,
                mirror=True,
            )
            td, sd = timed(dask, genes, args.repeats)
        finally:
            client.close()
    rows.append((f"LocalCluster, {args.workers} workers x 1 thread", td))
    same = np.array_equal(s1, sl) and np.array_equal(s1, sd)
    print(f"scores equal across the three: {same}")
    print(f"{'':<34}{'wall s':>9}{'evaluations/s':>15}{'x 1 thread':>12}")
    for label, t in rows:
        print(f"{label:<34}{t:9.3f}{args.population / t:15.2f}{t1 / t:12.2f}")
    rate1 = args.population / t1
    efficiency = (t1 / td) / args.workers
    print(
        f"cluster efficiency: {efficiency:.2f} of {args.workers} ideal workers "
        "(on a shared machine the workers also compete with other jobs)"
    )
    # CMA-ES and GA evaluations: the default preset's coordinate-descent sweeps add more.
    for eff, what in ((efficiency, "this measured efficiency"), (1.0, "ideal scaling")):
        print(f"what a training run would take at this one-thread rate and {what}:")
        header = f"  {'preset':<9}{'evaluations':>12}" + "".join(
            f"{f'N={n}':>11}" for n in (1, 2, 8, 32, 128)
        )
        print(header)
        for preset in PRESETS:
            n_eval = evaluations(preset)
            cells = []
            for n in (1, 2, 8, 32, 128):
                seconds = n_eval / (rate1 * (n if n == 1 else n * eff))
                cells.append(f"{seconds / 3600:9.2f} h")
            print(f"  {preset:<9}{n_eval:>12,}" + "".join(f"{c:>11}" for c in cells))
    if not same:
        raise SystemExit("the scores differ between the ways of running")


if __name__ == "__main__":
    main()
