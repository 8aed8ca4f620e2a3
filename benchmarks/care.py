"""Benchmark: CARE solve in the generated C against scipy.linalg.solve_continuous_are.

The CasADi Functions of :mod:`gflqr_cas.care` are code-generated, compiled with gcc and
timed by a loop written in C (a small driver compiled into the same shared library), so
the figures are C time per solve, not Python call overhead.  Each repetition solves a
batch of different problems (the arm of the paper at the nine targets, log-uniform ``Q``
in ``[1e-2, 1e6]^4``, ``R = 1e-4 I``); the median over repetitions is reported.  scipy is
timed call by call (median of single calls).

Run from the repository root::

    /work/venv/bin/python benchmarks/care.py            # defaults
    /work/venv/bin/python benchmarks/care.py --help     # options (flags, sizes, delta)
"""

from __future__ import annotations

import argparse
import ctypes
import pathlib
import subprocess
import sys
import tempfile
import time

import numpy as np
import scipy.linalg as sla

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))

import casadi as ca

from gflqr_cas.care import WARM_ITERATIONS, care_function, care_warm

DRIVER = r"""
#include <stdlib.h>
#include <time.h>
#ifndef casadi_real
#define casadi_real double
#endif
#ifndef casadi_int
#define casadi_int long long int
#endif
int FN(const casadi_real** arg, casadi_real** res, casadi_int* iw, casadi_real* w, int mem);
int FN_WORK(casadi_int* sz_arg, casadi_int* sz_res, casadi_int* sz_iw, casadi_int* sz_w);

static double now_ns(void) {
  struct timespec t;
  clock_gettime(CLOCK_MONOTONIC, &t);
  return 1e9 * (double)t.tv_sec + (double)t.tv_nsec;
}

/* Solve nprob problems nrep times; times[r] = ns per solve in repetition r.
   in[k] holds nprob column-major copies of input k (insz[k] doubles each);
   the three outputs (P, K, residual) are written to out (outsz doubles per problem). */
int bench(int nrep, int nprob, int nin, const int* insz, const double** in,
          int outsz, int* outpart, double* out, double* times) {
  casadi_int sz_arg, sz_res, sz_iw, sz_w;
  FN_WORK(&sz_arg, &sz_res, &sz_iw, &sz_w);
  casadi_real* w = malloc(sizeof(casadi_real) * (size_t)(sz_w + 1));
  casadi_int* iw = malloc(sizeof(casadi_int) * (size_t)(sz_iw + 1));
  const casadi_real* arg[8];
  casadi_real* res[8];
  if (!w || !iw || nin > 8) return 1;
  for (int r = 0; r < nrep; r++) {
    double t0 = now_ns();
    for (int p = 0; p < nprob; p++) {
      for (int k = 0; k < nin; k++) arg[k] = in[k] + (size_t)p * (size_t)insz[k];
      double* o = out + (size_t)p * (size_t)outsz;
      res[0] = o;
      res[1] = o + outpart[0];
      res[2] = o + outpart[0] + outpart[1];
      FN(arg, res, iw, w, 0);
    }
    times[r] = (now_ns() - t0) / nprob;
  }
  free(w);
  free(iw);
  return 0;
}
"""


def mass(theta2: float) -> np.ndarray:
    """Mass matrix of the paper's arm (m1=20, m2=10, l=1, r=0.5, I1=20/3, I2=10/3)."""
    m1, m2, l1, r1, r2, i1, i2 = 20.0, 10.0, 1.0, 0.5, 0.5, 20 / 3, 10 / 3
    c = np.cos(theta2)
    m11 = m1 * r1**2 + i1 + i2 + m2 * (l1**2 + r2**2 + 2 * l1 * r2 * c)
    m12 = i2 + m2 * (r2**2 + l1 * r2 * c)
    m22 = i2 + m2 * r2**2
    return np.array([[m11, m12], [m12, m22]])


def problems(count: int, seed: int) -> list[tuple[np.ndarray, ...]]:
    rng = np.random.default_rng(seed)
    targets = np.deg2rad(np.arange(-180, 181, 45))
    out = []
    for _ in range(count):
        A = np.zeros((4, 4))
        A[0, 2] = A[1, 3] = 1.0
        B = np.zeros((4, 2))
        B[2:, :] = np.linalg.inv(mass(rng.choice(targets)))
        Q = np.diag(10.0 ** rng.uniform(-2, 6, 4))
        out.append((A, B, Q, 1e-4 * np.eye(2)))
    return out


