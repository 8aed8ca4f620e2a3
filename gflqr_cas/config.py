"""Settings as frozen dataclasses (defaults: docs/conventions.md), TOML in, overrides on top.

Every number of docs/conventions.md that is a default lives here, never buried in code. A TOML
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
    """The arm (docs/conventions.md §1).

    ``urdf`` is a path, ``erd:<name>`` or ``None`` for ``models/planar2dof.urdf``.
    ``gravity`` is the base-frame gravity vector (zeros in space); ``tau_max``
    overrides the URDF effort limits; ``saturate`` clips applied torques to them.
    """

    urdf: str | None = None
    gravity: tuple[float, float, float] = (0.0, 0.0, 0.0)
    tau_max: tuple[float, ...] | None = None
    saturate: bool = True


#: How a run may be judged settled (docs/conventions.md §2 and §9).
SETTLING_RULES = ("first", "hold")


@dataclass(frozen=True)
class SimConfig:
    """Closed-loop simulation (docs/conventions.md §2, §9).

    ``dt``, ``t_max`` and ``tol`` are the paper's RK4 step, horizon and settling band.
    The deployment settings default to the paper: ``delay_steps`` samples of
    computation delay between a measurement and the torque it yields (over the first
    ``delay_steps`` intervals ``initial_torque`` is applied, empty = zero);
    ``settling`` ``"first"`` stops at the first sample inside the band, ``"hold"``
    also needs the next ``ceil(hold_time / dt)`` samples inside it.
    """

    dt: float = 0.0167
    t_max: float = 10.0
    tol: float = 0.02
    delay_steps: int = 0
    settling: str = "first"
    hold_time: float = 2.0
    initial_torque: tuple[float, ...] = ()

    @property
    def max_steps(self) -> int:
        """Steps needed to cover ``t_max`` (599 for the defaults)."""
        return math.ceil(self.t_max / self.dt - 1e-9)

    @property
    def hold_steps(self) -> int:
        """Samples after the entry that must stay in the band: 0 under ``"first"``."""
        if self.settling == "first":
            return 0
        return math.ceil(self.hold_time / self.dt - 1e-9)


@dataclass(frozen=True)
class LqrConfig:
    """LQR law (docs/conventions.md §4): ``R = r I``, linearisation point, Q range (log10)."""

    r: float = 1e-4
    linearize: str = "target"  # or "state" (state-dependent Riccati)
    q_log10_min: float = -2.0
    q_log10_max: float = 6.0
    care_tol: float = 1e-8  # largest accepted relative Riccati residual
    # Newton-Kleinman steps of the warm-started solve (the value and why: care's
    # WARM_ITERATIONS); a step whose residual still exceeds care_tol is redone cold.
    warm_iterations: int = WARM_ITERATIONS


@dataclass(frozen=True)
class CasesConfig:
    """The training cases (docs/conventions.md §3), angles in degrees.

    Targets are the grid ``theta1_targets x theta2_targets`` minus any target equal
    to the start; angles are not wrapped. ``targets``, when not empty, lists the
    targets instead (one angle per joint each; the grids are then not used): for an
    arm of many joints, whose full grid would be ``len(theta2_targets)^(n-1)`` times
    larger (docs/conventions.md §3).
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
    targets: tuple[tuple[float, ...], ...] = ()


@dataclass(frozen=True)
class Config:
    """Everything a run depends on."""

    plant: PlantConfig = field(default_factory=PlantConfig)
    sim: SimConfig = field(default_factory=SimConfig)
    lqr: LqrConfig = field(default_factory=LqrConfig)
    cases: CasesConfig = field(default_factory=CasesConfig)

    def to_dict(self, *, compact: bool = False) -> dict[str, Any]:
        """Plain dict (JSON/TOML friendly).

        With ``compact``, settings added after the first release (:data:`_ADDED_LATER`)
        are left out while at their defaults: what :meth:`digest` hashes, and what a
        report of a paper-convention run shows.
        """
        data = dataclasses.asdict(self)
        if compact:
            for section, names in _ADDED_LATER.items():
                default = _SECTIONS[section]()
                for name in names:
                    if getattr(getattr(self, section), name) == getattr(default, name):
                        del data[section][name]
        return data

    def digest(self, *parts: str) -> str:
        """A stable hash of this config (and extra strings), for cache keys.

        Settings added after the first release (:data:`_ADDED_LATER`) enter the hash
        only when they differ from their defaults, so every key computed before they
        existed (the shipped baseline's, users' caches) still names the same result.
        """
        data = self.to_dict(compact=True)
        blob = json.dumps(data, sort_keys=True) + "|".join(parts)
        return hashlib.sha256(blob.encode()).hexdigest()[:16]


_SECTIONS: dict[str, type] = {
    "plant": PlantConfig,
    "sim": SimConfig,
    "lqr": LqrConfig,
    "cases": CasesConfig,
}
#: Tables read by other layers of the toolkit (``[train]``: the training job).
OTHER_SECTIONS = frozenset({"train"})
#: Largest config file read (a real one is a few hundred bytes).
MAX_CONFIG_BYTES = 1 << 20
#: Bounds that keep a run finite and meaningful (docs/conventions.md §2).
MAX_DT = 0.1
MAX_STEPS = 1_000_000
MAX_TOL = 1.0
LOG10_LIMIT = 12.0


