"""Draw docs/tree_n_joints.png: the GF-LQR tree for n joints (docs/design.md).

Run from the repository root: ``python docs/tree_n_joints.py``. The wiring is read
from :class:`gflqr_cas.fuzzy.TreeShape` (``q_inputs``), so the figure shows what the
code builds.
"""

from __future__ import annotations

import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
from matplotlib.axes import Axes

from gflqr_cas.fuzzy import TreeShape


def _box(ax: Axes, x: float, y: float, text: str, colour: str) -> None:
    ax.text(
        x,
        y,
        text,
        ha="center",
        va="center",
        fontsize=8,
        bbox={"boxstyle": "round,pad=0.3", "fc": colour, "ec": "0.3", "lw": 0.8},
    )


def _arrow(ax: Axes, x0: float, y0: float, x1: float, y1: float, colour: str = "0.4") -> None:
    ax.annotate(
        "",
        xy=(x1, y1),
        xytext=(x0, y0),
        arrowprops={"arrowstyle": "->", "color": colour, "lw": 0.7, "shrinkA": 12, "shrinkB": 16},
    )


def draw(ax: Axes, shape: TreeShape, title: str) -> None:
    """One tree: inputs, bid systems (layer 1), Q systems (layer 2) and their wiring."""
    n = shape.n_joints
    nq = shape.n_q
    ys_bid = [1.0 - (i + 0.5) / n for i in range(n)]
    ys_q = [1.0 - (j + 0.5) / nq for j in range(nq)]
    colours = plt.get_cmap("tab10")
    for i, y in enumerate(ys_bid):
        _box(ax, 0.05, y, f"e{i + 1}/E\nė{i + 1}/V", "0.95")
        _box(ax, 0.38, y, f"bid{i + 1}\n{shape.bid_mfs}² rules", "#dbe9f6")
        _arrow(ax, 0.05, y, 0.38, y)
    for j, y in enumerate(ys_q):
        joint = shape.q_joint(j)
        kind = "angle" if j < n else "rate"
        _box(ax, 0.78, y, f"q{j + 1} ({kind} {joint + 1})\n{shape.q_mfs}² rules", "#fde8cf")
        for src in shape.q_inputs(j):
            _arrow(ax, 0.38, ys_bid[src], 0.78, y, colours(src % 10))
    ax.set_xlim(-0.08, 0.95)
    ax.set_ylim(-0.02, 1.02)
    ax.axis("off")
    genes = shape.n_params
    ax.set_title(
        f"{title}\n{n} bid + {nq} Q systems, {shape.n_rules} rules, {genes} genes",
        fontsize=9,
    )


def main(out: str = "docs/tree_n_joints.png") -> Path:
    """Draw the paper's tree (n = 2) beside the n = 4 tree and save the figure."""
    fig, axes = plt.subplots(1, 2, figsize=(10, 5.5))
    draw(axes[0], TreeShape(), "n = 2 (the paper's tree): every Q system reads (bid1, bid2)")
    draw(
        axes[1],
        TreeShape(n_joints=4),
        "n = 4: q of joint i reads (bid_i, bid_partner), partner = i+1, last: n-1",
    )
    fig.suptitle(
        "GF-LQR tree for n joints: layer 1 one bid system per joint, layer 2 one "
        "two-input system per Q weight (linear in n)",
        fontsize=10,
    )
    fig.tight_layout()
    path = Path(out)
    fig.savefig(path, dpi=130)
    plt.close(fig)
    return path


if __name__ == "__main__":
    print(main(*sys.argv[1:]))
