"""Checking an exported FMU: fmpy's validation, the archive, and co-simulations.

:func:`check_fmu` collects what is wrong (a :class:`FmuReport`); :func:`validate_fmu`
returns only the problems. fmpy's :func:`fmpy.validation.validate_fmu` checks the model
description against the FMI schema and rules; the rest is this project's: the
binary's dependencies, no build paths in the archive, the shipped reference
trajectory, and for a controller FMU the closed loop on the training cases against
the toolkit's engine, in the master order asked for.
"""

from __future__ import annotations

import contextlib
import re
import shutil
import subprocess
import tempfile
import time
import zipfile
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..controller import StepFunctions
from ..dynamics import System, build_system
from ..errors import ToolchainError
from ..loop import ClosedLoop, Status
from ..scenarios import case_arrays, training_cases
from . import libcosim
from .build import export_plant_fmu, resolve_controller
from .layout import FmuError, platform_dir, state_names
from .master import MASTER_ORDERS, CoSimRun, MasterOrder, cosimulate, require_ok, setup
from .slave import FmuSlave

#: The masters :func:`check_fmu` runs the closed loops in: the toolkit's two orders, and
#: libcosim (:mod:`gflqr_cas.fmu.libcosim`, parallel stepping, the optional extra).
CHECK_MASTERS = (*MASTER_ORDERS, "libcosim")

if TYPE_CHECKING:
    from ..artifacts import TrainedController

#: Largest state deviation (rad, rad/s) the checks accept against the engine.
STATE_TOLERANCE = 1e-9

_ALLOWED_LIBRARIES = ("linux-vdso.so", "linux-gate.so", "libc.so", "libm.so", "ld-linux")

#: A reference for a master order: ``(x0, xstar) -> result`` with per-case ``status``,
#: ``steps``, ``states`` and ``torques`` arrays, as :meth:`gflqr_cas.engine.Engine.run`
#: returns them.
ReferenceFn = Callable[[np.ndarray, np.ndarray], Any]


@dataclass
class FmuReport:
    """What :func:`check_fmu` found.

    ``max_state_deviation`` and ``max_torque_deviation`` are per comparison (e.g.
    ``"plant FMU vs engine"``), the largest absolute difference over all cases and
    steps; ``settling_mismatches`` counts cases whose status or number of steps
    differ; ``seconds`` are wall-clock times of each part. ``checked`` lists what
    was checked, in words; ``outcomes`` holds, per closed loop, each case's
    ``(status, steps, J)``; ``master`` is the master the closed loops ran in (one of
    :data:`CHECK_MASTERS`).
    """

    path: Path
    fmi_version: str
    kind: str
    problems: list[str] = field(default_factory=list)
    n_cases: int = 0
    master: str = "sequential"
    checked: list[str] = field(default_factory=list)
    outcomes: dict[str, list[tuple[Status, int, float]]] = field(default_factory=dict)
    max_state_deviation: dict[str, float] = field(default_factory=dict)
    max_torque_deviation: dict[str, float] = field(default_factory=dict)
    settling_mismatches: dict[str, int] = field(default_factory=dict)
    seconds: dict[str, float] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        """True when no problem was found."""
        return not self.problems

    def summary(self) -> dict[str, Any]:
        """Flat dict for the CLI (name = value lines or JSON)."""
        out: dict[str, Any] = {
            "fmu": str(self.path),
            "fmi_version": self.fmi_version,
            "kind": self.kind,
            "passed": self.ok,
            "checked": "; ".join(self.checked),
        }
        if self.kind == "plant":
            # A plant has no law to close a loop with: say so instead of "0 cases".
            out["closed-loop cases"] = "none (a plant FMU: driven open loop by reference.csv)"
        else:
            out["cases"] = self.n_cases  # closed-loop cases (jobs.fmu reads this key)
            out["master"] = self.master
        for k, runs in self.outcomes.items():
            settled = sum(r[0] == Status.SETTLED for r in runs)
            out[f"settled, {k}"] = f"{settled} of {len(runs)}"
        if self.master == "libcosim" and self.outcomes:
            runs = self.outcomes["libcosim"]
            out["mean J, libcosim"] = float(np.mean([r[2] for r in runs]))
        if self.master in ("jacobi", "libcosim") and self.outcomes:
            # The parallel order changes the loop (a one-sample delay): each case's outcome.
            name, runs = next(iter(self.outcomes.items()))
            for i, (status, steps, cost) in enumerate(runs):
                out[f"case {i}, {name}"] = (
                    f"{status.name.lower()} after {steps} steps, J = {cost:.6g}"
                )
        for k, v in self.max_state_deviation.items():
            out[f"max state deviation, {k}"] = v
        for k, v in self.max_torque_deviation.items():
            out[f"max torque deviation, {k}"] = v
        for k, v in self.settling_mismatches.items():
            out[f"settling mismatches, {k}"] = v
        for k, v in self.seconds.items():
            out[f"seconds, {k}"] = round(v, 3)
        for i, p in enumerate(self.problems):
            out[f"problem {i + 1}"] = p
        return out


