"""The 6-joint UR5 as a user runs it (issue 17): ``models/ur5.toml`` and the options it needs.

* ``[cases] targets`` lists targets (the UR5's 14 reach cases) instead of a grid;
  bad values are refused by name, and a paper config's digest is unchanged.
* ``[train] log10_min / log10_max / bound_grid`` set the tree's bound range.
* the baseline refuses a grid scan that grows as ``grid^(2n)`` past its limit, and its
  ``omega`` start enters the cache key only when it is set.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from gflqr_cas.baseline import BaselineSettings, _key_settings, optimise
from gflqr_cas.config import CasesConfig, Config, PlantConfig, config_from_dict, load_config
from gflqr_cas.dynamics import build_system
from gflqr_cas.errors import ConfigError
from gflqr_cas.fuzzy import TreeShape
from gflqr_cas.jobs.train import TrainRequest, run_tree_shape
from gflqr_cas.robot import PLANAR3DOF_URDF
from gflqr_cas.scenarios import listed_cases, reach_cases, training_cases

MODELS = Path(__file__).resolve().parents[1] / "models"


def test_ur5_toml_names_the_arm_and_the_reach_cases() -> None:
    cfg = load_config(MODELS / "ur5.toml")
    assert cfg.plant.urdf == "erd:ur5" and cfg.plant.gravity == (0.0, 0.0, 0.0)
    assert (cfg.lqr.q_log10_min, cfg.lqr.q_log10_max) == (-7.0, 5.0)
    cases = training_cases(cfg.cases, n_joints=6)
    expected = reach_cases(6)
    assert len(cases) == len(expected) == 14
    for got, want in zip(cases, expected, strict=True):
        np.testing.assert_allclose(got.x0, want.x0, atol=1e-15)
        np.testing.assert_allclose(got.xstar, want.xstar, atol=1e-15)
    with pytest.raises(ConfigError, match="starts have 6 angles but the arm has 2 joints"):
        training_cases(cfg.cases, n_joints=2)


def test_ur5_toml_tree_has_the_widened_bound_range() -> None:
    shape = run_tree_shape(TrainRequest(config_path=str(MODELS / "ur5.toml")), 6)
    assert shape == TreeShape(n_joints=6, log10_min=-7.0, log10_max=5.0, bound_grid=121)


def test_listed_targets_pair_every_start_with_every_target_but_itself() -> None:
    cases = listed_cases(((0.0, 0.0), (90.0, 0.0)), ((90.0, 0.0), (0.0, 45.0)))
    assert [c.label for c in cases] == ["(0,0)->(90,0)", "(0,0)->(0,45)", "(90,0)->(0,45)"]
    np.testing.assert_allclose(cases[2].x0, [np.pi / 2, 0, 0, 0])


def test_targets_are_validated_by_name() -> None:
    starts = [[0.0, 0.0, 0.0]]
    with pytest.raises(ConfigError, match=r"\[cases\] targets\[0\] has 4 angles, the starts 3"):
        config_from_dict({"cases": {"starts": starts, "targets": [[1.0, 2.0, 3.0, 4.0]]}})
    with pytest.raises(ConfigError, match=r"\[cases\] targets\[1\] must have 3 numbers, got 2"):
        config_from_dict({"cases": {"starts": starts, "targets": [[1.0, 2.0, 3.0], [1.0, 2.0]]}})
    with pytest.raises(ConfigError, match=r"\[cases\] targets must be a list of targets"):
        config_from_dict({"cases": {"targets": 45.0}})
    with pytest.raises(ConfigError, match=r"\[cases\] targets\[0\]\[1\] must be a number"):
        config_from_dict({"cases": {"starts": [[0.0, 0.0]], "targets": [[1.0, "x"]]}})
    with pytest.raises(ConfigError, match=r"\[cases\] targets must be finite"):
        config_from_dict({"cases": {"starts": [[0.0, 0.0]], "targets": [[1.0, float("nan")]]}})


def test_targets_leave_the_paper_config_and_its_digest_alone() -> None:
    # The digest is the cache key of every baseline: a setting added later enters it
    # only when set, so the paper's key (and its shipped table) is what it was.
    assert CasesConfig().targets == ()
    assert "targets" not in Config().to_dict(compact=True)["cases"]
    listed = config_from_dict({"cases": {"targets": [[90.0, 45.0]]}})
    assert listed.digest() != Config().digest()
    assert [c.label for c in training_cases(listed.cases)] == [
        "(0,0)->(90,45)",
        "(180,0)->(90,45)",
    ]
    assert config_from_dict(listed.to_dict()) == listed


def _table(tmp_path: Path, body: str) -> TrainRequest:
    path = tmp_path / "c.toml"
    path.write_text("[train]\n" + body)
    return TrainRequest(config_path=str(path))


def test_tree_bound_range_from_the_train_table(tmp_path) -> None:
    got = run_tree_shape(_table(tmp_path, "log10_min = -4\nbound_grid = 101\n"), 3)
    assert got == TreeShape(n_joints=3, log10_min=-4.0, bound_grid=101)
    fine = run_tree_shape(_table(tmp_path, 'tree = "fine"\nlog10_max = 8.0\n'), 2)
    assert (fine.bound_grid, fine.log10_max, fine.q_levels) == (8001, 8.0, 1001)
    assert run_tree_shape(TrainRequest(), 2) == TreeShape()


@pytest.mark.parametrize(
    ("body", "message"),
    [
        ("log10_min = 'low'", r"\[train\] log10_min must be a number within ±12, got 'low'"),
        ("log10_max = 13.0", r"\[train\] log10_max must be a number within ±12, got 13.0"),
        ("log10_min = true", r"\[train\] log10_min must be a number"),
        ("bound_grid = 1", r"\[train\] bound_grid must be an integer in 2..80001, got 1"),
        ("bound_grid = 40.5", r"\[train\] bound_grid must be an integer"),
        ("log10_min = 6.0", r"\[train\] log10_min = 6.0 must be below log10_max = 6.0"),
        ("bounds = 3", r"unknown setting 'bounds' in \[train\]"),
    ],
)
def test_tree_bound_range_is_validated_by_name(tmp_path, body: str, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        run_tree_shape(_table(tmp_path, body + "\n"), 2)


def test_baseline_refuses_a_grid_too_large_for_the_joints() -> None:
    system = build_system(replace(Config(), plant=PlantConfig(urdf=str(PLANAR3DOF_URDF))))
    cases = training_cases(load_config(MODELS / "planar3dof.toml").cases, n_joints=3)[:1]
    # 11^6 = 1,771,561 points: refused before any engine is built.
    with pytest.raises(ConfigError, match=r"grid = 11 gives 11\^6 = 1,771,561 grid points"):
        optimise(system, cases, BaselineSettings(grid=11))


def test_baseline_omega_is_hashed_only_when_set() -> None:
    assert "omega" not in _key_settings(BaselineSettings())
    assert _key_settings(BaselineSettings(omega=6.0))["omega"] == 6.0
    with pytest.raises(ValueError, match="baseline omega must be a finite number >= 0"):
        BaselineSettings(omega=-1.0)


def test_ur5_default_baseline_is_the_shipped_table(tmp_path, monkeypatch) -> None:
    """``baseline``/``train --config models/ur5.toml`` find the shipped table, not a grid of
    7^12 points: its key, recomputed from its own settings, is its key."""
    from gflqr_cas.baseline import SHIPPED_OTHERS, compute_baseline, default_settings

    assert "data/baseline_ur5.json" in SHIPPED_OTHERS
    system = build_system(load_config(MODELS / "ur5.toml"))
    cases = training_cases(system.cfg.cases, n_joints=system.n)
    settings = default_settings(system, cases)
    assert (settings.grid, settings.omega) == (1, 6.0)

    class NoEngine:
        def run(self, *args: object, **kwargs: object) -> object:
            raise AssertionError("a shipped table must not be recomputed")

    monkeypatch.setenv("GFLQR_CAS_CACHE", str(tmp_path))  # an empty cache: the shipped copy
    base = compute_baseline(system, cases, engine=NoEngine())  # type: ignore[arg-type]
    assert base.success.all() and len(base.cost) == 14
    assert base.log10_q.min() < -2.0  # outside the default box: the wrist's weights


@pytest.mark.slow
def test_ur5_shipped_baseline_is_what_its_weights_give() -> None:
    """Slow: the UR5's static-LQR C (7 MB) compiles once, about 1.5 minutes."""
    from gflqr_cas.baseline import compute_baseline, evaluate_static, static_lqr_engine

    system = build_system(load_config(MODELS / "ur5.toml"))
    cases = training_cases(system.cfg.cases, n_joints=system.n)
    table = compute_baseline(system, cases)
    again = evaluate_static(static_lqr_engine(system), cases, table.log10_q)
    np.testing.assert_allclose(again.cost, table.cost, rtol=1e-12)
    assert again.success.all()
