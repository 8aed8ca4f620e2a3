"""Figures: each plot function writes a sensible PNG; the surfaces show the tree's real outputs.

Whether a figure is *readable* is checked by looking at it; these tests check that
every function runs on its documented inputs, writes a real image of a sensible
size, and that the surfaces it draws are the tree's outputs.
"""

from __future__ import annotations

import csv
import struct
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from helpers import fixed_genes

from gflqr_cas import plots
from gflqr_cas.fuzzy import TreeShape, membership_numpy, tree_outputs_numpy, tsk2_numpy
from gflqr_cas.genome import decode
from gflqr_cas.loop import RolloutResult, Status

SHAPE = TreeShape()


def _png_size(path: Path) -> tuple[int, int]:
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n", f"{path} is not a PNG"
    assert data[12:16] == b"IHDR"
    width, height = struct.unpack(">II", data[16:24])
    return int(width), int(height)


def _assert_sensible_png(path: Path, min_px: int = 600, max_px: int = 3000) -> None:
    assert path.is_file()
    assert path.stat().st_size > 20_000, "suspiciously small image (empty axes?)"
    w, h = _png_size(path)
    assert min_px <= w <= max_px and min_px <= h <= max_px, (w, h)


def _run(rng: np.random.Generator, steps: int, status: Status = Status.SETTLED) -> RolloutResult:
    """A smooth, made-up trajectory from (180°, 0°) towards (90°, 45°)."""
    t = np.linspace(0.0, 1.0, steps + 1)[:, None]
    start = np.radians([180.0, 0.0])
    target = np.radians([90.0, 45.0])
    ang = start + (target - start) * (1.0 - np.exp(-5.0 * t))
    vel = (target - start) * 5.0 * np.exp(-5.0 * t)
    states = np.hstack([ang, vel])
    torques = np.clip(
        np.hstack([-300.0 * np.exp(-4 * t[:-1]), 100.0 * np.cos(6 * t[:-1])])
        + rng.normal(0, 5, (steps, 2)),
        [-400, -150],
        [400, 150],
    )
    dt = 0.0167
    return RolloutResult(
        status=status,
        steps=steps,
        ts=steps * dt if status == Status.SETTLED else 10.0,
        iac=np.abs(torques).sum(axis=0) * dt,
        cost=steps * dt + float(np.sum(np.abs(torques).sum(axis=0) * dt / [400, 150])),
        tau_var=torques.var(axis=0),
        states=states,
        torques=torques,
    )


# ---------------------------------------------------------------------------
# Surfaces
# ---------------------------------------------------------------------------


def test_plot_surfaces_writes_a_png(tmp_path: Path) -> None:
    out = plots.plot_surfaces(SHAPE, decode(SHAPE, fixed_genes(SHAPE)), tmp_path / "s.png")
    _assert_sensible_png(out, min_px=1000)


def test_plot_surfaces_other_shape_and_constant_q(tmp_path: Path) -> None:
    shape = TreeShape(bid_mfs=5, q_mfs=4, q_levels=5)
    genes = fixed_genes(shape)
    b = shape.param_slices["bounds"]
    genes[b.start : b.start + 2] = 40  # q1 constant: lo == hi
    out = plots.plot_surfaces(shape, decode(shape, genes), tmp_path / "s.png")
    _assert_sensible_png(out, min_px=1000)


def test_bid_surfaces_are_the_trees_bids() -> None:
    params = decode(SHAPE, fixed_genes(SHAPE))
    for i in range(2):
        x, y, z = plots.fis_surface(SHAPE, params, f"bid{i + 1}", points=41)
        xx, yy = np.meshgrid(x, y)
        e = np.zeros((*xx.shape, 2))
        edot = np.zeros((*xx.shape, 2))
        e[..., i] = xx * SHAPE.error_scale
        edot[..., i] = yy * SHAPE.rate_scale
        bids, _s, _q = tree_outputs_numpy(SHAPE, params, e, edot)
        np.testing.assert_allclose(z, bids[..., i], rtol=0, atol=1e-12)


