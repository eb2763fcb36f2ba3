"""Camera rigs (generalized absolute pose), unknown focal length and pose covariance.

Oracles: analytic ground truth, PoseLib's estimate_generalized_absolute_pose and p4pf,
pycolmap's absolute pose with focal estimation, Monte Carlo for the covariance.
"""

from __future__ import annotations

import numpy as np
import pytest

import gavision as gv
from gavision import generalized as G
from gavision.errors import DTypeError, OptionError, ShapeError
from gavision.kernels.rotvec import rotvec_to_matrix
from gavision.metrics import rotation_error
from gavision.solvers.gp3p import gp3p
from gavision.status import Status

K = np.array([[600.0, 0, 320], [0, 600, 240], [0, 0, 1]])


def _rig(rng, num=4, spread=0.4):
    """Cameras on a ring looking outwards-ish, each a rigid cam_from_rig."""
    pairs = []
    for j in range(num):
        yaw = 2 * np.pi * j / num * 0.25
        Rj = rotvec_to_matrix(np.array([0.0, yaw, 0.0]) + rng.normal(0, 0.02, 3))
        c = rng.normal(0, spread, 3)
        T = np.eye(4)
        T[:3, :3] = Rj
        T[:3, 3] = -Rj @ c
        pairs.append((K, T))
    return gv.Rig.from_pairs(pairs)


def _scene(rng, rig, n=200, noise=0.0, outliers=0.0):
    """World points seen by the rig at a random rig_from_world pose; pixels per camera."""
    R = rotvec_to_matrix(rng.normal(0, 0.5, 3))
    t = rng.normal(0, 1.0, 3)
    idx = rng.integers(0, rig.num_cameras, n)
    Rj, tj = rig._matrices()
    xc = rng.uniform([-2, -1.5, 4], [2, 1.5, 10], (n, 3))  # in each point's camera
    x_rig = np.einsum("nji,nj->ni", Rj[idx], xc - tj[idx])
    X = (x_rig - t) @ R  # R^T (x_rig - t)
    u = xc[:, :2] / xc[:, 2:] * 600 + [320, 240] + rng.normal(0, noise, (n, 2)) if noise else \
        xc[:, :2] / xc[:, 2:] * 600 + [320, 240]
    k = int(round(outliers * n))
    if k:
        u[:k] = rng.uniform([0, 0], [640, 480], (k, 2))
    return u, idx, X, R, t


def _err(est, R, t):
    Re = np.asarray(est.rotor.as_matrix())
    return float(np.degrees(rotation_error(gv.Rotor.from_matrix(Re), gv.Rotor.from_matrix(R)))), \
        float(np.linalg.norm(np.asarray(est.translation) - t))


# ------------------------------------------------------------------------------ gP3P
@pytest.mark.parametrize("central", [False, True])
def test_gp3p_finds_ground_truth(central):
    rng = np.random.default_rng(3 + central)
    B = 1000
    R = rotvec_to_matrix(rng.normal(0, 1.5, (B, 3)))
    t = rng.normal(size=(B, 3))
    X = rng.uniform(-2, 2, (B, 3, 3)) + [0, 0, 8]
    o = np.broadcast_to(rng.normal(size=(B, 1, 3)), (B, 3, 3)).copy() if central else rng.normal(0, 0.5, (B, 3, 3))
    xr = np.einsum("bij,bkj->bki", R, X) + t[:, None]
    d = xr - o
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    rot, tt, ok = gp3p(o, d, X)
    Rm = np.asarray(gv.Rotor(rot).as_matrix())
    err = np.abs(Rm - R[:, None]).max((-1, -2)) + np.abs(tt - t[:, None]).max(-1)
    best = np.where(ok, err, np.inf).min(-1)
    assert np.mean(best < 1e-8) >= 0.995
    # every valid candidate puts the three points on their rays at positive depth
    res = np.einsum("bsij,bkj->bski", Rm, X) + tt[:, :, None] - o[:, None]
    along = np.einsum("bski,bki->bsk", res, d)
    perp = np.linalg.norm(res - along[..., None] * d[:, None], axis=-1)
    assert perp[ok].max() < 1e-6 * (1 + np.abs(res[ok]).max())
    assert np.all(along[ok] > 0)


def test_gp3p_degenerate_sample_gives_no_candidate():
    X = np.array([[0.0, 0, 5], [1, 0, 5], [2, 0, 5]])  # collinear
    o = np.zeros((3, 3))
    d = X / np.linalg.norm(X, axis=-1, keepdims=True)
    _, _, ok = gp3p(o, d, X)
    assert not ok.any()


