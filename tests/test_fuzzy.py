"""Tests of the Genetic Fuzzy Tree (gflqr_cas.fuzzy).

Golden files live in tests/data/. To regenerate them after an intended change
of the text format, run::

    GFLQR_UPDATE_GOLDEN=1 pytest tests/test_fuzzy.py -k golden

and review the diff before committing.
"""

from __future__ import annotations

import math
import os
import shutil
import subprocess
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np
import pytest

from gflqr_cas import fuzzy
from gflqr_cas.fuzzy import (
    TreeParams,
    TreeShape,
    firing_strengths,
    format_tree,
    membership,
    membership_numpy,
    mf_centres,
    mf_labels,
    strongest_rules,
    tree_function,
    tree_outputs,
    tree_outputs_numpy,
    tsk2,
    tsk2_numpy,
)
from gflqr_cas.genome import bound_values, decode, gene_cardinality, n_genes, random_genes

DATA = Path(__file__).parent / "data"
UPDATE_GOLDEN = os.environ.get("GFLQR_UPDATE_GOLDEN", "") not in ("", "0")

DEFAULT = TreeShape()


def _membership_fn(n: int, sym: Any = ca.SX) -> ca.Function:
    x = sym.sym("x")
    return ca.Function("mu", [x], [membership(x, n)])


def _fixed_genes(shape: TreeShape) -> np.ndarray:
    """A varied, deterministic chromosome independent of numpy's RNG streams.

    A classic C-library LCG, so golden files cannot change with a numpy upgrade.
    """
    x = 12345
    genes = []
    for card in gene_cardinality(shape):
        x = (1103515245 * x + 12345) % 2**31
        genes.append((x >> 16) % int(card))
    return np.array(genes, dtype=np.int64)


# ---------------------------------------------------------------------------
# Membership functions
# ---------------------------------------------------------------------------


@pytest.mark.parametrize("n", [2, 3, 4, 5, 7, 9])
def test_membership_partition_of_unity_and_clipping(n: int) -> None:
    f = _membership_fn(n).map(1)
    x = np.concatenate([np.linspace(-1.0, 1.0, 2001), mf_centres(n)])
    mu_ca = np.array(_membership_fn(n).map(x.size)(x[None, :])).T  # (len(x), n)
    mu_np = membership_numpy(x, n)
    for mu in (mu_ca, mu_np):
        assert mu.shape == (x.size, n)
        assert np.all(mu >= 0.0) and np.all(mu <= 1.0)
        np.testing.assert_allclose(mu.sum(axis=1), 1.0, rtol=0, atol=1e-15)
        # At most two neighbouring functions are active.
        assert np.all((mu > 0).sum(axis=1) <= 2)
    # The CasADi form is exactly a partition of unity in floating point.
    assert np.all(mu_ca.sum(axis=1) == 1.0)
    np.testing.assert_allclose(mu_ca, mu_np, rtol=0, atol=1e-15)
    # Peak 1 at the own centre, 0.5 where neighbours cross.
    c = mf_centres(n)
    np.testing.assert_allclose(membership_numpy(c, n), np.eye(n), atol=1e-15)
    mid = 0.5 * (c[:-1] + c[1:])
    mu_mid = membership_numpy(mid, n)
    for k in range(n - 1):
        np.testing.assert_allclose(mu_mid[k, [k, k + 1]], [0.5, 0.5], atol=1e-15)
    # Clipping: outside [-1, 1] the memberships are those at the boundary
    # (the outer functions are shoulders).
    for xo, edge in (
        (-3.0, 0),
        (-1.0 - 1e-9, 0),
        (1.0 + 1e-9, n - 1),
        (7.5, n - 1),
        (1e300, n - 1),
    ):
        want = np.eye(n)[edge]
        np.testing.assert_array_equal(np.array(f(xo)).ravel(), want)
        np.testing.assert_array_equal(membership_numpy(xo, n), want)


def test_membership_sx_mx_dm_float_agree() -> None:
    n = 7
    x = np.linspace(-1.3, 1.3, 57)
    ref = membership_numpy(x, n)
    for sym in (ca.SX, ca.MX):
        got = np.array(_membership_fn(n, sym).map(x.size)(x[None, :])).T
        np.testing.assert_allclose(got, ref, rtol=0, atol=1e-15)
    got_dm = np.array(membership(ca.DM(0.2), n)).ravel()
    got_float = np.array(membership(0.2, n)).ravel()
    np.testing.assert_allclose(got_dm, membership_numpy(0.2, n), atol=1e-15)
    np.testing.assert_array_equal(got_dm, got_float)


