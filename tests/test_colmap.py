"""gavision.colmap: pycolmap drop-ins, the swap test on the chessboard photos against
pycolmap itself, options mapping, non-finite rows, fallback types without pycolmap."""

from __future__ import annotations

import pathlib
import sys

import numpy as np
import pytest

import gavision as gv
import gavision.colmap as gcol
from gavision.errors import OptionError, ShapeError

cv2 = pytest.importorskip("cv2")
pycolmap = pytest.importorskip("pycolmap")

DATA = pathlib.Path(__file__).resolve().parents[1] / "examples" / "data"

SCRIPT = '''
import glob
import numpy as np
import cv2
import pycolmap

objp = np.zeros((54, 3))
objp[:, :2] = np.mgrid[0:9, 0:6].T.reshape(-1, 2) * 25.0
corners_all = []
for name in sorted(glob.glob(DATA + "/left*.jpg")):
    gray = cv2.imread(name, cv2.IMREAD_GRAYSCALE)
    found, corners = cv2.findChessboardCorners(gray, (9, 6))
    corners = cv2.cornerSubPix(gray, corners, (11, 11), (-1, -1),
                               (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 30, 1e-3))
    corners_all.append(corners.reshape(-1, 2).astype(np.float64))
rms, K, dist, _, _ = cv2.calibrateCamera([objp.astype(np.float32)] * len(corners_all),
                                         [c.astype(np.float32) for c in corners_all],
                                         (640, 480), None, None)
camera = pycolmap.Camera.create_from_model_name(1, "FULL_OPENCV", K[0, 0], 640, 480)
camera.params = [K[0, 0], K[1, 1], K[0, 2], K[1, 2], *dist.ravel(), 0.0, 0.0, 0.0]
refine = pycolmap.AbsolutePoseRefinementOptions()
refine.gradient_tolerance = 1e-12
refine.max_num_iterations = 1000
estimation = pycolmap.AbsolutePoseEstimationOptions()
estimation.ransac.max_error = 8.0  # left02 has corners 5-6 px off: no ambiguity at 8
answers = []
for pts in corners_all:
    pts = pts.copy()
    pts[3] += 40.0  # one gross outlier per image
    ans = pycolmap.estimate_and_refine_absolute_pose(pts, objp, camera, estimation, refine)
    answers.append(ans)
rng = np.random.default_rng(0)
src = 10.0 * rng.normal(size=(40, 3))
tgt = 2.0 * src @ np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]).T + [1.0, 2.0, 3.0]
tgt[:5] += 100.0
rigid = pycolmap.estimate_rigid3d(src[5:], tgt[5:] / 2.0)
sim = pycolmap.estimate_sim3d(src[5:], tgt[5:])
sim_robust = pycolmap.estimate_sim3d_robust(src, tgt)
rigid_robust = pycolmap.estimate_rigid3d_robust(src, tgt / 2.0)
'''
CALLS = ("estimate_and_refine_absolute_pose", "estimate_rigid3d_robust", "estimate_sim3d_robust",
         "estimate_rigid3d", "estimate_sim3d")


def run(swap: bool) -> dict:
    src = SCRIPT
    if swap:
        for name in CALLS:
            src = src.replace(f"pycolmap.{name}(", f"gv.colmap.{name}(")
        src = "import gavision as gv\nimport gavision.colmap\n" + src
    ns: dict = {"DATA": str(DATA)}
    exec(compile(src, f"<swap={swap}>", "exec"), ns)
    return ns


@pytest.fixture(scope="module")
def runs():
    return run(False), run(True)


def angle(a, b) -> float:
    return float((a.rotation.inverse() * b.rotation).angle())


def rel(a, b) -> float:
    return float(np.linalg.norm(a.translation - b.translation) / np.linalg.norm(a.translation))


