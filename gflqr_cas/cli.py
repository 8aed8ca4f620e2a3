"""Command line: parse, call one job of :mod:`gflqr_cas.jobs`, print (fmpy's shape).

No numerics here; jobs are imported inside each command so that ``--help`` is fast.
Exit status: 0 success, 1 a toolkit or file error or a failed check, 2 a usage error,
130 interrupted. Every error is one line ``gflqr-cas: error: ...`` on standard error;
tracebacks are for bugs only.
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path
from typing import Any

import click

from .jobs.presets import DEFAULT_PRESET, PRESETS, describe


def _floats(text: str, n: int, what: str) -> list[float]:
    """``n`` comma-separated finite numbers, or a usage error naming ``what``."""
    from .config import comma_floats

    values = comma_floats(text) or []
    if len(values) != n:
        raise click.BadParameter(f"{what} must be {n} comma-separated numbers, got '{text}'")
    for i, v in enumerate(values):
        if not math.isfinite(v):
            raise click.BadParameter(f"{what}: value {i + 1} must be finite, got '{text}'")
    return values


def _opt_floats(text: str | None, n: int, what: str) -> list[float] | None:
    return _floats(text, n, what) if text else None


def _ints(text: str | None, what: str) -> tuple[int, ...] | None:
    """Comma-separated integers (``0,1``), or a usage error naming ``what``."""
    if text is None:
        return None
    try:
        return tuple(int(v) for v in text.split(","))
    except ValueError:
        raise click.BadParameter(f"{what} must be comma-separated integers, got '{text}'") from None


_settling_option = click.option(
    "--settling",
    type=click.Choice(["first", "hold"]),
    help="Settling rule: the paper's first touch of the band, or hold (stay in it for "
    "the hold time) [the [sim] table's, or the controller's: first].",
)
_hold_option = click.option(
    "--hold-time", type=float, help="Seconds a run must stay in the band under hold [2.0]."
)


def _path(text: str | None) -> Path | None:
    return Path(text) if text else None


def _print_values(
    values: dict[str, Any], as_json: bool, units: dict[str, str] | None = None
) -> None:
    units = units or {}
    if as_json:
        click.echo(json.dumps({**values, "units": units} if units else values, indent=2))
        return
    for key, value in values.items():
        unit = f" {units[key]}" if key in units else ""
        text = f"{value:.6g}" if isinstance(value, float) else str(value)
        click.echo(f"{key} = {text}{unit}")


def _echo(text: str) -> None:
    click.echo(text)


def _bars() -> Any:
    from .jobs.progress import terminal_bars

    return terminal_bars


@click.group()
@click.version_option(package_name="gflqr-cas")
def cli() -> None:
    """Genetic Fuzzy-LQR control for planar manipulators."""


_model_options = [
    click.option("--config", "config_path", type=click.Path(), help="TOML configuration file."),
    click.option(
        "--urdf",
        help="URDF path or erd:<name> (example-robot-data); default: the paper's arm. "
        "A URDF without effort limits needs --tau-max.",
    ),
    click.option("--gravity", help="Gravity vector gx,gy,gz in m/s^2 (default 0,0,0: space)."),
    click.option(
        "--tau-max",
        help="Torque limits in N m, one per joint, e.g. t1,t2 (default: the URDF efforts).",
    ),
]


def model_options(f: Any) -> Any:
    """Options shared by every command that builds the arm."""
    for opt in reversed(_model_options):
        f = opt(f)
    return f


def _joints(kw: dict[str, Any]) -> int:
    """Joints of the arm the model options name (sizes the per-joint options)."""
    from .jobs.common import joint_count

    return joint_count(kw.get("config_path"), kw.get("urdf"))


def _model(kw: dict[str, Any]) -> dict[str, Any]:
    """The model options as the jobs take them (parsed, checked)."""
    n = _joints(kw) if kw.get("tau_max") else 2
    return {
        "config_path": kw.pop("config_path"),
        "urdf": kw.pop("urdf"),
        "gravity": _opt_floats(kw.pop("gravity"), 3, "--gravity"),
        "tau_max": _opt_floats(kw.pop("tau_max"), n, "--tau-max"),
    }


@cli.command()
@click.option(
    "--start", required=True, help="Initial joint angles in degrees, one per joint, e.g. 180,0."
)
@click.option(
    "--target", required=True, help="Target joint angles in degrees, one per joint, e.g. 90,45."
)
@click.option(
    "--q",
    "q_text",
    required=True,
    help="LQR state weights, angles then rates (2 per joint), e.g. q1,q2,q3,q4.",
)
@click.option("--json", "as_json", is_flag=True, help="Print JSON instead of name = value lines.")
@click.option(
    "--plot", type=click.Path(), help="Save a plot of states and torques (.png if no suffix)."
)
@model_options
def simulate(
    start: str, target: str, q_text: str, as_json: bool, plot: str | None, **kw: Any
) -> int:
    """Simulate one static-LQR closed loop and print Ts, IAC1..IACn, J and success."""
    from .jobs.simulate import simulate as job

    n = _joints(kw)
    out = job(
        _floats(start, n, "--start"),
        _floats(target, n, "--target"),
        _floats(q_text, 2 * n, "--q"),
        plot=plot,
        **_model(kw),
    )
    _print_values(out.values, as_json, out.units)
    if out.plot is not None and not as_json:
        click.echo(f"plot = {out.plot}")
    return 0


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
@click.option(
    "--omega",
    type=float,
    help="Also start from the inertia-scaled weights at this bandwidth in rad/s (for arms "
    "of many joints, whose grid is coarse) [0: not].",
)
@click.option("--csv", "csv_path", type=click.Path(), help="Write the table as CSV here.")
@click.option("--no-cache", is_flag=True, help="Recompute even if a cached baseline exists.")
@click.option(
    "--delay-steps",
    type=int,
    help="Samples of computation delay of the torque (docs/conventions.md §9) [0].",
)
@_settling_option
@_hold_option
@model_options
def baseline(no_pool: bool, no_cache: bool, **kw: Any) -> int:
    """Per-case optimal static LQR for the training cases (cached on disk).

    With no options this is exactly the baseline ``train`` uses (same cache entry).
    """
    from .jobs.baseline import baseline as job

    model = _model(kw)
    out = job(pool=not no_pool, cache=not no_cache, bars=_bars(), **model, **kw)
    click.echo(out.baseline.table())
    if out.csv is not None:
        click.echo(f"csv = {out.csv}")
    return 0


@cli.command()
@click.option(
    "--preset",
    type=click.Choice(list(PRESETS)),
    help=f"Sizes preset (default: {DEFAULT_PRESET}).",
)
@click.option(
    "--pop-size", type=int, help=f"Chromosomes per population (island) [{describe('pop_size')}]."
)
@click.option("--islands", type=int, help=f"Number of populations [{describe('islands')}].")
@click.option(
    "--generations",
    type=int,
    help=f"Generations (in total, also when resuming) [{describe('generations')}].",
)
@click.option("--seed", type=int, help="Random seed [0].")
@click.option(
    "--symmetry",
    type=click.Choice(["none", "odd", "even"]),
    help="Search only mirror-symmetric trees (odd or even bids) or the full tree (none) "
    f"[the preset's: {describe('symmetry')}].",
)
@click.option(
    "--cma-evaluations",
    type=click.IntRange(min=0),
    help=f"Evaluations of the CMA-ES stage, 0 for none [{describe('cma_evaluations')}].",
)
@click.option(
    "--cma-sigma",
    type=click.FloatRange(min=0, max=1, min_open=True),
    help="Initial CMA-ES step, as a fraction of each gene's range [0.3; about 0.05 to "
    "refine a --start-from controller].",
)
@click.option(
    "--start-from",
    "start_from",
    type=click.Path(),
    help="Start from this trained controller: it is the first chromosome of generation "
    "0 and the centre of the CMA-ES stage (same tree; mirror-symmetric unless "
    "--symmetry none). A new run only; the run keeps a copy.",
)
@click.option(
    "--tree",
    type=click.Choice(["paper", "fine"]),
    help="Tree shape: the paper's, or 'fine' (beyond the paper: consequents and bounds "
    "on 1,001-level grids) [paper, or the preset's].",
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
@click.option(
    "--delay-steps",
    "delay_text",
    help="Samples of torque delay to train for; several (0,1) train one controller for "
    "all, each against its own baseline [0].",
)
@_settling_option
@_hold_option
@model_options
def train(
    out_dir: str | None,
    resume_dir: str | None,
    delay_text: str | None,
    start_from: str | None,
    **kw: Any,
) -> int:
    """Train a GF-LQR tree against per-case optimal LQR: a CMA-ES stage, then the island
    GA (the default preset), or the paper's GA alone (--preset paper)."""
    from .jobs.train import TrainRequest
    from .jobs.train import train as job

    request = TrainRequest(
        out_dir=_path(out_dir),
        resume_dir=_path(resume_dir),
        start_from=_path(start_from),
        delay_steps=_ints(delay_text, "--delay-steps"),
        **_model(kw),
        **kw,
    )
    result = job(request, echo=_echo, bars=_bars())
    return 130 if result.interrupted else 0


