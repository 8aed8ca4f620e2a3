"""The training cases (docs/conventions.md §3), plant-parameter draws for robustness
(§7) and measurement noise (§9).

A case set is a list of starts and one grid of target angles per joint: every start
paired with every grid target except the start itself. The paper's set (the
``[cases]`` defaults) has two joints; :data:`CASE_SETS` names sets for other arms,
e.g. ``"planar3dof"`` for ``models/planar3dof.urdf`` (:func:`case_set`).
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from .config import CasesConfig
from .errors import ConfigError

if TYPE_CHECKING:
    from .dynamics import System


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


def grid_cases(
    starts: tuple[tuple[float, ...], ...], grids: tuple[tuple[float, ...], ...]
) -> list[Case]:
    """Every start paired with every target of the per-joint grids, except itself.

    Parameters
    ----------
    starts : tuple of tuples of float
        Start angles in degrees, one entry per joint each.
    grids : tuple of tuples of float
        Target angles in degrees for joint 1, joint 2, …; targets are their
        Cartesian product, joint 1 slowest (so for two joints the paper's order).

    Returns
    -------
    list of Case
        Indexed in order: start by start, targets in product order. Angles are
        not wrapped.

    Raises
    ------
    ConfigError
        If a start does not have one angle per grid.
    """
    n = len(grids)
    for s in starts:
        if len(s) != n:
            raise ConfigError(
                f"[cases] start {tuple(s)} has {len(s)} angles; the target grids are for {n} joints"
            )
    cases: list[Case] = []
    for start in starts:
        for target in itertools.product(*grids):
            if np.allclose(target, start):
                continue
            cases.append(
                Case(len(cases), np.radians(np.array(start, float)), np.radians(np.array(target)))
            )
    return cases


def training_cases(cfg: CasesConfig | None = None, n_joints: int | None = None) -> list[Case]:
    """The cases of a ``[cases]`` table; the defaults are the paper's 88.

    The table's grids are ``theta1_targets`` for joint 1 and ``theta2_targets`` for
    every other joint, unless it lists its ``targets`` (:func:`listed_cases`); the
    starts fix the number of joints, so a ``[cases]`` table
    with 3-angle starts describes a 3-joint set: with ``theta2_targets = [-90, 0,
    90]`` it is the named set ``"planar3dof"``, with the default grids the 808 cases
    of ``"planar3dof-grid45"`` (:func:`case_set`).

    Parameters
    ----------
    cfg : CasesConfig, optional
        The table (default: the paper's).
    n_joints : int, optional
        The arm's joint count; when given, starts of another length are refused.

    Raises
    ------
    ConfigError
        If the starts do not all have the same length, or not ``n_joints`` angles.
    """
    cfg = cfg or CasesConfig()
    n = len(cfg.starts[0]) if cfg.starts else 2
    if n_joints is not None and n != n_joints:
        raise ConfigError(
            f"[cases] starts have {n} angles but the arm has {n_joints} joints: give "
            f"{n_joints}-angle starts in [cases] (e.g. {tuple([0.0] * n_joints)})"
        )
    starts = tuple(tuple(s) for s in cfg.starts)
    if cfg.targets:
        return listed_cases(starts, cfg.targets)
    grids = (tuple(cfg.theta1_targets),) + (tuple(cfg.theta2_targets),) * (n - 1)
    return grid_cases(starts, grids)


def listed_cases(
    starts: tuple[tuple[float, ...], ...], targets: tuple[tuple[float, ...], ...]
) -> list[Case]:
    """Every start paired with every listed target, except itself (``[cases] targets``).

    Angles in degrees, one per joint; indexed start by start, targets in the listed
    order. For a 6-joint arm, :func:`reach_cases` written out is such a list.

    Raises
    ------
    ConfigError
        If a start or a target does not have the first start's number of angles.
    """
    n = len(starts[0])
    for what, rows in (("start", starts), ("target", targets)):
        for row in rows:
            if len(row) != n:
                raise ConfigError(
                    f"[cases] {what} {tuple(row)} has {len(row)} angles, the first start {n}"
                )
    cases: list[Case] = []
    for start in starts:
        for target in targets:
            if np.allclose(target, start):
                continue
            cases.append(
                Case(len(cases), np.radians(np.array(start, float)), np.radians(np.array(target)))
            )
    return cases


@dataclass(frozen=True)
class CaseSet:
    """A named case set: starts and per-joint target grids (degrees), with its reason."""

    name: str
    starts: tuple[tuple[float, ...], ...]
    grids: tuple[tuple[float, ...], ...]
    description: str

    @property
    def n_joints(self) -> int:
        """Joints of the arm the set is for."""
        return len(self.grids)

    def cases(self) -> list[Case]:
        """The cases (see :func:`grid_cases`)."""
        return grid_cases(self.starts, self.grids)


_HALF_TURN = (0.0, 45.0, 90.0, 135.0, 180.0)
_FULL_TURN = (-180.0, -135.0, -90.0, -45.0, 0.0, 45.0, 90.0, 135.0, 180.0)

#: Named case sets. Each of the planar sets is closed under the mirror map
#: (:func:`mirror_pairs`): ``(0,…,0)→(a,b,…)`` and ``(180,0,…)→(180−a,−b,…)``.
CASE_SETS: dict[str, CaseSet] = {
    "paper": CaseSet(
        "paper",
        ((0.0, 0.0), (180.0, 0.0)),
        (_HALF_TURN, _FULL_TURN),
        "docs/conventions.md §3: 2 starts x (5 x 9 targets - the start) = 88 cases",
    ),
    "planar3dof": CaseSet(
        "planar3dof",
        ((0.0, 0.0, 0.0), (180.0, 0.0, 0.0)),
        (_HALF_TURN, (-90.0, 0.0, 90.0), (-90.0, 0.0, 90.0)),
        "models/planar3dof.urdf: the paper's starts with the third joint at 0; joint 1 on "
        "the paper's 45-degree grid, joints 2 and 3 on its 90-degree points (-90, 0, 90): "
        "2 x (5 x 3 x 3 - 1) = 88 cases, 44 mirror pairs, the paper's count",
    ),
    "planar3dof-grid45": CaseSet(
        "planar3dof-grid45",
        ((0.0, 0.0, 0.0), (180.0, 0.0, 0.0)),
        (_HALF_TURN, _FULL_TURN, _FULL_TURN),
        "models/planar3dof.urdf on the full 45-degree grid: 2 x (5 x 9 x 9 - 1) = 808 cases",
    ),
}


def case_set(name: str) -> list[Case]:
    """The cases of a named set in :data:`CASE_SETS`.

    Raises
    ------
    ConfigError
        For an unknown name (the message lists the known ones).
    """
    if name not in CASE_SETS:
        raise ConfigError(f"unknown case set '{name}'; known: {', '.join(CASE_SETS)}")
    return CASE_SETS[name].cases()


def reach_cases(n_joints: int, step_deg: float = 45.0) -> list[Case]:
    """A small set for a general ``n``-joint arm: from all joints at 0 to ±step on each.

    ``2n`` single-joint moves (joint ``i`` to ``+step`` and to ``−step``, the others at
    0) and two whole-arm moves (every joint to ``+step``; alternating signs). These
    are the stated targets of the 6/7-joint checks; the caller must check them against
    the URDF's position limits.
    """
    cases: list[Case] = []
    zero = np.zeros(n_joints)
    targets: list[np.ndarray] = []
    for i in range(n_joints):
        for sign in (1.0, -1.0):
            t = zero.copy()
            t[i] = sign * step_deg
            targets.append(t)
    targets.append(np.full(n_joints, step_deg))
    targets.append(step_deg * np.where(np.arange(n_joints) % 2 == 0, 1.0, -1.0))
    for t in targets:
        cases.append(Case(len(cases), np.radians(zero), np.radians(t)))
    return cases


def mirror_pairs(cases: list[Case], atol: float = 1e-9) -> list[tuple[int, int]]:
    """Index pairs ``(i, k)``, ``i < k``, of cases that are each other's mirror image.

    The mirror of a case negates every start and target angle and then shifts joint
    1 by the same angle in both (which a fixed-base arm's dynamics ignore): case ``k``
    mirrors case ``i`` when ``start_k − target_k = −(start_i − target_i)`` on joint 1
    and ``start_k = −start_i``, ``target_k = −target_i`` on the others.
    """
    pairs: list[tuple[int, int]] = []
    for i, a in enumerate(cases):
        for k in range(i + 1, len(cases)):
            b = cases[k]
            same_move = np.isclose(b.target[0] - b.start[0], -(a.target[0] - a.start[0]), atol=atol)
            if (
                same_move
                and np.allclose(b.start[1:], -a.start[1:], atol=atol)
                and np.allclose(b.target[1:], -a.target[1:], atol=atol)
            ):
                pairs.append((i, k))
    return pairs


def mirror_symmetric(system: System, n_states: int = 20, seed: int = 0, rtol: float = 1e-9) -> bool:
    """Whether an arm's dynamics are unchanged by the mirror map ``x → −x``.

    Tests ``f(−x, −τ) = −f(x, τ)`` (forward dynamics) at ``n_states`` random states
    and torques, with the nominal plant. True for planar chains of parallel axes
    in zero gravity (``M(θ)`` even, Coriolis odd); false with gravity or for a
    general 3-D arm. This is the premise of the symmetric search spaces of
    :mod:`gflqr_cas.genome`.

    Parameters
    ----------
    system : gflqr_cas.dynamics.System
        The arm.
    n_states : int
        Random states tried.
    seed : int
        Seed of the states.
    rtol : float
        Relative tolerance.
    """
    dyn = system.dyn
    n = int(dyn.n)
    rng = np.random.default_rng(seed)
    p = dyn.nominal_params
    for _ in range(n_states):
        x = np.r_[rng.uniform(-np.pi, np.pi, n), rng.uniform(-3.0, 3.0, n)]
        tau = rng.uniform(-1.0, 1.0, n) * np.asarray(system.tau_max)
        a = np.asarray(dyn.f(x, tau, p)).ravel()
        b = np.asarray(dyn.f(-x, -tau, p)).ravel()
        if not np.allclose(b, -a, rtol=rtol, atol=rtol * max(1.0, float(np.abs(a).max()))):
            return False
    return True


def inertia_scaled_log10_q(
    system: System, omega: float = 6.0, at: np.ndarray | None = None
) -> np.ndarray:
    """Static LQR weights (``log10 q``) that give every joint about the same bandwidth.

    Each joint is treated as a decoupled double integrator ``M_ii θ̈ = τ`` (``M`` at
    ``at``, default all angles 0) with ``R = r``: ``q_i = r (M_ii ω²)²`` puts its
    closed-loop natural frequency at ``ω`` and ``q_{n+i} = r (M_ii ω)²`` adds damping.
    A starting point for arms without a baseline table: equal weights on a 6-joint
    arm whose wrist is 250 times lighter than its shoulder drive the wrist's gain far
    past what the 16.7 ms hold can follow, and the loop limit-cycles.

    Parameters
    ----------
    system : gflqr_cas.dynamics.System
        The arm (its nominal mass matrix and ``[lqr] r``).
    omega : float
        Target bandwidth in rad/s (6 settles the 6-joint UR5 reach cases).
    at : numpy.ndarray, optional
        Joint angles at which ``M`` is taken.

    Returns
    -------
    numpy.ndarray, shape (2n,)
    """
    n = system.n
    q = np.zeros(n) if at is None else np.asarray(at, dtype=float)
    inertia = np.diag(np.asarray(system.dyn.mass(q, system.dyn.nominal_params)))
    r = system.cfg.lqr.r
    return np.log10(np.r_[r * (inertia * omega**2) ** 2, r * (inertia * omega) ** 2])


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
