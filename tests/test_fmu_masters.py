"""The exported FMUs under FMI masters nobody here wrote: libcosim and fmucontainer.

libcosim (``libcosimpy``) steps all FMUs in parallel from the values sampled at the
start of each step; ``fmucontainer`` (``fmu-manipulation-toolbox``) builds a container
FMU whose embedded master runs its FMUs in parallel or, with ``sequential``, one after
the other in the order added. Sequential must reproduce the toolkit bit for bit, parallel
must equal the toolkit master's ``jacobi`` order, and a NaN input must stop each of them
cleanly with one message and a small log.

libcosim 0.0.6 loads FMI 1 and 2 FMUs only ("Unsupported FMI version" for FMI 3), so its
tests use the FMI 2 exports.
"""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path
from typing import Any

import fmpy
import numpy as np
import pytest

from gflqr_cas import fmu
from gflqr_cas.dynamics import System
from gflqr_cas.loop import Settler, Status
from gflqr_cas.scenarios import case_arrays, training_cases

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "models" / "gflqr_planar2dof.json"
STATE = ["theta1", "theta2", "dtheta1", "dtheta2"]
#: Settled and chattering cases under a one-sample delay (0 and 87 settle, 13 and 66 time out).
PICK = (0, 13, 66, 87)
ONE_MB = 1 << 20


@pytest.fixture(scope="module")
def fmus(shipped_fmus: dict[str, Path]) -> dict[str, Path]:
    """The shipped controller and its arm as FMUs, FMI 2 and 3 (conftest: exported once)."""
    return shipped_fmus


@pytest.fixture(scope="module")
def cases() -> tuple[np.ndarray, np.ndarray]:
    return case_arrays(training_cases())


def _toolkit(fmus: dict[str, Path], system: System, version: int, order: str, i: int) -> Any:
    x0, xs = case_arrays(training_cases())
    with (
        fmu.FmuSlave(fmus[f"Ctrl{version}"]) as c,
        fmu.FmuSlave(fmus[f"Plant{version}"]) as p,
    ):
        return fmu.cosimulate(c, p, x0[i], xs[i], system.cfg.sim, order=order)  # type: ignore[arg-type]


def _run(script: str, *args: str) -> subprocess.CompletedProcess[str]:
    """A master in its own process: its whole log (C libraries' too) is what it prints."""
    return subprocess.run(
        [sys.executable, "-c", script, *args],
        capture_output=True,
        text=True,
        timeout=300,
        env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"},
    )


# ------------------------------------------------------------------ libcosim


def _libcosim(fmus: dict[str, Path], x0: np.ndarray, xs: np.ndarray, system: System) -> Any:
    """libcosim's own parallel stepping; the toolkit's stop rule on the observed states."""
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver
    from libcosimpy.CosimSlave import CosimLocalSlave

    log_output_level(CosimLogLevel.WARNING)
    ex = CosimExecution.from_step_size(round(system.cfg.sim.dt * 1e9))  # nanoseconds
    c = ex.add_local_slave(CosimLocalSlave(str(fmus["Ctrl2"]), "controller"))
    p = ex.add_local_slave(CosimLocalSlave(str(fmus["Plant2"]), "plant"))
    cv = {d.name.decode(): d.reference for d in ex.slave_variables(c)}
    pv = {d.name.decode(): d.reference for d in ex.slave_variables(p)}
    for name, value in zip(STATE, x0, strict=True):
        ex.real_initial_value(p, pv[f"{name}_0"], float(value))
    for j in range(2):
        ex.real_initial_value(c, cv[f"theta{j + 1}_ref"], float(xs[j]))
    for name in STATE:
        ex.connect_real_variables(p, pv[name], c, cv[name])
    for j in (1, 2):
        ex.connect_real_variables(c, cv[f"tau{j}"], p, pv[f"tau{j}"])
    obs = CosimObserver.create_last_value()
    ex.add_observer(obs)
    states = [np.asarray(x0, float)]
    settler = Settler(xs, system.cfg.sim)
    while settler.observe(states[-1]) is None:
        assert ex.step()
        states.append(np.array(obs.last_real_values(p, [pv[n] for n in STATE])))
    return np.array(states)