def test_membership_rejects_bad_input() -> None:
    with pytest.raises(ValueError, match="n must be >= 2"):
        membership(0.0, 1)
    with pytest.raises(ValueError, match="scalar"):
        membership(ca.SX.sym("x", 2), 3)


def test_labels() -> None:
    assert mf_labels(3) == ["negative", "zero", "positive"]
    assert mf_labels(5) == [
        "negative large",
        "negative small",
        "zero",
        "positive small",
        "positive large",
    ]
    assert mf_labels(5, short=True) == ["NL", "NS", "ZE", "PS", "PL"]
    assert mf_labels(7) == [
        "negative large",
        "negative medium",
        "negative small",
        "zero",
        "positive small",
        "positive medium",
        "positive large",
    ]
    assert mf_labels(4) == ["mf0", "mf1", "mf2", "mf3"]
    assert mf_labels(2, short=True) == ["mf0", "mf1"]


# ---------------------------------------------------------------------------
# TSK systems
# ---------------------------------------------------------------------------


@pytest.mark.parametrize("n", [2, 3, 7])
def test_tsk2_constant_consequents(n: int) -> None:
    rng = np.random.default_rng(0)
    a, b = ca.SX.sym("a"), ca.SX.sym("b")
    for c in (-1.0, 0.0, 0.37, 1.0):
        f = ca.Function("t", [a, b], [tsk2(a, b, n, [c] * (n * n))]).map(500)
        x = rng.uniform(-1.5, 1.5, size=(2, 500))
        out = np.array(f(x[0:1], x[1:2])).ravel()
        np.testing.assert_allclose(out, c, rtol=0, atol=1e-15)


@pytest.mark.parametrize("n", [2, 3, 5, 7])
def test_tsk2_numpy_equals_casadi_tsk2(n: int, rng: np.random.Generator) -> None:
    # Inputs beyond [-1, 1] exercise the clipping; the two evaluate the same sum in a
    # different order (matrix form vs rule by rule), so they agree to a few ulp of an
    # output in [-1, 1] (1e-14), not bit for bit.
    m = 400
    x = rng.uniform(-1.5, 1.5, size=(2, m))
    c = rng.uniform(-1.0, 1.0, size=(m, n * n))
    a, b = ca.SX.sym("a"), ca.SX.sym("b")
    cs = ca.SX.sym("c", n * n)
    f = ca.Function("t", [a, b, cs], [tsk2(a, b, n, cs)]).map(m)
    want = np.array(f(x[0:1], x[1:2], c.T)).ravel()
    got = tsk2_numpy(x[0], x[1], n, c)  # one rule base per sample
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-14)
    # One shared rule base broadcasts over a grid of inputs.
    xx, yy = np.meshgrid(x[0, :20], x[1, :20])
    got = tsk2_numpy(xx, yy, n, c[0])
    g = ca.Function("t", [a, b], [tsk2(a, b, n, c[0])]).map(400)
    want = np.array(g(xx.reshape(1, -1), yy.reshape(1, -1))).reshape(xx.shape)
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-14)
    with pytest.raises(ValueError, match=f"needs {n * n} consequents"):
        tsk2_numpy(0.0, 0.0, n, np.zeros(n * n + 1))


def test_tree_constant_consequents() -> None:
    rng = np.random.default_rng(1)
    sh = DEFAULT
    for cb, cq in ((-1.0, 0.0), (0.0, 1.0), (1.0, 0.5)):
        params = TreeParams(
            bid_consequents=np.full((sh.n_joints, sh.bid_rules), cb),
            q_consequents=np.full((sh.n_q, sh.q_rules), cq),
            log10_bounds=np.tile([-1.0, 3.0], (sh.n_q, 1)),
        )
        e = rng.uniform(-5, 5, size=(300, 2))
        ed = rng.uniform(-5, 5, size=(300, 2))
        bids, s, q = tree_outputs_numpy(sh, params, e, ed)
        np.testing.assert_allclose(bids, cb, atol=1e-15)
        np.testing.assert_allclose(s, cq, atol=1e-15)
        np.testing.assert_allclose(q, 10.0 ** (-1.0 + 4.0 * cq), rtol=1e-14)
        f = tree_function(sh).map(300)
        out = f(e.T, ed.T, np.tile(params.to_vector()[:, None], (1, 300)))
        np.testing.assert_allclose(np.array(out[0]), cb, atol=1e-15)
        np.testing.assert_allclose(np.array(out[1]), cq, atol=1e-15)


