"""Parity of the native two-view solvers (cpp/include/gavision/{essential5, fundamental,
homography, triangulate}.h, bound in cpp/bind/two_view.cpp) with the numpy solvers of
gavision.solvers, on noise-free, noisy, near-degenerate and float32 inputs."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from gavision import _native
from gavision.solvers import essential5 as e5
from gavision.solvers import fundamental as fm
from gavision.solvers import homography as hm
from gavision.solvers import triangulate as tr

from conftest import run_reference

nat = _native.get()
pytestmark = pytest.mark.skipif(nat is None or not hasattr(nat, "tv_essential5"),
                                reason="native module not built")


def _scene(seed: int, B: int = 60, N: int = 20, noise: float = 0.0, depth_spread: float = 1.0,
           baseline: float = 1.0):
    rng = np.random.default_rng(seed)
    R = Rotation.from_rotvec(rng.normal(size=(B, 3)) * 0.3).as_matrix()
    t = rng.normal(size=(B, 3))
    t = baseline * t / np.linalg.norm(t, axis=-1, keepdims=True)
    X = rng.uniform(-1, 1, (B, N, 3)) * [1.0, 1.0, depth_spread] + [0.0, 0.0, 5.0]
    X2 = np.einsum("bij,bnj->bni", R, X) + t[:, None]
    x1 = X / X[..., 2:]
    x2 = X2 / X2[..., 2:]
    if noise:
        x1[..., :2] += rng.normal(scale=noise, size=x1[..., :2].shape)
        x2[..., :2] += rng.normal(scale=noise, size=x2[..., :2].shape)
    return R, t / np.maximum(np.linalg.norm(t, axis=-1, keepdims=True), 1e-300), x1, x2


def _c(a):
    return np.ascontiguousarray(a)


def _essential_residual(E, x1, x2):
    """max over the solutions of |x2^T E x1|, |det E| and |2 E E^T E - tr(E E^T) E| (unit E)."""
    epi = np.abs(np.einsum("...ni,...ij,...nj->...n", x2[..., None, :, :], E, x1[..., None, :, :])).max(-1)
    EEt = E @ np.swapaxes(E, -1, -2)
    tr_ = np.trace(EEt, axis1=-2, axis2=-1)[..., None, None]
    trace = np.abs(2 * EEt @ E - tr_ * E).max((-2, -1))
    return np.maximum(np.maximum(epi, np.abs(np.linalg.det(E))), trace)


def _match_sets(A, va, Bm, vb, tol):
    """Every valid matrix of one set has a valid partner (up to sign) in the other."""
    d = np.minimum(np.linalg.norm(A[..., :, None, :, :] - Bm[..., None, :, :, :], axis=(-2, -1)),
                   np.linalg.norm(A[..., :, None, :, :] + Bm[..., None, :, :, :], axis=(-2, -1)))
    d = np.where(va[..., :, None] & vb[..., None, :], d, np.inf)
    ab = np.where(va, d.min(-1), 0.0)
    ba = np.where(vb, d.min(-2), 0.0)
    return max(ab.max(), ba.max()) <= tol


@pytest.mark.parametrize("noise", [0.0, 1e-3])
def test_five_point_matches_reference(noise):
    R, t, x1, x2 = _scene(1, noise=noise)
    a, b = _c(x1[:, :5]), _c(x2[:, :5])
    En, vn = nat.tv_essential5(a, b, False, 1)
    Ep, vp = e5.essential_five_point(a, b)
    assert np.mean(vn.sum(-1) == vp.sum(-1)) >= 0.97  # a root pair at the realness cut may differ
    same = vn.sum(-1) == vp.sum(-1)
    assert _match_sets(En[same], vn[same], Ep[same], vp[same], 1e-6)
    res = _essential_residual(En, a / np.linalg.norm(a, axis=-1, keepdims=True),
                              b / np.linalg.norm(b, axis=-1, keepdims=True))
    assert np.where(vn, res, 0.0).max() < 1e-8


def test_five_point_poses_contain_ground_truth():
    R, t, x1, x2 = _scene(2)
    Rn, tn, vn = nat.tv_essential5(_c(x1[:, :5]), _c(x2[:, :5]), True, 1)
    err = np.linalg.norm(Rn - R[:, None], axis=(-2, -1)) + np.linalg.norm(tn - t[:, None], axis=-1)
    assert np.where(vn, err, np.inf).min(-1).max() < 1e-8
    Rp, tp, vp = e5.relative_pose_five_point(x1[:, :5], x2[:, :5])
    assert np.array_equal(vn.sum(-1), vp.sum(-1))


def test_five_point_near_degenerate():
    # nearly planar points and a tiny baseline: the solutions still satisfy the constraints
    R, t, x1, x2 = _scene(3, depth_spread=1e-3, baseline=1e-2)
    a, b = _c(x1[:, :5]), _c(x2[:, :5])
    En, vn = nat.tv_essential5(a, b, False, 1)
    assert vn.any(-1).mean() > 0.9
    na = a / np.linalg.norm(a, axis=-1, keepdims=True)
    nb = b / np.linalg.norm(b, axis=-1, keepdims=True)
    rn = np.where(vn, _essential_residual(En, na, nb), 0.0).max(-1)
    Ep, vp = e5.essential_five_point(a, b)
    rp = np.where(vp, _essential_residual(Ep, na, nb), 0.0).max(-1)
    # ill-conditioned roots lose digits in both paths; the native ones are no worse
    assert rn.max() <= max(rp.max(), 1e-6)
    assert np.quantile(rn, 0.9) < 1e-5
    # exactly repeated points: no solution, no exception, finite output
    rep = np.repeat(a[:, :1], 5, axis=1)
    En, vn = nat.tv_essential5(_c(rep), _c(rep), False, 1)
    assert not vn.any() and np.isfinite(En).all()


def test_five_point_float32():
    R, t, x1, x2 = _scene(4)
    a, b = x1[:, :5].astype(np.float32), x2[:, :5].astype(np.float32)
    En, vn = nat.tv_essential5(_c(a), _c(b), False, 1)
    Ep, vp = e5.essential_five_point(a.astype(np.float64), b.astype(np.float64))
    same = vn.sum(-1) == vp.sum(-1)
    assert same.mean() >= 0.95
    assert _match_sets(En[same], vn[same], Ep[same], vp[same], 1e-6)


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
@pytest.mark.parametrize("noise", [0.0, 1e-3])
def test_eight_point_and_dlt_match_reference(noise, dtype):
    R, t, x1, x2 = _scene(5, noise=noise)
    p1, p2 = x1[..., :2].astype(dtype), x2[..., :2].astype(dtype)
    q1, q2 = p1.astype(np.float64), p2.astype(np.float64)
    w = np.random.default_rng(0).uniform(0.2, 1.0, p1.shape[:-1]).astype(dtype)
    for kind, ref in ((0, fm.fundamental_eight_point), (1, fm.essential_eight_point)):
        for ww in (None, w):
            M, ok = nat.tv_linear_fit(_c(p1), _c(p2), None if ww is None else _c(ww), kind)
            P = ref(q1, q2, None if ww is None else ww.astype(np.float64))
            s = np.sign(np.sum(M * P, axis=(-2, -1)))
            assert ok.all()
            assert np.abs(M - s[:, None, None] * P).max() < 1e-8
    rng = np.random.default_rng(6)
    H = rng.normal(size=(40, 3, 3)) * 0.1 + np.eye(3)
    s1 = rng.uniform(0, 640, (40, 12, 2))
    q = np.concatenate([s1, np.ones((40, 12, 1))], -1) @ np.swapaxes(H, -1, -2)
    s2 = q[..., :2] / q[..., 2:] + rng.normal(scale=noise * 500, size=s1.shape)
    s1, s2 = s1.astype(dtype), s2.astype(dtype)
    for n in (4, 12):
        Hn, ok = nat.tv_linear_fit(_c(s1[:, :n]), _c(s2[:, :n]), None, 2)
        Hp = hm.homography_dlt(s1[:, :n].astype(np.float64), s2[:, :n].astype(np.float64))
        assert ok.all() and np.abs(Hn - Hp).max() < 1e-6


def test_eight_point_near_degenerate_cost():
    # near-planar scene: F is ill-determined; the native F is as good an algebraic
    # minimiser as the reference's (same Hartley-normalised cost up to rounding)
    R, t, x1, x2 = _scene(7, depth_spread=1e-4)
    p1, p2 = _c(x1[..., :2]), _c(x2[..., :2])
    M, ok = nat.tv_linear_fit(p1, p2, None, 0)
    P = fm.fundamental_eight_point(p1, p2)

    def cost(F):
        return np.abs(np.einsum("bni,bij,bnj->bn", x2, F, x1)).max(-1)

    assert ok.all()
    assert np.all(cost(M) <= 10 * cost(P) + 1e-9)


@pytest.mark.parametrize("noise", [0.0, 1e-3])
def test_seven_point_matches_reference(noise):
    R, t, x1, x2 = _scene(8, noise=noise)
    p1, p2 = _c(x1[:, :7, :2]), _c(x2[:, :7, :2])
    Fn, vn = nat.tv_fundamental7(p1, p2)
    Fp, vp = fm.fundamental_seven_point(p1, p2)
    same = vn.sum(-1) == vp.sum(-1)
    assert same.mean() >= 0.97
    assert _match_sets(Fn[same], vn[same], Fp[same], vp[same], 1e-6)
    # float32 input read as float32
    Fn32, vn32 = nat.tv_fundamental7(p1.astype(np.float32), p2.astype(np.float32))
    Fp32, vp32 = fm.fundamental_seven_point(p1.astype(np.float32).astype(np.float64),
                                            p2.astype(np.float32).astype(np.float64))
    same = vn32.sum(-1) == vp32.sum(-1)
    assert _match_sets(Fn32[same], vn32[same], Fp32[same], vp32[same], 1e-6)


@pytest.mark.parametrize("noise", [0.0, 1e-3])
def test_triangulation_and_decomposition_match_reference(noise):
    R, t, x1, x2 = _scene(9, noise=noise)
    for m, fn in enumerate((tr.optimal, tr.midpoint, tr.linear_eigen)):
        Xn = nat.tv_triangulate(_c(R), _c(t), _c(x1), _c(x2), m)
        Xp = fn(R, t, x1, x2)
        assert np.abs(Xn - Xp).max() < 1e-8 * max(1.0, np.abs(Xp).max())
    E = tr.skew(t) @ R
    Rn, tn, nf, dn = nat.tv_pose_from_essential(_c(E), _c(x1), _c(x2))
    Rp, tp, nfp, dp = tr.pose_from_essential(E, x1, x2)
    assert np.array_equal(nf, nfp)
    assert np.abs(Rn - Rp).max() < 1e-8 and np.abs(tn - tp).max() < 1e-8
    assert np.abs(dn - dp).max() < 1e-6 * np.abs(dp).max()
    # float32 rays
    X32 = nat.tv_triangulate(*(np.ascontiguousarray(a, np.float32) for a in (R, t, x1, x2)), 1)
    assert np.abs(X32 - tr.midpoint(R, t, x1, x2)).max() < 1e-3


def test_bindings_reject_bad_shapes():
    with pytest.raises(ValueError):
        nat.tv_essential5(np.zeros((2, 4, 3)), np.zeros((2, 4, 3)), False, 1)
    with pytest.raises(ValueError):
        nat.tv_linear_fit(np.zeros((1, 5, 2)), np.zeros((1, 5, 2)), None, 0)
    with pytest.raises(TypeError):
        nat.tv_linear_fit(np.zeros((1, 9, 2)), np.zeros((1, 9, 2), np.float32), None, 0)


@pytest.mark.parametrize("loss", [0, 2])
def test_sampson_lm_matches_reference(loss):
    from gavision.two_view import _lm_relpose

    R, t, x1, x2 = _scene(10, N=40, noise=2e-3)
    rng = np.random.default_rng(1)
    w = (rng.uniform(size=x1.shape[:-1]) > 0.1).astype(np.float64)
    # start from a perturbed pose
    R0 = Rotation.from_rotvec(rng.normal(scale=0.02, size=(len(R), 3))).as_matrix() @ R
    t0 = t + rng.normal(scale=0.05, size=t.shape)
    t0 /= np.linalg.norm(t0, axis=-1, keepdims=True)
    name = {0: "l2", 2: "cauchy"}[loss]
    Rn, tn, used = nat.tv_lm_relpose(_c(R0), _c(t0), _c(x1), _c(x2), _c(w), loss, 2e-3, 100)
    Rp, tp, _ = _lm_relpose(R0, t0, x1, x2, w, name, 2e-3, 100)
    assert np.abs(Rn - Rp).max() < 1e-7 and np.abs(tn - tp).max() < 1e-7
    assert (used > 0).all()


def test_homography_lm_matches_reference():
    from gavision.two_view import _lm_homography

    rng = np.random.default_rng(11)
    B, N = 20, 30
    H = rng.normal(size=(B, 3, 3)) * [[0.1, 0.1, 20.0], [0.1, 0.1, 20.0], [1e-4, 1e-4, 0.1]] + np.eye(3)
    s1 = rng.uniform(0, 640, (B, N, 2))
    q = np.concatenate([s1, np.ones((B, N, 1))], -1) @ np.swapaxes(H, -1, -2)
    s2 = q[..., :2] / q[..., 2:] + rng.normal(scale=0.5, size=s1.shape)
    w = np.ones((B, N))
    H0 = hm.homography_dlt(s1, s2)
    Hn = nat.tv_lm_homography(_c(H0), _c(s1), _c(s2), _c(w), 50)
    Hp = _lm_homography(H0, s1, s2, w, 50)
    s = np.sign(np.sum(Hn * Hp, axis=(-2, -1)))
    assert np.abs(Hn - s[:, None, None] * Hp).max() < 1e-7


def _both(fn):
    return fn(), run_reference(fn)


def _outlier_pair(seed, N=120, frac=0.3, planar=False):
    rng = np.random.default_rng(seed)
    K = np.array([[800.0, 0, 320], [0, 800, 240], [0, 0, 1]])
    R = Rotation.from_rotvec([0.05, -0.1, 0.02]).as_matrix()
    t = np.array([1.0, 0.1, 0.05])
    X = rng.uniform(-2, 2, (N, 3)) + [0, 0, 8]
    if planar:
        X[:, 2] = 8 + 0.3 * X[:, 0]
    X2 = X @ R.T + t
    u1 = X @ K.T
    u2 = X2 @ K.T
    u1 = u1[:, :2] / u1[:, 2:] + rng.normal(scale=0.3, size=(N, 2))
    u2 = u2[:, :2] / u2[:, 2:] + rng.normal(scale=0.3, size=(N, 2))
    bad = rng.uniform(size=N) < frac
    u2[bad] = rng.uniform(0, 640, (bad.sum(), 2))
    return K, R, t, u1, u2


def test_entry_points_native_matches_reference():
    import gavision as gv
    from gavision import two_view as tvm

    K, R, t, u1, u2 = _outlier_pair(12)
    opts = gv.RansacOptions(seed=3)
    a, b = _both(lambda: tvm.estimate_relative_pose(u1, u2, K, ransac=opts))
    assert bool(a.success) == bool(b.success)
    assert abs(abs(float(np.sum(np.asarray(a.rotor.components) * np.asarray(b.rotor.components)))) - 1) < 1e-10
    assert np.abs(np.asarray(a.translation) - np.asarray(b.translation)).max() < 1e-6
    assert np.mean(np.asarray(a.inliers) == np.asarray(b.inliers)) > 0.99
    a, b = _both(lambda: tvm.estimate_homography(u1, u2, ransac=opts))
    assert np.array_equal(np.asarray(a.status), np.asarray(b.status))
    a, b = _both(lambda: tvm.estimate_fundamental(u1, u2, ransac=opts))
    assert bool(a.success) == bool(b.success)
    Fa, Fb = np.asarray(a.matrix), np.asarray(b.matrix)
    assert min(np.abs(Fa - Fb).max(), np.abs(Fa + Fb).max()) < 1e-6
    for m in ("optimal", "midpoint", "linear"):
        a, b = _both(lambda: tvm.triangulate_points(u1, u2, gv.Rotor.from_matrix(R), t, K, method=m))
        assert np.abs(np.asarray(a.points3d) - np.asarray(b.points3d)).max() < 1e-8


@pytest.mark.parametrize("inputs", ["pixels", "distorted", "normalised", "bearings", "rays"])
@pytest.mark.parametrize("method", ["optimal", "midpoint", "linear"])
def test_public_triangulate_points_native_matches_reference(inputs, method):
    """triangulate_points as one native call (tv_triangulate_points) against the reference
    on every input kind, a broadcast batch (one pose per problem, shared points), points
    behind a camera and bearings with z <= 0: all four fields; no numpy pass."""
    import sys
    from pathlib import Path

    import gavision as gv
    from gavision import two_view as tvm

    sys.path.insert(0, str(Path(__file__).parent))
    from test_native_pnp import _numpy_passes

    rng = np.random.default_rng(40)
    n = 80
    X = rng.uniform(-2, 2, (n, 3)) + [0, 0, 6]
    X[:5, 2] = -1.0  # behind camera 1
    Rs = gv.Rotor.from_rotvec(rng.normal(scale=0.1, size=(3, 3)))
    ts = rng.normal(size=(3, 3))
    R0 = np.asarray(Rs[0].as_matrix())
    x1, x2 = X, X @ R0.T + ts[0]
    K = np.array([[500.0, 0, 320], [0, 510, 240], [0, 0, 1]])
    cam = gv.Camera(fx=500.0, fy=510.0, cx=320.0, cy=240.0, k1=-0.05, k2=0.01) if inputs == "distorted" else K
    if inputs in ("pixels", "distorted"):
        u1 = np.asarray(gv.camera.as_camera(K).project(x1) if inputs == "pixels" else cam.project(x1))
        u2 = np.asarray(gv.camera.as_camera(K).project(x2) if inputs == "pixels" else cam.project(x2))
        args = (u1, u2, Rs, ts, cam)
    elif inputs == "normalised":
        args = (x1[:, :2] / x1[:, 2:], x2[:, :2] / x2[:, 2:], Rs, ts)
    else:  # (N, 3): bearings (divided by z for "optimal") or rays as given
        b1 = x1 / np.linalg.norm(x1, axis=1, keepdims=True)
        b2 = x2 / np.linalg.norm(x2, axis=1, keepdims=True)
        args = (b1, b2, Rs, ts)
    a, b = _both(lambda: tvm.triangulate_points(*args, method=method))
    assert a.points3d.shape == (3, n, 3) and a.parallax.shape == (3, n)
    for f in ("points3d", "depths", "parallax"):
        x, y = np.asarray(getattr(a, f)), np.asarray(getattr(b, f))
        np.testing.assert_allclose(x, y, rtol=1e-9, atol=1e-9 * (1 + np.abs(y).max()), err_msg=f)
    np.testing.assert_array_equal(np.asarray(a.in_front), np.asarray(b.in_front))
    assert _numpy_passes(lambda: tvm.triangulate_points(*args, method=method), n) == []
    bad = args[0].copy()
    bad[3, 0] = np.nan
    with pytest.raises(gv.NonFiniteError, match="points1"):
        tvm.triangulate_points(bad, *args[1:], method=method)
