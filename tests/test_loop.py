"""The closed loop stated once: C and Python pinned to each other, and both to independent code.

- The compiled engine (``csrc/rollout.c``) and the Python reference loop
  (``ClosedLoop.simulate``) give the same bits, every column and trajectory, with and
  without a one-sample delay and under both settling rules, on the 88 cases, for the
  static LQR and the shipped GF-LQR controller, nominal and on perturbed plants.
- The hold rule against a numpy reading of a full-horizon trajectory.
- The delayed loop against a hand-written RK4 over Pinocchio's dynamics.
- Settings: validation names the key; cache keys are unchanged at the defaults.
"""

from __future__ import annotations

import pickle
from dataclasses import replace
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from gflqr_cas.artifacts import load_controller
from gflqr_cas.baseline import BaselineSettings, baseline_key, compute_baseline, shipped_baseline
from gflqr_cas.config import Config, SimConfig, config_from_dict
from gflqr_cas.controller import lqr_gain
from gflqr_cas.errors import ConfigError
from gflqr_cas.loop import ClosedLoop, DelayLine, Settler, Status
from gflqr_cas.scenarios import case_arrays, parameter_draws, training_cases

ROOT = Path(__file__).resolve().parents[1]
COLUMNS = ("status", "steps", "ts", "cost", "iac", "tau_var", "cold_solves", "cost_smooth")
SETTINGS = {
    "paper": {},
    "hold": {"settling": "hold"},
    "delay": {"delay_steps": 1},
    "delay+hold": {"delay_steps": 1, "settling": "hold"},
}


@pytest.fixture(scope="module")
def shipped(system):
    cases = training_cases()
    x0, xs = case_arrays(cases)
    ctrl = load_controller(ROOT / "models/gflqr_planar2dof.json")
    base = compute_baseline(system, cases)
    return x0, xs, ctrl, 10.0**base.log10_q


def _law(system, shipped, name):
    _x0, _xs, ctrl, q = shipped
    if name == "gflqr":
        return ClosedLoop.gflqr(system, ctrl.shape), np.tile(ctrl.vector, (88, 1))
    return ClosedLoop.static_q(system), q


def _assert_c_equals_python(loop, x0, xs, ctrl, plant) -> None:
    batch = loop.engine().run(x0, xs, ctrl, plant, n_traj=len(x0))
    for i in range(len(x0)):
        ref = loop.simulate(x0[i], xs[i], ctrl[i], plant[i])
        got = batch.run(i)
        where = f"{loop!r}, case {i}"
        assert got.status == ref.status, where
        assert got.steps == ref.steps, where
        for col in ("ts", "cost", "iac", "tau_var", "cost_smooth", "cold_solves"):
            assert np.array_equal(getattr(got, col), getattr(ref, col)), f"{where}: {col}"
        assert np.array_equal(got.states, ref.states), where
        assert np.array_equal(got.torques, ref.torques), where
        assert np.array_equal(got.extras["aux"], ref.extras["aux"]), where


# Delay and hold together exercise every branch of both rules; each alone on all 88
# cases adds ~40 s, so those two run with -m slow (and on eleven cases by default below).
FULL = [
    "paper",
    pytest.param("hold", marks=pytest.mark.slow),
    pytest.param("delay", marks=pytest.mark.slow),
    "delay+hold",
]


@pytest.mark.parametrize("setting", FULL)
@pytest.mark.parametrize("law", ["static_q", "gflqr"])
def test_engine_equals_reference_loop_on_88_cases(system, shipped, law, setting) -> None:
    x0, xs, *_ = shipped
    loop, ctrl = _law(system, shipped, law)
    loop = loop.with_sim(**SETTINGS[setting])
    _assert_c_equals_python(loop, x0, xs, ctrl, np.ones((88, 4)))


@pytest.mark.parametrize("setting", list(SETTINGS))
@pytest.mark.parametrize("law", ["static_q", "gflqr"])
def test_engine_equals_reference_loop_on_perturbed_plants(system, shipped, law, setting) -> None:
    x0, xs, *_ = shipped
    loop, ctrl = _law(system, shipped, law)
    loop = loop.with_sim(**SETTINGS[setting])
    idx = np.arange(3, 88, 8)  # eleven cases: each setting's rule on perturbed plants
    plant = parameter_draws(len(idx), 0.10, seed=21)
    _assert_c_equals_python(loop, x0[idx], xs[idx], ctrl[idx], plant)


