"""Histograms and success rates of the Monte Carlo robustness study."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import matplotlib.pyplot as plt
import numpy as np
from numpy.typing import NDArray

from ..paper import PAPER_SUCCESS
from . import common
from .common import FloatArray

_ROBUST_NAMES = {0: "GF-LQR", 1: "optimal LQR"}

def metrics_for(n_joints: int = 2) -> tuple[tuple[str, str, str], ...]:
    """``(column, axis label, unit for the legend's median)`` of each histogram:
    settling time, then IAC and control variance of every joint."""
    joints = range(1, n_joints + 1)
    return (
        ("Ts", "settling time $T_s$ [s]", "s"),
        *((f"IAC{j}", f"$IAC_{j} = \\sum |\\tau_{j}|\\,dt$ [N m s]", "N m s") for j in joints),
        *(
            (f"var{j}", f"control variance var($\\tau_{j}$) [N$^2$ m$^2$]", "N² m²")
            for j in joints
        ),
    )


#: The histograms of the paper's 2-joint arm.
_METRICS = metrics_for(2)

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
        for k, _label, _unit in metrics_for(_joint_count(table)):
            col = _metric_column(cols, k)
            if col is not None:
                metrics[name][k] = col[both]
    return metrics, rates, n_paired, int(both.sum())


def _joint_count(table: Mapping[str, Any]) -> int:
    """Joints of the runs in ``table`` (either layout of :func:`plot_robustness`)."""
    tables = [table] if "controller" in table else [dict(c) for c in table.values()]
    for cols in tables:
        n = sum(1 for c in cols if c.startswith("IAC") and c[3:].isdigit())
        if n:
            return n
        for wide in ("iac", "IAC"):
            if wide in cols:
                return int(np.asarray(cols[wide]).shape[-1])
    return 2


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
        An arm of more joints has one ``IAC<i>``/``var<i>`` per joint (and one
        panel each); the paper's success rates are marked only for two joints.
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
    n_joints = _joint_count(table)
    panels = metrics_for(n_joints)
    # Two joints: the first release's 2 x 3 figure; more: one column per two panels.
    ncols = max(3, -(-(len(panels) + 1) // 2))
    fig, axes = plt.subplots(2, ncols, figsize=(13 * ncols / 3, 7.5))
    flat = list(axes.flat)
    for ax in flat[len(panels) + 1 :]:
        ax.set_visible(False)
    # The paper's rates are for its 2-joint arm: not marked beside another arm's.
    paper_rates = _PAPER_SUCCESS_DRAWN if n_joints == 2 else {}
    colours = ("tab:blue", "tab:orange", "tab:green", "tab:red")
    for ax, (k, label, unit) in zip(flat, panels, strict=False):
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
    ax = flat[len(panels)]
    names = list(rates)
    pct = [100.0 * rates[n] for n in names]
    # The paper's rate goes in the tick label and as a dashed mark: a text beside the
    # mark sat on the bar whenever the two rates were close.
    ticks = [
        f"{n}\n(paper {100.0 * paper_rates[n]:.1f} %)" if n in paper_rates else n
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
        if name in paper_rates:
            y = 100.0 * paper_rates[name]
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
    return common.save(fig, path)