@cli.command()
@click.argument("controller", type=click.Path())
@click.option("--trace", is_flag=True, help="Also simulate one case and write a per-step CSV.")
@click.option(
    "--start", default=None, help="Trace start angles (deg) [180,0, further joints at 0]."
)
@click.option(
    "--target", default=None, help="Trace target angles (deg) [90,45, further joints at 0]."
)
@click.option(
    "-o", "--out", "out_path", default="trace.csv", show_default=True, help="Trace CSV path."
)
def explain(
    controller: str, trace: bool, start: str | None, target: str | None, out_path: str
) -> int:
    """Print a controller's rule bases as auditable tables; optionally trace one run."""
    from .jobs.common import joint_count
    from .jobs.explain import explain as job

    # The angles matter only with --trace; the controller file says how many joints.
    n = joint_count(controller=controller) if trace else 2
    rest = ",0" * (n - 2)
    start = start if start is not None else "180,0" + rest
    target = target if target is not None else "90,45" + rest
    out = job(
        controller,
        trace=trace,
        start_deg=_floats(start, n, "--start") if trace else (),
        target_deg=_floats(target, n, "--target") if trace else (),
        out_path=out_path,
    )
    click.echo(out.text)
    if out.summary is not None:
        _print_values(out.summary, False)
        click.echo(f"trace = {out.trace}")
    return 0


