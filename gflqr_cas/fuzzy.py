"""The Genetic Fuzzy Tree (GFT) of the GF-LQR controller: its structure and evaluation.

The tree schedules the diagonal of the LQR state weight ``Q`` from the tracking
errors of the arm. It is a cascade of zero-order Takagi–Sugeno–Kang (TSK)
systems with product AND and weighted-average output:

* **Layer 1** — one *bid* system per joint ``i``. Inputs ``e_i / E`` and
  ``ė_i / V`` (``e = x* − x`` is target minus measured angle, ``ė = −θ̇`` its time
  derivative for a target at rest); ``bid_mfs`` membership functions per input,
  ``bid_mfs²`` rules; output: the bid in ``[−1, 1]``.
* **Layer 2** — one system per ``q_j`` (``j = 1 … 2·n_joints``). Inputs
  ``(bid1, bid2)``, ``q_mfs`` functions each, ``q_mfs²`` rules; output
  ``s_j ∈ [0, 1]``, mapped to ``q_j = 10^(lo_j + (hi_j − lo_j)·s_j)``. Because a
  layer-2 system takes exactly two bids, a tree has two joints
  (:class:`TreeShape` says so in one place); every count and name below is
  derived from ``n_joints``.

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

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, NamedTuple

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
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
    "tsk2",
    "tsk2_numpy",
]

FloatArray = NDArray[np.float64]

_LN10 = math.log(10.0)

# Output ranges of the two kinds of system (docs/conventions.md §5; not trained).
BID_RANGE: tuple[float, float] = (-1.0, 1.0)
S_RANGE: tuple[float, float] = (0.0, 1.0)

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


# ---------------------------------------------------------------------------
# Shape
# ---------------------------------------------------------------------------


def _is_int(value: object) -> bool:
    # bool is an int subclass; True as a function count is almost surely a bug.
    return isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_))


def _check_count(name: str, value: object, minimum: int) -> None:
    if not _is_int(value):
        raise ValueError(f"{name} must be an integer, got {value!r}")
    if int(value) < minimum:  # type: ignore[call-overload]
        raise ValueError(f"{name} must be >= {minimum}, got {value}")


def _check_positive(name: str, value: object) -> None:
    if not isinstance(value, (int, float, np.integer, np.floating)) or isinstance(value, bool):
        raise ValueError(f"{name} must be a real number, got {value!r}")
    if not (math.isfinite(float(value)) and float(value) > 0.0):
        raise ValueError(f"{name} must be finite and > 0, got {value}")


@dataclass(frozen=True)
class TreeShape:
    """Structure of a Genetic Fuzzy Tree (everything that is *not* trained).

    Parameters
    ----------
    n_joints : int
        Number of joints. Layer 2 systems take exactly two bids, so only 2 is
        supported; all counts are nevertheless derived from it.
    bid_mfs : int
        Triangles per input of the layer-1 (bid) systems (>= 2).
    q_mfs : int
        Triangles per input of the layer-2 (Q) systems (>= 2).
    bid_levels : int or None
        Consequent levels of a bid gene over ``[-1, 1]``; ``None`` means
        ``bid_mfs``.
    q_levels : int or None
        Consequent levels of a Q gene over ``[0, 1]``; ``None`` means ``q_mfs``.
    error_scale : float
        ``E`` in rad; the bid input is ``e_i / E``.
    rate_scale : float
        ``V`` in rad/s; the bid input is ``ė_i / V``.
    log10_min, log10_max : float
        Allowed range of the ``log10`` Q bounds.
    bound_grid : int
        Number of grid points over ``[log10_min, log10_max]`` a bound gene
        can pick (default 81, i.e. 0.1 decade on ``[-2, 6]``).

    Raises
    ------
    ValueError
        If a field is invalid; the message names the field.
    """

    n_joints: int = 2
    bid_mfs: int = 3
    q_mfs: int = 7
    bid_levels: int | None = None
    q_levels: int | None = None
    error_scale: float = math.pi
    rate_scale: float = math.pi
    log10_min: float = -2.0
    log10_max: float = 6.0
    bound_grid: int = 81

    def __post_init__(self) -> None:
        _check_count("n_joints", self.n_joints, 1)
        if self.n_joints != 2:
            raise ValueError(
                f"n_joints must be 2 (layer 2 systems have exactly two inputs, bid1 and "
                f"bid2), got {self.n_joints}"
            )
        _check_count("bid_mfs", self.bid_mfs, 2)
        _check_count("q_mfs", self.q_mfs, 2)
        if self.bid_levels is not None:
            _check_count("bid_levels", self.bid_levels, 2)
        if self.q_levels is not None:
            _check_count("q_levels", self.q_levels, 2)
        _check_positive("error_scale", self.error_scale)
        _check_positive("rate_scale", self.rate_scale)
        for name in ("log10_min", "log10_max"):
            v = getattr(self, name)
            if not isinstance(v, (int, float, np.integer, np.floating)) or isinstance(v, bool):
                raise ValueError(f"{name} must be a real number, got {v!r}")
            if not math.isfinite(float(v)):
                raise ValueError(f"{name} must be finite, got {v}")
        if not float(self.log10_min) < float(self.log10_max):
            raise ValueError(
                f"log10_min must be < log10_max, got log10_min={self.log10_min}, "
                f"log10_max={self.log10_max}"
            )
        _check_count("bound_grid", self.bound_grid, 2)

    # -- derived sizes -----------------------------------------------------

    @property
    def n_q(self) -> int:
        """Number of scheduled Q entries (angle and rate per joint)."""
        return 2 * self.n_joints

    @property
    def bid_rules(self) -> int:
        """Rules per bid system (full grid, ``bid_mfs²``)."""
        return self.bid_mfs * self.bid_mfs

    @property
    def q_rules(self) -> int:
        """Rules per Q system (full grid, ``q_mfs²``)."""
        return self.q_mfs * self.q_mfs

    @property
    def n_bid_levels(self) -> int:
        """Consequent levels of a bid gene (``bid_levels`` resolved)."""
        return self.bid_mfs if self.bid_levels is None else int(self.bid_levels)

    @property
    def n_q_levels(self) -> int:
        """Consequent levels of a Q gene (``q_levels`` resolved)."""
        return self.q_mfs if self.q_levels is None else int(self.q_levels)

    @property
    def n_bid_params(self) -> int:
        """Number of bid consequents (all joints)."""
        return self.n_joints * self.bid_rules

    @property
    def n_q_params(self) -> int:
        """Number of Q consequents (all Q systems)."""
        return self.n_q * self.q_rules

    @property
    def n_bound_params(self) -> int:
        """Number of ``log10`` bounds (two per Q system)."""
        return 2 * self.n_q

    @property
    def n_params(self) -> int:
        """Length of the flat real parameter vector."""
        return self.n_bid_params + self.n_q_params + self.n_bound_params

    @property
    def param_slices(self) -> dict[str, slice]:
        """Slices of the flat vector: ``'bid'``, ``'q'`` and ``'bounds'``."""
        a = self.n_bid_params
        b = a + self.n_q_params
        return {"bid": slice(0, a), "q": slice(a, b), "bounds": slice(b, self.n_params)}

    def param_names(self) -> list[str]:
        """Names of the flat parameters, in order.

        Returns
        -------
        list of str
            ``bid{i}_c{r}``, then ``q{j}_c{r}``, then ``q{j}_log10_lo`` and
            ``q{j}_log10_hi`` (``i``, ``j`` 1-based, rule ``r`` 0-based).
        """
        names = [f"bid{i + 1}_c{r}" for i in range(self.n_joints) for r in range(self.bid_rules)]
        names += [f"q{j + 1}_c{r}" for j in range(self.n_q) for r in range(self.q_rules)]
        for j in range(self.n_q):
            names += [f"q{j + 1}_log10_lo", f"q{j + 1}_log10_hi"]
        return names


# ---------------------------------------------------------------------------
# Parameters
# ---------------------------------------------------------------------------


def _frozen_array(name: str, value: ArrayLike) -> FloatArray:
    arr = np.array(value, dtype=np.float64, copy=True)
    if arr.ndim != 2:
        raise ValueError(f"{name} must be a 2-D array, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        idx = tuple(int(i) for i in np.argwhere(~np.isfinite(arr))[0])
        raise ValueError(f"{name}[{idx[0]}, {idx[1]}] = {float(arr[idx])!r} is not finite")
    arr.setflags(write=False)  # the dataclass is frozen; so is its data
    return arr


@dataclass(frozen=True)
class TreeParams:
    """The trained numbers of a tree (decoded chromosome).

    Parameters
    ----------
    bid_consequents : array_like, shape (n_joints, bid_mfs²)
        Row ``i`` is the rule base of joint ``i+1``'s bid system (rule order
        ``r = i*n + j``).
    q_consequents : array_like, shape (n_q, q_mfs²)
        Row ``j`` is the rule base of the system for ``q_{j+1}``.
    log10_bounds : array_like, shape (n_q, 2)
        ``[lo_j, hi_j]`` per Q system, ``lo_j <= hi_j``.

    Notes
    -----
    Arrays are copied and made read-only. Equality compares the values.
    Use :meth:`validate` to check the arrays against a :class:`TreeShape`.
    """

    bid_consequents: FloatArray
    q_consequents: FloatArray
    log10_bounds: FloatArray

    def __post_init__(self) -> None:
        bid = _frozen_array("bid_consequents", self.bid_consequents)
        q = _frozen_array("q_consequents", self.q_consequents)
        bounds = _frozen_array("log10_bounds", self.log10_bounds)
        if bounds.shape[1] != 2:
            raise ValueError(f"log10_bounds must have shape (n_q, 2), got {bounds.shape}")
        if bounds.shape[0] != q.shape[0]:
            raise ValueError(
                f"log10_bounds has {bounds.shape[0]} rows but q_consequents has {q.shape[0]}"
            )
        object.__setattr__(self, "bid_consequents", bid)
        object.__setattr__(self, "q_consequents", q)
        object.__setattr__(self, "log10_bounds", bounds)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, TreeParams):
            return NotImplemented
        return (
            np.array_equal(self.bid_consequents, other.bid_consequents)
            and np.array_equal(self.q_consequents, other.q_consequents)
            and np.array_equal(self.log10_bounds, other.log10_bounds)
        )

    def __hash__(self) -> int:
        return hash(
            (
                self.bid_consequents.shape,
                self.bid_consequents.tobytes(),
                self.q_consequents.shape,
                self.q_consequents.tobytes(),
                self.log10_bounds.tobytes(),
            )
        )

    def validate(self, shape: TreeShape) -> None:
        """Check sizes and ranges against ``shape``.

        Parameters
        ----------
        shape : TreeShape
            The tree structure.

        Raises
        ------
        ValueError
            On a size mismatch, a bid consequent outside ``[-1, 1]``, a Q
            consequent outside ``[0, 1]``, a bound outside
            ``[log10_min, log10_max]`` or ``lo > hi``; the message names the
            entry.
        """
        expected = {
            "bid_consequents": (shape.n_joints, shape.bid_rules),
            "q_consequents": (shape.n_q, shape.q_rules),
            "log10_bounds": (shape.n_q, 2),
        }
        for name, want in expected.items():
            got = getattr(self, name).shape
            if got != want:
                raise ValueError(f"{name} must have shape {want} for this TreeShape, got {got}")
        ranges = {
            "bid_consequents": BID_RANGE,
            "q_consequents": S_RANGE,
            "log10_bounds": (float(shape.log10_min), float(shape.log10_max)),
        }
        for name, (lo, hi) in ranges.items():
            arr = getattr(self, name)
            bad = np.argwhere((arr < lo) | (arr > hi))
            if bad.size:
                r, c = (int(v) for v in bad[0])
                raise ValueError(f"{name}[{r}, {c}] = {float(arr[r, c])!r} is outside [{lo}, {hi}]")
        for j, (lo_j, hi_j) in enumerate(self.log10_bounds):
            if lo_j > hi_j:
                raise ValueError(
                    f"log10_bounds[{j}] = [{float(lo_j)!r}, {float(hi_j)!r}] has lo > hi (q{j + 1})"
                )

    def to_vector(self) -> FloatArray:
        """Flatten to the engine's parameter vector.

        Returns
        -------
        numpy.ndarray
            ``concat(bid_consequents.ravel(), q_consequents.ravel(),
            log10_bounds.ravel())`` (row-major), see the module docstring.
        """
        return np.concatenate(
            [self.bid_consequents.ravel(), self.q_consequents.ravel(), self.log10_bounds.ravel()]
        )

    @classmethod
    def from_vector(cls, shape: TreeShape, vec: ArrayLike) -> TreeParams:
        """Inverse of :meth:`to_vector`.

        Parameters
        ----------
        shape : TreeShape
            The tree structure.
        vec : array_like, shape (shape.n_params,)
            Flat parameter vector.

        Returns
        -------
        TreeParams
            Validated against ``shape``.

        Raises
        ------
        ValueError
            On a wrong length or an invalid value (see :meth:`validate`).
        """
        v = np.asarray(vec, dtype=np.float64)
        if v.shape != (shape.n_params,):
            raise ValueError(f"expected a flat vector of {shape.n_params} values, got {v.shape}")
        sl = shape.param_slices
        params = cls(
            bid_consequents=v[sl["bid"]].reshape(shape.n_joints, shape.bid_rules),
            q_consequents=v[sl["q"]].reshape(shape.n_q, shape.q_rules),
            log10_bounds=v[sl["bounds"]].reshape(shape.n_q, 2),
        )
        params.validate(shape)
        return params


# ---------------------------------------------------------------------------
# Membership functions and labels
# ---------------------------------------------------------------------------


def _check_mfs(n: int) -> None:
    _check_count("n", n, 2)


def mf_centres(n: int) -> FloatArray:
    """Centres ``c_k = -1 + 2k/(n-1)`` of the ``n`` triangles.

    Parameters
    ----------
    n : int
        Number of membership functions (>= 2).

    Returns
    -------
    numpy.ndarray, shape (n,)
    """
    _check_mfs(n)
    return np.linspace(-1.0, 1.0, n)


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


def membership(x: Any, n: int) -> Any:
    """Memberships of ``n`` triangles on ``[-1, 1]``, as a CasADi expression.

    Parameters
    ----------
    x : casadi.SX, casadi.MX, casadi.DM or float
        Scalar input; clipped to ``[-1, 1]``.
    n : int
        Number of membership functions (>= 2).

    Returns
    -------
    casadi column (n × 1) of the same kind as ``x`` (DM for a float)
        ``mu[k] = max(0, 1 - |u - k|)`` with ``u = (clip(x) + 1)(n-1)/2``.

    Notes
    -----
    Mapping to ``u ∈ [0, n-1]`` puts centre ``k`` at ``u = k`` and turns every
    triangle into ``1 - |u - k|``: three flops and one ``fmax`` per function,
    branch-free in generated C. Clipping first makes the outer triangles
    shoulders. For ``u ∈ [k, k+1]`` the two active memberships are
    ``k+1-u`` and ``u-k``, both computed exactly, so they sum to exactly 1.0.
    A NaN input is *not* propagated: C ``fmax``/``fmin`` (and CasADi) return the
    non-NaN operand, so NaN is clipped to -1. Callers must pass finite inputs.
    """
    _check_mfs(n)
    if isinstance(x, (ca.SX, ca.MX, ca.DM)) and x.numel() != 1:
        raise ValueError(f"membership expects a scalar input, got shape {x.shape}")
    half = 0.5 * (n - 1)
    u = (ca.fmin(ca.fmax(x, -1.0), 1.0) + 1.0) * half
    k = ca.DM(np.arange(n, dtype=np.float64))
    return ca.fmax(0.0, 1.0 - ca.fabs(u - k))


def membership_numpy(x: ArrayLike, n: int) -> FloatArray:
    """Numpy twin of :func:`membership`, vectorised.

    Parameters
    ----------
    x : array_like
        Inputs of any shape; clipped to ``[-1, 1]``.
    n : int
        Number of membership functions (>= 2).

    Returns
    -------
    numpy.ndarray, shape ``x.shape + (n,)``

    Notes
    -----
    Deliberately a different construction from :func:`membership` (for
    cross-checking): triangle ``k`` is the piecewise-linear interpolant of the
    ``k``-th unit vector over the centres, and ``numpy.interp`` holds the end
    values outside ``[-1, 1]``, which gives the clipping and the shoulders.
    Unlike the CasADi form, NaN propagates here.
    """
    centres = mf_centres(n)
    xa = np.asarray(x, dtype=np.float64)
    eye = np.eye(n)
    return np.stack([np.interp(xa, centres, eye[k]) for k in range(n)], axis=-1)


# ---------------------------------------------------------------------------
# Symbolic tree (CasADi)
# ---------------------------------------------------------------------------


def tsk2(in1: Any, in2: Any, n: int, consequents: Any) -> Any:
    """Two-input zero-order TSK system with the full ``n × n`` rule grid.

    Parameters
    ----------
    in1, in2 : casadi scalar (SX, MX or DM) or float
        Normalised inputs (clipped to ``[-1, 1]`` inside).
    n : int
        Membership functions per input.
    consequents : casadi column (or sequence) of length ``n²``
        Rule ``r = i*n + j`` ("IF in1 is MF_i AND in2 is MF_j") has output
        ``consequents[r]``.

    Returns
    -------
    casadi scalar
        ``Σ_r w_r c_r`` with ``w_{i*n+j} = mu1_i · mu2_j`` (product AND; the
        weighted-average denominator is 1, see the module docstring).

    Notes
    -----
    Evaluated as ``mu2ᵀ C mu1`` with ``C[j, i] = c[i*n + j]`` (a column-major
    reshape), i.e. ``Σ_j mu2_j Σ_i c_ij mu1_i``: ``n² + n`` multiplications
    instead of the ``2n²`` of forming every firing strength first.
    """
    _check_mfs(n)
    c = consequents
    if not isinstance(c, (ca.SX, ca.MX, ca.DM)):
        c = ca.DM(np.asarray(c, dtype=np.float64).reshape(-1))
    if c.numel() != n * n:
        raise ValueError(f"tsk2 with n={n} needs {n * n} consequents, got {c.numel()}")
    return _tsk_ca(membership(in1, n), membership(in2, n), n, c)


def _tsk_ca(mu1: Any, mu2: Any, n: int, c: Any) -> Any:
    """The CasADi TSK formula, from both inputs' memberships (see :func:`tsk2`)."""
    cmat = ca.reshape(c, n, n)  # column-major: cmat[j, i] = c[i*n + j]
    return ca.dot(mu2, ca.mtimes(cmat, mu1))


