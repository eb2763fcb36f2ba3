"""Generalized relative pose (a camera rig at two positions).

Oracles: analytic ground truth on noise-free rigs, PoseLib's
estimate_generalized_relative_pose on the same data (1 px noise, 0 / 25 / 50 % outliers),
pycolmap's estimate_generalized_relative_pose for the front end, finite differences for
the Sampson Jacobian.
"""

from __future__ import annotations

import numpy as np
import pytest

import gavision as gv
from gavision import generalized_relative as GR
from gavision.errors import DTypeError, OptionError, ShapeError
from gavision.kernels.rotvec import rotvec_to_matrix
from gavision.status import Status

W, H = 640, 480
F = 500.0


def _K(f=F):
    return np.array([[f, 0, W / 2], [0, f, H / 2], [0, 0, 1]])


def _rig(rng, num=3, spread=0.5, cocentred=False, focals=None):
    """num cameras looking roughly forward / sideways, centres spread in the rig frame."""
    pairs = []
    for j in range(num):
        Rj = rotvec_to_matrix(np.array([0.0, 0.5 * j, 0.0]) + rng.normal(0, 0.05, 3))
        c = np.zeros(3) if cocentred else rng.normal(0, spread, 3)
        T = np.eye(4)
        T[:3, :3] = Rj
        T[:3, 3] = -Rj @ c
        pairs.append((_K(F if focals is None else focals[j]), T))
    return gv.Rig.from_pairs(pairs)


def _motion(rng, angle=0.2, trans=0.6):
    return rotvec_to_matrix(rng.normal(0, angle / np.sqrt(3), 3)), rng.normal(0, trans / np.sqrt(3), 3)


def _project(rig, cam, x_rig):
    Rc, tc = rig._matrices()
    xc = np.einsum("nij,nj->ni", Rc[cam], x_rig) + tc[cam]
    K = np.stack([rig.cameras[c].K for c in cam])
    u = np.einsum("nij,nj->ni", K, xc / xc[:, 2:])[:, :2]
    vis = (xc[:, 2] > 0.3) & (u[:, 0] >= 0) & (u[:, 0] < W) & (u[:, 1] >= 0) & (u[:, 1] < H)
    return u, vis


def _scene(rng, rig, R, t, n=200, noise=0.0, outliers=0.0, cross=True):
    """n matches: a point in front of camera i at position 1, seen by camera j at 2."""
    C = rig.num_cameras
    Rc, tc = rig._matrices()
    i1, i2, p1, p2 = [], [], [], []
    count = 0
    while count < n:
        m = 4 * n
        i = rng.integers(0, C, m)
        xc = np.c_[rng.uniform(-0.6, 0.6, (m, 2)), np.ones(m)] * rng.uniform(3, 12, (m, 1))
        X1 = np.einsum("nji,nj->ni", Rc[i], xc - tc[i])
        X2 = X1 @ R.T + t
        j = rng.integers(0, C, m) if cross else i
        u1, v1 = _project(rig, i, X1)
        u2, v2 = _project(rig, j, X2)
        keep = v1 & v2
        i1.append(i[keep])
        i2.append(j[keep])
        p1.append(u1[keep])
        p2.append(u2[keep])
        count += int(keep.sum())
    i1, i2, p1, p2 = (np.concatenate(a)[:n] for a in (i1, i2, p1, p2))
    p1 = p1 + rng.normal(0, noise, p1.shape)
    p2 = p2 + rng.normal(0, noise, p2.shape)
    k = int(round(outliers * n))
    if k:
        p2[:k] = rng.uniform([0, 0], [W, H], (k, 2))
    return p1, i1, p2, i2


def _angle(Ra, Rb):
    # |Ra - Rb|_F = 2 sqrt(2) sin(theta / 2): well conditioned at 0, where arccos of the trace
    # has a floor of sqrt(2 eps) ~ 2e-8 rad (one ulp of the trace)
    d = np.linalg.norm(np.asarray(Ra) - np.asarray(Rb)) / (2.0 * np.sqrt(2.0))
    return float(2.0 * np.arcsin(min(1.0, d)))


