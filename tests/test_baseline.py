"""Per-case optimal static LQR: the optimiser's budget, its result, pooling, cache, CLI."""

from __future__ import annotations

import csv
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from gflqr_cas import baseline as bl
from gflqr_cas.baseline import (
    BaselineSettings,
    baseline_key,
    compute_baseline,
    evaluate_static,
    optimise,
    static_lqr_engine,
)
from gflqr_cas.cli import main
from gflqr_cas.scenarios import training_cases

SMALL = BaselineSettings(grid=4, starts=2, popsize=8, generations=12, polish_generations=5)


class CountingEngine:
    """Wraps an engine and counts the closed-loop runs asked of it."""

    def __init__(self, engine: Any) -> None:
        self.engine = engine
        self.nplant = engine.nplant
        self.runs = 0

    def run(self, x0: np.ndarray, *args: Any, **kwargs: Any) -> Any:
        self.runs += len(x0)
        return self.engine.run(x0, *args, **kwargs)


class NoEngine:
    """An engine that must not be used (the cache should answer)."""

    nplant = 4

    def run(self, *args: Any, **kwargs: Any) -> Any:
        raise AssertionError("the baseline was recomputed instead of read from the cache")


@pytest.fixture(scope="module")
def engine(system) -> Any:
    return static_lqr_engine(system)


def test_budget_is_kept_and_result_is_what_the_loop_gives(system, engine) -> None:
    cases = training_cases()[:3]
    counting = CountingEngine(engine)
    z, j = optimise(system, cases, SMALL, counting)  # type: ignore[arg-type]
    n = len(cases)
    # Grid + CMA-ES rounds + polish per case, plus a pooling pass of n x n runs after
    # every round and after the polish.
    assert counting.runs <= n * SMALL.budget + (SMALL.rounds + 2) * n * n
    # Most of the CMA-ES budget is spent (a search stops only when a whole generation
    # no longer fits).
    assert counting.runs >= n * (SMALL.grid**4 + SMALL.starts * SMALL.popsize * 10)
    lo, hi = system.cfg.lqr.q_log10_min, system.cfg.lqr.q_log10_max
    assert np.all((z >= lo) & (z <= hi))
    again = evaluate_static(engine, cases, z)
    np.testing.assert_allclose(again.cost, j, rtol=0, atol=1e-12)
    assert again.success.all()
    # Never worse than the best point of the initial grid (an exhaustive scan).
    axis = np.linspace(lo, hi, SMALL.grid)
    grid = np.array(np.meshgrid(axis, axis, axis, axis, indexing="ij")).reshape(4, -1).T
    for i, case in enumerate(cases):
        scan = evaluate_static(engine, [case] * len(grid), grid)
        assert j[i] <= scan.cost.min() + 1e-12


def test_mirror_image_cases_share_one_optimum(system, engine, rng) -> None:
    """(0,0)->(180,0) mirrored (θ -> -θ) and shifted by 180° is (180,0)->(0,0).

    The arm's dynamics and a diagonal LQR law are invariant under both, so any Q gives
    both cases the same cost, and pooling gives both the better of their optima.
    """
    cases = training_cases()
    pair = [cases[39], cases[48]]
    assert (pair[0].label, pair[1].label) == ("(0,0)->(180,0)", "(180,0)->(0,0)")
    z = rng.uniform(-1.0, 4.0, size=(40, 4))
    a = evaluate_static(engine, [pair[0]] * 40, z)
    b = evaluate_static(engine, [pair[1]] * 40, z)
    # Runs that never settle are chaotic over 10 s, so rounding tells them apart;
    # the settling ones are the same run.
    np.testing.assert_array_equal(a.success, b.success)
    assert a.success.sum() >= 5
    np.testing.assert_allclose(a.cost[a.success], b.cost[a.success], rtol=1e-9)
    settings = replace(SMALL, polish_generations=0)
    _, j_alone = optimise(system, pair, replace(settings, pool=False), engine)
    _, j_pool = optimise(system, pair, settings, engine)
    assert j_pool[0] == pytest.approx(j_pool[1], rel=1e-9)
    assert j_pool.max() <= j_alone.min() + 1e-9


def test_cache_answers_and_key_covers_settings(system, tmp_path, monkeypatch) -> None:
    monkeypatch.setattr(bl, "cache_dir", lambda: tmp_path)
    cases = training_cases()[:2]
    tiny = replace(SMALL, generations=3, polish_generations=2)
    first = compute_baseline(system, cases, tiny)
    assert (tmp_path / "baseline" / f"{first.key}.json").is_file()
    second = compute_baseline(system, cases, tiny, engine=NoEngine())  # type: ignore[arg-type]
    np.testing.assert_array_equal(first.log10_q, second.log10_q)
    np.testing.assert_array_equal(first.cost, second.cost)
    keys = {
        baseline_key(system, cases, tiny),
        baseline_key(system, cases, replace(tiny, seed=2)),
        baseline_key(system, cases, replace(tiny, pool=False)),
        baseline_key(system, cases, replace(tiny, polish_generations=3)),
        baseline_key(system, training_cases()[:3], tiny),
    }
    assert len(keys) == 5


