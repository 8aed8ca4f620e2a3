"""The toolkit's co-simulation master: a controller FMU with a plant FMU (or ``system.rk4``).

Two orders (``export/README.md``, ``docs/conventions.md §9``):

``sequential`` (Gauss-Seidel)
    At ``t_k`` set the plant's state ``x_k`` on the controller, ``doStep(t_k, dt)`` the
    controller, read the torque ``tau_k``, set it on the plant and ``doStep(t_k, dt)``
    the plant. That is one step of the toolkit's closed loop: the engine exactly.
``jacobi`` (parallel)
    Both FMUs step from the outputs sampled at ``t_k``: the controller gets ``x_k``, the
    plant the torque the controller output *before* the step, ``tau_{k-1}`` (its start
    value 0 on the first interval). The plant applies each torque one sample late: a
    one-sample computation delay, what libcosim and ``fmucontainer`` without
    ``-sequential`` give.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from ..config import SimConfig
from ..dynamics import System
from ..loop import Settler, Status, finish
from .layout import FmuError, state_names
from .slave import FmuSlave

#: The orders :func:`cosimulate` knows.
MASTER_ORDERS = ("sequential", "jacobi")

MasterOrder = Literal["sequential", "jacobi"]


@dataclass
class CoSimRun:
    """One co-simulated case: how it ended, the state trajectory, the applied torques, ``J``.

    ``torques[k]`` is the torque the plant applied over ``[t_k, t_k+1)`` (with the
    ``jacobi`` order the controller computed it one sample earlier); ``cost`` is the
    case cost ``J`` (NaN when the torque limits are unknown).
    """

    status: Status
    steps: int
    states: np.ndarray
    torques: np.ndarray
    cost: float = float("nan")


def run_cost(
    status: Status, settler: Settler, torques: list[np.ndarray], tau_max: np.ndarray | None
) -> float:
    """``J`` of a co-simulated run: :func:`gflqr_cas.loop.finish` over the applied torques
    (NaN when the torque limits are unknown)."""
    if tau_max is None:
        return float("nan")
    applied = np.array(torques, dtype=float).reshape(len(torques), len(tau_max))
    return finish(status, settler, applied, tau_max).cost


def cosimulate(
    controller: FmuSlave,
    plant: FmuSlave | System,
    x0: np.ndarray,
    xstar: np.ndarray,
    sim: SimConfig,
    plant_params: np.ndarray | None = None,
    start: dict[str, float] | None = None,
    *,
    order: MasterOrder = "sequential",
    tau_max: np.ndarray | None = None,
) -> CoSimRun:
    """Run one closed loop: controller FMU with a plant FMU or the toolkit's ``system.rk4``.

    At each communication point the loop's stop rule (:class:`gflqr_cas.loop.Settler`,
    the one the engine states in C and the reference loop in Python: first touch or
    the hold rule of ``sim``) decides whether the run ends; else
    both FMUs step in ``order`` (see the module text). A discarded controller step ends
    the run as :attr:`Status.CARE_FAILED`, like a failed law in the engine; a plant that
    discards a step (its state became non-finite) as :attr:`Status.NONFINITE`.

    ``plant_params`` are the plant's scale factors (default nominal), ``start`` more
    values set on the controller during initialisation (its parameters, e.g.
    ``tau1_max`` or the law's ``ctrl`` entries), ``tau_max`` the limits for the cost
    (default: the controller's ``tau_i_max`` after initialisation, or ``system.tau_max``).
    Each call instantiates fresh instances and frees them at the end.
    """
    if order not in MASTER_ORDERS:
        raise FmuError(f"master order must be one of {MASTER_ORDERS}, got {order!r}")
    n = len(x0) // 2
    dt = sim.dt
    names_x = state_names(n)
    c_x = controller.refs(names_x)
    c_tau = controller.refs([f"tau{i + 1}" for i in range(n)])
    xbuf = FmuSlave.buffer(2 * n)
    taubuf = FmuSlave.buffer(n)  # the torque the plant applies in this step
    x = np.ctypeslib.as_array(xbuf)
    tau = np.ctypeslib.as_array(taubuf)
    xs = np.asarray(xstar, dtype=float)
    pp = np.ascontiguousarray(np.ones(2 * n) if plant_params is None else plant_params, float)
    fmu_plant = plant if isinstance(plant, FmuSlave) else None
    jacobi = order == "jacobi"
    # Freed in `finally` whatever happens, so no instance outlives a failed run.
    try:
        controller.instantiate()
        values = {f"theta{i + 1}_ref": float(xs[i]) for i in range(n)}
        values.update(start or {})
        setup(controller, values)
        limits = _limits(controller, n, plant, tau_max)
        # Jacobi: the torque held before the first step is the controller's start output.
        require_ok(controller, controller.get_buffer(c_tau, taubuf), "get the initial torque")
        if fmu_plant is not None:
            p_tau = fmu_plant.refs([f"tau{i + 1}" for i in range(n)])
            p_x = fmu_plant.refs(names_x)
            fmu_plant.instantiate()
            values = {f"{nm}_0": float(v) for nm, v in zip(names_x, x0, strict=True)}
            values.update({f"mass_scale{i + 1}": float(pp[i]) for i in range(n)})
            values.update({f"length_scale{i + 1}": float(pp[n + i]) for i in range(n)})
            setup(fmu_plant, values)
            require_ok(fmu_plant, fmu_plant.get_buffer(p_x, xbuf), "get the plant state")
        else:
            assert isinstance(plant, System)
            x[:] = x0
            # CasADi's buffer interface evaluates system.rk4 without per-call conversions
            # (about 1.5 us instead of 100 us); arguments are read from these arrays in place.
            rk4_buf, rk4 = plant.rk4.buffer()
            x_next = np.zeros(2 * n)
            for i, a in enumerate((x, tau, pp)):
                # The binding takes (i, memoryview) and derives the size; its stubs differ.
                rk4_buf.set_arg(i, memoryview(a))  # type: ignore[call-arg, arg-type]
            rk4_buf.set_res(0, memoryview(x_next))  # type: ignore[call-arg, arg-type]
        states = [x.copy()]
        torques: list[np.ndarray] = []
        nextbuf = FmuSlave.buffer(n)  # jacobi: the controller's new output, applied next step
        t = 0.0
        settler = Settler(xs, sim)
        status: Status | None = None
        while status is None:
            status = settler.observe(x)
            if status is not None:
                break
            require_ok(controller, controller.set_buffer(c_x, xbuf), "set the measured state")
            if jacobi and fmu_plant is not None:
                # Both inputs are set from the values sampled at t before either steps.
                require_ok(fmu_plant, fmu_plant.set_buffer(p_tau, taubuf), "set the torque")
            s = controller.do_step(t, dt)
            if s == 2:  # Discard: the law failed
                status = Status.CARE_FAILED
                break
            require_ok(controller, s, "controller doStep")
            out = nextbuf if jacobi else taubuf
            require_ok(controller, controller.get_buffer(c_tau, out), "get the torque")
            torques.append(tau.copy())
            if fmu_plant is not None:
                if not jacobi:
                    require_ok(fmu_plant, fmu_plant.set_buffer(p_tau, taubuf), "set the torque")
                s = fmu_plant.do_step(t, dt)
                if s == 2:  # the plant refuses a non-finite state: the engine's NONFINITE
                    x[:] = np.nan
                else:
                    require_ok(fmu_plant, s, "plant doStep")
                    require_ok(fmu_plant, fmu_plant.get_buffer(p_x, xbuf), "get the plant state")
            else:
                rk4()
                x[:] = x_next
            if jacobi:
                tau[:] = np.ctypeslib.as_array(nextbuf)
            states.append(x.copy())
            t += dt
    finally:
        controller.free_instance()
        if fmu_plant is not None:
            fmu_plant.free_instance()
    assert status is not None  # the loop only ends through the stop rule
    tq = np.array(torques) if torques else np.zeros((0, n))
    cost = run_cost(status, settler, torques, limits)
    return CoSimRun(status, len(torques), np.array(states), tq, cost)


def _limits(
    controller: FmuSlave, n: int, plant: FmuSlave | System, given: np.ndarray | None
) -> np.ndarray | None:
    """The torque limits for the cost: given, the controller's parameters, or the system's."""
    if given is not None:
        return np.asarray(given, float)
    names = [f"tau{i + 1}_max" for i in range(n)]
    if all(nm in controller.vr for nm in names):
        return controller.get(names)
    return np.asarray(plant.tau_max, float) if isinstance(plant, System) else None


def setup(slave: FmuSlave, values: dict[str, float]) -> None:
    """Initialise an instance: enter initialisation, set ``values``, exit (raises on refusal)."""
    require_ok(slave, slave.enter_initialization(0.0), "enter initialization")
    require_ok(slave, slave.set(values), "set start values")
    require_ok(slave, slave.exit_initialization(), "exit initialization")


def require_ok(slave: FmuSlave, status: int, what: str) -> None:
    """Raise :class:`FmuError` naming the FMU, the call and its message on a status > Warning."""
    if status > 1:
        raise FmuError(
            f"{slave.md.coSimulation.modelIdentifier}: {what} returned status {status}: "
            f"{slave.last_message()}"
        )
