"""``gflqr-cas baseline``: the per-case optimal static LQR table, and its CSV form."""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from ..errors import ConfigError
from ..tables import Column, write_table
from .common import FloatSeq, build, model_config
from .progress import BarFactory, no_bars

#: Columns of ``baseline.csv`` (a run's, and ``baseline --csv``).
BASELINE_COLUMNS = (
    Column("case", int),
    Column("label", str),
    *(Column(f"q{i}", float, ".6g") for i in range(1, 5)),
    Column("Ts", float, ".4f"),
    Column("IAC1", float, ".6g"),
    Column("IAC2", float, ".6g"),
    Column("J", float, ".6g"),
    Column("success", bool),
)


def baseline_rows(base: Any) -> list[dict[str, Any]]:
    """One row per case of a :class:`~gflqr_cas.baseline.Baseline` (columns above)."""
    rows = []
    for i, label in enumerate(base.labels):
        q = 10.0 ** base.log10_q[i]
        row: dict[str, Any] = {"case": i, "label": label}
        row.update({f"q{k + 1}": float(v) for k, v in enumerate(q)})
        row.update(
            Ts=float(base.ts[i]),
            IAC1=float(base.iac[i, 0]),
            IAC2=float(base.iac[i, 1]),
            J=float(base.cost[i]),
            success=bool(base.success[i]),
        )
        rows.append(row)
    return rows


def write_baseline_csv(base: Any, path: str | Path) -> Path:
    """``baseline.csv``: case, label, q1..q4, Ts, IAC1, IAC2, J, success."""
    return write_table(path, BASELINE_COLUMNS, baseline_rows(base))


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
    csv_path: str | Path | None = None,
    cache: bool = True,
    config_path: str | None = None,
    urdf: str | None = None,
    gravity: FloatSeq | None = None,
    tau_max: FloatSeq | None = None,
    bars: BarFactory = no_bars,
) -> BaselineOutcome:
    """Per-case optimal static LQR for the training cases (cached on disk).

    With no options this is exactly the baseline ``train`` uses (same cache entry).
    Options left ``None`` keep :class:`~gflqr_cas.baseline.BaselineSettings`' defaults.
    """
    from ..baseline import BaselineSettings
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
    }
    if seed is not None and seed < 0:
        raise ConfigError(f"--seed must be a non-negative integer, got {seed}")
    try:
        settings = replace(
            BaselineSettings(), pool=pool, **{k: v for k, v in given.items() if v is not None}
        )
    except ValueError as exc:
        raise ConfigError(str(exc)) from None
    system = build(model_config(config_path, urdf, gravity, tau_max))
    cases = training_cases(system.cfg.cases)
    base = computed_baseline(system, cases, settings, cache=cache, bars=bars)
    if out is not None:
        write_baseline_csv(base, out)
    return BaselineOutcome(base, out)
