"""``gflqr-cas report``: one Markdown and one self-contained HTML page of a run.

The Markdown is rendered to HTML by markdown-it-py (CommonMark with tables); figures
are embedded as ``data:`` URIs so that the page is one file to send.
"""

from __future__ import annotations

import base64
import html
import json
import mimetypes
import os
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import ArtifactError
from ..files import atomic_write_text
from ..tables import Column, write_table
from .common import controller_and_system, input_dir, output_dir
from .figures import check_study_dir, cma_history_file, figures


def _mirror_symmetric(ctrl: Any) -> bool:
    """Whether the tree's genes are those of an odd or even genome (docs/conventions.md §5)."""
    from ..genome import Genome

    for symmetry in ("odd", "even"):
        try:
            genome = Genome(ctrl.shape, symmetry)
        except ValueError:  # odd needs an odd number of bid levels
            continue
        if genome.holds(ctrl.genes):
            return True
    return False


def _polish_steps(polish: Any) -> list[str]:
    """Each ``gflqr-cas polish`` a tree went through, oldest first."""
    if not isinstance(polish, dict):
        return []
    plants = polish.get("plants") or []
    on = (
        " with the cases also run on the arm scaled by "
        + " and ".join("(" + ", ".join(f"{k:g}" for k in p) + ")" for p in plants)
        + " (masses, then lengths) in its objective"
        if plants
        else ""
    )
    symmetry = polish.get("symmetry")
    within = (
        f" within the {symmetry}-symmetric genes" if symmetry in ("odd", "even") else ""
    )
    scores = polish.get("scores") or []
    moved = f", objective {scores[0]:.4f} -> {scores[-1]:.4f}" if len(scores) > 1 else ""
    step = f"`gflqr-cas polish`, {polish.get('sweeps', '?')} sweeps{within}{on}{moved}"
    return [*_polish_steps(polish.get("previous")), step]


def _polish_sentence(polish: Any) -> str:
    """What ``gflqr-cas polish`` did to the tree after training, if it did."""
    steps = _polish_steps(polish)
    if not steps:
        return ""
    return (
        " Then polished (" + "), then again (".join(steps) + "; docs/conventions.md §9); "
        "the score below is the nominal one."
    )


def per_case_columns(n_joints: int = 2) -> tuple[Column, ...]:
    """Columns of the per-case table (``per_case.csv`` and its Markdown): one IAC per
    joint and controller (``n_joints = 2``: :data:`PER_CASE_COLUMNS`)."""
    joints = range(1, n_joints + 1)
    return (
        Column("case", int),
        Column("label", str),
        Column("J_gflqr", float, ".10g"),
        Column("J_lqr", float, ".10g"),
        Column("ratio", float, ".10g"),
        Column("Ts_gflqr", float, ".10g"),
        Column("Ts_lqr", float, ".10g"),
        *(Column(f"IAC{j}_gflqr", float, ".10g") for j in joints),
        *(Column(f"IAC{j}_lqr", float, ".10g") for j in joints),
        Column("settled_gflqr", bool),
    )


#: Columns of the per-case table of the paper's 2-joint arm.
PER_CASE_COLUMNS = per_case_columns(2)


def _md_keys(n_joints: int) -> list[str]:
    return [c.name for c in per_case_columns(n_joints) if c.name != "settled_gflqr"]


def _comparison_title(system: Any) -> str:
    """``(180°, 0°) → (90°, 45°)``: the comparison figure's case, one angle per joint."""
    from ..scenarios import training_cases
    from .figures import comparison_case

    case = comparison_case(training_cases(system.cfg.cases, n_joints=system.n))
    start, target = (", ".join(f"{np.degrees(v):g}°" for v in a) for a in (case.start, case.target))
    return f"({start}) → ({target})"


def _cost_terms(n_joints: int) -> str:
    """``IAC1/τ1max + IAC2/τ2max`` (one term per joint)."""
    return " + ".join(f"IAC{j}/τ{j}max" for j in range(1, n_joints + 1))


def _mirror_pair(n_joints: int) -> str:
    """``(0,0)→(a,b) and (180,0)→(180−a,−b)`` for two joints, one angle per joint."""
    zeros = ",".join(["0"] * (n_joints - 1))
    names = "abcdefgh"[:n_joints]
    return (
        f"(0,{zeros})→({','.join(names)}) and (180,{zeros})→"
        f"(180−{names[0]},{','.join('−' + v for v in names[1:])})"
    )


