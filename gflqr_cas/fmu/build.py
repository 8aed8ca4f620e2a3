"""Building FMUs: the law's CasADi code generation, compilation, the archive.

The controller FMU runs the same CasADi step Functions the toolkit simulates,
generated as C per export, under the project's generic FMI wrapper (``export/``:
``model.h``, ``instance.c``, ``fmi2Functions.c``, ``fmi3Functions.c``). The plant
FMU runs the toolkit's own RK4 step :attr:`System.rk4 <gflqr_cas.dynamics.System.rk4>`.
Both are compiled with the engine's flags (:data:`gflqr_cas.engine.CFLAGS`), so a
co-simulation reproduces :class:`~gflqr_cas.engine.Engine` rollouts.

Everything is built from the objects in memory: a trained controller's file is
serialised to text for ``resources/controller.json`` without a round trip through
the file system, and the saturation is :func:`gflqr_cas.controller.saturate`
itself, with the limits as an input instead of constants.
"""

from __future__ import annotations

import os
import re
import subprocess
import tempfile
import uuid
import zipfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import casadi as ca
import numpy as np

from ..controller import StepFunctions, gflqr_steps, saturate
from ..dynamics import System, build_system, rk4_expr
from ..engine import CFLAGS, find_compiler
from ..errors import ToolchainError
from ..files import atomic_write_text, atomic_writer, check_output_path
from ..loop import ClosedLoop
from ..paper import COMPARISON_CASE
from .layout import (
    FMU_CFLAGS,
    FmuError,
    Layout,
    controller_layout,
    deployment_settings,
    deployment_text,
    export_dir,
    fmi_headers_dir,
    num,
    plant_layout,
    platform_dir,
    render_build_description,
    render_config_h,
    render_model_description,
    render_tables_h,
    state_names,
)

if TYPE_CHECKING:
    from ..artifacts import TrainedController

#: The case the shipped reference trajectory shows: the paper's comparison case (degrees).
REFERENCE_START_DEG, REFERENCE_TARGET_DEG = COMPARISON_CASE

# --------------------------------------------------------------------------- generated C


def fmu_law(steps: StepFunctions, system: System) -> tuple[ca.Function, ca.Function]:
    """The law's step Functions as the controller FMU runs them.

    ``cl_first/cl_rest(x, xstar, ctrl, mem, tau_max) -> (tau, mem_next, ok, aux)``: the
    toolkit's step without the plant prediction ``x_next`` (the FMU's plant is
    elsewhere), with the saturation limits as an input. ``tau`` is the law's own
    unsaturated torque (``aux`` entries ``u1..un``) clipped by
    :func:`gflqr_cas.controller.saturate` itself (the one statement of the clip, here
    with symbolic limits), so with ``tau_max`` at the trained limits it is bit for bit
    the law's torque.

    Raises
    ------
    FmuError
        If the law does not expose its unsaturated torque as ``u1..un`` in ``aux``.
    """
    n = system.n
    try:
        iu = [steps.aux_names.index(f"u{i + 1}") for i in range(n)]
    except ValueError as exc:
        raise FmuError(
            f"law '{steps.name}' does not expose its unsaturated torque (aux u1..u{n}, has "
            f"{list(steps.aux_names)}); the FMU needs it to make tau_max a parameter"
        ) from exc
    nominal = ca.SX(ca.DM(system.dyn.nominal_params))
    enabled = bool(system.cfg.plant.saturate)
    out = []
    for f, name in ((steps.first, "cl_first"), (steps.rest, "cl_rest")):
        x = ca.SX.sym("x", 2 * n)
        xs = ca.SX.sym("xstar", 2 * n)
        c = ca.SX.sym("ctrl", steps.n_ctrl)
        mem = ca.SX.sym("mem", steps.n_mem)
        tmax = ca.SX.sym("tau_max", n)
        # The controller always uses the nominal model, so the plant input is nominal.
        _xn, _tau, mem_next, ok, aux = f.call([x, xs, c, nominal, mem])
        u = ca.vertcat(*[aux[i] for i in iu])
        tau = saturate(u, tmax, enabled)
        out.append(
            ca.Function(
                name,
                [x, xs, c, mem, tmax],
                [tau, mem_next, ok, aux],
                ["x", "xstar", "ctrl", "mem", "tau_max"],
                ["tau", "mem_next", "ok", "aux"],
            )
        )
    return out[0], out[1]