def _hand_genes(shape: TreeShape) -> np.ndarray:
    """Chromosome for the hand computation in test_hand_computed_outputs."""
    g = np.zeros(n_genes(shape), dtype=np.int64)
    nb, nq = shape.bid_rules, shape.q_rules
    # Bid levels are [-1, 0, 1] -> gene = value + 1. Rules that do not fire at
    # the chosen state are set to +1 so that a wrong rule index would show.
    bid1 = np.full(nb, 2)
    bid1[[3, 4, 6, 7]] = [0, 1, 2, 2]  # c3=-1, c4=0, c6=1, c7=1
    bid2 = np.full(nb, 2)
    bid2[[1, 4]] = [0, 1]  # c1=-1, c4=0
    g[0:nb] = bid1
    g[nb : 2 * nb] = bid2
    o = 2 * nb
    # Q levels are k/6 -> gene = 6 * value.
    q1 = np.full(nq, 4)
    q1[[29, 30, 36, 37]] = [6, 3, 0, 2]  # c29=1, c30=1/2, c36=0, c37=1/3
    g[o : o + nq] = q1
    g[o + nq : o + 2 * nq] = 6  # q2: all consequents 1
    g[o + 2 * nq : o + 3 * nq] = 0  # q3: all consequents 0
    g[o + 3 * nq : o + 4 * nq] = np.arange(nq) % 7  # q4: c_r = (r mod 7)/6
    # Bound grid: log10 = -2 + 0.1*gene.
    g[o + 4 * nq :] = [50, 10, 0, 80, 30, 30, 20, 60]  # q1 pair given as (hi, lo)
    return g


