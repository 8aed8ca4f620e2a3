"""The controller FMU in libcosim, a co-simulation master nobody here wrote.

libcosim (the ``libcosimpy`` package, the optional extra ``gflqr-cas[masters]``) steps
every FMU in parallel from the values sampled at the start of the step, then passes
the outputs on. The plant therefore applies over ``[t_k, t_k+1)`` the torque the
controller output one step earlier (its start value, 0, over the first interval): a
one-sample computation delay, whatever the controller was trained for. That is the
toolkit master's ``jacobi`` order (:mod:`gflqr_cas.fmu.master`) and the toolkit's loop
under ``delay_steps = 1`` with zero initial torque (``docs/conventions.md §9``).

:func:`cosimulate_libcosim` runs one case: the plant FMU (``*_0`` initial states,
``mass_scale*``/``length_scale*``), the controller FMU (``theta*_ref`` targets), the
states wired plant -> controller and the torques controller -> plant, with the names of
:func:`gflqr_cas.fmu.layout.state_names` for any number of joints. libcosim has no
stop rule of its own: the toolkit's :class:`gflqr_cas.loop.Settler` (first touch or
hold, from the ``sim`` settings given) judges the states libcosim reports before each
step, and :func:`gflqr_cas.loop.finish` turns the torques the plant applied into ``J``,
the same quantity the engine returns. :func:`libcosim_cases` runs a list of cases and
the toolkit's ``jacobi`` master beside them; the two are meant to agree bit for bit.

libcosim 0.0.6 loads FMI 1 and 2 FMUs only; :func:`require_fmi2` says so in one line.
"""

from __future__ import annotations

import contextlib
import math
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from ..config import SimConfig
from ..errors import ToolchainError
from ..loop import Settler, Status
from .layout import FmuError, state_names
from .master import CoSimRun, cosimulate, run_cost
from .slave import FmuSlave

#: How to install what :func:`libcosimpy` imports.
INSTALL_HINT = "pip install 'gflqr-cas[masters]'"

#: The instance names this module gives the two FMUs in a libcosim execution.
CONTROLLER, PLANT = "controller", "plant"


def libcosimpy() -> SimpleNamespace:
    """The parts of ``libcosimpy`` this module uses (raises :class:`ToolchainError` if absent).

    Returns
    -------
    SimpleNamespace
        ``CosimExecution``, ``CosimLocalSlave``, ``CosimObserver``, ``CosimLogLevel``,
        ``log_output_level`` and ``last_error`` (libcosim's last error message).
    """
    try:
        from libcosimpy._internal import get_last_error_message
        from libcosimpy.CosimExecution import CosimExecution
        from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
        from libcosimpy.CosimObserver import CosimObserver
        from libcosimpy.CosimSlave import CosimLocalSlave
    except ImportError:
        raise ToolchainError(
            f"the libcosim master needs the libcosimpy package, which is not installed: "
            f"{INSTALL_HINT}"
        ) from None
    return SimpleNamespace(
        CosimExecution=CosimExecution,
        CosimLocalSlave=CosimLocalSlave,
        CosimObserver=CosimObserver,
        CosimLogLevel=CosimLogLevel,
        log_output_level=log_output_level,
        last_error=get_last_error_message,
    )


def fmi_version(path: str | Path) -> str:
    """The ``fmiVersion`` of an FMU's model description (``"2.0"``, ``"3.0"``, ...)."""
    import fmpy

    return str(fmpy.read_model_description(str(path), validate=False).fmiVersion)


def require_fmi2(path: str | Path) -> None:
    """Raise :class:`FmuError` unless ``path`` is an FMI 2 FMU (all libcosim 0.0.6 loads)."""
    version = fmi_version(path)
    if not version.startswith("2."):
        raise FmuError(
            f"libcosim loads FMI 2 FMUs only, and '{path}' is FMI {version}: "
            "export the controller with --fmi-version 2 for it"
        )


def _step_size_ns(dt: float) -> int:
    """The communication step in libcosim's unit, integer nanoseconds."""
    ns = round(dt * 1e9)
    if ns <= 0 or not math.isclose(ns, dt * 1e9, rel_tol=0.0, abs_tol=1e-3):
        raise FmuError(f"libcosim steps whole nanoseconds: dt = {dt} s is not one")
    return ns


def _start_values(path: str | Path, names: Sequence[str]) -> np.ndarray | None:
    """The start values of ``names`` in an FMU's model description (None if one is missing)."""
    import fmpy

    md = fmpy.read_model_description(str(path), validate=False)
    start = {v.name: v.start for v in md.modelVariables}
    if not all(start.get(n) is not None for n in names):
        return None
    return np.array([float(start[n]) for n in names])


