"""Seed study: how reliable is a training preset? Run it on several seeds, one after another.

Run by hand: ``python benchmarks/train_seeds.py [--preset default] [--seeds 0-4]
[--out runs/seeds]``. Each seed is a real ``gflqr-cas train`` in its own process (so
the wall time includes start-up, the engine build if not cached, and the baseline),
in ``<out>/<preset>-seed<k>``. Per seed it prints the score over the 88 cases, the
cases below 1, the wall time, the chromosome evaluations, and where the best stopped
moving: the first generation (and evaluation count) from which the best stayed within
``--tol`` of its final value (generation 0 includes the CMA-ES stage), the CMA-ES
stage's own best and the evaluations after which the stage's best stayed within
``--tol`` of its end (from the run's ``cma_history.csv``: what a shorter stage would
have kept), and the 15-minute load average when the seed ended (wall times are only
comparable at equal load). Then the median over the seeds. The table is also
written to ``<out>/<preset>-seeds.json``. Extra ``train`` options (``--config`` with a
``[train]`` table, ``--generations``) pass through.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from gflqr_cas.runfiles import CMA_HISTORY, read_cma_history, stage_plateau


def parse_seeds(text: str) -> list[int]:
    """``"0-4"`` or ``"0,2,3"`` → list of seeds."""
    out: list[int] = []
    for part in text.split(","):
        if "-" in part:
            lo, hi = part.split("-")
            out.extend(range(int(lo), int(hi) + 1))
        elif part:
            out.append(int(part))
    return out


def plateau(history: Path, tol: float) -> tuple[int, int]:
    """First generation (and evaluations) from which the best stays within ``tol`` of its end."""
    with history.open() as fh:
        rows = list(csv.DictReader(fh))
    best = np.array([float(r["best"]) for r in rows])
    evals = np.array([int(r["evaluations"]) for r in rows])
    # The same rule as the stage's plateau (evaluations grow with the generation).
    at = stage_plateau(evals, best, tol)
    return int(rows[int(np.searchsorted(evals, at))]["generation"]), at


def run_seed(preset: str, seed: int, out: Path, extra: list[str], tol: float) -> dict[str, Any]:
    """One ``gflqr-cas train`` run; its summary and plateau."""
    run_dir = out / f"{preset}-seed{seed}"
    cmd = [sys.executable, "-m", "gflqr_cas.cli", "train", "--preset", preset]
    cmd += ["--seed", str(seed), "--out", str(run_dir), *extra]
    t0 = time.monotonic()
    proc = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.monotonic() - t0
    # The 15-minute load average at the end: an honest label for a wall time measured
    # on a machine that was not idle.
    load = os.getloadavg()[2]
    if proc.returncode != 0:
        raise SystemExit(f"seed {seed} failed ({proc.returncode}):\n{proc.stderr[-2000:]}")
    summary = json.loads((run_dir / "summary.json").read_text())
    gen, evals = plateau(run_dir / "history.csv", tol)
    stage_flat = None
    if (run_dir / CMA_HISTORY).is_file():
        stage_evals, stage_best, _ = read_cma_history(run_dir / CMA_HISTORY)
        stage_flat = stage_plateau(stage_evals, stage_best, tol)
    return {
        "seed": seed,
        "score": summary["score"],
        "cases_below_one": summary["cases_below_one"],
        "cases": summary["cases"],
        "wall_seconds": round(wall, 1),
        "evaluations": summary["evaluations"],
        "plateau_generation": gen,
        "plateau_evaluations": evals,
        "generations": summary["generation"],
        "cma_score": summary.get("cma", {}).get("score"),
        "cma_seconds": summary.get("cma", {}).get("seconds"),
        "cma_plateau_evaluations": stage_flat,
        "load15": round(load, 2),
        "run_dir": str(run_dir),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--preset", default="default", help="Training preset (default: default).")
    ap.add_argument("--seeds", default="0-4", help="Seeds: '0-4' or '0,2,3' (default 0-4).")
    ap.add_argument("--out", default="runs/seeds", help="Parent directory of the runs.")
    ap.add_argument("--tol", type=float, default=1e-4, help="Plateau tolerance on the best.")
    args, extra = ap.parse_known_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    print(
        f"{'seed':>4} {'score':>7} {'<1':>6} {'wall s':>7} {'evals':>8} {'plateau gen':>11} "
        f"{'at evals':>9} {'CMA-ES':>7} {'flat from':>9} {'load':>5}",
        flush=True,
    )
    for seed in parse_seeds(args.seeds):
        r = run_seed(args.preset, seed, out, extra, args.tol)
        rows.append(r)
        print(
            f"{seed:>4} {r['score']:7.4f} {r['cases_below_one']:>3}/{r['cases']:<2} "
            f"{r['wall_seconds']:7.0f} {r['evaluations']:>8} {r['plateau_generation']:>11} "
            f"{r['plateau_evaluations']:>9} "
            + (f"{r['cma_score']:7.4f}" if r["cma_score"] is not None else f"{'-':>7}")
            + f" {r['cma_plateau_evaluations'] or '-':>9}"
            + f" {r['load15']:5.2f}",
            flush=True,
        )
    med = {
        k: float(np.median([r[k] for r in rows]))
        for k in ("score", "cases_below_one", "wall_seconds", "evaluations")
    }
    print(
        f"median: score {med['score']:.4f}, {med['cases_below_one']:g} below 1, "
        f"{med['wall_seconds']:.0f} s, {med['evaluations']:.0f} evaluations"
    )
    (out / f"{args.preset}-seeds.json").write_text(
        json.dumps({"preset": args.preset, "extra": extra, "runs": rows, "median": med}, indent=1)
    )


if __name__ == "__main__":
    main()
