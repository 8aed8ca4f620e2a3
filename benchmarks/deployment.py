"""Settled cases of the shipped controllers under the deployment settings (docs/design.md).

The shipped GF-LQR controller (``models/gflqr_planar2dof.json``) and the shipped per-case
optimal static LQR (``models/baseline_planar2dof.json``, optimised under the paper's
rule) on the 88 training cases, with and without a one-sample delay, under the paper's
first-touch rule and the hold rule. Run: ``python benchmarks/deployment.py``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from gflqr_cas.artifacts import load_controller
from gflqr_cas.baseline import compute_baseline
from gflqr_cas.dynamics import build_system
from gflqr_cas.loop import ClosedLoop
from gflqr_cas.scenarios import case_arrays, training_cases

ROOT = Path(__file__).resolve().parents[1]
SETTINGS = {
    "delay 0, first": {},
    "delay 0, hold": {"settling": "hold"},
    "delay 1, first": {"delay_steps": 1},
    "delay 1, hold": {"delay_steps": 1, "settling": "hold"},
}


def main() -> None:
    system = build_system()
    cases = training_cases()
    x0, xs = case_arrays(cases)
    ctrl = load_controller(ROOT / "models/gflqr_planar2dof.json")
    q = 10.0 ** compute_baseline(system, cases).log10_q
    gflqr, lqr = ClosedLoop.gflqr(system, ctrl.shape), ClosedLoop.static_q(system)
    for name, changes in SETTINGS.items():
        g = gflqr.with_sim(**changes).engine().run(x0, xs, ctrl.vector, np.ones(4), n_traj=88)
        s = lqr.with_sim(**changes).engine().run(x0, xs, q, np.ones(4))
        assert g.torques is not None
        tau2 = g.torques[~g.success][:, :, 1]
        tau2 = tau2[~np.isnan(tau2)]
        limit = float(system.tau_max[1])
        at_limit = f"{np.mean(np.abs(tau2) >= limit):.0%}" if tau2.size else "-"
        ng, ns = int(g.success.sum()), int(s.success.sum())
        print(
            f"{name:15s} GF-LQR {ng:2d}/88  static LQR {ns:2d}/88"
            f"  (GF-LQR failures: |tau2| at its limit in {at_limit} of steps)"
        )


if __name__ == "__main__":
    main()
