"""Relative pose on planar scenes (analytic ground truth: the two interpretations of a
plane) and the relative-pose covariance (Monte Carlo)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation as Rot

import gavision as gv
from gavision import Status
from gavision.solvers.homography import decompose_homography, visible_solutions
from gavision.solvers.triangulate import skew

from conftest import run_reference
from test_two_view import K, make_pair, normalised, rot_err_deg, t_err_deg


def _true_homography(R, t, X):
    """H = R + t n^T / d (normalised coordinates) of the plane n^T X = d through X."""
    c = X.mean(1)
    _, _, vt = np.linalg.svd(X - c[:, None])
    n = vt[:, -1]
    d = np.sum(n * c, -1)
    n = np.where((d < 0)[:, None], -n, n)
    d = np.abs(d)
    return R + t[:, :, None] * n[:, None, :] / d[:, None, None]


def test_planar_scene_pose_is_right_or_the_two_fold_ambiguity_is_reported():
    P, N = 24, 120
    u1, u2, R, t, X = make_pair(P, N, 31, noise=0.3, outliers=0.2, planar=True)
    est = gv.estimate_relative_pose(u1, u2, K, ransac=gv.RansacOptions(threshold=1.0))
    # analytic oracle: the visible decompositions of the exact homography of the plane
    _, _, _, _, Xc = make_pair(P, N, 31, planar=True)
    H = _true_homography(R, t, Xc)  # t is unit; the plane distance absorbs the scale
    Rs, ts, ns, _ = decompose_homography(H)
    c1, c2, *_ = make_pair(P, N, 31, planar=True)
    x1c, x2c = normalised(c1), normalised(c2)
    # visible from the inliers (make_pair replaces the first 20 % of points2 by outliers)
    w = np.ones((P, N))
    w[:, : int(round(0.2 * N))] = 0.0
    vis = visible_solutions(Rs, ns, x1c, x2c, w)
    nvis = vis.sum(-1)
    assert (nvis >= 1).all() and (nvis <= 2).all()
    amb = nvis == 2
    assert amb.any() and (~amb).any()  # the seed covers both kinds
    # both interpretations fit every clean point exactly: no data term can choose
    for p in np.nonzero(amb)[0]:
        for k in np.nonzero(vis[p])[0]:
            E = skew(ts[p, k]) @ Rs[p, k]
            assert np.abs(np.einsum("ni,ij,nj->n", x2c[p], E, x1c[p])).max() < 1e-9 * np.linalg.norm(E)
    err = rot_err_deg(est.rotor, R)
    ok = np.asarray(est.success)
    st = np.asarray(est.status)
    # every success is right (the pose of the refined homography); a unique interpretation
    # is solved unless noise makes the other one look visible too (then DEGENERATE)
    assert err[ok].max() < 0.3 and t_err_deg(est.translation, t)[ok].max() < 3.0
    assert ok[~amb].mean() >= 0.8
    assert set(np.unique(st[~ok])) <= {int(Status.DEGENERATE)}
    # ambiguous: reported as DEGENERATE, never as success, with one of the two poses
    assert (st[amb] == int(Status.DEGENERATE)).all()
    Rest = np.asarray(est.rotor.as_matrix())
    for p in np.nonzero(amb)[0]:
        d = [np.degrees(Rot.from_matrix(Rest[p] @ Rs[p, k].T).magnitude()) for k in np.nonzero(vis[p])[0]]
        assert min(d) < 0.5


def test_benchmark_planar_regime_every_unique_interpretation_is_solved():
    """The benchmark's planar regime (0.5 px, 25 % outliers, 1 px) over 30 problems against
    the analytic oracle (the visible decompositions of the exact plane homography): every
    problem with one visible interpretation is solved (OK, rotation within 0.5 deg), every
    two-fold ambiguous one is DEGENERATE with one of its two analytic poses; no false
    success. The ambiguous share (about 60 % of this geometry: forward-ish baselines) bounds
    any honest success rate; a peer's "success" there is a coin flip between the two."""
    P, N, seed = 30, 200, 33
    u1, u2, R, t, X = make_pair(P, N, seed, noise=0.5, outliers=0.25, planar=True)
    est = gv.estimate_relative_pose(u1, u2, K, ransac=gv.RansacOptions(threshold=1.0, seed=0))
    _, _, _, _, Xc = make_pair(P, N, seed, planar=True)
    Rs, ts, ns, _ = decompose_homography(_true_homography(R, t, Xc))
    c1, c2, *_ = make_pair(P, N, seed, planar=True)
    w = np.ones((P, N))
    w[:, : int(round(0.25 * N))] = 0.0
    vis = visible_solutions(Rs, ns, normalised(c1), normalised(c2), w)
    amb = vis.sum(-1) == 2
    assert amb.any() and (~amb).any()
    ok, st = np.asarray(est.success), np.asarray(est.status)
    err = rot_err_deg(est.rotor, R)
    assert ok[~amb].all() and err[~amb].max() < 0.5
    assert (st[amb] == int(Status.DEGENERATE)).all()
    Rest = np.asarray(est.rotor.as_matrix())
    for p in np.nonzero(amb)[0]:
        d = [np.degrees(Rot.from_matrix(Rest[p] @ Rs[p, k].T).magnitude()) for k in np.nonzero(vis[p])[0]]
        assert min(d) < 0.5


