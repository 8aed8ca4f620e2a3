"""Evaluation of a Genetic Fuzzy Tree: one TSK system and the whole tree, CasADi and numpy.

:func:`tsk2` (CasADi) and :func:`tsk2_numpy` (numpy) are the only statements of a
TSK system's output; :func:`tree_outputs` and :func:`tree_outputs_numpy` are built on
them. The two families are written differently on purpose (matrix form and
``fmin``/``fmax`` triangles against rule-by-rule sums and ``numpy.interp``), so that
each checks the other. Conventions: :mod:`gflqr_cas.fuzzy`.
"""

from __future__ import annotations

import math
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike, NDArray

from .structure import TreeParams, TreeShape, _check_mfs

FloatArray = NDArray[np.float64]

_LN10 = math.log(10.0)


# ---------------------------------------------------------------------------
# Membership functions
# ---------------------------------------------------------------------------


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
    # Each bid feeds several Q systems (for two joints all four read (bid1, bid2)),
    # so its memberships are built once, in joint order; CasADi's SX graph would
    # not merge the duplicates itself.
    mus = [membership(b, nq) for b in bids]
    s_list = []
    q_list = []
    for j in range(shape.n_q):
        c = p[sl["q"].start + j * qr : sl["q"].start + (j + 1) * qr]
        a, b = shape.q_inputs(j)
        s_j = _tsk_ca(mus[a], mus[b], nq, c)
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
    mus = [membership_numpy(b, shape.q_mfs) for b in bids]
    s_list = []
    q_list = []
    for j in range(shape.n_q):
        a, b = shape.q_inputs(j)
        w, s_j = _tsk_numpy(mus[a], mus[b], pq[..., j, :], shape.q_mfs)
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
        shape ``(..., q_mfs²)`` (Q systems that read the same pair of bids, e.g.
        all four of a two-joint tree, have equal weights). Each system's weights
        sum to 1 (to rounding).
    """
    weights, _, _, _ = _forward_numpy(shape, params, e, edot)
    return weights