# ------------------------------------------------------------------------------ rig pose
def test_rig_exact_data_is_exact():
    rng = np.random.default_rng(0)
    rig = _rig(rng)
    u, idx, X, R, t = _scene(rng, rig, 60)
    for ransac in (None, True):
        est = gv.estimate_generalized_absolute_pose(u, idx, X, rig, ransac=ransac)
        assert bool(est.success) and int(est.status) == 0
        e_r, e_t = _err(est, R, t)
        assert e_r < 1e-8 and e_t < 1e-9
        assert float(est.reprojection_rmse) < 1e-8


def test_rig_against_poselib_noise_and_outliers():
    poselib = pytest.importorskip("poselib")
    errs, perrs = [], []
    for seed in range(6):
        rng = np.random.default_rng(100 + seed)
        rig = _rig(rng)
        u, idx, X, R, t = _scene(rng, rig, 200, noise=1.0, outliers=0.5)
        est = gv.estimate_generalized_absolute_pose(u, idx, X, rig, ransac=gv.RansacOptions(threshold=4.0, seed=seed))
        assert bool(est.success)
        errs.append(_err(est, R, t)[0])
        # PoseLib: points per camera, camera_ext = cam_from_rig, result rig_from_world
        Rj, tj = rig._matrices()
        exts = [poselib.CameraPose() for _ in range(rig.num_cameras)]
        for j, e in enumerate(exts):
            e.R = Rj[j]
            e.t = tj[j]
        cams = [{"model": "PINHOLE", "width": 640, "height": 480, "params": [600, 600, 320, 240]}] * rig.num_cameras
        p2 = [u[idx == j] for j in range(rig.num_cameras)]
        p3 = [X[idx == j] for j in range(rig.num_cameras)]
        pose, _ = poselib.estimate_generalized_absolute_pose(p2, p3, exts, cams, {"max_reproj_error": 4.0}, {})
        Rp = pose.R
        perrs.append(float(np.degrees(np.arccos(np.clip((np.trace(Rp.T @ R) - 1) / 2, -1, 1)))))
    # as accurate as PoseLib (median over seeds, a little slack for 6 seeds)
    assert np.median(errs) <= 1.25 * np.median(perrs) + 1e-3, (errs, perrs)


def test_central_rig_equals_single_camera_pnp():
    rng = np.random.default_rng(7)
    T = np.eye(4)
    T[:3, 3] = [0.1, -0.2, 0.05]
    rig = gv.Rig.from_pairs([(K, T), (K, T)])
    u, idx, X, R, t = _scene(rng, rig, 50, noise=0.5)
    est = gv.estimate_generalized_absolute_pose(u, idx, X, rig)
    # the same camera twice: cam_from_world = T rig_from_world
    ref = gv.estimate_absolute_pose(u, X, K)
    Rc = np.asarray(est.rotor.as_matrix())
    tc = T[:3, :3] @ np.asarray(est.translation) + T[:3, 3]
    assert bool(est.success) and bool(ref.success)
    assert np.abs(Rc - np.asarray(ref.rotor.as_matrix())).max() < 1e-7
    assert np.abs(tc - np.asarray(ref.translation)).max() < 1e-6


def test_rig_pure_noise_fails_honestly():
    rng = np.random.default_rng(11)
    rig = _rig(rng)
    u, idx, X, _, _ = _scene(rng, rig, 150)
    u = rng.uniform([0, 0], [640, 480], u.shape)
    est = gv.estimate_generalized_absolute_pose(u, idx, X, rig, ransac=gv.RansacOptions(threshold=2.0))
    assert not bool(est.success)
    assert int(est.status) == Status.TOO_FEW_INLIERS
    assert np.all(np.isfinite(np.asarray(est.translation))) and np.all(np.isfinite(est.covariance))


