"""gavision.cv: OpenCV drop-in front ends, checked against OpenCV itself (the swap test on
real chessboard photos, layouts, dtypes, flags, Rodrigues, projection, Umeyama) and on the
regimes where gavision's answer must differ (pure noise, non-finite correspondences)."""

from __future__ import annotations

import pathlib

import numpy as np
import pytest

import gavision as gv
import gavision.cv as gcv
from gavision.errors import NonFiniteError, OptionError, ShapeError

cv2 = pytest.importorskip("cv2")

DATA = pathlib.Path(__file__).resolve().parents[1] / "examples" / "data"
K = np.array([[800.0, 0.0, 320.0], [0.0, 790.0, 240.0], [0.0, 0.0, 1.0]])


def rot_angle(r1, r2) -> float:
    R1, R2 = cv2.Rodrigues(np.asarray(r1, float))[0], cv2.Rodrigues(np.asarray(r2, float))[0]
    return float(np.linalg.norm(cv2.Rodrigues(R1.T @ R2)[0]))  # arccos(trace) loses 1e-8


def scene(rng, n=40, dist=None, noise=0.0):
    X = rng.uniform(-1, 1, (n, 3)) + [0, 0, 6]
    rvec, tvec = rng.normal(0, 0.3, 3), rng.normal(0, 0.3, 3)
    u = cv2.projectPoints(X, rvec, tvec, K, dist)[0][:, 0] + rng.normal(0, noise, (n, 2))
    return X, u, rvec, tvec


# ---- the swap test -------------------------------------------------------------------------
SCRIPT = '''
import glob
import numpy as np
import cv2

pattern = (9, 6)
objp = np.zeros((9 * 6, 3), np.float32)
objp[:, :2] = np.mgrid[0:9, 0:6].T.reshape(-1, 2) * 25.0  # 25 mm squares
obj_points, img_points = [], []
for name in sorted(glob.glob(DATA + "/left*.jpg")):
    gray = cv2.imread(name, cv2.IMREAD_GRAYSCALE)
    found, corners = cv2.findChessboardCorners(gray, pattern)
    if not found:
        continue
    corners = cv2.cornerSubPix(gray, corners, (11, 11), (-1, -1),
                               (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 30, 1e-3))
    obj_points.append(objp)
    img_points.append(corners)
rms, K, dist, rvecs, tvecs = cv2.calibrateCamera(obj_points, img_points, gray.shape[::-1],
                                                 None, None)
poses = []
for objp_i, corners, rvec0, tvec0 in zip(obj_points, img_points, rvecs, tvecs):
    ok, rvec, tvec = cv2.solvePnP(objp_i, corners, K, dist)
    ok_r, rvec_r, tvec_r, inliers = cv2.solvePnPRansac(objp_i, corners, K, dist)
    ok_g, rvec_g, tvec_g = cv2.solvePnP(objp_i, corners, K, dist, rvec0, tvec0, True)
    rvec_lm, tvec_lm = cv2.solvePnPRefineLM(objp_i, corners, K, dist, rvec0.copy(), tvec0.copy())
    R, _ = cv2.Rodrigues(rvec)
    proj, _ = cv2.projectPoints(objp_i, rvec, tvec, K, dist)
    err = float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - corners.reshape(-1, 2)) ** 2, 1))))
    poses.append(dict(ok=ok, rvec=rvec, tvec=tvec, ok_r=ok_r, rvec_r=rvec_r, tvec_r=tvec_r,
                      inliers=inliers, rvec_g=rvec_g, tvec_g=tvec_g, rvec_lm=rvec_lm,
                      tvec_lm=tvec_lm, R=R, err=err))
'''
POSE_CALLS = ("solvePnPRansac", "solvePnPRefineLM", "solvePnP", "Rodrigues", "projectPoints")


def run_script(swap: bool) -> dict:
    src = SCRIPT
    if swap:
        for name in POSE_CALLS:
            src = src.replace(f"cv2.{name}(", f"gv.cv.{name}(")
        src = "import gavision as gv\nimport gavision.cv\n" + src
    ns: dict = {"DATA": str(DATA)}
    exec(compile(src, f"<swap={swap}>", "exec"), ns)
    return ns


@pytest.fixture(scope="module")
def swap_runs():
    return run_script(False), run_script(True)


def test_swap_script_really_swaps():
    src = SCRIPT
    for name in POSE_CALLS:
        src = src.replace(f"cv2.{name}(", f"gv.cv.{name}(")
    assert src.count("gv.cv.") == 6 and "cv2.solvePnP" not in src
    assert len(sorted(DATA.glob("left*.jpg"))) == 13