def _err(est_R, est_t, R, t):
    return _angle(est_R, R), float(np.linalg.norm(est_t - t))


def _R(est):
    return np.asarray(est.rotor.as_matrix())


# ------------------------------------------------------------------------------ exact
@pytest.mark.parametrize("C,cross,seed", [(2, True, 0), (3, True, 1), (4, False, 2), (4, True, 3)])
def test_exact_noise_free(C, cross, seed):
    rng = np.random.default_rng(seed)
    rig = _rig(rng, C)
    R, t = _motion(rng)
    p1, i1, p2, i2 = _scene(rng, rig, R, t, n=120, cross=cross)
    est = gv.estimate_generalized_relative_pose(p1, i1, p2, i2, rig, ransac={"seed": 1})
    assert bool(est.success) and int(est.status) == Status.OK
    assert int(est.num_inliers) == 120
    er, et = _err(_R(est), np.asarray(est.translation), R, t)
    assert er < 1e-9 and et < 1e-9
    assert float(est.cost) < 1e-6
    pose = est.rig2_from_rig1
    assert np.allclose(np.asarray(pose.translation), t, atol=1e-9)
    assert est.ransac_report is not None and est.covariance.shape == (6, 6)


def test_two_rigs_and_pairwise_adapter():
    """rig2 different from rig (rig2 = a re-ordered copy) and the PoseLib-style matches."""
    rng = np.random.default_rng(5)
    rig = _rig(rng, 3)
    R, t = _motion(rng)
    p1, i1, p2, i2 = _scene(rng, rig, R, t, n=90)
    perm = np.array([2, 0, 1])  # rig2 camera k = rig camera perm[k]
    rig2 = gv.Rig.from_pairs([(rig.cameras[k], gv.Pose(rig.cam_from_rig.rotor[k], rig.cam_from_rig.translation[k]))
                              for k in perm])
    inv = np.argsort(perm)
    matches = [(a, b, p1[(i1 == a) & (i2 == b)], p2[(i1 == a) & (i2 == b)]) for a in range(3) for b in range(3)]
    q1, j1, q2, j2 = gv.pairwise_matches_to_arrays(matches)
    est = gv.estimate_generalized_relative_pose(q1, j1, q2, inv[j2], rig, rig2)
    assert bool(est.success)
    er, et = _err(_R(est), np.asarray(est.translation), R, t)
    assert er < 1e-9 and et < 1e-9


def test_sampson_jacobian_finite_differences():
    rng = np.random.default_rng(7)
    rig = _rig(rng, 3)
    R, t = _motion(rng)
    p1, i1, p2, i2 = _scene(rng, rig, R, t, n=50, noise=1.0)
    u1, c1, A1, f1 = GR._rays(rig, i1, p1)
    u2, c2, A2, f2 = GR._rays(rig, i2, p2)
    v1, v2 = (u1, c1, A1, 0.5 * (f1 + f2)), (u2, c2, A2)
    R0, t0 = rotvec_to_matrix(np.array([0.05, -0.02, 0.1])) @ R, t + 0.03
    _, J = GR._sampson(R0, t0, v1, v2, jac=True)
    h = 1e-6
    cols = []
    for k in range(6):
        d = np.zeros(6)
        d[k] = h
        fp = GR._sampson(rotvec_to_matrix(d[:3]) @ R0, t0 + d[3:], v1, v2)
        fm = GR._sampson(rotvec_to_matrix(-d[:3]) @ R0, t0 - d[3:], v1, v2)
        cols.append((fp - fm) / (2 * h))
    Jn = np.stack(cols, -1)
    assert np.abs(J - Jn).max() <= 1e-6 * np.abs(Jn).max()