def test_q_surfaces_are_the_trees_log10_q(rng: np.random.Generator) -> None:
    params = decode(SHAPE, fixed_genes(SHAPE))
    # Bids the tree actually produces, then the surface evaluated at them.
    e = rng.uniform(-4, 4, (200, 2))
    edot = rng.uniform(-4, 4, (200, 2))
    bids, _s, q = tree_outputs_numpy(SHAPE, params, e, edot)
    for j in range(4):
        got = tsk2_numpy(bids[:, 0], bids[:, 1], SHAPE.q_mfs, params.q_consequents[j])
        lo, hi = params.log10_bounds[j]
        np.testing.assert_allclose(lo + (hi - lo) * got, np.log10(q[:, j]), atol=1e-12)
    # Grid corners are rule centres: the surface there is the rule's consequent.
    _x, _y, z = plots.fis_surface(SHAPE, params, "q2", points=7)
    lo, hi = params.log10_bounds[1]
    c = params.q_consequents[1].reshape(7, 7)  # c[i, j]: bid1 MF i, bid2 MF j
    np.testing.assert_allclose(z, (lo + (hi - lo) * c).T, atol=1e-12)  # z[iy, ix]


def test_surface_grid_is_the_numpy_tsk() -> None:
    """Every surface is the numpy TSK on the grid, and that equals a rule-grid contraction."""
    params = decode(SHAPE, fixed_genes(SHAPE))
    systems = [
        (f"bid{i + 1}", params.bid_consequents[i], SHAPE.bid_mfs, 0.0, 1.0) for i in range(2)
    ]
    for j in range(4):
        lo, hi = params.log10_bounds[j]
        systems.append((f"q{j + 1}", params.q_consequents[j], SHAPE.q_mfs, lo, hi - lo))
    for name, c, n, offset, scale in systems:
        x, y, z = plots.fis_surface(SHAPE, params, name, points=33)
        xx, yy = np.meshgrid(x, y)
        np.testing.assert_array_equal(z, offset + scale * tsk2_numpy(xx, yy, n, c))
        # Independent form: mu1ᵀ C mu2 with C[i, j] the consequent of rule i*n + j.
        ref = np.einsum(
            "...i,ij,...j->...", membership_numpy(xx, n), c.reshape(n, n), membership_numpy(yy, n)
        )
        np.testing.assert_allclose(z, offset + scale * ref, rtol=0, atol=1e-12)


def test_fis_surface_refuses_unknown_systems() -> None:
    params = decode(SHAPE, fixed_genes(SHAPE))
    for name in ("bid3", "q5", "s1"):
        with pytest.raises(ValueError, match="system"):
            plots.fis_surface(SHAPE, params, name)


# ---------------------------------------------------------------------------
# Training history
# ---------------------------------------------------------------------------


def _history(generations: int = 60, islands: int = 4) -> dict[str, np.ndarray]:
    g = np.arange(generations + 1, dtype=float)
    cols: dict[str, np.ndarray] = {"generation": g}
    bests = []
    for k in range(islands):
        best = 0.8 + 3.0 * np.exp(-g / (10 + 3 * k))
        cols[f"island{k}_best"] = best
        cols[f"island{k}_mean"] = best + 4 * np.exp(-g / 30)
        cols[f"island{k}_worst"] = best + 8
        bests.append(best)
    cols["best"] = np.minimum.accumulate(np.min(bests, axis=0))
    cols["mean"] = np.mean([cols[f"island{k}_mean"] for k in range(islands)], axis=0)
    cols["evaluations"] = g * 448
    return cols


def test_plot_training_history_from_csv(tmp_path: Path) -> None:
    # The layout gflqr_cas.training.write_history produces.
    cols = _history()
    path = tmp_path / "history.csv"
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(list(cols))
        for row in zip(*cols.values(), strict=True):
            w.writerow([f"{v:.10g}" for v in row])
    _assert_sensible_png(plots.plot_training_history(path, tmp_path / "h.png"))


def test_plot_training_history_from_arrays(tmp_path: Path) -> None:
    cols = _history(islands=1)
    _assert_sensible_png(plots.plot_training_history(cols, tmp_path / "h.png"))
    minimal = {"best": np.linspace(1.2, 0.9, 5)}  # linear axis: a narrow range
    _assert_sensible_png(plots.plot_training_history(minimal, tmp_path / "m.png"))


def test_plot_training_history_refuses_bad_input(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="'best' column"):
        plots.plot_training_history({"mean": [1.0, 2.0]}, tmp_path / "h.png")
    with pytest.raises(FileNotFoundError, match="does not exist"):
        plots.plot_training_history(tmp_path / "none.csv", tmp_path / "h.png")


# ---------------------------------------------------------------------------
# Comparison and trajectories
# ---------------------------------------------------------------------------