def comma_floats(text: str) -> list[float] | None:
    """Comma-separated numbers (``"0.95,1,1.05"``), or ``None`` when one is not a number.

    The one parser of the command line's number lists (``--tau-max``, ``--plant``, ...);
    each caller checks the count and range its option needs and names the option.
    """
    try:
        return [float(v) for v in text.split(",")]
    except ValueError:
        return None


def _number(where: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f"{where} must be a number, got {value!r}")
    return float(value)


def _numbers(where: str, value: Any, n: int | None = None) -> tuple[float, ...]:
    if not isinstance(value, (list, tuple)):
        raise ConfigError(f"{where} must be a list of numbers, got {value!r}")
    if n is not None and len(value) != n:
        raise ConfigError(f"{where} must have {n} numbers, got {len(value)}: {list(value)!r}")
    return tuple(_number(f"{where}[{i}]", v) for i, v in enumerate(value))

#: Settings that :meth:`Config.digest` hashes only when not at their defaults.
_ADDED_LATER: dict[str, tuple[str, ...]] = {
    "sim": ("delay_steps", "settling", "hold_time", "initial_torque"),
    "cases": ("targets",),
}


def _coerce(section: str, name: str, value: Any, default: Any) -> Any:
    """Convert TOML values to the dataclass field's type (lists to tuples), checking types."""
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
        return _number(where, value)
    if value is None and (section, name) in (("plant", "urdf"), ("plant", "tau_max")):
        return None  # JSON null (a saved config): the default
    if isinstance(default, str) or (section, name) == ("plant", "urdf"):
        if not isinstance(value, str):
            raise ConfigError(f"{where} must be a string, got {value!r}")
        return value
    if (section, name) == ("plant", "gravity"):
        return _numbers(where, value, 3)
    if (section, name) == ("plant", "tau_max"):
        return _numbers(where, value)
    if (section, name) == ("cases", "targets"):
        if not isinstance(value, (list, tuple)):
            raise ConfigError(
                f"{where} must be a list of targets (one angle per joint), got {value!r}"
            )
        n = len(value[0]) if value and isinstance(value[0], (list, tuple)) else None
        return tuple(_numbers(f"{where}[{i}]", v, n) for i, v in enumerate(value))
    if (section, name) == ("cases", "starts"):
        if not isinstance(value, (list, tuple)) or not value:
            raise ConfigError(
                f"{where} must be a list of starts (one angle per joint), got {value!r}"
            )
        # One number per joint: the first start fixes the count (the arm checks it), and
        # a tree needs at least two joints.
        first = value[0]
        n = len(first) if isinstance(first, (list, tuple)) else None
        if n is not None and n < 2:
            raise ConfigError(
                f"{where}[0] must have at least 2 numbers (one per joint), got {n}: {list(first)!r}"
            )
        return tuple(_numbers(f"{where}[{i}]", v, n) for i, v in enumerate(value))
    if section == "cases" and isinstance(default, tuple):
        return _numbers(where, value)
    if isinstance(value, list):
        # Other tuple settings (e.g. [sim] initial_torque): checked by validate_sim.
        return tuple(tuple(v) if isinstance(v, list) else v for v in value)
    return value


def config_from_dict(data: dict[str, Any], base: Config | None = None) -> Config:
    """Build a :class:`Config` from nested dicts, refusing unknown sections and keys."""
    if not isinstance(data, dict):
        raise ConfigError(f"settings must be a table of sections, got {type(data).__name__}")
    cfg = base or Config()
    for section, values in data.items():
        if section in OTHER_SECTIONS:
            continue  # other tools' tables (e.g. [train]) are read by their own layers
        if section not in _SECTIONS:
            names = ", ".join(sorted({*_SECTIONS, *OTHER_SECTIONS}))
            raise ConfigError(f"unknown section [{section}]; known: {names}")
        if not isinstance(values, dict):
            raise ConfigError(f"[{section}] must be a table, got {values!r}")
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
        if p.stat().st_size > MAX_CONFIG_BYTES:
            raise ConfigError(f"config file '{p}' is larger than {MAX_CONFIG_BYTES} bytes")
        data = tomllib.loads(p.read_bytes().decode("utf-8"))
    except UnicodeDecodeError as exc:
        raise ConfigError(f"config file '{p}' is not UTF-8 text: {exc.reason}") from exc
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"config file '{p}' is not valid TOML: {exc}") from exc
    except RecursionError as exc:
        raise ConfigError(f"config file '{p}' is nested too deeply") from exc
    except OSError as exc:
        raise ConfigError(f"config file '{p}' cannot be read: {exc.strerror}") from exc
    try:
        return config_from_dict(data)
    except ConfigError as exc:
        raise ConfigError(f"config file '{p}': {exc}") from exc