def test_hand_computed_outputs() -> None:
    """Every number below is worked out by hand (exact binary fractions).

    Scales E = 2, V = 4 make the normalised inputs exact.

    Layer 1, joint 1: e1 = 1 -> 0.5, ė1 = -1 -> -0.25. With 3 triangles at
    (-1, 0, 1): mu(e1) = (0, 0.5, 0.5), mu(ė1) = (0.25, 0.75, 0). Firing rules
    (r = 3i + j): w3 = 0.5*0.25 = 0.125, w4 = 0.5*0.75 = 0.375, w6 = 0.125,
    w7 = 0.375 (sum 1). bid1 = 0.125*(-1) + 0.375*0 + 0.125*1 + 0.375*1 = 0.375.

    Joint 2: e2 = -1 -> -0.5, ė2 = 0. mu(e2) = (0.5, 0.5, 0), mu(ė2) = (0, 1, 0).
    w1 = 0.5, w4 = 0.5. bid2 = 0.5*(-1) + 0.5*0 = -0.5.

    Layer 2, 7 triangles spaced 1/3, u = 3(x + 1) puts centre k at u = k.
    bid1 = 0.375: u = 4.125 -> mu4 = 0.875, mu5 = 0.125.
    bid2 = -0.5:  u = 1.5   -> mu1 = 0.5,   mu2 = 0.5.
    Rules (r = 7i + j): w29 = 0.4375, w30 = 0.4375, w36 = 0.0625, w37 = 0.0625.

    s1 = 0.4375*1 + 0.4375*(1/2) + 0.0625*0 + 0.0625*(1/3) = 65/96;
         bound genes (50, 10) -> sorted [-1, 3]; q1 = 10^(-1 + 4*65/96) = 10^(41/24).
    s2 = 1 (all consequents 1); bounds [-2, 6] -> q2 = 10^6.
    s3 = 0 (all consequents 0); bounds [1, 1] -> q3 = 10.
    s4 = (0.4375 + 0.0625)*(1/6) + (0.4375 + 0.0625)*(2/6) = 1/4 (c_r = (r mod 7)/6,
         j = 1 for rules 29, 36 and j = 2 for 30, 37); bounds [0, 4] -> q4 = 10^1.
    """
    sh = TreeShape(error_scale=2.0, rate_scale=4.0)
    params = decode(sh, _hand_genes(sh))
    np.testing.assert_array_equal(params.log10_bounds[0], [-1.0, 3.0])
    e = np.array([1.0, -1.0])
    ed = np.array([-1.0, 0.0])
    want_bids = np.array([0.375, -0.5])
    want_s = np.array([65 / 96, 1.0, 0.0, 0.25])
    want_q = np.array([10 ** (41 / 24), 1e6, 10.0, 10.0])

    bids, s, q = tree_outputs_numpy(sh, params, e, ed)
    np.testing.assert_allclose(bids, want_bids, rtol=0, atol=1e-15)
    np.testing.assert_allclose(s, want_s, rtol=0, atol=1e-15)
    np.testing.assert_allclose(q, want_q, rtol=1e-14)

    out = tree_function(sh)(e, ed, params.to_vector())
    np.testing.assert_allclose(np.array(out[0]).ravel(), want_bids, rtol=0, atol=1e-15)
    np.testing.assert_allclose(np.array(out[1]).ravel(), want_s, rtol=0, atol=1e-15)
    np.testing.assert_allclose(np.array(out[2]).ravel(), want_q, rtol=1e-14)

    w = firing_strengths(sh, params, e, ed)
    want_w1 = np.zeros(9)
    want_w1[[3, 4, 6, 7]] = [0.125, 0.375, 0.125, 0.375]
    np.testing.assert_allclose(w["bid1"], want_w1, atol=1e-15)
    want_wq = np.zeros(49)
    want_wq[[29, 30, 36, 37]] = [0.4375, 0.4375, 0.0625, 0.0625]
    for j in range(1, 5):
        np.testing.assert_allclose(w[f"q{j}"], want_wq, atol=1e-15)

    top = strongest_rules(sh, params, e, ed, k=3)
    assert [r.rule for r in top["bid1"]] == [4, 7, 3]  # ties -> lower index first
    assert [r.rule for r in top["bid2"]] == [1, 4]  # only two rules fire
    assert [r.rule for r in top["q1"]] == [29, 30, 36]
    assert top["bid1"][0].text == "IF e1 is zero AND ė1 is zero THEN bid1 = 0"
    assert top["bid1"][1].text == "IF e1 is positive AND ė1 is zero THEN bid1 = 1"
    assert top["q1"][0].text == (
        "IF bid1 is positive small AND bid2 is negative medium THEN s1 = 1"
    )
    assert top["q1"][0].strength == pytest.approx(0.4375, abs=1e-15)


def test_default_scales_are_pi() -> None:
    """Same state as the hand computation, expressed with E = V = π."""
    sh = DEFAULT
    assert sh.error_scale == math.pi and sh.rate_scale == math.pi
    params = decode(sh, _hand_genes(sh))
    e = np.array([0.5, -0.5]) * math.pi
    ed = np.array([-0.25, 0.0]) * math.pi
    bids, s, _ = tree_outputs_numpy(sh, params, e, ed)
    np.testing.assert_allclose(bids, [0.375, -0.5], atol=1e-14)
    np.testing.assert_allclose(s, [65 / 96, 1.0, 0.0, 0.25], atol=1e-14)


# ---------------------------------------------------------------------------
# CasADi vs numpy vs generated C
# ---------------------------------------------------------------------------


def _random_cases(shape: TreeShape, n: int, seed: int) -> tuple[np.ndarray, ...]:
    rng = np.random.default_rng(seed)
    genes = np.stack([random_genes(shape, rng) for _ in range(n)])
    pvecs = np.stack([decode(shape, g).to_vector() for g in genes])
    # 1.5x the scales so that about a third of the inputs are clipped.
    e = rng.uniform(-1.5, 1.5, size=(n, shape.n_joints)) * shape.error_scale
    ed = rng.uniform(-1.5, 1.5, size=(n, shape.n_joints)) * shape.rate_scale
    # Every 5th case sits exactly on membership centres / kinks.
    c = mf_centres(shape.bid_mfs)
    kink = slice(0, n, 5)
    m = len(range(n)[kink])
    e[kink] = rng.choice(c, size=(m, shape.n_joints)) * shape.error_scale
    ed[kink] = rng.choice(c, size=(m, shape.n_joints)) * shape.rate_scale
    return genes, pvecs, e, ed


