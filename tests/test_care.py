"""Tests of the CasADi CARE solver (gflqr_cas.care) against scipy and in generated C."""

from __future__ import annotations

import shutil
import subprocess

import casadi as ca
import numpy as np
import pytest
import scipy.linalg as sla

from gflqr_cas.care import (
    CareError,
    care_cold,
    care_function,
    care_warm,
    is_second_order,
    lqr,
    solve_care,
)

TARGETS = np.deg2rad(np.arange(-180, 181, 45))
R_ARM = 1e-4 * np.eye(2)


def mass(theta2: float) -> np.ndarray:
    """SPD mass matrix of the paper's 2-DOF arm."""
    m1, m2, l1, r1, r2, i1, i2 = 20.0, 10.0, 1.0, 0.5, 0.5, 20 / 3, 10 / 3
    c = np.cos(theta2)
    m11 = m1 * r1**2 + i1 + i2 + m2 * (l1**2 + r2**2 + 2 * l1 * r2 * c)
    m12 = i2 + m2 * (r2**2 + l1 * r2 * c)
    return np.array([[m11, m12], [m12, i2 + m2 * r2**2]])


def arm_AB(theta2: float, A21: np.ndarray | None = None, A22: np.ndarray | None = None):
    A = np.zeros((4, 4))
    A[0, 2] = A[1, 3] = 1.0
    if A21 is not None:
        A[2:, :2] = A21
    if A22 is not None:
        A[2:, 2:] = A22
    B = np.zeros((4, 2))
    B[2:, :] = np.linalg.inv(mass(theta2))
    return A, B


def rel_residual(A, B, Q, R, P) -> float:
    res = A.T @ P + P @ A - P @ B @ np.linalg.solve(R, B.T @ P) + Q
    return float(np.linalg.norm(res) / np.linalg.norm(Q))


def batch_eval(f: ca.Function, *inputs: np.ndarray):
    """Evaluate f on a batch (first axis) in one mapped call; returns P, K, residual."""
    n = inputs[0].shape[0]
    P, K, r = f.map(n)(*[np.hstack(list(x)) for x in inputs])
    P, K = np.array(P), np.array(K)
    p, m = P.shape[0], K.shape[0]
    return (
        P.reshape(p, n, p).transpose(1, 0, 2),
        K.reshape(m, n, p).transpose(1, 0, 2),
        np.array(r).ravel(),
    )


def test_mass_matrix_matches_spec():
    np.testing.assert_allclose(mass(0.7), [[35.14842, 9.65754], [9.65754, 5.83333]], atol=1e-5)


# --------------------------------------------------------------------------------------
# Cold solve on the arm: >= 1000 random (target, Q) pairs against scipy.
# --------------------------------------------------------------------------------------

N_RANDOM = 1200


@pytest.fixture(scope="module")
def arm_set():
    rng = np.random.default_rng(20240601)
    th = rng.choice(TARGETS, N_RANDOM)
    q = 10.0 ** rng.uniform(-2, 6, (N_RANDOM, 4))
    A = np.array([arm_AB(t)[0] for t in th])
    B = np.array([arm_AB(t)[1] for t in th])
    Q = np.array([np.diag(x) for x in q])
    R = np.repeat(R_ARM[None], N_RANDOM, axis=0)
    ref, ok = [], []
    for a, b, qq, r in zip(A, B, Q, R, strict=True):
        try:
            P = sla.solve_continuous_are(a, b, qq, r)
            good = rel_residual(a, b, qq, r, P) < 1e-8
        except (ValueError, np.linalg.LinAlgError):
            P, good = np.full((4, 4), np.nan), False
        ref.append(P)
        ok.append(good)
    return A, B, Q, R, np.array(ref), np.array(ok)


