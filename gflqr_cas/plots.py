"""Figures (SPEC §8). Matplotlib with the non-interactive Agg backend: files, not windows.

* :func:`plot_trajectories` — states and torques of runs of one case;
* :func:`plot_comparison` — the paper's case, GF-LQR against optimal static LQR;
* :func:`plot_surfaces` — the six control surfaces of the fuzzy tree;
* :func:`plot_training_history` — score per generation;
* :func:`plot_robustness` — histograms of the Monte Carlo study.

Every function writes one file (format by extension) and returns its path.
"""

from __future__ import annotations

import csv
import math
import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.ticker import FuncFormatter, LogLocator, NullFormatter
from numpy.typing import ArrayLike, NDArray

from .fuzzy import TreeParams, TreeShape, mf_centres, mf_labels, tsk2_numpy
from .loop import RolloutResult
from .paper import PAPER_SCORE, PAPER_SUCCESS

FloatArray = NDArray[np.float64]

_STATE_LABELS = (
    (r"$\theta_1$", "deg"),
    (r"$\theta_2$", "deg"),
    (r"$\dot\theta_1$", "deg/s"),
    (r"$\dot\theta_2$", "deg/s"),
)


def _compressed_time_axis(ax: Any, t_break: float, t_end: float, share: float = 0.3) -> None:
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
    xstar : numpy.ndarray, shape (4,)
        Target state (rad, rad/s), drawn as dashed lines.
    dt : float
        Control period (s), to put time on the x axis.
    path : str or pathlib.Path
        Output image (PNG, SVG or PDF by extension).
    title : str
        Figure title.
    tau_max : array_like, shape (2,), optional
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
    fig, axes = plt.subplots(3, 2, figsize=(11, 8.5), sharex=True)
    state_axes = [axes[0, 0], axes[0, 1], axes[1, 0], axes[1, 1]]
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
        name, unit = _STATE_LABELS[i]
        target = np.degrees(xstar[i])
        ax.axhline(target, color="k", ls="--", lw=0.8, label="target")
        if tol is not None:
            band = np.degrees(tol)
            ax.axhspan(target - band, target + band, color="k", alpha=0.08, lw=0)
        ax.set_ylabel(f"{name} [{unit}]")
        ax.grid(alpha=0.3)
    for j in range(2):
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
            _compressed_time_axis(ax, t_break, t_end)
        for j in range(2):
            axes[2, j].set_xlabel(f"time [s] (axis compressed after {t_break:g} s, shaded)")
    axes[0, 0].legend(loc="best", fontsize=8)
    if tau_max is not None:
        # The runs are already named in the first legend; here only the limit line.
        limit = [h for h in axes[2, 0].get_lines() if h.get_label().startswith("$\\pm")]
        axes[2, 0].legend(handles=limit, loc="lower right", fontsize=8)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return _save(fig, path)


# ---------------------------------------------------------------------------
# FIS control surfaces
# ---------------------------------------------------------------------------

