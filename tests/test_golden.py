"""Numbers that must not change, bit for bit (recorded by ``tests/data/golden/make_golden.py``).

The engine's every result column for the shipped GF-LQR controller and the shipped
per-case optimal static LQR, nominal and on perturbed plants; one engine trajectory;
the Python reference loop on the same case; the shipped controller's score. Compared
with ``np.array_equal`` (no tolerance): a refactor that changes any of these changed
a number, and the data must never be regenerated to make this pass.

One deliberate exception, the reference loop's torque variance: it was recorded when
the Python loop used numpy's two-pass variance and the C loop the one-pass
``E[τ²] − E[τ]²``. The two are now one formula (the C one, so the engine's columns stay
bit-identical): the reference loop must equal the engine's recorded variance of the
same case bit for bit, and the recorded two-pass value to rounding (1e-12).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from gflqr_cas.artifacts import load_controller
from gflqr_cas.baseline import compute_baseline
from gflqr_cas.loop import ClosedLoop
from gflqr_cas.robustness import draws_for_case
from gflqr_cas.scenarios import case_arrays, training_cases
from gflqr_cas.training import Evaluator

ROOT = Path(__file__).resolve().parents[1]
GOLDEN = json.loads((ROOT / "tests/data/golden/golden.json").read_text())
COLUMNS = ("status", "steps", "ts", "cost", "iac", "tau_var", "cold_solves", "cost_smooth")


@pytest.fixture(scope="module")
def setup(system):
    cases = training_cases()
    x0, xs = case_arrays(cases)
    ctrl = load_controller(ROOT / "models/gflqr_planar2dof.json")
    base = compute_baseline(system, cases)
    draws = np.concatenate([draws_for_case(c.index, 3, 0.10, 0) for c in cases])
    rep = np.repeat(np.arange(len(cases)), 3)
    g = ClosedLoop.gflqr(system, ctrl.shape).engine()
    lq = ClosedLoop.static_q(system).engine()
    return cases, x0, xs, ctrl, base, draws, rep, g, lq


def _assert_batch(res, name: str) -> None:
    for col in COLUMNS:
        want = np.asarray(GOLDEN[name][col])
        got = np.asarray(getattr(res, col))
        assert np.array_equal(got, want), f"{name}.{col} changed"


def test_engine_gflqr_bit_identical(setup) -> None:
    _cases, x0, xs, ctrl, _base, draws, rep, g, _lq = setup
    _assert_batch(g.run(x0, xs, ctrl.vector, np.ones(4)), "gflqr_nominal")
    _assert_batch(g.run(x0[rep], xs[rep], ctrl.vector, draws), "gflqr_perturbed")


def test_engine_static_lqr_bit_identical(setup) -> None:
    _cases, x0, xs, _ctrl, base, draws, rep, _g, lq = setup
    q = 10.0**base.log10_q
    _assert_batch(lq.run(x0, xs, q, np.ones(4)), "lqr_nominal")
    _assert_batch(lq.run(x0[rep], xs[rep], q[rep], draws), "lqr_perturbed")


def test_trajectory_and_reference_loop_bit_identical(system, setup) -> None:
    _cases, x0, xs, ctrl, _base, _draws, _rep, g, _lq = setup
    i = GOLDEN["trajectory_case"]
    tr = g.run(x0[i : i + 1], xs[i : i + 1], ctrl.vector, np.ones(4), n_traj=1).run(0)
    assert np.array_equal(tr.states, GOLDEN["trajectory"]["states"])
    assert np.array_equal(tr.torques, GOLDEN["trajectory"]["torques"])
    assert np.array_equal(tr.extras["aux"], GOLDEN["trajectory"]["aux"])
    ref = ClosedLoop.gflqr(system, ctrl.shape).simulate(x0[i], xs[i], ctrl.vector, np.ones(4))
    want = GOLDEN["reference_loop"]
    assert ref.steps == want["steps"]
    assert ref.cost == want["cost"] and ref.ts == want["ts"]
    assert np.array_equal(ref.iac, want["iac"])
    # One variance formula now (see the module docstring): the engine's, bit for bit.
    assert np.array_equal(ref.tau_var, GOLDEN["gflqr_nominal"]["tau_var"][i])
    np.testing.assert_allclose(ref.tau_var, want["tau_var"], rtol=1e-12, atol=0)
    assert np.array_equal(ref.states, want["states"])
    assert np.array_equal(ref.torques, want["torques"])


def test_shipped_score_bit_identical(system, setup) -> None:
    cases, _x0, _xs, ctrl, base, *_ = setup
    ratios = Evaluator(system, ctrl.shape, cases, base).ratios(ctrl.genes)[0]
    assert np.array_equal(ratios, GOLDEN["ratios"])
    assert float(ratios.mean()) == GOLDEN["score"] == 0.8891057665550011
