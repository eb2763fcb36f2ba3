"""Native rig kernels (cpp/include/gavision/gp3p.h, generalized_ransac.h) against the numpy
reference of gavision.generalized / gavision.solvers.gp3p (run with native kernels off):
same statuses, same inlier sets on well-separated data, poses to tolerance."""

from __future__ import annotations

import numpy as np
import pytest

import gavision as gv
from gavision import _native
from gavision.errors import ShapeError
from gavision.kernels.dispatch import set_native_enabled
from gavision.kernels.rotvec import rotvec_to_matrix
from gavision.solvers.gp3p import gp3p
from gavision.status import Status

from conftest import run_reference as _reference
from test_generalized import _focal_scene, _rig, _scene

nat = _native.get()
pytestmark = pytest.mark.skipif(nat is None or not hasattr(nat, "rig_estimate"),
                                reason="native module without the rig kernels")


def _rotor_close(a, b, tol):
    a, b = np.asarray(a), np.asarray(b)
    return min(np.abs(a - b).max(), np.abs(a + b).max()) < tol


# ------------------------------------------------------------------------------ gP3P
@pytest.mark.parametrize("central", [False, True])
def test_native_gp3p_matches_reference_candidates(central):
    rng = np.random.default_rng(11 + central)
    B = 500
    R = rotvec_to_matrix(rng.normal(0, 1.5, (B, 3)))
    t = rng.normal(size=(B, 3))
    X = rng.uniform(-2, 2, (B, 3, 3)) + [0, 0, 8]
    o = np.broadcast_to(rng.normal(size=(B, 1, 3)), (B, 3, 3)).copy() if central else rng.normal(0, 0.5, (B, 3, 3))
    d = np.einsum("bij,bkj->bki", R, X) + t[:, None] - o
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    rn, tn, vn = nat.gp3p_solve(np.ascontiguousarray(o), np.ascontiguousarray(d), np.ascontiguousarray(X))
    rr, tr, vr = gp3p(o, d, X)
    # the ground truth is among the native candidates
    Rm = np.asarray(gv.Rotor(rn).as_matrix())
    err = np.abs(Rm - R[:, None]).max((-1, -2)) + np.abs(tn - t[:, None]).max(-1)
    assert np.mean(np.where(vn, err, np.inf).min(-1) < 1e-8) >= 0.995
    # every reference candidate has a native twin (rare near-double roots aside)
    matched = total = 0
    for b in range(B):
        for s in np.nonzero(vr[b])[0]:
            total += 1
            dq = np.minimum(np.abs(rn[b] - rr[b, s]).max(-1), np.abs(rn[b] + rr[b, s]).max(-1))
            dt = np.abs(tn[b] - tr[b, s]).max(-1)
            matched += bool(np.any(vn[b] & (dq < 1e-7) & (dt < 1e-6 * (1 + np.abs(tr[b, s]).max()))))
    assert matched >= 0.99 * total
    assert np.sum(vn) <= np.sum(vr) * 1.01 + 5
    # invalid slots are finite placeholders
    assert np.all(np.isfinite(rn)) and np.all(np.isfinite(tn))


def test_native_gp3p_degenerate_sample():
    X = np.array([[[0.0, 0, 5], [1, 0, 5], [2, 0, 5]]])
    o = np.zeros((1, 3, 3))
    d = X / np.linalg.norm(X, axis=-1, keepdims=True)
    _, _, ok = nat.gp3p_solve(o, np.ascontiguousarray(d), X)
    assert not ok.any()


# ------------------------------------------------------------------------------ whole call
def _both(*args, **kw):
    est = gv.estimate_generalized_absolute_pose(*args, **kw)
    ref = _reference(lambda: gv.estimate_generalized_absolute_pose(*args, **kw))
    return est, ref


@pytest.mark.parametrize("ransac", [None, True])
def test_native_rig_exact_data_matches_reference(ransac):
    for seed in range(3):
        rng = np.random.default_rng(50 + seed)
        rig = _rig(rng)
        u, idx, X, R, t = _scene(rng, rig, 80)
        est, ref = _both(u, idx, X, rig, ransac=ransac)
        assert bool(est.success) and bool(ref.success)
        assert np.abs(np.asarray(est.rotor.as_matrix()) - R).max() < 1e-9
        assert np.abs(np.asarray(est.translation) - t).max() < 1e-8
        assert _rotor_close(est.rotor.components, ref.rotor.components, 1e-8)
        assert np.abs(np.asarray(est.translation) - np.asarray(ref.translation)).max() < 1e-8
        assert np.array_equal(np.asarray(est.inliers), np.asarray(ref.inliers))
        assert float(est.reprojection_rmse) < 1e-7


