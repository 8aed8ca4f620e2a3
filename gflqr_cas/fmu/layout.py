"""What an FMU looks like: its variables, ``modelDescription.xml`` and the generated headers.

Nothing here compiles or runs anything: :mod:`gflqr_cas.fmu.build` puts these
texts in an archive, :mod:`gflqr_cas.fmu.validate` reads them back.
"""

from __future__ import annotations

import datetime
import json
import os
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from string import Template
from typing import Any
from xml.sax.saxutils import escape, quoteattr

import numpy as np

from .. import __version__
from ..config import SimConfig
from ..engine import CFLAGS
from ..errors import GflqrError, ToolchainError

#: Flags added to the engine's for an FMU: only the FMI functions are exported
#: (the generated law's symbols stay private, so two FMUs in one process never
#: interpose each other's ``cl_first``).
FMU_CFLAGS = ("-fvisibility=hidden",)

_UNITS = {
    "s": '<BaseUnit s="1"/>',
    "rad": '<BaseUnit rad="1"/>',
    "rad/s": '<BaseUnit s="-1" rad="1"/>',
    "N.m": '<BaseUnit kg="1" m="2" s="-2"/>',
    "1": "",
}

_LOG_CATEGORIES = (
    (
        "logStatusError",
        "Refused calls (calling sequence, value references, arguments) and the error that ends "
        "a run: a non-finite input",
    ),
    ("logStatusDiscard", "Steps that were not taken: a failed control law, a non-finite state"),
    ("logInfo", "Other messages"),
)


class FmuError(GflqrError, ValueError):
    """An FMU that cannot be exported or checked as asked (the message names why)."""


# --------------------------------------------------------------------------- paths


def export_dir() -> Path:
    """The C side of the FMUs: ``$GFLQR_CAS_EXPORT_DIR`` or ``export/`` next to the package."""
    env = os.environ.get("GFLQR_CAS_EXPORT_DIR")
    # export/ ships inside the package (gflqr_cas/export is a symlink to it in git).
    root = Path(env) if env else Path(__file__).resolve().parent.parent / "export"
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


def state_names(n: int) -> list[str]:
    """``theta1..thetan, dtheta1..dthetan``: the state variables' names."""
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
    for i, name in enumerate(state_names(n)):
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
    names = state_names(n)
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


def num(v: float) -> str:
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
            typed.append(f'start="{num(v.start)}"')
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
    deployment: dict[str, str] | None = None,
) -> str:
    """``modelDescription.xml`` of an FMU (FMI 2 or 3), from ``export/templates``.

    ``deployment`` (controller FMUs) becomes a vendor annotation, one attribute each
    (see :func:`deployment_settings`).
    """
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
        stop_time=num(sim.t_max),
        step_size=num(sim.dt),
        variables=_render_variables(layout, version),
        structure=_render_structure(layout, version),
        annotations=_render_annotations(deployment, version),
    )


def deployment_settings(
    sim: SimConfig, delays: Sequence[int] | None = None
) -> dict[str, str]:
    """What a master must know to run a controller FMU as trained (``docs/conventions.md §9``).

    The settling rule and the delay come from the controller's settings (``[sim]``
    ``settling``, ``delay_steps``); settings written before those keys existed mean the
    paper's: first touch, no delay. A law trained without delay expects the sequential
    order (controller, then plant, over the same interval); one trained with a one-sample
    delay is what a parallel (Jacobi) master gives it. ``delays``, the controller file's
    ``training.delay_steps``, is the range a controller was trained for at once (e.g.
    ``[0, 1]``: either order); ``delaySteps`` then lists them, comma-separated.
    """
    settling = str(getattr(sim, "settling", "first"))
    delay = int(getattr(sim, "delay_steps", 0))
    trained = sorted({int(d) for d in delays}) if delays else [delay]
    if len(trained) > 1:
        order = "sequential or parallel" if 0 in trained and 1 in trained else "parallel"
    else:
        order = "sequential" if trained[0] == 0 else "parallel"
    return {
        "settling": settling,
        "delaySteps": ",".join(map(str, trained)),
        "masterOrder": order,
        "stepSize": num(sim.dt),
    }


def deployment_text(deployment: dict[str, str]) -> str:
    """One sentence for the ``description`` attribute (what the annotation says)."""
    rule = {"first": "first touch of the band", "hold": "entering the band for good"}.get(
        deployment["settling"], deployment["settling"]
    )
    delays = [int(d) for d in deployment["delaySteps"].split(",")]
    delay = delays[0]
    rule_text = f"settling = {deployment['settling']} ({rule})"
    if len(delays) > 1:
        either = (
            "either order works: sequential (controller, then plant) or parallel (Jacobi)"
            if 0 in delays and 1 in delays
            else "a parallel (Jacobi) master gives a one-sample delay"
        )
        listed = ", ".join(map(str, delays))
        return f"Trained for {rule_text}, delays {listed} samples at once: {either}."
    if delay == 0:
        how = (
            "co-simulate it sequentially: at each communication point set the measured state, "
            "step this FMU, then pass tau to the plant and step the plant over the same interval"
        )
    else:
        how = (
            f"it was trained for a {delay}-sample delay of the torque, which a parallel (Jacobi) "
            "master gives: both FMUs step from the same sampled outputs"
        )
    return f"Trained for {rule_text}, delay {delay} samples: {how}."


def _render_annotations(deployment: dict[str, str] | None, version: int) -> str:
    if not deployment:
        return ""
    attrs = " ".join(f"{k}={quoteattr(v)}" for k, v in deployment.items())
    if version == 2:
        return (
            "  <VendorAnnotations>\n"
            f'    <Tool name="gflqr-cas">\n      <Deployment {attrs}/>\n    </Tool>\n'
            "  </VendorAnnotations>"
        )
    return (
        "  <Annotations>\n"
        f'    <Annotation type="org.gflqr-cas.deployment">\n      <Deployment {attrs}/>\n'
        "    </Annotation>\n  </Annotations>"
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


def _c_array(name: str, ctype: str, values: Sequence[Any], size: str, fmt: Any = num) -> str:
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
        lines.append(f"#define {k} {num(v) if isinstance(v, float) else int(v)}")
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
