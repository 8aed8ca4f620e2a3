"""Control laws as CasADi Functions: static LQR and GF-LQR, one closed-loop step each.

A *step* is one control period: the law computes the torque from the measured
state, saturates it, and RK4 advances the plant with it held. Every consumer (the
Python reference loop, the compiled engine, the FMU) runs these same Functions, so
what was trained is what is simulated and exported.

Step signature (all steps): ``step(x, xstar, ctrl, plant, mem) -> (x_next, tau, mem_next,
ok, aux)`` where ``ctrl`` are the controller parameters (a gain matrix, a Q vector or
the fuzzy tree's parameters), ``plant`` the plant scale factors, ``mem`` the
controller's memory (the last Riccati solution, used to warm-start the next one),
``ok`` is 1 when the law succeeded and ``aux`` what the law exposes for explanation.
A law that needs a cold Riccati solve on its first step has a separate ``first`` step.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np


from .dynamics import System
from .errors import ConfigError


@dataclass(frozen=True)
class StepFunctions:
    """The closed-loop step of one law: ``first`` for step 0, ``rest`` afterwards.

    ``n_ctrl``/``n_mem``/``n_aux`` are the sizes of the controller parameters, memory
    and explanation outputs; ``aux_names`` names the ``aux`` entries.
    """

    name: str
    first: ca.Function
    rest: ca.Function
    n_ctrl: int
    n_mem: int
    aux_names: tuple[str, ...]


def saturate(tau: ca.SX, tau_max: np.ndarray, enabled: bool = True) -> ca.SX:
    """Clip each torque to ``±τmax`` (actuator saturation, SPEC §1)."""
    if not enabled:
        return tau
    lim = ca.DM(tau_max)
    return ca.fmin(ca.fmax(tau, -lim), lim)


def _symbols(system: System, n_ctrl: int, n_mem: int) -> tuple[ca.SX, ...]:
    n = system.n
    return (
        ca.SX.sym("x", 2 * n),
        ca.SX.sym("xstar", 2 * n),
        ca.SX.sym("ctrl", n_ctrl),
        ca.SX.sym("plant", 2 * n),
        ca.SX.sym("mem", n_mem),
    )


def _step_function(
    name: str,
    syms: tuple[ca.SX, ...],
    system: System,
    tau: ca.SX,
    mem_next: ca.SX,
    ok: ca.SX,
    aux: ca.SX,
) -> ca.Function:
    x, xstar, ctrl, plant, mem = syms
    x_next = system.rk4(x, tau, plant)
    return ca.Function(
        name,
        [x, xstar, ctrl, plant, mem],
        [x_next, tau, mem_next, ok, aux],
        ["x", "xstar", "ctrl", "plant", "mem"],
        ["x_next", "tau", "mem_next", "ok", "aux"],
    )


def static_gain_steps(system: System) -> StepFunctions:
    """Static LQR with a fixed gain: ``τ = sat(−K (x − x*))``, ``ctrl = vec(K)`` (column-major)."""
    n = system.n
    syms = _symbols(system, n * 2 * n, 1)
    x, xstar, ctrl, _plant, mem = syms
    K = ca.reshape(ctrl, n, 2 * n)
    u = -K @ (x - xstar)
    tau = saturate(u, system.tau_max, system.cfg.plant.saturate)
    f = _step_function("lqr_step", syms, system, tau, mem, ca.SX(1), u)
    names = tuple(f"u{i + 1}" for i in range(n))
    return StepFunctions("lqr", f, f, n * 2 * n, 1, names)


def lqr_gain(system: System, xstar: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Static LQR gain for target ``xstar`` and ``Q = diag(q)`` (linearised at the target)."""
    from . import care

    A, B = system.linearize(np.asarray(xstar, dtype=float))
    R = system.cfg.lqr.r * np.eye(system.n)
    K, _P = care.solve_care(A, B, np.diag(np.asarray(q, dtype=float)), R)
    return K


def parse_q(q: np.ndarray | list[float], n_states: int) -> np.ndarray:
    """Check a Q diagonal: the right length, finite and positive."""
    arr = np.asarray(q, dtype=float).ravel()
    if arr.shape != (n_states,):
        raise ConfigError(f"Q needs {n_states} diagonal weights, got {arr.size}")
    if not np.all(np.isfinite(arr)) or np.any(arr <= 0):
        raise ConfigError(f"Q weights must be finite and positive, got {arr.tolist()}")
    return arr