def test_swap_pnp_same_results(runs):
    ref, ours = runs
    assert SCRIPT.count("pycolmap.estimate") == 5
    assert len(ref["answers"]) == len(ours["answers"]) == 13
    for pts, a, b in zip(ref["corners_all"], ref["answers"], ours["answers"]):
        assert set(a) == set(b) == {"cam_from_world", "num_inliers", "inlier_mask"}
        assert type(b["cam_from_world"]) is pycolmap.Rigid3d
        assert b["num_inliers"] == a["num_inliers"] == 53 and not b["inlier_mask"][3]
        np.testing.assert_array_equal(b["inlier_mask"], a["inlier_mask"])
        assert b["inlier_mask"].dtype == bool
        # pycolmap's Ceres stops at a relative cost change of 1e-6 (function_tolerance), so
        # its pose is that far from the optimum ...
        assert angle(a["cam_from_world"], b["cam_from_world"]) < 1e-5
        assert rel(a["cam_from_world"], b["cam_from_world"]) < 1e-5
        # ... and polishing pycolmap's own answer converges onto ours to 1e-6
        pts = pts.copy()
        pts[3] += 40.0
        pol = gcol.refine_absolute_pose(a["cam_from_world"], pts, ref["objp"], a["inlier_mask"],
                                        ref["camera"], ref["refine"])["cam_from_world"]
        assert angle(pol, b["cam_from_world"]) < 1e-7 and rel(pol, b["cam_from_world"]) < 1e-7


def test_swap_pnp_default_options_reach_a_lower_cost(runs):
    """With pycolmap's default refinement options (gradient_tolerance 1) pycolmap stops
    early; gavision's answer has the lower Cauchy cost on every image."""
    ref, _ = runs
    cam = gv.as_camera(ref["camera"])
    for pts in ref["corners_all"]:
        a = pycolmap.estimate_and_refine_absolute_pose(pts, ref["objp"], ref["camera"])
        b = gcol.estimate_and_refine_absolute_pose(pts, ref["objp"], ref["camera"])
        assert a["num_inliers"] == b["num_inliers"] == 54

        def cost(T):
            xc = ref["objp"] @ T.rotation.matrix().T + T.translation
            return float(np.log1p(np.sum((cam.project(xc) - pts) ** 2, 1)).sum())

        assert cost(b["cam_from_world"]) <= cost(a["cam_from_world"]) * (1 + 1e-9)


def test_swap_3d3d(runs):
    ref, ours = runs
    for key in ("rigid", "sim"):
        a, b = ref[key], ours[key]
        assert type(a) is type(b)
        np.testing.assert_allclose(b.matrix(), a.matrix(), atol=1e-9)
    for key in ("sim_robust", "rigid_robust"):
        a, b = ref[key], ours[key]
        assert set(a) == set(b) == {"tgt_from_src", "num_inliers", "inlier_mask"}
        assert b["num_inliers"] == a["num_inliers"] == 35
        np.testing.assert_array_equal(b["inlier_mask"], a["inlier_mask"])
        np.testing.assert_allclose(b["tgt_from_src"].matrix(), a["tgt_from_src"].matrix(),
                                   atol=1e-9)
    assert abs(ours["sim"].scale - 2.0) < 1e-12


def test_coplanar_rigid_where_pycolmap_returns_none(rng):
    src = np.c_[rng.normal(size=(20, 2)), np.zeros(20)]
    tgt = src + [1.0, 2.0, 3.0]
    ours = gcol.estimate_rigid3d(src, tgt)
    np.testing.assert_allclose(ours.translation, [1.0, 2.0, 3.0], atol=1e-12)
    line = np.outer(np.arange(10.0), [1.0, 2.0, 3.0])
    assert gcol.estimate_rigid3d(line, line + 1.0) is None


def test_nonfinite_rows_are_outliers_and_pure_noise_fails(rng):
    K = np.array([[800.0, 0, 320], [0, 800.0, 240], [0, 0, 1]])
    X = rng.uniform(-1, 1, (50, 3)) + [0, 0, 5]
    u = X[:, :2] / X[:, 2:] * 800 + [320, 240]
    X[4, 2] = np.inf
    u[9] = np.nan
    ans = gcol.estimate_and_refine_absolute_pose(u, X, K)
    assert ans["num_inliers"] == 48 and not ans["inlier_mask"][[4, 9]].any()
    noise = rng.uniform(0, 640, (50, 2))
    assert gcol.estimate_and_refine_absolute_pose(noise, X, K) is None
    poselib_cam = {"model": "PINHOLE", "width": 640, "height": 480,
                   "params": [800.0, 800.0, 320.0, 240.0]}
    assert gcol.estimate_absolute_pose(u, X, poselib_cam)["num_inliers"] == 48


