"""``validate-fmu --master libcosim``: the controller FMU in libcosim, a third-party master.

libcosim (``libcosimpy``) steps controller and plant in parallel: a one-sample delay of
the torque. All 88 training cases of the shipped controller must equal the toolkit's
``jacobi`` master bit for bit and settle exactly where the engine under
``delay_steps = 1`` settles (its own rollouts, computed here); a controller trained for
the hold rule and a one-sample delay runs under its own rule. Without libcosimpy, or
for an FMI 3 FMU, the command says so in one line.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from gflqr_cas import fmu
from gflqr_cas.artifacts import TrainedController
from gflqr_cas.cli import main
from gflqr_cas.dynamics import System
from gflqr_cas.fmu import libcosim
from gflqr_cas.loop import ClosedLoop, Status
from gflqr_cas.scenarios import case_arrays, training_cases

pytest.importorskip("libcosimpy")

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "models" / "gflqr_planar2dof.json"
#: Cases for the slower checks: both starts, settling and chattering under the delay.
PICK = [0, 5, 13, 30, 44, 52, 66, 87]


@pytest.fixture(scope="module")
def fmus(
    shipped_fmus: dict[str, Path], tmp_path_factory: pytest.TempPathFactory
) -> dict[str, Path]:
    """The shipped controller (FMI 2 and 3) and its arm (FMI 2) from conftest, and a
    hold/delay-1 variant."""
    root = tmp_path_factory.mktemp("libcosim")
    data = json.loads(SHIPPED.read_text())
    data["settings"]["sim"].update(settling="hold", hold_time=1.0, delay_steps=1)
    hold = root / "hold_delay1.json"
    hold.write_text(json.dumps(data))
    return {**shipped_fmus, "Hold2": fmu.export_controller_file(hold, root / "Hold2.fmu", 2)}


def _engine(ctrl: TrainedController, system: System, cases: list[int] | None, **sim: Any) -> Any:
    """The engine's rollouts of the shipped tree with the given [sim] changes."""
    picked = training_cases()
    x0, xs = case_arrays(picked if cases is None else [picked[i] for i in cases])
    loop = ClosedLoop.gflqr(system, ctrl.shape).with_sim(**sim)
    return loop.engine().run(x0, xs, ctrl.vector, system.dyn.nominal_params)


