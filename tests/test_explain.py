"""Explanations: the controller's text (golden file) and per-step traces that never lie.

Golden files live in tests/data/explain/. To regenerate them after an intended change
of the text format, run::

    GFLQR_UPDATE_GOLDEN=1 pytest tests/test_explain.py -k golden

and review the diff before committing.
"""

from __future__ import annotations

import csv
import os
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from helpers import fixed_genes

from gflqr_cas.artifacts import TrainedController, make_controller
from gflqr_cas.config import Config
from gflqr_cas.dynamics import System, build_system
from gflqr_cas.errors import ArtifactError
from gflqr_cas.explain import (
    Trace,
    TraceMismatchError,
    check_trace,
    compute_trace,
    explain_text,
    trace,
    trace_columns,
    write_trace,
)
from gflqr_cas.fuzzy import TreeShape, format_tree, strongest_rules, tree_outputs_numpy
from gflqr_cas.genome import bound_values, decode

DATA = Path(__file__).parent / "data" / "explain"
UPDATE_GOLDEN = os.environ.get("GFLQR_UPDATE_GOLDEN", "") not in ("", "0")

SHAPE = TreeShape()


def _golden_controller() -> TrainedController:
    # Built by hand (not make_controller) so the golden text does not change when
    # someone touches the URDF file: the model record is fixed here.
    genes = fixed_genes(SHAPE)
    return TrainedController(
        shape=SHAPE,
        genes=genes,
        params=decode(SHAPE, genes),
        config=Config(),
        model={
            "source": "planar2dof.urdf",
            "urdf_sha256": "ab" * 32,
            "joint_names": ["joint1", "joint2"],
            "tau_max": [400.0, 150.0],
            "gravity": [0.0, 0.0, 0.0],
        },
        training={
            "generation": 1500,
            "score": 0.8153,
            "n_cases": 88,
            "evaluations": 672000,
            "settings": {"pop_size": 112, "islands": 4, "seed": 7, "operators": {"cx": 0.9}},
            "best_history": [3.5, 2.0, 1.2, 0.9, 0.85, 0.83, 0.8153],
            "note": "golden-file fixture",
            "tags": ["paper", "nominal"],
        },
    )


def _trace_genes(shape: TreeShape) -> np.ndarray:
    """A tree whose bids vary a lot and whose Q weights vary gently over a run.

    Bid consequents from the LCG; each Q system's consequent is the bid1 level of the
    rule, so ``q_j`` follows the slow joint's bid; bounds half a decade wide. (The
    controller's two-step warm Riccati solve refuses large per-step Q changes, so a
    random tree would stop at step 1.)
    """
    g = fixed_genes(shape, seed=1)
    sl = shape.param_slices
    n = shape.q_mfs
    g[sl["q"]] = np.array([i for _ in range(shape.n_q) for i in range(n) for _j in range(n)])
    grid = bound_values(shape)
    bounds = []
    for lo in (2.0, 2.0, 0.0, 0.0):
        bounds += [int(np.argmin(np.abs(grid - lo))), int(np.argmin(np.abs(grid - lo - 0.5)))]
    g[sl["bounds"]] = bounds
    return g


@pytest.fixture(scope="module")
def trace_ctrl(system: System) -> TrainedController:
    return make_controller(system, SHAPE, _trace_genes(SHAPE), training={"note": "trace test"})


@pytest.fixture(scope="module")
def engine_trace(system: System, trace_ctrl: TrainedController) -> Trace:
    return compute_trace(system, trace_ctrl, [180.0, 0.0], [90.0, 45.0], backend="engine")


# ---------------------------------------------------------------------------
# Text
# ---------------------------------------------------------------------------


def test_explain_text_golden() -> None:
    text = explain_text(_golden_controller())
    path = DATA / "explain_default.txt"
    if UPDATE_GOLDEN:
        DATA.mkdir(parents=True, exist_ok=True)
        path.write_text(text, encoding="utf-8")
    assert path.exists(), f"{path} missing: run with GFLQR_UPDATE_GOLDEN=1"
    assert text == path.read_text(encoding="utf-8")


