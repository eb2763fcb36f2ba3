"""The native relative-pose call (cpp/include/gavision/relpose_finish.h through
``tv_relpose_estimate``): everything after the search (degeneracy tests, cheirality, cost,
triangulation, covariance) against the Python reference ``two_view._finish`` on the same
search output, the public call against the reference path (native kernels off), the input
pass (unprojection, NaN), batch shapes, and no numpy pass over the points."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as hst

import gavision as gv
from gavision import Status
from gavision import _native
from gavision import two_view as tvm
from gavision.camera import Camera
from gavision.errors import NonFiniteError

from conftest import run_reference as _reference
from test_two_view import K, make_pair, rot_err_deg, t_err_deg

nat = _native.get()
needs_native = pytest.mark.skipif(nat is None or not hasattr(nat, "tv_relpose_estimate"),
                                  reason="native module not built")


# the regimes: (P, N, seed, make_pair keywords, threshold px)
CASES = {
    "general": (6, 80, 1, dict(noise=0.5), 1.0),
    "outliers50": (4, 200, 2, dict(noise=0.5, outliers=0.5), 1.0),
    "planar": (12, 100, 31, dict(noise=0.3, outliers=0.2, planar=True), 1.0),
    "planar_exact": (8, 60, 33, dict(planar=True), 1.0),
    "rotation_noisy": (5, 80, 4, dict(noise=0.5, baseline=0.0), 1.0),
    "rotation_exact": (4, 60, 5, dict(baseline=0.0), 1.0),
    "exact_generous": (4, 60, 6, dict(baseline=0.3), 20.0),
    "small_baseline": (4, 80, 7, dict(noise=0.3, baseline=0.02), 1.0),
    "forward": (4, 80, 8, dict(noise=0.5, angle=0.02), 1.0),
}


def _forward_motion(u1, u2, R, t, X, seed):
    """Cameras moving along the optical axis (t ~ e3): the epipole inside the image."""
    rng = np.random.default_rng(seed)
    P, N = X.shape[:2]
    t = np.tile([0.0, 0.0, -1.0], (P, 1)) + rng.normal(0, 0.05, (P, 3))
    t /= np.linalg.norm(t, axis=-1, keepdims=True)
    X2 = X @ np.swapaxes(R, -1, -2) + 0.5 * t[:, None]
    u2 = X2[..., :2] / X2[..., 2:] * [K[0, 0], K[1, 1]] + K[:2, 2] + rng.normal(0, 0.5, (P, N, 2))
    return u1, u2, R, t


def _scene(case):
    P, N, seed, kw, thr = CASES[case]
    u1, u2, R, t, X = make_pair(P, N, seed, **kw)
    if case == "forward":
        u1, u2, R, t = _forward_motion(u1, u2, R, t, X, seed)
    return u1, u2, R, t, thr


def _x(u):
    return np.concatenate([(u - K[:2, 2]) / [K[0, 0], K[1, 1]], np.ones(u.shape[:-1] + (1,))], -1)


def _input_kind(kind, u1, u2):
    """(points1, points2, camera1, camera2) of one input kind of the relative-pose entry
    points from pixel pairs (..., N, 2) seen through K: "K", "camera" (a Camera of K),
    "distorted" (the pixels re-projected through a distorted camera 1), "two_cameras" (the
    second view's pixels through another K), "normalised" / "bearings" (no cameras;
    bearings of varying length, point 3 behind camera 1); camera2 None but for "two_cameras"."""
    cam1, cam2 = K, None
    if kind == "camera":
        cam1 = Camera.from_matrix(K)
    elif kind == "distorted":
        cam1 = Camera(fx=500.0, fy=520.0, cx=320.0, cy=240.0, k1=-0.05, p1=1e-4)
        lift = lambda u: np.concatenate([np.asarray(Camera.from_matrix(K).undistort(u)),  # noqa: E731
                                         np.ones(u.shape[:-1] + (1,))], -1)
        u1, u2 = np.asarray(cam1.project(lift(u1))), np.asarray(cam1.project(lift(u2)))
    elif kind == "two_cameras":
        cam2 = np.array([[480.0, 0, 300], [0, 500, 250], [0, 0, 1]])
        u2 = (u2 - K[:2, 2]) / [K[0, 0], K[1, 1]] * [480.0, 500.0] + [300.0, 250.0]
    elif kind in ("normalised", "bearings"):
        u1, u2 = _x(u1), _x(u2)
        if kind == "normalised":
            u1, u2 = u1[..., :2], u2[..., :2]
        else:
            u1 = u1 * np.linspace(0.5, 2.0, u1.shape[-2])[:, None]
            u1[:, 3] *= -1.0
        cam1 = None
    return u1, u2, cam1, cam2


def _native_search_then_reference_finish(u1, u2, opts, tau):
    """The search of the native call (tv_relpose_ransac, the same ransac.h run) followed
    by the Python reference of everything after it (two_view._finish)."""
    x1, x2 = np.ascontiguousarray(_x(u1)), np.ascontiguousarray(_x(u2))
    f = 0.25 * (2 * K[0, 0] + 2 * K[1, 1])
    R, t, have, st, inl, n_it, *_ = nat.tv_relpose_ransac(x1, x2, None, f, *tvm._native_ransac_args(opts, tau), True,
                                                           tvm.REFINE_SUPPORT, 4)
    return tvm._finish(tvm._Out(u1), (x1.shape[0],), x1, x2, inl, R, t, have, st, n_it, tau / f, f, nat,
                       opts.seed, opts.problem_offset)


def _same_rotor(a, b, tol):
    d = np.abs(np.sum(np.asarray(a.components) * np.asarray(b.components), -1))
    return np.all(np.abs(d - 1) < tol)


@needs_native
@pytest.mark.parametrize("case", list(CASES))
def test_finish_matches_the_reference_on_the_same_search(case):
    u1, u2, R, t, thr = _scene(case)
    opts = gv.RansacOptions(threshold=thr, seed=5)
    a = gv.estimate_relative_pose(u1, u2, K, ransac=opts)
    b = _native_search_then_reference_finish(u1, u2, opts, thr)
    np.testing.assert_array_equal(a.status, b.status)
    if case.startswith("planar"):  # both outcomes: one visible decomposition (solved) and the ambiguity
        assert {int(Status.OK), int(Status.DEGENERATE)} <= set(np.asarray(a.status).tolist())
    np.testing.assert_array_equal(a.inliers, b.inliers)
    np.testing.assert_array_equal(a.num_inliers, b.num_inliers)
    np.testing.assert_array_equal(a.num_iterations, b.num_iterations)
    assert _same_rotor(a.rotor, b.rotor, 1e-10)
    np.testing.assert_allclose(a.translation, b.translation, atol=1e-8)
    np.testing.assert_allclose(a.essential_matrix, b.essential_matrix, atol=1e-8)
    np.testing.assert_allclose(a.cost, b.cost, rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(a.depths, b.depths, rtol=1e-6, atol=1e-8)
    np.testing.assert_allclose(a.points3d, b.points3d, rtol=1e-6, atol=1e-8)
    cov_a, cov_b = np.asarray(a.covariance), np.asarray(b.covariance)
    scale = np.abs(cov_b).max(axis=(-2, -1), keepdims=True) + 1e-300
    assert np.all(np.abs(cov_a - cov_b) <= 1e-6 * scale + 1e-20)  # exact data: sigma^2 ~ 1e-30
    np.testing.assert_array_equal(cov_a == 0, cov_b == 0)


@needs_native
@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=hst.integers(0, 2**16), n=hst.integers(8, 60), noise=hst.sampled_from([0.0, 0.3, 1.0]),
       outliers=hst.sampled_from([0.0, 0.3, 0.6]), planar=hst.booleans(),
       baseline=hst.sampled_from([0.0, 1e-3, 0.1, 1.0]), thr=hst.sampled_from([0.5, 1.0, 8.0]))
def test_finish_matches_the_reference_property(seed, n, noise, outliers, planar, baseline, thr):
    """Any scene (pure noise included: 60 % outliers of 8 points): the same statuses and
    inlier sets as the reference finish on the same search, poses to 1e-9."""
    u1, u2, *_ = make_pair(2, n, seed, noise=noise, outliers=outliers, planar=planar, baseline=baseline)
    opts = gv.RansacOptions(threshold=thr, seed=seed, problem_offset=seed % 7)
    a = gv.estimate_relative_pose(u1, u2, K, ransac=opts)
    b = _native_search_then_reference_finish(u1, u2, opts, thr)
    np.testing.assert_array_equal(a.status, b.status)
    np.testing.assert_array_equal(a.inliers, b.inliers)
    assert _same_rotor(a.rotor, b.rotor, 1e-9)
    np.testing.assert_allclose(a.translation, b.translation, atol=1e-8)
    assert np.all(np.isfinite(np.asarray(a.points3d))) and np.all(np.isfinite(np.asarray(a.covariance)))


@needs_native
@pytest.mark.parametrize("path", ["native", "reference"])
def test_results_do_not_depend_on_the_chunking(path):
    """problem_offset: two chunks of a batch give the whole batch's results bit for bit
    (the degeneracy tests' RANSAC runs hash the global problem index too)."""
    run = (lambda f: f()) if path == "native" else _reference
    u1, u2, *_ = make_pair(6, 60, 41, noise=0.3, outliers=0.2, planar=True)
    whole = run(lambda: gv.estimate_relative_pose(u1, u2, K, ransac=gv.RansacOptions(threshold=1.0, seed=9)))
    parts = [run(lambda k=k: gv.estimate_relative_pose(
        u1[k:k + 3], u2[k:k + 3], K, ransac=gv.RansacOptions(threshold=1.0, seed=9, problem_offset=k))) for k in (0, 3)]
    for field in ("status", "inliers", "translation", "points3d", "covariance"):
        np.testing.assert_array_equal(getattr(whole, field), np.concatenate([getattr(p, field) for p in parts]))
    np.testing.assert_array_equal(whole.rotor.components, np.concatenate([p.rotor.components for p in parts]))


def test_the_regimes_give_the_statuses_the_geometry_says():
    """The scenes above are what their names say (analytic ground truth): exact pure
    rotation is PURE_ROTATION with the true rotation, exact data with a generous threshold
    keeps its baseline, planar scenes are solved or reported ambiguous, forward motion and
    50 % outliers are solved; on both paths."""
    for path in ("native", "reference"):
        run = (lambda f: f()) if path == "native" else _reference
        for case in ("rotation_exact", "rotation_noisy", "exact_generous", "planar", "forward", "outliers50",
                     "general"):
            u1, u2, R, t, thr = _scene(case)
            est = run(lambda: gv.estimate_relative_pose(u1, u2, K, ransac=gv.RansacOptions(threshold=thr, seed=5)))
            st = np.asarray(est.status)
            err = rot_err_deg(est.rotor, R)
            if case.startswith("rotation"):
                assert (st == int(Status.PURE_ROTATION)).all(), (path, case, st)
                assert err.max() < (1e-6 if case == "rotation_exact" else 0.2)
                assert np.all(np.asarray(est.translation) == 0) and np.all(np.asarray(est.covariance) == 0)
            elif case == "planar":
                ok = st == int(Status.OK)
                assert set(np.unique(st[~ok])) <= {int(Status.DEGENERATE)}, (path, st)
                assert ok.mean() >= 0.5 and err[ok].max() < 0.3
            else:
                assert (st == int(Status.OK)).all(), (path, case, st)
                tol = 1e-6 if case == "exact_generous" else 0.5
                assert err.max() < tol and t_err_deg(est.translation, t).max() < (1e-5 if tol < 1e-3 else 5.0)


@needs_native
@pytest.mark.parametrize("case", ["general", "outliers50", "planar", "rotation_exact", "exact_generous"])
def test_public_call_matches_the_reference_path(case):
    """Native vs reference (native kernels off: the Python search and finish): the same
    statuses; on the problems where both found the same inlier set the pose agrees to
    1e-8 (both refinements converge to the same Sampson optimum)."""
    u1, u2, R, t, thr = _scene(case)
    opts = gv.RansacOptions(threshold=thr, seed=5)
    a = gv.estimate_relative_pose(u1, u2, K, ransac=opts)
    b = _reference(lambda: gv.estimate_relative_pose(u1, u2, K, ransac=opts))
    sa, sb = np.asarray(a.status), np.asarray(b.status)
    assert np.mean(sa == sb) >= 0.9, (sa, sb)
    same = (sa == sb) & np.all(np.asarray(a.inliers) == np.asarray(b.inliers), -1)
    assert same.mean() >= 0.5
    ca, cb = np.asarray(a.rotor.components)[same], np.asarray(b.rotor.components)[same]
    assert np.all(np.abs(np.abs(np.sum(ca * cb, -1)) - 1) < 1e-8)
    np.testing.assert_allclose(np.asarray(a.translation)[same], np.asarray(b.translation)[same], atol=1e-7)
    np.testing.assert_allclose(np.asarray(a.cost)[same], np.asarray(b.cost)[same], rtol=1e-6, atol=1e-9)


# ------------------------------------------------------------------ without RANSAC
NO_RANSAC = {
    "general": (5, 40, 21, dict(noise=0.5)),
    "five_points": (20, 5, 22, dict()),
    "eight_exact": (5, 8, 23, dict()),
    "planar_exact": (6, 40, 24, dict(planar=True)),
    "rotation_exact": (4, 30, 25, dict(baseline=0.0)),
}


@needs_native
@pytest.mark.parametrize("case", list(NO_RANSAC))
def test_without_ransac_matches_the_reference(case):
    """ransac=None: the native start (five-point on spread subsets, eight-point) and LM
    against the reference helpers (_initial_pose, _lm_relpose, _finish) on the same data,
    and the public call against the reference path."""
    P, N, seed, kw = NO_RANSAC[case]
    u1, u2, R, t, X = make_pair(P, N, seed, **kw)
    a = gv.estimate_relative_pose(u1, u2, K)
    x1, x2 = _x(u1), _x(u2)
    w = np.ones((P, N))
    Rb, tb, unique = tvm._initial_pose(x1, x2, w, nat)
    Rb, tb, _ = tvm._lm_relpose(Rb, tb, x1, x2, w, "l2", 1.0, 100)
    st = np.where(unique, int(Status.OK), int(Status.DEGENERATE))
    f = 0.25 * (2 * K[0, 0] + 2 * K[1, 1])
    b = tvm._finish(tvm._Out(u1), (P,), x1, x2, np.ones((P, N), bool), Rb, tb, np.isfinite(Rb).all((-2, -1)), st,
                    np.zeros(P, np.int64), 1.0 / f, f, nat)
    c = _reference(lambda: gv.estimate_relative_pose(u1, u2, K))
    for ref in (b, c):
        np.testing.assert_array_equal(a.status, ref.status)
        ok = np.asarray(a.success)
        ca, cb = np.asarray(a.rotor.components)[ok], np.asarray(ref.rotor.components)[ok]
        assert np.all(np.abs(np.abs(np.sum(ca * cb, -1)) - 1) < 1e-8)
        np.testing.assert_allclose(np.asarray(a.translation)[ok], np.asarray(ref.translation)[ok], atol=1e-7)
        np.testing.assert_allclose(np.asarray(a.cost)[ok], np.asarray(ref.cost)[ok], rtol=1e-5, atol=1e-9)
    np.testing.assert_array_equal(a.num_iterations, 0)
    if case in ("general", "eight_exact", "rotation_exact"):
        assert np.asarray(a.status).tolist() == [int(Status.PURE_ROTATION if case.startswith("rotation") else Status.OK)] * P
        assert rot_err_deg(a.rotor, R).max() < (0.5 if case == "general" else 1e-6)


# ------------------------------------------------------------------ the input pass
@needs_native
@pytest.mark.parametrize("kind", ["K", "camera", "distorted", "normalised", "bearings", "two_cameras"])
def test_input_kinds_match_the_reference(kind):
    u1, u2, R, t, X = make_pair(3, 80, 11, noise=0.4, outliers=0.2)
    u1, u2, cam1, cam2 = _input_kind(kind, u1, u2)  # bearings: the point behind camera 1 is ignored
    opts = gv.RansacOptions(threshold=1.0 if cam1 is not None else 2e-3, seed=2)
    call = lambda: gv.estimate_relative_pose(u1, u2, cam1, cam2, ransac=opts)  # noqa: E731
    a, b = call(), _reference(call)
    np.testing.assert_array_equal(a.status, b.status)
    assert np.mean(np.asarray(a.inliers) == np.asarray(b.inliers)) > 0.98
    assert _same_rotor(a.rotor, b.rotor, 1e-6)
    np.testing.assert_allclose(a.translation, b.translation, atol=1e-4)
    assert (np.asarray(a.success)).all()
    if kind == "bearings":
        assert not np.asarray(a.inliers)[:, 3].any()


@needs_native
def test_non_finite_points_raise_naming_the_argument():
    u1, u2, *_ = make_pair(2, 40, 12, noise=0.3)
    for name in ("points1", "points2"):
        a, b = u1.copy(), u2.copy()
        (a if name == "points1" else b)[1, 7, 0] = np.nan
        with pytest.raises(NonFiniteError, match=name):
            gv.estimate_relative_pose(a, b, K, ransac=True)
        with pytest.raises(NonFiniteError, match=name):
            _reference(lambda: gv.estimate_relative_pose(a, b, K, ransac=True))


@needs_native
def test_batch_shapes_and_broadcasting():
    """(2, 3) batches, points1 shared by every problem (broadcast without a copy), torch
    CPU tensors: each problem as it is alone (problem index = its flat position)."""
    u1, u2, R, t, X = make_pair(6, 60, 13, noise=0.4, outliers=0.2)
    opts = gv.RansacOptions(threshold=1.0, seed=1)
    full = gv.estimate_relative_pose(u1.reshape(2, 3, 60, 2), u2.reshape(2, 3, 60, 2), K, ransac=opts)
    flat = gv.estimate_relative_pose(u1, u2, K, ransac=opts)
    assert np.asarray(full.status).shape == (2, 3) and np.asarray(full.points3d).shape == (2, 3, 60, 3)
    assert np.asarray(full.covariance).shape == (2, 3, 6, 6)
    np.testing.assert_array_equal(np.asarray(full.inliers).reshape(6, 60), flat.inliers)
    np.testing.assert_array_equal(np.asarray(full.rotor.components).reshape(6, 4), flat.rotor.components)
    # one points1 for three problems: as if given three times
    shared = gv.estimate_relative_pose(u1[0], np.stack([u2[0]] * 3), K, ransac=opts)
    rep = gv.estimate_relative_pose(np.stack([u1[0]] * 3), np.stack([u2[0]] * 3), K, ransac=opts)
    np.testing.assert_array_equal(shared.rotor.components, rep.rotor.components)
    np.testing.assert_array_equal(shared.inliers, rep.inliers)
    ref = _reference(lambda: gv.estimate_relative_pose(u1[0], np.stack([u2[0]] * 3), K, ransac=opts))
    np.testing.assert_array_equal(shared.status, ref.status)
    torch = pytest.importorskip("torch")
    tt = gv.estimate_relative_pose(torch.as_tensor(u1), torch.as_tensor(u2), K, ransac=opts)
    assert isinstance(tt.translation, torch.Tensor)
    np.testing.assert_array_equal(tt.inliers.numpy(), flat.inliers)
    np.testing.assert_allclose(tt.rotor.components.numpy(), flat.rotor.components, atol=0)


# ------------------------------------------------------------------ no numpy pass
@needs_native
@pytest.mark.parametrize("kind", ["K", "bearings", "no_ransac"])
def test_native_public_call_makes_no_numpy_pass_over_the_points(kind):
    from test_native_pnp import _numpy_passes

    n = 300
    u1, u2, *_ = make_pair(1, n, 14, noise=0.5, outliers=0.3)
    u1, u2 = u1[0], u2[0]
    if kind == "bearings":
        u1, u2 = np.ascontiguousarray(_x(u1)), np.ascontiguousarray(_x(u2))
        fn = lambda: gv.estimate_relative_pose(u1, u2, None, ransac=dict(threshold=2e-3))  # noqa: E731
    elif kind == "no_ransac":
        u1, u2, *_ = make_pair(1, n, 15, noise=0.5)
        u1, u2 = u1[0], u2[0]
        fn = lambda: gv.estimate_relative_pose(u1, u2, K)  # noqa: E731
    else:
        fn = lambda: gv.estimate_relative_pose(u1, u2, K, ransac=True)  # noqa: E731
    assert bool(fn().success)  # warm (imports, caches)
    seen = _numpy_passes(fn, n)
    assert seen == [], seen
    assert _reference(lambda: _numpy_passes(fn, n))  # the detector is not blind
