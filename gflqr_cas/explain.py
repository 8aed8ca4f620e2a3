"""Explanations of a trained GF-LQR controller: its rule base as text, and per-step traces.

Two views, both meant to be audited by a person:

* :func:`explain_text` — what the controller *is*: the model and settings it was
  trained for, a summary of its training metadata, then every fuzzy system's rule
  base as a table with linguistic labels and consequent values
  (:func:`gflqr_cas.fuzzy.format_tree`).
* :func:`trace` — what the controller *did* in one case: a CSV with one row per
  control step (state, the bid systems' normalised inputs, bids, Q weights, the
  strongest rule of each system, unsaturated and applied torque).

A trace is simulated by the same step Functions the training used (by default the
compiled engine, else the CasADi reference loop, which the engine tests hold equal to
it), and before anything is written the bids and Q weights the compiled law reported
are recomputed in numpy from the trajectory (:func:`check_trace`): a trace never
shows numbers the controller did not use.
"""

from __future__ import annotations

import csv
import hashlib
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, cast

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .artifacts import TrainedController, check_compatible
from .dynamics import System
from .errors import GflqrError
from .fuzzy import (
    RuleFiring,
    TreeParams,
    TreeShape,
    format_tree,
    strongest_rules,
    tree_outputs_numpy,
)
from .rollout import RolloutResult

__all__ = [
    "TRACE_TOLERANCE",
    "Trace",
    "TraceMismatchError",
    "check_trace",
    "compute_trace",
    "explain_text",
    "trace",
    "trace_columns",
    "write_trace",
]

FloatArray = NDArray[np.float64]

#: Largest accepted difference between the compiled law's ``aux`` output and the
#: numpy recomputation: absolute for bids (in ``[-1, 1]``), relative for ``q`` (which
#: spans ``1e-2 … 1e6``, where an absolute 1e-9 would be below one ulp).
TRACE_TOLERANCE = 1e-9

Backend = Literal["engine", "casadi"]


class TraceMismatchError(GflqrError, RuntimeError):
    """The compiled law's reported bids/Q/torques disagree with their numpy recomputation."""


# ---------------------------------------------------------------------------
# Text
# ---------------------------------------------------------------------------


def _fmt(value: Any) -> str:
    """One scalar as text, deterministic across runs and platforms."""
    if isinstance(value, (bool, np.bool_)):
        return str(bool(value))
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    if isinstance(value, (float, np.floating)):
        v = float(value)
        # +0.0 turns -0.0 into 0.0, as fuzzy.format_tree does.
        return f"{v + 0.0:.6g}" if math.isfinite(v) else str(v)
    if value is None:
        return "none"
    return str(value)


def _is_scalar(value: Any) -> bool:
    return value is None or isinstance(value, (bool, int, float, str, np.generic))


def _summarise(value: Any) -> str:
    """A short one-line rendering of a metadata value (lists are summarised, not dumped)."""
    if _is_scalar(value):
        return _fmt(value)
    if isinstance(value, Sequence) and not isinstance(value, str):
        items = list(value)
        if all(_is_scalar(v) for v in items) and len(items) <= 6:
            return "[" + ", ".join(_fmt(v) for v in items) + "]"
        numeric = [
            float(v)
            for v in items
            if isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool)
        ]
        if items and len(numeric) == len(items):
            # A long numeric list (a score history, say): its extent and end points
            # tell the story; the full list stays in the JSON file.
            return (
                f"{len(items)} values, first {_fmt(numeric[0])}, last {_fmt(numeric[-1])}, "
                f"min {_fmt(min(numeric))}, max {_fmt(max(numeric))}"
            )
        return f"{len(items)} items"
    if isinstance(value, Mapping):
        return f"{len(value)} entries"
    return type(value).__name__


def _metadata_lines(data: Mapping[str, Any], prefix: str = "", depth: int = 0) -> list[str]:
    lines: list[str] = []
    for key in sorted(data, key=str):
        value = data[key]
        name = f"{prefix}{key}"
        # Nested tables (e.g. GA settings) are flattened to dotted keys two levels deep;
        # deeper structure is only counted so the header stays a summary.
        if isinstance(value, Mapping) and value and depth < 2:
            lines += _metadata_lines(value, prefix=f"{name}.", depth=depth + 1)
        else:
            lines.append(f"  {name} = {_summarise(value)}")
    return lines


