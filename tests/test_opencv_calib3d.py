"""OpenCV's own calib3d tests, ported to Python, run through cv2 and gavision.cv.

Ported from opencv/opencv ``modules/calib3d/test/``: ``test_solvepnp_ransac.cpp``
(Calib3d_SolveP3P.accuracy, Calib3d_SolvePnPRansac.accuracy / accuracy_planar /
accuracy_planar_tag / input_type / double_support / bad_input_points_19253,
Calib3d_SolvePnP.accuracy / accuracy_planar / accuracy_planar_tag / input_type /
iterativeInitialGuess / generic / solvePnP_Iterative_InvalidPoseShouldReturnFalse /
refine3pts / refine), ``test_affine3d_estimator.cpp`` (Calib3d_EstimateAffineTransform)
and ``test_fundam.cpp`` (CV_RodriguesTest); plus one check of gavision's own (the
projectPoints Jacobian against central differences). Departures kept on purpose are marked
``DEPARTURE`` where they are asserted.

Each test keeps OpenCV's data generator (its distributions and sizes), its thresholds and
its pass rule (``successfulTestsCount >= 0.7 * totalTestsCount`` for the accuracy tests).
Two things differ, on purpose: the random numbers come from numpy's seeded generator
(cv::RNG's stream is not reproducible from Python), and the accuracy tests run
``TRIALS`` (20; 50 on the small planar clouds) trials per method and mode instead of
1000, to keep the suite fast; the 70 % rule is unchanged. Every test runs once with ``cv2`` and once with ``gavision.cv``
(the ``cv`` fixture), the same calls and the same assertions.
"""

from __future__ import annotations

import numpy as np
import pytest

import gavision.cv as gcv

cv2 = pytest.importorskip("cv2")

TRIALS = 20  # per method and mode on 500-point clouds
TRIALS_PLANAR = 50  # on the 30- and 4-point planar clouds (cheap; the 70 % rule needs them)
METHODS = ("SOLVEPNP_ITERATIVE", "SOLVEPNP_EPNP", "SOLVEPNP_P3P", "SOLVEPNP_AP3P",
           "SOLVEPNP_IPPE", "SOLVEPNP_IPPE_SQUARE", "SOLVEPNP_SQPNP")


@pytest.fixture(params=["cv2", "gavision"])
def cv(request):
    return cv2 if request.param == "cv2" else gcv


# ---- the generators of test_solvepnp_ransac.cpp ------------------------------------------------
def generate_pose(points, rng, trials=10):
    """rvec_i ~ U(1e-3, 1); tvec_x,y ~ U(-1, 1), tvec_z ~ U(1e-2, 1); retried (10 times)
    until every point has positive depth."""
    for _ in range(trials):
        rvec = rng.uniform(1e-3, 1.0, 3)
        tvec = np.array([rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(1e-2, 1.0)])
        R = cv2.Rodrigues(rvec)[0]
        if np.all((np.asarray(points, np.float64) @ R.T + tvec)[:, 2] > 0):
            break
    return rvec.reshape(3, 1), tvec.reshape(3, 1)


def generate_3d_cloud(n, rng, pmin=(-1, -1, 5), pmax=(1, 1, 10)):
    return rng.uniform(pmin, pmax, (n, 3)).astype(np.float32)


def generate_planar_cloud(n, rng, tag=False):
    if tag:
        s = rng.uniform(0.01, 1.0) / 2
        return np.array([[-s, s, 0], [s, s, 0], [s, -s, 0], [-s, -s, 0]], np.float32)
    rvec, tvec = generate_pose(np.zeros((1, 3)), rng)
    R = cv2.Rodrigues(rvec.astype(np.float32))[0]
    xy = rng.uniform(-1, 1, (n, 2))
    pts = np.concatenate([xy, np.zeros((n, 1))], 1).astype(np.float32)
    return (pts @ R.T + tvec.astype(np.float32).ravel()).astype(np.float32)


def generate_camera_matrix(rng):
    fx, fy, cx, cy = rng.uniform(1e-3, 100, 4)
    return np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]])


