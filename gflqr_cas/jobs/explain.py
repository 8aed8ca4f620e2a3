"""``gflqr-cas explain``: a controller's rule bases as tables; optionally one traced run."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..files import check_output_path
from .common import FloatSeq, check_angles, controller_and_system


@dataclass
class ExplainResult:
    """The rule-base text, and with a trace its run's summary and the CSV written."""

    text: str
    summary: dict[str, Any] | None = None
    trace: Path | None = None


def explain(
    controller_path: str | Path,
    *,
    trace: bool = False,
    start_deg: FloatSeq = (180.0, 0.0),
    target_deg: FloatSeq = (90.0, 45.0),
    out_path: str | Path = "trace.csv",
) -> ExplainResult:
    """Explain ``controller_path``; with ``trace``, simulate one case and write its CSV.

    The start and target angles are checked (finite, inside the URDF's limits) and
    the output path is checked before the simulation runs.
    """
    from .. import explain as ex

    out = check_output_path(out_path) if trace else None
    ctrl, system = controller_and_system(controller_path)
    text = ex.explain_text(ctrl)
    if out is None:
        return ExplainResult(text)
    check_angles(system, start_deg, "--start")
    check_angles(system, target_deg, "--target")
    tr = ex.compute_trace(system, ctrl, list(start_deg), list(target_deg))
    ex.write_trace(tr, ctrl.shape, out)
    return ExplainResult(text, tr.result.summary(), out)
