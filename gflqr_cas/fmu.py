"""FMU export of a trained controller (and of the plant), FMI 2.0 and 3.0 co-simulation.

The controller FMU runs the same CasADi step Functions the toolkit simulates,
generated as C per export, under our own generic FMI wrapper (``export/``:
``model.h``, ``instance.c``, ``fmi2Functions.c``, ``fmi3Functions.c``). The plant
FMU runs the toolkit's own RK4 step :attr:`System.rk4 <gflqr_cas.dynamics.System.rk4>`.
Both are compiled with the engine's flags (:data:`gflqr_cas.engine.CFLAGS`), so an
FMU co-simulation reproduces :class:`~gflqr_cas.engine.Engine` rollouts.

Sequencing (see ``export/README.md``): at ``t_k`` the master sets the controller's
measured state from the plant's outputs, calls ``doStep(t_k, dt)`` on the
controller, reads the torque (computed from the inputs at ``t_k``, held until the
next ``doStep``), sets it on the plant and calls ``doStep(t_k, dt)`` on the plant:
controller first, then plant (Gauss-Seidel). That is one step of the toolkit's
closed loop. A Jacobi master (both FMUs stepped from the same old values) adds one
sample of delay to the torque.

Public functions
----------------
:func:`export_fmu`, :func:`export_plant_fmu`, :func:`export_controller_file`
    Build an FMU.
:func:`check_fmu` (a :class:`FmuReport`), :func:`validate_fmu` (problems only)
    fmpy's validation, ldd, build paths, and closed-loop co-simulations against
    the engine and the shipped reference trajectory.
:class:`FmuSlave`, :func:`cosimulate`
    The co-simulation master used by the checks (fmpy's low-level API).
"""

from __future__ import annotations

import contextlib
import ctypes
import datetime
import json
import os
import re
import shutil
import subprocess
import tempfile
import threading
import time
import uuid
import zipfile
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from string import Template
from typing import TYPE_CHECKING, Any
from xml.sax.saxutils import escape, quoteattr

import casadi as ca
import numpy as np

from . import __version__
from .config import SimConfig
from .controller import StepFunctions, gflqr_steps
from .dynamics import System, build_system, rk4_expr
from .engine import CFLAGS, find_compiler
from .errors import GflqrError, ToolchainError
from .loop import ClosedLoop, Status
from .paper import COMPARISON_CASE
from .scenarios import case_arrays, training_cases

if TYPE_CHECKING:
    from .artifacts import TrainedController

#: Flags added to the engine's for an FMU: only the FMI functions are exported
#: (the generated law's symbols stay private, so two FMUs in one process never
#: interpose each other's ``cl_first``).
FMU_CFLAGS = ("-fvisibility=hidden",)

#: The case the shipped reference trajectory shows: the paper's comparison case (degrees).
REFERENCE_START_DEG, REFERENCE_TARGET_DEG = COMPARISON_CASE

#: Largest state deviation (rad, rad/s) the checks accept against the engine.
STATE_TOLERANCE = 1e-9

_ALLOWED_LIBRARIES = ("linux-vdso.so", "linux-gate.so", "libc.so", "libm.so", "ld-linux")

_UNITS = {
    "s": '<BaseUnit s="1"/>',
    "rad": '<BaseUnit rad="1"/>',
    "rad/s": '<BaseUnit s="-1" rad="1"/>',
    "N.m": '<BaseUnit kg="1" m="2" s="-2"/>',
    "1": "",
}

_LOG_CATEGORIES = (
    ("logStatusError", "Refused calls: calling sequence, value references, arguments"),
    ("logStatusDiscard", "Steps that were not taken: non-finite inputs, a failed control law"),
    ("logInfo", "Other messages"),
)


class FmuError(GflqrError, ValueError):
    """An FMU that cannot be exported or checked as asked (the message names why)."""


# --------------------------------------------------------------------------- paths


def export_dir() -> Path:
    """The C side of the FMUs: ``$GFLQR_CAS_EXPORT_DIR`` or ``export/`` next to the package."""
    env = os.environ.get("GFLQR_CAS_EXPORT_DIR")
    # export/ ships inside the package (gflqr_cas/export is a symlink to it in git).
    root = Path(env) if env else Path(__file__).resolve().parent / "export"
    if not (root / "model.h").is_file():
        raise FmuError(
            f"the FMU sources are not at '{root}' (export/model.h missing); set "
            "GFLQR_CAS_EXPORT_DIR to the project's export/ directory"
        )
    return root


def fmi_headers_dir(version: int) -> Path:
    """fmpy's copy of the FMI headers (``fmpy/c-code``), used at build time only."""
    import fmpy

    d = Path(fmpy.__file__).resolve().parent / "c-code"
    header = d / f"fmi{version}Functions.h"
    if not header.is_file():
        raise ToolchainError(f"fmpy has no {header.name} in '{d}'; reinstall fmpy")
    return d


def platform_dir(version: int) -> str:
    """``binaries/`` sub-directory here: ``linux64`` (FMI 2), ``x86_64-linux`` (FMI 3)."""
    import fmpy

    return str(fmpy.platform if version == 2 else fmpy.platform_tuple)


# --------------------------------------------------------------------------- variables


@dataclass(frozen=True)
class Variable:
    """One scalar FMU variable (``Real`` in FMI 2, ``Float64`` in FMI 3).

    ``depends`` lists the value references an output depends on directly (``()``:
    none, no direct feedthrough); ``initial_depends`` does the same for an output
    that is an initial unknown (``initial="calculated"``).
    """

    name: str
    vr: int
    causality: str
    variability: str
    unit: str
    description: str
    start: float | None = None
    initial: str | None = None
    depends: tuple[int, ...] | None = None
    initial_depends: tuple[int, ...] | None = None


