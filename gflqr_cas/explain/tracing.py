"""What a trained controller *did* in one case: the per-step trace, checked and written."""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..artifacts import TrainedController, check_compatible
from ..dynamics import System
from ..errors import GflqrError
from ..fuzzy import (
    RuleFiring,
    TreeParams,
    TreeShape,
    strongest_rules,
    tree_outputs_numpy,
)
from ..loop import RolloutResult

FloatArray = NDArray[np.float64]

#: Largest accepted difference between the compiled law's ``aux`` output and the
#: numpy recomputation: absolute for bids (in ``[-1, 1]``), relative for ``q`` (which
#: spans ``1e-2 … 1e6``, where an absolute 1e-9 would be below one ulp).
TRACE_TOLERANCE = 1e-9

Backend = Literal["engine", "casadi"]


class TraceMismatchError(GflqrError, RuntimeError):
    """The compiled law's reported bids/Q/torques disagree with their numpy recomputation."""


@dataclass(frozen=True)
class Trace:
    """One simulated case, step by step (``N`` control steps).

    Attributes
    ----------
    result : RolloutResult
        The run (status, ``Ts``, IAC, ``J``), trajectory included.
    xstar : numpy.ndarray, shape (2n,)
        Target state (rad, rad/s).
    t : numpy.ndarray, shape (N,)
        Time at which each control was computed, ``k·dt`` (s); it is held over
        ``[t, t + dt)``.
    states : numpy.ndarray, shape (N, 2n)
        State at which each control was computed (rad, rad/s).
    inputs : numpy.ndarray, shape (N, 2n)
        Bid-system inputs as the tree sees them, clipped to ``[-1, 1]``:
        ``e1/E, ė1/V, …, en/E, ėn/V`` with ``e = x* − x``, ``ė = −θ̇``.
    bids : numpy.ndarray, shape (N, n)
    q : numpy.ndarray, shape (N, 2n)
        Bids and Q diagonal the compiled law used (its ``aux`` output).
    u, tau : numpy.ndarray, shape (N, n)
        Unsaturated and applied torque (N m).
    rules : dict of str to list of RuleFiring
        Per system (``bid1`` … ``bid{n}``, ``q1`` … ``q{2n}``), the strongest-firing
        rule at each step.
    """

    result: RolloutResult
    xstar: FloatArray
    t: FloatArray
    states: FloatArray
    inputs: FloatArray
    bids: FloatArray
    q: FloatArray
    u: FloatArray
    tau: FloatArray
    rules: dict[str, list[RuleFiring]]

    @property
    def steps(self) -> int:
        """Number of control steps (rows of the CSV)."""
        return int(self.t.size)


def _errors(states: FloatArray, xstar: FloatArray, n: int) -> tuple[FloatArray, FloatArray]:
    """``e = x* − x`` and ``ė = ẋ* − ẋ`` exactly as controller.gflqr_steps forms them."""
    return xstar[:n] - states[:, :n], xstar[n:] - states[:, n:]


def check_trace(
    shape: TreeShape,
    params: TreeParams,
    states: ArrayLike,
    xstar: ArrayLike,
    aux: ArrayLike,
    tau: ArrayLike,
    tau_max: ArrayLike,
    saturate: bool = True,
    tol: float = TRACE_TOLERANCE,
) -> None:
    """Recompute bids, Q and saturation in numpy and compare with the compiled law.

    Parameters
    ----------
    shape, params : TreeShape, TreeParams
        The controller's tree.
    states : array_like, shape (N, 2n)
        State at which each of the ``N`` controls was computed.
    xstar : array_like, shape (2n,)
        Target state.
    aux : array_like, shape (N, 2n + n_q)
        The GF-LQR step's ``aux`` rows ``[bid_1..n, q_1..n_q, u_1..n]``.
    tau : array_like, shape (N, n)
        Applied torque.
    tau_max : array_like, shape (n,)
        Torque limits.
    saturate : bool
        Whether the plant clips torques (``[plant] saturate``).
    tol : float
        Absolute tolerance on bids, relative on ``q`` and torques.

    Raises
    ------
    TraceMismatchError
        Naming the quantity, the step and both values.
    """
    x = np.atleast_2d(np.asarray(states, dtype=np.float64))
    xs = np.asarray(xstar, dtype=np.float64)
    a = np.atleast_2d(np.asarray(aux, dtype=np.float64))
    tq = np.atleast_2d(np.asarray(tau, dtype=np.float64))
    n = shape.n_joints
    nq = shape.n_q
    if a.shape != (x.shape[0], n + nq + n):
        raise TraceMismatchError(
            f"aux has shape {a.shape}; expected ({x.shape[0]}, {n + nq + n}) = "
            "[bids, q, u] per step of a GF-LQR law"
        )
    if x.shape[0] == 0:
        return
    e, edot = _errors(x, xs, n)
    bids, _s, q = tree_outputs_numpy(shape, params, e, edot)
    u = a[:, n + nq :]

    def _fail(what: str, diff: FloatArray, got: FloatArray, ref: FloatArray) -> None:
        k, j = (int(v) for v in np.unravel_index(int(np.argmax(diff)), diff.shape))
        raise TraceMismatchError(
            f"{what}{j + 1} at step {k}: compiled law reports {got[k, j]!r}, numpy "
            f"recomputation gives {ref[k, j]!r} (difference {diff[k, j]:.3g} > {tol:g})"
        )

    d_bid = np.abs(a[:, :n] - bids)
    if not np.all(d_bid <= tol):
        _fail("bid", d_bid, a[:, :n], bids)
    # q is compared relatively: exp(ln10·x) in C against 10**x in numpy differ by
    # ulps of q, and q reaches 1e6.
    d_q = np.abs(a[:, n : n + nq] - q) / np.maximum(1.0, np.abs(q))
    if not np.all(d_q <= tol):
        _fail("q", d_q, a[:, n : n + nq], q)
    lim = np.asarray(tau_max, dtype=np.float64)
    applied = np.clip(u, -lim, lim) if saturate else u
    d_tau = np.abs(tq - applied) / np.maximum(1.0, np.abs(applied))
    if not np.all(d_tau <= tol):
        _fail("tau", d_tau, tq, applied)


