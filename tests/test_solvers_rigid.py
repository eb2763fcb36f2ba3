"""Kernels of gavision.solvers.rigid: reciprocal frame, three-point solver, QCP.

Oracles: scipy Rotation (conventions, ground truth), numpy eigh / inv / det,
an SVD Kabsch with the reflection fix written here, exact arithmetic on
dyadic data for the centring.
"""

from __future__ import annotations

import numpy as np
import pytest
from conftest import rotor_angle_between
from scipy.spatial.transform import Rotation

import data_synth
from gavision.kernels import rotor as K
from gavision.solvers import rigid as S

try:  # torch is an extra: torch tests skip one by one, the numpy ones still run
    import torch
except ImportError:
    torch = None
needs_torch = pytest.mark.skipif(torch is None, reason="torch not installed")

P = 10_000  # problems per configuration


def kabsch(a, b):
    """Reference: SVD Kabsch with the reflection fix, b ~ R a (batched, unweighted, centred)."""
    ac = a - a.mean(-2, keepdims=True)
    bc = b - b.mean(-2, keepdims=True)
    h = np.einsum("...ni,...nj->...ij", ac, bc)
    u, s, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(np.swapaxes(vt, -1, -2) @ np.swapaxes(u, -1, -2)))
    dm = np.ones(s.shape)
    dm[..., -1] = d
    r = np.swapaxes(vt, -1, -2) @ (dm[..., :, None] * np.swapaxes(u, -1, -2))
    return r, (s * dm).sum(-1)


def rotor_of_matrix_scipy(r):
    q = Rotation.from_matrix(r.reshape(-1, 3, 3)).as_quat(scalar_first=True)
    return K.rotor_from_quat_wxyz(q).reshape(r.shape[:-2] + (4,))


def moments(a, b):
    h, _, _, _, ga, gb = S.weighted_moments(a, b, None, center=True)
    return h, ga, gb


# ---------------------------------------------------------------------------
# conventions and building blocks
# ---------------------------------------------------------------------------
def test_horn_matrix_top_eigenvector_is_the_scipy_quaternion():
    rng = np.random.default_rng(0)
    rot = Rotation.random(200, random_state=1)
    a = rng.normal(size=(200, 8, 3))
    b = rot.as_matrix()[:, None] @ a[..., None]
    h = np.einsum("pni,pnj->pij", a, b[..., 0])
    _, vecs = np.linalg.eigh(S.horn_matrix(h))
    q = vecs[..., 3]
    err = rotor_angle_between(K.rotor_from_quat_wxyz(q), K.rotor_from_quat_wxyz(rot.as_quat(scalar_first=True)))
    assert err.max() < 1e-12


# ---------------------------------------------------------------------------
# QCP against eigh and SVD Kabsch, float64
# ---------------------------------------------------------------------------
@pytest.mark.parametrize(
    "configuration", ["random", "coplanar", "near_pi", "exact_pi", "large_offset"]
)
@pytest.mark.parametrize("noise", [0.0, 0.01])
def test_qcp_equals_kabsch_and_eigh_float64(configuration, noise):
    p = data_synth.make_3d3d(P, 12, noise=noise, configuration=configuration, seed=7)
    h, ga, gb = moments(p.src, p.dst)
    comps, lam, cond = S.rotor_from_covariance(h, ga, gb)
    comps_e, _lam_e, cond_e = S.rotor_from_covariance_eigh(h, ga, gb)
    r_ref, lam_ref = kabsch(p.src, p.dst)
    assert rotor_angle_between(comps, rotor_of_matrix_scipy(r_ref)).max() < 1e-10
    assert rotor_angle_between(comps, comps_e).max() < 1e-10
    np.testing.assert_allclose(lam, lam_ref, rtol=1e-12)
    np.testing.assert_allclose(cond, cond_e, atol=1e-9)
    assert np.all(cond > 1e-3)
    np.testing.assert_allclose(np.linalg.norm(comps, axis=-1), 1.0, atol=1e-14)
    assert np.all(comps[:, 0] >= 0)
    if noise == 0.0:
        # recovers the ground truth (offsets of 1e6 round the data itself by ~1e-10)
        tol = 2e-9 if configuration == "large_offset" else 1e-12
        assert rotor_angle_between(comps, p.rotor).max() < tol