def test_plot_comparison(tmp_path: Path, rng: np.random.Generator) -> None:
    xstar = np.radians([90.0, 45.0, 0.0, 0.0])
    out = plots.plot_comparison(
        _run(rng, 80), _run(rng, 120), xstar, 0.0167, tmp_path / "c.png", tau_max=[400, 150]
    )
    _assert_sensible_png(out)


def test_plot_comparison_with_a_failed_run(tmp_path: Path, rng: np.random.Generator) -> None:
    xstar = np.radians([90.0, 45.0, 0.0, 0.0])
    failed = _run(rng, 599, Status.TIMEOUT)
    assert "failed (timeout)" in plots._run_label("optimal LQR", failed)
    _assert_sensible_png(
        plots.plot_comparison(_run(rng, 80), failed, xstar, 0.0167, tmp_path / "c.png")
    )


def test_plot_trajectories_keeps_its_cli_signature(
    tmp_path: Path, rng: np.random.Generator
) -> None:
    xstar = np.radians([90.0, 45.0, 0.0, 0.0])
    out = plots.plot_trajectories(
        {"static LQR": _run(rng, 50)}, xstar, 0.0167, tmp_path / "t.png", title="x"
    )
    _assert_sensible_png(out)
    with pytest.raises(ValueError, match="without keeping its trajectory"):
        bare = _run(rng, 5)
        bare.states = None
        plots.plot_trajectories({"bare": bare}, xstar, 0.0167, tmp_path / "b.png")


# ---------------------------------------------------------------------------
# Robustness
# ---------------------------------------------------------------------------


def _study_table(
    rng: np.random.Generator, cases: int = 5, draws: int = 80
) -> dict[str, np.ndarray]:
    """Columns as gflqr_cas.robustness.run_study returns them (controller 0 and 1)."""
    n = cases * draws
    parts: dict[str, list[np.ndarray]] = {}
    for cid, (rate, scale) in enumerate(((1.0, 1.0), (0.9, 1.4))):
        cols: dict[str, np.ndarray] = {
            "case": np.repeat(np.arange(cases), draws),
            "draw": np.tile(np.arange(draws), cases),
            "controller": np.full(n, cid, np.int8),
            "success": rng.random(n) < rate,
            "Ts": rng.gamma(4, 0.3 * scale, n),
            "IAC1": rng.gamma(5, 50 * scale, n),
            "IAC2": rng.gamma(5, 20 * scale, n),
            "var1": rng.gamma(2, 8000 * scale, n),
            "var2": rng.gamma(2, 900 * scale, n),
        }
        order = rng.permutation(n)  # pairing must not rely on row order
        for k, v in cols.items():
            parts.setdefault(k, []).append(v[order])
    return {k: np.concatenate(v) for k, v in parts.items()}


def test_plot_robustness_from_the_study_table(tmp_path: Path, rng: np.random.Generator) -> None:
    table = _study_table(rng)
    _assert_sensible_png(plots.plot_robustness(table, tmp_path / "r.png"), min_px=900)
    metrics, rates, n_paired, n_both = plots._robust_groups(table)
    assert n_paired == 400
    assert rates["GF-LQR"] == 1.0 and 0.8 < rates["optimal LQR"] < 1.0
    assert n_both == round(rates["optimal LQR"] * 400)
    # Pairing by (case, draw): the GF-LQR values kept are exactly those whose LQR twin settled.
    g = table["controller"] == 0
    lq = table["controller"] == 1
    key = table["case"] * 1000 + table["draw"]
    ok_lqr = dict(zip(key[lq], table["success"][lq], strict=True))
    expect = np.sort(table["Ts"][g][[bool(ok_lqr[k]) for k in key[g]]])
    np.testing.assert_array_equal(np.sort(metrics["GF-LQR"]["Ts"]), expect)


