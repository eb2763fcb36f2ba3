"""Two-view against the peers (OpenCV, PoseLib, pycolmap) and the front ends
(gavision.cv_two_view, gavision.colmap_two_view) against the functions they mimic."""

from __future__ import annotations

import numpy as np
import pytest

import gavision as gv
from gavision import colmap_two_view as gcm
from gavision import cv_two_view as gcv
from gavision.solvers.essential5 import relative_pose_five_point
from gavision.solvers.triangulate import skew
from test_two_view import K, make_pair, normalised, rot_err_deg, t_err_deg

cv2 = pytest.importorskip("cv2")


def _unit(x):
    return x / np.linalg.norm(x, axis=-1, keepdims=True)


def _rot_deg(Ra, Rb):
    c = (np.trace(Ra @ Rb.T) - 1.0) / 2.0
    return np.degrees(np.arccos(np.clip(c, -1.0, 1.0)))


# ------------------------------------------------------------------------------------ PoseLib
def test_five_point_solution_set_matches_poselib():
    """Same number of cheirality-valid solutions as PoseLib's relpose_5pt; every PoseLib
    solution that satisfies the five epipolar constraints (to 1e-10) is one of ours, and
    ours all satisfy them to 1e-12 (PoseLib's spurious roots are sometimes less precise:
    residuals up to 1e-2 were seen, where ours stay at 1e-16)."""
    poselib = pytest.importorskip("poselib")
    u1, u2, R, t, X = make_pair(150, 5, 30)
    b1, b2 = _unit(normalised(u1)), _unit(normalised(u2))
    Rs, ts, v = relative_pose_five_point(b1, b2)
    same_count = 0
    for i in range(150):
        theirs = [(np.asarray(p.R), _unit(np.asarray(p.t))) for p in poselib.relpose_5pt(b1[i], b2[i])]
        mine = [(Rs[i, k], ts[i, k]) for k in np.flatnonzero(v[i])]

        def res(sol):
            return np.abs(np.einsum("ni,ij,nj->n", b2[i], skew(sol[1]) @ sol[0], b1[i])).max()

        assert all(res(m) < 1e-12 for m in mine)
        for th in theirs:
            if res(th) < 1e-10:
                assert any(np.abs(th[0] - m[0]).max() < 1e-6 and np.abs(th[1] - m[1]).max() < 1e-6 for m in mine)
        same_count += len(theirs) == len(mine)
    assert same_count >= 148


def test_relative_pose_accuracy_vs_poselib_and_opencv():
    poselib = pytest.importorskip("poselib")
    P = 12
    u1, u2, R, t, X = make_pair(P, 150, 31, noise=1.0, outliers=0.3)
    est = gv.estimate_relative_pose(u1, u2, K, ransac=gv.RansacOptions(threshold=2.0, seed=4))
    ours_r = rot_err_deg(est.rotor, R)
    ours_t = t_err_deg(est.translation, t)
    cam = {"model": "PINHOLE", "width": 640, "height": 480, "params": [K[0, 0], K[1, 1], K[0, 2], K[1, 2]]}
    pl_r, pl_t, cv_r, cv_t = [], [], [], []
    for i in range(P):
        pose, info = poselib.estimate_relative_pose(u1[i], u2[i], cam, cam, {"max_epipolar_error": 2.0})
        pl_r.append(_rot_deg(np.asarray(pose.R), R[i]))
        pl_t.append(np.degrees(np.arccos(np.clip(_unit(np.asarray(pose.t)) @ t[i], -1, 1))))
        E, m = cv2.findEssentialMat(u1[i], u2[i], K, cv2.RANSAC, 0.999, 2.0)
        _, Rc, tc, _ = cv2.recoverPose(E[:3], u1[i], u2[i], K, mask=m)
        cv_r.append(_rot_deg(Rc, R[i]))
        cv_t.append(np.degrees(np.arccos(np.clip(tc.ravel() @ t[i], -1, 1))))
    assert est.success.all()
    # at least as accurate as the best peer's median (small slack for the RANSAC draw)
    assert np.median(ours_r) <= 1.1 * min(np.median(pl_r), np.median(cv_r))
    assert np.median(ours_t) <= 1.1 * min(np.median(pl_t), np.median(cv_t))


