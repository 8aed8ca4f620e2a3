"""``gflqr-cas verify``: stability certificates and a falsifier for a trained controller.

:func:`verify_job` runs the five checks of ``docs/verification.md`` and writes
``certificate.json``, ``certificate.md``, the figures and the falsifiers' worst cases
into one directory. A check is *enforced* when it concerns the settings the
controller is deployed with (no delay unless its ``[sim]`` has ``delay_steps = 1``);
the job is OK when every enforced check holds.
"""

from __future__ import annotations

import hashlib
import os
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import ConfigError
from ..jobs.common import controller_and_system
from ..scenarios import training_cases
from . import bidsquare, certificate, falsify, linear, roa
from .falsify import FalsifierSettings, replay_case
from .linear import Progress
from .roa import RoaSettings, gflqr_engine

__all__ = ["PRESETS", "VerifySettings", "replay_case", "verify_controller", "verify_job"]


@dataclass(frozen=True)
class VerifySettings:
    """Sizes of every check (see :data:`PRESETS`)."""

    grid_theta1: int = 37
    grid_theta2: int = 73
    spread: float = 0.1
    bid_cells: int = 24
    refine_depth: int = 4
    bid_grid_targets: bool = True
    roa: RoaSettings = field(default_factory=RoaSettings)
    falsifier: FalsifierSettings = field(default_factory=FalsifierSettings)


PRESETS: dict[str, VerifySettings] = {
    "default": VerifySettings(),
    "quick": VerifySettings(
        grid_theta1=5,
        grid_theta2=9,
        bid_cells=12,
        refine_depth=2,
        bid_grid_targets=False,
        roa=RoaSettings(directions=16, fractions=(1.0,), bisections=5),
        falsifier=FalsifierSettings(budget=160, popsize=8),
    ),
}


_CASE_KEYS = ("start_deg", "target_deg", "plant", "j_gf", "j_lqr", "ratio", "failed")


def _deg(x: np.ndarray) -> list[float]:
    return [round(float(v), 6) for v in np.degrees(x)]


def _targets(cfg: Any, s: VerifySettings) -> tuple[np.ndarray, np.ndarray]:
    """Unique training targets, then the ``θ1 × θ2`` grid of the joint box."""
    train = np.unique(np.array([c.xstar for c in training_cases(cfg.cases)]), axis=0)
    t1 = np.radians(np.linspace(0.0, 180.0, s.grid_theta1))
    t2 = np.radians(np.linspace(-180.0, 180.0, s.grid_theta2))
    T1, T2 = np.meshgrid(t1, t2, indexing="ij")
    grid = np.column_stack([T1.ravel(), T2.ravel(), np.zeros((T1.size, 2))])
    return train, grid


