"""Small dense linear algebra on CasADi SX scalars, unrolled at build time.

The pieces the Riccati solves of :mod:`gflqr_cas.care.symbolic` are built from: products
that compute only the upper triangle of a known-symmetric result, Cholesky factors and
inverses without pivoting, Householder QR, a closed-form 4x4 inverse and the two
Lyapunov solves (general Kronecker form and the reduced second-order form).  Every
function returns a fixed, loop-free expression graph.  Internal to :mod:`gflqr_cas.care`.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import casadi as ca

Matrix = Any  # ca.SX, ca.MX, ca.DM or a 2-D numpy array (casadi's type hints are partial)
Scalar = Any  # a 1x1 ca.SX
_Rows = list[list[Scalar]]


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


def _combine(a: Scalar, X: Matrix, b: Scalar, Y: Matrix) -> Matrix:
    """``a X + b Y`` for symmetric ``X`` and ``Y``."""
    return _symmetric(X.shape[0], lambda i, j: a * X[i, j] + b * Y[i, j])