def library_path(unzip: Path, md: Any) -> Path:
    """The binary of an extracted FMU for this platform."""
    version = 2 if md.fmiVersion == "2.0" else 3
    return unzip / "binaries" / platform_dir(version) / f"{md.coSimulation.modelIdentifier}.so"


def library_dependencies(library: Path) -> list[str]:
    """The shared libraries ``ldd`` lists for ``library`` (names only)."""
    ldd = shutil.which("ldd")
    if not ldd:
        raise ToolchainError("ldd not found: cannot list the FMU binary's dependencies")
    proc = subprocess.run([ldd, str(library)], capture_output=True, text=True)
    if proc.returncode != 0:
        raise ToolchainError(f"ldd {library} failed: {proc.stderr.strip()}")
    return [line.split()[0] for line in proc.stdout.splitlines() if line.strip()]


def _build_machine_paths() -> list[str]:
    """Directories of this machine a build could leak: temp, home, cwd, the sources, fmpy."""
    import fmpy

    paths = {
        tempfile.gettempdir(),
        str(Path.home()),
        str(Path.cwd()),
        str(Path(__file__).resolve().parents[2]),
        str(Path(fmpy.__file__).resolve().parent),
    }
    return sorted(p for p in paths if p not in ("/", ""))


#: The temporary build directory's name (``tempfile`` prefix of :func:`_build`).
_BUILD_DIR = re.compile(rb"/[^\s\"'<>]*gflqr-fmu-[^\s\"'<>/]*")


def archive_paths(path: Path) -> list[str]:
    """Problems: archive members that contain an absolute build-machine path.

    What the build made (``modelDescription.xml``, ``sources/``, ``binaries/``) must
    not name any directory of this machine; ``resources/`` holds the user's own data
    (a controller file may record the URDF path it was trained with), so there only
    the temporary build directory counts.
    """
    problems = []
    needles = [p.encode() for p in _build_machine_paths()]
    with zipfile.ZipFile(path) as zf:
        for info in zf.infolist():
            data = zf.read(info)
            found = [m.decode(errors="replace") for m in _BUILD_DIR.findall(data)]
            if not info.filename.startswith("resources/"):
                found += [n.decode() for n in needles if n in data]
            problems += [f"{info.filename} contains the absolute path '{p}'" for p in found]
    return problems


def read_reference(text: str) -> tuple[list[str], np.ndarray]:
    """The columns and rows of a ``reference.csv``."""
    lines = text.strip().splitlines()
    cols = lines[0].split(",")
    data = np.array([[float(v) for v in line.split(",")] for line in lines[1:]])
    return cols, data