def test_default_settings_are_the_paper_loop(system, shipped) -> None:
    """delay 0 + first: the loop the golden test records; hold with a zero window is it too."""
    x0, xs, _ctrl, q = shipped
    paper = ClosedLoop.static_q(system)
    assert paper.sim == SimConfig() and paper.sim.hold_steps == 0
    zero = paper.with_sim(settling="hold", hold_time=0.0)
    a, b = paper.engine().run(x0, xs, q, np.ones(4)), zero.engine().run(x0, xs, q, np.ones(4))
    for col in COLUMNS:
        assert np.array_equal(getattr(a, col), getattr(b, col)), col


# ------------------------------------------------------------------- the hold rule


def _hold_reference(states, torques, xstar, sim, tau_max):
    """The hold rule read off a trajectory that was not stopped (numpy, no loop code)."""
    hold, ms = sim.hold_steps, sim.max_steps
    inband = np.max(np.abs(states - xstar), axis=1) <= sim.tol
    assert len(inband) >= ms + hold + 1, "the trajectory must cover the longest run"
    windows = np.lib.stride_tricks.sliding_window_view(inband, hold + 1).all(axis=1)
    entries = np.flatnonzero(windows[: ms + 1])
    if entries.size:
        e = int(entries[0])
        ts, n, steps, status = e * sim.dt, e, e + hold, Status.SETTLED
    else:
        steps = ms + int(np.flatnonzero(~inband[ms:])[0])
        ts, n, status = sim.t_max, steps, Status.TIMEOUT
    iac = np.abs(torques[:n]).sum(axis=0) * sim.dt
    return status, steps, ts, iac, ts + np.sum(iac / tau_max)


@pytest.mark.parametrize("law", ["static_q", "gflqr"])
def test_hold_rule_against_a_full_horizon_trajectory(system, shipped, law) -> None:
    x0, xs, *_ = shipped
    loop, ctrl = _law(system, shipped, law)
    hold = loop.with_sim(settling="hold")
    sim = hold.sim
    # The same dynamics, never stopped early: a band too narrow to enter, a longer horizon.
    horizon = (sim.max_steps + sim.hold_steps) * sim.dt
    free = loop.with_sim(tol=1e-300, t_max=horizon + sim.dt / 2)
    idx = np.arange(0, 88, 4)
    full = free.engine().run(x0[idx], xs[idx], ctrl[idx], np.ones(4), n_traj=len(idx))
    got = hold.engine().run(x0[idx], xs[idx], ctrl[idx], np.ones(4))
    outcomes = set()
    for j, i in enumerate(idx):
        run = full.run(j)
        assert run.status == Status.TIMEOUT and run.states is not None
        status, steps, ts, iac, cost = _hold_reference(
            run.states, run.torques, xs[i], sim, loop.tau_max
        )
        outcomes.add(status)
        assert got.status[j] == status and got.steps[j] == steps, f"case {i}"
        assert got.ts[j] == ts
        np.testing.assert_allclose(got.iac[j], iac, rtol=1e-12)
        np.testing.assert_allclose(got.cost[j], cost, rtol=1e-12)
        assert got.cost_smooth[j] <= got.cost[j]
    assert Status.SETTLED in outcomes


def test_hold_window_restarts_when_the_state_leaves_the_band() -> None:
    """Fed by hand: in, out, then in for good; the entry of the last window is Ts."""
    sim = SimConfig(dt=0.5, t_max=3.0, tol=0.1, settling="hold", hold_time=1.0)  # H = 2
    errs = [1.0, 0.05, 0.05, 0.5, 0.05, 0.05, 0.05]
    s = Settler(np.zeros(1), sim)
    verdicts = [s.observe(np.array([e])) for e in errs]
    assert verdicts[:-1] == [None] * 6 and verdicts[-1] == Status.SETTLED
    assert s.entry == 4 and s.ts(Status.SETTLED) == 2.0 and s.steps == 6
    # Entering at the last sample the paper's rule could settle at still counts...
    late = Settler(np.zeros(1), sim)
    seq = [1.0] * 6 + [0.05] * 3  # max_steps = 6
    assert [late.observe(np.array([e])) for e in seq][-1] == Status.SETTLED
    assert late.entry == 6 and late.steps == 8
    # ...but leaving the band after the horizon ends the run as a timeout.
    out = Settler(np.zeros(1), sim)
    seq = [1.0] * 6 + [0.05, 0.5]
    assert [out.observe(np.array([e])) for e in seq][-1] == Status.TIMEOUT
    assert out.steps == 7 and out.ts(Status.TIMEOUT) == 3.0