def test_explain_text_is_header_then_the_rule_base() -> None:
    ctrl = _golden_controller()
    text = explain_text(ctrl)
    assert text == explain_text(ctrl)  # deterministic
    assert text.endswith(format_tree(ctrl.shape, ctrl.params))
    head = text[: -len(format_tree(ctrl.shape, ctrl.params))]
    assert "source = planar2dof.urdf" in head
    assert "tau_max = [400, 150] N m" in head
    assert "[sim] dt=0.0167 t_max=10 tol=0.02" in head
    assert "Chromosome: 222 genes, sha256 " in head
    assert "  score = 0.8153" in head
    assert "  settings.islands = 4" in head
    assert "  settings.operators.cx = 0.9" in head
    assert "  best_history = 7 values, first 3.5, last 0.8153, min 0.8153, max 3.5" in head
    assert "  tags = [paper, nominal]" in head
    # Every rule is auditable: 2 bid systems x 9 rules + 4 Q systems x 49 rules.
    assert text.count(" IF ") == 2 * 9 + 4 * 49


def test_explain_text_without_metadata() -> None:
    ctrl = replace(_golden_controller(), training={})
    assert "(no training metadata)" in explain_text(ctrl)


def test_chromosome_digest_tells_controllers_apart() -> None:
    a = _golden_controller()
    genes = a.genes.copy()
    genes[0] = (genes[0] + 1) % 3
    b = replace(a, genes=genes, params=decode(SHAPE, genes))
    line = [ln for ln in explain_text(a).splitlines() if ln.startswith("Chromosome")]
    other = [ln for ln in explain_text(b).splitlines() if ln.startswith("Chromosome")]
    assert line != other


# ---------------------------------------------------------------------------
# Trace
# ---------------------------------------------------------------------------


def _read_csv(path: Path) -> tuple[list[str], list[dict[str, str]]]:
    with path.open(newline="", encoding="utf-8") as fh:
        reader = csv.DictReader(fh)
        rows = list(reader)
        assert reader.fieldnames is not None
        return list(reader.fieldnames), rows


def _col(rows: list[dict[str, str]], name: str) -> np.ndarray:
    return np.array([float(r[name]) for r in rows])


def test_trace_csv_columns_rows_and_recomputation(
    tmp_path: Path, system: System, trace_ctrl: TrainedController
) -> None:
    out = trace(system, trace_ctrl, [180, 0], [90, 45], tmp_path / "t" / "trace.csv")
    names, rows = _read_csv(out)
    assert names == trace_columns(SHAPE)
    assert names[:6] == [
        "step", "t_s", "theta1_deg", "theta2_deg", "dtheta1_deg_per_s", "dtheta2_deg_per_s",
    ]  # fmt: skip
    assert names[-4:] == ["u1_Nm", "u2_Nm", "tau1_Nm", "tau2_Nm"]
    # The same run in the engine: one row per control step.
    eng = compute_trace(system, trace_ctrl, [180, 0], [90, 45])
    assert len(rows) == eng.result.steps > 20
    assert [int(r["step"]) for r in rows] == list(range(len(rows)))
    np.testing.assert_allclose(_col(rows, "t_s"), np.arange(len(rows)) * system.cfg.sim.dt)

    # Recompute the tree in numpy from the CSV's own state columns (degrees).
    x = np.radians(
        np.stack(
            [_col(rows, c) for c in ("theta1_deg", "theta2_deg")]
            + [_col(rows, c) for c in ("dtheta1_deg_per_s", "dtheta2_deg_per_s")],
            axis=1,
        )
    )
    xstar = np.radians([90.0, 45.0, 0.0, 0.0])
    e, edot = xstar[:2] - x[:, :2], -x[:, 2:]
    bids, _s, q = tree_outputs_numpy(SHAPE, trace_ctrl.params, e, edot)
    np.testing.assert_allclose(
        np.stack([_col(rows, "bid1"), _col(rows, "bid2")], 1), bids, rtol=0, atol=1e-9
    )
    np.testing.assert_allclose(
        np.stack([_col(rows, f"q{j}") for j in range(1, 5)], 1), q, rtol=1e-9, atol=0
    )
    # The inputs as the tree sees them: normalised and clipped.
    inputs = np.stack([_col(rows, c) for c in names[6:10]], 1)
    ref = np.stack([e[:, 0] / np.pi, edot[:, 0] / np.pi, e[:, 1] / np.pi, edot[:, 1] / np.pi], 1)
    np.testing.assert_allclose(inputs, np.clip(ref, -1, 1), rtol=0, atol=1e-12)
    assert inputs.min() >= -1.0 and inputs.max() <= 1.0
    assert np.abs(ref).max() > 1.0  # this run does clip (joint 2 moves fast)
    # Applied torque is the saturated one.
    u = np.stack([_col(rows, "u1_Nm"), _col(rows, "u2_Nm")], 1)
    tau = np.stack([_col(rows, "tau1_Nm"), _col(rows, "tau2_Nm")], 1)
    np.testing.assert_array_equal(tau, np.clip(u, -system.tau_max, system.tau_max))
    assert np.any(np.abs(u) > system.tau_max)  # ... and saturation happens
    # Something to explain: bids and Q really move over the run.
    assert np.ptp(bids, axis=0).min() > 0.1
    assert np.ptp(np.log10(q), axis=0).min() > 0.05