def _simulate(
    system: System,
    ctrl: TrainedController,
    x0: FloatArray,
    xstar: FloatArray,
    plant: FloatArray,
    backend: Backend,
    engine: Any,
) -> RolloutResult:
    # Imported here so that explain_text (and the CLI's `explain` without --trace)
    # does not build step Functions or need a C compiler.
    from ..loop import ClosedLoop

    loop = ClosedLoop.gflqr(system, ctrl.shape)
    if backend == "engine":
        eng = engine if engine is not None else loop.engine(threads=1)
        batch = eng.run(x0[None, :], xstar[None, :], ctrl.vector[None, :], plant[None, :], n_traj=1)
        return batch.run(0)
    if backend == "casadi":
        return loop.simulate(x0, xstar, ctrl.vector, plant)
    raise ValueError(f"backend must be 'engine' or 'casadi', got {backend!r}")


def _angles(values: ArrayLike, what: str, n: int) -> FloatArray:
    arr = np.asarray(values, dtype=np.float64).ravel()
    if arr.shape != (n,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"{what} must be {n} finite angles in degrees, got {np.asarray(values)}")
    return arr


def compute_trace(
    system: System,
    ctrl: TrainedController,
    start_deg: ArrayLike,
    target_deg: ArrayLike,
    *,
    backend: Backend = "engine",
    plant: ArrayLike | None = None,
    engine: Any = None,
) -> Trace:
    """Simulate one case with the GF-LQR law and explain every step.

    Parameters
    ----------
    system : System
        The arm and settings to run with; must be the controller's own
        (checked with :func:`gflqr_cas.artifacts.check_compatible`).
    ctrl : TrainedController
        The controller.
    start_deg, target_deg : array_like, shape (n,)
        Initial and target joint angles in degrees (both at rest).
    backend : {'engine', 'casadi'}
        ``'engine'``: the compiled engine (what training and the robustness study
        run); ``'casadi'``: the CasADi reference loop :meth:`gflqr_cas.loop.ClosedLoop.simulate`
        (no C compiler needed; equal to the engine to 1e-9, see tests/test_engine.py).
    plant : array_like, shape (2n,), optional
        Plant scale factors (default nominal).
    engine : gflqr_cas.engine.Engine, optional
        A compiled GF-LQR engine for ``ctrl.shape`` to reuse (``backend='engine'``).

    Returns
    -------
    Trace

    Raises
    ------
    ArtifactError
        If the controller was trained for another model or settings.
    TraceMismatchError
        If the compiled law's bids, Q or torques disagree with the numpy
        recomputation (see :func:`check_trace`).
    """
    check_compatible(ctrl, system)
    n = system.n
    x0 = np.r_[np.radians(_angles(start_deg, "start", n)), np.zeros(n)]
    xstar = np.r_[np.radians(_angles(target_deg, "target", n)), np.zeros(n)]
    pp = system.dyn.nominal_params if plant is None else np.asarray(plant, dtype=np.float64)
    result = _simulate(system, ctrl, x0, xstar, pp, backend, engine)
    if result.states is None or result.torques is None:
        raise RuntimeError("the simulation did not keep its trajectory")
    steps = result.steps
    states = np.asarray(result.states[:steps], dtype=np.float64)
    tau = np.asarray(result.torques[:steps], dtype=np.float64).reshape(steps, n)
    n_aux = 2 * n + ctrl.shape.n_q  # [bids, q, u]
    aux = np.asarray(result.extras.get("aux", np.zeros((0, n_aux))), dtype=np.float64)
    aux = aux.reshape(steps, -1) if steps else np.zeros((0, n_aux))
    check_trace(
        ctrl.shape,
        ctrl.params,
        states,
        xstar,
        aux,
        tau,
        system.tau_max,
        saturate=system.cfg.plant.saturate,
    )
    e, edot = _errors(states, xstar, n)
    sh = ctrl.shape
    inputs = np.empty((steps, 2 * n))
    inputs[:, 0::2] = np.clip(e / sh.error_scale, -1.0, 1.0)
    inputs[:, 1::2] = np.clip(edot / sh.rate_scale, -1.0, 1.0)
    rules: dict[str, list[RuleFiring]] = {}
    for k in range(steps):
        for name, fired in strongest_rules(sh, ctrl.params, e[k], edot[k], k=1).items():
            rules.setdefault(name, []).append(fired[0])
    nq = sh.n_q
    return Trace(
        result=result,
        xstar=xstar,
        t=np.arange(steps, dtype=np.float64) * system.cfg.sim.dt,
        states=states,
        inputs=inputs,
        bids=aux[:, :n].copy(),
        q=aux[:, n : n + nq].copy(),
        u=aux[:, n + nq :].copy(),
        tau=tau,
        rules=rules,
    )