def generate_dist(rng, mode):
    d = np.zeros((4, 1))
    if mode:
        d[:3, 0] = rng.uniform(0.0, 1e-6, 3)
    return d


def _accuracy_ok(results):
    return sum(results) >= 0.7 * len(results)


# ---- Calib3d_SolvePnPRansac.accuracy* -------------------------------------------------------------
@pytest.mark.parametrize("kind", ["3d", "planar", "planar_tag"])
@pytest.mark.parametrize("mode", [0, 1])
def test_solvepnp_ransac_accuracy(cv, kind, mode):
    rng = np.random.default_rng(2024 + mode)
    n = {"3d": 500, "planar": 30, "planar_tag": 4}[kind]
    planar, tag = kind != "3d", kind == "planar_tag"
    points = generate_planar_cloud(n, rng, tag) if planar else generate_3d_cloud(n, rng)
    for name in METHODS:
        method = getattr(cv2, name)
        if (not planar and name == "SOLVEPNP_IPPE") or name == "SOLVEPNP_IPPE_SQUARE":
            continue
        results = []
        for _ in range(TRIALS_PLANAR if planar else TRIALS):
            K = generate_camera_matrix(rng)
            dist = generate_dist(rng, mode)
            rvec_true, tvec_true = generate_pose(points, rng)
            proj = cv2.projectPoints(points, rvec_true, tvec_true, K, dist)[0].reshape(-1, 2)
            proj = proj.astype(np.float32)
            outliers = 0
            for i in range(len(proj)):
                if not tag and rng.uniform() > 0.95:
                    proj[i] = proj[rng.integers(0, len(points) - 1)]
                    outliers += 1
            ok, rvec, tvec, inl = cv.solvePnPRansac(points, proj, K, dist, None, None, False, n,
                                                    0.5, 0.99, None, method)
            n_inl = 0 if inl is None else len(inl)
            success = (n_inl + outliers >= len(points)
                       and np.linalg.norm(rvec - rvec_true) < 1e-2
                       and np.linalg.norm(tvec - tvec_true) < 1e-2)
            results.append(bool(success))
        assert _accuracy_ok(results), (name, kind, mode, sum(results))


# ---- Calib3d_SolvePnP.accuracy* ------------------------------------------------------------------
def _pnp_eps(name, planar, mode):
    eps = {"SOLVEPNP_ITERATIVE": 1e-6, "SOLVEPNP_EPNP": 1e-6, "SOLVEPNP_P3P": 2e-4,
           "SOLVEPNP_AP3P": 1e-4, "SOLVEPNP_IPPE": 1e-6, "SOLVEPNP_IPPE_SQUARE": 1e-6,
           "SOLVEPNP_SQPNP": 1e-6}
    trans, rot = dict(eps), dict(eps)
    if planar:
        if mode == 0:
            trans["SOLVEPNP_EPNP"] = rot["SOLVEPNP_EPNP"] = 5e-3
        else:
            for k in ("SOLVEPNP_ITERATIVE", "SOLVEPNP_P3P", "SOLVEPNP_AP3P", "SOLVEPNP_IPPE",
                      "SOLVEPNP_IPPE_SQUARE"):
                trans[k] = rot[k] = 1e-4
            trans["SOLVEPNP_EPNP"] = rot["SOLVEPNP_EPNP"] = 5e-3
    return trans[name], rot[name]


