"""``gflqr-cas verify``: stability certificates and a falsifier for a trained controller.

The numerics are :mod:`gflqr_cas.verify`; this job drives them with one progress bar
per stage and reads back the verdict the certificate states.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from .common import output_dir
from .progress import Bar, BarFactory, no_bars


@dataclass
class VerifyResult:
    """Where the certificate went, its one-line verdict per check and whether all hold."""

    out_dir: Path
    verdicts: list[str]
    failures: list[str]
    ok: bool


def verify(
    controller_path: str | Path,
    out_dir: str | Path,
    *,
    preset: str = "default",
    bars: BarFactory = no_bars,
) -> VerifyResult:
    """Verify a controller file; write ``certificate.json``/``.md`` and figures to ``out_dir``.

    ``ok`` is true when every enforced check holds (see ``docs/verification.md``).
    """
    from ..verify import verify_job

    out = output_dir(out_dir, "--out")
    open_bars: dict[str, Bar] = {}

    def progress(stage: str, done: int, total: int) -> None:
        bar = open_bars.get(stage)
        if bar is None:
            for other in open_bars.values():
                other.close()
            bar = open_bars[stage] = bars(f"verify: {stage}", "it")
        bar.update(done, total)

    try:
        cert, ok = verify_job(controller_path, out, preset=preset, progress=progress)
    finally:
        for bar in open_bars.values():
            bar.close()
    verdicts = [
        f"{name}: {chk['status']}" + ("" if chk["enforced"] else " (not enforced)")
        for name, chk in cert["checks"].items()
    ]
    return VerifyResult(out, verdicts, list(cert.get("failures", [])), ok)
