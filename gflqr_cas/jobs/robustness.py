"""``gflqr-cas robustness``: a Monte Carlo study, GF-LQR against optimal static LQR.

A study directory holds ``study.json`` (settings and controller), ``chunks/`` (one
file per case and block of draws), ``runs.npz`` and ``statistics.json/.txt``. A
study resumes from its own ``study.json``; options given on resume must agree.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..errors import ConfigError
from .common import check_dask_address, controller_and_system, dask_pool, input_dir, output_dir
from .progress import BarFactory, no_bars

DEFAULT_DRAWS_PER_CASE = 200
DEFAULT_SPREAD = 0.10
DEFAULT_SEED = 0


@dataclass(frozen=True)
class StudyRequest:
    """What a user asks of one study (``None``: not given)."""

    preset: str | None = None
    draws_per_case: int | None = None
    spread: float | None = None
    seed: int | None = None
    out_dir: Path | None = None
    resume_dir: Path | None = None
    dask_address: str | None = None

    def check(self) -> None:
        """Refuse values no study can use, naming the option."""
        if self.draws_per_case is not None and self.draws_per_case < 1:
            raise ConfigError(
                f"--draws-per-case must be a positive integer, got {self.draws_per_case}"
            )
        if self.spread is not None and not 0 <= self.spread < 1:
            raise ConfigError(f"--spread must be in [0, 1), got {self.spread}")
        if self.seed is not None and self.seed < 0:
            raise ConfigError(f"--seed must be a non-negative integer, got {self.seed}")
        if self.dask_address:
            check_dask_address(self.dask_address)


def _saved_settings(study: Path) -> Any:
    from ..robustness import StudySettings

    meta = study / "study.json"
    try:
        return StudySettings(**json.loads(meta.read_text(encoding="utf-8"))["settings"])
    except (OSError, ValueError, KeyError, TypeError, RecursionError) as exc:
        raise ConfigError(f"'{meta}' is not a readable robustness study description") from exc


def study_settings(request: StudyRequest) -> tuple[Path, Any]:
    """The study folder and its settings: new from the request, or the study's own."""
    from ..paper import PAPER_DRAWS_PER_CASE
    from ..robustness import StudySettings

    request.check()
    if request.resume_dir is not None:
        study = input_dir(
            request.resume_dir, "--resume", "study.json", "a robustness study directory"
        )
        settings = _saved_settings(study)
        given = {
            "--draws-per-case": ("draws_per_case", request.draws_per_case),
            "--spread": ("spread", request.spread),
            "--seed": ("seed", request.seed),
        }
        for option, (key, value) in given.items():
            if value is not None and value != getattr(settings, key):
                raise ConfigError(
                    f"--resume continues the study as it was: its {option} is "
                    f"{getattr(settings, key)!r}, not {value!r}"
                )
        return study, settings
    if request.draws_per_case is not None:
        n = request.draws_per_case
    else:
        n = PAPER_DRAWS_PER_CASE if request.preset == "paper" else DEFAULT_DRAWS_PER_CASE
    settings = StudySettings(
        draws_per_case=n,
        spread=DEFAULT_SPREAD if request.spread is None else request.spread,
        seed=DEFAULT_SEED if request.seed is None else request.seed,
    )
    stamp = time.strftime("%Y%m%d-%H%M%S")
    study = Path(request.out_dir) if request.out_dir else Path("runs") / f"robustness-{stamp}"
    return study, settings


def run_robustness(
    controller_path: str | Path,
    out_dir: Path,
    settings: Any,
    *,
    resume: bool = False,
    requested: dict[str, Any] | None = None,
    map: Any = None,
    progress: Any = None,
) -> dict[str, Any]:
    """Run or resume a study in ``out_dir`` (locked meanwhile); returns its statistics.

    The folder is opened through :mod:`gflqr_cas.rundir`: a new study records its
    settings and controller, a resumed one refuses other settings (``requested``: what
    the user gave explicitly) or another controller, naming them.
    """
    from ..baseline import compute_baseline, static_lqr_engine
    from ..loop import ClosedLoop
    from ..robustness import format_statistics, run_study, statistics
    from ..rundir import open_study, resume_study
    from ..scenarios import training_cases

    ctrl, system = controller_and_system(controller_path)
    if resume:
        sd = resume_study(out_dir, requested=requested, chromosome=ctrl.genes)
    else:
        sd = open_study(
            output_dir(out_dir, "--out"),
            settings=settings,
            chromosome=ctrl.genes,
            controller=controller_path,
        )
    with sd:
        cases = training_cases(system.cfg.cases)
        base = compute_baseline(system, cases)
        t0 = time.monotonic()
        g_eng = ClosedLoop.gflqr(system, ctrl.shape).engine()
        l_eng = static_lqr_engine(system)
        table = run_study(
            cases,
            (g_eng, ctrl.vector),
            (l_eng, 10.0**base.log10_q),
            sd.settings,
            sd.path,
            map=map,
            progress=progress,
            study=sd.study,
        )
        stats = statistics(table)
        stats["wall_seconds"] = round(time.monotonic() - t0, 1)
        stats["runs"] = len(table["case"])
        stats["draws_per_case"] = sd.settings.draws_per_case
        sd.write_statistics(stats, format_statistics(stats) + "\n")
    return stats


@dataclass
class StudyResult:
    """The study's statistics, as a dict and as the text ``statistics.txt`` holds."""

    study: Path
    statistics: dict[str, Any]
    text: str


def robustness(
    controller_path: str | Path,
    request: StudyRequest,
    *,
    echo: Any = print,
    bars: BarFactory = no_bars,
) -> StudyResult:
    """``gflqr-cas robustness``: resolve the settings, run the study, return statistics."""
    from ..robustness import format_statistics

    study, settings = study_settings(request)
    if request.resume_dir is None:
        output_dir(study, "--out")
    echo(f"study directory = {study}")
    bar = bars("robustness chunks", "chunk")
    try:
        with dask_pool(request.dask_address) as map_fn:
            stats = run_robustness(
                controller_path,
                study,
                settings,
                resume=request.resume_dir is not None,
                requested={
                    "draws_per_case": request.draws_per_case,
                    "spread": request.spread,
                    "seed": request.seed,
                },
                map=map_fn,
                progress=lambda done, total: bar.update(done, total),
            )
    finally:
        bar.close()
    return StudyResult(study, stats, format_statistics(stats))
