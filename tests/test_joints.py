"""More joints (issue 17): the tree for n joints, the 3-joint planar arm, a 6-joint arm.

* n = 2 is the paper's tree bit for bit: sizes, wiring, and the generated C of the
  tree and of the GF-LQR step (SHA-256 recorded before the tree was made generic).
* n = 3, 6, 7: sizes follow ``n·B² + 2n·K² + 4n``; CasADi and numpy agree; the
  symmetric search spaces keep ``Q(−x) = Q(x)``.
* models/planar3dof.urdf: dynamics against Pinocchio and against a textbook planar
  formula; static LQR and GF-LQR (a constant tree seeded from the static weights)
  settle in the compiled engine and agree with each other.
* erd:ur5 (6 joints, zero gravity, URDF torque limits): builds, and a static LQR
  settles on the stated reach targets.
"""

from __future__ import annotations

import hashlib
from dataclasses import replace

import casadi as ca
import numpy as np
import pinocchio as pin
import pytest
from helpers import fixed_genes

from gflqr_cas.config import Config, PlantConfig
from gflqr_cas.controller import gflqr_steps, static_q_steps
from gflqr_cas.dynamics import System, build_system
from gflqr_cas.engine import Engine, _rename
from gflqr_cas.errors import ConfigError
from gflqr_cas.fuzzy import (
    TreeParams,
    TreeShape,
    format_tree,
    membership_numpy,
    tree_function,
    tree_outputs_numpy,
    tsk2_numpy,
)
from gflqr_cas.genome import Genome, bound_values, decode, encode, n_genes, random_genes
from gflqr_cas.loop import ClosedLoop
from gflqr_cas.robot import PLANAR3DOF_URDF, load_arm, scaled_model
from gflqr_cas.scenarios import (
    CASE_SETS,
    case_arrays,
    case_set,
    inertia_scaled_log10_q,
    mirror_pairs,
    mirror_symmetric,
    reach_cases,
    training_cases,
)

#: SHA-256 of the CasADi-generated C of the paper's tree and of its GF-LQR step,
#: recorded at b2a6661 (before the tree took n joints) with CasADi 3.8.2.
CASADI_VERSION = "3.8.2"
TREE_C_SHA256 = "0bf855972d9920150a707129366a4c14850b30c9bfd024c29d5241fbdc44f118"
TREE_C_SHA256_OTHER = {
    (5, 3): "d4e1446fa9de5eeb6c25f3c4a00fbaaf016e9fd34c1959e77d81add3cab843f2",
}
STEP_C_SHA256 = "657ab8f85d01afb6c087a947db140416a8f0bb2b1eda2dc80d9bb50a02cbd636"

#: Static weights (log10 q: angles 1..3, rates 1..3) that settle all 88 cases of the
#: planar3dof set (found by a grid scan; the wrist needs a small rate weight).
LOG10_Q3 = np.array([2.0, 1.0, 1.0, 0.3, 0.0, -1.0])


def _engine(system: System, steps) -> Engine:
    """The one place this file builds a compiled engine (the lead may switch it)."""
    return ClosedLoop.from_steps(system, steps).engine(threads=1)


def _c_source(fns: list[ca.Function], name: str) -> str:
    gen = ca.CodeGenerator(name, {"with_header": False})
    for f in fns:
        gen.add(f)
    return gen.dump()


def _sha(text: str) -> str:
    return hashlib.sha256(text.encode()).hexdigest()


@pytest.fixture(scope="module")
def system3() -> System:
    return build_system(replace(Config(), plant=PlantConfig(urdf=str(PLANAR3DOF_URDF))))


# ---------------------------------------------------------------------------
# The tree for n joints
# ---------------------------------------------------------------------------


def test_two_joint_tree_is_the_papers() -> None:
    sh = TreeShape()
    assert (n_genes(sh), sh.n_rules) == (222, 2 * 9 + 4 * 49)
    assert [sh.q_inputs(j) for j in range(4)] == [(0, 1)] * 4
    assert [sh.partner(i) for i in range(2)] == [1, 0]
    # The names (the chromosome's order) as the paper's tree wrote them.
    names = [f"bid{i}_c{r}" for i in (1, 2) for r in range(9)]
    names += [f"q{j}_c{r}" for j in (1, 2, 3, 4) for r in range(49)]
    names += [f"q{j}_log10_{w}" for j in (1, 2, 3, 4) for w in ("lo", "hi")]
    assert sh.param_names() == names


