"""The report job: headline against the paper, figures, per-case table, self-contained HTML."""

from __future__ import annotations

import csv
import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from gflqr_cas import baseline
from gflqr_cas.baseline import BaselineSettings, compute_baseline
from gflqr_cas.cli import main

# The report compares against the default 88-case baseline; a small budget keeps the
# test fast (the report's logic does not depend on how good the reference is).
CHEAP = replace(
    BaselineSettings(), grid=3, starts=1, popsize=4, generations=2, polish_generations=1, rounds=0
)


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory) -> Path:
    run = tmp_path_factory.mktemp("run")
    args = [
        "train",
        "--cases",
        "3",
        "--pop-size",
        "4",
        "--islands",
        "2",
        "--baseline-generations",
        "3",
        "--generations",
        "2",
        # One CMA-ES iteration (18 chromosomes of the odd genome): its stage figure.
        "--cma-evaluations",
        "16",
        "--out",
        str(run),
    ]
    assert main(args) == 0
    return run


def test_report_has_headline_figures_and_every_case(run_dir, tmp_path, monkeypatch) -> None:
    monkeypatch.setattr(
        baseline, "compute_baseline", lambda system, cases: compute_baseline(system, cases, CHEAP)
    )
    out = tmp_path / "report"
    assert main(["report", str(run_dir), "-o", str(out)]) == 0
    md = (out / "report.md").read_text()
    assert "| mean J / J_LQR* (score) |" in md and "| 0.815 |" in md
    assert "symmetry odd" in md  # the GA settings the controller was trained with
    # The run trained on 3 cases with its own baseline: the report says so.
    assert "against the baseline the run trained with" in md
    table = [line for line in md.splitlines() if line.startswith("| ") and "->" in line]
    assert len(table) == 88
    for name in ("history.png", "cma_stage.png", "surfaces.png", "comparison.png"):
        assert (out / name).stat().st_size > 10_000
    # The stage in words, from the run's cma_history.csv.
    cma = json.loads((run_dir / "summary.json").read_text())["cma"]
    assert "## CMA-ES stage" in md
    assert f"The stage scored {cma['evaluations']:,} chromosomes and ended at" in md
    html = (out / "report.html").read_text()
    assert html.count("data:image/png;base64,") == 4
    assert "<table>" in html


def test_render_html_embeds_images_and_escapes_html(tmp_path) -> None:
    from gflqr_cas.jobs.report import render_html

    png = tmp_path / "fig.png"
    png.write_bytes(b"\x89PNG fake bytes")
    page = render_html(
        "# Title\n\n![A figure](fig.png)\n\n| a | b |\n|---|---|\n| 1 | <b>x</b> |\n\n`code`\n",
        {"fig": png},
    )
    import base64

    assert f"data:image/png;base64,{base64.b64encode(png.read_bytes()).decode()}" in page
    assert "<h1>Title</h1>" in page and "<table>" in page and "<td>1</td>" in page
    assert "&lt;b&gt;x&lt;/b&gt;" in page and "<b>x</b>" not in page
    assert "<code>code</code>" in page
    assert 'src="fig.png"' not in page


def test_report_links_a_certificate_and_labels_units(run_dir, tmp_path, monkeypatch) -> None:
    import json

    monkeypatch.setattr(
        baseline, "compute_baseline", lambda system, cases: compute_baseline(system, cases, CHEAP)
    )
    cert = tmp_path / "cert"
    cert.mkdir()
    (cert / "certificate.md").write_text("# certificate\n")
    (cert / "certificate.json").write_text(
        json.dumps(
            {
                "preset": "quick",
                "passed": False,
                "failures": ["frozen-Q loop unstable at target [0, 0] deg"],
                "checks": {
                    "local": {
                        "title": "local stability",
                        "status": "holds",
                        "enforced": True,
                        "margin": 0.0916,
                    },
                },
            }
        )
    )
    out = tmp_path / "report"
    assert main(["report", str(run_dir), "-o", str(out), "--verify", str(cert)]) == 0
    md = (out / "report.md").read_text()
    assert "## Verification" in md and "(../cert/certificate.md)" in md
    assert "| local stability | holds | yes | 0.0916 |" in md
    assert "- failure: frozen-Q loop unstable" in md
    assert "J / J_LQR* [-]" in md and "IAC1 GF-LQR [N·m·s]" in md
    assert "mirror-image pairs" in md and "cache key" in md
    assert main(["report", str(run_dir), "-o", str(out), "--verify", str(tmp_path / "no")]) == 1