# ------------------------------------------------------------------------------ PoseLib
def _poselib_inputs(rig, p1, i1, p2, i2):
    poselib = pytest.importorskip("poselib")
    from scipy.spatial.transform import Rotation

    Rc, tc = rig._matrices()
    exts, cams = [], []
    for k in range(rig.num_cameras):
        cp = poselib.CameraPose()
        cp.q = Rotation.from_matrix(Rc[k]).as_quat(scalar_first=True)
        cp.t = tc[k]
        exts.append(cp)
        K = rig.cameras[k].K
        cams.append({"model": "PINHOLE", "width": W, "height": H, "params": [K[0, 0], K[1, 1], K[0, 2], K[1, 2]]})
    matches = []
    for a in range(rig.num_cameras):
        for b in range(rig.num_cameras):
            sel = (i1 == a) & (i2 == b)
            if sel.any():
                m = poselib.PairwiseMatches()
                m.cam_id1, m.cam_id2, m.x1, m.x2 = a, b, p1[sel], p2[sel]
                matches.append(m)
    return poselib, matches, exts, cams


@pytest.mark.parametrize("outliers,bound", [(0.0, 1.15), (0.25, 1.15), (0.5, 1.15)])
def test_accuracy_vs_poselib(outliers, bound):
    """Median rotation / translation errors over seeded problems <= bound x PoseLib's.

    The target is 1 x. This set of 8 measures 0.85 / 0.95 (0 %), 0.96 / 0.99 (25 %) and
    0.84 / 1.01 (50 %) x PoseLib's (rotation / translation); 32 problems: 0.95 / 0.97,
    0.91 / 0.99, 1.01 / 0.83. The bound leaves room for other CPUs' rounding."""
    from scipy.spatial.transform import Rotation

    errs, perrs = [], []
    for seed in range(8):
        rng = np.random.default_rng(100 + seed)
        rig = _rig(rng, 3)
        R, t = _motion(rng)
        p1, i1, p2, i2 = _scene(rng, rig, R, t, n=150, noise=1.0, outliers=outliers)
        est = gv.estimate_generalized_relative_pose(p1, i1, p2, i2, rig, ransac={"threshold": 2.0, "seed": seed})
        assert bool(est.success)
        errs.append(_err(_R(est), np.asarray(est.translation), R, t))
        poselib, matches, exts, cams = _poselib_inputs(rig, p1, i1, p2, i2)
        pose, _ = poselib.estimate_generalized_relative_pose(matches, exts, cams, exts, cams,
                                                             {"max_epipolar_error": 2.0, "seed": seed}, {})
        perrs.append(_err(Rotation.from_quat(pose.q, scalar_first=True).as_matrix(), np.asarray(pose.t), R, t))
    e, pe = np.median(np.asarray(errs), 0), np.median(np.asarray(perrs), 0)
    assert e[0] <= bound * pe[0] + 1e-6, (e, pe)
    assert e[1] <= bound * pe[1] + 1e-6, (e, pe)


def test_colmap_front_end_vs_pycolmap():
    pycolmap = pytest.importorskip("pycolmap")
    rng = np.random.default_rng(11)
    rig = _rig(rng, 3)
    R, t = _motion(rng)
    p1, i1, p2, i2 = _scene(rng, rig, R, t, n=100, noise=0.5)
    Rc, tc = rig._matrices()
    exts = [pycolmap.Rigid3d(pycolmap.Rotation3d(Rc[k]), tc[k]) for k in range(3)]
    cams = [pycolmap.Camera(model="PINHOLE", width=W, height=H, params=[F, F, W / 2, H / 2])] * 3
    opts = pycolmap.RANSACOptions()  # max_error 4 px (pycolmap's default argument has 0)
    ours = gv.colmap.estimate_generalized_relative_pose(p1, p2, list(i1), list(i2), exts, cams, opts)
    ref = pycolmap.estimate_generalized_relative_pose(p1, p2, list(i1), list(i2), exts, cams, opts)
    assert gv.colmap.estimate_generalized_relative_pose(p1, p2, list(i1), list(i2), exts, cams) is not None
    assert set(ours) == set(ref) == {"rig2_from_rig1", "num_inliers", "inlier_mask"}
    a, b = ours["rig2_from_rig1"], ref["rig2_from_rig1"]
    assert np.linalg.norm(np.asarray(a.translation) - np.asarray(b.translation)) < 0.05
    assert np.linalg.norm(np.asarray(a.translation) - t) < 0.05
    assert ours["inlier_mask"].shape == (100,) and ours["num_inliers"] >= 95


