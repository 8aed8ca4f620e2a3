"""The whole laws as generated C: warning-free with -Wall -Werror, same torque as CasADi.

The static-Q law (Q in; Riccati solve, gain, saturated torque out) and the GF-LQR law
(tree + Riccati + gain) are generated without any CasADi runtime, compiled with
``gcc -std=c99 -Wall -Werror`` and called through ctypes; the torques must equal
CasADi's own evaluation of the same Function to 1e-12.
"""

from __future__ import annotations

import ctypes
import shutil
import subprocess
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from gflqr_cas.controller import gflqr_steps, static_q_steps
from gflqr_cas.fuzzy import TreeShape
from gflqr_cas.genome import decode, random_genes
from gflqr_cas.scenarios import training_cases

GCC = shutil.which("gcc") or shutil.which("cc")


def _compile(f: ca.Function, tmp_path: Path) -> ctypes.CDLL:
    assert GCC, "no C compiler"
    src = tmp_path / f"{f.name()}.c"
    gen = ca.CodeGenerator(src.name, {"with_header": False})
    gen.add(f)
    src.write_text(gen.dump())
    lib = tmp_path / f"lib{f.name()}.so"
    proc = subprocess.run(
        [
            GCC,
            "-std=c99",
            "-Wall",
            "-Werror",
            "-O2",
            "-shared",
            "-fPIC",
            str(src),
            "-o",
            str(lib),
            "-lm",
        ],
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 0, proc.stderr
    return ctypes.CDLL(str(lib))


def _call(lib: ctypes.CDLL, f: ca.Function, args: list[np.ndarray]) -> list[np.ndarray]:
    fn = getattr(lib, f.name())
    n_arg, n_res = f.n_in(), f.n_out()
    sz_arg, sz_res, sz_iw, sz_w = (ctypes.c_longlong() for _ in range(4))
    getattr(lib, f.name() + "_work")(
        ctypes.byref(sz_arg), ctypes.byref(sz_res), ctypes.byref(sz_iw), ctypes.byref(sz_w)
    )
    ins = [np.ascontiguousarray(a, dtype=np.float64) for a in args]
    outs = [np.zeros(f.nnz_out(i)) for i in range(n_res)]
    dp = ctypes.POINTER(ctypes.c_double)
    arg = (dp * max(sz_arg.value, n_arg))(*[a.ctypes.data_as(dp) for a in ins])
    res = (dp * max(sz_res.value, n_res))(*[o.ctypes.data_as(dp) for o in outs])
    iw = (ctypes.c_longlong * max(sz_iw.value, 1))()
    w = (ctypes.c_double * max(sz_w.value, 1))()
    assert fn(arg, res, iw, w, 0) == 0
    return outs


@pytest.mark.parametrize("law", ["static_q", "gflqr"])
def test_generated_law_compiles_and_matches_casadi(system, law, tmp_path, rng) -> None:
    shape = TreeShape()
    steps = static_q_steps(system) if law == "static_q" else gflqr_steps(system, shape)
    f = steps.first  # the cold Riccati solve inside
    lib = _compile(f, tmp_path)
    worst = 0.0
    for case in training_cases()[::9]:
        x = case.x0 + rng.normal(0, 0.3, 4)
        if law == "static_q":
            ctrl = 10.0 ** rng.uniform(-2, 6, 4)
        else:
            ctrl = decode(shape, random_genes(shape, rng)).to_vector()
        args = [x, case.xstar, ctrl, np.ones(4), np.zeros(f.size1_in(4))]
        ref = [np.asarray(v).ravel() for v in f(*args)]
        got = _call(lib, f, args)
        assert float(ref[3][0]) == 1.0  # the law succeeded
        tau_ref, tau_c = ref[1], got[1]
        worst = max(
            worst, float(np.max(np.abs(tau_c - tau_ref) / np.maximum(1.0, np.abs(tau_ref))))
        )
        np.testing.assert_array_equal(got[3], ref[3])
    assert worst <= 1e-12