_Q_MEANING = (r"$\theta_1$", r"$\theta_2$", r"$\dot\theta_1$", r"$\dot\theta_2$")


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
    """The six FIS control surfaces of SPEC §8 in one figure.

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
    Then the four Q systems: ``log10 q_j`` over ``(bid1, bid2)``, each coloured
    over its own trained bounds ``[lo_j, hi_j]``. Inputs beyond ``±1`` are
    clipped by the tree, so the surfaces cover everything the tree can output.
    Dotted lines mark the membership-function centres (the rule grid).
    """
    params.validate(shape)
    n = shape.n_joints
    nq = shape.n_q
    rows = 1 + (nq + 1) // 2
    fig, axes = plt.subplots(rows, 2, figsize=(10.5, 4.1 * rows), squeeze=False)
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
        ax = axes[1 + j // 2, j % 2]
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
        ax.set_xlabel("bid1 [-]")
        ax.set_ylabel("bid2 [-]")
        meaning = _Q_MEANING[j] if j < len(_Q_MEANING) else f"state {j + 1}"
        ax.set_title(
            f"Layer 2: q{j + 1} (weight on {meaning}), "
            rf"$q \in [10^{{{lo:.3g}}}, 10^{{{hi:.3g}}}]$"
        )
        fig.colorbar(im, ax=ax, label=rf"$\log_{{10}}\,q_{j + 1}$")
    for k in range(nq, 2 * (rows - 1)):
        axes[1 + k // 2, k % 2].set_visible(False)
    for ax in axes.flat:
        ax.set_aspect("equal")
        ax.set_xlim(-1, 1)
        ax.set_ylim(-1, 1)
    fig.suptitle(
        "GF-LQR fuzzy tree: control surfaces "
        "(ticks and dotted grid: membership-function centres, i.e. the rules)"
    )
    fig.tight_layout(rect=(0.0, 0.0, 1.0, 0.98))
    return _save(fig, path)


def _save(fig: Any, path: str | Path, dpi: int = 120) -> Path:
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=dpi)
    plt.close(fig)
    return out


# ---------------------------------------------------------------------------
# Training history
# ---------------------------------------------------------------------------

_ISLAND_COL = re.compile(r"^island(\d+)_(best|mean|worst)$")


def _read_history(source: str | Path | Mapping[str, ArrayLike]) -> dict[str, FloatArray]:
    if isinstance(source, Mapping):
        return {str(k): np.asarray(v, dtype=np.float64) for k, v in source.items()}
    p = Path(source)
    if not p.is_file():
        raise FileNotFoundError(f"training history '{p}' does not exist")
    with p.open(newline="") as fh:
        reader = csv.DictReader(fh)
        if reader.fieldnames is None:
            raise ValueError(f"training history '{p}' is empty")
        rows = list(reader)
        names = list(reader.fieldnames)
    try:
        return {k: np.array([float(r[k]) for r in rows], dtype=np.float64) for k in names}
    except (TypeError, ValueError) as exc:
        raise ValueError(f"training history '{p}' has a non-numeric value: {exc}") from exc


def _log_score_axis(ax: Any, values: FloatArray) -> None:
    """Log y axis with plain-number ticks when ``values`` span more than a decade."""
    vals = values[np.isfinite(values) & (values > 0)]
    if vals.size == 0 or vals.max() / vals.min() <= 10.0:
        return
    ax.set_yscale("log")
    # Plain numbers on 1-2-5 ticks ("10^0" alone does not let one read 0.85); over
    # two decades or less, finer ones, so the region near 0.8-1 is labelled too.
    decades = math.log10(float(vals.max()) / float(vals.min()))
    subs = (1.0, 2.0, 5.0) if decades > 2.0 else (1.0, 1.5, 2.0, 3.0, 5.0, 8.0)
    ax.yaxis.set_major_locator(LogLocator(base=10.0, subs=subs))
    ax.yaxis.set_minor_locator(LogLocator(base=10.0, subs=tuple(float(k) for k in range(1, 10))))
    ax.yaxis.set_major_formatter(FuncFormatter(lambda v, _pos: f"{v:g}"))
    ax.yaxis.set_minor_formatter(NullFormatter())


#: Floor of the island-to-overall gap panel: a gap below it is drawn at it (log axis).
GAP_FLOOR = 1e-6


def plot_training_history(
    history: str | Path | Mapping[str, ArrayLike],
    path: str | Path,
    title: str = "",
    reference: str = "the baseline the run trained with",
) -> Path:
    """Score per generation: the best scores, how far each island is behind, the means.

    Parameters
    ----------
    history : str, pathlib.Path or mapping of str to array_like
        ``history.csv`` of a training run (:func:`gflqr_cas.training.write_history`)
        or the same columns as arrays: ``generation``, ``best`` (overall best so
        far), optional ``mean`` (over all chromosomes) and per island
        ``island<k>_best``, ``island<k>_mean`` (``island<k>_worst`` is ignored).
    path : str or pathlib.Path
        Output image.
    title : str
        Figure title (default: a description of the score).
    reference : str
        The baseline ``J_LQR*`` the scores are ratios to, in words (the run's own
        ``baseline.json``: a history is always scored against it).

    Returns
    -------
    pathlib.Path
        ``path``.

    Notes
    -----
    The score is the mean over cases of ``J / J_LQR*`` (docs/conventions.md §2): 1
    is optimal static LQR, the paper reaches 0.815. Three panels share the
    generation axis: (a) the overall best and each island's best, the islands drawn
    over the overall best; (b) each island's best minus the overall best (log axis,
    gaps below :data:`GAP_FLOOR` drawn at it), which separates lines that (a) cannot,
    since migration keeps the islands within 1e-4 of each other; (c) the population
    means, spiky because a stagnant island's restart refills it with mutated copies
    of its best and random chromosomes: the band spans the islands' means, the line
    is the mean over all.
    """
    h = _read_history(history)
    if "best" not in h:
        raise ValueError("training history needs a 'best' column (overall best score)")
    best = h["best"]
    gen = h.get("generation", np.arange(best.size, dtype=np.float64))
    islands = sorted({int(m.group(1)) for k in h if (m := _ISLAND_COL.match(k)) is not None})
    island_best = {k: h[f"island{k}_best"] for k in islands if f"island{k}_best" in h}
    island_mean = [h[f"island{k}_mean"] for k in islands if f"island{k}_mean" in h]
    has_mean = bool(island_mean) or "mean" in h
    n_panels = 1 + bool(island_best) + has_mean
    ratios = [3.0, 1.4, 1.6][:n_panels]
    fig, axes = plt.subplots(
        n_panels,
        1,
        figsize=(9, 3.0 + 2.1 * n_panels),
        sharex=True,
        squeeze=False,
        gridspec_kw={"height_ratios": ratios},
    )
    panels = list(axes[:, 0])
    colours = plt.get_cmap("tab10")
    styles = ("-", "--", "-.", ":")

    ax = panels[0]
    # The overall best underneath, wide and light, so the islands stay visible on it.
    ax.plot(gen, best, color="0.6", lw=5.0, alpha=0.6, label=f"overall best (last {best[-1]:.4g})")
    for k, v in island_best.items():
        ax.plot(gen, v, color=colours(k % 10), lw=1.1, ls=styles[k % 4], label=f"island {k} best")
    ax.axhline(1.0, color="tab:red", lw=1.2, ls="-.", label="optimal static LQR (1.0)")
    ax.axhline(
        PAPER_SCORE, color="tab:green", lw=1.2, ls=":", label=f"paper GF-LQR ({PAPER_SCORE})"
    )
    shown = np.concatenate([best, *island_best.values(), [PAPER_SCORE]])
    shown = shown[np.isfinite(shown)]
    # The first generations' bests are far above the rest: cut the axis just above
    # the overall best after 1 % of the run, so the approach to 1 and below is legible.
    top = 1.03 * max(1.05, float(best[min(best.size - 1, max(1, best.size // 100))]))
    part_a = "(a) best chromosome: overall and per island"
    if shown.max() > top:
        lo = min(float(shown.min()), PAPER_SCORE)
        ax.set_ylim(lo - 0.03 * (top - lo), top)
        part_a += f" (axis cut at {top:.3g}: the first generations' bests reach {shown.max():.3g})"
    ax.set_ylabel(r"best score $\overline{J/J^{LQR*}}$ [-]")
    ax.set_title(part_a, fontsize=10, loc="left")
    ax.legend(loc="upper right", fontsize=8, ncol=2)
    row = 1
    if island_best:
        ax = panels[row]
        row += 1
        for k, v in island_best.items():
            gap = np.maximum(v - best, GAP_FLOOR)
            ax.plot(gen, gap, color=colours(k % 10), lw=1.0, ls=styles[k % 4], label=f"island {k}")
        ax.set_yscale("log")
        ax.set_ylabel("island best −\noverall best [-]")
        ax.set_title(
            f"(b) how far each island's best is behind (gaps below {GAP_FLOOR:g} drawn at it)",
            fontsize=10,
            loc="left",
        )
        ax.legend(loc="upper right", fontsize=8, ncol=len(island_best))
    if has_mean:
        ax = panels[row]
        if island_mean:
            stack = np.vstack(island_mean)
            ax.fill_between(
                gen,
                stack.min(axis=0),
                stack.max(axis=0),
                color="tab:blue",
                alpha=0.25,
                lw=0,
                label="range of the island means",
            )
        overall = h["mean"] if "mean" in h else np.mean(np.vstack(island_mean), axis=0)
        ax.plot(gen, overall, color="tab:blue", lw=0.7, label="mean over all chromosomes")
        ax.axhline(1.0, color="tab:red", lw=1.0, ls="-.")
        _log_score_axis(ax, np.concatenate([overall, *island_mean, [1.0]]))
        ax.set_ylabel("population\nmean score [-]")
        ax.set_title(
            "(c) population means (spikes: a restart refills an island with mutants and "
            "random trees)",
            fontsize=10,
            loc="left",
        )
        ax.legend(loc="upper right", fontsize=8, ncol=2)
    for ax in panels:
        ax.grid(alpha=0.3, which="both")
    panels[-1].set_xlabel("generation")
    fig.suptitle(
        title
        or "GF-LQR training history: score = mean over cases of $J / J^{LQR*}$ "
        f"(lower is better; < 1 beats optimal LQR)\n$J^{{LQR*}}$: {reference}",
        fontsize=11,
    )
    fig.tight_layout()
    return _save(fig, path)


# ---------------------------------------------------------------------------
# One case compared
# ---------------------------------------------------------------------------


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
    xstar : array_like, shape (4,)
        Target state (rad, rad/s).
    dt : float
        Control period (s).
    path : str or pathlib.Path
        Output image.
    tau_max : array_like, shape (2,), optional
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
    start = np.degrees(gflqr_run.states[0, :2])
    target = np.degrees(xs[:2])
    title = (
        f"Start ({start[0]:g}°, {start[1]:g}°) → target ({target[0]:g}°, {target[1]:g}°): "
        "GF-LQR vs optimal static LQR"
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


# ---------------------------------------------------------------------------
# Robustness
# ---------------------------------------------------------------------------

_ROBUST_NAMES = {0: "GF-LQR", 1: "optimal LQR"}

#: (column, axis label, unit for the legend's median)
_METRICS = (
    ("Ts", "settling time $T_s$ [s]", "s"),
    ("IAC1", r"$IAC_1 = \sum |\tau_1|\,dt$ [N m s]", "N m s"),
    ("IAC2", r"$IAC_2 = \sum |\tau_2|\,dt$ [N m s]", "N m s"),
    ("var1", r"control variance var($\tau_1$) [N$^2$ m$^2$]", "N² m²"),
    ("var2", r"control variance var($\tau_2$) [N$^2$ m$^2$]", "N² m²"),
)

#: Histogram axes end at this quantile of the values drawn (the rest is counted).
CLIP_QUANTILE = 0.995

#: The paper's success rates (:data:`gflqr_cas.paper.PAPER_SUCCESS`) under the names drawn.
_PAPER_SUCCESS_DRAWN = {"GF-LQR": PAPER_SUCCESS["gflqr"], "optimal LQR": PAPER_SUCCESS["lqr"]}


def _metric_column(cols: Mapping[str, Any], key: str) -> FloatArray | None:
    """``Ts``, ``IAC<i>``, ``var<i>`` from either column layout (``None`` if absent)."""
    if key in cols:
        return np.asarray(cols[key], dtype=np.float64)
    # Per-joint columns may come as one (n, n_joints) array, as BatchResult holds them.
    wide = {"IAC": ("iac", "IAC"), "var": ("tau_var",)}.get(key[:-1], ())
    for name in wide:
        if name in cols:
            return np.asarray(cols[name], dtype=np.float64)[..., int(key[-1]) - 1]
    return None


def _pair_study_table(
    table: Mapping[str, Any],
) -> tuple[dict[str, dict[str, Any]], dict[str, float]]:
    """Split the study's long table per controller, rows paired by ``(case, draw)``.

    Returns the paired columns per controller and each one's success rate over all
    its runs (paired or not).
    """
    ctrl = np.asarray(table["controller"])
    key = np.asarray(table["case"], dtype=np.int64) * 10_000_000 + np.asarray(
        table["draw"], dtype=np.int64
    )
    per: dict[str, dict[str, Any]] = {}
    rates: dict[str, float] = {}
    for cid in sorted(int(c) for c in np.unique(ctrl)):
        m = ctrl == cid
        name = _ROBUST_NAMES.get(cid, f"controller {cid}")
        rates[name] = float(np.asarray(table["success"], dtype=bool)[m].mean())
        order = np.argsort(key[m], kind="stable")
        per[name] = {c: np.asarray(v)[m][order] for c, v in table.items()}
        per[name]["_key"] = key[m][order]
    common: NDArray[np.int64] | None = None
    for cols in per.values():
        common = cols["_key"] if common is None else np.intersect1d(common, cols["_key"])
    if common is None:
        raise ValueError("the robustness table has no runs")
    for cols in per.values():
        idx = np.searchsorted(cols["_key"], common)
        for c in list(cols):
            cols[c] = cols[c][idx]
    return per, rates


def _robust_groups(
    table: Mapping[str, Any],
) -> tuple[dict[str, dict[str, FloatArray]], dict[str, float], int, int]:
    """Per controller: the metrics over the runs every controller finishes.

    Returns ``(metrics, success_rates, n_paired, n_both)``; the rates are over all
    runs of each controller.
    """
    if "controller" in table:
        src, rates = _pair_study_table(table)
    else:
        src = {str(name): dict(cols) for name, cols in table.items()}
        rates = {}
    lengths = {len(np.asarray(cols["Ts"])) for cols in src.values()}
    if len(lengths) != 1:
        raise ValueError(f"controllers must have the same number of runs, got {sorted(lengths)}")
    n_paired = lengths.pop()
    both = np.ones(n_paired, dtype=bool)
    for name, cols in src.items():
        ok = np.asarray(cols.get("success", np.ones(n_paired, dtype=bool)), dtype=bool)
        rates.setdefault(name, float(ok.mean()) if ok.size else float("nan"))
        both &= ok
    metrics: dict[str, dict[str, FloatArray]] = {}
    for name, cols in src.items():
        metrics[name] = {}
        for k, _label, _unit in _METRICS:
            col = _metric_column(cols, k)
            if col is not None:
                metrics[name][k] = col[both]
    return metrics, rates, n_paired, int(both.sum())


def plot_robustness(table: Mapping[str, Any], path: str | Path, title: str = "") -> Path:
    """Histograms of settling time, IAC and control variance, GF-LQR vs optimal LQR.

    Parameters
    ----------
    table : mapping
        Either the robustness study's columns (:func:`gflqr_cas.robustness.run_study`:
        ``case``, ``draw``, ``controller`` (0 GF-LQR, 1 optimal LQR), ``success``,
        ``Ts``, ``IAC1``, ``IAC2``, ``var1``, ``var2``; runs are paired by
        ``(case, draw)``), or one mapping per controller, label to columns
        ``Ts``, ``IAC1``, ``IAC2``, ``var1``, ``var2`` (or ``iac``/``tau_var`` of
        shape ``(n, 2)``) and optional ``success``, the same runs in the same order.
    path : str or pathlib.Path
        Output image.
    title : str
        Figure title (default: run counts).

    Returns
    -------
    pathlib.Path
        ``path``.

    Notes
    -----
    Only runs every controller finishes are histogrammed (docs/conventions.md §7),
    on bins shared by the controllers; the legend gives each one's median, and a
    last panel the success rates over all runs beside the paper's. Each axis ends at
    the :data:`CLIP_QUANTILE` quantile of its values; the panel counts what is cut.
    """
    metrics, rates, n_paired, n_both = _robust_groups(table)
    fig, axes = plt.subplots(2, 3, figsize=(13, 7.5))
    flat = list(axes.flat)
    colours = ("tab:blue", "tab:orange", "tab:green", "tab:red")
    for ax, (k, label, unit) in zip(flat, _METRICS, strict=False):
        data = {name: m[k] for name, m in metrics.items() if k in m}
        allv = np.concatenate([v[np.isfinite(v)] for v in data.values()]) if data else np.array([])
        if allv.size == 0:
            ax.text(
                0.5,
                0.5,
                "no runs finished by all",
                ha="center",
                va="center",
                transform=ax.transAxes,
            )
        else:
            lo, hi = float(allv.min()), float(np.quantile(allv, CLIP_QUANTILE))
            # A few runs in a long tail (settling near t_max) would squeeze the bulk into
            # a few bins: the axis ends at the quantile and the panel says what is cut.
            cut = int(np.sum(allv > hi))
            if cut:
                ax.text(
                    0.98,
                    0.55,
                    f"{cut} of {allv.size} values (both controllers)\n"
                    f"above {hi:.3g} {unit} not drawn\n"
                    f"(largest {float(allv.max()):.3g} {unit})",
                    ha="right",
                    va="center",
                    transform=ax.transAxes,
                    fontsize=8,
                    color="0.3",
                )
            bins = np.linspace(lo, hi if hi > lo else lo + 1.0, 41)
            for c, (name, v) in zip(colours, data.items(), strict=False):
                med = float(np.median(v)) if v.size else float("nan")
                ax.hist(
                    v, bins=bins, color=c, alpha=0.45, label=f"{name} (median {med:.3g} {unit})"
                )
                ax.hist(v, bins=bins, color=c, histtype="step", lw=1.2)
                ax.axvline(med, color=c, ls="--", lw=1.0)
        ax.set_xlabel(label)
        ax.set_ylabel("runs")
        # Variances reach 1e4-1e5: an offset exponent keeps tick labels from colliding.
        ax.ticklabel_format(axis="x", style="sci", scilimits=(-3, 4), useMathText=True)
        ax.grid(alpha=0.3)
        if data and allv.size:
            ax.legend(fontsize=8, loc="best")
    ax = flat[len(_METRICS)]
    names = list(rates)
    pct = [100.0 * rates[n] for n in names]
    # The paper's rate goes in the tick label and as a dashed mark: a text beside the
    # mark sat on the bar whenever the two rates were close.
    ticks = [
        f"{n}\n(paper {100.0 * _PAPER_SUCCESS_DRAWN[n]:.1f} %)" if n in _PAPER_SUCCESS_DRAWN else n
        for n in names
    ]
    bars = ax.bar(ticks, pct, color=colours[: len(names)], alpha=0.7)
    for b, rate in zip(bars, pct, strict=True):
        ax.text(
            b.get_x() + b.get_width() / 2,
            rate / 2,
            f"{rate:.1f} %",
            ha="center",
            va="center",
            color="k",
            fontsize=11,
            fontweight="bold",
        )
    marked = False
    for b, name in zip(bars, names, strict=True):
        if name in _PAPER_SUCCESS_DRAWN:
            y = 100.0 * _PAPER_SUCCESS_DRAWN[name]
            x0, w = b.get_x(), b.get_width()
            ax.hlines(
                y,
                x0 + 0.1 * w,
                x0 + 0.9 * w,
                colors="k",
                linestyles="--",
                lw=1.2,
                label=None if marked else "paper's rate",
            )
            marked = True
    if marked:
        ax.legend(loc="lower right", fontsize=8)
    ax.set_ylim(0, 110)
    ax.set_ylabel("success rate over all runs [%]")
    ax.set_title("settled within $t_{max}$")
    ax.grid(alpha=0.3, axis="y")
    fig.suptitle(
        title or f"Robustness: {n_both} of {n_paired} paired runs finished by both controllers"
    )
    fig.tight_layout()
    return _save(fig, path)
