"""The bad-input table of the fault study (issue 16) as one parametrised suite.

Every probe runs a real command line through ``gflqr_cas.cli.main`` in-process and
asserts: a non-zero exit, exactly one ``gflqr-cas: error:`` line naming the problem,
no traceback (any exception escaping ``main`` fails the probe), and no file outside
the command's output touched (a victim folder that planted symlinks point into is
hashed before and after; resume probes also check the run's ``config.json``).

Probes whose only missing piece is the command-line edge (exit codes, output paths
checked before work, option validation, wiring of :mod:`gflqr_cas.rundir`) are
``xfail(strict=True)`` with the reason ``CLI edge: branch jobs``. Heavy work is
guarded: a probe that reaches the GA, a robustness draw, a polish or an FMU build
fails at once instead of computing (the refusal must come first).
"""

from __future__ import annotations

import hashlib
import json
import os
import pickle
import shutil
import struct
import zipfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from gflqr_cas.cli import main

CLI_EDGE = pytest.mark.xfail(strict=True, reason="CLI edge: branch jobs")
SMALL = ["--cases", "3", "--pop-size", "4", "--islands", "2", "--baseline-generations", "3"]
SMALL += ["--cma-evaluations", "0"]  # the GA alone: these probe the run files
SIM = ["simulate", "--start", "0,0", "--target", "90,45", "--q", "100,100,1,1"]


class WorkStarted(BaseException):
    """Raised by the guards: the command started work it should have refused first."""


def _guard(*args: object, **kwargs: object) -> None:
    raise WorkStarted("the command started its work instead of refusing the input")


@pytest.fixture(scope="module")
def controller_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from helpers import fixed_genes

    from gflqr_cas.artifacts import make_controller, save_controller
    from gflqr_cas.config import Config
    from gflqr_cas.dynamics import build_system
    from gflqr_cas.fuzzy import TreeShape

    system = build_system(Config())
    shape = TreeShape()
    path = tmp_path_factory.mktemp("ctrl") / "controller.json"
    return save_controller(make_controller(system, shape, fixed_genes(shape)), path)


@pytest.fixture(scope="module")
def run_fixture(tmp_path_factory: pytest.TempPathFactory) -> Path:
    run = tmp_path_factory.mktemp("runs") / "run"
    assert main(["train", *SMALL, "--generations", "2", "--seed", "5", "--out", str(run)]) == 0
    return run