@pytest.mark.parametrize("kind", ["3d", "planar", "planar_tag"])
@pytest.mark.parametrize("mode", [0, 1])
def test_solvepnp_accuracy(cv, kind, mode):
    rng = np.random.default_rng(7 + mode)
    n = {"3d": 500, "planar": 30, "planar_tag": 4}[kind]
    planar, tag = kind != "3d", kind == "planar_tag"
    points = generate_planar_cloud(n, rng, tag) if planar else generate_3d_cloud(n, rng)
    for name in METHODS:
        if ((not planar and name in ("SOLVEPNP_IPPE", "SOLVEPNP_IPPE_SQUARE"))
                or (not tag and name == "SOLVEPNP_IPPE_SQUARE")):
            continue
        eps_t, eps_r = _pnp_eps(name, planar, mode)
        opoints = points[:4] if name in ("SOLVEPNP_P3P", "SOLVEPNP_AP3P") else points
        results = []
        for _ in range(TRIALS_PLANAR if planar else TRIALS):
            K = generate_camera_matrix(rng)
            dist = generate_dist(rng, mode)
            rvec_true, tvec_true = generate_pose(points, rng)
            proj = cv2.projectPoints(opoints, rvec_true, tvec_true, K, dist)[0]
            proj = proj.reshape(-1, 2).astype(np.float32)
            ok, rvec, tvec = cv.solvePnP(opoints, proj, K, dist, flags=getattr(cv2, name))
            results.append(bool(ok) and np.linalg.norm(rvec - rvec_true) < eps_r
                           and np.linalg.norm(tvec - tvec_true) < eps_t)
        assert _accuracy_ok(results), (name, kind, mode, sum(results))


# ---- Calib3d_SolveP3P.accuracy -------------------------------------------------------------------
@pytest.mark.parametrize("mode", [0, 1])
def test_solvep3p_accuracy(cv, mode):
    rng = np.random.default_rng(11 + mode)
    points = generate_3d_cloud(500, rng)[:3]
    for name, eps in (("SOLVEPNP_P3P", 2e-4), ("SOLVEPNP_AP3P", 1e-4)):
        results = []
        for _ in range(TRIALS):
            K = generate_camera_matrix(rng)
            dist = generate_dist(rng, mode)
            rvec_true, tvec_true = generate_pose(points, rng)
            proj = cv2.projectPoints(points, rvec_true, tvec_true, K, dist)[0]
            proj = proj.reshape(-1, 2).astype(np.float32)
            n, rvecs, tvecs = cv.solveP3P(points, proj, K, dist, getattr(cv2, name))
            ok = n == len(rvecs) == len(tvecs) and n > 0 and any(
                np.linalg.norm(r - rvec_true) < eps and np.linalg.norm(t - tvec_true) < eps
                for r, t in zip(rvecs, tvecs))
            results.append(bool(ok))
        assert _accuracy_ok(results), (name, mode, sum(results))


# ---- fixed-data tests ------------------------------------------------------------------------
K_INPUT = np.array([[5.4794130238156129e+002, 0., 2.9835545700043139e+002],
                    [0., 5.4817724002728005e+002, 2.3062194051986233e+002], [0., 0., 1.]])


def _ransac_input_points():
    p3, p2 = [], []
    for i in range(0, 10, 2):
        p3 += [(5 + i, 3, 2), (5 + i, 3 + i, 2 + i)]
        p2 += [(0, i), (-i, i)]
    return np.array(p3, np.float32), np.array(p2, np.float32)


def test_solvepnp_ransac_input_type(cv):
    p3, p2 = _ransac_input_points()
    outs = []
    for X, u in ((p3, p2), (p3.reshape(-1, 1, 3), p2.reshape(-1, 1, 2)),
                 (p3.reshape(1, -1, 3), p2.reshape(1, -1, 2)), (p3.reshape(10, 3), p2.reshape(10, 2))):
        ok, r, t, _ = cv.solvePnPRansac(X, u, K_INPUT, None)
        assert ok
        outs.append((r, t))
    for r, t in outs[1:]:
        assert np.abs(r - outs[0][0]).max() <= 1e-6 and np.abs(t - outs[0][1]).max() <= 1e-6


def test_solvepnp_ransac_double_support(cv):
    p3, p2 = _ransac_input_points()
    args = (None, None, True, 100, 8.0, 0.999, None, cv2.SOLVEPNP_P3P)
    # OpenCV passes empty rvec / tvec with useExtrinsicGuess=true (ignored by RANSAC)
    rf, tf = np.zeros((3, 1)), np.zeros((3, 1))
    r, t = np.zeros((3, 1)), np.zeros((3, 1))
    _, RF, TF, _ = cv.solvePnPRansac(p3, p2, K_INPUT, None, rf, tf, *args[2:])
    _, R, T, _ = cv.solvePnPRansac(p3.astype(np.float64), p2.astype(np.float64), K_INPUT, None,
                                   r, t, *args[2:])
    assert np.abs(R - RF).max() <= 1e-3 and np.abs(T - TF).max() <= 1e-3


