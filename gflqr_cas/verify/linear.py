"""Linear checks: local stability at every target and stability over the bid square.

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
(Lyapunov's indirect method for maps). Over the bid square, the layer-2 systems are
bilinear on each cell of the membership grid, so on a sub-rectangle of a cell every
``s_j`` lies between its corner values, ``Q`` lies in a diagonal box, and because the
stabilising Riccati solution is monotone in ``Q`` (``Q₁ ⪯ Q₂ ⇒ P₁ ⪯ P₂``), every
``P`` of the cell lies between ``P(Q_lo)`` and ``P(Q_hi)``. That bounds the change of the
loop matrix from the cell's centre, and a discrete Lyapunov function of the centre
loop certifies every loop within that distance (:func:`certify_cells`). Computations
are in floating point (not interval arithmetic): the statements hold up to rounding.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable
from dataclasses import dataclass, field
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


def dlyap_batch(M: np.ndarray) -> np.ndarray:
    """``X`` with ``Mᵀ X M − X = −I`` for each matrix in a batch (Kronecker form)."""
    N, n = M.shape[0], M.shape[-1]
    L = np.einsum("bki,blj->bijkl", M, M).reshape(N, n * n, n * n) - np.eye(n * n)
    rhs = -np.broadcast_to(np.eye(n).reshape(1, n * n, 1), (N, n * n, 1))
    with np.errstate(all="ignore"):
        X = np.linalg.solve(L, rhs).reshape(N, n, n)
    return 0.5 * (X + np.swapaxes(X, -1, -2))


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


# ---------------------------------------------------------------------------
# Check 2: the bid square
# ---------------------------------------------------------------------------


@dataclass
class BidSquareResult:
    """Sampled margins and certified cells over ``[−1, 1]²``.

    ``grid_rho[i, j]`` is the largest spectral radius over targets, plants and delays at
    the grid bid pair ``(grid[i], grid[j])`` (a coarse map for the figure);
    ``worst`` names where the overall largest sampled radius is reached;
    ``proven_area`` is a lower bound on the fraction of the square certified for every
    target and loop at once; ``unproven`` lists the cells left (bid rectangle, target).
    """

    grid: np.ndarray
    grid_rho: np.ndarray
    worst: dict[str, Any]
    proven_area: float
    unproven: list[dict[str, Any]] = field(default_factory=list)
    unstable: list[dict[str, Any]] = field(default_factory=list)
    samples: int = 0
    cells_checked: int = 0
    care_residual: float = 0.0
    lipschitz_log10_q: list[float] = field(default_factory=list)
    targets_distinct: int = 0
    worst_by_plant: dict[str, float] = field(default_factory=dict)


def _cell_bounds(
    shape: TreeShape, params: TreeParams, lo1: np.ndarray, lo2: np.ndarray, w: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``q_lo, q_hi`` over each cell (corner extremes, exact for a bilinear ``s``), centre ``q``."""
    corners = np.stack(
        [layer2_s(shape, params, lo1 + a * w, lo2 + b * w) for a in (0, 1) for b in (0, 1)]
    )
    s_lo, s_hi = corners.min(axis=0), corners.max(axis=0)
    q_lo, q_hi = q_from_s(params, s_lo), q_from_s(params, s_hi)
    # Monotone map s -> q: the order of lo/hi follows the sign of (hi_j - lo_j) >= 0.
    q_lo, q_hi = np.minimum(q_lo, q_hi), np.maximum(q_lo, q_hi)
    return q_lo, q_hi, np.sqrt(q_lo * q_hi)


def _psd_sqrt(S: np.ndarray) -> np.ndarray:
    """Symmetric square root of positive semidefinite matrices (batched ``eigh``).

    Eigenvalues are taken in absolute value, so rounding that makes a
    semidefinite difference slightly indefinite enlarges the bound, never shrinks it.
    """
    lam, U = np.linalg.eigh(0.5 * (S + np.swapaxes(S, -1, -2)))
    return (U * np.sqrt(np.abs(lam))[..., None, :]) @ np.swapaxes(U, -1, -2)


