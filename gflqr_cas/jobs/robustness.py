"""``gflqr-cas robustness``: a Monte Carlo study, GF-LQR against optimal static LQR.

A study directory holds ``study.json`` (settings and controller), ``chunks/`` (one
file per case and block of draws), ``runs.npz`` and ``statistics.json/.txt``. A
study resumes from its own ``study.json``; options given on resume must agree.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

from ..errors import ConfigError
from ..files import atomic_write_json, atomic_write_text
from .common import check_dask_address, controller_and_system, dask_pool, input_dir, output_dir
from .progress import BarFactory, no_bars

DEFAULT_DRAWS_PER_CASE = 200
DEFAULT_SPREAD = 0.10
DEFAULT_SEED = 0
#: Measurement noise of the deployment table's noise study, (σ_angle rad, σ_rate rad/s),
#: when --noise does not say (docs/conventions.md §9).
DEFAULT_DEPLOYMENT_NOISE = (0.001, 0.01)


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
    delay_steps: int | None = None
    settling: str | None = None
    noise: Sequence[float] | None = None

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
        if self.delay_steps is not None and self.delay_steps < 0:
            raise ConfigError(f"--delay-steps must be an integer >= 0, got {self.delay_steps}")
        if self.settling is not None and self.settling not in ("first", "hold"):
            raise ConfigError(f"--settling must be first or hold, got {self.settling!r}")
        if self.noise is not None and (
            len(self.noise) != 2 or not all(math.isfinite(v) and v >= 0 for v in self.noise)
        ):
            raise ConfigError(
                "--noise must be two standard deviations >= 0 (rad, rad/s), "
                f"got {tuple(self.noise)}"
            )

    @property
    def noise_sigma(self) -> tuple[float, float] | None:
        """``noise`` as ``(σ_angle, σ_rate)``."""
        return None if self.noise is None else (float(self.noise[0]), float(self.noise[1]))


def _normal(settings: Any) -> dict[str, Any]:
    """Study settings as study.json holds them (JSON types; lists for tuples)."""
    normal: dict[str, Any] = json.loads(json.dumps(asdict(settings)))
    return normal


def _saved_settings(study: Path) -> Any:
    from ..robustness import StudySettings

    meta = study / "study.json"
    try:
        saved = StudySettings(**json.loads(meta.read_text(encoding="utf-8"))["settings"])
        noise = saved.noise
        return replace(saved, noise=None if noise is None else (noise[0], noise[1]))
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
            "--delay-steps": ("delay_steps", request.delay_steps),
            "--settling": ("settling", request.settling),
            "--noise": ("noise", request.noise_sigma),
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
        delay_steps=request.delay_steps,
        settling=request.settling,
        noise=request.noise_sigma,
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
    settings (deployment settings included) and controller, a resumed one refuses
    other settings (``requested``: what the user gave explicitly) or another
    controller, naming them.
    """
    from ..baseline import compute_baseline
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
        conditions = study_conditions(system.cfg.sim, sd.settings)
        cases = training_cases(system.cfg.cases, n_joints=system.n)
        base = compute_baseline(system, cases)
        t0 = time.monotonic()
        # The laws keep the controller's model; the run settings are the study's.
        changes = {"delay_steps": conditions["delay_steps"], "settling": conditions["settling"]}
        g_eng = ClosedLoop.gflqr(system, ctrl.shape).with_sim(**changes).engine()
        l_eng = ClosedLoop.static_q(system).with_sim(**changes).engine()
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
        stats["deployment"] = conditions
        stats["conditions"] = conditions_text(conditions)
        sd.write_statistics(stats, format_statistics(stats) + "\n")
    return stats


def study_conditions(sim: Any, settings: Any) -> dict[str, Any]:
    """The run settings a study runs under: its own, else the controller's ``[sim]``.

    Also which rule the static-LQR weights were optimised under (the controller's:
    the study uses the baseline of the controller's settings).
    """
    noise = settings.noise
    return {
        "delay_steps": sim.delay_steps if settings.delay_steps is None else settings.delay_steps,
        "settling": sim.settling if settings.settling is None else settings.settling,
        "hold_time": sim.hold_time,
        "noise": None if not noise else [float(noise[0]), float(noise[1])],
        "baseline_settings": {"delay_steps": sim.delay_steps, "settling": sim.settling},
    }


