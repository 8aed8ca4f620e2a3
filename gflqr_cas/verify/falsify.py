"""Falsifier: CMA-ES against random sampling for the worst cost ratio, with replayable cases.

A candidate is a start at rest, a target at rest (both in the joint box), plant
scale factors within ``±spread`` and, when several are given, one of a set of
deployment settings (delay, hold rule; :func:`loop_engines`). Its
score is ``J_GF / J_LQR``: the GF-LQR cost over the cost of the best of the reference
static-LQR weights (by default the 88 per-case optima of the baseline table) on the
same start, target and plant. A GF-LQR run that does not settle is a *failure* and is
ranked above every finished run. Moves shorter than ``min_move_deg`` (∞-norm) score 0
for both methods, so the search does not drift to trivial cases where both costs
are a few steps.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from ..artifacts import TrainedController, load_controller
from ..baseline import compute_baseline
from ..config import SimConfig, validate_sim
from ..dynamics import System, build_system
from ..engine import Engine
from ..errors import ArtifactError, ConfigError
from ..loop import ClosedLoop, Status
from ..scenarios import training_cases
from .linear import Progress
from .roa import gflqr_engine

CASE_SCHEMA = "gflqr-cas/verify-case"
FAILURE_BONUS = 1000.0


@dataclass(frozen=True)
class FalsifierSettings:
    """Search space and budget (evaluations per method; both methods get the same)."""

    budget: int = 2000
    popsize: int = 16
    sigma: float = 0.3
    seed: int = 0
    spread: float = 0.1
    theta1_deg: tuple[float, float] = (0.0, 180.0)
    theta2_deg: tuple[float, float] = (-180.0, 180.0)
    min_move_deg: float = 15.0
    # Deployment settings searched over (docs/conventions.md §9); ``{}`` is the
    # controller's own. With more than one, one more search coordinate picks among them.
    deployments: tuple[dict[str, Any], ...] = ({},)


DEPLOYMENT_KEYS = ("delay_steps", "settling", "hold_time")


def deployment_sim(system: System, deployment: dict[str, Any]) -> SimConfig:
    """The controller's ``[sim]`` with deployment settings (docs/conventions.md §9) changed."""
    unknown = sorted(set(deployment) - set(DEPLOYMENT_KEYS))
    if unknown:
        raise ConfigError(
            f"unknown deployment settings {unknown}; known: {', '.join(DEPLOYMENT_KEYS)}"
        )
    sim = replace(system.cfg.sim, **deployment)
    validate_sim(sim)
    return sim


def loop_engines(
    system: System, ctrl: TrainedController, deployment: dict[str, Any]
) -> tuple[Engine, Engine]:
    """GF-LQR and static-LQR engines under the deployment settings (delay, hold rule)."""
    sim = deployment_sim(system, deployment)
    return gflqr_engine(system, ctrl, sim), ClosedLoop.static_q(system, sim).engine()