#: libcosim's message for a refused step: ``Simulation error: <instance>: <what>``.
_STEP_ERROR = re.compile(r"Simulation error: (\S+): (.*)", re.S)


def _refused(message: str) -> str:
    """Which instance discarded a libcosim step (``CONTROLLER`` or ``PLANT``).

    libcosim reports an FMU's Discard as "Step not complete" and cannot go on after it.
    Anything else (an FMU's Error, e.g. a non-finite input, or libcosim's own failure)
    raises :class:`FmuError` with libcosim's message, as the toolkit master raises on
    an Error.
    """
    m = _STEP_ERROR.match(message.strip())
    if m and m[1] in (CONTROLLER, PLANT) and m[2].startswith("Step not complete"):
        return m[1]
    raise FmuError(f"libcosim: {message.strip() or 'a step failed without a message'}")


def cosimulate_libcosim(
    controller: str | Path,
    plant: str | Path,
    x0: np.ndarray,
    xstar: np.ndarray,
    sim: SimConfig,
    plant_params: np.ndarray | None = None,
    start: dict[str, float] | None = None,
    *,
    tau_max: np.ndarray | None = None,
    quiet: bool = True,
) -> CoSimRun:
    """One closed loop of a controller FMU and a plant FMU (FMI 2) in libcosim.

    libcosim steps both from the outputs sampled at ``t_k`` (parallel stepping, a
    one-sample delay of the torque; see the module text). Before each step the loop's
    stop rule (:class:`~gflqr_cas.loop.Settler` under ``sim``: ``settling``, ``hold_time``,
    ``tol``, ``t_max``) judges the state libcosim observed; ``J`` is
    :func:`~gflqr_cas.loop.finish` over the torque the plant applied in each step.
    ``sim.delay_steps`` and ``sim.initial_torque`` play no part: the master's order
    makes the delay.

    Parameters
    ----------
    controller, plant:
        The two ``.fmu`` files (a controller and a plant FMU of this toolkit).
    x0, xstar:
        Start and target state, ``2n`` entries (the target at rest).
    sim:
        The stop rule's settings and the step ``dt``.
    plant_params:
        The plant's scale factors, ``n`` masses then ``n`` lengths (default nominal).
    start:
        More start values for the controller (e.g. ``tau1_max``).
    tau_max:
        Torque limits for ``J`` (default: the controller's ``tau*_max``, as ``start``
        or its model description sets them; none there: ``J`` is NaN).
    quiet:
        Show only libcosim's fatal messages. While loading each FMU, FMI Library logs
        two "errors" that its independent ``time`` variable has no start value, which
        FMI 2 does not allow it to have (the lines go with that variable removed); a
        refused step still reaches the result through libcosim's last error.

    Returns
    -------
    CoSimRun
        Status, steps, the observed states ``x_0 .. x_k``, the applied torques and ``J``.
    """
    lc = libcosimpy()
    n = len(x0) // 2
    names_x = state_names(n)
    names_tau = [f"tau{i + 1}" for i in range(n)]
    xs = np.asarray(xstar, dtype=float)
    pp = np.ones(2 * n) if plant_params is None else np.asarray(plant_params, float)
    lc.log_output_level(lc.CosimLogLevel.FATAL if quiet else lc.CosimLogLevel.WARNING)
    ex = lc.CosimExecution.from_step_size(_step_size_ns(sim.dt))
    c = ex.add_local_slave(lc.CosimLocalSlave(str(controller), CONTROLLER))
    p = ex.add_local_slave(lc.CosimLocalSlave(str(plant), PLANT))
    cv = {d.name.decode(): d.reference for d in ex.slave_variables(c)}
    pv = {d.name.decode(): d.reference for d in ex.slave_variables(p)}
    _require(controller, cv, [*names_x, *names_tau, *(f"theta{i + 1}_ref" for i in range(n))])
    _require(plant, pv, [*names_x, *names_tau, *(f"{nm}_0" for nm in names_x)])

    plant_start = {f"{nm}_0": float(v) for nm, v in zip(names_x, x0, strict=True)}
    plant_start.update({f"mass_scale{i + 1}": float(pp[i]) for i in range(n)})
    plant_start.update({f"length_scale{i + 1}": float(pp[n + i]) for i in range(n)})
    ctrl_start = {f"theta{i + 1}_ref": float(xs[i]) for i in range(n)}
    ctrl_start.update(start or {})
    for slave, refs, values in ((p, pv, plant_start), (c, cv, ctrl_start)):
        for name, value in values.items():
            ex.real_initial_value(slave, refs[name], value)
    for name in names_x:
        ex.connect_real_variables(p, pv[name], c, cv[name])
    for name in names_tau:
        ex.connect_real_variables(c, cv[name], p, pv[name])
    obs = lc.CosimObserver.create_last_value()
    ex.add_observer(obs)
    p_x = [pv[nm] for nm in names_x]
    p_tau = [pv[nm] for nm in names_tau]

    c_tau = [cv[nm] for nm in names_tau]

    states = [np.asarray(x0, dtype=float).copy()]
    torques: list[np.ndarray] = []
    # What the plant is given over the next step: the controller's last output, its
    # start value before the first step.
    held = _start_values(controller, names_tau)
    settler = Settler(xs, sim)
    status = settler.observe(states[-1])
    while status is None:
        if not ex.step():
            if _refused(lc.last_error()) == CONTROLLER:
                status = Status.CARE_FAILED  # the law failed: its torque is not applied
                break
            # The plant refused a non-finite state: the toolkit master's NONFINITE step.
            torques.append(np.zeros(n) if held is None else held)
            states.append(np.full(2 * n, np.nan))
        else:
            states.append(np.array(obs.last_real_values(p, p_x), dtype=float))
            # The plant's torque input as observed after the step is the one it applied
            # over that step (the controller's output of the step before).
            torques.append(np.array(obs.last_real_values(p, p_tau), dtype=float))
            held = np.array(obs.last_real_values(c, c_tau), dtype=float)
        status = settler.observe(states[-1])
    limits = tau_max
    if limits is None:
        limit_names = [f"tau{i + 1}_max" for i in range(n)]
        given = [ctrl_start.get(nm) for nm in limit_names]
        limits = (
            np.array(given, float)
            if all(v is not None for v in given)
            else _start_values(controller, limit_names)
        )
    tq = np.array(torques) if torques else np.zeros((0, n))
    cost = run_cost(status, settler, torques, limits)
    return CoSimRun(status, len(torques), np.array(states), tq, cost)


