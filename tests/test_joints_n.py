"""What assumed two joints takes n (issue 17): robustness draws and study files,
baseline tables, per-case report columns, figures and the FMU's reference case.

Each piece runs for the 3-joint arm (models/planar3dof.urdf) and is checked against
an independent statement (a direct engine run, the generator call written out, the
column list written out); for two joints the old names and numbers are asserted
unchanged.
"""

from __future__ import annotations

import json
import os
from dataclasses import replace

import numpy as np
import pytest

from gflqr_cas.config import Config, PlantConfig
from gflqr_cas.dynamics import System, build_system
from gflqr_cas.robot import PLANAR3DOF_URDF

#: Static weights that settle the planar3dof cases (tests/test_joints.py, LOG10_Q3).
LOG10_Q3 = np.array([2.0, 1.0, 1.0, 0.3, 0.0, -1.0])

#: The study columns of the first release, written out (two joints).
COLUMNS_2 = (
    "case",
    "draw",
    "k_m1",
    "k_m2",
    "k_l1",
    "k_l2",
    "controller",
    "status",
    "steps",
    "Ts",
    "IAC1",
    "IAC2",
    "var1",
    "var2",
    "J",
    "success",
)


@pytest.fixture(scope="module")
def system3() -> System:
    return build_system(replace(Config(), plant=PlantConfig(urdf=str(PLANAR3DOF_URDF))))


# -- robustness draws and study files ------------------------------------------------


def test_draws_take_the_joints_and_two_joints_are_the_first_release() -> None:
    from gflqr_cas.robustness import COLUMNS, draws_for_case, study_columns

    ref = np.random.default_rng([3, 5]).uniform(0.9, 1.1, size=(10, 4))
    np.testing.assert_array_equal(draws_for_case(5, 10, 0.1, 3), ref)
    three = draws_for_case(5, 10, 0.1, 3, n_joints=3)
    np.testing.assert_array_equal(three, np.random.default_rng([3, 5]).uniform(0.9, 1.1, (10, 6)))
    assert COLUMNS == COLUMNS_2 and study_columns(2) == COLUMNS_2
    cols3 = study_columns(3)
    for name in ("k_m3", "k_l3", "IAC3", "var3"):
        assert name in cols3
    assert cols3.index("k_m3") < cols3.index("k_l1") and len(cols3) == len(COLUMNS_2) + 4


def test_three_joint_study_rows_are_the_engines_runs(system3, tmp_path) -> None:
    """A 3-joint study: per-joint columns, the plants drawn, the engine's own numbers."""
    from test_joints import _constant_tree as constant_tree

    from gflqr_cas.fuzzy import TreeShape
    from gflqr_cas.loop import ClosedLoop
    from gflqr_cas.robustness import (
        StudySettings,
        draws_for_case,
        format_statistics,
        run_study,
        statistics,
    )
    from gflqr_cas.scenarios import case_set
    from gflqr_cas.study_files import read_study

    shape = TreeShape(n_joints=3)
    cases = [case_set("planar3dof")[i] for i in (0, 44)]
    g_eng = ClosedLoop.gflqr(system3, shape).engine()
    l_eng = ClosedLoop.static_q(system3).engine()
    vec = constant_tree(shape, LOG10_Q3).to_vector()
    q = np.tile(10.0**LOG10_Q3, (88, 1))
    settings = StudySettings(draws_per_case=4, spread=0.1, seed=7, chunk_draws=2)
    table = run_study(cases, (g_eng, vec), (l_eng, q), settings, tmp_path)
    assert len(table["case"]) == 2 * 4 * 2 and table.n_joints == 3
    manifest = json.loads((tmp_path / "chunks" / "manifest.json").read_text())
    assert manifest["n_joints"] == 3
    # Row by row what the engines give on the drawn plants (an independent run).
    for case in cases:
        draws = draws_for_case(case.index, 4, 0.1, 7, n_joints=3)
        for ctrl, (eng, params) in enumerate(((g_eng, vec), (l_eng, q[0]))):
            m = (table["case"] == case.index) & (table["controller"] == ctrl)
            res = eng.run(np.tile(case.x0, (4, 1)), np.tile(case.xstar, (4, 1)), params, draws)
            for j in range(3):
                np.testing.assert_array_equal(table[f"k_m{j + 1}"][m], draws[:, j])
                np.testing.assert_array_equal(table[f"k_l{j + 1}"][m], draws[:, 3 + j])
                np.testing.assert_array_equal(table[f"IAC{j + 1}"][m], res.iac[:, j])
                np.testing.assert_array_equal(table[f"var{j + 1}"][m], res.tau_var[:, j])
            np.testing.assert_array_equal(table["J"][m], res.cost)
    again = read_study(tmp_path)
    assert set(again) == set(table) and "IAC3" in again
    stats = statistics(again)
    assert stats["n_joints"] == 3
    both = again["success"][again["controller"] == 0] & again["success"][again["controller"] == 1]
    g = again["controller"] == 0
    iac = (again["IAC1"] + again["IAC2"] + again["IAC3"])[g][both]
    assert stats["both_finished"]["gflqr"]["IAC"]["mean"] == pytest.approx(iac.mean(), rel=1e-12)
    assert "IAC1+IAC2+IAC3 [N m s]" in format_statistics(stats)

    from PIL import Image

    from gflqr_cas.plots import plot_robustness

    # One histogram per joint's IAC and variance: 7 panels and the success rates, 2 x 4.
    wide = plot_robustness(again, tmp_path / "r3.png")
    two = {
        "GF-LQR": {c: np.ones(5) for c in ("Ts", "IAC1", "IAC2", "var1", "var2")},
        "LQR": {c: np.ones(5) for c in ("Ts", "IAC1", "IAC2", "var1", "var2")},
    }
    narrow = plot_robustness(two, tmp_path / "r2.png")
    w3, w2 = Image.open(wide).size[0], Image.open(narrow).size[0]
    assert w3 == pytest.approx(w2 * 4 / 3, rel=0.02)


