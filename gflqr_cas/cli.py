"""Command line: thin, lazy imports, no numerics (fmpy's command_line.py shape).

Every toolkit error is printed as one line ``gflqr-cas: error: ...`` with a non-zero
exit status; tracebacks are for bugs only.
"""

from __future__ import annotations

import json
import sys
from typing import Any

import click


def _floats(text: str, n: int, what: str) -> list[float]:
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        raise click.BadParameter(
            f"{what} must be {n} comma-separated numbers, got '{text}'"
        ) from None
    if len(values) != n:
        raise click.BadParameter(f"{what} must be {n} comma-separated numbers, got '{text}'")
    return values


def _print_values(values: dict[str, Any], as_json: bool) -> None:
    if as_json:
        click.echo(json.dumps(values, indent=2))
        return
    for key, value in values.items():
        if isinstance(value, float):
            click.echo(f"{key} = {value:.6g}")
        else:
            click.echo(f"{key} = {value}")


@click.group()
@click.version_option(package_name="gflqr-cas")
def cli() -> None:
    """Genetic Fuzzy-LQR control for planar manipulators."""


_model_options = [
    click.option("--config", "config_path", type=click.Path(), help="TOML configuration file."),
    click.option(
        "--urdf", help="URDF path or erd:<name> (example-robot-data); default: the paper's arm."
    ),
    click.option("--gravity", help="Gravity vector gx,gy,gz in m/s^2 (default 0,0,0: space)."),
    click.option("--tau-max", help="Torque limits t1,t2 in N m (default: the URDF efforts)."),
]


def model_options(f: Any) -> Any:
    """Options shared by every command that builds the arm."""
    for opt in reversed(_model_options):
        f = opt(f)
    return f


def _config(
    config_path: str | None, urdf: str | None, gravity: str | None, tau_max: str | None
) -> Any:
    from dataclasses import replace

    from .config import load_config

    cfg = load_config(config_path)
    plant = cfg.plant
    if urdf:
        plant = replace(plant, urdf=urdf)
    if gravity:
        gx, gy, gz = _floats(gravity, 3, "--gravity")
        plant = replace(plant, gravity=(gx, gy, gz))
    if tau_max:
        plant = replace(plant, tau_max=tuple(_floats(tau_max, 2, "--tau-max")))
    return replace(cfg, plant=plant)


@cli.command()
@click.option("--start", required=True, help="Initial joint angles in degrees, e.g. 180,0.")
@click.option("--target", required=True, help="Target joint angles in degrees, e.g. 90,45.")
@click.option("--q", "q_text", required=True, help="LQR state weights q1,q2,q3,q4.")
@click.option("--json", "as_json", is_flag=True, help="Print JSON instead of name = value lines.")
@click.option("--plot", type=click.Path(), help="Save a plot of states and torques here.")
@model_options
def simulate(
    start: str,
    target: str,
    q_text: str,
    as_json: bool,
    plot: str | None,
    config_path: str | None,
    urdf: str | None,
    gravity: str | None,
    tau_max: str | None,
) -> None:
    """Simulate one static-LQR closed loop and print Ts, IAC1, IAC2, J and success."""
    import numpy as np

    start_deg = _floats(start, 2, "--start")
    target_deg = _floats(target, 2, "--target")
    q = _floats(q_text, 4, "--q")
    cfg = _config(config_path, urdf, gravity, tau_max)

    from .controller import lqr_gain, parse_q, static_gain_steps
    from .dynamics import build_system
    from .rollout import simulate as run

    system = build_system(cfg)
    qv = parse_q(q, 2 * system.n)
    x0 = np.r_[np.radians(start_deg), 0.0, 0.0]
    xstar = np.r_[np.radians(target_deg), 0.0, 0.0]
    K = lqr_gain(system, xstar, qv)
    steps = static_gain_steps(system)
    result = run(
        steps,
        x0,
        xstar,
        K.ravel(order="F"),
        system.dyn.nominal_params,
        cfg.sim,
        system.tau_max,
    )
    _print_values(result.summary(), as_json)
    if plot:
        from .plots import plot_trajectories

        plot_trajectories(
            {"static LQR": result},
            xstar,
            cfg.sim.dt,
            plot,
            title=f"({start}) -> ({target}) deg, Q = diag({q_text})",
        )
        if not as_json:
            click.echo(f"plot = {plot}")