def test_options_mapping_and_errors(rng):
    K = np.array([[800.0, 0, 320], [0, 800.0, 240], [0, 0, 1]])
    X = rng.uniform(-1, 1, (30, 3)) + [0, 0, 5]
    u = X[:, :2] / X[:, 2:] * 800 + [320, 240]
    u[:3] += 3.0  # within 12 px, beyond 2 px
    loose = gcol.estimate_absolute_pose(u, X, K)
    tight = gcol.estimate_absolute_pose(u, X, K, {"ransac": {"max_error": 2.0}})
    assert loose["num_inliers"] == 30 and tight["num_inliers"] == 27
    with pytest.raises(OptionError, match="max_eror"):
        gcol.estimate_absolute_pose(u, X, K, {"ransac": {"max_eror": 2.0}})
    # estimate_focal_length is supported (tests/test_colmap_focal.py); refining the focal
    # without estimating it is not
    with pytest.raises(OptionError, match="refine_focal_length"):
        gcol.estimate_and_refine_absolute_pose(u, X, K, None, {"refine_focal_length": True})
    cov = gcol.estimate_and_refine_absolute_pose(u, X, K, return_covariance=True)["covariance"]
    assert cov.shape == (6, 6) and np.all(np.linalg.eigvalsh(cov) > 0)
    with pytest.raises(ShapeError, match="points2D"):
        gcol.estimate_absolute_pose(u[:, :1], X, K)


def test_without_pycolmap_returns_gavision_types(monkeypatch, rng):
    monkeypatch.setitem(sys.modules, "pycolmap", None)  # import pycolmap -> ImportError
    K = np.array([[800.0, 0, 320], [0, 800.0, 240], [0, 0, 1]])
    X = rng.uniform(-1, 1, (30, 3)) + [0, 0, 5]
    u = X[:, :2] / X[:, 2:] * 800 + [320, 240]
    ans = gcol.estimate_and_refine_absolute_pose(u, X, K)
    T = ans["cam_from_world"]
    assert isinstance(T, gcol.Rigid3d) and T.params.shape == (7,)
    np.testing.assert_allclose(T.matrix(), np.c_[np.eye(3), np.zeros(3)], atol=1e-9)
    src = rng.normal(size=(10, 3))
    S = gcol.estimate_sim3d(src, 3.0 * src + 1.0)
    assert isinstance(S, gcol.Sim3d) and abs(S.scale - 3.0) < 1e-12
    np.testing.assert_allclose(S.matrix(), np.c_[3.0 * np.eye(3), np.ones(3)], atol=1e-12)
    again = gcol.refine_absolute_pose(T, u, X, np.ones(30, bool), K)["cam_from_world"]
    np.testing.assert_allclose(again.matrix(), T.matrix(), atol=1e-9)


# ---- issue 21: minimal problems and one return rule ------------------------------------------
@pytest.mark.parametrize("n", [4, 5])
def test_point1_four_and_five_chessboard_points_as_pycolmap(runs, n):
    ref = runs[0]
    camera, objp = ref["camera"], ref["objp"]
    idx = [0, 8, 45, 53, 22][:n]
    solved = 0
    for pts in ref["corners_all"]:
        theirs = pycolmap.estimate_and_refine_absolute_pose(pts[idx], objp[idx], camera)
        mine = gcol.estimate_and_refine_absolute_pose(pts[idx], objp[idx], camera)
        if theirs is None:
            continue
        if mine is None:
            # gavision refuses where no triplet predicts the 4th corner within 12 px; pycolmap's
            # "success" there reprojects its own 4 points tens of pixels off (left12: ~50 px)
            P = theirs["cam_from_world"]
            xc = objp[idx] @ np.asarray(P.rotation.matrix()).T + np.asarray(P.translation)
            pr = np.array([camera.img_from_cam(x) for x in xc])
            assert n == 4 and np.sqrt(np.mean(np.sum((pr - pts[idx]) ** 2, 1))) > 12.0
            continue
        assert set(mine) == set(theirs)
        assert type(mine["cam_from_world"]) is type(theirs["cam_from_world"])
        assert mine["num_inliers"] == theirs["num_inliers"] == n
        assert mine["inlier_mask"].dtype == theirs["inlier_mask"].dtype
        assert angle(mine["cam_from_world"], theirs["cam_from_world"]) < 0.05
        solved += 1
    assert solved >= 12


