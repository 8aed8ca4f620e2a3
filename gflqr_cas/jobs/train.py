"""``gflqr-cas train``: settings → baseline → GA → a run directory with results.

A run directory holds ``config.json`` (every setting), ``checkpoint.npz`` (after
every generation; arrays and JSON, no pickle), ``baseline.json`` (the run's own
J_LQR*, reused on resume),
``baseline.csv``, ``history.csv``, ``best_controller.json`` (the best tree so far, as
a controller file), ``best_ratios.csv``, ``history.png`` and ``summary.json``; after a
CMA-ES stage also ``cma_history.csv`` (its best after every iteration, its restarts
and race cuts) and ``cma_stage.png``.

The steps are small functions over one :class:`TrainRequest`; the run directory
itself (create, lock, ``config.json``, resume checks, checkpoint) is
:mod:`gflqr_cas.rundir`'s.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import tomllib

from ..errors import ConfigError
from ..files import atomic_write_json
from ..paper import PAPER_CASES_BELOW_ONE, PAPER_N_CASES, PAPER_SCORE
from ..runfiles import CMA_HISTORY, PLATEAU_TOL, read_cma_history, stage_plateau
from ..tables import Column, write_table
from .baseline import computed_baseline, sim_from_flags, write_baseline_csv
from .common import FloatSeq, build, check_dask_address, dask_pool, model_config, output_dir
from .presets import DEFAULT_PRESET, PRESET_TREES, PRESETS
from .progress import BarFactory, WorkClock, no_bars
from .trees import BOUND_KEYS

__all__ = ["PRESETS", "TrainRequest", "TrainResult", "resolve_settings", "train"]

Echo = Callable[[str], None]

_TRAIN_KEYS = (
    "preset",
    "pop_size",
    "islands",
    "generations",
    "seed",
    "symmetry",
    "cma_evaluations",
    "cma_sigma",
)
#: Keys of the [train] table that are not GA settings (the tree's bound range:
#: gflqr_cas.jobs.trees).
_CONDITION_KEYS = ("delay_steps", "tree", *BOUND_KEYS)


def _table_keys() -> set[str]:
    """What a ``[train]`` table may set: a preset and every GA setting."""
    from dataclasses import fields

    from ..training import GASettings

    return {"preset", *(f.name for f in fields(GASettings))}


@dataclass(frozen=True)
class TrainRequest:
    """Everything a user asks of one ``train`` (flags left ``None`` were not given)."""

    preset: str | None = None
    pop_size: int | None = None
    islands: int | None = None
    generations: int | None = None
    seed: int | None = None
    symmetry: str | None = None
    cma_evaluations: int | None = None
    cma_sigma: float | None = None
    out_dir: Path | None = None
    resume_dir: Path | None = None
    dask_address: str | None = None
    n_cases: int | None = None
    baseline_generations: int | None = None
    config_path: str | None = None
    urdf: str | None = None
    gravity: FloatSeq | None = None
    tau_max: FloatSeq | None = None
    # Deployment settings over the [sim] table (docs/conventions.md §9); several
    # delays train one controller for all of them.
    delay_steps: tuple[int, ...] | None = None
    settling: str | None = None
    hold_time: float | None = None
    # The tree shape (gflqr_cas.fuzzy.TREES): "paper" unless the preset names another.
    tree: str | None = None
    # A trained controller to start from (a new run only; its copy is kept in the run).
    start_from: Path | None = None

    def check(self) -> None:
        """Refuse values no run can use, naming the option, before any work."""
        if self.seed is not None and self.seed < 0:
            raise ConfigError(f"--seed must be a non-negative integer, got {self.seed}")
        if self.baseline_generations is not None and self.baseline_generations < 1:
            raise ConfigError(
                "--baseline-generations must be a positive integer, "
                f"got {self.baseline_generations}"
            )
        if self.n_cases is not None and self.n_cases < 1:
            raise ConfigError(f"--cases must be a positive integer, got {self.n_cases}")
        if self.dask_address:
            check_dask_address(self.dask_address)
        if self.resume_dir is not None:
            # A resumed run keeps its folder, preset and cases; saying otherwise is a mistake.
            for option, value in (
                ("--out", self.out_dir),
                ("--preset", self.preset),
                ("--cases", self.n_cases),
                ("--tree", self.tree),
                ("--start-from", self.start_from),
            ):
                if value is not None:
                    raise ConfigError(
                        f"{option} cannot be given with --resume: the run goes on as it was"
                    )


@dataclass
class TrainResult:
    """Where the run is and how it ended."""

    run_dir: Path
    summary: dict[str, Any]
    interrupted: bool


def _train_table(config_path: str | None) -> dict[str, Any]:
    if not config_path:
        return {}
    try:
        data = tomllib.loads(Path(config_path).read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise ConfigError(f"config file '{config_path}' cannot be read: {exc}") from exc
    table = data.get("train", {})
    if not isinstance(table, dict):
        raise ConfigError("[train] must be a table")
    known = {*_table_keys(), *_CONDITION_KEYS}
    for key in table:
        if key not in known:
            raise ConfigError(
                f"unknown setting '{key}' in [train]; known: {', '.join(sorted(known))}"
            )
    return table


def resolve_settings(
    preset: str | None,
    overrides: dict[str, int | str | None],
    config_path: str | None,
    previous: dict[str, Any] | None = None,
) -> Any:
    """Preset, then the run's saved settings, then the TOML [train] table, then flags."""
    from ..training import GASettings

    table = _train_table(config_path)
    name = preset or table.get("preset") or DEFAULT_PRESET
    if name not in PRESETS:
        raise ConfigError(f"unknown preset '{name}'; known: {', '.join(PRESETS)}")
    preset_values: dict[str, Any] = dict(PRESETS[name])
    values = asdict(GASettings(**preset_values))
    if previous:
        # A resumed run is what it was; a setting its config.json predates has the
        # value it had then (the dataclass default), not the preset's.
        values = asdict(GASettings())
        values.update({k: previous[k] for k in values if k in previous})
    values.update({k: v for k, v in table.items() if k in _table_keys() and k != "preset"})
    values.update({k: v for k, v in overrides.items() if v is not None})
    try:
        return GASettings(**values)
    except (TypeError, ValueError) as exc:
        raise ConfigError(str(exc)) from exc