# ----------------------------------------------------------------------------------- pycolmap
def test_relative_pose_agrees_with_pycolmap_and_front_end():
    pycolmap = pytest.importorskip("pycolmap")
    u1, u2, R, t, X = make_pair(1, 120, 32, noise=0.5)
    cam = pycolmap.Camera(model="PINHOLE", width=640, height=480, params=[K[0, 0], K[1, 1], K[0, 2], K[1, 2]])
    opts = pycolmap.RANSACOptions()
    opts.max_error = 2.0
    theirs = pycolmap.estimate_relative_pose(cam, u1[0], cam, u2[0], opts)
    mine = gcm.estimate_relative_pose(cam, u1[0], cam, u2[0], opts)
    assert set(mine) >= {"cam2_from_cam1", "num_inliers", "inlier_mask", "success"}
    assert mine["success"] and mine["inlier_mask"].shape == (120,)
    Rt = np.asarray(theirs["cam2_from_cam1"].rotation.matrix())
    Rm = np.asarray(mine["cam2_from_cam1"].rotor.as_matrix())
    assert _rot_deg(Rm, Rt) < 0.2 and _rot_deg(Rm, R[0]) < 0.3
    tt = _unit(np.asarray(theirs["cam2_from_cam1"].translation))
    assert np.degrees(np.arccos(np.clip(tt @ mine["cam2_from_cam1"].translation, -1, 1))) < 1.0
    rig = mine["cam2_from_cam1"].to_pycolmap()
    assert np.abs(np.asarray(rig.rotation.matrix()) - Rm).max() < 1e-12
    ess = gcm.estimate_essential_matrix(u1[0], u2[0], cam, cam, {"threshold": 2.0})
    E = ess["E"]
    assert np.abs(E / np.linalg.norm(E) - np.sign(np.sum(E * (skew(t[0]) @ R[0]))) * skew(t[0]) @ R[0]
                  / np.linalg.norm(skew(t[0]) @ R[0])).max() < 0.02


def test_homography_agrees_with_pycolmap_and_opencv():
    pycolmap = pytest.importorskip("pycolmap")
    u1, u2, R, t, X = make_pair(1, 100, 33, planar=True, noise=0.5, outliers=0.3)
    opts = pycolmap.RANSACOptions()
    opts.max_error = 2.0
    theirs = pycolmap.estimate_homography_matrix(u1[0], u2[0], opts)
    mine = gcm.estimate_homography_matrix(u1[0], u2[0], opts)
    Hc, mc = cv2.findHomography(u1[0], u2[0], cv2.RANSAC, 2.0)
    Hg, mg = gcv.findHomography(u1[0], u2[0], gcv.RANSAC, 2.0)
    assert mg.shape == mc.shape and mg.dtype == mc.dtype and Hg.dtype == Hc.dtype
    assert Hg[2, 2] == 1.0
    # ground-truth transfer of the inliers (not of the outliers)
    inl = np.arange(100) >= 30

    def transfer(H):
        q = np.concatenate([u1[0], np.ones((100, 1))], 1) @ H.T
        return np.linalg.norm(q[:, :2] / q[:, 2:] - u2[0], axis=1)

    # a noise-free target: the true homography's transfer of the clean points
    u1c, u2c, *_ = make_pair(1, 100, 33, planar=True)
    Htrue = gv.estimate_homography(u1c[0], u2c[0]).matrix

    def gt_err(H):
        q = np.concatenate([u1c[0], np.ones((100, 1))], 1) @ H.T
        qt = np.concatenate([u1c[0], np.ones((100, 1))], 1) @ Htrue.T
        return np.median(np.linalg.norm(q[:, :2] / q[:, 2:] - qt[:, :2] / qt[:, 2:], axis=1))

    assert gt_err(Hg) <= 1.1 * min(gt_err(Hc), gt_err(np.asarray(theirs["H"])))
    assert mine["success"] and abs(mine["num_inliers"] - theirs["num_inliers"]) <= 5
    assert (mg.ravel()[inl] == 1).mean() > 0.9 and (mg.ravel()[~inl] == 1).mean() < 0.1
    assert np.median(transfer(Hg)[inl]) < 1.0