@dataclass(frozen=True)
class Layout:
    """The variables of one FMU and the C ``#define`` s that place them."""

    variables: tuple[Variable, ...]
    defines: dict[str, int]

    def vr(self, name: str) -> int:
        """Value reference of a variable, by name."""
        for v in self.variables:
            if v.name == name:
                return v.vr
        raise KeyError(name)


def _state_names(n: int) -> list[str]:
    return [f"theta{i + 1}" for i in range(n)] + [f"dtheta{i + 1}" for i in range(n)]


def _state_unit(i: int, n: int) -> str:
    return "rad" if i < n else "rad/s"


def controller_layout(
    n: int,
    aux_names: Sequence[str],
    ctrl_names: Sequence[str],
    ctrl_values: np.ndarray,
    tau_max: np.ndarray,
    saturate: bool,
) -> Layout:
    """Variables of the controller FMU (value references are positions, time is 0)."""
    vs: list[Variable] = [Variable("time", 0, "independent", "continuous", "s", "Simulation time")]
    d: dict[str, int] = {"VR_TIME": 0}

    def add(**kw: Any) -> None:
        vs.append(Variable(vr=len(vs), **kw))

    d["VR_X"] = len(vs)
    for i, name in enumerate(_state_names(n)):
        what = "angle" if i < n else "velocity"
        add(
            name=name,
            causality="input",
            variability="continuous",
            unit=_state_unit(i, n),
            description=f"Measured {what} of joint {i % n + 1}, sampled at doStep",
            start=0.0,
        )
    d["VR_REF"] = len(vs)
    for i in range(n):
        add(
            name=f"theta{i + 1}_ref",
            causality="input",
            variability="continuous",
            unit="rad",
            description=f"Target angle of joint {i + 1} (the target is at rest)",
            start=0.0,
        )
    d["VR_TAU"] = len(vs)
    for i in range(n):
        add(
            name=f"tau{i + 1}",
            causality="output",
            variability="discrete",
            unit="N.m",
            description=f"Torque of joint {i + 1}: computed at doStep from the inputs at the start "
            f"of the step, saturated to +-tau{i + 1}_max, held until the next doStep",
            start=0.0,
            initial="exact",
            depends=(),
        )
    d["VR_AUX"] = len(vs)
    for name in aux_names:
        unit, what = _aux_meaning(name)
        add(
            name=name,
            causality="output",
            variability="discrete",
            unit=unit,
            description=f"{what}, from the last doStep",
            start=0.0,
            initial="exact",
            depends=(),
        )
    d["VR_TAU_MAX"] = len(vs)
    if saturate:
        for i in range(n):
            add(
                name=f"tau{i + 1}_max",
                causality="parameter",
                variability="tunable",
                unit="N.m",
                description=f"Saturation limit of joint {i + 1}: tau{i + 1} is clipped to "
                f"+-tau{i + 1}_max (the value trained with by default)",
                start=float(tau_max[i]),
                initial="exact",
            )
    d["VR_CTRL"] = len(vs)
    for name, value in zip(ctrl_names, ctrl_values, strict=True):
        add(
            name=name,
            causality="parameter",
            variability="fixed",
            unit="1",
            description="Trained controller parameter",
            start=float(value),
            initial="exact",
        )
    d["VR_END"] = len(vs)
    return Layout(tuple(vs), d)


def _aux_meaning(name: str) -> tuple[str, str]:
    if re.fullmatch(r"u\d+", name):
        return "N.m", f"Unsaturated torque of joint {name[1:]}, -K (x - x*)"
    if re.fullmatch(r"bid\d+", name):
        return "1", f"Bid of joint {name[3:]} (fuzzy tree, layer 1)"
    if re.fullmatch(r"q\d+", name):
        return "1", f"LQR state weight Q[{name[1:]},{name[1:]}] (fuzzy tree, layer 2)"
    return "1", f"Law output {name}"


def plant_layout(n: int) -> Layout:
    """Variables of the plant FMU (value references are positions, time is 0)."""
    vs: list[Variable] = [Variable("time", 0, "independent", "continuous", "s", "Simulation time")]
    d: dict[str, int] = {"VR_TIME": 0}
    names = _state_names(n)
    x0_vr = 1 + n + 2 * n + 2 * n  # after torques, outputs and scale factors

    def add(**kw: Any) -> None:
        vs.append(Variable(vr=len(vs), **kw))

    d["VR_TAU"] = len(vs)
    for i in range(n):
        add(
            name=f"tau{i + 1}",
            causality="input",
            variability="continuous",
            unit="N.m",
            description=f"Torque of joint {i + 1}, held over the communication step",
            start=0.0,
        )
    d["VR_X"] = len(vs)
    for i, name in enumerate(names):
        what = "Angle" if i < n else "Velocity"
        add(
            name=name,
            causality="output",
            variability="continuous",
            unit=_state_unit(i, n),
            description=f"{what} of joint {i % n + 1}",
            initial="calculated",
            depends=(),
            initial_depends=(x0_vr + i,),
        )
    d["VR_P"] = len(vs)
    for kind, what in (("mass", "mass"), ("length", "length (and centre of mass, inertia)")):
        for i in range(n):
            add(
                name=f"{kind}_scale{i + 1}",
                causality="parameter",
                variability="fixed",
                unit="1",
                description=f"Scale factor of link {i + 1}'s {what}; 1 is the nominal arm",
                start=1.0,
                initial="exact",
            )
    d["VR_X0"] = len(vs)
    assert d["VR_X0"] == x0_vr
    for i, name in enumerate(names):
        add(
            name=f"{name}_0",
            causality="parameter",
            variability="fixed",
            unit=_state_unit(i, n),
            description=f"Initial value of {name}",
            start=0.0,
            initial="exact",
        )
    d["VR_END"] = len(vs)
    return Layout(tuple(vs), d)