def small_gain_certified(
    M: np.ndarray, Lm: np.ndarray, Rr: np.ndarray, D: np.ndarray, *, gamma: float = 1.0
) -> np.ndarray:
    """Is ``M + Lm E Rr`` Schur stable for every symmetric ``E`` with ``−D ⪯ E ⪯ D``?

    Such ``E`` are ``D^½ F D^½`` with ``‖F‖ ≤ 1``, so the perturbed loop is ``M`` closed
    through ``F`` by ``H(z) = D^½ Rr (zI − M)⁻¹ Lm D^½``; by the small-gain theorem it
    is stable for every such ``F`` when ``M`` is Schur and ``‖H‖_∞ < 1``. The
    ``H∞`` test is exact (no frequency sampling): the bilinear map ``z = (1+s)/(1−s)``
    gives a continuous system with the same ``H∞`` norm, and ``‖G‖_∞ < γ`` iff
    ``σ_max(D_c) < γ`` and its Hamiltonian matrix has no imaginary eigenvalue.
    ``gamma`` below 1 leaves room for rounding.

    Returns
    -------
    numpy.ndarray of bool
        One flag per matrix of the batch.
    """
    N, nz = M.shape[0], M.shape[-1]
    Dh = _psd_sqrt(D)
    Bh = Lm @ Dh
    Ch = Dh @ Rr
    eye = np.eye(nz)
    with np.errstate(all="ignore"):
        stable = spectral_radius(M) < 1.0
        Mi = np.linalg.inv(M + eye)
        Ac = Mi @ (M - eye)
        Bc = np.sqrt(2.0) * Mi @ Bh
        Cc = np.sqrt(2.0) * Ch @ Mi
        Dc = -(Ch @ Mi @ Bh)
        k = Dc.shape[-1]
        g2 = gamma * gamma
        DcT = np.swapaxes(Dc, -1, -2)
        Rg = g2 * np.eye(k) - DcT @ Dc
        feed_ok = np.linalg.eigvalsh(0.5 * (Rg + np.swapaxes(Rg, -1, -2)))[:, 0] > 0
        Rgi = np.linalg.inv(Rg)
        A1 = Ac + Bc @ Rgi @ DcT @ Cc
        H = np.zeros((N, 2 * nz, 2 * nz))
        H[:, :nz, :nz] = A1
        H[:, :nz, nz:] = Bc @ Rgi @ np.swapaxes(Bc, -1, -2)
        CcT = np.swapaxes(Cc, -1, -2)
        H[:, nz:, :nz] = -(CcT @ Cc + CcT @ Dc @ Rgi @ DcT @ Cc)
        H[:, nz:, nz:] = -np.swapaxes(A1, -1, -2)
        finite = np.all(np.isfinite(H.reshape(N, -1)), axis=1)
        H[~finite] = 0.0
        ev = np.linalg.eigvals(H)
        scale = np.linalg.norm(H, axis=(1, 2))[:, None] + 1.0
        on_axis = np.any(np.abs(ev.real) <= 1e-9 * scale, axis=1)
    return np.asarray(stable & feed_ok & finite & ~on_axis)


class _CellCache:
    """Riccati data of bid cells at one target, computed once and shared by every loop."""

    def __init__(
        self, system: System, shape: TreeShape, params: TreeParams, A: np.ndarray, B: np.ndarray
    ) -> None:
        self.system, self.shape, self.params, self.A, self.B = system, shape, params, A, B
        self.store: dict[tuple[float, float, float], tuple[np.ndarray, np.ndarray]] = {}
        self.residual = 0.0

    def get(self, lo1: np.ndarray, lo2: np.ndarray, w: np.ndarray) -> tuple[Any, Any]:
        """``(D, K_c)`` per cell: ``D = P(Q_hi) − P(Q_lo)`` and the centre gain."""
        keys = list(zip(lo1.tolist(), lo2.tolist(), w.tolist(), strict=True))
        miss = [i for i, k in enumerate(keys) if k not in self.store]
        if miss:
            idx = np.array(miss)
            q_lo, q_hi, q_c = _cell_bounds(self.shape, self.params, lo1[idx], lo2[idx], w[idx])
            nc = idx.size
            P, K, res = care_batch(
                self.A, self.B, np.concatenate([q_lo, q_hi, q_c]), self.system.cfg.lqr.r
            )
            self.residual = max(self.residual, float(res.max()))
            D = P[nc : 2 * nc] - P[:nc]
            for j, i in enumerate(miss):
                self.store[keys[i]] = (D[j], K[2 * nc + j])
        D = np.stack([self.store[k][0] for k in keys])
        Kc = np.stack([self.store[k][1] for k in keys])
        return D, Kc


