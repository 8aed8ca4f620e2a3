"""How far below 1 can a tree get at all? Train one tree per case, on that case alone.

Run by hand: ``python benchmarks/specialist.py [--every 4] [--generations 1000]``.
For every ``--every``-th training case, the island GA trains a tree on that case only
(4 islands of 32, seeded with the case's own optimal static LQR, which scores 1),
and prints the ratio J / J_LQR* it reaches, beside a controller's ratio on the
same case if ``--controller`` is given. A single tree for all 88 cases cannot beat
these specialists on average (up to the GA's own shortfall), so their mean bounds
what a full training can reach against this baseline.

``--all`` trains one specialist per mirror class instead (40 of the 88 cases; the
mirror image of a specialist is the specialist of the mirrored case, see
:func:`gflqr_cas.search.mirror_classes`) and prints the bound over all 88 cases.
``--local-every N`` adds the memetic sweep to each specialist's GA (a tighter bound
for the same generations); ``--first N`` stops after N of the picked cases.
``--cma N`` trains each specialist with the CMA-ES stage of the default search
instead (:func:`gflqr_cas.cmaes.cma_search`, N evaluations, odd-symmetric genome; a
specialist's case costs one closed-loop run, so 40 specialists at N = 20,000 cost
about what 20,000 evaluations of the generalist do). ``--tree fine`` bounds the
``fine`` tree (:data:`gflqr_cas.fuzzy.TREES`) instead of the paper's. ``--config F``
takes the arm and run settings of a config file, e.g. ``[sim] delay_steps = 1,
settling = "hold"``: the bound under deployment settings, against the baseline
re-optimised under them (docs/conventions.md §9). ``--start C`` starts every CMA-ES
specialist from controller C's tree (scored first and kept, so each specialist is at
least as good as C on its case; ``--sigma`` sets the initial step, a fraction of each
gene's range). ``--out F`` (with ``--all``) writes the
per-case bound as a file (:mod:`gflqr_cas.bound`) that ``gflqr-cas report --bound F``
states beside a controller's score.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace

import numpy as np

from gflqr_cas.artifacts import load_controller
from gflqr_cas.baseline import compute_baseline
from gflqr_cas.bound import SpecialistBound, save_bound
from gflqr_cas.cmaes import cma_search
from gflqr_cas.config import load_config
from gflqr_cas.dynamics import build_system
from gflqr_cas.files import check_output_path
from gflqr_cas.fuzzy import tree_shape
from gflqr_cas.genome import Genome
from gflqr_cas.loop import ClosedLoop
from gflqr_cas.scenarios import training_cases
from gflqr_cas.search import mirror_classes, representatives
from gflqr_cas.training import Evaluator, GASettings, GeneticAlgorithm, seed_chromosomes


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--every", type=int, default=4, help="Train on every N-th case.")
    ap.add_argument("--generations", type=int, default=1000)
    ap.add_argument("--controller", help="A controller file to compare with, case by case.")
    ap.add_argument(
        "--all", action="store_true", help="Every mirror class (the bound over all 88 cases)."
    )
    ap.add_argument("--local-every", type=int, default=0, help="Memetic sweep every N gens.")
    ap.add_argument("--first", type=int, help="Only the first N picked cases.")
    ap.add_argument("--cma", type=int, default=0, help="CMA-ES specialists, N evaluations.")
    ap.add_argument("--tree", default="paper", help="Tree shape (gflqr_cas.fuzzy.TREES).")
    ap.add_argument(
        "--symmetry", default="odd", help="Genome of the CMA-ES specialists [odd]."
    )
    ap.add_argument("--config", help="A config file: its [plant] and [sim] (e.g. hold, delay).")
    ap.add_argument("--out", help="With --all: write the bound file (gflqr_cas.bound).")
    ap.add_argument("--sigma", type=float, default=0.3, help="CMA-ES initial step [0.3].")
    ap.add_argument(
        "--start",
        help="CMA-ES specialists start from this controller's tree (default: the middle "
        "of every gene's range); a specialist then only improves on it.",
    )
    args = ap.parse_args()
    if args.out and not args.all:
        ap.error("--out needs --all (a bound over every case)")
    if args.out:
        check_output_path(args.out)  # refuse a planted link before hours of work
    system = build_system(load_config(args.config))
    cases = training_cases()
    base = compute_baseline(system, cases)
    shape = tree_shape(args.tree)
    engine = ClosedLoop.gflqr(system, shape).engine()
    general = None
    if args.controller:
        ctrl = load_controller(args.controller)
        general = Evaluator(system, shape, cases, base, engine=engine).ratios(ctrl.genes)[0]
    lead = mirror_classes(cases, np.asarray(base.cost))
    rep, column = representatives(lead)
    picked = [int(i) for i in rep] if args.all else list(range(0, len(cases), args.every))
    picked = picked[: args.first]
    best = []
    for i in picked:
        t0 = time.perf_counter()
        one = replace(base, cost=base.cost[i : i + 1], log10_q=base.log10_q[i : i + 1])
        evaluate = Evaluator(system, shape, [cases[i]], one, engine=engine)
        if args.cma:
            genome = Genome(shape, args.symmetry)
            start = None
            if args.start:
                start = genome.reduce(np.asarray(load_controller(args.start).genes)[None])[0]
            found = cma_search(
                lambda g, ev=evaluate, gn=genome: ev(gn.expand(g)),
                genome.gene_cardinality,
                evaluations=args.cma,
                seed=i,
                start=start,
                sigma=args.sigma,
            )
            best.append(float(found.scores[0]))
            print(
                f"case {i:2d} {cases[i].label:<22} specialist {best[-1]:.4f}"
                + (f"  controller {general[i]:.4f}" if general is not None else "")
                + f"  ({time.perf_counter() - t0:.0f} s)",
                flush=True,
            )
            continue
        settings = GASettings(
            pop_size=32,
            islands=4,
            generations=args.generations,
            seed=i,
            symmetry="none",
            local_every=args.local_every,
        )
        ga = GeneticAlgorithm(shape, settings, evaluate, seeds=seed_chromosomes(shape, one, 1))
        state = ga.initial_state()
        while state.generation < settings.generations:
            state = ga.step(state)
        best.append(state.best_score)
        beside = f"  controller {general[i]:.4f}" if general is not None else ""
        print(
            f"case {i:2d} {cases[i].label:<22} specialist {state.best_score:.4f}{beside}"
            f"  ({time.perf_counter() - t0:.0f} s)",
            flush=True,
        )
    line = f"mean over {len(picked)} cases: specialists {np.mean(best):.4f}"
    if general is not None:
        line += f", controller {np.mean(general[picked]):.4f}"
    print(line)
    if args.all and len(picked) == len(rep):
        # Each class's specialist (mirrored or shifted) serves every case of the class.
        per_case = np.asarray(best)[column]
        line = (
            f"bound over all {len(cases)} cases: {per_case.mean():.4f}, "
            f"{int(np.sum(per_case < 1.0))} below 1"
        )
        if general is not None:
            line += f"; controller {np.mean(general):.4f}, {int(np.sum(general < 1.0))} below 1"
        print(line)
        if args.out:
            search = (
                f"CMA-ES, {args.cma:,} evaluations, {args.symmetry} genome"
                + (f", started from {args.start}" if args.start else "")
                + (f", sigma {args.sigma:g}" if args.sigma != 0.3 else "")
                if args.cma
                else f"island GA 4 x 32, {args.generations} generations"
                + (f", sweep every {args.local_every}" if args.local_every else "")
            )
            bound = SpecialistBound(
                tree=args.tree,
                baseline_key=base.key,
                labels=tuple(c.label for c in cases),
                ratios=per_case,
                method=f"one specialist per mirror class ({len(rep)} of {len(cases)} cases), "
                f"trained on that case alone: {search}",
                command="python benchmarks/specialist.py " + " ".join(sys.argv[1:]),
            )
            print(f"wrote {save_bound(bound, args.out)}")


if __name__ == "__main__":
    main()
