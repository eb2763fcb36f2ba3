"""Absolute pose (PnP): recovery, accuracy against OpenCV, refinement, honesty, backends."""

from __future__ import annotations


import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from data_synth import make_absolute_pose
from gavision import Status
from gavision.kernels.rotor import even_mul
from gavision.absolute_pose import (
    AbsolutePoseEstimate,
    estimate_absolute_pose,
    refine_absolute_pose,
)
from gavision.kernels.rotvec import rotvec_to_matrix
from gavision.optim.lm_pose import project_batch
from gavision.rotor import Rotor
from gavision.camera import Camera
from gavision.errors import OptionError, ShapeError
from gavision.solvers.p3p import p3p
from gavision.solvers.pnp import orthogonal_iteration, p3p_hypotheses
from conftest import rotor_angle_between

DIST = [-0.2, 0.05, 0.001, -0.0005, 0.01]


def _errors(est, pr):
    rc = est.rotor.components
    ang = rotor_angle_between(rc, pr.rotor)
    t = np.asarray(est.translation if isinstance(est.translation, np.ndarray) else est.translation.numpy())
    terr = np.linalg.norm(t - pr.translation, axis=-1) / np.linalg.norm(pr.translation, axis=-1)
    return ang, terr


def _rotor_from_rvec(rv):
    q = Rotation.from_rotvec(np.ravel(rv)).as_quat(scalar_first=True)
    return np.concatenate([q[:1], -q[1:]])


@pytest.mark.parametrize("planar", [False, True])
@pytest.mark.parametrize("n", [4, 5, 6, 10, 100])
def test_noise_free_recovery(backend, planar, n):
    pr = make_absolute_pose(40, n, planar=planar, seed=100 + n + planar)
    est = estimate_absolute_pose(backend.asarray(pr.points2d), backend.asarray(pr.points3d), pr.K)
    assert isinstance(est, AbsolutePoseEstimate)
    assert bool(np.all(backend.to_numpy(est.success)))
    ang = rotor_angle_between(est.rotor.components, pr.rotor)
    t = backend.to_numpy(est.translation)
    terr = np.linalg.norm(t - pr.translation, axis=-1) / np.linalg.norm(pr.translation, axis=-1)
    assert ang.max() < 1e-8, ang.max()
    assert terr.max() < 1e-8, terr.max()
    assert backend.to_numpy(est.reprojection_rmse).max() < 1e-6
    assert np.all(backend.to_numpy(est.num_inliers) == n)


@pytest.mark.parametrize("method", ["p3p", "oi"])
@pytest.mark.parametrize("refine", [False, True])
def test_methods_noise_free(method, refine):
    pr = make_absolute_pose(30, 12, seed=9)
    est = estimate_absolute_pose(pr.points2d, pr.points3d, pr.K, method=method, refine=refine)
    ang, terr = _errors(est, pr)
    assert est.success.all()
    tol = 1e-8 if (refine or method == "oi") else 1e-6
    assert ang.max() < tol and terr.max() < tol


def test_distortion_noise_free_and_noisy():
    pr = make_absolute_pose(40, 15, dist=DIST, seed=21)
    cam = pr.camera
    est = estimate_absolute_pose(pr.points2d, pr.points3d, cam)
    ang, terr = _errors(est, pr)
    assert est.success.all() and ang.max() < 1e-8 and terr.max() < 1e-8
    prn = make_absolute_pose(150, 15, dist=DIST, pixel_noise=1.0, seed=22)
    est = estimate_absolute_pose(prn.points2d, prn.points3d, prn.camera)
    ang, terr = _errors(est, prn)
    cva, cvt = [], []
    for i in range(150):
        X, u = prn.points3d[i], prn.points2d[i]
        _, rv, tv = cv2.solvePnP(X, u, prn.K, prn.dist, flags=cv2.SOLVEPNP_SQPNP)
        rv, tv = cv2.solvePnPRefineLM(X, u, prn.K, prn.dist, rv, tv)
        cva.append(rotor_angle_between(_rotor_from_rvec(rv), prn.rotor[i]))
        cvt.append(np.linalg.norm(tv.ravel() - prn.translation[i]) / np.linalg.norm(prn.translation[i]))
    assert np.median(ang) <= 1.05 * np.median(cva)
    assert np.median(terr) <= 1.05 * np.median(cvt)


