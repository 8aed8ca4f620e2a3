"""The fuzzy tree's control surfaces (docs/conventions.md §8)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import matplotlib.pyplot as plt
import numpy as np

from ..fuzzy import TreeParams, TreeShape, mf_centres, mf_labels, tsk2_numpy
from . import common
from .common import FloatArray, state_labels


def fis_surface(
    shape: TreeShape, params: TreeParams, system: str, points: int = 201
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """One fuzzy system's output over its two inputs, on a regular grid.

    Parameters
    ----------
    shape : TreeShape
        The tree structure.
    params : TreeParams
        The trained values.
    system : str
        ``'bid1'``, ``'bid2'`` (output: the bid over ``(e_i/E, ė_i/V)``) or
        ``'q1'`` … ``'q4'`` (output: ``log10 q_j`` over ``(bid1, bid2)``).
    points : int
        Grid points per axis over ``[-1, 1]``.

    Returns
    -------
    x, y : numpy.ndarray, shape (points,)
        Input 1 and input 2 values.
    z : numpy.ndarray, shape (points, points)
        ``z[iy, ix]``: output at ``(x[ix], y[iy])`` (image layout).
    """
    params.validate(shape)
    g = np.linspace(-1.0, 1.0, int(points))
    xx, yy = np.meshgrid(g, g)  # xx[iy, ix] = g[ix]
    if system.startswith("bid"):
        i = int(system[3:]) - 1
        if not 0 <= i < shape.n_joints:
            raise ValueError(f"no system '{system}' in a tree with {shape.n_joints} joints")
        z = tsk2_numpy(xx, yy, shape.bid_mfs, params.bid_consequents[i])
    elif system.startswith("q"):
        j = int(system[1:]) - 1
        if not 0 <= j < shape.n_q:
            raise ValueError(f"no system '{system}' in a tree with {shape.n_q} Q systems")
        s = tsk2_numpy(xx, yy, shape.q_mfs, params.q_consequents[j])
        lo, hi = params.log10_bounds[j]
        z = lo + (hi - lo) * s
    else:
        raise ValueError(f"system must be 'bid<i>' or 'q<j>', got {system!r}")
    return g, g, z


def _mf_axes(ax: Any, n: int) -> None:
    """Ticks at the membership-function centres, labelled with their linguistic names.

    The dotted grid through them is the rule grid: at each crossing exactly one rule
    fires, so the surface there equals that rule's consequent, and the label pair
    names the rule ("IF in1 is NM AND in2 is PS") as explain_text prints it.
    """
    centres = mf_centres(n)
    short = mf_labels(n, short=True)
    ax.set_xticks(centres, [f"{lab}\n{c:.2g}" for lab, c in zip(short, centres, strict=True)])
    ax.set_yticks(centres, [f"{lab} {c:.2g}" for lab, c in zip(short, centres, strict=True)])
    ax.tick_params(labelsize=7)
    ax.grid(color="k", lw=0.4, ls=":", alpha=0.6)


def _scale_text(value: float, unit: str) -> str:
    # The default scales are pi; "π rad" reads better than "3.142 rad".
    if math.isclose(value, math.pi, rel_tol=1e-12):
        return f"π {unit}"
    return f"{value:.4g} {unit}"


def plot_surfaces(shape: TreeShape, params: TreeParams, path: str | Path) -> Path:
    """The six FIS control surfaces of docs/conventions.md §8 in one figure.

    Parameters
    ----------
    shape : TreeShape
        The tree structure.
    params : TreeParams
        The trained values (e.g. ``TrainedController.params``).
    path : str or pathlib.Path
        Output image (PNG, SVG or PDF by extension).

    Returns
    -------
    pathlib.Path
        ``path``.

    Notes
    -----
    Top row: the bid of each joint over ``(e_i/E, ė_i/V)``, colour on ``[-1, 1]``.
    Then the ``2n`` Q systems (four for two joints): ``log10 q_j`` over its two bids
    (``(bid1, bid2)`` for two joints; ``TreeShape.q_inputs``), each coloured
    over its own trained bounds ``[lo_j, hi_j]``. Inputs beyond ``±1`` are
    clipped by the tree, so the surfaces cover everything the tree can output.
    Dotted lines mark the membership-function centres (the rule grid).
    """
    params.validate(shape)
    n = shape.n_joints
    nq = shape.n_q
    # One column per joint: the bids in the top row, the 2n Q systems below.
    cols = n
    rows = 1 + -(-nq // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(5.25 * cols, 4.1 * rows), squeeze=False)
    meanings = [label for label, _unit in state_labels(n)]
    e_lab = "E = " + _scale_text(float(shape.error_scale), "rad")
    v_lab = "V = " + _scale_text(float(shape.rate_scale), "rad/s")
    for i in range(n):
        ax = axes[0, i]
        x, y, z = fis_surface(shape, params, f"bid{i + 1}")
        im = ax.pcolormesh(x, y, z, cmap="coolwarm", vmin=-1.0, vmax=1.0, shading="auto")
        # Bid surfaces have plateaus exactly at consequent levels (0, ±0.5, ...): a
        # contour at such a level traces rounding noise across the plateau. Rounding
        # off the noise and lifting the levels by 1e-9 puts the line on the
        # plateau's edge instead.
        bid_levels = {v + 1e-9: f"{v:.1f}" for v in (-0.5, 0.0, 0.5)}
        cs = ax.contour(x, y, np.round(z, 12), levels=list(bid_levels), colors="k", linewidths=0.7)
        ax.clabel(cs, fmt=bid_levels, fontsize=7)
        _mf_axes(ax, shape.bid_mfs)
        ax.set_xlabel(rf"$e_{i + 1}/E$ [-]  ($e = \theta^* - \theta$, {e_lab})")
        ax.set_ylabel(rf"$\dot e_{i + 1}/V$ [-]  ({v_lab})")
        ax.set_title(f"Layer 1: bid{i + 1} (joint {i + 1}), {shape.bid_rules} rules")
        fig.colorbar(im, ax=ax, label=f"bid{i + 1} [-]")
    for j in range(nq):
        ax = axes[1 + j // cols, j % cols]
        x, y, z = fis_surface(shape, params, f"q{j + 1}")
        lo, hi = (float(v) for v in params.log10_bounds[j])
        # A constant q (lo == hi) still needs a non-empty colour range.
        vmin, vmax = (lo, hi) if hi - lo > 1e-12 else (lo - 0.5, hi + 0.5)
        im = ax.pcolormesh(x, y, z, cmap="viridis", vmin=vmin, vmax=vmax, shading="auto")
        if hi - lo > 1e-12 and np.ptp(z) > 1e-12:
            # Unlabelled iso-lines (the colour bar gives values): labels on the many
            # small closed contours of a 49-rule surface were unreadable.
            # Lifted off any plateau level, as for the bids above.
            levels = np.linspace(lo, hi, 6)[1:-1] + 1e-9 * (hi - lo)
            ax.contour(x, y, np.round(z, 12), levels=levels, colors="w", linewidths=0.5, alpha=0.7)
        _mf_axes(ax, shape.q_mfs)
        a, b = shape.q_inputs(j)
        ax.set_xlabel(f"bid{a + 1} [-]")
        ax.set_ylabel(f"bid{b + 1} [-]")
        meaning = meanings[j]
        ax.set_title(
            f"Layer 2: q{j + 1} (weight on {meaning}), "
            rf"$q \in [10^{{{lo:.3g}}}, 10^{{{hi:.3g}}}]$"
        )
        fig.colorbar(im, ax=ax, label=rf"$\log_{{10}}\,q_{j + 1}$")
    for k in range(nq, cols * (rows - 1)):
        axes[1 + k // cols, k % cols].set_visible(False)
    for ax in axes.flat:
        ax.set_aspect("equal")
        ax.set_xlim(-1, 1)
        ax.set_ylim(-1, 1)
    fig.suptitle(
        "GF-LQR fuzzy tree: control surfaces "
        "(ticks and dotted grid: membership-function centres, i.e. the rules)"
    )
    fig.tight_layout(rect=(0.0, 0.0, 1.0, 0.98))
    return common.save(fig, path)