@pytest.mark.parametrize("frac", [0.0, 0.3, 0.6])
def test_native_rig_ransac_matches_reference(frac):
    for seed in range(3):
        rng = np.random.default_rng(70 + seed)
        rig = _rig(rng)
        u, idx, X, R, t = _scene(rng, rig, 150, noise=0.5, outliers=frac)
        opts = gv.RansacOptions(threshold=4.0, seed=seed)
        est, ref = _both(u, idx, X, rig, ransac=opts)
        assert int(est.status) == int(ref.status) == 0
        assert np.array_equal(np.asarray(est.inliers), np.asarray(ref.inliers))
        assert _rotor_close(est.rotor.components, ref.rotor.components, 1e-7)
        assert np.abs(np.asarray(est.translation) - np.asarray(ref.translation)).max() < 1e-6
        assert abs(float(est.reprojection_rmse) - float(ref.reprojection_rmse)) < 1e-6
        C, Cr = np.asarray(est.covariance), np.asarray(ref.covariance)
        assert np.abs(C - Cr).max() <= 1e-5 * np.abs(Cr).max()
        assert int(est.num_inliers) == int(ref.num_inliers)
        rep, rr = est.ransac_report, ref.ransac_report
        assert np.shape(rep.score) == np.shape(rr.score) == ()
        assert int(rep.num_iterations) == int(rr.num_iterations)
        assert abs(float(rep.chance_rate) - float(rr.chance_rate)) <= 1e-9


def test_native_rig_robust_loss_matches_reference():
    rng = np.random.default_rng(5)
    rig = _rig(rng)
    u, idx, X, R, t = _scene(rng, rig, 120, noise=1.0)
    for loss in ("huber", "cauchy"):
        est, ref = _both(u, idx, X, rig, loss=loss, loss_scale=2.0)
        assert bool(est.success) and bool(ref.success)
        assert _rotor_close(est.rotor.components, ref.rotor.components, 1e-7)
        assert np.abs(np.asarray(est.translation) - np.asarray(ref.translation)).max() < 1e-6


def test_native_rig_failures_match_reference():
    rng = np.random.default_rng(9)
    rig = _rig(rng)
    u, idx, X, R, t = _scene(rng, rig, 60)
    # collinear world points
    Xc = np.outer(np.linspace(-1, 1, 60), [1.0, 0.5, 0.2]) + [0, 0, 6]
    est, ref = _both(u, idx, Xc, rig)
    assert int(est.status) == int(ref.status) == Status.DEGENERATE
    assert not bool(est.success) and np.all(np.isfinite(est.rotor.components))
    # too few points
    est, ref = _both(u[:2], idx[:2], X[:2], rig, ransac=True)
    assert int(est.status) == int(ref.status) == Status.INSUFFICIENT_WEIGHT
    est, ref = _both(u[:3], idx[:3], X[:3], rig, ransac=True)
    assert int(est.status) == int(ref.status) == Status.TOO_FEW_INLIERS
    est, ref = _both(u[:3], idx[:3], X[:3], rig)
    assert int(est.status) == int(ref.status) == Status.DEGENERATE
    # pure noise: honest failure on both paths
    noise = rng.uniform([0, 0], [640, 480], (60, 2))
    est, ref = _both(noise, idx, X, rig, ransac=gv.RansacOptions(threshold=2.0))
    assert not bool(est.success) and not bool(ref.success)
    assert int(est.status) == int(ref.status)
    assert np.all(np.asarray(est.covariance) == 0) and np.all(np.isfinite(np.asarray(est.translation)))


def test_native_rig_bad_input_raises():
    rng = np.random.default_rng(2)
    rig = _rig(rng)
    u, idx, X, R, t = _scene(rng, rig, 30)
    bad = u.copy()
    bad[3, 0] = np.nan
    with pytest.raises(ShapeError, match="points2d"):
        gv.estimate_generalized_absolute_pose(bad, idx, X, rig)
    badX = X.copy()
    badX[0, 2] = np.inf
    with pytest.raises(ShapeError, match="points3d"):
        gv.estimate_generalized_absolute_pose(u, idx, badX, rig)
    with pytest.raises(ShapeError, match="camera_index"):
        gv.estimate_generalized_absolute_pose(u, np.where(idx == 0, 7, idx), X, rig)
    with pytest.raises(ShapeError, match="camera_index"):
        gv.estimate_generalized_absolute_pose(u, -np.ones_like(idx), X, rig)


