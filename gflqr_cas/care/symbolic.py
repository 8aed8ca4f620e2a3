"""The cold and warm CARE solves as CasADi SX graphs, and their cached Functions.

See :mod:`gflqr_cas.care` for the algorithms and the failure reporting; the dense
building blocks are in :mod:`gflqr_cas.care.matrix`.
"""

from __future__ import annotations

import functools
from typing import Literal

import casadi as ca
import numpy as np

from .matrix import (
    Matrix,
    Scalar,
    _chol,
    _combine,
    _lyap_general,
    _lyap_second_order,
    _mul,
    _Rows,
    _spd_inv,
    _sym_part,
    _sym_product,
    _symmetric,
    _tril_inv,
)

#: Sign-function iterations of the cold solve.  Measured on log-uniform
#: ``Q in [1e-2, 1e6]^4``, ``R = 1e-4 I`` (the arm): 7 iterations reach a relative
#: residual of 1e-9 and 8 the rounding floor (~1e-12); followed by one Newton step, 7 are
#: enough even for ``Q in [1e-6, 1e10]^4``, so the default has an iteration of margin.
SIGN_ITERATIONS = 8
#: Newton-Kleinman refinement steps after the sign function in the cold solve.  The
#: sign function also converges within 8 iterations on general (non-normal, unstable) data,
#: but its accuracy is then limited by the conditioning of the sign computation (relative
#: residuals of 1e-3..1e1 were seen on random 4x4 problems with eigenvalues near the
#: imaginary axis); Newton from that stabilising point converges quadratically.  One
#: step suffices for the arm (1e-15), the second one is for general data.
REFINE_STEPS = 2
#: Newton-Kleinman steps of the warm solve; the toolkit's one statement of the default
#: (``[lqr] warm_iterations``, :class:`gflqr_cas.config.LqrConfig`, uses this value).
#: The error is roughly squared per step once it is small.  Measured from the solution
#: for ``Q 10^(d u)``, ``u`` uniform in ``[-1, 1]`` per entry (arm at the nine target
#: ``theta2``, ``Q in [1e-2, 1e6]^4``, ``R = 1e-4 I``, 2000 problems), max relative
#: error of ``P`` and share of solves whose residual fails ``care_tol = 1e-8``:
#: ``d = 0.01`` decade: 3 steps 6e-16; ``d = 0.1``: 3 steps 4e-9, 4 steps 5e-16;
#: ``d = 0.3``: 3 steps 8e-5 (69 % fail), 4 steps 8e-9, 6 steps 5e-16;
#: ``d = 1``: 4 steps 2e-1 (74 % fail), 6 steps 2e-4 (0.4 % fail), 8 steps 2e-15.
#: Three steps would do for a smoothly moving ``Q``, but a fuzzy tree can move ``Q`` by
#: a decade between control steps (a bid crossing into another rule), and each failed
#: warm step costs a cold solve; 6 absorbs jumps of a factor 2 to rounding and leaves
#: the cold fallback for the rare decade jump.  The shipped controller
#: (``models/gflqr_planar2dof.json`` records ``warm_iterations = 6``) and every recorded
#: result use 6, so changing it changes the numbers.
WARM_ITERATIONS = 6

Structure = Literal["auto", "general", "second_order"]

_TINY = 1e-300  # floor of ||Q||_F in the relative residual (keeps Q = 0 from dividing by 0)

# --------------------------------------------------------------------------------------
# Riccati pieces.
# --------------------------------------------------------------------------------------


class _Problem:
    """SX data of one CARE, with the structure used to build the graph."""

    def __init__(self, A: Matrix, B: Matrix, Q: Matrix, R: Matrix, second_order: bool):
        n, m = A.shape[0], B.shape[1]
        if A.shape != (n, n) or B.shape[0] != n or Q.shape != (n, n) or R.shape != (m, m):
            raise ValueError(
                f"inconsistent shapes: A {A.shape}, B {B.shape}, Q {Q.shape}, R {R.shape}"
            )
        self.n, self.m = n, m
        self.second_order = second_order
        self.violation: Scalar = ca.SX(0)
        if second_order:
            if n % 2:
                raise ValueError(f"structure='second_order' needs an even state size, got {n}")
            h = n // 2
            top_A = ca.horzcat(ca.SX(h, h), ca.SX.eye(h))
            # Only the lower block rows are read; the upper ones must be [0 I] and 0.
            # Any deviation is reported through the residual instead of being ignored.
            self.violation = ca.sum1(ca.sum2(ca.fabs(A[:h, :] - top_A))) + ca.sum1(
                ca.sum2(ca.fabs(B[:h, :]))
            )
            A = ca.vertcat(top_A, A[h:, :])
            B = ca.vertcat(ca.SX(h, m), B[h:, :])
        self.A, self.B = A, B
        self.Q = _sym_part(Q)
        self.Rinv, _ = _spd_inv(_sym_part(R))