def _compare(name: str, runs: Sequence[CoSimRun], ref: Any, report: FmuReport, tol: float) -> None:
    """Compare co-simulated runs with a reference batch result (the engine's, by default)."""
    dx = dtau = 0.0
    mismatches = 0
    for i, run in enumerate(runs):
        n_ref = int(ref.steps[i])
        if run.steps != n_ref or int(run.status) != int(ref.status[i]):
            mismatches += 1
            if mismatches <= 3:
                report.problems.append(
                    f"{name}: case {i} ended {run.status.name} after {run.steps} steps, the engine "
                    f"{Status(int(ref.status[i])).name} after {n_ref}"
                )
        m = min(run.steps, n_ref)
        xs_ref = ref.states[i, : m + 1]
        if m + 1 <= len(run.states):
            dx = max(dx, float(np.nanmax(np.abs(run.states[: m + 1] - xs_ref))))
        if m:
            dtau = max(dtau, float(np.max(np.abs(run.torques[:m] - ref.torques[i, :m]))))
    report.max_state_deviation[name] = dx
    report.max_torque_deviation[name] = dtau
    report.settling_mismatches[name] = mismatches
    if dx > tol:
        report.problems.append(f"{name}: largest state deviation {dx:.3g} exceeds {tol:g}")


@contextlib.contextmanager
def _timer(report: FmuReport, name: str) -> Iterator[None]:
    t0 = time.perf_counter()
    try:
        yield
    finally:
        report.seconds[name] = report.seconds.get(name, 0.0) + time.perf_counter() - t0


