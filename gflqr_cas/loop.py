"""The closed loop, stated once: a law's step Functions with the settings of a run.

A :class:`ClosedLoop` is everything one run depends on besides its case and
parameters: the law (its CasADi Functions, built once and cached per system, law and
tree shape), the simulation settings (:class:`~gflqr_cas.config.SimConfig`), the
torque limits and the names of the law's outputs. It owns the definition of a run
(docs/conventions.md §2, §9):

- the **step**: at sample ``t_k = k dt`` the law computes ``τ_k`` from ``x_k`` (warm
  started from its memory; a failed warm step is redone cold, :meth:`ClosedLoop.control`)
  and RK4 advances the plant over ``[t_k, t_k+1)`` with the *applied* torque, which is
  ``τ_k`` or, with ``delay_steps = d``, ``τ_{k-d}`` (:class:`DelayLine`);
- the **stop rule** (:class:`Settler`): non-finite state, settled, or out of time;
- the **cost** (:func:`finish`): ``Ts``, ``IAC``, ``J``, the torque variance and the
  smoothed ``J`` optimisers rank by.

:meth:`ClosedLoop.simulate` is the readable Python reference loop;
:meth:`ClosedLoop.engine` the compiled batch engine (:mod:`gflqr_cas.engine`), whose C
loop (``csrc/rollout.c``) restates the same rule and is pinned to this one by
``tests/test_loop.py``.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field, replace
from enum import IntEnum
from typing import TYPE_CHECKING, Any

import casadi as ca
import numpy as np

from .config import SimConfig, validate_sim
from .controller import StepFunctions, gflqr_steps, static_gain_steps, static_q_steps
from .errors import ConfigError

if TYPE_CHECKING:
    from .dynamics import System
    from .engine import Engine
    from .fuzzy import TreeShape


class Status(IntEnum):
    """How a run ended (the compiled engine writes the same codes)."""

    SETTLED = 0
    TIMEOUT = 1
    NONFINITE = 2
    CARE_FAILED = 3


@dataclass
class RolloutResult:
    """Outcome of one closed-loop run.

    ``steps`` are the steps run (the trajectory has ``steps + 1`` samples), ``ts`` the
    settling time (``t_max`` for a failure), ``iac`` the integral of absolute applied
    torque per joint and ``tau_var`` its variance, both over the steps before ``Ts``
    (every step run for a failure), ``cost`` the case cost ``J`` of docs/conventions.md
    §2 and ``cost_smooth`` ``J`` with the interpolated settling time.
    """

    status: Status
    steps: int
    ts: float
    iac: np.ndarray
    cost: float
    tau_var: np.ndarray
    states: np.ndarray | None = None
    torques: np.ndarray | None = None
    extras: dict[str, np.ndarray] = field(default_factory=dict)
    cost_smooth: float | None = None
    cold_solves: int | None = None

    @property
    def success(self) -> bool:
        """True when the run settled within the horizon."""
        return self.status == Status.SETTLED

    def summary(self) -> dict[str, float | int | bool]:
        """Flat scalar summary (CLI and JSON output)."""
        out: dict[str, float | int | bool] = {
            "success": self.success,
            "status": self.status.name.lower(),  # type: ignore[dict-item]
            "steps": self.steps,
            "Ts": self.ts,
        }
        for i, v in enumerate(self.iac):
            out[f"IAC{i + 1}"] = float(v)
        out["J"] = self.cost
        return out


@dataclass
class BatchResult:
    """Results of a batch, one row per run (arrays of length ``n_runs``)."""

    status: np.ndarray
    steps: np.ndarray
    ts: np.ndarray
    cost: np.ndarray
    iac: np.ndarray  # (n_runs, nu)
    tau_var: np.ndarray  # (n_runs, nu)
    cold_solves: np.ndarray  # (n_runs,) steps that used the cold law (step 0 and fallbacks)
    # J with the settling time interpolated where the error crossed the tolerance (not
    # quantised by dt): what optimisers rank by; ``cost`` is the paper's J.
    cost_smooth: np.ndarray
    states: np.ndarray | None = None  # (n_traj, max_run + 1, nx), NaN after the stop
    torques: np.ndarray | None = None  # (n_traj, max_run, nu) applied torques
    aux: np.ndarray | None = None  # (n_traj, max_run, naux)

    @property
    def success(self) -> np.ndarray:
        """Boolean mask of settled runs."""
        return self.status == Status.SETTLED

    def run(self, i: int) -> RolloutResult:
        """Run ``i`` as a :class:`RolloutResult` (trajectory included if it was kept)."""
        n = int(self.steps[i])
        keep = self.states is not None and i < self.states.shape[0]
        return RolloutResult(
            status=Status(int(self.status[i])),
            steps=n,
            ts=float(self.ts[i]),
            iac=self.iac[i].copy(),
            cost=float(self.cost[i]),
            tau_var=self.tau_var[i].copy(),
            states=self.states[i, : n + 1].copy() if keep and self.states is not None else None,
            torques=self.torques[i, :n].copy() if keep and self.torques is not None else None,
            extras={"aux": self.aux[i, :n].copy()} if keep and self.aux is not None else {},
            cost_smooth=float(self.cost_smooth[i]),
            cold_solves=int(self.cold_solves[i]),
        )


class Settler:
    """The stop rule of a run, fed the sampled state before each step.

    With a window of ``H = sim.hold_steps`` samples (0 under ``settling = "first"``):
    a sample with ``max|x − x*| ≤ tol`` opens a window (or continues the open one), a
    sample outside the band closes it; the run has settled when a window's entry
    sample is followed by ``H`` more samples in the band, and ``Ts`` is the entry's
    time. Only an entry at a sample the paper's rule could settle at (``k ≤
    max_steps``) counts, so a run continues past ``max_steps`` only while such a
    window is open: at most ``max_steps + H`` steps. With ``H = 0`` this is the
    paper's rule, the first sample in the band.

    Parameters
    ----------
    xstar : ndarray
        The target state.
    sim : SimConfig
        ``tol``, ``max_steps`` and the window.
    """

    def __init__(self, xstar: np.ndarray, sim: SimConfig) -> None:
        self.xstar = np.asarray(xstar, dtype=float)
        self.tol = sim.tol
        self.dt = sim.dt
        self.t_max = sim.t_max
        self.max_steps = sim.max_steps
        self.hold = sim.hold_steps
        self.k = -1  # index of the last sample observed
        self.entry = -1  # entry sample of the open window, -1 when none is open
        self._err_last = 0.0
        self._err_before = 0.0  # error at the sample before the entry
        self._err_entry = 0.0

    def observe(self, x: np.ndarray) -> Status | None:
        """Judge the sample ``x_k``: a final :class:`Status`, or ``None`` to take step ``k``."""
        self.k += 1
        x = np.asarray(x, dtype=float)
        if not np.all(np.isfinite(x)):
            return Status.NONFINITE
        err = float(np.max(np.abs(x - self.xstar)))
        if err <= self.tol:
            if self.entry < 0:
                self.entry = self.k
                self._err_before, self._err_entry = self._err_last, err
            if self.k - self.entry >= self.hold:
                return Status.SETTLED
        else:
            self.entry = -1
        self._err_last = err
        if self.entry < 0 and self.k >= self.max_steps:
            return Status.TIMEOUT
        return None

    @property
    def steps(self) -> int:
        """Steps run before the last observed sample."""
        return self.k

    def cost_steps(self, status: Status) -> int:
        """Steps whose torque the cost counts: those before ``Ts``, or all for a failure."""
        return self.entry if status == Status.SETTLED else self.k

    def ts(self, status: Status) -> float:
        """The settling time ``entry · dt``, or ``t_max`` for a failure."""
        return self.entry * self.dt if status == Status.SETTLED else self.t_max

    def ts_smooth(self, status: Status) -> float:
        """``Ts`` interpolated between the entry sample and the one before, where the
        error crossed ``tol`` (``Ts`` itself when there is no crossing to interpolate)."""
        ts = self.ts(status)
        eb, ee = self._err_before, self._err_entry
        if status == Status.SETTLED and self.entry > 0 and eb > ee:
            return ((self.entry - 1) + (eb - self.tol) / (eb - ee)) * self.dt
        return ts


@dataclass(frozen=True)
class Outcome:
    """The scalars of a finished run (see :func:`finish`)."""

    ts: float
    iac: np.ndarray
    cost: float
    tau_var: np.ndarray
    cost_smooth: float


def finish(
    status: Status, settler: Settler, torques: np.ndarray, tau_max: np.ndarray
) -> Outcome:
    """``Ts``, ``IAC``, ``J``, torque variance and smoothed ``J`` of a run.

    Over the applied torques of the steps :meth:`Settler.cost_steps` counts:
    ``IAC_i = dt Σ|τ_i|``, ``J = Ts + Σ IAC_i / τ_i,max`` (paper eq. 15) and the
    variance ``E[τ²] − E[τ]²`` (0 when that rounds below 0). The sums run in step
    order and ``J`` adds joint by joint, as the C loop does, so both give the same bits.
    """
    tau_max = np.asarray(tau_max, dtype=float)
    nu = len(tau_max)
    n = settler.cost_steps(status)
    s0, s1, s2 = np.zeros(nu), np.zeros(nu), np.zeros(nu)
    for tau in np.asarray(torques, dtype=float).reshape(-1, nu)[:n]:
        s0 += np.abs(tau)
        s1 += tau
        s2 += tau * tau
    ts = settler.ts(status)
    iac = s0 * settler.dt
    cost = ts
    for i in range(nu):
        cost += float(iac[i]) / float(tau_max[i])
    if n:
        mean = s1 / n
        var = s2 / n - mean * mean
        var = np.where(var > 0.0, var, 0.0)
    else:
        var = np.zeros(nu)
    return Outcome(ts, iac, cost, var, cost - ts + settler.ts_smooth(status))


class DelayLine:
    """The torques in flight: ``push(τ_k)`` returns the torque applied over ``[t_k, t_k+1)``.

    With ``delay = d`` that is ``τ_{k-d}``, and ``initial`` over the first ``d``
    intervals; with ``d = 0`` the torque just computed.
    """

    def __init__(self, delay: int, initial: np.ndarray) -> None:
        self.delay = delay
        self._ring = [np.asarray(initial, dtype=float).copy() for _ in range(delay)]
        self._k = 0

    def push(self, tau: np.ndarray) -> np.ndarray:
        """Queue ``tau`` and return the torque to apply now."""
        tau = np.asarray(tau, dtype=float).ravel()
        if self.delay == 0:
            return tau
        slot = self._k % self.delay
        applied, self._ring[slot] = self._ring[slot], tau.copy()
        self._k += 1
        return applied


@dataclass(frozen=True)
class RunSettings:
    """What the C loop reads, filled from one :class:`ClosedLoop` (hashable: a cache key)."""

    sim: SimConfig
    tau_max: tuple[float, ...]
    initial_torque: tuple[float, ...]

    @property
    def max_run(self) -> int:
        """Most steps a run can take (``max_steps`` plus a confirming window)."""
        return self.sim.max_steps + self.sim.hold_steps


def _law_only(f: ca.Function) -> ca.Function:
    """A fused step ``-> (x_next, tau, mem_next, ok, aux)`` without its ``x_next``."""
    ins = f.sx_in()
    _xn, *outs = f.call(ins)
    return ca.Function(
        f.name() + "_law", ins, outs, f.name_in(), ["tau", "mem_next", "ok", "aux"]
    )


@dataclass(frozen=True)
class _Law:
    """A law's Functions for one system, shared by its loops of any settings."""

    steps: StepFunctions
    first: ca.Function  # (x, xstar, ctrl, plant, mem) -> (tau, mem_next, ok, aux), cold
    rest: ca.Function  # the same, warm-started
    plant: ca.Function  # (x, tau, plant) -> x_next: System.rk4
    generated: dict[str, str] = field(default_factory=dict, compare=False)