def _two_view_scene(rng, K):
    X = rng.uniform(-1, 1, (60, 3)) + [0, 0, 6]
    R = cv2.Rodrigues(np.array([0.02, 0.15, -0.03]))[0]
    t = np.array([-0.8, 0.05, 0.1])
    x1 = cv2.projectPoints(X, np.zeros(3), np.zeros(3), K, None)[0].reshape(-1, 2)
    x2 = cv2.projectPoints(X, cv2.Rodrigues(R)[0], t, K, None)[0].reshape(-1, 2)
    return x1 + rng.normal(0, 0.3, x1.shape), x2 + rng.normal(0, 0.3, x2.shape)


def test_point4_one_return_rule_for_every_function(runs, rng):
    """Every gv.colmap function returns what pycolmap returns: its keys, its types
    (pycolmap.Rigid3d / Sim3d), None on failure."""
    K = runs[0]["K"]
    cam = pycolmap.Camera(model="PINHOLE", width=640, height=480,
                          params=[K[0, 0], K[1, 1], K[0, 2], K[1, 2]])
    x1, x2 = _two_view_scene(rng, K)
    opts = pycolmap.RANSACOptions()
    opts.max_error = 2.0
    cases = [
        ("estimate_relative_pose", (cam, x1, cam, x2, opts)),
        ("estimate_essential_matrix", (x1, x2, cam, cam, opts)),
        ("estimate_fundamental_matrix", (x1, x2, opts)),
        ("estimate_homography_matrix", (x1, x2, opts)),
    ]
    for name, args in cases:
        theirs = getattr(pycolmap, name)(*args)
        mine = getattr(gcol, name)(*args)
        assert set(mine) == set(theirs), name
        for k in theirs:
            assert type(mine[k]) is type(theirs[k]), (name, k)
        if "cam2_from_cam1" in theirs:
            a, b = mine["cam2_from_cam1"], theirs["cam2_from_cam1"]
            assert angle(a, b) < 0.01 and a.inverse().rotation.matrix().shape == (3, 3)
        # failure as pycolmap reports it: None
        few = tuple(a[:3] if isinstance(a, np.ndarray) else a for a in args)
        assert getattr(pycolmap, name)(*few) is None and getattr(gcol, name)(*few) is None
    # absolute pose and 3D-3D: None on failure
    objp = runs[0]["objp"]
    assert gcol.estimate_absolute_pose(x1[:3], objp[:3], cam) is None
    line = np.outer(np.arange(10.0), [1.0, 2.0, 3.0])
    assert gcol.estimate_rigid3d(line, line + 1) is None


def test_point4_without_pycolmap_a_gavision_pose_with_pycolmaps_names(monkeypatch, rng, runs):
    K = runs[0]["K"]
    x1, x2 = _two_view_scene(rng, K)
    monkeypatch.setitem(sys.modules, "pycolmap", None)
    ans = gcol.estimate_relative_pose(K, x1, K, x2, {"threshold": 2.0})
    T = ans["cam2_from_cam1"]
    assert isinstance(T, gcol.Rigid3d) and isinstance(T, gv.Pose)
    R = T.rotation.matrix()
    assert R.shape == (3, 3) and np.allclose(R, T.rotor.as_matrix())
    assert T.rotation.quat.shape == (4,) and T.params.shape == (7,)
    np.testing.assert_allclose(T.inverse().matrix()[:, :3], R.T, atol=1e-12)
    np.testing.assert_allclose((T * T.inverse()).translation, 0.0, atol=1e-12)
    assert set(ans) == {"cam2_from_cam1", "num_inliers", "inlier_mask"}
    assert gcol.estimate_relative_pose(K, x1[:3], K, x2[:3], {"threshold": 2.0}) is None
    S = gcol.estimate_sim3d(x1[:, :1] * np.ones((1, 3)) + rng.normal(size=(60, 3)),
                            2.0 * (x1[:, :1] * np.ones((1, 3))) + 1.0)
    assert S is None or isinstance(S, gcol.Sim3d)
    src = rng.normal(size=(10, 3))
    S = gcol.estimate_sim3d(src, 3.0 * src + 1.0)
    assert isinstance(S, gv.Similarity) and S.params.shape == (8,) and abs(S.params[-1] - 3) < 1e-12
