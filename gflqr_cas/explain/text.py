"""What a trained controller *is*, as text: model, settings, training metadata, rule bases."""

from __future__ import annotations

import hashlib
import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from ..artifacts import TrainedController
from ..fuzzy import (
    format_tree,
)


def _fmt(value: Any) -> str:
    """One scalar as text, deterministic across runs and platforms."""
    if isinstance(value, (bool, np.bool_)):
        return str(bool(value))
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    if isinstance(value, (float, np.floating)):
        v = float(value)
        # +0.0 turns -0.0 into 0.0, as fuzzy.format_tree does.
        return f"{v + 0.0:.6g}" if math.isfinite(v) else str(v)
    if value is None:
        return "none"
    return str(value)


def _is_scalar(value: Any) -> bool:
    return value is None or isinstance(value, (bool, int, float, str, np.generic))


def _summarise(value: Any) -> str:
    """A short one-line rendering of a metadata value (lists are summarised, not dumped)."""
    if _is_scalar(value):
        return _fmt(value)
    if isinstance(value, Sequence) and not isinstance(value, str):
        items = list(value)
        if all(_is_scalar(v) for v in items) and len(items) <= 6:
            return "[" + ", ".join(_fmt(v) for v in items) + "]"
        numeric = [
            float(v)
            for v in items
            if isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool)
        ]
        if items and len(numeric) == len(items):
            # A long numeric list (a score history, say): its extent and end points
            # tell the story; the full list stays in the JSON file.
            return (
                f"{len(items)} values, first {_fmt(numeric[0])}, last {_fmt(numeric[-1])}, "
                f"min {_fmt(min(numeric))}, max {_fmt(max(numeric))}"
            )
        return f"{len(items)} items"
    if isinstance(value, Mapping):
        return f"{len(value)} entries"
    return type(value).__name__


def _metadata_lines(data: Mapping[str, Any], prefix: str = "", depth: int = 0) -> list[str]:
    lines: list[str] = []
    for key in sorted(data, key=str):
        value = data[key]
        name = f"{prefix}{key}"
        # Nested tables (e.g. GA settings) are flattened to dotted keys two levels deep;
        # deeper structure is only counted so the header stays a summary.
        if isinstance(value, Mapping) and value and depth < 2:
            lines += _metadata_lines(value, prefix=f"{name}.", depth=depth + 1)
        else:
            lines.append(f"  {name} = {_summarise(value)}")
    return lines


def _settings_line(section: str, values: Mapping[str, Any]) -> str:
    return f"  [{section}] " + " ".join(f"{k}={_summarise(v)}" for k, v in values.items())


def explain_text(ctrl: TrainedController) -> str:
    """Human-auditable description of a trained controller.

    Parameters
    ----------
    ctrl : TrainedController
        A controller, e.g. from :func:`gflqr_cas.artifacts.load_controller`.

    Returns
    -------
    str
        A header (model, settings, chromosome digest, training metadata), then
        :func:`gflqr_cas.fuzzy.format_tree`: each system's rule grid with
        linguistic labels, its ``IF … THEN …`` rules and the Q bounds. The text is
        deterministic: the same controller always gives the same bytes.
    """
    m = ctrl.model
    genes = np.asarray(ctrl.genes, dtype=np.int64)
    # A digest of the chromosome lets two printouts be compared at a glance.
    digest = hashlib.sha256(genes.astype("<i8").tobytes()).hexdigest()[:16]
    lines = ["GF-LQR controller", "", "Model"]
    lines.append(f"  source = {_fmt(m.get('source'))}")
    lines.append(f"  urdf_sha256 = {_fmt(m.get('urdf_sha256'))}")
    lines.append(f"  joints = {_summarise(m.get('joint_names', []))}")
    lines.append(f"  tau_max = {_summarise(m.get('tau_max', []))} N m")
    lines.append(f"  gravity = {_summarise(m.get('gravity', []))} m/s^2")
    lines.append("")
    lines.append("Settings (SI units: s, rad, N m; none = the default: paper arm, URDF efforts)")
    cfg = ctrl.config.to_dict(compact=True)
    for section in ("plant", "sim", "lqr"):
        lines.append(_settings_line(section, cfg[section]))
    lines.append("")
    # The conventions a reader needs to turn the rule tables into torques.
    sh = ctrl.shape
    n = sh.n_joints
    lines.append("Control law (every step)")
    lines.append(
        "  errors: e_i = θ*_i - θ_i [rad], ė_i = -θ̇_i [rad/s]; bid inputs "
        f"e_i/E, ė_i/V with E = {_fmt(sh.error_scale)} rad, V = {_fmt(sh.rate_scale)} rad/s, "
        "clipped to [-1, 1]"
    )
    states = [f"θ{i + 1}" for i in range(n)] + [f"θ̇{i + 1}" for i in range(n)]
    lines.append(
        f"  Q = diag(q1..q{sh.n_q}) on the state [{', '.join(states)}]; "
        f"R = {_fmt(ctrl.config.lqr.r)} I; CARE re-solved with this step's Q, linearised at the "
        f"{ctrl.config.lqr.linearize}"
    )
    lines.append("  tau = sat(-K (x - x*)), K = R^-1 B^T P, |tau_i| <= tau_max_i")
    lines.append("")
    lines.append(f"Chromosome: {genes.size} genes, sha256 {digest}")
    lines.append("")
    lines.append("Training")
    meta = _metadata_lines(ctrl.training)
    lines += meta if meta else ["  (no training metadata)"]
    lines.append("")
    return "\n".join(lines) + "\n" + format_tree(ctrl.shape, ctrl.params)
