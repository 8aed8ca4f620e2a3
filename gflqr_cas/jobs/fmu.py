"""``gflqr-cas export-fmu`` and ``validate-fmu``."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..errors import ArtifactError
from ..files import check_output_path


def export_fmu(
    controller_path: str | Path, out_path: str | Path, *, fmi_version: int = 2, plant: bool = False
) -> Path:
    """Export a controller file's law (or, with ``plant``, its arm) as an FMU at ``out_path``.

    The path is checked before the (slow) build: a device, folder or symlink there is
    refused, never replaced.
    """
    from ..fmu import export_controller_file

    out = check_output_path(out_path)
    return export_controller_file(controller_path, out, fmi_version=fmi_version, plant=plant)


@dataclass
class ValidationResult:
    """What was checked (one line each), the report's values and the verdict."""

    checked: list[str]
    values: dict[str, Any]
    passed: bool


def _checked(summary: dict[str, Any]) -> list[str]:
    """Say in words what the validator ran, from its summary (not what its help promises)."""
    lines = ["fmpy's model-description and archive validation"]
    cases = int(summary.get("cases", 0) or 0)
    kind = summary.get("kind", "")
    comparisons = [k.split(", ", 1)[1] for k in summary if k.startswith("max state deviation, ")]
    if cases:
        lines.append(f"closed-loop co-simulation on {cases} cases: " + "; ".join(comparisons))
    else:
        lines.append(
            f"no closed-loop co-simulation (a {kind or 'this'} FMU has no known law to compare)"
        )
    return lines


def validate_fmu(path: str | Path, *, master: str | None = None) -> ValidationResult:
    """Validate an FMU with fmpy and co-simulate it against the toolkit.

    ``master`` (``"sequential"`` or ``"jacobi"``) picks the co-simulation master; ``None``
    keeps the validator's default.
    """
    from ..fmu import check_fmu

    p = Path(path)
    if not p.is_file():
        raise ArtifactError(f"FMU '{p}' does not exist or is not a file")
    import zipfile

    if not zipfile.is_zipfile(p):
        raise ArtifactError(f"'{p}' is not an FMU (not a zip archive)")
    # The fmu branch adds `master` to check_fmu; pass it only when asked so that the
    # default stays the validator's own.
    kwargs: dict[str, Any] = {} if master is None else {"master": master}
    report = check_fmu(p, **kwargs)
    values = report.summary()
    return ValidationResult(_checked(values), values, bool(report.ok))