def test_swap_gives_opencvs_poses_to_1e6(swap_runs):
    ref, ours = swap_runs
    assert len(ref["poses"]) == len(ours["poses"]) == 13
    for a, b in zip(ref["poses"], ours["poses"]):
        for key in ("rvec", "tvec", "rvec_r", "tvec_r", "rvec_g", "tvec_g", "rvec_lm", "tvec_lm"):
            assert b[key].shape == a[key].shape == (3, 1) and b[key].dtype == np.float64
        assert a["ok"] and b["ok"] and a["ok_r"] and b["ok_r"]
        for r, t in (("rvec", "tvec"), ("rvec_r", "tvec_r"), ("rvec_g", "tvec_g"),
                     ("rvec_lm", "tvec_lm")):
            assert rot_angle(a[r], b[r]) < 1e-6, r
            assert np.linalg.norm(a[t] - b[t]) < 1e-6 * np.linalg.norm(a[t]), t
        assert b["inliers"].dtype == np.int32 and b["inliers"].shape == a["inliers"].shape
        np.testing.assert_array_equal(np.sort(b["inliers"][:, 0]), np.sort(a["inliers"][:, 0]))
        np.testing.assert_allclose(b["R"], a["R"], atol=1e-6)
        assert abs(a["err"] - b["err"]) < 1e-5  # float32 pixels (objp is float32)


def test_swap_is_at_least_as_close_to_the_optimum(swap_runs):
    """Where the two differ, gavision's LM reached the lower least-squares cost."""
    ref, ours = swap_runs
    K, dist = ref["K"], ref["dist"]
    for a, b, objp, corners in zip(ref["poses"], ours["poses"], ref["obj_points"],
                                   ref["img_points"]):
        def cost(r, t):
            p = cv2.projectPoints(objp.astype(np.float64), r, t, K, dist)[0].reshape(-1, 2)
            return float(np.sum((p - corners.reshape(-1, 2).astype(np.float64)) ** 2))
        assert cost(b["rvec"], b["tvec"]) <= cost(a["rvec"], a["tvec"]) * (1 + 1e-12)


# ---- layouts, dtypes, flags ------------------------------------------------------------
def test_every_opencv_layout_gives_the_same_pose(rng):
    X, u, rvec, tvec = scene(rng)
    ref = gcv.solvePnP(X, u, K, None)
    assert ref[0] and rot_angle(ref[1], rvec) < 1e-9
    layouts = [
        (X[:, None], u[:, None]),
        (X[None], u[None]),
        (X.astype(np.float32), u.astype(np.float32)),
        (X.tolist(), u.tolist()),
        (X[:, None].astype(np.float32), u[None]),
    ]
    for Xl, ul in layouts:
        ok, r, t = gcv.solvePnP(Xl, ul, K.tolist(), np.zeros((1, 5)))
        assert ok and r.shape == (3, 1) and t.shape == (3, 1) and r.dtype == np.float64
        tol = 1e-4 if np.asarray(Xl).dtype == np.float32 or np.asarray(ul).dtype == np.float32 else 1e-10
        assert rot_angle(r, ref[1]) < tol
    with pytest.raises(ShapeError, match="imagePoints"):
        gcv.solvePnP(X, u[:, :1], K, None)
    with pytest.raises(ShapeError, match="numbers of points differ"):
        gcv.solvePnP(X, u[:-1], K, None)
    with pytest.raises(ShapeError, match="objectPoints"):
        gcv.solvePnP(X.T, u, K, None)


def test_flags_match_opencv_values_and_all_run(rng):
    X, u, rvec, tvec = scene(rng, n=4)
    Xp = X.copy()
    for name, (value, _, _) in gcv.SOLVEPNP.items():
        assert getattr(cv2, name) == value == getattr(gcv, name)
        ok, r, t = gcv.solvePnP(X, u, K, None, flags=getattr(cv2, name))
        assert ok and rot_angle(r, rvec) < 1e-8, name
        assert np.allclose(t[:, 0], tvec, atol=1e-8)
        assert gcv.solvePnP(Xp, u, K, None, flags=name)[0]
    with pytest.raises(OptionError, match="flags"):
        gcv.solvePnP(X, u, K, None, flags=99)
    with pytest.raises(OptionError, match="useExtrinsicGuess"):
        gcv.solvePnP(X, u, K, None, useExtrinsicGuess=True)


@pytest.mark.parametrize("n_dist", [4, 5, 8, 12, 14])
def test_full_distortion_vectors(rng, n_dist):
    dist = np.array([-0.2, 0.05, 1e-3, -5e-4, 0.01, 0.05, 0.01, 0.001, 1e-3, -1e-3, 2e-3,
                     1e-4, 0.01, -0.02][:n_dist])
    X, u, rvec, tvec = scene(rng, dist=dist)
    ok, r, t = gcv.solvePnP(X, u, K, dist.reshape(-1, 1))
    assert ok and rot_angle(r, rvec) < 1e-9 and np.allclose(t[:, 0], tvec, atol=1e-9)
    ok, r, t, inl = gcv.solvePnPRansac(X, u[:, None], K, dist[None])
    assert ok and len(inl) == len(X) and rot_angle(r, rvec) < 1e-9


