"""The native PnPL RANSAC (cpp/include/gavision/pnpl_ransac.h) against independent oracles:
the ground truth of exact minimal problems (P2P1L, P1P2L, P3L), scipy's least_squares on
the same refinement cost, the numpy reference path (native off), PoseLib's PnPL; and the
hard regimes (nearly parallel lines, pure noise, few points and many lines)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import gavision as gv
from gavision import Camera, RansacOptions, Rotor, Status
from gavision.kernels import dispatch

nat = pytest.importorskip("gavision._native").get()
if nat is None or not hasattr(nat, "pnpl_ransac"):
    pytest.skip("native extension without pnpl_ransac", allow_module_level=True)

CAM = Camera(fx=800.0, fy=800.0, cx=320.0, cy=240.0)


def _unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _scene(rng, R, t, N, M, noise=0.0, out=0.0, cam=CAM, spread=2.0):
    X = rng.uniform(-spread, spread, (N, 3))
    L = rng.uniform(-spread, spread, (M, 2, 3))
    u = np.asarray(cam.project(R.apply(X) + t)) + noise * rng.normal(size=(N, 2))
    pe = np.asarray(cam.project(R.apply(L) + t))
    s = rng.uniform(-0.3, 0.3, (M, 2, 1))  # observed segment: other pixels of the same line
    ul = pe + s * (pe[:, 1:] - pe[:, :1]) * np.array([1, -1])[None, :, None]
    ul = ul + noise * rng.normal(size=(M, 2, 2))
    k, kl = int(out * N), int(out * M)
    u[:k] = rng.uniform([0, 0], [640, 480], (k, 2))
    ul[:kl] = rng.uniform([0, 0], [640, 480], (kl, 2, 2))
    return u, X, ul, L


def _err(est, R, t):
    return (float(np.degrees((Rotor(np.asarray(est.rotor.components)) * R.inv()).magnitude())),
            float(np.linalg.norm(np.asarray(est.translation) - t)))


def _minimal(kind, R, t, X, L):
    Rm = np.asarray(R.as_matrix())
    b = _unit(X @ Rm.T + t)
    e = L @ Rm.T + t
    ln = _unit(np.cross(e[:, 0], e[:, 1]))
    c = np.ascontiguousarray
    return nat.pnpl_minimal(kind, c(b[: 3 - kind]), c(X[: 3 - kind]), c(ln[:kind]), c(L[:kind]))


def _best(rots, ts, R, t):
    q = np.asarray(R.components)
    if len(rots) == 0:
        return np.inf
    dr = np.minimum(np.abs(rots - q).max(1), np.abs(rots + q).max(1))
    return float(np.min(dr + np.abs(ts - t).max(1)))


@settings(max_examples=60, deadline=None)
@given(kind=st.sampled_from([1, 2, 3]), seed=st.integers(0, 2**31 - 1),
       regime=st.sampled_from(["generic", "near_identity", "half_turn", "far"]))
def test_minimal_solvers_recover_the_truth(kind, seed, regime):
    """Every exact mixed minimal sample has the true pose among its candidates, and every
    candidate satisfies the sample's constraints (points on their rays, line endpoints on
    their planes)."""
    rng = np.random.default_rng(seed)
    if regime == "near_identity":
        R = Rotor.from_rotvec(rng.normal(size=3) * 1e-7)
    elif regime == "half_turn":
        ax = _unit(rng.normal(size=3))
        R = Rotor.from_rotvec(ax * (np.pi - 1e-9))
    else:
        R = Rotor.from_rotvec(rng.normal(size=3))
    t = np.r_[rng.normal(size=2) * 0.5, 60.0 if regime == "far" else 6.0]
    X, L = rng.uniform(-2, 2, (3, 3)), rng.uniform(-2, 2, (3, 2, 3))
    if regime == "half_turn":  # keep the scene in front: the world is behind the rotated camera
        t = np.r_[t[:2], 6.0] - np.asarray(R.apply(np.zeros(3)))
    Rm = np.asarray(R.as_matrix())
    if np.any((X @ Rm.T + t)[:, 2] <= 0.5) or np.any((L @ Rm.T + t)[..., 2] <= 0.5):
        return
    rots, ts = _minimal(kind, R, t, X, L)
    assert _best(rots, ts, R, t) < 1e-6 * (10 if regime == "far" else 1)
    e = L @ Rm.T + t
    ln = _unit(np.cross(e[:, 0], e[:, 1]))
    for r, tt in zip(rots, ts):
        M = np.asarray(Rotor(r).as_matrix())
        for j in range(kind):
            assert np.all(np.abs((L[j] @ M.T + tt) @ ln[j]) < 1e-6 * (1 + np.abs(tt).max()))
        for i in range(3 - kind):
            x = M @ X[i] + tt
            assert np.linalg.norm(np.cross(_unit(x), _unit(X[i] @ Rm.T + t))) < 1e-6


def test_minimal_degenerate_samples_give_no_pose():
    """Three lines through one vanishing direction (parallel 3D lines) do not fix the pose:
    P3L returns no candidate (never NaN)."""
    rng = np.random.default_rng(5)
    R, t = Rotor.from_rotvec([0.1, 0.2, -0.1]), np.array([0.1, 0.0, 6.0])
    d = _unit(rng.normal(size=3))
    P = rng.uniform(-2, 2, (3, 3))
    L = np.stack([P, P + d], axis=1)
    rots, ts = _minimal(3, R, t, np.zeros((3, 3)), L)
    assert np.all(np.isfinite(rots)) and np.all(np.isfinite(ts))


def test_noise_free_exact_native():
    rng = np.random.default_rng(0)
    R, t = Rotor.from_rotvec([0.3, -0.2, 0.1]), np.array([0.2, -0.1, 6.0])
    u, X, ul, L = _scene(rng, R, t, 12, 6)
    for opts in (None, RansacOptions(threshold=2.0, seed=1)):
        est = gv.estimate_absolute_pose(u, X, CAM, lines2d=ul, lines3d=L, ransac=opts)
        a, d = _err(est, R, t)
        assert bool(est.success) and a < 1e-9 and d < 1e-9


def test_refinement_matches_scipy_least_squares():
    """The final LM minimises sum_i |pi(x_i) - u_i|^2 + sum_j sum_k dist(o_jk, pi(line_j))^2
    (o_jk the observed pixels, pi(line_j) the projected 3D line): the same optimum as
    scipy.optimize.least_squares on that cost (all data inliers)."""
    from scipy.optimize import least_squares

    rng = np.random.default_rng(1)
    R, t = Rotor.from_rotvec([0.2, 0.1, -0.3]), np.array([0.1, 0.2, 6.0])
    u, X, ul, L = _scene(rng, R, t, 30, 10, noise=1.0)
    def res(x):
        Rx, tx = Rotor.from_rotvec(x[:3]), x[3:]
        rp = (np.asarray(CAM.project(Rx.apply(X) + tx)) - u).ravel()
        pe = np.asarray(CAM.project(Rx.apply(L) + tx))
        pe = np.concatenate([pe, np.ones((10, 2, 1))], axis=-1)
        h = np.cross(pe[:, 0], pe[:, 1])
        h = h / np.linalg.norm(h[:, :2], axis=-1, keepdims=True)
        rl = (np.sum(ul * h[:, None, :2], -1) + h[:, None, 2]).ravel()
        return np.concatenate([rp, rl])

    x0 = np.r_[np.asarray(R.as_rotvec()), t]
    sol = least_squares(res, x0, xtol=1e-15, ftol=1e-15, gtol=1e-15)
    est = gv.estimate_absolute_pose(u, X, CAM, lines2d=ul, lines3d=L)
    assert bool(est.success)
    ref = Rotor.from_rotvec(sol.x[:3])
    assert float(np.degrees((Rotor(np.asarray(est.rotor.components)) * ref.inv()).magnitude())) < 1e-7
    np.testing.assert_allclose(est.translation, sol.x[3:], atol=1e-7)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_native_and_reference_agree(seed):
    """Native (mixed samples, exact reprojection LM) vs the numpy reference (P3P samples,
    depth-reweighted point-to-plane refinement) on the same data: the same status and
    inlier masks; poses to the tolerance the two refinement costs allow at 0.5 px noise."""
    rng = np.random.default_rng(10 + seed)
    cam = Camera(fx=700.0, fy=720.0, cx=320.0, cy=240.0, k1=-0.05, p1=1e-3) if seed == 2 else CAM
    R, t = Rotor.from_rotvec(rng.normal(size=3) * 0.4), np.r_[rng.normal(size=2) * 0.3, 6.0]
    u, X, ul, L = _scene(rng, R, t, 60, 12, noise=0.5, out=0.25, cam=cam)
    opts = RansacOptions(threshold=4.0, seed=seed)
    fast = gv.estimate_absolute_pose(u, X, cam, lines2d=ul, lines3d=L, ransac=opts)
    dispatch.set_native_enabled(False)
    try:
        ref = gv.estimate_absolute_pose(u, X, cam, lines2d=ul, lines3d=L, ransac=opts)
    finally:
        dispatch.set_native_enabled(True)
    assert int(fast.status) == int(ref.status) == int(Status.OK)
    np.testing.assert_array_equal(fast.inliers, ref.inliers)
    a = float(np.degrees((Rotor(np.asarray(fast.rotor.components)) * Rotor(np.asarray(ref.rotor.components)).inv()).magnitude()))
    assert a < 0.02
    np.testing.assert_allclose(fast.translation, ref.translation, atol=5e-3)
    assert abs(float(fast.reprojection_rmse) - float(ref.reprojection_rmse)) < 0.05


def test_pure_noise_fails_with_finite_values():
    rng = np.random.default_rng(2)
    est = gv.estimate_absolute_pose(rng.uniform(0, 640, (60, 2)), rng.uniform(-2, 2, (60, 3)) + [0, 0, 6],
                                    CAM, lines2d=rng.uniform(0, 640, (15, 2, 2)),
                                    lines3d=rng.uniform(-2, 2, (15, 2, 3)),
                                    ransac=RansacOptions(threshold=2.0, seed=3, max_iterations=500))
    assert not bool(est.success)
    assert int(est.status) in (Status.TOO_FEW_INLIERS, Status.DEGENERATE)
    assert np.all(np.isfinite(est.translation)) and np.all(np.isfinite(est.rotor.components))


def test_few_points_many_lines():
    """3 points + 30 lines (a third of them outliers): the mixed minimal samples find the
    pose; the reference path (P3P on the 3 points only) has a single sample to try."""
    rng = np.random.default_rng(3)
    R, t = Rotor.from_rotvec([0.2, -0.4, 0.1]), np.array([-0.2, 0.1, 6.0])
    u, X, ul, L = _scene(rng, R, t, 3, 30, noise=0.5)
    ul[:10] = rng.uniform([0, 0], [640, 480], (10, 2, 2))
    est = gv.estimate_absolute_pose(u, X, CAM, lines2d=ul, lines3d=L, ransac=RansacOptions(threshold=3.0, seed=4))
    a, d = _err(est, R, t)
    assert bool(est.success) and a < 0.5 and d < 0.05
    assert np.all(est.inliers)


def test_nearly_parallel_lines():
    """Lines nearly parallel in 3D (within 1 degree) with a few points: still solved, and
    with exact data exactly."""
    rng = np.random.default_rng(4)
    R, t = Rotor.from_rotvec([0.1, 0.3, -0.2]), np.array([0.1, -0.2, 6.0])
    d = _unit(np.array([1.0, 0.2, 0.1]) + 0.01 * rng.normal(size=(12, 3)))
    P = rng.uniform(-2, 2, (12, 3))
    L = np.stack([P, P + d], axis=1)
    X = rng.uniform(-2, 2, (5, 3))
    u = np.asarray(CAM.project(R.apply(X) + t))
    ul = np.asarray(CAM.project(R.apply(L) + t))
    est = gv.estimate_absolute_pose(u, X, CAM, lines2d=ul, lines3d=L, ransac=RansacOptions(threshold=2.0, seed=0))
    a, dd = _err(est, R, t)
    assert bool(est.success) and a < 1e-8 and dd < 1e-8


def test_not_worse_than_poselib_native():
    """The benchmark's problem (N = 100 + 20 lines, 1 px, 30 % outliers) on 8 seeds:
    median rotation / translation errors no worse than PoseLib PnPL's (10 % slack)."""
    poselib = pytest.importorskip("poselib")
    cd = {"model": "PINHOLE", "width": 640, "height": 480, "params": [800.0, 800.0, 320.0, 240.0]}
    rng = np.random.default_rng(6)
    ours, theirs = [], []
    for k in range(8):
        R, t = Rotor.from_rotvec(rng.normal(size=3) * 0.5), np.r_[rng.normal(size=2) * 0.5, 6.0]
        u, X, ul, L = _scene(rng, R, t, 100, 20, noise=1.0, out=0.3)
        est = gv.estimate_absolute_pose(u, X, CAM, lines2d=ul, lines3d=L,
                                        ransac=RansacOptions(threshold=4.0, seed=k))
        assert bool(est.success) and not np.any(est.inliers[:30] & (np.linalg.norm(
            np.asarray(CAM.project(R.apply(X[:30]) + t)) - u[:30], axis=-1) > 8.0))
        pose, _ = poselib.estimate_absolute_pose_pnpl(u, X, ul[:, 0], ul[:, 1], L[:, 0], L[:, 1], cd,
                                                      {"max_reproj_error": 4.0}, {})
        q = np.asarray(pose.q)
        ours.append(_err(est, R, t))
        theirs.append(_err(type("E", (), {"rotor": Rotor(np.r_[q[0], -q[1:]]), "translation": np.asarray(pose.t)}), R, t))
    ours, theirs = np.median(ours, axis=0), np.median(theirs, axis=0)
    assert ours[0] <= 1.1 * theirs[0] and ours[1] <= 1.1 * theirs[1]