def _gain_and_residual(pb: _Problem, P: Matrix) -> tuple[Matrix, Matrix]:
    """``K = R^{-1} B^T P`` and the (symmetric) CARE residual at ``P``."""
    BtP = _mul(pb.B.T, P)
    K = _mul(pb.Rinv, BtP)
    PA = _mul(P, pb.A)
    res = _symmetric(
        pb.n, lambda i, j: PA[i, j] + PA[j, i] - ca.dot(BtP[:, i], K[:, j]) + pb.Q[i, j]
    )
    return K, res


def _newton_step(pb: _Problem, P: Matrix) -> Matrix:
    """One Newton-Kleinman step in correction form (``P`` must be stabilising)."""
    K, res = _gain_and_residual(pb, P)
    Ac = pb.A - _mul(pb.B, K)
    lyap = _lyap_second_order if pb.second_order else _lyap_general
    D = lyap(Ac, -res)
    return _symmetric(pb.n, lambda i, j: P[i, j] + D[i, j])


def _sign_solve(pb: _Problem, iterations: int) -> Matrix:
    """Scaled Newton iteration for the sign function, on ``S = [[-N, C^T], [C, D]]``."""
    n = pb.n
    N = pb.Q
    C = -pb.A
    D = _sym_product(_mul(pb.B, pb.Rinv), pb.B)  # G = B R^-1 B^T
    for _ in range(iterations):
        LN, dN = _chol(N)
        Li = _tril_inv(LN, dN)  # N^-1 = Li^T Li
        Ni = _sym_product(Li.T, Li.T)
        T = _mul(Li, C.T)
        SDi, LSD = _spd_inv(D + _sym_product(T.T, T.T))  # (D + C N^-1 C^T)^-1
        U = _mul(Li.T, T)  # N^-1 C^T
        V = _mul(U, SDi)  # N^-1 C^T SD^-1 = (S^-1)_12
        # -(S^-1)_11 = N^-1 - N^-1 C^T SD^-1 C N^-1.  The subtraction can cancel, but the
        # sign iteration damps such errors (the alternative through D^-1 is not defined in
        # the first step, where D = G is singular, and measured no more accurate).
        SNi = _symmetric(n, lambda i, j, Ni=Ni, V=V, U=U: Ni[i, j] - ca.dot(V[i, :], U[j, :]))
        # Determinant scaling c = |det S|^(1/2n) = (prod_i LN_ii LSD_ii)^(1/n).
        p = LN[0][0] * LSD[0][0]
        for i in range(1, n):
            p = p * (LN[i][i] * LSD[i][i])
        c = ca.sqrt(ca.sqrt(p)) if n == 4 else p ** (1.0 / n)
        a, g = 0.5 / c, 0.5 * c
        N = _combine(a, N, g, SDi)
        D = _combine(a, D, g, SNi)
        C = a * C + g * V
    # At convergence S = J sign(H) and the stable invariant subspace [I; P] gives
    # S22 P = I - S21.
    Di, _ = _spd_inv(D)
    return _sym_part(_mul(Di, ca.SX.eye(n) - C))


def _outputs(pb: _Problem, P: Matrix) -> tuple[Matrix, Matrix, Scalar]:
    K, res = _gain_and_residual(pb, P)
    rel = ca.norm_fro(res) / ca.fmax(ca.norm_fro(pb.Q), _TINY)
    # Positive definiteness of P through the pivots of P = L diag(d) L^T.
    n = pb.n
    L: _Rows = [[ca.SX(1, 1) for _ in range(n)] for _ in range(n)]
    d: list[Scalar] = []
    for j in range(n):
        ld = [L[j][k] * d[k] for k in range(j)]
        dj = P[j, j]
        for k in range(j):
            dj = dj - ld[k] * L[j][k]
        d.append(dj)
        if j < n - 1:
            inv = 1 / dj
            for i in range(j + 1, n):
                s = P[i, j]
                for k in range(j):
                    s = s - L[i][k] * ld[k]
                L[i][j] = s * inv
    dmin = d[0]
    for e in d[1:]:
        dmin = ca.fmin(dmin, e)
    rel = rel + ca.if_else(dmin > 0, 0, ca.inf)
    if not pb.violation.is_zero():
        rel = rel + ca.if_else(pb.violation == 0, 0, ca.inf)
    return P, K, rel


