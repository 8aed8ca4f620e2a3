"""The compiled engine against the CasADi reference loop; caching, toolchain, concurrency."""

from __future__ import annotations

import threading
from pathlib import Path

import numpy as np
import pytest

from gflqr_cas import engine as engine_mod
from gflqr_cas.controller import lqr_gain
from gflqr_cas.engine import Engine
from gflqr_cas.errors import ToolchainError
from gflqr_cas.loop import ClosedLoop
from gflqr_cas.scenarios import case_arrays, parameter_draws, training_cases

Q_SETTLING = np.array([100.0, 100.0, 1.0, 1.0])  # settles all 88 cases on the nominal arm


@pytest.fixture(scope="module")
def lqr_setup(system):
    cases = training_cases()
    x0, xs = case_arrays(cases)
    K = np.array([lqr_gain(system, c.xstar, Q_SETTLING).ravel(order="F") for c in cases])
    loop = ClosedLoop.static_gain(system)
    return cases, x0, xs, K, loop, loop.engine()


def _assert_same_as_reference(loop, eng, x0, xs, ctrl, plant) -> None:
    batch = eng.run(x0, xs, ctrl, plant, n_traj=len(x0))
    for i in range(len(x0)):
        ref = loop.simulate(x0[i], xs[i], ctrl[i], plant[i])
        got = batch.run(i)
        assert got.steps == ref.steps, f"case {i}: {got.steps} vs {ref.steps} steps"
        assert got.status == ref.status
        np.testing.assert_allclose(got.states, ref.states, rtol=0, atol=1e-9)
        np.testing.assert_allclose(got.torques, ref.torques, rtol=0, atol=1e-9)
        np.testing.assert_allclose(got.iac, ref.iac, rtol=1e-12)
        np.testing.assert_allclose(got.cost, ref.cost, rtol=1e-12)
        np.testing.assert_allclose(got.tau_var, ref.tau_var, rtol=1e-7, atol=1e-9)


def test_static_lqr_matches_reference_loop_on_88_cases(system, lqr_setup) -> None:
    _cases, x0, xs, K, loop, eng = lqr_setup
    plant = np.ones((len(x0), 4))
    _assert_same_as_reference(loop, eng, x0, xs, K, plant)


def test_static_lqr_matches_reference_with_perturbed_plants(system, lqr_setup) -> None:
    _cases, x0, xs, K, loop, eng = lqr_setup
    plant = parameter_draws(len(x0), 0.10, seed=7)
    _assert_same_as_reference(loop, eng, x0, xs, K, plant)


def test_smoothed_cost_interpolates_the_settling_time(system, lqr_setup) -> None:
    """cost_smooth is J with Ts where the sampled error crossed the tolerance."""
    _cases, x0, xs, K, _steps, eng = lqr_setup
    plant = np.ones((len(x0), 4))
    batch = eng.run(x0, xs, K, plant, n_traj=len(x0))
    dt, tol = system.cfg.sim.dt, system.cfg.sim.tol
    for i in range(len(x0)):
        run = batch.run(i)
        assert run.states is not None
        err = np.abs(run.states - xs[i]).max(axis=1)
        assert err[-1] <= tol < err[-2]  # settled at the last sample, not before
        frac = (err[-2] - tol) / (err[-2] - err[-1])
        expected = run.cost - run.ts + (run.steps - 1 + frac) * dt
        assert batch.cost_smooth[i] == pytest.approx(expected, rel=1e-12)
        assert run.cost - dt < batch.cost_smooth[i] <= run.cost
    # A run that never settles keeps its cost.
    slow = eng.run(x0[:3], xs[:3], 1e-3 * K[:3], plant[:3])
    assert not slow.success.any()
    np.testing.assert_array_equal(slow.cost_smooth, slow.cost)


def test_results_do_not_depend_on_threads_or_chunks(system, lqr_setup) -> None:
    _cases, x0, xs, K, loop, _eng = lqr_setup
    plant = parameter_draws(len(x0), 0.10, seed=3)
    one = Engine(loop, threads=1).run(x0, xs, K, plant)
    two = Engine(loop, threads=2).run(x0, xs, K, plant, chunk=7)
    np.testing.assert_array_equal(one.cost, two.cost)
    np.testing.assert_array_equal(one.steps, two.steps)


