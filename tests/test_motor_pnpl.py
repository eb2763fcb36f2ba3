"""PnPL (estimate_absolute_pose with lines2d / lines3d): exact on noise-free data, robust to
outliers, compared with PoseLib's estimate_absolute_pose_pnpl on the same problems."""

from __future__ import annotations

import numpy as np
import pytest

import gavision as gv
from gavision import Camera, RansacOptions, Rotor, Status
from gavision.errors import ShapeError

CAM = Camera(fx=800.0, fy=800.0, cx=320.0, cy=240.0)


def _problem(rng, N=100, M=20, noise=1.0, out=0.3):
    R = Rotor.from_rotvec(rng.normal(size=3) * 0.5)
    t = np.r_[rng.normal(size=2) * 0.5, 6.0]
    X = rng.uniform(-2, 2, (N, 3))
    L = rng.uniform(-2, 2, (M, 2, 3))
    u = np.asarray(CAM.project(R.apply(X) + t)) + noise * rng.normal(size=(N, 2))
    pe = np.asarray(CAM.project(R.apply(L) + t))
    s = rng.uniform(-0.3, 0.3, (M, 2, 1))  # observed segments: other pixels of the same line
    ul = pe + s * (pe[:, 1:] - pe[:, :1]) * np.array([1, -1])[None, :, None]
    ul = ul + noise * rng.normal(size=(M, 2, 2))
    k, kl = int(out * N), int(out * M)
    u[:k] = rng.uniform([0, 0], [640, 480], (k, 2))
    ul[:kl] = rng.uniform([0, 0], [640, 480], (kl, 2, 2))
    return R, t, u, X, ul, L


def _err(rc, tt, R, t):
    return float(np.degrees((Rotor(rc) * R.inv()).magnitude())), float(np.linalg.norm(tt - t))


def test_noise_free_exact_and_line_geometry(rng):
    R, t, u, X, ul, L = _problem(rng, N=8, M=5, noise=0.0, out=0.0)
    est = gv.estimate_absolute_pose(u, X, CAM, lines2d=ul, lines3d=L)
    assert bool(est.success)
    a, d = _err(est.rotor.components, est.translation, R, t)
    assert a < 1e-9 and d < 1e-9
    # lines pin the pose where points alone (3, the minimal set: ambiguous) cannot
    est3 = gv.estimate_absolute_pose(u[:3], X[:3], CAM, lines2d=ul, lines3d=L)
    a, d = _err(est3.rotor.components, est3.translation, R, t)
    assert bool(est3.success) and a < 1e-8 and d < 1e-8


def test_matches_or_beats_poselib_pnpl(rng):
    poselib = pytest.importorskip("poselib")
    cd = {"model": "PINHOLE", "width": 640, "height": 480, "params": [800.0, 800.0, 320.0, 240.0]}
    ours, theirs = [], []
    for k in range(8):
        R, t, u, X, ul, L = _problem(rng)
        est = gv.estimate_absolute_pose(u, X, CAM, lines2d=ul, lines3d=L,
                                        ransac=RansacOptions(threshold=4.0, seed=k))
        assert bool(est.success)
        assert not np.any(est.inliers[:30] & (np.linalg.norm(
            np.asarray(CAM.project(R.apply(X[:30]) + t)) - u[:30], axis=-1) > 8.0))
        pose, _ = poselib.estimate_absolute_pose_pnpl(u, X, ul[:, 0], ul[:, 1], L[:, 0], L[:, 1], cd,
                                                      {"max_reproj_error": 4.0}, {})
        q = np.asarray(pose.q)
        ours.append(_err(est.rotor.components, est.translation, R, t))
        theirs.append(_err(np.r_[q[0], -q[1:]], np.asarray(pose.t), R, t))
    ours, theirs = np.median(ours, axis=0), np.median(theirs, axis=0)
    # same data, same threshold: no worse than PoseLib's median (10 % slack for 8 problems)
    assert ours[0] <= 1.1 * theirs[0] and ours[1] <= 1.1 * theirs[1]