def _as_column(x: Any, n: int, name: str) -> Any:
    if not isinstance(x, (ca.SX, ca.MX, ca.DM)):
        x = ca.DM(np.asarray(x, dtype=np.float64).reshape(-1))
    if x.numel() != n:
        raise ValueError(f"{name} must have {n} elements, got {x.numel()}")
    return ca.reshape(x, n, 1)


def tree_outputs(shape: TreeShape, e: Any, edot: Any, pvec: Any) -> tuple[Any, Any, Any]:
    """CasADi expressions of the whole tree.

    Parameters
    ----------
    shape : TreeShape
        The tree structure (scales and function counts become constants).
    e : casadi SX/MX column, length n_joints
        Angle errors ``e = x* − x`` in rad.
    edot : casadi SX/MX column, length n_joints
        Error rates ``ė = −θ̇`` in rad/s (time derivative of ``e`` for a
        target at rest).
    pvec : casadi SX/MX column, length shape.n_params
        Flat parameter vector (order in the module docstring).

    Returns
    -------
    bids : casadi column (n_joints × 1)
        Layer-1 outputs in ``[-1, 1]``.
    s : casadi column (n_q × 1)
        Layer-2 outputs in ``[0, 1]``.
    q : casadi column (n_q × 1)
        ``q_j = 10^(lo_j + (hi_j − lo_j) s_j)``.

    Notes
    -----
    Branch-free (``fmin``/``fmax``/``fabs`` only), no division, one ``exp`` per
    ``q_j``. Inputs must be finite: a NaN error is clipped to a boundary by the
    ``fmin``/``fmax`` semantics instead of propagating (see :func:`membership`).
    The parameter vector is used as given; validate it beforehand with
    :meth:`TreeParams.from_vector` if it does not come from :func:`gflqr_cas.genome.decode`.
    """
    e = _as_column(e, shape.n_joints, "e")
    edot = _as_column(edot, shape.n_joints, "edot")
    p = _as_column(pvec, shape.n_params, "pvec")
    sl = shape.param_slices
    nb, nr = shape.bid_mfs, shape.bid_rules
    bids = []
    for i in range(shape.n_joints):
        c = p[sl["bid"].start + i * nr : sl["bid"].start + (i + 1) * nr]
        bids.append(
            tsk2(e[i] * (1.0 / shape.error_scale), edot[i] * (1.0 / shape.rate_scale), nb, c)
        )
    nq, qr = shape.q_mfs, shape.q_rules
    # All Q systems share their antecedents (bid1, bid2), so the memberships
    # are built once; CasADi's SX graph would not merge the duplicates itself.
    mu1 = membership(bids[0], nq)
    mu2 = membership(bids[1], nq)
    s_list = []
    q_list = []
    for j in range(shape.n_q):
        c = p[sl["q"].start + j * qr : sl["q"].start + (j + 1) * qr]
        s_j = _tsk_ca(mu1, mu2, nq, c)
        lo = p[sl["bounds"].start + 2 * j]
        hi = p[sl["bounds"].start + 2 * j + 1]
        s_list.append(s_j)
        # exp(ln10·x) rather than pow(10, x): cheaper in C, same value to ulps.
        q_list.append(ca.exp(_LN10 * (lo + (hi - lo) * s_j)))
    return ca.vertcat(*bids), ca.vertcat(*s_list), ca.vertcat(*q_list)