class CompiledSolve:
    """A generated, compiled CasADi Function plus the C timing loop."""

    def __init__(self, f, workdir: pathlib.Path, cflags: str):  # type: ignore[no-untyped-def]
        self.f = f
        name = f.name()
        src = workdir / f"{name}.c"
        f.generate(f"{name}.c", {})
        pathlib.Path(f"{name}.c").replace(src)
        drv = workdir / f"{name}_driver.c"
        drv.write_text(DRIVER)
        lib = workdir / f"lib{name}.so"
        cmd = (
            f"gcc {cflags} -shared -fPIC -DFN={name} -DFN_WORK={name}_work -o {lib} {src} {drv} -lm"
        )
        subprocess.run(cmd, shell=True, check=True)
        self.lib = ctypes.CDLL(str(lib))
        self.code_bytes = int(
            subprocess.run(["size", "-A", str(lib)], capture_output=True, text=True)
            .stdout.split(".text")[1]
            .split()[0]
        )

    def run(self, inputs: list[np.ndarray], nrep: int) -> tuple[np.ndarray, np.ndarray]:
        nprob = inputs[0].shape[0]
        # CasADi stores matrices column-major.
        cols = [np.ascontiguousarray(np.stack([m.T.ravel() for m in x])) for x in inputs]
        dp = ctypes.POINTER(ctypes.c_double)
        insz = (ctypes.c_int * len(cols))(*[c.shape[1] for c in cols])
        ptrs = (dp * len(cols))(*[c.ctypes.data_as(dp) for c in cols])
        parts = [self.f.nnz_out(i) for i in range(3)]
        out = np.zeros((nprob, sum(parts)))
        times = np.zeros(nrep)
        rc = self.lib.bench(
            nrep,
            nprob,
            len(cols),
            insz,
            ptrs,
            sum(parts),
            (ctypes.c_int * 3)(*parts),
            out.ctypes.data_as(dp),
            times.ctypes.data_as(dp),
        )
        if rc:
            raise RuntimeError("C driver failed")
        return times, out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--problems", type=int, default=200, help="problems per batch")
    ap.add_argument("--reps", type=int, default=301, help="timed repetitions of the batch")
    ap.add_argument("--scipy-calls", type=int, default=2000, help="timed scipy calls")
    ap.add_argument("--cflags", default="-O3", help="gcc flags (default -O3)")
    ap.add_argument(
        "--delta",
        type=float,
        default=1e-2,
        help="warm start: P_prev solves Q*(1+u), u uniform in [-delta, delta]",
    )
    ap.add_argument(
        "--general", action="store_true", help="also time the general (unstructured) variants"
    )
    args = ap.parse_args()

    probs = problems(args.problems, seed=1)
    A, B, Q, R = (np.array([p[k] for p in probs]) for k in range(4))
    rng = np.random.default_rng(2)
    ref = np.array([sla.solve_continuous_are(*p) for p in probs])
    cold_num = care_function(4, 2, structure="second_order")
    P_prev = np.array(
        [
            np.array(cold_num(a, b, q * np.diag(1 + args.delta * rng.uniform(-1, 1, 4)), r)[0])
            for a, b, q, r in zip(A, B, Q, R, strict=True)
        ]
    )

    structures = ["second_order"] + (["general"] if args.general else [])
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        work = pathlib.Path(tmp)
        for st in structures:
            for warm in (False, True):
                tag = "so" if st == "second_order" else "gen"
                name = f"care_{'warm' if warm else 'cold'}_{tag}"
                f = care_function(4, 2, warm=warm, structure=st, name=name)
                cs = CompiledSolve(f, work, args.cflags)
                ins = [A, B, Q, R] + ([P_prev] if warm else [])
                times, out = cs.run(ins, args.reps)
                P = out[:, :16].reshape(-1, 4, 4).transpose(0, 2, 1)
                err = max(
                    np.linalg.norm(P[i] - ref[i]) / np.linalg.norm(ref[i])
                    for i in range(len(probs))
                )
                label = f"{'warm' if warm else 'cold'} ({st}"
                label += f", {WARM_ITERATIONS} Newton steps)" if warm else ")"
                rows.append((label, times, err, f.n_instructions(), cs.code_bytes))
        # The SX builders fold constants: A = [[0, I], [0, 0]] given as a constant (no
        # gravity, linearised at rest) and B = [[0], [B2]] with structural zeros.
        B2 = ca.SX.sym("B2", 2, 2)
        Qs, Rs, Ps = ca.SX.sym("Q", 4, 4), ca.SX.sym("R", 2, 2), ca.SX.sym("P_prev", 4, 4)
        outs = care_warm(ca.DM(A[0]), ca.vertcat(ca.SX(2, 2), B2), Qs, Rs, Ps)
        f = ca.Function("care_warm_const_a", [B2, Qs, Rs, Ps], list(outs))
        cs = CompiledSolve(f, work, args.cflags)
        times, out = cs.run([B[:, 2:, :], Q, R, P_prev], args.reps)
        P = out[:, :16].reshape(-1, 4, 4).transpose(0, 2, 1)
        err = max(np.linalg.norm(P[i] - ref[i]) / np.linalg.norm(ref[i]) for i in range(len(probs)))
        label = f"warm (inlined, constant A, {WARM_ITERATIONS} steps)"
        rows.append((label, times, err, f.n_instructions(), cs.code_bytes))

    t_sc = np.empty(args.scipy_calls)
    for i in range(args.scipy_calls):
        p = probs[i % len(probs)]
        t0 = time.perf_counter()
        sla.solve_continuous_are(*p)
        t_sc[i] = time.perf_counter() - t0
    sc_us = float(np.median(t_sc)) * 1e6

    print(
        f"n=4, m=2, {args.problems} problems x {args.reps} reps, gcc {args.cflags}, "
        f"warm start delta={args.delta:g}"
    )
    print(
        f"{'solver':42s} {'median us':>10s} {'p10-p90 us':>14s} {'vs scipy':>9s} "
        f"{'max rel err':>11s} {'ops':>6s} {'.text':>7s}"
    )
    for label, times, err, nins, code in rows:
        med = float(np.median(times)) / 1e3
        p10, p90 = np.percentile(times, [10, 90]) / 1e3
        print(
            f"{label:42s} {med:10.3f} {p10:6.3f}-{p90:6.3f} {sc_us / med:8.0f}x "
            f"{err:11.1e} {nins:6d} {code:7d}"
        )
    print(f"{'scipy.linalg.solve_continuous_are':42s} {sc_us:10.1f}")


if __name__ == "__main__":
    main()