def test_solvepnp_ransac_bad_input_points_19253(cv):
    pts2d = np.array([[-5.38358629e-01, -5.09638414e-02], [-5.07192254e-01, -2.20743284e-01],
                      [-5.43107152e-01, -4.90474701e-02], [-5.54325163e-01, -1.86715424e-01],
                      [-5.59334219e-01, -4.01909500e-02], [-5.43504596e-01, -4.61776406e-02]],
                     np.float32)
    pts3d = np.array([[-3.01153604e-02, -1.55665115e-01, 4.50000018e-01],
                      [4.27827090e-01, 4.28645730e-01, 1.08600008e+00],
                      [-3.14165242e-02, -1.52656138e-01, 4.50000018e-01],
                      [-1.46217480e-01, 5.57961613e-02, 7.17000008e-01],
                      [-4.89348806e-02, -1.38795510e-01, 4.47000027e-01],
                      [-3.13065052e-02, -1.52636901e-01, 4.51000035e-01]], np.float32)
    ok, r, t, inl = cv.solvePnPRansac(pts3d, pts2d, np.eye(3), None, None, None, False, 100,
                                      4.0 / 460.0, 0.99)
    if cv is cv2:
        assert ok and len(inl) == 5
    else:
        # DEPARTURE (kept on purpose): four of the six points coincide to 3 mm, so the 5-point
        # support is what re-paired (shuffled) correspondences reach in 19 % of draws;
        # gavision's significance test refuses it (OpenCV returns the minimal-sample pose)
        assert not ok and inl is None
        import gavision as gv

        est = gv.estimate_absolute_pose(pts2d.astype(np.float64), pts3d.astype(np.float64),
                                        np.eye(3), ransac={"threshold": 4.0 / 460.0,
                                                           "confidence": 0.99,
                                                           "max_iterations": 100})
        assert int(est.num_inliers) == 5 and float(est.ransac_report.chance_rate) > 0.1


def _cube():
    l = -0.1
    return np.array([[-l, -l, -l], [l, -l, -l], [l, l, -l], [-l, l, -l],
                     [-l, -l, l], [l, -l, l], [l, l, l], [-l, l, l]])