def _compare(
    label: str, got: tuple[np.ndarray, ...], ref: tuple[np.ndarray, ...], tol: float = 1e-12
) -> dict[str, float]:
    bids, s, q = got
    rbids, rs, rq = ref
    err = {
        "bids_abs": float(np.max(np.abs(bids - rbids))),
        "s_abs": float(np.max(np.abs(s - rs))),
        # q spans 1e-2 .. 1e6, so compare it relatively.
        "q_rel": float(np.max(np.abs(q - rq) / np.abs(rq))),
    }
    print(f"{label}: " + ", ".join(f"{k}={v:.3g}" for k, v in err.items()))
    for k, v in err.items():
        assert v <= tol, f"{label}: {k} = {v}"
    return err


def _eval_mapped(f: ca.Function, e: np.ndarray, ed: np.ndarray, p: np.ndarray) -> tuple:
    out = f.map(e.shape[0])(e.T, ed.T, p.T)
    return tuple(np.array(o).T for o in out)


def _compile(f: ca.Function, tmp_path: Path) -> Path:
    cg = ca.CodeGenerator("gft.c", {"with_header": True})
    cg.add(f)
    cg.generate(str(tmp_path) + os.sep)
    so = tmp_path / "gft.so"
    cmd = ["gcc", "-std=c99", "-O2", "-Wall", "-Werror", "-shared", "-fPIC"]
    res = subprocess.run(
        [*cmd, "-o", str(so), str(tmp_path / "gft.c"), "-lm"], capture_output=True, text=True
    )
    assert res.returncode == 0, res.stderr
    return so


@pytest.mark.skipif(shutil.which("gcc") is None, reason="gcc not available")
def test_casadi_numpy_c_agree(tmp_path: Path) -> None:
    sh = DEFAULT
    n = 10_000
    _, pvecs, e, ed = _random_cases(sh, n, seed=2024)
    ref = tree_outputs_numpy(sh, pvecs, e, ed)
    f = tree_function(sh)
    got_sx = _eval_mapped(f, e, ed, pvecs)
    _compare("casadi SX vs numpy", got_sx, ref)

    ext = ca.external("gft", str(_compile(f, tmp_path)))
    got_c = _eval_mapped(ext, e, ed, pvecs)
    _compare("generated C vs numpy", got_c, ref)
    _compare("generated C vs casadi SX", got_c, got_sx)

    # Sanity of the outputs themselves.
    bids, s, q = ref
    assert np.all(np.abs(bids) <= 1.0 + 1e-15)
    assert np.all((s >= -1e-15) & (s <= 1.0 + 1e-15))
    lo = pvecs[:, sh.param_slices["bounds"]][:, 0::2]
    hi = pvecs[:, sh.param_slices["bounds"]][:, 1::2]
    logq = np.log10(q)
    assert np.all(logq >= lo - 1e-12) and np.all(logq <= hi + 1e-12)


def test_mx_and_other_shape_agree() -> None:
    """tree_outputs also works on MX, and for a non-default shape."""
    for sh in (DEFAULT, TreeShape(bid_mfs=5, q_mfs=3, bid_levels=4, q_levels=11)):
        _, pvecs, e, ed = _random_cases(sh, 500, seed=7)
        ref = tree_outputs_numpy(sh, pvecs, e, ed)
        _compare(
            f"SX vs numpy {sh.bid_mfs}/{sh.q_mfs}",
            _eval_mapped(tree_function(sh), e, ed, pvecs),
            ref,
        )
        es, eds, ps = ca.MX.sym("e", 2), ca.MX.sym("edot", 2), ca.MX.sym("p", sh.n_params)
        fmx = ca.Function("gft_mx", [es, eds, ps], list(tree_outputs(sh, es, eds, ps)))
        _compare(f"MX vs numpy {sh.bid_mfs}/{sh.q_mfs}", _eval_mapped(fmx, e, ed, pvecs), ref)