@cli.command()
@click.argument("controller", type=click.Path())
@click.option(
    "-o", "--out", "out_dir", default="figures", show_default=True, help="Output directory."
)
@click.option(
    "--run",
    "run_dir",
    type=click.Path(),
    help="Training run directory (its history.csv and cma_history.csv), or models/ for "
    "the shipped history.",
)
@click.option("--robustness", "rob_dir", type=click.Path(), help="Robustness study directory.")
def plot(controller: str, out_dir: str, run_dir: str | None, rob_dir: str | None) -> int:
    """Draw the figures (docs/conventions.md §8) and say which were skipped and why.

    Surfaces and the single-case comparison always; the training history (and the
    CMA-ES stage, for a run that had one) with --run; the robustness figure with
    --robustness.
    """
    from .jobs.figures import figures

    result = figures(controller, out_dir, _path(run_dir), _path(rob_dir))
    for name, path in result.made.items():
        click.echo(f"{name} = {path}")
    for name, reason in result.skipped.items():
        click.echo(f"{name}: not drawn, {reason}")
    return 0


@cli.command()
@click.argument("controller", type=click.Path())
@click.option("--preset", type=click.Choice(["paper"]), help="paper: 11,376 draws per case.")
@click.option("--draws-per-case", type=int, help="Plant draws per case [200].")
@click.option("--spread", type=float, help="Relative spread of masses and lengths [0.1].")
@click.option("--seed", type=int, help="Seed of the draws [0].")
@click.option("--out", "out_dir", help="Study directory (default runs/robustness-<time>).")
@click.option("--resume", "resume_dir", help="Continue the study in this directory.")
@click.option("--dask", "dask_address", help="Evaluate on a Dask cluster at this address.")
@click.option(
    "--delay-steps",
    type=int,
    help="Samples of computation delay of the torque [the controller's: 0].",
)
@click.option(
    "--noise",
    "noise_text",
    help="Measurement noise: standard deviations SIGMA_ANGLE,SIGMA_RATE in rad and rad/s "
    "of zero-mean Gaussian noise on the state the controllers measure [none].",
)
@_settling_option
@click.option(
    "--deployment",
    is_flag=True,
    help="Run four studies into --out (paper conditions, one-sample delay, noise, hold "
    "rule) and write one table (deployment.json, deployment.txt).",
)
def robustness(
    controller: str,
    out_dir: str | None,
    resume_dir: str | None,
    noise_text: str | None,
    deployment: bool,
    **kw: Any,
) -> int:
    """Monte Carlo robustness study: GF-LQR against optimal static LQR on the same plants."""
    from .jobs.robustness import StudyRequest, deployment_study
    from .jobs.robustness import robustness as job

    noise = _floats(noise_text, 2, "--noise") if noise_text else None
    request = StudyRequest(out_dir=_path(out_dir), resume_dir=_path(resume_dir), noise=noise, **kw)
    if deployment:
        table = deployment_study(controller, request, echo=_echo, bars=_bars())
        click.echo(table.text)
        return 0
    result = job(controller, request, echo=_echo, bars=_bars())
    stats = result.statistics
    click.echo(result.text)
    click.echo(f"wall time = {stats['wall_seconds']} s for {stats['runs']} runs")
    return 0


