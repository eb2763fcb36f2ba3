"""The native multi-start of gavision.cv.solvePnP (pnp_multistart.h via
``pnp_multi_start1``) against its Python reference ``cv._multi_start_reference``, on the
strong-distortion cases of tests/test_cv.py (the 14-coefficient calibration of the 13
chessboard photos; rational / thin-prism / tilted synthetic scenes), and the one-problem
native path of refine_absolute_pose (``pnp_refine1``) against the batched native call and
the reference, with the no-numpy-pass check of tests/test_native_pnp.py."""

from __future__ import annotations

import pathlib

import numpy as np
import pytest

import gavision as gv
import gavision.cv as gcv
from gavision import Status, absolute_pose
from gavision.camera import Camera
from gavision.errors import NonFiniteError, NotUnitError, OptionError
from gavision.kernels.dispatch import native_for

from native_pnp_cases import DISTORTED, PINHOLE, RATIONAL, camera_case, reference, scene, single_scene
from test_native_pnp import _numpy_passes

pytestmark = pytest.mark.skipif(native_for(np.zeros(1)) is None, reason="native module not built")

DATA = pathlib.Path(__file__).resolve().parents[1] / "examples" / "data"


def _angle(a, b) -> float:
    a, b = np.asarray(a, float).reshape(4), np.asarray(b, float).reshape(4)
    return float(2 * np.degrees(np.arccos(min(1.0, abs(float(a @ b)) / (np.linalg.norm(a) * np.linalg.norm(b))))))


def _same(nat, ref, rot_deg=5e-5, rel_t=2e-6, rmse_rel=1e-7):
    """Same status, inliers and rmse, poses to LM's stopping tolerance (refine_absolute_pose:
    within ~1e-9 rad of the optimum typically, ~5e-7 rad on planar scenes: two runs from
    starts that differ in the last bits stop up to about twice that apart)."""
    assert bool(nat.success) == bool(ref.success)
    assert int(nat.status) == int(ref.status)
    assert _angle(nat.rotor.components, ref.rotor.components) < rot_deg
    t_ref = np.asarray(ref.translation, float)
    assert np.abs(np.asarray(nat.translation) - t_ref).max() <= rel_t * max(1.0, np.abs(t_ref).max())
    assert abs(float(nat.reprojection_rmse) - float(ref.reprojection_rmse)) <= rmse_rel * (
        1.0 + float(ref.reprojection_rmse))
    np.testing.assert_array_equal(np.asarray(nat.inliers), np.asarray(ref.inliers))
    assert int(nat.num_inliers) == int(ref.num_inliers)


@pytest.fixture(scope="module")
def strong_boards():
    """The 13 photos' corners and OpenCV's 14-coefficient (rational + thin prism + tilt)
    calibration of them (k2 ~ 300), as in test_cv.test_point8."""
    cv2 = pytest.importorskip("cv2")
    objp = np.zeros((54, 3), np.float32)
    objp[:, :2] = np.mgrid[0:9, 0:6].T.reshape(-1, 2) * 25.0
    corners = []
    for name in sorted(DATA.glob("left*.jpg")):
        gray = cv2.imread(str(name), cv2.IMREAD_GRAYSCALE)
        found, c = cv2.findChessboardCorners(gray, (9, 6))
        assert found, name
        c = cv2.cornerSubPix(gray, c, (11, 11), (-1, -1),
                             (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 30, 1e-3))
        corners.append(c.reshape(-1, 2).astype(np.float64))
    flags = cv2.CALIB_RATIONAL_MODEL | cv2.CALIB_THIN_PRISM_MODEL | cv2.CALIB_TILTED_MODEL
    _, K, dist, _, _ = cv2.calibrateCamera([objp] * len(corners), [c.astype(np.float32) for c in corners],
                                           gray.shape[::-1], None, None, flags=flags)
    assert dist.size == 14 and np.abs(dist).max() > 10
    return objp.astype(np.float64), corners, Camera.from_matrix(K, dist.ravel())


