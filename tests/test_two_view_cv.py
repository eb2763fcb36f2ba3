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


# ---- issue 21 item 9: the surface OpenCV's own tests use ----------------------------------------
def _scene(n, seed, planar=False):
    """Exact matches of n points in front of two 640 x 480 cameras (f = 500), pixels."""
    rng = np.random.default_rng(seed)
    X = rng.uniform(-1, 1, (n, 3)) + [0, 0, 6]
    if planar:
        X[:, 2] = 6.0
    K = np.array([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]])
    R = cv2.Rodrigues(np.array([0.05, -0.1, 0.02]))[0]
    t = np.array([0.6, 0.05, 0.1])
    Y = X @ R.T + t
    return (X[:, :2] / X[:, 2:]) @ K[:2, :2].T + K[:2, 2], (Y[:, :2] / Y[:, 2:]) @ K[:2, :2].T + K[:2, 2], K, R, t


def _epi(F, p1, p2):
    h1, h2 = np.c_[p1, np.ones(len(p1))], np.c_[p2, np.ones(len(p2))]
    l2, l1 = h1 @ F.T, h2 @ F
    return np.abs(np.sum(h2 * l2, 1)) / np.sqrt(l1[:, 0] ** 2 + l1[:, 1] ** 2 + l2[:, 0] ** 2 + l2[:, 1] ** 2)


@pytest.mark.parametrize("params_of", ["cv2", "gavision"])
def test_usac_params_overloads_match_cv2(stereo, params_of):
    """findHomography(p1, p2, params), findFundamentalMat(p1, p2, params) and
    findEssentialMat(p1, p2, K1, K2, d1, d2, params), with cv2.UsacParams or gavision's,
    positional or ``params=``: the same returns as cv2 and the same geometry."""
    L, Rt, K1, d1, K2, d2, Rrig, trig = stereo
    p1, p2 = L[3], Rt[3]
    params = cv2.UsacParams() if params_of == "cv2" else gcv.UsacParams()
    params.threshold = 2.0
    H, m = gcv.findHomography(p1, p2, params)
    Hc, mc = cv2.findHomography(p1, p2, cv2.UsacParams())
    assert H.shape == (3, 3) and m.shape == mc.shape == (len(p1), 1) and abs(H[2, 2] - 1) < 1e-12
    assert np.abs(gcv.findHomography(p1, p2, params=params)[0] - H).max() < 1e-9
    q = np.c_[p1, np.ones(len(p1))] @ H.T
    assert np.all(np.linalg.norm(q[:, :2] / q[:, 2:] - p2, axis=1)[m.ravel() != 0] <= 2.0)
    F, m = gcv.findFundamentalMat(p1, p2, params)
    Fc, mc = cv2.findFundamentalMat(p1, p2, cv2.UsacParams())
    assert F.shape == Fc.shape == (3, 3) and m.shape == mc.shape and abs(F[2, 2] - 1) < 1e-12
    assert np.all(_epi(F, p1, p2)[m.ravel() != 0] <= 2.0)
    E, m = gcv.findEssentialMat(L[0], Rt[0], K1, K2, d1, d2, params)
    Ec, mc = cv2.findEssentialMat(L[0], Rt[0], K1, K2, d1, d2, cv2.UsacParams())
    assert E.shape == Ec.shape == (3, 3) and m.shape == mc.shape and m.dtype == mc.dtype
    n, R, t, _ = gcv.recoverPose(E, cv2.undistortPoints(L[0].reshape(-1, 1, 2), K1, d1).reshape(-1, 2),
                                 cv2.undistortPoints(Rt[0].reshape(-1, 1, 2), K2, d2).reshape(-1, 2), np.eye(3))
    assert _angle(R, Rrig) < 1.0


def test_fundamental_flag_rules_follow_cv2():
    """OpenCV's method rules: FM_RANSAC / FM_LMEDS or-ed with FM_8POINT are robust, FM_7POINT
    with N != 7 is robust (a 3 x 3 F), 7 matches give the stacked seven-point solutions
    with any non-USAC method; confidence 0 (OpenCV: 0.99) and threshold 0 (3) are accepted."""
    p1, p2, *_ = _scene(40, 1)
    for method in (cv2.FM_RANSAC | cv2.FM_8POINT, cv2.FM_LMEDS | cv2.FM_8POINT, cv2.FM_7POINT, cv2.FM_8POINT):
        F, m = gcv.findFundamentalMat(p1, p2, method, 0.5, 0)
        Fc, mc = cv2.findFundamentalMat(p1, p2, method, 0.5, 0)
        assert F.shape == Fc.shape == (3, 3) and m.shape == mc.shape == (40, 1), method
        assert _epi(F, p1, p2).max() < 1e-6 and int(m.sum()) == int(mc.sum()) == 40, method
    F, m = gcv.findFundamentalMat(p1, p2, cv2.FM_RANSAC, 0.0, 1.0)
    assert F is not None and int(m.sum()) == 40
    for method in (cv2.FM_RANSAC, cv2.FM_LMEDS, cv2.FM_7POINT):
        F7, m7 = gcv.findFundamentalMat(p1[:7], p2[:7], method)
        F7c, m7c = cv2.findFundamentalMat(p1[:7], p2[:7], method)
        assert F7.shape == F7c.shape and F7.shape[0] % 3 == 0 and int(m7.sum()) == 7, method
    with pytest.raises(gv.OptionError, match="method"):
        gcv.findFundamentalMat(p1, p2, cv2.FM_RANSAC | cv2.FM_LMEDS)