# ------------------------------------------------------------------------------------- OpenCV
def test_find_essential_and_recover_pose_front_ends_match_opencv():
    u1, u2, R, t, X = make_pair(1, 80, 34, noise=0.3)
    Ec, mc = cv2.findEssentialMat(u1[0], u2[0], K, cv2.RANSAC, 0.999, 1.0)
    Eg, mg = gcv.findEssentialMat(u1[0], u2[0], K, gcv.RANSAC, 0.999, 1.0)
    assert Eg.shape == (3, 3) and Eg.dtype == np.float64 and mg.shape == mc.shape and mg.dtype == np.uint8
    assert min(np.abs(Eg - Ec[:3] / np.linalg.norm(Ec[:3])).max(), np.abs(Eg + Ec[:3] / np.linalg.norm(Ec[:3])).max()) < 0.02
    nc, Rc, tc, mrc = cv2.recoverPose(Ec[:3], u1[0], u2[0], K, mask=mc)
    ng, Rg, tg, mrg = gcv.recoverPose(Ec[:3], u1[0], u2[0], K, mask=mc)
    assert ng == nc and np.abs(Rg - Rc).max() < 1e-9 and np.abs(tg - tc).max() < 1e-9
    assert tg.shape == (3, 1) and mrg.dtype == np.uint8 and set(np.unique(mrg)) <= {0, 1}
    assert set(np.unique(gcv.recoverPose(Ec[:3], u1[0], u2[0], K)[3])) <= {0, 255}
    np.testing.assert_array_equal(mrg, mrc)
    # (N, 1, 2) float32 input, as OpenCV users pass it
    Eg2, _ = gcv.findEssentialMat(u1[0].astype(np.float32)[:, None], u2[0].astype(np.float32)[:, None], K)
    assert Eg2.shape == (3, 3)
    _, Rg2, _, _ = gcv.recoverPose(Eg, u1[0], u2[0], K)
    assert _rot_deg(Rg2, R[0]) < 0.3


def test_decompose_homography_matches_opencv_solution_set():
    u1, u2, R, t, X = make_pair(5, 40, 35, planar=True)
    for i in range(5):
        H, _ = cv2.findHomography(u1[i], u2[i])
        nc, Rc, tc, nrc = cv2.decomposeHomographyMat(H, K)
        ng, Rg, tg, nrg = gcv.decomposeHomographyMat(H, K)
        assert ng == nc == 4
        assert Rg[0].shape == (3, 3) and tg[0].shape == (3, 1) and nrg[0].shape == (3, 1)
        for a, b, c in zip(Rc, tc, nrc):
            assert any(np.abs(a - x).max() < 1e-6 and np.abs(b - y).max() < 1e-6 and np.abs(c - z).max() < 1e-6
                       for x, y, z in zip(Rg, tg, nrg))


