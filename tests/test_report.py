"""The report job: headline against the paper, figures, per-case table, self-contained HTML."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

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
        "--cma-evaluations",
        "0",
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
    for name in ("history.png", "surfaces.png", "comparison.png"):
        assert (out / name).stat().st_size > 10_000
    html = (out / "report.html").read_text()
    assert html.count("data:image/png;base64,") == 3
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