def conditions_text(c: dict[str, Any]) -> str:
    """``delay 1 sample, settling first, noise σ = 0.001 rad, 0.01 rad/s`` of a study."""
    rule = c["settling"] + (f" ({c['hold_time']:g} s)" if c["settling"] == "hold" else "")
    noise = c.get("noise")
    noise_text = "none" if not noise else f"σ = {noise[0]:g} rad, {noise[1]:g} rad/s"
    b = c.get("baseline_settings", {})
    return (
        f"delay {c['delay_steps']} sample(s), settling {rule}, measurement noise {noise_text}; "
        f"static LQR weights optimised for delay {b.get('delay_steps', 0)}, "
        f"settling {b.get('settling', 'first')}"
    )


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


#: The deployment table's studies: name, delay, settling rule, noise (``True``: the
#: request's --noise or :data:`DEFAULT_DEPLOYMENT_NOISE`). Each sets every condition,
#: so "paper" means the paper's rules whatever the controller was trained for.
DEPLOYMENT_CONDITIONS: tuple[tuple[str, int, str, bool], ...] = (
    ("paper", 0, "first", False),
    ("delay1", 1, "first", False),
    ("noise", 0, "first", True),
    ("hold", 0, "hold", False),
)

#: Labels of the conditions in the table.
DEPLOYMENT_LABELS = {
    "paper": "paper conditions",
    "delay1": "one-sample delay",
    "noise": "measurement noise",
    "hold": "hold rule",
}


@dataclass
class DeploymentTable:
    """The deployment studies' success rates (``deployment.json``) and their text."""

    folder: Path
    rows: list[dict[str, Any]]
    text: str


def format_deployment(rows: list[dict[str, Any]], draws_per_case: int, spread: float) -> str:
    """The deployment table as plain text: one line per condition, both controllers."""
    lines = [
        f"deployment conditions: {draws_per_case} draws per case, spread ±{100 * spread:g} %",
        f"  {'condition':<20}{'GF-LQR':>10}{'static LQR':>12}   settings",
    ]
    for r in rows:
        lines.append(
            f"  {DEPLOYMENT_LABELS.get(r['condition'], r['condition']):<20}"
            f"{100 * r['gflqr']:9.2f}%{100 * r['lqr']:11.2f}%   {r['conditions']}"
        )
    return "\n".join(lines)


def deployment_study(
    controller_path: str | Path,
    request: StudyRequest,
    *,
    echo: Any = print,
    bars: BarFactory = no_bars,
) -> DeploymentTable:
    """``robustness --deployment``: one study per deployment condition, one table.

    The studies go to ``<out>/<condition>`` (``paper``, ``delay1``, ``noise``,
    ``hold``), each a robustness study of its own (run again, a finished one is
    read back); ``<out>/deployment.json`` and ``deployment.txt`` hold the table.
    The size, spread and seed are the request's; its delay and settling are not
    used (each study sets its own), its noise is the noise study's.
    """
    if request.resume_dir is not None:
        raise ConfigError("--deployment resumes by running again with the same --out")
    if request.delay_steps is not None or request.settling is not None:
        raise ConfigError(
            "--deployment sets the delay and the settling rule of each study itself; "
            "leave out --delay-steps and --settling"
        )
    request.check()
    sigma = request.noise_sigma or DEFAULT_DEPLOYMENT_NOISE
    stamp = time.strftime("%Y%m%d-%H%M%S")
    root = Path(request.out_dir) if request.out_dir else Path("runs") / f"deployment-{stamp}"
    output_dir(root, "--out")
    echo(f"deployment studies = {root}")
    rows = []
    settings: Any = None
    for name, delay, settling, noisy in DEPLOYMENT_CONDITIONS:
        sub = replace(
            request,
            out_dir=root / name,
            delay_steps=delay,
            settling=settling,
            noise=sigma if noisy else None,
        )
        _, settings = study_settings(sub)
        bar = bars(f"{name} chunks", "chunk")
        try:
            with dask_pool(request.dask_address) as map_fn:
                stats = run_robustness(
                    controller_path,
                    root / name,
                    settings,
                    map=map_fn,
                    progress=lambda done, total, b=bar: b.update(done, total),
                )
        finally:
            bar.close()
        rows.append(
            {
                "condition": name,
                "gflqr": stats["success"]["gflqr"],
                "lqr": stats["success"]["lqr"],
                "runs": stats["runs"],
                "deployment": stats["deployment"],
                "conditions": stats["conditions"],
            }
        )
    text = format_deployment(rows, settings.draws_per_case, settings.spread)
    atomic_write_json(
        root / "deployment.json",
        {
            "controller": Path(controller_path).name,
            "draws_per_case": settings.draws_per_case,
            "spread": settings.spread,
            "seed": settings.seed,
            "rows": rows,
        },
    )
    atomic_write_text(root / "deployment.txt", text + "\n")
    return DeploymentTable(root, rows, text)