def test_homogeneous_and_column_layouts():
    """(N, 3), (N, 1, 3) homogeneous rows (any w != 0), (3, N) homogeneous columns and
    (2, N) columns give the (N, 2) answer; cv2 agrees on the layouts it takes."""
    p1, p2, *_ = _scene(30, 2, planar=True)
    w = np.linspace(0.5, 2.0, 30)[:, None]
    h1, h2 = np.c_[p1, np.ones(30)] * w, np.c_[p2, np.ones(30)] * w[::-1]
    H0 = gcv.findHomography(p1, p2)[0]
    q = np.c_[p1, np.ones(30)] @ H0.T
    assert np.abs(q[:, :2] / q[:, 2:] - p2).max() < 1e-6
    for a, b in ((h1, h2), (h1.reshape(-1, 1, 3), h2.reshape(-1, 1, 3)), (h1.T, h2.T), (p1.T, p2.T)):
        assert np.abs(gcv.findHomography(a, b)[0] - H0).max() < 1e-8
    assert np.abs(cv2.findHomography(h1, h2)[0] - H0).max() < 1e-3
    q1, q2, *_ = _scene(30, 3)
    g1, g2 = np.c_[q1, np.ones(30)] * w, np.c_[q2, np.ones(30)] * w
    for a, b in ((g1, g2), (g1.T, g2.T)):
        F, m = gcv.findFundamentalMat(a, b, cv2.FM_8POINT)
        assert _epi(F, q1, q2).max() < 1e-6


def test_masks_are_output_only_and_outputs_preallocated():
    """A mask passed in is not read (OpenCV: 'input mask values are ignored'); a
    preallocated (N, 1) uint8 mask, and recoverPose's float64 R (3, 3) and t (3, 1), are
    written in place and returned, as cv2 does."""
    p1, p2, K, R0, t0 = _scene(30, 4)
    for lib in (cv2, gcv):
        m = np.zeros((30, 1), np.uint8)
        E, out = lib.findEssentialMat(p1, p2, K, cv2.RANSAC, 0.999, 1.0, 1000, m)
        assert out is m and int(m.sum()) == 30, lib.__name__
        m = np.zeros((30, 1), np.uint8)
        H, out = lib.findHomography(p1, p2, cv2.RANSAC, 1e9, m)
        assert out is m and int(m.sum()) == 30, lib.__name__
        m = np.zeros((30, 1), np.uint8)
        F, out = lib.findFundamentalMat(p1, p2, cv2.FM_RANSAC, 1.0, 0.99, 1000, m)
        assert out is m and int(m.sum()) == 30, lib.__name__
        Rb, tb = np.zeros((3, 3)), np.zeros((3, 1))
        n, R, t, mk = lib.recoverPose(E, p1, p2, K, R=Rb, t=tb)
        assert R is Rb and t is tb and _angle(R, R0) < 1e-3, lib.__name__
        assert np.degrees(np.arccos(np.clip(float(t.ravel() @ t0) / np.linalg.norm(t0), -1, 1))) < 0.1


@pytest.mark.parametrize("what, sizes", [("H", (4, 5, 6)), ("E", (5, 6, 7)), ("F", (8, 9, 10))])
def test_ransac_accepts_the_sizes_opencv_solves(what, sizes):
    """RANSAC does not refuse 4-6 point homographies, 5-7 point essential matrices or
    8-10 point fundamental matrices on exact data (cv2 returns a model for each, not
    always the exact one: its 7-point E and its LMedS F below 15 points can miss), at the
    default thresholds, where every residual is far below the threshold."""
    for n in sizes:
        p1, p2, K, R0, t0 = _scene(n, 10 + n, planar=what == "H")
        for lib in (cv2, gcv):
            if what == "H":
                M, m = lib.findHomography(p1, p2, cv2.RANSAC)
                q = np.c_[p1, np.ones(n)] @ M.T
                err = np.linalg.norm(q[:, :2] / q[:, 2:] - p2, axis=1)
            elif what == "E":
                M, m = lib.findEssentialMat(p1, p2, K)
                err = _epi(np.linalg.inv(K).T @ M[:3] @ np.linalg.inv(K), p1, p2)
            else:
                M, m = lib.findFundamentalMat(p1, p2, cv2.FM_RANSAC, 3.0, 0.99)
                err = _epi(M, p1, p2)
            assert M is not None and np.linalg.norm(M) > 0, (lib.__name__, what, n)
            if lib is gcv:
                assert err.max() < 1e-3 and int(m.sum()) == n, (what, n)


