"""The training history figure: score per generation, per island."""

from __future__ import annotations

import csv
import math
import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.ticker import FuncFormatter, LogLocator, NullFormatter
from numpy.typing import ArrayLike

from ..paper import PAPER_SCORE
from . import common
from .common import FloatArray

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
    return common.save(fig, path)


def plot_cma_stage(
    history: str | Path,
    path: str | Path,
    reference: str = "the baseline the run trained with",
) -> Path:
    """The CMA-ES stage of a training run: its best score against evaluations spent.

    Parameters
    ----------
    history : str or pathlib.Path
        ``cma_history.csv`` of a run (:func:`gflqr_cas.runfiles.write_cma_history`).
    path : str or pathlib.Path
        Output image.
    reference : str
        The baseline ``J_LQR*`` the scores are ratios to, in words.

    Returns
    -------
    pathlib.Path
        ``path``.

    Notes
    -----
    Two panels share the evaluation axis: (a) the best so far, with the final best and
    the plateau (:data:`gflqr_cas.runfiles.PLATEAU_TOL`) marked; (b) the best minus
    the final best on a log axis (gaps below :data:`GAP_FLOOR` drawn at it), where
    the last improvements, invisible in (a), show. Dashed lines are the stage's events:
    an instance's restart, a cut of the race.
    """
    from ..runfiles import PLATEAU_TOL, read_cma_history, stage_plateau

    evals, best, events = read_cma_history(history)
    if best.size == 0:
        raise ValueError(f"CMA-ES stage history '{history}' has no iteration")
    flat = stage_plateau(evals, best, PLATEAU_TOL)
    fig, (ax, bx) = plt.subplots(
        2, 1, figsize=(9, 6.5), sharex=True, gridspec_kw={"height_ratios": [3.0, 1.6]}
    )
    ax.plot(evals, best, color="tab:blue", lw=1.4, label=f"best so far (last {best[-1]:.4g})")
    ax.axhline(1.0, color="tab:red", lw=1.2, ls="-.", label="optimal static LQR (1.0)")
    ax.axhline(
        PAPER_SCORE, color="tab:green", lw=1.2, ls=":", label=f"paper GF-LQR ({PAPER_SCORE})"
    )
    ax.axvline(
        flat, color="0.3", lw=1.0, ls=":", label=f"within {PLATEAU_TOL:g} of the end from {flat:,}"
    )
    # The first iterations' bests are far above the rest: cut the axis above the best
    # after 2 % of the stage, so the end is legible.
    k = int(np.searchsorted(evals, 0.02 * float(evals[-1])))
    top = 1.03 * max(1.05, float(best[min(k, best.size - 1)]))
    lo = min(float(best.min()), PAPER_SCORE)
    if best.max() > top:
        ax.set_ylim(lo - 0.03 * (top - lo), top)
    ax.set_ylabel(r"best score $\overline{J/J^{LQR*}}$ [-]")
    ax.set_title("(a) the stage's best chromosome", fontsize=10, loc="left")
    gap = np.maximum(best - best[-1], GAP_FLOOR)
    bx.plot(evals, gap, color="tab:blue", lw=1.0)
    bx.set_yscale("log")
    bx.set_ylabel("best − final\nbest [-]")
    bx.set_title(
        f"(b) how far from its end the stage is (gaps below {GAP_FLOOR:g} drawn at it)",
        fontsize=10,
        loc="left",
    )
    for d, text in events:
        for x in (ax, bx):
            x.axvline(d, color="tab:orange", lw=0.9, ls="--")
        ax.annotate(
            text,
            (d, 1.0),
            xycoords=("data", "axes fraction"),
            rotation=90,
            va="top",
            ha="right",
            fontsize=7,
            color="tab:orange",
        )
    ax.legend(loc="center right", fontsize=8)
    for x in (ax, bx):
        x.grid(alpha=0.3, which="both")
    bx.set_xlabel("chromosomes evaluated")
    fig.suptitle(
        "GF-LQR training, CMA-ES stage: score = mean over cases of $J / J^{LQR*}$ "
        f"(lower is better)\n$J^{{LQR*}}$: {reference}",
        fontsize=11,
    )
    fig.tight_layout()
    return common.save(fig, path)