# ------------------------------------------------------------------------------ focal
def _focal_both(*args, **kw):
    est = gv.estimate_absolute_pose_focal(*args, **kw)
    ref = _reference(lambda: gv.estimate_absolute_pose_focal(*args, **kw))
    return est, ref


def _same_focal(est, ref, tol_pose, tol_f):
    assert int(est.status) == int(ref.status)
    assert np.array_equal(np.asarray(est.inliers), np.asarray(ref.inliers))
    assert _rotor_close(est.rotor.components, ref.rotor.components, tol_pose)
    assert np.abs(np.asarray(est.translation) - np.asarray(ref.translation)).max() < tol_pose * 10
    assert abs(float(est.focal) - float(ref.focal)) <= tol_f * max(float(ref.focal), 1.0)


@pytest.mark.parametrize("planar", [False, True])
@pytest.mark.parametrize("ransac", [None, True])
def test_native_focal_exact_data_matches_reference(planar, ransac):
    for seed in range(3):
        rng = np.random.default_rng(400 + seed)
        u, X, R, t = _focal_scene(rng, 50, f=850.0, planar=planar)
        est, ref = _focal_both(u, X, [320, 240], ransac=ransac)
        assert bool(est.success) and bool(ref.success)
        assert abs(float(est.focal) - 850.0) < 1e-7
        assert np.abs(np.asarray(est.rotor.as_matrix()) - R).max() < 1e-9
        assert np.abs(np.asarray(est.translation) - t).max() < 1e-8
        _same_focal(est, ref, 1e-8, 1e-10)


@pytest.mark.parametrize("planar", [False, True])
@pytest.mark.parametrize("frac", [0.0, 0.3])
def test_native_focal_ransac_matches_reference(planar, frac):
    for seed in range(2):
        rng = np.random.default_rng(500 + seed)
        u, X, R, t = _focal_scene(rng, 100, f=900.0, planar=planar, noise=1.0, outliers=frac)
        opts = gv.RansacOptions(threshold=4.0, seed=seed)
        est, ref = _focal_both(u, X, [320, 240], ransac=opts)
        assert int(est.status) == 0
        _same_focal(est, ref, 1e-7, 1e-8)
        C, Cr = np.asarray(est.covariance), np.asarray(ref.covariance)
        assert np.abs(C - Cr).max() <= 1e-5 * np.abs(Cr).max()
        assert abs(float(est.focal_variance) - float(ref.focal_variance)) <= 1e-5 * float(ref.focal_variance)
        assert int(est.ransac_report.num_iterations) == int(ref.ransac_report.num_iterations)


def test_native_focal_failures_and_bad_input():
    rng = np.random.default_rng(3)
    u, X, R, t = _focal_scene(rng, 40)
    est, ref = _focal_both(u[:5], X[:5], [320, 240])
    assert int(est.status) == int(ref.status) == Status.INSUFFICIENT_WEIGHT
    Xc = np.outer(np.linspace(-1, 1, 40), [1.0, 0.5, 0.2]) + [0, 0, 6]
    est, ref = _focal_both(u, Xc, [320, 240], ransac=True)
    assert int(est.status) == int(ref.status) == Status.DEGENERATE and est.ransac_report is None
    noise = rng.uniform([0, 0], [640, 480], (40, 2))
    est, ref = _focal_both(noise, X, [320, 240], ransac=gv.RansacOptions(threshold=2.0))
    assert not bool(est.success) and not bool(ref.success) and int(est.status) == int(ref.status)
    assert float(est.focal) == 0.0 and np.all(np.asarray(est.covariance) == 0)
    bad = u.copy()
    bad[0, 1] = np.inf
    with pytest.raises(ShapeError, match="points2d"):
        gv.estimate_absolute_pose_focal(bad, X, [320, 240])


# ------------------------------------------------------------------------------ hard regimes
def _central_rig(num=3):
    K = np.array([[600.0, 0, 320], [0, 600, 240], [0, 0, 1]])
    pairs = []
    for j in range(num):
        T = np.eye(4)
        T[:3, :3] = rotvec_to_matrix(np.array([0.0, 0.3 * j, 0.0]))
        pairs.append((K, T))  # every camera centre at the rig origin
    return gv.Rig.from_pairs(pairs)