def test_second_engine_does_not_recompile(system, lqr_setup, monkeypatch) -> None:
    *_, loop, eng = lqr_setup
    mtime = Path(eng.library_path).stat().st_mtime_ns

    def no_compiler(*args, **kwargs):
        raise AssertionError("the compiler was called although the library is cached")

    monkeypatch.setattr(engine_mod.subprocess, "run", no_compiler)
    again = Engine(loop)
    assert again.library_path == eng.library_path
    assert Path(again.library_path).stat().st_mtime_ns == mtime


def test_missing_compiler_is_a_clear_error(system, lqr_setup, monkeypatch, tmp_path) -> None:
    *_, loop, _eng = lqr_setup
    monkeypatch.setenv("GFLQR_CAS_CACHE", str(tmp_path))  # empty cache: must compile
    monkeypatch.setenv("CC", "no-such-compiler-xyz")
    with pytest.raises(ToolchainError, match=r"no C compiler found.*install gcc"):
        Engine(loop)


def test_concurrent_batches_share_no_state(system, lqr_setup) -> None:
    _cases, x0, xs, K, _steps, eng = lqr_setup
    plants = [parameter_draws(len(x0), 0.10, seed=s) for s in (11, 12)]
    alone = [eng.run_chunk(x0, xs, K, p) for p in plants]
    together: list = [None, None]

    def work(i: int) -> None:
        for _ in range(5):
            together[i] = eng.run_chunk(x0, xs, K, plants[i])

    threads = [threading.Thread(target=work, args=(i,)) for i in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    for a, b in zip(alone, together, strict=True):
        np.testing.assert_array_equal(a.cost, b.cost)
        np.testing.assert_array_equal(a.steps, b.steps)
    assert not np.array_equal(alone[0].cost, alone[1].cost)


def test_bad_batch_shapes_are_refused(lqr_setup) -> None:
    _cases, x0, xs, K, _steps, eng = lqr_setup
    with pytest.raises(ValueError, match=r"ctrl must have shape \(88, 8\)"):
        eng.run(x0, xs, K[:, :3], np.ones(4))


def _settling_tree(system):
    """A tree with constant-ish Q (as GA seeds are) whose runs settle: mixed step counts."""
    from gflqr_cas.baseline import Baseline
    from gflqr_cas.fuzzy import TreeShape
    from gflqr_cas.training import seed_chromosomes

    shape = TreeShape()
    fake = Baseline(
        log10_q=np.tile([2.0, 2.0, 0.0, 0.0], (4, 1)),
        cost=np.ones(4),
        ts=np.ones(4),
        iac=np.ones((4, 2)),
        success=np.ones(4, bool),
        labels=["a"] * 4,
        settings=None,  # type: ignore[arg-type]
        key="",
    )
    from gflqr_cas.genome import decode

    genes = seed_chromosomes(shape, fake, 1)[0]
    genes[:18] = np.arange(18) % 3  # bids vary with the errors: Q changes along a run
    return shape, decode(shape, genes).to_vector()


@pytest.mark.parametrize("tree", ["settling", "random"])
@pytest.mark.parametrize("perturbed", [False, True], ids=["nominal", "perturbed"])
def test_gflqr_matches_reference_loop(system, tree, perturbed) -> None:
    from gflqr_cas.fuzzy import TreeShape
    from gflqr_cas.genome import decode, random_genes

    if tree == "settling":
        shape, vec = _settling_tree(system)
        idx = np.arange(88)
    else:
        shape = TreeShape()
        vec = decode(shape, random_genes(shape, np.random.default_rng(4))).to_vector()
        idx = np.arange(0, 88, 11)  # long (599-step) runs: a sample keeps the test quick
    loop = ClosedLoop.gflqr(system, shape)
    eng = loop.engine()
    x0, xs = case_arrays(training_cases())
    x0, xs = x0[idx], xs[idx]
    ctrl = np.tile(vec, (len(idx), 1))
    plant = parameter_draws(len(idx), 0.10, seed=9) if perturbed else np.ones((len(idx), 4))
    _assert_same_as_reference(loop, eng, x0, xs, ctrl, plant)
    if tree == "settling":
        batch = eng.run(x0, xs, ctrl, plant)
        assert batch.success.mean() > 0.5 and len(np.unique(batch.steps)) > 10


def test_library_of_another_version_is_refused(system, lqr_setup, monkeypatch) -> None:
    """A library whose rows are wider or narrower than Python reads is never run."""
    _cases, _x0, _xs, _K, loop, eng = lqr_setup
    wrong = eng._ncol + 1
    monkeypatch.setattr(Engine, "_ncol", property(lambda self: wrong))
    with pytest.raises(ToolchainError, match="built from another version"):
        Engine(loop)


def test_native_and_portable_engines_agree_bit_for_bit(system, monkeypatch) -> None:
    # The engine is built for this processor (engine.NATIVE_FLAGS); without fast-math or
    # FMA contraction its wider instructions must round as the portable build's.
    from gflqr_cas.fuzzy import TreeShape
    from gflqr_cas.genome import decode_vectors, random_genes

    cc = engine_mod.find_compiler()
    if engine_mod.native_target(cc) is None:
        pytest.skip(f"{cc} takes no {engine_mod.NATIVE_FLAGS}")
    shape = TreeShape()
    loop = ClosedLoop.gflqr(system, shape)
    native = Engine(loop, threads=2)
    monkeypatch.setenv("GFLQR_CAS_NATIVE", "0")
    portable = Engine(loop, threads=2)
    assert native.library_path != portable.library_path
    rng = np.random.default_rng(8)
    trees = decode_vectors(shape, np.array([random_genes(shape, rng) for _ in range(6)]))
    x0, xs = case_arrays(training_cases())
    n = len(x0)
    args = (np.tile(x0, (6, 1)), np.tile(xs, (6, 1)), np.repeat(trees, n, axis=0))
    plant = parameter_draws(6 * n, 0.10, seed=1)
    a, b = native.run(*args, plant), portable.run(*args, plant)
    assert len(set(a.steps.tolist())) > 10
    for name in ("status", "steps", "ts", "cost", "iac", "tau_var", "cold_solves", "cost_smooth"):
        assert getattr(a, name).tobytes() == getattr(b, name).tobytes(), name


def test_native_builds_are_keyed_by_the_processor(monkeypatch, tmp_path) -> None:
    # A cache shared between machines must not hand one a library built for another's
    # processor: what -march=native means here is part of the key; GFLQR_CAS_NATIVE=0
    # (or a compiler without the flag) builds the portable library.
    monkeypatch.setenv("GFLQR_CAS_CACHE", str(tmp_path))
    src = "int gf_probe(void) { return 7; }\n"
    cc = engine_mod.find_compiler()
    portable = engine_mod.compile_library(src, cc)
    seen = {}
    for cpu in ("cpu-a", "cpu-b"):
        monkeypatch.setattr(engine_mod, "native_target", lambda c, cpu=cpu: cpu)
        seen[cpu] = engine_mod.compile_library(src, cc, native=True)
    assert len({portable, *seen.values()}) == 3
    monkeypatch.setenv("GFLQR_CAS_NATIVE", "0")
    assert engine_mod.compile_library(src, cc, native=True) == portable
    monkeypatch.delenv("GFLQR_CAS_NATIVE")
    monkeypatch.setattr(engine_mod, "native_target", lambda c: None)
    assert engine_mod.compile_library(src, cc, native=True) == portable
    # A target the compiler names but cannot build for: the portable library, no error.
    monkeypatch.setattr(engine_mod, "native_target", lambda c: "cpu-c")
    monkeypatch.setattr(engine_mod, "NATIVE_FLAGS", ("-march=no-such-cpu-xyz",))
    assert engine_mod.compile_library(src, cc, native=True) == portable