def tree_function(shape: TreeShape) -> Any:
    """The tree as a CasADi ``Function`` built from SX (for code generation).

    Parameters
    ----------
    shape : TreeShape
        The tree structure.

    Returns
    -------
    casadi.Function
        ``gft(e[n_joints], edot[n_joints], p[n_params]) -> (bids[n_joints],
        s[n_q], q[n_q])``, named inputs ``e, edot, p`` and outputs
        ``bids, s, q``.
    """
    e = ca.SX.sym("e", shape.n_joints)
    edot = ca.SX.sym("edot", shape.n_joints)
    p = ca.SX.sym("p", shape.n_params)
    bids, s, q = tree_outputs(shape, e, edot, p)
    return ca.Function("gft", [e, edot, p], [bids, s, q], ["e", "edot", "p"], ["bids", "s", "q"])


# ---------------------------------------------------------------------------
# Numpy reference
# ---------------------------------------------------------------------------


def _flat_params(shape: TreeShape, params: TreeParams | ArrayLike) -> FloatArray:
    if isinstance(params, TreeParams):
        params.validate(shape)
        return params.to_vector()
    p = np.asarray(params, dtype=np.float64)
    if p.ndim == 0 or p.shape[-1] != shape.n_params:
        raise ValueError(
            f"flat parameters must have last dimension {shape.n_params}, got shape {p.shape}"
        )
    return p