def test_multi_start_matches_the_python_reference_on_the_strong_calibration(strong_boards):
    X, corners, cam = strong_boards
    assert gcv._strong_distortion(cam)
    replaced = 0
    for u in corners:
        est = gv.estimate_absolute_pose(u, X, cam, loss="l2")
        nat = gcv._multi_start(X, u, cam, est)
        ref = gcv._multi_start_reference(X, u, cam, est)  # Python starts and ranking
        full = reference(gcv._multi_start_reference)(X, u, cam, est)  # every kernel off too
        _same(nat, ref)
        _same(nat, full)
        replaced += nat is not est
        # never worse than the first answer
        assert float(nat.reprojection_rmse) <= float(est.reprojection_rmse) * (1 + 1e-12)
    assert replaced >= 1  # left02: the single start ends in a worse minimum


@pytest.mark.parametrize("cam", [
    RATIONAL,
    Camera(fx=650.0, fy=660.0, cx=320.0, cy=240.0, k1=-0.2, k2=0.05, k4=0.05, s1=1e-3, s3=2e-3),
    Camera(fx=650.0, fy=660.0, cx=320.0, cy=240.0, k1=-1.5, k2=2.0, tau_x=0.03, tau_y=-0.02),
], ids=["rational", "prism", "tilted-strong"])
@pytest.mark.parametrize("planar", [False, True])
def test_multi_start_matches_the_reference_on_synthetic_strong_distortion(cam, planar):
    rng = np.random.default_rng(11)
    u, Xs, _, _ = scene(rng, 6, 40, cam, noise=0.5, planar=planar)
    for b in range(len(u)):
        ub, Xb = u[b].copy(), Xs[b].copy()
        est = gv.estimate_absolute_pose(ub, Xb, cam, loss="l2")
        # a deliberately poor first answer, so that the starts have work to do
        bad = gv.refine_absolute_pose(ub, Xb, cam, (gv.Rotor.from_rotvec([0.3, -0.2, 0.1]) * est.rotor,
                                                    est.translation), loss="l2", max_iterations=1)
        for first in (est, bad):
            _same(gcv._multi_start(Xb, ub, cam, first), gcv._multi_start_reference(Xb, ub, cam, first))


def test_multi_start_keeps_a_failed_or_better_first_answer():
    cam = RATIONAL
    rng = np.random.default_rng(12)
    u, X, _, _ = scene(rng, 1, 30, cam, noise=0.0)
    u, X = u[0], X[0]
    est = gv.estimate_absolute_pose(u, X, cam, loss="l2")
    assert bool(est.success) and float(est.reprojection_rmse) < 1e-8
    out = gcv._multi_start(X, u, cam, est)  # an exact optimum stays (or a rounding-level twin)
    assert float(out.reprojection_rmse) <= float(est.reprojection_rmse)
    assert _angle(out.rotor.components, est.rotor.components) < 1e-7
    worse = gv.refine_absolute_pose(u, X, cam, (gv.Rotor.from_rotvec([0.5, 0.0, 0.0]) * est.rotor,
                                                est.translation), loss="l2", max_iterations=1)
    assert float(worse.reprojection_rmse) > 1.0
    better = gcv._multi_start(X, u, cam, worse)  # the starts find the exact pose again
    assert better is not worse and float(better.reprojection_rmse) < 1e-6
    _same(better, gcv._multi_start_reference(X, u, cam, worse), rmse_rel=1e-5)
    Xc = np.repeat(X[:1], len(X), axis=0) + np.linspace(0, 1, len(X))[:, None] * [1.0, 0.0, 0.0]
    uc = cam.project(Xc + [0.0, 0.0, 5.0])
    estc = gv.estimate_absolute_pose(uc, Xc, cam, loss="l2")
    assert int(estc.status) == int(Status.DEGENERATE)
    out = gcv._multi_start(Xc, uc, cam, estc)  # collinear: no start can succeed
    assert out is estc and out is gcv._multi_start_reference(Xc, uc, cam, estc)