@pytest.mark.parametrize("structure", ["second_order", "general"])
def test_cold_matches_scipy_on_random_arm_problems(arm_set, structure):
    A, B, Q, R, ref, scipy_ok = arm_set
    P, K, res = batch_eval(care_function(4, 2, structure=structure), A, B, Q, R)
    err = np.linalg.norm(P - ref, axis=(1, 2)) / np.linalg.norm(ref, axis=(1, 2))
    # scipy's default (balanced) solver raises "Reordering ... failed" on ~0.1% of these
    # problems.  There the reference is not usable, and the solution is judged by its own
    # residual and closed-loop eigenvalues below (which are checked for all problems).
    assert scipy_ok.mean() > 0.99
    assert np.all(err[scipy_ok] <= 1e-8), f"max rel err {err[scipy_ok].max():.2e}"
    assert np.all(res <= 1e-11), f"max residual {res.max():.2e}"
    for a, b, qq, r, p, k in zip(A, B, Q, R, P, K, strict=True):
        assert rel_residual(a, b, qq, r, p) <= 1e-11
        np.testing.assert_allclose(k, np.linalg.solve(r, b.T @ p), rtol=1e-12, atol=0)
    eig = np.linalg.eigvals(A - B @ K)
    assert np.all(eig.real < 0)


# --------------------------------------------------------------------------------------
# Warm start from the solution for a neighbouring Q.
# --------------------------------------------------------------------------------------


@pytest.mark.parametrize("structure", ["second_order", "general"])
@pytest.mark.parametrize(
    ("delta", "iterations", "tol"),
    [(1e-3, 2, 1e-12), (1e-2, 2, 1e-9), (1e-2, None, 1e-12), (5e-2, None, 1e-10)],
)
def test_warm_from_neighbouring_Q(arm_set, structure, delta, iterations, tol):
    A, B, Q, R = (x[:300] for x in arm_set[:4])
    rng = np.random.default_rng(7)
    cold = care_function(4, 2, structure=structure)
    Q_prev = Q * (1 + delta * rng.uniform(-1, 1, (len(Q), 1, 4)))
    P_prev, _, r_prev = batch_eval(cold, A, B, Q_prev, R)
    assert np.all(r_prev < 1e-11)
    P_ref, _, _ = batch_eval(cold, A, B, Q, R)
    warm = care_function(4, 2, warm=True, iterations=iterations, structure=structure)
    P, _, res = batch_eval(warm, A, B, Q, R, P_prev)
    err = np.linalg.norm(P - P_ref, axis=(1, 2)) / np.linalg.norm(P_ref, axis=(1, 2))
    assert err.max() <= tol, f"max rel err {err.max():.2e}"
    assert np.all(res <= 10 * tol)


# --------------------------------------------------------------------------------------
# General A21/A22 (gravity, linearisation at a moving state) and unstructured (A, B).
# --------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def second_order_set():
    rng = np.random.default_rng(3)
    out = []
    for _ in range(120):
        A, B = arm_AB(rng.choice(TARGETS), rng.normal(0, 5, (2, 2)), rng.normal(0, 2, (2, 2)))
        Q = np.diag(10.0 ** rng.uniform(-2, 6, 4))
        out.append((A, B, Q, R_ARM))
    return [np.array(x) for x in zip(*out, strict=True)]


@pytest.mark.parametrize("structure", ["second_order", "general"])
def test_cold_and_warm_general_second_order_vs_scipy(second_order_set, structure):
    A, B, Q, R = second_order_set
    ref = np.array([sla.solve_continuous_are(*p) for p in zip(A, B, Q, R, strict=True)])
    P, K, res = batch_eval(care_function(4, 2, structure=structure), A, B, Q, R)
    err = np.linalg.norm(P - ref, axis=(1, 2)) / np.linalg.norm(ref, axis=(1, 2))
    assert err.max() <= 1e-8
    assert res.max() <= 1e-11
    assert np.all(np.linalg.eigvals(A - B @ K).real < 0)
    rng = np.random.default_rng(4)
    Q_prev = Q * (1 + 1e-2 * rng.uniform(-1, 1, (len(Q), 1, 4)))
    P_prev, _, _ = batch_eval(care_function(4, 2, structure=structure), A, B, Q_prev, R)
    Pw, _, resw = batch_eval(
        care_function(4, 2, warm=True, structure=structure), A, B, Q, R, P_prev
    )
    errw = np.linalg.norm(Pw - ref, axis=(1, 2)) / np.linalg.norm(ref, axis=(1, 2))
    assert errw.max() <= 1e-8
    assert resw.max() <= 1e-11