@pytest.mark.parametrize("planar", [False, True])
def test_accuracy_vs_opencv_sqpnp_refine_lm(planar):
    m = 300
    pr = make_absolute_pose(m, 10, pixel_noise=1.0, planar=planar, seed=5 + planar)
    est = estimate_absolute_pose(pr.points2d, pr.points3d, pr.K)
    ang, terr = _errors(est, pr)
    cva, cvt = np.empty(m), np.empty(m)
    for i in range(m):
        X, u = pr.points3d[i], pr.points2d[i]
        _, rv, tv = cv2.solvePnP(X, u, pr.K, None, flags=cv2.SOLVEPNP_SQPNP)
        rv, tv = cv2.solvePnPRefineLM(X, u, pr.K, None, rv, tv)
        cva[i] = rotor_angle_between(_rotor_from_rvec(rv), pr.rotor[i])
        cvt[i] = np.linalg.norm(tv.ravel() - pr.translation[i]) / np.linalg.norm(pr.translation[i])
    assert est.success.mean() > 0.99
    assert np.median(ang) <= 1.05 * np.median(cva), (np.median(ang), np.median(cva))
    assert np.median(terr) <= 1.05 * np.median(cvt), (np.median(terr), np.median(cvt))


def test_refine_matches_opencv_refine_lm_from_perturbed_init():
    pr = make_absolute_pose(50, 20, pixel_noise=1.0, seed=31)
    rng = np.random.default_rng(0)
    pert = Rotation.from_rotvec(rng.normal(scale=0.03, size=(50, 3)))
    q = (pert * Rotation.from_quat(np.concatenate([pr.rotor[:, :1], -pr.rotor[:, 1:]], -1), scalar_first=True))
    qq = q.as_quat(scalar_first=True)
    r0 = np.concatenate([qq[:, :1], -qq[:, 1:]], -1)
    t0 = pr.translation + rng.normal(scale=0.05, size=(50, 3))
    est = refine_absolute_pose(pr.points2d, pr.points3d, pr.K, (r0, t0), loss="l2")
    assert est.success.all()
    for i in range(50):
        _, rv, tv = cv2.solvePnP(pr.points3d[i], pr.points2d[i], pr.K, None, flags=cv2.SOLVEPNP_SQPNP)
        rv, tv = cv2.solvePnPRefineLM(pr.points3d[i], pr.points2d[i], pr.K, None, rv, tv,
                                      criteria=(cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 100, 1e-14))
        assert rotor_angle_between(est.rotor.components[i], _rotor_from_rvec(rv)) < 1e-7
        assert np.linalg.norm(est.translation[i] - tv.ravel()) < 1e-6 * (1 + np.linalg.norm(tv))


def test_robust_refinement_downweights_outliers():
    pr = make_absolute_pose(60, 40, pixel_noise=0.5, outlier_ratio=0.2, seed=41)
    init = (pr.rotor, pr.translation)
    l2 = refine_absolute_pose(pr.points2d, pr.points3d, pr.K, init, loss="l2")
    ca = refine_absolute_pose(pr.points2d, pr.points3d, pr.K, init, loss="cauchy", loss_scale=2.0)
    a_l2, _ = _errors(l2, pr)
    a_ca, _ = _errors(ca, pr)
    assert np.median(a_ca) < 0.3 * np.median(a_l2)
    w = ca.weights
    assert w.shape == (60, 40)
    assert np.mean(w[~pr.inlier_mask]) < 0.05 < np.mean(w[pr.inlier_mask])
    # zero weights on the outliers give the exact least-squares answer of the inliers alone
    est = estimate_absolute_pose(pr.points2d, pr.points3d, pr.K, weights=pr.inlier_mask * 1.0)
    assert est.success.all()
    assert np.all(est.num_inliers == 32) and np.array_equal(est.inliers, pr.inlier_mask)
    a, _ = _errors(est, pr)
    assert np.median(a) < 0.3 * np.median(a_l2)


