"""Deployment settings through every job (docs/conventions.md §9).

- Measurement noise: the C loop and the Python loop give the same bits with the same
  noise array; zero noise is no noise; a study's noise is one per (seed, case, draw),
  the same for both controllers.
- Training for a range of delays: the score is exactly the mean of the single-delay
  scores, each against its own baseline; the flags reach config.json, the baselines,
  the controller file and the FMU description, and a resume refuses a change.
- Robustness under a one-sample delay on the nominal plant reproduces the settled
  counts benchmarks/deployment.py measures with the engine directly.
"""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from gflqr_cas.artifacts import load_controller
from gflqr_cas.baseline import Baseline, BaselineSettings, baseline_key, compute_baseline
from gflqr_cas.cli import main
from gflqr_cas.config import SimConfig
from gflqr_cas.loop import ClosedLoop
from gflqr_cas.scenarios import case_arrays, measurement_noise, parameter_draws, training_cases
from gflqr_cas.training import Evaluator

ROOT = Path(__file__).resolve().parents[1]
CTRL = str(ROOT / "models/gflqr_planar2dof.json")
COLUMNS = ("status", "steps", "ts", "cost", "iac", "tau_var", "cold_solves", "cost_smooth")


@pytest.fixture(scope="module")
def shipped(system):
    cases = training_cases()
    ctrl = load_controller(CTRL)
    base = compute_baseline(system, cases)
    return cases, ctrl, base


# ------------------------------------------------------------------- measurement noise


@pytest.mark.parametrize("law", ["static_q", "gflqr"])
def test_noise_c_equals_python_bit_for_bit(system, shipped, law) -> None:
    cases, ctrl, base = shipped
    idx = [5, 50]
    x0, xs = case_arrays([cases[i] for i in idx])
    if law == "gflqr":
        loop, params = ClosedLoop.gflqr(system, ctrl.shape), np.tile(ctrl.vector, (2, 1))
    else:
        loop, params = ClosedLoop.static_q(system), 10.0 ** base.log10_q[idx]
    loop = loop.with_sim(delay_steps=1, settling="hold")
    plant = parameter_draws(2, 0.1, seed=3)
    noise = measurement_noise(7, 0, range(2), loop.settings.max_run, (0.002, 0.02))
    batch = loop.engine().run(x0, xs, params, plant, n_traj=2, noise=noise)
    clean = loop.engine().run(x0, xs, params, plant)
    assert not np.array_equal(batch.cost, clean.cost)  # the noise reached the law
    for i in range(2):
        ref = loop.simulate(x0[i], xs[i], params[i], plant[i], noise=noise[i])
        got = batch.run(i)
        assert (got.status, got.steps) == (ref.status, ref.steps)
        for col in ("ts", "cost", "iac", "tau_var", "cost_smooth", "cold_solves"):
            assert np.array_equal(getattr(got, col), getattr(ref, col)), col
        assert np.array_equal(got.states, ref.states)
        assert np.array_equal(got.torques, ref.torques)


def test_zero_noise_is_no_noise(system, shipped) -> None:
    cases, ctrl, _ = shipped
    x0, xs = case_arrays(cases)
    loop = ClosedLoop.gflqr(system, ctrl.shape).with_sim(delay_steps=1)
    eng = loop.engine()
    zero = np.zeros((len(cases), eng.max_run, 4))
    a = eng.run(x0, xs, ctrl.vector, np.ones(4))
    b = eng.run(x0, xs, ctrl.vector, np.ones(4), noise=zero)
    for col in COLUMNS:
        assert np.array_equal(getattr(a, col), getattr(b, col)), col
    with pytest.raises(ValueError, match="noise must have shape"):
        eng.run(x0, xs, ctrl.vector, np.ones(4), noise=zero[:, :10])


def test_noise_is_one_per_seed_case_and_draw() -> None:
    sigma = (0.001, 0.01)
    whole = measurement_noise(4, 9, range(6), 719, sigma)
    # Chunking and the horizon do not change a draw's noise.
    assert np.array_equal(measurement_noise(4, 9, range(2, 5), 599, sigma), whole[2:5, :599])
    assert not np.array_equal(whole[0], whole[1])
    assert not np.array_equal(measurement_noise(4, 8, range(6), 719, sigma), whole)
    many = measurement_noise(0, 0, range(50), 719, sigma).reshape(-1, 4)
    assert np.allclose(many.std(axis=0), [0.001, 0.001, 0.01, 0.01], rtol=0.03)
    assert np.allclose(many.mean(axis=0), 0.0, atol=3e-4)