@pytest.mark.parametrize(("h", "m"), [(1, 1), (2, 1), (3, 3), (3, 2)])
def test_second_order_other_sizes_vs_scipy(h, m):
    """The reduced Lyapunov solve for h != 2 (1x1 division, 9x9 QR), also under-actuated."""
    rng = np.random.default_rng(10 * h + m)
    n = 2 * h
    cold = care_function(n, m, structure="second_order")
    # Random under-actuated data are far worse conditioned than the arm (cond(P) up to 1e7
    # here): a 2% change of Q then needs 4-5 Newton steps instead of the default 3.
    warm = care_function(n, m, warm=True, iterations=5, structure="second_order")
    for _ in range(15):
        A = np.zeros((n, n))
        A[:h, h:] = np.eye(h)
        A[h:, :] = rng.normal(0, 2, (h, n))
        B = np.zeros((n, m))
        B[h:] = rng.normal(0, 1, (h, m))
        Q = np.diag(10.0 ** rng.uniform(-2, 4, n))
        R = np.diag(10.0 ** rng.uniform(-4, 0, m))
        ref = sla.solve_continuous_are(A, B, Q, R)
        P, _, r = (np.array(x) for x in cold(A, B, Q, R))
        assert np.linalg.norm(P - ref) / np.linalg.norm(ref) <= 1e-8
        assert np.isfinite(r.item())
        assert backward_error(A, B, Q, R, P) <= 1e-13
        Pw, _, rw = (np.array(x) for x in warm(A, B, 1.02 * Q, R, P))
        ref_w = sla.solve_continuous_are(A, B, 1.02 * Q, R)
        assert np.linalg.norm(Pw - ref_w) / np.linalg.norm(ref_w) <= 1e-8
        assert np.isfinite(rw.item())
        assert backward_error(A, B, 1.02 * Q, R, Pw) <= 1e-13


def random_spd(rng: np.random.Generator, n: int, log_range: float) -> np.ndarray:
    U, _ = np.linalg.qr(rng.normal(size=(n, n)))
    S = U @ np.diag(10.0 ** rng.uniform(-log_range, log_range, n)) @ U.T
    return 0.5 * (S + S.T)


def backward_error(A, B, Q, R, P) -> float:
    """Normwise backward error of P; unlike ||Res|| / ||Q|| it has no floor above eps when
    ||P B R^-1 B^T P|| >> ||Q||, which random unstable A often gives."""
    G = B @ np.linalg.solve(R, B.T)
    res = A.T @ P + P @ A - P @ G @ P + Q
    scale = np.linalg.norm(Q) + 2 * np.linalg.norm(A) * np.linalg.norm(P)
    return float(np.linalg.norm(res) / (scale + np.linalg.norm(P) ** 2 * np.linalg.norm(G)))


