"""One training batch scored two ways: the scoring path of before session 10 and now.

Run by hand (not in CI): ``python benchmarks/batch.py [--candidates 34] [--repeats 15]``.

The default run scores about 420,000 chromosomes in batches of 34 and 68 (one CMA-ES
iteration each: ``cma``'s default population for the odd genome is 34, two instances
in the race's first half), on the 40 mirror-class cases. This times one such batch, candidates
drawn around the shipped default controller as a converging CMA-ES draws them (a few
genes moved by a level or two, some bounds moved further), through

(a) the path of before: one ``decode(...).to_vector()`` per chromosome, the runs cut
    into contiguous pieces (chromosome by chromosome) over the engine's threads, and
    the engine built with the portable flags (``GFLQR_CAS_NATIVE=0``);
(b) the path of now (``Evaluator``): ``genome.decode_vectors`` for the whole batch (the
    same pieces), on the engine built for this processor (``engine.NATIVE_FLAGS``).

It checks that both give the same costs bit for bit and prints the median wall time
of each and their ratio, measured in the same run, alternating (a) and (b), and the
decode alone both ways and the engine alone both ways (the parts that changed).
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import numpy as np

from gflqr_cas.artifacts import load_controller
from gflqr_cas.baseline import compute_baseline
from gflqr_cas.dynamics import build_system
from gflqr_cas.engine import Engine
from gflqr_cas.fitness import Evaluator
from gflqr_cas.genome import Genome, decode, decode_vectors
from gflqr_cas.loop import ClosedLoop
from gflqr_cas.scenarios import training_cases


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument(
        "--candidates", type=int, default=34, help="chromosomes per batch (34: one iteration)"
    )
    ap.add_argument("--repeats", type=int, default=15)
    ap.add_argument("--controller", default="models/gflqr_planar2dof_default.json")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    system = build_system()
    cases = training_cases()
    ctrl = load_controller(args.controller, system)
    shape = ctrl.shape
    ev = Evaluator(system, shape, cases, compute_baseline(system, cases), mirror=True)
    genome = Genome(shape, "odd")
    centre = genome.reduce(np.asarray(ctrl.genes, dtype=np.int64))[0]
    card = genome.gene_cardinality
    rng = np.random.default_rng(args.seed)
    batch = np.repeat(centre[None], args.candidates, axis=0)
    for row in batch:
        moved = rng.choice(len(card), size=8, replace=False)
        row[moved] = np.clip(row[moved] + rng.integers(-2, 3, size=8), 0, card[moved] - 1)
    full = genome.expand(batch)
    eng, rep = ev.engine, ev.rep
    n_cases = len(rep)
    x0 = np.tile(ev.x0[rep], (len(full), 1))
    xs = np.tile(ev.xs[rep], (len(full), 1))
    plant = np.ones(eng.nplant)
    os.environ["GFLQR_CAS_NATIVE"] = "0"
    portable = Engine(ClosedLoop.gflqr(system, shape), threads=eng.threads)
    del os.environ["GFLQR_CAS_NATIVE"]

    def pieces(engine: Engine, ctrl_rows: np.ndarray) -> np.ndarray:
        # The runs as the Evaluator hands them to an engine (its piece size).
        chunk = ev._piece_size(len(x0), engine.threads)
        return engine.run(x0, xs, ctrl_rows, plant, chunk=chunk).cost

    def before() -> np.ndarray:
        vecs = np.array([decode(shape, row).to_vector() for row in full])
        return pieces(portable, np.repeat(vecs, n_cases, axis=0))

    def now() -> np.ndarray:
        return ev(full)

    # Scored as the Evaluator scores: each case its class's ratio, the mean over cases.
    ref_scores = (before().reshape(len(full), n_cases)[:, ev.column] / ev.ref).mean(axis=1)
    scores = now()
    same = ref_scores.tobytes() == scores.tobytes()
    print(
        f"{len(full)} chromosomes x {n_cases} cases, {eng.threads} engine threads, "
        f"{os.cpu_count()} cores; scores identical bit for bit: {same} "
        f"(best {scores.min():.4f}, worst {scores.max():.4f})"
    )
    t_before, t_now = [], []
    for _ in range(args.repeats):
        for fn, out in ((before, t_before), (now, t_now)):
            t0 = time.perf_counter()
            fn()
            out.append(time.perf_counter() - t0)
    b, n = statistics.median(t_before), statistics.median(t_now)
    print(f"batch   before: {b * 1e3:.1f} ms   now: {n * 1e3:.1f} ms   before/now: {b / n:.2f}")
    d_before, d_now = [], []
    for _ in range(args.repeats * 10):
        t0 = time.perf_counter()
        np.array([decode(shape, row).to_vector() for row in full])
        t1 = time.perf_counter()
        decode_vectors(shape, full)
        d_before.append(t1 - t0)
        d_now.append(time.perf_counter() - t1)
    b, n = statistics.median(d_before), statistics.median(d_now)
    print(f"decode  before: {b * 1e3:.2f} ms  now: {n * 1e3:.3f} ms  before/now: {b / n:.0f}")
    rows = np.repeat(decode_vectors(shape, full), n_cases, axis=0)
    same = pieces(portable, rows).tobytes() == pieces(eng, rows).tobytes()
    e_port, e_nat = [], []
    for _ in range(args.repeats):
        for engine, out in ((portable, e_port), (eng, e_nat)):
            t0 = time.perf_counter()
            pieces(engine, rows)
            out.append(time.perf_counter() - t0)
    b, n = statistics.median(e_port), statistics.median(e_nat)
    print(
        f"engine  portable: {b * 1e3:.1f} ms  native: {n * 1e3:.1f} ms  portable/native: "
        f"{b / n:.2f} (costs identical bit for bit: {same})"
    )


if __name__ == "__main__":
    main()
