"""Continuous algebraic Riccati equation (CARE) solver written as CasADi SX operations.

The LQR law of this toolkit re-solves

.. math:: A^T P + P A - P B R^{-1} B^T P + Q = 0

at every control step because the fuzzy system changes ``Q``.  Everything here is a
fixed, loop-free expression graph, so the whole control law can be turned into plain C
with :meth:`casadi.Function.generate` (no CasADi runtime, no plugins) and stays fast
there.

Algorithms
----------
*Cold solve* (:func:`care_cold`, no initial guess): Newton's iteration for the matrix
sign function of the Hamiltonian, ``Z <- (Z/c + c Z^{-1})/2`` with determinant scaling
``c = |det Z|^{1/2n}``, written on the symmetric matrix ``S = J Z``.  ``S`` starts as
``[[-Q, -A^T], [-A, G]]`` with ``G = B R^{-1} B^T`` and stays *quasi-definite* (negative
definite (1,1) block, positive definite (2,2) block) along the whole iteration, because
``J S^{-1} J`` has the same sign pattern as ``S``.  Its inverse therefore needs only
two ``n x n`` Cholesky factorisations (of ``N = -S11`` and of the Schur complement
``D + C N^{-1} C^T``): no pivoting, which an expression graph cannot do cheaply, and no
``2n x 2n`` elimination.  ``P`` is read off as ``P = S22^{-1} (I - S21)``.  The sign
step is followed by Newton-Kleinman refinement steps (below), which removes the
rounding floor that the sign function hits on the widest ``Q`` spreads.

*Warm solve* (:func:`care_warm`): Newton-Kleinman in correction form starting from
``P_prev``: with ``K = R^{-1} B^T P``, ``Ac = A - B K`` and the CARE residual ``Res(P)``,
solve the Lyapunov equation ``Ac^T D + D Ac = -Res(P)`` and set ``P <- P + D``.  Because
the correction form only needs the *correction* to be accurate relative to its own size,
the Lyapunov solve does not limit the final accuracy (the residual is always evaluated
from the data).  The Lyapunov equation is solved as a small dense linear system:

* ``structure="general"``: the ``n(n+1)/2`` unknowns of the symmetric ``D`` (Kronecker
  form), by Householder QR, which is backward stable without pivoting;
* ``structure="second_order"`` (``A = [[0, I], [A21, A22]]``, ``B = [[0], [B2]]``, the
  structure of every linearisation of a mechanical system, with or without gravity):
  two block equations have identity coefficients and are eliminated exactly, leaving
  ``h^2`` unknowns for ``n = 2h`` -- a 4x4 system for the arm instead of 10x10, solved in
  closed form (2x2-minor expansion: short dependency chains, no pivoting).  The
  structural zeros of ``A`` and ``B`` are skipped everywhere by CasADi's sparsity
  propagation; when the SX builders are given a constant ``A`` (e.g. ``[[0, I], [0, 0]]``)
  and a ``B`` with structural zeros on top, the constants fold into the graph as well.

Measured (``benchmarks/care.py``, gcc -O3, AMD EPYC): warm solve with 3 Newton steps
~0.36 us, cold solve ~2 us, scipy ~700 us; with the default 6 steps (:data:`WARM_ITERATIONS`)
the warm solve took 0.48 us against 1.8 us cold on a shared Intel Xeon.

Failure reporting
-----------------
Every builder returns ``(P, K, residual)`` where ``residual`` is
``||A^T P + P A - P B R^{-1} B^T P + Q||_F / max(||Q||_F, tiny)``.  It is NaN when any
input entry is NaN/inf (the values propagate through the graph), ``+inf`` when ``P`` is
not positive definite (for ``Q > 0`` the positive definite solution is the stabilising
one, so this catches a warm start from a non-stabilising ``P_prev``) and ``+inf`` when a
``structure="second_order"`` function is fed an ``A`` or ``B`` without that structure.
Compiled callers should treat ``!(residual <= tol)`` as failure (this is also true for
NaN) and fall back to the cold solve.  The floor of this residual is about
``eps ||P B R^{-1} B^T P|| / ||Q||``, which is ~1e-15 for the arm but can exceed 1e-10 for
data with ``||P|| >> ||Q||`` (e.g. strongly unstable ``A``); choose ``tol`` accordingly.

Requirements on the data: ``Q`` and ``R`` symmetric positive definite (only their
symmetric parts are used), ``(A, B)`` stabilisable.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from typing import Any, Literal

import casadi as ca
import numpy as np
import numpy.typing as npt

from .errors import CareError  # re-exported: the toolkit's error for Riccati failures

__all__ = [
    "REFINE_STEPS",
    "SIGN_ITERATIONS",
    "WARM_ITERATIONS",
    "CareError",
    "care_cold",
    "care_function",
    "care_warm",
    "is_second_order",
    "lqr",
    "solve_care",
]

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

Matrix = Any  # ca.SX, ca.MX, ca.DM or a 2-D numpy array (casadi's type hints are partial)
Scalar = Any  # a 1x1 ca.SX
_Rows = list[list[Scalar]]


# --------------------------------------------------------------------------------------
# Small dense linear algebra on SX scalars (unrolled at build time).
# --------------------------------------------------------------------------------------


def _mul(X: Matrix, Y: Matrix) -> Matrix:
    return ca.mtimes(X, Y)


def _rows(M: Matrix) -> _Rows:
    return [[M[i, j] for j in range(M.shape[1])] for i in range(M.shape[0])]


def _mat(rows: _Rows) -> Matrix:
    return ca.vertcat(*[ca.horzcat(*r) for r in rows])


def _symmetric(n: int, entry: Any) -> Matrix:
    """Symmetric ``n x n`` SX whose upper triangle is ``entry(i, j)`` (``i <= j``).

    Computing only the upper triangle of a product that is known to be symmetric saves
    almost half of its operations and makes the result exactly symmetric.
    """
    out = ca.SX(n, n)
    for i in range(n):
        for j in range(i, n):
            e = entry(i, j)
            out[i, j] = e
            if i != j:
                out[j, i] = e
    return out


def _sym_part(M: Matrix) -> Matrix:
    return _symmetric(M.shape[0], lambda i, j: M[i, i] if i == j else 0.5 * (M[i, j] + M[j, i]))


def _sym_product(X: Matrix, Y: Matrix) -> Matrix:
    """``X Y^T`` when it is known to be symmetric (upper triangle only)."""
    return _symmetric(X.shape[0], lambda i, j: ca.dot(X[i, :], Y[j, :]))


def _chol(M: Matrix) -> tuple[_Rows, list[Scalar]]:
    """Cholesky factor ``L`` (lower, ``M = L L^T``) and the reciprocals of its diagonal.

    A non positive definite ``M`` gives NaN (square root of a negative number), which
    then propagates to the reported residual.
    """
    n = M.shape[0]
    L: _Rows = [[ca.SX(1, 1) for _ in range(n)] for _ in range(n)]
    dinv: list[Scalar] = []
    for j in range(n):
        s = M[j, j]
        for k in range(j):
            s = s - L[j][k] * L[j][k]
        L[j][j] = ca.sqrt(s)
        dinv.append(1 / L[j][j])
        for i in range(j + 1, n):
            s = M[i, j]
            for k in range(j):
                s = s - L[i][k] * L[j][k]
            L[i][j] = s * dinv[j]
    return L, dinv


def _tril_inv(L: _Rows, dinv: Sequence[Scalar]) -> Matrix:
    """Inverse of a lower triangular matrix given the reciprocals of its diagonal."""
    n = len(L)
    X: _Rows = [[ca.SX(1, 1) for _ in range(n)] for _ in range(n)]
    for j in range(n):
        X[j][j] = dinv[j]
        for i in range(j + 1, n):
            s = L[i][j] * X[j][j]
            for k in range(j + 1, i):
                s = s + L[i][k] * X[k][j]
            X[i][j] = -s * dinv[i]
    return _mat(X)


def _spd_inv(M: Matrix) -> tuple[Matrix, _Rows]:
    """Inverse of a symmetric positive definite matrix, and its Cholesky factor."""
    L, dinv = _chol(M)
    Li = _tril_inv(L, dinv)
    return _sym_product(Li.T, Li.T), L


def _tree_sum(terms: Sequence[Scalar]) -> Scalar:
    """Pairwise sum: the same operations as a running sum, half the dependency depth."""
    t = list(terms)
    if not t:
        return ca.SX(1, 1)
    while len(t) > 1:
        t = [t[i] + t[i + 1] if i + 1 < len(t) else t[i] for i in range(0, len(t), 2)]
    return t[0]


def _qr_solve(M: Matrix, b: Sequence[Scalar]) -> list[Scalar]:
    """Solve the square system ``M x = b`` by Householder QR.

    Householder QR is backward stable without pivoting; Gaussian elimination would need
    data-dependent row exchanges, which an expression graph can only emulate at a high
    cost (the 7x7 form of the second-order Lyapunov system, for one, breaks down without
    them for a decoupled double integrator with equal channels).  Columns whose part
    below the diagonal is structurally zero are skipped, so sparsity is used.  Sums
    are pairwise and the reciprocals of the diagonal of ``R`` are formed as soon as each
    column is done, which keeps divisions off the back-substitution's dependency chain.
    """
    n = M.shape[0]
    a = _rows(M)
    rhs = list(b)
    rdiag_inv: list[Scalar] = []
    for k in range(n):
        below = [a[i][k] for i in range(k + 1, n)]
        if all(e.is_zero() for e in below):
            rdiag_inv.append(1 / a[k][k])
            continue
        x0 = a[k][k]
        s = _tree_sum([x0 * x0] + [e * e for e in below])
        nx = ca.sqrt(s)
        beta = 1 / (s + nx * ca.fabs(x0))  # 2 / ||v||^2 with v = x + sign(x0) ||x|| e1
        v = [x0 + ca.copysign(nx, x0), *below]
        for j in range(k + 1, n):
            w = beta * _tree_sum([v[i - k] * a[i][j] for i in range(k, n)])
            for i in range(k, n):
                a[i][j] = a[i][j] - w * v[i - k]
        w = beta * _tree_sum([v[i - k] * rhs[i] for i in range(k, n)])
        for i in range(k, n):
            rhs[i] = rhs[i] - w * v[i - k]
        rkk = -ca.copysign(nx, x0)
        a[k][k] = rkk
        rdiag_inv.append(1 / rkk)
    x: list[Scalar] = [ca.SX(1, 1)] * n
    for i in reversed(range(n)):
        # The most recently solved unknown enters last: one multiply-add of latency.
        known = _tree_sum([a[i][j] * x[j] for j in range(i + 2, n)])
        s = rhs[i] - known
        if i + 1 < n:
            s = s - a[i][i + 1] * x[i + 1]
        x[i] = s * rdiag_inv[i]
    return x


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


def _lyap_general(Ac: Matrix, rhs: Matrix) -> Matrix:
    """Solve ``Ac^T X + X Ac = rhs`` for symmetric ``X`` (``n(n+1)/2`` unknowns)."""
    n = Ac.shape[0]
    idx = [(i, j) for i in range(n) for j in range(i, n)]
    u = ca.SX.sym("u", len(idx))
    X = _symmetric(n, lambda i, j: u[idx.index((i, j))])
    E = _mul(Ac.T, X)
    eqs = ca.vertcat(*[E[i, j] + E[j, i] for i, j in idx])
    M = ca.jacobian(eqs, u)  # the equations are linear in u: this is the Kronecker form
    sol = _qr_solve(M, [rhs[i, j] for i, j in idx])
    return _symmetric(n, lambda i, j: sol[idx.index((i, j))])


def _inv4(M: Matrix) -> Matrix:
    """Inverse of a 4x4 matrix by the Laplace expansion in 2x2 minors.

    About 150 operations of dependency depth ~6 plus one division, against a
    sequential chain of 4 square roots and divisions for QR.  Cramer's rule is also
    insensitive to row and column scaling, and the reduced Lyapunov systems are badly
    scaled (2-norm condition numbers up to ~1e9 on the arm, harmless for the Newton
    correction).  A singular matrix gives inf/NaN.
    """
    m = _rows(M)
    s = [
        m[0][0] * m[1][1] - m[1][0] * m[0][1],
        m[0][0] * m[1][2] - m[1][0] * m[0][2],
        m[0][0] * m[1][3] - m[1][0] * m[0][3],
        m[0][1] * m[1][2] - m[1][1] * m[0][2],
        m[0][1] * m[1][3] - m[1][1] * m[0][3],
        m[0][2] * m[1][3] - m[1][2] * m[0][3],
    ]
    c = [
        m[2][0] * m[3][1] - m[3][0] * m[2][1],
        m[2][0] * m[3][2] - m[3][0] * m[2][2],
        m[2][0] * m[3][3] - m[3][0] * m[2][3],
        m[2][1] * m[3][2] - m[3][1] * m[2][2],
        m[2][1] * m[3][3] - m[3][1] * m[2][3],
        m[2][2] * m[3][3] - m[3][2] * m[2][3],
    ]
    det = (s[0] * c[5] - s[1] * c[4]) + (s[2] * c[3] + s[3] * c[2]) + (s[5] * c[0] - s[4] * c[1])
    b = [
        [
            m[1][1] * c[5] - m[1][2] * c[4] + m[1][3] * c[3],
            -m[0][1] * c[5] + m[0][2] * c[4] - m[0][3] * c[3],
            m[3][1] * s[5] - m[3][2] * s[4] + m[3][3] * s[3],
            -m[2][1] * s[5] + m[2][2] * s[4] - m[2][3] * s[3],
        ],
        [
            -m[1][0] * c[5] + m[1][2] * c[2] - m[1][3] * c[1],
            m[0][0] * c[5] - m[0][2] * c[2] + m[0][3] * c[1],
            -m[3][0] * s[5] + m[3][2] * s[2] - m[3][3] * s[1],
            m[2][0] * s[5] - m[2][2] * s[2] + m[2][3] * s[1],
        ],
        [
            m[1][0] * c[4] - m[1][1] * c[2] + m[1][3] * c[0],
            -m[0][0] * c[4] + m[0][1] * c[2] - m[0][3] * c[0],
            m[3][0] * s[4] - m[3][1] * s[2] + m[3][3] * s[0],
            -m[2][0] * s[4] + m[2][1] * s[2] - m[2][3] * s[0],
        ],
        [
            -m[1][0] * c[3] + m[1][1] * c[1] - m[1][2] * c[0],
            m[0][0] * c[3] - m[0][1] * c[1] + m[0][2] * c[0],
            -m[3][0] * s[3] + m[3][1] * s[1] - m[3][2] * s[0],
            m[2][0] * s[3] - m[2][1] * s[1] + m[2][2] * s[0],
        ],
    ]
    return _mat(b) * (1 / det)


def _small_solve(M: Matrix, b: Sequence[Scalar]) -> list[Scalar]:
    """Solve ``M x = b``: closed form for the 1x1 and 4x4 systems of ``h = 1, 2``, else QR."""
    n = M.shape[0]
    if n == 1:
        return [b[0] / M[0, 0]]
    if n == 4:
        Mi = _inv4(M)
        return [_tree_sum([Mi[i, j] * b[j] for j in range(n)]) for i in range(n)]
    return _qr_solve(M, b)


def _lyap_second_order(Ac: Matrix, rhs: Matrix) -> Matrix:
    """Solve ``Ac^T X + X Ac = rhs`` for ``Ac = [[0, I], [F1, F2]]`` (blocks ``h x h``).

    With ``X = [[X11, Y], [Y^T, Z]]`` the block equations read

    * (1,1): ``Y F1 + F1^T Y^T = rhs11``
    * (1,2): ``X11 + F1^T Z + Y F2 = rhs12``
    * (2,2): ``Y + Y^T + F2^T Z + Z F2 = rhs22``

    (2,2) gives the symmetric part of ``Y`` explicitly and (1,2) gives ``X11``; what is
    left are the ``h^2`` unknowns ``vech(Z)`` and the skew part of ``Y``, determined by
    (1,1) and the symmetry of ``X11`` (a 4x4 system for ``h = 2`` instead of the 10x10
    Kronecker form).  Both eliminations have identity pivots, so they are exact Schur
    complements and cannot make a solvable system singular.
    """
    n = Ac.shape[0]
    h = n // 2
    F1, F2 = Ac[h:, :h], Ac[h:, h:]
    r11, r12, r22 = rhs[:h, :h], rhs[:h, h:], rhs[h:, h:]
    sym_idx = [(i, j) for i in range(h) for j in range(i, h)]
    skew_idx = [(i, j) for i in range(h) for j in range(i + 1, h)]

    def blocks(u: Matrix) -> tuple[Matrix, Matrix]:
        Z = _symmetric(h, lambda i, j: u[sym_idx.index((i, j))])
        ZF2 = _mul(Z, F2)
        Y = 0.5 * (r22 - ZF2 - ZF2.T)
        for k, (i, j) in enumerate(skew_idx):
            w = u[len(sym_idx) + k]
            Y[i, j] = Y[i, j] + w
            Y[j, i] = Y[j, i] - w
        return Y, Z

    u = ca.SX.sym("u", h * h)
    Y, Z = blocks(u)
    YF1 = _mul(Y, F1)
    W = _mul(F1.T, Z) + _mul(Y, F2) - r12
    eqs = ca.vertcat(
        *[YF1[i, j] + YF1[j, i] - r11[i, j] for i, j in sym_idx],
        *[W[i, j] - W[j, i] for i, j in skew_idx],
    )
    # The equations are affine in u: M u + e0 = 0.
    M = ca.jacobian(eqs, u)
    e0 = ca.substitute(eqs, u, ca.SX.zeros(h * h))
    sol = ca.vertcat(*_small_solve(M, [-e0[i] for i in range(h * h)]))
    Ys, Zs = blocks(sol)
    X11 = _sym_part(r12 - _mul(F1.T, Zs) - _mul(Ys, F2))
    return ca.vertcat(ca.horzcat(X11, Ys), ca.horzcat(Ys.T, Zs))


def _newton_step(pb: _Problem, P: Matrix) -> Matrix:
    """One Newton-Kleinman step in correction form (``P`` must be stabilising)."""
    K, res = _gain_and_residual(pb, P)
    Ac = pb.A - _mul(pb.B, K)
    lyap = _lyap_second_order if pb.second_order else _lyap_general
    D = lyap(Ac, -res)
    return _symmetric(pb.n, lambda i, j: P[i, j] + D[i, j])


def _combine(a: Scalar, X: Matrix, b: Scalar, Y: Matrix) -> Matrix:
    """``a X + b Y`` for symmetric ``X`` and ``Y``."""
    return _symmetric(X.shape[0], lambda i, j: a * X[i, j] + b * Y[i, j])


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