def test_plot_robustness_from_plain_arrays(tmp_path: Path, rng: np.random.Generator) -> None:
    n = 300
    table = {
        "GF-LQR": {
            "Ts": rng.gamma(4, 0.3, n),
            "iac": rng.gamma(5, 40, (n, 2)),
            "tau_var": rng.gamma(2, 5000, (n, 2)),
        },
        "optimal LQR": {
            "Ts": rng.gamma(4, 0.4, n),
            "iac": rng.gamma(5, 60, (n, 2)),
            "tau_var": rng.gamma(2, 9000, (n, 2)),
            "success": rng.random(n) < 0.9,
        },
    }
    _assert_sensible_png(plots.plot_robustness(table, tmp_path / "r.png"), min_px=900)
    metrics, _rates, _n, n_both = plots._robust_groups(table)
    assert set(metrics["GF-LQR"]) == {"Ts", "IAC1", "IAC2", "var1", "var2"}
    assert metrics["GF-LQR"]["IAC2"].shape == (n_both,)
    with pytest.raises(ValueError, match="same number of runs"):
        plots.plot_robustness(
            {"a": {"Ts": np.ones(3)}, "b": {"Ts": np.ones(4)}}, tmp_path / "x.png"
        )


# ---------------------------------------------------------------------------
# What the changed figures draw (the figure is caught before it is closed)
# ---------------------------------------------------------------------------


@pytest.fixture
def caught(monkeypatch: pytest.MonkeyPatch) -> Iterator[list[Any]]:
    """The figures the plot functions save, left open for inspection."""
    figs: list[Any] = []
    real = plots._save

    def keep(fig: Any, path: str | Path, dpi: int = 120) -> Path:
        figs.append(fig)
        out = Path(path)
        fig.savefig(out, dpi=40)
        return out

    monkeypatch.setattr(plots, "_save", keep)
    yield figs
    monkeypatch.setattr(plots, "_save", real)
    for fig in figs:
        plots.plt.close(fig)


def test_history_islands_over_the_best_gap_and_means_apart(
    tmp_path: Path, caught: list[Any]
) -> None:
    cols = _history(generations=200)
    cols["island2_best"] = cols["best"].copy()  # an island that holds the overall best
    plots.plot_training_history(cols, tmp_path / "h.png", reference="a test baseline")
    fig = caught[0]
    top, gap, means = fig.axes[:3]
    labels = [line.get_label() for line in top.get_lines()]
    # The overall best is drawn first, so every island line lies on top of it.
    assert labels[0].startswith("overall best")
    assert [lab for lab in labels if lab.startswith("island")] == [
        f"island {k} best" for k in range(4)
    ]
    # The gap panel: island 2 sits at the floor, the others at their true distance.
    gaps = {line.get_label(): line.get_ydata() for line in gap.get_lines()}
    np.testing.assert_array_equal(gaps["island 2"], plots.GAP_FLOOR)
    np.testing.assert_allclose(
        gaps["island 0"], np.maximum(cols["island0_best"] - cols["best"], plots.GAP_FLOOR)
    )
    assert gap.get_yscale() == "log"
    # Means only in their own panel, as a band over the islands plus the overall mean.
    assert not any("mean" in lab for lab in labels)
    assert len(means.collections) == 1
    lo, hi = means.collections[0].get_paths()[0].get_extents().intervaly
    island_means = np.vstack([cols[f"island{k}_mean"] for k in range(4)])
    assert lo == pytest.approx(island_means.min()) and hi == pytest.approx(island_means.max())
    # The first generations are cut off the best panel, and the title says so.
    assert top.get_ylim()[1] < cols["island3_best"][0]
    assert "axis cut" in top.get_title(loc="left")
    assert "a test baseline" in fig.texts[0].get_text()


def test_comparison_draws_the_full_horizon_and_marks_the_stop(
    tmp_path: Path, rng: np.random.Generator, caught: list[Any]
) -> None:
    xstar = np.radians([90.0, 45.0, 0.0, 0.0])
    g_stop, l_stop = _run(rng, 50), _run(rng, 70)
    g_full, l_full = _run(rng, 599, Status.TIMEOUT), _run(rng, 599, Status.TIMEOUT)
    plots.plot_comparison(
        g_stop, l_stop, xstar, 0.0167, tmp_path / "c.png", full=(g_full, l_full), tol=0.02
    )
    ax = caught[0].axes[0]
    curves = [line for line in ax.get_lines() if len(line.get_xdata()) > 2]
    assert len(curves) == 2
    for line in curves:  # the whole horizon, not the stop-rule run
        assert line.get_xdata()[-1] == pytest.approx(599 * 0.0167)
    # A vertical line at each settling time, and the labels are the stop-rule runs'.
    verticals = {
        round(float(line.get_xdata()[0]), 6)
        for line in ax.get_lines()
        if len(line.get_xdata()) == 2 and line.get_xdata()[0] == line.get_xdata()[1]
    }
    assert {round(g_stop.ts, 6), round(l_stop.ts, 6)} <= verticals
    assert curves[0].get_label().startswith(f"GF-LQR: Ts = {g_stop.ts:.3g} s")
    # Linear up to the break, compressed after: 2 s of transient and 8 s of rest.
    forward = ax.xaxis.get_transform().transform  # the axis scale's forward map
    t_break = max(1.0, np.ceil(2.0 * l_stop.ts))
    assert forward(np.array([0.5]))[0] == pytest.approx(0.5)
    span_rest = forward(np.array([599 * 0.0167]))[0] - t_break
    assert span_rest == pytest.approx(0.3 / 0.7 * t_break)


