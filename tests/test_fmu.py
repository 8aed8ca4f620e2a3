"""FMU export: fmpy validation, co-simulation against the engine, robustness of the C side."""

from __future__ import annotations

import ctypes
import math
import shutil
import subprocess
import tempfile
import threading
import zipfile
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import fmpy
import numpy as np
import pytest
from fmpy.model_description import read_build_description
from fmpy.validation import validate_fmu as fmpy_validate_fmu
from scipy.linalg import solve_continuous_are

from gflqr_cas import fmu
from gflqr_cas.artifacts import TrainedController, make_controller
from gflqr_cas.config import Config, PlantConfig
from gflqr_cas.controller import StepFunctions, gflqr_steps, static_gain_steps
from gflqr_cas.dynamics import System, build_system
from gflqr_cas.fuzzy import TreeParams, TreeShape
from gflqr_cas.genome import bid_level_values, encode, q_level_values
from gflqr_cas.loop import ClosedLoop, Status
from gflqr_cas.scenarios import case_arrays, parameter_draws, training_cases

Q_SETTLING = np.array([100.0, 100.0, 1.0, 1.0])  # settles all 88 cases on the nominal arm
VERSIONS = (2, 3)
#: Representative cases for the default run: both starts, near and far targets, +-180°.
SUBSET = (0, 4, 8, 13, 22, 31, 40, 43, 44, 52, 66, 87)
OK, DISCARD, ERROR = 0, 2, 3