def _require(path: str | Path, refs: dict[str, int], names: Sequence[str]) -> None:
    missing = [nm for nm in names if nm not in refs]
    if missing:
        raise FmuError(f"FMU '{path}' has no variable {', '.join(missing)} for the libcosim loop")


@dataclass
class LibcosimCases:
    """:func:`libcosim_cases`' result: libcosim's runs and the toolkit ``jacobi`` master's."""

    runs: list[CoSimRun]
    jacobi: list[CoSimRun]

    @property
    def settled(self) -> int:
        """Cases libcosim's runs settled, under the stop rule they ran with."""
        return sum(r.status == Status.SETTLED for r in self.runs)

    @property
    def mean_cost(self) -> float:
        """Mean ``J`` of libcosim's runs."""
        return float(np.mean([r.cost for r in self.runs])) if self.runs else float("nan")

    @property
    def mismatches(self) -> int:
        """Cases whose status or number of steps differ between libcosim and ``jacobi``."""
        return sum(
            a.status != b.status or a.steps != b.steps
            for a, b in zip(self.runs, self.jacobi, strict=True)
        )

    def max_deviation(self, what: str = "states") -> float:
        """Largest absolute difference of ``states`` or ``torques`` from the ``jacobi``
        master's, over the steps both ran (0.0: bit-identical)."""
        dev = 0.0
        for a, b in zip(self.runs, self.jacobi, strict=True):
            u, v = getattr(a, what), getattr(b, what)
            m = min(len(u), len(v))
            if m:
                dev = max(dev, float(np.max(np.abs(u[:m] - v[:m]))))
        return dev


def libcosim_cases(
    controller: str | Path,
    plant: str | Path,
    x0: np.ndarray,
    xstar: np.ndarray,
    sim: SimConfig,
    *,
    tau_max: np.ndarray | None = None,
) -> LibcosimCases:
    """Cases ``x0[i] -> xstar[i]`` in libcosim and in the toolkit's ``jacobi`` master.

    Both masters run the same two FMU files under the same stop rule (``sim``); see
    :func:`cosimulate_libcosim` and :func:`gflqr_cas.fmu.master.cosimulate`.
    """
    libcosimpy()
    require_fmi2(controller)
    require_fmi2(plant)
    runs = [
        cosimulate_libcosim(controller, plant, a, b, sim, tau_max=tau_max)
        for a, b in zip(x0, xstar, strict=True)
    ]
    with contextlib.ExitStack() as stack:
        c = stack.enter_context(FmuSlave(controller, CONTROLLER))
        p = stack.enter_context(FmuSlave(plant, PLANT))
        jacobi = [
            cosimulate(c, p, a, b, sim, order="jacobi", tau_max=tau_max)
            for a, b in zip(x0, xstar, strict=True)
        ]
    return LibcosimCases(runs, jacobi)
