"""The command line's edge: exit codes, one-line errors, checks made before long work.

Each bad input asserts the exit status (2 usage, 1 otherwise, 130 interrupted) and
that standard error is exactly one line ``gflqr-cas: error: ...`` naming the culprit.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import pytest

from gflqr_cas.cli import main

SIM = ["simulate", "--start", "180,0", "--target", "90,45", "--q", "100,100,1,1"]
CTRL = str(Path(__file__).resolve().parents[1] / "models" / "gflqr_planar2dof.json")
MODELS = str(Path(CTRL).parent)


def _fails(args: list[str], capsys, code: int, *needles: str) -> str:
    """Run ``args``; assert the exit status and one error line containing ``needles``."""
    assert main(args) == code
    captured = capsys.readouterr()
    err = captured.err.strip().splitlines()
    assert len(err) == 1, captured.err
    assert err[0].startswith("gflqr-cas: error:"), err[0]
    for needle in needles:
        assert needle in err[0], err[0]
    return captured.out


@pytest.mark.parametrize(
    ("args", "code", "needles"),
    [
        # usage errors: exit 2
        (["simulate", "--start", "0,0"], 2, ["Missing option"]),
        ([*SIM[:2], "nan,0", *SIM[3:]], 2, ["--start", "finite"]),
        ([*SIM[:4], "90,inf", *SIM[5:]], 2, ["--target", "finite"]),
        (["explain", CTRL, "--trace", "--start", "nan,0"], 2, ["--start", "finite"]),
        (["train", "--seed", "x"], 2, ["--seed"]),
        # bad values: exit 1, the option named
        ([*SIM[:2], "400,0", *SIM[3:]], 1, ["--start", "400", "limits"]),
        (["explain", CTRL, "--trace", "--target", "0,-400"], 1, ["--target", "limits"]),
        (["robustness", CTRL, "--draws-per-case", "0"], 1, ["--draws-per-case", "got 0"]),
        (["robustness", CTRL, "--seed", "-1"], 1, ["--seed", "-1"]),
        (["train", "--seed", "-1"], 1, ["--seed", "-1"]),
        (["train", "--baseline-generations", "0"], 1, ["--baseline-generations", "got 0"]),
        (["train", "--dask", "tcp://host:port:9"], 1, ["--dask", "malformed"]),
        (["train", "--resume", "r", "--cases", "3"], 1, ["--cases", "--resume"]),
        (["train", "--resume", "r", "--out", "o"], 1, ["--out", "--resume"]),
        (["robustness", CTRL, "--dask", "::"], 1, ["--dask", "malformed"]),
        ([*SIM, "--plot", "run.xyz"], 1, ["--plot", "unknown figure format '.xyz'"]),
        (["plot", CTRL, "--run", "/nonexistent"], 1, ["--run", "/nonexistent", "does not exist"]),
        (["plot", CTRL, "--robustness", "/nonexistent"], 1, ["--robustness", "does not exist"]),
        (["report", "/nonexistent"], 1, ["/nonexistent", "does not exist"]),
        (["robustness", CTRL, "--resume", "/nonexistent"], 1, ["--resume", "does not exist"]),
        ([*SIM, "--urdf", "erd:double_pendulum"], 1, ["torque limits", "--tau-max"]),
        (["validate-fmu", "/nonexistent.fmu"], 1, ["/nonexistent.fmu"]),
    ],
)
def test_bad_input_one_line_and_exit_code(args, code, needles, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    out = _fails(args, capsys, code, *needles)
    assert out == ""  # refused before any work printed anything


@pytest.mark.parametrize(
    ("args", "needles"),
    [
        ([*SIM, "--plot", "/dev/null"], ["/dev/null", "not a regular file"]),
        ([*SIM, "--plot", "/no/such/dir/x.png"], ["does not exist"]),
        (["export-fmu", CTRL, "-o", "/dev/null"], ["/dev/null", "not a regular file"]),
        (["polish", CTRL, "-o", "/dev/null"], ["/dev/null", "not a regular file"]),
        (["explain", CTRL, "--trace", "-o", "/dev/null"], ["/dev/null"]),
        (["baseline", "--csv", "/dev/null"], ["/dev/null"]),
    ],
)
def test_output_paths_are_checked_first(args, needles, capsys, monkeypatch) -> None:
    """Refused in well under the time any of these jobs takes (FMU build, polish)."""
    t0 = time.monotonic()
    out = _fails(args, capsys, 1, *needles)
    assert time.monotonic() - t0 < 5.0
    assert "score" not in out and "fmu =" not in out


def test_output_folder_that_is_a_file(tmp_path, capsys) -> None:
    afile = tmp_path / "afile"
    afile.write_text("x")
    _fails(["train", "--out", str(afile)], capsys, 1, "--out", "not a folder")
    _fails(["plot", CTRL, "-o", str(afile)], capsys, 1, "--out", "not a folder")
    assert afile.read_text() == "x"


def test_robustness_resume_refuses_other_settings(tmp_path, capsys) -> None:
    study = tmp_path / "study"
    study.mkdir()
    settings = {"draws_per_case": 5, "spread": 0.1, "seed": 0, "chunk_draws": 2000}
    (study / "study.json").write_text(json.dumps({"settings": settings}))
    base = ["robustness", CTRL, "--resume", str(study)]
    _fails([*base, "--seed", "3"], capsys, 1, "--seed", "0", "3")
    _fails([*base, "--draws-per-case", "6"], capsys, 1, "--draws-per-case")


class _Report:
    def __init__(self, ok: bool) -> None:
        self.ok = ok
        self.checked = ["closed-loop co-simulation on 3 cases (jacobi)"]

    def summary(self) -> dict[str, object]:
        return {"fmu": "x.fmu", "kind": "controller", "passed": self.ok, "cases": 3}


@pytest.mark.parametrize("ok", [True, False])
def test_validate_fmu_exit_code_follows_the_verdict(ok, tmp_path, capsys, monkeypatch) -> None:
    import gflqr_cas.fmu as fmu

    fake = tmp_path / "x.fmu"
    with zipfile.ZipFile(fake, "w") as z:
        z.writestr("modelDescription.xml", "<fmiModelDescription/>")
    seen: dict[str, object] = {}

    def check(path: object, **kwargs: object) -> _Report:
        seen.update(kwargs)
        return _Report(ok)

    monkeypatch.setattr(fmu, "check_fmu", check)
    assert main(["validate-fmu", str(fake), "--master", "jacobi"]) == (0 if ok else 1)
    out = capsys.readouterr().out
    assert f"passed = {ok}" in out
    assert "checked: closed-loop co-simulation on 3 cases" in out
    assert seen == {"master": "jacobi"}


def test_validate_fmu_refuses_a_non_zip(tmp_path, capsys) -> None:
    bad = tmp_path / "bad.fmu"
    bad.write_text("not a zip")
    _fails(["validate-fmu", str(bad)], capsys, 1, "not an FMU")


def test_interrupt_exits_130_and_eof_does_not(capsys, monkeypatch) -> None:
    import gflqr_cas.jobs.simulate as job

    def interrupted(*args: object, **kwargs: object) -> None:
        raise KeyboardInterrupt

    monkeypatch.setattr(job, "simulate", interrupted)
    assert main(SIM) == 130
    assert capsys.readouterr().err.strip() == "gflqr-cas: interrupted"

    def truncated(*args: object, **kwargs: object) -> None:
        raise EOFError("No data left in file")

    monkeypatch.setattr(job, "simulate", truncated)
    assert main(SIM) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["gflqr-cas: error: a file ended early (No data left in file)"]


def test_oserror_is_one_line(capsys, monkeypatch) -> None:
    import gflqr_cas.jobs.simulate as job

    def denied(*args: object, **kwargs: object) -> None:
        raise PermissionError(13, "Permission denied", "/root/x")

    monkeypatch.setattr(job, "simulate", denied)
    _fails(SIM, capsys, 1, "Permission denied", "/root/x")


def test_no_traceback_through_the_console_script(tmp_path) -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "gflqr_cas.cli", "plot", CTRL, "--run", str(tmp_path / "no")],
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 1
    assert proc.stderr.strip().splitlines() == [
        f"gflqr-cas: error: --run: folder '{tmp_path / 'no'}' does not exist"
    ]


def test_simulate_reports_the_plot_it_wrote(tmp_path, capsys) -> None:
    assert main([*SIM, "--plot", str(tmp_path / "out")]) == 0
    out = capsys.readouterr().out
    assert f"plot = {tmp_path / 'out.png'}" in out
    assert (tmp_path / "out.png").stat().st_size > 10_000
    assert not (tmp_path / "out").exists()


def test_plot_says_what_it_drew_and_the_shipped_history(tmp_path, capsys) -> None:
    out = tmp_path / "figs"
    assert main(["plot", CTRL, "-o", str(out)]) == 0
    text = capsys.readouterr().out
    assert f"surfaces = {out / 'surfaces.png'}" in text
    assert "history: not drawn, no --run RUN_DIR given" in text
    assert "robustness: not drawn, no --robustness STUDY_DIR given" in text
    assert main(["plot", CTRL, "-o", str(out), "--run", MODELS]) == 0
    text = capsys.readouterr().out
    assert f"history = {out / 'history.png'}" in text
    assert (out / "history.png").stat().st_size > 10_000
    # The paper's controller was trained without a CMA-ES stage: the figure says why not.
    assert f"cma: not drawn, no cma_history.csv in '{MODELS}'" in text


def test_baseline_cache_hit_shows_no_stuck_bar(capsys) -> None:
    # The paper arm's default table ships with the package: a cache hit.
    assert main(["baseline"]) == 0
    captured = capsys.readouterr()
    assert "mean J =" in captured.out
    assert "0%" not in captured.err and captured.err == ""


def test_train_help_states_the_presets_symmetry(capsys) -> None:
    assert main(["train", "--help"]) == 0
    text = " ".join(capsys.readouterr().out.split())
    assert "default: odd, quick: odd, fine: odd, paper: none" in text


def test_fresh_run_summary_has_the_real_wall_time(tmp_path, capsys) -> None:
    run = tmp_path / "run"
    args = ["train", "--cases", "3", "--pop-size", "4", "--islands", "2", "--cma-evaluations", "0"]
    args += ["--baseline-generations", "3", "--generations", "2", "--out", str(run)]
    t0 = time.monotonic()
    assert main(args) == 0
    elapsed = time.monotonic() - t0
    summary = json.loads((run / "summary.json").read_text())
    assert summary["wall_seconds"] >= summary["training_seconds"]
    # The whole job (arm, baseline, GA, results), not only the GA loop: before the fix
    # it was the GA's 0.1 s of a 2 s run (0.0 for a quick run's first session).
    assert 0.5 * elapsed - 0.3 <= summary["wall_seconds"] <= elapsed + 0.1
    from gflqr_cas.tables import Column, read_table

    ratios = read_table(run / "best_ratios.csv", [Column("case", int), Column("ratio", float)])
    assert [r["case"] for r in ratios] == [0, 1, 2]
    assert summary["score"] == pytest.approx(sum(float(r["ratio"]) for r in ratios) / 3, abs=1e-5)
    capsys.readouterr()
    # Going on to fewer generations than the run has done is refused, not "2/1".
    _fails(["train", "--resume", str(run), "--generations", "1"], capsys, 1, "--generations 1")


def test_robustness_study_resumes_as_it_was(tmp_path, capsys) -> None:
    study = tmp_path / "study"
    assert main(["robustness", CTRL, "--draws-per-case", "1", "--out", str(study)]) == 0
    first = capsys.readouterr().out
    assert f"study directory = {study}" in first and "for 176 runs" in first
    stats = json.loads((study / "statistics.json").read_text())
    meta = json.loads((study / "study.json").read_text())
    assert meta["controller"] == "gflqr_planar2dof.json"  # no machine path in a shared folder
    # Resuming a finished study recomputes nothing and gives the same statistics.
    assert main(["robustness", CTRL, "--resume", str(study), "--draws-per-case", "1"]) == 0
    capsys.readouterr()
    again = json.loads((study / "statistics.json").read_text())
    assert again["success"] == stats["success"] and again["runs"] == 176
    _fails(["robustness", CTRL, "--resume", str(study), "--spread", "0.2"], capsys, 1, "--spread")


def test_a_run_directory_in_use_is_refused(tmp_path, capsys) -> None:
    from gflqr_cas.files import DirectoryLock

    run = tmp_path / "busy"
    run.mkdir()
    with DirectoryLock(run):  # another gflqr-cas process, as far as train can tell
        _fails(["train", "--cases", "3", "--out", str(run)], capsys, 1, "in use")
    assert not (run / "config.json").exists()


@pytest.mark.parametrize("ok", [True, False])
def test_verify_exit_code_follows_the_certificate(ok, tmp_path, capsys, monkeypatch) -> None:
    import gflqr_cas.verify as verify_mod

    cert = {
        "checks": {
            "local": {"status": "holds", "enforced": True},
            "local_delay1": {"status": "fails", "enforced": False},
        },
        "failures": [] if ok else ["frozen-Q loop unstable at target [0, 0] deg"],
    }
    monkeypatch.setattr(verify_mod, "verify_job", lambda *a, **k: (cert, ok))
    assert main(["verify", CTRL, "-o", str(tmp_path / "v")]) == (0 if ok else 1)
    out = capsys.readouterr().out
    assert "local: holds" in out and "local_delay1: fails (not enforced)" in out
    assert f"passed = {ok}" in out
    assert ("failure: frozen-Q" in out) is (not ok)
