"""OpenCV's own two-view tests, ported to Python, run through cv2 and gavision.cv.

Ported from opencv/opencv (4.x ``modules/calib3d/test/``, 5.x ``modules/3d/test/``):

* ``test_fundam.cpp``: ``CV_FundamentalMatTest`` (Calib3d_FindFundamentalMat.accuracy),
  ``CV_EssentialMatTest`` (Calib3d_FindEssentialMat.accuracy, findEssentialMat + recoverPose
  with ``focal, pp``), Calib3d_FindFundamentalMat.Crash;
* ``test_cameracalibration.cpp``: CV_RecoverPoseTest.regression_15341;
* ``test_homography.cpp``: the noisy half of Calib3d_Homography.accuracy (the exact half is
  in ``test_opencv_calib3d.py``), Calib3d_Homography.EKcase, Calib3d_Homography.minPoints;
* ``test_usac.cpp``: usac_Homography.accuracy, usac_Fundamental.accuracy,
  usac_Fundamental.regression_19639, usac_Essential.accuracy and the homography,
  fundamental and essential parts of usac_testUsacParams.accuracy.

Each test keeps OpenCV's data generator (distributions, sizes, layouts, dtypes), its
thresholds and its pass rule; the same calls and assertions run once with ``cv2`` and once
with ``gavision.cv`` (the ``cv`` fixture). What differs, on purpose:

* random numbers come from numpy's seeded generator (cv::RNG's stream is not reproducible
  from Python);
* the ``cvtest::ArrayTest`` accuracy tests (fundamental, essential) run ``CASES`` random
  cases instead of OpenCV's default 500, and Calib3d_Homography.accuracy a spread of point
  counts instead of every N in 4..303, to keep the suite fast; the usac tests run every
  inlier ratio of OpenCV's loops and every flag;
* C++ ``vector<Point2f>`` inputs are passed as (N, 2) float32 arrays, ``Mat`` inputs in the
  layout OpenCV's test builds ((1, N, 2) two-channel, (2, N) for the usac generator, (N, 3)
  homogeneous rows for the fundamental test's ``dims = 3``).

Kept on purpose: the usac essential checks are strict xfails on both libraries (see
``E_SYMMETRIC``); usac_Fundamental at 25 % inliers runs one USAC flag on gavision (gv.cv maps the
USAC flags alike; ``GAVISION_SLOW_TESTS=1`` runs all six).

Not ported: Calib3d_Homography.fromImages (needs ORB matches on OpenCV's extra test data,
``cv/optflow/image1.png``, which is not shipped offline); OpenCV 5's usac_Essential.maxiters
(pure-noise matches with a threshold of half the image: with numpy's draws the installed
cv2 returns the same E for maxIters 1 and 1000 under USAC_MAGSAC in all 10 draws, so it
fails there, and gavision reports pure noise as a failure); the usac PnP, affine and
SE2 / SIM2 / SE3 / SIM3 tests (not two-view; the PnP ones belong to
``test_opencv_calib3d.py``); usac_testUsacParams' 150,000-point size of OpenCV 5 (the
4.x size, 1500, is used).
"""

from __future__ import annotations

import math
import os

import numpy as np
import pytest

import gavision.cv as gcv

cv2 = pytest.importorskip("cv2")

CASES = 100  # random cases of each cvtest::ArrayTest accuracy test (OpenCV: 500)
STS_NOT_IMPLEMENTED = -213  # cv::Error::StsNotImplemented
SLOW = bool(os.environ.get("GAVISION_SLOW_TESTS"))

# DEPARTURE shared by cv2 and gavision (a cv2 bug by its own test's standard): both mark the
# inliers of E by the Sampson error (cv2 5.1's USAC and gavision's RANSAC), while
# usac_Essential / usac_testUsacParams measure the symmetric epipolar distance
# sqrt(d1^2 + d2^2). The generator puts some true inliers at near-zero depth in camera 1
# (z ~ U(0, 1)), i.e. at normalised coordinates ~1e3 in image 1, where d1 is 10-100 times
# the threshold while the Sampson error (about d2) is within it; with numpy's draws the
# installed cv2 fails every inlier ratio (10-60 such points each), and gavision alike.
E_SYMMETRIC = pytest.mark.xfail(
    strict=True, reason="cv2 and gavision mask E by the Sampson error; OpenCV's test measures the symmetric "
                        "epipolar distance, large for true inliers at near-zero depth (see E_SYMMETRIC)")


@pytest.fixture(params=["cv2", "gavision"])
def cv(request):
    return cv2 if request.param == "cv2" else gcv


