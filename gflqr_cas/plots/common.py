"""What every figure shares: the Agg backend, state labels, the time axis, saving."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.ticker import FuncFormatter
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

def state_labels(n_joints: int = 2) -> tuple[tuple[str, str], ...]:
    """Axis label and unit of each state ``[θ1..θn, θ̇1..θ̇n]`` of an ``n_joints`` arm."""
    joints = range(1, n_joints + 1)
    return (
        *((f"$\\theta_{j}$", "deg") for j in joints),
        *((f"$\\dot\\theta_{j}$", "deg/s") for j in joints),
    )


STATE_LABELS = state_labels(2)


def compressed_time_axis(ax: Any, t_break: float, t_end: float, share: float = 0.3) -> None:
    """Linear time up to ``t_break``, then compressed so ``[t_break, t_end]`` takes ``share``.

    The transient stays legible while the whole horizon is drawn; the compressed part
    is shaded and has its own ticks, so no time is misread.
    """
    c = share / (1.0 - share) * t_break / max(t_end - t_break, 1e-12)

    def forward(t: Any) -> Any:
        t = np.asarray(t, dtype=np.float64)
        return np.where(t <= t_break, t, t_break + (t - t_break) * c)

    def inverse(u: Any) -> Any:
        u = np.asarray(u, dtype=np.float64)
        return np.where(u <= t_break, u, t_break + (u - t_break) / c)

    ax.set_xscale("function", functions=(forward, inverse))
    ax.set_xlim(0.0, t_end)
    step = 0.25 if t_break <= 2.0 else 0.5
    left = np.arange(0.0, t_break - 1e-9, step)
    right = np.arange(t_break + 2.0, t_end + 1e-9, 2.0)
    ax.set_xticks(np.concatenate([left, [t_break], right]))
    ax.xaxis.set_major_formatter(FuncFormatter(lambda v, _pos: f"{v:g}"))
    ax.axvspan(t_break, t_end, color="0.93", zorder=0, lw=0)


def save(fig: Any, path: str | Path, dpi: int = 120) -> Path:
    """Write ``fig`` to ``path`` (format by extension, parents created) and close it.

    The figure modules call it as ``common.save`` so that a test can catch the figure
    before it is closed by patching this one name.
    """
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=dpi)
    plt.close(fig)
    return out