def check_fmu(
    path: str | Path,
    system: System | None = None,
    controller: TrainedController | StepFunctions | None = None,
    *,
    ctrl: np.ndarray | None = None,
    cases: Sequence[int] | None = None,
    plant_fmu: str | Path | None = None,
    tol: float = STATE_TOLERANCE,
    master: str = "sequential",
    reference: ReferenceFn | None = None,
) -> FmuReport:
    """Check an exported FMU and say what is wrong with it.

    Always: fmpy's :func:`fmpy.validate_fmu`, the binary's dependencies (``ldd``:
    only libc, libm and the loader), no absolute build paths in the archive, and a
    co-simulation of the shipped ``resources/reference.csv`` case. For a
    controller FMU whose law is known (``controller``, ``steps`` + ``ctrl``, or the
    ``resources/controller.json`` it ships), also the closed loop on the training
    cases (all 88 unless ``cases`` picks some) against :class:`~gflqr_cas.engine.Engine`
    rollouts, twice: with a plant FMU (``plant_fmu``, or one exported on the fly)
    and with the toolkit's own ``system.rk4``. A case passes with the same status
    and number of steps and states within ``tol``.

    ``master="jacobi"`` runs the closed loops in the parallel order (a one-sample
    delay of the torque, :mod:`gflqr_cas.fmu.master`): the engine of the paper's loop
    is then no reference, so each case's outcome is reported (:attr:`FmuReport.outcomes`)
    and compared only with what ``reference(x0, xstar)`` returns, when given (the
    toolkit's engine with a one-sample delay is meant to be that callable).

    ``master="libcosim"`` runs the closed loop with a plant FMU in libcosim instead
    (:mod:`gflqr_cas.fmu.libcosim`: FMI 2 only, the ``libcosimpy`` package, extra
    ``masters``): parallel stepping, so the toolkit's ``jacobi`` master must give the
    same bits (a case passes with the same status, steps, states and torques, deviation
    0.0) and the engine under ``delay_steps = 1`` the same outcomes, states within
    ``tol``; the stop rule is the controller's own ``[sim]`` one.

    Parameters
    ----------
    path:
        The ``.fmu`` file.
    system:
        The arm and settings; default: built from the shipped controller file's settings.
    controller, ctrl:
        The law the FMU was exported from (as for :func:`export_fmu`).
    cases:
        Indices into :func:`gflqr_cas.scenarios.training_cases` (default: all).
    plant_fmu:
        A plant FMU to co-simulate with (default: exported on the fly, same FMI version).
    tol:
        Largest accepted state deviation (rad, rad/s).
    master:
        ``"sequential"`` (default), ``"jacobi"`` or ``"libcosim"``.
    reference:
        The reference of the closed loops (default: the engine; ``sequential`` only).
    """
    import fmpy
    from fmpy.validation import validate_fmu as fmpy_validate

    p = Path(path)
    if not p.is_file():
        raise FmuError(f"FMU '{p}' does not exist")
    if master not in CHECK_MASTERS:
        raise FmuError(f"master must be one of {CHECK_MASTERS}, got {master!r}")
    if master == "libcosim":
        # What libcosim cannot run is said before anything slow.
        libcosim.libcosimpy()
        libcosim.require_fmi2(p)
    report = FmuReport(p, "?", "?", master=master)
    report.checked.append("fmpy's validate_fmu")
    with _timer(report, "fmpy.validate_fmu"):
        report.problems += [f"fmpy: {m}" for m in fmpy_validate(str(p))]
    md = fmpy.read_model_description(str(p), validate=False)
    report.fmi_version = md.fmiVersion
    names = {v.name for v in md.modelVariables}
    report.kind = "plant" if "mass_scale1" in names else "controller"
    report.problems += archive_paths(p)
    with tempfile.TemporaryDirectory(prefix="gflqr-fmu-check-") as tmp:
        unzip = Path(fmpy.extract(str(p), tmp))
        lib = library_path(unzip, md)
        if not lib.is_file():
            report.problems.append(f"no binary for this platform: {lib.relative_to(unzip)}")
            return report
        deps = library_dependencies(lib)
        bad = [d for d in deps if not any(Path(d).name.startswith(a) for a in _ALLOWED_LIBRARIES)]
        if bad:
            report.problems.append(f"the binary depends on more than libc/libm: {bad}")
        report.checked += ["the binary's libraries (ldd)", "no build paths in the archive"]
        resources = unzip / "resources"
        shipped = resources / "controller.json"
        if controller is None and shipped.is_file() and report.kind == "controller":
            from ..artifacts import load_controller

            controller = load_controller(shipped)
        if system is None:
            if isinstance(controller, StepFunctions):
                raise FmuError("checking an FMU exported from step Functions needs their system")
            system = build_system(controller.config if controller is not None else None)
        _check_reference(unzip, resources / "reference.csv", report, system, tol)
        if report.kind == "controller" and controller is not None and master == "libcosim":
            _check_libcosim(p, report, system, controller, ctrl, cases, plant_fmu, tol)
        elif report.kind == "controller" and controller is not None:
            _check_closed_loop(
                unzip, report, system, controller, ctrl, cases, plant_fmu, tol, reference
            )
        elif report.kind == "controller":
            report.checked.append("no closed loop: the FMU ships no controller.json")
    return report