def scipy_gain(system: System, xstar: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Static LQR gain from scipy's CARE (an independent reference)."""
    A, B = system.linearize(xstar)
    R = system.cfg.lqr.r * np.eye(system.n)
    P = solve_continuous_are(A, B, np.diag(q), R)
    return np.linalg.solve(R, B.T @ P)


@pytest.fixture(scope="module")
def cases() -> tuple[np.ndarray, np.ndarray]:
    return case_arrays(training_cases())


@pytest.fixture(scope="module")
def lqr(system: System, cases: Any) -> tuple[StepFunctions, np.ndarray]:
    """The static-gain law and one gain per case, vec(K) column-major."""
    _x0, xs = cases
    K = np.array([scipy_gain(system, x, Q_SETTLING).ravel(order="F") for x in xs])
    return static_gain_steps(system), K


@pytest.fixture(scope="module")
def gf_controller(system: System) -> TrainedController:
    """A GF-LQR tree with mixed consequents that settles all 88 cases (and uses cold fallbacks)."""
    shape = TreeShape()
    rng = np.random.default_rng(5)
    params = TreeParams(
        bid_consequents=rng.choice(bid_level_values(shape), size=(2, shape.bid_rules)),
        q_consequents=rng.choice(q_level_values(shape), size=(4, shape.q_rules)),
        log10_bounds=np.array([[1.5, 2.5], [1.5, 2.5], [-0.5, 0.5], [-0.5, 0.5]]),
    )
    return make_controller(system, shape, encode(shape, params))


class Built:
    """FMUs of this module, exported once on first use."""

    def __init__(self, root: Path, system: System, lqr: Any, gf: TrainedController) -> None:
        self.root, self.system, self.lqr, self.gf = root, system, lqr, gf
        self._cache: dict[tuple[str, int], Path] = {}

    def get(self, kind: str, version: int) -> Path:
        key = (kind, version)
        if key not in self._cache:
            path = self.root / f"{kind.upper()}{version}.fmu"
            if kind == "lqr":
                steps, K = self.lqr
                # The reference case's gain (index 66: (180,0)->(90,45)).
                fmu.export_fmu(steps, self.system, path, version, ctrl=K[66])
            elif kind == "gflqr":
                fmu.export_fmu(self.gf, self.system, path, version)
            else:
                fmu.export_plant_fmu(self.system, path, version, controller=self.gf)
            self._cache[key] = path
        return self._cache[key]


@pytest.fixture(scope="module")
def built(
    tmp_path_factory: pytest.TempPathFactory,
    system: System,
    lqr: Any,
    gf_controller: TrainedController,
) -> Built:
    return Built(tmp_path_factory.mktemp("fmus"), system, lqr, gf_controller)


def _started(path: Path, ref: tuple[float, float] = (1.5, 0.7), **start: float) -> fmu.FmuSlave:
    """A controller instance in Step Mode with the given targets."""
    s = fmu.FmuSlave(path)
    s.instantiate()
    assert s.enter_initialization(0.0) == OK
    assert s.set({"theta1_ref": ref[0], "theta2_ref": ref[1], **start}) == OK
    assert s.exit_initialization() == OK
    return s


STATE = ("theta1", "theta2", "dtheta1", "dtheta2")


def _step(s: fmu.FmuSlave, t: float, x: Any, h: float = 0.0167) -> int:
    assert s.set(dict(zip(STATE, map(float, x), strict=True))) == OK
    return s.do_step(t, h)


# ------------------------------------------------------------------ validation, archive


@pytest.mark.parametrize("version", VERSIONS)
@pytest.mark.parametrize("kind", ["lqr", "gflqr", "plant"])
def test_fmpy_validation_is_clean(built: Built, kind: str, version: int) -> None:
    assert fmpy_validate_fmu(str(built.get(kind, version))) == []


@pytest.mark.parametrize("version", VERSIONS)
def test_archive_layout_sources_and_resources(built: Built, version: int) -> None:
    path = built.get("gflqr", version)
    md = fmpy.read_model_description(str(path))
    ident = md.coSimulation.modelIdentifier
    platform = "linux64" if version == 2 else "x86_64-linux"
    names = set(zipfile.ZipFile(path).namelist())
    assert f"binaries/{platform}/{ident}.so" in names
    assert {"resources/reference.csv", "resources/controller.json"} <= names
    if version == 2:
        files = md.buildConfigurations[0].sourceFileSets[0].sourceFiles
    else:
        assert "sources/buildDescription.xml" in names
        files = read_build_description(str(path))[0].sourceFileSets[0].sourceFiles
    assert set(files) == {f"fmi{version}Functions.c", "instance.c", "controller_model.c", "law.c"}
    assert {f"sources/{f}" for f in files} <= names
    # FMI headers are the importer's: not shipped, not in the repository.
    assert not any(n.endswith(("fmi2Functions.h", "fmi3Functions.h")) for n in names)
    assert not list(fmu.export_dir().rglob("fmi*Functions.h"))


def test_every_variable_has_a_unit_and_tree_parameters_are_fixed(built: Built) -> None:
    md = fmpy.read_model_description(str(built.get("gflqr", 2)))
    by_name = {v.name: v for v in md.modelVariables}
    assert all(v.unit for v in md.modelVariables)
    assert by_name["theta1"].unit == "rad" and by_name["dtheta2"].unit == "rad/s"
    assert by_name["tau1"].unit == "N.m" and by_name["q3"].unit == "1"
    assert by_name["tau1_max"].variability == "tunable"
    assert float(by_name["tau1_max"].start) == 400.0 and float(by_name["tau2_max"].start) == 150.0
    tree = [v for v in md.modelVariables if v.name.startswith("tree.")]
    assert len(tree) == TreeShape().n_params
    assert all(v.causality == "parameter" and v.variability == "fixed" for v in tree)
    assert [o.variable.name for o in md.outputs] == [
        "tau1",
        "tau2",
        "bid1",
        "bid2",
        "q1",
        "q2",
        "q3",
        "q4",
        "u1",
        "u2",
    ]
    assert float(md.defaultExperiment.stepSize) == 0.0167


def test_each_export_has_its_own_token(built: Built, system: System, tmp_path: Path) -> None:
    steps, K = built.lqr
    again = fmu.export_fmu(steps, system, tmp_path / "LQR2.fmu", 2, ctrl=K[66])
    a = fmpy.read_model_description(str(built.get("lqr", 2))).guid
    b = fmpy.read_model_description(str(again)).guid
    assert a != b and a.startswith("{") and len(a) == 38


@pytest.mark.parametrize("version", VERSIONS)
def test_binary_depends_only_on_libc_libm_and_the_loader(
    built: Built, version: int, tmp_path: Path
) -> None:
    path = built.get("gflqr", version)
    md = fmpy.read_model_description(str(path))
    unzip = Path(fmpy.extract(str(path), tmp_path))
    deps = fmu.library_dependencies(fmu.library_path(unzip, md))
    names = {Path(d).name.split(".so")[0] for d in deps}
    assert names <= {"linux-vdso", "libc", "libm", "ld-linux-x86-64"}, deps
    assert {"libc", "libm"} <= names


@pytest.mark.parametrize("kind", ["gflqr", "plant"])
def test_no_absolute_build_paths_in_the_archive(built: Built, kind: str) -> None:
    for version in VERSIONS:
        path = built.get(kind, version)
        assert fmu.archive_paths(path) == []
        with zipfile.ZipFile(path) as zf:
            for name in zf.namelist():
                data = zf.read(name)
                # The build ran in a temporary gflqr-fmu-* directory: no trace of it.
                assert b"gflqr-fmu-" not in data, name
                assert b"/tmp/" not in data, name


def test_the_path_check_finds_a_leaked_build_directory(built: Built, tmp_path: Path) -> None:
    leaky = tmp_path / "leaky.fmu"
    with zipfile.ZipFile(built.get("lqr", 2)) as src, zipfile.ZipFile(leaky, "w") as dst:
        for name in src.namelist():
            data = src.read(name)
            if name == "sources/law.c":
                data += b"\n/* built in /tmp/gflqr-fmu-abc123/sources */\n"
            dst.writestr(name, data)
    assert fmu.archive_paths(leaky) == [
        "sources/law.c contains the absolute path '/tmp/gflqr-fmu-abc123'",
        f"sources/law.c contains the absolute path '{tempfile.gettempdir()}'",
    ]


def test_validate_fmu_returns_a_failing_status(built: Built, tmp_path: Path) -> None:
    from gflqr_cas.cli import cli

    leaky = tmp_path / "leaky.fmu"
    with zipfile.ZipFile(built.get("lqr", 2)) as src, zipfile.ZipFile(leaky, "w") as dst:
        for name in src.namelist():
            extra = b"/* /tmp/gflqr-fmu-x/ */" if name == "sources/law.c" else b""
            dst.writestr(name, src.read(name) + extra)
    args = ["validate-fmu", str(leaky)]
    assert cli.main(args=args, prog_name="gflqr-cas", standalone_mode=False) == 1
    args = ["validate-fmu", str(built.get("lqr", 2))]
    assert cli.main(args=args, prog_name="gflqr-cas", standalone_mode=False) == 0


@pytest.mark.parametrize("version", VERSIONS)
def test_shipped_sources_rebuild_to_the_same_fmu(
    built: Built, version: int, tmp_path: Path
) -> None:
    """A source FMU: compile what the XML lists with the FMI headers and the same results follow."""
    path = built.get("lqr", version)
    md = fmpy.read_model_description(str(path))
    unzip = Path(fmpy.extract(str(path), tmp_path / "x"))
    files = (
        (md.buildConfigurations[0] if version == 2 else read_build_description(str(unzip))[0])
        .sourceFileSets[0]
        .sourceFiles
    )
    lib = fmu.library_path(unzip, md)
    lib.unlink()
    cc = shutil.which("cc") or shutil.which("gcc")
    assert cc, "a C compiler is needed"
    subprocess.run(
        [
            cc,
            "-O2",
            "-std=c99",
            "-shared",
            "-fPIC",
            "-ffp-contract=off",
            "-I",
            str(unzip / "sources"),
            "-I",
            str(fmu.fmi_headers_dir(version)),
            "-o",
            str(lib),
            *[str(unzip / "sources" / f) for f in files],
            "-lm",
        ],
        check=True,
    )
    rebuilt = tmp_path / "rebuilt.fmu"
    with zipfile.ZipFile(rebuilt, "w") as zf:
        for f in unzip.rglob("*"):
            if f.is_file():
                zf.write(f, f.relative_to(unzip).as_posix())
    steps, K = built.lqr
    report = fmu.check_fmu(rebuilt, built.system, steps, ctrl=K[66], cases=SUBSET[:3])
    assert report.ok, report.problems


# ------------------------------------------------------------------ co-simulation


@pytest.mark.parametrize("version", VERSIONS)
def test_cosimulation_reproduces_engine_on_all_88_cases(built: Built, version: int) -> None:
    """Controller FMU + plant FMU and controller FMU + system.rk4, against Engine rollouts."""
    report = fmu.check_fmu(built.get("gflqr", version))
    assert report.ok, report.problems
    assert report.n_cases == 88
    loops = ("plant FMU vs engine", "system.rk4 vs engine")
    for name in (*loops, "reference.csv"):
        assert report.max_state_deviation[name] <= 1e-9
        assert report.max_torque_deviation[name] <= 1e-9
    assert report.settling_mismatches == dict.fromkeys(loops, 0)


@pytest.mark.parametrize("version", VERSIONS)
def test_the_controller_says_what_it_was_trained_for(built: Built, version: int) -> None:
    """Settling rule, delay and master order: in the description and a vendor annotation."""
    import xml.etree.ElementTree as ET

    path = built.get("gflqr", version)
    root = ET.fromstring(zipfile.ZipFile(path).read("modelDescription.xml"))
    text = root.get("description") or ""
    assert "settling = first (first touch of the band), delay 0 samples" in text
    assert "co-simulate it sequentially" in text
    found = root.findall(
        ".//VendorAnnotations/Tool[@name='gflqr-cas']/Deployment"
        if version == 2
        else ".//Annotations/Annotation[@type='org.gflqr-cas.deployment']/Deployment"
    )
    assert len(found) == 1
    assert found[0].attrib == {
        "settling": "first",
        "delaySteps": "0",
        "masterOrder": "sequential",
        "stepSize": "0.0167",
    }
    plant = ET.fromstring(zipfile.ZipFile(built.get("plant", version)).read("modelDescription.xml"))
    assert plant.find(".//Deployment") is None


def _delayed_loop(system: System, steps: StepFunctions, ctrl: Any, x0: Any, xs: Any) -> Any:
    """An independent one-sample-delay loop: the plant applies the previous torque (0 first)."""
    sim = system.cfg.sim
    x, applied, mem = np.array(x0, float), np.zeros(system.n), np.zeros(steps.n_mem)
    states, torques = [x.copy()], []
    for k in range(sim.max_steps + 1):
        if not np.all(np.isfinite(x)) or np.max(np.abs(x - xs)) <= sim.tol or k == sim.max_steps:
            break
        ok = 0.0
        if k > 0:
            _xn, tau, mem_n, ok, _aux = steps.rest(x, xs, ctrl, np.ones(4), mem)
        if k == 0 or float(ok) == 0.0:
            _xn, tau, mem_n, ok, _aux = steps.first(x, xs, ctrl, np.ones(4), mem)
        assert float(ok) != 0.0
        mem = np.asarray(mem_n).ravel()
        torques.append(applied.copy())
        x = np.asarray(system.rk4(x, applied, np.ones(4))).ravel()
        applied = np.asarray(tau).ravel()
        states.append(x.copy())
    return np.array(states), np.array(torques)


@pytest.mark.parametrize("version", VERSIONS)
def test_jacobi_master_applies_each_torque_one_sample_late(
    built: Built, cases: Any, version: int
) -> None:
    system = built.system
    x0, xs = cases
    steps = gflqr_steps(system, built.gf.shape)
    with (
        fmu.FmuSlave(built.get("gflqr", version)) as ctrl,
        fmu.FmuSlave(built.get("plant", version)) as plant,
    ):
        for i in SUBSET[:4]:
            run = fmu.cosimulate(ctrl, plant, x0[i], xs[i], system.cfg.sim, order="jacobi")
            rk4 = fmu.cosimulate(ctrl, system, x0[i], xs[i], system.cfg.sim, order="jacobi")
            seq = fmu.cosimulate(ctrl, plant, x0[i], xs[i], system.cfg.sim)
            states, torques = _delayed_loop(system, steps, built.gf.vector, x0[i], xs[i])
            assert run.steps == rk4.steps == len(torques)
            np.testing.assert_array_equal(run.states, rk4.states)
            np.testing.assert_allclose(run.states, states, rtol=0, atol=1e-9)
            np.testing.assert_allclose(run.torques, torques, rtol=0, atol=1e-9)
            assert np.all(run.torques[0] == 0.0)
            # The torque computed from x0 (the sequential master's first) is applied second.
            np.testing.assert_array_equal(run.torques[1], seq.torques[0])
            assert run.steps != seq.steps or not np.array_equal(run.states, seq.states)
            # The cost is the toolkit's: Ts + sum(IAC / tau_max).
            if run.status == Status.SETTLED:
                iac = np.abs(run.torques).sum(axis=0) * system.cfg.sim.dt
                expected = run.steps * system.cfg.sim.dt + np.sum(iac / system.tau_max)
                assert run.cost == pytest.approx(expected, rel=1e-12)


@pytest.mark.parametrize("version", VERSIONS)
def test_jacobi_check_reports_outcomes_and_compares_with_a_given_reference(
    built: Built, version: int
) -> None:
    system = built.system
    steps = gflqr_steps(system, built.gf.shape)
    pick = list(SUBSET[:3])

    def delayed(x0: Any, xs: Any) -> Any:
        runs = [
            _delayed_loop(system, steps, built.gf.vector, a, b) for a, b in zip(x0, xs, strict=True)
        ]
        m = max(len(r[0]) for r in runs)
        pad = np.full((len(runs), m, 4), np.nan)
        tq = np.full((len(runs), m, 2), np.nan)
        for j, (st, t) in enumerate(runs):
            pad[j, : len(st)] = st
            tq[j, : len(t)] = t
        status = [
            0 if np.max(np.abs(st[-1] - b)) <= system.cfg.sim.tol else 1
            for (st, _), b in zip(runs, xs, strict=True)
        ]
        return SimpleNamespace(
            steps=np.array([len(t) for _, t in runs]),
            status=np.array(status),
            states=pad,
            torques=tq,
        )

    path = built.get("gflqr", version)
    # By default the parallel order is compared with the engine under a one-sample delay.
    alone = fmu.check_fmu(path, master="jacobi", cases=pick)
    assert alone.ok, alone.problems
    name = "plant FMU, jacobi vs engine with delay_steps = 1"
    assert set(alone.outcomes) == {name, "system.rk4, jacobi vs engine with delay_steps = 1"}
    assert alone.max_state_deviation[name] == 0.0
    summary = alone.summary()
    assert summary["master"] == "jacobi"
    status, n_steps, cost = alone.outcomes[name][2]
    assert summary[f"case 2, {name}"] == (
        f"{status.name.lower()} after {n_steps} steps, J = {cost:.6g}"
    )
    assert len(alone.outcomes[name]) == 3
    compared = fmu.check_fmu(path, master="jacobi", cases=pick, reference=delayed)
    assert compared.ok, compared.problems
    assert compared.max_state_deviation["plant FMU, jacobi vs reference"] <= 1e-9
    assert compared.settling_mismatches["system.rk4, jacobi vs reference"] == 0
    with pytest.raises(fmu.FmuError, match="master must be one of"):
        fmu.check_fmu(path, master="gauss")  # type: ignore[arg-type]


@pytest.mark.parametrize("version", VERSIONS)
def test_static_lqr_with_per_case_gains_as_parameters(
    built: Built, cases: Any, version: int
) -> None:
    """The gains are fixed parameters: set per case, all 88 runs match the engine exactly."""
    system = built.system
    steps, K = built.lqr
    x0, xs = cases
    ref = ClosedLoop.from_steps(system, steps).engine().run(x0, xs, K, np.ones(4), n_traj=88)
    assert ref.states is not None and ref.torques is not None
    with (
        fmu.FmuSlave(built.get("lqr", version)) as ctrl,
        fmu.FmuSlave(built.get("plant", version)) as plant,
    ):
        for i in range(len(x0)):
            start = {f"ctrl[{j + 1}]": float(v) for j, v in enumerate(K[i])}
            run = fmu.cosimulate(ctrl, plant, x0[i], xs[i], system.cfg.sim, start=start)
            assert run.status == Status.SETTLED
            assert run.steps == ref.steps[i]
            np.testing.assert_allclose(
                run.states, ref.states[i, : run.steps + 1], rtol=0, atol=1e-9
            )
            np.testing.assert_allclose(run.torques, ref.torques[i, : run.steps], rtol=0, atol=1e-9)


def test_perturbed_plant_parameters_match_the_engine(built: Built, cases: Any) -> None:
    system = built.system
    x0, xs = cases
    pick = list(SUBSET[:6])
    plants = parameter_draws(len(pick), 0.10, seed=7)
    steps = gflqr_steps(system, built.gf.shape)
    ref = ClosedLoop.from_steps(system, steps).engine().run(
        x0[pick], xs[pick], built.gf.vector, plants, n_traj=len(pick)
    )
    assert ref.states is not None
    with fmu.FmuSlave(built.get("gflqr", 3)) as ctrl, fmu.FmuSlave(built.get("plant", 3)) as plant:
        for j, i in enumerate(pick):
            run = fmu.cosimulate(ctrl, plant, x0[i], xs[i], system.cfg.sim, plant_params=plants[j])
            assert run.steps == ref.steps[j] and int(run.status) == int(ref.status[j])
            np.testing.assert_allclose(
                run.states, ref.states[j, : run.steps + 1], rtol=0, atol=1e-9
            )


def test_tau_max_is_a_real_parameter(built: Built, cases: Any, tmp_path: Path) -> None:
    """Lower limits in the FMU give the law trained with those limits, not a re-clip."""
    low = (250.0, 90.0)
    system = built.system
    low_system = build_system(Config(plant=PlantConfig(tau_max=low)))
    x0, xs = cases
    i = 66
    steps = gflqr_steps(low_system, built.gf.shape)
    ref = ClosedLoop.from_steps(low_system, steps).engine().run(
        x0[i], xs[i], built.gf.vector, np.ones(4), n_traj=1
    )
    assert ref.torques is not None
    with fmu.FmuSlave(built.get("gflqr", 2)) as ctrl:
        run = fmu.cosimulate(
            ctrl,
            system,
            x0[i],
            xs[i],
            system.cfg.sim,
            start={"tau1_max": low[0], "tau2_max": low[1]},
        )
        nominal = fmu.cosimulate(ctrl, system, x0[i], xs[i], system.cfg.sim)
    assert run.steps == ref.steps[0]
    np.testing.assert_allclose(run.torques, ref.torques[0, : run.steps], rtol=0, atol=1e-9)
    assert np.max(np.abs(run.torques[:, 0])) == low[0]
    assert run.steps != nominal.steps


def test_check_reports_a_controller_that_is_not_the_exported_one(built: Built) -> None:
    steps, K = built.lqr
    problems = fmu.validate_fmu(
        built.get("lqr", 2), built.system, steps, ctrl=K[0], cases=SUBSET[:2]
    )
    assert any("deviation" in p or "ended" in p for p in problems), problems


@pytest.mark.parametrize("version", VERSIONS)
def test_plant_fmu_is_the_toolkits_rk4_for_any_step_size(
    built: Built, version: int, rng: np.random.Generator
) -> None:
    system = built.system
    dt = system.cfg.sim.dt
    p = rng.uniform(0.9, 1.1, 4)
    x = np.array([0.3, -1.2, 0.5, -0.4])
    names = dict(
        zip(("mass_scale1", "mass_scale2", "length_scale1", "length_scale2"), p, strict=True)
    )
    names.update({f"{n}_0": v for n, v in zip(STATE, x, strict=True)})
    # The remainder of a step that is not a whole number of dt: RK4 of that length.
    _fixed, rk4h = fmu.plant_functions(system)
    with fmu.FmuSlave(built.get("plant", version)) as plant:
        plant.instantiate()
        fmu.setup(plant, names)
        np.testing.assert_array_equal(plant.get(STATE), x)
        t = 0.0
        for h in (dt, dt, 3 * dt, 0.5 * dt, 2.5 * dt):
            tau = rng.uniform(-100, 100, 2)
            assert plant.set({"tau1": tau[0], "tau2": tau[1]}) == OK
            assert plant.do_step(t, h) == OK
            n_whole = math.floor(h / dt + 0.5)
            if abs(h - n_whole * dt) > 1e-9 * h:
                n_whole = math.floor(h / dt)
            for _ in range(n_whole):
                x = np.asarray(system.rk4(x, tau, p)).ravel()
            if h - n_whole * dt > 0 and abs(h - n_whole * dt) > 1e-9 * h:
                x = np.asarray(rk4h(x, tau, p, h - n_whole * dt)).ravel()
            np.testing.assert_allclose(plant.get(STATE), x, rtol=0, atol=1e-12)
            t += h


# ------------------------------------------------------------------ calling sequence


@pytest.mark.parametrize("version", VERSIONS)
def test_calling_sequence_is_enforced_with_logged_errors(built: Built, version: int) -> None:
    f = f"fmi{version}"
    with fmu.FmuSlave(built.get("lqr", version)) as s:
        s.instantiate()
        assert s.do_step(0.0, 0.0167) == ERROR
        assert "not allowed in Instantiated" in s.last_message()
        assert s.get_buffer(s.refs(["tau1"]), s.buffer(1)) == ERROR  # no get before init
        assert s.exit_initialization() == ERROR
        assert s.enter_initialization(0.0) == OK
        assert s.enter_initialization(0.0) == ERROR
        assert s.exit_initialization() == OK
        # Step sizes and communication points.
        for h in (-0.0167, 0.0, math.nan, math.inf):
            assert _step(s, 0.0, [0.1, 0.2, 0, 0], h) == ERROR
            assert "communicationStepSize must be positive" in s.last_message()
        assert _step(s, 0.5, [0.1, 0.2, 0, 0]) == ERROR
        assert "is not the instance's time" in s.last_message()
        # Value references: unknown, NULL with a count, an output, time, a fixed parameter.
        bad = s.buffer(1)
        assert s.get_buffer((ctypes.c_uint * 1)(99999), bad) == ERROR
        assert "unknown value reference 99999" in s.last_message()
        null_args = (None, 2, bad) if version == 2 else (None, 2, bad, 2)
        assert s.call(f"{f}GetReal" if version == 2 else f"{f}GetFloat64", *null_args) == ERROR
        assert "valueReferences is NULL" in s.last_message()
        assert (
            s.call(
                f"{f}SetReal" if version == 2 else f"{f}SetFloat64",
                s.refs(["theta1"]),
                1,
                None,
                *([] if version == 2 else [1]),
            )
            == ERROR
        )
        assert "values is NULL" in s.last_message()
        assert s.set({"tau1": 1.0}) == ERROR
        assert "tau1 (value reference" in s.last_message() and "is an output" in s.last_message()
        assert s.set({"time": 1.0}) == ERROR
        assert s.set({"ctrl[1]": 1.0}) == ERROR
        assert "fixed parameter" in s.last_message()
        assert s.set({"tau1_max": -5.0}) == ERROR
        assert "must be positive" in s.last_message()
        assert s.set({"tau1_max": 300.0}) == OK  # tunable: fine between steps
        # A refused call changed nothing: the instance still steps from t = 0.
        assert _step(s, 0.0, [0.1, 0.2, 0, 0]) == OK
        assert s.terminate() == OK
        assert s.do_step(0.0167, 0.0167) == ERROR
        assert "not allowed in Terminated" in s.last_message()
        assert all(m[0] == ERROR for m in s.messages)
        assert all(m[1] == "logStatusError" for m in s.messages)


def test_wrong_token_and_model_exchange_are_refused(built: Built) -> None:
    path = built.get("lqr", 2)
    with fmu.FmuSlave(path) as s:
        s.md.guid = "{not-this-fmu}"
        with pytest.raises(fmu.FmuError):
            s.instantiate()
        s.md.guid = fmpy.read_model_description(str(path)).guid
        assert (
            s.fmu.fmi2Instantiate(
                b"me", 0, s.md.guid.encode(), b"", ctypes.byref(s._callbacks), 0, 1
            )
            is None
        )
        assert "co-simulation only" in s.last_message()
    with fmu.FmuSlave(built.get("lqr", 3)) as s:
        s.md.guid = "{not-this-fmu}"
        with pytest.raises(fmu.FmuError):
            s.instantiate()
        assert "instantiation token does not match" in s.last_message()


@pytest.mark.parametrize("version", VERSIONS)
def test_unknown_log_category_is_an_error(built: Built, version: int) -> None:
    with fmu.FmuSlave(built.get("lqr", version)) as s:
        s.instantiate()
        cats = (ctypes.c_char_p * 1)(b"logNoSuchThing")
        assert s.call(f"fmi{version}SetDebugLogging", True, 1, cats) == ERROR
        assert "unknown log category 'logNoSuchThing'" in s.last_message()


def test_fmi3_logging_off_means_no_logger_calls(built: Built) -> None:
    with fmu.FmuSlave(built.get("lqr", 3)) as s:
        s.instantiate(logging_on=False)
        assert s.do_step(0.0, 0.0167) == ERROR
        assert s.messages == []


# ------------------------------------------------------------------ NaN inputs


@pytest.mark.parametrize("version", VERSIONS)
@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_input_never_gives_a_torque_with_status_ok(
    built: Built, version: int, bad: float
) -> None:
    """A non-finite input ends the run: Error once, one message, then quiet refusals."""
    for name, value in (("dtheta1", bad), ("theta2_ref", bad)):
        with _started(built.get("gflqr", version)) as s:
            assert _step(s, 0.0, [0.1, 0.2, 0.0, 0.0]) == OK
            held = s.get(["tau1", "tau2", "q1"])
            x = {"theta1": 0.11, "theta2": 0.21, "dtheta1": 0.1, "dtheta2": 0.0, name: value}
            assert s.set(x) == OK  # accepted, refused by the step that would use it
            before = len(s.messages)
            assert s.do_step(0.0167, 0.0167) == ERROR
            assert len(s.messages) == before + 1
            assert s.messages[-1][:2] == (ERROR, "logStatusError")
            assert f"input {name} = {value:g} is not finite" in s.last_message()
            np.testing.assert_array_equal(s.get(["tau1", "tau2", "q1"]), held)
            assert s.get(["time"])[0] == 0.0167  # time did not advance
            if version == 2:
                last, ended = ctypes.c_double(), ctypes.c_int()
                assert s.call("fmi2GetRealStatus", 2, ctypes.byref(last)) == OK
                assert last.value == 0.0167
                assert s.call("fmi2GetBooleanStatus", 3, ctypes.byref(ended)) == OK
                assert ended.value == 1  # fmi2Terminated: a master ends instead of retrying
            # Retrying, even with fixed inputs, is refused without another word.
            for _ in range(1000):
                assert s.do_step(0.0167, 0.0167) == ERROR
            assert s.set({"theta2_ref": 0.7}) == ERROR
            assert len(s.messages) == before + 1
            assert s.terminate() == OK
            # Reset is the way back: then the instance steps like a fresh one.
            assert s.reset() == OK
            assert s.enter_initialization() == OK
            assert s.set({"theta1_ref": 1.5, "theta2_ref": 0.7}) == OK
            assert s.exit_initialization() == OK
            assert _step(s, 0.0, [0.1, 0.2, 0.0, 0.0]) == OK
            np.testing.assert_array_equal(s.get(["tau1", "tau2", "q1"]), held)


@pytest.mark.parametrize("version", VERSIONS)
def test_an_fmu_state_from_before_the_error_continues_the_run(built: Built, version: int) -> None:
    with _started(built.get("gflqr", version)) as s:
        assert _step(s, 0.0, [0.1, 0.2, 0.0, 0.0]) == OK
        state = s.get_state()
        assert _step(s, 0.0167, [math.nan, 0.2, 0.0, 0.0]) == ERROR
        s.set_state(state)  # FMI 2.0.4 §2.1.3 / FMI 3.0 §2.2.3: restore and go on
        assert _step(s, 0.0167, [0.11, 0.21, 0.1, 0.0]) == OK
        s.free_state(state)


@pytest.mark.parametrize("version", VERSIONS)
def test_logging_obeys_logging_on_and_the_selected_categories(built: Built, version: int) -> None:
    path = built.get("lqr", version)
    with fmu.FmuSlave(path) as s:
        s.instantiate(logging_on=True)
        cats = (ctypes.c_char_p * 1)(b"logStatusDiscard")
        assert s.call(f"fmi{version}SetDebugLogging", True, 1, cats) == OK
        assert s.do_step(0.0, 0.0167) == ERROR  # not in Step Mode: a logStatusError message
        # FMI 3 logs only what is selected; FMI 2 reports errors whatever is selected.
        assert len(s.messages) == (1 if version == 2 else 0)
        both = (ctypes.c_char_p * 2)(b"logStatusDiscard", b"logStatusError")
        assert s.call(f"fmi{version}SetDebugLogging", True, 2, both) == OK
        assert s.do_step(0.0, 0.0167) == ERROR
        assert s.messages[-1][1] == "logStatusError"
    with fmu.FmuSlave(path) as s:
        s.instantiate(logging_on=False)
        assert s.do_step(0.0, 0.0167) == ERROR
        assert len(s.messages) == (1 if version == 2 else 0)


@pytest.mark.parametrize("version", VERSIONS)
def test_non_finite_parameters_are_refused(built: Built, version: int) -> None:
    with fmu.FmuSlave(built.get("gflqr", version)) as s:
        s.instantiate()
        assert s.enter_initialization() == OK
        assert s.set({"tree.q1_log10_hi": math.nan}) == ERROR
        assert "tree.q1_log10_hi must be finite" in s.last_message()
        assert s.set({"tau2_max": math.nan}) == ERROR
    with fmu.FmuSlave(built.get("plant", version)) as p:
        p.instantiate()
        assert p.set({"mass_scale1": 0.0}) == ERROR
        assert p.set({"theta1_0": math.inf}) == ERROR


def test_plant_refuses_a_non_finite_torque(built: Built) -> None:
    with fmu.FmuSlave(built.get("plant", 2)) as p:
        p.instantiate()
        fmu.setup(p, {"theta1_0": 1.0})
        assert p.set({"tau1": math.nan}) == OK
        assert p.do_step(0.0, 0.0167) == ERROR
        assert "input tau1 = nan is not finite" in p.last_message()
        assert p.get(["theta1"])[0] == 1.0
        count = len(p.messages)
        assert p.do_step(0.0, 0.0167) == ERROR and len(p.messages) == count


# ------------------------------------------------------------------ reset, FMU states


def _run(s: fmu.FmuSlave, system: System, k0: int, k1: int, x: np.ndarray) -> tuple[Any, Any]:
    """Steps k0..k1-1 of a closed loop with system.rk4; the torques and the final state."""
    taus = []
    for k in range(k0, k1):
        assert _step(s, k * system.cfg.sim.dt, x) == OK
        tau = s.get(["tau1", "tau2"])
        taus.append(tau)
        x = np.asarray(system.rk4(x, tau, np.ones(4))).ravel()
    return np.array(taus), x


@pytest.mark.parametrize("version", VERSIONS)
def test_reset_returns_to_start_values(built: Built, version: int) -> None:
    system = built.system
    path = built.get("gflqr", version)
    md = fmpy.read_model_description(str(path))
    names = [v.name for v in md.modelVariables]
    x0 = np.array([math.pi, 0.0, 0.0, 0.0])
    with fmu.FmuSlave(path) as fresh:
        fresh.instantiate()
        fresh.enter_initialization()
        start_values = fresh.get(names)
    with _started(path, tau1_max=200.0) as s:
        first, _ = _run(s, system, 0, 5, x0)
        assert s.reset() == OK
        assert s.get_buffer(s.refs(["tau1"]), s.buffer(1)) == ERROR  # back in Instantiated
        assert s.enter_initialization() == OK
        np.testing.assert_array_equal(s.get(names), start_values)
        assert s.set({"theta1_ref": 1.5, "theta2_ref": 0.7, "tau1_max": 200.0}) == OK
        assert s.exit_initialization() == OK
        again, _ = _run(s, system, 0, 5, x0)
    np.testing.assert_array_equal(first, again)


@pytest.mark.parametrize("version", VERSIONS)
def test_fmu_state_and_serialisation_round_trip(built: Built, version: int) -> None:
    system = built.system
    path = built.get("gflqr", version)
    x0 = np.array([math.pi, 0.0, 0.0, 0.0])
    with _started(path) as s:
        _, x5 = _run(s, system, 0, 5, x0)
        state = s.get_state()
        blob = s.serialize(state)
        after, _ = _run(s, system, 5, 10, x5)
        s.set_state(state)
        assert s.get(["time"])[0] == pytest.approx(5 * 0.0167, abs=1e-15)
        replay, _ = _run(s, system, 5, 10, x5)
        np.testing.assert_array_equal(after, replay)
        s.free_state(state)
        # Wrong sizes or foreign bytes are refused with a message.
        with pytest.raises(fmpy.fmi1.FMICallException):
            s.deserialize(blob[:-8])
        assert "bytes, an FMU state" in s.last_message()
        with pytest.raises(fmpy.fmi1.FMICallException):
            s.deserialize(b"\0" * len(blob))
        assert "not an FMU state" in s.last_message()
    with _started(path, ref=(0.0, 0.0)) as other:  # another instance, other targets
        restored = other.deserialize(blob)
        other.set_state(restored)
        replay2, _ = _run(other, system, 5, 10, x5)
        other.free_state(restored)
    np.testing.assert_array_equal(after, replay2)


# ------------------------------------------------------------------ instances, threads, leaks


@pytest.mark.parametrize("version", VERSIONS)
def test_two_instances_alternately_are_independent(built: Built, cases: Any, version: int) -> None:
    system = built.system
    x0, xs = cases
    path = built.get("gflqr", version)
    pick = (13, 66)
    alone = []
    for i in pick:
        with fmu.FmuSlave(path) as s:
            alone.append(fmu.cosimulate(s, system, x0[i], xs[i], system.cfg.sim))
    a = _started(path, ref=(xs[pick[0]][0], xs[pick[0]][1]))
    b = _started(path, ref=(xs[pick[1]][0], xs[pick[1]][1]))
    xa, xb = x0[pick[0]].copy(), x0[pick[1]].copy()
    with a, b:
        for k in range(min(alone[0].steps, alone[1].steps)):
            t = k * system.cfg.sim.dt
            assert _step(a, t, xa) == OK and _step(b, t, xb) == OK
            ta, tb = a.get(["tau1", "tau2"]), b.get(["tau1", "tau2"])
            np.testing.assert_array_equal(ta, alone[0].torques[k])
            np.testing.assert_array_equal(tb, alone[1].torques[k])
            xa = np.asarray(system.rk4(xa, ta, np.ones(4))).ravel()
            xb = np.asarray(system.rk4(xb, tb, np.ones(4))).ravel()


@pytest.mark.parametrize("version", VERSIONS)
def test_instances_in_two_threads_are_independent(built: Built, cases: Any, version: int) -> None:
    system = built.system
    x0, xs = cases
    ctrl_path, plant_path = built.get("gflqr", version), built.get("plant", version)
    pick = [(0, 44, 13), (66, 87, 31)]

    def work(indices: tuple[int, ...]) -> list[fmu.CoSimRun]:
        with fmu.FmuSlave(ctrl_path) as c, fmu.FmuSlave(plant_path) as p:
            return [
                fmu.cosimulate(c, p, x0[i], xs[i], system.cfg.sim)
                for _ in range(3)
                for i in indices
            ]

    alone = [work(ix) for ix in pick]
    together: list[Any] = [None, None]
    errors: list[BaseException] = []

    def target(j: int) -> None:
        try:
            together[j] = work(pick[j])
        except BaseException as exc:  # reported below, not lost in the thread
            errors.append(exc)

    threads = [threading.Thread(target=target, args=(j,)) for j in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors, errors
    for runs_a, runs_b in zip(alone, together, strict=True):
        for ra, rb in zip(runs_a, runs_b, strict=True):
            assert ra.steps == rb.steps
            np.testing.assert_array_equal(ra.states, rb.states)
            np.testing.assert_array_equal(ra.torques, rb.torques)


@pytest.mark.parametrize("version", VERSIONS)
def test_a_thousand_instantiate_free_cycles_leak_nothing(built: Built, version: int) -> None:
    import resource

    page_kib = resource.getpagesize() // 1024

    def rss() -> int:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * page_kib

    with fmu.FmuSlave(built.get("gflqr", version)) as s:

        def cycle() -> None:
            s.instantiate()
            s.enter_initialization()
            s.set({"theta1_ref": 1.0})
            s.exit_initialization()
            _step(s, 0.0, [0.1, 0.2, 0.0, 0.0])
            state = s.get_state()
            s.serialize(state)
            s.free_state(state)
            s.free_instance()
            s.messages.clear()

        for _ in range(100):  # warm up allocator pools and Python caches
            cycle()
        before = rss()
        for _ in range(1000):
            cycle()
        grown = rss() - before
    # One instance allocates about 2.5 KiB (mostly its state block: 222 tree parameters,
    # the Riccati memory), an FMU state as much again: a leak per cycle would show as MiB.
    assert grown < 512, f"RSS grew by {grown} KiB over 1,000 cycles"


HARNESS = r"""
#include <dlfcn.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include "fmi2Functions.h"
static void lg(fmi2ComponentEnvironment e, fmi2String n, fmi2Status s, fmi2String c,
               fmi2String m, ...) { (void)e; (void)n; (void)s; (void)c; (void)m; }
#define SYM(T, name) T *name = (T *)dlsym(h, #name); if (!name) return 2;
int main(int argc, char **argv) {
  void *h = dlopen(argv[1], RTLD_NOW | RTLD_LOCAL);
  if (!h) return 2;
  SYM(fmi2InstantiateTYPE, fmi2Instantiate) SYM(fmi2FreeInstanceTYPE, fmi2FreeInstance)
  SYM(fmi2EnterInitializationModeTYPE, fmi2EnterInitializationMode)
  SYM(fmi2ExitInitializationModeTYPE, fmi2ExitInitializationMode)
  SYM(fmi2SetRealTYPE, fmi2SetReal) SYM(fmi2DoStepTYPE, fmi2DoStep) SYM(fmi2ResetTYPE, fmi2Reset)
  SYM(fmi2GetFMUstateTYPE, fmi2GetFMUstate) SYM(fmi2FreeFMUstateTYPE, fmi2FreeFMUstate)
  SYM(fmi2SerializedFMUstateSizeTYPE, fmi2SerializedFMUstateSize)
  SYM(fmi2SerializeFMUstateTYPE, fmi2SerializeFMUstate)
  SYM(fmi2DeSerializeFMUstateTYPE, fmi2DeSerializeFMUstate)
  fmi2CallbackFunctions cb = {lg, calloc, free, NULL, NULL};
  const fmi2ValueReference vx[4] = {1, 2, 3, 4}, vref[2] = {5, 6};
  for (int i = 0; i < atoi(argv[3]); ++i) {
    fmi2Component c = fmi2Instantiate("vg", fmi2CoSimulation, argv[2], "", &cb, 0, 1);
    if (!c) return 3;
    double ref[2] = {1.5, 0.7}, x[4] = {0.1, 0.2, 0.0, 0.0};
    fmi2EnterInitializationMode(c);
    fmi2SetReal(c, vref, 2, ref);
    fmi2ExitInitializationMode(c);
    for (int k = 0; k < 3; ++k) {
      fmi2SetReal(c, vx, 4, x);
      if (fmi2DoStep(c, k * 0.0167, 0.0167, 1) != fmi2OK) return 4;
    }
    fmi2FMUstate s = NULL, s2 = NULL;
    size_t n = 0;
    fmi2GetFMUstate(c, &s);
    fmi2SerializedFMUstateSize(c, s, &n);
    fmi2Byte *buf = malloc(n);
    fmi2SerializeFMUstate(c, s, buf, n);
    fmi2DeSerializeFMUstate(c, buf, n, &s2);
    free(buf);
    fmi2FreeFMUstate(c, &s);
    (void)s2; /* left for fmi2FreeInstance, which frees the instance's states too */
    x[0] = NAN;
    fmi2SetReal(c, vx, 4, x);
    if (fmi2DoStep(c, 3 * 0.0167, 0.0167, 1) != fmi2Error) return 5;
    fmi2DoStep(c, 0.0, -1.0, 1);
    fmi2Reset(c);
    fmi2FreeInstance(c);
  }
  dlclose(h);
  return 0;
}
"""


@pytest.mark.slow
def test_valgrind_finds_no_leak_or_error_over_a_thousand_cycles(
    built: Built, tmp_path: Path
) -> None:
    valgrind = shutil.which("valgrind")
    cc = shutil.which("cc") or shutil.which("gcc")
    if not valgrind or not cc:
        pytest.skip("valgrind and a C compiler are needed for this check")
    path = built.get("gflqr", 2)
    md = fmpy.read_model_description(str(path))
    unzip = Path(fmpy.extract(str(path), tmp_path / "x"))
    (tmp_path / "h.c").write_text(HARNESS)
    subprocess.run(
        [
            cc,
            "-std=c99",
            "-O1",
            "-I",
            str(fmu.fmi_headers_dir(2)),
            "-o",
            str(tmp_path / "h"),
            str(tmp_path / "h.c"),
            "-ldl",
            "-lm",
        ],
        check=True,
    )
    proc = subprocess.run(
        [
            valgrind,
            "--leak-check=full",
            "--show-leak-kinds=all",
            "--errors-for-leak-kinds=all",
            "--error-exitcode=9",
            str(tmp_path / "h"),
            str(fmu.library_path(unzip, md)),
            md.guid,
            "1000",
        ],
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "All heap blocks were freed" in proc.stderr


# ------------------------------------------------------------------ export errors


def test_export_refuses_what_it_cannot_do(built: Built, system: System, tmp_path: Path) -> None:
    steps, K = built.lqr
    with pytest.raises(fmu.FmuError, match="needs their ctrl values"):
        fmu.export_fmu(steps, system, tmp_path / "a.fmu")
    with pytest.raises(fmu.FmuError, match="takes 8 parameters, got 3"):
        fmu.export_fmu(steps, system, tmp_path / "a.fmu", ctrl=K[0][:3])
    with pytest.raises(fmu.FmuError, match="fmi_version must be 2 or 3"):
        fmu.export_fmu(steps, system, tmp_path / "a.fmu", 4, ctrl=K[0])
    no_u = StepFunctions("odd", steps.first, steps.rest, steps.n_ctrl, steps.n_mem, ("a", "b"))
    with pytest.raises(fmu.FmuError, match="does not expose its unsaturated torque"):
        fmu.export_fmu(no_u, system, tmp_path / "a.fmu", ctrl=K[0])
    with pytest.raises(fmu.FmuError, match="has its own parameters"):
        fmu.export_fmu(built.gf, system, tmp_path / "a.fmu", ctrl=built.gf.vector)
    with pytest.raises(fmu.FmuError, match="'9lives' is not a C identifier"):
        fmu.export_fmu(steps, system, tmp_path / "a.fmu", ctrl=K[0], model_identifier="9lives")
    assert not list(tmp_path.iterdir())


def test_without_saturation_there_are_no_limit_parameters(lqr: Any, tmp_path: Path) -> None:
    free = build_system(Config(plant=PlantConfig(saturate=False)))
    steps, K = static_gain_steps(free), lqr[1]
    path = fmu.export_fmu(steps, free, tmp_path / "Free.fmu", 3, ctrl=K[66])
    names = {v.name for v in fmpy.read_model_description(str(path)).modelVariables}
    assert "tau1_max" not in names and "tau1" in names
    report = fmu.check_fmu(path, free, steps, ctrl=K[66], cases=SUBSET[:4])
    assert report.ok, report.problems
    # The reference case asks for more than 400 N.m at first: unsaturated here.
    cols, data = fmu.read_reference(zipfile.ZipFile(path).read("resources/reference.csv").decode())
    assert np.nanmax(np.abs(data[:, cols.index("tau1")])) > 400.0


def test_export_of_a_controller_file(built: Built, tmp_path: Path) -> None:
    from gflqr_cas.artifacts import save_controller

    src = save_controller(built.gf, tmp_path / "c.json")
    out = fmu.export_controller_file(src, tmp_path / "GFLQR.fmu", fmi_version=3)
    md = fmpy.read_model_description(str(out))
    assert md.fmiVersion == "3.0" and md.coSimulation.modelIdentifier == "GFLQR"
    plant = fmu.export_controller_file(src, tmp_path / "Arm.fmu", plant=True)
    report = fmu.check_fmu(plant)
    assert report.ok and report.kind == "plant", report.problems
    # A plant FMU has no closed loop: the summary says what was checked instead of "0 cases".
    summary = report.summary()
    assert "cases" not in summary and summary["passed"] is True  # not "cases = 0"
    assert summary["closed-loop cases"].startswith("none (a plant FMU")
    assert "resources/reference.csv (open loop" in summary["checked"]