@pytest.mark.parametrize("name", METHODS)
def test_solvepnp_input_type(cv, name):
    method = getattr(cv2, name)
    r_true, t_true = np.array([[0.1], [-0.25], [0.467]]), np.array([[-0.21], [0.12], [0.746]])
    if name in ("SOLVEPNP_IPPE", "SOLVEPNP_IPPE_SQUARE"):
        s = 0.05 / 2
        p3 = np.array([[-s, s, 0], [s, s, 0], [s, -s, 0], [-s, -s, 0]])
    elif name in ("SOLVEPNP_P3P", "SOLVEPNP_AP3P"):
        p3 = _cube()[:4]
    else:
        p3 = _cube()
    p3f = p3.astype(np.float32)
    p2 = cv2.projectPoints(p3, r_true, t_true, K_INPUT, None)[0].reshape(-1, 2)
    p2f = cv2.projectPoints(p3f, r_true, t_true, K_INPUT, None)[0].reshape(-1, 2)

    def close(*pairs):
        for a, b in pairs:
            assert np.abs(np.asarray(a, np.float64) - np.asarray(b, np.float64)).max() <= 1e-3

    _, RF, tF = cv.solvePnP(p3f, p2f, K_INPUT.astype(np.float32), None, flags=method)
    _, R, t = cv.solvePnP(p3, p2, K_INPUT, None, flags=method)
    assert RF.dtype == tF.dtype == R.dtype == t.dtype == np.float64  # by default double
    close((R, RF), (t, tF), (r_true, R), (t_true, t), (r_true, RF), (t_true, tF))
    _, R1, t1 = cv.solvePnP(p3f, p2, K_INPUT, None, flags=method)
    _, R2, t2 = cv.solvePnP(p3, p2f, K_INPUT, None, flags=method)
    close((R1, R2), (t1, t2), (r_true, R1), (t_true, t1))
    # preallocated outputs keep their precision
    R1, t1 = np.zeros((3, 1), np.float32), np.zeros((3, 1), np.float64)
    R2, t2 = np.zeros((3, 1), np.float64), np.zeros((3, 1), np.float32)
    _, R1, t1 = cv.solvePnP(p3f, p2, K_INPUT, None, R1, t1, False, method)
    _, R2, t2 = cv.solvePnP(p3, p2f, K_INPUT, None, R2, t2, False, method)
    assert R1.dtype == np.float32 and t1.dtype == np.float64
    assert R2.dtype == np.float64 and t2.dtype == np.float32
    close((R1, R2), (t1, t2), (r_true, R1), (t_true, t1), (r_true, R2), (t_true, t2))
    # solvePnPGeneric: at least one solution, double precision, the first the true pose
    for X, u, KK in ((p3f, p2f, K_INPUT.astype(np.float32)), (p3, p2, K_INPUT),
                     (p3f, p2, K_INPUT), (p3, p2f, K_INPUT)):
        n, Rs, ts, _ = cv.solvePnPGeneric(X, u, KK, None, flags=method)
        assert n > 0 and Rs[0].dtype == ts[0].dtype == np.float64
        close((r_true, Rs[0]), (t_true, ts[0]))
    if name in ("SOLVEPNP_P3P", "SOLVEPNP_AP3P"):
        for X, u in ((p3f, p2f), (p3, p2), (p3f, p2), (p3, p2f)):
            n, Rs, ts = cv.solveP3P(X, u, K_INPUT, None, method)
            assert n > 0 and Rs[0].dtype == np.float64
            assert min(np.abs(r - r_true).max() for r in Rs) <= 1e-3


K_GUESS = np.array([[605.4, 0.0, 317.35], [0.0, 601.2, 242.63], [0.0, 0.0, 1.0]])


def _guess_points(L=0.1):
    return np.array([[-L, -L, 0.0], [L, -L, 0.0], [L, L, 0.0], [-L, L, L / 2], [0, 0, -L / 2]])


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_solvepnp_iterative_initial_guess(cv, dtype):
    p3 = _guess_points().astype(dtype)
    if dtype == np.float64:
        r_true, t_true = np.array([[0.3], [-0.2], [0.75]]), np.array([[0.15], [-0.2], [1.5]])
        r_est, t_est = np.array([[0.1], [-0.1], [0.1]]), np.array([[0.0], [-0.5], [1.0]])
    else:
        r_true = np.array([[-0.75], [0.4], [0.34]], np.float32)
        t_true = np.array([[-0.15], [0.35], [1.58]], np.float32)
        r_est = np.array([[-0.1], [0.1], [0.1]], np.float32)
        t_est = np.array([[0.0], [0.0], [1.0]], np.float32)
    p2 = cv2.projectPoints(p3, r_true, t_true, K_GUESS.astype(dtype), None)[0].reshape(-1, 2)
    cv.solvePnP(p3, p2, K_GUESS.astype(dtype), None, r_est, t_est, True, cv2.SOLVEPNP_ITERATIVE)
    # written in place, in the given precision
    assert r_est.dtype == t_est.dtype == dtype
    assert np.abs(r_true - r_est).max() <= 1e-6 and np.abs(t_true - t_est).max() <= 1e-6


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_solvepnp_generic(cv, dtype):
    rng = np.random.default_rng(5)
    L = 0.1
    p3_ = np.array([[-L, L, 0], [L, L, 0], [L, -L, 0], [-L, -L, 0], [-L, L, L / 2],
                    [0, 0, -L / 2]], dtype)
    for _ in range(10):
        r_true, t_true = generate_pose(p3_, rng)
        p2_ = cv2.projectPoints(p3_, r_true, t_true, K_GUESS.astype(dtype), None)[0].reshape(-1, 2)
        for name in METHODS:
            four = name in ("SOLVEPNP_P3P", "SOLVEPNP_AP3P", "SOLVEPNP_IPPE", "SOLVEPNP_IPPE_SQUARE")
            p3, p2 = (p3_[:4], p2_[:4]) if four else (p3_, p2_)
            n, rvecs, tvecs, errs = cv.solvePnPGeneric(p3, p2, K_GUESS.astype(dtype), None,
                                                       flags=getattr(cv2, name))
            assert n > 0 and len(rvecs) == len(tvecs) == len(errs)
            assert np.all(np.diff(np.asarray(errs).ravel()) >= 0)  # sorted
            thr = 1e-2 if name == "SOLVEPNP_P3P" else 1e-4
            assert any(np.linalg.norm(r - r_true) < thr and np.linalg.norm(t - t_true) < thr
                       for r, t in zip(rvecs, tvecs)), name