@cli.command()
@click.argument("run_dir", type=click.Path())
@click.option("--robustness", "rob_dir", type=click.Path(), help="Robustness study directory.")
@click.option(
    "--controller", "ctrl_path", type=click.Path(), help="Controller (default: the run's best)."
)
@click.option(
    "-o", "--out", "out_dir", type=click.Path(), help="Output directory (default RUN_DIR/report)."
)
@click.option(
    "--deployment",
    "dep_dir",
    type=click.Path(),
    help="Deployment studies directory (robustness --deployment): adds their table.",
)
@click.option(
    "--verify",
    "verify_dir",
    type=click.Path(),
    help="A certificate folder (gflqr-cas verify -o DIR): adds its checks and a link.",
)
@click.option(
    "--bound",
    "bound_path",
    type=click.Path(),
    help="A specialist bound file (benchmarks/specialist.py --all --out F); default: the "
    "package's for this tree and baseline, if one ships.",
)
def report(
    run_dir: str,
    rob_dir: str | None,
    ctrl_path: str | None,
    out_dir: str | None,
    dep_dir: str | None,
    verify_dir: str | None,
    bound_path: str | None,
) -> int:
    """One Markdown and one self-contained HTML report of a run."""
    from .jobs.report import report as job

    md, page = job(
        run_dir,
        out_dir,
        rob_dir,
        ctrl_path,
        deployment_dir=dep_dir,
        verify_dir=verify_dir,
        bound_path=bound_path,
    )
    click.echo(f"markdown = {md}")
    click.echo(f"html = {page}")
    return 0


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
def export_fmu(controller: str, out_path: str, fmi_version: str, plant: bool) -> int:
    """Export the trained controller (or, with --plant, the arm) as an FMU."""
    from .jobs.fmu import export_fmu as job

    path = job(controller, out_path, fmi_version=int(fmi_version), plant=plant)
    click.echo(f"fmu = {path}")
    return 0


@cli.command("validate-fmu")
@click.argument("fmu_path", type=click.Path())
@click.option("--json", "as_json", is_flag=True, help="Print JSON.")
@click.option(
    "--master",
    type=click.Choice(["sequential", "jacobi", "libcosim"]),
    help="Co-simulation master of the closed-loop check (default: the validator's); "
    "libcosim: the third-party parallel master (FMI 2, pip install 'gflqr-cas[masters]').",
)
def validate_fmu(fmu_path: str, as_json: bool, master: str | None) -> int:
    """fmpy validation, and for a controller FMU its closed loop on the training cases
    against the toolkit; exits 1 when a check fails."""
    from .jobs.fmu import validate_fmu as job

    result = job(fmu_path, master=master)
    if as_json:
        click.echo(json.dumps({**result.values, "checked": result.checked}, indent=2))
    else:
        for line in result.checked:
            click.echo(f"checked: {line}")
        _print_values(result.values, False)
    return 0 if result.passed else 1


