"""``gflqr-cas plot``: the figures of docs/conventions.md §8 that the inputs allow.

Each figure is written or skipped with a reason the command prints, so a user sees
what a missing ``--run`` or ``--robustness`` costs.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from ..errors import ArtifactError
from ..paper import COMPARISON_CASE
from ..runfiles import CMA_HISTORY, HISTORY
from .common import controller_and_system, input_dir, output_dir

#: Figure names in the order they are made, and their files.
FIGURES = {
    "surfaces": "surfaces.png",
    "comparison": "comparison.png",
    "history": "history.png",
    "cma": "cma_stage.png",
    "robustness": "robustness.png",
}


@dataclass
class FiguresResult:
    """Figures written (name to path) and figures skipped (name to the reason)."""

    made: dict[str, Path] = field(default_factory=dict)
    skipped: dict[str, str] = field(default_factory=dict)


class Comparison(NamedTuple):
    """The paper's single case run by both controllers, under the stop rule and past it."""

    case: Any
    gflqr: Any
    lqr: Any
    gflqr_full: Any
    lqr_full: Any


def comparison_case(cases: list[Any]) -> Any:
    """The single case of the comparison figure: the paper's (180°, 0°) → (90°, 45°).

    For an arm of more joints the paper's angles are taken with the further joints at
    0°; when that case is not in the set (the 3-joint set has no 45° elbow target), the
    case from the same start whose target is nearest to it (degrees, Euclidean; ties
    by case order), so the figure still shows a long move of the first joints.
    """
    n = len(cases[0].start)
    start, target = (np.radians([*v, *[0.0] * (n - 2)]) for v in COMPARISON_CASE)
    same_start = [c for c in cases if np.allclose(c.start, start)] or list(cases)
    for c in same_start:
        if np.allclose(c.target, target):
            return c
    return min(same_start, key=lambda c: float(np.linalg.norm(c.target - target)))


def comparison_runs(system: Any, ctrl: Any, base: Any, cases: list[Any]) -> Comparison:
    """The paper's single case, (180°, 0°) → (90°, 45°): GF-LQR and its optimal LQR.

    (:func:`comparison_case` names the case for an arm of more joints.)

    Each controller runs twice: under the stop rule (its ``Ts`` and ``J``) and on to
    the end of the horizon, so a figure can show whether the arm stays settled. The
    second run is the same loop with a band no sampled error reaches (the smallest
    positive float, so the settings stay valid), so it takes the same steps up to the
    stop and goes on with the same law to the end of the horizon.
    """
    from ..loop import ClosedLoop

    case = comparison_case(cases)
    ones = system.dyn.nominal_params
    q = 10.0 ** base.log10_q[case.index]
    laws = ((ClosedLoop.gflqr(system, ctrl.shape), ctrl.vector), (ClosedLoop.static_q(system), q))
    runs = [
        loop.simulate(case.x0, case.xstar, c, ones)
        for loop, c in (*laws, *((lp.with_sim(tol=math.ulp(0.0)), c) for lp, c in laws))
    ]
    return Comparison(case, runs[0], runs[1], runs[2], runs[3])


#: A shipped controller's CMA-ES stage history beside it: ``<name>_cma_history.csv``.
CMA_SUFFIX = "_cma_history.csv"


def history_file(run_dir: Path, controller_path: str | Path) -> Path | None:
    """A run's training history: ``history.csv`` of a run directory, or beside a
    shipped controller ``<name>.json`` its ``<name>_history.csv`` (as in ``models/``)."""
    for candidate in (
        run_dir / HISTORY,
        run_dir / f"{Path(controller_path).stem}_history.csv",
    ):
        if candidate.is_file():
            return candidate
    found = [p for p in sorted(run_dir.glob("*_history.csv")) if not p.name.endswith(CMA_SUFFIX)]
    return found[0] if len(found) == 1 else None