def test_delay_line_applies_the_torque_computed_one_sample_earlier() -> None:
    line = DelayLine(1, np.array([7.0]))
    assert [float(line.push(np.array([t]))[0]) for t in (1.0, 2.0, 3.0)] == [7.0, 1.0, 2.0]
    two = DelayLine(2, np.zeros(1))
    assert [float(two.push(np.array([t]))[0]) for t in (1.0, 2.0, 3.0)] == [0.0, 0.0, 1.0]
    assert float(DelayLine(0, np.zeros(1)).push(np.array([5.0]))[0]) == 5.0


# ------------------------------------------------------------------- the delayed loop


def _numpy_delayed_loop(system, x0, xstar, K, tau0):
    """A one-sample-delay run written independently: Pinocchio ABA, a hand-written RK4."""
    model = system.arm.model
    data = model.createData()
    sim, lim = system.cfg.sim, system.tau_max
    n = system.n

    def f(x, tau):
        return np.concatenate([x[n:], pin.aba(model, data, x[:n], x[n:], tau)])

    x, pending = x0.copy(), np.asarray(tau0, float)
    states, applied = [x.copy()], []
    for k in range(sim.max_steps + 1):
        if np.max(np.abs(x - xstar)) <= sim.tol:
            return np.array(states), np.array(applied), k * sim.dt
        if k == sim.max_steps:
            break
        tau, pending = pending, np.clip(-K @ (x - xstar), -lim, lim)
        k1 = f(x, tau)
        k2 = f(x + 0.5 * sim.dt * k1, tau)
        k3 = f(x + 0.5 * sim.dt * k2, tau)
        k4 = f(x + sim.dt * k3, tau)
        x = x + sim.dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        states.append(x.copy())
        applied.append(tau)
    return np.array(states), np.array(applied), sim.t_max


@pytest.mark.parametrize("tau0", [(0.0, 0.0), (40.0, -20.0)])
def test_delayed_loop_against_an_independent_rk4(system, tau0) -> None:
    q = np.array([100.0, 100.0, 1.0, 1.0])
    loop = ClosedLoop.static_gain(system).with_sim(delay_steps=1, initial_torque=tau0)
    for case in training_cases()[5::20]:
        K = lqr_gain(system, case.xstar, q)
        run = loop.simulate(case.x0, case.xstar, K.ravel(order="F"))
        states, applied, ts = _numpy_delayed_loop(system, case.x0, case.xstar, K, tau0)
        assert run.steps == len(applied), case.label
        assert run.ts == pytest.approx(ts, abs=1e-12)
        np.testing.assert_allclose(run.states, states, rtol=0, atol=1e-7)
        np.testing.assert_allclose(run.torques, applied, rtol=0, atol=1e-5)
        np.testing.assert_array_equal(run.torques[0], tau0)
        iac = np.abs(applied).sum(axis=0) * system.cfg.sim.dt
        np.testing.assert_allclose(run.iac, iac, rtol=1e-8)


def test_delay_changes_the_run(system, shipped) -> None:
    """A one-sample delay is not the paper's loop: the trajectories part after step 0."""
    x0, xs, _ctrl, q = shipped
    paper = ClosedLoop.static_q(system).simulate(x0[81], xs[81], q[81])
    late = ClosedLoop.static_q(system).with_sim(delay_steps=1).simulate(x0[81], xs[81], q[81])
    assert paper.states is not None and late.states is not None
    assert np.array_equal(paper.states[:1], late.states[:1])
    assert not np.allclose(paper.states[1], late.states[1])
    assert np.array_equal(late.torques[1], paper.torques[0])  # τ_0 is applied at step 1


# ------------------------------------------------------------------- settings


