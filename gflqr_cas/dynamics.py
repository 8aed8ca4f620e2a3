"""Symbolic arm dynamics in CasADi, built from the Pinocchio model's own tree.

The PyPI ``pin`` wheel has no ``pinocchio.casadi``, so the recursive Newton-Euler
algorithm is written here over CasADi SX, reading joint placements, axes and link
inertias from the Pinocchio model (see ``docs/design.md``). Pinocchio's numeric
``rnea``/``crba``/``aba`` are the reference the tests compare against.

Plant parameters ``p = [k_m (n), k_l (n)]`` scale each link's mass and length (see
:func:`gflqr_cas.robot.scaled_model`); ``p = 1`` is the nominal arm. The robustness
study perturbs them; controllers always use the nominal arm.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from .config import Config
from .robot import Arm, load_arm


def _skew_cross(a: ca.SX | ca.DM, b: ca.SX | ca.DM) -> ca.SX:
    return ca.cross(a, b)


@dataclass(frozen=True)
class ArmDynamics:
    """CasADi Functions of an arm's dynamics.

    Attributes
    ----------
    n:
        Number of joints; the state is ``x = [q (n), v (n)]``.
    f:
        ``f(x, tau, p) -> xdot``, forward dynamics (no torque saturation).
    mass:
        ``M(q, p)``, joint-space inertia matrix.
    nle:
        ``nle(q, v, p) = C(q, v) + G(q)``, the nonlinear effects vector.
    coriolis:
        ``C(q, v, p)`` alone (gravity excluded).
    gravity:
        ``G(q, p)`` alone.
    rnea:
        ``rnea(q, v, a, p) -> tau`` (inverse dynamics).
    """

    n: int
    f: ca.Function
    mass: ca.Function
    nle: ca.Function
    coriolis: ca.Function
    gravity: ca.Function
    rnea: ca.Function

    @property
    def nominal_params(self) -> np.ndarray:
        """The nominal plant parameter vector (all scale factors 1)."""
        return np.ones(2 * self.n)


def _rnea_expr(arm: Arm, q: ca.SX, v: ca.SX, a: ca.SX, p: ca.SX, g: ca.SX | ca.DM) -> ca.SX:
    """Recursive Newton-Euler over SX for a serial chain of revolute joints.

    Quantities are expressed in each joint's frame (Pinocchio's local convention):
    spatial velocity ``(w, vo)`` with ``vo`` the velocity of the frame origin.
    """
    model = arm.model
    n = arm.nq
    km, kl = p[:n], p[n:]
    ws, vs, aws, avs = [], [], [], []
    Rs, ts = [], []
    w = ca.SX.zeros(3)
    vo = ca.SX.zeros(3)
    # Base "acceleration" -g: gravity enters as a fictitious upward acceleration.
    aw = ca.SX.zeros(3)
    av = -g
    for i in range(n):
        jid = i + 1
        placement = model.jointPlacements[jid]
        axis = ca.DM(arm.axes[i])
        # Joint placement in the parent frame; the translation of a child joint
        # scales with the parent link's length.
        t: ca.SX | ca.DM = ca.DM(placement.translation)
        if i > 0:
            t = kl[i - 1] * t
        R0 = ca.DM(placement.rotation)
        # Rotation about the joint axis (Rodrigues), composed after the placement.
        c, s = ca.cos(q[i]), ca.sin(q[i])
        K = ca.skew(axis)
        Rj = ca.DM.eye(3) + s * K + (1 - c) * (K @ K)
        R = R0 @ Rj
        RT = R.T
        # Transform parent motion into this frame, then add the joint's own motion.
        w_new = RT @ w + axis * v[i]
        vo_new = RT @ (vo + _skew_cross(w, t))
        aw_new = RT @ aw + axis * a[i] + _skew_cross(w_new, axis * v[i])
        av_new = RT @ (av + _skew_cross(aw, t) + _skew_cross(w, _skew_cross(w, t)))
        w, vo, aw, av = w_new, vo_new, aw_new, av_new
        ws.append(w)
        vs.append(vo)
        aws.append(aw)
        avs.append(av)
        Rs.append(R)
        ts.append(t)

    tau: list[ca.SX] = [ca.SX(0)] * n
    f_child = ca.SX.zeros(3)
    n_child = ca.SX.zeros(3)
    for i in reversed(range(n)):
        jid = i + 1
        inert = model.inertias[jid]
        m = km[i] * inert.mass
        cvec = kl[i] * ca.DM(inert.lever)
        Ic = km[i] * kl[i] ** 2 * ca.DM(inert.inertia)
        w, vo, aw, av = ws[i], vs[i], aws[i], avs[i]
        # Linear acceleration of the centre of mass and the body's wrench about the origin.
        acom = av + _skew_cross(aw, cvec) + _skew_cross(w, _skew_cross(w, cvec))
        f_body = m * acom
        n_body = Ic @ aw + _skew_cross(w, Ic @ w) + _skew_cross(cvec, f_body)
        # Add what the child link transmits (child wrench expressed in this frame).
        if i < n - 1:
            Rc, tc = Rs[i + 1], ts[i + 1]
            f_c = Rc @ f_child
            n_c = Rc @ n_child + _skew_cross(tc, f_c)
            f_body = f_body + f_c
            n_body = n_body + n_c
        tau[i] = ca.dot(ca.DM(arm.axes[i]), n_body)
        f_child, n_child = f_body, n_body
    return ca.vertcat(*tau)


def _solve_small(M: ca.SX, b: ca.SX) -> ca.SX:
    """``M⁻¹ b`` for the SPD mass matrix; explicit for 2x2 (cheapest exact form)."""
    if M.shape == (2, 2):
        det = M[0, 0] * M[1, 1] - M[0, 1] * M[1, 0]
        return ca.vertcat(
            (M[1, 1] * b[0] - M[0, 1] * b[1]) / det,
            (M[0, 0] * b[1] - M[1, 0] * b[0]) / det,
        )
    return ca.solve(M, b)


def build_dynamics(arm: Arm) -> ArmDynamics:
    """Build the CasADi dynamics of ``arm`` (gravity as set on the arm)."""
    n = arm.nq
    q = ca.SX.sym("q", n)
    v = ca.SX.sym("v", n)
    a = ca.SX.sym("a", n)
    tau = ca.SX.sym("tau", n)
    p = ca.SX.sym("p", 2 * n)
    g = ca.DM(arm.gravity)
    zero_g = ca.DM.zeros(3)

    tau_id = _rnea_expr(arm, q, v, a, p, g)
    # M is the Jacobian of inverse dynamics in a (exact: RNEA is affine in a).
    M = ca.jacobian(_rnea_expr(arm, q, ca.SX.zeros(n), a, p, zero_g), a)
    M = ca.substitute(M, a, ca.SX.zeros(n))
    M = 0.5 * (M + M.T)
    nle = _rnea_expr(arm, q, v, ca.SX.zeros(n), p, g)
    cor = _rnea_expr(arm, q, v, ca.SX.zeros(n), p, zero_g)
    grav = _rnea_expr(arm, q, ca.SX.zeros(n), ca.SX.zeros(n), p, g)

    x = ca.vertcat(q, v)
    qdd = _solve_small(M, tau - nle)
    f = ca.Function("f", [x, tau, p], [ca.vertcat(v, qdd)], ["x", "tau", "p"], ["xdot"])
    return ArmDynamics(
        n=n,
        f=f,
        mass=ca.Function("M", [q, p], [M], ["q", "p"], ["M"]),
        nle=ca.Function("nle", [q, v, p], [nle], ["q", "v", "p"], ["nle"]),
        coriolis=ca.Function("C", [q, v, p], [cor], ["q", "v", "p"], ["C"]),
        gravity=ca.Function("G", [q, p], [grav], ["q", "p"], ["G"]),
        rnea=ca.Function("rnea", [q, v, a, p], [tau_id], ["q", "v", "a", "p"], ["tau"]),
    )


def rk4_expr(f: ca.Function, x: ca.SX, tau: ca.SX, p: ca.SX, dt: float) -> ca.SX:
    """One classical RK4 step of ``f`` with the torque held over the step (ZOH)."""
    k1 = f(x, tau, p)
    k2 = f(x + 0.5 * dt * k1, tau, p)
    k3 = f(x + 0.5 * dt * k2, tau, p)
    k4 = f(x + dt * k3, tau, p)
    return x + (dt / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)


def rk4_function(dyn: ArmDynamics, dt: float) -> ca.Function:
    """``step(x, tau, p) -> x_next``: one RK4 step of length ``dt``."""
    n = dyn.n
    x = ca.SX.sym("x", 2 * n)
    tau = ca.SX.sym("tau", n)
    p = ca.SX.sym("p", 2 * n)
    return ca.Function(
        "rk4", [x, tau, p], [rk4_expr(dyn.f, x, tau, p, dt)], ["x", "tau", "p"], ["x_next"]
    )


def linearization(dyn: ArmDynamics) -> ca.Function:
    """``lin(x, tau, p) -> (A, B)``: Jacobians of ``f`` (CasADi, exact)."""
    n = dyn.n
    x = ca.SX.sym("x", 2 * n)
    tau = ca.SX.sym("tau", n)
    p = ca.SX.sym("p", 2 * n)
    xdot = dyn.f(x, tau, p)
    return ca.Function(
        "lin",
        [x, tau, p],
        [ca.jacobian(xdot, x), ca.jacobian(xdot, tau)],
        ["x", "tau", "p"],
        ["A", "B"],
    )


def kinetic_energy(dyn: ArmDynamics, x: np.ndarray, p: np.ndarray | None = None) -> float:
    """Kinetic energy ``½ vᵀ M(q) v`` of state ``x`` (a check on the integrator)."""
    n = dyn.n
    pp = dyn.nominal_params if p is None else p
    M = np.asarray(dyn.mass(x[:n], pp))
    v = np.asarray(x[n:], dtype=float)
    return float(0.5 * v @ M @ v)


@dataclass(frozen=True)
class System:
    """An arm with its settings: what every controller, rollout and export is built on.

    Attributes
    ----------
    cfg:
        The configuration it was built from.
    arm:
        The checked Pinocchio arm (torque limits, gravity, URDF hash).
    dyn:
        Symbolic dynamics of the arm.
    lin:
        ``lin(x, tau, p) -> (A, B)``.
    rk4:
        ``rk4(x, tau, p) -> x_next`` with the configured ``dt``.
    """

    cfg: Config
    arm: Arm
    dyn: ArmDynamics
    lin: ca.Function
    rk4: ca.Function

    @property
    def n(self) -> int:
        """Number of joints."""
        return self.dyn.n

    @property
    def tau_max(self) -> np.ndarray:
        """Torque limits per joint (N m)."""
        return self.arm.tau_max

    def linearize(
        self, x: np.ndarray, p: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Numeric ``(A, B)`` at state ``x`` and zero torque."""
        pp = self.dyn.nominal_params if p is None else p
        A, B = self.lin(x, np.zeros(self.n), pp)
        return np.asarray(A), np.asarray(B)


def build_system(cfg: Config | None = None) -> System:
    """Load the configured arm and build its dynamics, linearisation and RK4 step."""
    cfg = cfg or Config()
    arm = load_arm(
        cfg.plant.urdf, gravity=cfg.plant.gravity, tau_max=cfg.plant.tau_max, n_joints=None
    )
    dyn = build_dynamics(arm)
    return System(
        cfg=cfg, arm=arm, dyn=dyn, lin=linearization(dyn), rk4=rk4_function(dyn, cfg.sim.dt)
    )