def _delays(value: Any, where: str) -> tuple[int, ...]:
    """A list of distinct delays (samples, each >= 0), or a usage error naming ``where``."""
    items = list(value) if isinstance(value, (list, tuple)) else [value]
    if not items or any(isinstance(d, bool) or not isinstance(d, int) or d < 0 for d in items):
        raise ConfigError(f"{where} must be integers >= 0, got {value!r}")
    if len(set(items)) != len(items):
        raise ConfigError(f"{where} lists a delay twice: {value!r}")
    return tuple(items)


def _saved_sim(previous: dict[str, Any]) -> Any:
    """The ``[sim]`` settings a run's ``config.json`` holds (defaults for keys it predates)."""
    from ..config import config_from_dict

    saved = previous.get("config")
    sim = saved.get("sim", {}) if isinstance(saved, dict) else {}
    return config_from_dict({"sim": sim if isinstance(sim, dict) else {}}).sim


def resolve_conditions(
    request: TrainRequest, cfg: Any, previous: dict[str, Any] | None
) -> tuple[Any, tuple[int, ...]]:
    """The run's ``[sim]`` settings and the delays it trains for (the first is ``[sim]``'s).

    Flags go over the ``[train] delay_steps`` list, which goes over ``[sim]
    delay_steps``. A resumed run keeps its own; a flag or --config that says otherwise
    is refused, naming the setting.
    """
    table = _train_table(request.config_path).get("delay_steps")
    old = _saved_sim(previous) if previous is not None else None
    was: tuple[int, ...] | None = None
    if old is not None and previous is not None:
        was = _delays(previous.get("delay_steps", [old.delay_steps]), "the run's delay_steps")
    # A --config given on resume must say what the run was; without one, it was.
    base = old if old is not None and not request.config_path else cfg.sim
    if request.delay_steps is not None:
        delays = _delays(request.delay_steps, "--delay-steps")
    elif table is not None:
        delays = _delays(table, "[train] delay_steps")
    elif was is not None and not request.config_path:
        delays = was
    else:
        delays = (base.delay_steps,)
    sim = sim_from_flags(base, delays[0], request.settling, request.hold_time)
    if old is not None:
        for key, now, then in (
            ("delay_steps", list(delays), list(was or ())),
            ("settling", sim.settling, old.settling),
            ("hold_time", sim.hold_time, old.hold_time),
            ("[sim]", asdict(replace(sim, delay_steps=0)), asdict(replace(old, delay_steps=0))),
        ):
            if now != then:
                raise ConfigError(
                    f"--resume continues the run as it was: its {key} is {then!r}, not {now!r}"
                )
    return sim, delays