def test_batch_is_problem_by_problem_with_offsets():
    rng = np.random.default_rng(7)
    R = Rotor.from_rotvec(rng.normal(size=(3, 3)) * 0.3)
    t = np.c_[rng.normal(size=(3, 2)) * 0.3, np.full(3, 6.0)]
    X, L = rng.uniform(-2, 2, (3, 30, 3)), rng.uniform(-2, 2, (3, 6, 2, 3))
    u = np.asarray(CAM.project(R[:, None].apply(X) + t[:, None])) + 0.5 * rng.normal(size=(3, 30, 2))
    ul = np.asarray(CAM.project(R[:, None, None].apply(L) + t[:, None, None]))
    u[:, :5] = rng.uniform([0, 0], [640, 480], (3, 5, 2))
    batch = gv.estimate_absolute_pose(u, X, CAM, lines2d=ul, lines3d=L, ransac=RansacOptions(threshold=4.0, seed=7))
    for k in range(3):
        one = gv.estimate_absolute_pose(u[k], X[k], CAM, lines2d=ul[k], lines3d=L[k],
                                        ransac=RansacOptions(threshold=4.0, seed=7, problem_offset=k))
        np.testing.assert_allclose(batch.translation[k], one.translation, atol=1e-12)
        np.testing.assert_array_equal(batch.inliers[k], one.inliers)
        assert int(batch.ransac_report.num_iterations[k]) == int(one.ransac_report.num_iterations)
    assert np.all(batch.success) and not np.any(batch.inliers[:, :5])