def test_cli_defaults_are_the_training_baseline(monkeypatch) -> None:
    """``gflqr-cas baseline`` with no options is the very table ``train`` uses."""
    seen: dict[str, Any] = {}

    class Done(Exception):
        pass

    def fake(system: Any, *, settings: BaselineSettings, **kwargs: Any) -> Any:
        seen["settings"] = settings
        raise Done

    monkeypatch.setattr(bl, "compute_baseline", fake)
    with pytest.raises(Done):
        main(["baseline"])
    assert seen["settings"] == BaselineSettings()


def test_cli_table_and_csv(tmp_path: Path, capsys, monkeypatch) -> None:
    monkeypatch.setattr(bl, "cache_dir", lambda: tmp_path)
    out = tmp_path / "base.csv"
    args = ["baseline", "--grid", "3", "--starts", "1", "--popsize", "4", "--generations", "2"]
    assert main([*args, "--polish-generations", "1", "--csv", str(out)]) == 0
    text = capsys.readouterr().out
    assert "(180,0)->(90,45)" in text
    with out.open() as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 88
    j = np.array([float(r["J"]) for r in rows])
    ts = np.array([float(r["Ts"]) for r in rows])
    iac = np.array([[float(r["IAC1"]), float(r["IAC2"])] for r in rows])
    np.testing.assert_allclose(j, ts + iac[:, 0] / 400 + iac[:, 1] / 150, rtol=1e-5)


def test_cli_refuses_bad_settings(capsys) -> None:
    assert main(["baseline", "--grid", "0"]) != 0
    err = capsys.readouterr().err
    assert "grid must be a positive integer" in err
    assert "Traceback" not in err


def test_shipped_baseline_is_the_current_default(system, engine) -> None:
    """The table shipped in the package is what the default settings compute today.

    Its key covers the algorithm version, the model, the settings and the cases, so
    this fails when any of them changes without regenerating the table (run
    ``gflqr-cas baseline --no-cache`` and copy the cache file to
    ``models/baseline_planar2dof.json``). Its J are what its Q give.
    """
    shipped = bl.shipped_baseline()
    assert shipped is not None
    cases = training_cases()
    assert shipped.key == baseline_key(system, cases, BaselineSettings())
    assert shipped.settings == BaselineSettings()
    assert shipped.labels == [c.label for c in cases]
    again = evaluate_static(engine, cases, shipped.log10_q)
    np.testing.assert_allclose(again.cost, shipped.cost, rtol=1e-12)
    np.testing.assert_allclose(again.ts, shipped.ts, rtol=1e-12)
    np.testing.assert_allclose(again.iac, shipped.iac, rtol=1e-12)
    assert again.success.all() and shipped.success.all()


@pytest.mark.slow
def test_shipped_baseline_recomputes_exactly(system) -> None:
    """Recomputing the default baseline from scratch gives the shipped table (minutes)."""
    shipped = bl.shipped_baseline()
    assert shipped is not None
    fresh = compute_baseline(system, cache=False)
    np.testing.assert_array_equal(fresh.log10_q, shipped.log10_q)
    np.testing.assert_array_equal(fresh.cost, shipped.cost)


def test_reduced_budget_reproduction_is_no_better_than_the_shipped_table(system, engine) -> None:
    """The algorithm, all five stages at a small budget, from scratch, on all 88 cases.

    The full recomputation is minutes (the ``slow`` test above); this one runs by
    default. It cannot give the shipped table bit for bit, but it must never beat it:
    a reduced search that finds a lower J than the shipped J* on some case means the
    shipped table is not what the algorithm computes (stale, or from another
    version). And it must land near it (pooling shares optima across cases), which
    catches a table of the right key but from a broken algorithm.
    """
    shipped = bl.shipped_baseline()
    assert shipped is not None
    cases = training_cases()
    small = BaselineSettings(
        grid=3, starts=2, popsize=8, generations=12, rounds=1, polish_generations=6
    )
    z, _ = bl.optimise(system, cases, small, engine, None)
    got = evaluate_static(engine, cases, z).cost
    assert np.all(got >= shipped.cost * (1 - 1e-12)), np.flatnonzero(got < shipped.cost)
    rel = got / shipped.cost - 1
    assert float(np.median(rel)) < 0.05, float(np.median(rel))


def test_shipped_deployment_baseline_is_current_and_real(system, tmp_path, monkeypatch) -> None:
    """The table for the hold rule with a one-sample delay ships too (half an hour to
    compute): its key is what those settings ask for, it is found without computing, and
    its J are what its Q give under those settings on the engine."""
    from dataclasses import replace

    from gflqr_cas.config import Config, SimConfig
    from gflqr_cas.dynamics import build_system

    deploy = build_system(replace(Config(), sim=SimConfig(delay_steps=1, settling="hold")))
    table = bl.shipped_baseline(bl.SHIPPED_OTHERS[0])
    assert table is not None
    cases = training_cases()
    assert table.key == baseline_key(deploy, cases, BaselineSettings())
    assert table.key != baseline_key(system, cases, BaselineSettings())

    class NoEngine:
        def run(self, *args: Any, **kwargs: Any) -> Any:
            raise AssertionError("a shipped table must not be recomputed")

    monkeypatch.setenv("GFLQR_CAS_CACHE", str(tmp_path))  # an empty cache: the shipped copy
    found = compute_baseline(deploy, cases, engine=NoEngine(), cache=True)  # type: ignore[arg-type]
    assert found.key == table.key
    again = evaluate_static(static_lqr_engine(deploy), cases, table.log10_q)
    np.testing.assert_allclose(again.cost, table.cost, rtol=1e-12)
    assert again.success.all()