def plant_functions(system: System) -> tuple[ca.Function, ca.Function]:
    """``plant_rk4(x, tau, p)`` (:attr:`System.rk4` itself) and ``plant_rk4h(x, tau, p, h)``."""
    n = system.n
    rk4 = system.rk4
    fixed = ca.Function(
        "plant_rk4", rk4.sx_in(), rk4.call(rk4.sx_in()), rk4.name_in(), rk4.name_out()
    )
    x = ca.SX.sym("x", 2 * n)
    tau = ca.SX.sym("tau", n)
    p = ca.SX.sym("p", 2 * n)
    h = ca.SX.sym("h")
    free = ca.Function(
        "plant_rk4h",
        [x, tau, p, h],
        # rk4_expr takes dt as a number; a symbol gives the step of any length h.
        [rk4_expr(system.dyn.f, x, tau, p, h)],  # type: ignore[arg-type]
        ["x", "tau", "p", "h"],
        ["x_next"],
    )
    return fixed, free


def _generate(functions: Sequence[ca.Function], name: str, out_dir: Path) -> None:
    gen = ca.CodeGenerator(f"{name}.c", {"with_header": True, "with_export": False})
    for f in functions:
        gen.add(f)
    gen.generate(str(out_dir) + os.sep)


# --------------------------------------------------------------------------- building


def _identifier(path: Path, given: str | None) -> str:
    """The model identifier: ``given`` (checked) or the file name made a C identifier."""
    if given is not None:
        if not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", given):
            raise FmuError(f"model identifier '{given}' is not a C identifier")
        return given
    stem = re.sub(r"\W", "_", path.stem) or "GFLQR"
    return "_" + stem if stem[0].isdigit() else stem


def _check_version(fmi_version: int) -> int:
    if fmi_version not in (2, 3):
        raise FmuError(f"fmi_version must be 2 or 3, got {fmi_version!r}")
    return int(fmi_version)


def _compile(
    build: Path, sources: Sequence[str], library: Path, version: int, compiler: str | None
) -> None:
    cc = compiler or find_compiler()
    headers = fmi_headers_dir(version)
    cmd = [
        cc,
        *CFLAGS,
        *FMU_CFLAGS,
        # Relative paths in, no build paths out (__FILE__, any debug info).
        f"-ffile-prefix-map={build}=.",
        f"-ffile-prefix-map={headers}=fmi",
        "-I",
        "sources",
        "-I",
        str(headers),
        "-o",
        str(library.relative_to(build)),
        *[f"sources/{s}" for s in sources if s.endswith(".c")],
        "-lm",
    ]
    proc = subprocess.run(cmd, cwd=build, capture_output=True, text=True)
    if proc.returncode != 0:
        raise ToolchainError(f"compiling the FMU with {cc} failed:\n{proc.stderr.strip()[:3000]}")


