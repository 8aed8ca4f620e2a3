"""What several jobs share: the model options, a controller with its arm, input and
output checks made before any long work starts, and the Dask connection."""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import ArtifactError, ConfigError

#: ``(URDF path or erd:<name>, gravity, torque limits)`` as a user gives them.
FloatSeq = Sequence[float]


def model_config(
    config_path: str | None = None,
    urdf: str | None = None,
    gravity: FloatSeq | None = None,
    tau_max: FloatSeq | None = None,
) -> Any:
    """The :class:`~gflqr_cas.config.Config` of the model options (file, then flags)."""
    from ..config import load_config

    cfg = load_config(config_path)
    plant = cfg.plant
    if urdf:
        plant = replace(plant, urdf=urdf)
    if gravity is not None:
        gx, gy, gz = (float(g) for g in gravity)
        plant = replace(plant, gravity=(gx, gy, gz))
    if tau_max is not None:
        plant = replace(plant, tau_max=tuple(float(t) for t in tau_max))
    return replace(cfg, plant=plant)


def build(cfg: Any) -> Any:
    """Build the arm of ``cfg``; say which option fixes a URDF without torque limits."""
    from ..dynamics import build_system
    from ..errors import ModelError

    try:
        return build_system(cfg)
    except ModelError as exc:
        # example-robot-data arms (e.g. erd:double_pendulum) ship effort="0": the
        # torque limits must then come from the command line.
        if cfg.plant.tau_max is None and "torque limits" in str(exc):
            raise ModelError(f"{exc} (on the command line: --tau-max t1,t2)") from exc
        raise


def controller_and_system(path: str | Path, cfg: Any | None = None) -> tuple[Any, Any]:
    """Load a controller and build the arm it was trained for (or ``cfg``'s, checked)."""
    from ..artifacts import check_compatible, load_controller

    ctrl = load_controller(path)
    system = build(cfg if cfg is not None else ctrl.config)
    check_compatible(ctrl, system, f"controller file '{path}'")
    return ctrl, system


def joint_count(
    config_path: str | None = None, urdf: str | None = None, controller: str | None = None
) -> int:
    """Joints of the arm the options name, read cheaply (URDF or controller file only).

    What the command line sizes ``--start``, ``--target``, ``--q`` and ``--tau-max``
    by. A model or file that cannot be read counts as the paper's 2 joints: the job
    itself then reports what is wrong with it.
    """
    from ..errors import GflqrError

    try:
        if controller is not None:
            from ..artifacts import load_controller

            return int(load_controller(controller).shape.n_joints)
        import pinocchio as pin

        from ..robot import _quiet_stderr, resolve_urdf

        cfg = model_config(config_path, urdf)
        _src, path = resolve_urdf(cfg.plant.urdf)
        # Only the count is wanted: the URDF's limits and joint types are the job's
        # to check (load_arm), with its own messages.
        with _quiet_stderr():
            return int(pin.buildModelFromUrdf(str(path)).njoints) - 1
    except (GflqrError, OSError, ValueError, RuntimeError):
        return 2


def check_angles(system: Any, degrees: FloatSeq, option: str) -> np.ndarray:
    """Joint angles (degrees) that are finite and within the URDF's position limits.

    A joint whose URDF limits are equal (``lower = upper``, as example-robot-data
    writes ``0 0`` for joints without limits) is taken as unlimited. Returns radians.
    """
    values = [float(v) for v in degrees]
    if len(values) != system.n:
        raise ConfigError(f"{option} must be {system.n} angles in degrees, got {len(values)}")
    for i, v in enumerate(values):
        if not math.isfinite(v):
            raise ConfigError(f"{option}: angle {i + 1} must be finite, got {v}")
    rad = np.radians(values)
    model = system.arm.model
    lo = np.asarray(model.lowerPositionLimit, dtype=float)
    hi = np.asarray(model.upperPositionLimit, dtype=float)
    for i, r in enumerate(rad):
        if lo[i] < hi[i] and not lo[i] - 1e-12 <= r <= hi[i] + 1e-12:
            raise ConfigError(
                f"{option}: angle {i + 1} = {values[i]:g} deg is outside joint "
                f"'{system.arm.joint_names[i]}' limits [{math.degrees(lo[i]):g}, "
                f"{math.degrees(hi[i]):g}] deg of the URDF"
            )
    return rad