def _rodrigues(r):
    return cv2.Rodrigues(np.asarray(r, np.float64).reshape(3, 1))[0]


def _skew(t):
    return np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0.0]])


# ---- test_usac.cpp: generatePoints, getError, checkInliersMask -----------------------------------
def _euler(pitch, yaw, roll):
    rx = np.array([[1, 0, 0], [0, math.cos(roll), -math.sin(roll)], [0, math.sin(roll), math.cos(roll)]])
    ry = np.array([[math.cos(pitch), 0, math.sin(pitch)], [0, 1, 0], [-math.sin(pitch), 0, math.cos(pitch)]])
    rz = np.array([[math.cos(yaw), -math.sin(yaw), 0], [math.sin(yaw), math.cos(yaw), 0], [0, 0, 1]])
    return rz @ ry @ rx


def usac_points(rng, n, case, inlier_ratio, noise_std, two_calib=False):
    """generatePoints of test_usac.cpp for ``case`` in {"H", "F", "E"}: returns (pts1, pts2,
    K1, K2, inl_size) with (2, N) float64 point arrays, the first inl_size columns inliers.

    R = Rz(yaw) Ry(pitch) Rx(roll), each angle U(-30, 30) deg; t = (U(-.5, .5), U(-.5, .5),
    U(1, 2)); K = [[U(100, 1000), 0, 100], [0, U(100, 1000), U(-100, 100)], [0, 0, 1]];
    inliers: planar (x, y, 1) with x, y ~ U(0, 1) for H, U(0, 1)^3 for F / E, pushed in
    front of the camera; outliers U(0, 1000)^2 in both images; N(0, noise_std) noise on all.
    """
    R = _euler(*rng.uniform(-np.pi / 6, np.pi / 6, 3))
    t = np.array([rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5), rng.uniform(1.0, 2.0)])

    def calib():
        return np.array([[rng.uniform(100, 1000), 0, 100.0], [0, rng.uniform(100, 1000), rng.uniform(-100, 100)],
                         [0, 0, 1.0]])

    K1 = calib()
    K2 = calib() if two_calib else K1.copy()
    inl = int(inlier_ratio * n)
    out = n - inl
    if case == "H":
        X = np.vstack([rng.uniform(0, 1, (2, inl)), np.ones((1, inl))])
    else:
        X = rng.uniform(0, 1, (3, inl))
    z = (R @ X + t[:, None])[2]
    if z.min() < 0:
        t[2] -= z.min() + 1.0
    p1 = K1 @ X
    p2 = K2 @ (R @ X + t[:, None])
    p1, p2 = p1[:2] / p1[2], p2[:2] / p2[2]
    p1 = np.hstack([p1, rng.uniform(0, 1000, (2, out))])
    p2 = np.hstack([p2, rng.uniform(0, 1000, (2, out))])
    p1 = p1 + rng.normal(0, noise_std, p1.shape)
    p2 = p2 + rng.normal(0, noise_std, p2.shape)
    return p1, p2, K1, K2, inl


def usac_errors(case, p1, p2, model):
    """getError of test_usac.cpp for every column of (2, N) points: the forward transfer
    error for H, the Sampson distance for F, the symmetric epipolar distance for E."""
    x1 = np.vstack([p1, np.ones((1, p1.shape[1]))])
    x2 = np.vstack([p2, np.ones((1, p2.shape[1]))])
    M = np.asarray(model, np.float64)
    if case == "H":
        e = M @ x1
        return np.linalg.norm(e[:2] / e[2] - p2, axis=0)
    l2 = M @ x1
    l1 = M.T @ x2
    r = np.abs(np.sum(x2 * l2, 0))
    if case == "F":
        return r / np.sqrt(l1[0] ** 2 + l1[1] ** 2 + l2[0] ** 2 + l2[1] ** 2)
    return np.sqrt(np.sum(x1 * l1, 0) ** 2 / (l1[0] ** 2 + l1[1] ** 2) + r ** 2 / (l2[0] ** 2 + l2[1] ** 2))


def check_inliers_mask(case, inl_size, thr, p1, p2, model, mask):
    """checkInliersMask: a model and a mask; every masked point within 1.001 thr of the
    model (getError); more than 80 % of the true inliers found."""
    assert model is not None and mask is not None
    m = np.asarray(mask).reshape(-1) != 0
    err = usac_errors(case, p1, p2, model)
    assert np.all(err[m] < thr * 1.001), (case, float(err[m].max()), thr)
    assert m.sum() > 0.8 * inl_size, (case, int(m.sum()), inl_size)