# ------------------------------------------------------------------------------ failure
def test_pure_noise_fails():
    rng = np.random.default_rng(3)
    rig = _rig(rng, 3)
    n = 150
    p1, p2 = rng.uniform([0, 0], [W, H], (n, 2)), rng.uniform([0, 0], [W, H], (n, 2))
    i1, i2 = rng.integers(0, 3, n), rng.integers(0, 3, n)
    est = gv.estimate_generalized_relative_pose(p1, i1, p2, i2, rig, ransac={"seed": 0, "max_iterations": 2000})
    assert not bool(est.success)
    assert int(est.status) in (Status.TOO_FEW_INLIERS, Status.DEGENERATE)
    assert np.all(np.isfinite(est.translation)) and np.all(np.isfinite(est.rotor.components))
    assert np.all(est.covariance == 0)


def test_cocentred_rig_scale_unobservable():
    """All cameras at one centre (a central camera): DEGENERATE, cross-camera matches or not."""
    rng = np.random.default_rng(4)
    rig = _rig(rng, 3, cocentred=True)
    R, t = _motion(rng)
    p1, i1, p2, i2 = _scene(rng, rig, R, t, n=120, noise=0.5)
    est = gv.estimate_generalized_relative_pose(p1, i1, p2, i2, rig, ransac={"seed": 0})
    assert not bool(est.success) and int(est.status) == Status.DEGENERATE
    assert np.all(est.translation == 0) and np.all(est.covariance == 0)


def test_pure_translation_same_camera_scale_unobservable():
    """Same-camera matches only and no rotation: the scale is free (exact data)."""
    rng = np.random.default_rng(6)
    rig = _rig(rng, 3)
    t = np.array([0.3, 0.1, 0.5])
    p1, i1, p2, i2 = _scene(rng, rig, np.eye(3), t, n=120, cross=False)
    est = gv.estimate_generalized_relative_pose(p1, i1, p2, i2, rig, ransac={"seed": 0})
    assert not bool(est.success) and int(est.status) == Status.DEGENERATE


def test_single_camera_pair_degenerate_and_too_few():
    rng = np.random.default_rng(8)
    rig = _rig(rng, 2)
    R, t = _motion(rng)
    p1, i1, p2, i2 = _scene(rng, rig, R, t, n=60)
    sel = (i1 == 0) & (i2 == 1)
    est = gv.estimate_generalized_relative_pose(p1[sel], i1[sel], p2[sel], i2[sel], rig)
    assert not bool(est.success) and int(est.status) == Status.DEGENERATE
    est = gv.estimate_generalized_relative_pose(p1[:5], i1[:5], p2[:5], i2[:5], rig)
    assert not bool(est.success) and int(est.status) == Status.INSUFFICIENT_WEIGHT
    assert est.inliers.shape == (5,)


def test_malformed_input_raises():
    rng = np.random.default_rng(9)
    rig = _rig(rng, 2)
    p = rng.uniform(0, 400, (10, 2))
    c = np.zeros(10, np.int64)
    f = gv.estimate_generalized_relative_pose
    with pytest.raises(ShapeError, match="points2d_1"):
        f(p[:, :1], c, p, c, rig)
    with pytest.raises(ShapeError, match="points2d_2"):
        f(p, c, p[:9], c, rig)
    with pytest.raises(ShapeError, match="camera_index_2"):
        f(p, c, p, c[:9], rig)
    with pytest.raises(ShapeError, match="camera_index_1"):
        f(p, c + 2, p, c, rig)
    with pytest.raises(DTypeError, match="camera_index_1"):
        f(p, c.astype(float), p, c, rig)
    with pytest.raises(DTypeError, match="points2d_1"):
        f(p.astype(str), c, p, c, rig)
    bad = p.copy()
    bad[3, 0] = np.nan
    with pytest.raises(ShapeError, match="points2d_2"):
        f(p, c, bad, c, rig)
    with pytest.raises(OptionError):
        f(p, c, p, c, rig, ransac={"treshold": 1.0})
    with pytest.raises(OptionError):
        f(p, c, p, c, rig, loss="nope")
    T = np.eye(4)
    T[0, 0] = 2.0
    with pytest.raises(ShapeError, match="rigid"):
        f(p, c, p, c, [(_K(), T)])
    with pytest.raises(ShapeError, match="matches"):
        gv.pairwise_matches_to_arrays([(0, 1, p, p[:3])])
    with pytest.raises(DTypeError, match="cam_index1"):
        gv.pairwise_matches_to_arrays([(0.5, 1, p, p)])


