"""gavision.cv two-view overloads against cv2 on OpenCV's real chessboard stereo pairs
(left/right 9 x 6 corners from opencv-doc): same arguments, layouts and return types, and
the same geometry to a tolerance."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

cv2 = pytest.importorskip("cv2")

import gavision as gv  # noqa: E402
from gavision import cv as gcv  # noqa: E402

DATA = Path("/usr/share/doc/opencv-doc/examples/data")
PAIRS = ("01", "02", "03", "04", "06", "07")


def _corners(path):
    img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if img is None:
        return None
    ok, c = cv2.findChessboardCorners(img, (9, 6))
    if not ok:
        return None
    c = cv2.cornerSubPix(img, c, (11, 11), (-1, -1), (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 30, 1e-3))
    return c.reshape(-1, 2).astype(np.float64), img.shape[::-1]


@pytest.fixture(scope="module")
def stereo():
    if not (DATA / "left01.jpg").exists() or not (DATA / "right01.jpg").exists():
        pytest.skip("opencv-doc sample data not installed")
    obj = np.zeros((54, 3), np.float32)
    obj[:, :2] = np.mgrid[0:9, 0:6].T.reshape(-1, 2) * 25.0
    L, Rt = [], []
    size = None
    for k in PAIRS:
        a, b = _corners(DATA / f"left{k}.jpg"), _corners(DATA / f"right{k}.jpg")
        if a is None or b is None:
            continue
        L.append(a[0])
        Rt.append(b[0])
        size = a[1]
    objs = [obj] * len(L)
    _, K1, d1, _, _ = cv2.calibrateCamera(objs, [x.astype(np.float32) for x in L], size, None, None)
    _, K2, d2, _, _ = cv2.calibrateCamera(objs, [x.astype(np.float32) for x in Rt], size, None, None)
    # the rig's rotation (right_from_left) by stereoCalibrate: the reference
    out = cv2.stereoCalibrate(objs, [x.astype(np.float32) for x in L], [x.astype(np.float32) for x in Rt],
                              K1, d1, K2, d2, size, flags=cv2.CALIB_FIX_INTRINSIC)
    Rrig, trig = out[5], out[6].reshape(-1)
    return L, Rt, K1, d1.reshape(-1), K2, d2.reshape(-1), Rrig, trig / np.linalg.norm(trig)


def _angle(R1, R2):
    return np.degrees(np.arccos(np.clip((np.trace(R1.T @ R2) - 1) / 2, -1, 1)))


def test_find_essential_two_cameras_and_recover_pose_points_form(stereo):
    L, Rt, K1, d1, K2, d2, Rrig, trig = stereo
    for p1, p2 in zip(L, Rt):
        E, m = gcv.findEssentialMat(p1, p2, K1, d1, K2, d2, cv2.RANSAC, 0.999, 1.0)
        Ec, mc = cv2.findEssentialMat(p1, p2, K1, d1, K2, d2, cv2.RANSAC, 0.999, 1.0)
        assert E.shape == Ec.shape == (3, 3) and E.dtype == Ec.dtype == np.float64
        assert m.shape == mc.shape and m.dtype == mc.dtype == np.uint8
        out = gcv.recoverPose(p1, p2, K1, d1, K2, d2)
        ref = cv2.recoverPose(p1, p2, K1, d1, K2, d2)
        assert len(out) == len(ref) == 5
        assert isinstance(out[0], int) and out[2].shape == ref[2].shape and out[3].shape == ref[3].shape
        assert out[4].shape == ref[4].shape and out[4].dtype == ref[4].dtype
        # the rig's pose (stereoCalibrate); cv2 itself can flip to the planar twin here
        assert _angle(out[2], Rrig) < 1.0
        assert np.degrees(np.arccos(np.clip(float(out[3].ravel() @ trig), -1, 1))) < 5.0


def test_focal_pp_form_matches_cv2(stereo):
    L, Rt, K1, d1, K2, d2, Rrig, trig = stereo
    p1 = cv2.undistortPoints(L[0].reshape(-1, 1, 2), K1, d1, P=K1).reshape(-1, 2)
    p2 = cv2.undistortPoints(Rt[0].reshape(-1, 1, 2), K2, d2, P=K1).reshape(-1, 2)
    f, pp = float(K1[0, 0]), (float(K1[0, 2]), float(K1[1, 2]))
    E, m = gcv.findEssentialMat(p1, p2, focal=f, pp=pp, method=cv2.RANSAC, prob=0.999, threshold=1.0)
    Ec, mc = cv2.findEssentialMat(p1, p2, focal=f, pp=pp, method=cv2.RANSAC, prob=0.999, threshold=1.0)
    assert E.shape == (3, 3) and m.shape == mc.shape == (len(p1), 1)
    r = gcv.recoverPose(E, p1, p2, focal=f, pp=pp)
    rc = cv2.recoverPose(Ec, p1, p2, focal=f, pp=pp)
    assert len(r) == len(rc) == 4
    assert _angle(r[1], Rrig) < 1.0
    # same E in, same decomposition out
    r2 = gcv.recoverPose(Ec, p1, p2, focal=f, pp=pp)
    assert np.abs(r2[1] - rc[1]).max() < 1e-8 and np.abs(r2[2] - rc[2]).max() < 1e-8
    assert r2[0] == rc[0]


def test_recover_pose_distance_thresh_returns_triangulated_points(stereo):
    L, Rt, K1, d1, K2, d2, Rrig, trig = stereo
    p1 = cv2.undistortPoints(L[1].reshape(-1, 1, 2), K1, d1, P=K1).reshape(-1, 2)
    p2 = cv2.undistortPoints(Rt[1].reshape(-1, 1, 2), K2, d2, P=K1).reshape(-1, 2)
    Ec, _ = cv2.findEssentialMat(p1, p2, K1, cv2.RANSAC, 0.999, 1.0)
    for thresh in (50.0, 1000.0):
        out = gcv.recoverPose(Ec, p1, p2, K1, distanceThresh=thresh)
        ref = cv2.recoverPose(Ec, p1, p2, K1, distanceThresh=thresh)
        assert len(out) == len(ref) == 5
        cnt, R, t, mask, Q = out
        assert R.shape == (3, 3) and t.shape == (3, 1) and mask.shape == ref[3].shape
        assert Q.shape == ref[4].shape == (4, len(p1)) and Q.dtype == ref[4].dtype
        assert np.abs(R - ref[1]).max() < 1e-8 and np.abs(t - ref[2]).max() < 1e-8
        assert abs(cnt - ref[0]) <= 1  # a point at the threshold may round either way
        X, Xc = Q[:3] / Q[3], ref[4][:3] / ref[4][3]
        assert np.median(np.abs(X - Xc) / np.maximum(np.abs(Xc), 1e-9)) < 1e-6
    # as cv2: a lone positional fifth argument selects the plain overload
    assert len(gcv.recoverPose(Ec, p1, p2, K1, 50.0)) == len(cv2.recoverPose(Ec, p1, p2, K1, 50.0)) == 4
    assert len(gcv.recoverPose(Ec, p1, p2, cameraMatrix=K1, distanceThresh=50.0)) == 5


def test_find_homography_and_fundamental_flags_and_returns(stereo):
    L, Rt, K1, d1, K2, d2, Rrig, trig = stereo
    p1, p2 = L[2], Rt[2]
    for method in (0, cv2.RANSAC, cv2.LMEDS, cv2.USAC_MAGSAC):
        H, m = gcv.findHomography(p1, p2, method, 3.0)
        Hc, mc = cv2.findHomography(p1, p2, method, 3.0)
        assert H.shape == Hc.shape == (3, 3) and H.dtype == Hc.dtype
        assert m.shape == mc.shape and m.dtype == mc.dtype
        assert abs(H[2, 2] - 1) < 1e-12
        q = np.c_[p1, np.ones(len(p1))] @ H.T
        assert np.median(np.linalg.norm(q[:, :2] / q[:, 2:] - p2, axis=-1)) < 2.0
    for method in (cv2.FM_8POINT, cv2.FM_RANSAC, cv2.FM_LMEDS):
        F, m = gcv.findFundamentalMat(p1, p2, method, 3.0, 0.99)
        Fc, mc = cv2.findFundamentalMat(p1, p2, method, 3.0, 0.99)
        assert F.shape == Fc.shape == (3, 3) and m.shape == mc.shape and m.dtype == mc.dtype
    F7, m7 = gcv.findFundamentalMat(p1[:7], p2[:7], cv2.FM_7POINT)
    F7c, m7c = cv2.findFundamentalMat(p1[:7], p2[:7], cv2.FM_7POINT)
    assert F7.shape[1] == 3 and F7.shape[0] % 3 == 0 and F7.shape[0] == F7c.shape[0]


def test_overload_misuse_is_typed(stereo):
    L, Rt, K1, d1, K2, d2, Rrig, trig = stereo
    with pytest.raises(gv.OptionError, match="focal"):
        gcv.findEssentialMat(L[0], Rt[0], focal=np.eye(2))
    with pytest.raises(gv.ShapeError, match="distCoeffs1"):
        gcv.findEssentialMat(L[0], Rt[0], K1, np.zeros(3), K2, d2)
    with pytest.raises(gv.OptionError, match="unknown"):
        gcv.recoverPose(np.eye(3), L[0], Rt[0], K1, bogus=1)