def test_tree_function_is_branch_free() -> None:
    f = tree_function(DEFAULT)
    assert f.name() == "gft"
    assert f.name_in() == ["e", "edot", "p"]
    assert f.name_out() == ["bids", "s", "q"]
    assert [f.size1_in(i) for i in range(3)] == [2, 2, 222]
    assert [f.size1_out(i) for i in range(3)] == [2, 4, 4]
    ops = {f.instruction_id(k) for k in range(f.n_instructions())}
    assert ca.OP_IF_ELSE_ZERO not in ops
    assert ca.OP_DIV not in ops  # the weighted-average denominator is 1
    assert ca.OP_POW not in ops and ca.OP_CONSTPOW not in ops


def test_batched_numpy_broadcasts() -> None:
    sh = DEFAULT
    params = decode(sh, _fixed_genes(sh))
    rng = np.random.default_rng(3)
    e = rng.normal(size=(4, 5, 2))
    ed = rng.normal(size=(4, 5, 2))
    bids, s, q = tree_outputs_numpy(sh, params, e, ed)
    assert bids.shape == (4, 5, 2) and s.shape == (4, 5, 4) and q.shape == (4, 5, 4)
    b11, _, q11 = tree_outputs_numpy(sh, params.to_vector(), e[1, 1], ed[1, 1])
    np.testing.assert_array_equal(bids[1, 1], b11)
    # 10**x of a batch and of a scalar may differ by an ulp (SIMD vs scalar pow).
    np.testing.assert_allclose(q[1, 1], q11, rtol=1e-15)
    w = firing_strengths(sh, params, e, ed)
    for name, wk in w.items():
        np.testing.assert_allclose(wk.sum(axis=-1), 1.0, atol=1e-15, err_msg=name)


# ---------------------------------------------------------------------------
# Shapes, chromosome, parameters
# ---------------------------------------------------------------------------


def test_default_sizes() -> None:
    sh = DEFAULT
    assert n_genes(sh) == 222 == 18 + 196 + 8
    assert sh.n_params == 222
    assert (sh.n_bid_params, sh.n_q_params, sh.n_bound_params) == (18, 196, 8)
    card = gene_cardinality(sh)
    assert card.dtype == np.int64 and card.shape == (222,)
    assert np.all(card[:18] == 3) and np.all(card[18:214] == 7) and np.all(card[214:] == 81)
    np.testing.assert_allclose(bound_values(sh)[[0, 1, 40, 80]], [-2.0, -1.9, 2.0, 6.0])
    names = sh.param_names()
    assert len(names) == 222 and len(set(names)) == 222
    assert names[0] == "bid1_c0" and names[9] == "bid2_c0" and names[18] == "q1_c0"
    assert names[214:216] == ["q1_log10_lo", "q1_log10_hi"] and names[-1] == "q4_log10_hi"


@pytest.mark.parametrize(
    ("kwargs", "n_bid", "n_q", "cards"),
    [
        ({"bid_mfs": 5, "q_mfs": 3}, 2 * 25, 4 * 9, (5, 3, 81)),
        ({"bid_mfs": 2, "q_mfs": 4, "bid_levels": 11, "q_levels": 2}, 2 * 4, 4 * 16, (11, 2, 81)),
        ({"bound_grid": 9, "log10_min": 0.0, "log10_max": 4.0}, 18, 196, (3, 7, 9)),
    ],
)
def test_other_shape_sizes(kwargs: dict, n_bid: int, n_q: int, cards: tuple) -> None:
    sh = TreeShape(**kwargs)
    assert sh.n_bid_params == n_bid and sh.n_q_params == n_q
    assert n_genes(sh) == sh.n_params == n_bid + n_q + 8
    card = gene_cardinality(sh)
    assert card.shape == (n_genes(sh),)
    assert set(card[:n_bid]) == {cards[0]}
    assert set(card[n_bid : n_bid + n_q]) == {cards[1]}
    assert set(card[n_bid + n_q :]) == {cards[2]}
    g = random_genes(sh, 5)
    assert np.all((g >= 0) & (g < card))
    p = decode(sh, g)
    assert p.bid_consequents.shape == (2, sh.bid_rules)
    assert p.q_consequents.shape == (4, sh.q_rules)
    assert len(format_tree(sh, p).splitlines()) > sh.n_params


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"bid_mfs": 1}, "bid_mfs"),
        ({"q_mfs": 0}, "q_mfs"),
        ({"q_mfs": 3.0}, "q_mfs"),
        ({"bid_levels": 1}, "bid_levels"),
        ({"q_levels": 1}, "q_levels"),
        ({"n_joints": 1}, "n_joints"),
        ({"error_scale": 0.0}, "error_scale"),
        ({"rate_scale": -1.0}, "rate_scale"),
        ({"rate_scale": float("inf")}, "rate_scale"),
        ({"log10_min": 6.0, "log10_max": 6.0}, "log10_min"),
        ({"log10_max": float("nan")}, "log10_max"),
        ({"bound_grid": 1}, "bound_grid"),
        ({"bound_grid": True}, "bound_grid"),
    ],
)
def test_shape_validation(kwargs: dict, field: str) -> None:
    with pytest.raises(ValueError, match=field):
        TreeShape(**kwargs)