def _tree_name(shape: Any) -> str | None:
    """The shape's name in :data:`gflqr_cas.fuzzy.TREES`, or ``None`` for another shape."""
    from ..fuzzy import TREES, TreeShape

    for name, fields in TREES.items():
        if shape == TreeShape(n_joints=shape.n_joints, **fields):
            return name
    return None


def _tree_line(shape: Any) -> list[str]:
    """A line saying the tree is not the paper's, when it is not (docs/conventions.md §6)."""
    name = _tree_name(shape)
    if name is not None:
        if name == "paper":
            return []
        return [
            f"Tree: `{name}`, beyond the paper: the paper's rules and membership "
            f"functions with consequents on {shape.n_q_levels:,} levels and bounds on "
            f"a {shape.bound_grid:,}-point grid (docs/conventions.md §6).",
            "",
        ]
    return [
        "Tree: not the paper's: "
        + ", ".join(f"{k} {v}" for k, v in vars(shape).items() if v is not None)
        + ".",
        "",
    ]


def bound_section(
    bound_path: str | Path | None, shape: Any, base: Any, rows: list[dict[str, Any]]
) -> list[str]:
    """ "What the tree can do": the specialist bound (:mod:`gflqr_cas.bound`) and the gap.

    From ``bound_path`` (refused by name if it is of another tree, baseline or case
    list), else from the package's bound for this tree and baseline; nothing if none.
    """
    from ..bound import load_bound, shipped_bound

    name = _tree_name(shape)
    labels = [r["label"] for r in rows]
    if bound_path is not None:
        bound = load_bound(bound_path)
        where = f"--bound '{bound_path}'"
        bound.check_matches(name or "(not a named tree)", base.key, labels, where)
    else:
        found = shipped_bound(name, base.key) if name else None
        if found is None or list(found.labels) != labels:
            return []
        bound = found
    ratios = np.array([r["ratio"] for r in rows])
    gap = ratios - bound.ratios
    widest = [int(i) for i in np.argsort(-gap, kind="stable")[:5]]
    return [
        "## What the tree can do",
        "",
        "A specialist is a tree of this shape trained on one case alone. The specialists "
        f"({bound.method}) reach a mean J / J_LQR* of **{bound.mean:.4f}** over the "
        f"{len(rows)} cases, {bound.below_one} of them below 1. A single tree of this "
        "shape for all the cases cannot do better on average, up to the specialists' own "
        "search shortfall: "
        f"this controller's {ratios.mean():.4f} is {ratios.mean() - bound.mean:+.4f} from "
        f"it. Measured with `{bound.command}`.",
        "",
        "| case | label | J / J_LQR* | specialist | gap |",
        "|---|---|---|---|---|",
        *[
            f"| {i} | {labels[i]} | {ratios[i]:.4f} | {bound.ratios[i]:.4f} | {gap[i]:+.4f} |"
            for i in widest
        ],
        "",
        "The five cases furthest from their specialist.",
        "",
    ]


def per_case_table(system: Any, ctrl: Any, base: Any = None) -> tuple[list[dict[str, Any]], Any]:
    """J, J/J_LQR*, Ts and IACs (one per joint) of both controllers on every training case."""
    from ..baseline import compute_baseline
    from ..loop import ClosedLoop
    from ..scenarios import case_arrays, training_cases

    cases = training_cases(system.cfg.cases, n_joints=system.n)
    base = base if base is not None else compute_baseline(system, cases)
    x0, xs = case_arrays(cases)
    eng = ClosedLoop.gflqr(system, ctrl.shape).engine()
    g = eng.run(x0, xs, ctrl.vector, np.ones(eng.nplant))
    joints = range(system.n)
    rows = []
    for i, c in enumerate(cases):
        row: dict[str, Any] = {
            "case": i,
            "label": c.label,
            "J_gflqr": float(g.cost[i]),
            "J_lqr": float(base.cost[i]),
            "ratio": float(g.cost[i] / base.cost[i]),
            "Ts_gflqr": float(g.ts[i]),
            "Ts_lqr": float(base.ts[i]),
        }
        row.update({f"IAC{j + 1}_gflqr": float(g.iac[i, j]) for j in joints})
        row.update({f"IAC{j + 1}_lqr": float(base.iac[i, j]) for j in joints})
        row["settled_gflqr"] = bool(g.success[i])
        rows.append(row)
    return rows, base