def test_jacobian_matches_finite_differences():
    rng = np.random.default_rng(2)
    for cam in (Camera(fx=700.0, fy=650.0, cx=300.0, cy=200.0), Camera(fx=700.0, fy=650.0, cx=300.0, cy=200.0, k1=-0.2, k2=0.05, p1=1e-3, p2=-2e-3, k3=0.01)):
        X = rng.uniform(-1, 1, (2, 7, 3)) + np.array([0.0, 0.0, 5.0])
        u = rng.uniform(0, 500, (2, 7, 2))
        R = Rotation.random(2, rng=rng).as_quat(scalar_first=True)
        R = np.concatenate([R[:, :1], -R[:, 1:]], -1)
        t = rng.normal(scale=0.2, size=(2, 3))
        n = X.shape[-2]

        def res(R, t, jac):
            r, _, J = project_batch(cam, R, t, X, u, jac)
            return r[..., 0, :], r[..., 1, :], None if J is None else (J[..., :n], J[..., n:])

        ru, rv, (Gu, Gv) = res(R, t, True)
        h = 1e-6
        for k in range(6):
            d = np.zeros((2, 6))
            d[:, k] = h
            # left perturbation exp(-I omega / 2) R, omega = +-h e_k (scipy rotvec convention)
            Rp = even_mul(Rotor.from_rotvec(d[:, :3]).components, R)
            rup, rvp, _ = res(Rp, t + d[:, 3:], False)
            Rm_ = even_mul(Rotor.from_rotvec(-d[:, :3]).components, R)
            rum, rvm, _ = res(Rm_, t - d[:, 3:], False)
            np.testing.assert_allclose((rup - rum) / (2 * h), Gu[:, k, :], rtol=1e-5, atol=1e-4)
            np.testing.assert_allclose((rvp - rvm) / (2 * h), Gv[:, k, :], rtol=1e-5, atol=1e-4)


def test_backend_parity_and_float32():
    torch = pytest.importorskip("torch")
    pr = make_absolute_pose(64, 25, pixel_noise=1.0, seed=51)
    a = estimate_absolute_pose(pr.points2d, pr.points3d, pr.K)
    b = estimate_absolute_pose(torch.as_tensor(pr.points2d), torch.as_tensor(pr.points3d), pr.K)
    assert isinstance(b.translation, torch.Tensor) and b.translation.dtype == torch.float64
    assert np.allclose(b.rotor.components.numpy(), a.rotor.components, atol=1e-9)
    assert np.allclose(b.translation.numpy(), a.translation, atol=1e-9)
    assert np.array_equal(b.status.numpy(), a.status)
    # the stopping test sits at a rounding threshold: allow one iteration either way
    assert np.abs(b.num_iterations.numpy() - a.num_iterations).max() <= 1
    c = estimate_absolute_pose(
        torch.as_tensor(pr.points2d, dtype=torch.float32), torch.as_tensor(pr.points3d, dtype=torch.float32), pr.K
    )
    assert c.translation.dtype == torch.float32
    assert c.success.float().mean() > 0.95
    ang = rotor_angle_between(c.rotor.components, a.rotor.components)
    assert np.median(ang) < 1e-3


def test_batch_shapes_and_broadcasting():
    pr = make_absolute_pose(6, 9, pixel_noise=0.5, seed=61)
    flat = estimate_absolute_pose(pr.points2d, pr.points3d, pr.K)
    est = estimate_absolute_pose(pr.points2d.reshape(2, 3, 9, 2), pr.points3d.reshape(2, 3, 9, 3), pr.K)
    assert est.rotor.components.shape == (2, 3, 4) and est.translation.shape == (2, 3, 3)
    assert est.success.shape == (2, 3) and est.weights.shape == (2, 3, 9)
    assert np.allclose(est.rotor.components.reshape(6, 4), flat.rotor.components)
    # a single object seen from one pose, two noisy observations: points3d broadcasts
    single = estimate_absolute_pose(pr.points2d[:1].repeat(2, 0), pr.points3d[0], pr.K)
    assert single.translation.shape == (2, 3)
    one = estimate_absolute_pose(pr.points2d[0], pr.points3d[0], pr.K)
    assert one.translation.shape == (3,) and one.success.shape == ()


