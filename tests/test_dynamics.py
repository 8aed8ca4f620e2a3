"""The CasADi dynamics against Pinocchio's algorithms and the closed form (conventions §1)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pinocchio as pin
import pytest

from gflqr_cas.config import Config, PlantConfig
from gflqr_cas.dynamics import build_system, kinetic_energy, rk4_function
from gflqr_cas.robot import load_arm, scaled_model

N_STATES = 1000


def closed_form(q: np.ndarray, v: np.ndarray, m1=20.0, m2=10.0, l1=1.0, l2=1.0):
    """docs/conventions.md §1's textbook M and C (r_i = l_i / 2, I_i = m_i l_i² / 3)."""
    r1, r2 = l1 / 2, l2 / 2
    I1, I2 = m1 * l1**2 / 3, m2 * l2**2 / 3
    c2, s2 = np.cos(q[1]), np.sin(q[1])
    M = np.array(
        [
            [
                m1 * r1**2 + I1 + I2 + m2 * (l1**2 + r2**2 + 2 * l1 * r2 * c2),
                I2 + m2 * (r2**2 + l1 * r2 * c2),
            ],
            [I2 + m2 * (r2**2 + l1 * r2 * c2), I2 + m2 * r2**2],
        ]
    )
    C = np.array(
        [
            -m2 * l1 * r2 * s2 * (2 * v[0] * v[1] + v[1] ** 2),
            m2 * l1 * r2 * s2 * v[0] ** 2,
        ]
    )
    return M, C


