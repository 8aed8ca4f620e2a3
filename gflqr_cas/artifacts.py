"""Trained-controller files: JSON with a schema version, checked on load.

A file holds the tree shape, the chromosome and the decoded parameters, the model
it was trained for (URDF hash, torque limits, gravity) and the settings (docs/conventions.md
of the simulation and the LQR law, and the training cases when they are not the
paper's), plus free-form training metadata. Loading
checks all of it and says exactly what is wrong with a bad file.
"""

from __future__ import annotations

import dataclasses
import json
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .config import CasesConfig, Config, config_from_dict
from .dynamics import System
from .errors import ArtifactError, ConfigError
from .files import atomic_write_text
from .fuzzy import TreeParams, TreeShape
from .genome import decode, n_genes

SCHEMA = "gflqr-cas/controller"
SCHEMA_VERSION = 1


@dataclass(frozen=True)
class TrainedController:
    """A GF-LQR controller: the tree and what it was trained for."""

    shape: TreeShape
    genes: np.ndarray
    params: TreeParams
    config: Config
    model: dict[str, Any]
    training: dict[str, Any] = field(default_factory=dict)

    @property
    def vector(self) -> np.ndarray:
        """The flat parameter vector the step Functions take as ``ctrl``."""
        return self.params.to_vector()


def model_record(system: System) -> dict[str, Any]:
    """What identifies the arm a controller was trained for."""
    arm = system.arm
    return {
        "source": os.path.basename(arm.source) if not arm.source.startswith("erd:") else arm.source,
        "urdf_sha256": arm.urdf_sha256,
        "joint_names": list(arm.joint_names),
        "tau_max": [float(v) for v in arm.tau_max],
        "gravity": [float(v) for v in arm.gravity],
    }


def make_controller(
    system: System, shape: TreeShape, genes: np.ndarray, training: dict[str, Any] | None = None
) -> TrainedController:
    """Bundle a chromosome with its decoded tree and the model it belongs to.

    Raises
    ------
    ConfigError
        If the tree is sized for another number of joints than the arm has.
    """
    _check_joints(shape, system, "the tree shape")
    g = np.asarray(genes, dtype=np.int64)
    return TrainedController(
        shape=shape,
        genes=g,
        params=decode(shape, g),
        config=system.cfg,
        model=model_record(system),
        training=dict(training or {}),
    )


def _check_joints(shape: TreeShape, system: System, where: str) -> None:
    if shape.n_joints != system.n:
        raise ConfigError(
            f"{where} is for {shape.n_joints} joints; the arm "
            f"({model_record(system)['source']}) has {system.n} joints"
        )


def _to_json(ctrl: TrainedController) -> dict[str, Any]:
    p = ctrl.params
    return {
        "schema": SCHEMA,
        "schema_version": SCHEMA_VERSION,
        "tree_shape": dataclasses.asdict(ctrl.shape),
        "chromosome": [int(g) for g in ctrl.genes],
        "params": {
            "bid_consequents": np.asarray(p.bid_consequents).tolist(),
            "q_consequents": np.asarray(p.q_consequents).tolist(),
            "log10_bounds": np.asarray(p.log10_bounds).tolist(),
        },
        "model": ctrl.model,
        "settings": _settings_record(ctrl.config),
        "training": ctrl.training,
    }


def _settings_record(cfg: Config) -> dict[str, Any]:
    """The settings a controller file keeps: ``[plant]``, ``[sim]``, ``[lqr]``, and its
    ``[cases]`` when they are not the paper's (an arm of other joints has other cases,
    which its robustness study, report and FMU check must run; a paper-case file is
    as before)."""
    data = cfg.to_dict()
    keep = {"plant", "sim", "lqr"} | ({"cases"} if cfg.cases != CasesConfig() else set())
    return {k: v for k, v in data.items() if k in keep}


_WINDOWS_ABS = re.compile(r"^[A-Za-z]:[\\/]|^\\\\")
#: Largest controller file read (a real one is a few kilobytes).
MAX_CONTROLLER_BYTES = 8 * 1024 * 1024