def test_report_states_a_bound_file_and_refuses_one_of_another_baseline(
    run_dir, tmp_path, monkeypatch, capsys
) -> None:
    from gflqr_cas.bound import SpecialistBound, save_bound
    from gflqr_cas.dynamics import build_system
    from gflqr_cas.scenarios import training_cases

    monkeypatch.setattr(
        baseline, "compute_baseline", lambda system, cases: compute_baseline(system, cases, CHEAP)
    )
    cases = training_cases()
    key = compute_baseline(build_system(), cases, CHEAP).key
    ratios = np.linspace(0.7, 0.9, len(cases))
    bound = SpecialistBound("paper", key, tuple(c.label for c in cases), ratios, "m", "cmd x")
    path = save_bound(bound, tmp_path / "bound.json")
    out = tmp_path / "report"
    assert main(["report", str(run_dir), "-o", str(out), "--bound", str(path)]) == 0
    md = (out / "report.md").read_text()
    assert "## What the tree can do" in md and f"**{ratios.mean():.4f}**" in md
    with (out / "per_case.csv").open(newline="") as fh:
        rows = {int(r["case"]): float(r["ratio"]) for r in csv.DictReader(fh)}
    gap = np.array([rows[i] for i in range(len(cases))]) - ratios
    section = md.split("## What the tree can do")[1].split("\n## ")[0]
    listed = [r.split("|")[1:6] for r in section.splitlines() if r.startswith("| ") and "->" in r]
    assert len(listed) == 5
    for case, label, ratio, spec, g in listed:
        i = int(case)
        assert label.strip() == cases[i].label and float(spec) == round(ratios[i], 4)
        # The per-case CSV (rounded) gives the same ratio and gap: the widest five.
        assert float(ratio) == pytest.approx(rows[i], rel=1e-3)
        assert float(g) == pytest.approx(gap[i], abs=1e-3 * max(1.0, abs(gap[i])))
    assert min(float(r[4]) for r in listed) >= np.sort(gap)[-5] * (1 - 1e-3) - 1e-3
    # A bound of another baseline is refused by name, and no report is written.
    other = SpecialistBound("paper", "0000", bound.labels, ratios, "m", "cmd")
    save_bound(other, tmp_path / "other.json")
    out2 = tmp_path / "report2"
    args = ["report", str(run_dir), "-o", str(out2), "--bound", str(tmp_path / "other.json")]
    assert main(args) == 1
    assert "computed against baseline 0000" in capsys.readouterr().err
    assert not (out2 / "report.md").exists()


def test_the_report_says_whether_the_tree_treats_mirror_pairs_alike() -> None:
    """An odd-genome tree is mirror-symmetric; one changed gene makes it not."""
    import dataclasses

    from gflqr_cas.artifacts import load_controller
    from gflqr_cas.jobs.report import _mirror_symmetric

    ctrl = load_controller(Path(__file__).resolve().parents[1] / "models" / "gflqr_planar2dof.json")
    assert _mirror_symmetric(ctrl)
    genes = ctrl.genes.copy()
    from gflqr_cas.genome import gene_cardinality

    genes[0] = (genes[0] + 1) % gene_cardinality(ctrl.shape)[0]
    assert not _mirror_symmetric(dataclasses.replace(ctrl, genes=genes))