def test_three_points_success_only_when_unique():
    pr = make_absolute_pose(400, 3, seed=71)
    est = estimate_absolute_pose(pr.points2d, pr.points3d, pr.K)
    y = pr.camera.unproject(pr.points2d)
    _, _, valid = p3p(y, pr.points3d)
    nval = valid.sum(-1)
    assert np.array_equal(est.success, nval == 1)
    assert np.all(est.status[nval > 1] == Status.DEGENERATE)
    assert np.all(est.num_iterations == 0)
    ang, terr = _errors(est, pr)
    # a unique solution is the truth; OpenCV's SQPnP on 3 points is not held to this
    assert ang[est.success].max() < 1e-8 and terr[est.success].max() < 1e-8
    assert 0 < est.success.mean() < 1
    # every returned pose reprojects exactly, ambiguous or not
    assert est.reprojection_rmse.max() < 1e-6
    # noisy planar triplets: some lose their exact solutions; never an exception, never
    # success without a unique exact solution, always finite
    prn = make_absolute_pose(400, 3, pixel_noise=1.0, planar=True, seed=72)
    est = estimate_absolute_pose(prn.points2d, prn.points3d, prn.K)
    _, _, valid = p3p(prn.camera.unproject(prn.points2d), prn.points3d)
    assert np.array_equal(est.success, valid.sum(-1) == 1)
    assert set(np.unique(est.status)) <= {Status.OK, Status.DEGENERATE, Status.BEHIND_CAMERA}
    assert np.all(est.status[valid.sum(-1) == 0] != Status.OK)
    assert np.all(np.isfinite(est.rotor.components)) and np.all(np.isfinite(est.translation))


def test_honest_failures():
    pr = make_absolute_pose(8, 10, pixel_noise=1.0, seed=81)
    u, X, K = pr.points2d, pr.points3d, pr.K
    # too few points / mismatched N / wrong shapes
    with pytest.raises(ShapeError, match="N >= 3"):
        estimate_absolute_pose(u[:, :2], X[:, :2], K)
    with pytest.raises(ShapeError, match="differ"):
        estimate_absolute_pose(u[:, :5], X[:, :6], K)
    with pytest.raises(ShapeError, match="points2d"):
        estimate_absolute_pose(X, X, K)
    with pytest.raises(OptionError, match="method"):
        estimate_absolute_pose(u, X, K, method="dlt")
    with pytest.raises(OptionError, match="loss"):
        estimate_absolute_pose(u, X, K, loss="tukey")
    with pytest.raises(OptionError, match="weights"):
        estimate_absolute_pose(u, X, K, weights=-np.ones(10))
    # collinear world points
    Xl = X.copy()
    Xl[..., :] = X[..., :1, :] + np.linspace(0, 1, 10)[None, :, None] * np.array([1.0, 0.5, 0.2])
    est = estimate_absolute_pose(u, Xl, K)
    assert not est.success.any() and np.all(est.status == Status.DEGENERATE)
    # every point behind the camera (cheirality): no pose in front exists
    prb = make_absolute_pose(8, 10, behind_camera_ratio=1.0, seed=82)
    est = estimate_absolute_pose(prb.points2d, prb.points3d, prb.K)
    assert not est.success.any() and np.all(est.status == Status.BEHIND_CAMERA)
    # too few non-zero weights
    w = np.zeros(10)
    w[:3] = 1.0
    est = estimate_absolute_pose(u, X, K, weights=w)
    assert not est.success.any() and np.all(est.status == Status.INSUFFICIENT_WEIGHT)
    # refinement stopped before convergence
    est = estimate_absolute_pose(u, X, K, max_iterations=1)
    assert not est.success.any() and np.all(est.status == Status.NO_CONVERGENCE)
    # pure noise pixels: whatever happens, the numbers are finite and the flags consistent
    rng = np.random.default_rng(0)
    est = estimate_absolute_pose(rng.uniform(0, 640, (50, 10, 2)), X[:1].repeat(50, 0) * 0 + rng.normal(size=(50, 10, 3)) + [0, 0, 6], K)
    for arr in (est.rotor.components, est.translation):
        assert np.all(np.isfinite(arr))
    assert np.array_equal(est.success, est.status == Status.OK)
    # failures hold finite numbers
    for e in (estimate_absolute_pose(u, Xl, K),):
        assert np.all(np.isfinite(e.rotor.components)) and np.all(np.isfinite(e.translation))


