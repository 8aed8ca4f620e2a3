"""Per-case optimal static LQR (docs/conventions.md §4): the reference GF-LQR is trained against.

For each case, the constant ``Q = diag(10^z)`` minimising that case's cost ``J`` over
``z ∈ [q_log10_min, q_log10_max]^4``. The search is a coarse grid over the box
followed by CMA-ES (the ``cma`` package) from the best grid point; all cases advance
together, so every CMA-ES generation is one batch of the compiled engine. Results
are cached on disk under a key of everything they depend on (model, settings,
cases, optimiser settings).
"""

from __future__ import annotations

import csv
import itertools
import json
import math
import warnings
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .dynamics import System
from .engine import Engine, cache_dir
from .errors import ConfigError
from .loop import BatchResult, ClosedLoop
from .scenarios import Case, case_arrays, training_cases

Progress = Callable[[int, int], None]


@dataclass(frozen=True)
class BaselineSettings:
    """Optimiser budget and seed.

    ``grid`` points per axis for the initial scan; then ``starts`` CMA-ES searches per
    case from its best distinct grid points, starting at step ``sigma0`` (decades)
    with ``popsize`` candidates. A converged search restarts from the case's next
    grid point with its population multiplied by ``ipop`` (IPOP-CMA-ES: larger
    populations see through a rugged landscape), up to ``popsize * max_ipop``. The
    searches of a case share ``starts * popsize * generations`` closed-loop runs per
    round. After each round, ``pool``: every case's best weights are tried on every
    other case (the 88 cases come in mirror-image pairs with the same optimum, and
    neighbouring targets share basins). Up to ``rounds`` further rounds follow for
    the cases whose best the last round still lowered by more than ``round_tol``
    (relative): a smooth case stops after one, a rugged one keeps searching. Last,
    a local CMA-ES per case (``polish_generations`` of ``popsize`` at step
    ``polish_sigma``) refines the winner, and the winners are pooled once more. With
    ``smooth``, CMA-ES ranks candidates by J with the settling time interpolated
    between samples (``BatchResult.cost_smooth``), which removes the ``dt`` steps
    that make the sampled J a staircase; the result is the best sampled J found.

    ``omega`` > 0 adds one point to the grid's: the inertia-scaled weights of
    :func:`gflqr_cas.scenarios.inertia_scaled_log10_q` at that bandwidth (rad/s),
    clipped to the box. The grid has ``grid^(2n)`` points for ``n`` joints, so a
    6-joint arm can afford ``grid = 2`` at most, whose corners are poor starts; the
    inertia-scaled point is a start that settles (docs/design.md, "6- and 7-joint
    arms"). ``0`` (the default) adds nothing.
    """

    grid: int = 7
    starts: int = 8
    popsize: int = 16
    generations: int = 150
    sigma0: float = 1.0
    ipop: int = 2
    max_ipop: int = 8
    pool: bool = True
    smooth: bool = True
    rounds: int = 4
    round_tol: float = 0.002
    polish_generations: int = 40
    polish_sigma: float = 0.3
    seed: int = 1
    omega: float = 0.0

    def __post_init__(self) -> None:
        for name in ("grid", "starts", "popsize", "generations", "ipop", "max_ipop"):
            v = getattr(self, name)
            if not isinstance(v, int) or v < 1:
                raise ValueError(f"baseline {name} must be a positive integer, got {v!r}")
        if self.popsize < 2:
            raise ValueError(f"baseline popsize must be at least 2, got {self.popsize}")
        if self.polish_generations < 0 or self.rounds < 0:
            raise ValueError("baseline polish_generations and rounds must be >= 0")
        if not (isinstance(self.omega, (int, float)) and 0.0 <= self.omega < math.inf):
            raise ValueError(f"baseline omega must be a finite number >= 0, got {self.omega!r}")

    @property
    def progress_total(self) -> int:
        """Steps a progress bar of :func:`optimise` counts to: CMA-ES generations of all rounds."""
        return self.generations * (1 + self.rounds)

    @property
    def budget(self) -> int:
        """Closed-loop runs per case at most (besides pooling: one run per case pair and pass).

        A case that converges in the first CMA-ES round uses
        ``grid**4 + starts * popsize * generations + popsize * polish_generations``;
        each further round adds ``starts * popsize * generations``.
        """
        return (
            self.grid**4
            + (1 + self.rounds) * self.starts * self.popsize * self.generations
            + self.popsize * self.polish_generations
        )


