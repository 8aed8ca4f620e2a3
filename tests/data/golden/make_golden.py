"""Write ``golden.json``: the numbers the redesign must keep bit for bit.

Run once, before a refactor, with the code as it was: ``python tests/data/golden/make_golden.py``.
Recorded at commit a1fb8b5 (session 3's starting point). Never regenerate it to make a
test pass: a difference means a number changed. (Its calls are kept up to date with
the API; the reference loop's ``tau_var`` was recorded with the two-pass variance the
Python loop used then, see tests/test_golden.py.)
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from gflqr_cas.artifacts import load_controller
from gflqr_cas.baseline import compute_baseline
from gflqr_cas.config import Config
from gflqr_cas.dynamics import build_system
from gflqr_cas.loop import ClosedLoop
from gflqr_cas.robustness import draws_for_case
from gflqr_cas.scenarios import case_arrays, training_cases
from gflqr_cas.training import Evaluator

HERE = Path(__file__).resolve().parent
MODELS = HERE.parents[2] / "models"


def _batch(res) -> dict:
    return {
        k: np.asarray(getattr(res, k)).tolist()
        for k in ("status", "steps", "ts", "cost", "iac", "tau_var", "cold_solves", "cost_smooth")
    }


def main() -> None:
    system = build_system(Config())
    cases = training_cases()
    x0, xs = case_arrays(cases)
    ctrl = load_controller(MODELS / "gflqr_planar2dof.json")
    base = compute_baseline(system, cases)
    vec = ctrl.vector
    draws = np.concatenate([draws_for_case(c.index, 3, 0.10, 0) for c in cases])
    rep = np.repeat(np.arange(len(cases)), 3)
    g = ClosedLoop.gflqr(system, ctrl.shape).engine()
    lq = ClosedLoop.static_q(system).engine()
    q = 10.0**base.log10_q
    out: dict = {}
    out["gflqr_nominal"] = _batch(g.run(x0, xs, vec, np.ones(4)))
    out["gflqr_perturbed"] = _batch(g.run(x0[rep], xs[rep], vec, draws))
    out["lqr_nominal"] = _batch(lq.run(x0, xs, q, np.ones(4)))
    out["lqr_perturbed"] = _batch(lq.run(x0[rep], xs[rep], q[rep], draws))
    i = next(c.index for c in cases if c.label == "(180,0)->(90,45)")
    tr = g.run(x0[i : i + 1], xs[i : i + 1], vec, np.ones(4), n_traj=1).run(0)
    out["trajectory_case"] = i
    out["trajectory"] = {
        "states": tr.states.tolist(),
        "torques": tr.torques.tolist(),
        "aux": tr.extras["aux"].tolist(),
    }
    ref = ClosedLoop.gflqr(system, ctrl.shape).simulate(x0[i], xs[i], vec, np.ones(4))
    out["reference_loop"] = {
        "steps": ref.steps,
        "cost": ref.cost,
        "ts": ref.ts,
        "iac": ref.iac.tolist(),
        "tau_var": ref.tau_var.tolist(),
        "states": ref.states.tolist(),
        "torques": ref.torques.tolist(),
    }
    ratios = Evaluator(system, ctrl.shape, cases, base).ratios(ctrl.genes)[0]
    out["score"] = float(ratios.mean())
    out["ratios"] = ratios.tolist()
    (HERE / "golden.json").write_text(json.dumps(out) + "\n")


if __name__ == "__main__":
    main()