def _portable(value: Any) -> Any:
    if isinstance(value, str):
        if value.startswith(("/", "~")) or _WINDOWS_ABS.match(value):
            # Keep the file's name (what a reader needs), drop where it was.
            return re.split(r"[\\/]", value.rstrip("/\\"))[-1] or "."
        return value
    if isinstance(value, dict):
        return {k: _portable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_portable(v) for v in value]
    return value


def portable_metadata(training: dict[str, Any]) -> dict[str, Any]:
    """A copy of controller metadata with every absolute path cut to its file name.

    A controller travels (shipped in the package, inside an FMU's resources), so it
    must not carry the training machine's folders: a string that starts with ``/``,
    ``~``, a drive letter or ``\\\\`` is replaced by its last component, at any depth.
    """
    out = _portable(dict(training))
    assert isinstance(out, dict)
    return out


def controller_json(ctrl: TrainedController) -> str:
    """The text of a controller file (what :func:`save_controller` writes), from memory.

    Its metadata made portable (:func:`portable_metadata`); a non-finite value is an
    :class:`ArtifactError` (it is not JSON).
    """
    data = _to_json(dataclasses.replace(ctrl, training=portable_metadata(ctrl.training)))
    try:
        return json.dumps(data, indent=1, allow_nan=False) + "\n"
    except ValueError as exc:
        raise ArtifactError(f"controller has a non-finite value: {exc}") from exc


def save_controller(ctrl: TrainedController, path: str | Path) -> Path:
    """Write a controller file atomically, its metadata made portable.

    Through :func:`gflqr_cas.files.atomic_write_text`: a crash never leaves half a file,
    and a symlink, device or folder at ``path`` is refused, not replaced.
    """
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out, controller_json(ctrl))
    return out


def read_json_file(path: Path, where: str, *, max_bytes: int = 64 * 1024 * 1024) -> Any:
    """Parse a JSON file, every failure an :class:`ArtifactError` starting with ``where``.

    Missing, unreadable, larger than ``max_bytes``, not UTF-8, not JSON, nested too
    deeply: never a ``JSONDecodeError``, ``RecursionError`` or ``MemoryError``.
    """
    try:
        if not path.is_file():
            raise ArtifactError(f"{where} does not exist")
        size = path.stat().st_size
        if size > max_bytes:
            raise ArtifactError(f"{where} is {size} bytes, more than the {max_bytes} accepted")
        return json.loads(path.read_bytes().decode("utf-8"))
    except OSError as exc:
        raise ArtifactError(f"{where} cannot be read: {exc.strerror}") from exc
    except UnicodeDecodeError as exc:
        raise ArtifactError(f"{where} is not UTF-8 text") from exc
    except json.JSONDecodeError as exc:
        raise ArtifactError(f"{where} is not valid JSON: {exc}") from exc
    except RecursionError as exc:
        raise ArtifactError(f"{where} is nested too deeply to be a gflqr-cas file") from exc
    except MemoryError as exc:
        raise ArtifactError(f"{where} is too large to read") from exc


def _optional_dict(data: dict[str, Any], key: str, where: str) -> dict[str, Any]:
    value = data.get(key) or {}
    if not isinstance(value, dict):
        raise ArtifactError(f"{where}: '{key}' must be an object")
    return value


def _require(data: dict[str, Any], key: str, kind: type, where: str) -> Any:
    if key not in data:
        raise ArtifactError(f"{where}: missing '{key}'")
    value = data[key]
    if not isinstance(value, kind):
        raise ArtifactError(f"{where}: '{key}' must be a {kind.__name__}")
    return value