def test_trace_rules_are_the_strongest(
    tmp_path: Path, engine_trace: Trace, trace_ctrl: TrainedController
) -> None:
    path = write_trace(engine_trace, SHAPE, tmp_path / "trace.csv")
    _names, rows = _read_csv(path)
    xstar = engine_trace.xstar
    for k in (0, len(rows) // 2, len(rows) - 1):
        x = engine_trace.states[k]
        fired = strongest_rules(SHAPE, trace_ctrl.params, xstar[:2] - x[:2], -x[2:])
        for system_name, (best,) in fired.items():
            assert int(rows[k][f"{system_name}_rule"]) == best.rule
            assert float(rows[k][f"{system_name}_rule_strength"]) == pytest.approx(best.strength)
            assert rows[k][f"{system_name}_rule_text"] == best.text
    assert rows[0]["bid1_rule_text"].startswith("IF e1 is ")
    assert " THEN s3 = " in rows[0]["q3_rule_text"]


def test_reference_loop_gives_the_same_trace(
    system: System, trace_ctrl: TrainedController, engine_trace: Trace
) -> None:
    ref = compute_trace(system, trace_ctrl, [180.0, 0.0], [90.0, 45.0], backend="casadi")
    assert ref.steps == engine_trace.steps
    assert ref.result.status == engine_trace.result.status
    for name in ("states", "bids", "u", "tau"):
        np.testing.assert_allclose(getattr(ref, name), getattr(engine_trace, name), atol=1e-9)
    np.testing.assert_allclose(ref.q, engine_trace.q, rtol=1e-9)
    for sys_name, fired in ref.rules.items():
        assert [f.rule for f in fired] == [f.rule for f in engine_trace.rules[sys_name]]


def test_check_trace_catches_a_lie(
    engine_trace: Trace, trace_ctrl: TrainedController, system: System
) -> None:
    tr = engine_trace
    aux = np.concatenate([tr.bids, tr.q, tr.u], axis=1)
    params = trace_ctrl.params
    check_trace(SHAPE, params, tr.states, tr.xstar, aux, tr.tau, system.tau_max)  # truthful
    for col, what in ((1, r"bid2 at step 3"), (4, r"q3 at step 3")):
        bad = aux.copy()
        bad[3, col] *= 1.0 + 1e-6
        with pytest.raises(TraceMismatchError, match=what):
            check_trace(SHAPE, params, tr.states, tr.xstar, bad, tr.tau, system.tau_max)
    bad_tau = tr.tau.copy()
    bad_tau[5, 0] += 1e-3
    with pytest.raises(TraceMismatchError, match=r"tau1 at step 5"):
        check_trace(SHAPE, params, tr.states, tr.xstar, aux, bad_tau, system.tau_max)
    with pytest.raises(TraceMismatchError, match=r"aux has shape"):
        check_trace(SHAPE, params, tr.states, tr.xstar, aux[:, :6], tr.tau, system.tau_max)


def test_trace_refuses_a_controller_of_other_settings(trace_ctrl: TrainedController) -> None:
    other = build_system(replace(Config(), lqr=replace(Config().lqr, r=1e-3)))
    with pytest.raises(ArtifactError, match=r"trained with \[lqr\]"):
        compute_trace(other, trace_ctrl, [180, 0], [90, 45], backend="casadi")


def test_trace_checks_its_arguments(system: System, trace_ctrl: TrainedController) -> None:
    with pytest.raises(ValueError, match="start must be 2 finite angles in degrees"):
        compute_trace(system, trace_ctrl, [180.0], [90.0, 45.0], backend="casadi")
    with pytest.raises(ValueError, match="backend must be 'engine' or 'casadi'"):
        compute_trace(system, trace_ctrl, [180, 0], [90, 45], backend="fmu")  # type: ignore[arg-type]
