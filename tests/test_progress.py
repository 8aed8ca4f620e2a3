"""Progress output: the GA bar's time left is priced from the work generations do."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from gflqr_cas.jobs.progress import SilentBar, TerminalBar, WorkClock


def test_work_clock_prices_the_rest_at_the_work_of_a_settled_population() -> None:
    """Seven generations at 10 steps per evaluation, three bursts at 50 (a restart's
    unsettled trees): the rest is priced at the lower quartile, 10, times the
    seconds per step and the evaluations per generation."""
    clock = WorkClock(window=10)
    assert clock.remaining(5) is None
    per_eval = [10, 10, 50, 10, 10, 50, 10, 10, 50, 10]
    for w in per_eval:
        clock.add(seconds=1e-3 * 100 * w, work=100 * w, items=100)
    assert clock.remaining(5) == pytest.approx(5 * 1e-3 * 100 * 10)
    assert clock.remaining(0) == 0.0
    # Only the last ``window`` generations count: the machine's load and the
    # population change.
    for _ in range(10):
        clock.add(seconds=2.0, work=1000, items=100)
    assert clock.remaining(3) == pytest.approx(3 * 2.0)
    # A bar that counts evaluations (CMA-ES): each iteration spans its items, so the
    # rest is priced per evaluation: 0.002 s a step, 10 steps each.
    per_eval = WorkClock(window=10)
    for _ in range(10):
        per_eval.add(seconds=2.0, work=1000, items=100, span=100)
    assert per_eval.remaining(50) == pytest.approx(50 * 0.002 * 10)
    # A generation that ran nothing (nothing to learn from) is left out.
    clock.add(seconds=5.0, work=0, items=0)
    assert clock.remaining(1) == pytest.approx(2.0)


def test_terminal_bar_shows_the_predicted_time_left(capsys) -> None:
    bar = TerminalBar("GA", "gen")
    bar.update(3, 10, remaining=125.0, best="0.9")
    bar.close()
    err = capsys.readouterr().err
    assert "<02:05" in err and "3/10" in err and "best=0.9" in err


class _Bars:
    """A bar factory that keeps every bar it made."""

    def __init__(self) -> None:
        self.made: dict[str, list[tuple[int, int, float | None]]] = {}

    def __call__(self, desc: str, unit: str) -> SilentBar:
        seen = self.made.setdefault(desc, [])

        class Recording(SilentBar):
            def update(self, done, total, *, remaining=None, **postfix):  # type: ignore[no-untyped-def]
                super().update(done, total, remaining=remaining, **postfix)
                seen.append((done, total, remaining))

        return Recording(desc, unit)


def _bars_of_a_small_run(tmp_path, **settings) -> dict[str, list]:  # type: ignore[no-untyped-def]
    """Every bar update of a real training run on 3 cases, 2 islands of 4."""
    from gflqr_cas.jobs.train import TrainRequest, train

    bars = _Bars()
    request = TrainRequest(
        pop_size=4,
        islands=2,
        seed=1,
        n_cases=3,
        baseline_generations=3,
        out_dir=tmp_path / "run",
        **settings,
    )
    train(request, echo=lambda _: None, bars=bars)
    return bars.made


def test_a_training_run_gives_its_ga_bar_a_time_left(tmp_path) -> None:
    """From the second update on the bar has a prediction; at the end it is zero."""
    ga = _bars_of_a_small_run(tmp_path, preset="quick", generations=4)["GA"]
    assert [d for d, _, _ in ga] == [0, 1, 2, 3, 4]
    assert ga[0][2] is None
    left = [r for _, _, r in ga[1:]]
    assert all(r is not None and np.isfinite(r) and r >= 0 for r in left)
    assert left[-1] == 0.0 and left[0] > 0


def test_the_cma_es_bar_gets_a_time_left_too(tmp_path) -> None:
    cma = _bars_of_a_small_run(tmp_path, generations=1, cma_evaluations=120)["CMA-ES"]
    assert cma[0][2] is None and cma[-1][0] == cma[-1][1] == 120
    assert all(r is not None and r >= 0 for _, _, r in cma[1:]) and cma[-1][2] == 0.0


def test_the_evaluator_counts_the_steps_the_engine_ran() -> None:
    """``steps_run`` is the engine's own step count of every run it was asked for."""
    from gflqr_cas import SHIPPED_CONTROLLER, ClosedLoop, build_system, load_controller
    from gflqr_cas.baseline import shipped_baseline
    from gflqr_cas.scenarios import case_arrays, training_cases
    from gflqr_cas.training import Evaluator

    system = build_system()
    ctrl = load_controller(SHIPPED_CONTROLLER)
    cases = training_cases()[:4]
    full = shipped_baseline()
    assert full is not None
    # The first four rows of the shipped table: the count does not depend on them.
    rows = {f: getattr(full, f)[:4] for f in ("log10_q", "cost", "ts", "iac", "success")}
    base = dataclasses.replace(full, labels=full.labels[:4], **rows)
    ev = Evaluator(system, ctrl.shape, cases, base)
    ev(np.vstack([ctrl.genes, ctrl.genes]))
    x0, xs = case_arrays(cases)
    res = ClosedLoop.gflqr(system, ctrl.shape).engine().run(x0, xs, ctrl.vector, np.ones(4))
    assert ev.steps_run == 2 * int(res.steps.sum()) > 0
