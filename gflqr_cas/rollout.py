"""Closed-loop rollouts of SPEC §2 evaluated by CasADi: the reference loop.

The compiled engine (:mod:`gflqr_cas.engine`) must reproduce these numbers; this
module is the readable definition of a run: fixed-step RK4 with the control held over
each step, stop at the first step where every state is within ``tol`` of the target,
``IAC_i = Σ|τ_i| dt`` over the steps run, ``J = Ts + Σ IAC_i / τ_i,max``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntEnum
from typing import Protocol

import casadi as ca
import numpy as np

from .config import SimConfig


class Status(IntEnum):
    """How a run ended (the compiled engine uses the same codes)."""

    SETTLED = 0
    TIMEOUT = 1
    NONFINITE = 2
    CARE_FAILED = 3


@dataclass
class RolloutResult:
    """Outcome of one closed-loop run.

    ``ts`` is the settling time (``t_max`` for a failure), ``iac`` the integral of
    absolute applied torque per joint, ``cost`` the case cost ``J`` of SPEC §2,
    ``tau_var`` the variance of the applied torque per joint over the steps run.
    """

    status: Status
    steps: int
    ts: float
    iac: np.ndarray
    cost: float
    tau_var: np.ndarray
    states: np.ndarray | None = None
    torques: np.ndarray | None = None
    extras: dict[str, np.ndarray] = field(default_factory=dict)

    @property
    def success(self) -> bool:
        """True when the run settled within the horizon."""
        return self.status == Status.SETTLED

    def summary(self) -> dict[str, float | int | bool]:
        """Flat scalar summary (CLI and JSON output)."""
        out: dict[str, float | int | bool] = {
            "success": self.success,
            "status": self.status.name.lower(),  # type: ignore[dict-item]
            "steps": self.steps,
            "Ts": self.ts,
        }
        for i, v in enumerate(self.iac):
            out[f"IAC{i + 1}"] = float(v)
        out["J"] = self.cost
        return out


def case_cost(ts: float, iac: np.ndarray, tau_max: np.ndarray) -> float:
    """Paper eq. 15: ``J = Ts + Σ IAC_i / τ_i,max``."""
    return float(ts + np.sum(np.asarray(iac) / np.asarray(tau_max)))


def finish(
    status: Status,
    steps: int,
    torques: np.ndarray,
    sim: SimConfig,
    tau_max: np.ndarray,
) -> tuple[float, np.ndarray, float, np.ndarray]:
    """``(Ts, IAC, J, torque variance)`` from the applied torques of a run."""
    ts = steps * sim.dt if status == Status.SETTLED else sim.t_max
    iac = np.abs(torques).sum(axis=0) * sim.dt if steps else np.zeros(len(tau_max))
    var = torques.var(axis=0) if steps else np.zeros(len(tau_max))
    return ts, iac, case_cost(ts, iac, tau_max), var


class Steps(Protocol):
    """A law's step Functions: ``first`` (step 0) and ``rest`` (later steps)."""

    @property
    def first(self) -> ca.Function:
        """The step used at ``k = 0`` and whenever ``rest`` fails (cold solve)."""

    @property
    def rest(self) -> ca.Function:
        """The step used afterwards (warm-started)."""


def simulate(
    steps: Steps,
    x0: np.ndarray,
    xstar: np.ndarray,
    ctrl: np.ndarray,
    plant: np.ndarray,
    sim: SimConfig,
    tau_max: np.ndarray,
    memory: np.ndarray | None = None,
    *,
    keep_trajectory: bool = True,
) -> RolloutResult:
    """Run one closed loop with the step Functions of a law (see :mod:`gflqr_cas.controller`).

    Each step ``step(x, xstar, ctrl, plant, mem) -> (x_next, tau, mem_next, ok, aux)`` is one
    control period: the law computes and saturates ``tau`` and RK4 advances the
    plant. ``mem`` carries controller memory between steps (the previous Riccati
    solution for GF-LQR warm starts), ``ok`` is 0 when the law failed (Riccati did
    not converge), ``aux`` is what the law exposes for explanation.
    """
    x = np.asarray(x0, dtype=float).copy()
    xs = np.asarray(xstar, dtype=float)
    mem = np.zeros(steps.first.size1_in(4)) if memory is None else np.asarray(memory, float)
    states = [x.copy()]
    taus: list[np.ndarray] = []
    auxs: list[np.ndarray] = []
    status = Status.TIMEOUT
    k = 0
    for k in range(sim.max_steps + 1):
        if not np.all(np.isfinite(x)):
            status = Status.NONFINITE
            break
        if np.max(np.abs(x - xs)) <= sim.tol:
            status = Status.SETTLED
            break
        if k == sim.max_steps:
            break
        ok = 0.0
        if k > 0:
            x_next, tau, mem_next, ok, aux = steps.rest(x, xs, ctrl, plant, mem)
        if k == 0 or float(ok) == 0.0:
            # Step 0, or a warm-started law that failed its check: solve cold.
            x_next, tau, mem_next, ok, aux = steps.first(x, xs, ctrl, plant, mem)
        if float(ok) == 0.0:
            status = Status.CARE_FAILED
            break
        x = np.asarray(x_next).ravel()
        mem = np.asarray(mem_next).ravel()
        taus.append(np.asarray(tau).ravel())
        auxs.append(np.asarray(aux).ravel())
        states.append(x.copy())
    n_run = len(taus)
    torques = np.array(taus) if taus else np.zeros((0, len(tau_max)))
    ts, iac, cost, var = finish(status, n_run, torques, sim, tau_max)
    return RolloutResult(
        status=status,
        steps=n_run,
        ts=ts,
        iac=iac,
        cost=cost,
        tau_var=var,
        states=np.array(states) if keep_trajectory else None,
        torques=torques if keep_trajectory else None,
        extras={"aux": np.array(auxs)} if keep_trajectory and auxs else {},
    )