def test_two_joint_statistics_text_is_unchanged() -> None:
    from gflqr_cas.robustness import format_statistics, statistics

    rng = np.random.default_rng(0)
    t = {c: rng.random(8) for c in COLUMNS_2}
    t.update(
        case=np.repeat([0, 1], 4),
        draw=np.tile([0, 1], 4),
        controller=np.tile(np.repeat([0, 1], 2), 2),
        success=np.ones(8, bool),
    )
    s = statistics(t)
    assert "n_joints" not in s
    text = format_statistics(s)
    assert "  IAC1+IAC2 [N m s] gflqr" in text and "  metric            ctrl" in text
    g = t["controller"] == 0
    assert s["both_finished"]["gflqr"]["IAC"]["mean"] == pytest.approx(
        (t["IAC1"] + t["IAC2"])[g].mean()
    )


# -- baseline tables -------------------------------------------------------------------


def _baseline3(n_cases: int = 3):
    from gflqr_cas.baseline import Baseline, BaselineSettings

    rng = np.random.default_rng(1)
    return Baseline(
        log10_q=rng.uniform(-1, 3, (n_cases, 6)),
        cost=rng.uniform(1, 3, n_cases),
        ts=rng.uniform(0.5, 2, n_cases),
        iac=rng.uniform(10, 100, (n_cases, 3)),
        success=np.ones(n_cases, bool),
        labels=[f"c{i}" for i in range(n_cases)],
        settings=BaselineSettings(grid=3),
        key="k",
    )


def test_baseline_table_csv_and_run_file_take_the_joints(tmp_path) -> None:
    import csv

    from gflqr_cas.errors import ArtifactError
    from gflqr_cas.jobs.baseline import BASELINE_COLUMNS, write_baseline_csv
    from gflqr_cas.rundir import read_baseline

    base = _baseline3()
    head = ["case", "label", "q1", "q2", "q3", "q4", "q5", "q6", "Ts", "IAC1", "IAC2", "IAC3"]
    for path in (base.write_csv(tmp_path / "a.csv"), write_baseline_csv(base, tmp_path / "b.csv")):
        rows = list(csv.reader(path.open()))
        assert rows[0] == [*head, "J", "success"] and len(rows) == 4
        assert float(rows[2][7]) == pytest.approx(10.0 ** base.log10_q[1, 5], rel=1e-5)
        assert float(rows[2][11]) == pytest.approx(base.iac[1, 2], rel=1e-5)
    assert [c.name for c in BASELINE_COLUMNS][2:6] == ["q1", "q2", "q3", "q4"]
    assert [c.name for c in BASELINE_COLUMNS][7:9] == ["IAC1", "IAC2"]
    text = base.table().splitlines()
    assert text[0].split()[-4:] == ["IAC1", "IAC2", "IAC3", "J"] and "q6" in text[0]
    assert len(text[1].split()) == 2 + 6 + 1 + 3 + 1
    (tmp_path / "baseline.json").write_text(json.dumps(base.to_json()))
    assert read_baseline(tmp_path / "baseline.json").iac.shape == (3, 3)
    bad = base.to_json()
    bad["log10_q"] = [row[:4] for row in bad["log10_q"]]  # 2 joints' weights, 3 IACs
    (tmp_path / "bad.json").write_text(json.dumps(bad))
    with pytest.raises(ArtifactError, match="inconsistent table sizes"):
        read_baseline(tmp_path / "bad.json")


