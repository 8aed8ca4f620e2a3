"""What the genetic algorithm searches: the tree's chromosome and its symmetric subspaces.

:mod:`gflqr_cas.fuzzy` owns the tree (its structure, membership functions, TSK
evaluation and text form); this module owns how a tree is written as integers.

The chromosome
--------------
One integer gene per entry of the tree's flat parameter vector
(:meth:`~gflqr_cas.fuzzy.TreeShape.param_names`), in the same order. Consequent genes
index ``L`` evenly spaced levels (:func:`level_values`, i.e. ``numpy.linspace``) over
the system's output range (``[-1, 1]`` for a bid, ``[0, 1]`` for a Q system); ``L`` is
the shape's ``bid_levels`` / ``q_levels`` (default: the number of membership
functions). Bound genes index ``bound_grid`` points over ``[log10_min, log10_max]``.
The two bound genes of ``q_j`` are decoded in sorted order, so any pair of grid points
is a valid ``[lo_j, hi_j]`` and every chromosome is a valid tree. The level counts and
the bound grid are fields of :class:`~gflqr_cas.fuzzy.TreeShape` because a controller
file records them with the rest of the shape; everything computed from them is here.

Symmetric search spaces
-----------------------
A planar arm's dynamics and a diagonal LQR law are unchanged by the mirror map
``x → −x`` (every angle and rate negated): ``M(θ)`` is even (it depends on the
``cos`` of relative angles), the Coriolis terms are odd, and ``Q = diag(q)`` is the
same on both sides. So the training cases come in mirror-image pairs
(``(0,…,0)→(a,b,…)`` is the mirror of ``(180,0,…)→(180−a,−b,…)`` after a shift of
joint 1, which the dynamics ignore), and a tree whose ``Q(x)`` equals ``Q(−x)``
treats both cases of a pair alike. Two families of trees have that property, for
any number of joints (every Q system reads two bids, and the mirror map negates
both), and each cuts the search space:

``odd``
    Bids are odd, ``bid(−e, −ė) = −bid(e, ė)``, and every Q system is point-symmetric,
    ``s(−b_a, −b_b) = s(b_a, b_b)``. On the ``n × n`` rule grid the mirror of rule
    ``r`` is rule ``n² − 1 − r``; the centre rule of a bid system is fixed at 0. A tree
    of ``J`` joints with ``B`` bid and ``K`` Q functions per input (odd ``B``) has
    ``J(B² − 1)/2 + 2J⌈K²/2⌉ + 4J`` free genes: for the paper's tree
    2·4 + 4·25 + 8 = 116 instead of 222. Refused for an even number of bid levels
    (no level at 0 for the centre rule).
``even``
    Bids are even, ``bid(−e, −ė) = bid(e, ė)``; the Q systems stay free
    (``J⌈B²/2⌉ + 2JK² + 4J`` genes: 2·5 + 196 + 8 = 214).
``none``
    The full chromosome of ``docs/conventions.md §5`` (the default), ``JB² + 2JK² + 4J``
    genes (222, 333, 666 and 777 for 2, 3, 6 and 7 joints with ``B = 3``, ``K = 7``).

The tree side holds for every arm; the *reason* to search a symmetric space, that
mirror cases are the same problem, holds only for an arm whose dynamics are
mirror-symmetric (planar chains of parallel axes in zero gravity, such as
``models/planar2dof.urdf`` and ``models/planar3dof.urdf``; not gravity, not a
general 6-joint arm). :func:`gflqr_cas.scenarios.mirror_symmetric` tests an arm.

Whatever the GA searched, :meth:`Genome.expand` returns the full chromosome, so a
trained controller is an ordinary tree in the controller-file format.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .fuzzy import BID_RANGE, S_RANGE, TreeParams, TreeShape

__all__ = [
    "SYMMETRIES",
    "Genome",
    "bid_level_values",
    "bound_values",
    "check_symmetry",
    "decode",
    "decode_vectors",
    "encode",
    "gene_cardinality",
    "level_values",
    "n_genes",
    "q_level_values",
    "random_genes",
]

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


# ---------------------------------------------------------------------------
# Gene grids
# ---------------------------------------------------------------------------


def level_values(lo: float, hi: float, n: int) -> FloatArray:
    """Evenly spaced grid used for genes: ``numpy.linspace(lo, hi, n)``.

    ``linspace`` returns both end points exactly, so decoded values never leave
    the allowed range through rounding.

    Parameters
    ----------
    lo, hi : float
        End points.
    n : int
        Number of points (>= 2).

    Returns
    -------
    numpy.ndarray
        Shape ``(n,)``.
    """
    return np.linspace(float(lo), float(hi), int(n))


def bid_level_values(shape: TreeShape) -> FloatArray:
    """The values a bid consequent gene can decode to (``n_bid_levels`` over ``[-1, 1]``)."""
    return level_values(*BID_RANGE, shape.n_bid_levels)


def q_level_values(shape: TreeShape) -> FloatArray:
    """The values a Q consequent gene can decode to (``n_q_levels`` over ``[0, 1]``)."""
    return level_values(*S_RANGE, shape.n_q_levels)


def bound_values(shape: TreeShape) -> FloatArray:
    """The ``log10`` values a bound gene can decode to (``bound_grid`` points)."""
    return level_values(float(shape.log10_min), float(shape.log10_max), int(shape.bound_grid))


def n_genes(shape: TreeShape) -> int:
    """Length of the full chromosome: one gene per flat parameter."""
    return shape.n_params


def gene_cardinality(shape: TreeShape) -> IntArray:
    """Per-gene number of allowed values of the full chromosome.

    Parameters
    ----------
    shape : TreeShape
        The tree structure.

    Returns
    -------
    numpy.ndarray of int64, shape (n_genes(shape),)
        Gene ``k`` lies in ``[0, card[k])``.
    """
    return np.concatenate(
        [
            np.full(shape.n_bid_params, shape.n_bid_levels, dtype=np.int64),
            np.full(shape.n_q_params, shape.n_q_levels, dtype=np.int64),
            np.full(shape.n_bound_params, int(shape.bound_grid), dtype=np.int64),
        ]
    )


# ---------------------------------------------------------------------------
# Codec
# ---------------------------------------------------------------------------


def _gene_name(shape: TreeShape, k: int) -> str:
    sl = shape.param_slices
    if k < sl["bid"].stop:
        i, r = divmod(k, shape.bid_rules)
        return f"bid{i + 1} consequent, rule {r}"
    if k < sl["q"].stop:
        j, r = divmod(k - sl["q"].start, shape.q_rules)
        return f"q{j + 1} consequent, rule {r}"
    j, which = divmod(k - sl["bounds"].start, 2)
    return f"q{j + 1} log10 bound {'ab'[which]}"


def _fmt_value(v: object) -> str:
    # Show 3.0 from a float chromosome as 3, so messages read the same for
    # int and float genes; anything else as Python would print it.
    if isinstance(v, float) and math.isfinite(v) and v == int(v):
        return str(int(v))
    return repr(v)


def _check_genes(shape: TreeShape, genes: ArrayLike, *, rows: bool = False) -> IntArray:
    """``genes`` as int64 (one chromosome, or with ``rows`` a batch of them as rows)."""
    g = np.asarray(genes)
    if g.ndim != (2 if rows else 1):
        what = "a 2-D array (one chromosome per row)" if rows else "a 1-D sequence"
        raise ValueError(f"genes must be {what}, got an array of shape {g.shape}")
    if g.shape[-1] != n_genes(shape):
        raise ValueError(f"expected {n_genes(shape)} genes for this TreeShape, got {g.shape[-1]}")
    if g.dtype.kind not in "iuf":
        raise ValueError(f"genes must be integers, got dtype {g.dtype}")
    card = gene_cardinality(shape)
    # Integral floats (e.g. 3.0 from a float-typed GA library) are accepted;
    # anything with a fractional part, nan or inf is not. Vectorised because
    # the GA decodes whole populations; the loop below only builds a message.
    gf = g.astype(np.float64)
    with np.errstate(invalid="ignore"):
        not_int = ~np.isfinite(gf) | (gf != np.floor(gf))
        out_of_range = ~not_int & ((gf < 0) | (gf >= card))
    bad = not_int | out_of_range
    if bad.any():
        # The first bad gene (of the first bad row): flat argmax is row-major.
        at = np.unravel_index(int(np.argmax(bad)), bad.shape)
        k = int(at[-1])
        where = f"chromosome {int(at[0])}: " if rows else ""
        what = "is not an integer" if not_int[at] else "is out of range"
        raise ValueError(
            f"{where}gene {k} ({_gene_name(shape, k)}) = {_fmt_value(g[at].item())} {what}; "
            f"allowed integers 0..{card[k] - 1}"
        )
    return gf.astype(np.int64)


def decode(shape: TreeShape, genes: ArrayLike) -> TreeParams:
    """Decode a chromosome into tree parameters.

    Parameters
    ----------
    shape : TreeShape
        The tree structure.
    genes : array_like of int, shape (n_genes(shape),)
        Gene ``k`` must be an integer in ``[0, gene_cardinality(shape)[k])``.
        Order: as the flat parameter vector (see the module docstring).

    Returns
    -------
    TreeParams
        Consequents are grid levels; each Q bound pair is sorted so that
        ``lo_j <= hi_j``.

    Raises
    ------
    ValueError
        For a wrong length or a gene that is negative, too large or not an
        integer; the message names the gene index and the allowed range.
    """
    g = _check_genes(shape, genes)
    sl = shape.param_slices
    bid = bid_level_values(shape)[g[sl["bid"]]].reshape(shape.n_joints, shape.bid_rules)
    q = q_level_values(shape)[g[sl["q"]]].reshape(shape.n_q, shape.q_rules)
    # Sorting the pair (rather than refusing lo > hi) keeps every chromosome
    # valid, so crossover and mutation never produce a dead individual.
    bounds = np.sort(bound_values(shape)[g[sl["bounds"]]].reshape(shape.n_q, 2), axis=1)
    return TreeParams(bid_consequents=bid, q_consequents=q, log10_bounds=bounds)


def decode_vectors(shape: TreeShape, genes: ArrayLike) -> FloatArray:
    """The engine's parameter vectors of a batch of chromosomes, one per row.

    Row ``i`` is ``decode(shape, genes[i]).to_vector()``, value for value, without a
    :class:`TreeParams` per row: the training loop decodes every chromosome it scores
    (about 420,000 in a default run), and the per-row path costs about 50 µs each,
    time in which the engine's threads wait.

    Raises
    ------
    ValueError
        As :func:`decode`, the message naming the chromosome (row) and the gene.
    """
    g = _check_genes(shape, genes, rows=True)
    sl = shape.param_slices
    bid = bid_level_values(shape)[g[:, sl["bid"]]]
    q = q_level_values(shape)[g[:, sl["q"]]]
    # Each (lo, hi) pair sorted, as decode does.
    pairs = bound_values(shape)[g[:, sl["bounds"]]].reshape(len(g), shape.n_q, 2)
    bounds = np.sort(pairs, axis=2).reshape(len(g), 2 * shape.n_q)
    return np.concatenate([bid, q, bounds], axis=1)


def _grid_index(values: FloatArray, grid: FloatArray, name: str, grid_desc: str) -> IntArray:
    span = float(grid[-1] - grid[0])
    idx = np.rint((values - grid[0]) / span * (grid.size - 1)).astype(np.int64)
    idx = np.clip(idx, 0, grid.size - 1)
    tol = 1e-9 * max(1.0, abs(span))
    bad = np.argwhere(np.abs(grid[idx] - values) > tol)
    if bad.size:
        pos = tuple(int(v) for v in bad[0])
        where = ", ".join(str(p) for p in pos)
        raise ValueError(f"{name}[{where}] = {float(values[pos])!r} is not on the {grid_desc}")
    return idx


def encode(shape: TreeShape, params: TreeParams) -> IntArray:
    """Encode tree parameters into a chromosome (inverse of :func:`decode`).

    Parameters
    ----------
    shape : TreeShape
        The tree structure.
    params : TreeParams
        Values must lie on the gene grids (within ``1e-9`` of a grid point).

    Returns
    -------
    numpy.ndarray of int64, shape (n_genes(shape),)
        The canonical chromosome: each bound pair is written as
        ``(gene(lo), gene(hi))``, so ``decode(encode(p)) == p`` and
        ``encode(decode(g)) == g`` whenever ``g``'s bound pairs are ordered.

    Raises
    ------
    ValueError
        If ``params`` does not fit ``shape`` or a value is off-grid (the message
        names the value).
    """
    params.validate(shape)
    g_bid = _grid_index(
        params.bid_consequents,
        bid_level_values(shape),
        "bid_consequents",
        f"{shape.n_bid_levels}-level bid grid over [-1, 1]",
    )
    g_q = _grid_index(
        params.q_consequents,
        q_level_values(shape),
        "q_consequents",
        f"{shape.n_q_levels}-level Q grid over [0, 1]",
    )
    g_b = _grid_index(
        params.log10_bounds,
        bound_values(shape),
        "log10_bounds",
        f"{shape.bound_grid}-point bound grid over [{shape.log10_min}, {shape.log10_max}]",
    )
    return np.concatenate([g_bid.ravel(), g_q.ravel(), g_b.ravel()]).astype(np.int64)


def random_genes(shape: TreeShape, rng: np.random.Generator | int | None = None) -> IntArray:
    """Draw a uniformly random chromosome.

    Parameters
    ----------
    shape : TreeShape
        The tree structure.
    rng : numpy.random.Generator, int or None
        Generator or seed (passed to ``numpy.random.default_rng``).

    Returns
    -------
    numpy.ndarray of int64, shape (n_genes(shape),)
    """
    gen = np.random.default_rng(rng)
    return gen.integers(0, gene_cardinality(shape), dtype=np.int64)


# ---------------------------------------------------------------------------
# Symmetric search spaces
# ---------------------------------------------------------------------------

SYMMETRIES = ("none", "odd", "even")


def check_symmetry(symmetry: str) -> None:
    """Refuse a symmetry name that is not one of :data:`SYMMETRIES`."""
    if symmetry not in SYMMETRIES:
        raise ValueError(f"unknown symmetry '{symmetry}'; known: {', '.join(SYMMETRIES)}")


@dataclass(frozen=True)
class Genome:
    """A search space over a tree's chromosome: the full one or a mirror-symmetric part.

    Full gene ``k`` is ``fixed[k]`` where that is ``>= 0``; otherwise the reduced gene
    ``source[k]``, mirrored (``card − 1 − g``, the negated level) where ``flip[k]``.
    """

    shape: TreeShape
    symmetry: str = "none"
    source: np.ndarray = field(init=False, repr=False, compare=False)
    flip: np.ndarray = field(init=False, repr=False, compare=False)
    fixed: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        check_symmetry(self.symmetry)
        shape = self.shape
        n_full = n_genes(shape)
        source = np.full(n_full, -1, dtype=np.int64)
        flip = np.zeros(n_full, dtype=bool)
        fixed = np.full(n_full, -1, dtype=np.int64)
        if self.symmetry == "odd" and shape.n_bid_levels % 2 == 0:
            raise ValueError(
                "symmetry 'odd' needs an odd number of bid levels (a level at 0 for "
                f"the centre rule); this tree has {shape.n_bid_levels}"
            )
        sl = shape.param_slices
        count = 0

        def mirrored_system(start: int, n_rules: int, negate: bool, centre_zero: bool) -> None:
            nonlocal count
            for r in range(n_rules):
                m = n_rules - 1 - r
                if r == m and centre_zero:
                    fixed[start + r] = (shape.n_bid_levels - 1) // 2
                elif r <= m:
                    source[start + r] = count
                    count += 1
                else:
                    source[start + r] = source[start + m]
                    flip[start + r] = negate

        def free(start: int, stop: int) -> None:
            nonlocal count
            for k in range(start, stop):
                source[k] = count
                count += 1

        bid0 = sl["bid"].start
        for j in range(shape.n_joints):
            start = bid0 + j * shape.bid_rules
            if self.symmetry == "none":
                free(start, start + shape.bid_rules)
            else:
                odd = self.symmetry == "odd"
                mirrored_system(start, shape.bid_rules, negate=odd, centre_zero=odd)
        q0 = sl["q"].start
        for j in range(shape.n_q):
            start = q0 + j * shape.q_rules
            if self.symmetry == "odd":
                mirrored_system(start, shape.q_rules, negate=False, centre_zero=False)
            else:
                free(start, start + shape.q_rules)
        free(sl["bounds"].start, sl["bounds"].stop)
        object.__setattr__(self, "source", source)
        object.__setattr__(self, "flip", flip)
        object.__setattr__(self, "fixed", fixed)

    @property
    def n_genes(self) -> int:
        """Genes the GA searches."""
        return int(self.source.max()) + 1

    @property
    def gene_cardinality(self) -> np.ndarray:
        """Allowed values per searched gene: ``0 .. card − 1``."""
        card = np.zeros(self.n_genes, dtype=np.int64)
        full = gene_cardinality(self.shape)
        used = self.source >= 0
        card[self.source[used]] = full[used]
        return card

    def expand(self, genes: np.ndarray) -> np.ndarray:
        """Full chromosomes (rows) from searched ones."""
        g = np.atleast_2d(np.asarray(genes, dtype=np.int64))
        if g.shape[1] != self.n_genes:
            raise ValueError(f"expected {self.n_genes} genes per chromosome, got {g.shape[1]}")
        if self.symmetry == "none":
            return g.copy()
        card = gene_cardinality(self.shape)
        src = np.where(self.source >= 0, self.source, 0)
        out = g[:, src]
        out = np.where(self.flip, card - 1 - out, out)
        return np.where(self.fixed >= 0, self.fixed, out)

    def reduce(self, full: np.ndarray) -> np.ndarray:
        """Searched genes of full chromosomes (rows): the free half of each mirrored pair."""
        f = np.atleast_2d(np.asarray(full, dtype=np.int64))
        out = np.zeros((len(f), self.n_genes), dtype=np.int64)
        primary = (self.source >= 0) & ~self.flip
        first = np.unique(self.source[primary], return_index=True)[1]
        cols = np.flatnonzero(primary)[first]
        out[:, self.source[cols]] = f[:, cols]
        return out

    def holds(self, full: np.ndarray) -> bool:
        """Whether these full chromosomes (rows) lie in this search space: a tree
        trained in another, or polished gene by gene, may not."""
        f = np.atleast_2d(np.asarray(full, dtype=np.int64))
        return bool(np.array_equal(self.expand(self.reduce(f)), f))

    @property
    def is_bound(self) -> np.ndarray:
        """Per searched gene, whether it is a bound (bounds step on a fine grid)."""
        out = np.zeros(self.n_genes, dtype=bool)
        out[self.source[self.shape.param_slices["bounds"]]] = True
        return out

    def random(self, rng: np.random.Generator) -> np.ndarray:
        """A uniformly random searched chromosome."""
        return rng.integers(0, self.gene_cardinality, dtype=np.int64)

    def blocks(self) -> list[slice]:
        """Searched-gene ranges of each system's rule base, then of the bounds."""
        sl = self.shape.param_slices
        ranges = []
        for j in range(self.shape.n_joints):
            ranges.append((sl["bid"].start + j * self.shape.bid_rules, self.shape.bid_rules))
        for j in range(self.shape.n_q):
            ranges.append((sl["q"].start + j * self.shape.q_rules, self.shape.q_rules))
        out = []
        for start, n in ranges:
            src = self.source[start : start + n]
            src = src[src >= 0]
            out.append(slice(int(src.min()), int(src.max()) + 1))
        b = self.source[sl["bounds"]]
        for j in range(self.shape.n_q):
            out.append(slice(int(b[2 * j]), int(b[2 * j + 1]) + 1))
        return out
