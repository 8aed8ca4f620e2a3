"""Region-of-attraction estimate per target, checked on the nonlinear saturated loop.

The Lyapunov function is ``V(δx) = δxᵀ P δx`` with ``P`` the Riccati solution of the
nominal model at the target for the tree's zero-error ``Q`` (the loop the controller
becomes near the target). For a level ``c``, starts ``x* + δx`` are sampled on the
ellipsoid ``V = c`` (fixed directions, the ± coordinate axes among them) and inside it
(the same directions at fractions of the radius), and each is run with the compiled
GF-LQR loop (RK4, saturation, the tree, the Riccati solve every step). The level is
*verified* when every sample settles (docs/conventions.md §2 stop rule) within the horizon. A
bisection on ``log c`` finds the largest verified level. This is evidence by sampling,
not a proof: it assumes the verified set grows with ``c`` (bisection) and says nothing
about unsampled starts.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ..artifacts import TrainedController
from ..config import SimConfig
from ..dynamics import System
from ..engine import Engine
from ..loop import ClosedLoop
from .linear import Progress, care_batch, linearize_many, zero_error_bids


def gflqr_engine(
    system: System,
    ctrl: TrainedController,
    sim: SimConfig | None = None,
    threads: int | None = None,
) -> Engine:
    """The compiled GF-LQR closed loop (the one place the verifier builds it).

    ``sim`` defaults to the system's settings (the controller's own deployment).
    """
    return ClosedLoop.gflqr(system, ctrl.shape, sim).engine(threads)


@dataclass(frozen=True)
class RoaSettings:
    """Sampling and bisection of the ROA estimate."""

    directions: int = 48
    fractions: tuple[float, ...] = (1.0, 0.5)
    bisections: int = 10
    span_decades: float = 6.0
    seed: int = 0


def unit_directions(n: int, count: int, seed: int) -> np.ndarray:
    """``±e_i`` for every axis, then random unit vectors (fixed seed): ``(count, n)``."""
    axes = np.vstack([np.eye(n), -np.eye(n)])
    rng = np.random.default_rng(seed)
    extra = rng.normal(size=(max(count - axes.shape[0], 0), n))
    extra /= np.linalg.norm(extra, axis=1, keepdims=True)
    return np.vstack([axes, extra])[:count]


@dataclass
class RoaResult:
    """Per target: ``P``, the verified level ``c`` and what it means in natural units."""

    xstars: np.ndarray
    P: np.ndarray
    level: np.ndarray
    top: np.ndarray
    capped: np.ndarray
    radius: np.ndarray
    angle_extent_deg: np.ndarray
    runs: int

    def rows(self) -> list[dict[str, Any]]:
        """One JSON-friendly row per target."""
        out = []
        for i in range(self.xstars.shape[0]):
            out.append(
                {
                    "target_deg": [round(float(v), 6) for v in np.degrees(self.xstars[i, :2])],
                    "level": float(self.level[i]),
                    "level_is_search_cap": bool(self.capped[i]),
                    "ball_radius": float(self.radius[i]),
                    "angle_extent_deg": [float(v) for v in self.angle_extent_deg[i]],
                }
            )
        return out


def _starts(P: np.ndarray, xstar: np.ndarray, c: float, dirs: np.ndarray, fr: tuple[float, ...]):
    """Starts on and inside ``δxᵀ P δx = c`` along ``dirs``: ``(len(fr)·len(dirs), n)``."""
    L = np.linalg.cholesky(P)
    # δx = √c L⁻ᵀ u gives δxᵀ P δx = c uᵀ u = c.
    base = np.linalg.solve(L.T, dirs.T).T * np.sqrt(c)
    return np.vstack([xstar + f * base for f in fr])


def region_of_attraction(
    system: System,
    ctrl: TrainedController,
    xstars: np.ndarray,
    settings: RoaSettings,
    *,
    engine: Engine | None = None,
    plant: np.ndarray | None = None,
    progress: Progress | None = None,
) -> RoaResult:
    """Largest sampled-verified level of ``V`` per target (bisection, all targets batched)."""
    eng = engine or gflqr_engine(system, ctrl)
    n = system.n
    _b, q0 = zero_error_bids(ctrl.shape, ctrl.params)
    A, B = linearize_many(system, xstars, np.ones(2 * n))
    P, _K, _res = care_batch(A, B, np.repeat(q0[None], xstars.shape[0], 0), system.cfg.lqr.r)
    Pinv = np.linalg.inv(P)
    # Top of the search: the level whose ellipsoid reaches an angle error of π.
    top = np.pi**2 / np.max(Pinv[:, np.arange(n), np.arange(n)], axis=1)
    lo = np.log(top) - settings.span_decades * np.log(10.0)
    hi = np.log(top)
    dirs = unit_directions(2 * n, settings.directions, settings.seed)
    pl = np.ones(2 * n) if plant is None else np.asarray(plant, float)
    runs = 0

    def verified(log_c: np.ndarray) -> np.ndarray:
        nonlocal runs
        x0 = np.vstack(
            [
                _starts(P[i], xstars[i], float(np.exp(log_c[i])), dirs, settings.fractions)
                for i in range(xstars.shape[0])
            ]
        )
        per = x0.shape[0] // xstars.shape[0]
        xs = np.repeat(xstars, per, axis=0)
        res = eng.run(x0, xs, ctrl.vector, pl)
        runs += x0.shape[0]
        return np.asarray(res.success.reshape(xstars.shape[0], per).all(axis=1))

    total = settings.bisections + 2
    ok_top = verified(hi)
    ok_lo = verified(lo)
    if progress:
        progress("region of attraction", 2, total)
    level = np.where(ok_top, hi, np.where(ok_lo, lo, -np.inf))
    a, b = lo.copy(), hi.copy()
    for k in range(settings.bisections):
        mid = 0.5 * (a + b)
        ok = verified(mid)
        active = ~ok_top & ok_lo
        a = np.where(active & ok, mid, a)
        b = np.where(active & ~ok, mid, b)
        level = np.where(active, a, level)
        if progress:
            progress("region of attraction", k + 3, total)
    c = np.exp(level)
    lam_max = np.linalg.eigvalsh(P)[:, -1]
    radius = np.sqrt(c / lam_max)
    extent = np.degrees(np.sqrt(c[:, None] * Pinv[:, np.arange(n), np.arange(n)]))
    return RoaResult(xstars, P, c, top, ok_top, radius, extent, runs)
