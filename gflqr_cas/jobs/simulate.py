"""``gflqr-cas simulate``: one static-LQR closed loop of the arm."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .common import FloatSeq, build, check_angles, figure_path, model_config

#: Units of the printed values (docs/conventions.md §2: J = Ts + IAC1/τ1max + IAC2/τ2max).
UNITS = {"Ts": "s", "IAC1": "N·m·s", "IAC2": "N·m·s", "J": "s"}


@dataclass
class SimulateOutcome:
    """The run's summary values, their units and the plot written (if any)."""

    values: dict[str, Any]
    units: dict[str, str]
    plot: Path | None


def simulate(
    start_deg: FloatSeq,
    target_deg: FloatSeq,
    q: FloatSeq,
    *,
    plot: str | Path | None = None,
    config_path: str | None = None,
    urdf: str | None = None,
    gravity: FloatSeq | None = None,
    tau_max: FloatSeq | None = None,
) -> SimulateOutcome:
    """Simulate one static-LQR closed loop from ``start_deg`` to ``target_deg``.

    Parameters
    ----------
    start_deg, target_deg : sequence of float
        Joint angles in degrees, finite and inside the URDF's limits.
    q : sequence of float
        LQR state weights ``q1..q4`` (``Q = diag(q)``).
    plot : str or pathlib.Path, optional
        Figure of states and torques; without a suffix ``.png`` is added.
    config_path, urdf, gravity, tau_max
        The model options (see :func:`gflqr_cas.jobs.common.model_config`).

    Returns
    -------
    SimulateOutcome
    """
    plot_path = figure_path(plot, "--plot") if plot else None
    cfg = model_config(config_path, urdf, gravity, tau_max)

    from ..controller import lqr_gain, parse_q
    from ..loop import ClosedLoop

    system = build(cfg)
    qv = parse_q(list(q), 2 * system.n)
    zeros = np.zeros(system.n)
    x0 = np.r_[check_angles(system, start_deg, "--start"), zeros]
    xstar = np.r_[check_angles(system, target_deg, "--target"), zeros]
    K = lqr_gain(system, xstar, qv)
    result = ClosedLoop.static_gain(system).simulate(x0, xstar, K.ravel(order="F"))
    if plot_path is not None:
        from ..plots import plot_trajectories

        fmt = ",".join(f"{v:g}" for v in q)
        start = ",".join(f"{v:g}" for v in start_deg)
        target = ",".join(f"{v:g}" for v in target_deg)
        plot_trajectories(
            {"static LQR": result},
            xstar,
            cfg.sim.dt,
            plot_path,
            title=f"({start}) -> ({target}) deg, Q = diag({fmt})",
        )
    units = dict(UNITS) | {f"IAC{i + 1}": "N·m·s" for i in range(system.n)}
    return SimulateOutcome(result.summary(), units, plot_path)
