"""The paper's figures (gflqr_cas.paper): consistent with the case set, stated nowhere else."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from gflqr_cas import paper
from gflqr_cas.config import CasesConfig
from gflqr_cas.robustness import CONTROLLERS
from gflqr_cas.scenarios import training_cases

PACKAGE = Path(paper.__file__).resolve().parent


def test_case_count_follows_the_case_set() -> None:
    cfg = CasesConfig()
    grid = len(cfg.theta1_targets) * len(cfg.theta2_targets)
    # Each start is itself a grid target (and is left out), so 2 * (5 * 9 - 1).
    assert paper.PAPER_N_CASES == len(cfg.starts) * (grid - 1) == 88
    # The paper's study total: 11,376 draws per case = 1,001,088 runs per controller.
    assert paper.PAPER_RUNS_PER_CONTROLLER == 1_001_088
    assert 0 < paper.PAPER_CASES_BELOW_ONE <= paper.PAPER_N_CASES


def test_comparison_case_is_a_training_case() -> None:
    start, target = (np.radians(v) for v in paper.COMPARISON_CASE)
    hits = [
        c for c in training_cases() if np.allclose(c.start, start) and np.allclose(c.target, target)
    ]
    assert [c.label for c in hits] == ["(180,0)->(90,45)"]


def test_success_rates_name_the_studys_controllers() -> None:
    assert set(paper.PAPER_SUCCESS) == set(CONTROLLERS)
    assert all(0.0 <= v <= 1.0 for v in paper.PAPER_SUCCESS.values())


def test_figures_are_stated_only_in_paper_py() -> None:
    # The reported figures as code literals (docstrings may quote them in words).
    literal = re.compile(r"(?<![\w.])(0\.815|0\.898|11_?376|86)(?![\w.])")
    offenders = []
    for path in sorted(PACKAGE.glob("**/*.py")):
        if path.name == "paper.py":
            continue
        for k, line in enumerate(path.read_text().splitlines(), 1):
            code = line.split("#", 1)[0]
            if literal.search(code) and not code.lstrip().startswith(('"', "'", "``")):
                offenders.append(f"{path.name}:{k}: {line.strip()}")
    assert not offenders, "\n".join(offenders)