def verify_job(
    controller_path: str | Path,
    out_dir: str | Path,
    *,
    preset: str | VerifySettings = "default",
    progress: Progress | None = None,
    reference_q: np.ndarray | None = None,
) -> tuple[dict[str, Any], bool]:
    """Verify a controller; write the certificate into ``out_dir`` (only there).

    Parameters
    ----------
    controller_path:
        A trained-controller JSON file.
    out_dir:
        Output directory (created; a symlink is refused).
    preset:
        ``"default"``, ``"quick"`` or explicit :class:`VerifySettings`.
    progress:
        ``progress(stage, done, total)``.
    reference_q:
        Static-LQR weights the falsifier compares against (default: the baseline
        table's per-case optima).

    Returns
    -------
    certificate, exit_ok
        The certificate (as written to ``certificate.json``) and whether every
        enforced check holds.
    """
    t0 = time.monotonic()
    if isinstance(preset, str):
        if preset not in PRESETS:
            raise ConfigError(f"unknown verify preset '{preset}'; known: {', '.join(PRESETS)}")
        settings, preset_name = PRESETS[preset], preset
    else:
        settings, preset_name = preset, "custom"
    out = certificate.check_out_dir(Path(out_dir))
    ctrl, system = controller_and_system(controller_path)
    delay_deployed = int(system.cfg.sim.delay_steps)
    if np.any(system.arm.gravity != 0):
        raise ConfigError(
            "verify needs targets that are equilibria at zero torque (no gravity); "
            f"this controller's arm has gravity {system.arm.gravity.tolist()}"
        )
    failures: list[str] = []
    checks: dict[str, Any] = {}

    # -- 1. local stability ------------------------------------------------------
    train, grid = _targets(system.cfg, settings)
    plants = linear.vertex_plants(system.n, settings.spread)
    delays = tuple(sorted({0, 1, delay_deployed}))
    loops = linear.build_loops(system, np.vstack([train, grid]), plants, delays=delays)
    local = linear.local_stability(system, ctrl.shape, ctrl.params, loops)
    if progress:
        progress("local stability", 1, 1)
    for di, d in enumerate(loops.delays):
        rho = local.rho[:, :, di]
        t, p = np.unravel_index(int(np.argmax(rho)), rho.shape)
        worst = {
            "rho": float(rho[t, p]),
            "target_deg": _deg(loops.xstars[t, :2]),
            "plant": linear.plant_label(plants[p]),
        }
        holds = bool(rho.max() < 1.0)
        enforced = d == delay_deployed
        key = "local" if d == 0 else f"local_delay{d}"
        checks[key] = {
            "title": f"local stability, delay {d}",
            "status": "holds" if holds else "fails",
            "enforced": enforced,
            "margin": float(1.0 - rho.max()),
            "worst": worst,
            "proves": (
                f"at each of {len(train)} training targets and {len(grid)} grid targets, for "
                f"the nominal plant and the {len(plants) - 1} ±{settings.spread:.0%} vertex "
                f"plants, the sampled-data loop linearised at the target with the tree's "
                f"zero-error Q (bids {local.bids0.tolist()}) and torque delay {d} has "
                "spectral radius < 1, hence the nonlinear loop is locally exponentially "
                "stable there (up to rounding)."
                if holds
                else "nothing: some target/plant has spectral radius >= 1 (see where)."
            ),
            "does_not_prove": "stability between grid targets or inside the plant box "
            "(vertices only), or any size of the region of attraction.",
            "summary": {
                "max spectral radius": float(rho.max()),
                "max radius, nominal plant": float(rho[:, 0].max()),
                "min spectral radius": float(rho.min()),
                "zero-error Q": local.q0.tolist(),
                "unstable (target, plant) pairs": int(np.sum(rho >= 1.0)),
                "Riccati residual (max)": local.care_residual,
                "max |radius(RK4 step) - radius(exact ZOH)|, nominal, delay 0": local.rk4_rho_gap,
            },
        }
        if enforced and not holds:
            failures.append(
                f"local loop (delay {d}) unstable at target {worst['target_deg']} deg, "
                f"bids {local.bids0.tolist()}, plant {worst['plant']} (radius {worst['rho']:.4g})"
            )

    # -- 2. bid square -----------------------------------------------------------
    # The bid square reuses check 1's discretised plants (same targets, first rows
    # training targets), at the deployed delay only.
    n_bid = loops.xstars.shape[0] if settings.bid_grid_targets else train.shape[0]
    bid_loops = linear.LoopSet(
        loops.xstars[:n_bid],
        plants,
        loops.A[:n_bid],
        loops.B[:n_bid],
        loops.Ad[:n_bid],
        loops.Bd[:n_bid],
        (delay_deployed,),
    )
    bid_targets = bid_loops.xstars
    bid = bidsquare.bid_square(
        system,
        ctrl.shape,
        ctrl.params,
        bid_loops,
        cells=settings.bid_cells,
        refine_depth=settings.refine_depth,
        progress=progress,
    )
    holds = bid.worst["rho"] < 1.0
    proven = holds and bid.proven_area >= 1.0
    checks["bid_square"] = {
        "title": "frozen-Q stability over the bid square",
        "status": ("proven" if proven else "sampled") if holds else "fails",
        "enforced": True,
        "margin": float(1.0 - bid.worst["rho"]),
        "worst": bid.worst,
        "proves": (
            f"for the {len(bid_targets)} targets ({bid.targets_distinct} distinct "
            f"linearisations), nominal and vertex plants, delay {delay_deployed}: every "
            f"frozen-Q loop with Q in a certified cell is Schur stable; certified area "
            f"≥ {bid.proven_area:.4%} of [−1, 1]² (small-gain bound per cell, Riccati "
            "monotonicity); the rest is sampled only."
            if holds
            else "nothing for the whole square: some sampled bid pair gives an unstable "
            "frozen loop (see where and unstable)."
        ),
        "does_not_prove": "stability of the real loop, where Q changes with the bids every "
        "step and torques saturate (a frozen-Q loop is not the time-varying loop); "
        "targets between the checked ones.",
        "summary": {
            "max sampled spectral radius": bid.worst["rho"],
            "max sampled spectral radius per plant": bid.worst_by_plant,
            "certified area (lower bound)": bid.proven_area,
            "samples": bid.samples,
            "cells checked": bid.cells_checked,
            "unstable samples (first)": bid.unstable[:5],
            "unproven cells (first)": bid.unproven[:5],
            "Lipschitz constant of log10 q_j in the bids": bid.lipschitz_log10_q,
            "Riccati residual (max)": bid.care_residual,
        },
    }
    if not holds:
        w = bid.worst
        failures.append(
            f"frozen-Q loop unstable at target {w['target_deg']} deg (and the "
            f"{w['targets_sharing_linearisation'] - 1} other targets with its linearisation), "
            f"bids ({w['bids'][0]:.4g}, {w['bids'][1]:.4g}), Q diag "
            f"{[float(f'{v:.4g}') for v in w['q']]}, plant {w['plant']} (radius {w['rho']:.4g})"
        )

    # -- 3. region of attraction --------------------------------------------------
    eng = gflqr_engine(system, ctrl)
    ra = roa.region_of_attraction(system, ctrl, train, settings.roa, engine=eng, progress=progress)
    rows = ra.rows()
    none_ok = [r["target_deg"] for r in rows if r["level"] <= 0]
    smallest = min(rows, key=lambda r: r["ball_radius"])
    checks["roa"] = {
        "title": "region of attraction (sampled)",
        "status": "holds" if not none_ok else "fails",
        "enforced": True,
        "margin": smallest["ball_radius"],
        "worst": {"target_deg": smallest["target_deg"], "level": smallest["level"]},
        "proves": "nothing by itself (sampling): every sampled start on and inside the "
        "largest verified level set of V = δxᵀPδx settled under the nonlinear, "
        "saturated GF-LQR loop (compiled engine, nominal plant).",
        "does_not_prove": "convergence from unsampled starts of the level set; "
        "monotonicity in the level is assumed by the bisection.",
        "summary": {
            "targets": len(rows),
            "runs": ra.runs,
            "smallest ball radius (rad, rad/s)": smallest["ball_radius"],
            "median ball radius": float(np.median([r["ball_radius"] for r in rows])),
            "targets at the search cap (angle extent π)": int(
                sum(r["level_is_search_cap"] for r in rows)
            ),
            "per target": rows,
        },
    }
    if none_ok:
        failures.append(f"no verified level of V at targets {none_ok[:5]} deg")

    # -- 4. falsifier -------------------------------------------------------------
    fs = replace(settings.falsifier, spread=settings.spread)
    problem = falsify.Problem(system, ctrl, fs, reference_q=reference_q)
    rnd = falsify.random_search(problem, progress)
    cm = falsify.cma_search(problem, progress)
    for res in (rnd, cm):
        # Relative to the case file's folder: a certificate folder that is shipped or
        # moved together with its controller replays, and holds no machine path.
        res.case["controller"] = os.path.relpath(Path(controller_path).resolve(), out.resolve())
        falsify.save_case(res.case, out / f"worst_{res.method}.json", certificate.atomic_write)
    failed = rnd.case["failed"] or cm.case["failed"]
    worst_case = cm.case if cm.best_value >= rnd.best_value else rnd.case
    beats = cm.best_value > rnd.best_value
    checks["falsifier"] = {
        "title": "falsifier (CMA-ES vs random, equal budget)",
        "status": "fails" if failed else "holds",
        "enforced": True,
        "margin": worst_case["ratio"],
        "worst": {
            "start_deg": worst_case["start_deg"],
            "target_deg": worst_case["target_deg"],
            "plant": worst_case["plant"],
        },
        "proves": "nothing (search): the worst cost ratio J_GF/J_LQR found, and whether "
        "any GF-LQR run failed to settle.",
        "does_not_prove": "that no worse case exists.",
        "summary": {
            "budget per method": fs.budget,
            "CMA-ES worst ratio": cm.case["ratio"],
            "random worst ratio": rnd.case["ratio"],
            "CMA-ES beats random": beats,
            "note": ""
            if beats
            else "CMA-ES did not beat random sampling at this budget: "
            "the landscape is flat or rugged at this resolution, or the budget is too small "
            "for the restarts to pay off.",
            "CMA-ES case": {k: cm.case[k] for k in _CASE_KEYS},
            "random case": {k: rnd.case[k] for k in _CASE_KEYS},
        },
    }
    if failed:
        c = cm.case if cm.case["failed"] else rnd.case
        failures.append(
            f"GF-LQR run did not settle: start {c['start_deg']} deg, target "
            f"{c['target_deg']} deg, plant {c['plant']}"
        )

    worst_res = max(local.care_residual, bid.care_residual)
    if worst_res > system.cfg.lqr.care_tol:
        failures.append(
            f"Riccati solves of the linear checks are inaccurate (relative residual "
            f"{worst_res:.3g} > care_tol {system.cfg.lqr.care_tol:g}); margins are not reliable"
        )
    passed = not (worst_res > system.cfg.lqr.care_tol) and all(
        chk["status"] != "fails" for chk in checks.values() if chk["enforced"]
    )
    cert = {
        "schema": certificate.CERT_SCHEMA,
        "schema_version": 1,
        "controller": str(controller_path),
        "chromosome_sha256": hashlib.sha256(np.asarray(ctrl.genes).tobytes()).hexdigest(),
        "preset": preset_name,
        "settings": asdict(settings),
        "deployed_delay_steps": delay_deployed,
        "passed": bool(passed),
        "failures": failures,
        "checks": checks,
        "elapsed_seconds": round(time.monotonic() - t0, 1),
    }
    certificate.figures(out, bid, local, (settings.grid_theta1, settings.grid_theta2))
    certificate.write_certificate(out, cert)
    return cert, bool(passed)


verify_controller = verify_job