# --------------------------------------------------------------------------- rendering


def _num(v: float) -> str:
    """Shortest text that reads back as the same double (XML and C)."""
    return repr(float(v))


def _render_variables(layout: Layout, version: int) -> str:
    lines: list[str] = []
    for v in layout.variables:
        attrs = [
            f"name={quoteattr(v.name)}",
            f'valueReference="{v.vr}"',
            f"description={quoteattr(v.description)}",
            f'causality="{v.causality}"',
            f'variability="{v.variability}"',
        ]
        if v.initial is not None:
            attrs.append(f'initial="{v.initial}"')
        typed = [f'unit="{v.unit}"']
        if v.start is not None:
            typed.append(f'start="{_num(v.start)}"')
        if version == 2:
            lines.append(f"    <!-- index {v.vr + 1} -->")
            lines.append(f"    <ScalarVariable {' '.join(attrs)}>")
            lines.append(f"      <Real {' '.join(typed)}/>")
            lines.append("    </ScalarVariable>")
        else:
            lines.append(f"    <Float64 {' '.join(attrs + typed)}/>")
    return "\n".join(lines)


def _render_structure(layout: Layout, version: int) -> str:
    outputs = [v for v in layout.variables if v.causality == "output"]
    initial = [v for v in outputs if v.initial in ("calculated", "approx")]
    lines: list[str] = []

    def deps(vrs: tuple[int, ...] | None) -> str:
        if vrs is None:
            return ""
        # FMI 2 names variables by their 1-based index, FMI 3 by value reference.
        refs = [r + 1 if version == 2 else r for r in vrs]
        return f' dependencies="{" ".join(str(r) for r in refs)}"'

    if version == 2:
        lines.append("    <Outputs>")
        lines += [f'      <Unknown index="{v.vr + 1}"{deps(v.depends)}/>' for v in outputs]
        lines.append("    </Outputs>")
        if initial:
            lines.append("    <InitialUnknowns>")
            lines += [
                f'      <Unknown index="{v.vr + 1}"{deps(v.initial_depends)}/>' for v in initial
            ]
            lines.append("    </InitialUnknowns>")
    else:
        lines += [f'    <Output valueReference="{v.vr}"{deps(v.depends)}/>' for v in outputs]
        lines += [
            f'    <InitialUnknown valueReference="{v.vr}"{deps(v.initial_depends)}/>'
            for v in initial
        ]
    return "\n".join(lines)


def _template(name: str) -> Template:
    return Template((export_dir() / "templates" / name).read_text())


def render_model_description(
    layout: Layout,
    version: int,
    *,
    model_name: str,
    model_identifier: str,
    token: str,
    description: str,
    sources: Sequence[str],
    sim: SimConfig,
) -> str:
    """``modelDescription.xml`` of an FMU (FMI 2 or 3), from ``export/templates``."""
    units = "\n".join(
        f'    <Unit name="{u}">{base}</Unit>' if base else f'    <Unit name="{u}"/>'
        for u, base in _UNITS.items()
    )
    cats = "\n".join(
        f"    <Category name={quoteattr(n)} description={quoteattr(d)}/>"
        for n, d in _LOG_CATEGORIES
    )
    files = "\n".join(f'      <File name="{s}"/>' for s in sources if s.endswith(".c"))
    return _template(f"modelDescription{version}.xml.in").substitute(
        model_name=escape(model_name, {'"': "&quot;"}),
        token=token,
        description=escape(description, {'"': "&quot;"}),
        version=__version__,
        generation_tool=f"gflqr-cas {__version__}",
        date=datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"),
        model_identifier=model_identifier,
        source_files=files,
        units=units,
        log_categories=cats,
        stop_time=_num(sim.t_max),
        step_size=_num(sim.dt),
        variables=_render_variables(layout, version),
        structure=_render_structure(layout, version),
    )


def render_build_description(
    model_identifier: str, description: str, sources: Sequence[str]
) -> str:
    """FMI 3 ``sources/buildDescription.xml``."""
    files = "\n".join(f'      <SourceFile name="{s}"/>' for s in sources if s.endswith(".c"))
    flags = " ".join(f for f in (*CFLAGS, *FMU_CFLAGS) if f not in ("-shared", "-fPIC"))
    return _template("buildDescription.xml.in").substitute(
        model_identifier=model_identifier,
        description=escape(description, {'"': "&quot;"}),
        compiler_options=flags,
        source_files=files,
    )


def _c_string(s: str) -> str:
    return json.dumps(s)  # a JSON string of ASCII text is a valid C string literal


def _c_array(name: str, ctype: str, values: Sequence[Any], size: str, fmt: Any = _num) -> str:
    body = ",\n  ".join(fmt(v) for v in values) if len(values) else "0"
    return f"static const {ctype} {name}[{size}] = {{\n  {body}\n}};\n"


def render_config_h(model_identifier: str, token: str, defines: dict[str, int | float]) -> str:
    """``config.h``: identity, sizes and value-reference layout (defines only)."""
    lines = [
        "/* Generated by gflqr-cas for one export: identity, sizes, value references. */",
        "#ifndef GFLQR_CONFIG_H",
        "#define GFLQR_CONFIG_H",
        f"#define MODEL_IDENTIFIER {_c_string(model_identifier)}",
        f"#define INSTANTIATION_TOKEN {_c_string(token)}",
    ]
    for k, v in defines.items():
        lines.append(f"#define {k} {_num(v) if isinstance(v, float) else int(v)}")
    lines.append("#endif")
    return "\n".join(lines) + "\n"