def test_seeded_reproducible_and_different_focals():
    rng = np.random.default_rng(12)
    rig = _rig(rng, 3, focals=[450.0, 520.0, 600.0])
    R, t = _motion(rng)
    p1, i1, p2, i2 = _scene(rng, rig, R, t, n=120, noise=1.0, outliers=0.3)
    a = gv.estimate_generalized_relative_pose(p1, i1, p2, i2, rig, ransac={"seed": 3, "threshold": 2.0})
    b = gv.estimate_generalized_relative_pose(p1, i1, p2, i2, rig, ransac={"seed": 3, "threshold": 2.0})
    assert bool(a.success)
    assert np.array_equal(a.inliers, b.inliers) and np.array_equal(a.translation, b.translation)
    assert int(a.num_iterations) == int(b.num_iterations)
    er, et = _err(_R(a), np.asarray(a.translation), R, t)
    assert er < 0.01 and et < 0.1
    # the outliers (first 30 %) are mostly rejected
    assert a.inliers[:36].mean() < 0.2 and a.inliers[36:].mean() > 0.9


def test_covariance_matches_monte_carlo_scale():
    """The predicted translation standard deviations are of the size of the spread of
    the estimates over noise draws (within a factor 2; the 10 % check is issue 25's
    Monte Carlo test for the absolute pose)."""
    rng = np.random.default_rng(13)
    rig = _rig(rng, 3)
    R, t = _motion(rng)
    base = _scene(np.random.default_rng(14), rig, R, t, n=150)
    ts, covs = [], []
    for k in range(25):
        r = np.random.default_rng(200 + k)
        p1 = base[0] + r.normal(0, 1.0, base[0].shape)
        p2 = base[2] + r.normal(0, 1.0, base[2].shape)
        est = gv.estimate_generalized_relative_pose(p1, base[1], p2, base[3], rig, ransac={"seed": 0, "threshold": 4.0})
        assert bool(est.success)
        ts.append(np.asarray(est.translation))
        covs.append(np.asarray(est.covariance))
    emp = np.std(np.asarray(ts), 0)
    pred = np.sqrt(np.diagonal(np.mean(covs, 0))[3:])
    assert np.all(emp < 2.0 * pred) and np.all(emp > 0.5 * pred), (emp, pred)


def test_pair_sampler_structure_and_seed():
    """Five distinct matches of one pair (with >= 5 matches), the sixth from another pair;
    the same seed gives the same samples, another seed other ones."""
    rng = np.random.default_rng(15)
    pair = rng.integers(0, 5, 80)
    pair[pair == 4] = 3  # pair 4 empty
    pair[:3] = 9  # a pair with three matches: never the five-match pair
    s = GR._PairSampler(pair, seed=2)
    idx = s.draw(np.zeros(1, np.int64), np.arange(500)[None])[0]
    assert idx.shape == (500, 6)
    five = pair[idx[:, :5]]
    assert np.all(five == five[:, :1])
    assert np.all(five[:, 0] != 9)
    assert np.all(pair[idx[:, 5]] != five[:, 0])
    assert all(len(set(row[:5])) == 5 for row in idx.tolist())
    assert np.array_equal(idx, GR._PairSampler(pair, seed=2).draw(np.zeros(1, np.int64), np.arange(500)[None])[0])
    assert not np.array_equal(idx, GR._PairSampler(pair, seed=3).draw(np.zeros(1, np.int64), np.arange(500)[None])[0])