def certify_loop(
    cache: _CellCache,
    Ad: np.ndarray,
    Bd: np.ndarray,
    delay: int,
    lo1: np.ndarray,
    lo2: np.ndarray,
    w: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Certify the cells ``[lo1, lo1+w] × [lo2, lo2+w]`` for one loop (plant, delay).

    Every ``Q`` of a cell lies in ``[Q_lo, Q_hi]``, so every Riccati solution lies in
    ``[P_lo, P_hi]`` and ``K − K_c = R⁻¹ Bᵀ E`` with ``−D ⪯ E ⪯ D``,
    ``D = P_hi − P_lo``. The loop matrix moves by ``−Bd R⁻¹ Bᵀ E`` (no delay) or
    ``−[0; R⁻¹Bᵀ] E [I 0]`` (one-sample delay), which :func:`small_gain_certified`
    covers around the centre loop.

    Returns
    -------
    proven, rho_centre
        Per cell: certified, and the spectral radius at the cell's centre.
    """
    r = cache.system.cfg.lqr.r
    n, m = cache.A.shape[-1], cache.B.shape[-1]
    D, Kc = cache.get(lo1, lo2, w)
    BtR = cache.B.T / r
    M = loop_matrix(Ad, Bd, Kc, delay)
    if delay == 0:
        Lm, Rr = -Bd @ BtR, np.eye(n)
    else:
        Lm = np.zeros((n + delay * m, n))
        Lm[n : n + m] = -BtR
        Rr = np.hstack([np.eye(n), np.zeros((n, delay * m))])
    return small_gain_certified(M, Lm, Rr, D, gamma=1.0 - 1e-6), spectral_radius(M)


def distinct_targets(loops: LoopSet, rtol: float = 1e-12) -> list[list[int]]:
    """Group targets whose linearisations (nominal and every plant) agree to ``rtol``.

    The frozen-Q loop depends on a target only through these matrices, so one target
    of a group stands for all (for the paper's arm in space they depend on ``θ2``
    only; this is measured here, not assumed).
    """
    groups: list[list[int]] = []
    for t in range(loops.xstars.shape[0]):
        for g in groups:
            u = g[0]
            same = all(
                np.allclose(a[t], a[u], rtol=rtol, atol=rtol * max(1.0, float(np.abs(a[u]).max())))
                for a in (loops.A, loops.B, loops.Ad, loops.Bd)
            )
            if same:
                g.append(t)
                break
        else:
            groups.append([t])
    return groups


def bid_square(
    system: System,
    shape: TreeShape,
    params: TreeParams,
    loops: LoopSet,
    *,
    cells: int = 24,
    refine_depth: int = 4,
    progress: Progress | None = None,
) -> BidSquareResult:
    """Check 2: sampled radius and certified cells over the bid square at every target.

    The square is cut into ``cells × cells`` rectangles aligned with the membership
    grid (``cells`` a multiple of ``q_mfs − 1``); for each loop, a cell the bound does
    not certify is split in four, up to ``refine_depth`` times. Samples are the grid
    points (every loop) and the centres of the cells met; the largest sampled radius is
    the reported margin. The unproven area is summed over loops and distinct targets
    (a union bound), so ``proven_area`` is a lower bound on the fraction of the square
    certified for every target and loop at once.
    """
    step = shape.q_mfs - 1
    if cells % step:
        raise ValueError(f"cells must be a multiple of q_mfs - 1 = {step}, got {cells}")
    r = system.cfg.lqr.r
    grid = np.linspace(-1.0, 1.0, cells + 1)
    G1, G2 = np.meshgrid(grid, grid, indexing="ij")
    q_grid = q_from_s(params, layer2_s(shape, params, G1, G2)).reshape(-1, shape.n_q)
    grid_rho = np.zeros(G1.shape)
    worst: dict[str, Any] = {"rho": -np.inf}
    unproven: list[dict[str, Any]] = []
    unstable: list[dict[str, Any]] = []
    unproven_area = 0.0
    n_samples = n_cells = 0
    max_res = 0.0
    groups = distinct_targets(loops)
    w0 = 2.0 / cells
    by_plant: dict[str, float] = {}
    group_size = {g[0]: len(g) for g in groups}

    def where(t: int) -> list[float]:
        return [round(float(v), 6) for v in np.degrees(loops.xstars[t, :2])]

    def note(rho: np.ndarray, b1: np.ndarray, b2: np.ndarray, t: int, p: int, d: int) -> None:
        nonlocal worst
        i = int(np.argmax(rho))
        label = plant_label(loops.plants[p])
        info = {"target_deg": where(t), "plant": label, "delay_steps": d}
        by_plant[label] = max(by_plant.get(label, -np.inf), float(rho.max()))
        if rho[i] > worst["rho"]:
            q = q_from_s(params, layer2_s(shape, params, np.array(b1[i]), np.array(b2[i])))
            worst = {
                "rho": float(rho[i]),
                "bids": [float(b1[i]), float(b2[i])],
                "q": [float(v) for v in np.ravel(q)],
                "targets_sharing_linearisation": group_size[t],
                **info,
            }
        for k in np.flatnonzero(rho >= 1.0)[:3]:
            if len(unstable) < 20:
                bids = [float(b1[k]), float(b2[k])]
                unstable.append({"rho": float(rho[k]), "bids": bids, **info})

    for gi, group in enumerate(groups):
        t = group[0]
        _P, K, res = care_batch(loops.A[t], loops.B[t], q_grid, r)
        max_res = max(max_res, float(res.max()))
        cache = _CellCache(system, shape, params, loops.A[t], loops.B[t])
        for p in range(loops.plants.shape[0]):
            Ad, Bd = loops.Ad[t, p], loops.Bd[t, p]
            for d in loops.delays:
                rho_g = spectral_radius(loop_matrix(Ad, Bd, K, d))
                n_samples += rho_g.size
                grid_rho = np.maximum(grid_rho, rho_g.reshape(G1.shape))
                note(rho_g, G1.ravel(), G2.ravel(), t, p, d)
                lo1, lo2 = (a.ravel() for a in np.meshgrid(grid[:-1], grid[:-1], indexing="ij"))
                w = np.full(lo1.size, w0)
                for depth in range(refine_depth + 1):
                    ok, rho_c = certify_loop(cache, Ad, Bd, d, lo1, lo2, w)
                    n_cells += lo1.size
                    n_samples += lo1.size
                    note(rho_c, lo1 + w / 2, lo2 + w / 2, t, p, d)
                    lo1, lo2, w = lo1[~ok], lo2[~ok], w[~ok]
                    if lo1.size == 0 or depth == refine_depth:
                        break
                    h = w / 2
                    lo1 = np.concatenate([lo1, lo1 + h, lo1, lo1 + h])
                    lo2 = np.concatenate([lo2, lo2, lo2 + h, lo2 + h])
                    w = np.concatenate([h, h, h, h])
                unproven_area += float(np.sum(w**2)) / 4.0
                for a, b, ww in zip(lo1[:3], lo2[:3], w[:3], strict=False):
                    if len(unproven) < 50:
                        unproven.append(
                            {
                                "bids_lo": [float(a), float(b)],
                                "width": float(ww),
                                "target_deg": where(t),
                                "plant": plant_label(loops.plants[p]),
                                "delay_steps": d,
                            }
                        )
        max_res = max(max_res, cache.residual)
        if progress:
            progress("bid square", gi + 1, len(groups))
    return BidSquareResult(
        grid=grid,
        grid_rho=grid_rho,
        worst=worst,
        proven_area=max(0.0, 1.0 - unproven_area),
        unproven=unproven,
        unstable=unstable,
        samples=n_samples,
        cells_checked=n_cells,
        care_residual=max_res,
        lipschitz_log10_q=lipschitz_log10_q(shape, params).tolist(),
        targets_distinct=len(groups),
        worst_by_plant=by_plant,
    )