def test_libcosim_parallel_stepping_is_the_jacobi_master(
    fmus: dict[str, Path], shipped: Any, cases: Any
) -> None:
    pytest.importorskip("libcosimpy")
    _ctrl, system = shipped
    x0, xs = cases
    outcomes = []
    for i in PICK:
        got = _libcosim(fmus, x0[i], xs[i], system)
        ref = _toolkit(fmus, system, 2, "jacobi", i)
        np.testing.assert_array_equal(got, ref.states)
        outcomes.append(ref.status)
        # The sequential order is another loop: libcosim is not it.
        seq = _toolkit(fmus, system, 2, "sequential", i)
        assert seq.status == Status.SETTLED
        assert len(seq.states) != len(got) or not np.array_equal(seq.states, got)
    assert outcomes == [Status.SETTLED, Status.TIMEOUT, Status.TIMEOUT, Status.SETTLED]


LIBCOSIM_NAN = r"""
import math, sys
from libcosimpy.CosimExecution import CosimExecution
from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
from libcosimpy.CosimSlave import CosimLocalSlave
from libcosimpy._internal import get_last_error_message
log_output_level(CosimLogLevel.INFO)
ex = CosimExecution.from_step_size(16_700_000)
c = ex.add_local_slave(CosimLocalSlave(sys.argv[1], "controller"))
p = ex.add_local_slave(CosimLocalSlave(sys.argv[2], "plant"))
cv = {d.name.decode(): d.reference for d in ex.slave_variables(c)}
pv = {d.name.decode(): d.reference for d in ex.slave_variables(p)}
ex.real_initial_value(p, pv["theta1_0"], 3.0)
ex.real_initial_value(c, cv["theta1_ref"], math.nan)
for nm in ("theta1", "theta2", "dtheta1", "dtheta2"):
    ex.connect_real_variables(p, pv[nm], c, cv[nm])
for j in (1, 2):
    ex.connect_real_variables(c, cv[f"tau{j}"], p, pv[f"tau{j}"])
if sys.argv[3] == "until":
    print("until:", ex.simulate_until(10_000_000_000), flush=True)
else:  # a master that insists: a thousand steps, each refused
    print("steps ok:", sum(ex.step() for _ in range(1000)), flush=True)
print("last error:", get_last_error_message(), flush=True)
"""


@pytest.mark.parametrize("how", ["until", "steps"])
def test_libcosim_stops_cleanly_on_a_nan_input(fmus: dict[str, Path], how: str) -> None:
    pytest.importorskip("libcosimpy")
    proc = _run(LIBCOSIM_NAN, str(fmus["Ctrl2"]), str(fmus["Plant2"]), how)
    log = proc.stdout + proc.stderr
    assert proc.returncode == 0, log[-3000:]
    assert ("until: False" if how == "until" else "steps ok: 0") in log
    message = "input theta1_ref = nan is not finite at t = 0"
    assert log.count(message) == 2  # the FMU's one log line, and libcosim's last error
    # libcosim retries the failed step from the same time: the plant, which has stepped,
    # refuses each retry and says why once (one log line, and in libcosim's last error).
    assert log.count("is not the instance's time") <= 2
    assert len(log.encode()) < ONE_MB, len(log)


# ------------------------------------------------------------------ fmucontainer


def _container(fmus: dict[str, Path], version: int, sequential: bool) -> Path:
    from fmu_manipulation_toolbox.assembly import AssemblyNode

    folder = fmus[f"Ctrl{version}"].parent
    name = f"Loop{version}{'s' if sequential else 'p'}.fmu"
    if not (folder / name).exists():
        # Controller first: the sequential container steps its FMUs in this order. Ports of
        # the same name are linked (theta*, tau*); parameters and the targets are exposed.
        node = AssemblyNode(name, step_size=0.0167, sequential=sequential, auto_parameter=True)
        node.add_fmu(f"Ctrl{version}.fmu")
        node.add_fmu(f"Plant{version}.fmu")
        for port in STATE:
            node.add_output(f"Plant{version}.fmu", port, port)
        for j in (1, 2):
            node.add_output(f"Ctrl{version}.fmu", f"tau{j}", f"tau{j}")
        node.make_fmu(folder, fmi_version=version)
    return folder / name