def test_default_baseline_budget_is_the_shipped_tables() -> None:
    """The paper's arm keeps BaselineSettings(); an arm's own shipped table sets its budget."""
    from gflqr_cas.baseline import (
        BaselineSettings,
        baseline_key,
        default_settings,
        shipped_baseline,
    )
    from gflqr_cas.config import load_config
    from gflqr_cas.scenarios import training_cases

    paper = build_system(Config())
    assert default_settings(paper, training_cases()) == BaselineSettings()
    table = shipped_baseline("data/baseline_planar3dof.json")
    if table is None:
        pytest.skip("no shipped 3-joint baseline")
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    cfg = load_config(root / "models/planar3dof.toml")
    sys3 = build_system(cfg)
    cases = training_cases(cfg.cases, n_joints=3)
    got = default_settings(sys3, cases)
    assert got == table.settings and got != BaselineSettings()
    assert baseline_key(sys3, cases, got) == table.key
    # Another case list is another problem: the defaults again.
    assert default_settings(sys3, cases[:5]) == BaselineSettings()


# -- report, figures, FMU reference ------------------------------------------------------


def test_report_columns_and_texts_take_the_joints() -> None:
    from gflqr_cas.jobs.report import (
        PER_CASE_COLUMNS,
        _cost_terms,
        _mirror_pair,
        per_case_columns,
    )

    names2 = [c.name for c in PER_CASE_COLUMNS]
    assert names2[7:11] == ["IAC1_gflqr", "IAC2_gflqr", "IAC1_lqr", "IAC2_lqr"]
    names3 = [c.name for c in per_case_columns(3)]
    assert names3[7:13] == [
        "IAC1_gflqr",
        "IAC2_gflqr",
        "IAC3_gflqr",
        "IAC1_lqr",
        "IAC2_lqr",
        "IAC3_lqr",
    ]
    assert _mirror_pair(2) == "(0,0)→(a,b) and (180,0)→(180−a,−b)"
    assert _mirror_pair(3) == "(0,0,0)→(a,b,c) and (180,0,0)→(180−a,−b,−c)"
    assert _cost_terms(3) == "IAC1/τ1max + IAC2/τ2max + IAC3/τ3max"


def test_comparison_case_and_fmu_reference_for_three_joints(system3) -> None:
    from gflqr_cas.fmu.build import _reference_case
    from gflqr_cas.jobs.figures import comparison_case
    from gflqr_cas.scenarios import case_set, training_cases

    assert comparison_case(training_cases()).label == "(180,0)->(90,45)"
    # No 45° elbow target in the 3-joint set: the nearest target from the same start.
    c = comparison_case(case_set("planar3dof"))
    assert c.label == "(180,0,0)->(90,0,0)"
    x0, xs = _reference_case(system3)
    np.testing.assert_allclose(np.degrees(x0), [180, 0, 0, 0, 0, 0])
    np.testing.assert_allclose(np.degrees(xs), [90, 45, 0, 0, 0, 0])


def test_trajectory_figure_has_a_column_per_joint(system3, tmp_path) -> None:
    from PIL import Image

    from gflqr_cas.loop import ClosedLoop
    from gflqr_cas.plots import plot_comparison
    from gflqr_cas.scenarios import case_set

    case = case_set("planar3dof")[44]
    loop = ClosedLoop.static_q(system3)
    run = loop.simulate(case.x0, case.xstar, 10.0**LOG10_Q3, system3.dyn.nominal_params)
    assert run.success and run.torques.shape[1] == 3
    out = plot_comparison(run, run, case.xstar, 0.0167, tmp_path / "c.png", system3.tau_max)
    w, h = Image.open(out).size
    assert w / h == pytest.approx(16.5 / 8.5, rel=0.05)


def test_controller_file_keeps_non_paper_cases(system3, tmp_path, system) -> None:
    """A 3-joint controller carries its cases; a paper-case file has none (as before)."""
    from helpers import fixed_genes

    from gflqr_cas.artifacts import load_controller, make_controller, save_controller
    from gflqr_cas.config import load_config
    from gflqr_cas.fuzzy import TreeShape
    from gflqr_cas.scenarios import case_set, training_cases

    two = save_controller(
        make_controller(system, TreeShape(), fixed_genes(TreeShape())), tmp_path / "c2.json"
    )
    assert set(json.loads(two.read_text())["settings"]) == {"plant", "sim", "lqr"}
    from pathlib import Path

    cfg = load_config(Path(__file__).resolve().parents[1] / "models/planar3dof.toml")
    sys3 = build_system(replace(cfg, plant=replace(cfg.plant, urdf=str(PLANAR3DOF_URDF))))
    sh = TreeShape(n_joints=3)
    path = save_controller(make_controller(sys3, sh, fixed_genes(sh)), tmp_path / "c3.json")
    assert json.loads(path.read_text())["settings"]["cases"]["starts"][0] == [0.0, 0.0, 0.0]
    back = load_controller(path)
    labels = [c.label for c in training_cases(back.config.cases)]
    assert labels == [c.label for c in case_set("planar3dof")]


