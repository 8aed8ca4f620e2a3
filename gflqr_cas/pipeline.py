"""The main job end to end: settings → baseline → GA → run directory with results.

Kept out of ``cli.py`` (which only parses) so that tests and notebooks can run the
same job. A run directory holds ``config.json`` (every setting), ``checkpoint.pkl``
(after every generation), ``baseline.json`` (the run's own J_LQR*, reused on resume),
``history.csv``, ``best_controller.json`` (the best tree so far, as a controller
file), ``history.png`` and ``summary.json``.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict, fields, replace
from pathlib import Path
from typing import Any

import numpy as np
import tomllib

from .artifacts import make_controller, save_controller
from .baseline import Baseline, BaselineSettings, compute_baseline
from .config import Config
from .dynamics import build_system
from .errors import ConfigError
from .fuzzy import TreeShape
from .genome import Genome
from .scenarios import training_cases
from .training import (
    PRESETS,
    GASettings,
    GAState,
    dump_json,
    load_checkpoint,
    run_training,
)

PAPER_SCORE = 0.815
PAPER_CASES_BELOW_ONE = 86


def _train_table(config_path: str | None) -> dict[str, Any]:
    if not config_path:
        return {}
    data = tomllib.loads(Path(config_path).read_text())
    table = data.get("train", {})
    if not isinstance(table, dict):
        raise ConfigError("[train] must be a table")
    known = {"preset", *(f.name for f in fields(GASettings))}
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
) -> GASettings:
    """Preset, then the run's saved settings, then the TOML [train] table, then flags."""
    table = _train_table(config_path)
    name = preset or table.get("preset") or "default"
    if name not in PRESETS:
        raise ConfigError(f"unknown preset '{name}'; known: {', '.join(PRESETS)}")
    values = asdict(PRESETS[name])
    if previous:
        # A resumed run is what it was; a setting its config.json predates has the
        # value it had then (the dataclass default), not the preset's.
        values = asdict(GASettings())
        values.update({k: previous[k] for k in values if k in previous})
    values.update({k: v for k, v in table.items() if k != "preset"})
    values.update({k: v for k, v in overrides.items() if v is not None})
    try:
        return GASettings(**values)
    except (TypeError, ValueError) as exc:
        raise ConfigError(str(exc)) from exc