def _ratios(start):
    r, out = start, []
    while r < 0.91:  # OpenCV's `for (double r = start; r < 0.91; r += 0.1)`
        out.append(r)
        r += 0.1
    return out


# ---- usac_Homography.accuracy -------------------------------------------------------------------
@pytest.mark.parametrize("ratio", _ratios(0.1), ids=lambda r: f"{r:.1f}")
def test_usac_homography_accuracy(cv, ratio):
    rng = np.random.default_rng(int(ratio * 100) + 1)
    p1, p2, _, _, inl = usac_points(rng, 1500, "H", ratio, 0.1)
    conf, thr = 0.99, 2.0
    max_iters = 1.3 * math.log(1 - conf) / math.log(1 - ratio ** 4)
    for flag in (cv2.USAC_DEFAULT, cv2.USAC_ACCURATE, cv2.USAC_PROSAC, cv2.USAC_FAST, cv2.USAC_MAGSAC):
        H, mask = cv.findHomography(p1, p2, flag, thr, None, int(max_iters), conf)
        check_inliers_mask("H", inl, thr, p1, p2, H, mask)


# ---- usac_Fundamental.accuracy ------------------------------------------------------------------
@pytest.mark.parametrize("ratio", _ratios(0.25), ids=lambda r: f"{r:.2f}")
def test_usac_fundamental_accuracy(cv, ratio):
    flags = (cv2.USAC_DEFAULT, cv2.USAC_FM_8PTS, cv2.USAC_ACCURATE, cv2.USAC_PROSAC, cv2.USAC_FAST,
             cv2.USAC_MAGSAC)
    if cv is gcv and ratio < 0.3 and not SLOW:
        # 94,000 hypotheses per call at 25 % inliers (about 2.5 s a call for gavision's native
        # seven-point RANSAC on N = 2000 here): gv.cv maps every USAC flag to the same
        # estimate_fundamental call, so one flag stands for the five with this maxIters
        # (GAVISION_SLOW_TESTS=1 runs all six)
        flags = (cv2.USAC_DEFAULT,)
    rng = np.random.default_rng(int(ratio * 100) + 2)
    p1, p2, _, _, inl = usac_points(rng, 2000, "F", ratio, 0.1)
    conf, thr = 0.99, 1.0
    for flag in flags:
        s = 8 if flag == cv2.USAC_FM_8PTS else 7
        max_iters = 1.25 * math.log(1 - conf) / math.log(1 - ratio ** s)
        F, mask = cv.findFundamentalMat(p1, p2, flag, thr, conf, int(max_iters))
        check_inliers_mask("F", inl, thr, p1, p2, F, mask)


# ---- usac_Fundamental.regression_19639 ----------------------------------------------------------
def test_usac_fundamental_regression_19639(cv):
    """Seven matches, three of them to one point of image 2: no fundamental matrix."""
    x = np.array([941, 890, 596, 940, 898, 941, 894, 933, 586, 938, 902, 933, 887, 935],
                 np.float64).reshape(7, 1, 2)
    y = np.array([1416, 806, 1157, 852, 1380, 855, 1378, 843, 1145, 849, 1378, 843, 1378, 843],
                 np.float64).reshape(7, 1, 2)
    m, _ = cv.findFundamentalMat(x, y, cv2.USAC_MAGSAC, 3, 0.99)
    assert m is None or np.size(m) == 0


# ---- usac_Essential.accuracy --------------------------------------------------------------------
@E_SYMMETRIC
@pytest.mark.parametrize("ratio", _ratios(0.35), ids=lambda r: f"{r:.2f}")
def test_usac_essential_accuracy(cv, ratio):
    rng = np.random.default_rng(int(ratio * 100) + 3)
    p1, p2, K1, _, inl = usac_points(rng, 1500, "E", ratio, 0.01)
    conf, thr = 0.99, 1.0
    Ki = np.linalg.inv(K1)
    c1 = (Ki @ np.vstack([p1, np.ones((1, p1.shape[1]))]))[:2]
    c2 = (Ki @ np.vstack([p2, np.ones((1, p2.shape[1]))]))[:2]
    for flag in (cv2.USAC_DEFAULT, cv2.USAC_ACCURATE, cv2.USAC_PROSAC, cv2.USAC_FAST, cv2.USAC_MAGSAC):
        try:
            E, mask = cv.findEssentialMat(p1, p2, K1, flag, conf, thr)
        except cv2.error as e:
            if e.code != STS_NOT_IMPLEMENTED:
                raise
            continue
        check_inliers_mask("E", inl, thr / ((K1[0, 0] + K1[1, 1]) / 2), c1, c2, E, mask)