def _verification_section(cert_dir: Path, out: Path) -> list[str]:
    """The checks of a ``gflqr-cas verify`` certificate, with a link to it."""
    from ..artifacts import read_json_file

    path = cert_dir / "certificate.json"
    cert = read_json_file(path, f"certificate '{path}'", max_bytes=8 << 20)
    if not isinstance(cert, dict) or not isinstance(cert.get("checks"), dict):
        raise ArtifactError(f"'{path}' is not a gflqr-cas verify certificate")
    link = os.path.relpath((cert_dir / "certificate.md").resolve(), out.resolve())
    lines = [
        "## Verification",
        "",
        f"Certificate: [{link}]({link}) (`gflqr-cas verify`, preset "
        f"`{cert.get('preset', '?')}`; docs/verification.md says what each check proves). "
        f"Passed: **{cert.get('passed')}**.",
        "",
        "| check | status | enforced | margin |",
        "|---|---|---|---|",
    ]
    for chk in cert["checks"].values():
        margin = chk.get("margin")
        m = f"{margin:.4g}" if isinstance(margin, (int, float)) else str(margin)
        enforced = "yes" if chk.get("enforced") else "no"
        lines.append(f"| {chk.get('title')} | {chk.get('status')} | {enforced} | {m} |")
    lines.append("")
    lines += [f"- failure: {f}" for f in cert.get("failures", [])]
    return [*lines, ""]


def _variance_note(rob: dict[str, Any] | None) -> list[str]:
    """Say why GF-LQR's median control variance can exceed LQR*'s while it uses less."""
    try:
        g, q = rob["both_finished"]["gflqr"], rob["both_finished"]["lqr"]  # type: ignore[index]
        gv, qv = g["control_variance"]["p50"], q["control_variance"]["p50"]
        gi, qi = g["IAC"]["p50"], q["IAC"]["p50"]
        gt, qt = g["Ts"]["p50"], q["Ts"]["p50"]
    except (KeyError, TypeError):
        return []
    if gv <= qv:
        return []
    return [
        f"GF-LQR's median control variance ({gv:,.0f} N²m²) is above LQR*'s ({qv:,.0f}) "
        f"although its median effort IAC is lower ({gi:.0f} against {qi:.0f} N·m·s). The "
        "variance is taken over the steps a run lasts: GF-LQR settles sooner (median Ts "
        f"{gt:.3g} s against {qt:.3g} s) with its torque concentrated in the first, often "
        "saturated, part of the move, so a shorter run of larger torques has the larger "
        "variance. Its upper quantiles (p75, p95) are the lower ones.",
        "",
    ]


def _score_labels(training: dict[str, Any], score: float, below: int, n_cases: int) -> list[str]:
    """Name the baseline behind each score when the training summary used another."""
    trained = training.get("score")
    if not isinstance(trained, (int, float)) or abs(float(trained) - score) < 1e-12:
        return []
    return [
        f"Scores: this report's {score:.4f} ({below} of {n_cases} cases below 1) is against "
        f"the reference above; the controller file's training score {float(trained):.4f} "
        "is against the baseline the run trained with. Both are the same tree.",
        "",
    ]


def _history_reference_note(run_dir: Path, base: Any) -> list[str]:
    """Say so when the run trained against another baseline than the report's."""
    from ..baseline import Baseline

    saved = run_dir / "baseline.json"
    if not saved.is_file():
        return []
    try:
        theirs = Baseline.from_json(json.loads(saved.read_text(encoding="utf-8")))
    except (OSError, ValueError, KeyError, TypeError, RecursionError) as exc:
        raise ArtifactError(f"'{saved}' is not a readable baseline table") from exc
    if theirs.key == base.key:
        return []
    return [
        "The history's scores are against the baseline the run trained with "
        f"(mean J_LQR* = {theirs.cost.mean():.4f}); the other figures and tables use "
        f"the current default baseline (mean J_LQR* = {base.cost.mean():.4f}).",
        "",
    ]