def test_errors_and_failure(rng):
    R, t, u, X, ul, L = _problem(rng, N=6, M=3, noise=0.0, out=0.0)
    with pytest.raises(ShapeError, match="lines2d"):
        gv.estimate_absolute_pose(u, X, CAM, lines2d=ul[..., 0], lines3d=L)
    with pytest.raises(ShapeError, match="lines3d"):
        gv.estimate_absolute_pose(u, X, CAM, lines2d=ul, lines3d=L[:2])
    with pytest.raises(ShapeError, match="both"):
        gv.estimate_absolute_pose(u, X, CAM, lines2d=ul)
    with pytest.raises(ShapeError, match="at least 3"):
        gv.estimate_absolute_pose(u[:1], X[:1], CAM, lines2d=ul[:1], lines3d=L[:1])
    L2 = L.copy()
    L2[0, 1] = L2[0, 0]
    with pytest.raises(ShapeError, match="coincide"):
        gv.estimate_absolute_pose(u, X, CAM, lines2d=ul, lines3d=L2)
    # pure noise with RANSAC: too few inliers, finite values
    est = gv.estimate_absolute_pose(rng.uniform(0, 640, (40, 2)), rng.uniform(-2, 2, (40, 3)) + [0, 0, 6],
                                    CAM, lines2d=rng.uniform(0, 640, (5, 2, 2)),
                                    lines3d=rng.uniform(-2, 2, (5, 2, 3)),
                                    ransac=RansacOptions(threshold=1.0, min_inliers=20, max_iterations=200))
    assert not bool(est.success) and int(est.status) in (Status.TOO_FEW_INLIERS, Status.BEHIND_CAMERA)
    assert np.all(np.isfinite(est.translation))


def test_pnpl_batch_matches_problem_by_problem_and_offsets():
    """Counter-based samples: problem k of a batch is problem 0 with problem_offset k."""
    from gavision import Camera, RansacOptions, Rotor, estimate_absolute_pose

    rng = np.random.default_rng(3)
    cam = Camera(fx=800.0, fy=800.0, cx=320.0, cy=240.0)
    R = Rotor.from_rotvec(rng.normal(size=(3, 3)) * 0.3)
    t = np.c_[rng.normal(size=(3, 2)) * 0.3, np.full(3, 6.0)]
    X, L = rng.uniform(-2, 2, (3, 30, 3)), rng.uniform(-2, 2, (3, 6, 2, 3))
    u = np.asarray(cam.project(R[:, None].apply(X) + t[:, None])) + 0.5 * rng.normal(size=(3, 30, 2))
    ul = np.asarray(cam.project(R[:, None, None].apply(L) + t[:, None, None]))
    u[:, :5] = rng.uniform([0, 0], [640, 480], (3, 5, 2))
    opts = RansacOptions(threshold=4.0, seed=7)
    batch = estimate_absolute_pose(u, X, cam, lines2d=ul, lines3d=L, ransac=opts)
    for k in range(3):
        one = estimate_absolute_pose(u[k], X[k], cam, lines2d=ul[k], lines3d=L[k],
                                     ransac=RansacOptions(threshold=4.0, seed=7, problem_offset=k))
        np.testing.assert_allclose(batch.translation[k], one.translation, atol=1e-12)
        np.testing.assert_array_equal(batch.inliers[k], one.inliers)
    assert np.all(batch.success) and not np.any(batch.inliers[:, :5])


def test_pnpl_native_and_reference_agree():
    """The native PnPL RANSAC against the numpy / array-API reference (native off): the
    same inliers, poses to the tolerance the two refinement costs allow."""
    from gavision import Camera, RansacOptions, Rotor, estimate_absolute_pose
    from gavision.kernels import dispatch

    rng = np.random.default_rng(4)
    cam = Camera(fx=700.0, fy=720.0, cx=320.0, cy=240.0, k1=-0.05, p1=1e-3)  # distorted
    R, t = Rotor.from_rotvec([0.2, -0.1, 0.3]), np.array([0.1, -0.2, 6.0])
    X, L = rng.uniform(-2, 2, (60, 3)), rng.uniform(-2, 2, (10, 2, 3))
    u = np.asarray(cam.project(R.apply(X) + t)) + 0.5 * rng.normal(size=(60, 2))
    ul = np.asarray(cam.project(R.apply(L) + t)) + 0.5 * rng.normal(size=(10, 2, 2))
    u[:12] = rng.uniform([0, 0], [640, 480], (12, 2))
    opts = RansacOptions(threshold=3.0, seed=2)
    fast = estimate_absolute_pose(u, X, cam, lines2d=ul, lines3d=L, ransac=opts)
    dispatch.set_native_enabled(False)
    try:
        ref = estimate_absolute_pose(u, X, cam, lines2d=ul, lines3d=L, ransac=opts)
    finally:
        dispatch.set_native_enabled(True)
    assert bool(fast.success) and bool(ref.success)
    np.testing.assert_array_equal(fast.inliers, ref.inliers)
    # native: exact reprojection LM; reference: depth-reweighted point-to-plane (a first-order
    # pixel cost): the same optimum to the noise's second order
    np.testing.assert_allclose(fast.translation, ref.translation, atol=2e-3)
    assert fast.rotor.approx_equal(ref.rotor, atol=2e-4)
    assert not np.any(fast.inliers[:12])