@pytest.mark.parametrize(("n", "m"), [(4, 2), (3, 1), (5, 2), (2, 2)])
def test_cold_and_warm_unstructured_vs_scipy(n, m):
    rng = np.random.default_rng(100 * n + m)
    cold = care_function(n, m)
    warm = care_function(n, m, warm=True)
    checked = 0
    for _ in range(40):
        A = rng.normal(0, 2, (n, n))  # often unstable; random B makes (A, B) controllable
        B = rng.normal(0, 1, (n, m))
        Q = random_spd(rng, n, 3)
        R = random_spd(rng, m, 2)
        P, K, _ = (np.array(x) for x in cold(A, B, Q, R))
        assert backward_error(A, B, Q, R, P) <= 1e-13
        assert np.all(np.linalg.eigvals(A - B @ K).real < 0)
        Pw, _, _ = (np.array(x) for x in warm(A, B, 1.01 * Q, R, P))
        assert backward_error(A, B, 1.01 * Q, R, Pw) <= 1e-13
        ref = sla.solve_continuous_are(A, B, Q, R)
        ref_w = sla.solve_continuous_are(A, B, 1.01 * Q, R)
        # Only where scipy's own solution is accurate is it a reference.
        if max(backward_error(A, B, Q, R, ref), backward_error(A, B, 1.01 * Q, R, ref_w)) > 1e-14:
            continue
        checked += 1
        assert np.linalg.norm(P - ref) / np.linalg.norm(ref) <= 1e-8
        assert np.linalg.norm(Pw - ref_w) / np.linalg.norm(ref_w) <= 1e-8
    assert checked >= 30


# --------------------------------------------------------------------------------------
# Structure handling and the symbolic front ends.
# --------------------------------------------------------------------------------------


def test_structure_detection():
    A, B = arm_AB(0.3)
    assert is_second_order(A, B)
    assert is_second_order(ca.DM(A), ca.DM(B))
    A2 = A.copy()
    A2[0, 0] = 1e-300
    assert not is_second_order(A2, B)
    B2 = B.copy()
    B2[1, 0] = 1.0
    assert not is_second_order(A, B2)
    assert not is_second_order(np.zeros((3, 3)), np.zeros((3, 1)))
    # SX with the structure in its sparsity/constants
    A21 = ca.SX.sym("A21", 2, 2)
    As = ca.vertcat(ca.horzcat(ca.SX(2, 2), ca.SX.eye(2)), ca.horzcat(A21, ca.SX(2, 2)))
    Bs = ca.vertcat(ca.SX(2, 2), ca.SX.sym("B2", 2, 2))
    assert is_second_order(As, Bs)
    assert not is_second_order(ca.SX.sym("A", 4, 4), Bs)


def test_second_order_function_flags_unstructured_input():
    A, B = arm_AB(0.3)
    Q, R = np.diag([1.0, 2, 3, 4]), R_ARM
    f = care_function(4, 2, structure="second_order")
    assert float(f(A, B, Q, R)[2]) < 1e-12
    A_bad = A.copy()
    A_bad[0, 1] = 0.5
    assert float(f(A_bad, B, Q, R)[2]) == np.inf
    B_bad = B.copy()
    B_bad[0, 0] = 0.1
    assert float(f(A, B_bad, Q, R)[2]) == np.inf
    # the general function solves the unstructured problem correctly
    P = care_function(4, 2)(A_bad, B_bad, Q, R)[0]
    np.testing.assert_allclose(P, sla.solve_continuous_are(A_bad, B_bad, Q, R), rtol=1e-8)


def test_sx_mx_and_numeric_front_ends():
    A, B = arm_AB(-0.8)
    Q, R = np.diag([1e3, 1e-1, 10.0, 1e5]), R_ARM
    ref = sla.solve_continuous_are(A, B, Q, R)
    # numeric -> DM
    P, _, r = care_cold(A, B, Q, R)
    assert isinstance(P, ca.DM)
    assert float(r) < 1e-12
    np.testing.assert_allclose(np.array(P), ref, rtol=1e-9)
    # SX, inlined, with the structure in the sparsity pattern -> detected automatically
    B2 = ca.SX.sym("B2", 2, 2)
    q = ca.SX.sym("q", 4)
    As = ca.SX(A)
    Bs = ca.vertcat(ca.SX(2, 2), B2)
    Ps, Ks, rs = care_cold(As, Bs, ca.diag(q), ca.SX(R))
    f = ca.Function("f", [B2, q], [Ps, Ks, rs])
    np.testing.assert_allclose(np.array(f(B[2:], np.diag(Q))[0]), ref, rtol=1e-9)
    # MX -> a call of the cached SX Function
    Am, Bm, Qm, Rm = (
        ca.MX.sym("A", 4, 4),
        ca.MX.sym("B", 4, 2),
        ca.MX.sym("Q", 4, 4),
        ca.MX.sym("R", 2, 2),
    )
    Pm, Km, rm = care_cold(Am, Bm, Qm, Rm)
    g = ca.Function("g", [Am, Bm, Qm, Rm], [Pm, Km, rm])
    np.testing.assert_allclose(np.array(g(A, B, Q, R)[0]), ref, rtol=1e-9)
    Pw, _, rw = care_warm(Am, Bm, Qm, Rm, Pm)
    gw = ca.Function("gw", [Am, Bm, Qm, Rm], [Pw, rw])
    np.testing.assert_allclose(np.array(gw(A, B, Q, R)[0]), ref, rtol=1e-9)