def test_find_fundamental_front_end_matches_opencv():
    u1, u2, R, t, X = make_pair(1, 60, 36, noise=0.2)
    Fc, mc = cv2.findFundamentalMat(u1[0], u2[0], cv2.FM_8POINT)
    Fg, mg = gcv.findFundamentalMat(u1[0], u2[0], gcv.FM_8POINT)
    assert Fg.shape == (3, 3) and Fg[2, 2] == pytest.approx(1.0) and mg.shape == mc.shape
    # OpenCV's 8-point is the plain normalised 8-point; ours adds the Sampson reweighting,
    # so compare Sampson costs: ours must not be worse
    def sampson(F):
        q1 = np.concatenate([u1[0], np.ones((60, 1))], 1)
        q2 = np.concatenate([u2[0], np.ones((60, 1))], 1)
        from gavision.two_view import sampson_errors

        return np.sqrt(np.mean(sampson_errors(F, q1, q2) ** 2))

    assert sampson(Fg) <= sampson(Fc) * 1.0001
    F7c, _ = cv2.findFundamentalMat(u1[0, :7], u2[0, :7], cv2.FM_7POINT)
    F7g, m7 = gcv.findFundamentalMat(u1[0, :7], u2[0, :7], gcv.FM_7POINT)
    assert F7g.shape == F7c.shape
    for k in range(F7c.shape[0] // 3):
        A = F7c[3 * k:3 * k + 3]
        assert any(np.abs(A - F7g[3 * j:3 * j + 3]).max() < 1e-6 * np.abs(A).max() for j in range(F7g.shape[0] // 3))
    Fr, mr = gcv.findFundamentalMat(u1[0], u2[0], gcv.FM_RANSAC, 1.0)
    assert mr.shape == (60, 1) and mr.sum() > 50


def test_triangulate_points_front_end_matches_opencv():
    u1, u2, R, t, X = make_pair(1, 30, 37, noise=0.3)
    P1 = K @ np.eye(3, 4)
    P2 = K @ np.concatenate([R[0], t[0][:, None]], 1)
    Xc = cv2.triangulatePoints(P1, P2, u1[0].T, u2[0].T)
    Xg = gcv.triangulatePoints(P1, P2, u1[0].T, u2[0].T)
    assert Xg.shape == Xc.shape == (4, 30) and Xg.dtype == Xc.dtype
    assert np.abs(Xg[:3] / Xg[3] - Xc[:3] / Xc[3]).max() < 1e-6
    Xf = gcv.triangulatePoints(P1, P2, u1[0].T.astype(np.float32), u2[0].T.astype(np.float32))
    assert Xf.dtype == np.float32
    # the optimal method is at least as close to the truth as OpenCV's linear one
    tri = gv.triangulate_points(u1[0], u2[0], gv.Rotor.from_matrix(R[0]), t[0], K)
    e_opt = np.median(np.linalg.norm(tri.points3d - X[0], axis=-1))
    e_cv = np.median(np.linalg.norm((Xc[:3] / Xc[3]).T - X[0], axis=-1))
    assert e_opt <= 1.05 * e_cv


def test_front_end_validation():
    with pytest.raises(gv.ShapeError, match="points1"):
        gcv.findEssentialMat(np.zeros((10, 3)), np.zeros((10, 3)), K)
    with pytest.raises(gv.OptionError, match="method"):
        gcv.findEssentialMat(np.zeros((10, 2)), np.zeros((10, 2)), K, method=0)
    with pytest.raises(gv.ShapeError, match="cameraMatrix"):
        gcv.findEssentialMat(np.zeros((10, 2)), np.zeros((10, 2)), np.eye(4))
    with pytest.raises(gv.ShapeError, match="srcPoints"):
        gcv.findHomography(np.zeros((3, 2)), np.zeros((3, 2)))
    with pytest.raises(gv.OptionError, match="options"):
        gcm.estimate_homography_matrix(np.zeros((10, 2)), np.zeros((10, 2)), options=3)
    # honest failure in the OpenCV shape: no homography from collinear points
    line = np.stack([np.linspace(0, 100, 10), np.linspace(0, 50, 10)], -1)
    H, m = gcv.findHomography(line, line + 1.0, gcv.RANSAC, 1.0)
    assert H is None and m.shape == (10, 1) and m.sum() == 0