@pytest.mark.parametrize("case", ["central", "half_turn", "far_offset", "float32"])
def test_native_rig_hard_regimes_match_reference(case):
    rng = np.random.default_rng({"central": 1, "half_turn": 2, "far_offset": 3, "float32": 4}[case])
    rig = _central_rig() if case == "central" else _rig(rng)
    u, idx, X, R, t = _scene(rng, rig, 100, noise=0.3)
    if case == "half_turn":  # rig_from_world a rotation by pi: re-express the same scene
        F = rotvec_to_matrix(np.array([0.0, 0.0, np.pi]))
        X, R = X @ F.T, R @ F.T  # R X = (R F^T)(F X)
    if case == "far_offset":
        off = np.array([1e4, -2e4, 5e3])
        X, t = X + off, t - R @ off
    if case == "float32":
        u, X = u.astype(np.float32), X.astype(np.float32)
    est, ref = _both(u, idx, X, rig, ransac=gv.RansacOptions(threshold=3.0))
    assert bool(est.success) and bool(ref.success)
    assert np.array_equal(np.asarray(est.inliers), np.asarray(ref.inliers))
    tol = 1e-6 if case != "far_offset" else 1e-5
    assert _rotor_close(est.rotor.components, ref.rotor.components, tol)
    scale_t = 1 + np.abs(np.asarray(ref.translation)).max()
    assert np.abs(np.asarray(est.translation) - np.asarray(ref.translation)).max() < tol * scale_t
    Re = np.asarray(est.rotor.as_matrix())
    assert np.degrees(np.arccos(np.clip((np.trace(Re.T @ R) - 1) / 2, -1, 1))) < 0.1


def test_native_public_calls_make_no_numpy_pass_over_the_points():
    from test_native_pnp import _numpy_passes

    rng = np.random.default_rng(8)
    rig = _rig(rng)
    n = 200
    u, idx, X, R, t = _scene(rng, rig, n, noise=0.5, outliers=0.2)
    uf, Xf, _, _ = _focal_scene(rng, n, noise=0.5)
    calls = {
        "rig": lambda: gv.estimate_generalized_absolute_pose(u, idx, X, rig, ransac=True),
        "rig_ls": lambda: gv.estimate_generalized_absolute_pose(u, idx, X, rig),
        "focal": lambda: gv.estimate_absolute_pose_focal(uf, Xf, [320, 240], ransac=True),
    }
    for name, fn in calls.items():
        assert bool(fn().success)  # warm (imports, the rig's cached blocks)
        assert _numpy_passes(fn, n) == [], name
    set_native_enabled(False)
    try:  # the detector is not blind: the reference path makes such passes
        assert _numpy_passes(calls["rig"], n)
    finally:
        set_native_enabled(True)


# ------------------------------------------------------------------------------ properties
from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

_unit = st.floats(-1.0, 1.0, allow_nan=False)


@settings(max_examples=60)
@given(rv=st.tuples(_unit, _unit, _unit), angle=st.floats(0.0, np.pi), spread=st.sampled_from([0.0, 1e-3, 0.5, 3.0]),
       offset=st.sampled_from([0.0, 1e3, 1e5]), seed=st.integers(0, 2**31 - 1))