@dataclass
class Baseline:
    """Optimal static LQR per case: ``log10 q*``, and its run's ``Ts``, IACs and ``J``."""

    log10_q: np.ndarray  # (n_cases, 2 n_joints)
    cost: np.ndarray
    ts: np.ndarray
    iac: np.ndarray  # (n_cases, n_joints)
    success: np.ndarray
    labels: list[str]
    settings: BaselineSettings
    key: str

    def to_json(self) -> dict[str, Any]:
        """JSON-friendly dict."""
        return {
            "key": self.key,
            "settings": asdict(self.settings),
            "labels": self.labels,
            "log10_q": self.log10_q.tolist(),
            "cost": self.cost.tolist(),
            "ts": self.ts.tolist(),
            "iac": self.iac.tolist(),
            "success": self.success.astype(bool).tolist(),
        }

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> Baseline:
        """Inverse of :meth:`to_json`."""
        return cls(
            log10_q=np.asarray(data["log10_q"], float),
            cost=np.asarray(data["cost"], float),
            ts=np.asarray(data["ts"], float),
            iac=np.asarray(data["iac"], float),
            success=np.asarray(data["success"], bool),
            labels=list(data["labels"]),
            settings=BaselineSettings(**data["settings"]),
            key=str(data["key"]),
        )

    def write_csv(self, path: str | Path) -> Path:
        """The table as CSV: case, label, q1..q<2n>, Ts, IAC1..IAC<n>, J, success."""
        from .files import atomic_writer

        out = Path(path)
        nq, nj = self.log10_q.shape[1], self.iac.shape[1]
        with atomic_writer(out, "w") as fh:
            w = csv.writer(fh)
            w.writerow(
                ["case", "label", *(f"q{k}" for k in range(1, nq + 1)), "Ts"]
                + [f"IAC{k}" for k in range(1, nj + 1)]
                + ["J", "success"]
            )
            for i, label in enumerate(self.labels):
                q = 10.0 ** self.log10_q[i]
                w.writerow(
                    [
                        i,
                        label,
                        *(f"{v:.6g}" for v in q),
                        f"{self.ts[i]:.4f}",
                        *(f"{v:.6g}" for v in self.iac[i]),
                        f"{self.cost[i]:.6g}",
                        int(self.success[i]),
                    ]
                )
        return out

    def table(self) -> str:
        """Fixed-width text table for the terminal."""
        nq, nj = self.log10_q.shape[1], self.iac.shape[1]
        lines = [
            f"{'case':>4} {'target':<22} "
            + " ".join(f"{f'q{k}':>9}" for k in range(1, nq + 1))
            + f" {'Ts':>6} "
            + " ".join(f"{f'IAC{k}':>9}" for k in range(1, nj + 1))
            + f" {'J':>8}"
        ]
        for i, label in enumerate(self.labels):
            q = 10.0 ** self.log10_q[i]
            lines.append(
                f"{i:>4} {label:<22} "
                + " ".join(f"{v:9.3g}" for v in q)
                + f" {self.ts[i]:6.3f} "
                + " ".join(f"{v:9.2f}" for v in self.iac[i])
                + f" {self.cost[i]:8.4f}"
            )
        lines.append(
            f"mean J = {self.cost.mean():.4f}; settled {int(self.success.sum())}/{len(self.labels)}"
        )
        return "\n".join(lines)


# Bumped whenever the optimiser changes what it computes for the same settings, so that
# cached and shipped tables of an older algorithm are never mistaken for current ones.
ALGORITHM_VERSION = 3

# The table for the paper's arm at default settings (docs/conventions.md), shipped so an
# install need not spend minutes recomputing it; used only when its key is the one asked for.
SHIPPED = "data/baseline_planar2dof.json"
#: Further shipped tables, each used only for its own key: the paper's arm under the
#: deployment settings of docs/conventions.md §9 (hold rule and one-sample delay),
#: half an hour to compute on two cores; the 3-joint arm (models/planar3dof.toml) at
#: its reduced budget (docs/design.md, "Three joints").
SHIPPED_OTHERS = (
    "data/baseline_planar2dof_hold_delay1.json",
    "data/baseline_planar3dof.json",
    "data/baseline_ur5.json",
)