def test_tiny_skew_from_decompose_projection_matrix(rng):
    X, u, rvec, tvec = scene(rng)
    P = K @ np.hstack([cv2.Rodrigues(rvec)[0], tvec[:, None]])
    Kd = cv2.decomposeProjectionMatrix(P)[0]
    ok, r, t = gcv.solvePnP(X, u, Kd / Kd[2, 2], None)
    assert ok and rot_angle(r, rvec) < 1e-9


# ---- RANSAC --------------------------------------------------------------------------------
def test_ransac_with_outliers_and_nonfinite_rows(rng):
    X, u, rvec, tvec = scene(rng, n=100, noise=0.5)
    bad = rng.choice(100, 30, replace=False)
    u[bad] = rng.uniform(0, 640, (30, 2))
    X[5, 2] = np.inf  # a missing depth
    u[7, 0] = np.nan
    ok, r, t, inl = gcv.solvePnPRansac(X, u, K, None)
    assert ok and inl.dtype == np.int32 and inl.shape[1] == 1
    assert 5 not in inl and 7 not in inl
    good = np.setdiff1d(np.arange(100), np.r_[bad, 5, 7])
    assert set(good) <= set(inl[:, 0]) | set(bad)  # every clean point kept
    assert len(set(inl[:, 0]) & set(bad)) <= 2  # an outlier may land within 8 px by chance
    fin = np.isfinite(X).all(1) & np.isfinite(u).all(1)
    ok_cv, r_cv, t_cv, inl_cv = cv2.solvePnPRansac(X[fin], u[fin], K, None)
    assert rot_angle(r, rvec) < 5e-3 and rot_angle(r, r_cv) < 5e-3
    with pytest.raises(NonFiniteError):
        gcv.solvePnP(X, u, K, None)


def test_ransac_on_pure_noise_fails_honestly(rng):
    X = rng.uniform(-1, 1, (60, 3)) + [0, 0, 6]
    u = rng.uniform(0, 640, (60, 2))
    ok, r, t, inl = gcv.solvePnPRansac(X, u, K, None)
    assert ok is False and inl is None
    assert np.all(np.isfinite(r)) and np.all(np.isfinite(t)) and r.shape == (3, 1)
    ok, r, t, inl = gcv.solvePnPRansac(X[:3], u[:3], K, None)
    assert ok is False and inl is None


def test_ransac_usac_overload(rng):
    X, u, rvec, tvec = scene(rng, n=50)
    params = cv2.UsacParams()
    params.threshold, params.confidence, params.maxIterations = 2.0, 0.999, 500
    ok, Kout, r, t, inl = gcv.solvePnPRansac(X, u, K, None, params=params)
    ref = cv2.solvePnPRansac(X, u, K, None, params=params)
    assert len(ref) == 5 and ok and ref[0]
    np.testing.assert_array_equal(Kout, K)
    # noise-free data: ours is exact; USAC's polish stops ~1e-6 rad short
    assert rot_angle(r, rvec) < 1e-9 and rot_angle(r, ref[2]) < 1e-5 and len(inl) == 50


def test_generic_and_refine_shapes(rng):
    X, u, rvec, tvec = scene(rng, noise=0.3)
    n, rvecs, tvecs, errs = gcv.solvePnPGeneric(X, u, K, None)
    ref = cv2.solvePnPGeneric(X, u, K, None)
    assert n == ref[0] == 1 and errs.shape == (1, 1) and errs.dtype == np.float64
    assert rot_angle(rvecs[0], ref[1][0]) < 1e-6
    assert abs(errs[0, 0] - ref[3][0, 0]) < 1e-6
    r0 = rvec + 0.01
    rc, tc = cv2.solvePnPRefineLM(X, u, K, None, r0[:, None].copy(), tvec[:, None].copy())
    r, t = gcv.solvePnPRefineLM(X, u, K, None, r0[:, None], tvec[:, None],
                                (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-12))
    assert r.shape == rc.shape == (3, 1) and rot_angle(r, rc) < 1e-6
    assert np.linalg.norm(t - tc) < 1e-6 * np.linalg.norm(tc)
    # OpenCV silently returns (3,) / (1, 3) guesses unchanged; gavision refines them
    r1, t1 = gcv.solvePnPRefineLM(X, u, K, None, r0, tvec)
    assert r1.shape == (3,) and rot_angle(r1, rc) < 1e-6
    assert np.array_equal(cv2.solvePnPRefineLM(X, u, K, None, r0.copy(), tvec.copy())[0], r0)
    X[:, :] = X[0]  # all points coincide: no pose
    assert gcv.solvePnPGeneric(X, u, K, None) == (0, (), (), None)


