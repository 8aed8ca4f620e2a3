"""gflqr_cas.verify: linear checks against scipy, a rejected tree, the falsifier, replay."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg as sla
from scipy.signal import cont2discrete

from gflqr_cas.artifacts import load_controller, make_controller, save_controller
from gflqr_cas.dynamics import System
from gflqr_cas.errors import ArtifactError, ConfigError
from gflqr_cas.fuzzy import tree_outputs_numpy
from gflqr_cas.genome import encode
from gflqr_cas.verify import PRESETS, bidsquare, falsify, linear, replay_case, verify_job
from gflqr_cas.verify.certificate import atomic_write

SHIPPED = Path(__file__).resolve().parents[1] / "models" / "gflqr_planar2dof.json"


@pytest.fixture(scope="module")
def shipped() -> object:
    return load_controller(SHIPPED)


def test_local_check_matches_independent_computation(system: System, shipped: object) -> None:
    """Spectral radius of the ZOH loop: scipy CARE + cont2discrete, per target and plant."""
    xs = np.radians([[90.0, 45.0, 0, 0], [0.0, -180.0, 0, 0], [135.0, 90.0, 0, 0]])
    plants = np.array([[1.0] * 4, [0.9, 1.1, 1.1, 0.9]])
    loops = linear.build_loops(system, xs, plants, delays=(0, 1))
    res = linear.local_stability(system, shipped.shape, shipped.params, loops)
    q0 = tree_outputs_numpy(shipped.shape, shipped.params, np.zeros(2), np.zeros(2))[2]
    R = system.cfg.lqr.r * np.eye(2)
    dt = system.cfg.sim.dt
    for t, x in enumerate(xs):
        A, B = system.linearize(x)
        P = sla.solve_continuous_are(A, B, np.diag(q0), R)
        K = np.linalg.solve(R, B.T @ P)
        for p, pl in enumerate(plants):
            Ap, Bp = system.linearize(x, pl)
            Ad, Bd, *_ = cont2discrete((Ap, Bp, np.eye(4), np.zeros((4, 2))), dt, method="zoh")
            rho0 = max(abs(np.linalg.eigvals(Ad - Bd @ K)))
            M1 = np.block([[Ad, Bd], [-K, np.zeros((2, 2))]])
            rho1 = max(abs(np.linalg.eigvals(M1)))
            assert res.rho[t, p, 0] == pytest.approx(rho0, rel=1e-9)
            assert res.rho[t, p, 1] == pytest.approx(rho1, rel=1e-9)


def test_care_batch_and_layer2_against_references(system: System, shipped: object) -> None:
    rng = np.random.default_rng(3)
    A, B = system.linearize(np.radians([45.0, -90.0, 0, 0]))
    q = 10.0 ** rng.uniform(-2, 6, (20, 4))
    P, _K, res = linear.care_batch(A, B, q, 1e-4)
    for i in range(20):
        ref = sla.solve_continuous_are(A, B, np.diag(q[i]), 1e-4 * np.eye(2))
        assert np.abs(P[i] - ref).max() <= 1e-7 * np.abs(ref).max()
    assert res.max() < 1e-10
    # Layer 2 from bids equals the whole tree evaluated at errors producing those bids.
    e = rng.uniform(-4, 4, (50, 2))
    ed = rng.uniform(-4, 4, (50, 2))
    bids, _s, qt = tree_outputs_numpy(shipped.shape, shipped.params, e, ed)
    s2 = linear.layer2_s(shipped.shape, shipped.params, bids[:, 0], bids[:, 1])
    np.testing.assert_allclose(linear.q_from_s(shipped.params, s2), qt, rtol=1e-12)


def test_small_gain_certificate_agrees_with_a_frequency_sweep() -> None:
    rng = np.random.default_rng(1)
    M = rng.normal(size=(300, 4, 4)) * 0.4
    M = M[linear.spectral_radius(M) < 0.95][:40]
    Lm = rng.normal(size=(4, 4))
    D = np.broadcast_to(0.05 * np.eye(4), (len(M), 4, 4))
    th = np.linspace(0.0, np.pi, 3001)
    Dh = np.sqrt(0.05)
    zI = np.exp(1j * th)[:, None, None] * np.eye(4)
    hinf = np.array(
        [np.linalg.norm(Dh * np.linalg.solve(zI - m, Lm) * Dh, 2, axis=(1, 2)).max() for m in M]
    )
    cert = bidsquare.small_gain_certified(M, Lm, np.eye(4), D)
    clear = np.abs(hinf - 1.0) > 1e-3  # the sweep is only accurate away from the threshold
    assert clear.sum() > 30 and 0 < cert.sum() < len(M)
    np.testing.assert_array_equal(cert[clear], hinf[clear] < 1.0)


def _high_q_controller(system: System, tmp_path: Path) -> Path:
    """The shipped tree with q1 lifted to 1e6 at one bid corner: ZOH-unstable there."""
    ctrl = load_controller(SHIPPED)
    p = ctrl.params
    qc = np.array(p.q_consequents)
    bounds = np.array(p.log10_bounds)
    qc[0, :] = 0.0
    qc[0, 0] = 1.0  # rule (bid1 NL, bid2 NL) -> top of q1's range
    bounds[0] = [3.0, 6.0]
    shape = ctrl.shape
    bad = type(p)(p.bid_consequents, qc, bounds)
    genes = encode(shape, bad)
    out = tmp_path / "bad.json"
    save_controller(make_controller(system, shape, genes), out)
    return out


def test_verify_rejects_a_too_high_q_and_names_target_and_bids(
    system: System, tmp_path: Path
) -> None:
    path = _high_q_controller(system, tmp_path)
    fast = replace(
        PRESETS["quick"],
        grid_theta1=2,
        grid_theta2=2,
        bid_cells=6,
        refine_depth=0,
        roa=replace(PRESETS["quick"].roa, directions=8, bisections=2),
        falsifier=replace(PRESETS["quick"].falsifier, budget=16),
    )
    calls: list[str] = []
    cert, ok = verify_job(
        path,
        tmp_path / "out",
        preset=fast,
        progress=lambda stage, d, n: calls.append(stage),
        reference_q=np.array([[1e3, 1e3, 1.0, 1.0]]),
    )
    assert not ok and not cert["passed"]
    chk = cert["checks"]["bid_square"]
    assert chk["status"] == "fails"
    assert chk["worst"]["bids"] == [-1.0, -1.0]
    assert chk["worst"]["rho"] > 1.0
    msg = " ".join(cert["failures"])
    assert "bids (-1, -1)" in msg and "target [" in msg
    assert {"bid square", "region of attraction"} <= set(calls)
    on_disk = json.loads((tmp_path / "out" / "certificate.json").read_text())
    assert on_disk["passed"] is False
    assert (tmp_path / "out" / "margin_bids.png").stat().st_size > 1000


@pytest.fixture(scope="module")
def problem(system: System, shipped: object) -> falsify.Problem:
    from gflqr_cas.baseline import compute_baseline
    from gflqr_cas.scenarios import training_cases

    base = compute_baseline(system, training_cases(system.cfg.cases))
    s = falsify.FalsifierSettings(budget=240, popsize=8, seed=0)
    return falsify.Problem(system, shipped, s, reference_q=10.0 ** base.log10_q[::4])


def test_falsifier_beats_random_at_equal_budget(problem: falsify.Problem) -> None:
    rnd = falsify.random_search(problem)
    cm = falsify.cma_search(problem)
    assert rnd.evaluations == cm.evaluations == 240
    assert cm.best_value > rnd.best_value
    assert cm.case["ratio"] == pytest.approx(cm.best_value)


def test_replay_reproduces_the_recorded_cost(problem: falsify.Problem, tmp_path: Path) -> None:
    z = np.random.default_rng(5).uniform(size=(4, problem.dim))
    best: dict[str, object] = {}
    falsify._track(problem, z, best)
    case = dict(best["case"])  # type: ignore[arg-type]
    case["controller"] = str(SHIPPED)
    path = falsify.save_case(case, tmp_path / "case.json", atomic_write)
    again = replay_case(path)
    assert again["exact"] is True
    assert again["j_gf"] == case["j_gf"] and again["j_lqr"] == case["j_lqr"]
    case["chromosome_sha256"] = "0" * 64
    path.write_text(json.dumps(case))
    with pytest.raises(ArtifactError, match="another controller"):
        replay_case(path)


def test_outputs_refuse_symlinks(tmp_path: Path) -> None:
    """Neither a symlinked output directory nor a symlinked file in it is written through."""
    from gflqr_cas.verify.certificate import check_out_dir

    real = tmp_path / "real"
    real.mkdir()
    (tmp_path / "link").symlink_to(real)
    with pytest.raises(ArtifactError, match="symlinked directory"):
        check_out_dir(tmp_path / "link")
    target = tmp_path / "victim.json"
    target.write_text("x")
    (real / "certificate.json").symlink_to(target)
    with pytest.raises(ArtifactError, match="symbolic link"):
        atomic_write(real / "certificate.json", "y")
    assert target.read_text() == "x"
    atomic_write(real / "new.json", "z")
    assert (real / "new.json").read_text() == "z"
    assert not [p for p in real.iterdir() if p.name.endswith(".tmp")]


def test_roa_starts_lie_on_the_level_set() -> None:
    from gflqr_cas.verify.roa import _starts, unit_directions

    rng = np.random.default_rng(2)
    G = rng.normal(size=(4, 4))
    P = G @ G.T + 4 * np.eye(4)
    xs = np.array([0.3, -0.2, 0.0, 0.0])
    dirs = unit_directions(4, 12, seed=1)
    np.testing.assert_allclose(np.abs(dirs[:8]).sum(axis=1), 1.0)  # the ± axes come first
    x0 = _starts(P, xs, 2.5, dirs, (1.0, 0.5))
    d = x0 - xs
    v = np.einsum("bi,ij,bj->b", d, P, d)
    np.testing.assert_allclose(v[:12], 2.5, rtol=1e-12)
    np.testing.assert_allclose(v[12:], 2.5 * 0.25, rtol=1e-12)


def test_delay_loop_matrix_is_the_delayed_recursion() -> None:
    """Two samples of delay: the augmented matrix reproduces x_{k+1} = Ad x_k + Bd u_{k-2}."""
    rng = np.random.default_rng(4)
    Ad, Bd, K = rng.normal(size=(4, 4)), rng.normal(size=(4, 2)), rng.normal(size=(2, 4))
    M = linear.loop_matrix(Ad, Bd, K, 2)
    xs = [rng.normal(size=4)]
    us = [np.zeros(2), np.zeros(2)]  # u_{-1}, u_{-2}: zero before the first sample
    z = np.concatenate([xs[0], us[0], us[1]])
    for _ in range(5):
        u = -K @ xs[-1]
        xs.append(Ad @ xs[-1] + Bd @ us[-2])
        us.append(u)
        z = M @ z
        np.testing.assert_allclose(z[:4], xs[-1], rtol=1e-12, atol=1e-12)


def test_falsifier_searches_deployment_settings(
    system: System, shipped: object, tmp_path: Path
) -> None:
    """A second deployment adds a search coordinate; a delayed case replays exactly."""
    s = falsify.FalsifierSettings(budget=8, popsize=4, deployments=({}, {"delay_steps": 1}))
    prob = falsify.Problem(system, shipped, s, reference_q=np.array([[1e3, 1e3, 1.0, 1.0]]))
    assert prob.dim == 9
    z = np.random.default_rng(8).uniform(size=(3, 9))
    z[:, -1] = [0.1, 0.9, 0.95]
    *_, dep = prob.decode(z)
    np.testing.assert_array_equal(dep, [0, 1, 1])
    best: dict[str, object] = {}
    falsify._track(prob, z[1:], best)
    case = dict(best["case"])  # type: ignore[arg-type]
    assert case["deployment"] == {"delay_steps": 1} and case["sim"]["delay_steps"] == 1
    case["controller"] = str(SHIPPED)
    path = falsify.save_case(case, tmp_path / "delayed.json", atomic_write)
    assert replay_case(path)["exact"] is True
    with pytest.raises(ConfigError, match="unknown deployment settings"):
        falsify.deployment_sim(system, {"dt": 0.01})