def test_two_joint_tree_numpy_equals_a_direct_statement(rng) -> None:
    """Every Q system of the 2-joint tree reads (bid1, bid2) (docs/conventions.md §5)."""
    sh = TreeShape()
    p = decode(sh, fixed_genes(sh))
    e = rng.uniform(-4, 4, (300, 2))
    ed = rng.uniform(-4, 4, (300, 2))
    bids, s, q = tree_outputs_numpy(sh, p, e, ed)
    b = [tsk2_numpy(e[:, i] / np.pi, ed[:, i] / np.pi, 3, p.bid_consequents[i]) for i in (0, 1)]
    np.testing.assert_array_equal(bids, np.stack(b, axis=1))
    for j in range(4):
        s_j = tsk2_numpy(b[0], b[1], 7, p.q_consequents[j])
        np.testing.assert_array_equal(s[:, j], s_j)
        lo, hi = p.log10_bounds[j]
        np.testing.assert_array_equal(q[:, j], 10.0 ** (lo + (hi - lo) * s_j))


@pytest.mark.skipif(ca.__version__ != CASADI_VERSION, reason="C recorded with CasADi 3.8.2")
def test_two_joint_generated_c_is_byte_identical(system) -> None:
    assert _sha(_c_source([tree_function(TreeShape())], "gft")) == TREE_C_SHA256
    for (b, k), want in TREE_C_SHA256_OTHER.items():
        got = _sha(_c_source([tree_function(TreeShape(bid_mfs=b, q_mfs=k))], "gft"))
        assert got == want
    st = gflqr_steps(system, TreeShape())
    src = _c_source([_rename(st.first, "cl_first"), _rename(st.rest, "cl_rest")], "gflqr_engine")
    assert _sha(src) == STEP_C_SHA256