# ---- usac_testUsacParams.accuracy (the two-view parts) ------------------------------------------
def _usac_params(cv):
    return cv.UsacParams()


def _inlier_ratio(max_iters, s, conf):
    return (1 - math.exp(math.log(1 - conf) / max_iters)) ** (1 / s)


def test_usac_params_homography(cv):
    """usac_testUsacParams, homography part: findHomography(p1, p2, params) with a default
    UsacParams (threshold 1.5, confidence 0.99, 5000 iterations) at the inlier ratio that
    5000 iterations of a 4-point sample just cover."""
    rng = np.random.default_rng(77)
    params = _usac_params(cv)
    p1, p2, _, _, inl = usac_points(rng, 1500, "H", _inlier_ratio(params.maxIterations, 4, params.confidence), 0.1)
    H, mask = cv.findHomography(p1, p2, params)
    check_inliers_mask("H", inl, params.threshold, p1, p2, H, mask)


def test_usac_params_fundamental(cv):
    """usac_testUsacParams, fundamental part: findFundamentalMat(p1, p2, params)."""
    rng = np.random.default_rng(78)
    params = _usac_params(cv)
    p1, p2, _, _, inl = usac_points(rng, 1500, "F", _inlier_ratio(params.maxIterations, 7, params.confidence), 0.1)
    F, mask = cv.findFundamentalMat(p1, p2, params)
    check_inliers_mask("F", inl, params.threshold, p1, p2, F, mask)


@E_SYMMETRIC
def test_usac_params_essential(cv):
    """usac_testUsacParams, essential part: findEssentialMat(p1, p2, K1, K2, d1, d2, params)
    with two different cameras."""
    rng = np.random.default_rng(79)
    params = _usac_params(cv)
    dist = np.zeros(4)
    p1, p2, K1, K2, inl = usac_points(rng, 1500, "E", _inlier_ratio(params.maxIterations, 5, params.confidence),
                                      0.01, two_calib=True)
    try:
        E, mask = cv.findEssentialMat(p1, p2, K1, K2, dist, dist, params)
    except cv2.error as e:
        if e.code != STS_NOT_IMPLEMENTED:
            raise
        return
    c1 = (np.linalg.inv(K1) @ np.vstack([p1, np.ones((1, p1.shape[1]))]))[:2]
    c2 = (np.linalg.inv(K2) @ np.vstack([p2, np.ones((1, p2.shape[1]))]))[:2]
    f = (K1[0, 0] + K1[1, 1] + K2[0, 0] + K2[1, 1]) / 4
    check_inliers_mask("E", inl, params.threshold / f, c1, c2, E, mask)


# ---- CV_FundamentalMatTest / CV_EssentialMatTest (test_fundam.cpp) ------------------------------
def _randint(rng):
    return int(rng.integers(0, 2**31))


def _rand_layout(rng, pts, dtype):
    """(N, dims) one-channel, or a dims-channel (1, N) / (N, 1) Mat, as the ArrayTest picks."""
    n, d = pts.shape
    a = pts.astype(dtype)
    if _randint(rng) % 2:
        return a.reshape(1, n, d) if _randint(rng) % 2 else a.reshape(n, 1, d)
    return a


def _project(X, Rt, A, dims):
    """test_projectPoints + test_convertHomogeneous with sigma = 0: (u, v, s) = A [R|t] X;
    dims 2 gives (u / s, v / s), dims 3 the homogeneous (u, v, s) itself."""
    q = (A @ Rt @ np.vstack([X.T, np.ones((1, len(X)))])).T
    return q if dims == 3 else q[:, :2] / q[:, 2:]


def _intrinsics(rng, min_f=1.0, max_f=3.0, img_size=10):
    f = rng.uniform() * (max_f - min_f) + min_f
    return np.array([[f, 0, (img_size * 0.5 + rng.uniform() * 4 - 2) * f],
                     [0, f, (img_size * 0.5 + rng.uniform() * 4 - 2) * f], [0, 0, 1.0]])


def _scene(rng, n, cube=10.0):
    X = np.column_stack([rng.uniform(size=n) * cube, rng.uniform(size=n) * cube, rng.uniform(size=n) * cube + cube])
    R = _rodrigues(rng.uniform(size=3) * 2 * np.pi)
    t = rng.uniform(size=3) * cube
    return X, np.column_stack([R, t])