@pytest.mark.parametrize(
    ("table", "message"),
    [
        ({"delay_steps": -1}, r"\[sim\] delay_steps must be an integer >= 0"),
        ({"delay_steps": 1.0}, r"\[sim\] delay_steps must be an integer"),
        ({"settling": "last"}, r"\[sim\] settling must be one of 'first', 'hold'"),
        ({"hold_time": -1.0}, r"\[sim\] hold_time must be a finite number >= 0"),
        ({"hold_time": float("nan")}, r"\[sim\] hold_time must be a finite number >= 0"),
        ({"initial_torque": ["a"]}, r"\[sim\] initial_torque must be a list of finite numbers"),
    ],
)
def test_bad_settings_are_refused_naming_the_key(table, message) -> None:
    with pytest.raises(ConfigError, match=message):
        config_from_dict({"sim": table})


def test_a_loop_refuses_settings_its_system_cannot_run(system) -> None:
    with pytest.raises(ConfigError, match=r"initial_torque needs 2 values"):
        ClosedLoop.static_q(system).with_sim(delay_steps=1, initial_torque=(1.0,))
    with pytest.raises(ConfigError, match=r"\[sim\] dt = 0.01 differs"):
        ClosedLoop.static_q(system, replace(system.cfg.sim, dt=0.01))


def test_settings_at_their_defaults_keep_every_cache_key(system) -> None:
    """The shipped baseline is still found by key; a deployment setting gets its own."""
    stated = config_from_dict(
        {"sim": {"delay_steps": 0, "settling": "first", "hold_time": 2.0, "initial_torque": []}}
    )
    assert stated.digest("x") == Config().digest("x")
    shipped = shipped_baseline()
    assert shipped is not None
    cases = training_cases()
    assert baseline_key(system, cases, BaselineSettings()) == shipped.key
    for changed in ({"delay_steps": 1}, {"settling": "hold"}, {"hold_time": 1.0}):
        cfg = config_from_dict({"sim": changed})
        assert cfg.digest("x") != Config().digest("x"), changed


def test_loops_are_built_once_and_engines_cached(system) -> None:
    a = ClosedLoop.static_q(system)
    assert ClosedLoop.static_q(system) is a
    assert a.with_sim(delay_steps=1) is ClosedLoop.static_q(system).with_sim(delay_steps=1)
    assert a.engine() is a.engine()
    late = a.with_sim(delay_steps=1)
    # One law, one generated C (one library); the settings differ only in the struct.
    assert late.c_source() == a.c_source()
    assert late.engine().library_path == a.engine().library_path


def test_pickled_engine_keeps_its_loop_settings(system, shipped) -> None:
    """A worker's engine (unpickled from source) runs the same loop, not another's."""
    x0, xs, _ctrl, q = shipped
    paper = ClosedLoop.static_q(system).engine()
    late = ClosedLoop.static_q(system).with_sim(delay_steps=1, settling="hold").engine()
    p2, l2 = pickle.loads(pickle.dumps(paper)), pickle.loads(pickle.dumps(late))
    assert l2.settings == late.settings and p2.settings == paper.settings
    for a, b in ((paper, p2), (late, l2)):
        ra, rb = a.run(x0, xs, q, np.ones(4)), b.run(x0, xs, q, np.ones(4))
        for col in COLUMNS:
            assert np.array_equal(getattr(ra, col), getattr(rb, col)), col
    ones = np.ones(4)
    assert not np.array_equal(p2.run(x0, xs, q, ones).cost, l2.run(x0, xs, q, ones).cost)


def test_a_loop_around_given_steps_runs_as_the_built_one(system, shipped) -> None:
    """Step Functions from elsewhere (no law-only Functions: derived from the fused step)."""
    from gflqr_cas.controller import StepFunctions, static_q_steps

    x0, xs, _ctrl, q = shipped
    s = static_q_steps(system)
    given = StepFunctions(s.name, s.first, s.rest, s.n_ctrl, s.n_mem, s.aux_names)
    loop = ClosedLoop.from_steps(system, given).with_sim(delay_steps=1, settling="hold")
    built = ClosedLoop.static_q(system).with_sim(delay_steps=1, settling="hold")
    a, b = loop.engine().run(x0, xs, q, np.ones(4)), built.engine().run(x0, xs, q, np.ones(4))
    for col in COLUMNS:
        assert np.array_equal(getattr(a, col), getattr(b, col)), col
    assert loop.simulate(x0[7], xs[7], q[7]).cost == b.cost[7]