def summarise(state: Any, ratios: np.ndarray, seconds: float, settings: Any) -> dict[str, Any]:
    """Headline figures of a run, beside the paper's.

    ``wall_seconds`` is this session's wall time from the job's start (arm, baseline,
    GA, results); ``training_seconds`` the search's time (CMA-ES stage and GA) over
    every session of the run; ``cma`` the CMA-ES stage's share, when there is one.
    """
    out = {
        "generation": state.generation,
        "generations": settings.generations,
        "score": float(ratios.mean()),
        "cases_below_one": int(np.sum(ratios < 1.0)),
        "cases": len(ratios),
        "evaluations": state.evaluations,
        "wall_seconds": round(seconds, 1),
        "training_seconds": round(state.seconds, 1),
        "paper_score": PAPER_SCORE,
        "paper_cases_below_one": PAPER_CASES_BELOW_ONE,
        "settings": asdict(settings),
    }
    if getattr(state, "cma_done", False):
        out["cma"] = {
            "evaluations": state.cma_evaluations,
            "score": state.cma_score,
            "seconds": round(state.cma_seconds, 1),
        }
    return out


# -- the run directory ------------------------------------------------------------------
# Creating, locking, recording and resuming a run directory is gflqr_cas.rundir's job;
# this job only says which settings the user gave on this command line.


def _open_new_run(
    request: TrainRequest, cfg: Any, delays: tuple[int, ...]
) -> tuple[Any, np.ndarray | None]:
    """A new run directory for ``request`` (created, locked, ``config.json`` written),
    and the full chromosome of ``--start-from`` (checked first), kept in the run as
    ``start_controller.json``."""
    from ..artifacts import save_controller
    from ..rundir import create_run

    overrides: dict[str, Any] = {k: getattr(request, k) for k in _TRAIN_KEYS[1:]}
    settings = resolve_settings(request.preset, overrides, request.config_path)
    # The case count is checked against the arm's case set before anything is created.
    system = build(cfg)
    _cases(system, request.n_cases)
    shape = run_tree_shape(request, system.n)
    start = _start_controller(request.start_from, shape, settings.symmetry)
    stamp = time.strftime("%Y%m%d-%H%M%S")
    path = Path(request.out_dir) if request.out_dir else Path("runs") / f"train-{stamp}"
    run = create_run(
        output_dir(path, "--out"),
        settings=settings,
        config=cfg,
        shape=shape,
        n_cases=request.n_cases,
        baseline_generations=request.baseline_generations,
        delays=delays,
    )
    if start is None:
        return run, None
    try:
        save_controller(start, run.path / START_CONTROLLER)
    except BaseException:
        run.close()
        raise
    return run, np.asarray(start.genes, dtype=np.int64)