@pytest.mark.parametrize("n", [2, 3, 6, 7])
@pytest.mark.parametrize(("bid_mfs", "q_mfs"), [(3, 7), (5, 3), (2, 4)])
def test_sizes_are_linear_in_the_joints(n: int, bid_mfs: int, q_mfs: int) -> None:
    sh = TreeShape(n_joints=n, bid_mfs=bid_mfs, q_mfs=q_mfs)
    assert sh.n_q == 2 * n
    assert sh.n_rules == n * bid_mfs**2 + 2 * n * q_mfs**2
    assert n_genes(sh) == sh.n_params == sh.n_rules + 4 * n
    assert len(sh.param_names()) == len(set(sh.param_names())) == sh.n_params
    b2, k2 = bid_mfs**2, q_mfs**2
    if bid_mfs % 2:  # odd needs a level at 0 for the bid centre rule
        assert Genome(sh, "odd").n_genes == n * (b2 - 1) // 2 + 2 * n * ((k2 + 1) // 2) + 4 * n
    assert Genome(sh, "even").n_genes == n * ((b2 + 1) // 2) + 2 * n * k2 + 4 * n


@pytest.mark.parametrize("n", [3, 6, 7])
def test_partner_rule(n: int) -> None:
    sh = TreeShape(n_joints=n)
    assert [sh.partner(i) for i in range(n)] == [*range(1, n), n - 2]
    for j in range(2 * n):
        i = j % n
        assert sh.q_joint(j) == i
        assert sh.q_inputs(j) == tuple(sorted((i, i + 1 if i < n - 1 else n - 2)))
    with pytest.raises(ValueError, match="joint index"):
        sh.partner(n)
    with pytest.raises(ValueError, match="Q index"):
        sh.q_inputs(2 * n)


def test_one_joint_is_refused() -> None:
    with pytest.raises(ValueError, match="n_joints must be >= 2"):
        TreeShape(n_joints=1)


def test_three_joint_tree_casadi_numpy_and_wiring(rng) -> None:
    sh = TreeShape(n_joints=3)
    p = decode(sh, random_genes(sh, rng))
    f = tree_function(sh)
    e = rng.uniform(-4, 4, (200, 3))
    ed = rng.uniform(-4, 4, (200, 3))
    bids, s, q = tree_outputs_numpy(sh, p, e, ed)
    out = f.map(200)(e.T, ed.T, np.tile(p.to_vector(), (200, 1)).T)
    np.testing.assert_allclose(np.asarray(out[0]).T, bids, atol=1e-13)
    np.testing.assert_allclose(np.asarray(out[1]).T, s, atol=1e-13)
    np.testing.assert_allclose(np.asarray(out[2]).T, q, rtol=1e-12)
    # q3 (angle of joint 3) and q6 (its rate) read (bid2, bid3); q1 reads (bid1, bid2).
    for j, (a, b) in {0: (0, 1), 2: (1, 2), 5: (1, 2)}.items():
        np.testing.assert_allclose(
            s[:, j], tsk2_numpy(bids[:, a], bids[:, b], 7, p.q_consequents[j]), atol=1e-14
        )
    text = format_tree(sh, p)
    assert "== Layer 2: s3 -> q3 (inputs bid2, bid3; s3 in [0, 1]) ==" in text
    assert "== Layer 2: s1 -> q1 (inputs bid1, bid2; s1 in [0, 1]) ==" in text
    assert "== Layer 1: bid3 (inputs e3/E, ė3/V; output bid3 in [-1, 1]) ==" in text


@pytest.mark.parametrize("n", [3, 7])
@pytest.mark.parametrize("symmetry", ["odd", "even"])
def test_symmetric_trees_for_n_joints(n: int, symmetry: str, rng) -> None:
    sh = TreeShape(n_joints=n)
    g = Genome(sh, symmetry)
    full = g.expand(np.array([g.random(rng) for _ in range(5)]))
    np.testing.assert_array_equal(g.expand(g.reduce(full)), full)
    e = rng.uniform(-4, 4, (100, n))
    ed = rng.uniform(-4, 4, (100, n))
    for row in full:
        params = decode(sh, row)
        bids, _, q = tree_outputs_numpy(sh, params, e, ed)
        bids_m, _, q_m = tree_outputs_numpy(sh, params, -e, -ed)
        np.testing.assert_allclose(bids_m, -bids if symmetry == "odd" else bids, atol=1e-12)
        np.testing.assert_allclose(q_m, q, rtol=1e-12)


def test_controller_file_records_the_shape(tmp_path, system3) -> None:
    from gflqr_cas.artifacts import load_controller, make_controller, save_controller

    sh = TreeShape(n_joints=3)
    ctrl = make_controller(system3, sh, fixed_genes(sh))
    back = load_controller(save_controller(ctrl, tmp_path / "c.json"), system3)
    assert back.shape == sh and back.params == ctrl.params
    with pytest.raises(ValueError, match="3 joints"):
        make_controller(system3, TreeShape(), fixed_genes(TreeShape()))


# ---------------------------------------------------------------------------
# Case sets
# ---------------------------------------------------------------------------


def test_case_sets() -> None:
    paper = training_cases()
    assert [c.label for c in case_set("paper")] == [c.label for c in paper]
    assert len(paper) == 88 and len(mirror_pairs(paper)) == 52
    c3 = case_set("planar3dof")
    assert len(c3) == 88 and CASE_SETS["planar3dof"].n_joints == 3
    # Every case has a mirror image in the set (the map is an involution on the set).
    pairs = mirror_pairs(c3)
    assert {i for p in pairs for i in p} == set(range(88))
    assert c3[0].label == "(0,0,0)->(0,-90,-90)"
    assert len(case_set("planar3dof-grid45")) == 2 * (5 * 9 * 9 - 1)
    with pytest.raises(ConfigError, match="unknown case set 'nope'"):
        case_set("nope")
    r = reach_cases(6)
    assert len(r) == 14 and all(np.abs(np.degrees(c.target)).max() == 45 for c in r)


def test_cases_table_for_three_joints() -> None:
    from pathlib import Path

    from gflqr_cas.config import load_config

    cfg = load_config(Path(__file__).parents[1] / "models/planar3dof.toml")
    got = training_cases(cfg.cases, n_joints=3)
    assert [c.label for c in got] == [c.label for c in case_set("planar3dof")]
    assert cfg.plant.urdf == "models/planar3dof.urdf"
    with pytest.raises(ConfigError, match="starts have 2 angles but the arm has 3 joints"):
        training_cases(None, n_joints=3)


def test_parameter_draws_take_the_joints() -> None:
    from gflqr_cas.scenarios import parameter_draws

    d = parameter_draws(5, 0.1, 0, n_joints=3)
    assert d.shape == (5, 6) and np.all(np.abs(d - 1) <= 0.1)
    # The 2-joint draws are unchanged: the first four columns of the same stream.
    np.testing.assert_array_equal(
        parameter_draws(5, 0.1, 0), np.random.default_rng(0).uniform(0.9, 1.1, (5, 4))
    )


# ---------------------------------------------------------------------------
# The 3-joint planar arm
# ---------------------------------------------------------------------------


def _planar_mass_matrix(q: np.ndarray, m, length, r, inertia) -> np.ndarray:
    """Textbook planar chain: M = Σ m_k Jv_kᵀ Jv_k + I_k Jw_kᵀ Jw_k (COM Jacobians)."""
    n = len(q)
    M = np.zeros((n, n))
    phi = np.cumsum(q)
    for k in range(n):
        jv = np.zeros((2, n))
        for i in range(k + 1):
            # COM of link k relative to joint i, in the plane.
            dx = sum(length[j] * np.cos(phi[j]) for j in range(i, k)) + r[k] * np.cos(phi[k])
            dy = sum(length[j] * np.sin(phi[j]) for j in range(i, k)) + r[k] * np.sin(phi[k])
            jv[:, i] = [-dy, dx]
        jw = np.r_[np.ones(k + 1), np.zeros(n - k - 1)]
        M += m[k] * jv.T @ jv + inertia[k] * np.outer(jw, jw)
    return M


def test_planar3dof_urdf_parameters(system3) -> None:
    arm = load_arm(PLANAR3DOF_URDF, n_joints=3)
    np.testing.assert_array_equal(arm.tau_max, [400.0, 150.0, 60.0])
    masses = [arm.model.inertias[i].mass for i in (1, 2, 3)]
    np.testing.assert_array_equal(masses, [20.0, 10.0, 5.0])
    assert system3.n == 3 and mirror_symmetric(system3)
    assert arm.urdf_sha256 != load_arm(None).urdf_sha256


def test_planar3dof_dynamics_against_pinocchio_and_textbook(system3, rng) -> None:
    model = system3.arm.model
    data = model.createData()
    p = system3.dyn.nominal_params
    m, length, r = (20.0, 10.0, 5.0), (1.0, 1.0, 0.5), (0.5, 0.5, 0.25)
    inertia = [mk * lk**2 / 3 for mk, lk in zip(m, length, strict=True)]
    for _ in range(100):
        q = rng.uniform(-2 * np.pi, 2 * np.pi, 3)
        v = rng.uniform(-5, 5, 3)
        tau = rng.uniform(-1, 1, 3) * system3.tau_max
        M = np.asarray(system3.dyn.mass(q, p))
        M_ref = pin.crba(model, data, q)
        M_ref = np.triu(M_ref) + np.triu(M_ref, 1).T
        np.testing.assert_allclose(M, M_ref, atol=1e-10)
        # ixx of the URDF rods (0.01) does not enter a planar motion about z.
        np.testing.assert_allclose(M, _planar_mass_matrix(q, m, length, r, inertia), atol=1e-10)
        nle = np.asarray(system3.dyn.nle(q, v, p)).ravel()
        np.testing.assert_allclose(nle, pin.nonLinearEffects(model, data, q, v), atol=1e-10)
        f = np.asarray(system3.dyn.f(np.r_[q, v], tau, p)).ravel()
        np.testing.assert_allclose(f[3:], pin.aba(model, data, q, v, tau), atol=1e-9)
    # A scaled plant against the numeric scaled Pinocchio model.
    scale = rng.uniform(0.8, 1.2, 6)
    sm = scaled_model(system3.arm, scale[:3], scale[3:])
    q, v, tau = rng.uniform(-3, 3, 3), rng.uniform(-3, 3, 3), rng.uniform(-50, 50, 3)
    f = np.asarray(system3.dyn.f(np.r_[q, v], tau, scale)).ravel()
    np.testing.assert_allclose(f[3:], pin.aba(sm, sm.createData(), q, v, tau), atol=1e-9)


def _constant_tree(shape: TreeShape, log10_q: np.ndarray) -> TreeParams:
    """A tree whose Q is ``10**log10_q`` whatever the state (bounds lo = hi on the grid)."""
    grid = bound_values(shape)
    on_grid = grid[np.abs(grid[:, None] - log10_q[None, :]).argmin(axis=0)]
    np.testing.assert_allclose(on_grid, log10_q, atol=1e-12)
    params = TreeParams(
        bid_consequents=np.zeros((shape.n_joints, shape.bid_rules)),
        q_consequents=np.full((shape.n_q, shape.q_rules), 0.5),
        log10_bounds=np.stack([on_grid, on_grid], axis=1),
    )
    encode(shape, params)  # a chromosome writes it: the GA can seed with it
    return params


def test_planar3dof_static_lqr_and_gflqr_settle_in_the_engine(system3) -> None:
    cases = case_set("planar3dof")
    pick = [0, 4, 13, 30, 44, 60, 87]  # single- and multi-joint moves from both starts
    x0, xs = case_arrays([cases[i] for i in pick])
    ones = np.ones((len(pick), 6))
    lqr = _engine(system3, static_q_steps(system3)).run(x0, xs, 10.0**LOG10_Q3, ones)
    assert lqr.success.all(), lqr.status
    sh = TreeShape(n_joints=3)
    gfl = _engine(system3, gflqr_steps(system3, sh))
    const = gfl.run(x0, xs, _constant_tree(sh, LOG10_Q3).to_vector(), ones, n_traj=1)
    assert const.success.all(), const.status
    # Constant Q: the GF-LQR law is the static LQR re-solved every step (to care_tol).
    np.testing.assert_allclose(const.cost, lqr.cost, rtol=1e-3)
    # A scheduled tree (stiffer near the target) settles too.
    sched = gfl.run(x0, xs, _scheduled_tree(sh, LOG10_Q3, 0.3).to_vector(), ones)
    assert sched.success.all(), sched.status
    assert not np.allclose(sched.cost, const.cost)
    # A varied tree runs, and what the compiled tree reports is what numpy computes.
    varied = decode(sh, fixed_genes(sh))
    res = gfl.run(x0[:1], xs[:1], varied.to_vector(), ones[:1], n_traj=1)
    n = res.steps[0]
    states, aux = res.states[0, :n], res.aux[0, :n]
    e, ed = xs[0, :3] - states[:, :3], xs[0, 3:] - states[:, 3:]
    bids, _s, q = tree_outputs_numpy(sh, varied, e, ed)
    np.testing.assert_allclose(aux[:, :3], bids, atol=1e-9)
    np.testing.assert_allclose(aux[:, 3:9], q, rtol=1e-9)
    assert membership_numpy(bids, 7).shape == (n, 3, 7)


# ---------------------------------------------------------------------------
# A 6-joint arm from example-robot-data
# ---------------------------------------------------------------------------


@pytest.fixture(scope="module")
def ur5() -> System:
    return build_system(replace(Config(), plant=PlantConfig(urdf="erd:ur5")))


def test_ur5_builds(ur5) -> None:
    assert ur5.n == 6 and ur5.arm.joint_names[0] == "shoulder_pan_joint"
    np.testing.assert_array_equal(ur5.tau_max, [150, 150, 150, 28, 28, 28])
    assert not np.any(ur5.arm.gravity)
    assert not mirror_symmetric(ur5)  # a 3-D arm: the mirror premise does not hold
    assert TreeShape(n_joints=ur5.n).n_params == 666


def _ur5_log10_q(ur5: System) -> np.ndarray:
    """Inertia-scaled weights (6 rad/s) rounded to the 0.1-decade bound grid."""
    return np.round(inertia_scaled_log10_q(ur5, 6.0), 1)


@pytest.mark.slow
def test_ur5_static_lqr_settles(ur5) -> None:
    """The 14 reach cases (each joint ±45°, all +45°, alternating) settle.

    Slow: the first build generates and compiles 7 MB of C (about 5 minutes).
    """
    cases = reach_cases(6)
    x0, xs = case_arrays(cases)
    lq = _ur5_log10_q(ur5)
    eng = _engine(ur5, static_q_steps(ur5))
    res = eng.run(x0, xs, 10.0**lq, np.ones(12))
    assert res.success.all(), (res.status, res.ts)
    # Equal weights do not: the light wrist's gain outruns the 16.7 ms hold.
    flat = eng.run(x0, xs, 10.0 ** np.r_[[2.0] * 6, [0.0] * 6], np.ones(12))
    assert not flat.success.any()


def test_explain_and_trace_for_three_joints(system3, tmp_path) -> None:
    from gflqr_cas.artifacts import make_controller
    from gflqr_cas.explain import compute_trace, explain_text, trace_columns, write_trace

    sh = TreeShape(n_joints=3)
    ctrl = make_controller(system3, sh, encode(sh, _constant_tree(sh, LOG10_Q3)))
    text = explain_text(ctrl)
    assert "Q = diag(q1..q6) on the state [θ1, θ2, θ3, θ̇1, θ̇2, θ̇3]" in text
    assert "inputs bid2, bid3" in text
    tr = compute_trace(system3, ctrl, [0, 0, 0], [0, -90, -90])
    assert tr.result.status == 0 and tr.q.shape == (tr.steps, 6)
    np.testing.assert_allclose(tr.q, np.broadcast_to(10.0**LOG10_Q3, tr.q.shape), rtol=1e-12)
    out = write_trace(tr, sh, tmp_path / "t.csv")
    header = out.read_text().splitlines()[0].split(",")
    assert header == trace_columns(sh) and "tau3_Nm" in header and "q6_rule_text" in header


def test_cli_simulate_takes_the_arms_joint_count(capsys) -> None:
    from gflqr_cas.cli import main

    urdf = ["--urdf", str(PLANAR3DOF_URDF)]
    sim = ["simulate", *urdf, "--start", "0,0,0", "--target", "0,-90,-90"]
    assert main([*sim, "--q", "100,10,10,2,1,0.1"]) == 0
    values = dict(line.split(" = ", 1) for line in capsys.readouterr().out.strip().splitlines())
    assert values["success"] == "True" and values["IAC3"].endswith(" N·m·s")
    ts, *iac = (float(values[k].split()[0]) for k in ("Ts", "IAC1", "IAC2", "IAC3"))
    assert float(values["J"].split()[0]) == pytest.approx(
        ts + iac[0] / 400 + iac[1] / 150 + iac[2] / 60, rel=1e-5
    )
    assert main([*sim, "--q", "1,1,1,1"]) != 0
    assert "--q must be 6 comma-separated numbers" in capsys.readouterr().err
    assert main(["simulate", *urdf, "--start", "0,0", "--target", "0,0,9", "--q", "1,1,1,1,1,1"])
    assert "--start must be 3" in capsys.readouterr().err


def _scheduled_tree(shape: TreeShape, log10_q: np.ndarray, spread: float) -> TreeParams:
    """A hand-made schedule around static weights: stiffer near the target.

    Bids follow the angle error (``bid ≈ e/E``); every Q system outputs 1 when both
    of its bids are zero and 0 when either is ±1, so ``log10 q`` moves from
    ``log10_q − spread`` far from the target to ``log10_q + spread`` on it.
    """
    from gflqr_cas.fuzzy import mf_centres

    cb, cq = mf_centres(shape.bid_mfs), mf_centres(shape.q_mfs)
    bid = np.tile(np.repeat(cb, shape.bid_mfs), (shape.n_joints, 1))
    near = 1.0 - np.maximum(np.abs(cq)[:, None], np.abs(cq)[None, :]).ravel()
    levels = shape.n_q_levels - 1
    q = np.tile(np.round(near * levels) / levels, (shape.n_q, 1))
    params = TreeParams(bid, q, np.stack([log10_q - spread, log10_q + spread], axis=1))
    encode(shape, params)  # on the gene grids: a chromosome the GA could start from
    return params


@pytest.mark.slow
def test_ur5_gflqr_settles(ur5) -> None:
    """GF-LQR on the 6-joint arm settles the 14 reach cases, constant and scheduled.

    Slow: the GF-LQR step of a 6-joint arm is 18.7 MB of C (about 15 minutes to
    compile once on a loaded 2-core machine; the library is then cached).
    The tree's bound range is widened to [-7, 5] (0.1-decade grid): the UR5's wrist
    needs weights near 1e-6 with R = 1e-4 I.
    """
    shape = TreeShape(n_joints=6, log10_min=-7.0, log10_max=5.0, bound_grid=121)
    x0, xs = case_arrays(reach_cases(6))
    lq = _ur5_log10_q(ur5)
    eng = _engine(ur5, gflqr_steps(ur5, shape))
    for params in (_constant_tree(shape, lq), _scheduled_tree(shape, lq, 0.3)):
        res = eng.run(x0, xs, params.to_vector(), np.ones(12))
        assert res.success.all(), (res.status, res.ts)