def load_controller(path: str | Path, system: System | None = None) -> TrainedController:
    """Read and check a controller file.

    Parameters
    ----------
    path:
        The JSON file.
    system:
        If given, the arm and settings the controller will run with: a controller
        trained for another URDF, other torque limits or other simulation/LQR
        settings is refused.

    Raises
    ------
    ArtifactError
        Naming the file and what is wrong (not JSON, wrong schema or version,
        wrong sizes, genes out of range, parameters that do not match the
        chromosome, another model).
    """
    p = Path(path)
    where = f"controller file '{p}'"
    data = read_json_file(p, where, max_bytes=MAX_CONTROLLER_BYTES)
    if not isinstance(data, dict) or data.get("schema") != SCHEMA:
        raise ArtifactError(f"{where} is not a gflqr-cas controller (schema '{SCHEMA}' expected)")
    version = data.get("schema_version")
    if version != SCHEMA_VERSION:
        raise ArtifactError(
            f"{where} has schema version {version!r}; this gflqr-cas reads version {SCHEMA_VERSION}"
        )
    try:
        shape = TreeShape(**_require(data, "tree_shape", dict, where))
    except (TypeError, ValueError) as exc:
        raise ArtifactError(f"{where}: bad tree_shape: {exc}") from exc
    genes_raw = _require(data, "chromosome", list, where)
    if not all(isinstance(g, int) and not isinstance(g, bool) for g in genes_raw):
        raise ArtifactError(f"{where}: chromosome must be a list of integers")
    if len(genes_raw) != n_genes(shape):
        raise ArtifactError(
            f"{where}: chromosome has {len(genes_raw)} genes; the tree shape needs {n_genes(shape)}"
        )
    try:
        params = decode(shape, np.asarray(genes_raw))
    except ValueError as exc:
        raise ArtifactError(f"{where}: bad chromosome: {exc}") from exc
    stored = _require(data, "params", dict, where)
    for name in ("bid_consequents", "q_consequents", "log10_bounds"):
        try:
            arr = np.asarray(stored.get(name), dtype=float)
        except (TypeError, ValueError) as exc:
            raise ArtifactError(f"{where}: params.{name} is not numeric") from exc
        ref = np.asarray(getattr(params, name))
        if arr.shape != ref.shape:
            raise ArtifactError(
                f"{where}: params.{name} has shape {arr.shape}; the tree shape needs {ref.shape}"
            )
        if not np.allclose(arr, ref, rtol=0, atol=1e-12):
            raise ArtifactError(f"{where}: params.{name} do not match the chromosome")
    model = _require(data, "model", dict, where)
    settings = _require(data, "settings", dict, where)
    try:
        cfg = config_from_dict(settings)
    except ConfigError as exc:
        raise ArtifactError(f"{where}: bad settings: {exc}") from exc
    ctrl = TrainedController(
        shape=shape,
        genes=np.asarray(genes_raw, dtype=np.int64),
        params=params,
        config=cfg,
        model=model,
        training=_optional_dict(data, "training", where),
    )
    if system is not None:
        check_compatible(ctrl, system, where)
    return ctrl


def check_compatible(ctrl: TrainedController, system: System, where: str = "controller") -> None:
    """Refuse to run a controller with an arm or settings other than its own."""
    mine = model_record(system)
    if ctrl.shape.n_joints != system.n:
        raise ArtifactError(
            f"{where} has a tree for {ctrl.shape.n_joints} joints; the arm has {system.n}"
        )
    if ctrl.model.get("urdf_sha256") != mine["urdf_sha256"]:
        raise ArtifactError(
            f"{where} was trained for another model ({ctrl.model.get('source')}, URDF sha256 "
            f"{str(ctrl.model.get('urdf_sha256'))[:12]}...), not {mine['source']} "
            f"({mine['urdf_sha256'][:12]}...)"
        )
    for key in ("tau_max", "gravity"):
        try:
            theirs = np.asarray(ctrl.model.get(key, []), dtype=float)
            same = theirs.shape == np.shape(mine[key]) and bool(np.allclose(theirs, mine[key]))
        except (TypeError, ValueError):
            same = False
        if not same:
            raise ArtifactError(
                f"{where} was trained with {key} = {ctrl.model.get(key)}, not {mine[key]}"
            )
    for section in ("sim", "lqr"):
        theirs, ours = getattr(ctrl.config, section), getattr(system.cfg, section)
        if theirs != ours:
            raise ArtifactError(f"{where} was trained with [{section}] {theirs}, not {ours}")
