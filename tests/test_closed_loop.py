"""Static-LQR closed loop against an independent numpy/Pinocchio/scipy re-computation."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import scipy.linalg as sla

from gflqr_cas.controller import lqr_gain
from gflqr_cas.loop import ClosedLoop, Status
from gflqr_cas.scenarios import training_cases

Q = np.array([100.0, 100.0, 1.0, 1.0])


def numpy_closed_loop(system, x0, xstar, q):
    """The run of docs/conventions.md §2 written anew: Pinocchio aba, scipy CARE, numpy RK4."""
    model = system.arm.model
    data = model.createData()
    sim = system.cfg.sim
    A = np.block([[np.zeros((2, 2)), np.eye(2)], [np.zeros((2, 4))]])
    Minv = np.linalg.inv(pin.crba(model, data, xstar[:2]))
    B = np.vstack([np.zeros((2, 2)), Minv])
    r = system.cfg.lqr.r
    P = sla.solve_continuous_are(A, B, np.diag(q), r * np.eye(2), balanced=False)
    K = B.T @ P / r
    lim = np.array([400.0, 150.0])

    def f(x, tau):
        return np.concatenate([x[2:], pin.aba(model, data, x[:2], x[2:], tau)])

    x = x0.copy()
    states, taus = [x.copy()], []
    for k in range(sim.max_steps + 1):
        if np.max(np.abs(x - xstar)) <= sim.tol:
            ts = k * sim.dt
            break
        if k == sim.max_steps:
            ts = sim.t_max
            break
        tau = np.clip(-K @ (x - xstar), -lim, lim)
        k1 = f(x, tau)
        k2 = f(x + 0.5 * sim.dt * k1, tau)
        k3 = f(x + 0.5 * sim.dt * k2, tau)
        k4 = f(x + sim.dt * k3, tau)
        x = x + sim.dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        states.append(x.copy())
        taus.append(tau)
    taus_a = np.array(taus)
    iac = np.sum(np.abs(taus_a), axis=0) * sim.dt
    return np.array(states), taus_a, ts, iac, ts + iac[0] / 400 + iac[1] / 150


def test_paper_case_settles_and_matches_numpy(system) -> None:
    case = next(c for c in training_cases() if c.label == "(180,0)->(90,45)")
    K = lqr_gain(system, case.xstar, Q)
    run = ClosedLoop.static_gain(system).simulate(case.x0, case.xstar, K.ravel(order="F"))
    assert run.status == Status.SETTLED
    states, taus, ts, iac, cost = numpy_closed_loop(system, case.x0, case.xstar, Q)
    assert run.steps == len(taus)
    np.testing.assert_allclose(run.states, states, rtol=0, atol=1e-7)
    np.testing.assert_allclose(run.torques, taus, rtol=0, atol=1e-5)
    assert abs(run.ts - ts) < 1e-12
    np.testing.assert_allclose(run.iac, iac, rtol=1e-8)
    np.testing.assert_allclose(run.cost, cost, rtol=1e-8)
    assert 0.5 < run.ts < 3.0


def test_static_q_law_equals_precomputed_gain(system) -> None:
    """Solving the Riccati equation inside the step gives the precomputed-gain run."""
    case = training_cases()[30]
    K = lqr_gain(system, case.xstar, Q)
    a = ClosedLoop.static_gain(system).simulate(case.x0, case.xstar, K.ravel(order="F"))
    b = ClosedLoop.static_q(system).simulate(case.x0, case.xstar, Q)
    assert a.steps == b.steps
    np.testing.assert_allclose(a.states, b.states, atol=1e-9)


def test_nonfinite_state_ends_the_run(system) -> None:
    case = training_cases()[0]
    K = np.full(8, np.nan)
    run = ClosedLoop.static_gain(system).simulate(case.x0, case.xstar, K)
    assert run.status in (Status.NONFINITE, Status.CARE_FAILED)
    assert not run.success
    assert run.ts == system.cfg.sim.t_max