def random_states(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    q = rng.uniform(-2 * np.pi, 2 * np.pi, (n, 2))
    v = rng.uniform(-5, 5, (n, 2))
    tau = rng.uniform(-400, 400, (n, 2))
    return q, v, tau


def test_mass_matrix_value_from_spec(system) -> None:
    M = np.asarray(system.dyn.mass([0.3, 0.7], system.dyn.nominal_params))
    np.testing.assert_allclose(M, [[35.14842, 9.65754], [9.65754, 5.83333]], atol=5e-6)


@pytest.mark.parametrize("gravity", [None, (0.0, -9.81, 0.0)], ids=["space", "ground"])
def test_against_pinocchio_at_random_states(gravity, rng) -> None:
    cfg = replace(Config(), plant=PlantConfig(gravity=gravity or (0.0, 0.0, 0.0)))
    sysm = build_system(cfg)
    model = sysm.arm.model
    data = model.createData()
    p = sysm.dyn.nominal_params
    q, v, tau = random_states(rng, N_STATES)
    # Evaluate the CasADi Functions on all states at once (one call, not 1000).
    Ms = np.asarray(sysm.dyn.mass.map(N_STATES)(q.T, np.tile(p, (N_STATES, 1)).T))
    nles = np.asarray(sysm.dyn.nle.map(N_STATES)(q.T, v.T, np.tile(p, (N_STATES, 1)).T))
    cors = np.asarray(sysm.dyn.coriolis.map(N_STATES)(q.T, v.T, np.tile(p, (N_STATES, 1)).T))
    fs = np.asarray(sysm.dyn.f.map(N_STATES)(np.c_[q, v].T, tau.T, np.tile(p, (N_STATES, 1)).T))
    err_M = err_nle = err_cor = err_f = 0.0
    for k in range(N_STATES):
        M_ref = pin.crba(model, data, q[k])
        M_ref = np.triu(M_ref) + np.triu(M_ref, 1).T
        err_M = max(err_M, np.abs(Ms[:, 2 * k : 2 * k + 2] - M_ref).max())
        err_nle = max(
            err_nle, np.abs(nles[:, k] - pin.nonLinearEffects(model, data, q[k], v[k])).max()
        )
        Cmat = pin.computeCoriolisMatrix(model, data, q[k], v[k])
        err_cor = max(err_cor, np.abs(cors[:, k] - Cmat @ v[k]).max())
        err_f = max(err_f, np.abs(fs[2:, k] - pin.aba(model, data, q[k], v[k], tau[k])).max())
    assert err_M < 1e-10
    assert err_nle < 1e-10
    assert err_cor < 1e-10
    assert err_f < 1e-10


def test_against_closed_form(system, rng) -> None:
    p = system.dyn.nominal_params
    q, v, _ = random_states(rng, 200)
    for k in range(200):
        M_ref, C_ref = closed_form(q[k], v[k])
        np.testing.assert_allclose(np.asarray(system.dyn.mass(q[k], p)), M_ref, atol=1e-10)
        np.testing.assert_allclose(
            np.asarray(system.dyn.coriolis(q[k], v[k], p)).ravel(), C_ref, atol=1e-10
        )


def test_scaled_plant_against_closed_form_and_pinocchio(system, rng) -> None:
    """Perturbed masses and lengths follow the paper's parametrisation exactly."""
    for _ in range(50):
        p = rng.uniform(0.9, 1.1, 4)
        q, v, tau = (a[0] for a in random_states(rng, 1))
        M_ref, C_ref = closed_form(q, v, 20 * p[0], 10 * p[1], p[2], p[3])
        np.testing.assert_allclose(np.asarray(system.dyn.mass(q, p)), M_ref, atol=1e-10)
        np.testing.assert_allclose(
            np.asarray(system.dyn.coriolis(q, v, p)).ravel(), C_ref, atol=1e-10
        )
        model = scaled_model(system.arm, p[:2], p[2:])
        qdd = pin.aba(model, model.createData(), q, v, tau)
        np.testing.assert_allclose(
            np.asarray(system.dyn.f(np.r_[q, v], tau, p)).ravel()[2:], qdd, atol=1e-10
        )


@pytest.mark.parametrize("gravity", [None, (0.0, -9.81, 0.0)], ids=["space", "ground"])
def test_linearization_against_aba_derivatives(gravity, rng) -> None:
    cfg = replace(Config(), plant=PlantConfig(gravity=gravity or (0.0, 0.0, 0.0)))
    sysm = build_system(cfg)
    model = sysm.arm.model
    data = model.createData()
    p = sysm.dyn.nominal_params
    q, v, tau = random_states(rng, 200)
    worst = 0.0
    for k in range(200):
        A, B = sysm.lin(np.r_[q[k], v[k]], tau[k], p)
        A, B = np.asarray(A), np.asarray(B)
        dq, dv, Minv = pin.computeABADerivatives(model, data, q[k], v[k], tau[k])
        A_ref = np.block([[np.zeros((2, 2)), np.eye(2)], [dq, dv]])
        B_ref = np.vstack([np.zeros((2, 2)), Minv])
        worst = max(worst, np.abs(A - A_ref).max(), np.abs(B - B_ref).max())
    assert worst < 1e-9


def test_linearization_at_rest_in_space_is_double_integrator(system) -> None:
    """With G = 0 and the target at rest, A = [[0, I], [0, 0]] and B = [[0], [M⁻¹]]."""
    xstar = np.radians([90.0, 45.0, 0.0, 0.0])
    A, B = system.linearize(xstar)
    M_ref, _ = closed_form(xstar[:2], np.zeros(2))
    np.testing.assert_allclose(
        A, np.block([[np.zeros((2, 2)), np.eye(2)], [np.zeros((2, 4))]]), atol=1e-12
    )
    np.testing.assert_allclose(B[2:], np.linalg.inv(M_ref), rtol=1e-12)


def test_rk4_energy_drift_is_fourth_order(system) -> None:
    """Zero torque, no gravity: energy is conserved; RK4's drift falls ~16x when dt halves.

    The drift is the largest energy error along a 2 s trajectory (the end-point error
    alone can cancel by chance and show a misleading ratio).
    """
    x0 = np.array([0.3, 1.1, 3.0, -4.0])  # fast: several rad/s on both joints
    p = system.dyn.nominal_params
    e0 = kinetic_energy(system.dyn, x0)
    horizon = 2.0
    drifts = []
    for dt in (0.04, 0.02, 0.01, 0.005):
        step = rk4_function(system.dyn, dt)
        x = x0.copy()
        worst = 0.0
        for _ in range(round(horizon / dt)):
            x = np.asarray(step(x, np.zeros(2), p)).ravel()
            worst = max(worst, abs(kinetic_energy(system.dyn, x) - e0))
        drifts.append(worst)
    ratios = [drifts[i] / drifts[i + 1] for i in range(3)]
    assert all(13.0 < r < 19.0 for r in ratios), (drifts, ratios)
    assert drifts[-1] < 1e-6 * e0


def test_double_pendulum_from_example_robot_data() -> None:
    """A model named from example-robot-data loads and matches Pinocchio too."""
    arm = load_arm("erd:double_pendulum", gravity=(0.0, 0.0, -9.81), tau_max=(5.0, 5.0))
    cfg = replace(
        Config(),
        plant=PlantConfig(
            urdf="erd:double_pendulum", gravity=(0.0, 0.0, -9.81), tau_max=(5.0, 5.0)
        ),
    )
    sysm = build_system(cfg)
    data = arm.model.createData()
    q, v, tau = np.array([0.4, -1.2]), np.array([0.7, 0.2]), np.array([0.1, -0.3])
    qdd = pin.aba(arm.model, data, q, v, tau)
    np.testing.assert_allclose(
        np.asarray(sysm.dyn.f(np.r_[q, v], tau, np.ones(4))).ravel()[2:], qdd, atol=1e-10
    )