def test_a_study_gives_both_controllers_the_same_noise(tmp_path, monkeypatch) -> None:
    import gflqr_cas.robustness as rob

    seen: list[np.ndarray] = []

    def spy(*args: Any, **kwargs: Any) -> np.ndarray:
        out = measurement_noise(*args, **kwargs)
        seen.append(out)
        return out

    monkeypatch.setattr(rob, "measurement_noise", spy)
    study = tmp_path / "noise"
    args = ["robustness", CTRL, "--draws-per-case", "2", "--noise", "0.001,0.01"]
    assert main([*args, "--out", str(study)]) == 0
    assert len(seen) == 2 * 88
    for g, lq in zip(seen[0::2], seen[1::2], strict=True):
        assert np.array_equal(g, lq)
    meta = json.loads((study / "study.json").read_text())
    assert meta["settings"]["noise"] == [0.001, 0.01]
    stats = json.loads((study / "statistics.json").read_text())
    assert stats["deployment"]["noise"] == [0.001, 0.01]
    text = (study / "statistics.txt").read_text()
    assert "noise σ = 0.001 rad, 0.01 rad/s" in text


# ------------------------------------------------------------------- a range of delays


def _sub_baseline(base: Baseline, n: int, scale: float = 1.0) -> Baseline:
    return replace(
        base,
        log10_q=base.log10_q[:n],
        cost=base.cost[:n] * scale,
        ts=base.ts[:n],
        iac=base.iac[:n],
        success=base.success[:n],
        labels=base.labels[:n],
    )


def test_two_delay_score_is_the_mean_of_the_single_delay_scores(system, shipped) -> None:
    cases, ctrl, base = shipped
    few = cases[:4]
    b0, b1 = _sub_baseline(base, 4), _sub_baseline(base, 4, scale=1.3)
    g = ClosedLoop.gflqr(system, ctrl.shape)
    g1 = g.with_sim(delay_steps=1)
    genes = np.stack([ctrl.genes, ctrl.genes[::-1] % 3])
    e0 = Evaluator(system, ctrl.shape, few, b0)
    e1 = Evaluator(system, ctrl.shape, few, b1, engine=g1.engine())
    both = Evaluator(system, ctrl.shape, few, None, conditions=[(g, b0), (g1, b1)])
    assert np.array_equal(both(genes), (e0(genes) + e1(genes)) / 2)
    assert np.array_equal(both.ratios(genes), np.hstack([e0.ratios(genes), e1.ratios(genes)]))
    # One condition is the Evaluator it always was.
    assert np.array_equal(
        Evaluator(system, ctrl.shape, few, None, conditions=[(g, b0)])(genes), e0(genes)
    )


def test_train_flags_reach_the_run_and_resume_refuses_a_change(
    shipped, tmp_path, capsys, monkeypatch
) -> None:
    import gflqr_cas.jobs.train as jt

    _, _, base = shipped
    seen: list[SimConfig] = []

    def fake(system: Any, cases: list[Any], settings: Any, **kwargs: Any) -> Baseline:
        seen.append(system.cfg.sim)
        return _sub_baseline(base, len(cases), 1.0 + system.cfg.sim.delay_steps)

    monkeypatch.setattr(jt, "computed_baseline", fake)
    run = tmp_path / "run"
    args = ["train", "--cases", "2", "--pop-size", "4", "--islands", "1", "--generations", "1"]
    args += ["--cma-evaluations", "0"]
    args += ["--delay-steps", "0,1", "--settling", "hold", "--hold-time", "1.5"]
    assert main([*args, "--out", str(run)]) == 0
    out = capsys.readouterr().out
    assert "deployment settings: delay_steps 0, 1, settling = hold (hold_time 1.5 s)" in out
    # One baseline per delay, each optimised under its own settings.
    assert [(s.delay_steps, s.settling, s.hold_time) for s in seen] == [
        (0, "hold", 1.5),
        (1, "hold", 1.5),
    ]
    config = json.loads((run / "config.json").read_text())
    assert config["delay_steps"] == [0, 1]
    assert config["config"]["sim"]["settling"] == "hold"
    assert config["config"]["sim"]["hold_time"] == 1.5
    assert (run / "baseline.json").is_file() and (run / "baseline-delay1.json").is_file()
    ctrl = load_controller(run / "best_controller.json")
    assert ctrl.training["delay_steps"] == [0, 1]
    assert (ctrl.config.sim.settling, ctrl.config.sim.hold_time) == ("hold", 1.5)
    summary = json.loads((run / "summary.json").read_text())
    assert summary["cases"] == 4 and [c["delay_steps"] for c in summary["conditions"]] == [0, 1]
    per = [c["score"] for c in summary["conditions"]]
    assert summary["score"] == pytest.approx(sum(per) / 2, rel=1e-12)
    # The controller's FMU description states the range.
    from gflqr_cas.fmu.layout import deployment_settings, deployment_text

    dep = deployment_settings(ctrl.config.sim, ctrl.training["delay_steps"])
    assert dep["delaySteps"] == "0,1" and dep["masterOrder"] == "sequential or parallel"
    assert "delays 0, 1 samples at once: either order" in deployment_text(dep)
    # A resume goes on as it was, and refuses a changed condition.
    for flags, key in (
        (["--delay-steps", "1"], "delay_steps"),
        (["--settling", "first"], "settling"),
        (["--hold-time", "2"], "hold_time"),
    ):
        assert main(["train", "--resume", str(run), "--generations", "2", *flags]) == 1
        assert f"its {key} is" in capsys.readouterr().err
    assert main(["train", "--resume", str(run), "--generations", "2"]) == 0
    capsys.readouterr()
    again = json.loads((run / "config.json").read_text())
    assert again["delay_steps"] == [0, 1] and again["config"]["sim"] == config["config"]["sim"]


