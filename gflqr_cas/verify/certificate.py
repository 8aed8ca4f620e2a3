"""The certificate: JSON, Markdown and figures, written atomically into one directory."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from ..errors import ArtifactError
from ..files import atomic_write_bytes, atomic_write_json, atomic_write_text

CERT_SCHEMA = "gflqr-cas/verify-certificate"


def atomic_write(path: Path, data: bytes | str) -> Path:
    """Write ``data`` to ``path`` atomically (:mod:`gflqr_cas.files`: a temporary file
    created exclusively beside it, renamed over it; a symlink target is refused)."""
    if isinstance(data, str):
        return atomic_write_text(path, data)
    return atomic_write_bytes(path, data)


def check_out_dir(out_dir: Path) -> Path:
    """Create ``out_dir`` (refusing a symlink or a file in its place)."""
    out = Path(out_dir)
    if out.is_symlink():
        raise ArtifactError(f"refusing to write into the symlinked directory '{out}'")
    if out.exists() and not out.is_dir():
        raise ArtifactError(f"'{out}' exists and is not a directory")
    out.mkdir(parents=True, exist_ok=True)
    return out


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    if isinstance(v, list):
        return "(" + ", ".join(_fmt(x) for x in v) + ")"
    if isinstance(v, dict):
        return "{" + "; ".join(f"{k}: {_fmt(x)}" for k, x in v.items()) + "}"
    return str(v)


def _rows_table(rows: list[dict[str, Any]]) -> list[str]:
    keys = list(rows[0])
    out = ["| " + " | ".join(keys) + " |", "|" + "---|" * len(keys)]
    out += ["| " + " | ".join(_fmt(r[k]) for k in keys) + " |" for r in rows]
    return [*out, ""]


def markdown(cert: dict[str, Any]) -> str:
    """Human-readable certificate."""
    c = cert["checks"]
    lines = [
        "# GF-LQR verification certificate",
        "",
        f"Controller: `{cert['controller']}` "
        f"(chromosome sha256 `{cert['chromosome_sha256'][:16]}…`), "
        f"preset `{cert['preset']}`, {cert['elapsed_seconds']:.0f} s.",
        "",
        f"**Result: {'PASS' if cert['passed'] else 'FAIL'}**"
        + ("" if cert["passed"] else " — " + "; ".join(cert["failures"])),
        "",
        "| check | status | enforced | margin | where |",
        "|---|---|---|---|---|",
    ]
    for chk in c.values():
        where = chk.get("worst", {})
        desc = ", ".join(f"{k} {_fmt(v)}" for k, v in where.items() if k != "rho")
        lines.append(
            f"| {chk['title']} | {chk['status']} | {'yes' if chk['enforced'] else 'no'} | "
            f"{_fmt(chk.get('margin'))} | {desc} |"
        )
    lines.append("")
    for chk in c.values():
        lines += [f"## {chk['title']}", "", f"*Proves:* {chk['proves']}", ""]
        lines += [f"*Does not prove:* {chk['does_not_prove']}", ""]
        tables = []
        for k, v in chk.get("summary", {}).items():
            if isinstance(v, list) and v and all(isinstance(x, dict) for x in v) and len(v) > 5:
                tables.append((k, v))
                continue
            lines.append(f"- {k}: {_fmt(v)}")
        lines.append("")
        for k, v in tables:
            lines += [f"{k}:", "", *_rows_table(v)]
    lines += ["Figures: `margin_bids.png` (bid square), `margin_targets.png` (targets).", ""]
    return "\n".join(lines)


def _png(fig: Any) -> bytes:
    import io

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    return buf.getvalue()


def figures(out: Path, bid: Any, local: Any, grid_shape: tuple[int, int] | None) -> list[Path]:
    """``margin_bids.png`` (largest radius over the bid square) and ``margin_targets.png``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    made = []
    fig, ax = plt.subplots(figsize=(5.2, 4.3))
    g = bid.grid
    im = ax.pcolormesh(g, g, bid.grid_rho.T, shading="nearest", cmap="viridis")
    ax.contour(g, g, bid.grid_rho.T, levels=[1.0], colors="r", linewidths=1.5)
    w = bid.worst.get("bids")
    if w:
        ax.plot(*w, "rx", ms=9)
    ax.set_xlabel("bid 1")
    ax.set_ylabel("bid 2")
    ax.set_title("largest spectral radius over targets and plants\n(red: radius 1)")
    fig.colorbar(im, ax=ax)
    made.append(atomic_write(out / "margin_bids.png", _png(fig)))
    plt.close(fig)
    if grid_shape is not None:
        n1, n2 = grid_shape
        xs = local.loops.xstars[-n1 * n2 :]
        nd = local.rho.shape[2]
        fig, axes = plt.subplots(1, nd, figsize=(5.2 * nd, 4.3), squeeze=False)
        for d in range(nd):
            rho = local.rho[-n1 * n2 :, :, d].max(axis=1).reshape(n1, n2)
            t1 = np.degrees(xs[:, 0]).reshape(n1, n2)
            t2 = np.degrees(xs[:, 1]).reshape(n1, n2)
            a = axes[0, d]
            im = a.pcolormesh(t1, t2, rho, shading="nearest", cmap="viridis")
            if rho.min() < 1.0 < rho.max():
                a.contour(t1, t2, rho, levels=[1.0], colors="r")
            a.set_xlabel("θ1* (deg)")
            a.set_ylabel("θ2* (deg)")
            a.set_title(f"local loop, delay {local.loops.delays[d]}: max radius over plants")
            fig.colorbar(im, ax=a)
        fig.tight_layout()
        made.append(atomic_write(out / "margin_targets.png", _png(fig)))
        plt.close(fig)
    return made


def write_certificate(out: Path, cert: dict[str, Any]) -> list[Path]:
    """``certificate.json`` and ``certificate.md``."""
    return [
        atomic_write_json(out / "certificate.json", cert),
        atomic_write(out / "certificate.md", markdown(cert)),
    ]