@pytest.fixture(scope="module")
def study_fixture(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A complete synthetic study (2 cases x 4 draws, chunks of 2), merged."""
    from gflqr_cas import study_files as sf
    from gflqr_cas.robustness import StudySettings, merge_chunks

    out = tmp_path_factory.mktemp("study") / "study"
    settings = StudySettings(draws_per_case=4, chunk_draws=2, seed=0)
    chunk_dir = out / "chunks"
    chunk_dir.mkdir(parents=True)
    sid = sf.study_id(settings)
    sf.write_manifest(chunk_dir, sid, settings, [0, 1])
    for c in sf.plan(sid, [0, 1], 4, 2):
        sf.write_chunk(chunk_dir / c.name, _chunk_columns(c.case, c.lo, c.hi))
    (out / "study.json").write_text(
        json.dumps({"settings": {"draws_per_case": 4, "spread": 0.1, "seed": 0, "chunk_draws": 2}})
    )
    merge_chunks(out)
    return out


def _chunk_columns(case: int, lo: int, hi: int) -> dict[str, np.ndarray]:
    k = hi - lo
    n = 2 * k
    draws = np.arange(lo, hi)
    cols = {c: np.linspace(1.0, 2.0, n) for c in ("k_m1", "k_m2", "k_l1", "k_l2")}
    cols.update({c: np.full(n, 1.5) for c in ("Ts", "IAC1", "IAC2", "var1", "var2", "J")})
    cols.update(
        case=np.full(n, case),
        draw=np.concatenate([draws, draws]),
        controller=np.repeat([0, 1], k),
        status=np.zeros(n),
        steps=np.full(n, 100),
        success=np.ones(n, bool),
    )
    return cols


@dataclass
class Env:
    """What a probe's setup can use: a scratch folder, the victim folder, fixtures."""

    tmp: Path
    victim: Path
    controller: Path
    run_src: Path | None
    study_src: Path | None

    def file(self, name: str, text: str | bytes) -> str:
        p = self.tmp / name
        p.write_bytes(text.encode() if isinstance(text, str) else text)
        return str(p)

    def toml(self, text: str) -> str:
        return self.file("bad.toml", text)

    def ctrl(self, edit: Callable[[dict], object]) -> str:
        data = json.loads(self.controller.read_text())
        edit(data)
        return self.file("ctrl.json", json.dumps(data))

    def run(self) -> str:
        assert self.run_src is not None
        dst = self.tmp / "run"
        shutil.copytree(self.run_src, dst)
        return str(dst)

    def study(self) -> str:
        assert self.study_src is not None
        dst = self.tmp / "study"
        shutil.copytree(self.study_src, dst)
        return str(dst)

    def link(self, name: str) -> str:
        """A symlink in the scratch folder pointing at the victim file."""
        p = self.tmp / name
        p.parent.mkdir(parents=True, exist_ok=True)
        p.symlink_to(self.victim / "precious.txt")
        return str(p)


def _set(path: list, value: object) -> Callable[[dict], object]:
    def edit(d: dict) -> None:
        for key in path[:-1]:
            d = d[key]
        d[path[-1]] = value

    return edit


def _nested(depth: int) -> str:
    return "[" * depth + "]" * depth


def _pickle_bomb(env: Env) -> str:
    """A run directory whose checkpoint.pkl would create a file if it were unpickled."""
    run = Path(env.run())
    (run / "checkpoint.npz").unlink()
    marker = env.victim / "pwned"

    class Bomb:
        def __reduce__(self) -> tuple:
            return (open, (str(marker), "w"))

    (run / "checkpoint.pkl").write_bytes(pickle.dumps(Bomb()))
    return str(run)


def _flip_checkpoint(env: Env) -> str:
    run = Path(env.run())
    p = run / "checkpoint.npz"
    data = bytearray(p.read_bytes())
    # Inside the compressed data of the largest member (a flip in a header's time
    # stamp would be harmless, and rightly accepted).
    with zipfile.ZipFile(p) as zf:
        info = max(zf.infolist(), key=lambda i: i.compress_size)
    name_len, extra_len = struct.unpack(
        "<HH", data[info.header_offset + 26 : info.header_offset + 30]
    )
    data[info.header_offset + 30 + name_len + extra_len + info.compress_size // 2] ^= 0xFF
    p.write_bytes(bytes(data))
    return str(run)


def _one_island_checkpoint(env: Env) -> str:
    """Edited to one island with a valid checksum (as a careful attacker would)."""
    from gflqr_cas import checkpoint
    from gflqr_cas.training import GAState

    run = Path(env.run())
    state, meta = checkpoint.load(run / "checkpoint.npz", GAState, history=[])
    state.islands = state.islands[:1]
    checkpoint.save(run / "checkpoint.npz", state, meta["settings"], exclude=frozenset({"history"}))
    return str(run)


def _rewound_checkpoint(env: Env) -> str:
    """The checkpoint replaced by an older one while history.csv ran on."""
    from gflqr_cas import checkpoint
    from gflqr_cas.training import GAState

    run = Path(env.run())
    state, meta = checkpoint.load(run / "checkpoint.npz", GAState, history=[])
    state.generation = 0
    checkpoint.save(run / "checkpoint.npz", state, meta["settings"], exclude=frozenset({"history"}))
    return str(run)


def _run_with(name: str, text: str) -> Callable[[Env], str]:
    def setup(env: Env) -> str:
        run = Path(env.run())
        (run / name).write_text(text)
        return str(run)

    return setup


def _study_without_chunk(env: Env) -> str:
    study = Path(env.study())
    next((study / "chunks").glob("*_case001_*.npz")).unlink()
    (study / "runs.npz").unlink()
    return str(study)


def _study_empty_chunk(env: Env) -> str:
    study = Path(env.study())
    next((study / "chunks").glob("*_case000_*.npz")).write_bytes(b"")
    (study / "runs.json").unlink()
    return str(study)


def _study_with(name: str, text: str) -> Callable[[Env], str]:
    def setup(env: Env) -> str:
        study = Path(env.study())
        (study / name).write_text(text)
        return str(study)

    return setup


@dataclass
class Probe:
    """One bad input: the argv (``{x}`` filled by ``setup``), and what the error names."""

    id: str
    argv: Callable[[Env], list[str]]
    expect: str
    cli_edge: bool = False


P = Probe
CTRL_EDITS: list[tuple[str, Callable[[dict], object], str]] = [
    ("r-nan", _set(["settings", "lqr", "r"], float("nan")), "r must be finite"),
    ("r-string", _set(["settings", "lqr", "r"], "big"), "r must be a number"),
    ("tol-inf", _set(["settings", "sim", "tol"], float("inf")), "tol must be finite"),
    ("dt-huge", _set(["settings", "sim", "dt"], 100), "dt must be at most"),
    ("unknown-section", _set(["settings", "simm"], {}), "unknown section [simm]"),
    ("genes-strings", _set(["chromosome"], ["a", "b"]), "chromosome must be a list of integers"),
    ("genes-bools", _set(["chromosome"], [True] * 3), "chromosome must be a list of integers"),
    ("genes-short", _set(["chromosome"], [0, 1]), "chromosome has 2 genes"),
    ("shape-type", _set(["tree_shape"], [1, 2]), "'tree_shape' must be a dict"),
    ("shape-key", _set(["tree_shape", "bogus"], 1), "bad tree_shape"),
    ("training-list", _set(["training"], [1]), "'training' must be an object"),
    ("params-text", _set(["params", "log10_bounds"], "x"), "params.log10_bounds"),
    ("schema", _set(["schema"], "other"), "is not a gflqr-cas controller"),
    ("version", _set(["schema_version"], 99), "schema version 99"),
    ("model-taumax", _set(["model", "tau_max"], "abc"), "trained with tau_max"),
]
TOML_CASES = [
    ("section-misspelt", "[simm]\ndt = 0.01\n", "unknown section [simm]"),
    ("key-misspelt", "[sim]\ndtt = 0.01\n", "unknown setting 'dtt' in [sim]"),
    ("tol-inf", "[sim]\ntol = inf\n", "[sim] tol must be finite, got inf"),
    ("tol-wide", "[sim]\ntol = 5.0\n", "[sim] tol must be at most"),
    ("r-nan", "[lqr]\nr = nan\n", "[lqr] r must be finite, got nan"),
    ("r-negative", "[lqr]\nr = -1.0\n", "[lqr] r must be positive"),
    ("care-tol-nan", "[lqr]\ncare_tol = nan\n", "[lqr] care_tol must be finite"),
    ("dt-100", "[sim]\ndt = 100.0\n", "[sim] dt must be at most 0.1 s (RK4 step), got 100.0"),
    ("dt-over-tmax", "[sim]\ndt = 0.05\nt_max = 0.01\n", "dt = 0.05 must not exceed t_max"),
    ("tmax-inf", "[sim]\nt_max = inf\n", "[sim] t_max must be finite, got inf"),
    ("tmax-1e300", "[sim]\nt_max = 1e300\n", "more than 1000000 steps"),
    ("dt-text", '[sim]\ndt = "fast"\n', "[sim] dt must be a number, got 'fast'"),
    ("gravity-text", '[plant]\ngravity = "abc"\n', "[plant] gravity must be a list of numbers"),
    ("gravity-two", "[plant]\ngravity = [0.0, 1.0]\n", "[plant] gravity must have 3 numbers"),
    ("taumax-negative", "[plant]\ntau_max = [-1.0, 2.0]\n", "[plant] tau_max must be positive"),
    ("urdf-number", "[plant]\nurdf = 3\n", "[plant] urdf must be a string"),
    ("cases-starts-short", "[cases]\nstarts = [[1.0]]\n", "[cases] starts[0] must have at least 2"),
    ("cases-starts-text", '[cases]\nstarts = "x"\n', "[cases] starts must be a list"),
    ("cases-targets-text", '[cases]\ntheta1_targets = ["a"]\n', "theta1_targets[0] must be a"),
    ("cases-empty", "[cases]\ntheta2_targets = []\n", "theta2_targets must not be empty"),
    ("qmin-inf", "[lqr]\nq_log10_min = -inf\n", "[lqr] q_log10_min must be finite"),
    ("qmin-above-max", "[lqr]\nq_log10_min = 7.0\n", "must be below q_log10_max"),
    ("linearize", '[lqr]\nlinearize = "x"\n', "linearize must be 'target' or 'state'"),
    ("warm-float", "[lqr]\nwarm_iterations = 1.5\n", "warm_iterations must be an integer"),
    ("section-not-table", "sim = 3\n", "[sim] must be a table"),
    ("not-toml", "[sim\n", "is not valid TOML"),
    ("deep", "a = " + _nested(3000) + "\n", "config file"),
]

PROBES: list[Probe] = []
for _cmd, _prefix in (
    ("simulate", SIM),
    ("train", ["train", *SMALL, "--out", "{tmp}/out"]),
    ("baseline", ["baseline"]),
):
    for _name, _text, _expect in TOML_CASES:
        if _cmd != "simulate" and _name not in ("section-misspelt", "tol-inf", "dt-100"):
            continue

        def _argv(env: Env, _p: list[str] = _prefix, _t: str = _text) -> list[str]:
            return [a.replace("{tmp}", str(env.tmp)) for a in _p] + ["--config", env.toml(_t)]

        PROBES.append(P(f"{_cmd}-config-{_name}", _argv, _expect))
PROBES += [
    P(
        "config-non-utf8",
        lambda e: [*SIM, "--config", e.file("x.toml", b"\xff\xfe[sim]")],
        "not UTF-8",
    ),
    P("config-missing", lambda e: [*SIM, "--config", str(e.tmp / "none.toml")], "does not exist"),
]
for _cmd_name, _make in (
    ("explain", lambda path, env: ["explain", path]),
    ("export-fmu", lambda path, env: ["export-fmu", path, "-o", str(env.tmp / "c.fmu")]),
    ("robustness", lambda path, env: ["robustness", path, "--out", str(env.tmp / "s")]),
):
    for _name, _edit, _expect in CTRL_EDITS:
        if _cmd_name != "explain" and _name not in ("r-nan", "tol-inf", "genes-strings"):
            continue

        def _argv2(env: Env, _m: Callable = _make, _e: Callable = _edit) -> list[str]:
            return _m(env.ctrl(_e), env)

        PROBES.append(P(f"{_cmd_name}-controller-{_name}", _argv2, _expect))
PROBES += [
    P("controller-not-json", lambda e: ["explain", e.file("c.json", "{")], "is not valid JSON"),
    P("controller-non-utf8", lambda e: ["explain", e.file("c.json", b"\xff{}")], "not UTF-8"),
    P("controller-deep", lambda e: ["explain", e.file("c.json", _nested(100000))], "nested"),
    P(
        "controller-huge",
        lambda e: ["explain", e.file("c.json", "{}" + " " * (9 * 1024 * 1024))],
        "more than the",
    ),
    P("controller-missing", lambda e: ["explain", str(e.tmp / "none.json")], "does not exist"),
    P("controller-list", lambda e: ["explain", e.file("c.json", "[1]")], "not a gflqr-cas"),
    # -- training run directories -------------------------------------------------
    P("resume-pickle", lambda e: ["train", "--resume", _pickle_bomb(e)], "pickle"),
    P("resume-bitflip", lambda e: ["train", "--resume", _flip_checkpoint(e)], "checkpoint"),
    P(
        "resume-one-island",
        lambda e: ["train", "--resume", _one_island_checkpoint(e)],
        "islands = 1; the run has 2",
    ),
    P(
        "resume-rewound",
        lambda e: ["train", "--resume", _rewound_checkpoint(e)],
        "the checkpoint is older than its run",
    ),
    P("resume-seed", lambda e: ["train", "--resume", e.run(), "--seed", "3"], "seed"),
    P("resume-pop", lambda e: ["train", "--resume", e.run(), "--pop-size", "6"], "pop_size"),
    P("resume-nowhere", lambda e: ["train", "--resume", str(e.tmp / "x")], "not a training run"),
    P("train-out-symlink", lambda e: ["train", *SMALL, "--out", _planted_run(e)], "symbolic link"),
    P(
        "train-out-existing-run",
        lambda e: ["train", *SMALL, "--out", e.run()],
        "already holds a run",
    ),
    P(
        "resume-tau-max",
        lambda e: ["train", "--resume", e.run(), "--tau-max", "5,5"],
        "tau_max",
    ),
    P(
        "resume-gravity",
        lambda e: ["train", "--resume", e.run(), "--gravity", "0,-9.81,0"],
        "gravity",
    ),
    P(
        "resume-generations-below",
        lambda e: ["train", "--resume", e.run(), "--generations", "1"],
        "is below",
    ),
    P("resume-cases", lambda e: ["train", "--resume", e.run(), "--cases", "2"], "cases"),
    P(
        "resume-preset",
        lambda e: ["train", "--resume", e.run(), "--preset", "paper"],
        "preset",
    ),
    P(
        "resume-tree",
        lambda e: ["train", "--resume", e.run(), "--tree", "fine"],
        "--tree",
    ),
    P(
        "train-tree-unknown-in-config",
        lambda e: ["train", "--config", e.toml("[train]\ntree = 'huge'\n"), "--cases", "1"],
        "unknown tree 'huge'",
    ),
    P(
        "train-cma-restart-unknown",
        lambda e: ["train", "--config", e.toml("[train]\ncma_restart = 'bipop'\n"), "--cases", "1"],
        "cma_restart must be one of ipop, local",
    ),
    P(
        "resume-config-not-json",
        lambda e: ["train", "--resume", _run_with("config.json", "{")(e)],
        "config.json",
    ),
    P(
        "resume-config-no-ga",
        lambda e: ["train", "--resume", _run_with("config.json", "{}")(e)],
        "config.json",
    ),
    P(
        "resume-baseline-corrupt",
        lambda e: ["train", "--resume", _run_with("baseline.json", '{"cost": 1}')(e)],
        "baseline.json",
    ),
    P(
        "train-out-file",
        lambda e: ["train", *SMALL, "--out", e.file("f", "x")],
        "not a folder",
    ),
    P("train-seed-negative", lambda e: ["train", *SMALL, "--seed", "-1"], "seed"),
    P(
        "train-baseline-generations-0",
        lambda e: ["train", *SMALL, "--baseline-generations", "0"],
        "baseline-generations",
    ),
    P("train-dask-bad", lambda e: ["train", *SMALL, "--dask", "::::"], "dask"),
    # -- robustness studies ---------------------------------------------------------
    P(
        "plot-study-missing-chunk",
        lambda e: [
            "plot",
            str(e.controller),
            "-o",
            str(e.tmp / "f"),
            "--robustness",
            _study_without_chunk(e),
        ],
        "is incomplete: 1 of 4 chunk files missing",
    ),
    P(
        "plot-study-empty-chunk",
        lambda e: [
            "plot",
            str(e.controller),
            "-o",
            str(e.tmp / "f"),
            "--robustness",
            _study_empty_chunk(e),
        ],
        "is damaged",
    ),
    P(
        "plot-study-no-manifest",
        lambda e: [
            "plot",
            str(e.controller),
            "-o",
            str(e.tmp / "f"),
            "--robustness",
            _empty_dir(e),
        ],
        "is not a robustness study",
    ),
    P(
        "robustness-spread",
        lambda e: ["robustness", str(e.controller), "--spread", "1.5"],
        "spread",
    ),
    P(
        "robustness-resume-nowhere",
        lambda e: ["robustness", str(e.controller), "--resume", str(e.tmp / "x")],
        "x' does not exist",
    ),
    P(
        "robustness-draws-0",
        lambda e: [
            "robustness",
            str(e.controller),
            "--draws-per-case",
            "0",
            "--out",
            str(e.tmp / "s"),
        ],
        "draws-per-case",
    ),
    P(
        "robustness-resume-draws",
        lambda e: ["robustness", str(e.controller), "--resume", e.study(), "--draws-per-case", "9"],
        "draws",
    ),
    P(
        "robustness-resume-seed",
        lambda e: ["robustness", str(e.controller), "--resume", e.study(), "--seed", "9"],
        "seed",
    ),
    P(
        "robustness-resume-study-json-corrupt",
        lambda e: ["robustness", str(e.controller), "--resume", _study_with("study.json", "{")(e)],
        "study.json",
    ),
    # -- output paths -----------------------------------------------------------------
    P(
        "explain-trace-symlink",
        lambda e: ["explain", str(e.controller), "--trace", "-o", e.link("trace.csv")],
        "symbolic link",
    ),
    P(
        "explain-trace-proc",
        lambda e: ["explain", str(e.controller), "--trace", "-o", "/proc/x.csv"],
        "/proc/x.csv",
    ),
    P("baseline-csv-symlink", lambda e: ["baseline", "--csv", e.link("b.csv")], "symbolic link"),
    P("baseline-csv-device", lambda e: ["baseline", "--csv", "/dev/null"], "not a regular file"),
    P(
        "polish-out-device",
        lambda e: ["polish", str(e.controller), "-o", "/dev/null"],
        "not a regular file",
    ),
    P(
        "polish-out-symlink",
        lambda e: ["polish", str(e.controller), "-o", e.link("p.json")],
        "symbolic link",
    ),
    P(
        "export-fmu-device",
        lambda e: ["export-fmu", str(e.controller), "-o", "/dev/null"],
        "not a regular file",
    ),
    P("simulate-plot-proc", lambda e: [*SIM, "--plot", "/proc/x.png"], "/proc/x.png"),
    P(
        "explain-trace-nan-start",
        lambda e: [
            "explain",
            str(e.controller),
            "--trace",
            "--start",
            "nan,0",
            "-o",
            str(e.tmp / "t.csv"),
        ],
        "--start",
    ),
    P("validate-fmu-not-zip", lambda e: ["validate-fmu", e.file("x.fmu", "no")], "x.fmu"),
    P("simulate-start-nan", lambda e: [*SIM[:2], "nan,0", *SIM[3:]], "--start"),
]


def _empty_dir(env: Env) -> str:
    (env.tmp / "empty").mkdir()
    return str(env.tmp / "empty")


def _planted_run(env: Env) -> str:
    """An empty run folder whose config.json is a symlink into the victim folder."""
    out = env.tmp / "planted"
    out.mkdir()
    (out / "config.json").symlink_to(env.victim / "precious.txt")
    return str(out)


def _snapshot(root: Path) -> dict[str, str]:
    out = {}
    for dirpath, _dirs, names in os.walk(root):
        for name in names:
            p = Path(dirpath) / name
            if name == ".gflqr-cas.lock":
                continue
            data = p.read_bytes() if not p.is_symlink() else os.readlink(p).encode()
            out[str(p.relative_to(root))] = hashlib.sha256(data).hexdigest()
    return out


@pytest.mark.parametrize(
    "probe", [pytest.param(p, id=p.id, marks=[CLI_EDGE] if p.cli_edge else []) for p in PROBES]
)
def test_bad_input(
    probe: Probe,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
    controller_file: Path,
    request: pytest.FixtureRequest,
) -> None:
    needs_run = probe.id.startswith(("resume-", "train-out-existing"))
    needs_study = "study" in probe.id or "resume-draws" in probe.id or "resume-seed" in probe.id
    env = Env(
        tmp_path / "scratch",
        tmp_path / "victim",
        controller_file,
        request.getfixturevalue("run_fixture") if needs_run else None,
        request.getfixturevalue("study_fixture") if needs_study else None,
    )
    env.tmp.mkdir()
    env.victim.mkdir()
    (env.victim / "precious.txt").write_text("keep me\n")
    import gflqr_cas.baseline as baseline_mod
    import gflqr_cas.fmu as fmu_mod
    import gflqr_cas.robustness as robustness_mod
    import gflqr_cas.training as training_mod

    argv = probe.argv(env)
    inputs = [Path(a) for a in argv if os.path.isdir(a) and Path(a).is_relative_to(env.tmp)]
    before = _snapshot(env.victim)
    before_inputs = {str(p): _snapshot(p) for p in inputs}
    before_ctrl = controller_file.read_bytes()
    capsys.readouterr()
    monkeypatch.chdir(env.tmp)
    monkeypatch.setattr(training_mod.GeneticAlgorithm, "initial_state", _guard)
    monkeypatch.setattr(training_mod.GeneticAlgorithm, "step", _guard)
    monkeypatch.setattr(training_mod, "local_search", _guard)
    monkeypatch.setattr(robustness_mod, "draws_for_case", _guard)
    monkeypatch.setattr(baseline_mod, "optimise", _guard)
    monkeypatch.setattr(fmu_mod, "export_fmu", _guard)
    try:
        code = main(argv)
    except SystemExit as exc:  # the training job's "interrupted" exit
        code = exc.code if isinstance(exc.code, int) else 1
    captured = capsys.readouterr()
    errors = [ln for ln in captured.err.splitlines() if ln.startswith("gflqr-cas: error:")]
    assert code not in (0, None), captured.out + captured.err
    assert "Traceback" not in captured.err + captured.out
    assert len(errors) == 1, captured.err
    assert probe.expect in errors[0], errors[0]
    assert _snapshot(env.victim) == before, "a file outside the output was touched"
    assert not (env.victim / "pwned").exists()
    assert controller_file.read_bytes() == before_ctrl
    for p in inputs:
        if probe.id.startswith(("resume-", "robustness-resume", "plot-study")):
            assert _snapshot(p) == before_inputs[str(p)], f"the refused command changed '{p}'"


def test_crafted_pickle_runs_nothing(run_fixture: Path, tmp_path: Path) -> None:
    """Even called directly, resume never opens a checkpoint.pkl (its payload never runs)."""
    from gflqr_cas.errors import ArtifactError
    from gflqr_cas.rundir import resume_run
    from gflqr_cas.training import load_checkpoint

    victim = tmp_path / "victim"
    victim.mkdir()
    env = Env(tmp_path / "s", victim, Path("unused"), run_fixture, None)
    env.tmp.mkdir()
    run = Path(_pickle_bomb(env))
    for call in (lambda: load_checkpoint(run), lambda: resume_run(run)):
        with pytest.raises(ArtifactError, match="pickle"):
            call()
    assert not (victim / "pwned").exists()