def _stage_note(path: Path) -> list[str]:
    """The CMA-ES stage in words: its end, where it stopped paying, its events."""
    from ..runfiles import PLATEAU_TOL, read_cma_history, stage_plateau

    evals, best, events = read_cma_history(path)
    if best.size == 0:
        return []
    flat = stage_plateau(evals, best, PLATEAU_TOL)
    lines = [
        f"The stage scored {int(evals[-1]):,} chromosomes and ended at {best[-1]:.4f} "
        f"(the training score, before the GA's generations); its best was within "
        f"{PLATEAU_TOL:g} of that from {flat:,} evaluations on "
        f"({100.0 * flat / max(int(evals[-1]), 1):.0f} % of the stage)."
    ]
    if events:
        lines[0] += " Its events: " + "; ".join(f"{e} at {d:,}" for d, e in events) + "."
    return [*lines, ""]


#: Units of the per-case columns, shown in the Markdown table's header.
UNITS = {
    "J_gflqr": "J GF-LQR [s]",
    "J_lqr": "J LQR* [s]",
    "ratio": "J / J_LQR* [-]",
    "Ts_gflqr": "Ts GF-LQR [s]",
    "Ts_lqr": "Ts LQR* [s]",
    **{f"IAC{j}_gflqr": f"IAC{j} GF-LQR [N·m·s]" for j in range(1, 10)},
    **{f"IAC{j}_lqr": f"IAC{j} LQR* [N·m·s]" for j in range(1, 10)},
}


def md_table(rows: list[dict[str, Any]], keys: list[str]) -> str:
    """A Markdown table of ``rows`` (floats to 4 significant digits; headers with units)."""
    out = ["| " + " | ".join(UNITS.get(k, k) for k in keys) + " |", "|" + "---|" * len(keys)]
    for r in rows:
        cells = [f"{r[k]:.4g}" if isinstance(r[k], float) else str(r[k]) for k in keys]
        out.append("| " + " | ".join(cells) + " |")
    return "\n".join(out)


def render_html(markdown: str, images: dict[str, Path], title: str = "GF-LQR report") -> str:
    """A self-contained HTML page of ``markdown``.

    Each image the Markdown links by a file name found in ``images`` is embedded as a
    ``data:`` URI; raw HTML in the Markdown is escaped, not passed through.
    """
    from markdown_it import MarkdownIt

    md = MarkdownIt("commonmark", {"html": False}).enable("table")
    by_name = {p.name: p for p in images.values()}
    tokens = md.parse(markdown)
    for block in tokens:
        for token in block.children or []:
            src = str(token.attrGet("src") or "") if token.type == "image" else ""
            if src in by_name:
                kind = mimetypes.guess_type(src)[0] or "image/png"
                data = base64.b64encode(by_name[src].read_bytes()).decode()
                token.attrSet("src", f"data:{kind};base64,{data}")
    body = md.renderer.render(tokens, md.options, {})
    style = (
        "body{font-family:sans-serif;max-width:1100px;margin:2em auto;}"
        "table{border-collapse:collapse;font-size:12px}td,th{border:1px solid #ccc;padding:2px 6px}"
        "img{max-width:100%}pre{background:#f4f4f4;padding:1em}"
    )
    return (
        f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>{html.escape(title)}</title>"
        f"<style>{style}</style></head><body>{body}</body></html>\n"
    )


def _headline(
    ratios: np.ndarray, rob: dict[str, Any] | None, n_joints: int = 2
) -> list[tuple[str, str, str]]:
    """Our figures beside the paper's; for another arm than the paper's two joints the
    paper's column says it is the 2-joint arm's (a reference, not a like-for-like)."""
    from ..paper import (
        PAPER_CASES_BELOW_ONE,
        PAPER_N_CASES,
        PAPER_RUNS_PER_CONTROLLER,
        PAPER_SCORE,
        PAPER_SUCCESS,
    )

    tag = "" if n_joints == 2 else " (2-joint arm)"
    rows = [
        ("mean J / J_LQR* (score)", f"{ratios.mean():.4f}", f"{PAPER_SCORE}{tag}"),
        (
            "cases with J < J_LQR*",
            f"{int(np.sum(ratios < 1))}/{len(ratios)}",
            f"{PAPER_CASES_BELOW_ONE}/{PAPER_N_CASES}{tag}",
        ),
    ]
    if rob:
        for name, label in (
            ("gflqr", "GF-LQR success under ±10 %"),
            ("lqr", "optimal LQR success under ±10 %"),
        ):
            rows.append(
                (
                    label,
                    f"{100 * rob['success'][name]:.2f} %",
                    f"{100 * PAPER_SUCCESS[name]:.1f} %{tag}",
                )
            )
        rows.append(
            (
                "robustness runs per controller",
                f"{rob['runs'] // 2:,}",
                f"{PAPER_RUNS_PER_CONTROLLER:,}{tag}",
            )
        )
    return rows