def test_function_interface():
    f = care_function(4, 2)
    assert f.name() == "care"
    assert f.name_in() == ["A", "B", "Q", "R"]
    assert f.name_out() == ["P", "K", "residual"]
    fw = care_function(4, 2, warm=True)
    assert fw.name() == "care_warm"
    assert fw.name_in() == ["A", "B", "Q", "R", "P_prev"]
    assert fw.size_out(1) == (2, 4)
    assert fw.size_out(2) == (1, 1)


# --------------------------------------------------------------------------------------
# Generated C.
# --------------------------------------------------------------------------------------

GCC = shutil.which("gcc")


@pytest.mark.skipif(GCC is None, reason="needs gcc")
@pytest.mark.parametrize(
    ("warm", "structure"), [(False, "second_order"), (True, "second_order"), (True, "general")]
)
def test_generated_c_compiles_and_matches(tmp_path, monkeypatch, warm, structure):
    monkeypatch.chdir(tmp_path)
    name = f"care_{'warm' if warm else 'cold'}_{structure}"
    f = care_function(4, 2, warm=warm, structure=structure, name=name)
    src = f.generate(f"{name}.c")
    subprocess.run(
        [GCC, "-std=c99", "-Wall", "-Werror", "-O2", "-c", src, "-o", f"{name}.o"],
        check=True,
        capture_output=True,
    )
    subprocess.run(
        [GCC, "-std=c99", "-O2", "-shared", "-fPIC", src, "-o", f"lib{name}.so", "-lm"],
        check=True,
        capture_output=True,
    )
    g = ca.external(name, str(tmp_path / f"lib{name}.so"))
    rng = np.random.default_rng(5)
    for _ in range(20):
        A, B = arm_AB(rng.choice(TARGETS))
        Q = np.diag(10.0 ** rng.uniform(-2, 6, 4))
        args = [A, B, Q, R_ARM]
        if warm:
            args.append(np.array(care_function(4, 2)(A, B, Q * 1.02, R_ARM)[0]))
        for x, y in zip(f(*args), g(*args), strict=True):
            x, y = np.array(x), np.array(y)
            assert np.linalg.norm(x - y) <= 1e-12 * max(np.linalg.norm(x), 1e-300)
        assert float(g(*args)[2]) < 1e-11


# --------------------------------------------------------------------------------------
# Failures are reported.
# --------------------------------------------------------------------------------------


@pytest.mark.parametrize("which", ["A", "B", "Q", "R"])
@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_non_finite_input_raises(which, bad):
    A, B = arm_AB(0.0)
    data = {"A": A, "B": B, "Q": np.diag([1.0, 2, 3, 4]), "R": R_ARM.copy()}
    data[which] = data[which].copy()
    data[which][-1, -1] = bad
    with pytest.raises(CareError, match=f"non-finite entries in {which}"):
        solve_care(data["A"], data["B"], data["Q"], data["R"])