def test_all_88_cases_in_libcosim_are_the_jacobi_master_and_the_delayed_engine(
    fmus: dict[str, Path], shipped: Any, capsys: pytest.CaptureFixture[str]
) -> None:
    ctrl, system = shipped
    assert main(["validate-fmu", str(fmus["Ctrl2"]), "--master", "libcosim", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["passed"] is True and out["master"] == "libcosim" and out["cases"] == 88
    for what in ("state", "torque"):
        assert out[f"max {what} deviation, libcosim vs toolkit jacobi"] == 0.0
    assert out["settling mismatches, libcosim vs toolkit jacobi"] == 0
    # The paper's first-touch rule, one sample of delay: the engine's own outcomes.
    ref = _engine(ctrl, system, None, delay_steps=1)
    settled = int(np.sum(ref.status == Status.SETTLED))
    assert out["settled, libcosim"] == f"{settled} of 88"
    assert 0 < settled < 88  # the delay costs the paper's controller cases
    for i in range(88):
        status, steps = Status(int(ref.status[i])).name.lower(), int(ref.steps[i])
        assert out[f"case {i}, libcosim"].startswith(f"{status} after {steps} steps, J = ")
    np.testing.assert_allclose(out["mean J, libcosim"], np.mean(ref.cost), rtol=1e-12)


def test_libcosim_runs_equal_the_toolkit_jacobi_master_bit_for_bit(
    fmus: dict[str, Path], shipped: Any
) -> None:
    _ctrl, system = shipped
    x0, xs = case_arrays([training_cases()[i] for i in PICK])
    sim = system.cfg.sim
    with fmu.FmuSlave(fmus["Ctrl2"]) as c, fmu.FmuSlave(fmus["Plant2"]) as p:
        for a, b in zip(x0, xs, strict=True):
            got = libcosim.cosimulate_libcosim(fmus["Ctrl2"], fmus["Plant2"], a, b, sim)
            ref = fmu.cosimulate(c, p, a, b, sim, order="jacobi")
            assert (got.status, got.steps) == (ref.status, ref.steps)
            np.testing.assert_array_equal(got.states, ref.states)
            np.testing.assert_array_equal(got.torques, ref.torques)
            assert got.cost == ref.cost
            # The sequential order is another loop: libcosim is not it.
            seq = fmu.cosimulate(c, p, a, b, sim, order="sequential")
            assert len(seq.states) != len(got.states) or not np.array_equal(seq.states, got.states)


def test_a_hold_rule_delay_one_controller_runs_under_its_own_rule(
    fmus: dict[str, Path], shipped: Any
) -> None:
    ctrl, system = shipped
    report = fmu.check_fmu(fmus["Hold2"], master="libcosim", cases=PICK, plant_fmu=fmus["Plant2"])
    assert report.ok, report.problems
    assert "settling = hold, hold_time 1 s" in report.checked[-1]
    ref = _engine(ctrl, system, PICK, delay_steps=1, settling="hold", hold_time=1.0)
    got = report.outcomes["libcosim"]
    assert [(int(s), n) for s, n, _j in got] == list(zip(ref.status, ref.steps, strict=True))
    np.testing.assert_allclose([j for *_, j in got], ref.cost, rtol=1e-12)
    # The hold rule runs past the first touch: a settled run is H = 60 samples longer.
    first = _engine(ctrl, system, PICK, delay_steps=1)
    both = (ref.status == Status.SETTLED) & (first.status == Status.SETTLED)
    assert np.any(both) and np.all(ref.steps[both] >= first.steps[both] + 60)
    # The toolkit's parallel order gives the same one-sample delay (not one more).
    jacobi = fmu.check_fmu(fmus["Hold2"], master="jacobi", cases=PICK[:3], plant_fmu=fmus["Plant2"])
    assert jacobi.ok, jacobi.problems


def test_a_refused_step_ends_as_in_the_toolkit_master(fmus: dict[str, Path], shipped: Any) -> None:
    _ctrl, system = shipped
    sim = system.cfg.sim
    ctrl, plant = fmus["Ctrl2"], fmus["Plant2"]
    # A rate of 1e300 makes the plant's first step non-finite: it discards the step.
    x0, xs = np.array([0.0, 0.0, 1e300, 0.0]), np.array([1.0, 0.0, 0.0, 0.0])
    got = libcosim.cosimulate_libcosim(ctrl, plant, x0, xs, sim)
    with fmu.FmuSlave(ctrl) as c, fmu.FmuSlave(plant) as p:
        ref = fmu.cosimulate(c, p, x0, xs, sim, order="jacobi")
        # A NaN target is the controller's Error: both masters raise, naming the input.
        with pytest.raises(fmu.FmuError, match="input theta1_ref = nan is not finite"):
            fmu.cosimulate(c, p, np.zeros(4), np.array([np.nan, 0, 0, 0]), sim, order="jacobi")
    assert (got.status, got.steps) == (ref.status, ref.steps) == (Status.NONFINITE, 1)
    np.testing.assert_array_equal(got.states, ref.states)
    np.testing.assert_array_equal(got.torques, ref.torques)
    assert got.cost == ref.cost
    with pytest.raises(fmu.FmuError, match=r"controller: .*input theta1_ref = nan is not finite"):
        libcosim.cosimulate_libcosim(ctrl, plant, np.zeros(4), np.array([np.nan, 0, 0, 0]), sim)


def test_variable_names_follow_the_joint_count(fmus: dict[str, Path], shipped: Any) -> None:
    _ctrl, system = shipped
    # A 3-joint case on the 2-joint FMUs: the names asked for are the 3-joint layout's.
    with pytest.raises(fmu.FmuError, match=r"has no variable theta3, dtheta3, tau3, theta3_ref"):
        libcosim.cosimulate_libcosim(
            fmus["Ctrl2"], fmus["Plant2"], np.zeros(6), np.ones(6), system.cfg.sim
        )


def test_an_fmi3_fmu_is_refused_in_one_line(
    fmus: dict[str, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["validate-fmu", str(fmus["Ctrl3"]), "--master", "libcosim"]) == 1
    cap = capsys.readouterr()
    assert cap.out == ""
    assert cap.err == (
        f"gflqr-cas: error: libcosim loads FMI 2 FMUs only, and '{fmus['Ctrl3']}' is FMI 3.0: "
        "export the controller with --fmi-version 2 for it\n"
    )


def test_without_libcosimpy_the_extra_is_named_in_one_line(
    fmus: dict[str, Path], monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    # None in sys.modules makes `import libcosimpy...` raise ImportError, as if absent.
    for name in [m for m in sys.modules if m == "libcosimpy" or m.startswith("libcosimpy.")]:
        monkeypatch.setitem(sys.modules, name, None)
    monkeypatch.setitem(sys.modules, "libcosimpy", None)
    assert main(["validate-fmu", str(fmus["Ctrl2"]), "--master", "libcosim"]) == 1
    cap = capsys.readouterr()
    assert cap.out == ""
    assert cap.err == (
        "gflqr-cas: error: the libcosim master needs the libcosimpy package, which is not "
        "installed: pip install 'gflqr-cas[masters]'\n"
    )