def _epipolar_ok(F0, F, p1, p2, status, err=1e-2):
    """mtfm2 of prepare_to_validation: for each point, not masked, or the true F0 does not
    fit it (t0 > err), or the found F does (t < err); t = |x2^T F x1| / (|x1| |x2|)."""
    h1 = np.column_stack([p1, np.ones(len(p1))])
    h2 = np.column_stack([p2, np.ones(len(p2))])
    nrm = 1 / (np.linalg.norm(h1, axis=1) * np.linalg.norm(h2, axis=1))
    t0 = np.abs(np.einsum("ni,ij,nj->n", h2, F0, h1)) * nrm
    t = np.abs(np.einsum("ni,ij,nj->n", h2, F, h1)) * nrm
    return ~status | (t0 > err) | (t < err)


def _inhomogeneous(p):
    p = np.asarray(p, np.float64).reshape(-1, np.shape(p)[-1])
    return p[:, :2] / p[:, 2:] if p.shape[1] == 3 else p


def test_find_fundamental_mat_accuracy(cv):
    """CV_FundamentalMatTest: exact projections of a random cube (x, y ~ U(0, 10), z ~
    U(10, 20)) into two random pinhole cameras (f ~ U(1, 3)); method = FM_7POINT (7
    points), FM_8POINT, FM_LMEDS or FM_RANSAC, the robust ones and 8POINT also or-ed with
    FM_8POINT; 2D or homogeneous (u, v, s) points in every layout; threshold 0.01,
    confidence 0 (OpenCV's 0.99). Pass: F found, F[2, 2] = 1, det F = 0 (1e-2), and every
    masked point on its epipolar line (1e-2)."""
    rng = np.random.default_rng(2000)
    for case in range(CASES):
        dtype = np.float32 if _randint(rng) % 2 == 0 else np.float64
        n = int(round(math.exp(rng.uniform() * 6 + 1)))
        dims = _randint(rng) % 2 + 2
        method = 1 << (_randint(rng) % 4)
        if method == cv2.FM_7POINT:
            n = 7
        else:
            n = max(n, 8 + (method == cv2.FM_8POINT))
            if n >= 8 and _randint(rng) % 2:
                method |= cv2.FM_8POINT
        X, Rt = _scene(rng, n)
        A1, A2 = _intrinsics(rng), _intrinsics(rng)
        q1 = _project(X, np.eye(3, 4), A1, dims)
        q2 = _project(X, Rt, A2, dims)
        in1 = _rand_layout(rng, q1, dtype)
        in2 = q2.astype(dtype).reshape(in1.shape)
        F, mask = cv.findFundamentalMat(in1, in2, method, 0.01, 0)
        info = (case, method, n, dims, in1.shape, in1.dtype)
        assert F is not None, info
        F = np.asarray(F, np.float64)[:3]
        F0 = np.linalg.inv(A2).T @ _skew(Rt[:, 3]) @ Rt[:, :3] @ np.linalg.inv(A1)
        F0 = F0 / F0[2, 2]
        status = np.ones(n, bool) if method <= cv2.FM_8POINT else np.asarray(mask).reshape(-1) != 0
        ok = _epipolar_ok(F0, F, _inhomogeneous(q1), _inhomogeneous(q2), status)
        assert ok.all(), info
        assert abs(F[2, 2] - 1) <= 1e-2 and abs(np.linalg.det(F)) <= 1e-2, info