def test_solvepnp_iterative_invalid_pose_returns_false(cv):
    K = np.array([[1000.0, 0, 500], [0, 1000.0, 500], [0, 0, 1]])
    obj = np.array([[0, 0, 0], [1, 0, 0], [0, 0, 1], [-1, 0, 0], [0, 0, -1], [0, 2, 0]], np.float32)
    img = np.array([[500, 500], [600, 500], [500, 400], [400, 500], [500, 600], [500, 500]],
                   np.float32)
    ok, r, t = cv.solvePnP(obj, img, K, np.zeros((4, 1)), flags=cv2.SOLVEPNP_ITERATIVE)
    p = cv2.projectPoints(obj, r, t, K, None)[0].reshape(-1, 2)
    rms = float(np.sqrt(np.mean(np.sum((p - img) ** 2, axis=1))))
    # OpenCV's intent: never success with a huge reprojection error
    if cv is cv2 and ok and rms > 1.0:
        pytest.xfail("OpenCV 5.1 predates the fix of opencv#25094 (success at 3e18 px RMS)")
    assert not ok or rms < 1.0
    if cv is gcv:
        # DEPARTURE (kept on purpose): an exact pose exists (x kept, y -> z, z -> -y, t = (0,
        # 0, 10)); gavision's global search finds it, so it reports success, at 1e-14 px
        assert ok and rms < 1e-6


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
@pytest.mark.parametrize("fn", ["solvePnPRefineLM", "solvePnPRefineVVS"])
def test_solvepnp_refine3pts(cv, dtype, fn):
    L = 0.1
    p3 = np.array([[-L, -L, 0.0], [L, -L, 0.0], [L, L, 0.0]], dtype)
    if dtype == np.float64:
        r_true, t_true = np.array([[0.3], [-0.2], [0.75]]), np.array([[0.15], [-0.2], [1.5]])
        r_est, t_est = np.array([[0.2], [-0.1], [0.6]]), np.array([[0.05], [-0.05], [1.0]])
    else:
        r_true = np.array([[-0.75], [0.4], [0.34]], np.float32)
        t_true = np.array([[-0.15], [0.35], [1.58]], np.float32)
        r_est = np.array([[-0.5], [0.2], [0.2]], np.float32)
        t_est = np.array([[0.0], [0.2], [1.0]], np.float32)
    K = K_GUESS.astype(dtype)
    p2 = cv2.projectPoints(p3, r_true, t_true, K, None)[0].reshape(-1, 2)
    getattr(cv, fn)(p3, p2, K, None, r_est, t_est)
    assert np.abs(r_true - r_est).max() <= 1e-6 and np.abs(t_true - t_est).max() <= 1e-6