def test_rig_bad_input_raises_typed_errors():
    rng = np.random.default_rng(1)
    rig = _rig(rng, 2)
    u, idx, X, _, _ = _scene(rng, rig, 20)
    with pytest.raises(ShapeError, match="camera_index"):
        gv.estimate_generalized_absolute_pose(u, idx + 5, X, rig)
    with pytest.raises(ShapeError, match="camera_index"):
        gv.estimate_generalized_absolute_pose(u, idx[:-1], X, rig)
    with pytest.raises(DTypeError, match="camera_index"):
        gv.estimate_generalized_absolute_pose(u, idx.astype(float), X, rig)
    with pytest.raises(ShapeError, match="points3d"):
        gv.estimate_generalized_absolute_pose(u, idx, X[:-1], rig)
    with pytest.raises(ShapeError, match="NaN"):
        bad = u.copy()
        bad[0, 0] = np.nan
        gv.estimate_generalized_absolute_pose(bad, idx, X, rig)
    shear = np.eye(4)
    shear[0, 1] = 0.3
    with pytest.raises(ShapeError, match="rigid"):
        gv.Rig.from_pairs([(K, shear)])
    with pytest.raises(ShapeError):
        gv.Rig.from_pairs([])
    with pytest.raises(OptionError):
        gv.estimate_generalized_absolute_pose(u, idx, X, rig, ransac="yes")


def test_rig_accepts_pose_and_pycolmap_extrinsics():
    rng = np.random.default_rng(2)
    rig = _rig(rng, 2)
    pose_pairs = [(c, gv.Pose(rig.cam_from_rig.rotor[j], rig.cam_from_rig.translation[j])) for j, c in enumerate(rig.cameras)]
    rig2 = gv.Rig.from_pairs(pose_pairs)
    np.testing.assert_allclose(rig2.centers, rig.centers, atol=1e-12)
    pycolmap = pytest.importorskip("pycolmap")
    col_pairs = [(c, gv.Pose(rig.cam_from_rig.rotor[j], rig.cam_from_rig.translation[j]).to_pycolmap())
                 for j, c in enumerate(rig.cameras)]
    rig3 = gv.Rig.from_pairs(col_pairs)
    assert isinstance(col_pairs[0][1], pycolmap.Rigid3d)
    np.testing.assert_allclose(rig3.centers, rig.centers, atol=1e-12)


# ------------------------------------------------------------------------------ covariance
def test_rig_covariance_matches_monte_carlo():
    rng = np.random.default_rng(5)
    rig = _rig(rng, 3)
    u0, idx, X, R, t = _scene(rng, rig, 80)
    sigma = 1.0
    draws = 2000
    u = u0 + rng.normal(0, sigma, (draws,) + u0.shape)
    m = G._RigModel(rig, idx)
    Rs = np.broadcast_to(R, (draws, 3, 3)).copy()
    ts = np.broadcast_to(t, (draws, 3)).copy()
    Rn, tn, r, J, _, conv, _ = G._lm_rig(m, X, u, np.ones(len(X)), Rs, ts, "l2", 1.0, 30)
    dth = np.asarray(gv.Rotor.from_matrix(Rn @ R.T).as_rotvec())
    emp = np.cov(np.concatenate([dth, tn - t], -1).T)
    # the estimator's predicted covariance, averaged over the draws (sigma^2 estimated per draw)
    one = gv.estimate_generalized_absolute_pose(u[0], idx, X, rig, loss="l2")
    H = np.einsum("bmi,bmj->bij", J, J)
    pred = G._covariance(H, np.sum(r * r, -1), np.full(draws, len(X)), 6).mean(0)
    assert np.all(np.abs(np.diag(emp) / np.diag(pred) - 1) < 0.10), (np.diag(emp), np.diag(pred))
    assert np.all(np.abs(np.diag(one.covariance) / np.diag(pred) - 1) < 0.35)


# ------------------------------------------------------------------------------ focal
def _focal_scene(rng, n=100, f=900.0, planar=False, noise=0.0, outliers=0.0):
    R = rotvec_to_matrix(rng.normal(0, 0.4, 3))
    t = np.array([0.1, -0.2, 6.0]) + rng.normal(0, 0.2, 3)
    if planar:
        P = np.c_[rng.uniform(-2, 2, (n, 2)), np.zeros(n)]
        X = P @ rotvec_to_matrix(np.array([0.4, 0.2, 0.0])).T
    else:
        X = rng.uniform(-2, 2, (n, 3))
    xc = X @ R.T + t
    u = f * xc[:, :2] / xc[:, 2:] + [320, 240] + rng.normal(0, noise, (n, 2))
    k = int(round(outliers * n))
    if k:
        u[:k] = rng.uniform([0, 0], [640, 480], (k, 2))
    return u, X, R, t