def _progress_bar(total: int, desc: str) -> Any:
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit="gen", dynamic_ncols=True, file=sys.stderr)


@cli.command()
@click.option("--grid", type=int, help="Grid points per log10 axis for the initial scan [7].")
@click.option("--starts", type=int, help="Concurrent CMA-ES searches per case [8].")
@click.option("--popsize", type=int, help="Initial CMA-ES population (IPOP restarts grow it) [16].")
@click.option(
    "--generations", type=int, help="CMA-ES budget per case, in generations per search [150]."
)
@click.option("--polish-generations", type=int, help="Final local CMA-ES generations [40].")
@click.option("--no-pool", is_flag=True, help="Do not share winning weights between cases.")
@click.option("--seed", type=int, help="Optimiser seed [1].")
@click.option("--csv", "csv_path", type=click.Path(), help="Write the table as CSV here.")
@click.option("--no-cache", is_flag=True, help="Recompute even if a cached baseline exists.")
@model_options
def baseline(
    grid: int | None,
    starts: int | None,
    popsize: int | None,
    generations: int | None,
    polish_generations: int | None,
    no_pool: bool,
    seed: int | None,
    csv_path: str | None,
    no_cache: bool,
    config_path: str | None,
    urdf: str | None,
    gravity: str | None,
    tau_max: str | None,
) -> None:
    """Per-case optimal static LQR for the training cases (cached on disk).

    With no options this is exactly the baseline ``train`` uses (same cache entry).
    """
    from dataclasses import replace

    from .baseline import BaselineSettings, compute_baseline
    from .dynamics import build_system

    cfg = _config(config_path, urdf, gravity, tau_max)
    system = build_system(cfg)
    given: dict[str, Any] = {
        "grid": grid,
        "starts": starts,
        "popsize": popsize,
        "generations": generations,
        "polish_generations": polish_generations,
        "seed": seed,
    }
    try:
        settings = replace(
            BaselineSettings(),
            pool=not no_pool,
            **{k: v for k, v in given.items() if v is not None},
        )
    except ValueError as exc:
        raise click.UsageError(str(exc)) from None
    bar = _progress_bar(settings.progress_total, "baseline (CMA-ES)")

    def progress(done: int, total: int) -> None:
        bar.n = done
        bar.refresh()

    base = compute_baseline(system, settings=settings, cache=not no_cache, progress=progress)
    bar.close()
    click.echo(base.table())
    if csv_path:
        base.write_csv(csv_path)
        click.echo(f"csv = {csv_path}")


@cli.command()
@click.option(
    "--preset",
    type=click.Choice(["default", "quick", "paper"]),
    help="Search preset (default: default; paper: the paper's GA).",
)
@click.option("--pop-size", type=int, help="Chromosomes per population (island).")
@click.option("--islands", type=int, help="Number of populations.")
@click.option("--generations", type=int, help="Generations (in total, also when resuming).")
@click.option("--seed", type=int, help="Random seed.")
@click.option(
    "--symmetry",
    type=click.Choice(["none", "odd", "even"]),
    help="Search only mirror-symmetric trees (odd or even bids; default: none, the full tree).",
)
@click.option(
    "--out", "out_dir", type=click.Path(), help="Run directory (default runs/train-<time>)."
)
@click.option(
    "--resume", "resume_dir", type=click.Path(), help="Continue the run in this directory."
)
@click.option("--dask", "dask_address", help="Evaluate on a Dask cluster at this address.")
@click.option("--cases", "n_cases", type=int, help="Train on the first N cases only (smoke tests).")
@click.option(
    "--baseline-generations",
    type=int,
    default=None,
    help="CMA-ES generations of the per-case LQR baseline (default: the baseline's own).",
)
@model_options
def train(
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
    config_path: str | None,
    urdf: str | None,
    gravity: str | None,
    tau_max: str | None,
) -> None:
    """Train a GF-LQR tree with the island GA against per-case optimal LQR."""
    from .pipeline import run_train_command

    run_train_command(
        preset=preset,
        pop_size=pop_size,
        islands=islands,
        generations=generations,
        seed=seed,
        symmetry=symmetry,
        out_dir=out_dir,
        resume_dir=resume_dir,
        dask_address=dask_address,
        n_cases=n_cases,
        baseline_generations=baseline_generations,
        cfg=_config(config_path, urdf, gravity, tau_max),
        config_path=config_path,
        echo=click.echo,
        progress_bar=_progress_bar,
    )