# --------------------------------------------------------------------------------------
# Public builders.
# --------------------------------------------------------------------------------------


def is_second_order(A: Matrix, B: Matrix) -> bool:
    """Whether ``A = [[0, I], [*, *]]`` and ``B = [[0], [*]]`` hold structurally.

    For SX data an entry counts as zero/one only if it is a structural zero or the
    constant 0/1; numeric data are compared exactly.
    """
    A = ca.SX(A) if not isinstance(A, ca.SX) else A
    B = ca.SX(B) if not isinstance(B, ca.SX) else B
    n = A.shape[0]
    if n % 2 or A.shape[1] != n or B.shape[0] != n:
        return False
    h = n // 2
    for i in range(h):
        for j in range(n):
            e = A[i, j]
            if not (e.is_one() if j == h + i else e.is_zero()):
                return False
        for j in range(B.shape[1]):
            if not B[i, j].is_zero():
                return False
    return True


def _resolve_structure(structure: Structure, A: Matrix, B: Matrix) -> bool:
    if structure == "auto":
        return is_second_order(A, B)
    if structure not in ("general", "second_order"):
        raise ValueError(f"unknown structure {structure!r}")
    return structure == "second_order"


def _kind(*xs: Matrix) -> str:
    if any(isinstance(x, ca.MX) for x in xs):
        return "MX"
    if any(isinstance(x, ca.SX) for x in xs):
        return "SX"
    return "num"


def _solve(
    A: Matrix,
    B: Matrix,
    Q: Matrix,
    R: Matrix,
    P_prev: Matrix | None,
    *,
    iterations: int,
    refine: int,
    structure: Structure,
) -> tuple[Matrix, Matrix, Matrix]:
    warm = P_prev is not None
    args = [A, B, Q, R] + ([P_prev] if warm else [])
    kind = _kind(*args)
    if kind != "SX":
        # MX graphs and numbers go through the (cached) SX Function: an MX graph built
        # entry by entry would be far slower to evaluate.
        if structure == "auto":
            second = kind == "num" and is_second_order(ca.DM(A), ca.DM(B))
            structure = "second_order" if second else "general"
        n = A.shape[0] if hasattr(A, "shape") else np.shape(A)[0]
        m = B.shape[1] if hasattr(B, "shape") else np.shape(B)[1]
        f = care_function(
            n, m, warm=warm, iterations=iterations, refine=refine, structure=structure
        )
        out = f(*args)
        return out[0], out[1], out[2]
    A, B, Q, R = (ca.SX(x) for x in (A, B, Q, R))
    pb = _Problem(A, B, Q, R, _resolve_structure(structure, A, B))
    if P_prev is not None:
        P = _sym_part(ca.SX(P_prev))
        steps = iterations
    else:
        P = _sign_solve(pb, iterations)
        steps = refine
    for _ in range(steps):
        P = _newton_step(pb, P)
    return _outputs(pb, P)