@pytest.mark.parametrize("planar", [False, True])
def test_focal_exact(planar):
    rng = np.random.default_rng(20 + planar)
    u, X, R, t = _focal_scene(rng, 40, planar=planar)
    for ransac in (None, True):
        est = gv.estimate_absolute_pose_focal(u, X, [320, 240], ransac=ransac)
        assert bool(est.success), (planar, ransac, est.status)
        assert abs(float(est.focal) - 900.0) < 1e-7
        e_r, e_t = _err(est, R, t)
        assert e_r < 1e-8 and e_t < 1e-8


def test_focal_noise_outliers_against_pycolmap():
    pycolmap = pytest.importorskip("pycolmap")
    # 20 seeds, pycolmap's RANSAC seeded too: over 5 unseeded draws pycolmap's median
    # moved by 10 % from run to run, enough to flip a 1.25x comparison.
    fe, pe = [], []
    for seed in range(20):
        rng = np.random.default_rng(40 + seed)
        u, X, R, t = _focal_scene(rng, 100, noise=1.0, outliers=0.3)
        est = gv.estimate_absolute_pose_focal(u, X, [320, 240], ransac=gv.RansacOptions(threshold=4.0, seed=seed))
        assert bool(est.success)
        fe.append(abs(float(est.focal) - 900) / 900)
        cam = pycolmap.Camera(model="SIMPLE_PINHOLE", width=640, height=480, params=[500.0, 320, 240])
        eo = pycolmap.AbsolutePoseEstimationOptions()
        eo.estimate_focal_length = True
        eo.ransac.max_error = 4.0
        eo.ransac.random_seed = seed
        ro = pycolmap.AbsolutePoseRefinementOptions()
        ro.refine_focal_length = True
        out = pycolmap.estimate_and_refine_absolute_pose(u, X, cam, eo, ro)
        assert out is not None
        pe.append(abs(cam.params[0] - 900) / 900)
    assert np.median(fe) <= 1.25 * np.median(pe) + 1e-4, (fe, pe)


def test_focal_degenerate_and_bad_input():
    rng = np.random.default_rng(9)
    u, X, _, _ = _focal_scene(rng, 5)
    est = gv.estimate_absolute_pose_focal(u, X, [320, 240])
    assert not bool(est.success) and int(est.status) == Status.INSUFFICIENT_WEIGHT
    Xl = np.c_[np.linspace(0, 1, 10), np.zeros(10), np.full(10, 5.0)]
    est = gv.estimate_absolute_pose_focal(np.ones((10, 2)), Xl, [320, 240])
    assert not bool(est.success) and int(est.status) == Status.DEGENERATE
    with pytest.raises(ShapeError, match="principal_point"):
        gv.estimate_absolute_pose_focal(u, X, [320])
    assert np.isfinite(float(est.focal)) and np.all(np.isfinite(est.covariance))


def test_focal_covariance_monte_carlo():
    rng = np.random.default_rng(13)
    u0, X, R, t = _focal_scene(rng, 60)
    xn0 = u0 - [320, 240]
    draws = 2000
    xn = xn0 + rng.normal(0, 1.0, (draws,) + u0.shape)
    Rs = np.broadcast_to(R, (draws, 3, 3)).copy()
    ts = np.broadcast_to(t, (draws, 3)).copy()
    Rn, tn, fn, r, J, _, _ = G._lm_focal(X, xn, np.ones(len(X)), Rs, ts, np.full(draws, 900.0), "l2", 1.0, 30)
    dth = np.asarray(gv.Rotor.from_matrix(Rn @ R.T).as_rotvec())
    emp = np.cov(np.concatenate([dth, tn - t], -1).T)
    H = np.einsum("bmi,bmj->bij", J, J)
    pred = G._covariance(H, np.sum(r * r, -1), np.full(draws, len(X)), 7).mean(0)
    assert np.all(np.abs(np.diag(emp) / np.diag(pred)[:6] - 1) < 0.10)
    emp_f = np.var(fn)
    assert abs(emp_f / (pred[6, 6] * 900.0 ** 2) - 1) < 0.10