# ---- Rodrigues, projectPoints, 3D-3D ---------------------------------------------------------
def test_rodrigues_matches_opencv(rng):
    rs = list(rng.normal(0, 1.5, (100, 3))) + [np.zeros(3), np.array([1e-6, -2e-6, 3e-7]),
                                               np.array([0.0, 0.0, np.pi]),
                                               np.array([1.0, -1.0, 0.5]) / 1.5 * np.pi]
    for r in rs:
        R, J = gcv.Rodrigues(r)
        Rc, Jc = cv2.Rodrigues(r)
        np.testing.assert_allclose(R, Rc, atol=1e-15)
        # OpenCV's closed form cancels at tiny angles (errors ~1e-11 at 2e-6 rad); ours
        # switches to the series there
        np.testing.assert_allclose(J, Jc, atol=1e-10)
        h = 1e-6
        fd = np.stack([(cv2.Rodrigues(r + h * e)[0] - cv2.Rodrigues(r - h * e)[0]).ravel()
                       / (2 * h) for e in np.eye(3)])
        np.testing.assert_allclose(J, fd, atol=1e-8)
        v, Jv = gcv.Rodrigues(Rc)
        vc, Jvc = cv2.Rodrigues(Rc)
        assert v.shape == (3, 1) and Jv.shape == (9, 3)
        np.testing.assert_allclose(v, vc, atol=1e-9)
        np.testing.assert_allclose(Jv, Jvc, atol=1e-7)
    R32, J32 = gcv.Rodrigues(np.float32([0.1, 0.2, 0.3]).reshape(3, 1))
    assert R32.dtype == np.float32 == cv2.Rodrigues(np.float32([0.1, 0.2, 0.3]))[0].dtype
    with pytest.raises(ShapeError, match="src"):
        gcv.Rodrigues(np.zeros(4))


@pytest.mark.parametrize("n_dist", [None, 4, 5, 8, 12, 14])
def test_project_points_matches_opencv(rng, n_dist):
    full = np.array([-0.2, 0.05, 1e-3, -5e-4, 0.01, 0.05, 0.01, 0.001, 1e-3, -1e-3, 2e-3, 1e-4,
                     0.01, -0.02])
    dist = None if n_dist is None else full[:n_dist]
    X, u, rvec, tvec = scene(rng, dist=dist)
    p, J = gcv.projectPoints(X, rvec[:, None], tvec, K, dist)
    pc, Jc = cv2.projectPoints(X, rvec, tvec, K, dist)
    assert p.shape == pc.shape == (len(X), 1, 2) and J.shape == Jc.shape
    np.testing.assert_allclose(p, pc, atol=1e-9)
    # every column (pose, focal, principal point, each distortion coefficient) analytic
    scale = np.abs(Jc).max(axis=0)
    np.testing.assert_allclose(J / (1 + scale), Jc / (1 + scale), atol=1e-9)
    assert gcv.projectPoints(X.astype(np.float32), rvec, tvec, K, dist)[0].dtype == np.float32


def test_umeyama_matches_opencv(rng):
    X = rng.normal(size=(30, 3))
    R = cv2.Rodrigues(np.array([0.4, -0.3, 2.0]))[0]
    Y = 1.7 * X @ R.T + [1.0, -2.0, 0.5] + rng.normal(0, 0.01, (30, 3))
    T, s = gcv.estimateAffine3D(X, Y, force_rotation=True)
    Tc, sc = cv2.estimateAffine3D(X, Y, force_rotation=True)
    np.testing.assert_allclose(T, Tc, atol=1e-10)
    assert abs(s - sc) < 1e-10 and T.shape == (3, 4) and T.dtype == np.float64
    with pytest.raises(OptionError, match="force_rotation"):
        gcv.estimateAffine3D(X, Y, force_rotation=False)
    ok, T2, s2, mask = gcv.estimateRigid3D(X[:, None], Y[None], scale=True)
    assert ok and s2 == pytest.approx(s, abs=1e-12) and mask.dtype == np.uint8
    Yo = Y.copy()
    Yo[:6] += 5.0
    Yo[7, 0] = np.nan
    ok, T3, s3, mask = gcv.estimateRigid3D(X, Yo, scale=True, ransacThreshold=0.05)
    expected = np.ones(30, np.uint8)
    expected[[0, 1, 2, 3, 4, 5, 7]] = 0
    assert ok and mask.shape == (30, 1)
    np.testing.assert_array_equal(mask[:, 0], expected)
    assert abs(s3 - 1.7) < 0.01
    line = np.outer(np.arange(10.0), [1.0, 2.0, 3.0])
    ok, *_ = gcv.estimateRigid3D(line, line + 1.0)
    assert ok is False