#: Settings added after tables were shipped: hashed only when not at their defaults,
#: so every key computed before they existed still names the same table.
_ADDED_LATER = ("omega",)
#: Most points of the initial grid scan (per case): ``grid^(2n)`` grows with the joints.
MAX_GRID_POINTS = 1_000_000


def _key_settings(settings: BaselineSettings) -> dict[str, Any]:
    data = asdict(settings)
    default = BaselineSettings()
    for name in _ADDED_LATER:
        if data[name] == getattr(default, name):
            del data[name]
    return data


def baseline_key(system: System, cases: list[Case], settings: BaselineSettings) -> str:
    """Cache key: algorithm version, model hash, settings, cases and optimiser settings."""
    parts = [
        f"baseline-v{ALGORITHM_VERSION}",
        system.arm.urdf_sha256,
        json.dumps(_key_settings(settings), sort_keys=True),
        json.dumps([[*c.x0.tolist(), *c.xstar.tolist()] for c in cases]),
    ]
    return system.cfg.digest(*parts)


def static_lqr_engine(system: System, threads: int | None = None) -> Engine:
    """The compiled static-LQR law with ``ctrl = q`` (one Riccati solve per run)."""
    return ClosedLoop.static_q(system).engine(threads)


def evaluate_static(
    engine: Engine, cases: list[Case], log10_q: np.ndarray, plant: np.ndarray | None = None
) -> BatchResult:
    """Run each case ``i`` with weights ``10**log10_q[i]`` (rows broadcast per case)."""
    x0, xs = case_arrays(cases)
    p = np.ones((len(cases), engine.nplant)) if plant is None else plant
    return engine.run(x0, xs, 10.0 ** np.asarray(log10_q), p)


def _cma(x0: np.ndarray, sigma: float, popsize: int, seed: int, lo: float, hi: float) -> Any:
    import cma

    return cma.CMAEvolutionStrategy(
        np.asarray(x0, float).tolist(),
        sigma,
        {
            "bounds": [lo, hi],
            "popsize": popsize,
            "seed": seed,
            "verbose": -9,
            "tolfun": 1e-9,
            "tolx": 1e-6,
        },
    )


def _run_strategies(
    eng: Engine,
    x0: np.ndarray,
    xs: np.ndarray,
    strategies: list[Any],
    owners: list[int],
    lo: float,
    hi: float,
    best_z: np.ndarray,
    best_j: np.ndarray,
    smooth: bool,
) -> None:
    """One generation of every strategy, all candidates in one engine batch.

    With ``smooth`` the strategies rank candidates by J with an interpolated settling
    time (no ``dt`` steps in the landscape); the incumbents are kept by the true J.
    """
    ones = np.ones(eng.nplant)
    asks = [np.clip(np.array(s.ask()), lo, hi) for s in strategies]
    reps = [len(a) for a in asks]
    idx = np.repeat(owners, reps)
    r = eng.run(x0[idx], xs[idx], 10.0 ** np.concatenate(asks), ones)
    pos = 0
    rank = r.cost_smooth if smooth else r.cost
    for strat, z, k, i in zip(strategies, asks, reps, owners, strict=True):
        c = r.cost[pos : pos + k]
        strat.tell(list(z), rank[pos : pos + k].tolist())
        m = int(np.argmin(c))
        if c[m] < best_j[i]:
            best_j[i], best_z[i] = c[m], z[m]
        pos += k


def _pool(
    eng: Engine, x0: np.ndarray, xs: np.ndarray, best_z: np.ndarray, best_j: np.ndarray
) -> None:
    """Try every case's best weights on every case; keep what is better (in place)."""
    n = len(x0)
    if n < 2:
        return
    res = eng.run(
        np.repeat(x0, n, 0), np.repeat(xs, n, 0), np.tile(10.0**best_z, (n, 1)), np.ones(eng.nplant)
    )
    costs = res.cost.reshape(n, n)
    j = np.argmin(costs, axis=1)
    pooled = costs[np.arange(n), j]
    better = pooled < best_j
    best_z[better] = best_z[j[better]].copy()
    best_j[better] = pooled[better]


