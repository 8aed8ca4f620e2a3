"""Linear checks: the frozen-Q sampled-data loop, and local stability at every target.

Both checks study the *frozen-Q* sampled-data loop: the controller applies
``u_k = −K(Q) δx_k`` (``K`` the exact LQR gain of the nominal model linearised at the
target, ``R = r I``), the torque is held over ``dt`` (zero-order hold) and the plant is
the linearisation of the (possibly scaled) arm at the target, discretised exactly:
``[Ad Bd; 0 I] = expm([A B; 0 0] dt)``. The loop matrix is ``Ad − Bd K``; with a
one-sample delay (the torque applied over step ``k`` was computed from ``x_{k−1}``)
it is ``[[Ad, Bd], [−K, 0]]`` on the state ``[δx_k, u_{k−1}]``. A spectral radius
below 1 is exponential stability of that linear loop.

Near the target the bids of the tree settle to their value at zero error, so the loop
there is one static LQR with that ``Q`` (:func:`zero_error_q`); the bids are Lipschitz
in the errors, so ``u = −K(bids(δx)) δx = −K₀ δx + O(|δx|²)`` and the spectral radius of
the linear loop decides local exponential stability of the nonlinear sampled-data loop
(Lyapunov's indirect method for maps). The check over the whole bid square is in
:mod:`gflqr_cas.verify.bidsquare`. Computations are in floating point (not interval
arithmetic): the statements hold up to rounding.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np
import scipy.linalg as sla

from ..dynamics import System
from ..errors import CareError
from ..fuzzy import TreeParams, TreeShape, membership_numpy, tree_outputs_numpy

Progress = Callable[[str, int, int], None]


# ---------------------------------------------------------------------------
# Batched linear algebra
# ---------------------------------------------------------------------------


def care_batch(
    A: np.ndarray, B: np.ndarray, q: np.ndarray, r: float, *, newton_steps: int = 3
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Stabilising CARE solutions for many diagonal ``Q`` (and optionally many ``A, B``).

    The stable invariant subspace of the Hamiltonian gives a first ``P``
    (``numpy.linalg.eig``, batched), which Newton-Kleinman steps refine (each a
    Lyapunov equation solved through its Kronecker form, batched).

    Parameters
    ----------
    A, B : numpy.ndarray
        ``(n, n)`` and ``(n, m)``, or batched ``(N, n, n)`` and ``(N, n, m)``.
    q : numpy.ndarray
        ``(N, n)`` diagonals of ``Q``.
    r : float
        ``R = r I``.
    newton_steps : int
        Refinement steps after the eigenvector solution.

    Returns
    -------
    P, K, residual
        ``(N, n, n)``, ``(N, m, n)`` and the relative Riccati residual per entry.

    Raises
    ------
    CareError
        If a solution is not finite (no stabilising solution found).
    """
    q = np.atleast_2d(np.asarray(q, dtype=float))
    N, n = q.shape
    Ab = np.broadcast_to(A, (N, n, n))
    Bb = np.broadcast_to(B, (N, n, B.shape[-1]))
    Q = np.zeros((N, n, n))
    Q[:, np.arange(n), np.arange(n)] = q
    S = Bb @ np.swapaxes(Bb, -1, -2) / r
    H = np.block([[Ab, -S], [-Q, -np.swapaxes(Ab, -1, -2)]])
    w, V = np.linalg.eig(H)
    order = np.argsort(w.real, axis=-1)[:, :n]
    U = np.take_along_axis(V, order[:, None, :], axis=-1)
    with np.errstate(all="ignore"):
        P = np.real(U[:, n:, :] @ np.linalg.inv(U[:, :n, :]))
    P = 0.5 * (P + np.swapaxes(P, -1, -2))
    eye = np.eye(n)
    for _ in range(newton_steps):
        K = np.swapaxes(Bb, -1, -2) @ P / r
        Ac = Ab - Bb @ K
        rhs = Q + r * np.swapaxes(K, -1, -2) @ K
        # Ac' X + X Ac = -rhs  <=>  (I ⊗ Ac' + Ac' ⊗ I) vec X = -vec rhs (X symmetric).
        AcT = np.swapaxes(Ac, -1, -2)
        L = np.einsum("bik,jl->bijkl", AcT, eye) + np.einsum("ik,bjl->bijkl", eye, AcT)
        with np.errstate(all="ignore"):
            X = np.linalg.solve(L.reshape(N, n * n, n * n), -rhs.reshape(N, n * n, 1))
        P = X.reshape(N, n, n)
        P = 0.5 * (P + np.swapaxes(P, -1, -2))
    K = np.swapaxes(Bb, -1, -2) @ P / r
    At = np.swapaxes(Ab, -1, -2)
    res_m = At @ P + P @ Ab - P @ S @ P + Q
    scale = np.linalg.norm(At @ P, axis=(1, 2)) * 2 + np.linalg.norm(P @ S @ P, axis=(1, 2))
    residual = np.linalg.norm(res_m, axis=(1, 2)) / (scale + np.linalg.norm(Q, axis=(1, 2)))
    bad = ~np.all(np.isfinite(P.reshape(N, -1)), axis=1)
    if np.any(bad):
        i = int(np.argmax(bad))
        raise CareError(f"no stabilising Riccati solution for Q = diag({q[i].tolist()})")
    return P, K, residual


