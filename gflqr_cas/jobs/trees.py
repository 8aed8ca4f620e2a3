"""The tree a training run builds: the named tree with the ``[train]`` table's bound range.

Kept apart from :mod:`gflqr_cas.jobs.train` (which reads the table) so the rule has one
statement (docs/conventions.md §5, "The bound range from a config").
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

from ..errors import ConfigError

#: The tree's bound range a [train] table may set over the named tree's
#: (docs/conventions.md §5): an arm whose weights lie outside [-2, 6] needs another.
BOUND_KEYS = ("log10_min", "log10_max", "bound_grid")
#: Most bound-grid points a table may ask for (the fine tree's 8,001, ten times over).
MAX_BOUND_GRID = 80_001


def with_bound_range(name: str, table: dict[str, Any], n_joints: int) -> Any:
    """The named tree (:data:`gflqr_cas.fuzzy.TREES`) for ``n_joints``, with the table's range.

    ``log10_min`` and ``log10_max`` (within ±``config.LOG10_LIMIT``, min below max)
    and ``bound_grid`` (an integer in 2..:data:`MAX_BOUND_GRID`) replace the named
    tree's; they are parameters of the compiled tree, so the engine is the same.

    Raises
    ------
    ConfigError
        Naming the ``[train]`` key and its value.
    """
    from ..config import LOG10_LIMIT
    from ..fuzzy import TreeShape, tree_shape

    shape = tree_shape(name, n_joints)
    changes: dict[str, Any] = {}
    for key in ("log10_min", "log10_max"):
        if key in table:
            v = table[key]
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not abs(v) <= LOG10_LIMIT:
                raise ConfigError(
                    f"[train] {key} must be a number within ±{LOG10_LIMIT:g}, got {v!r}"
                )
            changes[key] = float(v)
    if "bound_grid" in table:
        v = table["bound_grid"]
        if isinstance(v, bool) or not isinstance(v, int) or not 2 <= v <= MAX_BOUND_GRID:
            raise ConfigError(
                f"[train] bound_grid must be an integer in 2..{MAX_BOUND_GRID}, got {v!r}"
            )
        changes["bound_grid"] = v
    lo = changes.get("log10_min", shape.log10_min)
    hi = changes.get("log10_max", shape.log10_max)
    if not lo < hi:
        raise ConfigError(f"[train] log10_min = {lo!r} must be below log10_max = {hi!r}")
    out: TreeShape = replace(shape, **changes)
    return out
