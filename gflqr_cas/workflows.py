"""Jobs behind the CLI commands other than training: robustness, figures, report.

Each is a plain function over paths and settings (the CLI only parses), so that
tests and scripts run exactly what a user runs.
"""

from __future__ import annotations

import base64
import html
import json
import time
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from .artifacts import TrainedController, check_compatible, load_controller
from .baseline import Baseline, compute_baseline, static_lqr_engine
from .dynamics import System, build_system
from .errors import ConfigError
from .loop import ClosedLoop, RolloutResult
from .robustness import (
    PAPER_DRAWS_PER_CASE,
    StudySettings,
    format_statistics,
    merge_chunks,
    run_study,
    statistics,
)
from .scenarios import Case, training_cases

COMPARISON_CASE = ((180.0, 0.0), (90.0, 45.0))


def controller_and_system(
    path: str | Path, cfg: Any | None = None
) -> tuple[TrainedController, System]:
    """Load a controller and build the arm it was trained for (or ``cfg``'s, checked)."""
    ctrl = load_controller(path)
    system = build_system(cfg if cfg is not None else ctrl.config)
    check_compatible(ctrl, system, f"controller file '{path}'")
    return ctrl, system


def robustness_job(
    controller_path: str | Path,
    out_dir: Path,
    settings: StudySettings,
    *,
    map: Callable[..., Any] | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> dict[str, Any]:
    """``gflqr-cas robustness``: run or resume a study in ``out_dir``; returns statistics."""
    ctrl, system = controller_and_system(controller_path)
    out_dir.mkdir(parents=True, exist_ok=True)
    meta_path = out_dir / "study.json"
    meta = {
        "settings": asdict(settings),
        "controller": str(controller_path),
        "chromosome": [int(g) for g in ctrl.genes],
    }
    if meta_path.is_file():
        old = json.loads(meta_path.read_text())
        if old.get("settings") != meta["settings"] or old.get("chromosome") != meta["chromosome"]:
            raise ConfigError(
                f"'{out_dir}' holds a study with other settings or another controller; "
                "use another --out directory"
            )
    else:
        meta_path.write_text(json.dumps(meta, indent=1))
    cases = training_cases(system.cfg.cases)
    base = compute_baseline(system, cases)
    t0 = time.monotonic()
    g_eng = ClosedLoop.gflqr(system, ctrl.shape).engine()
    l_eng = static_lqr_engine(system)
    table = run_study(
        cases,
        (g_eng, ctrl.vector),
        (l_eng, 10.0**base.log10_q),
        settings,
        out_dir,
        map=map,
        progress=progress,
    )
    stats = statistics(table)
    stats["wall_seconds"] = round(time.monotonic() - t0, 1)
    stats["runs"] = len(table["case"])
    stats["draws_per_case"] = settings.draws_per_case
    (out_dir / "statistics.json").write_text(json.dumps(stats, indent=1))
    (out_dir / "statistics.txt").write_text(format_statistics(stats) + "\n")
    return stats


def comparison_runs(
    system: System, ctrl: TrainedController, base: Baseline, cases: list[Case]
) -> tuple[Case, RolloutResult, RolloutResult]:
    """The paper's single case, (180°, 0°) → (90°, 45°): GF-LQR and its optimal LQR."""
    start, target = (np.radians(v) for v in COMPARISON_CASE)
    case = next(c for c in cases if np.allclose(c.start, start) and np.allclose(c.target, target))
    ones = system.dyn.nominal_params
    g = ClosedLoop.gflqr(system, ctrl.shape).simulate(case.x0, case.xstar, ctrl.vector, ones)
    q = 10.0 ** base.log10_q[case.index]
    lq = ClosedLoop.static_q(system).simulate(case.x0, case.xstar, q, ones)
    return case, g, lq


def figures_job(
    controller_path: str | Path,
    out_dir: Path,
    run_dir: Path | None = None,
    robustness_dir: Path | None = None,
) -> dict[str, Path]:
    """``gflqr-cas plot``: every figure of SPEC §8 that the inputs allow."""
    from . import plots

    ctrl, system = controller_and_system(controller_path)
    out_dir.mkdir(parents=True, exist_ok=True)
    made: dict[str, Path] = {}
    made["surfaces"] = plots.plot_surfaces(ctrl.shape, ctrl.params, out_dir / "surfaces.png")
    cases = training_cases(system.cfg.cases)
    base = compute_baseline(system, cases)
    case, g, lq = comparison_runs(system, ctrl, base, cases)
    made["comparison"] = plots.plot_comparison(
        g, lq, case.xstar, system.cfg.sim.dt, out_dir / "comparison.png", tau_max=system.tau_max
    )
    if run_dir is not None and (run_dir / "history.csv").is_file():
        made["history"] = plots.plot_training_history(
            run_dir / "history.csv", out_dir / "history.png"
        )
    if robustness_dir is not None:
        table = merge_chunks(robustness_dir)
        made["robustness"] = plots.plot_robustness(table, out_dir / "robustness.png")
    return made


def per_case_table(
    system: System, ctrl: TrainedController
) -> tuple[list[dict[str, Any]], Baseline]:
    """J, J/J_LQR*, Ts and IACs of both controllers on every training case."""
    cases = training_cases(system.cfg.cases)
    base = compute_baseline(system, cases)
    from .scenarios import case_arrays

    x0, xs = case_arrays(cases)
    g = ClosedLoop.gflqr(system, ctrl.shape).engine().run(
        x0, xs, ctrl.vector, np.ones(4)
    )
    rows = []
    for i, c in enumerate(cases):
        rows.append(
            {
                "case": i,
                "label": c.label,
                "J_gflqr": float(g.cost[i]),
                "J_lqr": float(base.cost[i]),
                "ratio": float(g.cost[i] / base.cost[i]),
                "Ts_gflqr": float(g.ts[i]),
                "Ts_lqr": float(base.ts[i]),
                "IAC1_gflqr": float(g.iac[i, 0]),
                "IAC2_gflqr": float(g.iac[i, 1]),
                "IAC1_lqr": float(base.iac[i, 0]),
                "IAC2_lqr": float(base.iac[i, 1]),
                "settled_gflqr": bool(g.success[i]),
            }
        )
    return rows, base


def _history_reference_note(run_dir: Path, base: Baseline) -> list[str]:
    """Say so when the run trained against another baseline than the report's."""
    saved = run_dir / "baseline.json"
    if not saved.is_file():
        return []
    theirs = Baseline.from_json(json.loads(saved.read_text()))
    if theirs.key == base.key:
        return []
    return [
        "The history's scores are against the baseline the run trained with "
        f"(mean J_LQR* = {theirs.cost.mean():.4f}); the other figures and tables use "
        f"the current default baseline (mean J_LQR* = {base.cost.mean():.4f}).",
        "",
    ]


def _md_table(rows: list[dict[str, Any]], keys: list[str]) -> str:
    out = ["| " + " | ".join(keys) + " |", "|" + "---|" * len(keys)]
    for r in rows:
        cells = [f"{r[k]:.4g}" if isinstance(r[k], float) else str(r[k]) for k in keys]
        out.append("| " + " | ".join(cells) + " |")
    return "\n".join(out)


def report_job(
    run_dir: Path,
    out_dir: Path | None = None,
    robustness_dir: Path | None = None,
    controller_path: Path | None = None,
) -> tuple[Path, Path]:
    """``gflqr-cas report``: one Markdown and one self-contained HTML page."""
    from .pipeline import PAPER_CASES_BELOW_ONE, PAPER_SCORE
    from .robustness import PAPER_SUCCESS

    ctrl_path = controller_path or run_dir / "best_controller.json"
    out = out_dir or run_dir / "report"
    out.mkdir(parents=True, exist_ok=True)
    figs = figures_job(ctrl_path, out, run_dir=run_dir, robustness_dir=robustness_dir)
    ctrl, system = controller_and_system(ctrl_path)
    rows, base = per_case_table(system, ctrl)
    ratios = np.array([r["ratio"] for r in rows])
    ours_rob: dict[str, Any] | None = None
    rob_text = ""
    if robustness_dir is not None and (robustness_dir / "statistics.json").is_file():
        ours_rob = json.loads((robustness_dir / "statistics.json").read_text())
        rob_text = (robustness_dir / "statistics.txt").read_text()
    headline = [
        ("mean J / J_LQR* (score)", f"{ratios.mean():.4f}", f"{PAPER_SCORE}"),
        (
            "cases with J < J_LQR*",
            f"{int(np.sum(ratios < 1))}/{len(ratios)}",
            f"{PAPER_CASES_BELOW_ONE}/88",
        ),
    ]
    if ours_rob:
        for name, label in (
            ("gflqr", "GF-LQR success under ±10 %"),
            ("lqr", "optimal LQR success under ±10 %"),
        ):
            headline.append(
                (
                    label,
                    f"{100 * ours_rob['success'][name]:.2f} %",
                    f"{100 * PAPER_SUCCESS[name]:.1f} %",
                )
            )
        headline.append(
            (
                "robustness runs per controller",
                f"{ours_rob['runs'] // 2:,}",
                f"{88 * PAPER_DRAWS_PER_CASE:,}",
            )
        )
    training = ctrl.training
    settings = training.get("settings", {})
    md = [
        "# GF-LQR report",
        "",
        f"Controller: `{ctrl_path}` (generation {training.get('generation', '?')}, "
        f"{training.get('evaluations', '?')} chromosome evaluations; GA settings "
        + ", ".join(f"{k} {v}" for k, v in settings.items())
        + ").",
        "",
        f"Reference: per-case optimal static LQR, mean J_LQR* = {base.cost.mean():.4f} "
        f"(baseline `{base.key}`, budget up to {base.settings.budget:,} runs per case).",
        "",
        "## Ours against the paper",
        "",
        "| quantity | ours | paper |",
        "|---|---|---|",
        *[f"| {a} | {b} | {c} |" for a, b, c in headline],
        "",
    ]
    for name, title in (
        ("history", "Training history"),
        ("surfaces", "FIS control surfaces"),
        ("comparison", "Single case (180°, 0°) → (90°, 45°)"),
        ("robustness", "Robustness"),
    ):
        if name in figs:
            md += [f"## {title}", "", f"![{title}]({figs[name].name})", ""]
        if name == "history" and name in figs:
            md += _history_reference_note(run_dir, base)
    if rob_text:
        md += ["## Robustness statistics", "", "```", rob_text.rstrip(), "```", ""]
    keys = [
        "case",
        "label",
        "J_gflqr",
        "J_lqr",
        "ratio",
        "Ts_gflqr",
        "Ts_lqr",
        "IAC1_gflqr",
        "IAC2_gflqr",
        "IAC1_lqr",
        "IAC2_lqr",
    ]
    md += ["## Per case", "", _md_table(rows, keys), ""]
    md_path = out / "report.md"
    md_path.write_text("\n".join(md))
    html_path = out / "report.html"
    html_path.write_text(_html(md, figs))
    return md_path, html_path


def _html(md_lines: list[str], figs: dict[str, Path]) -> str:
    """A small Markdown-to-HTML rendering with images inlined (self-contained page)."""
    body: list[str] = []
    in_table = in_pre = False
    by_name = {p.name: p for p in figs.values()}
    for line in md_lines:
        if line.startswith("```"):
            body.append("</pre>" if in_pre else "<pre>")
            in_pre = not in_pre
            continue
        if in_pre:
            body.append(html.escape(line))
            continue
        if line.startswith("|"):
            cells = [c.strip() for c in line.strip("|").split("|")]
            if set("".join(cells)) <= {"-"}:
                continue
            if not in_table:
                body.append("<table>")
                in_table = True
                body.append("<tr>" + "".join(f"<th>{html.escape(c)}</th>" for c in cells) + "</tr>")
            else:
                body.append("<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in cells) + "</tr>")
            continue
        if in_table:
            body.append("</table>")
            in_table = False
        if line.startswith("# "):
            body.append(f"<h1>{html.escape(line[2:])}</h1>")
        elif line.startswith("## "):
            body.append(f"<h2>{html.escape(line[3:])}</h2>")
        elif line.startswith("!["):
            name = line[line.rindex("(") + 1 : -1]
            data = base64.b64encode(by_name[name].read_bytes()).decode()
            body.append(f'<img alt="{html.escape(name)}" src="data:image/png;base64,{data}">')
        elif line:
            body.append(f"<p>{html.escape(line).replace('`', '')}</p>")
    if in_table:
        body.append("</table>")
    style = (
        "body{font-family:sans-serif;max-width:1100px;margin:2em auto;}"
        "table{border-collapse:collapse;font-size:12px}td,th{border:1px solid #ccc;padding:2px 6px}"
        "img{max-width:100%}pre{background:#f4f4f4;padding:1em}"
    )
    return (
        f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>GF-LQR report</title>"
        f"<style>{style}</style></head><body>{''.join(body)}</body></html>\n"
    )
