"""Structure and trained numbers of a Genetic Fuzzy Tree: :class:`TreeShape`, :class:`TreeParams`.

Conventions (rule order, flat parameter vector): :mod:`gflqr_cas.fuzzy`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]

# Output ranges of the two kinds of system (docs/conventions.md §5; not trained).
BID_RANGE: tuple[float, float] = (-1.0, 1.0)
S_RANGE: tuple[float, float] = (0.0, 1.0)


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


def _check_mfs(n: int) -> None:
    _check_count("n", n, 2)


def _check_positive(name: str, value: object) -> None:
    if not isinstance(value, (int, float, np.integer, np.floating)) or isinstance(value, bool):
        raise ValueError(f"{name} must be a real number, got {value!r}")
    if not (math.isfinite(float(value)) and float(value) > 0.0):
        raise ValueError(f"{name} must be finite and > 0, got {value}")


#: Named tree shapes a run can train (``gflqr-cas train --tree``): the TreeShape
#: fields each sets. ``paper`` is the paper's tree (docs/conventions.md §5). ``fine`` is
#: beyond the paper, labelled as such: the same rules and membership functions, with
#: consequents on 1,001 levels (steps of 0.002 for a bid, 0.001 for a Q level) and
#: bounds on a 0.001-decade grid, i.e. practically real-valued (docs/design.md,
#: "Training search").
TREES: dict[str, dict[str, int]] = {
    "paper": {},
    "fine": {"bid_levels": 1001, "q_levels": 1001, "bound_grid": 8001},
}


def tree_shape(name: str, n_joints: int = 2) -> TreeShape:
    """The named tree shape (:data:`TREES`) for an arm of ``n_joints``.

    Raises
    ------
    ValueError
        For a name that is not in :data:`TREES`.
    """
    if name not in TREES:
        raise ValueError(f"unknown tree '{name}'; known: {', '.join(TREES)}")
    return TreeShape(n_joints=n_joints, **TREES[name])


@dataclass(frozen=True)
class TreeShape:
    """Structure of a Genetic Fuzzy Tree (everything that is *not* trained).

    Parameters
    ----------
    n_joints : int
        Number of joints (>= 2). Each Q system takes two bids: those of its own
        joint and of that joint's partner (:meth:`partner`), so every count
        grows linearly with ``n_joints``; for 2 joints this is the paper's tree.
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
        if self.n_joints < 2:
            raise ValueError(
                f"n_joints must be >= 2 (a Q system's two inputs are the bids of two "
                f"different joints), got {self.n_joints}"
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

    def q_joint(self, j: int) -> int:
        """Joint (0-based) whose weight ``q_{j+1}`` is: ``j mod n_joints``.

        The state is ``[θ_1..θ_n, θ̇_1..θ̇_n]``, so ``q_1..q_n`` weigh the angles and
        ``q_{n+1}..q_{2n}`` the rates of joints ``1..n``.
        """
        self._check_q_index(j)
        return j % self.n_joints

    def partner(self, i: int) -> int:
        """The joint (0-based) whose bid joins joint ``i``'s in its Q systems.

        The next joint outward, ``i + 1``; the last joint's is its inner
        neighbour, ``n − 2``. Joint ``i``'s inertia ``M_ii`` depends on the angles
        of the joints outward of it, and the last joint's strongest coupling is
        ``M_{n−1,n}`` with its neighbour (docs/design.md, "A tree for n joints").
        For two joints each is the other's partner.
        """
        if not _is_int(i) or not 0 <= int(i) < self.n_joints:
            raise ValueError(f"joint index must be in 0..{self.n_joints - 1}, got {i!r}")
        i = int(i)
        return i + 1 if i + 1 < self.n_joints else i - 1

    def q_inputs(self, j: int) -> tuple[int, int]:
        """Joints (0-based) of the two bids feeding ``q_{j+1}``'s system, lower one first.

        Input 1 is the lower-numbered joint of the pair ``{q_joint(j),
        partner(q_joint(j))}``, input 2 the higher, so for two joints every Q
        system reads ``(bid1, bid2)`` as in the paper.
        """
        i = self.q_joint(j)
        p = self.partner(i)
        return (min(i, p), max(i, p))

    def _check_q_index(self, j: int) -> None:
        if not _is_int(j) or not 0 <= int(j) < self.n_q:
            raise ValueError(f"Q index must be in 0..{self.n_q - 1}, got {j!r}")

    @property
    def n_rules(self) -> int:
        """Rules of the whole tree: ``n·bid_mfs² + 2n·q_mfs²`` (linear in ``n_joints``)."""
        return self.n_joints * self.bid_rules + self.n_q * self.q_rules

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