def optimise(
    system: System,
    cases: list[Case],
    settings: BaselineSettings,
    engine: Engine | None = None,
    progress: Progress | None = None,
    case_seeds: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Minimise each case's ``J`` over log10 Q; returns ``(log10_q, J)`` per case.

    Progress is reported in CMA-ES generations (``settings.progress_total`` in all,
    every round counted; rounds that no case needs are skipped at the end), measured
    by the runs the slowest active case has used.
    """
    nq = 2 * system.n
    if settings.grid**nq > MAX_GRID_POINTS:
        raise ConfigError(
            f"baseline grid = {settings.grid} gives {settings.grid}^{nq} = "
            f"{settings.grid**nq:,} grid points per case for a {system.n}-joint arm (at most "
            f"{MAX_GRID_POINTS:,}): give a smaller --grid (e.g. 2, with --omega for a start "
            f"that settles)"
        )
    eng = engine or static_lqr_engine(system)
    lo, hi = system.cfg.lqr.q_log10_min, system.cfg.lqr.q_log10_max
    n_cases = len(cases)
    x0, xs = case_arrays(cases)
    ones = np.ones(eng.nplant)

    # 1. Coarse grid: robust starting points on a rugged (settling-time) landscape.
    axis = np.linspace(lo, hi, settings.grid)
    grid = np.array(list(itertools.product(axis, repeat=nq)))
    if settings.omega > 0:
        from .scenarios import inertia_scaled_log10_q

        point = np.clip(inertia_scaled_log10_q(system, settings.omega), lo, hi)
        grid = np.vstack([grid, point])
    g = len(grid)
    res = eng.run(np.repeat(x0, g, 0), np.repeat(xs, g, 0), np.tile(10.0**grid, (n_cases, 1)), ones)
    costs = res.cost.reshape(n_cases, g)
    best_z = grid[np.argmin(costs, axis=1)].copy()
    best_j = costs.min(axis=1)
    if progress:
        progress(0, settings.progress_total)

    # 2. CMA-ES from each case's best few grid points (a rugged landscape has several
    #    basins); every strategy's candidates in one engine batch per generation.
    seeds = (
        np.asarray(case_seeds)
        if case_seeds is not None
        else settings.seed * 1000 + np.arange(n_cases)
    )
    order = np.argsort(costs, axis=1, kind="stable")
    budget = settings.starts * settings.popsize * settings.generations
    # A converged search restarts from the case's next-best grid point with a larger
    # population (IPOP), so the whole budget goes into exploring basins.
    next_start = np.zeros(n_cases, dtype=np.int64)
    max_pop = settings.popsize * settings.max_ipop
    total = settings.progress_total

    def next_search(i: int, pop: int) -> Any:
        k = int(next_start[i])
        next_start[i] += 1
        return _cma(
            grid[order[i, k % g]], settings.sigma0, pop, int(seeds[i]) * 1000 + k + 1, lo, hi
        )

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        active = list(range(n_cases))
        for rnd in range(1 + settings.rounds):
            before = best_j.copy()
            used = np.zeros(n_cases, dtype=np.int64)
            owners: list[int] = []
            strategies: list[Any] = []
            for i in active:
                for k in range(min(settings.starts, g)):
                    owners.append(i)
                    if rnd > 0 and k < settings.starts // 2:
                        # Later rounds search half around the incumbent, at shrinking
                        # steps (its basin is rugged inside too), half from new points.
                        seed = int(seeds[i]) * 1000 + 900 + 10 * rnd + k
                        sigma = settings.sigma0 * 0.5**k
                        strategies.append(_cma(best_z[i], sigma, settings.popsize, seed, lo, hi))
                    else:
                        strategies.append(next_search(i, settings.popsize))
            reported = 0
            while strategies:
                live_o: list[int] = []
                live_s: list[Any] = []
                for i, strat in zip(owners, strategies, strict=True):
                    if strat.stop():
                        strat = next_search(i, min(strat.popsize * settings.ipop, max_pop))
                    # A search runs only while its case has runs left for a whole generation.
                    if used[i] + strat.popsize <= budget:
                        used[i] += strat.popsize
                        live_o.append(i)
                        live_s.append(strat)
                owners, strategies = live_o, live_s
                if not strategies:
                    break
                _run_strategies(
                    eng, x0, xs, strategies, owners, lo, hi, best_z, best_j, settings.smooth
                )
                done = int(used[active].min()) * settings.generations // budget
                if progress and done > reported:
                    reported = done
                    progress(rnd * settings.generations + done, total)
            # 3. Pool the cases' winners after every round.
            if settings.pool:
                _pool(eng, x0, xs, best_z, best_j)
            # 4. Another round only for the cases this one still improved: a smooth case
            # has converged, a rugged one (scattered basins) gets more searches.
            active = [i for i in active if best_j[i] < before[i] * (1 - settings.round_tol)]
            if not active:
                break

        # 5. Polish each case's winner locally, then pool again.
        if settings.polish_generations:
            owners = list(range(n_cases))
            strategies = [
                _cma(
                    best_z[i],
                    settings.polish_sigma,
                    settings.popsize,
                    int(seeds[i]) * 1000 + 999,
                    lo,
                    hi,
                )
                for i in owners
            ]
            for _ in range(settings.polish_generations):
                live = [(i, s) for i, s in zip(owners, strategies, strict=True) if not s.stop()]
                if not live:
                    break
                owners, strategies = [i for i, _ in live], [s for _, s in live]
                _run_strategies(
                    eng, x0, xs, strategies, owners, lo, hi, best_z, best_j, settings.smooth
                )
        if settings.pool:
            _pool(eng, x0, xs, best_z, best_j)
    if progress:
        progress(total, total)
    return best_z, best_j


def shipped_baseline(name: str = SHIPPED) -> Baseline | None:
    """A baseline table shipped with the package (default: the paper's arm at default
    settings), if it is there."""
    from importlib import resources

    ref = resources.files("gflqr_cas").joinpath(name)
    if not ref.is_file():
        return None
    return Baseline.from_json(json.loads(ref.read_text()))


def _shipped_for(key: str) -> Baseline | None:
    """The shipped table whose key is ``key``, if one is."""
    for name in (SHIPPED, *SHIPPED_OTHERS):
        table = shipped_baseline(name)
        if table is not None and table.key == key:
            return table
    return None


def default_settings(system: System, cases: list[Case]) -> BaselineSettings:
    """The optimiser budget of an arm's default baseline.

    :class:`BaselineSettings`' defaults, unless a shipped table was computed for this
    very arm, settings and cases at another budget (its key, recomputed from its own
    settings, is its key): then that table's budget. The 3-joint arm's shipped table
    (a reduced budget; docs/design.md, "Three joints") is so its default, and ``train``,
    ``robustness`` and ``report`` use it without recomputing; the paper's arm's tables
    are at the defaults, so nothing changes for it.
    """
    for name in (SHIPPED, *SHIPPED_OTHERS):
        table = shipped_baseline(name)
        if table is not None and table.key == baseline_key(system, cases, table.settings):
            return table.settings
    return BaselineSettings()


def compute_baseline(
    system: System,
    cases: list[Case] | None = None,
    settings: BaselineSettings | None = None,
    *,
    cache: bool = True,
    engine: Engine | None = None,
    progress: Progress | None = None,
) -> Baseline:
    """Optimal static LQR for every case.

    From the on-disk cache when it is there, else from the table shipped with the
    package when its key matches (the paper's arm at the default settings), else computed
    and cached. ``cache=False`` always recomputes. ``settings`` ``None`` is the arm's
    default budget (:func:`default_settings`).
    """
    cases = cases if cases is not None else training_cases(system.cfg.cases, n_joints=system.n)
    settings = settings or default_settings(system, cases)
    key = baseline_key(system, cases, settings)
    path = cache_dir() / "baseline" / f"{key}.json"
    if cache and path.is_file():
        cached = _read_cached(path)
        if cached is not None:
            return cached
    if cache:
        shipped = _shipped_for(key)
        if shipped is not None:
            return shipped
    eng = engine or static_lqr_engine(system)
    z, _ = optimise(system, cases, settings, eng, progress)
    final = evaluate_static(eng, cases, z)
    base = Baseline(
        log10_q=z,
        cost=final.cost,
        ts=final.ts,
        iac=final.iac,
        success=final.success,
        labels=[c.label for c in cases],
        settings=settings,
        key=key,
    )
    if cache:
        from .files import atomic_write_text

        path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(path, json.dumps(base.to_json()))
    return base


def _read_cached(path: Path) -> Baseline | None:
    """A cached baseline, or ``None`` when the file is damaged (it is then recomputed)."""
    try:
        base = Baseline.from_json(json.loads(path.read_bytes().decode("utf-8")))
    except (OSError, ValueError, KeyError, TypeError, RecursionError, AttributeError):
        return None
    # The file's name is its key: a renamed or stale file is not this baseline.
    return base if base.key == path.stem else None