def _tsk_numpy(
    m1: FloatArray, m2: FloatArray, c: FloatArray, n: int
) -> tuple[FloatArray, FloatArray]:
    """Firing strengths and output of one TSK system from its inputs' memberships.

    Rule by rule (``w_r = m1_i m2_j``, output ``Σ_r w_r c_r``), unlike the matrix form
    of :func:`tsk2`, so that the two cross-check each other.
    """
    batch = np.broadcast_shapes(m1.shape[:-1], m2.shape[:-1])
    w = np.empty((*batch, n * n))
    out = np.zeros(np.broadcast_shapes(batch, c.shape[:-1]))
    for i in range(n):
        for j in range(n):
            r = i * n + j
            w[..., r] = m1[..., i] * m2[..., j]
            out = out + w[..., r] * c[..., r]
    return w, out


def tsk2_numpy(in1: ArrayLike, in2: ArrayLike, n: int, consequents: ArrayLike) -> FloatArray:
    """Numpy twin of :func:`tsk2`, vectorised.

    Parameters
    ----------
    in1, in2 : array_like
        Normalised inputs of broadcastable shapes (clipped to ``[-1, 1]`` inside).
    n : int
        Membership functions per input (>= 2).
    consequents : array_like, shape (..., n²)
        Rule ``r = i*n + j`` has output ``consequents[..., r]``; leading dimensions
        (one rule base per sample) broadcast against those of the inputs.

    Returns
    -------
    numpy.ndarray
        ``Σ_r w_r c_r`` with ``w_{i*n+j} = mu1_i · mu2_j``, of the broadcast shape.

    Raises
    ------
    ValueError
        If ``consequents`` does not hold ``n²`` values per rule base.
    """
    _check_mfs(n)
    c = np.asarray(consequents, dtype=np.float64)
    if c.ndim == 0 or c.shape[-1] != n * n:
        raise ValueError(f"tsk2_numpy with n={n} needs {n * n} consequents, got shape {c.shape}")
    _, out = _tsk_numpy(membership_numpy(in1, n), membership_numpy(in2, n), c, n)
    return out


