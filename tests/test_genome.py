"""The chromosome (codec round trips, refusals) and the mirror-symmetric search spaces on it."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from helpers import fixed_genes

from gflqr_cas import genome
from gflqr_cas.cli import main
from gflqr_cas.fuzzy import TreeParams, TreeShape, tree_outputs_numpy
from gflqr_cas.genome import (
    Genome,
    decode,
    decode_vectors,
    encode,
    gene_cardinality,
    n_genes,
    random_genes,
)
from gflqr_cas.loop import ClosedLoop
from gflqr_cas.scenarios import case_arrays, training_cases

SHAPE = TreeShape()


def test_public_api_listed() -> None:
    for name in genome.__all__:
        assert hasattr(genome, name), name


# ---------------------------------------------------------------------------
# Codec
# ---------------------------------------------------------------------------


def test_encode_decode_round_trip() -> None:
    rng = np.random.default_rng(11)
    for sh in (SHAPE, TreeShape(bid_mfs=5, q_mfs=3), TreeShape(bid_levels=21, bound_grid=801)):
        for _ in range(50):
            g = random_genes(sh, rng)
            p = decode(sh, g)
            g2 = encode(sh, p)
            assert g2.dtype == np.int64
            assert decode(sh, g2) == p
            # encode writes each bound pair as (lo, hi), otherwise genes are kept.
            b = sh.param_slices["bounds"]
            np.testing.assert_array_equal(g2[: b.start], g[: b.start])
            np.testing.assert_array_equal(
                g2[b].reshape(-1, 2), np.sort(g[b].reshape(-1, 2), axis=1)
            )
            # Flat vector round trip.
            assert TreeParams.from_vector(sh, p.to_vector()) == p
            assert hash(TreeParams.from_vector(sh, p.to_vector())) == hash(p)
    # Integral floats and lists are accepted.
    g = fixed_genes(SHAPE)
    assert decode(SHAPE, g.astype(float)) == decode(SHAPE, list(g))


def test_decode_orders_bounds_and_is_always_valid() -> None:
    sh = SHAPE
    card = gene_cardinality(sh)
    for g in (np.zeros(n_genes(sh), dtype=int), card - 1, fixed_genes(sh)):
        p = decode(sh, g)
        p.validate(sh)
        assert np.all(p.log10_bounds[:, 0] <= p.log10_bounds[:, 1])
    g = np.zeros(n_genes(sh), dtype=int)
    g[-8:] = [80, 0, 5, 5, 0, 80, 60, 20]
    np.testing.assert_allclose(
        decode(sh, g).log10_bounds,
        np.array([[-2.0, 6.0], [-1.5, -1.5], [-2.0, 6.0], [0.0, 4.0]]),
        atol=1e-12,
    )


@pytest.mark.parametrize(
    ("index", "value", "match"),
    [
        (
            0,
            -1,
            r"gene 0 \(bid1 consequent, rule 0\) = -1 is out of range; allowed integers 0\.\.2",
        ),
        (
            17,
            3,
            r"gene 17 \(bid2 consequent, rule 8\) = 3 is out of range; allowed integers 0\.\.2",
        ),
        (18, 7, r"gene 18 \(q1 consequent, rule 0\) = 7 is out of range; allowed integers 0\.\.6"),
        (221, 81, r"gene 221 \(q4 log10 bound b\) = 81 is out of range; allowed integers 0\.\.80"),
        (100, 2.5, r"gene 100 .* = 2\.5 is not an integer; allowed integers 0\.\.6"),
        (214, float("nan"), r"gene 214 \(q1 log10 bound a\) = nan is not an integer"),
        (5, float("inf"), r"gene 5 .* is not an integer"),
    ],
)
def test_bad_genes_refused(index: int, value: float, match: str) -> None:
    g = fixed_genes(SHAPE).astype(float)
    g[index] = value
    with pytest.raises(ValueError, match=match):
        decode(SHAPE, g)


def test_bad_chromosome_shape_refused() -> None:
    g = fixed_genes(SHAPE)
    with pytest.raises(ValueError, match=r"expected 222 genes.*got 221"):
        decode(SHAPE, g[:-1])
    with pytest.raises(ValueError, match=r"expected 222 genes.*got 223"):
        decode(SHAPE, np.append(g, 0))
    with pytest.raises(ValueError, match="1-D"):
        decode(SHAPE, g.reshape(2, -1))
    with pytest.raises(ValueError, match="integers"):
        decode(SHAPE, ["a"] * 222)
    with pytest.raises(ValueError, match="integers"):
        decode(SHAPE, np.ones(222, dtype=bool))


@pytest.mark.parametrize(
    "shape",
    [
        SHAPE,
        TreeShape(bid_mfs=5, q_mfs=3),
        TreeShape(bid_levels=21, bound_grid=801),
        TreeShape(n_joints=3),
    ],
    ids=["paper", "5x3 mfs", "fine grids", "3 joints"],
)
def test_batch_decode_is_the_per_row_decode_bit_for_bit(shape: TreeShape) -> None:
    # The Evaluator decodes batches; each row must be exactly the vector decode gives,
    # or the vectorised path would change every training score.
    rng = np.random.default_rng(5)
    g = np.array([random_genes(shape, rng) for _ in range(40)])
    # Reversed bound pairs too (decode sorts them), and a float-typed batch.
    sl = shape.param_slices["bounds"]
    g[0, sl] = np.arange(sl.stop - sl.start)[::-1] % shape.bound_grid
    ref = np.array([decode(shape, row).to_vector() for row in g])
    for batch in (g, g.astype(float)):
        got = decode_vectors(shape, batch)
        assert got.dtype == np.float64 and got.shape == ref.shape
        assert got.tobytes() == ref.tobytes()
    assert decode_vectors(shape, g[:0]).shape == (0, n_genes(shape))


def test_batch_decode_names_the_bad_row_and_gene() -> None:
    g = np.tile(fixed_genes(SHAPE), (4, 1)).astype(float)
    g[2, 18] = 7
    with pytest.raises(
        ValueError, match=r"chromosome 2: gene 18 \(q1 consequent, rule 0\) = 7 is out of range"
    ):
        decode_vectors(SHAPE, g)
    g[1, 5] = 0.5
    with pytest.raises(ValueError, match=r"chromosome 1: gene 5 .* = 0\.5 is not an integer"):
        decode_vectors(SHAPE, g)
    with pytest.raises(ValueError, match=r"2-D array"):
        decode_vectors(SHAPE, fixed_genes(SHAPE))
    with pytest.raises(ValueError, match=r"expected 222 genes.*got 221"):
        decode_vectors(SHAPE, g[:, :-1])


def test_encode_refuses_off_grid_and_bad_params() -> None:
    sh = SHAPE
    p = decode(sh, fixed_genes(sh))
    bid = p.bid_consequents.copy()
    bid[1, 4] = 0.5
    with pytest.raises(ValueError, match=r"bid_consequents\[1, 4\] = 0\.5 is not on the 3-level"):
        encode(sh, TreeParams(bid, p.q_consequents, p.log10_bounds))
    q = p.q_consequents.copy()
    q[3, 48] = 0.25
    with pytest.raises(ValueError, match=r"q_consequents\[3, 48\] = 0\.25 is not on the 7-level"):
        encode(sh, TreeParams(p.bid_consequents, q, p.log10_bounds))
    b = p.log10_bounds.copy()
    b[2] = [1.05, 2.0]
    with pytest.raises(ValueError, match=r"log10_bounds\[2, 0\] = 1\.05 is not on the 81-point"):
        encode(sh, TreeParams(p.bid_consequents, p.q_consequents, b))
    b[2] = [3.0, 2.0]
    with pytest.raises(ValueError, match=r"log10_bounds\[2\] = \[3\.0, 2\.0\] has lo > hi"):
        encode(sh, TreeParams(p.bid_consequents, p.q_consequents, b))
    b[2] = [-3.0, 2.0]
    with pytest.raises(
        ValueError, match=r"log10_bounds\[2, 0\] = -3\.0 is outside \[-2\.0, 6\.0\]"
    ):
        TreeParams(p.bid_consequents, p.q_consequents, b).validate(sh)
    q[3, 48] = 1.5
    with pytest.raises(ValueError, match=r"q_consequents\[3, 48\] = 1\.5 is outside"):
        TreeParams(p.bid_consequents, q, p.log10_bounds).validate(sh)
    with pytest.raises(ValueError, match="bid_consequents must have shape"):
        encode(TreeShape(bid_mfs=5), p)
    with pytest.raises(ValueError, match="expected a flat vector of 222"):
        TreeParams.from_vector(sh, np.zeros(221))
    with pytest.raises(ValueError, match=r"bid_consequents\[0, 2\] = nan is not finite"):
        TreeParams(np.array([[0, 0, np.nan]]), p.q_consequents, p.log10_bounds)


def test_random_genes_reproducible_and_in_range() -> None:
    sh = SHAPE
    a = random_genes(sh, np.random.default_rng(9))
    b = random_genes(sh, 9)
    np.testing.assert_array_equal(a, b)
    many = np.stack([random_genes(sh, s) for s in range(200)])
    assert np.all(many >= 0) and np.all(many < gene_cardinality(sh))
    assert np.all(many.max(axis=0) == gene_cardinality(sh) - 1)  # every top value reached


# ---------------------------------------------------------------------------
# Symmetric search spaces
# ---------------------------------------------------------------------------


def test_full_genome_is_the_chromosome(rng) -> None:
    g = Genome(SHAPE)
    assert g.n_genes == n_genes(SHAPE) == 222
    np.testing.assert_array_equal(g.gene_cardinality, gene_cardinality(SHAPE))
    genes = np.array([random_genes(SHAPE, rng) for _ in range(5)])
    np.testing.assert_array_equal(g.expand(genes), genes)
    # Same draws as genome.random_genes, so runs without symmetry are unchanged.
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
    args += ["--cma-evaluations", "0"]
    assert main([*args, "--out", str(run)]) == 0
    genes = np.array(json.loads((run / "best_controller.json").read_text())["chromosome"])
    g = Genome(SHAPE, "odd")
    np.testing.assert_array_equal(g.expand(g.reduce(genes))[0], genes)
    capsys.readouterr()
    assert main(["train", "--resume", str(run), "--symmetry", "even"]) != 0
    assert "symmetry 'odd' (asked: 'even')" in capsys.readouterr().err
