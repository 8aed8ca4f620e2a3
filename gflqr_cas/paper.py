"""The paper's reported figures and its comparison case, each stated once.

The toolkit prints and plots its own results beside these; nothing computes with
them. Each constant names the section of ``docs/conventions.md`` that states it. The
names keep the ``PAPER_`` prefix so that, imported into another module, a figure
still reads as the paper's and not as one of ours.
"""

from __future__ import annotations

from .config import CasesConfig
from .scenarios import training_cases

__all__ = [
    "COMPARISON_CASE",
    "PAPER_CASES_BELOW_ONE",
    "PAPER_DRAWS_PER_CASE",
    "PAPER_N_CASES",
    "PAPER_RUNS_PER_CONTROLLER",
    "PAPER_SCORE",
    "PAPER_SUCCESS",
]

#: Number of training cases of the paper's case set (``docs/conventions.md §3``, the
#: :class:`~gflqr_cas.config.CasesConfig` defaults), counted from the set itself.
PAPER_N_CASES: int = len(training_cases(CasesConfig()))

#: The paper's GF-LQR score: mean of ``J / J_LQR*`` over the training cases (§2).
PAPER_SCORE: float = 0.815

#: Training cases on which the paper's GF-LQR beats the per-case optimal static LQR,
#: i.e. ``J / J_LQR* < 1`` (§2); out of :data:`PAPER_N_CASES`.
PAPER_CASES_BELOW_ONE: int = 86

#: Plant-parameter draws per case in the paper's robustness study (§7).
PAPER_DRAWS_PER_CASE: int = 11_376

#: Runs per controller in that study: every case with every draw (§7).
PAPER_RUNS_PER_CONTROLLER: int = PAPER_N_CASES * PAPER_DRAWS_PER_CASE

#: Success rates (settled within ``t_max``) over all runs of the robustness study (§7),
#: keyed by the controller names of :data:`gflqr_cas.robustness.CONTROLLERS`.
PAPER_SUCCESS: dict[str, float] = {"gflqr": 1.0, "lqr": 0.898}

#: The single case the paper compares GF-LQR and optimal LQR on (§8), as
#: ``(start, target)`` joint angles in degrees, both at rest.
COMPARISON_CASE: tuple[tuple[float, float], tuple[float, float]] = ((180.0, 0.0), (90.0, 45.0))