def render_tables_h(layout: Layout, arrays: dict[str, Sequence[float]]) -> str:
    """``model_tables.h``: variable names and start values (included by the model only)."""
    parts = [
        "/* Generated by gflqr-cas for one export: variable names and start values. */",
        "#ifndef GFLQR_MODEL_TABLES_H",
        "#define GFLQR_MODEL_TABLES_H",
        _c_array(
            "VAR_NAMES", "char *const", [v.name for v in layout.variables], "VR_END", fmt=_c_string
        ),
    ]
    for name, values in arrays.items():
        parts.append(_c_array(name, "double", list(values), str(max(len(values), 1))))
    parts.append("#endif")
    return "\n".join(parts) + "\n"


# --------------------------------------------------------------------------- generated C


def fmu_law(steps: StepFunctions, system: System) -> tuple[ca.Function, ca.Function]:
    """The law's step Functions as the controller FMU runs them.

    ``cl_first/cl_rest(x, xstar, ctrl, mem, tau_max) -> (tau, mem_next, ok, aux)``: the
    toolkit's step without the plant prediction ``x_next`` (the FMU's plant is
    elsewhere), with the saturation limits as an input. ``tau`` is the law's own
    unsaturated torque (``aux`` entries ``u1..un``) clipped exactly as
    :func:`gflqr_cas.controller.saturate` clips it, so with ``tau_max`` at the
    trained limits it is bit for bit the law's torque.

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
    saturate = system.cfg.plant.saturate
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
        tau = ca.fmin(ca.fmax(u, -tmax), tmax) if saturate else u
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
    tmp = path.with_name(path.name + ".tmp")
    with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as zf:
        for f in sorted(build.rglob("*")):
            if f.is_file():
                zf.write(f, f.relative_to(build).as_posix())
    os.replace(tmp, path)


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
    with tempfile.TemporaryDirectory(prefix="gflqr-fmu-") as tmp:
        build = Path(tmp)
        sdir = build / "sources"
        sdir.mkdir()
        for name in (wrapper, "instance.c", "instance.h", "model.h", spec.model_c):
            shutil.copyfile(src / name, sdir / name)
        for gname, fns in spec.generated.items():
            _generate(fns, gname, sdir)
        (sdir / "config.h").write_text(render_config_h(spec.identifier, token, spec.defines))
        (sdir / "model_tables.h").write_text(render_tables_h(spec.layout, spec.tables))
        if spec.version == 3:
            (sdir / "buildDescription.xml").write_text(
                render_build_description(spec.identifier, spec.description, sources)
            )
        (build / "modelDescription.xml").write_text(
            render_model_description(
                spec.layout,
                spec.version,
                model_name=spec.identifier,
                model_identifier=spec.identifier,
                token=token,
                description=spec.description,
                sources=sources,
                sim=system.cfg.sim,
            )
        )
        rdir = build / "resources"
        rdir.mkdir()
        for name, text in spec.resources.items():
            (rdir / name).write_text(text)
        lib = build / "binaries" / platform_dir(spec.version) / f"{spec.identifier}.so"
        lib.parent.mkdir(parents=True)
        _compile(build, sources, lib, spec.version, compiler)
        _zip(build, path)
    return path


def _reference_case(system: System) -> tuple[np.ndarray, np.ndarray]:
    n = system.n
    x0 = np.r_[np.radians(REFERENCE_START_DEG), np.zeros(n)]
    xs = np.r_[np.radians(REFERENCE_TARGET_DEG), np.zeros(n)]
    return x0, xs


def reference_csv(steps: StepFunctions, ctrl: np.ndarray, system: System) -> str:
    """The engine's run of the reference case as CSV (``resources/reference.csv``).

    Row ``k`` is the communication point ``t_k = k dt``: the state there (the
    controller's inputs), the target, and the torque and ``aux`` outputs the
    controller reads out after ``doStep(t_k, dt)``, held over ``[t_k, t_k+1)``.
    The last row is the state where the run stopped; its outputs are ``nan``.
    """
    n = system.n
    x0, xs = _reference_case(system)
    eng = ClosedLoop.from_steps(system, steps).engine(threads=1)
    res = eng.run(
        x0[None], xs[None], np.asarray(ctrl, float)[None], system.dyn.nominal_params[None], n_traj=1
    ).run(0)
    assert res.states is not None and res.torques is not None
    aux = res.extras.get("aux", np.zeros((res.steps, len(steps.aux_names))))
    cols = [
        "time",
        *_state_names(n),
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
        lines.append(",".join(_num(v) for v in row))
    return "\n".join(lines) + "\n"


def _open_loop_csv(system: System, seconds: float = 2.0) -> str:
    """A plant-only reference: the reference start driven by a fixed torque profile."""
    n = system.n
    dt = system.cfg.sim.dt
    x, _xs = _reference_case(system)
    p = system.dyn.nominal_params
    k_max = round(seconds / dt)
    cols = ["time", *_state_names(n), *[f"tau{i + 1}" for i in range(n)]]
    lines = [",".join(cols)]
    for k in range(k_max + 1):
        tau = (
            0.2 * system.tau_max * np.sin(np.arange(1, n + 1) * k * dt)
            if k < k_max
            else (np.full(n, np.nan))
        )
        lines.append(",".join(_num(v) for v in [k * dt, *x, *tau]))
        if k < k_max:
            x = np.asarray(system.rk4(x, tau, p)).ravel()
    return "\n".join(lines) + "\n"


def _resolve(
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
        from .artifacts import check_compatible, save_controller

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
        with tempfile.TemporaryDirectory() as tmp:
            resources["controller.json"] = save_controller(
                controller, Path(tmp) / "controller.json"
            ).read_text()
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
    steps, values, names, resources = _resolve(controller, system, ctrl, ctrl_names)
    n = system.n
    first, rest = fmu_law(steps, system)
    saturate = bool(system.cfg.plant.saturate)
    layout = controller_layout(n, steps.aux_names, names, values, system.tau_max, saturate)
    defines: dict[str, int | float] = {
        "N_JOINTS": n,
        "N_CTRL": steps.n_ctrl,
        "N_MEM": steps.n_mem,
        "N_AUX": len(steps.aux_names),
        "SATURATE": int(saturate),
        "CONTROL_PERIOD": system.cfg.sim.dt,
        **layout.defines,
    }
    resources["reference.csv"] = reference_csv(steps, values, system)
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
        f"saturated joint torque out, sampled and held every doStep (period {system.cfg.sim.dt} s)",
        resources=resources,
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
        steps, values, _names, _res = _resolve(controller, system, ctrl, None)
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
    from .artifacts import load_controller

    ctrl = load_controller(controller_file)
    system = build_system(ctrl.config)
    return export_fmu(ctrl, system, path, fmi_version=fmi_version, plant=plant)


# --------------------------------------------------------------------------- running


#: fmpy changes the working directory while it loads a library: one load at a time.
_LOAD_LOCK = threading.Lock()


class FmuSlave:
    """One co-simulation FMU loaded through fmpy's low-level API (FMI 2 or 3).

    The library is loaded once; :meth:`instantiate` / :meth:`free_instance` can be
    repeated. Value-reference arrays and value buffers are preallocated ctypes
    arrays, so the per-step calls do not allocate. Calls return the FMI status
    instead of raising, and every message the FMU logs is kept in :attr:`messages`.

    Parameters
    ----------
    path:
        An ``.fmu`` file (extracted to a temporary directory) or an extracted FMU.
    instance_name:
        The instance name passed to instantiate.
    """

    def __init__(self, path: str | Path, instance_name: str = "instance") -> None:
        import fmpy

        p = Path(path)
        self._tmp: str | None = None
        if p.is_dir():
            self.unzip_dir = p
        else:
            self._tmp = tempfile.mkdtemp(prefix="gflqr-fmu-run-")
            self.unzip_dir = Path(fmpy.extract(str(p), self._tmp))
        self.md = fmpy.read_model_description(str(self.unzip_dir))
        self.version = 2 if self.md.fmiVersion == "2.0" else 3
        self.vr = {v.name: int(v.valueReference) for v in self.md.modelVariables}
        self.messages: list[tuple[int, str, str]] = []
        ident = self.md.coSimulation.modelIdentifier
        kw = {
            "guid": self.md.guid,
            "modelIdentifier": ident,
            "unzipDirectory": str(self.unzip_dir),
            "instanceName": instance_name,
        }
        if self.version == 2:
            from fmpy import fmi2

            self._fmi: Any = fmi2
            with _LOAD_LOCK:
                self.fmu: Any = fmi2.FMU2Slave(**kw)
            cb = fmi2.fmi2CallbackFunctions()
            cb.logger = fmi2.fmi2CallbackLoggerTYPE(self._log2)
            cb.allocateMemory = fmi2.fmi2CallbackAllocateMemoryTYPE(fmpy.calloc)
            cb.freeMemory = fmi2.fmi2CallbackFreeMemoryTYPE(fmpy.free)
            self._callbacks = cb
        else:
            from fmpy import fmi3

            self._fmi = fmi3
            with _LOAD_LOCK:
                self.fmu = fmi3.FMU3Slave(**kw)
            self._log3_cb = fmi3.fmi3LogMessageCallback(self._log3)
        self._flags = [ctypes.c_bool() for _ in range(3)]
        self._last = ctypes.c_double()
        self._loaded = True

    # logging --------------------------------------------------------------

    def _log2(self, env: Any, name: bytes, status: int, category: bytes, message: bytes) -> None:
        # Messages are literal: the wrapper doubled every '%' for the printf-style logger.
        self.messages.append(
            (int(status), (category or b"").decode(), (message or b"").decode().replace("%%", "%"))
        )

    def _log3(self, env: Any, status: int, category: bytes, message: bytes) -> None:
        self.messages.append((int(status), (category or b"").decode(), (message or b"").decode()))

    # life cycle -----------------------------------------------------------

    def _status(self, call: Any, *args: Any) -> int:
        from fmpy.fmi1 import FMICallException

        try:
            return int(call(*args) or 0)
        except FMICallException as exc:
            return int(exc.status)

    def instantiate(self, logging_on: bool = True) -> None:
        """Create an instance (FMI 3: logging must be on for messages to arrive)."""
        name = self.fmu.instanceName.encode()
        token = self.md.guid.encode()
        if self.version == 2:
            self.fmu.callbacks = self._callbacks
            self.fmu.component = self.fmu.fmi2Instantiate(
                name,
                self._fmi.fmi2CoSimulation,
                token,
                (self.unzip_dir / "resources").as_uri().encode(),
                ctypes.byref(self._callbacks),
                self._fmi.fmi2False,
                self._fmi.fmi2True if logging_on else self._fmi.fmi2False,
            )
        else:
            self.fmu.component = self.fmu.fmi3InstantiateCoSimulation(
                name,
                token,
                (str(self.unzip_dir / "resources") + os.sep).encode(),
                False,
                logging_on,
                False,
                False,
                (ctypes.c_uint * 0)(),
                0,
                None,
                self._log3_cb,
                self._fmi.fmi3IntermediateUpdateCallback(),
            )
        if not self.fmu.component:
            raise FmuError(
                f"instantiating {self.md.coSimulation.modelIdentifier} failed: "
                f"{self.last_message()}"
            )

    def enter_initialization(self, start_time: float = 0.0) -> int:
        """setupExperiment (FMI 2) and enterInitializationMode; returns the status."""
        c = self.fmu.component
        if self.version == 2:
            s = self._status(self.fmu.fmi2SetupExperiment, c, 0, 0.0, start_time, 0, 0.0)
            return max(s, self._status(self.fmu.fmi2EnterInitializationMode, c))
        return self._status(
            self.fmu.fmi3EnterInitializationMode, c, False, 0.0, start_time, False, 0.0
        )

    def exit_initialization(self) -> int:
        """exitInitializationMode; returns the status."""
        name = "fmi2ExitInitializationMode" if self.version == 2 else "fmi3ExitInitializationMode"
        return self._status(getattr(self.fmu, name), self.fmu.component)

    def reset(self) -> int:
        """reset; returns the status."""
        return self._status(getattr(self.fmu, f"fmi{self.version}Reset"), self.fmu.component)

    def terminate(self) -> int:
        """terminate; returns the status."""
        return self._status(getattr(self.fmu, f"fmi{self.version}Terminate"), self.fmu.component)

    def free_instance(self) -> None:
        """Free the instance (the library stays loaded)."""
        if self.fmu.component:
            getattr(self.fmu, f"fmi{self.version}FreeInstance")(self.fmu.component)
            self.fmu.component = None

    def close(self) -> None:
        """Free the instance, unload the library, remove the extracted files."""
        if self._loaded:
            self.free_instance()
            self.fmu.freeLibrary()
            self._loaded = False
        if self._tmp:
            shutil.rmtree(self._tmp, ignore_errors=True)
            self._tmp = None

    def __enter__(self) -> FmuSlave:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # values ---------------------------------------------------------------

    def refs(self, names: Sequence[str]) -> Any:
        """A ctypes array of the value references of ``names``."""
        return (ctypes.c_uint * len(names))(*[self.vr[n] for n in names])

    @staticmethod
    def buffer(n: int) -> Any:
        """A ctypes array of ``n`` doubles (use ``np.ctypeslib.as_array`` for a numpy view)."""
        return (ctypes.c_double * n)()

    def set_buffer(self, refs: Any, values: Any) -> int:
        """Set the variables ``refs`` from the ctypes array ``values``; returns the status."""
        n = len(refs)
        if self.version == 2:
            return self._status(self.fmu.fmi2SetReal, self.fmu.component, refs, n, values)
        return self._status(self.fmu.fmi3SetFloat64, self.fmu.component, refs, n, values, n)

    def get_buffer(self, refs: Any, values: Any) -> int:
        """Read the variables ``refs`` into the ctypes array ``values``; returns the status."""
        n = len(refs)
        if self.version == 2:
            return self._status(self.fmu.fmi2GetReal, self.fmu.component, refs, n, values)
        return self._status(self.fmu.fmi3GetFloat64, self.fmu.component, refs, n, values, n)

    def set(self, values: dict[str, float]) -> int:
        """Set variables by name (convenient, allocates); returns the status."""
        names = list(values)
        buf = (ctypes.c_double * len(names))(*[float(values[k]) for k in names])
        return self.set_buffer(self.refs(names), buf)

    def get(self, names: Sequence[str]) -> np.ndarray:
        """Read variables by name (convenient, allocates); raises on a refused call."""
        buf = self.buffer(len(names))
        status = self.get_buffer(self.refs(names), buf)
        if status > 1:
            raise FmuError(f"get {list(names)} returned status {status}: {self.last_message()}")
        return np.array(buf[:])

    def do_step(self, t: float, h: float) -> int:
        """One communication step ``[t, t + h]``; returns the status."""
        c = self.fmu.component
        if self.version == 2:
            return self._status(self.fmu.fmi2DoStep, c, t, h, 1)
        f = self._flags
        return self._status(
            self.fmu.fmi3DoStep,
            c,
            t,
            h,
            True,
            ctypes.byref(f[0]),
            ctypes.byref(f[1]),
            ctypes.byref(f[2]),
            ctypes.byref(self._last),
        )

    def call(self, function: str, *args: Any) -> int:
        """Call an FMI function on the instance (``fmi2...``/``fmi3...``); returns the status."""
        return self._status(getattr(self.fmu, function), self.fmu.component, *args)

    def get_state(self) -> Any:
        """getFMUstate: a new FMU state (raises on a refused call)."""
        return self.fmu.getFMUstate() if self.version == 2 else self.fmu.getFMUState()

    def set_state(self, state: Any) -> None:
        """setFMUstate (raises on a refused call)."""
        if self.version == 2:
            self.fmu.setFMUstate(state)
        else:
            self.fmu.setFMUState(state)

    def free_state(self, state: Any) -> None:
        """freeFMUstate (raises on a refused call)."""
        if self.version == 2:
            self.fmu.freeFMUstate(state)
        else:
            self.fmu.freeFMUState(state)

    def serialize(self, state: Any) -> bytes:
        """serializeFMUstate: the state's bytes."""
        return bytes(self.fmu.serializeFMUState(state))

    def deserialize(self, data: bytes) -> Any:
        """deSerializeFMUstate: a new FMU state from bytes (raises on a refused call)."""
        return self.fmu.deserializeFMUState(data)

    def last_message(self) -> str:
        """The last logged message (empty if none)."""
        return self.messages[-1][2] if self.messages else ""


@dataclass
class CoSimRun:
    """One co-simulated case: how it ended, the state trajectory and the applied torques."""

    status: Status
    steps: int
    states: np.ndarray
    torques: np.ndarray


def cosimulate(
    controller: FmuSlave,
    plant: FmuSlave | System,
    x0: np.ndarray,
    xstar: np.ndarray,
    sim: SimConfig,
    plant_params: np.ndarray | None = None,
    start: dict[str, float] | None = None,
) -> CoSimRun:
    """Run one closed loop: controller FMU with a plant FMU or the toolkit's ``system.rk4``.

    The master loop is the toolkit's (:func:`gflqr_cas.rollout.simulate`): at each
    communication point it stops when the state is non-finite or within ``sim.tol``
    of the target, else it sets the measured state on the controller,
    ``doStep(t, dt)`` on the controller, reads the torque, sets it on the plant and
    steps the plant (controller first). A discarded controller step ends the run as
    :attr:`Status.CARE_FAILED`, like a failed law in the engine.

    ``plant_params`` are the plant's scale factors (default nominal), ``start`` more
    values set on the controller during initialisation (its parameters, e.g.
    ``tau1_max`` or the law's ``ctrl`` entries). Each call instantiates fresh
    instances and frees them at the end.
    """
    n = len(x0) // 2
    dt = sim.dt
    names_x = _state_names(n)
    c_x = controller.refs(names_x)
    c_tau = controller.refs([f"tau{i + 1}" for i in range(n)])
    xbuf = FmuSlave.buffer(2 * n)
    taubuf = FmuSlave.buffer(n)
    x = np.ctypeslib.as_array(xbuf)
    tau = np.ctypeslib.as_array(taubuf)
    xs = np.asarray(xstar, dtype=float)
    pp = np.ascontiguousarray(np.ones(2 * n) if plant_params is None else plant_params, float)
    fmu_plant = plant if isinstance(plant, FmuSlave) else None
    # Freed in `finally` whatever happens, so no instance outlives a failed run.
    try:
        controller.instantiate()
        values = {f"theta{i + 1}_ref": float(xs[i]) for i in range(n)}
        values.update(start or {})
        _setup(controller, values)
        if fmu_plant is not None:
            p_tau = fmu_plant.refs([f"tau{i + 1}" for i in range(n)])
            p_x = fmu_plant.refs(names_x)
            fmu_plant.instantiate()
            values = {f"{nm}_0": float(v) for nm, v in zip(names_x, x0, strict=True)}
            values.update({f"mass_scale{i + 1}": float(pp[i]) for i in range(n)})
            values.update({f"length_scale{i + 1}": float(pp[n + i]) for i in range(n)})
            _setup(fmu_plant, values)
            _ok(fmu_plant, fmu_plant.get_buffer(p_x, xbuf), "get the plant state")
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
        status = Status.TIMEOUT
        t = 0.0
        for k in range(sim.max_steps + 1):
            if not np.all(np.isfinite(x)):
                status = Status.NONFINITE
                break
            if np.max(np.abs(x - xs)) <= sim.tol:
                status = Status.SETTLED
                break
            if k == sim.max_steps:
                break
            _ok(controller, controller.set_buffer(c_x, xbuf), "set the measured state")
            s = controller.do_step(t, dt)
            if s == 2:  # Discard: the law failed (or a non-finite input)
                status = Status.CARE_FAILED
                break
            _ok(controller, s, "controller doStep")
            _ok(controller, controller.get_buffer(c_tau, taubuf), "get the torque")
            torques.append(tau.copy())
            if fmu_plant is not None:
                _ok(fmu_plant, fmu_plant.set_buffer(p_tau, taubuf), "set the torque")
                s = fmu_plant.do_step(t, dt)
                if s == 2:  # the plant refuses a non-finite state: the engine's NONFINITE
                    x[:] = np.nan
                else:
                    _ok(fmu_plant, s, "plant doStep")
                    _ok(fmu_plant, fmu_plant.get_buffer(p_x, xbuf), "get the plant state")
            else:
                rk4()
                x[:] = x_next
            states.append(x.copy())
            t += dt
    finally:
        controller.free_instance()
        if fmu_plant is not None:
            fmu_plant.free_instance()
    tq = np.array(torques) if torques else np.zeros((0, n))
    return CoSimRun(status, len(torques), np.array(states), tq)


def _setup(slave: FmuSlave, values: dict[str, float]) -> None:
    _ok(slave, slave.enter_initialization(0.0), "enter initialization")
    _ok(slave, slave.set(values), "set start values")
    _ok(slave, slave.exit_initialization(), "exit initialization")


def _ok(slave: FmuSlave, status: int, what: str) -> None:
    if status > 1:
        raise FmuError(
            f"{slave.md.coSimulation.modelIdentifier}: {what} returned status {status}: "
            f"{slave.last_message()}"
        )


# --------------------------------------------------------------------------- checking


@dataclass
class FmuReport:
    """What :func:`check_fmu` found.

    ``max_state_deviation`` and ``max_torque_deviation`` are per comparison (e.g.
    ``"plant FMU vs engine"``), the largest absolute difference over all cases and
    steps; ``settling_mismatches`` counts cases whose status or number of steps
    differ; ``seconds`` are wall-clock times of each part.
    """

    path: Path
    fmi_version: str
    kind: str
    problems: list[str] = field(default_factory=list)
    n_cases: int = 0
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
            "cases": self.n_cases,
        }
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


