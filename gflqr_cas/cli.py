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
        raise click.BadParameter(f"{what} must be {n} comma-separated numbers, got '{text}'")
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
    click.option("--urdf", help="URDF path or erd:<name> (example-robot-data); default: the paper's arm."),
    click.option("--gravity", help="Gravity vector gx,gy,gz in m/s^2 (default 0,0,0: space)."),
    click.option("--tau-max", help="Torque limits t1,t2 in N m (default: the URDF efforts)."),
]


def model_options(f: Any) -> Any:
    """Options shared by every command that builds the arm."""
    for opt in reversed(_model_options):
        f = opt(f)
    return f


def _config(config_path: str | None, urdf: str | None, gravity: str | None, tau_max: str | None) -> Any:
    from dataclasses import replace

    from .config import load_config

    cfg = load_config(config_path)
    plant = cfg.plant
    if urdf:
        plant = replace(plant, urdf=urdf)
    if gravity:
        plant = replace(plant, gravity=tuple(_floats(gravity, 3, "--gravity")))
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
        steps, x0, xstar, K.ravel(order="F"), system.dyn.nominal_params,
        cfg.sim, system.tau_max,
    )
    _print_values(result.summary(), as_json)
    if plot:
        from .plots import plot_trajectories

        plot_trajectories(
            {"static LQR": result}, xstar, cfg.sim.dt, plot,
            title=f"({start}) -> ({target}) deg, Q = diag({q_text})",
        )
        if not as_json:
            click.echo(f"plot = {plot}")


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