@pytest.mark.parametrize(
    ("warm", "structure"),
    [(False, "second_order"), (False, "general"), (True, "second_order"), (True, "general")],
)
@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_input_gives_non_finite_residual(warm, structure, bad):
    """Every input entry that is read, if NaN/inf, makes the residual output non-finite."""
    A, B = arm_AB(0.4)
    Q = np.diag([1.0, 10, 100, 1000])
    f = care_function(4, 2, warm=warm, structure=structure)
    args = [A, B, Q, R_ARM]
    if warm:
        args.append(np.array(care_function(4, 2)(A, B, Q, R_ARM)[0]))
    assert np.isfinite(float(f(*args)[2]))
    for k, x in enumerate(args):
        for idx in np.ndindex(x.shape):
            bad_args = [a.copy() for a in args]
            bad_args[k][idx] = bad
            r = float(f(*bad_args)[2])
            assert not np.isfinite(r), (f.name_in(k), idx, r)


def test_uncontrollable_pair_raises():
    A, _ = arm_AB(0.0)
    with pytest.raises(CareError, match="not stabilisable"):
        solve_care(A, np.zeros((4, 2)), np.eye(4), R_ARM)
    # one unstable uncontrollable mode
    A2 = np.diag([1.0, -1.0])
    with pytest.raises(CareError, match="not stabilisable"):
        solve_care(A2, np.array([[0.0], [1.0]]), np.eye(2), np.eye(1))


def test_bad_weights_raise():
    A, B = arm_AB(0.0)
    with pytest.raises(CareError, match="R is not symmetric positive definite"):
        solve_care(A, B, np.eye(4), -np.eye(2))
    with pytest.raises(CareError, match="Q is not symmetric positive definite"):
        solve_care(A, B, np.diag([1.0, 1, 1, -1]), R_ARM)
    with pytest.raises(CareError, match="Q is not symmetric"):
        solve_care(A, B, np.eye(4) + np.triu(np.ones((4, 4)), 1), R_ARM)
    with pytest.raises(ValueError, match="shape"):
        solve_care(A, B, np.eye(3), R_ARM)


def test_warm_start_from_non_stabilising_guess_is_flagged():
    A, B = arm_AB(0.0)
    Q = np.diag([1.0, 10, 100, 1000])
    for structure in ("second_order", "general"):
        fw = care_function(4, 2, warm=True, structure=structure)
        for P0 in (np.zeros((4, 4)), -np.eye(4)):
            r = float(fw(A, B, Q, R_ARM, P0)[2])
            assert not (r <= 1e-8)


def test_tolerance_is_enforced():
    A, B = arm_AB(0.0)
    with pytest.raises(CareError, match="residual"):
        solve_care(A, B, np.diag([1e-2, 1e6, 1e-2, 1e6]), R_ARM, tol=0.0)


# --------------------------------------------------------------------------------------
# Numeric wrappers.
# --------------------------------------------------------------------------------------


def test_solve_care_and_lqr():
    A, B = arm_AB(np.pi / 4)
    Q = np.diag([1e4, 1e2, 1.0, 1e-2])
    ref = sla.solve_continuous_are(A, B, Q, R_ARM)
    P, K = solve_care(A, B, Q, R_ARM)
    np.testing.assert_allclose(K, np.linalg.solve(R_ARM, B.T @ P), rtol=1e-12)
    np.testing.assert_allclose(P, ref, rtol=1e-9)
    K2, P2, E = lqr(A, B, Q, R_ARM)
    np.testing.assert_allclose(K2, np.linalg.solve(R_ARM, B.T @ ref), rtol=1e-9)
    np.testing.assert_allclose(P2, P)
    np.testing.assert_allclose(np.sort_complex(E), np.sort_complex(np.linalg.eigvals(A - B @ K2)))
    assert np.all(E.real < 0)
    # single input given as a vector
    K1, _, E1 = lqr([[0.0, 1.0], [0.0, 0.0]], [0.0, 1.0], np.eye(2), [[1.0]])
    np.testing.assert_allclose(K1, [[1.0, np.sqrt(3.0)]], rtol=1e-10)
    assert np.all(E1.real < 0)
