"""Trajectory figures: states and torques of runs of one case, and the paper's comparison."""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import matplotlib.pyplot as plt
import numpy as np
from numpy.typing import ArrayLike

from ..loop import RolloutResult
from . import common
from .common import compressed_time_axis, state_labels


def plot_trajectories(
    runs: Mapping[str, RolloutResult],
    xstar: np.ndarray,
    dt: float,
    path: str | Path,
    title: str = "",
    tau_max: ArrayLike | None = None,
    *,
    settled: Mapping[str, float] | None = None,
    tol: float | None = None,
    t_break: float | None = None,
) -> Path:
    """States and applied torques of one or more runs of the same case, one figure.

    Parameters
    ----------
    runs : mapping of str to RolloutResult
        Label (e.g. "GF-LQR", "optimal LQR") to a run with its trajectory kept.
    xstar : numpy.ndarray, shape (2 n,)
        Target state (rad, rad/s) of an ``n``-joint arm, drawn as dashed lines; one
        column of panels per joint (angle, rate, torque).
    dt : float
        Control period (s), to put time on the x axis.
    path : str or pathlib.Path
        Output image (PNG, SVG or PDF by extension).
    title : str
        Figure title.
    tau_max : array_like, shape (n,), optional
        Torque limits (N m), drawn as dotted lines on the torque axes.
    settled : mapping of str to float, optional
        Label of a run in ``runs`` to the time its stop rule fired (s): a vertical
        line of the run's colour on every panel and a dot on its state curves.
    tol : float, optional
        Settling tolerance (rad and rad/s), drawn as a band around each target.
    t_break : float, optional
        Time (s) after which the time axis is compressed (shaded), so a long
        horizon fits beside a short transient; ``None`` keeps it linear.

    Returns
    -------
    pathlib.Path
        ``path``.
    """
    n = len(np.asarray(xstar)) // 2
    fig, axes = plt.subplots(3, n, figsize=(5.5 * n, 8.5), sharex=True, squeeze=False)
    # Row 0 the angles, row 1 the rates, row 2 the torques; one column per joint.
    state_axes = [axes[0, j] for j in range(n)] + [axes[1, j] for j in range(n)]
    labels = state_labels(n)
    t_end = 0.0
    colour: dict[str, Any] = {}
    for label, run in runs.items():
        if run.states is None or run.torques is None:
            raise ValueError(f"run '{label}' was simulated without keeping its trajectory")
        t = np.arange(run.states.shape[0]) * dt
        t_end = max(t_end, float(t[-1]))
        for i, ax in enumerate(state_axes):
            (line,) = ax.plot(t, np.degrees(run.states[:, i]), label=label)
            colour[label] = line.get_color()
        tt = np.arange(run.torques.shape[0]) * dt
        for j in range(run.torques.shape[1]):
            # Zero-order hold: each torque is applied over [t_k, t_k + dt).
            axes[2, j].step(tt, run.torques[:, j], where="post", label=label, color=colour[label])
    for label, ts in (settled or {}).items():
        states = runs[label].states
        if states is None:  # refused above; this tells the type checker
            continue
        k = min(round(ts / dt), states.shape[0] - 1)
        for ax in axes.flat:
            ax.axvline(ts, color=colour[label], ls=(0, (1, 2)), lw=1.1)
        for i, ax in enumerate(state_axes):
            ax.plot(ts, np.degrees(states[k, i]), "o", ms=4, color=colour[label])
    for i, ax in enumerate(state_axes):
        name, unit = labels[i]
        target = np.degrees(xstar[i])
        ax.axhline(target, color="k", ls="--", lw=0.8, label="target")
        if tol is not None:
            band = np.degrees(tol)
            ax.axhspan(target - band, target + band, color="k", alpha=0.08, lw=0)
        ax.set_ylabel(f"{name} [{unit}]")
        ax.grid(alpha=0.3)
    for j in range(n):
        if tau_max is not None:
            lim = float(np.asarray(tau_max, dtype=np.float64)[j])
            for sign in (-1.0, 1.0):
                axes[2, j].axhline(
                    sign * lim,
                    color="gray",
                    ls=":",
                    lw=0.9,
                    label=r"$\pm\tau_{max}$" if sign > 0 else None,
                )
        axes[2, j].set_ylabel(rf"$\tau_{j + 1}$ (applied) [N m]")
        axes[2, j].set_xlabel("time [s]")
        axes[2, j].grid(alpha=0.3)
    if t_break is not None and t_end > t_break:
        for ax in axes.flat:
            compressed_time_axis(ax, t_break, t_end)
        for j in range(n):
            axes[2, j].set_xlabel(f"time [s] (axis compressed after {t_break:g} s, shaded)")
    axes[0, 0].legend(loc="best", fontsize=8)
    if tau_max is not None:
        # The runs are already named in the first legend; here only the limit line.
        limit = [h for h in axes[2, 0].get_lines() if h.get_label().startswith("$\\pm")]
        axes[2, 0].legend(handles=limit, loc="lower right", fontsize=8)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return common.save(fig, path)


