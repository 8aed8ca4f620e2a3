"""Monte Carlo robustness study (docs/conventions.md §7) on the compiled engine.

Each case is run again on plants whose link masses and lengths are drawn
independently and uniformly within ``±spread`` of nominal (``r_i``, ``I_i`` follow),
with GF-LQR and with that case's optimal static LQR on the same draws; the
controllers keep the nominal model. Results are written chunk by chunk (``.npz``,
one array per column), so an interrupted study resumes without redoing a finished
chunk, and merged into one columnar file at the end.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .engine import Engine
from .loop import BatchResult, Status
from .paper import PAPER_SUCCESS
from .scenarios import Case, measurement_noise

CONTROLLERS = ("gflqr", "lqr")

def study_columns(n_joints: int = 2) -> tuple[str, ...]:
    """A study's columns for an ``n_joints`` arm: scale factors, IAC and control
    variance one per joint (``n_joints = 2``: :data:`COLUMNS`)."""
    from .study_files import dtypes_for

    return tuple(dtypes_for(n_joints))


#: The columns of a study of the paper's 2-joint arm.
COLUMNS = study_columns(2)


def draws_for_case(
    case_index: int, n_draws: int, spread: float, seed: int, n_joints: int = 2
) -> np.ndarray:
    """Plant scale factors ``(n_draws, 2 n)`` for one case: ``[k_m1..k_mn, k_l1..k_ln]``.

    Seeded by ``(seed, case)``, so a case's draws never depend on chunking or on which
    other cases are run, and both controllers get the same plants. For two joints
    these are the draws of the first release (same generator call, same numbers).
    """
    rng = np.random.default_rng([seed, case_index])
    return rng.uniform(1.0 - spread, 1.0 + spread, size=(n_draws, 2 * n_joints))


@dataclass(frozen=True)
class StudySettings:
    """Size and seed of a study, and its deployment conditions (docs/conventions.md §9).

    ``delay_steps`` and ``settling`` left ``None`` keep the controller's own; ``noise``
    ``(σ_angle, σ_rate)`` (rad, rad/s) adds measurement noise, ``None`` none.
    """

    draws_per_case: int = 200
    spread: float = 0.10
    seed: int = 0
    chunk_draws: int = 2000  # draws per case per chunk file
    delay_steps: int | None = None
    settling: str | None = None
    noise: tuple[float, float] | None = None


def _rows(
    case: Case, first_draw: int, draws: np.ndarray, ctrl_id: int, res: BatchResult
) -> dict[str, np.ndarray]:
    n = len(draws)
    joints = range(draws.shape[1] // 2)
    rows: dict[str, np.ndarray] = {
        "case": np.full(n, case.index, np.int32),
        "draw": np.arange(first_draw, first_draw + n, dtype=np.int32),
    }
    rows.update({f"k_m{j + 1}": draws[:, j] for j in joints})
    rows.update({f"k_l{j + 1}": draws[:, len(joints) + j] for j in joints})
    rows.update(
        {
            "controller": np.full(n, ctrl_id, np.int8),
            "status": res.status.astype(np.int8),
            "steps": res.steps.astype(np.int32),
            "Ts": res.ts,
        }
    )
    rows.update({f"IAC{j + 1}": res.iac[:, j] for j in joints})
    rows.update({f"var{j + 1}": res.tau_var[:, j] for j in joints})
    rows.update({"J": res.cost, "success": (res.status == Status.SETTLED)})
    return rows


def run_study(
    cases: list[Case],
    gflqr: tuple[Engine, np.ndarray],
    lqr: tuple[Engine, np.ndarray],
    settings: StudySettings,
    out_dir: Path,
    *,
    map: Callable[..., Iterable[BatchResult]] | None = None,
    progress: Callable[[int, int], None] | None = None,
    study: str | None = None,
) -> Mapping[str, np.ndarray]:
    """Run (or resume) a study; returns the merged columns (read on first access).

    ``gflqr`` is the GF-LQR engine with its tree parameter vector; ``lqr`` the
    static-LQR engine (``ctrl = q``) with the per-case optimal weights ``(n_cases, 2 n)``;
    the arm's joint count ``n`` is the engines' (``nplant = 2 n``).
    ``study`` is the id in the chunk names (:class:`gflqr_cas.rundir.StudyDirectory`
    gives one; by default a digest of ``settings``). Chunks are named, written and
    checked by :mod:`gflqr_cas.study_files`.
    """
    from . import study_files as sf

    chunk_dir = out_dir / "chunks"
    chunk_dir.mkdir(parents=True, exist_ok=True)
    sid = study or sf.study_id(settings)
    n_joints = gflqr[0].nplant // 2
    sf.write_manifest(chunk_dir, sid, settings, [c.index for c in cases], n_joints)
    n = settings.draws_per_case
    by_index = {c.index: c for c in cases}
    todo = sf.plan(sid, list(by_index), n, settings.chunk_draws, n_joints)
    columns = study_columns(n_joints)
    total = len(todo)
    done = 0
    for chunk in todo:
        case, lo, hi = by_index[chunk.case], chunk.lo, chunk.hi
        path = chunk_dir / chunk.name
        # A chunk that is there but damaged is not finished: it is run again.
        if not sf.chunk_is_good(chunk_dir, chunk):
            draws = draws_for_case(case.index, n, settings.spread, settings.seed, n_joints)[lo:hi]
            k = len(draws)
            cols: list[dict[str, np.ndarray]] = []
            for ctrl_id, (eng, params) in enumerate((gflqr, lqr)):
                ctrl = params if params.ndim == 1 else params[case.index]
                # Seeded by (seed, case, draw): both controllers measure the same noise.
                noise = None
                if settings.noise:
                    noise = measurement_noise(
                        settings.seed, case.index, range(lo, hi), eng.max_run, settings.noise
                    )
                res = eng.run(
                    np.tile(case.x0, (k, 1)),
                    np.tile(case.xstar, (k, 1)),
                    np.tile(ctrl, (k, 1)),
                    draws,
                    map=map,
                    # chunks small enough to keep every core busy on one case's draws
                    chunk=max(64, -(-k // (2 * eng.threads))),
                    noise=noise,
                )
                cols.append(_rows(case, lo, draws, ctrl_id, res))
            merged = {c: np.concatenate([part[c] for part in cols]) for c in columns}
            sf.write_chunk(path, merged)
        done += 1
        if progress:
            progress(done, total)
    return merge_chunks(out_dir)


def merge_chunks(out_dir: Path) -> Mapping[str, np.ndarray]:
    """Check the study's chunks and stream them into ``runs.npz``; return its columns.

    Only the chunks named in ``chunks/manifest.json`` count; a missing or damaged one
    is an :class:`~gflqr_cas.errors.ArtifactError` naming it. An up-to-date
    ``runs.npz`` is reused, not rewritten. Columns are read on first access. To
    only read a study (figures, report), use :func:`gflqr_cas.study_files.read_study`.
    """
    from .study_files import merge

    return merge(out_dir)


QUANTILES = (0.05, 0.25, 0.5, 0.75, 0.95)


def _describe(values: np.ndarray) -> dict[str, float]:
    if values.size == 0:
        return {"n": 0}
    q = np.quantile(values, QUANTILES)
    out = {"n": float(values.size), "mean": float(values.mean())}
    out.update({f"p{int(p * 100):02d}": float(v) for p, v in zip(QUANTILES, q, strict=True)})
    return out


def statistics(table: Mapping[str, np.ndarray]) -> dict[str, Any]:
    """Success rates (overall and per case) and, over runs both controllers finish,
    the distributions of settling time, IAC and control variance per controller.

    ``IAC`` and ``control_variance`` sum over the joints (``IAC1``, ``IAC2``, … as
    many as the table has); ``n_joints`` is recorded.
    """
    n_joints = sum(1 for c in table if c.startswith("k_m"))
    iacs = [f"IAC{j}" for j in range(1, n_joints + 1)]
    variances = [f"var{j}" for j in range(1, n_joints + 1)]
    ctrl = table["controller"]
    stats: dict[str, Any] = {"success": {}, "success_per_case": {}, "both_finished": {}}
    cases = np.unique(table["case"])
    for cid, name in enumerate(CONTROLLERS):
        m = ctrl == cid
        stats["success"][name] = float(table["success"][m].mean()) if m.any() else float("nan")
        stats["success_per_case"][name] = {
            int(c): float(table["success"][m & (table["case"] == c)].mean()) for c in cases
        }
    # Pair the two controllers' runs by (case, draw).
    key = table["case"].astype(np.int64) * 10_000_000 + table["draw"]
    g, lq = ctrl == 0, ctrl == 1
    order_g = np.argsort(key[g], kind="stable")
    order_l = np.argsort(key[lq], kind="stable")
    kg, kl = key[g][order_g], key[lq][order_l]
    common, ig, il = np.intersect1d(kg, kl, return_indices=True)
    both = table["success"][g][order_g][ig] & table["success"][lq][order_l][il]
    stats["n_pairs"] = int(common.size)
    stats["n_both_finished"] = int(both.sum())
    for cid, name, order, idx in ((0, "gflqr", order_g, ig), (1, "lqr", order_l, il)):
        mask = ctrl == cid
        sel = {c: table[c][mask][order][idx][both] for c in ("Ts", *iacs, *variances)}
        # Summed joint by joint in order, so two joints give the first release's numbers.
        total_iac, total_var = sel[iacs[0]], sel[variances[0]]
        for c in iacs[1:]:
            total_iac = total_iac + sel[c]
        for c in variances[1:]:
            total_var = total_var + sel[c]
        stats["both_finished"][name] = {
            "Ts": _describe(sel["Ts"]),
            "IAC": _describe(total_iac),
            **{c: _describe(sel[c]) for c in iacs},
            "control_variance": _describe(total_var),
        }
    if n_joints != 2:
        stats["n_joints"] = n_joints
    return stats


def format_statistics(stats: dict[str, Any]) -> str:
    """The statistics as a plain-text table, with the paper's success rates beside ours."""
    lines = [f"conditions: {stats['conditions']}"] if "conditions" in stats else []
    lines.append("success rate (all runs):")
    # The paper's rates are its 2-joint arm's: named so beside another arm's.
    paper_arm = "paper" if int(stats.get("n_joints", 2)) == 2 else "paper, 2-joint arm"
    for name in CONTROLLERS:
        ours, paper = 100 * stats["success"][name], 100 * PAPER_SUCCESS[name]
        lines.append(f"  {name:<6} {ours:7.2f} %   ({paper_arm}: {paper:.1f} %)")
    lines.append(f"runs both finish: {stats['n_both_finished']} of {stats['n_pairs']} paired draws")
    n_joints = int(stats.get("n_joints", 2))
    iac_sum = "+".join(f"IAC{j}" for j in range(1, n_joints + 1))
    width = max(18, len(iac_sum) + 9)  # 18 for two joints
    head = f"  {'metric':<{width}}{'ctrl':<7}" + "".join(
        f"{h:>11}" for h in ("mean", "p05", "p25", "median", "p75", "p95")
    )
    lines.append(head)
    for metric, label in (
        ("Ts", "Ts [s]"),
        ("IAC", f"{iac_sum} [N m s]"),
        ("control_variance", "var [N² m²]"),
    ):
        for name in CONTROLLERS:
            d = stats["both_finished"][name][metric]
            if d.get("n", 0) == 0:
                lines.append(f"  {label:<{width}}{name:<7}{'(none)':>11}")
                continue
            vals = [d["mean"], d["p05"], d["p25"], d["p50"], d["p75"], d["p95"]]
            lines.append(f"  {label:<{width}}{name:<7}" + "".join(f"{v:11.4g}" for v in vals))
    return "\n".join(lines)