def test_comparison_without_full_runs_keeps_the_stop_rule_trajectories(
    tmp_path: Path, rng: np.random.Generator, caught: list[Any]
) -> None:
    xstar = np.radians([90.0, 45.0, 0.0, 0.0])
    plots.plot_comparison(_run(rng, 50), _run(rng, 70), xstar, 0.0167, tmp_path / "c.png")
    ax = caught[0].axes[0]
    ends = sorted(line.get_xdata()[-1] for line in ax.get_lines() if len(line.get_xdata()) > 2)
    assert ends == pytest.approx([50 * 0.0167, 70 * 0.0167])
    assert ax.get_xscale() == "linear"


def test_robustness_axes_end_at_the_quantile_and_count_the_cut(
    tmp_path: Path, rng: np.random.Generator, caught: list[Any]
) -> None:
    table = _study_table(rng)
    g_ts = (table["controller"] == 0) & (table["case"] == 0)
    table["Ts"][np.flatnonzero(g_ts)[:3]] = 9.9  # a long tail of three runs
    plots.plot_robustness(table, tmp_path / "r.png")
    ts_ax = caught[0].axes[0]
    metrics, _rates, _n, _both = plots._robust_groups(table)
    allv = np.concatenate([m["Ts"] for m in metrics.values()])
    edge = float(np.quantile(allv, plots.CLIP_QUANTILE))
    assert ts_ax.get_xlim()[1] < 9.0
    assert ts_ax.get_xlim()[1] == pytest.approx(edge, rel=0.06)  # matplotlib's margin
    notes = [t.get_text() for t in ts_ax.texts]
    cut = int(np.sum(allv > edge))
    head = f"{cut} of {allv.size} values (both controllers)\nabove"
    assert any(n.startswith(head) for n in notes)
    # The paper's rates: in the tick labels, never as text on the bars.
    bar_ax = caught[0].axes[5]
    ticks = [t.get_text() for t in bar_ax.get_xticklabels()]
    assert ticks == ["GF-LQR\n(paper 100.0 %)", "optimal LQR\n(paper 89.8 %)"]
    assert not any("paper" in t.get_text() for t in bar_ax.texts)


def test_comparison_runs_go_on_past_the_stop_with_the_same_steps() -> None:
    from gflqr_cas.baseline import compute_baseline
    from gflqr_cas.jobs.common import controller_and_system
    from gflqr_cas.jobs.figures import comparison_runs
    from gflqr_cas.scenarios import training_cases

    root = Path(__file__).resolve().parents[1]
    ctrl, system = controller_and_system(root / "models" / "gflqr_planar2dof.json")
    cases = training_cases(system.cfg.cases)
    cmp = comparison_runs(system, ctrl, compute_baseline(system, cases), cases)
    sim = system.cfg.sim
    assert np.degrees(cmp.case.start).tolist() == [180.0, 0.0]
    assert np.degrees(cmp.case.target).round(9).tolist() == [90.0, 45.0]
    for stop, full in ((cmp.gflqr, cmp.gflqr_full), (cmp.lqr, cmp.lqr_full)):
        assert stop.success and stop.steps < sim.max_steps
        assert stop.states is not None and full.states is not None
        assert full.torques is not None and stop.torques is not None
        # Past the stop: the whole horizon, and bit for bit the same run up to the stop.
        assert full.steps == sim.max_steps
        np.testing.assert_array_equal(full.states[: stop.steps + 1], stop.states)
        np.testing.assert_array_equal(full.torques[: stop.steps], stop.torques)
        # The stop rule fired where the error first met the tolerance.
        err = np.max(np.abs(full.states - cmp.case.xstar), axis=1)
        assert int(np.argmax(err <= sim.tol)) == stop.steps
