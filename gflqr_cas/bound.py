"""The specialist bound: what a tree shape can do on each case, kept as a file.

``benchmarks/specialist.py --all --out F`` trains one tree per mirror class on that
class alone and writes, per case, the ratio ``J / J_LQR*`` its specialist reaches. A
single tree for all the cases cannot beat the specialists on average (up to their own
search's shortfall), so the file's mean bounds what training can reach with this tree
shape against this baseline; ``gflqr-cas report`` states it beside a controller's score
(``--bound F``, or the bound shipped with the package for the controller's tree and
baseline). The file is plain JSON: it is read, validated and never executed.
"""

from __future__ import annotations

from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from .errors import ArtifactError

__all__ = ["SCHEMA", "SpecialistBound", "load_bound", "save_bound", "shipped_bound"]

SCHEMA = "gflqr-cas-specialist-bound"
#: Bounds shipped as package data (``gflqr_cas/data``), looked up by tree and baseline.
SHIPPED_BOUNDS = (
    "bound_planar2dof.json",
    "bound_planar2dof_fine.json",
    "bound_planar2dof_hold_delay1.json",
)


@dataclass(frozen=True)
class SpecialistBound:
    """Per-case specialist ratios of one tree shape against one baseline table."""

    #: The tree shape's name in :data:`gflqr_cas.fuzzy.TREES`.
    tree: str
    #: The baseline table's cache key (:attr:`gflqr_cas.baseline.Baseline.key`).
    baseline_key: str
    labels: tuple[str, ...]
    #: ``J / J_LQR*`` of each case's specialist.
    ratios: np.ndarray
    #: How the specialists were trained (search, budget, genome), in words.
    method: str
    #: The command that wrote the file.
    command: str

    @property
    def mean(self) -> float:
        """The bound: the specialists' mean ratio over the cases."""
        return float(np.mean(self.ratios))

    @property
    def below_one(self) -> int:
        """Cases whose specialist beats the case's optimal static LQR."""
        return int(np.sum(self.ratios < 1.0))

    def to_json(self) -> dict[str, Any]:
        """The file's content."""
        return {
            "schema": SCHEMA,
            "tree": self.tree,
            "baseline_key": self.baseline_key,
            "method": self.method,
            "command": self.command,
            "mean": self.mean,
            "below_one": self.below_one,
            "cases": [
                {"label": lab, "ratio": float(r)}
                for lab, r in zip(self.labels, self.ratios, strict=True)
            ],
        }

    @classmethod
    def from_json(cls, data: Any, where: str) -> SpecialistBound:
        """Validate a parsed file; every problem an :class:`ArtifactError` naming it."""
        if not isinstance(data, dict) or data.get("schema") != SCHEMA:
            raise ArtifactError(f"{where} is not a specialist bound file (schema '{SCHEMA}')")
        text = {}
        for key in ("tree", "baseline_key", "method", "command"):
            value = data.get(key)
            if not isinstance(value, str) or not value:
                raise ArtifactError(f"{where}: '{key}' must be a non-empty string")
            text[key] = value
        cases = data.get("cases")
        if not isinstance(cases, list) or not cases:
            raise ArtifactError(f"{where}: 'cases' must be a non-empty list")
        labels: list[str] = []
        ratios: list[float] = []
        for i, row in enumerate(cases):
            ok = isinstance(row, dict) and isinstance(row.get("label"), str)
            r = row.get("ratio") if ok else None
            # bool is an int subclass: a ratio of `true` is a malformed file, not 1.0.
            if not ok or isinstance(r, bool) or not isinstance(r, int | float):
                raise ArtifactError(f"{where}: case {i} needs a 'label' and a numeric 'ratio'")
            if not np.isfinite(r) or r <= 0:
                raise ArtifactError(f"{where}: case {i} has ratio {r}, not a positive number")
            labels.append(row["label"])
            ratios.append(float(r))
        return cls(
            text["tree"],
            text["baseline_key"],
            tuple(labels),
            np.array(ratios),
            text["method"],
            text["command"],
        )

    def check_matches(self, tree: str, baseline_key: str, labels: list[str], where: str) -> None:
        """Refuse, by name, a bound of another tree, baseline or case list."""
        if self.tree != tree:
            raise ArtifactError(f"{where} bounds the '{self.tree}' tree, not '{tree}'")
        if self.baseline_key != baseline_key:
            raise ArtifactError(
                f"{where} was computed against baseline {self.baseline_key}, "
                f"the controller's is {baseline_key}"
            )
        if list(self.labels) != list(labels):
            raise ArtifactError(f"{where} is for other cases than the controller's")


def load_bound(path: str | Path) -> SpecialistBound:
    """Read and validate a bound file (a clear :class:`ArtifactError` if it is not one)."""
    from .artifacts import read_json_file

    where = f"bound file '{path}'"
    return SpecialistBound.from_json(read_json_file(Path(path), where), where)


def save_bound(bound: SpecialistBound, path: str | Path) -> Path:
    """Write ``bound`` atomically (never through a link or over a non-regular file)."""
    from .files import atomic_write_json

    return atomic_write_json(path, bound.to_json())


def shipped_bound(tree: str, baseline_key: str) -> SpecialistBound | None:
    """The packaged bound of this tree against this baseline, if one ships."""
    for name in SHIPPED_BOUNDS:
        ref = resources.files("gflqr_cas").joinpath("data", name)
        if not ref.is_file():
            continue
        import json

        bound = SpecialistBound.from_json(json.loads(ref.read_text()), f"packaged {name}")
        if bound.tree == tree and bound.baseline_key == baseline_key:
            return bound
    return None