def test_qcp_pure_noise_matches_eigh():
    rng = np.random.default_rng(3)
    a = rng.normal(size=(P, 10, 3))
    b = rng.normal(size=(P, 10, 3))
    h, ga, gb = moments(a, b)
    comps, lam, cond = S.rotor_from_covariance(h, ga, gb)
    comps_e, lam_e, cond_e = S.rotor_from_covariance_eigh(h, ga, gb)
    # the eigenvector error of either method scales like eps / gap
    err = rotor_angle_between(comps, comps_e)
    assert np.all(err < 1e-13 / np.maximum(cond_e, 1e-300))
    np.testing.assert_allclose(lam, lam_e, rtol=1e-10)
    np.testing.assert_allclose(cond, cond_e, atol=1e-8)


def test_qcp_collinear_is_degenerate_and_returns_an_optimal_rotor():
    p = data_synth.make_3d3d(P, 12, configuration="collinear", seed=11)
    h, ga, gb = moments(p.src, p.dst)
    comps, _lam, cond = S.rotor_from_covariance(h, ga, gb)
    assert np.all(cond < S.degenerate_tolerance(h))
    assert np.all(np.isfinite(comps))
    # the returned rotor attains the minimum (maps the line onto the line)
    ac = p.src - p.src.mean(1, keepdims=True)
    bc = p.dst - p.dst.mean(1, keepdims=True)
    res = np.abs(bc - K.rotor_apply(comps[:, None], ac)).max()
    assert res < 1e-12


@pytest.mark.parametrize("method", ["qcp", "eigh", "auto"])
def test_zero_covariance_gives_identity(method):
    h = np.zeros((3, 3, 3))
    comps, lam, cond = S.rotor_from_covariance(h, np.zeros(3), np.zeros(3), method=method)
    np.testing.assert_array_equal(comps, np.tile([1.0, 0, 0, 0], (3, 1)))
    np.testing.assert_array_equal(cond, 0.0)
    assert np.all(lam == 0)


# ---------------------------------------------------------------------------
# float32
# ---------------------------------------------------------------------------
@needs_torch
@pytest.mark.parametrize("configuration", ["random", "coplanar", "near_pi", "exact_pi"])
@pytest.mark.parametrize("magnitude", [1.0, 1e-15, 1e15])
def test_qcp_float32_within_1e6_rad_of_optimum(configuration, magnitude):
    p = data_synth.make_3d3d(P, 12, noise=0.01, configuration=configuration, seed=5)
    a32 = torch.tensor(p.src * magnitude, dtype=torch.float32)
    b32 = torch.tensor(p.dst * magnitude, dtype=torch.float32)
    h, ga, gb = moments(a32, b32)
    comps, _, cond = S.rotor_from_covariance(h, ga, gb)
    assert comps.dtype == torch.float32
    # optimum of the float32 data, in float64
    comps_ref, _, cond_ref = S.rotor_from_covariance_eigh(*moments(a32.double().numpy(), b32.double().numpy()))
    err = rotor_angle_between(comps, comps_ref)
    ok = cond_ref > 0.01  # float32 carries ~7 digits: eps / gap must be small
    assert ok.mean() > 0.99
    assert err[ok].max() < 1e-6
    np.testing.assert_allclose(cond.numpy(), cond_ref, atol=1e-3)


@needs_torch
@pytest.mark.parametrize("method", ["qcp", "eigh"])
def test_float32_tiny_values(method):
    # |H|^4 of these points underflows float32: the scaling by |H|_F is what saves it
    p = data_synth.make_3d3d(100, 10, noise=0.01, seed=2)
    a = torch.tensor(p.src * 1e-12, dtype=torch.float32)
    b = torch.tensor(p.dst * 1e-12, dtype=torch.float32)
    h, ga, gb = moments(a, b)
    assert float((h * h).sum(dim=(-1, -2)).square().max()) == 0.0  # underflow
    comps, _, _ = S.rotor_from_covariance(h, ga, gb, method=method)
    assert comps.dtype == torch.float32
    ref, _, _ = S.rotor_from_covariance_eigh(*moments(a.double().numpy(), b.double().numpy()))
    assert rotor_angle_between(comps, ref).max() < 1e-6


# ---------------------------------------------------------------------------
# reciprocal frame and the three-point solver
# ---------------------------------------------------------------------------
@pytest.mark.parametrize("configuration", ["random", "near_pi", "exact_pi"])
def test_rotor_from_frames_exact_at_every_angle(backend, configuration):
    p = data_synth.make_3d3d(P, 3, configuration=configuration, seed=13)
    a = p.src - p.src.mean(1, keepdims=True) + np.random.default_rng(0).normal(size=(P, 3, 3))
    b = K.rotor_apply(p.rotor[:, None], a)
    comps, valid, refl = S.rotor_from_frames(backend.asarray(a), backend.asarray(b))
    _, det, size = S._frame_det(a)
    good = np.abs(det) / size > 0.05  # kappa(A) bounded: error ~ kappa eps
    assert good.mean() > 0.9
    err = rotor_angle_between(comps, p.rotor)
    assert err[good].max() <= 1e-12
    assert backend.to_numpy(valid)[good].all() and not backend.to_numpy(refl).any()