def test_find_essential_mat_accuracy(cv):
    """CV_EssentialMatTest: the same scenes with one camera, N = max(5, round(exp(U(1,
    7)))), LMEDS or RANSAC, threshold 1e-4, ``findEssentialMat(p1, p2, focal, pp, ...)``
    then ``recoverPose(E, p1, p2, focal=, pp=)``. Pass: every masked point on its
    epipolar line (1e-2), singular values of E (1/sqrt 2, 1/sqrt 2, 0) to 1e-2, and for
    RANSAC with N > 5 the unit translation to 1e-2 (up to sign)."""
    rng = np.random.default_rng(3000)
    for case in range(CASES):
        dtype = np.float32 if _randint(rng) % 2 == 0 else np.float64
        n = max(5, int(round(math.exp(rng.uniform() * 6 + 1))))
        _randint(rng)  # dims (forced to 2 by OpenCV's test)
        method = cv2.LMEDS << (_randint(rng) % 2)
        X, Rt = _scene(rng, n)
        A = _intrinsics(rng)
        q1 = _project(X, np.eye(3, 4), A, 2)
        q2 = _project(X, Rt, A, 2)
        in1 = _rand_layout(rng, q1, dtype)
        in2 = q2.astype(dtype).reshape(in1.shape)
        focal, pp = float(A[0, 0]), (float(A[0, 2]), float(A[1, 2]))
        E, mask = cv.findEssentialMat(in1, in2, focal, pp, method, 0.99, 1e-4)
        info = (case, method, n, in1.shape, in1.dtype)
        assert E is not None, info
        E = np.asarray(E, np.float64)
        if E.shape[0] > 3:
            row = (_randint(rng) % (E.shape[0] // 3)) * 3
            E = E[row:row + 3]
        _, R, t, _ = cv.recoverPose(E, in1, in2, focal=focal, pp=pp)
        Ai = np.linalg.inv(A)
        F = Ai.T @ E @ Ai
        F0 = Ai.T @ _skew(Rt[:, 3]) @ Rt[:, :3] @ Ai
        F0 = F0 / F0[2, 2]
        ok = _epipolar_ok(F0, F, q1, q2, np.asarray(mask).reshape(-1) != 0)
        assert ok.all(), info
        sv = np.linalg.svd(E, compute_uv=False)
        assert np.abs(sv - [math.sqrt(0.5), math.sqrt(0.5), 0]).max() <= 1e-2, info
        if method != cv2.LMEDS and n != 5:
            t0 = Rt[:, 3] / np.linalg.norm(Rt[:, 3])
            t = np.asarray(t, np.float64).reshape(3)
            assert min(np.linalg.norm(t0 + t), np.linalg.norm(t0 - t)) <= 1e-2, info


# ---- Calib3d_FindFundamentalMat.Crash -----------------------------------------------------------
def test_find_fundamental_mat_crash(cv):
    """Seven identical matches with FM_LMEDS: must not crash (no assertion on the result)."""
    m1 = np.array([[245, 128], [284, 226], [140, 60], [133, 127], [71, 218], [152, 138], [181, 106]], np.float32)
    cv.findFundamentalMat(m1, m1.copy(), cv2.FM_LMEDS, 1, 0.99)


# ---- CV_RecoverPoseTest.regression_15341 (test_cameracalibration.cpp) ---------------------------
_P1_15341 = [1537.7, 166.8, 1599.1, 179.6, 1288.0, 207.5, 1507.1, 193.2, 1742.7, 210.0, 1041.6, 271.7,
             1591.8, 247.2, 1524.0, 261.3, 1330.3, 285.0, 1403.1, 284.0, 1506.6, 342.9, 1502.8, 347.3,
             1344.9, 364.9, 0.0, 0.0]
_P2_15341 = [1533.4, 532.9, 1596.6, 552.4, 1277.0, 556.4, 1502.1, 557.6, 1744.4, 601.3, 1023.0, 612.6,
             1589.2, 621.6, 1519.4, 629.0, 1320.3, 637.3, 1395.2, 642.2, 1501.5, 710.3, 1497.6, 714.2,
             1335.1, 719.61, 1000.0, 1000.0]


@pytest.mark.parametrize("testcase", [1, 2, 3])
def test_recover_pose_regression_15341(cv, testcase):
    """14 matches, the last one invalid: E with two different cameras (zero and non-zero
    distortion) equals recoverPose's E (1e-4, max norm), both flag match 13 as an outlier;
    E with one camera equals the two-camera overload with zero distortion; after match 12
    is moved to (0, 0), recoverPose(E, ...) rejects it and counts 14 - 2 = 12 points.
    testcase 1: vector inputs (N, 2); 2: a (N, 1) uint8 mask passed in; 3: a (1, N) mask."""
    p1 = np.array(_P1_15341, np.float32).reshape(14, 2)
    p2 = np.array(_P2_15341, np.float32).reshape(14, 2)
    if testcase > 1:
        p1, p2 = p1.reshape(14, 1, 2), p2.reshape(14, 1, 2)
    K = np.eye(3)
    K2 = np.array([[0.5, 0, 100], [0, 0.6, 200], [0, 0, 1.0]])
    zero = np.zeros((1, 5))
    dists = [zero, np.array([[0.01, 0.0001, 0, 0, 1e-04, 0.2, 0.02, 0.0002]])]

    # C++: `vector<uchar> mask(point_count)` / `Mat::zeros(N, 1)` / `Mat::zeros(1, N)`, an
    # output of findEssentialMat that recoverPose then reads
    mask = np.zeros({1: (14,), 2: (14, 1), 3: (1, 14)}[testcase], np.uint8)
    for d in dists:
        E, mask = cv.findEssentialMat(p1, p2, K, d, K2, d, cv2.RANSAC, 0.999, 1.0, mask)
        _, E2, R, t, mask = cv.recoverPose(p1, p2, K, d, K2, d, None, None, None, cv2.RANSAC, 0.999, 1.0, mask)
        assert np.abs(E - E2).max() < 1e-4
        assert int(np.asarray(mask).reshape(-1)[13]) == 0
    E, mask = cv.findEssentialMat(p1, p2, K, cv2.RANSAC, 0.999, 1.0, 1000, mask)
    E2, mask = cv.findEssentialMat(p1, p2, K, zero, K, zero, cv2.RANSAC, 0.999, 1.0, mask)
    assert np.abs(E - E2).max() < 1e-4
    assert int(np.asarray(mask).reshape(-1)[13]) == 0
    p2 = p2.copy()
    p2.reshape(14, 2)[12] = (0.0, 0.0)
    inliers, R, t, mask = cv.recoverPose(E, p1, p2, K, mask=mask)
    assert int(np.asarray(mask).reshape(-1)[12]) == 0
    assert inliers == 14 - 2


# ---- Calib3d_Homography.accuracy, the noisy half (test_homography.cpp) ---------------------------
H_MAX_DIFF, H_MAX_2DIFF, H_SIGMA, H_REPROJ = 0.032, 0.020, 0.01, 3.0
_NORMS = (1, 2, np.inf)


def _cvnorm(v, o):
    return float(np.linalg.norm(np.asarray(v, np.float64).ravel(), o))


@pytest.mark.parametrize("N", [4, 5, 6, 7, 8, 10, 20, 50, 100, 303])
def test_homography_noisy(cv, N):
    """src U(0, 100)^2, H a rotation by U(0, 2 pi) and a translation U(0, 10)^2 (float32);
    N(0, 0.01) noise on the (1, N, 2) destination Mat only (OpenCV's vector<Point2f>
    destination stays exact). Method 0: every point maps to within |noise| + 0.02 of its
    exact destination in the L1, L2 and max norms, and all points within |noise| + 0.032.
    RANSAC and RHO (threshold 3): the mask (N, 1) of 0 / 1 agrees with the threshold on the
    returned H, keeps every point whose noise is below 3, and every inlier maps to within
    |noise| + 0.02 of its exact destination."""
    rng = np.random.default_rng(500 + N)
    src = (rng.uniform(0, 1, (N, 2)) * 100.0).astype(np.float32)
    fi = rng.uniform(0, 2 * np.pi)
    tx, ty = rng.uniform(0, 1, 2) * np.sqrt(100.0)
    H32 = np.array([[np.cos(fi), -np.sin(fi), tx], [np.sin(fi), np.cos(fi), ty], [0, 0, 1.0]]).astype(np.float32)
    s3 = np.vstack([src.T, np.ones((1, N), np.float32)])
    d3 = H32 @ s3
    clean = (d3[:2] / d3[2]).T.astype(np.float32)
    noise = rng.normal(0, H_SIGMA, (N, 2)).astype(np.float32)
    noisy = clean + noise
    keep = ~(np.sqrt((noise.astype(np.float64) ** 2).sum(1)) > H_REPROJ)
    layouts = [(src.reshape(1, -1, 2), noisy.reshape(1, -1, 2)), (src.reshape(1, -1, 2), clean),
               (src, noisy.reshape(1, -1, 2)), (src, clean)]
    clean3 = np.vstack([clean.T, np.ones((1, N), np.float32)])

    def mapped(H):
        r = np.asarray(H, np.float64).astype(np.float32) @ s3
        return np.vstack([r[:2] / r[2], np.ones((1, N), np.float32)])

    for a, b in layouts:  # method 0 (OpenCV's noisy loop calls the default method for 0 and LMEDS)
        H, _ = cv.findHomography(a, b)
        assert H is not None and H.shape == (3, 3)
        res = mapped(H)
        for k in range(N):
            for o in _NORMS:
                assert _cvnorm(res[:, k] - clean3[:, k], o) - _cvnorm(noise[k], o) <= H_MAX_2DIFF, (k, o)
        for o in _NORMS:
            assert _cvnorm(res - clean3, o) - _cvnorm(noise, o) <= H_MAX_DIFF, o
    for method in (cv2.RANSAC, cv2.RHO):
        for a, b in layouts:
            H, mask = cv.findHomography(a, b, method, H_REPROJ)
            assert H is not None and H.shape == (3, 3)
            assert mask.shape == (N, 1) and mask.max() <= 1
            m = mask.reshape(-1) != 0
            res = mapped(H)
            obs = np.vstack([noisy.T, np.ones((1, N), np.float32)])
            diff = np.linalg.norm((res - obs).astype(np.float64), axis=0)
            assert np.array_equal(m, diff <= H_REPROJ), method
            assert not np.any(keep & ~m), method
            for k in np.flatnonzero(m):
                for o in _NORMS:
                    assert _cvnorm(res[:, k] - clean3[:, k], o) - _cvnorm(noise[k], o) <= H_MAX_2DIFF, (k, o)


# ---- Calib3d_Homography.EKcase / minPoints ------------------------------------------------------
_EK1 = [2.80073029e+002, 2.39591217e+002, 2.21912201e+002, 2.59783997e+002, 2.16053192e+002, 2.78826569e+002,
        2.22782532e+002, 2.82330383e+002, 2.09924820e+002, 2.89122559e+002, 2.11077698e+002, 2.89384674e+002,
        2.25287689e+002, 2.88795532e+002, 2.11180801e+002, 2.89653503e+002, 2.24126404e+002, 2.90466064e+002,
        2.10914429e+002, 2.90886963e+002, 2.23439362e+002, 2.91657715e+002, 2.24809387e+002, 2.91891602e+002,
        2.09809082e+002, 2.92891113e+002, 2.08771164e+002, 2.93093231e+002, 2.23160095e+002, 2.93259460e+002,
        2.07874023e+002, 2.93989990e+002, 2.08963638e+002, 2.94209839e+002, 2.23963165e+002, 2.94479645e+002,
        2.23241791e+002, 2.94887817e+002, 2.09438782e+002, 2.95233337e+002, 2.08901886e+002, 2.95762878e+002,
        2.21867981e+002, 2.95747711e+002, 2.24195511e+002, 2.98270905e+002, 2.09331345e+002, 3.05958191e+002,
        2.24727875e+002, 3.07186035e+002, 2.26718842e+002, 3.08095795e+002, 2.25363953e+002, 3.08200226e+002,
        2.19897797e+002, 3.13845093e+002, 2.25013474e+002, 3.15558777e+002]
_EK2 = [1.84072723e+002, 1.43591202e+002, 1.25912483e+002, 1.63783859e+002, 2.06439407e+002, 2.20573929e+002,
        1.43801437e+002, 1.80703903e+002, 9.77904129e+000, 2.49660202e+002, 1.38458405e+001, 2.14502701e+002,
        1.50636337e+002, 2.15597183e+002, 6.43103180e+001, 2.51667648e+002, 1.54952499e+002, 2.20780014e+002,
        1.26638412e+002, 2.43040924e+002, 3.67568909e+002, 1.83624954e+001, 1.60657944e+002, 2.21794052e+002,
        -1.29507828e+000, 3.32472443e+002, 8.51442242e+000, 4.15561554e+002, 1.27161377e+002, 1.97260361e+002,
        5.40714645e+000, 4.90978302e+002, 2.25571690e+001, 3.96912415e+002, 2.95664978e+002, 7.36064959e+000,
        1.27241104e+002, 1.98887573e+002, -1.25569367e+000, 3.87713226e+002, 1.04194012e+001, 4.31495758e+002,
        1.25868874e+002, 1.99751617e+002, 1.28195480e+002, 2.02270355e+002, 2.23436356e+002, 1.80489182e+002,
        1.28727692e+002, 2.11185410e+002, 2.03336639e+002, 2.52182083e+002, 1.29366486e+002, 2.12201904e+002,
        1.23897598e+002, 2.17847351e+002, 1.29015259e+002, 2.19560623e+002]


def test_homography_ekcase(cv):
    """29 real matches, RANSAC at 0.01 px: at least 10 inliers, each mapped by H to within
    0.01 px (max norm) of its match."""
    p1 = np.array(_EK1, np.float32).reshape(1, -1, 2)
    p2 = np.array(_EK2, np.float32).reshape(1, -1, 2)
    h, mask = cv.findHomography(p1, p2, cv2.RANSAC, 0.01)
    assert h is not None
    m = mask.reshape(-1) != 0
    p3 = cv2.perspectiveTransform(p1, np.asarray(h, np.float64)).reshape(-1, 2)
    err = np.abs(p2.reshape(-1, 2)[m] - p3[m]).max()
    assert m.sum() >= 10 and err <= 0.01, (int(m.sum()), float(err))


def test_homography_min_points(cv):
    """Two matches: findHomography raises (OpenCV: cv::Exception)."""
    p1 = np.array([[280.073029, 239.591217], [221.912201, 259.783997]], np.float32).reshape(1, 2, 2)
    p2 = np.array([[184.072723, 143.591202], [125.912483, 163.783859]], np.float32).reshape(1, 2, 2)
    with pytest.raises((cv2.error, ValueError)):
        cv.findHomography(p1, p2, cv2.RANSAC, 0.01)