def test_real_photo_example_writes_its_pngs(tmp_path):
    """The example pipeline end to end on the real photos (detect -> PnP + RANSAC -> PNG)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location(
        "real_photo_pnp", DATA.parent / "real_photo_pnp.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    res = mod.main(["--out", str(tmp_path), "--limit", "2"])
    assert len(res["chessboard"]) == 2
    for rec in res["chessboard"]:
        assert rec["success"] and rec["native_success"] and rec["num_inliers"] >= 49
        assert rec["rmse_px"] < 0.5 and rec["native_vs_cv_rad"] < 1e-9
        img = cv2.imread(rec["png"])
        assert img is not None and img.shape == (480, 640, 3)
    box = res["box"]
    assert box["success"] and box["num_inliers"] >= 0.8 * box["num_matches"] and box["rmse_px"] < 1.5
    assert cv2.imread(box["png"]).shape == (384, 512, 3)


# ---- drop-in fidelity on the chessboard photos (issue 21) -----------------------------------
PATTERN = (9, 6)


@pytest.fixture(scope="module")
def boards():
    """The 13 chessboards of examples/data: corners (54, 1, 2) float32 as OpenCV gives them,
    object points (54, 3) float32, and OpenCV's 5-coefficient calibration."""
    objp = np.zeros((54, 3), np.float32)
    objp[:, :2] = np.mgrid[0:9, 0:6].T.reshape(-1, 2) * 25.0
    corners = []
    for name in sorted(DATA.glob("left*.jpg")):
        gray = cv2.imread(str(name), cv2.IMREAD_GRAYSCALE)
        found, c = cv2.findChessboardCorners(gray, PATTERN)
        assert found, name
        c = cv2.cornerSubPix(gray, c, (11, 11), (-1, -1),
                             (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 30, 1e-3))
        corners.append(c.reshape(-1, 1, 2))
    rms, Kc, dist, rvecs, tvecs = cv2.calibrateCamera([objp] * len(corners), corners,
                                                      gray.shape[::-1], None, None)
    return dict(objp=objp, corners=corners, K=Kc, dist=dist, rvecs=rvecs, tvecs=tvecs,
                size=gray.shape[::-1])


def _rms(objp, corners, r, t, Kc, dist) -> float:
    p = cv2.projectPoints(objp.astype(np.float64), r, t, Kc, dist)[0].reshape(-1, 2)
    return float(np.sqrt(np.mean(np.sum((p - corners.reshape(-1, 2)) ** 2, axis=1))))


SPREAD = [0, 8, 45, 53, 22]  # four board corners and one inside


@pytest.mark.parametrize("n", [4, 5])
@pytest.mark.parametrize("native", [True, False])
def test_point1_ransac_solves_4_and_5_clean_points_like_opencv(boards, n, native):
    """Four board corners (+ one inside) per photo. With 5 points both solve all 13. With
    4, P3P's extrapolation to the 4th corner is ill-conditioned on strongly tilted views:
    where no triplet predicts it within the 8 px threshold gavision fails, and OpenCV's
    "success" there is a pose tens of pixels off; everywhere else both solve it, ours at
    least as close to the full-board (54-point calibration) pose."""
    from gavision.kernels.dispatch import native_enabled, set_native_enabled

    before = native_enabled()
    set_native_enabled(native)
    Kc, dist = boards["K"], boards["dist"]
    solved = 0
    try:
        for objp, c, r_full, t_full in zip([boards["objp"]] * 13, boards["corners"],
                                           boards["rvecs"], boards["tvecs"]):
            X, u = objp[SPREAD[:n]], c[SPREAD[:n]]
            ref = cv2.solvePnPRansac(X, u, Kc, dist)
            ok, r, t, inl = gcv.solvePnPRansac(X, u, Kc, dist)
            assert r.shape == t.shape == (3, 1)
            cam = gv.Camera.from_matrix(Kc, dist)
            est = gv.estimate_absolute_pose(u, X, cam, ransac=True, refine=True)
            if not ok:
                assert n == 4 and inl is None and _rms(X, u, ref[1], ref[2], Kc, dist) > 8.0
                continue
            solved += 1
            assert ref[0] and inl.shape == ref[3].shape == (n, 1) and inl.dtype == ref[3].dtype
            assert rot_angle(r, r_full) < 0.03
            assert _rms(X, u, r, t, Kc, dist) <= _rms(X, u, ref[1], ref[2], Kc, dist) + 1e-6
            # the user's minimum is honoured; the native API solves the same problem
            assert not gcv.solvePnPRansac(X, u, Kc, dist, min_inliers=n + 1)[0]
            assert bool(est.success) and int(est.num_inliers) == n
    finally:
        set_native_enabled(before)
    assert solved >= (13 if n == 5 else 12)
    assert gv.RansacOptions().min_inliers is None  # documented: sample_size + 1