@pytest.mark.parametrize("fn", ["solvePnP", "solvePnPRefineLM", "solvePnPRefineVVS"])
def test_solvepnp_refine(cv, fn):
    p3 = _guess_points()
    r_true, t_true = np.array([[0.3], [-0.2], [0.75]]), np.array([[0.15], [-0.2], [1.5]])
    p2 = cv2.projectPoints(p3, r_true, t_true, K_GUESS, None)[0].reshape(-1, 2)
    r_est, t_est = np.array([[0.1], [-0.1], [0.1]]), np.array([[0.0], [-0.5], [1.0]])
    if fn == "solvePnP":
        cv.solvePnP(p3, p2, K_GUESS, None, r_est, t_est, True, cv2.SOLVEPNP_ITERATIVE)
    else:
        getattr(cv, fn)(p3, p2, K_GUESS, None, r_est, t_est)
    assert np.abs(r_true - r_est).max() <= 1e-6 and np.abs(t_true - t_est).max() <= 1e-6


# ---- Calib3d_EstimateAffineTransform.accuracy (test_affine3d_estimator.cpp) -----------------------
def test_estimate_affine3d_accuracy(cv):
    rng = np.random.default_rng(3)
    # test4Points: exact on 4 points that are not coplanar
    aff = rng.uniform(1, 3, (3, 4))
    f = np.array([[rng.uniform(1, 2), rng.uniform(1, 2), rng.uniform(5, 6)],
                  [rng.uniform(3, 4), rng.uniform(3, 4), rng.uniform(5, 6)],
                  [rng.uniform(1, 2), rng.uniform(3, 4), rng.uniform(5, 6)],
                  [rng.uniform(3, 4), rng.uniform(1, 2), rng.uniform(5, 6)]], np.float32)
    t = (f.astype(np.float64) @ aff[:, :3].T + aff[:, 3]).astype(np.float32)
    ok, est, _ = cv.estimateAffine3D(f.reshape(1, -1, 3), t.reshape(1, -1, 3))
    assert np.abs(est - aff).max() <= 1e-3
    # testNPoints: 60 % exact inliers, 40 % shifted and noisy outliers
    aff = rng.uniform(-2, 2, (3, 4))
    n, m = 100, 60
    f = rng.uniform(0, 100, (n, 3)).astype(np.float32)
    t = (f.astype(np.float64) @ aff[:, :3].T + aff[:, 3]).astype(np.float32)
    t[m:] += 15.0
    t[m:] += (20.0 * rng.uniform(0, 1, (n - m, 3))).astype(np.float32)
    ok, est, outl = cv.estimateAffine3D(f.reshape(1, -1, 3), t.reshape(1, -1, 3))
    assert ok
    assert np.abs(est - aff).max() <= 1e-4
    assert int(outl.sum()) == m and int(outl[:m].sum()) == m


# ---- Rodrigues (CV_RodriguesTest of test_fundam.cpp); projectPoints' Jacobian (gavision's check) ---
@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("layout", [(1, 1, 3), (1, 3), (3, 1)])
def test_rodrigues(cv, dtype, layout):
    """CV_RodriguesTest: r ~ U(0, 2 pi)^3 wrapped to |r| <= pi; R, the round trip r -> R ->
    r, the Jacobians against the reference (here central differences of cv2), and
    J J1 = I (when 1e-7 < |J1|_inf < 1000), all to OpenCV's 1e-2."""
    rng = np.random.default_rng(12)
    for _ in range(50):
        r = rng.uniform(0, 2 * np.pi, 3)
        th0 = np.linalg.norm(r)
        th1 = np.fmod(th0, 2 * np.pi)
        if th1 > np.pi:
            th1 = -(2 * np.pi - th1)
        r = r * th1 / (th0 if th0 else 1.0)
        v = r.reshape(layout).astype(dtype)
        R, J = cv.Rodrigues(v)
        Rr, _ = cv2.Rodrigues(r)
        assert R.shape == (3, 3) and R.dtype == dtype and np.abs(R - Rr).max() < 1e-2
        h = 1e-6
        num = np.stack([(cv2.Rodrigues(r + h * e)[0] - cv2.Rodrigues(r - h * e)[0]).ravel()
                        / (2 * h) for e in np.eye(3)])
        assert J.shape == (3, 9) and np.abs(J - num).max() < 1e-2
        v2, J1 = cv.Rodrigues(R)
        assert v2.shape == (3, 1) and J1.shape == (9, 3)
        assert np.abs(v2.ravel() - r).max() < 1e-2
        nrm = np.abs(J1).max()
        if 1.2e-7 < nrm < 1000:
            assert np.abs(J.astype(np.float64) @ J1.astype(np.float64) - np.eye(3)).max() < 1e-2