def test_baseline_flags_give_their_own_cache_entry(system, monkeypatch) -> None:
    import gflqr_cas.jobs.baseline as jb

    seen: list[Any] = []

    class Done(Exception):
        pass

    def fake(system: Any, cases: Any, settings: Any, **kwargs: Any) -> Any:
        seen.append(system)
        raise Done

    monkeypatch.setattr(jb, "computed_baseline", fake)
    with pytest.raises(Done):
        main(["baseline", "--delay-steps", "1", "--settling", "hold"])
    sim = seen[0].cfg.sim
    assert (sim.delay_steps, sim.settling, sim.hold_time) == (1, "hold", 2.0)
    cases, settings = training_cases(), BaselineSettings()
    assert baseline_key(seen[0], cases, settings) != baseline_key(system, cases, settings)
    assert main(["baseline", "--delay-steps", "-1"]) == 1


def test_layout_single_delays_are_as_before() -> None:
    from gflqr_cas.fmu.layout import deployment_settings

    assert deployment_settings(SimConfig())["masterOrder"] == "sequential"
    assert deployment_settings(SimConfig(delay_steps=1), [1])["delaySteps"] == "1"
    assert deployment_settings(SimConfig(delay_steps=1))["masterOrder"] == "parallel"


# ------------------------------------------------------------------- robustness under delay


def test_robustness_under_delay_reproduces_the_benchmark_counts(system, shipped, tmp_path) -> None:
    """Spread 0: every draw is the nominal plant, so each case's runs all settle or none.

    The counts are benchmarks/deployment.py's (the engine on the 88 cases directly,
    the issue's 48 and 64 of 88).
    """
    cases, ctrl, base = shipped
    x0, xs = case_arrays(cases)
    g = ClosedLoop.gflqr(system, ctrl.shape).with_sim(delay_steps=1)
    s = ClosedLoop.static_q(system).with_sim(delay_steps=1)
    ng = int(g.engine().run(x0, xs, ctrl.vector, np.ones(4)).success.sum())
    ns = int(s.engine().run(x0, xs, 10.0**base.log10_q, np.ones(4)).success.sum())
    assert (ng, ns) == (48, 64)
    study = tmp_path / "delay1"
    args = ["robustness", CTRL, "--draws-per-case", "2", "--spread", "0", "--delay-steps", "1"]
    assert main([*args, "--out", str(study)]) == 0
    stats = json.loads((study / "statistics.json").read_text())
    assert stats["success"]["gflqr"] == pytest.approx(ng / 88, abs=1e-12)
    assert stats["success"]["lqr"] == pytest.approx(ns / 88, abs=1e-12)
    assert stats["deployment"]["delay_steps"] == 1
    assert "delay 1 sample(s), settling first" in stats["conditions"]


def test_deployment_table_of_four_studies_and_its_report_section(tmp_path, capsys) -> None:
    """Nominal plants (spread 0): the table holds the settled counts on the 88 cases.

    GF-LQR settles 88/88 under the paper's rule and the hold rule and 48/88 under a
    one-sample delay; the paper-rule static LQR 78/88 under hold and 64/88 under the
    delay (issue 13's figures, measured by benchmarks/deployment.py).
    """
    from gflqr_cas.jobs.report import deployment_section

    root = tmp_path / "dep"
    args = ["robustness", CTRL, "--deployment", "--draws-per-case", "1", "--spread", "0"]
    assert main([*args, "--out", str(root)]) == 0
    assert "one-sample delay" in capsys.readouterr().out
    table = json.loads((root / "deployment.json").read_text())
    got = {r["condition"]: (round(88 * r["gflqr"]), round(88 * r["lqr"])) for r in table["rows"]}
    assert got["delay1"] == (48, 64) and got["hold"][0] == 88 and got["hold"][1] == 78
    assert got["paper"][0] == 88
    noise = next(r for r in table["rows"] if r["condition"] == "noise")
    assert noise["deployment"]["noise"] == [0.001, 0.01]
    lines = "\n".join(deployment_section(root))
    assert "| one-sample delay | 54.55 % | 72.73 % |" in lines
    assert "measurement noise σ = 0.001 rad, 0.01 rad/s" in lines
    assert main([*args, "--out", str(root), "--delay-steps", "1"]) == 1