#: The copy of ``--start-from`` a run keeps beside its config.json.
START_CONTROLLER = "start_controller.json"


def _start_controller(path: Path | None, shape: Any, symmetry: str) -> Any:
    """The controller of ``--start-from``, refused by name unless the run can start
    from it: the run's tree shape, and mirror-symmetric when the run searches
    symmetric trees (the search could not hold it otherwise)."""
    from ..artifacts import load_controller
    from ..genome import Genome

    if path is None:
        return None
    ctrl = load_controller(path)
    theirs, ours = asdict(ctrl.shape), asdict(shape)
    if theirs != ours:
        differ = ", ".join(
            f"{k} {theirs[k]} (run: {ours[k]})" for k in ours if theirs[k] != ours[k]
        )
        raise ConfigError(f"--start-from '{path}' has another tree than the run: {differ}")
    if not Genome(shape, symmetry).holds(ctrl.genes):
        raise ConfigError(
            f"--start-from '{path}' is not a {symmetry}-symmetric tree, which the run "
            "searches; give --symmetry none (or the symmetry it was trained with)"
        )
    return ctrl


def _resume_run(request: TrainRequest) -> tuple[Any, Any, tuple[int, ...]]:
    """The run in ``request.resume_dir`` with its ``[sim]`` and delays, refusing any
    result-changing setting asked anew (rundir names it)."""
    from ..config import load_config
    from ..rundir import resume_run

    assert request.resume_dir is not None
    requested: dict[str, Any] = {
        k: getattr(request, k)
        for k in (
            "generations",
            "pop_size",
            "islands",
            "seed",
            "symmetry",
            "cma_evaluations",
            "cma_sigma",
            "preset",
            "n_cases",
            "baseline_generations",
        )
    }
    requested.update(
        {
            "plant.urdf": request.urdf,
            "plant.gravity": None if request.gravity is None else list(request.gravity),
            "plant.tau_max": None if request.tau_max is None else list(request.tau_max),
        }
    )
    asked = load_config(request.config_path) if request.config_path else None
    run = resume_run(request.resume_dir, requested=requested, config=asked)
    try:
        previous = {
            "config": run.config.to_dict(),
            "delay_steps": list(run.delays or (run.config.sim.delay_steps,)),
        }
        sim, delays = resolve_conditions(request, run.config, previous)
    except BaseException:
        run.close()
        raise
    return run, sim, delays


def tree_name(request: TrainRequest) -> str:
    """The run's tree: ``--tree``, else ``[train] tree``, else the preset's, else paper."""
    from ..fuzzy import TREES

    table = _train_table(request.config_path)
    preset = request.preset or table.get("preset") or DEFAULT_PRESET
    name = request.tree or table.get("tree") or PRESET_TREES.get(str(preset), "paper")
    if name not in TREES:
        raise ConfigError(f"unknown tree '{name}'; known: {', '.join(TREES)}")
    return str(name)


def run_tree_shape(request: TrainRequest, n_joints: int) -> Any:
    """The run's tree: :func:`tree_name`'s, with the ``[train]`` table's bound range
    (:func:`gflqr_cas.jobs.trees.with_bound_range`)."""
    from .trees import with_bound_range

    return with_bound_range(tree_name(request), _train_table(request.config_path), n_joints)


def _cases(system: Any, n_cases: int | None) -> list[Any]:
    from ..scenarios import training_cases

    cases = training_cases(system.cfg.cases, n_joints=system.n)
    if n_cases is not None:
        if not 1 <= n_cases <= len(cases):
            raise ConfigError(f"--cases must be between 1 and {len(cases)}, got {n_cases}")
        cases = cases[:n_cases]
    return cases


