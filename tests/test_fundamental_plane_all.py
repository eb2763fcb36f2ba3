"""The DEGENSAC plane check of the all-inlier fundamental matrix
(``estimate_fundamental(ransac=None)``), native and reference, against analytic ground truth:
F = K^-T [t]x R K^-1 of the generating motion. A plane leaves F undefined (a 3-dim family
[v]x H fits it): the all-inlier path reports DEGENERATE there, recovers F by plane and
parallax when enough points lie off the plane, and leaves a general scene alone."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation as Rot

import gavision as gv
from gavision import Status

from conftest import run_reference

K = np.array([[500.0, 0.0, 320.0], [0.0, 500.0, 240.0], [0.0, 0.0, 1.0]])


def _project(X):
    u = X @ K.T
    return u[..., :2] / u[..., 2:]


def scene(seed, n_plane=120, n_off=12, noise=0.0, relief=2.0):
    """Pixels of n_plane points on the tilted plane z = 6 + 0.3 x - 0.2 y and n_off points
    off it (depth relief +- relief), seen from a camera moved by (R, t), |t| = 1; the true
    F and clean pixels of 200 fresh points of a general scene (the test of an F)."""
    rng = np.random.default_rng(seed)
    uv = rng.uniform(-2, 2, (n_plane, 2))
    Xp = np.c_[uv, 6 + 0.3 * uv[:, 0] - 0.2 * uv[:, 1]]
    Xo = rng.uniform(-2, 2, (n_off, 3)) + [0, 0, 6]
    Xo[:, 2] += rng.uniform(-relief, relief, n_off)
    X = np.r_[Xp, Xo]
    R = Rot.from_rotvec(rng.normal(size=3) * 0.1).as_matrix()
    t = rng.normal(size=3)
    t /= np.linalg.norm(t)
    tx = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])
    Ki = np.linalg.inv(K)
    F = Ki.T @ tx @ R @ Ki
    Xf = rng.uniform(-2, 2, (200, 3)) + [0, 0, 6]
    u1, u2 = _project(X), _project(X @ R.T + t)
    u1 = u1 + rng.normal(size=u1.shape) * noise
    u2 = u2 + rng.normal(size=u2.shape) * noise
    return u1, u2, F / np.linalg.norm(F), _project(Xf), _project(Xf @ R.T + t)


def sampson(F, a, b):
    """Sampson distance (px) of the correspondences (a, b) to F, by its definition."""
    x1 = np.c_[a, np.ones(len(a))]
    x2 = np.c_[b, np.ones(len(b))]
    Fx1, Ftx2 = x1 @ F.T, x2 @ F
    e = np.sum(x2 * Fx1, -1)
    return np.abs(e) / np.sqrt(Fx1[:, 0] ** 2 + Fx1[:, 1] ** 2 + Ftx2[:, 0] ** 2 + Ftx2[:, 1] ** 2)


def _both(fn):
    return fn(), run_reference(fn)


@pytest.mark.parametrize("noise", [0.0, 0.5])
def test_a_plane_is_degenerate_without_ransac(noise):
    """Every point on one plane: F is undefined; without the check the eight-point F
    'succeeds' (the dishonest answer the check removes)."""
    for seed in range(3):
        u1, u2, *_ = scene(seed, n_off=0, noise=noise)
        nat, ref = _both(lambda: gv.estimate_fundamental(u1, u2))
        for e in (nat, ref):
            assert not bool(e.success) and int(e.status) == int(Status.DEGENERATE)
            assert bool(np.asarray(e.inliers).all())
        assert bool(gv.estimate_fundamental(u1, u2, plane_check=False).success)


def test_too_few_points_off_the_plane_are_degenerate():
    u1, u2, *_ = scene(3, n_off=4, noise=0.3)
    nat, ref = _both(lambda: gv.estimate_fundamental(u1, u2))
    assert int(nat.status) == int(ref.status) == int(Status.DEGENERATE)


@pytest.mark.parametrize("n_off", [12, 30])
def test_dominant_plane_with_parallax_recovers_the_true_f(n_off):
    """Exact data: plane and parallax give the generating F (to 1e-6 px on fresh points)."""
    for seed in range(3):
        u1, u2, Ft, f1, f2 = scene(10 + seed, n_off=n_off)
        nat, ref = _both(lambda: gv.estimate_fundamental(u1, u2))
        for e in (nat, ref):
            assert bool(e.success), e.status
            F = np.asarray(e.matrix)
            assert np.median(sampson(F, f1, f2)) < 1e-6
            assert min(np.linalg.norm(F - Ft), np.linalg.norm(F + Ft)) < 1e-6
            assert bool(np.asarray(e.inliers).all()) and int(e.num_inliers) == len(u1)


def test_noisy_dominant_plane_is_right_or_reported():
    """0.5 px noise, 30 points off a plane of 120: either an F that transfers fresh points
    of the general scene to within 1 px (median), or DEGENERATE; never a wrong success."""
    wrong, ok = 0, 0
    for seed in range(8):
        u1, u2, Ft, f1, f2 = scene(20 + seed, n_off=30, noise=0.5)
        e = gv.estimate_fundamental(u1, u2)
        if bool(e.success):
            ok += 1
            wrong += np.median(sampson(np.asarray(e.matrix), f1, f2)) > 1.0
    assert wrong == 0 and ok >= 6


def test_general_scene_is_left_alone():
    """No dominant plane: the check does not fire, the eight-point F is returned as before."""
    rng = np.random.default_rng(5)
    X = rng.uniform(-2, 2, (80, 3)) + [0, 0, 6]
    R = Rot.from_rotvec([0.05, -0.1, 0.02]).as_matrix()
    t = np.array([0.8, 0.1, 0.2])
    u1 = _project(X) + rng.normal(size=(80, 2)) * 0.5
    u2 = _project(X @ R.T + t) + rng.normal(size=(80, 2)) * 0.5
    for check in _both(lambda: gv.estimate_fundamental(u1, u2)):
        plain = gv.estimate_fundamental(u1, u2, plane_check=False)
        assert bool(check.success)
        a, b = np.asarray(check.matrix), np.asarray(plain.matrix)
        b = b if np.sum(a * b) >= 0 else -b  # F up to scale: the sign of each path's eight-point null vector
        np.testing.assert_allclose(a, b, atol=1e-12)


def test_native_matches_reference_on_a_batch():
    """A batch mixing every case: native and reference agree on statuses and F (to
    tolerance); the batch gives each problem the result it gets alone."""
    cases = [scene(40, n_plane=150, n_off=0, noise=0.3), scene(41, n_plane=120, n_off=30, noise=0.3),
             scene(42, n_plane=146, n_off=4, noise=0.3), scene(43, n_plane=130, n_off=20)]
    u1 = np.stack([c[0] for c in cases])
    u2 = np.stack([c[1] for c in cases])
    nat, ref = _both(lambda: gv.estimate_fundamental(u1, u2))
    np.testing.assert_array_equal(np.asarray(nat.status), np.asarray(ref.status))
    Fn, Fr = np.asarray(nat.matrix), np.asarray(ref.matrix)
    sgn = np.sign(np.sum(Fn * Fr, (-2, -1)))[:, None, None]
    np.testing.assert_allclose(Fn, sgn * Fr, atol=1e-8)
    for b in range(len(cases)):
        one = gv.estimate_fundamental(u1[b], u2[b])
        assert int(one.status) == int(nat.status[b])
        np.testing.assert_allclose(np.abs(np.asarray(one.matrix)), np.abs(Fn[b]), atol=1e-8)
    assert list(np.asarray(nat.status)[[0, 2]]) == [int(Status.DEGENERATE)] * 2
    assert bool(nat.success[1]) and bool(nat.success[3])


@settings(max_examples=12, deadline=None, derandomize=True)
@given(seed=st.integers(0, 2**31 - 1), n_off=st.sampled_from([0, 3]),
                  tilt=st.floats(-0.6, 0.6), noise=st.sampled_from([0.0, 0.3]))
def test_property_planes_are_degenerate_native_and_reference(seed, n_off, tilt, noise):
    """Any tilted plane (with at most 3 points off it), exact or noisy: no confident F,
    and the native and reference paths agree on the status."""
    rng = np.random.default_rng(seed)
    uv = rng.uniform(-2, 2, (100, 2))
    Xp = np.c_[uv, 6 + tilt * uv[:, 0] + 0.5 * tilt * uv[:, 1]]
    Xo = rng.uniform(-2, 2, (n_off, 3)) + [0, 0, 6]
    X = np.r_[Xp, Xo]
    R = Rot.from_rotvec(rng.normal(size=3) * 0.1).as_matrix()
    t = rng.normal(size=3)
    t /= np.linalg.norm(t)
    u1 = _project(X) + rng.normal(size=(len(X), 2)) * noise
    u2 = _project(X @ R.T + t) + rng.normal(size=(len(X), 2)) * noise
    nat, ref = _both(lambda: gv.estimate_fundamental(u1, u2))
    assert int(nat.status) == int(ref.status) == int(Status.DEGENERATE)


def _general(seed, noise, n=80):
    """A general scene (depth 4..8, no dominant plane) at `noise` px: pixels, true F and the
    clean pixels of 200 fresh points."""
    rng = np.random.default_rng(100 + seed)
    X = rng.uniform(-2, 2, (n, 3)) + [0, 0, 6]
    R = Rot.from_rotvec(rng.normal(size=3) * 0.1).as_matrix()
    t = rng.normal(size=3)
    t /= np.linalg.norm(t)
    u1 = _project(X) + rng.normal(size=(n, 2)) * noise
    u2 = _project(X @ R.T + t) + rng.normal(size=(n, 2)) * noise
    tx = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])
    Ki = np.linalg.inv(K)
    Xf = rng.uniform(-2, 2, (200, 3)) + [0, 0, 6]
    return u1, u2, Ki.T @ tx @ R @ Ki, _project(Xf), _project(Xf @ R.T + t)


def test_general_scenes_at_4px_noise_pass_the_plane_check():
    """The plane decision at the data's noise scale (GRIC): at 4 px a generous homography
    threshold holds most points of a general scene (depth relief +-30 px), yet F explains
    them far better than any plane; native and reference agree; each success's F is right
    (fresh clean points within the noise of its epipolar lines)."""
    ok = 0
    for seed in range(20):
        u1, u2, Ft, f1, f2 = _general(seed, 4.0)
        nat, ref = _both(lambda: gv.estimate_fundamental(u1, u2))
        assert int(nat.status) == int(ref.status)
        if bool(nat.success):
            ok += 1
            assert np.median(sampson(np.asarray(nat.matrix), f1, f2)) < 4.0
    assert ok >= 17  # 12 / 20 before the decision was noise-aware


@pytest.mark.parametrize("noise", [1.0, 4.0])
def test_noisy_planes_stay_degenerate(noise):
    """Planes at 1 and 4 px: never a confident F, native and reference alike; with 3 points
    off the plane either DEGENERATE or an F that is right on fresh points of the scene."""
    for seed in range(10):
        u1, u2, *_ = scene(200 + seed, n_off=0, noise=noise)
        nat, ref = _both(lambda: gv.estimate_fundamental(u1, u2))
        assert int(nat.status) == int(ref.status) == int(Status.DEGENERATE), seed
        u1, u2, Ft, f1, f2 = scene(300 + seed, n_off=3, noise=noise)
        nat, ref = _both(lambda: gv.estimate_fundamental(u1, u2))
        assert int(nat.status) == int(ref.status)
        if bool(nat.success):
            assert np.median(sampson(np.asarray(nat.matrix), f1, f2)) < 1.5 * noise, seed


def test_gric_decision_against_analytic_expectation():
    """_gric_prefers_f directly, at the true sigma: an exact-plane homography fit of a noisy
    plane loses to no F (the GRIC difference is positive), a general scene's F wins."""
    from gavision import two_view as tvm

    # (the reference; the native twin, two_view_fit.h gric_prefers_f, runs inside
    # estimate_fundamental, whose statuses the tests above compare on both paths)
    u1, u2, *_ = scene(7, n_off=0, noise=1.0)
    g1, g2, *_ = _general(7, 1.0, n=120)
    a1, a2 = np.stack([u1, g1]), np.stack([u2, g2])
    F = np.stack([np.asarray(gv.estimate_fundamental(a, b, plane_check=False).matrix) for a, b in zip(a1, a2)])
    r = np.stack([sampson(F[k], a1[k], a2[k]) for k in range(2)])
    keep = tvm._gric_prefers_f(a1, a2, r, np.array([1.0, 1.0]), np.array([True, True]))
    assert list(keep) == [False, True]
