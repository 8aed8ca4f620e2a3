"""The training cases (SPEC §3), plant-parameter draws for robustness (SPEC §7) and
measurement noise (docs/conventions.md §9)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .config import CasesConfig


@dataclass(frozen=True)
class Case:
    """One closed-loop task: start at rest at ``start``, reach ``target`` at rest (rad)."""

    index: int
    start: np.ndarray
    target: np.ndarray

    @property
    def x0(self) -> np.ndarray:
        """Initial state ``[θ, 0]``."""
        return np.concatenate([self.start, np.zeros_like(self.start)])

    @property
    def xstar(self) -> np.ndarray:
        """Target state ``[θ*, 0]``."""
        return np.concatenate([self.target, np.zeros_like(self.target)])

    @property
    def label(self) -> str:
        """``(180,0)->(90,45)`` in degrees."""
        s = ",".join(f"{v:g}" for v in np.degrees(self.start))
        t = ",".join(f"{v:g}" for v in np.degrees(self.target))
        return f"({s})->({t})"


def training_cases(cfg: CasesConfig | None = None) -> list[Case]:
    """The 88 cases: for each start, every grid target except the start itself."""
    cfg = cfg or CasesConfig()
    cases: list[Case] = []
    for start in cfg.starts:
        for t1 in cfg.theta1_targets:
            for t2 in cfg.theta2_targets:
                if np.allclose((t1, t2), start):
                    continue
                cases.append(
                    Case(len(cases), np.radians(np.array(start, float)), np.radians([t1, t2]))
                )
    return cases


def case_arrays(cases: list[Case]) -> tuple[np.ndarray, np.ndarray]:
    """Stack cases into ``(x0, xstar)`` arrays of shape ``(n_cases, 2n)``."""
    return np.array([c.x0 for c in cases]), np.array([c.xstar for c in cases])


def parameter_draws(n_draws: int, spread: float, seed: int, n_joints: int = 2) -> np.ndarray:
    """Independent uniform scale factors in ``[1-spread, 1+spread]``.

    Returns an array ``(n_draws, 2 n_joints)``: mass scales then length scales, the
    plant-parameter layout of :mod:`gflqr_cas.dynamics`. The same seed gives the same
    draws, so both controllers of a study see identical plants.
    """
    rng = np.random.default_rng(seed)
    return rng.uniform(1.0 - spread, 1.0 + spread, size=(n_draws, 2 * n_joints))


def measurement_noise(
    seed: int,
    case_index: int,
    draws: Sequence[int] | np.ndarray,
    n_steps: int,
    sigma: Sequence[float],
    n_joints: int = 2,
) -> np.ndarray:
    """Zero-mean Gaussian measurement noise, ``(len(draws), n_steps, 2 n_joints)``.

    ``sigma = (σ_angle, σ_rate)`` in rad and rad/s, the standard deviations added to
    every joint's angle and rate. Each draw's noise comes from a generator seeded with
    ``(seed, case_index, draw)``, so it depends neither on chunking nor on the
    controller: both controllers of a study measure the same noise on the same plant
    draw. Steps are filled in order, so the first ``k`` steps do not depend on
    ``n_steps`` either (a longer horizon only appends).
    """
    if len(sigma) != 2:
        raise ValueError(f"sigma must be (angle, rate), got {tuple(sigma)}")
    scale = np.repeat(np.asarray(sigma, dtype=float), n_joints)
    nx = 2 * n_joints
    out = np.empty((len(draws), n_steps, nx))
    for i, draw in enumerate(draws):
        rng = np.random.default_rng([seed, case_index, int(draw)])
        out[i] = rng.standard_normal((n_steps, nx)) * scale
    return out