@cli.command()
@click.argument("controller", type=click.Path())
@click.option("--trace", is_flag=True, help="Also simulate one case and write a per-step CSV.")
@click.option("--start", default="180,0", show_default=True, help="Trace start angles (deg).")
@click.option("--target", default="90,45", show_default=True, help="Trace target angles (deg).")
@click.option(
    "-o", "--out", "out_path", default="trace.csv", show_default=True, help="Trace CSV path."
)
def explain(controller: str, trace: bool, start: str, target: str, out_path: str) -> None:
    """Print a controller's rule bases as auditable tables; optionally trace one run."""
    from . import explain as ex
    from .workflows import controller_and_system

    ctrl, system = controller_and_system(controller)
    click.echo(ex.explain_text(ctrl))
    if trace:
        tr = ex.compute_trace(
            system, ctrl, _floats(start, 2, "--start"), _floats(target, 2, "--target")
        )
        ex.write_trace(tr, ctrl.shape, out_path)
        _print_values(tr.result.summary(), False)
        click.echo(f"trace = {out_path}")


@cli.command()
@click.argument("controller", type=click.Path())
@click.option(
    "-o", "--out", "out_dir", default="figures", show_default=True, help="Output directory."
)
@click.option("--run", "run_dir", type=click.Path(), help="Training run directory (history).")
@click.option("--robustness", "rob_dir", type=click.Path(), help="Robustness study directory.")
def plot(controller: str, out_dir: str, run_dir: str | None, rob_dir: str | None) -> None:
    """Figures of SPEC §8: surfaces, single-case comparison, history, robustness."""
    from pathlib import Path

    from .workflows import figures_job

    made = figures_job(
        controller,
        Path(out_dir),
        Path(run_dir) if run_dir else None,
        Path(rob_dir) if rob_dir else None,
    )
    for name, path in made.items():
        click.echo(f"{name} = {path}")


@cli.command()
@click.argument("controller", type=click.Path())
@click.option("--preset", type=click.Choice(["paper"]), help="paper: 11,376 draws per case.")
@click.option("--draws-per-case", type=int, help="Plant draws per case (default 200).")
@click.option(
    "--spread", default=0.10, show_default=True, help="Relative spread of masses and lengths."
)
@click.option("--seed", default=0, show_default=True, help="Seed of the draws.")
@click.option("--out", "out_dir", help="Study directory (default runs/robustness-<time>).")
@click.option("--resume", "resume_dir", help="Continue the study in this directory.")
@click.option("--dask", "dask_address", help="Evaluate on a Dask cluster at this address.")
def robustness(
    controller: str,
    preset: str | None,
    draws_per_case: int | None,
    spread: float,
    seed: int,
    out_dir: str | None,
    resume_dir: str | None,
    dask_address: str | None,
) -> None:
    """Monte Carlo robustness study: GF-LQR against optimal static LQR on the same plants."""
    import json
    import time
    from pathlib import Path

    from .robustness import PAPER_DRAWS_PER_CASE, StudySettings, format_statistics
    from .workflows import robustness_job

    if resume_dir:
        study = Path(resume_dir)
        meta = study / "study.json"
        if not meta.is_file():
            raise click.BadParameter(
                f"'{study}' is not a robustness study directory (no study.json)"
            )
        settings = StudySettings(**json.loads(meta.read_text())["settings"])
    else:
        n = draws_per_case or (PAPER_DRAWS_PER_CASE if preset == "paper" else 200)
        if n < 1:
            raise click.BadParameter("--draws-per-case must be positive")
        if not 0 <= spread < 1:
            raise click.BadParameter("--spread must be in [0, 1)")
        settings = StudySettings(draws_per_case=n, spread=spread, seed=seed)
        study = (
            Path(out_dir)
            if out_dir
            else Path("runs") / f"robustness-{time.strftime('%Y%m%d-%H%M%S')}"
        )
    click.echo(f"study directory = {study}")
    map_fn, client = (None, None)
    if dask_address:
        from .distributed import dask_map

        map_fn, client = dask_map(dask_address)
    from tqdm import tqdm

    bar = tqdm(total=0, desc="robustness chunks", unit="chunk", file=sys.stderr, dynamic_ncols=True)

    def progress(done: int, total: int) -> None:
        bar.total = total
        bar.n = done
        bar.refresh()

    try:
        stats = robustness_job(controller, study, settings, map=map_fn, progress=progress)
    finally:
        bar.close()
        if client is not None:
            client.close()
    click.echo(format_statistics(stats))
    click.echo(f"wall time = {stats['wall_seconds']} s for {stats['runs']} runs")