class Problem:
    """Maps ``z ∈ [0, 1]^8`` to cases and scores them in batches."""

    def __init__(
        self,
        system: System,
        ctrl: TrainedController,
        settings: FalsifierSettings,
        reference_q: np.ndarray | None = None,
    ) -> None:
        self.system, self.ctrl, self.settings = system, ctrl, settings
        self.deployments = [dict(d) for d in settings.deployments] or [{}]
        self.engines = [loop_engines(system, ctrl, d) for d in self.deployments]
        if reference_q is None:
            base = compute_baseline(system, training_cases(system.cfg.cases, n_joints=system.n))
            reference_q = 10.0**base.log10_q
        self.reference_q = np.atleast_2d(np.asarray(reference_q, dtype=float))
        self.evaluations = 0

    @property
    def dim(self) -> int:
        """Search dimension: start (n), target (n), plant factors (2n), deployment (0 or 1)."""
        return 4 * self.system.n + (len(self.deployments) > 1)

    def decode(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(x0, xstar, plant, deployment index)`` rows for points ``z`` of the unit cube."""
        s = self.settings
        n = self.system.n
        z = np.clip(np.atleast_2d(z), 0.0, 1.0)
        lo = np.radians([s.theta1_deg[0], s.theta2_deg[0]])
        hi = np.radians([s.theta1_deg[1], s.theta2_deg[1]])
        start = lo + z[:, :n] * (hi - lo)
        target = lo + z[:, n : 2 * n] * (hi - lo)
        plant = 1.0 - s.spread + 2.0 * s.spread * z[:, 2 * n : 4 * n]
        nd = len(self.deployments)
        dep = np.minimum((z[:, 4 * n] * nd).astype(int), nd - 1) if nd > 1 else np.zeros(len(z))
        zeros = np.zeros_like(start)
        return np.hstack([start, zeros]), np.hstack([target, zeros]), plant, dep.astype(int)

    def score(
        self, x0: np.ndarray, xs: np.ndarray, plant: np.ndarray, dep: np.ndarray
    ) -> dict[str, np.ndarray]:
        """GF-LQR and best-reference costs, ratio, failure flag and search score per case."""
        N, nr = x0.shape[0], self.reference_q.shape[0]
        j_gf = np.zeros(N)
        status = np.zeros(N, dtype=np.int8)
        jl = np.zeros((N, nr))
        for d in np.unique(dep):
            rows = np.flatnonzero(dep == d)
            gf, lqr = self.engines[int(d)]
            g = gf.run(x0[rows], xs[rows], self.ctrl.vector, plant[rows])
            ref = lqr.run(
                np.repeat(x0[rows], nr, 0),
                np.repeat(xs[rows], nr, 0),
                np.tile(self.reference_q, (rows.size, 1)),
                np.repeat(plant[rows], nr, 0),
            )
            j_gf[rows], status[rows] = g.cost, g.status
            jl[rows] = ref.cost.reshape(rows.size, nr)
        best = np.argmin(jl, axis=1)
        j_lqr = jl[np.arange(N), best]
        ratio = np.where(j_lqr > 0, j_gf / np.where(j_lqr > 0, j_lqr, 1.0), 1.0)
        failed = status != Status.SETTLED
        move = np.degrees(np.max(np.abs(xs[:, : self.system.n] - x0[:, : self.system.n]), axis=1))
        value = np.where(move >= self.settings.min_move_deg, ratio + FAILURE_BONUS * failed, 0.0)
        self.evaluations += N
        return {
            "j_gf": j_gf,
            "j_lqr": j_lqr,
            "ratio": ratio,
            "failed": failed,
            "status": status,
            "deployment": dep,
            "ref_index": best,
            "value": value,
        }


@dataclass
class SearchResult:
    """The worst case a method found and its trace (best value after each batch)."""

    method: str
    evaluations: int
    best_value: float
    case: dict[str, Any]
    trace: list[tuple[int, float]]


def _case_record(
    problem: Problem,
    x0: np.ndarray,
    xs: np.ndarray,
    plant: np.ndarray,
    sc: dict[str, Any],
    i: int,
) -> dict[str, Any]:
    """The JSON record of case ``i`` of a scored batch (what :func:`replay_case` reads)."""
    n = problem.system.n
    ctrl = problem.ctrl
    return {
        "schema": CASE_SCHEMA,
        "schema_version": 1,
        "chromosome_sha256": hashlib.sha256(np.asarray(ctrl.genes).tobytes()).hexdigest(),
        "start_deg": np.degrees(x0[i, :n]).tolist(),
        "target_deg": np.degrees(xs[i, :n]).tolist(),
        "x0": x0[i].tolist(),
        "xstar": xs[i].tolist(),
        "plant": plant[i].tolist(),
        "deployment": problem.deployments[int(sc["deployment"][i])],
        "sim": asdict(
            deployment_sim(problem.system, problem.deployments[int(sc["deployment"][i])])
        ),
        "lqr_q": problem.reference_q[int(sc["ref_index"][i])].tolist(),
        "j_gf": float(sc["j_gf"][i]),
        "j_lqr": float(sc["j_lqr"][i]),
        "ratio": float(sc["ratio"][i]),
        "failed": bool(sc["failed"][i]),
    }


def _track(problem: Problem, z: np.ndarray, best: dict[str, Any]) -> np.ndarray:
    x0, xs, plant, dep = problem.decode(z)
    sc = problem.score(x0, xs, plant, dep)
    i = int(np.argmax(sc["value"]))
    if sc["value"][i] > best.get("value", -np.inf):
        best["value"] = float(sc["value"][i])
        best["case"] = _case_record(problem, x0, xs, plant, sc, i)
    return np.asarray(sc["value"])


def random_search(problem: Problem, progress: Progress | None = None) -> SearchResult:
    """Uniform random points of the cube, ``budget`` of them, in batches of ``popsize``."""
    s = problem.settings
    rng = np.random.default_rng(s.seed)
    best: dict[str, Any] = {}
    trace: list[tuple[int, float]] = []
    done = 0
    while done < s.budget:
        k = min(s.popsize * 8, s.budget - done)
        _track(problem, rng.uniform(size=(k, problem.dim)), best)
        done += k
        trace.append((done, best["value"]))
        if progress:
            progress("falsifier (random)", done, s.budget)
    return SearchResult("random", done, best["value"], best["case"], trace)


def cma_search(problem: Problem, progress: Progress | None = None) -> SearchResult:
    """IPOP-CMA-ES on the cube (population doubled at each restart), ``budget`` evaluations."""
    import cma

    s = problem.settings
    rng = np.random.default_rng(s.seed + 1)
    best: dict[str, Any] = {}
    trace: list[tuple[int, float]] = []
    done = 0
    pop = s.popsize
    restart = 0
    while done < s.budget:
        es = cma.CMAEvolutionStrategy(
            rng.uniform(0.2, 0.8, problem.dim).tolist(),
            s.sigma,
            {
                "bounds": [0.0, 1.0],
                "popsize": pop,
                "seed": int(s.seed * 1000 + restart + 1),
                "verbose": -9,
            },
        )
        while not es.stop() and done < s.budget:
            k = min(pop, s.budget - done)
            z = np.array(es.ask())
            values = _track(problem, z[:k], best)
            done += k
            if k < pop:
                break
            es.tell(list(z), (-values).tolist())
            trace.append((done, best["value"]))
            if progress:
                progress("falsifier (CMA-ES)", done, s.budget)
        pop *= 2
        restart += 1
    return SearchResult("cma-es", done, best["value"], best["case"], trace)


def save_case(case: dict[str, Any], path: Path, write: Any) -> Path:
    """Write a replayable case (``write(path, text)`` does the atomic write)."""
    write(path, json.dumps(case, indent=1) + "\n")
    return path


def replay_case(
    path: str | Path, controller: str | Path | TrainedController | None = None
) -> dict[str, Any]:
    """Re-run a saved case: GF-LQR and the recorded reference LQR on the same plant.

    Parameters
    ----------
    path:
        The case file written by the falsifier.
    controller:
        The controller (path or loaded); default: the path recorded in the case.

    Returns
    -------
    dict
        The recomputed ``j_gf``, ``j_lqr``, ``ratio``, ``failed`` and ``exact``
        (``True`` when both costs equal the recorded ones bit for bit).

    Raises
    ------
    ArtifactError
        If the file is not a case or the controller is not the one it was found with.
    """
    p = Path(path)
    try:
        case = json.loads(p.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ArtifactError(f"case file '{p}' cannot be read: {exc}") from exc
    if not isinstance(case, dict) or case.get("schema") != CASE_SCHEMA:
        raise ArtifactError(f"case file '{p}' is not a gflqr-cas verify case")
    if controller is None:
        controller = case.get("controller")
        if controller is None:
            raise ArtifactError(f"case file '{p}' names no controller; pass one")
        # A relative path is relative to the case file's folder.
        controller = p.parent / controller
    ctrl = controller if isinstance(controller, TrainedController) else load_controller(controller)
    digest = hashlib.sha256(np.asarray(ctrl.genes).tobytes()).hexdigest()
    if digest != case["chromosome_sha256"]:
        raise ArtifactError(f"case file '{p}' was found with another controller")
    system = build_system(ctrl.config)
    gf, lqr = loop_engines(system, ctrl, case.get("deployment", {}))
    x0 = np.array([case["x0"]])
    xs = np.array([case["xstar"]])
    plant = np.array([case["plant"]])
    g = gf.run(x0, xs, ctrl.vector, plant)
    ref = lqr.run(x0, xs, np.array([case["lqr_q"]]), plant)
    j_gf, j_lqr = float(g.cost[0]), float(ref.cost[0])
    return {
        "j_gf": j_gf,
        "j_lqr": j_lqr,
        "ratio": j_gf / j_lqr if j_lqr > 0 else 1.0,
        "failed": not bool(g.success[0]),
        "exact": j_gf == case["j_gf"] and j_lqr == case["j_lqr"],
    }