def _run_label(name: str, run: RolloutResult) -> str:
    verdict = f"Ts = {run.ts:.3g} s" if run.success else f"failed ({run.status.name.lower()})"
    return f"{name}: {verdict}, J = {run.cost:.4g}"


def plot_comparison(
    gflqr_run: RolloutResult,
    lqr_run: RolloutResult,
    xstar: ArrayLike,
    dt: float,
    path: str | Path,
    tau_max: ArrayLike | None = None,
    *,
    full: tuple[RolloutResult, RolloutResult] | None = None,
    tol: float | None = None,
) -> Path:
    """States and torques of GF-LQR vs optimal static LQR, one case (docs/conventions.md §8).

    Parameters
    ----------
    gflqr_run, lqr_run : RolloutResult
        The two runs of the same case under the stop rule (their ``Ts`` and ``J``
        label the curves; the paper's case is start ``(180°, 0°)``, target
        ``(90°, 45°)``).
    xstar : array_like, shape (2 n,)
        Target state (rad, rad/s).
    dt : float
        Control period (s).
    path : str or pathlib.Path
        Output image.
    tau_max : array_like, shape (n,), optional
        Torque limits (N m), drawn as dotted lines.
    full : (RolloutResult, RolloutResult), optional
        The same two controllers run past their stop to the end of the horizon
        (trajectories kept). When given, these are drawn, each run's settling time
        is marked on them, and the time axis is compressed after the transient;
        otherwise the stop-rule trajectories are drawn (they end at ``Ts``).
    tol : float, optional
        Settling tolerance, drawn as a band around the targets.

    Returns
    -------
    pathlib.Path
        ``path``.
    """
    xs = np.asarray(xstar, dtype=np.float64)
    if gflqr_run.states is None:
        raise ValueError("run 'GF-LQR' was simulated without keeping its trajectory")
    n = len(xs) // 2
    start = np.degrees(gflqr_run.states[0, :n])
    target = np.degrees(xs[:n])
    title = (
        f"Start ({', '.join(f'{v:g}°' for v in start)}) → "
        f"target ({', '.join(f'{v:g}°' for v in target)}): GF-LQR vs optimal static LQR"
    )
    labels = (_run_label("GF-LQR", gflqr_run), _run_label("optimal LQR", lqr_run))
    if full is None:
        runs = dict(zip(labels, (gflqr_run, lqr_run), strict=True))
        return plot_trajectories(runs, xs, dt, path, title=title, tau_max=tau_max, tol=tol)
    runs = dict(zip(labels, full, strict=True))
    settled = {
        lab: run.ts for lab, run in zip(labels, (gflqr_run, lqr_run), strict=True) if run.success
    }
    # Linear over the transient (twice the later settling time, at least 1 s), then
    # compressed: the reader sees both the approach and whether the arm stays.
    t_break = max(1.0, math.ceil(2.0 * max(settled.values(), default=1.0)))
    title += "\nrun past the stop rule to the end of the horizon; dotted: where each settled"
    if tol is not None:
        title += f"; grey band: target ± tol ({tol:g} rad, rad/s)"
    return plot_trajectories(
        runs, xs, dt, path, title=title, tau_max=tau_max, settled=settled, tol=tol, t_break=t_break
    )