def _settings_line(section: str, values: Mapping[str, Any]) -> str:
    return f"  [{section}] " + " ".join(f"{k}={_summarise(v)}" for k, v in values.items())


def explain_text(ctrl: TrainedController) -> str:
    """Human-auditable description of a trained controller.

    Parameters
    ----------
    ctrl : TrainedController
        A controller, e.g. from :func:`gflqr_cas.artifacts.load_controller`.

    Returns
    -------
    str
        A header (model, settings, chromosome digest, training metadata), then
        :func:`gflqr_cas.fuzzy.format_tree`: each system's rule grid with
        linguistic labels, its ``IF … THEN …`` rules and the Q bounds. The text is
        deterministic: the same controller always gives the same bytes.
    """
    m = ctrl.model
    genes = np.asarray(ctrl.genes, dtype=np.int64)
    # A digest of the chromosome lets two printouts be compared at a glance.
    digest = hashlib.sha256(genes.astype("<i8").tobytes()).hexdigest()[:16]
    lines = ["GF-LQR controller", "", "Model"]
    lines.append(f"  source = {_fmt(m.get('source'))}")
    lines.append(f"  urdf_sha256 = {_fmt(m.get('urdf_sha256'))}")
    lines.append(f"  joints = {_summarise(m.get('joint_names', []))}")
    lines.append(f"  tau_max = {_summarise(m.get('tau_max', []))} N m")
    lines.append(f"  gravity = {_summarise(m.get('gravity', []))} m/s^2")
    lines.append("")
    lines.append("Settings (SI units: s, rad, N m; none = the default: paper arm, URDF efforts)")
    cfg = ctrl.config.to_dict()
    for section in ("plant", "sim", "lqr"):
        lines.append(_settings_line(section, cfg[section]))
    lines.append("")
    # The conventions a reader needs to turn the rule tables into torques.
    sh = ctrl.shape
    n = sh.n_joints
    lines.append("Control law (every step)")
    lines.append(
        "  errors: e_i = θ*_i - θ_i [rad], ė_i = -θ̇_i [rad/s]; bid inputs "
        f"e_i/E, ė_i/V with E = {_fmt(sh.error_scale)} rad, V = {_fmt(sh.rate_scale)} rad/s, "
        "clipped to [-1, 1]"
    )
    states = [f"θ{i + 1}" for i in range(n)] + [f"θ̇{i + 1}" for i in range(n)]
    lines.append(
        f"  Q = diag(q1..q{sh.n_q}) on the state [{', '.join(states)}]; "
        f"R = {_fmt(ctrl.config.lqr.r)} I; CARE re-solved with this step's Q, linearised at the "
        f"{ctrl.config.lqr.linearize}"
    )
    lines.append("  tau = sat(-K (x - x*)), K = R^-1 B^T P, |tau_i| <= tau_max_i")
    lines.append("")
    lines.append(f"Chromosome: {genes.size} genes, sha256 {digest}")
    lines.append("")
    lines.append("Training")
    meta = _metadata_lines(ctrl.training)
    lines += meta if meta else ["  (no training metadata)"]
    lines.append("")
    return "\n".join(lines) + "\n" + format_tree(ctrl.shape, ctrl.params)


# ---------------------------------------------------------------------------
# Trace
# ---------------------------------------------------------------------------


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
    from .controller import gflqr_steps
    from .rollout import simulate

    if backend == "engine":
        from .engine import Engine

        eng = engine
        if eng is None:
            eng = Engine(gflqr_steps(system, ctrl.shape), system.cfg.sim, system.tau_max, threads=1)
        batch = eng.run(x0[None, :], xstar[None, :], ctrl.vector[None, :], plant[None, :], n_traj=1)
        return batch.run(0)
    if backend == "casadi":
        steps = gflqr_steps(system, ctrl.shape)
        # cast: rollout.Steps declares settable attributes, StepFunctions is frozen;
        # simulate only reads them.
        return simulate(
            cast(Any, steps), x0, xstar, ctrl.vector, plant, system.cfg.sim, system.tau_max
        )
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
        run); ``'casadi'``: the CasADi reference loop :func:`gflqr_cas.rollout.simulate`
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
    with out.open("w", newline="", encoding="utf-8") as fh:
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
