"""The Genetic Fuzzy Tree (GFT) of the GF-LQR controller: its structure and evaluation.

The tree schedules the diagonal of the LQR state weight ``Q`` from the tracking
errors of the arm. It is a cascade of zero-order Takagi–Sugeno–Kang (TSK)
systems with product AND and weighted-average output:

* **Layer 1** — one *bid* system per joint ``i``. Inputs ``e_i / E`` and
  ``ė_i / V`` (``e = x* − x`` is target minus measured angle, ``ė = −θ̇`` its time
  derivative for a target at rest); ``bid_mfs`` membership functions per input,
  ``bid_mfs²`` rules; output: the bid in ``[−1, 1]``.
* **Layer 2** — one system per ``q_j`` (``j = 1 … 2·n_joints``; ``q_i`` weighs
  joint ``i``'s angle, ``q_{n+i}`` its rate). Inputs: the bids of joint ``i`` and
  of its partner (:meth:`TreeShape.partner`: the next joint outward, the last
  joint's inner neighbour), lower-numbered joint first
  (:meth:`TreeShape.q_inputs`); ``q_mfs`` functions each, ``q_mfs²`` rules;
  output ``s_j ∈ [0, 1]``, mapped to ``q_j = 10^(lo_j + (hi_j − lo_j)·s_j)``.
  Every count is linear in ``n_joints`` (``n·bid_mfs² + 2n·q_mfs²`` rules); for
  two joints all four Q systems read ``(bid1, bid2)``: the paper's tree.

Membership functions are fixed: ``n`` triangles evenly spaced on ``[−1, 1]``
(centres ``c_k = −1 + 2k/(n−1)``), neighbours crossing at 0.5, the outer ones
shoulders; inputs are clipped to ``[−1, 1]``. What the genetic algorithm trains
is every rule consequent and the ``log10`` output bounds ``[lo_j, hi_j]``; how
those are written as integer genes is :mod:`gflqr_cas.genome`'s.

One TSK system is evaluated by :func:`tsk2` (CasADi, for the compiled laws) and
by :func:`tsk2_numpy` (numpy, for references, traces and figures); the whole
tree by :func:`tree_outputs` and :func:`tree_outputs_numpy`, which are built on
them.

Conventions used throughout this module
---------------------------------------
Rule order
    For a system with inputs ``(in1, in2)`` and ``n`` functions each, rule
    ``r = i*n + j`` is "IF in1 is MF_i AND in2 is MF_j" (row-major over the
    ``n × n`` grid, input 1 slow, input 2 fast).
Flat parameter vector (what the compiled engine and the FMU receive)
    ``[ bid1 rules 0…, …, bid{n} rules 0…,  q1 rules 0…, …, q{2n} rules 0…,
    lo1, hi1, …, lo{2n}, hi{2n} ]`` for ``n = n_joints`` — i.e.
    ``concat(bid_consequents.ravel(), q_consequents.ravel(), log10_bounds.ravel())``
    with C (row-major) ravel. Names are given by :meth:`TreeShape.param_names`;
    the chromosome (:mod:`gflqr_cas.genome`) has one gene per entry, in this order.
Normalisation
    Because the triangles form a partition of unity and AND is the product, the
    firing strengths of a system sum to 1 in exact arithmetic, so the
    weighted-average denominator is dropped: output ``= Σ_r w_r c_r``. (With
    the CasADi membership form each input's memberships even sum to exactly
    1.0 in floating point; the products then sum to 1 within a few ulp.)
    Skipping the division saves one divide per system and avoids a 0/0 path;
    the numpy reference does the same, so the two agree to rounding.
"""

from .evaluation import (
    firing_strengths,
    membership,
    membership_numpy,
    mf_centres,
    tree_function,
    tree_outputs,
    tree_outputs_numpy,
    tsk2,
    tsk2_numpy,
)
from .structure import BID_RANGE, S_RANGE, TREES, TreeParams, TreeShape, tree_shape
from .text import RuleFiring, format_tree, mf_labels, strongest_rules

__all__ = [
    "BID_RANGE",
    "S_RANGE",
    "TREES",
    "RuleFiring",
    "TreeParams",
    "TreeShape",
    "firing_strengths",
    "format_tree",
    "membership",
    "membership_numpy",
    "mf_centres",
    "mf_labels",
    "strongest_rules",
    "tree_function",
    "tree_outputs",
    "tree_outputs_numpy",
    "tree_shape",
    "tsk2",
    "tsk2_numpy",
]