#: Image formats matplotlib writes (checked before a job runs, not after).
FIGURE_FORMATS = ("png", "pdf", "svg", "svgz", "eps", "ps", "jpg", "jpeg", "tif", "tiff", "webp")


def figure_path(path: str | Path, option: str) -> Path:
    """The file a figure named ``path`` is written to, checked before any work.

    A name without a suffix gets ``.png`` (what matplotlib does, so the path printed is
    the file written); a suffix matplotlib cannot write is named as an error.
    """
    from ..files import check_output_path

    p = Path(path)
    if not p.suffix:
        if p.exists() or p.is_symlink():
            # Something is there already (a device, a folder, a file): the user named
            # it, so it is checked as named, never silently swapped for 'name.png'.
            check_output_path(p)
            raise ConfigError(f"{option}: '{p}' has no figure format suffix (e.g. .png)")
        p = p.with_name(p.name + ".png")
    fmt = p.suffix[1:].lower()
    if fmt not in FIGURE_FORMATS:
        raise ConfigError(
            f"{option}: unknown figure format '{p.suffix}' of '{p}'; "
            f"known: {', '.join(FIGURE_FORMATS)}"
        )
    return check_output_path(p)


def output_dir(path: str | Path, option: str, *, create: bool = True) -> Path:
    """A folder the job may write into: created if missing, refused if it is not one."""
    p = Path(path)
    if p.is_symlink() and not p.is_dir():
        raise ArtifactError(f"{option}: '{p}' is a broken symbolic link, not a folder")
    if p.exists() and not p.is_dir():
        raise ArtifactError(f"{option}: '{p}' exists and is not a folder")
    if not p.exists():
        if not create:
            raise ArtifactError(f"{option}: folder '{p}' does not exist")
        try:
            p.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise ArtifactError(f"{option}: cannot create folder '{p}': {exc.strerror}") from exc
    import os

    if not os.access(p, os.W_OK | os.X_OK):
        raise ArtifactError(f"{option}: folder '{p}' is not writable")
    return p


def input_dir(path: str | Path, option: str, marker: str | None = None, what: str = "") -> Path:
    """An existing folder to read (``--run``, ``--robustness``, ``--resume``)."""
    p = Path(path)
    if not p.is_dir():
        raise ArtifactError(f"{option}: folder '{p}' does not exist")
    if marker is not None and not (p / marker).is_file():
        raise ArtifactError(f"{option}: '{p}' is not {what} (no {marker})")
    return p


_DASK_ADDRESS = re.compile(
    r"^(?:(?:tcp|tls|ucx|ws|wss|inproc)://)?(?:\[[0-9a-fA-F:]+\]|[A-Za-z0-9_.\-]+)(?::(\d{1,5}))?$"
)


def check_dask_address(address: str) -> str:
    """Refuse a ``--dask`` address that is not ``[scheme://]host[:port]``."""
    m = _DASK_ADDRESS.match(address)
    if not m or (m.group(1) is not None and not 0 < int(m.group(1)) < 65536):
        raise ConfigError(
            f"--dask: malformed scheduler address '{address}'; expected e.g. tcp://HOST:8786"
        )
    return address


@contextmanager
def dask_pool(address: str | None) -> Iterator[Callable[..., Any] | None]:
    """A Dask ``map`` for ``address`` (or ``None`` for the local pool), closed on exit."""
    if not address:
        yield None
        return
    from ..distributed import dask_map

    check_dask_address(address)
    try:
        map_fn, client = dask_map(address)
    except (ValueError, TypeError) as exc:
        raise ConfigError(f"--dask: cannot use scheduler address '{address}': {exc}") from exc
    try:
        yield map_fn
    finally:
        client.close()