def test_refine_init_validation():
    pr = make_absolute_pose(2, 8, seed=91)
    with pytest.raises(OptionError, match="init"):
        refine_absolute_pose(pr.points2d, pr.points3d, pr.K, "identity")
    with pytest.raises(ShapeError, match="init"):
        refine_absolute_pose(pr.points2d, pr.points3d, pr.K, (np.zeros((2, 3)), np.zeros((2, 3))))
    est = estimate_absolute_pose(pr.points2d, pr.points3d, pr.K)
    again = refine_absolute_pose(pr.points2d, pr.points3d, pr.K, est)
    assert again.success.all()
    assert np.allclose(again.translation, est.translation, atol=1e-9)


def test_orthogonal_iteration_converges_noise_free():
    pr = make_absolute_pose(100, 20, seed=95)
    y = pr.camera.unproject(pr.points2d)
    w = np.ones((100, 20))
    rng = np.random.default_rng(1)
    pert = Rotation.from_rotvec(rng.normal(scale=0.2, size=(100, 3)))
    q = pert * Rotation.from_quat(np.concatenate([pr.rotor[:, :1], -pr.rotor[:, 1:]], -1), scalar_first=True)
    qq = q.as_quat(scalar_first=True)
    r0 = np.concatenate([qq[:, :1], -qq[:, 1:]], -1)
    R, t, its, conv = orthogonal_iteration(y, pr.points3d, w, r0, max_iterations=500)
    assert conv.all()
    assert rotor_angle_between(R, pr.rotor).max() < 1e-8
    assert np.abs(t - pr.translation).max() < 1e-7
    r, tt, valid, cost = p3p_hypotheses(y, pr.points3d, w)
    assert valid.all() and rotor_angle_between(r, pr.rotor).max() < 1e-6


def test_ransac_delegates(monkeypatch):
    calls = {}

    def fake(points2d, points3d, camera, options, refine, **kw):
        calls["args"] = (points2d, points3d, camera, options, refine)
        calls["kw"] = kw
        return "delegated"

    import gavision.absolute_pose as ap

    # the entry point imports the robust adapter at top level: replace it there
    monkeypatch.setattr(ap, "robust_estimate_absolute_pose", fake)
    opts = object()
    out = estimate_absolute_pose(np.zeros((5, 2)), np.zeros((5, 3)), np.eye(3), ransac=opts, refine=False)
    assert out == "delegated" and calls["args"][3] is opts and calls["args"][4] is False
    assert calls["kw"] == {}
    w = np.ones(5)
    estimate_absolute_pose(np.zeros((5, 2)), np.zeros((5, 3)), np.eye(3), ransac=opts, weights=w)
    assert calls["kw"]["weights"] is w and calls["args"][4] is True


def test_ransac_end_to_end_with_outliers():
    """The real robust module (when present) through the ``ransac=`` hook."""
    robust = pytest.importorskip("gavision.robust")
    pr = make_absolute_pose(20, 60, pixel_noise=0.5, outlier_ratio=0.3, seed=99)
    est = estimate_absolute_pose(pr.points2d, pr.points3d, pr.K, ransac=robust.RansacOptions())
    assert isinstance(est, AbsolutePoseEstimate)
    assert est.success.mean() > 0.9
    ang = rotor_angle_between(est.rotor.components, pr.rotor)
    assert np.median(ang[est.success]) < 5e-3