def test_control_surfaces_have_a_column_per_joint(tmp_path) -> None:
    from helpers import fixed_genes
    from PIL import Image

    from gflqr_cas.fuzzy import TreeShape
    from gflqr_cas.genome import decode
    from gflqr_cas.plots import plot_surfaces

    sizes = {}
    for n in (2, 3):
        sh = TreeShape(n_joints=n)
        sizes[n] = Image.open(
            plot_surfaces(sh, decode(sh, fixed_genes(sh)), tmp_path / f"s{n}.png")
        ).size
    # Two joints: the first release's 2 x 3 grid; three: 3 x 3 (bids, then six Q systems).
    assert sizes[3][0] == pytest.approx(sizes[2][0] * 3 / 2, rel=0.02)
    assert sizes[3][1] == pytest.approx(sizes[2][1], rel=0.02)


# -- the shipped 3-joint controller and baseline --------------------------------------


def _shipped3():
    from pathlib import Path

    from gflqr_cas.artifacts import load_controller
    from gflqr_cas.baseline import compute_baseline
    from gflqr_cas.jobs.common import controller_and_system
    from gflqr_cas.scenarios import training_cases

    models = Path(__file__).resolve().parents[1] / "models"
    path = models / "gflqr_planar3dof.json"
    if not path.is_file():
        pytest.skip("no shipped 3-joint controller")
    # The controller names its URDF relative to the repository root (models/planar3dof.toml).
    here = os.getcwd()
    os.chdir(models.parent)
    try:
        ctrl, system = controller_and_system(path)
    finally:
        os.chdir(here)
    cases = training_cases(system.cfg.cases, n_joints=3)
    summary = json.loads((models / "gflqr_planar3dof_training_summary.json").read_text())
    assert load_controller(path).shape.n_joints == 3
    return ctrl, system, cases, compute_baseline(system, cases), summary


def test_shipped_three_joint_baseline_is_what_its_weights_give() -> None:
    from gflqr_cas.baseline import evaluate_static, shipped_baseline, static_lqr_engine
    from gflqr_cas.scenarios import case_set

    _ctrl, system, cases, base, _summary = _shipped3()
    shipped = shipped_baseline("data/baseline_planar3dof.json")
    assert shipped is not None and base.key == shipped.key
    assert shipped.labels == [c.label for c in case_set("planar3dof")]
    again = evaluate_static(static_lqr_engine(system), cases, shipped.log10_q)
    np.testing.assert_allclose(again.cost, shipped.cost, rtol=1e-12)
    assert again.success.all()


def test_shipped_three_joint_controller_scores_its_summary() -> None:
    from gflqr_cas.fitness import Evaluator

    ctrl, system, cases, base, summary = _shipped3()
    shipped = summary["shipped"]
    assert base.key == shipped["baseline_key"]
    ratios = Evaluator(system, ctrl.shape, cases, base).ratios(ctrl.genes)[0]
    assert float(ratios.mean()) == pytest.approx(shipped["score"], rel=1e-12, abs=0)
    assert int(np.sum(ratios < 1)) == shipped["cases_below_one"]
    # It settles every case (an unsettled run costs at least t_max).
    assert np.all(ratios * base.cost < system.cfg.sim.t_max)


def test_mirror_classes_of_the_3_joint_cases_agree_with_the_engine() -> None:
    """Cases the mirror key calls one problem cost the same under a symmetric law."""
    from gflqr_cas.baseline import shipped_baseline
    from gflqr_cas.scenarios import case_set
    from gflqr_cas.search import mirror_classes

    cases = case_set("planar3dof")
    table = shipped_baseline("data/baseline_planar3dof.json")
    assert table is not None
    lead = mirror_classes(cases)
    # Every class the key forms is confirmed by the optimal static LQR costs (a
    # diagonal Q treats mirror images alike), so checking against them changes nothing.
    assert np.array_equal(mirror_classes(cases, np.asarray(table.cost), rtol=1e-6), lead)
    # Every case has its mirror image in the set: at most one class per pair.
    assert 1 < len(np.unique(lead)) <= len(cases) // 2