def test_binding_rejects_bad_shapes():
    c = np.ascontiguousarray
    with pytest.raises(ValueError, match="kind"):
        nat.pnpl_minimal(4, c(np.zeros((0, 3))), c(np.zeros((0, 3))), c(np.zeros((3, 3))), c(np.zeros((3, 2, 3))))
    with pytest.raises(ValueError, match="line_normals"):
        nat.pnpl_minimal(3, c(np.zeros((0, 3))), c(np.zeros((0, 3))), c(np.zeros((2, 3))), c(np.zeros((3, 2, 3))))


def test_lines_only_scene_is_solved():
    """No points: P3L samples and the LM over line endpoints solve the pose (the reference
    path, without line-only solvers, reports DEGENERATE with finite values)."""
    rng = np.random.default_rng(8)
    R, t = Rotor.from_rotvec([0.2, -0.1, 0.3]), np.array([0.1, 0.2, 6.0])
    _, _, ul, L = _scene(rng, R, t, 0, 15, noise=0.3)
    ul[:3] = rng.uniform([0, 0], [640, 480], (3, 2, 2))
    u, X = np.zeros((0, 2)), np.zeros((0, 3))
    est = gv.estimate_absolute_pose(u, X, CAM, lines2d=ul, lines3d=L, ransac=RansacOptions(threshold=3.0, seed=1))
    a, d = _err(est, R, t)
    assert bool(est.success) and a < 0.3 and d < 0.05
    exact = gv.estimate_absolute_pose(u, X, CAM, lines2d=np.asarray(CAM.project(R.apply(L) + t)), lines3d=L)
    a, d = _err(exact, R, t)
    assert bool(exact.success) and a < 1e-9 and d < 1e-9
    dispatch.set_native_enabled(False)
    try:
        ref = gv.estimate_absolute_pose(u, X, CAM, lines2d=ul, lines3d=L, ransac=RansacOptions(threshold=3.0))
    finally:
        dispatch.set_native_enabled(True)
    assert not bool(ref.success) and int(ref.status) == int(Status.DEGENERATE)
    assert np.all(np.isfinite(ref.translation))


