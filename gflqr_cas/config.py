"""Settings of the toolkit as frozen dataclasses (SPEC defaults), TOML in, overrides on top.

Every number of SPEC.md that is a default lives here, never buried in code. A TOML
file has one table per dataclass (``[plant]``, ``[sim]``, ``[lqr]``, ``[cases]``, ...),
and :func:`load_config` refuses unknown keys and wrong types with a message naming
them.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import tomllib

from .care import WARM_ITERATIONS
from .errors import ConfigError


@dataclass(frozen=True)
class PlantConfig:
    """The arm (SPEC §1).

    ``urdf`` is a path, ``erd:<name>`` or ``None`` for ``models/planar2dof.urdf``.
    ``gravity`` is the base-frame gravity vector (zeros in space); ``tau_max``
    overrides the URDF effort limits; ``saturate`` clips applied torques to them.
    """

    urdf: str | None = None
    gravity: tuple[float, float, float] = (0.0, 0.0, 0.0)
    tau_max: tuple[float, ...] | None = None
    saturate: bool = True


@dataclass(frozen=True)
class SimConfig:
    """Closed-loop simulation (SPEC §2): RK4 step, horizon, settling tolerance."""

    dt: float = 0.0167
    t_max: float = 10.0
    tol: float = 0.02

    @property
    def max_steps(self) -> int:
        """Steps needed to cover ``t_max`` (599 for the defaults)."""
        return math.ceil(self.t_max / self.dt - 1e-9)


@dataclass(frozen=True)
class LqrConfig:
    """LQR law (SPEC §4): ``R = r I``, linearisation point, Q search range (log10)."""

    r: float = 1e-4
    linearize: str = "target"  # or "state" (state-dependent Riccati)
    q_log10_min: float = -2.0
    q_log10_max: float = 6.0
    care_tol: float = 1e-8  # largest accepted relative Riccati residual
    # Newton-Kleinman steps of the warm-started solve (the value and why: care.py's
    # WARM_ITERATIONS); a step whose residual still exceeds care_tol is redone cold.
    warm_iterations: int = WARM_ITERATIONS


@dataclass(frozen=True)
class CasesConfig:
    """The training cases (SPEC §3), angles in degrees.

    Targets are the grid ``theta1_targets x theta2_targets`` minus any target equal
    to the start; angles are not wrapped.
    """

    starts: tuple[tuple[float, float], ...] = ((0.0, 0.0), (180.0, 0.0))
    theta1_targets: tuple[float, ...] = (0.0, 45.0, 90.0, 135.0, 180.0)
    theta2_targets: tuple[float, ...] = (
        -180.0,
        -135.0,
        -90.0,
        -45.0,
        0.0,
        45.0,
        90.0,
        135.0,
        180.0,
    )


@dataclass(frozen=True)
class Config:
    """Everything a run depends on."""

    plant: PlantConfig = field(default_factory=PlantConfig)
    sim: SimConfig = field(default_factory=SimConfig)
    lqr: LqrConfig = field(default_factory=LqrConfig)
    cases: CasesConfig = field(default_factory=CasesConfig)

    def to_dict(self) -> dict[str, Any]:
        """Plain dict (JSON/TOML friendly)."""
        return dataclasses.asdict(self)

    def digest(self, *parts: str) -> str:
        """A stable hash of this config (and extra strings), for cache keys."""
        blob = json.dumps(self.to_dict(), sort_keys=True) + "|".join(parts)
        return hashlib.sha256(blob.encode()).hexdigest()[:16]


_SECTIONS: dict[str, type] = {
    "plant": PlantConfig,
    "sim": SimConfig,
    "lqr": LqrConfig,
    "cases": CasesConfig,
}


def _coerce(section: str, name: str, value: Any, default: Any) -> Any:
    """Convert TOML values to the dataclass field's type (lists to tuples)."""
    where = f"[{section}] {name}"
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise ConfigError(f"{where} must be true or false, got {value!r}")
        return value
    if isinstance(default, int) and not isinstance(default, bool):
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where} must be an integer, got {value!r}")
        return value
    if isinstance(default, float):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{where} must be a number, got {value!r}")
        return float(value)
    if isinstance(value, list):
        return tuple(tuple(v) if isinstance(v, list) else v for v in value)
    return value


def config_from_dict(data: dict[str, Any], base: Config | None = None) -> Config:
    """Build a :class:`Config` from nested dicts, refusing unknown sections and keys."""
    cfg = base or Config()
    for section, values in data.items():
        if section not in _SECTIONS:
            continue  # other tools' tables (e.g. [train]) are read by their own layers
        if not isinstance(values, dict):
            raise ConfigError(f"[{section}] must be a table")
        current = getattr(cfg, section)
        known = {f.name for f in fields(current)}
        updates = {}
        for key, value in values.items():
            if key not in known:
                raise ConfigError(
                    f"unknown setting '{key}' in [{section}]; known: {', '.join(sorted(known))}"
                )
            updates[key] = _coerce(section, key, value, getattr(current, key))
        cfg = replace(cfg, **{section: replace(current, **updates)})
    validate(cfg)
    return cfg


def load_config(path: str | Path | None) -> Config:
    """Read a TOML config file (``None`` gives the defaults)."""
    if path is None:
        return Config()
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"config file '{p}' does not exist")
    try:
        data = tomllib.loads(p.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"config file '{p}' is not valid TOML: {exc}") from exc
    return config_from_dict(data)


def validate(cfg: Config) -> None:
    """Check ranges that would otherwise fail deep inside the numerics."""
    s = cfg.sim
    if not (s.dt > 0 and s.t_max > 0 and s.tol > 0):
        raise ConfigError(f"[sim] dt, t_max and tol must be positive, got {s}")
    if cfg.lqr.r <= 0:
        raise ConfigError(f"[lqr] r must be positive, got {cfg.lqr.r}")
    if cfg.lqr.linearize not in ("target", "state"):
        raise ConfigError(f"[lqr] linearize must be 'target' or 'state', got {cfg.lqr.linearize!r}")
    if cfg.lqr.warm_iterations < 0:
        raise ConfigError(f"[lqr] warm_iterations must be >= 0, got {cfg.lqr.warm_iterations}")
    if not cfg.lqr.q_log10_min < cfg.lqr.q_log10_max:
        raise ConfigError("[lqr] q_log10_min must be below q_log10_max")
    if len(cfg.plant.gravity) != 3:
        raise ConfigError(f"[plant] gravity must have 3 components, got {cfg.plant.gravity}")