def baseline_name(delays: tuple[int, ...], delay: int) -> str:
    """File stem of a condition's baseline in a run: ``baseline``, else ``baseline-delay<d>``.

    The first delay of a run (its ``[sim] delay_steps``) has the plain name, so a run
    for one delay has the files it always had.
    """
    return "baseline" if delay == delays[0] else f"baseline-delay{delay}"


def _baseline(
    run: Any,
    system: Any,
    cases: list[Any],
    baseline_generations: int | None,
    echo: Echo,
    bars: BarFactory,
    name: str = "baseline",
) -> Any:
    """The run's reference J_LQR*: its own on resume, else computed (or cached).

    Optimised under ``system.cfg.sim`` (the condition's settings), saved as ``name``.
    """
    from ..baseline import default_settings

    # A run keeps its own baseline: resuming scores children against the same J_LQR*
    # as the checkpointed parents, even if the default baseline changed meanwhile.
    base = run.baseline(name)
    if base is not None:
        if len(base.cost) != len(cases):
            raise ConfigError(
                f"'{run.path / (name + '.json')}' has {len(base.cost)} cases, the run {len(cases)}"
            )
        echo(f"baseline: the run's own ({run.path / (name + '.json')})")
    else:
        settings = default_settings(system, cases)
        if baseline_generations is not None:
            settings = replace(settings, generations=baseline_generations)
        base = computed_baseline(
            system, cases, settings, bars=bars, desc="baseline: optimal LQR per case"
        )
        run.save_baseline(base, name)
    write_baseline_csv(base, run.path / f"{name}.csv")
    sim = system.cfg.sim
    under = "" if name == "baseline" else f" (delay_steps = {sim.delay_steps})"
    echo(
        f"baseline{under}: mean optimal-LQR J = {base.cost.mean():.4f}, "
        f"settled {int(base.success.sum())}/{len(cases)}"
    )
    return base


def _ga_progress(
    bars: BarFactory,
) -> tuple[Callable[[Any, Any, int], None], Callable[[], None]]:
    """The GA bar, its time left priced by :class:`WorkClock` from each generation's
    seconds, simulated steps and evaluations."""
    bar = bars("GA", "gen")
    clock = WorkClock()

    def progress(state: Any, settings: Any, steps: int) -> None:
        clock.observe(state.generation, steps, state.evaluations)
        bar.update(
            state.generation,
            settings.generations,
            remaining=clock.remaining(settings.generations - state.generation),
            best=f"{state.best_score:.4f}",
            mean=f"{state.history[-1]['mean']:.4f}",
        )

    return progress, bar.close


def _best_controller_saver(
    run: Any,
    system: Any,
    shape: Any,
    genome: Any,
    settings: Any,
    n_cases: int,
    delays: tuple[int, ...] = (0,),
) -> Callable[[Any], None]:
    from ..artifacts import make_controller, save_controller

    def on_generation(state: Any) -> None:
        ctrl = make_controller(
            system,
            shape,
            genome.expand(state.best_genes)[0],
            training={
                "generation": state.generation,
                "score": state.best_score,
                "settings": asdict(settings),
                "n_cases": n_cases,
                "evaluations": state.evaluations,
                # The conditions the score is over: these delays, each under the
                # controller's [sim] settling rule (docs/conventions.md §9).
                "delay_steps": list(delays),
            },
        )
        save_controller(ctrl, run.path / "best_controller.json")

    return on_generation


RATIO_COLUMNS = (Column("case", int), Column("label", str), Column("ratio", float, ".6f"))
#: ``best_ratios.csv`` of a run for several delays: one row per (delay, case).
RANGE_RATIO_COLUMNS = (Column("delay_steps", int), *RATIO_COLUMNS)