def _check_reference(unzip: Path, csv: Path, report: FmuReport, system: System, tol: float) -> None:
    """Co-simulate the shipped reference case and compare with its CSV."""
    if not csv.is_file():
        report.problems.append("resources/reference.csv is missing")
        return
    cols, data = read_reference(csv.read_text())
    n = system.n
    sx = [cols.index(c) for c in state_names(n)]
    st = [cols.index(f"tau{i + 1}") for i in range(n)]
    sim = system.cfg.sim
    how = "closed loop with system.rk4" if report.kind == "controller" else "open loop"
    report.checked.append(f"resources/reference.csv ({how}, {len(data) - 1} steps)")
    with _timer(report, "reference.csv"), FmuSlave(unzip) as slave:
        if report.kind == "controller":
            sr = [cols.index(f"theta{i + 1}_ref") for i in range(n)]
            xs = np.r_[data[0, sr], np.zeros(n)]
            run = cosimulate(slave, system, data[0, sx], xs, sim)
            got_x, got_tau = run.states, run.torques
        else:
            # Drive the plant with the reference torques (open loop).
            slave.instantiate()
            setup(
                slave,
                {f"{nm}_0": float(v) for nm, v in zip(state_names(n), data[0, sx], strict=True)},
            )
            xs_list = [slave.get(state_names(n))]
            for k in range(len(data) - 1):
                require_ok(
                    slave,
                    slave.set({f"tau{i + 1}": float(data[k, st[i]]) for i in range(n)}),
                    "set tau",
                )
                require_ok(slave, slave.do_step(k * sim.dt, sim.dt), "doStep")
                xs_list.append(slave.get(state_names(n)))
            slave.free_instance()
            got_x, got_tau = np.array(xs_list), data[:-1, st]
    m = min(len(got_x), len(data))
    if len(got_x) != len(data):
        report.problems.append(
            f"reference.csv: the co-simulation ran {len(got_x) - 1} steps, "
            f"the reference {len(data) - 1}"
        )
    dx = float(np.max(np.abs(got_x[:m] - data[:m, sx])))
    k = min(len(got_tau), len(data) - 1)
    dtau = float(np.max(np.abs(got_tau[:k] - data[:k, st]))) if k else 0.0
    report.max_state_deviation["reference.csv"] = dx
    report.max_torque_deviation["reference.csv"] = dtau
    if dx > tol:
        report.problems.append(f"reference.csv: largest state deviation {dx:.3g} exceeds {tol:g}")


def _picked_cases(system: System, cases: Sequence[int] | None) -> list[Any]:
    """The arm's training cases (its own joint count), or those of the given indices."""
    all_cases = training_cases(system.cfg.cases, n_joints=system.n)
    return [all_cases[i] for i in (range(len(all_cases)) if cases is None else cases)]


def _check_closed_loop(
    unzip: Path,
    report: FmuReport,
    system: System,
    controller: TrainedController | StepFunctions,
    ctrl: np.ndarray | None,
    cases: Sequence[int] | None,
    plant_fmu: str | Path | None,
    tol: float,
    reference: ReferenceFn | None,
) -> None:
    picked = _picked_cases(system, cases)
    x0, xs = case_arrays(picked)
    report.n_cases = len(picked)
    sim = system.cfg.sim
    order: MasterOrder = "jacobi" if report.master == "jacobi" else "sequential"
    if reference is None:
        # The FMU computes the torque at doStep and has no delay line of its own: the
        # order makes the delay, none sequentially, one sample in parallel.
        delay = int(order == "jacobi")
        reference = _engine_reference(system, controller, ctrl, delay)
        against = "engine" if delay == 0 else f"engine with delay_steps = {delay}"
    else:
        against = "reference"
    ref = None
    if reference is not None:
        with _timer(report, against):
            ref = reference(x0, xs)
    version = 2 if report.fmi_version == "2.0" else 3
    # The sequential comparisons keep their historical names ("plant FMU vs engine").
    suffix = f" vs {against}" if order == "sequential" else f", jacobi vs {against}"
    if ref is None:
        suffix = ", jacobi"
    report.checked.append(
        f"{len(picked)} closed-loop cases ({order}) with a plant FMU and with system.rk4"
        + (f", against the {against}" if ref is not None else ", outcomes only")
    )
    with contextlib.ExitStack() as stack:
        if plant_fmu is None:
            tmp = stack.enter_context(tempfile.TemporaryDirectory(prefix="gflqr-plant-"))
            with _timer(report, "export plant FMU"):
                plant_fmu = export_plant_fmu(system, Path(tmp) / "Plant.fmu", version)
        ctrl_slave = stack.enter_context(FmuSlave(unzip, "controller"))
        plant_slave = stack.enter_context(FmuSlave(plant_fmu, "plant"))
        plants: tuple[tuple[str, FmuSlave | System], ...] = (
            ("plant FMU", plant_slave),
            ("system.rk4", system),
        )
        for label, plant in plants:
            name = label + suffix
            with _timer(report, name):
                runs = [
                    cosimulate(ctrl_slave, plant, x0[i], xs[i], sim, order=order)
                    for i in range(len(picked))
                ]
            report.outcomes[name] = [(r.status, r.steps, r.cost) for r in runs]
            if ref is not None:
                _compare(name, runs, ref, report, tol)