def test_rig_covariance_matches_pycolmap():
    """pycolmap's covariance of rig_from_world (l2 refinement) is ours with the rotation in
    quaternion-tangent units (half the rotation vector): D C D, D = diag(1/2, 1/2, 1/2, 1, 1, 1)."""
    pycolmap = pytest.importorskip("pycolmap")
    rng = np.random.default_rng(1)
    rig = _rig(rng)
    u, idx, X, _, _ = _scene(rng, rig, 200, noise=1.0)
    Rj, tj = rig._matrices()
    cams = [pycolmap.Camera(model="PINHOLE", width=640, height=480, params=[600, 600, 320, 240]) for _ in range(4)]
    cfr = [pycolmap.Rigid3d(pycolmap.Rotation3d(Rj[j]), tj[j]) for j in range(4)]
    opts = pycolmap.RANSACOptions()
    opts.max_error = 4.0
    ref = pycolmap.AbsolutePoseRefinementOptions()
    ref.loss_function_scale = 1e6  # effectively l2
    out = pycolmap.estimate_and_refine_generalized_absolute_pose(u, X, idx.tolist(), cfr, cams, opts, ref,
                                                                return_covariance=True)
    est = gv.estimate_generalized_absolute_pose(u, idx, X, rig)
    D = np.diag([0.5, 0.5, 0.5, 1, 1, 1])
    dof = (2 * 200 - 6) / (2 * 200)  # pycolmap divides the residual by 2 n, gavision by 2 n - 6
    np.testing.assert_allclose(np.diag(out["covariance"]), dof * np.diag(D @ est.covariance @ D), rtol=0.01)


# ------------------------------------------------------------------------------ Pose covariance
def _perturb(P, d):
    """exp(d) P in the covariance's convention: R <- exp(d theta) R, t <- t + d t."""
    return gv.Pose(gv.Rotor.from_rotvec(d[..., :3]) * P.rotor, np.asarray(P.translation) + d[..., 3:])


def _delta(P, Q):
    """(d theta, d t) with P = exp(d) Q."""
    dth = np.asarray((P.rotor * Q.rotor.inv()).as_rotvec())
    return np.concatenate([dth, np.asarray(P.translation) - np.asarray(Q.translation)], -1)


def test_pose_covariance_propagates_through_compose_and_inverse():
    rng = np.random.default_rng(4)
    A = gv.Pose(gv.Rotor.from_rotvec(rng.normal(0, 1, 3)), rng.normal(0, 2, 3))
    B = gv.Pose(gv.Rotor.from_rotvec(rng.normal(0, 1, 3)), rng.normal(0, 2, 3))
    LA = rng.normal(0, 1e-3, (6, 6))
    LB = rng.normal(0, 1e-3, (6, 6))
    SA, SB = LA @ LA.T, LB @ LB.T
    Ac = gv.Pose(A.rotor, A.translation, covariance=SA)
    Bc = gv.Pose(B.rotor, B.translation, covariance=SB)
    C = Ac * Bc
    Ai = Ac.inv()
    # Monte Carlo of the first-order rule (small covariances: linearisation exact to ~1e-3)
    M = 20000
    dA = rng.multivariate_normal(np.zeros(6), SA, M)
    dB = rng.multivariate_normal(np.zeros(6), SB, M)
    Cs = _perturb(gv.Pose(gv.Rotor(np.broadcast_to(A.rotor.components, (M, 4))), np.broadcast_to(A.translation, (M, 3))), dA) * \
        _perturb(gv.Pose(gv.Rotor(np.broadcast_to(B.rotor.components, (M, 4))), np.broadcast_to(B.translation, (M, 3))), dB)
    C0 = A * B
    emp = np.cov(_delta(Cs, gv.Pose(gv.Rotor(np.broadcast_to(C0.rotor.components, (M, 4))), np.broadcast_to(C0.translation, (M, 3)))).T)
    np.testing.assert_allclose(np.diag(emp), np.diag(C.covariance), rtol=0.05)
    Ais = _perturb(gv.Pose(gv.Rotor(np.broadcast_to(A.rotor.components, (M, 4))), np.broadcast_to(A.translation, (M, 3))), dA).inv()
    A0i = A.inv()
    emp_i = np.cov(_delta(Ais, gv.Pose(gv.Rotor(np.broadcast_to(A0i.rotor.components, (M, 4))), np.broadcast_to(A0i.translation, (M, 3)))).T)
    np.testing.assert_allclose(np.diag(emp_i), np.diag(Ai.covariance), rtol=0.05)
    # inverse twice gives the covariance back; exact poses stay exact
    np.testing.assert_allclose(Ai.inv().covariance, SA, rtol=1e-9, atol=1e-18)
    assert (A * B).covariance is None
    with pytest.raises(ShapeError, match="covariance"):
        gv.Pose(A.rotor, A.translation, covariance=np.eye(5))