@pytest.mark.parametrize("version", [2, 3])
@pytest.mark.parametrize("sequential", [True, False], ids=["sequential", "parallel"])
def test_fmucontainer_reproduces_the_toolkit_master(
    fmus: dict[str, Path], shipped: Any, cases: Any, version: int, sequential: bool
) -> None:
    pytest.importorskip("fmu_manipulation_toolbox")
    _ctrl, system = shipped
    x0, xs = cases
    dt = system.cfg.sim.dt
    path = _container(fmus, version, sequential)
    for i in PICK:
        start = {f"plant{version}.{n}_0": float(v) for n, v in zip(STATE, x0[i], strict=True)}
        start.update({"theta1_ref": float(xs[i][0]), "theta2_ref": float(xs[i][1])})
        res = fmpy.simulate_fmu(
            str(path), start_values=start, step_size=dt, output_interval=dt, output=STATE
        )
        ref = _toolkit(fmus, system, version, "sequential" if sequential else "jacobi", i)
        # The container runs to stopTime; compare the communication points k dt the toolkit
        # ran through (fmpy shortens the last step to land on stopTime exactly).
        whole = np.abs(res["time"] - np.arange(len(res)) * dt) < 1e-9
        m = min(ref.steps + 1, int(np.sum(whole)))
        got = np.column_stack([res[n] for n in STATE])[:m]
        np.testing.assert_array_equal(got, ref.states[:m])
        if sequential:
            assert ref.status == Status.SETTLED and m == ref.steps + 1


FMPY_NAN = r"""
import math, sys, fmpy
try:
    fmpy.simulate_fmu(sys.argv[1], start_values={"theta1_ref": math.nan}, step_size=0.0167,
                      output_interval=0.0167, debug_logging=sys.argv[2] == "1")
    print("finished")
except Exception as exc:
    print("stopped:", exc)
"""


@pytest.mark.parametrize("what", ["fmpy", "fmucontainer sequential", "fmucontainer parallel"])
@pytest.mark.parametrize("version", [2, 3])
def test_a_nan_input_stops_fmpy_and_fmucontainer_cleanly(
    fmus: dict[str, Path], what: str, version: int
) -> None:
    if what == "fmpy":
        path = fmus[f"Ctrl{version}"]
    else:
        pytest.importorskip("fmu_manipulation_toolbox")
        path = _container(fmus, version, what.endswith("sequential"))
    proc = _run(FMPY_NAN, str(path), "1")  # debug logging on: the FMU may say all it has to
    log = proc.stdout + proc.stderr
    assert proc.returncode == 0, log[-3000:]
    assert f"stopped: fmi{version}DoStep failed with status 3 (error)" in log
    assert log.count("input theta1_ref = nan is not finite at t = 0") == 1
    assert len(log.encode()) < ONE_MB, len(log)


def test_the_toolkit_master_stops_on_a_nan_input(fmus: dict[str, Path]) -> None:
    with fmu.FmuSlave(fmus["Ctrl2"]) as c:
        c.instantiate()
        fmu.setup(c, {"theta1_ref": math.nan})
        assert c.do_step(0.0, 0.0167) == 3
        # fmusim's way: retry from the last successful time, here a hundred thousand times.
        assert all(c.do_step(0.0, 0.0167) == 3 for _ in range(100_000))
        assert [m[2] for m in c.messages] == [
            "input theta1_ref = nan is not finite at t = 0: no torque computed, the run ends "
            "here (outputs keep their last values; reset or free the instance)"
        ]