def _forward_numpy(
    shape: TreeShape, params: TreeParams | ArrayLike, e: ArrayLike, edot: ArrayLike
) -> tuple[dict[str, FloatArray], FloatArray, FloatArray, FloatArray]:
    p = _flat_params(shape, params)
    ea = np.asarray(e, dtype=np.float64)
    ed = np.asarray(edot, dtype=np.float64)
    for name, arr in (("e", ea), ("edot", ed)):
        if arr.ndim == 0 or arr.shape[-1] != shape.n_joints:
            raise ValueError(
                f"{name} must have last dimension {shape.n_joints}, got shape {arr.shape}"
            )
    sl = shape.param_slices
    pb = p[..., sl["bid"]].reshape((*p.shape[:-1], shape.n_joints, shape.bid_rules))
    pq = p[..., sl["q"]].reshape((*p.shape[:-1], shape.n_q, shape.q_rules))
    pbounds = p[..., sl["bounds"]].reshape((*p.shape[:-1], shape.n_q, 2))
    weights: dict[str, FloatArray] = {}
    bids = []
    for i in range(shape.n_joints):
        m1 = membership_numpy(ea[..., i] / shape.error_scale, shape.bid_mfs)
        m2 = membership_numpy(ed[..., i] / shape.rate_scale, shape.bid_mfs)
        w, out = _tsk_numpy(m1, m2, pb[..., i, :], shape.bid_mfs)
        weights[f"bid{i + 1}"] = w
        bids.append(out)
    m1 = membership_numpy(bids[0], shape.q_mfs)
    m2 = membership_numpy(bids[1], shape.q_mfs)
    s_list = []
    q_list = []
    for j in range(shape.n_q):
        w, s_j = _tsk_numpy(m1, m2, pq[..., j, :], shape.q_mfs)
        weights[f"q{j + 1}"] = w
        lo = pbounds[..., j, 0]
        hi = pbounds[..., j, 1]
        s_list.append(s_j)
        q_list.append(10.0 ** (lo + (hi - lo) * s_j))
    batch = np.broadcast_shapes(*(b.shape for b in bids), *(s.shape for s in s_list))
    stack = [np.broadcast_to(a, batch) for a in bids]
    return (
        weights,
        np.stack(stack, axis=-1),
        np.stack([np.broadcast_to(a, batch) for a in s_list], axis=-1),
        np.stack([np.broadcast_to(a, batch) for a in q_list], axis=-1),
    )


