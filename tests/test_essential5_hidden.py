"""The native five-point solver (cpp/include/gavision/essential5.h: Nister's hidden-variable
degree-10 polynomial, Sturm-sequence root isolation) against the numpy action-matrix solver
of gavision.solvers.essential5 and against the ground truth, in the hard regimes: sideways
and forward motion, near-planar scenes, small baselines, float32."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from gavision import _native
from gavision.solvers import essential5 as e5

nat = _native.get()
pytestmark = pytest.mark.skipif(nat is None or not hasattr(nat, "tv_essential5"),
                                reason="native module not built")


def _scene(seed: int, motion: str, B: int = 400, baseline: float = 1.0, planar: float = 0.0):
    """B problems of five points, X2 = R X1 + t; returns R, unit t, x1, x2 (B, 5, 3)."""
    rng = np.random.default_rng(seed)
    R = Rotation.from_rotvec(rng.normal(size=(B, 3)) * 0.2).as_matrix()
    if motion == "sideways":
        t = np.c_[np.ones(B), rng.uniform(-0.05, 0.05, (B, 2))]
    elif motion == "forward":
        t = np.c_[rng.uniform(-0.05, 0.05, (B, 2)), np.ones(B)]
    else:
        t = rng.normal(size=(B, 3))
    t = t / np.linalg.norm(t, axis=-1, keepdims=True)
    X = rng.uniform(-1, 1, (B, 5, 3)) * [1.0, 1.0, 1.0] + [0.0, 0.0, 6.0]
    if planar:  # the plane z = 6 + 0.3 x, points off it by planar * uniform(-1, 1)
        X[..., 2] = 6.0 + 0.3 * X[..., 0] + planar * rng.uniform(-1, 1, (B, 5))
    X2 = np.einsum("bij,bnj->bni", R, X) + baseline * t[:, None]
    return R, t, X / X[..., 2:], X2 / X2[..., 2:]


def _gt_found(E, valid, R, t, tol):
    Eg = np.cross(t[:, :, None], R, axis=1)  # [t]x R, column by column
    Eg /= np.linalg.norm(Eg, axis=(-2, -1), keepdims=True)
    d = np.minimum(np.linalg.norm(E - Eg[:, None], axis=(-2, -1)),
                   np.linalg.norm(E + Eg[:, None], axis=(-2, -1)))
    return np.where(valid, d, np.inf).min(-1) < tol


def _residual(E, x1, x2):
    """max over the five points of |x2^T E x1| (unit bearings) and of |det E|."""
    a = x1 / np.linalg.norm(x1, axis=-1, keepdims=True)
    b = x2 / np.linalg.norm(x2, axis=-1, keepdims=True)
    epi = np.abs(np.einsum("bni,bkij,bnj->bkn", b, E, a)).max(-1)
    return np.maximum(epi, np.abs(np.linalg.det(E)))


@pytest.mark.parametrize("motion,baseline,planar,rate", [
    ("generic", 1.0, 0.0, 0.995),
    ("sideways", 1.0, 0.0, 0.995),
    ("forward", 1.0, 0.0, 0.99),
    ("generic", 1.0, 1e-2, 0.95),   # near-planar
    ("generic", 0.05, 0.0, 0.9),    # small baseline (parallax ~ 0.5 degree)
])
def test_hard_regimes_against_truth_and_reference(motion, baseline, planar, rate):
    R, t, x1, x2 = _scene(11, motion, baseline=baseline, planar=planar)
    En, vn = nat.tv_essential5(np.ascontiguousarray(x1), np.ascontiguousarray(x2), False, 1)
    Ep, vp = e5.essential_five_point(x1, x2)
    fn = _gt_found(En, vn, R, t, 1e-5)
    fp = _gt_found(Ep, vp, R, t, 1e-5)
    assert fn.mean() >= rate
    assert fn.mean() >= fp.mean() - 0.05  # no worse than the action-matrix reference, to noise
    # the native solutions satisfy the constraints: all but the ill-conditioned roots of the
    # hard regimes to rounding (the expanded degree-10 polynomial loses digits that the
    # reference's eigen-solve keeps; measured worst 1.3e-3 at the small baseline, 99 % < 1e-7)
    res = np.where(vn, _residual(En, x1, x2), 0.0).max(-1)
    assert np.quantile(res, 0.98) < 1e-6 and res.max() < 1e-2
    # the same solution sets (up to sign) on the problems where both found the same count
    same = vn.sum(-1) == vp.sum(-1)
    assert same.mean() >= 0.8
    d = np.minimum(np.linalg.norm(En[:, :, None] - Ep[:, None], axis=(-2, -1)),
                   np.linalg.norm(En[:, :, None] + Ep[:, None], axis=(-2, -1)))
    d = np.where(vn[:, :, None] & vp[:, None], d, np.inf)
    matched = np.where(vn, d.min(-1) < 1e-5, True).all(-1)
    assert matched[same].mean() >= 0.9


def test_float32_and_poses():
    R, t, x1, x2 = _scene(12, "generic")
    Rn, tn, vn = nat.tv_essential5(np.ascontiguousarray(x1, dtype=np.float32),
                                   np.ascontiguousarray(x2, dtype=np.float32), True, 1)
    err = np.linalg.norm(Rn - R[:, None], axis=(-2, -1)) + np.linalg.norm(tn - t[:, None], axis=-1)
    # float32 inputs carry ~1e-7 of rounding: the true pose is among the solutions to ~1e-4
    assert np.mean(np.where(vn, err, np.inf).min(-1) < 1e-3) >= 0.98


def test_pure_rotation_and_repeated_points_are_finite():
    R, t, x1, x2 = _scene(13, "generic", baseline=0.0)
    En, vn = nat.tv_essential5(np.ascontiguousarray(x1), np.ascontiguousarray(x2), False, 1)
    assert np.isfinite(En).all()
    rep = np.repeat(x1[:, :1], 5, axis=1)
    En, vn = nat.tv_essential5(np.ascontiguousarray(rep), np.ascontiguousarray(rep), False, 1)
    assert not vn.any() and np.isfinite(En).all()


def test_relpose_ransac_half_outliers_recovers_truth():
    # 50 % outliers, 0.5 px noise (benchmarks.suites.two_view.make_pair): with LO on every
    # new raw record (ransac.h lo_each_record) the search reaches the true basin
    import gavision as gv
    from benchmarks.suites import two_view as bt

    prob = bt.make_pair(12, 200, 1309, noise=0.5, outliers=0.5)
    opts = gv.RansacOptions(threshold=1.0, max_iterations=5000, seed=0)
    est = gv.estimate_relative_pose(prob["u1"], prob["u2"], bt.K, ransac=opts)
    err = bt._rot_deg(np.asarray(est.rotor.as_matrix()), prob["R"])
    assert np.asarray(est.success).all()
    assert np.median(err) < 0.3 and np.mean(err < 1.0) >= 0.9
    # the reported inliers are mostly true inliers
    inl = np.asarray(est.inliers)
    assert (inl & prob["inliers"]).sum() >= 0.9 * inl.sum()


@pytest.mark.parametrize("motion", ["generic", "sideways"])
def test_tiny_baseline_polish_converges(motion):
    # baseline 1e-3 of the depth: the roots are ill-conditioned and one Gauss-Newton step on
    # the ten cubics leaves many above 1e-5 of the truth; `polish` is a maximum (a root stops
    # once a step fails to halve its residual), so more steps cost only where they gain.
    # Measured (1000 problems, generic): native 0.36 / 0.75 / 0.90 with 0 / 1 / 3 steps,
    # the numpy action-matrix reference 0.17 / 0.41 / 0.66
    R, t, x1, x2 = _scene(21, motion, B=400, baseline=1e-3)
    a, b = np.ascontiguousarray(x1), np.ascontiguousarray(x2)
    rate = {p: _gt_found(*nat.tv_essential5(a, b, False, p), R, t, 1e-5).mean() for p in (1, 3)}
    ref = {p: _gt_found(*e5.essential_five_point(x1, x2, polish=p), R, t, 1e-5).mean() for p in (1, 3)}
    assert rate[3] >= 0.85 and rate[3] >= rate[1] + 0.05
    assert ref[3] >= ref[1] + 0.05
    assert rate[1] >= ref[1] and rate[3] >= ref[3]  # at least as often as the action matrix


def test_polish_steps_keep_generic_solution_sets():
    # on well-conditioned problems the extra steps are no-ops: polish 3 gives the solutions
    # of polish 1 to rounding (native and reference alike)
    R, t, x1, x2 = _scene(22, "generic", B=200)
    a, b = np.ascontiguousarray(x1), np.ascontiguousarray(x2)
    for solve in (lambda p: nat.tv_essential5(a, b, False, p),
                  lambda p: e5.essential_five_point(x1, x2, polish=p)):
        (E1, v1), (E3, v3) = solve(1), solve(3)
        assert np.array_equal(v1, v3)
        d = np.minimum(np.abs(E1 - E3).max((-2, -1)), np.abs(E1 + E3).max((-2, -1)))
        assert np.quantile(np.where(v1, d, 0.0), 0.99) < 1e-9
