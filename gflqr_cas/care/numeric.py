"""Numeric CARE and LQR on top of the cold solve, with a diagnosis of failed solves."""

from __future__ import annotations

import casadi as ca
import numpy as np
import numpy.typing as npt

from ..errors import CareError
from .symbolic import care_function, is_second_order

# --------------------------------------------------------------------------------------
# Numeric wrappers.
# --------------------------------------------------------------------------------------


def _as_matrix(name: str, x: npt.ArrayLike, shape: tuple[int, int]) -> np.ndarray:
    a = np.array(x, dtype=float, ndmin=2)
    if a.shape != shape:
        raise ValueError(f"{name} has shape {a.shape}, expected {shape}")
    if not np.all(np.isfinite(a)):
        raise CareError(f"non-finite entries in {name} (NaN or inf)")
    return a


def _diagnose(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray) -> str | None:
    """Name the defect of the data that explains a failed solve, if there is one."""
    for name, M in (("R", R), ("Q", Q)):
        S = 0.5 * (M + M.T)
        if np.linalg.eigvalsh(S).min() <= 0.0:
            return f"{name} is not symmetric positive definite"
    n = A.shape[0]
    scale = max(float(np.linalg.norm(A, 2)), float(np.linalg.norm(B, 2)), 1.0)
    for lam in np.linalg.eigvals(A):
        if lam.real >= -1e-12 * scale:
            sv = np.linalg.svd(np.hstack([A - lam * np.eye(n), B]), compute_uv=False)
            if sv[n - 1] <= 1e-10 * scale:
                return (
                    f"(A, B) is not stabilisable: the mode with eigenvalue {lam:.6g} is "
                    "not controllable"
                )
    return None


def solve_care(
    A: npt.ArrayLike,
    B: npt.ArrayLike,
    Q: npt.ArrayLike,
    R: npt.ArrayLike,
    *,
    tol: float = 1e-8,
) -> tuple[np.ndarray, np.ndarray]:
    """Solve the CARE numerically with the cold solve (:func:`care_function`).

    Parameters
    ----------
    A, B, Q, R
        Problem data as array-likes; ``Q`` and ``R`` symmetric positive definite.
    tol
        Largest accepted relative residual.

    Returns
    -------
    P, K
        Stabilising solution and gain ``R^{-1} B^T P``.

    Raises
    ------
    CareError
        On non-finite input, non-symmetric or non positive definite ``Q``/``R``, a
        non-stabilisable ``(A, B)`` or a residual above ``tol``.
    ValueError
        On inconsistent shapes.
    """
    Aa = np.array(A, dtype=float, ndmin=2)
    n = Aa.shape[0]
    Ba = np.array(B, dtype=float, ndmin=2)
    if Ba.shape[0] != n and Ba.size == n:
        Ba = Ba.reshape(n, 1)
    m = Ba.shape[1]
    Aa = _as_matrix("A", Aa, (n, n))
    Ba = _as_matrix("B", Ba, (n, m))
    Qa = _as_matrix("Q", Q, (n, n))
    Ra = _as_matrix("R", R, (m, m))
    for name, M in (("Q", Qa), ("R", Ra)):
        if not np.allclose(M, M.T, rtol=1e-12, atol=0.0):
            raise CareError(f"{name} is not symmetric")
    second = bool(is_second_order(ca.DM(Aa), ca.DM(Ba)))
    f = care_function(n, m, structure="second_order" if second else "general")
    P, K, res = (np.array(v) for v in f(Aa, Ba, Qa, Ra))
    r = float(res.item())
    if not (np.isfinite(r) and r <= tol):
        why = _diagnose(Aa, Ba, Qa, Ra)
        if why is None:
            why = (
                "the solve did not converge"
                if np.isfinite(r)
                else "the solve broke down (the Hamiltonian may have eigenvalues on the "
                "imaginary axis)"
            )
        raise CareError(f"CARE not solved: {why} (relative residual {r:.3g}, tol {tol:g})")
    return P, K


def lqr(
    A: npt.ArrayLike, B: npt.ArrayLike, Q: npt.ArrayLike, R: npt.ArrayLike
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Continuous-time LQR, python-control style.

    Returns
    -------
    K
        State feedback gain (``u = -K x``).
    P
        Stabilising CARE solution.
    E
        Closed-loop eigenvalues, of ``A - B K``.

    Raises
    ------
    CareError
        As :func:`solve_care`.
    """
    P, K = solve_care(A, B, Q, R)
    Aa = np.array(A, dtype=float, ndmin=2)
    Ba = np.array(B, dtype=float, ndmin=2).reshape(Aa.shape[0], -1)
    E = np.linalg.eigvals(Aa - Ba @ K)
    return K, P, E