@pytest.mark.parametrize("planar", [False, True])
def test_huge_world_offset(planar):
    """World coordinates far from the origin (1e5): only differences enter P3P and LM."""
    from gavision.kernels.rotor import rotor_apply

    pr = make_absolute_pose(30, 20, planar=planar, seed=97)
    c = np.array([1e5, -5e4, 3e4])
    X = pr.points3d + c
    t = pr.translation - rotor_apply(pr.rotor, np.broadcast_to(c, (30, 3)))
    est = estimate_absolute_pose(pr.points2d, X, pr.K)
    assert est.success.all()
    assert rotor_angle_between(est.rotor.components, pr.rotor).max() < 1e-8
    assert (np.linalg.norm(est.translation - t, axis=-1) / np.linalg.norm(t, axis=-1)).max() < 1e-8


@pytest.mark.parametrize("angle", [0.0, 1e-9, np.pi - 1e-9, np.pi])
def test_rotation_extremes(backend, angle):
    """Identity, near-identity, near-180 and exactly-180-degree camera rotations."""
    rng = np.random.default_rng(13)
    m, n = 20, 12
    xc = np.concatenate([rng.uniform(-1, 1, (m, n, 2)), rng.uniform(3, 6, (m, n, 1))], -1)
    axis = rng.normal(size=(m, 3))
    axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
    rot = Rotation.from_rotvec(angle * axis)
    t = rng.normal(size=(m, 3))
    X = np.einsum("mji,mnj->mni", rot.as_matrix(), xc - t[:, None, :])
    K = np.array([[800.0, 0, 320], [0, 800.0, 240], [0, 0, 1]])
    u = xc[..., :2] / xc[..., 2:] * 800.0 + np.array([320.0, 240.0])
    est = estimate_absolute_pose(backend.asarray(u), backend.asarray(X), K)
    q = rot.as_quat(scalar_first=True)
    truth = np.concatenate([q[:, :1], -q[:, 1:]], -1)
    assert bool(np.all(backend.to_numpy(est.success)))
    assert rotor_angle_between(est.rotor.components, truth).max() < 1e-8
    terr = np.linalg.norm(backend.to_numpy(est.translation) - t, axis=-1) / np.linalg.norm(t, axis=-1)
    assert terr.max() < 1e-8


def test_fallback_when_spread_triplets_have_no_solution():
    """Noisy, nearly frontal planar scenes where both spread triplets lose every real P3P
    solution (seeded: problems 309 and 478 here); the second pass must rescue them."""
    pr = make_absolute_pose(1000, 7, pixel_noise=1.0, planar=True, seed=72)
    y = pr.camera.unproject(pr.points2d)
    w = np.ones((1000, 7))
    from gavision.solvers.pnp import _best_candidate, _triplets

    Y, P, _ = _triplets(y[[309, 478]], pr.points3d[[309, 478]], w[:2] > 0)
    _, _, first_pass, _ = _best_candidate(Y, P, None, y[[309, 478]], pr.points3d[[309, 478]], w[:2])
    assert not first_pass.any()  # the situation the fallback exists for
    _, _, valid, _ = p3p_hypotheses(y, pr.points3d, w)
    assert valid.all()
    est = estimate_absolute_pose(pr.points2d, pr.points3d, pr.K)
    assert est.success.all()
    assert est.reprojection_rmse.max() < 3.0


def test_refine_accepts_rotor_and_flags_too_few_points():
    from gavision.rotor import Rotor

    pr = make_absolute_pose(4, 10, pixel_noise=0.5, seed=98)
    est = refine_absolute_pose(pr.points2d, pr.points3d, pr.K, (Rotor(pr.rotor), pr.translation))
    assert est.success.all() and est.num_iterations.min() >= 1
    assert rotor_angle_between(est.rotor.components, pr.rotor).max() < 0.01
    w = np.zeros((4, 10))
    w[:, :2] = 1.0
    est = refine_absolute_pose(pr.points2d, pr.points3d, pr.K, (pr.rotor, pr.translation), weights=w)
    assert not est.success.any() and np.all(est.status == Status.INSUFFICIENT_WEIGHT)
    assert np.all(est.num_iterations == 0)
    with pytest.raises(OptionError, match="max_iterations"):
        refine_absolute_pose(pr.points2d, pr.points3d, pr.K, (pr.rotor, pr.translation), max_iterations=0)