def _zip(build: Path, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    # The archive appears complete or not at all, never through a link (gflqr_cas.files).
    with atomic_writer(path, "wb") as fh, zipfile.ZipFile(fh, "w", zipfile.ZIP_DEFLATED) as zf:
        for f in sorted(build.rglob("*")):
            if f.is_file():
                zf.write(f, f.relative_to(build).as_posix())


@dataclass(frozen=True)
class _Spec:
    """What one export puts in its archive."""

    kind: str
    version: int
    identifier: str
    layout: Layout
    defines: dict[str, int | float]
    tables: dict[str, Sequence[float]]
    generated: dict[str, Sequence[ca.Function]]
    model_c: str
    description: str
    resources: dict[str, str]
    deployment: dict[str, str] | None = None


def _build(spec: _Spec, system: System, path: Path, compiler: str | None) -> Path:
    src = export_dir()
    token = "{" + str(uuid.uuid4()) + "}"
    wrapper = f"fmi{spec.version}Functions.c"
    sources = [
        wrapper,
        "instance.c",
        spec.model_c,
        *[f"{g}.c" for g in spec.generated],
        "model.h",
        "instance.h",
        "config.h",
        "model_tables.h",
        *[f"{g}.h" for g in spec.generated],
    ]
    check_output_path(path)  # refuse an unwritable target before compiling anything
    with tempfile.TemporaryDirectory(prefix="gflqr-fmu-") as tmp:
        # The build tree is private scratch (a fresh temporary directory that is zipped and
        # removed); the only file a user sees is the archive, written atomically by _zip.
        build = Path(tmp)
        sdir = build / "sources"
        sdir.mkdir()
        for name in (wrapper, "instance.c", "instance.h", "model.h", spec.model_c):
            atomic_write_text(sdir / name, (src / name).read_text())
        for gname, fns in spec.generated.items():
            _generate(fns, gname, sdir)
        atomic_write_text(sdir / "config.h", render_config_h(spec.identifier, token, spec.defines))
        atomic_write_text(sdir / "model_tables.h", render_tables_h(spec.layout, spec.tables))
        if spec.version == 3:
            atomic_write_text(
                sdir / "buildDescription.xml",
                render_build_description(spec.identifier, spec.description, sources),
            )
        atomic_write_text(
            build / "modelDescription.xml",
            render_model_description(
                spec.layout,
                spec.version,
                model_name=spec.identifier,
                model_identifier=spec.identifier,
                token=token,
                description=spec.description,
                sources=sources,
                sim=system.cfg.sim,
                deployment=spec.deployment,
            ),
        )
        rdir = build / "resources"
        rdir.mkdir()
        for name, text in spec.resources.items():
            atomic_write_text(rdir / name, text)
        lib = build / "binaries" / platform_dir(spec.version) / f"{spec.identifier}.so"
        lib.parent.mkdir(parents=True)
        _compile(build, sources, lib, spec.version, compiler)
        _zip(build, path)
    return path


def _reference_case(system: System) -> tuple[np.ndarray, np.ndarray]:
    """The reference trajectory's case: the paper's angles, further joints at 0°."""
    n = system.n
    rest = [0.0] * (n - len(REFERENCE_START_DEG))
    x0 = np.r_[np.radians([*REFERENCE_START_DEG, *rest]), np.zeros(n)]
    xs = np.r_[np.radians([*REFERENCE_TARGET_DEG, *rest]), np.zeros(n)]
    return x0, xs


def reference_csv(steps: StepFunctions, ctrl: np.ndarray, system: System) -> str:
    """The engine's run of the reference case as CSV (``resources/reference.csv``).

    Row ``k`` is the communication point ``t_k = k dt``: the state there (the
    controller's inputs), the target, and the torque and ``aux`` outputs the
    controller reads out after ``doStep(t_k, dt)``, held over ``[t_k, t_k+1)``.
    The last row is the state where the run stopped; its outputs are ``nan``.
    The run is the sequential order's, without delay, whatever delay the settings
    state (the FMU has no delay line: a master's order makes one), under their stop rule.
    """
    n = system.n
    x0, xs = _reference_case(system)
    loop = ClosedLoop.from_steps(system, steps).with_sim(delay_steps=0)
    eng = loop.engine(threads=1)
    res = eng.run(
        x0[None], xs[None], np.asarray(ctrl, float)[None], system.dyn.nominal_params[None], n_traj=1
    ).run(0)
    assert res.states is not None and res.torques is not None
    aux = res.extras.get("aux", np.zeros((res.steps, len(steps.aux_names))))
    cols = [
        "time",
        *state_names(n),
        *[f"theta{i + 1}_ref" for i in range(n)],
        *[f"tau{i + 1}" for i in range(n)],
        *steps.aux_names,
    ]
    lines = [",".join(cols)]
    for k in range(res.steps + 1):
        outs = (
            (list(res.torques[k]) + list(aux[k]))
            if k < res.steps
            else [np.nan] * (n + len(steps.aux_names))
        )
        row = [k * system.cfg.sim.dt, *res.states[k], *xs[:n], *outs]
        lines.append(",".join(num(v) for v in row))
    return "\n".join(lines) + "\n"


def _open_loop_csv(system: System, seconds: float = 2.0) -> str:
    """A plant-only reference: the reference start driven by a fixed torque profile."""
    n = system.n
    dt = system.cfg.sim.dt
    x, _xs = _reference_case(system)
    p = system.dyn.nominal_params
    k_max = round(seconds / dt)
    cols = ["time", *state_names(n), *[f"tau{i + 1}" for i in range(n)]]
    lines = [",".join(cols)]
    for k in range(k_max + 1):
        tau = (
            0.2 * system.tau_max * np.sin(np.arange(1, n + 1) * k * dt)
            if k < k_max
            else (np.full(n, np.nan))
        )
        lines.append(",".join(num(v) for v in [k * dt, *x, *tau]))
        if k < k_max:
            x = np.asarray(system.rk4(x, tau, p)).ravel()
    return "\n".join(lines) + "\n"


def resolve_controller(
    controller: TrainedController | StepFunctions,
    system: System,
    ctrl: np.ndarray | None,
    ctrl_names: Sequence[str] | None,
) -> tuple[StepFunctions, np.ndarray, list[str], dict[str, str]]:
    """Step Functions, parameter values and names, and extra resources of a controller."""
    resources: dict[str, str] = {}
    if isinstance(controller, StepFunctions):
        if ctrl is None:
            raise FmuError(f"exporting step Functions '{controller.name}' needs their ctrl values")
        steps = controller
        names = (
            list(ctrl_names)
            if ctrl_names is not None
            else [f"ctrl[{i + 1}]" for i in range(steps.n_ctrl)]
        )
        values = np.asarray(ctrl, dtype=float).ravel()
    else:
        from ..artifacts import check_compatible, controller_json

        if ctrl is not None:
            raise FmuError(
                "ctrl is for step Functions: a trained controller has its own parameters"
            )
        check_compatible(controller, system, "the controller")
        steps = gflqr_steps(system, controller.shape)
        values = controller.vector
        names = (
            list(ctrl_names)
            if ctrl_names is not None
            else [f"tree.{n}" for n in controller.shape.param_names()]
        )
        # The controller file travels with the FMU, so validate-fmu can rebuild the law.
        resources["controller.json"] = controller_json(controller)
    if values.shape != (steps.n_ctrl,):
        raise FmuError(f"law '{steps.name}' takes {steps.n_ctrl} parameters, got {values.size}")
    if len(names) != steps.n_ctrl or len(set(names)) != len(names):
        raise FmuError(f"need {steps.n_ctrl} distinct parameter names, got {len(set(names))}")
    if not np.all(np.isfinite(values)):
        raise FmuError("controller parameters must be finite")
    return steps, values, names, resources


def export_fmu(
    controller: TrainedController | StepFunctions | None,
    system: System,
    path: str | Path,
    fmi_version: int = 2,
    plant: bool = False,
    *,
    ctrl: np.ndarray | None = None,
    ctrl_names: Sequence[str] | None = None,
    model_identifier: str | None = None,
    compiler: str | None = None,
) -> Path:
    """Export a controller (or, with ``plant=True``, the plant) as a co-simulation FMU.

    Parameters
    ----------
    controller:
        A trained GF-LQR controller (:class:`~gflqr_cas.artifacts.TrainedController`;
        its file is shipped as ``resources/controller.json``) or a law's
        :class:`~gflqr_cas.controller.StepFunctions` with ``ctrl``. With
        ``plant=True`` it only provides the reference trajectory (``None``: an
        open-loop one).
    system:
        The arm and settings (``dt`` is the controller's period and the plant's step).
    path:
        The ``.fmu`` file to write; its stem is the model identifier unless given.
    fmi_version:
        2 or 3.
    plant:
        Export the plant (torque in, state out, RK4 of ``system.rk4``) instead.
    ctrl, ctrl_names:
        The law's parameter values (required for step Functions) and their FMU names.
    model_identifier:
        C identifier and library name (default: from the file name).
    compiler:
        C compiler (default: :func:`gflqr_cas.engine.find_compiler`).

    Returns
    -------
    Path
        The written FMU.
    """
    out = Path(path)
    if plant:
        return export_plant_fmu(
            system,
            out,
            fmi_version,
            controller=controller,
            ctrl=ctrl,
            model_identifier=model_identifier,
            compiler=compiler,
        )
    version = _check_version(fmi_version)
    if controller is None:
        raise FmuError("exporting a controller FMU needs a controller")
    steps, values, names, resources = resolve_controller(controller, system, ctrl, ctrl_names)
    n = system.n
    first, rest = fmu_law(steps, system)
    saturating = bool(system.cfg.plant.saturate)
    layout = controller_layout(n, steps.aux_names, names, values, system.tau_max, saturating)
    defines: dict[str, int | float] = {
        "N_JOINTS": n,
        "N_CTRL": steps.n_ctrl,
        "N_MEM": steps.n_mem,
        "N_AUX": len(steps.aux_names),
        "SATURATE": int(saturating),
        "CONTROL_PERIOD": system.cfg.sim.dt,
        **layout.defines,
    }
    resources["reference.csv"] = reference_csv(steps, values, system)
    # A trained controller's own settings say what it was trained for; step Functions
    # are exported for the system's settings.
    sim = controller.config.sim if not isinstance(controller, StepFunctions) else system.cfg.sim
    trained = getattr(controller, "training", {}).get("delay_steps")
    deployment = deployment_settings(sim, trained)
    spec = _Spec(
        kind="controller",
        version=version,
        identifier=_identifier(out, model_identifier),
        layout=layout,
        defines=defines,
        tables={"CTRL_START": values.tolist(), "TAU_MAX_START": list(map(float, system.tau_max))},
        generated={"law": (first, rest)},
        model_c="controller_model.c",
        description=f"gflqr-cas {steps.name} controller: measured state and target in, "
        "saturated joint torque out, sampled and held every doStep "
        f"(period {system.cfg.sim.dt} s). " + deployment_text(deployment),
        resources=resources,
        deployment=deployment,
    )
    return _build(spec, system, out, compiler)


def export_plant_fmu(
    system: System,
    path: str | Path,
    fmi_version: int = 2,
    *,
    controller: TrainedController | StepFunctions | None = None,
    ctrl: np.ndarray | None = None,
    model_identifier: str | None = None,
    compiler: str | None = None,
) -> Path:
    """Export the plant: inputs ``tau_i``, outputs the state, RK4 with the toolkit's ``dt``.

    Parameters are the link scale factors (``mass_scale_i``, ``length_scale_i``) and the
    initial state (``theta_i_0``, ``dtheta_i_0``). The reference trajectory is the
    controller's reference case if one is given, else an open-loop torque profile.
    """
    out = Path(path)
    n = system.n
    version = _check_version(fmi_version)
    if controller is not None:
        steps, values, _names, _res = resolve_controller(controller, system, ctrl, None)
        csv = reference_csv(steps, values, system)
    else:
        csv = _open_loop_csv(system)
    layout = plant_layout(n)
    spec = _Spec(
        kind="plant",
        version=version,
        identifier=_identifier(out, model_identifier),
        layout=layout,
        defines={"N_JOINTS": n, "PLANT_DT": system.cfg.sim.dt, **layout.defines},
        tables={"P_START": list(system.dyn.nominal_params), "X0_START": [0.0] * (2 * n)},
        generated={"plant": plant_functions(system)},
        model_c="plant_model.c",
        description=f"gflqr-cas arm ({os.path.basename(system.arm.source)}): joint torques in, "
        f"joint state out, RK4 steps of {system.cfg.sim.dt} s",
        resources={"reference.csv": csv},
    )
    return _build(spec, system, out, compiler)


def export_controller_file(
    controller_file: str | Path,
    path: str | Path,
    fmi_version: int = 2,
    plant: bool = False,
) -> Path:
    """``gflqr-cas export-fmu``: load a controller file, build its arm, export.

    The arm and settings are the ones the controller was trained with (its file
    records them), so the FMU is exactly the trained law.
    """
    from ..artifacts import load_controller

    ctrl = load_controller(controller_file)
    system = build_system(ctrl.config)
    return export_fmu(ctrl, system, path, fmi_version=fmi_version, plant=plant)
