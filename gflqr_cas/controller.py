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

Each step also exists without the plant: ``law(x, xstar, ctrl, plant, mem) -> (tau,
mem_next, ok, aux)``, the same expressions, so that a loop can apply a torque other
than the one just computed (a computation delay, :mod:`gflqr_cas.loop`) and advance
the plant with :attr:`System.rk4` itself.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from . import care
from .dynamics import System
from .errors import ConfigError
from .fuzzy import TreeShape, tree_outputs


@dataclass(frozen=True)
class StepFunctions:
    """The closed-loop step of one law: ``first`` for step 0, ``rest`` afterwards.

    ``n_ctrl``/``n_mem`` are the sizes of the controller parameters and memory;
    ``aux_names`` names the ``aux`` entries. ``law_first``/``law_rest`` are the same
    steps without the plant prediction ``x_next`` (see the module docstring); when not
    given, :class:`gflqr_cas.loop.ClosedLoop` derives them from ``first``/``rest``.
    """

    name: str
    first: ca.Function
    rest: ca.Function
    n_ctrl: int
    n_mem: int
    aux_names: tuple[str, ...]
    law_first: ca.Function | None = None
    law_rest: ca.Function | None = None


def saturate(tau: ca.SX, tau_max: np.ndarray | ca.SX, enabled: bool = True) -> ca.SX:
    """Clip each torque to ``±τmax`` (saturation, docs/conventions.md §1); limits may be symbols."""
    if not enabled:
        return tau
    lim = tau_max if isinstance(tau_max, ca.SX) else ca.DM(tau_max)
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
) -> tuple[ca.Function, ca.Function]:
    """The fused step (law and RK4) and the law alone, from the same expressions."""
    x, plant = syms[0], syms[3]
    x_next = system.rk4(x, tau, plant)
    names_in = ["x", "xstar", "ctrl", "plant", "mem"]
    # Common-subexpression elimination: RK4 inlines f four times and the law
    # repeats the linearisation; merging shared nodes shortens the generated C.
    outs = ca.cse([x_next, tau, mem_next, ca.SX(ok), aux])
    step = ca.Function(
        name, [*syms], outs, names_in, ["x_next", "tau", "mem_next", "ok", "aux"]
    )
    law = ca.Function(
        name + "_law",
        [*syms],
        ca.cse([tau, mem_next, ca.SX(ok), aux]),
        names_in,
        ["tau", "mem_next", "ok", "aux"],
    )
    return step, law


def _all_finite(*exprs: ca.SX) -> ca.SX:
    """1 when every entry is finite, else 0 (NaN fails every comparison)."""
    big = np.finfo(float).max
    ok = ca.SX(1)
    for e in exprs:
        for i in range(e.numel()):
            ok = ok * (ca.fabs(e[i]) <= big)
    return ok


def static_gain_steps(system: System) -> StepFunctions:
    """Static LQR with a fixed gain: ``τ = sat(−K (x − x*))``, ``ctrl = vec(K)`` (column-major)."""
    n = system.n
    syms = _symbols(system, n * 2 * n, 1)
    x, xstar, ctrl, _plant, mem = syms
    K = ca.reshape(ctrl, n, 2 * n)
    u = -K @ (x - xstar)
    tau = saturate(u, system.tau_max, system.cfg.plant.saturate)
    f, law = _step_function("lqr_step", syms, system, tau, mem, _all_finite(x, u), u)
    names = tuple(f"u{i + 1}" for i in range(n))
    return StepFunctions("lqr", f, f, n * 2 * n, 1, names, law, law)