def _engine_reference(
    system: System,
    controller: TrainedController | StepFunctions,
    ctrl: np.ndarray | None,
    delay: int,
) -> ReferenceFn:
    """The engine's rollouts of the FMU's law under the system's ``[sim]`` settings, with
    ``delay`` samples of delay and zero torque before the first result (the start value
    of the FMU's ``tau*`` outputs, what a parallel master applies first;
    ``docs/conventions.md §9``)."""
    steps, values, _names, _res = resolve_controller(controller, system, ctrl, None)
    sim = replace(system.cfg.sim, delay_steps=delay, initial_torque=())
    loop = ClosedLoop.from_steps(system, steps, sim)

    def engine_run(x0: np.ndarray, xs: np.ndarray) -> Any:
        return loop.engine().run(x0, xs, values, system.dyn.nominal_params, n_traj=len(x0))

    return engine_run


def _check_libcosim(
    path: Path,
    report: FmuReport,
    system: System,
    controller: TrainedController | StepFunctions,
    ctrl: np.ndarray | None,
    cases: Sequence[int] | None,
    plant_fmu: str | Path | None,
    tol: float,
) -> None:
    """The closed loop in libcosim against the toolkit's jacobi master and the engine."""
    picked = _picked_cases(system, cases)
    x0, xs = case_arrays(picked)
    report.n_cases = len(picked)
    sim = system.cfg.sim
    with _timer(report, "engine with delay_steps = 1"):
        ref = _engine_reference(system, controller, ctrl, 1)(x0, xs)
    with contextlib.ExitStack() as stack:
        if plant_fmu is None:
            tmp = stack.enter_context(tempfile.TemporaryDirectory(prefix="gflqr-plant-"))
            with _timer(report, "export plant FMU"):
                plant_fmu = export_plant_fmu(system, Path(tmp) / "Plant.fmu", 2)
        with _timer(report, "libcosim and the toolkit's jacobi master"):
            got = libcosim.libcosim_cases(path, plant_fmu, x0, xs, sim)
    rule = f"settling = {sim.settling}" + (
        f", hold_time {sim.hold_time:g} s" if sim.settling == "hold" else ""
    )
    report.checked.append(
        f"{len(picked)} closed-loop cases in libcosim (parallel stepping, {rule}) with a "
        "plant FMU, against the toolkit's jacobi master and the engine with delay_steps = 1"
    )
    report.outcomes["libcosim"] = [(r.status, r.steps, r.cost) for r in got.runs]
    name = "libcosim vs toolkit jacobi"
    dx, dtau = got.max_deviation("states"), got.max_deviation("torques")
    report.max_state_deviation[name] = dx
    report.max_torque_deviation[name] = dtau
    report.settling_mismatches[name] = got.mismatches
    # The same two binaries in the same order: any difference at all is a fault.
    if dx != 0.0 or dtau != 0.0 or got.mismatches:
        report.problems.append(
            f"{name}: {got.mismatches} cases end differently, largest state deviation "
            f"{dx:.3g}, torque deviation {dtau:.3g} (expected bit-identical runs)"
        )
    _compare("libcosim vs engine with delay_steps = 1", got.runs, ref, report, tol)


def validate_fmu(
    path: str | Path,
    system: System | None = None,
    controller: TrainedController | StepFunctions | None = None,
    **kwargs: Any,
) -> list[str]:
    """The problems :func:`check_fmu` finds (an empty list: the FMU passes)."""
    return check_fmu(path, system, controller, **kwargs).problems