def care_cold(
    A: Matrix,
    B: Matrix,
    Q: Matrix,
    R: Matrix,
    *,
    iterations: int | None = None,
    refine: int = REFINE_STEPS,
    structure: Structure = "auto",
) -> tuple[Matrix, Matrix, Matrix]:
    """Cold CARE solve (no initial guess) as CasADi operations.

    Parameters
    ----------
    A, B, Q, R
        Problem data, ``n x n``, ``n x m``, ``n x n``, ``m x m``.  ``Q`` and ``R`` must be
        symmetric positive definite (their symmetric parts are used).  SX inputs give SX
        expressions inlined in the caller's graph; MX inputs give a call of
        :func:`care_function` (MX); numeric inputs are evaluated (DM).
    iterations
        Sign-function iterations, ``None`` for :data:`SIGN_ITERATIONS`.
    refine
        Newton-Kleinman steps after the sign function.
    structure
        ``"second_order"`` uses only the lower block rows of ``A`` and ``B`` and assumes
        ``A = [[0, I], [A21, A22]]``, ``B = [[0], [B2]]`` (a violation makes the residual
        ``inf``); ``"general"`` uses no structure; ``"auto"`` picks ``"second_order"``
        when the upper block rows are structurally ``[0 I]`` and ``0`` (constants in SX,
        exact values for numbers; MX is treated as general).

    Returns
    -------
    P
        Stabilising solution (``n x n``, symmetric).
    K
        Gain ``R^{-1} B^T P`` (``m x n``).
    residual
        Relative residual (scalar): NaN for non-finite input, ``inf`` if ``P`` is not
        positive definite or the declared structure is violated.
    """
    its = SIGN_ITERATIONS if iterations is None else iterations
    return _solve(A, B, Q, R, None, iterations=its, refine=refine, structure=structure)


def care_warm(
    A: Matrix,
    B: Matrix,
    Q: Matrix,
    R: Matrix,
    P_prev: Matrix,
    *,
    iterations: int = WARM_ITERATIONS,
    structure: Structure = "auto",
) -> tuple[Matrix, Matrix, Matrix]:
    """Warm-started CARE solve: ``iterations`` Newton-Kleinman steps from ``P_prev``.

    ``P_prev`` must be stabilising for ``(A, B)``, e.g. the solution of the previous
    control step (any ``Q``) with the same ``A`` and ``B``.  The number of steps is fixed;
    see :data:`WARM_ITERATIONS` for the accuracy it gives.  Parameters and returns are
    those of :func:`care_cold`; a non-stabilising ``P_prev`` typically shows up as a
    residual that is large, NaN or ``inf`` (non positive definite ``P``).
    """
    return _solve(A, B, Q, R, P_prev, iterations=iterations, refine=0, structure=structure)


@functools.lru_cache(maxsize=64)
def care_function(
    n: int,
    m: int,
    *,
    warm: bool = False,
    iterations: int | None = None,
    refine: int = REFINE_STEPS,
    structure: Literal["general", "second_order"] = "general",
    name: str | None = None,
) -> ca.Function:
    """CasADi Function of the cold or warm CARE solve, ready for code generation.

    Parameters
    ----------
    n, m
        State and input sizes.
    warm
        ``False``: Function ``care(A, B, Q, R) -> (P, K, residual)`` (:func:`care_cold`).
        ``True``: ``care_warm(A, B, Q, R, P_prev) -> (P, K, residual)``
        (:func:`care_warm`).
    iterations
        Sign iterations (cold) or Newton steps (warm); ``None`` for the defaults
        :data:`SIGN_ITERATIONS` / :data:`WARM_ITERATIONS`.
    refine
        Newton refinement steps of the cold solve (ignored when ``warm``).
    structure
        ``"second_order"`` builds the fast path for ``A = [[0, I], [A21, A22]]``,
        ``B = [[0], [B2]]``; the inputs keep their full shapes and the residual output is
        ``inf`` if their upper block rows differ from ``[0 I]`` and ``0``.
    name
        Function name (default ``"care"`` / ``"care_warm"``), also the C symbol name.

    Returns
    -------
    casadi.Function
        SX Function with dense inputs ``A, B, Q, R(, P_prev)`` and outputs ``P`` (n x n),
        ``K`` (m x n) and ``residual`` (1 x 1).
    """
    A = ca.SX.sym("A", n, n)
    B = ca.SX.sym("B", n, m)
    Q = ca.SX.sym("Q", n, n)
    R = ca.SX.sym("R", m, m)
    ins = [A, B, Q, R]
    if warm:
        Pp = ca.SX.sym("P_prev", n, n)
        ins.append(Pp)
        its = WARM_ITERATIONS if iterations is None else iterations
        outs = care_warm(A, B, Q, R, Pp, iterations=its, structure=structure)
    else:
        outs = care_cold(A, B, Q, R, iterations=iterations, refine=refine, structure=structure)
    return ca.Function(
        name or ("care_warm" if warm else "care"),
        ins,
        list(outs),
        ["A", "B", "Q", "R"] + (["P_prev"] if warm else []),
        ["P", "K", "residual"],
    )
