"""The shipped controllers: each loads against the shipped model and scores its summary."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from gflqr_cas.artifacts import load_controller
from gflqr_cas.baseline import compute_baseline
from gflqr_cas.dynamics import build_system
from gflqr_cas.scenarios import training_cases
from gflqr_cas.training import Evaluator

MODELS = Path(__file__).resolve().parents[1] / "models"

#: Every shipped controller (``models/<name>.json`` with ``<name>_training_summary.json``
#: and ``<name>_history.csv`` beside it).
SHIPPED = [
    "gflqr_planar2dof",
    "gflqr_planar2dof_default",
    "gflqr_planar2dof_fine",
    "gflqr_planar2dof_hold_delay1",
    "gflqr_planar3dof",
]


#: Shipped controllers scored only in the slow suite, with the reason: their arm's
#: GF-LQR engine takes minutes to compile (cheap checks of the file still run here).
SHIPPED_SLOW: dict[str, str] = {
    "gflqr_ur5": "the 6-joint UR5's GF-LQR C is 18.5 MB: about 20 minutes to compile once",
}


def test_every_controller_in_models_is_listed_here() -> None:
    found = sorted(p.stem for p in MODELS.glob("gflqr_*.json") if "summary" not in p.stem)
    assert found == sorted([*SHIPPED, *SHIPPED_SLOW])


@pytest.mark.parametrize("name", sorted(SHIPPED_SLOW))
def test_slow_controller_file_matches_its_model_and_summary(name: str) -> None:
    """Without the engine: the file loads against its arm, its tree is its config's, and
    its summary names the shipped baseline table it is scored against."""
    from gflqr_cas.config import load_config
    from gflqr_cas.jobs.train import TrainRequest, run_tree_shape

    ctrl = load_controller(MODELS / f"{name}.json")
    summary = json.loads((MODELS / f"{name}_training_summary.json").read_text())
    shipped = summary["shipped"]
    assert shipped["controller"] == f"models/{name}.json"
    toml = MODELS / f"{shipped['config'].removeprefix('models/')}"
    assert ctrl.config == load_config(toml)
    system = build_system(ctrl.config)
    assert ctrl.shape == run_tree_shape(TrainRequest(config_path=str(toml)), system.n)
    base = compute_baseline(system, training_cases(ctrl.config.cases, n_joints=system.n))
    assert base.key == shipped["baseline_key"] and len(base.cost) == shipped["cases"]


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(SHIPPED_SLOW))
def test_slow_controller_scores_its_summary(name: str) -> None:
    ctrl = load_controller(MODELS / f"{name}.json")
    shipped = json.loads((MODELS / f"{name}_training_summary.json").read_text())["shipped"]
    system = build_system(ctrl.config)
    cases = training_cases(ctrl.config.cases, n_joints=system.n)
    base = compute_baseline(system, cases)
    ratios = Evaluator(system, ctrl.shape, cases, base).ratios(ctrl.genes)[0]
    assert float(ratios.mean()) == pytest.approx(shipped["score"], rel=1e-12, abs=0)
    assert int(np.sum(ratios < 1)) == shipped["cases_below_one"]
    # It settles every stated target (an unsettled run costs at least t_max); unlike
    # the planar controllers it is not claimed to beat per-case optimal LQR.
    assert np.all(ratios * base.cost < system.cfg.sim.t_max)


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_controller_scores_its_summary(name: str) -> None:
    ctrl = load_controller(MODELS / f"{name}.json")
    summary = json.loads((MODELS / f"{name}_training_summary.json").read_text())
    assert (MODELS / f"{name}_history.csv").is_file()
    shipped = summary["shipped"]
    assert shipped["controller"] == f"models/{name}.json"
    # The arm and [sim] settings (rule, delay) it was trained for, from its own file.
    system = build_system(ctrl.config)
    cases = training_cases(ctrl.config.cases, n_joints=system.n)
    base = compute_baseline(system, cases)  # a shipped table, found by its key
    assert base.key == shipped["baseline_key"]
    ratios = Evaluator(system, ctrl.shape, cases, base).ratios(ctrl.genes)[0]
    # The summary is rounded through JSON; agreement to 1e-12 relative is the claim here
    # (bit-identity of the engine's numbers is tests/test_golden.py's).
    assert float(ratios.mean()) == pytest.approx(shipped["score"], rel=1e-12, abs=0)
    assert int(np.sum(ratios < 1)) == shipped["cases_below_one"]
    # Better than per-case optimal static LQR on average, and it settles every case
    # (an unsettled run costs at least t_max).
    assert ratios.mean() < 1
    assert np.all(ratios * base.cost < system.cfg.sim.t_max)
