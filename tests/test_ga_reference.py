"""The GA reference module (reciprocal frame psi_X, linearised-psi matrix S) against the
fast paths: QCP in gavision.estimate_rotation, Shepperd in gavision.solvers.rigid."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import rotor_angle_between
from hypothesis import given, settings
from hypothesis import strategies as st

import gavision as gv
from gavision import ga_reference as G
from gavision.solvers import rigid

D = np.diag([1.0, -1.0, -1.0, -1.0])  # Hamilton (w, x, y, z) <-> rotor (s, b23, b31, b12)


def _same_rotor(a, b, atol):
    a, b = np.asarray(a), np.asarray(b)
    assert min(np.abs(a - b).max(), np.abs(a + b).max()) <= atol, (a, b)


@settings(max_examples=25)
@given(seed=st.integers(0, 10_000), angle=st.sampled_from([0.0, 1e-9, 0.7, np.pi - 1e-9, np.pi]))
def test_psi_shepperd_matches_fast_path_at_every_angle(seed, angle):
    rng = np.random.default_rng(seed)
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    R = gv.Rotor.from_rotvec(angle * axis)
    a = rng.normal(size=(3, 3))
    b = R.apply(a)
    ref = G.rotor_from_frames(a, b)
    fast, valid, refl = rigid.rotor_from_frames(a, b)
    assert bool(valid) and not bool(refl)
    _same_rotor(ref.components, R.components, 1e-12)
    _same_rotor(ref.components, fast, 1e-12)
    # psi_X = 4 <R~ X>_0 R for every even X
    for X in G.even_basis(a):
        p = G.psi(a, b, X)
        coef = 4.0 * (R.inv().as_multivector() * X).scalar
        np.testing.assert_allclose(p.components, (coef * R.as_multivector()).components,
                                   atol=1e-12)


def test_reciprocal_frame_is_dual_basis():
    a = np.random.default_rng(1).normal(size=(4, 3, 3))
    rec = G.reciprocal_frame(a)
    for j in range(3):
        for k in range(3):
            dot = (rec[j] | gv.Multivector.from_vector(a[:, k])).scalar
            np.testing.assert_allclose(dot, float(j == k), atol=1e-12)
        assert np.allclose(rec[j].components[..., [0, 4, 5, 6, 7]], 0, atol=1e-12)


@pytest.mark.parametrize("noise", [0.0, 0.05, 10.0])
def test_linearised_matrix_is_horn_and_qcp(backend, noise):
    rng = np.random.default_rng(3)
    src = rng.normal(size=(6, 30, 3))
    R = gv.Rotor.random(6, rng=4)
    dst = R[:, None].apply(src) + noise * rng.normal(size=src.shape)
    w = rng.uniform(0.1, 2.0, size=(6, 30))
    S = backend.to_numpy(G.linearised_matrix(backend.asarray(src), backend.asarray(dst),
                                              backend.asarray(w)))
    H = np.einsum("bn,bni,bnj->bij", w, src, dst)
    K = rigid.horn_matrix(H)
    tr = np.sum(w * (np.sum(src**2, -1) + np.sum(dst**2, -1)), axis=-1)
    np.testing.assert_allclose(S, tr[:, None, None] * np.eye(4) - 2 * D @ K @ D,
                               atol=1e-10 * tr.max())
    ref, resid = G.least_squares_rotor(src, dst, w)
    est = gv.estimate_rotation(src, dst, w)
    assert rotor_angle_between(ref.components, est.rotor.components).max() < 1e-7
    # the smallest eigenvalue is the weighted residual of that rotor
    direct = np.sum(w * np.sum((dst - ref[:, None].apply(src)) ** 2, -1), -1)
    np.testing.assert_allclose(resid, direct, rtol=1e-9, atol=1e-9)
    # ... and it equals scipy's optimum (align_vectors maps b onto a)
    from scipy.spatial.transform import Rotation

    sc = Rotation.align_vectors(dst[0], src[0], w[0])[0]
    _same_rotor(ref[0].as_quat(), sc.as_quat(), 1e-7)


@settings(max_examples=20)
@given(seed=st.integers(0, 10_000))
def test_relaxation_loses_nothing(seed):
    rng = np.random.default_rng(seed)
    src, dst = rng.normal(size=(12, 3)), rng.normal(size=(12, 3)) * 3
    w = rng.uniform(size=12)
    even = np.zeros(8)
    even[[0, 4, 5, 6]] = rng.normal(size=4) * rng.uniform(0.1, 10)
    lhs, rhs = G.relaxation_residual(src, dst, gv.Multivector(even), w)
    np.testing.assert_allclose(lhs, rhs, rtol=1e-11)
    # psi^T S psi is the same quantity
    S = G.linearised_matrix(src, dst, w)
    q = even[[0, 4, 5, 6]]
    np.testing.assert_allclose(q @ S @ q, lhs, rtol=1e-11)


def test_reference_against_clifford():
    """psi_X and the linear map computed in clifford (an independent GA package)."""
    clifford = pytest.importorskip("clifford")
    layout, blades = clifford.Cl(3)
    ce1, ce2, ce3 = blades["e1"], blades["e2"], blades["e3"]

    def cvec(v):
        return v[0] * ce1 + v[1] * ce2 + v[2] * ce3

    rng = np.random.default_rng(5)
    a = rng.normal(size=(3, 3))
    R = gv.Rotor.random(rng=6)
    b = R.apply(a)
    A = [cvec(x) for x in a]
    vol = A[0] ^ A[1] ^ A[2]
    rec = [(A[1] ^ A[2]) * vol.inv(), (A[2] ^ A[0]) * vol.inv(), (A[0] ^ A[1]) * vol.inv()]
    psi1 = 1 + sum(cvec(b[k]) * rec[k] for k in range(3))
    ours = G.psi(a, b, gv.Multivector.from_scalar(1.0))
    # clifford order ('', e1, e2, e3, e12, e13, e23, e123): scalar and e23 / -e13 / e12
    v = psi1.value
    np.testing.assert_allclose(ours.components[[0, 4, 5, 6]], [v[0], v[6], -v[5], v[4]],
                               atol=1e-12)
    x, y = rng.normal(size=3), rng.normal(size=3)
    M = G.linear_map(x, y)
    q = np.array([0.3, -0.2, 0.5, 0.1])
    cpsi = q[0] + q[1] * (ce2 ^ ce3) - q[2] * (ce1 ^ ce3) + q[3] * (ce1 ^ ce2)
    out = (cvec(y) * cpsi - cpsi * cvec(x)).value
    np.testing.assert_allclose(M @ q, [out[1], out[2], out[3], out[7]], atol=1e-12)
