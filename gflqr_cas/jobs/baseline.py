"""``gflqr-cas baseline``: the per-case optimal static LQR table, and its CSV form."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from ..errors import ConfigError
from ..tables import Column, write_table
from .common import FloatSeq, build, model_config
from .progress import BarFactory, no_bars


def baseline_columns(n_joints: int = 2) -> tuple[Column, ...]:
    """Columns of ``baseline.csv`` for an ``n_joints`` arm: ``q1..q<2n>``, ``IAC1..IAC<n>``."""
    return (
        Column("case", int),
        Column("label", str),
        *(Column(f"q{i}", float, ".6g") for i in range(1, 2 * n_joints + 1)),
        Column("Ts", float, ".4f"),
        *(Column(f"IAC{i}", float, ".6g") for i in range(1, n_joints + 1)),
        Column("J", float, ".6g"),
        Column("success", bool),
    )


#: Columns of ``baseline.csv`` (a run's, and ``baseline --csv``) for the paper's arm.
BASELINE_COLUMNS = baseline_columns(2)


def sim_from_flags(
    sim: Any,
    delay_steps: int | None = None,
    settling: str | None = None,
    hold_time: float | None = None,
) -> Any:
    """``sim`` (the ``[sim]`` table of --config) with the deployment flags given over it.

    Raises
    ------
    ConfigError
        Naming the flag whose value no run can use.
    """
    from ..config import SETTLING_RULES, validate_sim

    changes: dict[str, Any] = {}
    if delay_steps is not None:
        if isinstance(delay_steps, bool) or not isinstance(delay_steps, int) or delay_steps < 0:
            raise ConfigError(f"--delay-steps must be an integer >= 0, got {delay_steps!r}")
        changes["delay_steps"] = delay_steps
    if settling is not None:
        if settling not in SETTLING_RULES:
            raise ConfigError(
                f"--settling must be one of {', '.join(SETTLING_RULES)}, got {settling!r}"
            )
        changes["settling"] = settling
    if hold_time is not None:
        if not (math.isfinite(hold_time) and hold_time >= 0):
            raise ConfigError(f"--hold-time must be a finite number >= 0 (s), got {hold_time}")
        changes["hold_time"] = float(hold_time)
    out = replace(sim, **changes)
    validate_sim(out)
    return out


def baseline_rows(base: Any) -> list[dict[str, Any]]:
    """One row per case of a :class:`~gflqr_cas.baseline.Baseline` (columns above)."""
    rows = []
    for i, label in enumerate(base.labels):
        q = 10.0 ** base.log10_q[i]
        row: dict[str, Any] = {"case": i, "label": label}
        row.update({f"q{k + 1}": float(v) for k, v in enumerate(q)})
        row["Ts"] = float(base.ts[i])
        row.update({f"IAC{k + 1}": float(v) for k, v in enumerate(base.iac[i])})
        row.update(J=float(base.cost[i]), success=bool(base.success[i]))
        rows.append(row)
    return rows


def write_baseline_csv(base: Any, path: str | Path) -> Path:
    """``baseline.csv``: case, label, q1..q<2n>, Ts, IAC1..IAC<n>, J, success."""
    return write_table(path, baseline_columns(base.iac.shape[1]), baseline_rows(base))


def computed_baseline(
    system: Any,
    cases: Any,
    settings: Any,
    *,
    cache: bool = True,
    bars: BarFactory = no_bars,
    desc: str = "baseline (CMA-ES)",
) -> Any:
    """:func:`~gflqr_cas.baseline.compute_baseline` with a progress bar.

    The bar appears only when the table is computed (a cache hit shows none).
    """
    from ..baseline import compute_baseline

    bar = bars(desc, "gen")
    try:
        return compute_baseline(
            system,
            cases=cases,
            settings=settings,
            cache=cache,
            progress=lambda d, t: bar.update(d, t),
        )
    finally:
        bar.close()


@dataclass
class BaselineOutcome:
    """The table (``Baseline``) and the CSV written (if any)."""

    baseline: Any
    csv: Path | None


def baseline(
    *,
    grid: int | None = None,
    starts: int | None = None,
    popsize: int | None = None,
    generations: int | None = None,
    polish_generations: int | None = None,
    pool: bool = True,
    seed: int | None = None,
    omega: float | None = None,
    csv_path: str | Path | None = None,
    cache: bool = True,
    config_path: str | None = None,
    urdf: str | None = None,
    gravity: FloatSeq | None = None,
    tau_max: FloatSeq | None = None,
    delay_steps: int | None = None,
    settling: str | None = None,
    hold_time: float | None = None,
    bars: BarFactory = no_bars,
) -> BaselineOutcome:
    """Per-case optimal static LQR for the training cases (cached on disk).

    With no options this is exactly the baseline ``train`` uses (same cache entry).
    Options left ``None`` keep :class:`~gflqr_cas.baseline.BaselineSettings`' defaults;
    ``delay_steps``, ``settling`` and ``hold_time`` set the run's deployment settings
    over the ``[sim]`` table (docs/conventions.md §9): the table is optimised under
    them and cached under its own key, which hashes every setting that is not a default.
    """
    from ..baseline import default_settings
    from ..files import check_output_path
    from ..scenarios import training_cases

    out = check_output_path(csv_path) if csv_path else None
    given: dict[str, Any] = {
        "grid": grid,
        "starts": starts,
        "popsize": popsize,
        "generations": generations,
        "polish_generations": polish_generations,
        "seed": seed,
        "omega": omega,
    }
    if seed is not None and seed < 0:
        raise ConfigError(f"--seed must be a non-negative integer, got {seed}")
    cfg = model_config(config_path, urdf, gravity, tau_max)
    cfg = replace(cfg, sim=sim_from_flags(cfg.sim, delay_steps, settling, hold_time))
    system = build(cfg)
    cases = training_cases(system.cfg.cases, n_joints=system.n)
    # Options given override the arm's default budget (the shipped 3-joint table's own).
    try:
        settings = replace(
            default_settings(system, cases),
            pool=pool,
            **{k: v for k, v in given.items() if v is not None},
        )
    except ValueError as exc:
        raise ConfigError(str(exc)) from None
    base = computed_baseline(system, cases, settings, cache=cache, bars=bars)
    if out is not None:
        write_baseline_csv(base, out)
    return BaselineOutcome(base, out)