def _write_results(
    run: Any,
    system: Any,
    shape: Any,
    genome: Any,
    cases: list[Any],
    base: Any,
    outcome: Any,
    settings: Any,
    t0: float,
    conditions: list[tuple[int, Any, Any]] | None = None,
) -> dict[str, Any]:
    """``summary.json``, ``best_ratios.csv``, ``history.png`` (and ``cma_stage.png``
    after a CMA-ES stage) of the best tree.

    ``conditions`` (``(delay, loop, baseline)`` each) of a run for several delays:
    the ratios of every condition, the summary's score their mean, with a line each.
    """
    from ..training import Evaluator

    best = genome.expand(outcome.state.best_genes)[0]
    if conditions is None:
        parts = Evaluator(system, shape, cases, base).condition_ratios(best)
        delays: list[int] = []
    else:
        pairs = [(loop, b) for _, loop, b in conditions]
        parts = Evaluator(system, shape, cases, None, conditions=pairs).condition_ratios(best)
        delays = [d for d, _, _ in conditions]
    ratios = np.concatenate([p[0] for p in parts])
    rows = [
        {"case": c.index, "label": c.label, "ratio": float(r)}
        for c, r in zip(cases, parts[0][0], strict=True)
    ]
    if delays:
        rows = [
            {"delay_steps": d, "case": c.index, "label": c.label, "ratio": float(r)}
            for d, p in zip(delays, parts, strict=True)
            for c, r in zip(cases, p[0], strict=True)
        ]
        write_table(run.path / "best_ratios.csv", RANGE_RATIO_COLUMNS, rows)
    else:
        write_table(run.path / "best_ratios.csv", RATIO_COLUMNS, rows)
    stage = run.path / CMA_HISTORY
    try:
        from ..plots import plot_cma_stage, plot_training_history

        plot_training_history(run.path / "history.csv", run.path / "history.png")
        if stage.is_file():
            plot_cma_stage(stage, run.path / "cma_stage.png")
    except ImportError:
        pass
    summary = summarise(outcome.state, ratios, time.monotonic() - t0, settings)
    if "cma" in summary and stage.is_file():
        evals, best, events = read_cma_history(stage)
        # Where waiting stopped paying: the budget a stage of this seed needed.
        summary["cma"]["plateau_evaluations"] = stage_plateau(evals, best, PLATEAU_TOL)
        summary["cma"]["plateau_tol"] = PLATEAU_TOL
        summary["cma"]["events"] = [{"evaluations": d, "event": e} for d, e in events]
    if delays:
        summary["conditions"] = [
            {
                "delay_steps": d,
                "score": float(p[0].mean()),
                "cases_below_one": int(np.sum(p[0] < 1.0)),
                "baseline_settled": int(np.sum(b.success)),
            }
            for d, p, (_, _, b) in zip(delays, parts, conditions or [], strict=True)
        ]
    summary["interrupted"] = outcome.interrupted
    atomic_write_json(run.path / "summary.json", summary)
    return summary


def _conditions(
    run: Any,
    system: Any,
    shape: Any,
    cases: list[Any],
    base: Any,
    delays: tuple[int, ...],
    baseline_generations: int | None,
    echo: Echo,
    bars: BarFactory,
) -> list[tuple[int, Any, Any]] | None:
    """``(delay, GF-LQR loop, baseline)`` per delay of a run for several (``None`` for one).

    Each delay's baseline is optimised under that delay (its own cache entry, its own
    file in the run); the first delay's is ``base``.
    """
    from ..loop import ClosedLoop

    if len(delays) == 1:
        return None
    out = [(delays[0], ClosedLoop.gflqr(system, shape), base)]
    for d in delays[1:]:
        # The same arm under the condition's [sim]: the baseline's cache key and its
        # static-LQR loop both read system.cfg.
        sim_d = replace(system.cfg.sim, delay_steps=d)
        sys_d = replace(system, cfg=replace(system.cfg, sim=sim_d))
        b = _baseline(run, sys_d, cases, baseline_generations, echo, bars, baseline_name(delays, d))
        out.append((d, ClosedLoop.gflqr(system, shape, sim=sim_d), b))
    return out