def test_planar_scene_native_and_reference_agree_on_status():
    u1, u2, R, t, X = make_pair(8, 100, 32, noise=0.3, outliers=0.2, planar=True)
    opts = gv.RansacOptions(threshold=1.0, seed=3)
    a = gv.estimate_relative_pose(u1, u2, K, ransac=opts)
    b = run_reference(lambda: gv.estimate_relative_pose(u1, u2, K, ransac=opts))
    np.testing.assert_array_equal(a.status, b.status)
    ok = np.asarray(a.success)
    assert rot_err_deg(a.rotor, R)[ok].max() < 0.3 and rot_err_deg(b.rotor, R)[ok].max() < 0.3


def _mc_problem(M, N, sigma, seed):
    rng = np.random.default_rng(seed)
    X = rng.uniform(-2, 2, (N, 3)) + [0, 0, 6]
    Rg = Rot.from_rotvec([0.05, 0.15, -0.03]).as_matrix()
    tg = np.array([1.0, 0.1, 0.2]) / np.linalg.norm([1.0, 0.1, 0.2])
    X2 = X @ Rg.T + tg
    u1 = X[:, :2] / X[:, 2:] * [K[0, 0], K[1, 1]] + K[:2, 2]
    u2 = X2[:, :2] / X2[:, 2:] * [K[0, 0], K[1, 1]] + K[:2, 2]
    return u1 + rng.normal(0, sigma, (M, N, 2)), u2 + rng.normal(0, sigma, (M, N, 2)), Rg, tg


def test_relative_pose_covariance_matches_monte_carlo():
    M, N = 2000, 30
    U1, U2, Rg, tg = _mc_problem(M, N, 1.0, 5)
    est = gv.estimate_relative_pose(U1, U2, K)
    assert np.asarray(est.success).all()
    R = np.asarray(est.rotor.as_matrix())
    t = np.asarray(est.translation)
    d = np.concatenate([Rot.from_matrix(R @ Rg.T).as_rotvec(), t - tg], -1)  # left perturbation
    C_emp = np.cov(d.T)
    C = np.asarray(est.covariance)
    assert C.shape == (M, 6, 6)
    C_pred = C.mean(0)
    ratio = np.diag(C_pred) / np.diag(C_emp)
    assert np.all(np.abs(ratio - 1.0) < 0.10), ratio
    # the whole matrix, correlations included, in the metric of the prediction
    L = np.linalg.cholesky(C_pred[:3, :3])
    Li = np.linalg.inv(L)
    assert np.abs(Li @ C_emp[:3, :3] @ Li.T - np.eye(3)).max() < 0.15
    # rank 5: no variance along t (its norm is fixed), symmetric, PSD
    c0 = C[0]
    np.testing.assert_allclose(c0, c0.T, atol=1e-18)
    assert np.abs(c0[3:, 3:] @ t[0]).max() < 1e-12 * np.abs(c0).max()
    ev = np.linalg.eigvalsh(c0)
    assert ev[0] > -1e-12 * ev[-1] and np.sum(ev > 1e-9 * ev[-1]) == 5


def test_relative_pose_covariance_zero_on_failure_and_ransac_shape():
    u1, u2, R, t, X = make_pair(3, 60, 33, noise=0.5, outliers=0.3)
    est = gv.estimate_relative_pose(u1, u2, K, ransac=gv.RansacOptions(threshold=1.0))
    C = np.asarray(est.covariance)
    assert C.shape == (3, 6, 6) and np.isfinite(C).all()
    ok = np.asarray(est.success)
    assert (np.linalg.eigvalsh(C[ok])[:, -1] > 0).all()
    # pure rotation: t is undefined, so is the covariance
    v1, v2, *_ = make_pair(2, 60, 34, noise=0.3, baseline=0.0)
    pr = gv.estimate_relative_pose(v1, v2, K, ransac=gv.RansacOptions(threshold=1.0))
    assert (np.asarray(pr.status) == int(Status.PURE_ROTATION)).all()
    assert (np.asarray(pr.covariance) == 0).all()
    # a single problem keeps the batch shape
    one = gv.estimate_relative_pose(u1[0], u2[0], K, ransac=gv.RansacOptions(threshold=1.0))
    assert np.asarray(one.covariance).shape == (6, 6)


@pytest.mark.parametrize("noise", [0.5, 2.0])
def test_relative_pose_covariance_native_matches_reference(noise):
    u1, u2, R, t, X = make_pair(4, 50, 35, noise=noise)
    a = gv.estimate_relative_pose(u1, u2, K)
    b = run_reference(lambda: gv.estimate_relative_pose(u1, u2, K))
    Ca, Cb = np.asarray(a.covariance), np.asarray(b.covariance)
    np.testing.assert_allclose(Ca, Cb, rtol=1e-5, atol=1e-7 * np.abs(Cb).max())
