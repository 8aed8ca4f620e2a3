"""Robustness study: reproducible draws, and statistics on a hand-made result table."""

from __future__ import annotations

import numpy as np
import pytest

from gflqr_cas.robustness import COLUMNS, draws_for_case, format_statistics, statistics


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
    from gflqr_cas.controller import gflqr_steps
    from gflqr_cas.engine import Engine
    from gflqr_cas.fuzzy import TreeShape
    from gflqr_cas.genome import decode
    from gflqr_cas.robustness import StudySettings, run_study
    from gflqr_cas.scenarios import training_cases

    shape = TreeShape()
    cases = training_cases()[:2]
    g_eng = Engine(gflqr_steps(system, shape), system.cfg.sim, system.tau_max)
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
