"""Robustness study: reproducible draws, and statistics on a hand-made result table."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest

from gflqr_cas.robustness import (
    COLUMNS,
    StudySettings,
    draws_for_case,
    format_statistics,
    statistics,
)


def test_draws_are_reproducible_and_within_spread() -> None:
    a = draws_for_case(5, 1000, 0.10, seed=3)
    b = draws_for_case(5, 1000, 0.10, seed=3)
    np.testing.assert_array_equal(a, b)
    assert a.shape == (1000, 4)
    assert a.min() >= 0.9 and a.max() <= 1.1
    # Uniform on [0.9, 1.1]: mean 1, variance 0.2² / 12.
    assert abs(a.mean() - 1.0) < 0.005
    assert abs(a.var() - 0.04 / 12) < 3e-4
    assert not np.array_equal(a, draws_for_case(6, 1000, 0.10, seed=3))
    assert not np.array_equal(a, draws_for_case(5, 1000, 0.10, seed=4))
    # A prefix of a longer study is the shorter study: chunking never changes draws.
    np.testing.assert_array_equal(draws_for_case(5, 10, 0.10, seed=3), a[:10])


def _table() -> dict[str, np.ndarray]:
    """2 cases x 4 draws x 2 controllers with known outcomes.

    GF-LQR settles every run with Ts = 1, 2, 3, 4 (per draw); LQR fails draw 3 of
    both cases and otherwise has Ts = 2, 4, 6. Runs both finish: draws 0, 1, 2.
    """
    rows = []
    for case in (0, 1):
        for draw in range(4):
            rows.append((case, draw, 0, True, 1.0 + draw, 10.0 * (draw + 1), 1.0))
            ok = draw != 3
            rows.append((case, draw, 1, ok, 2.0 * (draw + 1) if ok else 10.0, 5.0, 0.5))
    t = {c: np.zeros(len(rows)) for c in COLUMNS}
    for i, (case, draw, ctrl, _ok, ts, iac, var) in enumerate(rows):
        t["case"][i], t["draw"][i], t["controller"][i] = case, draw, ctrl
        t["Ts"][i], t["IAC1"][i], t["IAC2"][i] = ts, iac, 0.0
        t["var1"][i], t["var2"][i] = var, var
    t["success"] = np.array([r[3] for r in rows])
    t["case"] = t["case"].astype(int)
    t["draw"] = t["draw"].astype(int)
    t["controller"] = t["controller"].astype(int)
    return t


def test_statistics_on_known_table() -> None:
    s = statistics(_table())
    assert s["success"]["gflqr"] == 1.0
    assert s["success"]["lqr"] == 0.75
    assert s["success_per_case"]["lqr"] == {0: 0.75, 1: 0.75}
    assert s["n_pairs"] == 8
    assert s["n_both_finished"] == 6
    g, q = s["both_finished"]["gflqr"], s["both_finished"]["lqr"]
    assert g["Ts"]["n"] == 6
    assert g["Ts"]["mean"] == pytest.approx(2.0)  # draws 0..2 -> 1, 2, 3
    assert g["Ts"]["p50"] == pytest.approx(2.0)
    assert q["Ts"]["mean"] == pytest.approx(4.0)  # 2, 4, 6
    assert q["Ts"]["p95"] == pytest.approx(6.0)  # numpy's linear quantile of [2,2,4,4,6,6]
    assert g["IAC"]["mean"] == pytest.approx(20.0)
    assert g["control_variance"]["mean"] == pytest.approx(2.0)
    assert q["control_variance"]["p05"] == pytest.approx(1.0)
    text = format_statistics(s)
    assert "75.00 %" in text and "100.00 %" in text and "89.8 %" in text


def test_study_resumes_without_redoing_chunks_and_pairs_draws(system, tmp_path) -> None:
    """Both controllers see the same plants; a rerun redoes only missing chunks."""
    from helpers import fixed_genes

    from gflqr_cas.baseline import static_lqr_engine
    from gflqr_cas.fuzzy import TreeShape
    from gflqr_cas.genome import decode
    from gflqr_cas.loop import ClosedLoop
    from gflqr_cas.robustness import run_study
    from gflqr_cas.scenarios import training_cases

    shape = TreeShape()
    cases = training_cases()[:2]
    g_eng = ClosedLoop.gflqr(system, shape).engine()
    l_eng = static_lqr_engine(system)
    vec = decode(shape, fixed_genes(shape)).to_vector()
    q = np.tile([100.0, 100.0, 1.0, 1.0], (88, 1))
    settings = StudySettings(draws_per_case=6, spread=0.1, seed=2, chunk_draws=3)
    first = run_study(cases, (g_eng, vec), (l_eng, q), settings, tmp_path)
    assert len(first["case"]) == 2 * 6 * 2
    g, lq = first["controller"] == 0, first["controller"] == 1
    for col in ("case", "draw", "k_m1", "k_m2", "k_l1", "k_l2"):
        np.testing.assert_array_equal(first[col][g], first[col][lq])
    chunks = sorted((tmp_path / "chunks").glob("*.npz"))
    assert len(chunks) == 4
    stamps = {c.name: c.stat().st_mtime_ns for c in chunks}
    chunks[1].unlink()  # as if the study had been interrupted before this chunk
    again = run_study(cases, (g_eng, vec), (l_eng, q), settings, tmp_path)
    for c in sorted((tmp_path / "chunks").glob("*.npz")):
        if c.name != chunks[1].name:
            assert c.stat().st_mtime_ns == stamps[c.name], f"{c.name} was recomputed"
    for col in first:
        np.testing.assert_array_equal(first[col], again[col])


# -- study files: named chunks, checked merge, read-only reads ------------------------


def _columns(case: int, lo: int, hi: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
    k = hi - lo
    draws = np.arange(lo, hi)
    cols = {c: rng.random(2 * k) for c in ("k_m1", "k_m2", "k_l1", "k_l2", "Ts", "IAC1")}
    cols.update({c: rng.random(2 * k) for c in ("IAC2", "var1", "var2", "J")})
    cols.update(
        case=np.full(2 * k, case),
        draw=np.concatenate([draws, draws]),
        controller=np.repeat([0, 1], k),
        status=rng.integers(0, 3, 2 * k),
        steps=rng.integers(1, 600, 2 * k),
        success=rng.random(2 * k) < 0.8,
    )
    return cols


def _synthetic_study(out, cases=(0, 3), draws=5, chunk=2, seed=1):
    from gflqr_cas import study_files as sf

    settings = StudySettings(draws_per_case=draws, chunk_draws=chunk, seed=seed)
    chunk_dir = out / "chunks"
    chunk_dir.mkdir(parents=True)
    sid = sf.study_id(settings)
    sf.write_manifest(chunk_dir, sid, settings, list(cases))
    rng = np.random.default_rng(0)
    parts = []
    for c in sf.plan(sid, list(cases), draws, chunk):
        cols = _columns(c.case, c.lo, c.hi, rng)
        sf.write_chunk(chunk_dir / c.name, cols)
        parts.append(cols)
    expected = {c: np.concatenate([p[c] for p in parts]).astype(sf.DTYPES[c]) for c in COLUMNS}
    return settings, expected


def test_streamed_merge_equals_concatenation_and_ignores_strays(tmp_path) -> None:
    from gflqr_cas import study_files as sf
    from gflqr_cas.robustness import merge_chunks

    _, expected = _synthetic_study(tmp_path)
    chunk_dir = tmp_path / "chunks"
    names = sorted(p.name for p in chunk_dir.glob("*.npz"))
    assert len(names) == 6 and all(sf._NAME.match(n) for n in names)
    # Strays that the old glob counted: a temp file, another study's chunk, junk.
    first = chunk_dir / names[0]
    (chunk_dir / (names[0][:-4] + ".tmp.npz")).write_bytes(first.read_bytes())
    (chunk_dir / ("0" * 12 + names[0][12:])).write_bytes(first.read_bytes())
    (chunk_dir / "case000_draw0000000.npz").write_bytes(first.read_bytes())
    table = merge_chunks(tmp_path)
    for c in COLUMNS:
        assert table[c].dtype == expected[c].dtype
        np.testing.assert_array_equal(table[c], expected[c])
    with np.load(tmp_path / "runs.npz", allow_pickle=False) as npz:
        assert sorted(npz.files) == sorted(COLUMNS)
        np.testing.assert_array_equal(npz["J"], expected["J"])
    # Merging again reuses runs.npz instead of rewriting it.
    stamp = (tmp_path / "runs.npz").stat().st_mtime_ns
    merge_chunks(tmp_path)
    assert (tmp_path / "runs.npz").stat().st_mtime_ns == stamp
    s = statistics(table)
    assert s["n_pairs"] == 2 * 5


def test_missing_and_damaged_chunks_are_named_and_reads_never_write(tmp_path) -> None:
    from gflqr_cas import study_files as sf
    from gflqr_cas.errors import ArtifactError
    from gflqr_cas.robustness import merge_chunks

    _, expected = _synthetic_study(tmp_path)
    chunk_dir = tmp_path / "chunks"
    names = sorted(p.name for p in chunk_dir.glob("*.npz"))
    (chunk_dir / names[-1]).unlink()
    with pytest.raises(ArtifactError, match="incomplete: 1 of 6 chunk files missing"):
        merge_chunks(tmp_path)
    with pytest.raises(ArtifactError, match="incomplete"):
        sf.read_study(tmp_path)
    partial = sf.read_study(tmp_path, allow_incomplete=True)
    assert partial.missing == [names[-1]] and not partial.complete
    assert len(partial["case"]) == len(expected["case"]) - 2  # the last chunk: 1 draw x 2
    assert not (tmp_path / "runs.npz").exists(), "a read wrote runs.npz"
    # Damaged: empty, wrong row count, case column not matching the name.
    (chunk_dir / names[0]).write_bytes(b"")
    with pytest.raises(ArtifactError, match=f"chunk '.*{names[0]}' is damaged"):
        sf.read_study(tmp_path, allow_incomplete=True)
    rng = np.random.default_rng(5)
    sf.write_chunk(chunk_dir / names[0], _columns(0, 0, 1, rng))
    with pytest.raises(ArtifactError, match=r"column 'case' is int32\[2\], not int32\[4\]"):
        sf.read_study(tmp_path, allow_incomplete=True)
    sf.write_chunk(chunk_dir / names[0], _columns(7, 0, 2, rng))
    with pytest.raises(ArtifactError, match="do not match its name"):
        sf.read_study(tmp_path, allow_incomplete=True)


def test_study_directory_refuses_other_settings_on_resume(tmp_path) -> None:
    from gflqr_cas.errors import ArtifactError, ConfigError
    from gflqr_cas.rundir import open_study, resume_study

    settings = StudySettings(draws_per_case=6, seed=2)
    genes = [1, 2, 3]
    with open_study(
        tmp_path / "s", settings=settings, chromosome=genes, controller="/a/b/c.json"
    ) as sd:
        assert len(sd.study) == 12 and not sd.resumed
        with pytest.raises(ArtifactError, match="in use"):
            resume_study(tmp_path / "s")
    record = json.loads((tmp_path / "s" / "study.json").read_text())
    assert record["controller"] == "c.json"  # no machine path in the study record
    for requested, message in (
        ({"draws_per_case": 7}, "draws_per_case 6 (asked: 7)"),
        ({"seed": 0}, "seed 2 (asked: 0)"),
        ({"spread": 0.2}, "spread 0.1 (asked: 0.2)"),
    ):
        with pytest.raises(ConfigError, match=re.escape(message)):
            resume_study(tmp_path / "s", requested=requested)
    with pytest.raises(ConfigError, match="another chromosome"):
        resume_study(tmp_path / "s", chromosome=[1, 2, 4])
    with resume_study(tmp_path / "s", requested={"seed": 2, "draws_per_case": None}) as again:
        assert again.study == sd.study and again.settings == settings
    with pytest.raises(ConfigError, match=re.escape("seed 2 (asked: 5)")):
        open_study(
            tmp_path / "s",
            settings=StudySettings(draws_per_case=6, seed=5),
            chromosome=genes,
            controller="c",
        )
    (tmp_path / "s" / "study.json").write_text("{")
    with pytest.raises(ArtifactError, match=r"study\.json' is not valid JSON"):
        resume_study(tmp_path / "s")