@pytest.mark.parametrize("n_dist", [8, 12, 14])
def test_solvepnp_strong_distortion_native_vs_reference(n_dist):
    """tests/test_cv.test_full_distortion_vectors' scenes (rational and up): solvePnP on the
    native path (native multi-start) and on the reference path agree."""
    rng = np.random.default_rng(13)
    dist = np.array([-0.2, 0.05, 1e-3, -5e-4, 0.01, 0.05, 0.01, 0.001, 1e-3, -1e-3, 2e-3,
                     1e-4, 0.01, -0.02][:n_dist])
    K = np.array([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]])
    cam = Camera.from_matrix(K, dist)
    for _ in range(3):
        u, X, _, _ = scene(rng, 1, 40, cam, noise=0.3)
        ok, r, t = gcv.solvePnP(X[0], u[0], K, dist)
        okr, rr, tr = reference(gcv.solvePnP)(X[0], u[0], K, dist)
        assert ok and okr
        np.testing.assert_allclose(r, rr, atol=1e-7)
        np.testing.assert_allclose(t, tr, atol=1e-7 * np.abs(tr).max())


def test_triplets_are_fixed_per_size():
    a = gcv._triplets(54)
    assert a is gcv._triplets(54) and a.shape == (8, 3) and a.dtype == np.int64
    assert not a.flags.writeable
    assert all(len(set(row)) == 3 for row in a.tolist()) and a.max() < 54
    rng = np.random.default_rng(0)
    np.testing.assert_array_equal(a, [rng.choice(54, 3, replace=False) for _ in range(8)])


# ------------------------------------------------- refine_absolute_pose's one-problem call
@pytest.mark.parametrize("cam", [PINHOLE, DISTORTED, RATIONAL, "K"], ids=["pinhole", "distorted", "rational", "K"])
@pytest.mark.parametrize("loss", ["l2", "cauchy"])
def test_refine_single_matches_batched_native_and_reference(cam, loss):
    c, cam_in = camera_case(cam)
    rng = np.random.default_rng(14)
    u, X, R, t = scene(rng, 4, 60, c, noise=0.5)
    for b in range(len(u)):
        ub, Xb = u[b].copy(), X[b].copy()
        init = (gv.Rotor.from_matrix(R[b]) * gv.Rotor.from_rotvec([0.02, -0.01, 0.015]), t[b] + 0.05)
        one = absolute_pose.refine_absolute_pose(ub, Xb, cam_in, init, loss=loss)
        assert type(one.reprojection_rmse) is np.float64 and one.rotor.components.shape == (4,)
        batched = absolute_pose.refine_absolute_pose(ub[None], Xb[None], cam_in,
                                                     (init[0].components[None], init[1][None]), loss=loss)
        ref = reference(absolute_pose.refine_absolute_pose)(ub, Xb, cam_in, init, loss=loss)
        _same(one, batched[0], rot_deg=1e-9, rel_t=1e-12, rmse_rel=1e-12)
        _same(one, ref)
        assert int(one.num_iterations) == int(batched[0].num_iterations)
        np.testing.assert_allclose(one.weights, ref.weights, rtol=1e-6, atol=1e-9)
        # every init form
        for form in ((init[0].components, init[1]), one, gv.Pose(init[0], init[1])):
            e = absolute_pose.refine_absolute_pose(ub, Xb, cam_in, form, loss=loss)
            assert bool(e.success)
        cov = absolute_pose.refine_absolute_pose(ub, Xb, cam_in, init, loss=loss, return_covariance=True)
        cref = reference(absolute_pose.refine_absolute_pose)(ub, Xb, cam_in, init, loss=loss,
                                                            return_covariance=True)
        np.testing.assert_allclose(cov.covariance, cref.covariance, rtol=1e-5,
                                   atol=1e-9 * np.abs(cref.covariance).max())
        nz = absolute_pose.refine_absolute_pose(ub, Xb, cam_in, init, loss=loss, noise=0.5)
        assert np.isfinite(nz.noise_ratio) and nz.noise_ratio > 0


