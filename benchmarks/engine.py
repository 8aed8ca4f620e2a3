"""Per-step cost of the closed loop: Python loop vs CasADi VM vs compiled engine.

Run by hand (not in CI): ``python benchmarks/engine.py [--runs 100000] [--controller FILE]``.
Prints, for static LQR and GF-LQR, the median time per closed-loop step of

(a) the straightforward Python loop: numpy RK4 around Pinocchio's ``aba`` and, for
    GF-LQR, the numpy fuzzy tree and ``scipy.linalg.solve_continuous_are`` every step;
(b) the CasADi virtual machine: the same step Function the engine compiles, evaluated
    by CasADi (``mapaccum`` over the horizon, so no Python overhead per step);
(c) the compiled engine (one thread, and all cores),

the ratios between them, and the wall time of a batch of GF-LQR runs on the 88 cases
(by default 100,000 runs), extrapolated to the paper's 1,001,088-run study.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import casadi as ca
import numpy as np
import pinocchio as pin
import scipy.linalg as sla

from gflqr_cas.artifacts import load_controller
from gflqr_cas.controller import lqr_gain
from gflqr_cas.dynamics import build_system
from gflqr_cas.engine import Engine
from gflqr_cas.fuzzy import TreeShape, tree_outputs_numpy
from gflqr_cas.genome import decode, random_genes
from gflqr_cas.loop import ClosedLoop
from gflqr_cas.scenarios import case_arrays, training_cases


def python_loop(system, x0, xs, n_steps, law) -> float:
    """Seconds per step of a plain numpy/Pinocchio/scipy loop (no early stop)."""
    model = system.arm.model
    data = model.createData()
    dt = system.cfg.sim.dt
    lim = system.tau_max

    def f(x, tau):
        return np.concatenate([x[2:], pin.aba(model, data, x[:2], x[2:], tau)])

    x = x0.copy()
    t0 = time.perf_counter()
    for _ in range(n_steps):
        tau = np.clip(law(x), -lim, lim)
        k1 = f(x, tau)
        k2 = f(x + 0.5 * dt * k1, tau)
        k3 = f(x + 0.5 * dt * k2, tau)
        k4 = f(x + dt * k3, tau)
        x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return (time.perf_counter() - t0) / n_steps


def vm_per_step(step: ca.Function, x0, xs, ctrl, n_steps: int) -> float:
    """Seconds per step of the step Function in CasADi's VM (mapaccum over the horizon)."""
    n_mem = step.size1_in(4)
    x = ca.SX.sym("x", 4)
    mem = ca.SX.sym("m", n_mem)
    out = step(x, ca.DM(xs), ca.DM(ctrl), ca.DM.ones(4), mem)
    acc = ca.Function("acc", [ca.vertcat(x, mem)], [ca.vertcat(out[0], out[2])])
    # The SX step must not be inlined into the accumulator: keep it a call.
    loop = acc.mapaccum("loop", n_steps)
    init = np.concatenate([x0, np.zeros(n_mem)])
    t0 = time.perf_counter()
    loop(init)
    return (time.perf_counter() - t0) / n_steps


def engine_per_step(eng: Engine, x0, xs, ctrl, threads: int) -> tuple[float, int]:
    eng.threads = threads
    t0 = time.perf_counter()
    res = eng.run(x0, xs, ctrl, np.ones(4), chunk=max(1, len(x0) // (4 * threads)))
    wall = time.perf_counter() - t0
    return wall / res.steps.sum(), int(res.steps.sum())


def median(fn, repeats: int) -> float:
    return statistics.median(fn() for _ in range(repeats))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--runs", type=int, default=100_000, help="GF-LQR batch size (default 100000)")
    ap.add_argument("--controller", help="trained controller JSON (default: a random tree)")
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    cores = os.cpu_count() or 1
    system = build_system()
    cases = training_cases()
    x0, xs = case_arrays(cases)
    c = cases[81]  # (180, 0) -> (90, 45)
    q = np.array([100.0, 100.0, 1.0, 1.0])
    shape = TreeShape()
    if args.controller:
        tree = load_controller(args.controller).params
        label = args.controller
    else:
        tree = decode(shape, random_genes(shape, np.random.default_rng(0)))
        label = "a random tree"
    vec = tree.to_vector()
    r = system.cfg.lqr.r
    A, B = system.linearize(c.xstar)

    K = lqr_gain(system, c.xstar, q)
    lqr_loop, gf_loop = ClosedLoop.static_gain(system), ClosedLoop.gflqr(system, shape)
    lqr_steps, gf_steps = lqr_loop.steps, gf_loop.steps
    lqr_eng, gf_eng = lqr_loop.engine(), gf_loop.engine()

    def gf_law(x):
        e = c.xstar[:2] - x[:2]
        edot = -x[2:]
        _b, _s, qq = tree_outputs_numpy(shape, tree, e, edot)
        P = sla.solve_continuous_are(A, B, np.diag(qq), r * np.eye(2), balanced=False)
        return -(B.T @ P / r) @ (x - c.xstar)

    batch_x0, batch_xs = np.repeat(x0, 20, 0), np.repeat(xs, 20, 0)
    k_batch = np.repeat(np.array([lqr_gain(system, s, q).ravel(order="F") for s in xs]), 20, 0)

    def measure(name, law, steps, eng, ctrl, ctrl_batch):
        py = median(lambda: python_loop(system, c.x0, c.xstar, 300, law), args.repeats)
        vm = median(lambda: vm_per_step(steps.rest, c.x0, c.xstar, ctrl, 599), args.repeats)
        one = median(
            lambda: engine_per_step(eng, batch_x0, batch_xs, ctrl_batch, 1)[0], args.repeats
        )
        allc = median(
            lambda: engine_per_step(eng, batch_x0, batch_xs, ctrl_batch, cores)[0], args.repeats
        )
        return name, py, vm, one, allc

    k_vec = K.ravel(order="F")
    rows = [
        measure("static LQR", lambda x: -K @ (x - c.xstar), lqr_steps, lqr_eng, k_vec, k_batch),
        measure("GF-LQR", gf_law, gf_steps, gf_eng, vec, vec),
    ]

    print(f"closed-loop step, median of {args.repeats} (GF-LQR with {label}; {cores} cores)")
    print(
        f"{'law':<11}{'python':>12}{'casadi VM':>12}{'C 1 thread':>12}{'C all':>12}"
        f"{'py/C1':>9}{'VM/C1':>9}"
    )
    for name, py, vm, one, allc in rows:
        times = f"{py * 1e6:10.2f}us{vm * 1e6:10.2f}us{one * 1e6:10.3f}us{allc * 1e6:10.3f}us"
        print(f"{name:<11}{times}{py / one:9.0f}{vm / one:9.1f}")

    n = args.runs
    reps = int(np.ceil(n / len(x0)))
    bx0, bxs = np.tile(x0, (reps, 1))[:n], np.tile(xs, (reps, 1))[:n]
    gf_eng.threads = cores
    t0 = time.perf_counter()
    res = gf_eng.run(bx0, bxs, vec, np.ones(4))
    wall = time.perf_counter() - t0
    rate = n / wall
    print(
        f"batch of {n} GF-LQR runs on the 88 cases: {wall:.1f} s, {rate:,.0f} runs/s, "
        f"{res.steps.sum() / n:.0f} steps/run, success {res.success.mean():.1%}, "
        f"cold Riccati solves/run {res.cold_solves.mean():.1f}"
    )
    print(f"paper-size study (1,001,088 GF-LQR runs) at this rate: {1_001_088 / rate / 60:.1f} min")


if __name__ == "__main__":
    main()