def test_point1_significance_keeps_a_model_far_below_a_generous_threshold(rng):
    """Exact data with K = I and OpenCV's default 8 (normalised!) threshold: the chance
    rate at the threshold is near 1, at the inliers' own scale it is not."""
    X = rng.uniform(-1, 1, (12, 3)) + [0, 0, 6]
    r, t = rng.normal(0, 0.3, 3), rng.normal(0, 0.3, 3)
    u = cv2.projectPoints(X, r, t, np.eye(3), None)[0]
    ok_cv = cv2.solvePnPRansac(X, u, np.eye(3), None)[0]
    ok, rv, tv, inl = gcv.solvePnPRansac(X, u, np.eye(3), None)
    assert ok_cv and ok and len(inl) == 12 and rot_angle(rv, r) < 1e-8


def test_point2_extrinsic_guess_is_written_in_place_as_opencv(boards):
    objp, Kc, dist = boards["objp"], boards["K"], boards["dist"]
    for c, r0, t0 in zip(boards["corners"], boards["rvecs"], boards["tvecs"]):
        for dtype in (np.float64, np.float32):
            rc, tc = (r0 + 0.02).astype(dtype), t0.astype(dtype) * 1.01
            rg, tg = rc.copy(), tc.copy()
            okc, rc2, tc2 = cv2.solvePnP(objp, c, Kc, dist, rc, tc, True)
            okg, rg2, tg2 = gcv.solvePnP(objp, c, Kc, dist, rg, tg, True)
            assert (rc2 is rc) and (rg2 is rg) and (tc2 is tc) and (tg2 is tg)
            assert rg.dtype == rc.dtype == dtype and rg.shape == (3, 1)
            tol = 1e-6 if dtype == np.float64 else 1e-5
            assert rot_angle(rg, rc) < tol and np.linalg.norm(tg - tc) < tol * np.linalg.norm(tc) * 10
        # (3,) guesses: OpenCV returns new (3, 1) arrays and leaves the input; so do we
        r3, t3 = r0.ravel().copy(), t0.ravel().copy()
        okc, rc2, _ = cv2.solvePnP(objp, c, Kc, dist, r3.copy(), t3.copy(), True)
        okg, rg2, _ = gcv.solvePnP(objp, c, Kc, dist, r3, t3, True)
        assert rg2.shape == rc2.shape == (3, 1) and np.array_equal(r3, r0.ravel())
        # the refinement functions and solvePnPRansac follow the same rule
        for fn in ("solvePnPRefineLM", "solvePnPRefineVVS"):
            rc, tc = r0.copy() + 0.01, t0.copy()
            rg, tg = rc.copy(), tc.copy()
            outc = getattr(cv2, fn)(objp, c, Kc, dist, rc, tc)
            outg = getattr(gcv, fn)(objp, c, Kc, dist, rg, tg)
            assert outc[0] is rc and outg[0] is rg and rot_angle(rg, rc) < 1e-3
            # OpenCV's VVS stops short of the optimum (20 damped steps); LM reaches it
            assert _rms(objp, c, rg, tg, Kc, dist) <= _rms(objp, c, rc, tc, Kc, dist) + 1e-9
        rc, tc = r0.copy(), t0.copy()
        rg, tg = rc.copy(), tc.copy()
        outc = cv2.solvePnPRansac(objp, c, Kc, dist, rc, tc, True)
        outg = gcv.solvePnPRansac(objp, c, Kc, dist, rg, tg, True)
        assert (outc[1] is rc) == (outg[1] is rg) is True and rot_angle(rg, rc) < 1e-5


def test_point3_names_a_script_uses(boards):
    names = [k for k in dir(cv2) if k.startswith(("SOLVEPNP_", "USAC_", "FM_", "SAMPLING_",
                                                   "SCORE_METHOD_", "LOCAL_OPTIM_", "NEIGH_"))]
    names += ["RANSAC", "LMEDS", "RHO", "TERM_CRITERIA_COUNT", "TERM_CRITERIA_EPS",
              "TERM_CRITERIA_MAX_ITER"]
    for name in names:
        assert getattr(gcv, name) == getattr(cv2, name), name
    p, q = cv2.UsacParams(), gcv.UsacParams()
    for a in dir(p):
        if not a.startswith("_") and not callable(getattr(p, a)):
            assert getattr(q, a) == getattr(p, a), a
    objp, Kc, dist = boards["objp"], boards["K"], boards["dist"]
    c = boards["corners"][0]
    # iterationsCount=0: OpenCV accepts it and returns a pose
    ref = cv2.solvePnPRansac(objp, c, Kc, dist, iterationsCount=0)
    ours = gcv.solvePnPRansac(objp, c, Kc, dist, iterationsCount=0)
    assert ref[0] and ours[0] and rot_angle(ours[1], ref[1]) < 1e-5
    # USAC flags in solvePnPRansac
    assert gcv.solvePnPRansac(objp, c, Kc, dist, flags=gcv.USAC_MAGSAC)[0]
    # undistortPoints: layouts, dtypes, R and P
    for src in (c, c.reshape(-1, 2), c.reshape(1, -1, 2), c.astype(np.float64)):
        ref = cv2.undistortPoints(src, Kc, dist)
        ours = gcv.undistortPoints(src, Kc, dist)
        assert ours.shape == ref.shape and ours.dtype == ref.dtype
        np.testing.assert_allclose(ours, ref, atol=1e-5)
    R = cv2.Rodrigues(np.array([0.01, -0.02, 0.005]))[0]
    np.testing.assert_allclose(gcv.undistortPoints(c, Kc, dist, R=R, P=Kc),
                               cv2.undistortPoints(c, Kc, dist, R=R, P=Kc), atol=1e-3)


