"""``gflqr-cas polish``: greedy local search from a trained controller (a memetic polish)."""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..config import comma_floats
from ..errors import ConfigError
from ..files import check_output_path
from ..genome import SYMMETRIES, Genome
from .progress import BarFactory, no_bars


@dataclass
class PolishResult:
    """Scores before and after, sweeps done, cases below 1 and the file written."""

    before: float
    after: float
    sweeps: int
    cases_below_one: int
    cases: int
    path: Path


def polish(
    controller_path: str | Path,
    out_path: str | Path,
    *,
    sweeps: int = 3,
    seed: int = 0,
    plants: Sequence[str] = (),
    symmetry: str = "none",
    bars: BarFactory = no_bars,
) -> PolishResult:
    """Polish a controller's genes against its training cases; save a new controller.

    ``plants`` (``"k_m1,...,k_mn,k_l1,...,k_ln"`` each, as ``--plant`` takes them)
    adds, for every one, the same cases on that scaled arm to the objective, against
    the same nominal baseline: the objective is the mean of the nominal score and
    theirs, so that the polish repairs what fails on, say, the light arm under a
    one-sample delay. The file's score (and ``PolishResult``'s) stay the nominal
    score; the objective is recorded beside it.

    ``symmetry`` ``odd`` or ``even`` moves only the genes of that mirror-symmetric
    search space (docs/conventions.md §5), so that a tree trained in it (the default
    preset's ``odd``) stays mirror-symmetric, and the objective runs one case per
    mirror class, half the runs; ``none`` (the default) moves every gene.

    The new file records where it came from by file name only (``polish.from``): a
    controller file is shipped and shared, and must not carry this machine's paths.
    """
    from ..artifacts import load_controller, make_controller, save_controller
    from ..baseline import compute_baseline
    from ..scenarios import training_cases
    from ..training import Evaluator, local_search
    from .common import build

    if sweeps < 1:
        raise ConfigError(f"--sweeps must be a positive integer, got {sweeps}")
    if seed < 0:
        raise ConfigError(f"--seed must be a non-negative integer, got {seed}")
    if symmetry not in SYMMETRIES:
        raise ConfigError(f"--symmetry must be one of {', '.join(SYMMETRIES)}, got '{symmetry}'")
    out = check_output_path(out_path)
    ctrl = load_controller(controller_path)
    if symmetry != "none" and not Genome(ctrl.shape, symmetry).holds(ctrl.genes):
        raise ConfigError(
            f"{Path(controller_path).name} is not {symmetry}-symmetric (trained in "
            "another search space, or polished gene by gene): polish it with "
            "--symmetry none, or give a controller of that space"
        )
    system = build(ctrl.config)
    factors = [_plant(text, system.n) for text in plants]
    n_cases = ctrl.training.get("n_cases")
    cases = training_cases(ctrl.config.cases, n_joints=system.n)
    if isinstance(n_cases, int) and n_cases < len(cases):
        cases = cases[:n_cases]
    base = compute_baseline(system, cases)
    nominal = Evaluator(system, ctrl.shape, cases, base)
    # The objective: the nominal arm and every scaled one, one case per mirror class
    # when the search stays mirror-symmetric (the ratios of a class agree to rounding).
    mirror = symmetry != "none"
    evaluator = nominal
    if factors or mirror:
        evaluator = Evaluator(
            system,
            ctrl.shape,
            cases,
            None,
            mirror=mirror,
            conditions=[(nominal.engine, base)] * (1 + len(factors)),
            plants=[np.ones(2 * system.n), *factors],
        )
    bar = bars("polish (genes tried)", "gene")

    def progress(done: int, total: int, score: float) -> None:
        bar.update(done, total, score=f"{score:.4f}")

    t0 = time.monotonic()
    try:
        genes, score, history = local_search(
            ctrl.shape,
            evaluator,
            ctrl.genes,
            sweeps=sweeps,
            seed=seed,
            symmetry=symmetry,
            progress=progress,
        )
    finally:
        bar.close()
    ratios = nominal.ratios(genes)[0]
    # The objective's scores are the nominal 88-case score only without scaled arms
    # and mirror classes; otherwise both ends are rescored on the nominal arm.
    exact = evaluator is nominal
    before = float(history[0]) if exact else float(nominal(ctrl.genes[None, :])[0])
    after = float(score) if exact else float(ratios.mean())
    training: dict[str, Any] = dict(ctrl.training)
    training["polish"] = {
        "from": Path(controller_path).name,
        "sweeps": len(history) - 1,
        "seed": seed,
        "symmetry": symmetry,
        "scores": history,
        "seconds": round(time.monotonic() - t0, 1),
    }
    if factors:
        # ``scores`` are the objective's (nominal and scaled arms together).
        training["polish"]["plants"] = [k.tolist() for k in factors]
    if isinstance(ctrl.training.get("polish"), dict):
        # A polish of a polished tree keeps the record of the earlier one(s).
        training["polish"]["previous"] = ctrl.training["polish"]
    training["score"] = after
    save_controller(make_controller(system, ctrl.shape, genes, training=training), out)
    return PolishResult(
        before=before,
        after=after,
        sweeps=len(history) - 1,
        cases_below_one=int(np.sum(ratios < 1)),
        cases=len(cases),
        path=out,
    )


def _plant(text: str, n: int) -> np.ndarray:
    """``--plant``'s ``2 n`` positive plant factors, or an error naming the option."""
    k = np.array(comma_floats(text) or [], dtype=float)
    if k.shape != (2 * n,) or not np.all(np.isfinite(k) & (k > 0)):
        raise ConfigError(
            f"--plant takes {2 * n} positive factors k_m1..k_m{n},k_l1..k_l{n} for this "
            f"{n}-joint arm, got '{text}'"
        )
    return k