def test_max_iters_one_returns_that_samples_model():
    """maxIters = 1 on exact data returns the model of its one sample (not a zero
    matrix), with every point an inlier; K = I with normalised coordinates and the
    default 1 px threshold (far above every residual) is not refused either."""
    p1, p2, K, R0, t0 = _scene(40, 5)
    E, m = gcv.findEssentialMat(p1, p2, K, cv2.RANSAC, 0.999, 1.0, 1)
    assert np.linalg.norm(E) > 0.5 and int(m.sum()) == 40
    H, m = gcv.findHomography(*_scene(40, 6, planar=True)[:2], cv2.RANSAC, 3.0, None, 1)
    assert H is not None and int(m.sum()) == 40
    F, m = gcv.findFundamentalMat(p1, p2, cv2.FM_RANSAC, 1.0, 0.99, 1)
    assert F is not None and int(m.sum()) == 40
    x1 = cv2.undistortPoints(p1.reshape(-1, 1, 2), K, None).reshape(-1, 2)
    x2 = cv2.undistortPoints(p2.reshape(-1, 1, 2), K, None).reshape(-1, 2)
    E, m = gcv.findEssentialMat(x1, x2, np.eye(3))
    n, R, t, _ = gcv.recoverPose(E, x1, x2, np.eye(3))
    assert int(m.sum()) == 40 and n == 40 and _angle(R, R0) < 1e-4


def test_homography_refinement_minimises_the_forward_error():
    """OpenCV refines H on the forward transfer error sum |x2 - pi(H x1)|^2: on noisy
    matches gavision's H reaches cv2's forward cost (to 1e-6 relative) or lower."""
    rng = np.random.default_rng(8)
    p1, p2, *_ = _scene(60, 7, planar=True)
    p2 = p2 + rng.normal(0, 1.0, p2.shape)

    def cost(H):
        q = np.c_[p1, np.ones(len(p1))] @ H.T
        return float(np.sum((q[:, :2] / q[:, 2:] - p2) ** 2))

    for method in (0, cv2.RANSAC):
        H, _ = gcv.findHomography(p1, p2, method, 10.0)
        Hc, _ = cv2.findHomography(p1, p2, method, 10.0)
        assert cost(H) <= cost(Hc) * (1 + 1e-6), method


# ---- issue 20 item 4: divergences from cv2 found on the real pairs ---------------------------
def test_find_homography_method0_mask_is_cv2s(stereo):
    """cv2.findHomography(method=0) marks the points within ransacReprojThreshold (3 px
    when <= 0) under the returned H, not every point: the same mask as cv2 on each pair."""
    L, Rt, *_ = stereo
    for p1, p2 in zip(L, Rt):
        for args in ((), (0,), (0, 1.0), (0, 0.0), (0, -2.0), (0, 0.5)):
            H, m = gcv.findHomography(p1, p2, *args)
            Hc, mc = cv2.findHomography(p1, p2, *args)
            assert np.abs(H - Hc).max() < 1e-5 * np.abs(Hc).max()
            # the same H up to LM noise: a point within 1e-6 px of the threshold may differ
            thr = args[1] if len(args) > 1 and args[1] > 0 else 3.0
            q = np.c_[p1, np.ones(len(p1))] @ Hc.T
            e = np.linalg.norm(q[:, :2] / q[:, 2:] - p2, axis=1)
            near = np.abs(e - thr) < 1e-6
            assert np.array_equal(m.ravel()[~near], mc.ravel()[~near])
    assert any(not cv2.findHomography(p1, p2)[1].all() for p1, p2 in zip(L, Rt))  # the check can fail


def test_fm_8point_is_cv2s_linear_eight_point(stereo):
    """FM_8POINT is the plain normalised eight-point, as cv2 (no Sampson refit, no plane
    test: the chessboard is a plane, where gavision's own estimate_fundamental may report
    DEGENERATE): the same F as cv2 to 1e-8 on every pair, at N = 54 and at N = 8."""
    L, Rt, *_ = stereo
    for p1, p2 in zip(L, Rt):
        for k in (54, 8):
            F, m = gcv.findFundamentalMat(p1[:k], p2[:k], cv2.FM_8POINT)
            Fc, mc = cv2.findFundamentalMat(p1[:k], p2[:k], cv2.FM_8POINT)
            assert F is not None and F.shape == Fc.shape == (3, 3)
            assert np.abs(F - Fc).max() < 1e-8 * np.abs(Fc).max()
            assert np.array_equal(m, mc)