def test_native_gp3p_properties(rv, angle, spread, offset, seed):
    """Every native candidate puts the three points on their rays at positive depth (no
    spurious solution), over rotations up to pi, central to wide rigs and far scenes; on a
    well-conditioned sample the ground truth is among them."""
    rng = np.random.default_rng(seed)
    axis = np.asarray(rv, dtype=np.float64)
    axis = axis / n if (n := np.linalg.norm(axis)) > 1e-6 else np.array([0.0, 0.0, 1.0])
    R = rotvec_to_matrix(angle * axis)
    X = rng.uniform(-2, 2, (3, 3)) + [0, 0, 8] + offset
    t = -R @ (np.array([0.0, 0.0, 0.0]) + offset) + rng.normal(0, 0.3, 3)
    o = rng.normal(0, spread, (3, 3)) if spread > 0 else np.zeros((3, 3))
    d = X @ R.T + t - o
    assume_ok = np.all(np.linalg.norm(d, axis=-1) > 1e-6)
    d = d / np.linalg.norm(d, axis=-1, keepdims=True)
    rot, tt, ok = nat.gp3p_solve(o[None], np.ascontiguousarray(d[None]), np.ascontiguousarray(X[None]))
    rot, tt, ok = rot[0], tt[0], ok[0]
    assert np.all(np.isfinite(rot)) and np.all(np.isfinite(tt))
    assert np.allclose(np.linalg.norm(rot, axis=-1), 1.0, atol=1e-12)
    Rm = np.asarray(gv.Rotor(rot).as_matrix())
    scale = 1.0 + np.abs(X).max()
    for s in np.nonzero(ok)[0]:
        res = X @ Rm[s].T + tt[s] - o
        along = np.sum(res * d, -1)
        perp = np.linalg.norm(res - along[:, None] * d, axis=-1)
        assert np.all(along > 0)
        assert perp.max() < 1e-6 * scale
    # the ground truth, where the sample is well conditioned (triangle and rays not degenerate)
    tri = np.linalg.norm(np.cross(X[1] - X[0], X[2] - X[0])) / np.linalg.norm(X[1] - X[0]) ** 2
    if assume_ok and tri > 0.05 and offset == 0.0:
        err = np.abs(Rm - R).max((-1, -2)) + np.abs(tt - t).max(-1) / scale
        assert np.any(ok & (err < 1e-6))


def _projected_rig_scene(rng, rig, n):
    """n points seen by the rig's 4 cameras through their own models (distortion included):
    (pixels, camera index, world points, R, t) of rig_from_world (R, t)."""
    R = rotvec_to_matrix(rng.normal(0, 0.5, 3))
    t = rng.normal(0, 1.0, 3)
    idx = rng.integers(0, 4, n)
    Rj, tj = rig._matrices()
    xc = rng.uniform([-2, -1.5, 4], [2, 1.5, 10], (n, 3))
    X = (np.einsum("nji,nj->ni", Rj[idx], xc - tj[idx]) - t) @ R
    u = np.empty((n, 2))
    for j in range(4):
        g = idx == j
        u[g] = np.asarray(rig.cameras[j].project(xc[g]))
    return u, idx, X, R, t


def test_native_rig_distorted_cameras_match_reference():
    rng = np.random.default_rng(31)
    base = _rig(rng)
    cams = [gv.Camera(fx=600.0, fy=600.0, cx=320.0, cy=240.0, k1=-0.08, k2=0.01, p1=1e-3),
            gv.Camera(fx=600.0, fy=600.0, cx=320.0, cy=240.0)] * 2
    pairs = [(cams[j], gv.Pose(base.cam_from_rig.rotor[j], base.cam_from_rig.translation[j])) for j in range(4)]
    rig = gv.Rig.from_pairs(pairs)
    u, idx, X, R, t = _projected_rig_scene(rng, rig, 120)
    u[:20] = rng.uniform([0, 0], [640, 480], (20, 2))
    est, ref = _both(u, idx, X, rig, ransac=gv.RansacOptions(threshold=2.0))
    assert bool(est.success) and bool(ref.success)
    assert np.array_equal(np.asarray(est.inliers), np.asarray(ref.inliers))
    assert np.abs(np.asarray(est.rotor.as_matrix()) - R).max() < 1e-8
    assert _rotor_close(est.rotor.components, ref.rotor.components, 1e-8)
    assert np.abs(np.asarray(est.translation) - np.asarray(ref.translation)).max() < 1e-8


def test_rig_with_thin_prism_camera_takes_the_reference_path():
    """A thin-prism camera has a 26-number parameter block, which the rig kernel does not
    read: the call falls back to the reference path and still recovers the pose."""
    rng = np.random.default_rng(32)
    base = _rig(rng)
    cams = [gv.Camera(fx=600.0, fy=600.0, cx=320.0, cy=240.0, k1=-0.05, s1=2e-3, s3=-1e-3),
            gv.Camera(fx=600.0, fy=600.0, cx=320.0, cy=240.0)] * 2
    rig = gv.Rig.from_pairs([(cams[j], gv.Pose(base.cam_from_rig.rotor[j], base.cam_from_rig.translation[j]))
                             for j in range(4)])
    assert rig._native_blocks is None
    u, idx, X, R, t = _projected_rig_scene(rng, rig, 80)
    est = gv.estimate_generalized_absolute_pose(u, idx, X, rig)
    assert bool(est.success)
    assert np.abs(np.asarray(est.rotor.as_matrix()) - R).max() < 1e-8
    assert np.abs(np.asarray(est.translation) - t).max() < 1e-8
