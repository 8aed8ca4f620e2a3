"""The tree as text: linguistic labels, rule sentences, the whole tree and the strongest rules.

Conventions (rule order): :mod:`gflqr_cas.fuzzy`.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .evaluation import firing_strengths, mf_centres
from .structure import TreeParams, TreeShape, _check_count, _check_mfs

FloatArray = NDArray[np.float64]

_LABELS: dict[int, tuple[str, ...]] = {
    3: ("negative", "zero", "positive"),
    5: ("negative large", "negative small", "zero", "positive small", "positive large"),
    7: (
        "negative large",
        "negative medium",
        "negative small",
        "zero",
        "positive small",
        "positive medium",
        "positive large",
    ),
}
_SHORT_LABELS: dict[int, tuple[str, ...]] = {
    3: ("N", "Z", "P"),
    5: ("NL", "NS", "ZE", "PS", "PL"),
    7: ("NL", "NM", "NS", "ZE", "PS", "PM", "PL"),
}


def mf_labels(n: int, short: bool = False) -> list[str]:
    """Linguistic labels of ``n`` evenly spaced membership functions.

    Parameters
    ----------
    n : int
        Number of membership functions.
    short : bool
        Abbreviations (``N Z P``; ``NL NS ZE PS PL``; ``NL NM NS ZE PS PM PL``)
        instead of words.

    Returns
    -------
    list of str
        Labels for 3, 5 and 7 functions, else ``mf0 … mf{n-1}``.
    """
    _check_mfs(n)
    table = _SHORT_LABELS if short else _LABELS
    if n in table:
        return list(table[n])
    return [f"mf{k}" for k in range(n)]


# ---------------------------------------------------------------------------
# Explainability
# ---------------------------------------------------------------------------


def _system_names(shape: TreeShape) -> list[str]:
    return [f"bid{i + 1}" for i in range(shape.n_joints)] + [f"q{j + 1}" for j in range(shape.n_q)]


def _system_inputs(shape: TreeShape, name: str) -> tuple[str, str, str, int]:
    """(input-1 name, input-2 name, output name, n) of a system."""
    if name.startswith("bid"):
        i = name[3:]
        return f"e{i}", f"ė{i}", name, shape.bid_mfs
    a, b = shape.q_inputs(int(name[1:]) - 1)
    return f"bid{a + 1}", f"bid{b + 1}", f"s{name[1:]}", shape.q_mfs


def _consequents(shape: TreeShape, params: TreeParams, name: str) -> FloatArray:
    if name.startswith("bid"):
        return params.bid_consequents[int(name[3:]) - 1]
    return params.q_consequents[int(name[1:]) - 1]


def _num(v: float) -> str:
    # +0.0 turns a possible -0.0 into 0.0 so the text never shows "-0".
    return f"{float(v) + 0.0:.6g}"


def _rule_text(shape: TreeShape, name: str, r: int, value: float) -> str:
    in1, in2, out, n = _system_inputs(shape, name)
    labels = mf_labels(n)
    i, j = divmod(r, n)
    return f"IF {in1} is {labels[i]} AND {in2} is {labels[j]} THEN {out} = {_num(value)}"


def format_tree(shape: TreeShape, params: TreeParams) -> str:
    """Human-auditable text of the whole tree.

    Parameters
    ----------
    shape : TreeShape
        The tree structure.
    params : TreeParams
        The trained values.

    Returns
    -------
    str
        For each system a grid table (rows: input 1, columns: input 2) and the
        rule list ``"r<k>: IF e1 is negative AND ė1 is zero THEN bid1 = 0"``,
        followed by the Q bounds as ``log10`` values and as ``q`` values.
    """
    params.validate(shape)
    lines: list[str] = []
    lines.append("Genetic Fuzzy Tree: zero-order TSK, product AND, weighted-average output")
    lines.append(
        f"shape: n_joints={shape.n_joints} bid_mfs={shape.bid_mfs} q_mfs={shape.q_mfs} "
        f"bid_levels={shape.n_bid_levels} q_levels={shape.n_q_levels} "
        f"E={_num(shape.error_scale)} rad V={_num(shape.rate_scale)} rad/s "
        f"log10 range [{_num(shape.log10_min)}, {_num(shape.log10_max)}] "
        f"bound_grid={shape.bound_grid}"
    )
    lines.append(
        "membership: triangles on [-1, 1], inputs clipped, outer ones shoulders; "
        "rule r = i*n + j for input-1 function i, input-2 function j"
    )
    for n in sorted({shape.bid_mfs, shape.q_mfs}):
        pairs = ", ".join(
            f"{lab} @ {_num(c)}" for lab, c in zip(mf_labels(n), mf_centres(n), strict=True)
        )
        lines.append(f"  {n} functions: {pairs}")
    for name in _system_names(shape):
        in1, in2, out, n = _system_inputs(shape, name)
        c = _consequents(shape, params, name)
        lines.append("")
        if name.startswith("bid"):
            lines.append(
                f"== Layer 1: {name} (inputs {in1}/E, {in2}/V; output {out} in [-1, 1]) =="
            )
        else:
            lines.append(f"== Layer 2: {out} -> {name} (inputs {in1}, {in2}; {out} in [0, 1]) ==")
            j = int(name[1:]) - 1
            lo, hi = params.log10_bounds[j]
            lines.append(
                f"{name} = 10^(lo + (hi - lo)*{out}), log10 bounds [{_num(lo)}, {_num(hi)}] "
                f"-> {name} in [{10.0**lo:.4g}, {10.0**hi:.4g}]"
            )
        short = mf_labels(n, short=True)
        cells = [[_num(c[i * n + j]) for j in range(n)] for i in range(n)]
        width = max(max(len(s) for row in cells for s in row), max(len(s) for s in short))
        head_w = max(len(in1) + 1 + max(len(s) for s in short), len(in1) + 3)
        corner = f"{in1} \\ {in2}"
        head_w = max(head_w, len(corner))
        lines.append(f"{corner:<{head_w}} | " + " ".join(f"{s:>{width}}" for s in short))
        lines.append("-" * head_w + "-+-" + "-" * ((width + 1) * n - 1))
        for i in range(n):
            lines.append(
                f"{(in1 + ' ' + short[i]):<{head_w}} | "
                + " ".join(f"{v:>{width}}" for v in cells[i])
            )
        rw = len(str(n * n - 1)) + 2  # "r" + index + ":" aligned over the system
        for r in range(n * n):
            lines.append(f"  {f'r{r}:':<{rw}} {_rule_text(shape, name, r, float(c[r]))}")
    lines.append("")
    lines.append("== Q bounds ==")
    for j, (lo, hi) in enumerate(params.log10_bounds):
        lines.append(
            f"q{j + 1}: log10 [{_num(lo)}, {_num(hi)}]  q in [{10.0**lo:.4g}, {10.0**hi:.4g}]"
        )
    return "\n".join(lines) + "\n"


class RuleFiring(NamedTuple):
    """One fired rule, for a per-step trace.

    Attributes
    ----------
    system : str
        ``'bid1'`` … ``'bid{n}'``, ``'q1'`` … ``'q{2n}'`` (``n = n_joints``).
    rule : int
        Rule index ``r = i*n + j``.
    strength : float
        Firing strength ``w_r`` (the weights of a system sum to 1).
    consequent : float
        The rule's output value.
    text : str
        ``"IF … THEN …"`` sentence.
    """

    system: str
    rule: int
    strength: float
    consequent: float
    text: str


def strongest_rules(
    shape: TreeShape, params: TreeParams, e: ArrayLike, edot: ArrayLike, k: int = 1
) -> dict[str, list[RuleFiring]]:
    """The ``k`` strongest-firing rules of each system, for one state.

    Parameters
    ----------
    shape : TreeShape
        The tree structure.
    params : TreeParams
        The trained values.
    e, edot : array_like, shape (n_joints,)
        One state's angle errors and error rates.
    k : int
        Rules per system (at most ``k``; rules with zero strength are left
        out, and at most 4 rules of a system can fire at once).

    Returns
    -------
    dict of str to list of RuleFiring
        Per system, strongest first; ties (strengths equal to 12 decimals)
        are broken by the lower rule index.
    """
    _check_count("k", k, 1)
    ea = np.asarray(e, dtype=np.float64)
    ed = np.asarray(edot, dtype=np.float64)
    if ea.shape != (shape.n_joints,) or ed.shape != (shape.n_joints,):
        raise ValueError(
            f"strongest_rules takes one state: e and edot of shape ({shape.n_joints},), "
            f"got {ea.shape} and {ed.shape}"
        )
    weights = firing_strengths(shape, params, ea, ed)
    result: dict[str, list[RuleFiring]] = {}
    for name, w in weights.items():
        c = _consequents(shape, params, name)
        # Strengths that differ only by rounding (e.g. 0.5 from -2/3 and -1/3
        # centres) count as ties, broken by the lower rule index, so a trace
        # does not flip order on ulp noise.
        order = np.lexsort((np.arange(w.size), -np.round(w, 12)))[:k]
        result[name] = [
            RuleFiring(
                system=name,
                rule=int(r),
                strength=float(w[r]),
                consequent=float(c[r]),
                text=_rule_text(shape, name, int(r), float(c[r])),
            )
            for r in order
            if w[r] > 0.0
        ]
    return result
