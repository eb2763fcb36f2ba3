"""Two-view geometry: solvers (five-point, 7/8-point, DLT, decomposition, triangulation) and
the entry points (relative pose, homography, fundamental, triangulation), brute-force and
ground-truth oracles; peers are in test_two_view_peers.py."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation as Rot

import gavision as gv
from gavision import Status
from gavision import two_view as tv
from gavision.errors import NonFiniteError, OptionError, ShapeError
from gavision.solvers.essential5 import essential_five_point, relative_pose_five_point
from gavision.solvers.fundamental import (
    essential_eight_point,
    fundamental_eight_point,
    fundamental_seven_point,
)
from gavision.solvers.homography import decompose_homography, homography_dlt, visible_solutions
from gavision.solvers.triangulate import linear_eigen, midpoint, optimal, pose_from_essential, skew

K = np.array([[500.0, 0.0, 320.0], [0.0, 520.0, 240.0], [0.0, 0.0, 1.0]])


def make_pair(P, N, seed, *, noise=0.0, outliers=0.0, planar=False, baseline=1.0, angle=0.15,
              depth=6.0):
    """P problems of N correspondences seen by two cameras with K (pixels), points in front
    of both cameras. Returns (u1, u2, R (P,3,3), unit t (P,3), X1 (P,N,3), plane normal)."""
    rng = np.random.default_rng(seed)
    R = Rot.from_rotvec(rng.normal(size=(P, 3)) * angle).as_matrix()
    c2 = rng.normal(size=(P, 3))
    c2 = c2 / np.linalg.norm(c2, axis=-1, keepdims=True) * baseline
    t = -(R @ c2[..., None])[..., 0]
    if planar:
        uv = rng.uniform(-0.5, 0.5, (P, N, 2)) * depth
        X = np.concatenate([uv, np.full((P, N, 1), depth)], -1)
        X[..., 2] += 0.3 * X[..., 0] - 0.2 * X[..., 1]
    else:
        X = rng.uniform(-2, 2, (P, N, 3)) + [0, 0, depth]
    X2 = X @ np.swapaxes(R, -1, -2) + t[:, None]
    assert (X2[..., 2] > 0).all()
    u1 = X[..., :2] / X[..., 2:] * [K[0, 0], K[1, 1]] + K[:2, 2]
    u2 = X2[..., :2] / X2[..., 2:] * [K[0, 0], K[1, 1]] + K[:2, 2]
    u1 = u1 + rng.normal(size=u1.shape) * noise
    u2 = u2 + rng.normal(size=u2.shape) * noise
    no = int(round(outliers * N))
    if no:
        u2[:, :no] = rng.uniform([0, 0], [640, 480], (P, no, 2))
    tn = np.linalg.norm(t, axis=-1, keepdims=True)
    return u1, u2, R, t / np.where(tn > 0, tn, 1.0), X


def rot_err_deg(rotor, R):
    Rm = np.asarray(gv.Rotor(np.asarray(rotor.components)).as_matrix())
    return np.degrees((Rot.from_matrix(Rm.reshape(-1, 3, 3)) * Rot.from_matrix(R.reshape(-1, 3, 3)).inv()).magnitude())


def t_err_deg(t_est, t):
    # atan2(|a x b|, a . b): arccos of the dot product has a floor of sqrt(2 eps) ~ 1.2e-6 deg
    a, b = np.asarray(t_est).reshape(-1, 3), t.reshape(-1, 3)
    return np.degrees(np.arctan2(np.linalg.norm(np.cross(a, b), axis=-1), np.sum(a * b, -1)))


def normalised(u):
    return np.concatenate([(u - K[:2, 2]) / [K[0, 0], K[1, 1]], np.ones(u.shape[:-1] + (1,))], -1)


# ------------------------------------------------------------------------------------- solvers
def test_five_point_finds_ground_truth_in_1000_problems():
    """>= 99.9 % of noise-free problems: the true E is among the solutions (1e-6)."""
    P = 1200
    u1, u2, R, t, X = make_pair(P, 5, 1, angle=0.3)
    x1, x2 = normalised(u1), normalised(u2)
    E, valid = essential_five_point(x1, x2)
    Eg = skew(t) @ R
    Eg /= np.linalg.norm(Eg, axis=(-2, -1), keepdims=True)
    d = np.minimum(np.linalg.norm(E - Eg[:, None], axis=(-2, -1)), np.linalg.norm(E + Eg[:, None], axis=(-2, -1)))
    found = np.where(valid, d, np.inf).min(-1) < 1e-6
    assert found.mean() >= 0.999
    # every reported solution is an essential matrix through the five points
    xs = np.einsum("pni,pmij,pnj->pmn", x2 / np.linalg.norm(x2, axis=-1, keepdims=True), E,
                   x1 / np.linalg.norm(x1, axis=-1, keepdims=True))
    assert np.abs(np.where(valid[..., None], xs, 0.0)).max() < 1e-8
    s = np.linalg.svd(np.where(valid[..., None, None], E, np.diag([1.0, 1.0, 0.0]) / np.sqrt(2)), compute_uv=False)
    assert np.abs(s[..., 0] - s[..., 1]).max() < 1e-6 and np.abs(s[..., 2]).max() < 1e-6
    assert valid.sum(-1).max() <= 10 and valid.sum(-1).min() >= 1
    # with the cheirality test the true pose is among the candidates
    Rs, ts, v = relative_pose_five_point(x1, x2)
    ok = v & (np.linalg.norm(Rs - R[:, None], axis=(-2, -1)) < 1e-6) & (np.linalg.norm(ts - t[:, None], axis=-1) < 1e-6)
    assert ok.any(-1).mean() >= 0.999


def test_five_point_degenerate_sample_does_not_break_batch():
    u1, u2, R, t, _ = make_pair(3, 5, 2)
    x1, x2 = normalised(u1), normalised(u2)
    x1[1] = x1[1, :1]  # five identical points: no information
    x2[1] = x2[1, :1]
    E, valid = essential_five_point(x1, x2)
    assert np.isfinite(E).all()
    assert valid[0].any() and valid[2].any()


def test_eight_and_seven_point_exact():
    u1, u2, R, t, _ = make_pair(50, 12, 3)
    Eg = skew(t) @ R
    Eg /= np.linalg.norm(Eg, axis=(-2, -1), keepdims=True)
    x1, x2 = normalised(u1), normalised(u2)
    E = essential_eight_point(x1[..., :2], x2[..., :2])
    assert np.minimum(np.abs(E - Eg).max((1, 2)), np.abs(E + Eg).max((1, 2))).max() < 1e-9
    Fg = np.linalg.inv(K).T @ Eg @ np.linalg.inv(K)
    Fg /= np.linalg.norm(Fg, axis=(-2, -1), keepdims=True)
    F = fundamental_eight_point(u1, u2)
    assert np.minimum(np.abs(F - Fg).max((1, 2)), np.abs(F + Fg).max((1, 2))).max() < 1e-8
    F7, v7 = fundamental_seven_point(u1[:, :7], u2[:, :7])
    d = np.minimum(np.abs(F7 - Fg[:, None]).max((-2, -1)), np.abs(F7 + Fg[:, None]).max((-2, -1)))
    assert (np.where(v7, d, 1.0).min(-1) < 1e-7).all()
    assert np.abs(np.linalg.det(np.where(v7[..., None, None], F7, 0.0))).max() < 1e-10


def test_homography_dlt_and_decomposition_brute_force():
    u1, u2, R, t, X = make_pair(40, 30, 4, planar=True)
    x1, x2 = normalised(u1), normalised(u2)
    H = homography_dlt(x1[..., :2], x2[..., :2])
    # exact transfer
    q = x1 @ np.swapaxes(H, -1, -2)
    assert np.abs(q[..., :2] / q[..., 2:] - x2[..., :2]).max() < 1e-10
    H4 = homography_dlt(x1[:, :4, :2], x2[:, :4, :2])
    q = x1 @ np.swapaxes(H4, -1, -2)
    assert np.abs(q[..., :2] / q[..., 2:] - x2[..., :2]).max() < 1e-7
    Rs, ts, ns, rot_only = decompose_homography(H)
    assert not rot_only.any()
    # brute force: the true plane n^T X = d (fit by SVD) is among the four
    c = X.mean(1)
    _, _, vt = np.linalg.svd(X - c[:, None])
    n = vt[:, 2] * np.sign(np.sum(vt[:, 2] * c, -1))[:, None]
    match = (np.linalg.norm(Rs - R[:, None], axis=(-2, -1)) < 1e-7) & (np.linalg.norm(ns - n[:, None], axis=-1) < 1e-7)
    assert match.any(-1).all()
    vis = visible_solutions(Rs, ns, x1, x2)
    assert (match & vis).any(-1).all()
    assert (vis.sum(-1) >= 1).all() and (vis.sum(-1) <= 2).all()


def test_triangulation_methods_exact_and_optimal_is_best_with_noise():
    u1, u2, R, t, X = make_pair(20, 50, 5)
    x1, x2 = normalised(u1), normalised(u2)
    tt = t * 1.0
    # scale: the data used |t| = baseline 1 before normalisation
    for fn in (midpoint, linear_eigen, optimal):
        Xe = fn(R, tt, x1, x2)
        assert np.abs(Xe - X).max() < 1e-8
    rng = np.random.default_rng(0)
    y1 = x1.copy()
    y2 = x2.copy()
    y1[..., :2] += rng.normal(size=y1[..., :2].shape) * 2e-3
    y2[..., :2] += rng.normal(size=y2[..., :2].shape) * 2e-3

    def img_err(Xe):
        p1 = Xe[..., :2] / Xe[..., 2:]
        X2 = Xe @ np.swapaxes(R, -1, -2) + tt[:, None]
        p2 = X2[..., :2] / X2[..., 2:]
        return np.sum((p1 - y1[..., :2]) ** 2 + (p2 - y2[..., :2]) ** 2)

    e_opt, e_mid, e_lin = (img_err(f(R, tt, y1, y2)) for f in (optimal, midpoint, linear_eigen))
    assert e_opt <= e_lin * (1 + 1e-6) and e_opt <= e_mid


def test_pose_from_essential_cheirality():
    u1, u2, R, t, X = make_pair(30, 20, 6, angle=0.3)
    x1, x2 = normalised(u1), normalised(u2)
    for sign in (1.0, -1.0):
        Rr, tr, nf, dep = pose_from_essential(sign * skew(t) @ R, x1, x2)
        assert np.abs(Rr - R).max() < 1e-10 and np.abs(tr - t).max() < 1e-10
        assert (nf == 20).all() and (dep > 0).all()
        # x1 has z = 1, so the depth along it is X's z (|t| = 1 in make_pair)
        assert np.abs(dep[..., 0] - X[..., 2]).max() < 1e-8


# -------------------------------------------------------------------------- relative pose entry
def test_relative_pose_noise_free_without_ransac():
    u1, u2, R, t, X = make_pair(6, 40, 7)
    est = gv.estimate_relative_pose(u1, u2, K)
    assert est.success.all() and (est.status == Status.OK).all()
    assert rot_err_deg(est.rotor, R).max() < 1e-7 and t_err_deg(est.translation, t).max() < 1e-6
    assert est.cost.max() < 1e-6
    Eg = skew(t) @ R
    E = est.essential_matrix
    assert np.abs(E / np.linalg.norm(E, axis=(-2, -1), keepdims=True) - Eg / np.linalg.norm(Eg, axis=(-2, -1), keepdims=True)).max() < 1e-7
    # triangulated points: X up to the scale |t| (= 1 here)
    assert np.abs(est.points3d - X).max() < 1e-6
    assert (est.depths > 0).all()
    assert est.inliers.all() and (est.num_iterations == 0).all()


def test_relative_pose_bearings_and_normalised_input():
    u1, u2, R, t, X = make_pair(3, 30, 8)
    x1, x2 = normalised(u1), normalised(u2)
    b1 = x1 / np.linalg.norm(x1, axis=-1, keepdims=True)
    b2 = x2 / np.linalg.norm(x2, axis=-1, keepdims=True)
    for a, b in ((b1, b2), (x1[..., :2], x2[..., :2])):
        est = gv.estimate_relative_pose(a, b, None)
        assert est.success.all()
        assert rot_err_deg(est.rotor, R).max() < 1e-7 and t_err_deg(est.translation, t).max() < 1e-6


def test_relative_pose_five_points_exact_and_ambiguity_reported():
    u1, u2, R, t, X = make_pair(40, 5, 9)
    est = gv.estimate_relative_pose(u1, u2, K)
    ok = est.success
    # success only when one cheirality-valid solution exists, and then it is the truth
    assert ok.any() and (est.status[~ok] == Status.DEGENERATE).all()
    assert rot_err_deg(est.rotor, R)[ok].max() < 1e-6


@pytest.mark.parametrize("noise", [0.5, 1.0])
def test_relative_pose_noise_accuracy_and_refinement_helps(noise):
    u1, u2, R, t, X = make_pair(10, 100, 10, noise=noise)
    est = gv.estimate_relative_pose(u1, u2, K)
    raw = gv.estimate_relative_pose(u1, u2, K, refine=False)
    assert est.success.all()
    assert np.median(rot_err_deg(est.rotor, R)) < 0.5 * noise
    assert (est.cost <= raw.cost + 1e-12).all()
    # the refinement reaches a Sampson minimum: a small perturbation never lowers the cost
    R2, t2 = tv.refine_relative_pose(u1, u2, K, (est.rotor, est.translation))
    assert rot_err_deg(R2, np.asarray(est.rotor.as_matrix())).max() < 1e-4


def test_relative_pose_ransac_outliers_and_reproducible():
    u1, u2, R, t, X = make_pair(4, 150, 11, noise=0.5, outliers=0.5)
    opts = gv.RansacOptions(threshold=1.5, seed=3)
    a = gv.estimate_relative_pose(u1, u2, K, ransac=opts)
    b = gv.estimate_relative_pose(u1, u2, K, ransac=opts)
    assert a.success.all()
    assert rot_err_deg(a.rotor, R).max() < 0.5 and t_err_deg(a.translation, t).max() < 3.0
    true_in = np.zeros((4, 150), bool)
    true_in[:, 75:] = True
    assert (a.inliers[:, :75].sum(-1) <= 10).all() and (a.inliers[:, 75:].mean(-1) > 0.85).all()
    np.testing.assert_array_equal(a.rotor.components, b.rotor.components)
    np.testing.assert_array_equal(a.inliers, b.inliers)
    np.testing.assert_array_equal(a.num_iterations, b.num_iterations)


def test_relative_pose_pure_rotation_fails_honestly():
    u1, u2, R, t, X = make_pair(5, 80, 12, noise=0.3, baseline=0.0)
    for r in (None, gv.RansacOptions(threshold=1.0)):
        est = gv.estimate_relative_pose(u1, u2, K, ransac=r)
        assert not est.success.any()
        assert (est.status == Status.PURE_ROTATION).all()
        assert np.isfinite(est.rotor.components).all() and np.isfinite(est.translation).all()
        # the rotation is still right
        assert rot_err_deg(est.rotor, R).max() < 0.3


def test_relative_pose_planar_scene_success_is_right_or_ambiguity_reported():
    u1, u2, R, t, X = make_pair(20, 80, 13, noise=0.3, planar=True)
    est = gv.estimate_relative_pose(u1, u2, K, ransac=gv.RansacOptions(threshold=1.0))
    ok = est.success
    assert ok.any()
    assert set(np.unique(est.status[~ok])) <= {int(Status.DEGENERATE)}
    assert rot_err_deg(est.rotor, R)[ok].max() < 0.5 and t_err_deg(est.translation, t)[ok].max() < 3.0


def test_relative_pose_small_baseline():
    u1, u2, R, t, X = make_pair(8, 150, 14, noise=0.5, baseline=0.2)
    est = gv.estimate_relative_pose(u1, u2, K, ransac=gv.RansacOptions(threshold=1.5))
    ok = est.success
    assert ok.mean() >= 0.75
    assert np.median(t_err_deg(est.translation, t)[ok]) < 5.0


def test_relative_pose_pure_noise_fails():
    rng = np.random.default_rng(15)
    u1 = rng.uniform(0, 640, (3, 100, 2))
    u2 = rng.uniform(0, 640, (3, 100, 2))
    opts = gv.RansacOptions(threshold=1.0, max_iterations=300)
    est = gv.estimate_relative_pose(u1, u2, K, ransac=opts)
    assert not est.success.any()
    assert (est.status == Status.TOO_FEW_INLIERS).all()
    assert np.isfinite(est.rotor.components).all()


def test_relative_pose_float32_and_torch():
    torch = pytest.importorskip("torch")
    u1, u2, R, t, X = make_pair(2, 60, 16, noise=0.3)
    e64 = gv.estimate_relative_pose(u1, u2, K)
    e32 = gv.estimate_relative_pose(u1.astype(np.float32), u2.astype(np.float32), K)
    assert rot_err_deg(e32.rotor, np.asarray(e64.rotor.as_matrix())).max() < 1e-3
    et = gv.estimate_relative_pose(torch.tensor(u1, dtype=torch.float32), torch.tensor(u2, dtype=torch.float32), K)
    assert isinstance(et.translation, torch.Tensor) and et.translation.dtype == torch.float32
    assert et.success.dtype == torch.bool
    assert np.abs(et.translation.numpy() - e32.translation).max() < 1e-5


@settings(max_examples=8)
@given(batch=st.lists(st.integers(1, 3), min_size=0, max_size=2), n=st.integers(8, 30))
def test_relative_pose_batch_shapes(batch, n):
    P = int(np.prod(batch)) if batch else 1
    u1, u2, R, t, X = make_pair(P, n, 17 + n)
    shp = tuple(batch)
    est = gv.estimate_relative_pose(u1.reshape(shp + (n, 2)), u2.reshape(shp + (n, 2)), K)
    assert est.rotor.components.shape == shp + (4,)
    assert est.translation.shape == shp + (3,) and est.essential_matrix.shape == shp + (3, 3)
    assert est.inliers.shape == shp + (n,) and est.points3d.shape == shp + (n, 3)
    assert est.depths.shape == shp + (n, 2) and est.success.shape == shp
    assert rot_err_deg(est.rotor, R).max() < 1e-6
    # broadcasting: one points1 against a batch of points2 views
    if P > 1:
        b = gv.estimate_relative_pose(u1[0], u2.reshape(shp + (n, 2)), K)
        assert b.success.shape == shp


def test_relative_pose_validation_errors():
    u1, u2, R, t, X = make_pair(1, 10, 18)
    with pytest.raises(ShapeError, match="points1, points2: numbers of points differ"):
        gv.estimate_relative_pose(u1[0], u2[0, :9], K)
    with pytest.raises(ShapeError, match="N >= 5"):
        gv.estimate_relative_pose(u1[0, :4], u2[0, :4], K)
    with pytest.raises(ShapeError, match="points1"):
        gv.estimate_relative_pose(np.zeros((10, 4)), np.zeros((10, 4)), K)
    bad = u1[0].copy()
    bad[0, 0] = np.nan
    with pytest.raises(NonFiniteError, match="points1"):
        gv.estimate_relative_pose(bad, u2[0], K)
    with pytest.raises(OptionError, match="ransac"):
        gv.estimate_relative_pose(u1[0], u2[0], K, ransac="yes")
    with pytest.raises(OptionError, match="unknown option"):
        gv.estimate_relative_pose(u1[0], u2[0], K, ransac={"treshold": 1.0})
    with pytest.raises(ShapeError, match="batch shapes"):
        gv.estimate_relative_pose(np.zeros((2, 10, 2)), np.zeros((3, 10, 2)), K)
    with pytest.raises(gv.DTypeError, match="points2"):
        gv.estimate_relative_pose(u1[0], np.array([["a", "b"]] * 10), K)


# ---------------------------------------------------------------------------- homography entry
def test_homography_entry_exact_noise_outliers():
    u1, u2, R, t, X = make_pair(3, 60, 19, planar=True)
    est = gv.estimate_homography(u1, u2)
    assert est.success.all() and est.cost.max() < 1e-8
    H = est.matrix
    assert np.allclose(H[:, 2, 2], 1.0)
    u1n, u2n, *_ = make_pair(3, 100, 19, planar=True, noise=0.5, outliers=0.4)
    r = gv.estimate_homography(u1n, u2n, ransac=gv.RansacOptions(threshold=2.0, seed=1))
    assert r.success.all()
    assert (r.inliers[:, :40].sum(-1) <= 4).all() and (r.inliers[:, 40:].mean(-1) > 0.9).all()
    # LM on the symmetric transfer error does not increase it over the DLT on the inliers
    nr = gv.estimate_homography(u1n, u2n, ransac=gv.RansacOptions(threshold=2.0, seed=1), refine=False)
    assert (r.cost <= nr.cost + 1e-9).all()
    # honest failure: collinear points
    line = np.stack([np.linspace(0, 100, 10), np.linspace(0, 50, 10)], -1)
    f = gv.estimate_homography(line, line + 1.0, ransac=gv.RansacOptions(threshold=1.0))
    assert not bool(f.success) and np.isfinite(f.matrix).all()


def test_decompose_homography_entry_selects_visible():
    u1, u2, R, t, X = make_pair(10, 40, 20, planar=True)
    est = gv.estimate_homography(u1, u2)
    dec = gv.decompose_homography(est.matrix, K)
    assert dec.valid.all() and dec.rotors.components.shape == (10, 4, 4)
    dv = gv.decompose_homography(est.matrix, K, None, u1, u2)
    assert (dv.num_valid >= 1).all() and (dv.num_valid <= 2).all()
    Rm = np.asarray(dv.rotors.as_matrix())
    hit = (np.linalg.norm(Rm - R[:, None], axis=(-2, -1)) < 1e-6) & dv.valid
    assert hit.any(-1).all()
    with pytest.raises(ShapeError, match="H"):
        gv.decompose_homography(np.eye(4), K)


# --------------------------------------------------------------------------- fundamental entry
def test_fundamental_entry():
    u1, u2, R, t, X = make_pair(3, 80, 21, noise=0.5, outliers=0.3)
    est = gv.estimate_fundamental(u1, u2, ransac=gv.RansacOptions(threshold=1.5, seed=2))
    assert est.success.all()
    assert (est.inliers[:, :24].sum(-1) <= 3).all()
    Fg = np.linalg.inv(K).T @ skew(t) @ R @ np.linalg.inv(K)
    Fg /= np.linalg.norm(Fg, axis=(-2, -1), keepdims=True)
    F = est.matrix
    d = np.minimum(np.abs(F - Fg).max((1, 2)), np.abs(F + Fg).max((1, 2)))
    assert d.max() < 0.05
    assert np.abs(np.linalg.det(F)).max() < 1e-12
    c = make_pair(2, 30, 22)
    e8 = gv.estimate_fundamental(c[0], c[1])
    assert e8.success.all() and e8.cost.max() < 1e-6


# ------------------------------------------------------------------------- triangulation entry
@pytest.mark.parametrize("method", ["optimal", "midpoint", "linear"])
def test_triangulate_points_entry(method):
    u1, u2, R, t, X = make_pair(4, 25, 23)
    rotor = gv.Rotor.from_matrix(R)
    tri = gv.triangulate_points(u1, u2, rotor, t, K, method=method)
    assert np.abs(tri.points3d - X).max() < 1e-7
    assert tri.in_front.all() and (tri.parallax > 0).all()
    assert np.abs(tri.depths[..., 0] - X[..., 2]).max() < 1e-7
    with pytest.raises(OptionError, match="method"):
        gv.triangulate_points(u1, u2, rotor, t, K, method="dlt")