def test_point3_p3p_and_generic_return_every_solution(boards):
    objp, Kc, dist = boards["objp"], boards["K"], boards["dist"]
    for c in boards["corners"]:
        for idx in ([0, 8, 45], [0, 8, 45, 53]):
            X, u = objp[idx], c[idx]
            nc, rc, tc = cv2.solveP3P(X, u, Kc, dist, cv2.SOLVEPNP_P3P)
            ng, rg, tg = gcv.solveP3P(X, u, Kc, dist, gcv.SOLVEPNP_P3P)
            assert ng == nc >= 1 and all(r.shape == (3, 1) for r in rg)
            # the same set of candidates (in any order)
            for r in rc:
                assert min(rot_angle(r, q) for q in rg) < 1e-4
        X, u = objp[[0, 8, 45, 53]], c[[0, 8, 45, 53]]
        ref = cv2.solvePnPGeneric(X, u, Kc, dist, flags=cv2.SOLVEPNP_P3P)
        ours = gcv.solvePnPGeneric(X, u, Kc, dist, flags=gcv.SOLVEPNP_P3P)
        assert ours[0] == ref[0] and ours[3].dtype == ref[3].dtype == np.float32
        assert ours[3].shape == ref[3].shape == (ref[0], 1)
        assert np.all(np.diff(ours[3][:, 0]) >= 0)  # sorted, best first
        assert rot_angle(ours[1][0], ref[1][0]) < 1e-4
        np.testing.assert_allclose(ours[3], ref[3], rtol=0.05, atol=1e-3)
        # a planar board under IPPE: two solutions, the first the least-squares optimum
        ref = cv2.solvePnPGeneric(objp, c, Kc, dist, flags=cv2.SOLVEPNP_IPPE)
        ours = gcv.solvePnPGeneric(objp, c, Kc, dist, flags=gcv.SOLVEPNP_IPPE)
        assert ours[0] == ref[0] == 2 and ours[3].dtype == ref[3].dtype
        assert ours[3][0, 0] <= ref[3][0, 0] * (1 + 1e-6) and ours[3][1, 0] > ours[3][0, 0]
        assert rot_angle(ours[1][0], ref[1][0]) < 2e-2  # IPPE's closed form is not the optimum


def test_point8_strong_distortion_reaches_the_better_minimum(boards):
    """A 14-coefficient rational + thin-prism + tilted calibration of the same photos
    (k2 ~ 300): LM from several starts is never worse than OpenCV on any view, and
    better on left02 (one start alone ends in a worse local minimum there)."""
    flags = cv2.CALIB_RATIONAL_MODEL | cv2.CALIB_THIN_PRISM_MODEL | cv2.CALIB_TILTED_MODEL
    objp = boards["objp"]
    rms, Kc, dist, _, _ = cv2.calibrateCamera([objp] * 13, boards["corners"], boards["size"],
                                              None, None, flags=flags)
    assert dist.size == 14 and np.abs(dist).max() > 10  # strong
    gains = []
    for c in boards["corners"]:
        okc, rc, tc = cv2.solvePnP(objp, c, Kc, dist)
        okg, rg, tg = gcv.solvePnP(objp, c, Kc, dist)
        ec, eg = _rms(objp, c, rc, tc, Kc, dist), _rms(objp, c, rg, tg, Kc, dist)
        assert okg and eg <= ec * (1 + 1e-5) + 1e-7
        gains.append(ec - eg)
    assert max(gains) > 0.05  # left02: 1.19 px (OpenCV) -> 1.08 px


