"""Cost of the closed loop as the joints grow: 2 (paper), 3, 6 (erd:ur5) and 7 (erd:xarm7).

Run by hand (not in CI), single-threaded BLAS for a fair reference::

    OPENBLAS_NUM_THREADS=1 python benchmarks/joints.py [--arms 2,3,6,7] [--laws static,gflqr]
        [--fresh-cache]

The 7-joint arm is example-robot-data's xArm7 as it is (7 revolute joints, zero
gravity, URDF efforts); its reach cases (``scenarios.reach_cases(7)``) take joint 4 to
−45°, past its URDF lower limit of −11° (the dynamics do not model position limits;
the cases time a step, they are not a task for that arm).

For each arm it prints

* the time to build the step Functions (CasADi graph), to generate their C, and to
  compile it (``--fresh-cache`` compiles into an empty cache, so the compile time is
  real; otherwise a cached library is reused and the compile time is ~0);
* the per-step cost in µs of the compiled static LQR and GF-LQR steps (one thread,
  a batch of the arm's cases; GF-LQR with a constant tree at the static weights, so
  both laws settle and the steps are comparable), with the cold Riccati solves;
* the same step as a straightforward numpy/scipy loop measured in the same run
  (Pinocchio ``aba`` inside RK4; for GF-LQR the numpy tree, Pinocchio's ABA
  derivatives and ``scipy.linalg.solve_continuous_are`` every step), and the
  ratio reference / compiled.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from dataclasses import dataclass, replace

import casadi as ca
import numpy as np
import pinocchio as pin
import scipy.linalg as sla

from gflqr_cas.config import Config, PlantConfig
from gflqr_cas.controller import StepFunctions, gflqr_steps, lqr_gain, static_q_steps
from gflqr_cas.dynamics import System, build_system
from gflqr_cas.engine import CFLAGS, Engine
from gflqr_cas.fuzzy import TreeParams, TreeShape, tree_outputs_numpy
from gflqr_cas.loop import ClosedLoop
from gflqr_cas.robot import PLANAR3DOF_URDF
from gflqr_cas.scenarios import (
    Case,
    case_arrays,
    case_set,
    inertia_scaled_log10_q,
    reach_cases,
    training_cases,
)


@dataclass(frozen=True)
class ArmSpec:
    """An arm of the benchmark: its model, a few cases and static weights that settle them."""

    label: str
    urdf: str | None
    log10_q: np.ndarray | None  # None: inertia-scaled (scenarios.inertia_scaled_log10_q)

    def cases(self, n: int) -> list[Case]:
        if self.urdf is None:
            return training_cases()[::8]
        if n == 3:
            return case_set("planar3dof")[::8]
        return reach_cases(n)


ARMS = {
    2: ArmSpec("planar2dof (paper)", None, np.array([2.0, 1.9, 0.3, 0.2])),
    3: ArmSpec("planar3dof", str(PLANAR3DOF_URDF), np.array([2.0, 1.0, 1.0, 0.3, 0.0, -1.0])),
    6: ArmSpec("erd:ur5", "erd:ur5", None),
    7: ArmSpec("erd:xarm7", "erd:xarm7", None),
}


def make_engine(system: System, steps: StepFunctions) -> tuple[Engine, float, float]:
    """Compile a law; returns the engine, codegen seconds and compile seconds.

    The one place this benchmark builds an engine. Codegen is timed on its own (the
    same ``CodeGenerator`` call the engine makes), then the engine builds (and
    compiles, unless the library is cached).
    """
    loop = ClosedLoop.from_steps(system, steps)
    t0 = time.perf_counter()
    loop.c_source()  # the codegen the engine does (cached on the loop's law)
    t_gen = time.perf_counter() - t0
    t0 = time.perf_counter()
    eng = loop.engine(threads=1)
    t_build = time.perf_counter() - t0 + t_gen
    return eng, t_gen, max(t_build - t_gen, 0.0)


def constant_tree(shape: TreeShape, log10_q: np.ndarray) -> TreeParams:
    """A tree with ``Q = 10**log10_q`` in every state (``lo = hi``)."""
    return TreeParams(
        bid_consequents=np.zeros((shape.n_joints, shape.bid_rules)),
        q_consequents=np.full((shape.n_q, shape.q_rules), 0.5),
        log10_bounds=np.stack([log10_q, log10_q], axis=1),
    )


def reference_per_step(system: System, case: Case, law, n_steps: int) -> float:
    """Seconds per step of a numpy/Pinocchio/scipy closed loop (no early stop)."""
    model = system.arm.model
    data = model.createData()
    n = system.n
    dt = system.cfg.sim.dt
    lim = system.tau_max

    def f(x: np.ndarray, tau: np.ndarray) -> np.ndarray:
        return np.concatenate([x[n:], pin.aba(model, data, x[:n], x[n:], tau)])

    x = case.x0.copy()
    t0 = time.perf_counter()
    for _ in range(n_steps):
        tau = np.clip(law(x), -lim, lim)
        k1 = f(x, tau)
        k2 = f(x + 0.5 * dt * k1, tau)
        k3 = f(x + 0.5 * dt * k2, tau)
        k4 = f(x + dt * k3, tau)
        x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return (time.perf_counter() - t0) / n_steps


def linearize_numeric(system: System, xstar: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(A, B)`` at ``xstar`` and zero torque from Pinocchio's ABA derivatives."""
    model = system.arm.model
    data = model.createData()
    n = system.n
    pin.computeABADerivatives(model, data, xstar[:n], xstar[n:], np.zeros(n))
    A = np.zeros((2 * n, 2 * n))
    A[:n, n:] = np.eye(n)
    A[n:, :n] = data.ddq_dq
    A[n:, n:] = data.ddq_dv
    Minv = np.triu(data.Minv) + np.triu(data.Minv, 1).T
    return A, np.vstack([np.zeros((n, n)), Minv])


