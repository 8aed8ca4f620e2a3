"""Helpers shared by several test files (pytest puts tests/ on the import path)."""

from __future__ import annotations

import numpy as np

from gflqr_cas.fuzzy import TreeShape
from gflqr_cas.genome import gene_cardinality


def fixed_genes(shape: TreeShape, seed: int = 12345) -> np.ndarray:
    """A varied, deterministic chromosome (C-library LCG, independent of numpy's RNG)."""
    x = seed
    genes = []
    for card in gene_cardinality(shape):
        x = (1103515245 * x + 12345) % 2**31
        genes.append((x >> 16) % int(card))
    return np.array(genes, dtype=np.int64)