def test_rotor_from_frames_exact_pi_ground_truth_identity_frame():
    # exactly 180 degrees about each axis from the identity frame: psi_1 = 0 here
    a = np.eye(3)
    for axis in np.eye(3):
        r = np.concatenate([[0.0], -axis])
        comps, valid, _ = S.rotor_from_frames(a, K.rotor_apply(r, a))
        assert valid and rotor_angle_between(comps, r) == 0.0


def test_rotor_from_frames_flags_reflection_and_degenerate_frames():
    rng = np.random.default_rng(4)
    a = rng.normal(size=(1000, 3, 3))
    rot = Rotation.random(1000, random_state=3).as_matrix()
    b = -np.einsum("pij,pkj->pki", rot, a)  # a point reflection: det flips
    comps, valid, refl = S.rotor_from_frames(a, b)
    assert refl.all() and not valid.any() and np.isfinite(comps).all()
    flat = a.copy()
    flat[:, 2] = flat[:, 0] + 2 * flat[:, 1]  # coplanar frame
    comps, valid, refl = S.rotor_from_frames(flat, np.einsum("pij,pkj->pki", rot, flat))
    assert not valid.any() and not refl.any() and np.isfinite(comps).all()


def test_rotor_from_frames_shape_errors():
    with pytest.raises(ValueError, match="a: expected shape"):
        S.rotor_from_frames(np.zeros((3, 4)), np.zeros((3, 3)))
    with pytest.raises(ValueError, match="src3: expected shape"):
        S.rigid_from_three_points(np.zeros((2, 3)), np.zeros((3, 3)))


@pytest.mark.parametrize("configuration", ["random", "exact_pi", "large_offset"])
def test_rigid_from_three_points_noise_free(backend, configuration):
    p = data_synth.make_3d3d(P, 3, configuration=configuration, seed=17)
    comps, t, valid = S.rigid_from_three_points(backend.asarray(p.src), backend.asarray(p.dst))
    comps, t, valid = map(backend.to_numpy, (comps, t, valid))
    d1 = p.src[:, 1] - p.src[:, 0]
    d2 = p.src[:, 2] - p.src[:, 0]
    sin = np.linalg.norm(np.cross(d1, d2), axis=-1) / np.linalg.norm(d1, axis=-1) / np.linalg.norm(d2, axis=-1)
    good = sin > 0.05
    assert valid[good].all()
    offset = 1e6 if configuration == "large_offset" else 1.0
    assert rotor_angle_between(comps, p.rotor)[good].max() < 1e-12 * offset * 100
    np.testing.assert_allclose(t[good], p.translation[good], atol=1e-10 * offset * 10)


def test_rigid_from_three_points_collinear_invalid():
    p = data_synth.make_3d3d(1000, 3, configuration="collinear", seed=19)
    comps, t, valid = S.rigid_from_three_points(p.src, p.dst)
    assert not valid.any()
    assert np.isfinite(comps).all() and np.isfinite(t).all()


# ---------------------------------------------------------------------------
# moments
# ---------------------------------------------------------------------------
def test_weighted_moments_large_offset_is_exact_on_dyadic_data():
    rng = np.random.default_rng(6)
    # values on a 2^-24 grid plus an offset of 2^20: every sum below is exact in float64
    cloud_a = np.round(rng.uniform(-1, 1, (50, 40, 3)) * 2**24) / 2**24
    cloud_b = np.round(rng.uniform(-1, 1, (50, 40, 3)) * 2**24) / 2**24
    off = 2.0**20
    h, ma, mb, w, ga, _gb = S.weighted_moments(cloud_a + off, cloud_b - off, None, center=True)
    h0, ma0, mb0, _, ga0, _gb0 = S.weighted_moments(cloud_a, cloud_b, None, center=True)
    np.testing.assert_allclose(h, h0, rtol=0, atol=1e-12 * np.abs(h0).max())
    np.testing.assert_allclose(ga, ga0, rtol=1e-13)
    np.testing.assert_allclose(ma - off, ma0, atol=1e-12)
    np.testing.assert_allclose(mb + off, mb0, atol=1e-12)
    # blocked accumulation over long point sets equals the one-block result
    big_a = rng.normal(size=(S._BLOCK * 2 + 17, 3)) + 1e6
    big_b = rng.normal(size=(S._BLOCK * 2 + 17, 3))
    w = rng.random(big_a.shape[0])
    h1, *_ = S.weighted_moments(big_a, big_b, w, center=True)
    ac = big_a - np.average(big_a, axis=0, weights=w)
    bc = big_b - np.average(big_b, axis=0, weights=w)
    np.testing.assert_allclose(h1, (w[:, None] * ac).T @ bc, rtol=1e-9)