def engine_per_step(
    eng: Engine, x0: np.ndarray, xs: np.ndarray, ctrl: np.ndarray, seconds: float = 2.0
) -> tuple:
    """Seconds per step of one engine thread, on the cases tiled to about ``seconds`` of work.

    A first pass over the cases sizes the batch, so that per-call overhead (ctypes,
    buffers) is negligible for the cheap laws too.
    """
    plant = np.ones(eng.nplant)
    t0 = time.perf_counter()
    eng.run(x0, xs, ctrl, plant)
    reps = int(np.clip(seconds / max(time.perf_counter() - t0, 1e-9), 1, 2000))
    bx0, bxs = np.tile(x0, (reps, 1)), np.tile(xs, (reps, 1))
    t0 = time.perf_counter()
    res = eng.run(bx0, bxs, ctrl, plant)
    wall = time.perf_counter() - t0
    return wall / res.steps.sum(), res


LAWS = {"static": "static LQR", "gflqr": "GF-LQR"}


def bench(n: int, repeats: int, laws: tuple[str, ...] = tuple(LAWS.values())) -> None:
    spec = ARMS[n]
    cfg = replace(Config(), plant=PlantConfig(urdf=spec.urdf)) if spec.urdf else Config()
    system = build_system(cfg)
    cases = spec.cases(n)
    x0, xs = case_arrays(cases)
    lq = spec.log10_q if spec.log10_q is not None else inertia_scaled_log10_q(system, 6.0)
    q = 10.0**lq
    # A wide bound range (the bounds are parameters, not constants of the compiled
    # tree, so the C is the same): the UR5 wrist's weights lie below 1e-2.
    shape = TreeShape(n_joints=n, log10_min=-8.0, log10_max=6.0, bound_grid=141)
    tree = constant_tree(shape, lq)
    print(
        f"\n{spec.label}: {n} joints, {len(cases)} cases, tree {shape.n_params} genes "
        f"({shape.n_rules} rules)",
        flush=True,
    )
    for name in laws:
        t0 = time.perf_counter()
        steps = static_q_steps(system) if name == "static LQR" else gflqr_steps(system, shape)
        t_graph = time.perf_counter() - t0
        eng, t_gen, t_cc = make_engine(system, steps)
        ctrl = q if name == "static LQR" else tree.to_vector()
        per, res = min(
            (engine_per_step(eng, x0, xs, ctrl) for _ in range(repeats)), key=lambda r: r[0]
        )
        c = cases[0]
        if name == "static LQR":
            K = lqr_gain(system, c.xstar, q)

            def law(x: np.ndarray, K: np.ndarray = K, c: Case = c) -> np.ndarray:
                return -K @ (x - c.xstar)
        else:
            A, B = linearize_numeric(system, c.xstar)
            r = system.cfg.lqr.r

            def law(x: np.ndarray, A=A, B=B, r=r, c: Case = c) -> np.ndarray:
                _b, _s, qq = tree_outputs_numpy(shape, tree, c.xstar[:n] - x[:n], -x[n:])
                P = sla.solve_continuous_are(A, B, np.diag(qq), r * np.eye(n), balanced=False)
                return -(B.T @ P / r) @ (x - c.xstar)

        ref = min(reference_per_step(system, c, law, 200) for _ in range(repeats))
        print(
            f"  {name:<10} graph {t_graph:6.1f} s  codegen {t_gen:6.1f} s  compile {t_cc:7.1f} s"
            f"  | C {per * 1e6:9.2f} us/step  numpy/scipy {ref * 1e6:9.1f} us/step"
            f"  ratio {ref / per:6.1f}  | settled {int(res.success.sum())}/{len(res.status)},"
            f" cold solves/run {res.cold_solves.mean():.2f}",
            flush=True,
        )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--arms", default="2,3,6", help="joint counts to run (of 2, 3, 6, 7)")
    ap.add_argument("--laws", default="static,gflqr", help="laws to time (of static, gflqr)")
    ap.add_argument("--repeats", type=int, default=3, help="best of this many timings")
    ap.add_argument("--fresh-cache", action="store_true", help="compile into an empty cache")
    args = ap.parse_args()
    if os.environ.get("OPENBLAS_NUM_THREADS") != "1":
        print("note: set OPENBLAS_NUM_THREADS=1 for a single-threaded reference")
    arms = [int(a) for a in args.arms.split(",")]
    laws = tuple(LAWS[k] for k in args.laws.split(","))
    if args.fresh_cache:
        os.environ["GFLQR_CAS_CACHE"] = tempfile.mkdtemp(prefix="gflqr-bench-")
    print(f"CasADi {ca.__version__}; engine flags {' '.join(CFLAGS)}")
    for n in arms:
        bench(n, args.repeats, laws)


if __name__ == "__main__":
    main()
