"""estimate_two_view_geometry (model selection) and the PURE_ROTATION status against
analytic ground truth: general, planar, pure-rotation and pure-noise scenes."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import gavision as gv
from gavision import Status
from gavision.two_view import CONFIGURATIONS as C

K = np.array([[600.0, 0, 320], [0, 600, 240], [0, 0, 1]])


def scene(seed, n=120, *, baseline=1.0, planar=False, noise=0.3, outliers=0.0):
    rng = np.random.default_rng(seed)
    R = Rotation.from_rotvec(rng.normal(scale=0.1, size=3)).as_matrix()
    t = rng.normal(size=3)
    t = baseline * t / np.linalg.norm(t)
    X = rng.uniform(-2, 2, (n, 3)) + [0, 0, 8]
    if planar:
        X[:, 2] = 8 + 0.4 * X[:, 0] - 0.2 * X[:, 1]
    X2 = X @ R.T + t
    u1 = X @ K.T
    u2 = X2 @ K.T
    u1 = u1[:, :2] / u1[:, 2:] + rng.normal(scale=noise, size=(n, 2))
    u2 = u2[:, :2] / u2[:, 2:] + rng.normal(scale=noise, size=(n, 2))
    bad = rng.uniform(size=n) < outliers
    u2[bad] = rng.uniform([0, 0], [640, 480], (int(bad.sum()), 2))
    return u1, u2, R, t


def rot_err_deg(rotor, R):
    Rm = np.asarray(rotor.as_matrix())
    c = (np.trace(Rm.T @ R) - 1) / 2
    return np.degrees(np.arccos(np.clip(c, -1, 1)))


@pytest.mark.parametrize("seed", range(3))
def test_general_scene_is_calibrated_with_pose(seed):
    u1, u2, R, t = scene(seed, outliers=0.2)
    geo = gv.estimate_two_view_geometry(u1, u2, K)
    assert int(geo.config) == C["CALIBRATED"] and bool(geo.pose_defined)
    assert rot_err_deg(geo.rotor, R) < 0.3
    assert np.degrees(np.arccos(np.clip(np.dot(geo.translation, t / np.linalg.norm(t)), -1, 1))) < 3.0
    # the inliers are the true ones (outliers drawn uniformly may fall on the model rarely)
    assert geo.num_inliers_epipolar >= 0.75 * 120
    # F = K^-T E K^-1 satisfies the epipolar constraint in pixels on the inliers
    h1 = np.c_[u1, np.ones(len(u1))][geo.inliers_epipolar]
    h2 = np.c_[u2, np.ones(len(u2))][geo.inliers_epipolar]
    F = np.asarray(geo.F)
    Fx1, Ftx2 = h1 @ F.T, h2 @ F
    sampson = np.abs(np.sum(h2 * Fx1, -1)) / np.sqrt(Fx1[:, 0] ** 2 + Fx1[:, 1] ** 2 + Ftx2[:, 0] ** 2
                                                     + Ftx2[:, 1] ** 2)
    assert np.median(sampson) < 0.5


@pytest.mark.parametrize("seed", range(3))
def test_pure_rotation_is_panoramic_rotation_found_translation_undefined(seed):
    u1, u2, R, t = scene(seed, baseline=0.0, outliers=0.2)
    geo = gv.estimate_two_view_geometry(u1, u2, K)
    assert int(geo.config) == C["PANORAMIC"]
    assert not bool(geo.pose_defined) and np.all(np.asarray(geo.translation) == 0)
    assert rot_err_deg(geo.rotor, R) < 0.3
    # the relative-pose entry point reports the same honestly
    est = gv.estimate_relative_pose(u1, u2, K, ransac=True)
    assert int(est.status) == Status.PURE_ROTATION and not bool(est.success)
    assert rot_err_deg(est.rotor, R) < 0.3


@pytest.mark.parametrize("seed", range(3))
def test_planar_scene_is_planar(seed):
    u1, u2, R, t = scene(seed, planar=True, outliers=0.2)
    geo = gv.estimate_two_view_geometry(u1, u2, K)
    assert int(geo.config) == C["PLANAR"]
    assert geo.num_inliers_homography >= 0.8 * geo.num_inliers_epipolar
    # the homography maps the plane's points: x2 ~ H x1 within the noise on its inliers
    H = np.asarray(geo.H)
    q = np.c_[u1, np.ones(len(u1))] @ H.T
    err = np.linalg.norm(q[:, :2] / q[:, 2:] - u2, axis=-1)[geo.inliers_homography]
    assert np.median(err) < 1.5
    if bool(geo.pose_defined):
        assert rot_err_deg(geo.rotor, R) < 1.5  # peers: ~1.2 deg on such planes


def test_uncalibrated_and_planar_or_panoramic_without_cameras():
    u1, u2, R, t = scene(4, outliers=0.1)
    geo = gv.estimate_two_view_geometry(u1, u2)
    assert int(geo.config) == C["UNCALIBRATED"] and not bool(geo.pose_defined)
    u1, u2, R, t = scene(5, baseline=0.0)
    assert int(gv.estimate_two_view_geometry(u1, u2).config) == C["PLANAR_OR_PANORAMIC"]


def test_pure_noise_has_no_confident_pose():
    rng = np.random.default_rng(6)
    u1 = rng.uniform([0, 0], [640, 480], (200, 2))
    u2 = rng.uniform([0, 0], [640, 480], (200, 2))
    geo = gv.estimate_two_view_geometry(u1, u2, K)
    assert not bool(geo.pose_defined)
    assert int(geo.config) == C["DEGENERATE"]


def test_batched_and_bad_input():
    a = [scene(s) for s in range(2)]
    u1 = np.stack([x[0] for x in a])
    u2 = np.stack([x[1] for x in a])
    geo = gv.estimate_two_view_geometry(u1, u2, K)
    assert geo.config.shape == (2,) and geo.inliers_epipolar.shape == (2, 120)
    with pytest.raises(gv.ShapeError):
        gv.estimate_two_view_geometry(u1[..., :5, :], u2[..., :5, :], K)
    with pytest.raises(gv.OptionError):
        gv.estimate_two_view_geometry(u1, u2, None, K)


@pytest.mark.parametrize("kind", ["general", "rotation", "planar"])
def test_colmap_front_end_against_pycolmap(kind):
    pycolmap = pytest.importorskip("pycolmap")
    u1, u2, R, t = scene(7, baseline=0.0 if kind == "rotation" else 1.0, planar=kind == "planar", outliers=0.2)
    cam = pycolmap.Camera(model="PINHOLE", width=640, height=480, params=[600.0, 600.0, 320.0, 240.0])
    cam.has_prior_focal_length = True  # else pycolmap treats the pair as uncalibrated
    ours = gv.colmap.estimate_two_view_geometry(cam, u1, cam, u2)
    ident = np.stack([np.arange(120), np.arange(120)], -1).astype(np.uint32)
    theirs = pycolmap.estimate_two_view_geometry(cam, u1, cam, u2, ident)
    # pycolmap stops at PLANAR_OR_PANORAMIC with cameras; gavision tells the two apart
    expected = {"general": C["CALIBRATED"], "rotation": C["PANORAMIC"], "planar": C["PLANAR"]}[kind]
    assert ours["config"] == expected
    assert int(theirs.config) == expected or (int(theirs.config) == C["PLANAR_OR_PANORAMIC"] and kind != "general")
    assert ours["inlier_matches"].shape[1] == 2 and ours["E"].shape == (3, 3)
    if kind != "planar" or ours["pose_defined"]:
        Rm = np.asarray(ours["cam2_from_cam1"].rotation.matrix())  # a pycolmap.Rigid3d
        assert np.degrees(np.arccos(np.clip((np.trace(Rm.T @ R) - 1) / 2, -1, 1))) < 1.5
    # matches select the rows
    m = np.stack([np.arange(120)[::-1], np.arange(120)[::-1]], -1)
    again = gv.colmap.estimate_two_view_geometry(cam, u1, cam, u2, matches=m)
    assert again["config"] == ours["config"]


@pytest.mark.parametrize("calibrated", [True, False])
def test_native_call_makes_no_numpy_pass_and_names_non_finite_input(calibrated):
    """The model selection reads the points only through the estimators' native calls
    (their input pass checks finiteness and names the argument)."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).parent))
    from test_native_pnp import _numpy_passes

    u1, u2, _, _ = scene(11, n=150, outliers=0.2)
    cams = (K,) if calibrated else ()
    geo = gv.estimate_two_view_geometry(u1, u2, *cams)  # warm
    assert int(geo.config) == (C["CALIBRATED"] if calibrated else C["UNCALIBRATED"])
    assert _numpy_passes(lambda: gv.estimate_two_view_geometry(u1, u2, *cams), 150) == []
    for name in ("points1", "points2"):
        x = (u1 if name == "points1" else u2).copy()
        x[7, 1] = np.nan
        args = (x, u2) if name == "points1" else (u1, x)
        with pytest.raises(gv.NonFiniteError, match=name):
            gv.estimate_two_view_geometry(*args, *cams)