def test_point9_minimal_sizes_opencv_solves(rng):
    """RANSAC no longer demands sample + 3 inliers: 4-6 point homographies, 5-7 point
    essential matrices and 8-10 point fundamental matrices are solved as by OpenCV, and
    maxIters=1 returns the model of that one sample."""
    Kc = np.array([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]])
    X = rng.uniform(-1, 1, (20, 3)) + [0, 0, 6]
    R = cv2.Rodrigues(np.array([0.05, 0.2, -0.02]))[0]
    t = np.array([-1.0, 0.1, 0.05])

    def proj(P):
        q = P @ Kc.T
        return q[:, :2] / q[:, 2:]

    p1, p2 = proj(X), proj(X @ R.T + t)
    Xp = X.copy()
    Xp[:, 2] = 6 + 0.3 * Xp[:, 0]  # a plane
    q1, q2 = proj(Xp), proj(Xp @ R.T + t)
    for n in (4, 5, 6):
        for m in (cv2, gcv):
            H, mask = m.findHomography(q1[:n], q2[:n], m.RANSAC, 3.0)
            assert H is not None and int(mask.sum()) == n, (m.__name__, n)
    for n in (5, 6, 7):
        for m in (cv2, gcv):
            E, mask = m.findEssentialMat(p1[:n], p2[:n], Kc, m.RANSAC, 0.999, 1.0)
            assert np.abs(E).max() > 0 and int(mask.sum()) == n, (m.__name__, n)
    for n in (8, 9, 10):
        F, mask = gcv.findFundamentalMat(p1[:n], p2[:n], gcv.FM_RANSAC, 3.0, 0.99)
        Fc, _ = cv2.findFundamentalMat(p1[:n], p2[:n], cv2.FM_RANSAC, 3.0, 0.99)
        assert F is not None and Fc is not None and int(mask.sum()) == n
        h1 = np.c_[p1[:n], np.ones(n)]
        h2 = np.c_[p2[:n], np.ones(n)]
        assert np.abs(np.sum(h2 @ (F / np.linalg.norm(F)) * h1, axis=1)).max() < 1e-6
    Hfull = cv2.findHomography(q1, q2)[0]
    for m in (cv2, gcv):
        H, _ = m.findHomography(q1[:10], q2[:10], m.RANSAC, 3.0, maxIters=1)
        assert H is not None and np.abs(H / H[2, 2] - Hfull).max() < 1e-3


@pytest.mark.parametrize("native", [True, False])
def test_point1_min_inliers_default_on_both_paths(native, boards):
    """sample + 1 on the reference and the native RANSAC loops (PnP: C++ ransac_pnp.h,
    3D-3D: C++ rigid_ransac.h): 4 board points solve, 3 (the bare sample) do not."""
    from gavision.kernels.dispatch import native_enabled, set_native_enabled

    before = native_enabled()
    set_native_enabled(native)
    try:
        objp = boards["objp"].astype(np.float64)
        X = objp[SPREAD[:4]] + [0.0, 0.0, 100.0]
        R = cv2.Rodrigues(np.array([0.1, -0.2, 0.3]))[0]
        Y = X @ R.T + [5.0, -3.0, 2.0]
        ok = gv.estimate_rigid(X, Y, ransac={"threshold": 0.5})
        assert bool(ok.success) and int(ok.num_inliers) == 4
        few = gv.estimate_rigid(X[:3], Y[:3], ransac={"threshold": 0.5})
        assert not bool(few.success) and int(few.status) == gv.Status.TOO_FEW_INLIERS
        user = gv.estimate_rigid(X[:3], Y[:3], ransac={"threshold": 0.5, "min_inliers": 3,
                                                       "significance": 0.0})
        assert bool(user.success)
        c = boards["corners"][0].reshape(-1, 2).astype(np.float64)
        cam = gv.Camera.from_matrix(boards["K"], boards["dist"])
        est = gv.estimate_absolute_pose(c[SPREAD[:3]], objp[SPREAD[:3]], cam, ransac=True)
        assert not bool(est.success)
    finally:
        set_native_enabled(before)


def test_point9_homogeneous_point_layouts_as_opencv(boards):
    """findHomography / findFundamentalMat take homogeneous (N, 3) and (N, 1, 3) rows, as
    OpenCV does: the board corners of photos 1 and 2 (a plane: a homography)."""
    a = boards["corners"][0].reshape(-1, 2).astype(np.float64)
    b = boards["corners"][1].reshape(-1, 2).astype(np.float64)
    ah = np.c_[a * 2.0, np.full(54, 2.0)]
    bh = np.c_[b, np.ones(54)]
    for m in (cv2, gcv):
        Href = m.findHomography(a, b)[0]  # each library's own (N, 2) answer
        for x, y in ((ah, bh), (ah[:, None], bh[:, None]), (ah.astype(np.float32), b)):
            H, _ = m.findHomography(x, y)
            assert H.shape == (3, 3) and H.dtype == np.float64 and abs(H[2, 2] - 1) < 1e-12
            np.testing.assert_allclose(H, Href, atol=1e-3 * np.abs(Href).max())
        F, mask = m.findFundamentalMat(ah, bh, m.FM_RANSAC, 3.0, 0.99)
        assert F is None or F.shape[1] == 3
