"""Mirror-symmetric search spaces: sizes, round trips, the symmetry itself, the GA on them."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from gflqr_cas.cli import main
from gflqr_cas.fuzzy import TreeShape, decode, random_genes, tree_outputs_numpy
from gflqr_cas.genome import Genome
from gflqr_cas.loop import ClosedLoop
from gflqr_cas.scenarios import case_arrays, training_cases

SHAPE = TreeShape()


def test_full_genome_is_the_chromosome(rng) -> None:
    g = Genome(SHAPE)
    assert g.n_genes == SHAPE.n_genes == 222
    np.testing.assert_array_equal(g.gene_cardinality, SHAPE.gene_cardinality)
    genes = np.array([random_genes(SHAPE, rng) for _ in range(5)])
    np.testing.assert_array_equal(g.expand(genes), genes)
    # Same draws as fuzzy.random_genes, so runs without symmetry are unchanged.
    np.testing.assert_array_equal(
        g.random(np.random.default_rng(3)), random_genes(SHAPE, np.random.default_rng(3))
    )
    blocks = g.blocks()
    assert [b.stop - b.start for b in blocks] == [9, 9] + [49] * 4 + [2] * 4
    assert blocks[0].start == 0 and blocks[-1].stop == 222


@pytest.mark.parametrize(("symmetry", "size"), [("odd", 2 * 4 + 4 * 25 + 8), ("even", 214)])
def test_symmetric_genomes_round_trip(symmetry: str, size: int, rng) -> None:
    g = Genome(SHAPE, symmetry)
    assert g.n_genes == size
    red = np.array([g.random(rng) for _ in range(20)])
    full = g.expand(red)
    for row in full:
        decode(SHAPE, row)  # every expanded chromosome is a valid tree
    np.testing.assert_array_equal(g.reduce(full), red)
    np.testing.assert_array_equal(g.expand(g.reduce(full)), full)
    assert sum(b.stop - b.start for b in g.blocks()) == size


@pytest.mark.parametrize("symmetry", ["odd", "even"])
def test_symmetric_trees_give_the_mirror_state_the_same_q(symmetry: str, rng) -> None:
    g = Genome(SHAPE, symmetry)
    for _ in range(10):
        params = decode(SHAPE, g.expand(g.random(rng))[0])
        e = rng.uniform(-4, 4, size=(200, 2))
        edot = rng.uniform(-4, 4, size=(200, 2))
        bids, _, q = tree_outputs_numpy(SHAPE, params, e, edot)
        bids_m, _, q_m = tree_outputs_numpy(SHAPE, params, -e, -edot)
        np.testing.assert_allclose(bids_m, -bids if symmetry == "odd" else bids, atol=1e-12)
        np.testing.assert_allclose(q_m, q, rtol=1e-12)
    # A full random tree is not symmetric (the property above is not a tautology).
    params = decode(SHAPE, random_genes(SHAPE, rng))
    e, edot = rng.uniform(-2, 2, size=(50, 2)), rng.uniform(-2, 2, size=(50, 2))
    assert not np.allclose(
        tree_outputs_numpy(SHAPE, params, -e, -edot)[2],
        tree_outputs_numpy(SHAPE, params, e, edot)[2],
    )


def test_unknown_symmetry_is_refused() -> None:
    with pytest.raises(ValueError, match="unknown symmetry 'left'"):
        Genome(SHAPE, "left")
    with pytest.raises(ValueError, match="odd number of bid levels"):
        Genome(TreeShape(bid_levels=4), "odd")


def test_symmetric_tree_treats_mirror_cases_alike(system) -> None:
    """With an odd tree, (0,0)->(a,b) and (180,0)->(180-a,-b) are the same closed loop."""
    cases = training_cases()
    g = Genome(SHAPE, "odd")
    # A calm tree: every Q rule at one level, bounds around typical optimal weights.
    red = g.reduce(np.array([[1] * 18 + [3] * 196 + [28, 32, 31, 35, 24, 28, 12, 16]]))
    vec = decode(SHAPE, g.expand(red)[0]).to_vector()
    eng = ClosedLoop.gflqr(system, SHAPE).engine()
    x0, xs = case_arrays(cases)
    res = eng.run(x0, xs, np.tile(vec, (len(cases), 1)), np.ones(eng.nplant))
    index = {c.label: c.index for c in cases}
    pairs = 0
    for c in cases[:44]:
        a, b = np.degrees(c.target).round().astype(int)
        m = index[f"(180,0)->({180 - a},{-b})"]
        if res.success[c.index] and res.success[m]:
            assert res.cost[c.index] == pytest.approx(res.cost[m], rel=1e-9), c.label
            pairs += 1
    assert pairs >= 30


def test_train_with_symmetry_gives_a_symmetric_controller(tmp_path: Path, capsys) -> None:
    run = tmp_path / "odd"
    small = ["--cases", "3", "--pop-size", "4", "--islands", "2", "--baseline-generations", "3"]
    args = ["train", *small, "--generations", "2", "--seed", "1", "--symmetry", "odd"]
    assert main([*args, "--out", str(run)]) == 0
    genes = np.array(json.loads((run / "best_controller.json").read_text())["chromosome"])
    g = Genome(SHAPE, "odd")
    np.testing.assert_array_equal(g.expand(g.reduce(genes))[0], genes)
    capsys.readouterr()
    assert main(["train", "--resume", str(run), "--symmetry", "even"]) != 0
    assert "its symmetry is 'odd'" in capsys.readouterr().err
