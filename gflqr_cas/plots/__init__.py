"""Figures (docs/conventions.md §8). Matplotlib with the Agg backend: files, not windows.

* :func:`plot_trajectories` — states and torques of runs of one case;
* :func:`plot_comparison` — the paper's case, GF-LQR against optimal static LQR;
* :func:`plot_surfaces` — the six control surfaces of the fuzzy tree;
* :func:`plot_training_history` — score per generation;
* :func:`plot_cma_stage` — the CMA-ES stage's best against evaluations;
* :func:`plot_robustness` — histograms of the Monte Carlo study.

Every function writes one file (format by extension) and returns its path.
"""

from __future__ import annotations

# common comes first (also in import order): it selects the Agg backend before pyplot.
from . import common  # noqa: F401
from .history import GAP_FLOOR, plot_cma_stage, plot_training_history
from .robustness import CLIP_QUANTILE, plot_robustness
from .surfaces import fis_surface, plot_surfaces
from .trajectories import plot_comparison, plot_trajectories

__all__ = [
    "CLIP_QUANTILE",
    "GAP_FLOOR",
    "fis_surface",
    "plot_cma_stage",
    "plot_comparison",
    "plot_robustness",
    "plot_surfaces",
    "plot_training_history",
    "plot_trajectories",
]