def test_refine_single_statuses_and_errors():
    rng = np.random.default_rng(15)
    u, X, R, t = scene(rng, 1, 20, PINHOLE)
    u, X = u[0].copy(), X[0].copy()
    init = (gv.Rotor.from_matrix(R[0]), t[0])
    Xc = np.repeat(X[:1], len(X), axis=0) + np.linspace(0, 1, len(X))[:, None] * [1.0, 0.0, 0.0]
    for Xd in (Xc, np.repeat(X[:3], 7, axis=0)[:20]):
        e = absolute_pose.refine_absolute_pose(u, Xd, PINHOLE, init)
        r = reference(absolute_pose.refine_absolute_pose)(u, Xd, PINHOLE, init)
        assert int(e.status) == int(r.status) == int(Status.DEGENERATE) and not bool(e.success)
    huge = absolute_pose.refine_absolute_pose(u, X * 2.0 ** 40, PINHOLE, (init[0], init[1] * 2.0 ** 40))
    unit = absolute_pose.refine_absolute_pose(u, X, PINHOLE, init)
    assert bool(huge.success) and np.allclose(huge.translation, unit.translation * 2.0 ** 40, rtol=1e-9)
    bad = u.copy()
    bad[3, 0] = np.nan
    with pytest.raises(NonFiniteError, match="points2d"):
        absolute_pose.refine_absolute_pose(bad, X, PINHOLE, init)
    with pytest.raises(NonFiniteError, match="init translation"):
        absolute_pose.refine_absolute_pose(u, X, PINHOLE, (init[0], np.array([0.0, np.nan, 1.0])))
    with pytest.raises(NotUnitError, match="init rotor"):
        absolute_pose.refine_absolute_pose(u, X, PINHOLE, (np.zeros(4), t[0]))
    with pytest.raises(OptionError, match="loss"):
        absolute_pose.refine_absolute_pose(u, X, PINHOLE, init, loss="nope")
    with pytest.raises(OptionError, match="init"):
        absolute_pose.refine_absolute_pose(u, X, PINHOLE, "nope")
    # float32 and (3, 1) translations take the general path, same answer
    e32 = absolute_pose.refine_absolute_pose(u.astype(np.float32), X.astype(np.float32), PINHOLE, init)
    e = absolute_pose.refine_absolute_pose(u, X, PINHOLE, init)
    assert _angle(e32.rotor.components, e.rotor.components) < 1e-4
    ecol = absolute_pose.refine_absolute_pose(u, X, PINHOLE, (init[0], init[1].reshape(3, 1)))
    _same(ecol, e, rot_deg=1e-9, rel_t=1e-12, rmse_rel=1e-12)


@pytest.mark.parametrize("cam", [PINHOLE, DISTORTED, "K"], ids=["camera", "distorted", "K"])
def test_refine_single_makes_no_numpy_pass_over_the_points(cam):
    n = 200
    u, X, R, t, cam_in = single_scene(16, cam, n)
    est = absolute_pose.estimate_absolute_pose(u, X, cam_in)
    init_pair = (gv.Rotor.from_matrix(R), t)
    absolute_pose.refine_absolute_pose(u, X, cam_in, init_pair)  # warm
    for init in (est, init_pair, (est.rotor.components, est.translation)):
        seen = _numpy_passes(lambda: absolute_pose.refine_absolute_pose(u, X, cam_in, init, loss="l2"), n)
        assert seen == [], seen
    assert _numpy_passes(lambda: reference(absolute_pose.refine_absolute_pose)(u, X, cam_in, est), n)


def test_multi_start_makes_no_numpy_pass_over_the_points(strong_boards):
    X, corners, cam = strong_boards
    u = corners[1]
    est = gv.estimate_absolute_pose(u, X, cam, loss="l2")
    gcv._multi_start(X, u, cam, est)  # warm (triplets, strong-distortion memo)
    assert _numpy_passes(lambda: gcv._multi_start(X, u, cam, est), 54) == []
    assert _numpy_passes(lambda: gcv._multi_start_reference(X, u, cam, est), 54)


def test_screening_keeps_the_unscreened_optimum_on_the_photos(strong_boards, monkeypatch):
    """The screened multi-start (tuning.MULTI_START_SCREEN_ITERATIONS) reaches the same
    optimum as LM from every start to the full cap on all 13 photos of the 14-coefficient
    calibration (on left02 the full runs take 30-93 iterations)."""
    X, corners, cam = strong_boards
    firsts = [gv.estimate_absolute_pose(u, X, cam, loss="l2") for u in corners]
    screened = [gcv._multi_start(X, u, cam, e) for u, e in zip(corners, firsts)]
    monkeypatch.setattr(gcv, "MULTI_START_SCREEN_ITERATIONS", 100)
    for u, e, s in zip(corners, firsts, screened):
        full = gcv._multi_start(X, u, cam, e)
        assert float(s.reprojection_rmse) <= float(full.reprojection_rmse) * (1 + 1e-7)
        assert _angle(s.rotor.components, full.rotor.components) < 1e-4