def test_matrix_rotvec_update_matches_scipy_and_rotor_form():
    from gavision.kernels.rotor import rotor_to_matrix

    rng = np.random.default_rng(4)
    w = np.concatenate([rng.normal(size=(20, 3)), 1e-6 * rng.normal(size=(5, 3)), np.zeros((1, 3)),
                        np.pi * np.eye(3), 1e-4 * np.eye(3)])
    M = rotvec_to_matrix(w)
    assert np.abs(M - Rotation.from_rotvec(w).as_matrix()).max() < 1e-14
    assert np.abs(M - rotor_to_matrix(Rotor.from_rotvec(w).components)).max() < 1e-14


@pytest.mark.parametrize("offset", [0.0, 1e5])
def test_angular_cost_matches_direct_formula(backend, offset):
    """The bilinear (matmul) form of the angular cost against rotating every point, with
    points far from the world origin (the centring must avoid cancellation)."""
    from gavision.kernels.rotor import rotor_apply
    from gavision.solvers.pnp import angular_cost

    rng = np.random.default_rng(6)
    q = Rotation.random(3 * 7, rng=rng).as_quat(scalar_first=True).reshape(3, 7, 4)
    rot = np.concatenate([q[..., :1], -q[..., 1:]], -1)
    c = np.array([offset, -0.5 * offset, 0.3 * offset])
    X = rng.normal(size=(3, 16, 3)) + c
    # candidate translations that put the points ~5 units in front (or behind, some)
    t = rng.normal(size=(3, 7, 3)) + np.array([0.0, 0.0, 5.0]) - rotor_apply(rot, np.broadcast_to(c, (3, 7, 3)))
    t[:, 0, 2] -= 12.0  # mostly behind the camera
    y = rng.normal(size=(3, 16, 3)) * 0.2 + np.array([0.0, 0.0, 1.0])
    y /= np.linalg.norm(y, axis=-1, keepdims=True)
    w = rng.uniform(size=(3, 16))
    xc = rotor_apply(rot[:, :, None, :], X[:, None, :, :]) + t[:, :, None, :]
    cos = np.sum(xc * y[:, None], -1) / np.linalg.norm(xc, axis=-1)
    ref = np.sum(w[:, None] * (1.0 - cos * np.abs(cos)), -1)
    got = backend.to_numpy(angular_cost(*(backend.asarray(a) for a in (rot, t, y, X, w))))
    assert np.abs(got - ref).max() < 1e-9 * (1.0 + offset * 1e-5) ** 2
    # sin^2 in front, at least 1 behind: the candidate behind scores worst
    assert np.all(np.argmax(got, -1) == 0)


def test_gradient_wrt_pixels_through_refinement():
    # the LM loop used to scale its Jacobian buffer in place, which broke autograd
    # ("modified by an inplace operation"); gradients must now flow and match
    # finite differences of the (converged) pose with respect to the pixels
    torch = pytest.importorskip("torch")
    pr = make_absolute_pose(1, 12, pixel_noise=0.5, seed=5)
    u0 = torch.tensor(np.asarray(pr.points2d)[0], dtype=torch.float64, requires_grad=True)
    X = torch.tensor(np.asarray(pr.points3d)[0], dtype=torch.float64)
    K = np.asarray(pr.K)
    est = estimate_absolute_pose(u0, X, K)
    est.translation.sum().backward()
    g = u0.grad.numpy()
    assert np.all(np.isfinite(g)) and np.abs(g).max() > 0
    h = 1e-5
    i = 3
    up = np.asarray(pr.points2d)[0].copy()
    um = up.copy()
    up[i, 0] += h
    um[i, 0] -= h
    tp = estimate_absolute_pose(up, np.asarray(pr.points3d)[0], K).translation.sum()
    tm = estimate_absolute_pose(um, np.asarray(pr.points3d)[0], K).translation.sum()
    assert abs((tp - tm) / (2 * h) - g[i, 0]) < 1e-4 * max(1.0, abs(g[i, 0]))