def _robustness_statistics(study: Path | None) -> tuple[dict[str, Any] | None, str]:
    if study is None or not (study / "statistics.json").is_file():
        return None, ""
    try:
        stats = json.loads((study / "statistics.json").read_text(encoding="utf-8"))
        text = (study / "statistics.txt").read_text(encoding="utf-8")
    except (OSError, ValueError, RecursionError) as exc:
        raise ArtifactError(f"the statistics of study '{study}' are unreadable: {exc}") from exc
    return stats, text


def deployment_section(folder: Path | None) -> list[str]:
    """The deployment table of ``robustness --deployment`` studies, as Markdown lines."""
    from .robustness import DEPLOYMENT_LABELS

    if folder is None:
        return []
    path = folder / "deployment.json"
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
        rows = [(DEPLOYMENT_LABELS.get(r["condition"], r["condition"]), r) for r in data["rows"]]
        head = (
            f"{data['draws_per_case']:,} plant draws per case (±{100 * data['spread']:g} % "
            f"masses and lengths, seed {data['seed']}) under each condition, both "
            f"controllers on the same draws (`{data['controller']}`)."
        )
        lines = [
            f"| {label} | {100 * r['gflqr']:.2f} % | {100 * r['lqr']:.2f} % | {r['conditions']} |"
            for label, r in rows
        ]
    except (OSError, ValueError, KeyError, TypeError, RecursionError) as exc:
        raise ArtifactError(f"--deployment: '{path}' is not a readable deployment table") from exc
    return [
        "## Deployment conditions",
        "",
        head,
        "",
        "| condition | GF-LQR success | optimal LQR success | settings |",
        "|---|---|---|---|",
        *lines,
        "",
    ]


def _trained_for(sim: Any, training: dict[str, Any]) -> list[str]:
    """A line on the run settings when they are not the paper's (docs/conventions.md §9)."""
    delays = training.get("delay_steps") or [sim.delay_steps]
    if list(delays) == [0] and sim.settling == "first":
        return []
    rule = sim.settling + (f" (hold_time {sim.hold_time:g} s)" if sim.settling == "hold" else "")
    return [
        f"Run settings: trained and evaluated with delay_steps {sim.delay_steps}"
        + (f" (scored over delays {', '.join(map(str, delays))})" if len(delays) > 1 else "")
        + f", settling = {rule}; the baseline is optimised under the same settings.",
        "",
    ]