def summarise(
    state: GAState, ratios: np.ndarray, seconds: float, settings: GASettings
) -> dict[str, Any]:
    """Headline figures of a run, beside the paper's."""
    return {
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


def run_train_command(
    *,
    preset: str | None,
    pop_size: int | None,
    islands: int | None,
    generations: int | None,
    seed: int | None,
    symmetry: str | None,
    out_dir: str | None,
    resume_dir: str | None,
    dask_address: str | None,
    n_cases: int | None,
    baseline_generations: int | None,
    cfg: Config,
    config_path: str | None,
    echo: Callable[[str], None],
    progress_bar: Callable[[int, str], Any],
) -> Path:
    """``gflqr-cas train``: see the command's help."""
    import json

    previous: dict[str, Any] | None = None
    if resume_dir:
        run_dir = Path(resume_dir)
        saved = run_dir / "config.json"
        if not saved.is_file():
            raise ConfigError(f"'{run_dir}' is not a training run directory (no config.json)")
        meta = json.loads(saved.read_text())
        previous = meta["ga"]
        n_cases = meta.get("n_cases")
        baseline_generations = meta.get("baseline_generations", baseline_generations)
        load_checkpoint(run_dir)  # fail early, with its message, if it is unusable
    else:
        stamp = time.strftime("%Y%m%d-%H%M%S")
        run_dir = Path(out_dir) if out_dir else Path("runs") / f"train-{stamp}"
        if (run_dir / "checkpoint.pkl").exists():
            raise ConfigError(
                f"'{run_dir}' already holds a run; use --resume {run_dir} to continue it"
            )
    settings = resolve_settings(
        preset,
        {
            "pop_size": pop_size,
            "islands": islands,
            "generations": generations,
            "seed": seed,
            "symmetry": symmetry,
        },
        config_path,
        previous,
    )
    if previous is not None:
        # Only the number of generations may change when a run goes on; a setting the
        # run's config.json predates had its dataclass default, as in resolve_settings.
        defaults = asdict(GASettings())
        for key in (f.name for f in fields(GASettings) if f.name != "generations"):
            was = previous.get(key, defaults[key])
            if getattr(settings, key) != was:
                raise ConfigError(
                    f"--resume continues the run as it was: its {key} is {was!r}, "
                    f"not {getattr(settings, key)!r}"
                )
    system = build_system(cfg)
    cases = training_cases(cfg.cases)
    if n_cases is not None:
        if not 1 <= n_cases <= len(cases):
            raise ConfigError(f"--cases must be between 1 and {len(cases)}, got {n_cases}")
        cases = cases[:n_cases]
    shape = TreeShape()
    run_dir.mkdir(parents=True, exist_ok=True)
    dump_json(
        {
            "ga": asdict(settings),
            "config": cfg.to_dict(),
            "tree_shape": asdict(shape),
            "n_cases": n_cases,
            "baseline_generations": baseline_generations,
        },
        run_dir / "config.json",
    )
    echo(f"run directory = {run_dir}")

    # A run keeps its own baseline: resuming scores children against the same J_LQR*
    # as the checkpointed parents, even if the default baseline changed meanwhile.
    saved_base = run_dir / "baseline.json"
    if resume_dir and saved_base.is_file():
        base = Baseline.from_json(json.loads(saved_base.read_text()))
        if len(base.cost) != len(cases):
            raise ConfigError(f"'{saved_base}' has {len(base.cost)} cases, the run {len(cases)}")
        echo(f"baseline: the run's own ({saved_base})")
    else:
        bsettings = BaselineSettings()
        if baseline_generations is not None:
            bsettings = replace(bsettings, generations=baseline_generations)
        bar = progress_bar(bsettings.progress_total, "baseline: optimal LQR per case")

        def bprog(done: int, total: int) -> None:
            bar.n = done
            bar.refresh()

        base = compute_baseline(system, cases, bsettings, progress=bprog)
        bar.close()
        dump_json(base.to_json(), saved_base)
    base.write_csv(run_dir / "baseline.csv")
    echo(
        f"baseline: mean optimal-LQR J = {base.cost.mean():.4f}, "
        f"settled {int(base.success.sum())}/{len(cases)}"
    )

    map_fn = None
    client = None
    if dask_address:
        from .distributed import dask_map

        map_fn, client = dask_map(dask_address)

    gbar = progress_bar(settings.generations, "GA")

    def progress(state: GAState, s: GASettings) -> None:
        if gbar.n == 0 and state.generation > 0:
            # Resumed: rate and time left count from here, not from generation 0.
            gbar.reset(total=s.generations)
            gbar.initial = state.generation
        gbar.n = state.generation
        last = state.history[-1]
        gbar.set_postfix(best=f"{state.best_score:.4f}", mean=f"{last['mean']:.4f}", refresh=False)
        gbar.refresh()

    genome = Genome(shape, settings.symmetry)
    if settings.symmetry != "none" and any(g != 0.0 for g in cfg.plant.gravity):
        echo(
            f"note: --symmetry {settings.symmetry} assumes mirror-image cases behave alike, "
            "which gravity breaks; --symmetry none searches the full tree"
        )

    def on_generation(state: GAState) -> None:
        ctrl = make_controller(
            system,
            shape,
            genome.expand(state.best_genes)[0],
            training={
                "generation": state.generation,
                "score": state.best_score,
                "settings": asdict(settings),
                "n_cases": len(cases),
                "evaluations": state.evaluations,
            },
        )
        save_controller(ctrl, run_dir / "best_controller.json")

    try:
        outcome = run_training(
            system,
            shape,
            cases,
            base,
            settings,
            run_dir,
            resume=resume_dir is not None,
            map=map_fn,
            progress=progress,
            on_generation=on_generation,
        )
    finally:
        gbar.close()
        if client is not None:
            client.close()
    from .training import Evaluator

    best = genome.expand(outcome.state.best_genes)[0]
    ratios = Evaluator(system, shape, cases, base).ratios(best)[0]
    summary = summarise(outcome.state, ratios, outcome.seconds, settings)
    summary["interrupted"] = outcome.interrupted
    dump_json(summary, run_dir / "summary.json")
    np.savetxt(
        run_dir / "best_ratios.csv", ratios, delimiter=",", header="J/J_LQR* per case", fmt="%.6f"
    )
    try:
        from .plots import plot_training_history

        plot_training_history(run_dir / "history.csv", run_dir / "history.png")
    except ImportError:
        pass
    state_word = "interrupted at" if outcome.interrupted else "finished"
    echo(f"{state_word} generation {outcome.state.generation}/{settings.generations}")
    echo(f"score = {summary['score']:.4f} (paper: {PAPER_SCORE})")
    echo(
        f"cases below 1 = {summary['cases_below_one']}/{len(cases)} "
        f"(paper: {PAPER_CASES_BELOW_ONE}/88)"
    )
    echo(f"controller = {run_dir / 'best_controller.json'}")
    if outcome.interrupted:
        echo(f"resume with: gflqr-cas train --resume {run_dir}")
        raise SystemExit(130)
    return run_dir


def polish_command(
    controller_path: Path,
    out_path: Path,
    *,
    sweeps: int,
    seed: int,
    echo: Callable[[str], None],
    progress_bar: Callable[[int, str], Any],
) -> Path:
    """``gflqr-cas polish``: local search from a trained controller, saved as a new file."""
    from .artifacts import load_controller
    from .training import Evaluator, local_search

    ctrl = load_controller(controller_path)
    system = build_system(ctrl.config)
    n_cases = ctrl.training.get("n_cases")
    cases = training_cases(ctrl.config.cases)
    if isinstance(n_cases, int) and n_cases < len(cases):
        cases = cases[:n_cases]
    base = compute_baseline(system, cases)
    evaluator = Evaluator(system, ctrl.shape, cases, base)
    bar = progress_bar(sweeps * ctrl.shape.n_genes, "polish (genes tried)")

    def progress(done: int, total: int, score: float) -> None:
        bar.total = total
        bar.n = done
        bar.set_postfix(score=f"{score:.4f}", refresh=False)
        bar.refresh()

    t0 = time.monotonic()
    genes, score, history = local_search(
        ctrl.shape, evaluator, ctrl.genes, sweeps=sweeps, seed=seed, progress=progress
    )
    bar.close()
    ratios = evaluator.ratios(genes)[0]
    training = dict(ctrl.training)
    training["polish"] = {
        "from": str(controller_path),
        "sweeps": len(history) - 1,
        "seed": seed,
        "scores": history,
        "seconds": round(time.monotonic() - t0, 1),
    }
    training["score"] = score
    save_controller(make_controller(system, ctrl.shape, genes, training=training), out_path)
    echo(f"score = {history[0]:.4f} -> {score:.4f} after {len(history) - 1} sweeps")
    echo(f"cases below 1 = {int(np.sum(ratios < 1))}/{len(cases)}")
    echo(f"controller = {out_path}")
    return out_path