def test_params_are_immutable_copies() -> None:
    sh = DEFAULT
    src = decode(sh, _fixed_genes(sh)).to_vector()
    p = TreeParams.from_vector(sh, src)
    src[0] = 0.123  # the caller's buffer does not alias the tree
    assert p.bid_consequents[0, 0] != 0.123
    with pytest.raises(ValueError):
        p.bid_consequents[0, 0] = 1.0
    v = p.to_vector()
    sl = sh.param_slices
    np.testing.assert_array_equal(v[sl["bid"]], p.bid_consequents.ravel())
    np.testing.assert_array_equal(v[sl["q"]], p.q_consequents.ravel())
    np.testing.assert_array_equal(v[sl["bounds"]], p.log10_bounds.ravel())


# ---------------------------------------------------------------------------
# Explainability
# ---------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("name", "shape"),
    [("default", DEFAULT), ("bid5_q4", TreeShape(bid_mfs=5, q_mfs=4, q_levels=5))],
)
def test_format_tree_golden(name: str, shape: TreeShape) -> None:
    text = format_tree(shape, decode(shape, _fixed_genes(shape)))
    path = DATA / f"format_tree_{name}.txt"
    if UPDATE_GOLDEN:
        DATA.mkdir(exist_ok=True)
        path.write_text(text, encoding="utf-8")
    assert path.exists(), f"{path} missing: run with GFLQR_UPDATE_GOLDEN=1"
    assert text == path.read_text(encoding="utf-8")


def test_format_tree_content() -> None:
    sh = TreeShape(error_scale=2.0, rate_scale=4.0)
    text = format_tree(sh, decode(sh, _hand_genes(sh)))
    assert "r3: IF e1 is zero AND ė1 is negative THEN bid1 = -1" in text
    assert "r29: IF bid1 is positive small AND bid2 is negative medium THEN s1 = 1" in text
    assert "q1: log10 [-1, 3]  q in [0.1, 1000]" in text
    assert "q3: log10 [1, 1]  q in [10, 10]" in text
    assert text.count(" IF ") == 2 * 9 + 4 * 49


def test_strongest_rules_single_rule_at_centres() -> None:
    sh = DEFAULT
    params = decode(sh, _fixed_genes(sh))
    top = strongest_rules(sh, params, [0.0, math.pi], [-10.0, 0.0], k=4)
    # e1 = 0 (zero), ė1 clipped to -1 (negative) -> rule 1*3 + 0 = 3 alone.
    assert [(r.rule, r.strength) for r in top["bid1"]] == [(3, 1.0)]
    # e2 = π (positive), ė2 = 0 (zero) -> rule 2*3 + 1 = 7.
    assert [(r.rule, r.strength) for r in top["bid2"]] == [(7, 1.0)]
    b1 = params.bid_consequents[0, 3]
    b2 = params.bid_consequents[1, 7]
    i, j = int(np.rint((b1 + 1) * 3)), int(np.rint((b2 + 1) * 3))
    for name in ("q1", "q2", "q3", "q4"):
        assert [r.rule for r in top[name]] == [7 * i + j]
    with pytest.raises(ValueError, match="one state"):
        strongest_rules(sh, params, np.zeros((3, 2)), np.zeros((3, 2)))
    with pytest.raises(ValueError, match="k must be >= 1"):
        strongest_rules(sh, params, [0, 0], [0, 0], k=0)


def test_public_api_listed() -> None:
    for name in fuzzy.__all__:
        assert hasattr(fuzzy, name), name