def trace_columns(shape: TreeShape) -> list[str]:
    """Column names of a trace CSV, units in the names.

    Parameters
    ----------
    shape : TreeShape
        The tree (it fixes the number of joints and Q systems).

    Returns
    -------
    list of str
        ``step, t_s, theta1_deg, …, dtheta1_deg_per_s, …, e1_over_E, edot1_over_V, …,
        bid1 … bid{n}, q1 … q{2n}``, then per system ``<sys>_rule``,
        ``<sys>_rule_strength``, ``<sys>_rule_text``, then ``u1_Nm … u{n}_Nm,
        tau1_Nm … tau{n}_Nm`` (``n`` joints).
    """
    n = shape.n_joints
    cols = ["step", "t_s"]
    cols += [f"theta{i + 1}_deg" for i in range(n)]
    cols += [f"dtheta{i + 1}_deg_per_s" for i in range(n)]
    for i in range(n):
        cols += [f"e{i + 1}_over_E", f"edot{i + 1}_over_V"]
    cols += [f"bid{i + 1}" for i in range(n)]
    cols += [f"q{j + 1}" for j in range(shape.n_q)]
    for name in [f"bid{i + 1}" for i in range(n)] + [f"q{j + 1}" for j in range(shape.n_q)]:
        cols += [f"{name}_rule", f"{name}_rule_strength", f"{name}_rule_text"]
    cols += [f"u{i + 1}_Nm" for i in range(n)]
    cols += [f"tau{i + 1}_Nm" for i in range(n)]
    return cols


def _r(v: float) -> str:
    # repr keeps every bit, so a reader recomputing from the CSV sees the same numbers.
    return repr(float(v) + 0.0)


def write_trace(tr: Trace, shape: TreeShape, path: str | Path) -> Path:
    """Write a trace as CSV (UTF-8, one header row, one row per control step).

    Parameters
    ----------
    tr : Trace
        From :func:`compute_trace`.
    shape : TreeShape
        The controller's tree shape (column layout).
    path : str or pathlib.Path
        Output file; parent directories are created.

    Returns
    -------
    pathlib.Path
        ``path``. Angles are in degrees and rates in deg/s (as the column names
        say); inputs are dimensionless; torques in N m; full float precision.
    """
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    names = [f"bid{i + 1}" for i in range(shape.n_joints)] + [f"q{j + 1}" for j in range(shape.n_q)]
    deg = np.degrees(tr.states)
    from ..files import atomic_writer

    with atomic_writer(out, "w") as fh:
        w = csv.writer(fh)
        w.writerow(trace_columns(shape))
        for k in range(tr.steps):
            row: list[str] = [str(k), _r(tr.t[k])]
            row += [_r(v) for v in deg[k]]
            row += [_r(v) for v in tr.inputs[k]]
            row += [_r(v) for v in tr.bids[k]]
            row += [_r(v) for v in tr.q[k]]
            for name in names:
                fired = tr.rules[name][k]
                row += [str(fired.rule), _r(fired.strength), fired.text]
            row += [_r(v) for v in tr.u[k]]
            row += [_r(v) for v in tr.tau[k]]
            w.writerow(row)
    return out


def trace(
    system: System,
    ctrl: TrainedController,
    start_deg: ArrayLike,
    target_deg: ArrayLike,
    path: str | Path,
    *,
    backend: Backend = "engine",
    plant: ArrayLike | None = None,
    engine: Any = None,
) -> Path:
    """Simulate one case with the GF-LQR law and write its per-step CSV trace.

    Parameters
    ----------
    system : System
        The controller's arm and settings.
    ctrl : TrainedController
        The controller.
    start_deg, target_deg : array_like, shape (n,)
        Initial and target joint angles in degrees (both at rest).
    path : str or pathlib.Path
        Output CSV; columns are given by :func:`trace_columns`.
    backend, plant, engine
        See :func:`compute_trace`.

    Returns
    -------
    pathlib.Path
        ``path``.

    Raises
    ------
    ArtifactError
        If the controller belongs to another model or settings.
    TraceMismatchError
        If the compiled law's outputs disagree with their numpy recomputation.
    """
    tr = compute_trace(
        system, ctrl, start_deg, target_deg, backend=backend, plant=plant, engine=engine
    )
    return write_trace(tr, ctrl.shape, path)
