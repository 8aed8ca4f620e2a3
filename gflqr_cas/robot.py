"""Robot models: URDF (or example-robot-data name) to a checked Pinocchio model.

This is the one module that reads URDF. It refuses, with one sentence naming the
problem, anything the toolkit cannot control: a missing file, broken XML, a model
with the wrong number of joints, or joints that are not single-axis revolute.
"""

from __future__ import annotations

import hashlib
import os
import sys
import tempfile
import xml.etree.ElementTree as ET
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path

import numpy as np
import pinocchio as pin

from .errors import ModelError

#: Pinocchio joint types accepted, with their fixed axis in the joint frame.
_AXES = {
    "JointModelRX": np.array([1.0, 0.0, 0.0]),
    "JointModelRY": np.array([0.0, 1.0, 0.0]),
    "JointModelRZ": np.array([0.0, 0.0, 1.0]),
}

#: The paper's arm: models/planar2dof.urdf, shipped inside the package as data (a symlink in git).
DEFAULT_URDF = Path(__file__).resolve().parent / "data" / "planar2dof.urdf"

#: The paper's arm extended by a third link: models/planar3dof.urdf (shipped the same way).
PLANAR3DOF_URDF = Path(__file__).resolve().parent / "data" / "planar3dof.urdf"

_ERD_PREFIX = "erd:"


@dataclass(frozen=True)
class Arm:
    """A serial arm of revolute joints, read from URDF, as the toolkit uses it.

    Attributes
    ----------
    model:
        The Pinocchio model (gravity set to ``gravity``).
    source:
        What the user named: a path or ``erd:<name>``.
    urdf_sha256:
        Hash of the URDF text, recorded in trained-controller files so that a
        controller is never silently used with another arm.
    joint_names, axes:
        Joint names and their unit rotation axes in the joint frames.
    tau_max:
        Torque limits (N m) per joint.
    gravity:
        Gravity vector in the base frame (zeros in space).
    """

    model: pin.Model
    source: str
    urdf_sha256: str
    joint_names: tuple[str, ...]
    axes: tuple[np.ndarray, ...]
    tau_max: np.ndarray
    gravity: np.ndarray

    @property
    def nq(self) -> int:
        """Number of joints (and of configuration coordinates)."""
        return int(self.model.nq)


def erd_urdf_path(name: str) -> Path:
    """Locate the URDF of an example-robot-data robot without importing its loaders.

    The PyPI wheel ships the robot descriptions as data under ``cmeel.prefix``. Most
    robots live in ``<name>_description/urdf/<name>.urdf``; others share a folder
    (the UR arms: ``ur_description/urdf/ur5_robot.urdf``), so a robot is also found by
    a unique file ``<name>.urdf`` or ``<name>_robot.urdf`` anywhere under ``robots/``.
    """
    try:
        files = metadata.files("example-robot-data") or []
    except metadata.PackageNotFoundError as exc:
        raise ModelError(
            "example-robot-data is not installed; install it or give a URDF path"
        ) from exc
    wanted = f"robots/{name}_description/urdf/{name}.urdf"
    for f in files:
        if str(f).endswith(wanted):
            return Path(str(f.locate()))
    others = sorted(
        str(f)
        for f in files
        if "/robots/" in str(f) and Path(str(f)).name in (f"{name}.urdf", f"{name}_robot.urdf")
    )
    if len(others) == 1:
        match = next(f for f in files if str(f) == others[0])
        return Path(str(match.locate()))
    raise ModelError(f"example-robot-data has no robot named '{name}' (looked for {wanted})")


@contextmanager
def _quiet_stderr() -> Iterator[None]:
    """Silence C-level stderr (urdfdom prints its own parse errors there)."""
    try:
        fd = sys.stderr.fileno()
    except (AttributeError, OSError, ValueError):
        yield
        return
    saved = os.dup(fd)
    with tempfile.TemporaryFile() as sink:
        os.dup2(sink.fileno(), fd)
        try:
            yield
        finally:
            os.dup2(saved, fd)
            os.close(saved)


def resolve_urdf(source: str | os.PathLike[str] | None) -> tuple[str, Path]:
    """Turn a user's model name into ``(source, path)``; ``None`` is the paper's arm."""
    if source is None:
        return str(DEFAULT_URDF), DEFAULT_URDF
    text = str(source)
    if text.startswith(_ERD_PREFIX):
        return text, erd_urdf_path(text[len(_ERD_PREFIX) :])
    return text, Path(text)