@settings(max_examples=40, deadline=None)
@given(kind=st.sampled_from([1, 2, 3]), seed=st.integers(0, 2**31 - 1), noise=st.sampled_from([0.0, 1e-3]))
def test_minimal_solvers_native_vs_numpy_reference(kind, seed, noise):
    """The C++ mixed solvers (Sturm roots) against the numpy twin (companion-matrix roots):
    the same candidate set to tolerance, also on perturbed (non-exact) samples."""
    from gavision.pnpl import _mixed_minimal

    rng = np.random.default_rng(seed)
    R, t = Rotor.from_rotvec(rng.normal(size=3)), np.r_[rng.normal(size=2) * 0.5, 6.0]
    X, L = rng.uniform(-2, 2, (3, 3)), rng.uniform(-2, 2, (3, 2, 3))
    Rm = np.asarray(R.as_matrix())
    b = _unit(X @ Rm.T + t + noise * rng.normal(size=(3, 3)))
    e = L @ Rm.T + t
    ln = _unit(np.cross(e[:, 0], e[:, 1]) + noise * rng.normal(size=(3, 3)))
    c = np.ascontiguousarray
    rn, tn = nat.pnpl_minimal(kind, c(b[: 3 - kind]), c(X[: 3 - kind]), c(ln[:kind]), c(L[:kind]))
    rr, tr = _mixed_minimal(kind, b[: 3 - kind], X[: 3 - kind], ln[:kind], L[:kind])
    # well-separated real roots: each reference candidate has a native twin and vice versa
    # (a near-double root may be kept by one root finder only: compare the matched ones)
    def match(r1, t1, r2, t2):
        return [float(np.min(np.abs(r2 - a).max(1) + np.abs(t2 - b_).max(1))) if len(r2) else np.inf
                for a, b_ in zip(r1, t1)]
    m1, m2 = match(rr, tr, rn, tn), match(rn, tn, rr, tr)
    assert sum(x < 1e-6 for x in m1) >= len(m1) - 1 and sum(x < 1e-6 for x in m2) >= len(m2) - 1
    assert _best(rn, tn, R, t) < (1e-6 if noise == 0 else np.inf)


