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

from ..errors import CareError  # re-exported: the toolkit's error for Riccati failures
from .numeric import lqr, solve_care
from .symbolic import (
    REFINE_STEPS,
    SIGN_ITERATIONS,
    WARM_ITERATIONS,
    care_cold,
    care_function,
    care_warm,
    is_second_order,
)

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