def load_arm(
    source: str | os.PathLike[str] | None = None,
    *,
    gravity: tuple[float, float, float] | np.ndarray | None = None,
    tau_max: tuple[float, ...] | np.ndarray | None = None,
    n_joints: int | None = 2,
) -> Arm:
    """Load and check an arm.

    Parameters
    ----------
    source:
        A URDF path, ``"erd:<name>"`` for an example-robot-data robot (e.g.
        ``erd:double_pendulum``), or ``None`` for ``models/planar2dof.urdf``.
    gravity:
        Gravity vector in the base frame, m/s². ``None`` means zero (space).
    tau_max:
        Torque limits overriding the URDF ``effort`` values.
    n_joints:
        Required number of joints (default 2, the paper's arm); ``None`` accepts any
        (what :func:`gflqr_cas.dynamics.build_system` asks for: the tree is sized
        from the arm).

    Raises
    ------
    ModelError
        With one sentence naming the problem.
    """
    src, path = resolve_urdf(source)
    if not path.is_file():
        raise ModelError(f"URDF file '{path}' does not exist")
    raw = path.read_bytes()
    try:
        root = ET.fromstring(raw)
    except ET.ParseError as exc:
        raise ModelError(f"URDF file '{path}' is not well-formed XML: {exc}") from exc
    if root.tag != "robot":
        raise ModelError(f"URDF file '{path}' has root <{root.tag}>, expected <robot>")
    try:
        with _quiet_stderr():
            model = pin.buildModelFromUrdf(str(path))
    except (ValueError, RuntimeError) as exc:
        raise ModelError(f"URDF file '{path}' is not a valid URDF model: {exc}") from exc

    names: list[str] = []
    axes: list[np.ndarray] = []
    for jid in range(1, model.njoints):
        joint = model.joints[jid]
        kind = joint.shortname()
        if kind in _AXES:
            axis = _AXES[kind]
        elif kind == "JointModelRevoluteUnaligned":
            axis = np.asarray(joint.extract().axis, dtype=float)
        else:
            raise ModelError(
                f"joint '{model.names[jid]}' in '{path}' is of type {kind}; only revolute "
                "joints with limits (URDF type 'revolute') are supported"
            )
        if model.parents[jid] != jid - 1:
            raise ModelError(
                f"joint '{model.names[jid]}' in '{path}' is not part of a serial chain"
            )
        names.append(str(model.names[jid]))
        axes.append(axis / np.linalg.norm(axis))
    if model.njoints <= 1:
        raise ModelError(f"URDF file '{path}' has no movable joints")
    if n_joints is not None and len(names) != n_joints:
        raise ModelError(
            f"URDF file '{path}' has {len(names)} movable joints; this controller needs {n_joints}"
        )

    limits = (
        np.asarray(model.effortLimit, dtype=float)
        if tau_max is None
        else np.asarray(tau_max, dtype=float)
    )
    if limits.shape != (len(names),):
        raise ModelError(f"torque limits {limits.tolist()} do not match {len(names)} joints")
    if not np.all(np.isfinite(limits)) or np.any(limits <= 0):
        raise ModelError(
            f"joint torque limits {limits.tolist()} of '{path}' must be positive: set the URDF "
            "<limit effort=...> or pass tau_max"
        )

    g = np.zeros(3) if gravity is None else np.asarray(gravity, dtype=float).reshape(3)
    model.gravity = pin.Motion(g, np.zeros(3))
    return Arm(
        model=model,
        source=src,
        urdf_sha256=hashlib.sha256(raw).hexdigest(),
        joint_names=tuple(names),
        axes=tuple(axes),
        tau_max=limits,
        gravity=g,
    )


def scaled_model(arm: Arm, mass_scale: np.ndarray, length_scale: np.ndarray) -> pin.Model:
    """A numeric Pinocchio model with link masses and lengths scaled (robustness draws).

    Link ``i`` (the body moved by joint ``i``) gets mass ``k_m m``, centre of mass
    ``k_l c`` and rotational inertia ``k_m k_l² I`` (a body scaled uniformly along its
    length keeps its shape); the placement of the joint it carries scales by ``k_l``.
    For the paper's arm this is exactly ``m_i' = k_m m_i``, ``l_i' = k_l l_i``,
    ``r_i = l_i'/2``, ``I_i = m_i' l_i'^2 / 3``. This numeric twin of the symbolic
    scaling in :mod:`gflqr_cas.dynamics` is what the tests compare against.
    """
    model = pin.Model(arm.model)
    n = arm.nq
    for i in range(n):
        jid = i + 1
        km, kl = float(mass_scale[i]), float(length_scale[i])
        inert = model.inertias[jid]
        model.inertias[jid] = pin.Inertia(
            km * inert.mass, kl * inert.lever, km * kl * kl * inert.inertia
        )
        if jid + 1 < model.njoints:
            placement = model.jointPlacements[jid + 1]
            model.jointPlacements[jid + 1] = pin.SE3(placement.rotation, kl * placement.translation)
    return model