def report(
    run_dir: str | Path,
    out_dir: str | Path | None = None,
    robustness_dir: str | Path | None = None,
    controller_path: str | Path | None = None,
    *,
    deployment_dir: str | Path | None = None,
    verify_dir: str | Path | None = None,
    bound_path: str | Path | None = None,
) -> tuple[Path, Path]:
    """``gflqr-cas report``: ``report.md``, ``report.html`` and ``per_case.csv``.

    ``deployment_dir`` (``robustness --deployment``'s folder) adds the table of
    success rates under the deployment conditions; ``bound_path`` a specialist bound
    (:mod:`gflqr_cas.bound`; by default the package's for this tree and baseline).
    Returns the Markdown and HTML paths.
    """
    from ..files import check_output_path

    run = input_dir(run_dir, "RUN_DIR")
    deployment = (
        input_dir(deployment_dir, "--deployment", "deployment.json", "a deployment study folder")
        if deployment_dir is not None
        else None
    )
    study = check_study_dir(robustness_dir) if robustness_dir is not None else None
    ctrl_path = Path(controller_path) if controller_path else run / "best_controller.json"
    out = output_dir(out_dir if out_dir is not None else run / "report", "--out")
    paths = {name: check_output_path(out / name) for name in ("report.md", "report.html")}
    csv_path = check_output_path(out / "per_case.csv")
    ctrl, system = controller_and_system(ctrl_path)
    rows, base = per_case_table(system, ctrl)
    # Before the figures: a bound of another tree, baseline or case list is refused
    # before anything is written.
    bound_lines = bound_section(bound_path, ctrl.shape, base, rows)
    figs = figures(ctrl_path, out, run, study, ctrl_system=(ctrl, system), base=base).made
    ratios = np.array([r["ratio"] for r in rows])
    rob, rob_text = _robustness_statistics(study)
    training = ctrl.training
    settings = training.get("settings", {})
    evaluations = training.get("evaluations")
    n_cases = len(rows)
    md = [
        "# GF-LQR report",
        "",
        f"Controller: `{ctrl_path}` (generation {training.get('generation', '?')}; GA "
        "settings "
        + ", ".join(f"{k} {v}" for k, v in settings.items())
        + "). "
        + (
            f"Training scored {evaluations:,} chromosomes in all, each one a closed-loop "
            f"run per training case."
            if isinstance(evaluations, int)
            else ""
        )
        + _polish_sentence(training.get("polish")),
        "",
        *_tree_line(ctrl.shape),
        *_trained_for(system.cfg.sim, training),
        f"Reference: per-case optimal static LQR (LQR*), mean J_LQR* = {base.cost.mean():.4f}. "
        f"Baseline `{base.key}` is the table's cache key: a digest of the arm, the run "
        "settings, the cases and the optimiser's settings and version, so a table is "
        "reused only for exactly these. Its optimiser (a grid scan, restarting CMA-ES, "
        "pooling of optima across cases, further rounds and a local polish; "
        f"docs/conventions.md §4) may spend up to {base.settings.budget:,} closed-loop "
        "runs on each case.",
        "",
        *_score_labels(training, float(ratios.mean()), int(np.sum(ratios < 1)), n_cases),
        "## Ours against the paper",
        "",
        "| quantity | ours | paper |",
        "|---|---|---|",
        *[f"| {a} | {b} | {c} |" for a, b, c in _headline(ratios, rob, system.n)],
        "",
        *bound_lines,
    ]
    for name, title in (
        ("history", "Training history"),
        ("cma", "CMA-ES stage"),
        ("surfaces", "FIS control surfaces"),
        ("comparison", f"Single case {_comparison_title(system)}"),
        ("robustness", "Robustness"),
    ):
        if name in figs:
            md += [f"## {title}", "", f"![{title}]({figs[name].name})", ""]
        if name == "history" and name in figs:
            md += _history_reference_note(run, base)
        if name == "cma" and name in figs:
            stage = cma_history_file(run, ctrl_path)
            md += _stage_note(stage) if stage is not None else []
    if rob_text:
        md += ["## Robustness statistics", "", "```", rob_text.rstrip(), "```", ""]
        md += _variance_note(rob)
    md += deployment_section(deployment)
    if verify_dir is not None:
        md += _verification_section(input_dir(verify_dir, "--verify"), out)
    md += [
        "## Per case",
        "",
        f"J = Ts + {_cost_terms(system.n)} (docs/conventions.md §2) is in seconds. The "
        f"cases come in mirror-image pairs, {_mirror_pair(system.n)}: for the "
        "arm in space the dynamics and a mirror-symmetric tree treat both alike "
        + (
            "(docs/conventions.md §3), so their rows agree to rounding; they are not "
            "duplicates of one run."
            if _mirror_symmetric(ctrl)
            else "(docs/conventions.md §3). This tree is not mirror-symmetric (its "
            "genes are not those of an odd or even genome), so the rows of a pair differ."
        ),
        "",
        md_table(rows, _md_keys(system.n)),
        "",
    ]
    text = "\n".join(md)
    write_table(csv_path, per_case_columns(system.n), rows)
    atomic_write_text(paths["report.md"], text)
    atomic_write_text(paths["report.html"], render_html(text, figs))
    return paths["report.md"], paths["report.html"]