def lqr_gain(system: System, xstar: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Static LQR gain for target ``xstar`` and ``Q = diag(q)`` (linearised at the target)."""

    A, B = system.linearize(np.asarray(xstar, dtype=float))
    R = system.cfg.lqr.r * np.eye(system.n)
    _P, K = care.solve_care(A, B, np.diag(np.asarray(q, dtype=float)), R)
    return K


def parse_q(q: np.ndarray | list[float], n_states: int) -> np.ndarray:
    """Check a Q diagonal: the right length, finite and positive."""
    arr = np.asarray(q, dtype=float).ravel()
    if arr.shape != (n_states,):
        raise ConfigError(f"Q needs {n_states} diagonal weights, got {arr.size}")
    if not np.all(np.isfinite(arr)) or np.any(arr <= 0):
        raise ConfigError(f"Q weights must be finite and positive, got {arr.tolist()}")
    return arr


def _riccati_law(
    system: System,
    syms: tuple[ca.SX, ...],
    q: ca.SX,
    warm: bool,
) -> tuple[ca.SX, ca.SX, ca.SX, ca.SX, ca.SX]:
    """``τ = sat(−K(Q) (x − x*))`` with the Riccati equation solved for this step's ``Q``.

    Returns ``(u, tau, P_vec, K, ok)``: the unsaturated and applied torque, the Riccati
    solution (the memory the next step warm-starts from), the gain and the success flag.
    """
    x, xstar, _ctrl, _plant, mem = syms
    n = system.n
    cfg = system.cfg.lqr
    nominal = ca.DM(system.dyn.nominal_params)
    # The controller always uses the nominal model, whatever the plant draw is.
    at = xstar if cfg.linearize == "target" else x
    A, B = system.lin(at, ca.DM.zeros(n), nominal)
    Q = ca.diag(q)
    R = cfg.r * ca.DM.eye(n)
    if warm:
        P, K, res = care.care_warm(
            A, B, Q, R, ca.reshape(mem, 2 * n, 2 * n), iterations=cfg.warm_iterations
        )
    else:
        P, K, res = care.care_cold(A, B, Q, R)
    u = -K @ (x - xstar)
    tau = saturate(u, system.tau_max, system.cfg.plant.saturate)
    ok = _all_finite(x, xstar, u) * (res <= cfg.care_tol)
    return u, tau, ca.SX(ca.vec(P)), K, ok


def static_q_steps(system: System) -> StepFunctions:
    """Static LQR from its weights: ``ctrl = q`` (the diagonal of Q), gain solved in the step.

    With the default target linearisation the gain is constant over a run: the first
    step solves the Riccati equation (cold) and keeps ``vec(K)`` as memory, later
    steps apply it, so a run costs one Riccati solve. With ``linearize = "state"``
    every step re-solves (warm-started), the state-dependent Riccati law with
    constant weights; the memory is then ``vec(P)``.
    """
    n = system.n
    names = tuple(f"u{i + 1}" for i in range(n))
    if system.cfg.lqr.linearize == "target":
        syms = _symbols(system, 2 * n, 4 * n * n)
        u, tau, _pvec, K, ok = _riccati_law(system, syms, syms[2], warm=False)
        kvec = ca.vertcat(ca.vec(K), ca.DM.zeros(4 * n * n - 2 * n * n))
        first, law1 = _step_function("lqrq_first", syms, system, tau, kvec, ok, u)
        syms2 = _symbols(system, 2 * n, 4 * n * n)
        x2, xstar2, _c2, _p2, mem2 = syms2
        K2 = ca.reshape(mem2[: 2 * n * n], n, 2 * n)
        u2 = -K2 @ (x2 - xstar2)
        tau2 = saturate(u2, system.tau_max, system.cfg.plant.saturate)
        rest, law2 = _step_function(
            "lqrq_rest", syms2, system, tau2, mem2, _all_finite(x2, u2), u2
        )
        return StepFunctions("lqr-q", first, rest, 2 * n, 4 * n * n, names, law1, law2)
    fns = []
    for warm in (False, True):
        syms = _symbols(system, 2 * n, 4 * n * n)
        u, tau, pvec, _K, ok = _riccati_law(system, syms, syms[2], warm)
        fns.append(
            _step_function("lqrq_step" + ("_warm" if warm else ""), syms, system, tau, pvec, ok, u)
        )
    (f1, l1), (f2, l2) = fns
    return StepFunctions("lqr-q", f1, f2, 2 * n, 4 * n * n, names, l1, l2)


def gflqr_steps(system: System, shape: TreeShape | None = None) -> StepFunctions:
    """GF-LQR: the fuzzy tree maps the errors to ``Q``; the Riccati equation is solved every step.

    ``ctrl`` is the tree's flat parameter vector (:meth:`TreeParams.to_vector`). The
    step's ``aux`` output is ``[bid_1..n, q_1..2n, u_1..n]`` (bids, Q weights and the
    unsaturated torque), the explanation of each control decision.
    """
    shape = shape or TreeShape()
    n = system.n
    fns = []
    for warm in (False, True):
        syms = _symbols(system, shape.n_params, 4 * n * n)
        x, xstar = syms[0], syms[1]
        e = xstar[:n] - x[:n]
        edot = xstar[n:] - x[n:]
        bids, _s, q = tree_outputs(shape, e, edot, syms[2])
        u, tau, pvec, _K, ok = _riccati_law(system, syms, q, warm)
        aux = ca.vertcat(bids, q, u)
        fns.append(
            _step_function(
                "gflqr_step" + ("_warm" if warm else ""), syms, system, tau, pvec, ok, aux
            )
        )
    names = (
        tuple(f"bid{i + 1}" for i in range(n))
        + tuple(f"q{i + 1}" for i in range(2 * n))
        + tuple(f"u{i + 1}" for i in range(n))
    )
    (f1, l1), (f2, l2) = fns
    return StepFunctions("gflqr", f1, f2, shape.n_params, 4 * n * n, names, l1, l2)