def tree_outputs_numpy(
    shape: TreeShape, params: TreeParams | ArrayLike, e: ArrayLike, edot: ArrayLike
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Numpy reference of the tree, written independently of the CasADi code.

    Parameters
    ----------
    shape : TreeShape
        The tree structure.
    params : TreeParams or array_like, shape (..., shape.n_params)
        Parameters; a flat array may carry batch dimensions (one tree per
        sample), which broadcast against those of ``e`` and ``edot``.
    e, edot : array_like, shape (..., n_joints)
        Angle errors (rad) and error rates (rad/s), see :func:`tree_outputs`.

    Returns
    -------
    bids : numpy.ndarray, shape (..., n_joints)
    s : numpy.ndarray, shape (..., n_q)
    q : numpy.ndarray, shape (..., n_q)
    """
    _, bids, s, q = _forward_numpy(shape, params, e, edot)
    return bids, s, q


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
    return "bid1", "bid2", f"s{name[1:]}", shape.q_mfs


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


def firing_strengths(
    shape: TreeShape, params: TreeParams, e: ArrayLike, edot: ArrayLike
) -> dict[str, FloatArray]:
    """Firing strengths of every rule of every system (numpy).

    Parameters
    ----------
    shape : TreeShape
        The tree structure.
    params : TreeParams
        The trained values (layer-2 inputs depend on them).
    e, edot : array_like, shape (..., n_joints)
        Angle errors and error rates.

    Returns
    -------
    dict of str to numpy.ndarray
        ``'bid1'`` … ``'bid{n}'``: shape ``(..., bid_mfs²)``; ``'q1'`` … ``'q{2n}'``:
        shape ``(..., q_mfs²)`` (the Q systems share inputs, so their weights
        are equal). Each system's weights sum to 1 (to rounding).
    """
    weights, _, _, _ = _forward_numpy(shape, params, e, edot)
    return weights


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