def zoh(A: np.ndarray, B: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretisation ``expm([A B; 0 0] dt)`` (batched over ``A, B``)."""
    n, m = A.shape[-1], B.shape[-1]
    E = np.zeros((*A.shape[:-2], n + m, n + m))
    E[..., :n, :n] = A
    E[..., :n, n:] = B
    F = sla.expm(E * dt)
    return F[..., :n, :n], F[..., :n, n:]


def loop_matrix(Ad: np.ndarray, Bd: np.ndarray, K: np.ndarray, delay: int) -> np.ndarray:
    """Closed-loop matrix: ``Ad − Bd K`` without delay; with ``d`` samples of delay the
    state is ``[δx_k, u_{k−1}, …, u_{k−d}]`` and ``δx_{k+1} = Ad δx_k + Bd u_{k−d}``
    (``[[Ad, Bd], [−K, 0]]`` for ``d = 1``)."""
    if delay == 0:
        return Ad - Bd @ K
    if delay < 0:
        raise ValueError(f"delay must be >= 0 samples, got {delay}")
    n, m = Ad.shape[-1], Bd.shape[-1]
    shape = np.broadcast_shapes(Ad.shape[:-2], Bd.shape[:-2], K.shape[:-2])
    size = n + delay * m
    M = np.zeros((*shape, size, size))
    M[..., :n, :n] = Ad
    M[..., :n, n + (delay - 1) * m :] = Bd
    M[..., n : n + m, :n] = -K
    for j in range(1, delay):
        M[..., n + j * m : n + (j + 1) * m, n + (j - 1) * m : n + j * m] = np.eye(m)
    return M


def spectral_radius(M: np.ndarray) -> np.ndarray:
    """Largest eigenvalue modulus of each matrix in a batch."""
    return np.max(np.abs(np.linalg.eigvals(M)), axis=-1)


# ---------------------------------------------------------------------------
# The tree's Q over bids
# ---------------------------------------------------------------------------


def layer2_s(shape: TreeShape, params: TreeParams, b1: np.ndarray, b2: np.ndarray) -> np.ndarray:
    """Layer-2 outputs ``s_j(bid1, bid2)`` for arrays of bids: shape ``b1.shape + (n_q,)``."""
    m1 = membership_numpy(b1, shape.q_mfs)
    m2 = membership_numpy(b2, shape.q_mfs)
    c = np.asarray(params.q_consequents).reshape(shape.n_q, shape.q_mfs, shape.q_mfs)
    return np.einsum("...i,...k,jik->...j", m1, m2, c)


def q_from_s(params: TreeParams, s: np.ndarray) -> np.ndarray:
    """``q_j = 10^(lo_j + (hi_j − lo_j) s_j)``."""
    lo, hi = np.asarray(params.log10_bounds).T
    return np.asarray(10.0 ** (lo + (hi - lo) * s))


def zero_error_bids(shape: TreeShape, params: TreeParams) -> tuple[np.ndarray, np.ndarray]:
    """Bids and ``Q`` diagonal of the tree at ``e = 0, ė = 0`` (the loop at the target)."""
    z = np.zeros(shape.n_joints)
    bids, _s, q = tree_outputs_numpy(shape, params, z, z)
    return np.asarray(bids), np.asarray(q)


def lipschitz_log10_q(shape: TreeShape, params: TreeParams) -> np.ndarray:
    """Lipschitz constant of ``log10 q_j`` in the bids (∞-norm of the bid step), per ``j``.

    On each membership cell (width ``h = 2/(q_mfs−1)``) ``s_j`` is bilinear, so its
    partial derivative in one bid is at most the largest jump of neighbouring
    consequents along that bid, divided by ``h``; summing both directions bounds the
    change for a step of ∞-norm 1.
    """
    n = shape.q_mfs
    h = 2.0 / (n - 1)
    c = np.asarray(params.q_consequents).reshape(shape.n_q, n, n)
    d1 = np.abs(np.diff(c, axis=1)).reshape(shape.n_q, -1).max(axis=1) / h
    d2 = np.abs(np.diff(c, axis=2)).reshape(shape.n_q, -1).max(axis=1) / h
    lo, hi = np.asarray(params.log10_bounds).T
    return np.asarray((hi - lo) * (d1 + d2))


# ---------------------------------------------------------------------------
# Plants and targets
# ---------------------------------------------------------------------------


def vertex_plants(n_joints: int, spread: float) -> np.ndarray:
    """Nominal plant (row 0) then the ``2^(2n)`` vertices of the ±``spread`` box."""
    corners = list(itertools.product((1.0 - spread, 1.0 + spread), repeat=2 * n_joints))
    return np.vstack([np.ones(2 * n_joints), np.array(corners)])


def plant_label(p: np.ndarray) -> str:
    """``nominal`` or the factors as ``km=(0.9,1.1) kl=(1.1,0.9)``."""
    if np.allclose(p, 1.0):
        return "nominal"
    n = len(p) // 2
    km = ",".join(f"{v:g}" for v in p[:n])
    kl = ",".join(f"{v:g}" for v in p[n:])
    return f"km=({km}) kl=({kl})"


def linearize_many(system: System, xstars: np.ndarray, plant: np.ndarray) -> tuple[Any, Any]:
    """``(A, B)`` of the plant ``plant`` at each target (batched CasADi map): ``(N, n, n)``."""
    N = xstars.shape[0]
    n = system.n
    fmap = system.lin.map(N)
    A, B = fmap(xstars.T, np.zeros((n, N)), np.repeat(plant[:, None], N, axis=1))
    A = np.asarray(A).reshape(2 * n, N, 2 * n).transpose(1, 0, 2)
    B = np.asarray(B).reshape(2 * n, N, n).transpose(1, 0, 2)
    return A, B


def rk4_discretisation(system: System, xstars: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Jacobians of the simulator's RK4 step at each target (nominal plant), ``(N, n, n)``.

    The engine integrates with one RK4 step per control period, which matches the
    exact ZOH map to ``O(dt⁵)``; this is the linearisation of what is simulated.
    """
    n = system.n
    x = ca.SX.sym("x", 2 * n)
    tau = ca.SX.sym("tau", n)
    p = ca.DM(np.ones(2 * n))
    xn = system.rk4(x, tau, p)
    jac = ca.Function("rk4_jac", [x, tau], [ca.jacobian(xn, x), ca.jacobian(xn, tau)])
    N = xstars.shape[0]
    Ad, Bd = jac.map(N)(xstars.T, np.zeros((n, N)))
    return (
        np.asarray(Ad).reshape(2 * n, N, 2 * n).transpose(1, 0, 2),
        np.asarray(Bd).reshape(2 * n, N, n).transpose(1, 0, 2),
    )


@dataclass
class LoopSet:
    """Discretised plants of every (target, plant) pair, the nominal model's ``A, B``.

    ``Ad[t, p]``, ``Bd[t, p]``: ZOH of plant ``p`` at target ``t``; ``A[t]``, ``B[t]``:
    the controller's (nominal) linearisation.
    """

    xstars: np.ndarray
    plants: np.ndarray
    A: np.ndarray
    B: np.ndarray
    Ad: np.ndarray
    Bd: np.ndarray
    delays: tuple[int, ...] = (0, 1)


def build_loops(
    system: System, xstars: np.ndarray, plants: np.ndarray, delays: tuple[int, ...] = (0, 1)
) -> LoopSet:
    """Linearise and discretise every plant at every target."""
    dt = system.cfg.sim.dt
    Ads, Bds = [], []
    A = B = None
    for k, p in enumerate(plants):
        Ap, Bp = linearize_many(system, xstars, p)
        if k == 0:
            A, B = linearize_many(system, xstars, np.ones(2 * system.n))
        ad, bd = zoh(Ap, Bp, dt)
        Ads.append(ad)
        Bds.append(bd)
    assert A is not None and B is not None
    return LoopSet(
        xstars, plants, A, B, np.stack(Ads, axis=1), np.stack(Bds, axis=1), tuple(delays)
    )


# ---------------------------------------------------------------------------
# Check 1: local stability
# ---------------------------------------------------------------------------


@dataclass
class LocalResult:
    """Spectral radius ``rho[target, plant, delay_index]`` of the loop at zero-error ``Q``."""

    q0: np.ndarray
    bids0: np.ndarray
    rho: np.ndarray
    loops: LoopSet
    care_residual: float
    rk4_rho_gap: float = 0.0

    def worst(self) -> dict[str, Any]:
        """Where the largest spectral radius is reached."""
        t, p, d = np.unravel_index(int(np.argmax(self.rho)), self.rho.shape)
        return {
            "rho": float(self.rho[t, p, d]),
            "target_deg": np.degrees(self.loops.xstars[t, :2]).round(6).tolist(),
            "plant": self.loops.plants[p].tolist(),
            "plant_label": plant_label(self.loops.plants[p]),
            "delay_steps": int(self.loops.delays[d]),
        }


def local_stability(system: System, shape: TreeShape, params: TreeParams, loops: LoopSet) -> Any:
    """Check 1 on every target of ``loops``: the loop with the zero-error ``Q``."""
    bids0, q0 = zero_error_bids(shape, params)
    N = loops.xstars.shape[0]
    r = system.cfg.lqr.r
    _P, K, res = care_batch(loops.A, loops.B, np.repeat(q0[None], N, 0), r)
    rho = np.zeros((N, loops.plants.shape[0], len(loops.delays)))
    for di, d in enumerate(loops.delays):
        M = loop_matrix(loops.Ad, loops.Bd, K[:, None], d)
        rho[:, :, di] = spectral_radius(M)
    Ad4, Bd4 = rk4_discretisation(system, loops.xstars)
    gap = np.abs(spectral_radius(Ad4 - Bd4 @ K) - rho[:, 0, loops.delays.index(0)])
    return LocalResult(q0, bids0, rho, loops, float(res.max()), float(gap.max()))