@cli.command()
@click.argument("run_dir", type=click.Path())
@click.option("--robustness", "rob_dir", type=click.Path(), help="Robustness study directory.")
@click.option(
    "--controller", "ctrl_path", type=click.Path(), help="Controller (default: the run's best)."
)
@click.option(
    "-o", "--out", "out_dir", type=click.Path(), help="Output directory (default RUN_DIR/report)."
)
def report(run_dir: str, rob_dir: str | None, ctrl_path: str | None, out_dir: str | None) -> None:
    """One Markdown and one self-contained HTML report of a run."""
    from pathlib import Path

    from .workflows import report_job

    md, page = report_job(
        Path(run_dir),
        Path(out_dir) if out_dir else None,
        Path(rob_dir) if rob_dir else None,
        Path(ctrl_path) if ctrl_path else None,
    )
    click.echo(f"markdown = {md}")
    click.echo(f"html = {page}")


@cli.command("export-fmu")
@click.argument("controller", type=click.Path())
@click.option("-o", "--out", "out_path", required=True, type=click.Path(), help="Output .fmu file.")
@click.option(
    "--fmi-version",
    type=click.Choice(["2", "3"]),
    default="2",
    show_default=True,
    help="FMI version of the co-simulation FMU.",
)
@click.option("--plant", is_flag=True, help="Export the arm's dynamics (RK4 inside) instead.")
def export_fmu(controller: str, out_path: str, fmi_version: str, plant: bool) -> None:
    """Export the trained controller (or, with --plant, the arm) as an FMU."""
    from .fmu import export_controller_file

    path = export_controller_file(controller, out_path, fmi_version=int(fmi_version), plant=plant)
    click.echo(f"fmu = {path}")


@cli.command("validate-fmu")
@click.argument("fmu_path", type=click.Path())
@click.option("--json", "as_json", is_flag=True, help="Print JSON.")
def validate_fmu(fmu_path: str, as_json: bool) -> None:
    """fmpy validation plus closed-loop co-simulation on the 88 cases against the toolkit."""
    from .fmu import check_fmu

    report = check_fmu(fmu_path)
    _print_values(report.summary(), as_json)
    if not report.ok:
        raise click.exceptions.Exit(1)


@cli.command()
@click.argument("controller", type=click.Path())
@click.option(
    "-o", "--out", "out_path", required=True, type=click.Path(), help="Output controller."
)
@click.option("--sweeps", default=3, show_default=True, help="Passes over all genes (at most).")
@click.option("--seed", default=0, show_default=True, help="Seed of the gene order.")
def polish(controller: str, out_path: str, sweeps: int, seed: int) -> None:
    """Greedy local search on a trained controller's genes (a memetic polish)."""
    from pathlib import Path

    from .pipeline import polish_command

    polish_command(
        Path(controller),
        Path(out_path),
        sweeps=sweeps,
        seed=seed,
        echo=click.echo,
        progress_bar=_progress_bar,
    )


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``gflqr-cas`` console script."""
    from .errors import GflqrError

    try:
        cli.main(args=argv, prog_name="gflqr-cas", standalone_mode=False)
    except click.exceptions.Exit as exc:
        return int(exc.exit_code)
    except click.exceptions.Abort:
        click.echo("gflqr-cas: interrupted", err=True)
        return 130
    except click.ClickException as exc:
        click.echo(f"gflqr-cas: error: {exc.format_message()}", err=True)
        return exc.exit_code
    except GflqrError as exc:
        click.echo(f"gflqr-cas: error: {exc}", err=True)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
