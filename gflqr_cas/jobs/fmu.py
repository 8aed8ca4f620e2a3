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


def validate_fmu(path: str | Path, *, master: str | None = None) -> ValidationResult:
    """Validate an FMU with fmpy and co-simulate it against the toolkit.

    ``master`` (``"sequential"``, ``"jacobi"`` or ``"libcosim"``) picks the co-simulation
    master; ``None`` keeps the validator's default. ``"libcosim"`` runs the controller
    with its plant in libcosim (:mod:`gflqr_cas.fmu.libcosim`) and fails unless the
    toolkit's jacobi master gives the same bits.
    """
    from ..fmu import check_fmu

    p = Path(path)
    if not p.is_file():
        raise ArtifactError(f"FMU '{p}' does not exist or is not a file")
    import zipfile

    if not zipfile.is_zipfile(p):
        raise ArtifactError(f"'{p}' is not an FMU (not a zip archive)")
    kwargs: dict[str, Any] = {} if master is None else {"master": master}
    report = check_fmu(p, **kwargs)
    # What the validator says it ran, not what its help promises.
    return ValidationResult(list(report.checked), report.summary(), bool(report.ok))