_LOCK = threading.RLock()


def _per_system(system: System, table: str) -> dict[tuple[Any, ...], Any]:
    """A cache kept on ``system`` itself, so it lives and dies with the system.

    (A module-level table keyed by the system would keep every system alive.) The
    frozen dataclass refuses attribute assignment, not its instance dictionary; its
    equality and repr read the fields only.
    """
    cache: dict[tuple[Any, ...], Any] = system.__dict__.setdefault(table, {})
    return cache


def _law(system: System, kind: str, shape: TreeShape | None) -> _Law:
    with _LOCK:
        cache = _per_system(system, "_gflqr_laws")
        key = (kind, shape)
        if key not in cache:
            if kind == "gflqr":
                steps = gflqr_steps(system, shape)
            elif kind == "static_q":
                steps = static_q_steps(system)
            else:
                steps = static_gain_steps(system)
            cache[key] = _law_of(system, steps)
        return cache[key]


def _law_of(system: System, steps: StepFunctions) -> _Law:
    return _Law(
        steps,
        steps.law_first or _law_only(steps.first),
        steps.law_rest or _law_only(steps.rest),
        system.rk4,
    )


class ClosedLoop:
    """One law under one set of run settings; build with the ``gflqr``/``static_*`` constructors.

    Attributes
    ----------
    system : System
        The arm (its ``rk4`` is the plant step, built with ``sim.dt``).
    name : str
        The law's name (``'gflqr'``, ``'lqr-q'``, ``'lqr'``).
    sim : SimConfig
        The run settings.
    tau_max : ndarray
        Torque limits (the cost's normalisation).
    aux_names : tuple of str
        Names of the law's ``aux`` outputs.
    """

    def __init__(
        self,
        system: System,
        kind: str,
        shape: TreeShape | None,
        sim: SimConfig,
        law: _Law | None = None,
    ) -> None:
        validate_sim(sim)
        if sim.dt != system.cfg.sim.dt:
            raise ConfigError(
                f"[sim] dt = {sim.dt} differs from the system's {system.cfg.sim.dt}, which "
                "its RK4 step was built with; build the system with this dt"
            )
        n = system.n
        if len(sim.initial_torque) not in (0, n):
            raise ConfigError(
                f"[sim] initial_torque needs {n} values (one per joint), got "
                f"{len(sim.initial_torque)}"
            )
        self.system = system
        self.kind, self.shape = kind, shape
        self._law = law = law or _law(system, kind, shape)
        self.sim = sim
        self.name = law.steps.name
        self.tau_max = np.asarray(system.tau_max, dtype=float)
        self.aux_names = law.steps.aux_names
        self.n_ctrl, self.n_mem = law.steps.n_ctrl, law.steps.n_mem
        self.nx, self.nu = 2 * n, n
        tau0 = sim.initial_torque or (0.0,) * n
        self.settings = RunSettings(
            sim, tuple(float(v) for v in self.tau_max), tuple(float(v) for v in tau0)
        )
        self._engines: dict[int | None, Engine] = {}
        self._lock = threading.Lock()

    # ----------------------------------------------------------------- constructors

    @classmethod
    def _cached(
        cls, system: System, kind: str, shape: TreeShape | None, sim: SimConfig | None
    ) -> ClosedLoop:
        sim = sim or system.cfg.sim
        with _LOCK:
            cache = _per_system(system, "_gflqr_loops")
            key = (kind, shape, sim)
            if key not in cache:
                cache[key] = cls(system, kind, shape, sim)
            return cache[key]

    @classmethod
    def gflqr(
        cls, system: System, shape: TreeShape | None = None, sim: SimConfig | None = None
    ) -> ClosedLoop:
        """GF-LQR with a tree of ``shape`` (default :class:`TreeShape`); ``ctrl`` = tree vector."""
        from .fuzzy import TreeShape

        return cls._cached(system, "gflqr", shape or TreeShape(), sim)

    @classmethod
    def static_q(cls, system: System, sim: SimConfig | None = None) -> ClosedLoop:
        """Static LQR from its weights: ``ctrl = q``, the diagonal of Q."""
        return cls._cached(system, "static_q", None, sim)

    @classmethod
    def static_gain(cls, system: System, sim: SimConfig | None = None) -> ClosedLoop:
        """Static LQR with a fixed gain: ``ctrl = vec(K)`` (column-major)."""
        return cls._cached(system, "static_gain", None, sim)

    @classmethod
    def from_steps(
        cls, system: System, steps: StepFunctions, sim: SimConfig | None = None
    ) -> ClosedLoop:
        """A loop around step Functions built elsewhere (not cached: the caller keeps it)."""
        return cls(system, "steps", None, sim or system.cfg.sim, _law_of(system, steps))

    def with_sim(self, **changes: Any) -> ClosedLoop:
        """The same law under other run settings (``dt`` excepted), e.g. ``delay_steps=1``."""
        sim = replace(self.sim, **changes)
        if self.kind == "steps":
            return ClosedLoop(self.system, self.kind, None, sim, self._law)
        return self._cached(self.system, self.kind, self.shape, sim)

    # ----------------------------------------------------------------- the step

    @property
    def steps(self) -> StepFunctions:
        """The law's fused step Functions (law and RK4: what the FMU export reads)."""
        return self._law.steps

    @property
    def functions(self) -> tuple[ca.Function, ca.Function, ca.Function]:
        """``(law_first, law_rest, plant)``: what the engine generates as C."""
        return self._law.first, self._law.rest, self._law.plant

    def c_source(self) -> str:
        """The engine's C source (generated once per law: loops of other settings share it)."""
        from .engine import generate_source

        with _LOCK:
            if "source" not in self._law.generated:
                self._law.generated["source"] = generate_source(self)
            return self._law.generated["source"]

    def control(
        self,
        k: int,
        x: np.ndarray,
        xstar: np.ndarray,
        ctrl: np.ndarray,
        plant: np.ndarray,
        mem: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray, bool, np.ndarray, bool]:
        """The law at step ``k``: ``(tau, mem_next, ok, aux, cold)``.

        Warm-started after step 0; a warm step that fails its check (``ok = 0``: for
        GF-LQR the Riccati residual, because Q jumped) is redone cold. ``ok`` is false
        only when the cold solve failed too; ``cold`` says the cold law ran.
        """
        ok = 0.0
        if k > 0:
            tau, mem_next, ok, aux = self._law.rest(x, xstar, ctrl, plant, mem)
        cold = k == 0 or float(ok) == 0.0
        if cold:
            tau, mem_next, ok, aux = self._law.first(x, xstar, ctrl, plant, mem)
        return (
            np.asarray(tau, dtype=float).ravel(),
            np.asarray(mem_next, dtype=float).ravel(),
            float(ok) != 0.0,
            np.asarray(aux, dtype=float).ravel(),
            cold,
        )

    def settler(self, xstar: np.ndarray) -> Settler:
        """A fresh stop rule for a run to ``xstar``."""
        return Settler(xstar, self.sim)

    def delay_line(self) -> DelayLine:
        """The torques in flight of a fresh run (``delay_steps``, ``initial_torque``)."""
        return DelayLine(self.sim.delay_steps, np.asarray(self.settings.initial_torque))

    # ----------------------------------------------------------------- runs

    def simulate(
        self,
        x0: np.ndarray,
        xstar: np.ndarray,
        ctrl: np.ndarray,
        plant: np.ndarray | None = None,
        *,
        keep_trajectory: bool = True,
        noise: np.ndarray | None = None,
    ) -> RolloutResult:
        """Run one case in Python (CasADi's VM): the reference the engine reproduces.

        Parameters
        ----------
        x0, xstar : ndarray, shape (2n,)
            Initial and target state.
        ctrl : ndarray
            The law's parameters (see the constructors).
        plant : ndarray, shape (2n,), optional
            Plant scale factors (default nominal).
        keep_trajectory : bool
            Keep states, applied torques and ``aux`` per step.
        noise : ndarray, shape (max_run, 2n), optional
            Measurement noise: the law sees ``x_k + noise[k]`` at step ``k``, the stop
            rule the true ``x_k`` (docs/conventions.md §9). ``max_run`` is
            ``settings.max_run``; ``None`` (the default) measures the true state.

        Returns
        -------
        RolloutResult
        """
        x = np.asarray(x0, dtype=float).copy()
        xs = np.asarray(xstar, dtype=float)
        c = np.asarray(ctrl, dtype=float).ravel()
        p = self.system.dyn.nominal_params if plant is None else np.asarray(plant, float)
        mem = np.zeros(self.n_mem)
        nz = self._noise(noise)
        settler, line = self.settler(xs), self.delay_line()
        states, taus, auxs = [x.copy()], [], []
        cold_solves = 0
        while True:
            status = settler.observe(x)
            if status is not None:
                break
            k = settler.k
            measured = x if nz is None else x + nz[k]
            tau, mem, ok, aux, cold = self.control(k, measured, xs, c, p, mem)
            cold_solves += cold
            if not ok:
                status = Status.CARE_FAILED
                break
            applied = line.push(tau)
            x = np.asarray(self._law.plant(x, applied, p), dtype=float).ravel()
            taus.append(applied)
            auxs.append(aux)
            states.append(x.copy())
        torques = np.array(taus) if taus else np.zeros((0, self.nu))
        out = finish(status, settler, torques, self.tau_max)
        return RolloutResult(
            status=status,
            steps=len(taus),
            ts=out.ts,
            iac=out.iac,
            cost=out.cost,
            tau_var=out.tau_var,
            states=np.array(states) if keep_trajectory else None,
            torques=torques if keep_trajectory else None,
            extras={"aux": np.array(auxs)} if keep_trajectory and auxs else {},
            cost_smooth=out.cost_smooth,
            cold_solves=cold_solves,
        )

    def _noise(self, noise: np.ndarray | None) -> np.ndarray | None:
        """Check one run's measurement noise: ``(max_run, nx)`` or ``None``."""
        if noise is None:
            return None
        nz = np.asarray(noise, dtype=float)
        want = (self.settings.max_run, self.nx)
        if nz.shape != want:
            raise ValueError(f"noise of one run must have shape {want}, got {nz.shape}")
        return nz

    def engine(self, threads: int | None = None) -> Engine:
        """The compiled batch engine of this loop (built once per thread count)."""
        from .engine import Engine

        with self._lock:
            eng = self._engines.get(threads)
            if eng is None:
                eng = Engine(self, threads=threads)
                self._engines[threads] = eng
            return eng

    def __repr__(self) -> str:
        s = self.sim
        return (
            f"ClosedLoop({self.name}, dt={s.dt}, t_max={s.t_max}, tol={s.tol}, "
            f"delay_steps={s.delay_steps}, settling={s.settling!r}"
            + (f", hold_time={s.hold_time}" if s.settling == "hold" else "")
            + ")"
        )

