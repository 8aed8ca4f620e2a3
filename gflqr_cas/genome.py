"""What the genetic algorithm searches: the tree's chromosome, optionally mirror-symmetric.

The arm's dynamics and a diagonal LQR law are unchanged by the mirror map
``x → −x`` (every angle and rate negated): ``M(θ2)`` is even, the Coriolis terms are
odd, and ``Q = diag(q)`` is the same on both sides. So the 88 training cases come in
mirror-image pairs (``(0,0)→(a,b)`` is the mirror of ``(180,0)→(180−a,−b)`` after a
shift of joint 1, which the dynamics ignore), and a tree whose ``Q(x)`` equals
``Q(−x)`` treats both cases of a pair alike. Two families of trees have that
property, and each cuts the search space:

``odd``
    Bids are odd, ``bid(−e, −ė) = −bid(e, ė)``, and every Q system is point-symmetric,
    ``s(−b1, −b2) = s(b1, b2)``. On the ``n × n`` rule grid the mirror of rule ``r``
    is rule ``n² − 1 − r``; the centre rule of a bid system is fixed at 0. The paper's
    tree has 2·4 + 4·25 + 8 = 116 free genes instead of 222.
``even``
    Bids are even, ``bid(−e, −ė) = bid(e, ė)``; the Q systems stay free
    (2·5 + 196 + 8 = 214 genes).
``none``
    The full chromosome of SPEC §5 (the default).

Whatever the GA searched, :meth:`Genome.expand` returns the full chromosome, so a
trained controller is an ordinary tree in the controller-file format.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .fuzzy import TreeShape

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
        n_full = shape.n_genes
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
        full = self.shape.gene_cardinality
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
        card = self.shape.gene_cardinality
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
