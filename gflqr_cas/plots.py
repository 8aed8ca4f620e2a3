"""Figures (SPEC §8). Matplotlib with the non-interactive Agg backend: files, not windows."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from .rollout import RolloutResult

_STATE_LABELS = (
    (r"$\theta_1$", "deg"),
    (r"$\theta_2$", "deg"),
    (r"$\dot\theta_1$", "deg/s"),
    (r"$\dot\theta_2$", "deg/s"),
)


def plot_trajectories(
    runs: Mapping[str, RolloutResult],
    xstar: np.ndarray,
    dt: float,
    path: str | Path,
    title: str = "",
) -> Path:
    """States and applied torques of one or more runs of the same case, one figure.

    Parameters
    ----------
    runs:
        Label (e.g. "GF-LQR", "optimal LQR") to a run with its trajectory kept.
    xstar:
        Target state (rad, rad/s), drawn as dashed lines.
    dt:
        Control period (s), to put time on the x axis.
    path:
        Output image (PNG, SVG or PDF by extension).
    """
    fig, axes = plt.subplots(3, 2, figsize=(10, 8.5), sharex=True)
    state_axes = [axes[0, 0], axes[0, 1], axes[1, 0], axes[1, 1]]
    for label, run in runs.items():
        if run.states is None or run.torques is None:
            raise ValueError(f"run '{label}' was simulated without keeping its trajectory")
        t = np.arange(run.states.shape[0]) * dt
        for i, ax in enumerate(state_axes):
            ax.plot(t, np.degrees(run.states[:, i]), label=label)
        tt = np.arange(run.torques.shape[0]) * dt
        for j in range(run.torques.shape[1]):
            axes[2, j].step(tt, run.torques[:, j], where="post", label=label)
    for i, ax in enumerate(state_axes):
        name, unit = _STATE_LABELS[i]
        ax.axhline(np.degrees(xstar[i]), color="k", ls="--", lw=0.8, label="target")
        ax.set_ylabel(f"{name} [{unit}]")
        ax.grid(alpha=0.3)
    for j in range(2):
        axes[2, j].set_ylabel(rf"$\tau_{j + 1}$ [N m]")
        axes[2, j].set_xlabel("time [s]")
        axes[2, j].grid(alpha=0.3)
    axes[0, 0].legend(loc="best", fontsize=8)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    out = Path(path)
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return out