def _finite_fields(cfg: Config) -> None:
    """Every float setting (and every number in a tuple setting) must be finite."""
    # [sim] is checked by validate_sim (also run by ClosedLoop), with its own messages.
    for section in (name for name in _SECTIONS if name != "sim"):
        sub = getattr(cfg, section)
        for f in fields(sub):
            value = getattr(sub, f.name)
            flat = value if isinstance(value, tuple) else (value,)
            flat = tuple(v for item in flat for v in (item if isinstance(item, tuple) else (item,)))
            for v in flat:
                if isinstance(v, float) and not math.isfinite(v):
                    raise ConfigError(f"[{section}] {f.name} must be finite, got {value!r}")


def validate(cfg: Config) -> None:
    """Check ranges that would otherwise fail deep inside the numerics (or silently).

    Raises :class:`ConfigError` naming the setting and its value.
    """
    _finite_fields(cfg)
    validate_sim(cfg.sim)
    lq = cfg.lqr
    for name in ("r", "care_tol"):
        if not getattr(lq, name) > 0:
            raise ConfigError(f"[lqr] {name} must be positive, got {getattr(lq, name)!r}")
    if lq.linearize not in ("target", "state"):
        raise ConfigError(f"[lqr] linearize must be 'target' or 'state', got {lq.linearize!r}")
    if not 0 <= lq.warm_iterations <= 1000:
        raise ConfigError(f"[lqr] warm_iterations must be in 0..1000, got {lq.warm_iterations}")
    for name in ("q_log10_min", "q_log10_max"):
        if abs(getattr(lq, name)) > LOG10_LIMIT:
            raise ConfigError(
                f"[lqr] {name} must be within ±{LOG10_LIMIT:g}, got {getattr(lq, name)!r}"
            )
    if not lq.q_log10_min < lq.q_log10_max:
        raise ConfigError(
            f"[lqr] q_log10_min = {lq.q_log10_min!r} must be below q_log10_max = {lq.q_log10_max!r}"
        )
    p = cfg.plant
    if len(p.gravity) != 3:
        raise ConfigError(f"[plant] gravity must have 3 components, got {p.gravity!r}")
    if p.tau_max is not None and not all(v > 0 for v in p.tau_max):
        raise ConfigError(f"[plant] tau_max must be positive, got {p.tau_max!r}")
    c = cfg.cases
    # One angle per joint (the arm checks the count; a tree needs at least two joints).
    if not c.starts or len(c.starts[0]) < 2 or any(len(st) != len(c.starts[0]) for st in c.starts):
        raise ConfigError(
            f"[cases] starts must be a non-empty list of starts with the same number (at "
            f"least 2) of angles, one per joint, got {c.starts!r}"
        )
    for name in ("theta1_targets", "theta2_targets"):
        if not getattr(c, name):
            raise ConfigError(f"[cases] {name} must not be empty")
    n = len(c.starts[0])
    for i, target in enumerate(c.targets):
        if len(target) != n:
            raise ConfigError(
                f"[cases] targets[{i}] has {len(target)} angles, the starts {n}: give one "
                f"angle per joint, got {list(target)!r}"
            )


def _finite_number(v: object) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def validate_sim(s: SimConfig) -> None:
    """Check the ``[sim]`` settings (also run by :class:`gflqr_cas.loop.ClosedLoop`).

    Raises
    ------
    ConfigError
        Naming the offending key and its value.
    """
    for name in ("dt", "t_max", "tol"):
        v = getattr(s, name)
        if not _finite_number(v):
            raise ConfigError(f"[sim] {name} must be finite, got {v!r}")
        if not v > 0:
            raise ConfigError(f"[sim] {name} must be positive, got {v!r}")
    if s.dt > MAX_DT:
        raise ConfigError(f"[sim] dt must be at most {MAX_DT} s (RK4 step), got {s.dt!r}")
    if s.dt > s.t_max:
        raise ConfigError(f"[sim] dt = {s.dt!r} must not exceed t_max = {s.t_max!r}")
    if s.t_max / s.dt > MAX_STEPS:
        raise ConfigError(
            f"[sim] t_max = {s.t_max!r} with dt = {s.dt!r} is more than {MAX_STEPS} steps"
        )
    if s.tol > MAX_TOL:
        raise ConfigError(
            f"[sim] tol must be at most {MAX_TOL} (a wider band counts unsettled runs "
            f"as settled), got {s.tol!r}"
        )
    if isinstance(s.delay_steps, bool) or not isinstance(s.delay_steps, int) or s.delay_steps < 0:
        raise ConfigError(f"[sim] delay_steps must be an integer >= 0, got {s.delay_steps!r}")
    if s.settling not in SETTLING_RULES:
        raise ConfigError(
            f"[sim] settling must be one of {', '.join(map(repr, SETTLING_RULES))}, "
            f"got {s.settling!r}"
        )
    if not (_finite_number(s.hold_time) and s.hold_time >= 0):
        raise ConfigError(f"[sim] hold_time must be a finite number >= 0, got {s.hold_time!r}")
    if not isinstance(s.initial_torque, tuple) or not all(map(_finite_number, s.initial_torque)):
        raise ConfigError(
            f"[sim] initial_torque must be a list of finite numbers, got {s.initial_torque!r}"
        )