def test_project_points_jacobians_against_numerical(cv):
    """Not a port: the full (2N, 15) Jacobian of projectPoints against central differences."""
    rng = np.random.default_rng(9)
    X = rng.uniform(-1, 1, (20, 3)) + [0, 0, 5]
    K = np.array([[600.0, 0, 320], [0, 610.0, 240], [0, 0, 1]])
    dist = np.array([-0.1, 0.01, 1e-3, -1e-3, 0.001])
    r, t = np.array([0.1, -0.2, 0.3]), np.array([0.2, -0.1, 0.5])
    p, J = cv.projectPoints(X, r, t, K, dist)
    params = np.concatenate([r, t, [K[0, 0], K[1, 1], K[0, 2], K[1, 2]], dist])

    def proj(q):
        Kq = np.array([[q[6], 0, q[8]], [0, q[7], q[9]], [0, 0, 1]])
        return cv2.projectPoints(X, q[:3], q[3:6], Kq, q[10:])[0].ravel()

    h = 1e-6
    num = np.stack([(proj(params + h * e) - proj(params - h * e)) / (2 * h)
                    for e in np.eye(len(params))], axis=1)
    assert J.shape == num.shape == (40, 15)
    assert np.abs(J - num).max() < 1e-3 * (1 + np.abs(num).max())


# ---- CV_HomographyTest (test_homography.cpp), the exact-data part ---------------------------------
@pytest.mark.parametrize("N", [4, 5, 6, 7, 8, 10, 20, 50, 100, 303])
def test_homography_exact(cv, N):
    """Points U(0, 100)^2 (float32), H a rotation by U(0, 2 pi) plus a translation
    U(0, 10)^2 (computed in float32, as OpenCV does); every method (0, RANSAC, LMEDS, RHO)
    and the (1, N, 2) / (N, 2) layouts in every combination: |H - H_found| <= 1e-2 in the
    L1, L2 and max norms, and the RANSAC mask all ones (values 0 / 1)."""
    rng = np.random.default_rng(100 + N)
    src = (rng.uniform(0, 1, (N, 2)) * 100.0).astype(np.float32)
    fi = rng.uniform(0, 2 * np.pi)
    tx, ty = rng.uniform(0, 1, 2) * np.sqrt(100.0)
    H64 = np.array([[np.cos(fi), -np.sin(fi), tx], [np.sin(fi), np.cos(fi), ty], [0, 0, 1.0]])
    H32 = H64.astype(np.float32)
    d3 = H32 @ np.concatenate([src, np.ones((N, 1), np.float32)], 1).T
    dst = (d3[:2] / d3[2]).T.astype(np.float32)
    layouts = [(src.reshape(1, -1, 2), dst.reshape(1, -1, 2)), (src.reshape(1, -1, 2), dst),
               (src, dst.reshape(1, -1, 2)), (src, dst)]
    for method in (0, cv2.LMEDS, cv2.RHO):
        for a, b in layouts:
            H, _ = cv.findHomography(a, b, method)
            assert H.shape == (3, 3)
            for ord_ in (1, 2, np.inf):  # cv::norm of the difference
                assert np.linalg.norm((H - H64).ravel(), ord_) <= 1e-2, (method, ord_)
    for a, b in layouts:
        H, mask = cv.findHomography(a, b, cv2.RANSAC, 3.0)
        assert H.shape == (3, 3) and mask.shape == (N, 1)
        for ord_ in (1, 2, np.inf):
            assert np.linalg.norm((H - H64).ravel(), ord_) <= 1e-2, ("RANSAC", ord_)
        assert np.count_nonzero(mask) == N and mask.max() <= 1