def cma_history_file(run_dir: Path, controller_path: str | Path) -> Path | None:
    """A run's CMA-ES stage history: ``cma_history.csv`` of a run directory, or beside
    a shipped controller ``<name>.json`` its ``<name>_cma_history.csv``."""
    for candidate in (
        run_dir / CMA_HISTORY,
        run_dir / f"{Path(controller_path).stem}{CMA_SUFFIX}",
    ):
        if candidate.is_file():
            return candidate
    return None


def _history_reference(run: Path) -> str:
    """What a run's history scores are measured against, for the figure's title."""
    from ..baseline import Baseline

    saved = run / "baseline.json"
    if not saved.is_file():
        return "the baseline the run trained with"
    try:
        theirs = Baseline.from_json(json.loads(saved.read_text(encoding="utf-8")))
    except (ValueError, KeyError, TypeError) as exc:
        raise ArtifactError(f"'{saved}' is not a readable baseline: {exc}") from exc
    return f"the run's own baseline.json (mean $J^{{LQR*}}$ = {theirs.cost.mean():.4f})"


def check_study_dir(path: str | Path, option: str = "--robustness") -> Path:
    """An existing robustness study folder (with its ``study.json`` or ``chunks/``)."""
    p = input_dir(path, option)
    if not ((p / "study.json").is_file() or (p / "chunks").is_dir()):
        raise ArtifactError(f"{option}: '{p}' is not a robustness study (no study.json)")
    return p


def figures(
    controller_path: str | Path,
    out_dir: str | Path,
    run_dir: str | Path | None = None,
    robustness_dir: str | Path | None = None,
    *,
    ctrl_system: tuple[Any, Any] | None = None,
    base: Any = None,
) -> FiguresResult:
    """Write every figure the inputs allow into ``out_dir``; say why the others are not.

    ``ctrl_system`` and ``base`` let the report pass what it already built.
    """
    from .. import plots
    from ..baseline import compute_baseline
    from ..files import check_output_path
    from ..scenarios import training_cases
    from ..study_files import read_study

    run = input_dir(run_dir, "--run") if run_dir is not None else None
    study = check_study_dir(robustness_dir) if robustness_dir is not None else None
    out = output_dir(out_dir, "--out")
    for name in FIGURES.values():
        check_output_path(out / name)
    ctrl, system = ctrl_system or controller_and_system(controller_path)
    result = FiguresResult()
    result.made["surfaces"] = plots.plot_surfaces(
        ctrl.shape, ctrl.params, out / FIGURES["surfaces"]
    )
    cases = training_cases(system.cfg.cases, n_joints=system.n)
    base = base if base is not None else compute_baseline(system, cases)
    cmp = comparison_runs(system, ctrl, base, cases)
    result.made["comparison"] = plots.plot_comparison(
        cmp.gflqr,
        cmp.lqr,
        cmp.case.xstar,
        system.cfg.sim.dt,
        out / FIGURES["comparison"],
        tau_max=system.tau_max,
        full=(cmp.gflqr_full, cmp.lqr_full),
        tol=system.cfg.sim.tol,
    )
    # The run's figures: its history, and its CMA-ES stage when it had one.
    for name, find, draw, missing in (
        ("history", history_file, plots.plot_training_history, HISTORY),
        ("cma", cma_history_file, plots.plot_cma_stage, CMA_HISTORY),
    ):
        source = find(run, controller_path) if run is not None else None
        if source is not None and run is not None:
            result.made[name] = draw(source, out / FIGURES[name], reference=_history_reference(run))
        elif run is None:
            result.skipped[name] = f"no --run RUN_DIR given (a training run's {missing})"
        else:
            result.skipped[name] = f"no {missing} in '{run}'"
    if study is not None:
        # Reading a study never writes into it; an unfinished one is an error that
        # names the missing chunks and how to finish it (a partial figure would mislead).
        table = read_study(study)
        result.made["robustness"] = plots.plot_robustness(table, out / FIGURES["robustness"])
    else:
        result.skipped["robustness"] = "no --robustness STUDY_DIR given"
    return result