def _library(unzip: Path, md: Any) -> Path:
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
        str(Path(__file__).resolve().parent.parent),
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


def _read_reference(text: str) -> tuple[list[str], np.ndarray]:
    lines = text.strip().splitlines()
    cols = lines[0].split(",")
    data = np.array([[float(v) for v in line.split(",")] for line in lines[1:]])
    return cols, data


def _compare(name: str, runs: Sequence[CoSimRun], ref: Any, report: FmuReport, tol: float) -> None:
    """Compare co-simulated runs with an engine batch result."""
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
    """
    import fmpy
    from fmpy.validation import validate_fmu as fmpy_validate

    p = Path(path)
    if not p.is_file():
        raise FmuError(f"FMU '{p}' does not exist")
    report = FmuReport(p, "?", "?")
    with _timer(report, "fmpy.validate_fmu"):
        report.problems += [f"fmpy: {m}" for m in fmpy_validate(str(p))]
    md = fmpy.read_model_description(str(p), validate=False)
    report.fmi_version = md.fmiVersion
    names = {v.name for v in md.modelVariables}
    report.kind = "plant" if "mass_scale1" in names else "controller"
    report.problems += archive_paths(p)
    with tempfile.TemporaryDirectory(prefix="gflqr-fmu-check-") as tmp:
        unzip = Path(fmpy.extract(str(p), tmp))
        lib = _library(unzip, md)
        if not lib.is_file():
            report.problems.append(f"no binary for this platform: {lib.relative_to(unzip)}")
            return report
        deps = library_dependencies(lib)
        bad = [d for d in deps if not any(Path(d).name.startswith(a) for a in _ALLOWED_LIBRARIES)]
        if bad:
            report.problems.append(f"the binary depends on more than libc/libm: {bad}")
        resources = unzip / "resources"
        shipped = resources / "controller.json"
        if controller is None and shipped.is_file() and report.kind == "controller":
            from .artifacts import load_controller

            controller = load_controller(shipped)
        if system is None:
            if isinstance(controller, StepFunctions):
                raise FmuError("checking an FMU exported from step Functions needs their system")
            system = build_system(controller.config if controller is not None else None)
        _check_reference(unzip, resources / "reference.csv", report, system, tol)
        if report.kind == "controller" and controller is not None:
            _check_closed_loop(unzip, report, system, controller, ctrl, cases, plant_fmu, tol)
    return report


def _check_reference(unzip: Path, csv: Path, report: FmuReport, system: System, tol: float) -> None:
    """Co-simulate the shipped reference case and compare with its CSV."""
    if not csv.is_file():
        report.problems.append("resources/reference.csv is missing")
        return
    cols, data = _read_reference(csv.read_text())
    n = system.n
    sx = [cols.index(c) for c in _state_names(n)]
    st = [cols.index(f"tau{i + 1}") for i in range(n)]
    sim = system.cfg.sim
    with _timer(report, "reference.csv"), FmuSlave(unzip) as slave:
        if report.kind == "controller":
            sr = [cols.index(f"theta{i + 1}_ref") for i in range(n)]
            xs = np.r_[data[0, sr], np.zeros(n)]
            run = cosimulate(slave, system, data[0, sx], xs, sim)
            got_x, got_tau = run.states, run.torques
        else:
            # Drive the plant with the reference torques (open loop).
            slave.instantiate()
            _setup(
                slave,
                {f"{nm}_0": float(v) for nm, v in zip(_state_names(n), data[0, sx], strict=True)},
            )
            xs_list = [slave.get(_state_names(n))]
            for k in range(len(data) - 1):
                _ok(
                    slave,
                    slave.set({f"tau{i + 1}": float(data[k, st[i]]) for i in range(n)}),
                    "set tau",
                )
                _ok(slave, slave.do_step(k * sim.dt, sim.dt), "doStep")
                xs_list.append(slave.get(_state_names(n)))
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


def _check_closed_loop(
    unzip: Path,
    report: FmuReport,
    system: System,
    controller: TrainedController | StepFunctions,
    ctrl: np.ndarray | None,
    cases: Sequence[int] | None,
    plant_fmu: str | Path | None,
    tol: float,
) -> None:
    steps, values, _names, _res = _resolve(controller, system, ctrl, None)
    all_cases = training_cases(system.cfg.cases)
    picked = [all_cases[i] for i in (range(len(all_cases)) if cases is None else cases)]
    x0, xs = case_arrays(picked)
    report.n_cases = len(picked)
    sim = system.cfg.sim
    with _timer(report, "engine"):
        eng = ClosedLoop.from_steps(system, steps, sim).engine()
        ref = eng.run(x0, xs, values, system.dyn.nominal_params, n_traj=len(picked))
    version = 2 if report.fmi_version == "2.0" else 3
    with contextlib.ExitStack() as stack:
        if plant_fmu is None:
            tmp = stack.enter_context(tempfile.TemporaryDirectory(prefix="gflqr-plant-"))
            with _timer(report, "export plant FMU"):
                plant_fmu = export_plant_fmu(system, Path(tmp) / "Plant.fmu", version)
        ctrl_slave = stack.enter_context(FmuSlave(unzip, "controller"))
        plant_slave = stack.enter_context(FmuSlave(plant_fmu, "plant"))
        name = "plant FMU vs engine"
        with _timer(report, name):
            runs = [
                cosimulate(ctrl_slave, plant_slave, x0[i], xs[i], sim) for i in range(len(picked))
            ]
        _compare(name, runs, ref, report, tol)
        name = "system.rk4 vs engine"
        with _timer(report, name):
            runs = [cosimulate(ctrl_slave, system, x0[i], xs[i], sim) for i in range(len(picked))]
        _compare(name, runs, ref, report, tol)


def validate_fmu(
    path: str | Path,
    system: System | None = None,
    controller: TrainedController | StepFunctions | None = None,
    **kwargs: Any,
) -> list[str]:
    """The problems :func:`check_fmu` finds (an empty list: the FMU passes)."""
    return check_fmu(path, system, controller, **kwargs).problems
