"""Check 2: stability of the frozen-Q loop over the tree's whole output set, the bid square.

The layer-2 systems are bilinear on each cell of the membership grid (triangles,
product AND), so on a sub-rectangle of a cell every ``s_j`` lies between its corner
values and ``Q`` lies in a diagonal box ``[Q_lo, Q_hi]``. The stabilising Riccati
solution is monotone in ``Q`` (``Q₁ ⪯ Q₂ ⇒ P₁ ⪯ P₂``), so every ``P`` of the cell lies
between ``P(Q_lo)`` and ``P(Q_hi)``; that bounds the change of the loop matrix from the
cell's centre, and a small-gain test (:func:`small_gain_certified`) certifies every
loop of the cell at once. Uncertified cells are split; grid points and cell centres are
sampled. Computations are in floating point: "certified" holds up to rounding.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..dynamics import System
from ..fuzzy import TreeParams, TreeShape
from .linear import (
    LoopSet,
    Progress,
    care_batch,
    layer2_s,
    lipschitz_log10_q,
    loop_matrix,
    plant_label,
    q_from_s,
    spectral_radius,
)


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