def test_estimate_pose_carries_covariance():
    rng = np.random.default_rng(0)
    rig = _rig(rng, 2)
    u, idx, X, _, _ = _scene(rng, rig, 40, noise=0.5)
    est = gv.estimate_generalized_absolute_pose(u, idx, X, rig)
    np.testing.assert_array_equal(est.rig_from_world.covariance, est.covariance)


def test_absolute_pose_covariance_matches_pycolmap_and_monte_carlo():
    pycolmap = pytest.importorskip("pycolmap")
    rng = np.random.default_rng(0)
    n = 80
    X = rng.uniform(-1, 1, (n, 3)) + [0, 0, 5]
    u0 = 600 * X[:, :2] / X[:, 2:] + [320, 240]
    u = u0 + rng.normal(0, 1, (n, 2))
    cam = pycolmap.Camera(model="PINHOLE", width=640, height=480, params=[600, 600, 320, 240])
    ref = pycolmap.AbsolutePoseRefinementOptions()
    ref.loss_function_scale = 1e6
    out = pycolmap.estimate_and_refine_absolute_pose(u, X, cam, refinement_options=ref, return_covariance=True)
    est = gv.estimate_absolute_pose(u, X, K)
    C = gv.absolute_pose_covariance(u, X, K, est)
    D = np.diag([0.5, 0.5, 0.5, 1, 1, 1])
    np.testing.assert_allclose(np.diag(out["covariance"]), (2 * n - 6) / (2 * n) * np.diag(D @ C @ D), rtol=0.01)
    # the front end returns the same, in pycolmap's units
    mine = gv.colmap.estimate_and_refine_absolute_pose(u, X, K, refinement_options={"loss_function_scale": 1e6},
                                                      return_covariance=True)
    # (gavision's sigma^2 is the unbiased sum r^2 / (2 n - 6); pycolmap's divides by 2 n)
    np.testing.assert_allclose((2 * n - 6) / (2 * n) * np.diag(mine["covariance"]), np.diag(out["covariance"]),
                               rtol=0.02)
    # Monte Carlo over the pixel noise
    draws = 1000
    ests = gv.estimate_absolute_pose(u0 + rng.normal(0, 1, (draws, n, 2)), np.broadcast_to(X, (draws, n, 3)), K)
    truth = gv.Rotor.identity()
    dth = np.asarray((ests.rotor * truth.inv()).as_rotvec())
    emp = np.cov(np.concatenate([dth, np.asarray(ests.translation)], -1).T)
    assert np.all(np.abs(np.diag(emp) / np.diag(C) - 1) < 0.2)


def test_colmap_generalized_front_end_matches_pycolmap():
    pycolmap = pytest.importorskip("pycolmap")
    rng = np.random.default_rng(8)
    rig = _rig(rng)
    u, idx, X, R, t = _scene(rng, rig, 200, noise=1.0, outliers=0.3)
    Rj, tj = rig._matrices()
    cams = [pycolmap.Camera(model="PINHOLE", width=640, height=480, params=[600, 600, 320, 240]) for _ in range(4)]
    cfr = [pycolmap.Rigid3d(pycolmap.Rotation3d(Rj[j]), tj[j]) for j in range(4)]
    opts = pycolmap.RANSACOptions()
    opts.max_error = 4.0
    ref = pycolmap.estimate_and_refine_generalized_absolute_pose(u, X, idx.tolist(), cfr, cams, opts)
    mine = gv.colmap.estimate_and_refine_generalized_absolute_pose(u, X, idx, cfr, cams, opts, return_covariance=True)
    assert isinstance(mine["rig_from_world"], pycolmap.Rigid3d)
    Rm = mine["rig_from_world"].rotation.matrix()
    assert _rot_err(Rm, R) < 0.3 and _rot_err(ref["rig_from_world"].rotation.matrix(), R) < 0.3
    assert abs(mine["num_inliers"] - ref["num_inliers"]) <= 5
    assert mine["covariance"].shape == (6, 6)
    noise = rng.uniform([0, 0], [640, 480], u.shape)
    assert gv.colmap.estimate_generalized_absolute_pose(noise, X, idx, cfr, cams, {"max_error": 2.0}) is None


def _rot_err(Ra, Rb):
    return float(np.degrees(np.arccos(np.clip((np.trace(Ra.T @ Rb) - 1) / 2, -1, 1))))