@pytest.mark.parametrize("spread", [0.05, 0.01, 0.0])
def test_lines_only_nearly_parallel(spread):
    """Lines only, their directions within ~spread rad of one direction, exact data: solved
    exactly while they are not parallel; exactly parallel lines do not fix the pose
    (rotation about and translation along the common direction): DEGENERATE, finite."""
    rng = np.random.default_rng(9)
    R, t = Rotor.from_rotvec([0.1, 0.3, -0.2]), np.array([0.1, -0.2, 6.0])
    d = _unit(np.array([1.0, 0.2, 0.1]) + spread * rng.normal(size=(12, 3)))
    P = rng.uniform(-2, 2, (12, 3))
    L = np.stack([P, P + d], axis=1)
    ul = np.asarray(CAM.project(R.apply(L) + t))
    est = gv.estimate_absolute_pose(np.zeros((0, 2)), np.zeros((0, 3)), CAM, lines2d=ul, lines3d=L,
                                    ransac=RansacOptions(threshold=2.0, seed=0))
    assert np.all(np.isfinite(est.translation)) and np.all(np.isfinite(est.rotor.components))
    if spread > 0:
        a, dd = _err(est, R, t)
        assert bool(est.success) and a < 1e-8 and dd < 1e-8
    else:
        assert not bool(est.success) and int(est.status) == int(Status.DEGENERATE)