@pytest.mark.parametrize("batch", [(), (1,), (7,), (300,)])
def test_methods_agree_at_every_batch_size(backend, batch):
    p = data_synth.make_3d3d(int(np.prod(batch)), 9, noise=0.03, seed=21)
    h, ga, gb = moments(backend.asarray(p.src.reshape(batch + (9, 3))), backend.asarray(p.dst.reshape(batch + (9, 3))))
    out = {m: S.rotor_from_covariance(h, ga, gb, method=m) for m in ("qcp", "eigh", "auto")}
    for m in ("eigh", "auto"):
        assert rotor_angle_between(out[m][0], out["qcp"][0]).max() < 1e-12
        np.testing.assert_allclose(backend.to_numpy(out[m][1]), backend.to_numpy(out["qcp"][1]), rtol=1e-12)
        np.testing.assert_allclose(backend.to_numpy(out[m][2]), backend.to_numpy(out["qcp"][2]), atol=1e-9)
        assert tuple(out[m][0].shape) == batch + (4,)
    with pytest.raises(ValueError, match="method"):
        S.rotor_from_covariance(h, ga, gb, method="svd")


# ---------------------------------------------------------------------------
# moments: every accumulation path agrees with a direct two-pass reference
# ---------------------------------------------------------------------------
def _two_pass(a, b, w):
    w = np.ones(a.shape[:-1]) if w is None else w
    ws = w.sum(-1)
    ma = np.einsum("...n,...ni->...i", w, a) / ws[..., None]
    mb = np.einsum("...n,...ni->...i", w, b) / ws[..., None]
    ac, bc = a - ma[..., None, :], b - mb[..., None, :]
    h = np.einsum("...n,...ni,...nj->...ij", w, ac, bc)
    return h, ma, mb, ws, np.einsum("...n,...ni->...", w, ac * ac), np.einsum("...n,...ni->...", w, bc * bc)


@pytest.mark.parametrize("n", [3, 10, 11, S._ONE_GEMM_BELOW + 1, S._BLOCK + 2, S._BLOCK + 1, 2 * S._BLOCK + 576])
@pytest.mark.parametrize("weighted", [False, True])
def test_weighted_moments_every_path_matches_two_pass(n, weighted):
    # one problem (7x7 product, two-point Gram, odd tails, blocks) and, for short
    # sets, a batch mixing centred clouds and clouds 1e6 away (second pass on a subset)
    rng = np.random.default_rng(n)
    batch = (5,) if n < 100 else ()
    a = rng.normal(size=batch + (n, 3))
    b = rng.normal(size=batch + (n, 3)) + 3.0
    if batch:
        a[::2] += 1e6  # problems 0, 2, 4 need the shifted pass, 1 and 3 do not
    w = rng.uniform(0.0, 2.0, batch + (n,)) if weighted else None
    got = S.weighted_moments(a, b, w, center=True)
    ref = _two_pass(a, b, w)
    for x, y in zip(got, ref):
        assert x.shape == y.shape
        np.testing.assert_allclose(x, y, rtol=1e-9, atol=1e-9 * np.abs(y).max())
    if batch:  # each problem as if alone
        for i in range(batch[0]):
            one = S.weighted_moments(a[i], b[i], None if w is None else w[i], center=True)
            for x, y in zip(one, got):
                np.testing.assert_allclose(x, y[i], rtol=1e-9, atol=1e-9 * np.abs(y[i]).max())
    raw = S.weighted_moments(a, b, w, center=False)
    wf = np.ones(a.shape[:-1]) if w is None else w
    np.testing.assert_allclose(raw[0], np.einsum("...n,...ni,...nj->...ij", wf, a, b), rtol=1e-12)
    np.testing.assert_allclose(raw[4], np.einsum("...n,...ni->...", wf, a * a), rtol=1e-12)