def train(request: TrainRequest, *, echo: Echo = print, bars: BarFactory = no_bars) -> TrainResult:
    """Run (or resume) a training job; see ``gflqr-cas train --help``.

    Returns the run directory, its summary and whether Ctrl-C/SIGTERM stopped it
    (then the checkpoint holds the last complete generation).
    """
    t0 = time.monotonic()
    from ..genome import Genome
    from ..training import run_training

    request.check()
    # Every check runs before anything is created or locked (rundir refuses, by name,
    # a resumed run's setting that would change its results).
    start: np.ndarray | None = None  # a resumed run holds its own in the checkpoint
    if request.resume_dir is not None:
        run, sim, delays = _resume_run(request)
    else:
        cfg = model_config(request.config_path, request.urdf, request.gravity, request.tau_max)
        sim, delays = resolve_conditions(request, cfg, None)
        run, start = _open_new_run(request, replace(cfg, sim=sim), delays)
    with run:
        settings, cfg, shape = run.settings, run.config, run.shape
        system = build(cfg)
        cases = _cases(system, run.n_cases)
        echo(f"run directory = {run.path}")
        if start is not None:
            echo(f"starting from {request.start_from} (kept as {run.path / START_CONTROLLER})")
        if len(delays) > 1 or sim.delay_steps or sim.settling != "first":
            echo(
                f"deployment settings: delay_steps {', '.join(map(str, delays))}, "
                f"settling = {sim.settling}"
                + (f" (hold_time {sim.hold_time:g} s)" if sim.settling == "hold" else "")
            )
        base = _baseline(run, system, cases, run.baseline_generations, echo, bars)
        conditions = _conditions(
            run, system, shape, cases, base, delays, run.baseline_generations, echo, bars
        )
        genome = Genome(shape, settings.symmetry)
        if settings.symmetry != "none" and any(g != 0.0 for g in cfg.plant.gravity):
            echo(
                f"note: --symmetry {settings.symmetry} assumes mirror-image cases behave "
                "alike, which gravity breaks; --symmetry none searches the full tree"
            )
        progress, close_bar = _ga_progress(bars)
        cma_bar = bars("CMA-ES", "eval")

        cma_clock = WorkClock()

        def cma_progress(done: int, total: int, best: float, steps: int) -> None:
            # The bar counts evaluations: each is one unit of its position.
            cma_clock.observe(done, steps, done)
            cma_bar.update(
                done, total, remaining=cma_clock.remaining(total - done), best=f"{best:.4f}"
            )

        with dask_pool(request.dask_address) as map_fn:
            try:
                outcome = run_training(
                    system,
                    shape,
                    cases,
                    base,
                    settings,
                    run.path,
                    resume=run.resumed,
                    map=map_fn,
                    progress=progress,
                    on_generation=_best_controller_saver(
                        run, system, shape, genome, settings, len(cases), delays
                    ),
                    conditions=[(loop, b) for _, loop, b in conditions] if conditions else None,
                    cma_progress=cma_progress,
                    start=start,
                )
            finally:
                cma_bar.close()
                close_bar()
        summary = _write_results(
            run, system, shape, genome, cases, base, outcome, settings, t0, conditions
        )
    state_word = "interrupted at" if outcome.interrupted else "finished"
    echo(f"{state_word} generation {outcome.state.generation}/{settings.generations}")
    paper = "paper" if system.n == 2 else "paper, 2-joint arm"
    echo(f"score = {summary['score']:.4f} ({paper}: {PAPER_SCORE})")
    echo(
        f"cases below 1 = {summary['cases_below_one']}/{len(cases)} "
        f"({paper}: {PAPER_CASES_BELOW_ONE}/{PAPER_N_CASES})"
    )
    echo(f"controller = {run.path / 'best_controller.json'}")
    if outcome.interrupted:
        echo(f"resume with: gflqr-cas train --resume {run.path}")
    return TrainResult(run.path, summary, outcome.interrupted)