@cli.command()
@click.argument("controller", type=click.Path())
@click.option(
    "-o", "--out", "out_path", required=True, type=click.Path(), help="Output controller."
)
@click.option("--sweeps", default=3, show_default=True, help="Passes over all genes (at most).")
@click.option("--seed", default=0, show_default=True, help="Seed of the gene order.")
@click.option(
    "--plant",
    "plants",
    multiple=True,
    help="Also polish on the arm scaled by these factors, k_m1,..,k_l1,.. (e.g. "
    "0.9,0.9,0.9,0.9, the light arm); repeatable. The score stays the nominal one.",
)
@click.option(
    "--symmetry",
    type=click.Choice(["none", "odd", "even"]),
    default="none",
    show_default=True,
    help="Move only the genes of this mirror-symmetric space (the default preset "
    "trains 'odd'), so the tree stays mirror-symmetric and each mirror class runs "
    "once; 'none' moves every gene.",
)
def polish(
    controller: str,
    out_path: str,
    sweeps: int,
    seed: int,
    plants: tuple[str, ...],
    symmetry: str,
) -> int:
    """Greedy local search on a trained controller's genes (a memetic polish)."""
    from .jobs.polish import polish as job

    r = job(
        controller,
        out_path,
        sweeps=sweeps,
        seed=seed,
        plants=plants,
        symmetry=symmetry,
        bars=_bars(),
    )
    click.echo(f"score = {r.before:.4f} -> {r.after:.4f} after {r.sweeps} sweeps")
    click.echo(f"cases below 1 = {r.cases_below_one}/{r.cases}")
    click.echo(f"controller = {r.path}")
    return 0


@cli.command()
@click.argument("controller", type=click.Path())
@click.option(
    "-o",
    "--out",
    "out_dir",
    default="verify",
    show_default=True,
    type=click.Path(),
    help="Folder for certificate.json, certificate.md, figures and the worst cases.",
)
@click.option(
    "--preset",
    type=click.Choice(["default", "quick"]),
    default="default",
    show_default=True,
    help="Sizes of the checks (default: minutes on 2 cores; quick: seconds).",
)
def verify(controller: str, out_dir: str, preset: str) -> int:
    """Stability certificates and a falsifier; exits 1 when an enforced check fails."""
    from .jobs.verify import verify as job

    r = job(controller, out_dir, preset=preset, bars=_bars())
    for line in r.verdicts:
        click.echo(line)
    for line in r.failures:
        click.echo(f"failure: {line}")
    click.echo(f"certificate = {r.out_dir / 'certificate.md'}")
    click.echo(f"passed = {r.ok}")
    return 0 if r.ok else 1


def _error(message: str, code: int) -> int:
    click.echo(f"gflqr-cas: error: {message}", err=True)
    return code


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``gflqr-cas`` console script; returns the exit status."""
    from .errors import GflqrError

    try:
        code = cli.main(args=argv, prog_name="gflqr-cas", standalone_mode=False)
    except click.exceptions.Exit as exc:  # --help, --version
        return int(exc.exit_code)
    except click.exceptions.Abort as exc:
        # click turns KeyboardInterrupt and EOFError into Abort: only the first is Ctrl-C.
        if isinstance(exc.__cause__, KeyboardInterrupt) or exc.__cause__ is None:
            click.echo("gflqr-cas: interrupted", err=True)
            return 130
        return _error(f"a file ended early ({exc.__cause__ or 'end of file'})", 1)
    except click.UsageError as exc:
        if type(exc).__name__ == "NoArgsIsHelpError":  # bare `gflqr-cas`: the help, not an error
            click.echo(exc.format_message())
            return 2
        return _error(exc.format_message(), 2)
    except click.ClickException as exc:
        return _error(exc.format_message(), exc.exit_code or 1)
    except GflqrError as exc:
        return _error(str(exc), 1)
    except OSError as exc:
        where = f": '{exc.filename}'" if exc.filename else ""
        return _error(f"{exc.strerror or exc}{where}", 1)
    return int(code or 0)


if __name__ == "__main__":
    sys.exit(main())
