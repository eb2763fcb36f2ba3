"""Two-view core: the forward-transfer homography refinement (``refine_error="forward"``,
native and reference), the pure-rotation test at the data's own residual scale (analytic
ground truth), the native homography / fundamental calls making no numpy pass over the
points, and the plane check of the fundamental-matrix RANSAC."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

import gavision as gv
from gavision import _native
from gavision.errors import NonFiniteError, OptionError
from gavision.two_view import _lm_homography

from conftest import run_reference as _reference

nat = _native.get()
needs_native = pytest.mark.skipif(nat is None or not hasattr(nat, "tv_homography_ransac"),
                                  reason="native module not built")


def _homography_scene(seed: int, n: int = 60, noise: float = 0.5, outliers: float = 0.0):
    rng = np.random.default_rng(seed)
    H = np.array([[1.05, 0.08, 12.0], [-0.04, 0.97, -7.0], [2e-4, -1e-4, 1.0]])
    p1 = rng.uniform(0, 640, (n, 2))
    q = np.column_stack([p1, np.ones(n)]) @ H.T
    p2 = q[:, :2] / q[:, 2:] + rng.normal(0, noise, (n, 2))
    k = int(outliers * n)
    p2[:k] = rng.uniform(0, 640, (k, 2))
    return H, p1, p2


def _forward(h, p1, p2):
    q = np.column_stack([p1, np.ones(len(p1))]) @ h.reshape(3, 3).T
    return (q[:, :2] / q[:, 2:] - p2).ravel()


# ------------------------------------------------------------------ forward transfer LM
@pytest.mark.parametrize("ransac", [None, True])
def test_forward_refinement_reaches_the_forward_optimum(ransac):
    """refine_error="forward" minimises sum |x2 - pi(H x1)|^2 over the inliers: scipy's
    least_squares on the same residuals from the returned H gains nothing, and the
    symmetric refinement's H has a larger forward cost."""
    _, p1, p2 = _homography_scene(1, outliers=0.2 if ransac else 0.0, noise=1.0)
    fw = gv.estimate_homography(p1, p2, ransac=ransac, refine_error="forward")
    sy = gv.estimate_homography(p1, p2, ransac=ransac)
    assert bool(fw.success) and bool(sy.success)
    inl = np.asarray(fw.inliers, bool)
    H = np.asarray(fw.matrix)
    c_fw = np.sum(_forward(H, p1[inl], p2[inl]) ** 2)
    opt = least_squares(_forward, H.ravel(), args=(p1[inl], p2[inl]), method="lm", xtol=1e-15, ftol=1e-15)
    assert np.sum(opt.fun ** 2) >= c_fw * (1 - 1e-9)
    c_sy = np.sum(_forward(np.asarray(sy.matrix), p1[inl], p2[inl]) ** 2)
    assert c_fw <= c_sy * (1 + 1e-12)
    # cost: the RMS forward error over the inliers
    np.testing.assert_allclose(float(fw.cost), np.sqrt(c_fw / inl.sum()), rtol=1e-8)


@needs_native
@pytest.mark.parametrize("refine_error", ["forward", "symmetric"])
@pytest.mark.parametrize("case", ["noisy", "outliers", "exact", "batch"])
def test_homography_native_matches_reference(refine_error, case):
    rng_case = {"noisy": (2, 1.0, 0.0), "outliers": (3, 0.5, 0.4), "exact": (4, 0.0, 0.0), "batch": (5, 0.7, 0.3)}
    seed, noise, out = rng_case[case]
    if case == "batch":
        scenes = [_homography_scene(seed + k, noise=noise, outliers=out) for k in range(4)]
        p1 = np.stack([s[1] for s in scenes])
        p2 = np.stack([s[2] for s in scenes])
    else:
        _, p1, p2 = _homography_scene(seed, noise=noise, outliers=out)
    for ransac in (None, dict(seed=7)):
        a = gv.estimate_homography(p1, p2, ransac=ransac, refine_error=refine_error)
        b = _reference(lambda: gv.estimate_homography(p1, p2, ransac=ransac, refine_error=refine_error))
        np.testing.assert_array_equal(np.asarray(a.status), np.asarray(b.status))
        np.testing.assert_array_equal(np.asarray(a.inliers), np.asarray(b.inliers))
        np.testing.assert_allclose(np.asarray(a.matrix), np.asarray(b.matrix), rtol=1e-7, atol=1e-9)
        np.testing.assert_allclose(np.asarray(a.cost), np.asarray(b.cost), rtol=1e-6, atol=1e-9)
        np.testing.assert_array_equal(np.asarray(a.num_inliers), np.asarray(b.num_inliers))


@needs_native
def test_forward_lm_kernel_matches_reference():
    _, p1, p2 = _homography_scene(6, noise=2.0)
    H0 = np.asarray(gv.estimate_homography(p1, p2, refine=False).matrix)[None]
    H0 = H0 * np.exp(np.random.default_rng(0).normal(0, 0.01, (1, 3, 3)))
    w = np.ones((1, len(p1)))
    a = nat.tv_lm_homography(np.ascontiguousarray(H0), p1[None], p2[None], w, 50, False)
    b = _lm_homography(H0, p1[None], p2[None], w, 50, False)
    a, b = a / a[:, 2:, 2:], b / b[:, 2:, 2:]
    np.testing.assert_allclose(a, b, rtol=1e-8, atol=1e-10)


def test_refine_error_is_checked():
    _, p1, p2 = _homography_scene(7)
    with pytest.raises(OptionError, match="refine_error"):
        gv.estimate_homography(p1, p2, refine_error="backward")
    torch = pytest.importorskip("torch")
    t1 = torch.tensor(p1, requires_grad=True)
    with pytest.raises(OptionError, match="refine_error"):  # checked before the torch hand-over
        gv.estimate_homography(t1, torch.tensor(p2), refine_error="backward")


def test_find_homography_uses_the_forward_refinement():
    """gv.cv.findHomography: the forward optimum of the core (no front-end LM), the mask
    the points within the threshold under the returned H."""
    _, p1, p2 = _homography_scene(8, noise=1.0, outliers=0.25)
    H, mask = gv.cv.findHomography(p1, p2, gv.cv.RANSAC, 3.0)
    est = gv.estimate_homography(p1, p2, ransac=dict(threshold=3.0, confidence=0.995, max_iterations=2000),
                                 refine_error="forward")
    assert abs(H[2, 2] - 1.0) < 1e-12
    inl = mask.ravel().astype(bool)
    err = np.linalg.norm(_forward(H, p1, p2).reshape(-1, 2), axis=1)
    np.testing.assert_array_equal(inl, err <= 3.0)
    np.testing.assert_array_equal(inl, np.asarray(est.inliers))


# ------------------------------------------------------------------ pure rotation
def _proj(P):
    return P[..., :2] / P[..., 2:]


def _rotation_scene(seed, baseline, n=80):
    rng = np.random.default_rng(seed)
    X = rng.uniform(-1, 1, (n, 3)) + [0, 0, 5]
    R = Rotation.from_rotvec([0.05, -0.1, 0.02])
    return X, R, R.apply(X) + baseline


def _angle(est, R):
    Rm = np.asarray(est.rotor.as_matrix())
    return np.degrees(Rotation.from_matrix(Rm @ R.as_matrix().T).magnitude())


@pytest.mark.parametrize("native", [True, False])
def test_exact_data_with_a_generous_threshold_is_not_pure_rotation(native):
    """K = I, threshold 1 (a whole focal length), exact matches with a baseline: the
    rotation alone fits every match within the threshold, but not at the data's own
    scale; the pose is the ground truth."""
    X, R, X2 = _rotation_scene(3, [0.3, 0.05, 0.0])
    fn = lambda: gv.estimate_relative_pose(_proj(X), _proj(X2), np.eye(3), ransac=dict(threshold=1.0))
    est = fn() if native else _reference(fn)
    assert int(est.status) == int(gv.Status.OK), gv.Status(int(est.status))
    assert _angle(est, R) < 1e-6
    t = np.array([0.3, 0.05, 0.0]) / np.linalg.norm([0.3, 0.05, 0.0])
    assert np.degrees(np.arccos(min(1.0, float(np.dot(np.asarray(est.translation), t))))) < 1e-5


@pytest.mark.parametrize("native", [True, False])
@pytest.mark.parametrize("threshold", [1.0, 4.0, 50.0])
def test_noisy_pure_rotation_is_reported(native, threshold):
    """A genuine rotation about the camera centre, 0.5 px noise: PURE_ROTATION at any
    threshold, the rotation the least-squares rotation of the inliers (scipy)."""
    rng = np.random.default_rng(4)
    X, R, X2 = _rotation_scene(4, [0.0, 0.0, 0.0])
    K = np.array([[500.0, 0, 320], [0, 500, 240], [0, 0, 1]])
    u1 = _proj(X @ K.T) + rng.normal(0, 0.5, (len(X), 2))
    u2 = _proj(X2 @ K.T) + rng.normal(0, 0.5, (len(X), 2))
    fn = lambda: gv.estimate_relative_pose(u1, u2, K, ransac=dict(threshold=threshold))
    est = fn() if native else _reference(fn)
    assert int(est.status) == int(gv.Status.PURE_ROTATION)
    assert not bool(est.success)
    np.testing.assert_array_equal(np.asarray(est.translation), 0.0)
    inl = np.asarray(est.inliers, bool)

    def bear(u):
        b = np.column_stack([(u - K[:2, 2]) / 500.0, np.ones(len(u))])
        return b / np.linalg.norm(b, axis=1, keepdims=True)

    Ro, _ = Rotation.align_vectors(bear(u2[inl]), bear(u1[inl]))
    assert _angle(est, Ro) < 0.02
    assert _angle(est, R) < 0.3


def test_exact_pure_rotation_is_reported():
    X, R, X2 = _rotation_scene(5, [0.0, 0.0, 0.0])
    est = gv.estimate_relative_pose(_proj(X), _proj(X2), np.eye(3), ransac=dict(threshold=1.0))
    assert int(est.status) == int(gv.Status.PURE_ROTATION)
    assert _angle(est, R) < 1e-6


def test_find_essential_mat_on_exact_data_with_default_threshold():
    """OpenCV's default 1 px with K = I on exact data: E is the ground truth's (the front
    end no longer retries at tighter thresholds)."""
    X, R, X2 = _rotation_scene(6, [0.2, -0.1, 0.05])
    E, mask = gv.cv.findEssentialMat(_proj(X), _proj(X2), np.eye(3))
    t = np.array([0.2, -0.1, 0.05])
    Eg = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]]) @ R.as_matrix()
    Eg /= np.linalg.norm(Eg)
    assert min(np.abs(E - Eg).max(), np.abs(E + Eg).max()) < 1e-6
    assert mask.all()


# ------------------------------------------------------------------ no numpy pass
@needs_native
@pytest.mark.parametrize("what", ["homography", "homography_forward", "homography_all", "homography_all_forward",
                                  "fundamental", "fundamental_all", "fundamental_all_plane"])
def test_native_public_call_makes_no_numpy_pass_over_the_points(what):
    from test_native_pnp import _numpy_passes

    n = 300
    H, p1, p2 = _homography_scene(9, n=n, noise=0.5, outliers=0.3)
    def general_pair():  # a general (non-planar) scene, 0.3 px
        rng = np.random.default_rng(9)
        X = rng.uniform(-1, 1, (n, 3)) + [0, 0, 5]
        K = np.array([[500.0, 0, 320], [0, 500, 240], [0, 0, 1]])
        X2 = Rotation.from_rotvec([0.0, 0.1, 0.0]).apply(X) + [0.5, 0.0, 0.0]
        return _proj(X @ K.T) + rng.normal(0, 0.3, (n, 2)), _proj(X2 @ K.T) + rng.normal(0, 0.3, (n, 2))

    if what == "fundamental":
        p1, p2 = general_pair()
        fn = lambda: gv.estimate_fundamental(p1, p2, ransac=True)
    elif what.startswith("fundamental_all"):  # ransac=None (two_view_fit.h fundamental_fit)
        if what.endswith("plane"):  # a plane: the plane check and its GRIC decision run
            p1, p2 = _plane_scene(3, n_plane=n - 20, n_off=20, n_out=0)[:2]
        else:
            p1, p2 = general_pair()
        fn = lambda: gv.estimate_fundamental(p1, p2)
    else:
        if "_all" in what:  # ransac=None: every point an inlier (two_view_fit.h)
            H, p1, p2 = _homography_scene(9, n=n, noise=0.5, outliers=0.0)
        fn = lambda: gv.estimate_homography(p1, p2, ransac=None if "_all" in what else True,
                                            refine_error="forward" if what.endswith("forward") else "symmetric")
    assert bool(fn().success) or what == "fundamental_all_plane"  # warm (imports, caches)
    seen = _numpy_passes(fn, n)
    assert seen == [], seen
    # the detector is not blind: the reference path makes such passes
    assert _reference(lambda: _numpy_passes(fn, n))


@needs_native
@pytest.mark.parametrize("fn", [gv.estimate_homography, gv.estimate_fundamental])
def test_native_input_pass_names_the_non_finite_argument(fn):
    _, p1, p2 = _homography_scene(10)
    for name in ("points1", "points2"):
        a, b = p1.copy(), p2.copy()
        (a if name == "points1" else b)[5, 1] = np.nan
        for ransac in (True, None):
            with pytest.raises(NonFiniteError, match=name):
                fn(a, b, ransac=ransac)
            with pytest.raises(NonFiniteError, match=name):
                _reference(lambda: fn(a, b, ransac=ransac))


@needs_native
@pytest.mark.parametrize("layout", ["collinear", "four_exact", "mixed_batch"])
def test_all_point_homography_native_matches_reference_on_degenerate_data(layout):
    """ransac=None on collinear points (DEGENERATE), four exact points, and a batch mixing
    both: same statuses, matrices, costs and counts on the native and reference paths."""
    H, p1, p2 = _homography_scene(12, n=30, noise=0.3, outliers=0.0)
    line1 = np.column_stack([np.linspace(0, 400, 30), 2.0 * np.linspace(0, 400, 30) + 5.0])
    line2 = line1 * 1.1 + 3.0
    if layout == "collinear":
        a, b = line1, line2
    elif layout == "four_exact":
        a, b = p1[:4], np.asarray(gv.estimate_homography(p1, p2).matrix) @ np.column_stack([p1[:4], np.ones(4)]).T
        b = (b[:2] / b[2:]).T
    else:
        a, b = np.stack([p1, line1]), np.stack([p2, line2])
    for refine_error in ("symmetric", "forward"):
        x = gv.estimate_homography(a, b, refine_error=refine_error)
        y = _reference(lambda: gv.estimate_homography(a, b, refine_error=refine_error))
        np.testing.assert_array_equal(np.asarray(x.status), np.asarray(y.status))
        np.testing.assert_array_equal(np.asarray(x.inliers), np.asarray(y.inliers))
        np.testing.assert_array_equal(np.asarray(x.num_inliers), np.asarray(y.num_inliers))
        np.testing.assert_allclose(np.asarray(x.matrix), np.asarray(y.matrix), rtol=1e-7, atol=1e-9)
        np.testing.assert_allclose(np.asarray(x.cost), np.asarray(y.cost), rtol=1e-6, atol=1e-9)
    ok = np.asarray(x.success).reshape(-1)
    if layout == "collinear":
        assert not ok.any() and int(np.asarray(x.status)) == int(gv.Status.DEGENERATE)
    elif layout == "mixed_batch":
        assert ok.tolist() == [True, False]


# ------------------------------------------------------------------ plane check of F
def _plane_scene(seed, n_plane=120, n_off=15, n_out=30, noise=0.5):
    """A calibrated pair looking at a tilted plane (noisy), n_off points off it (depth
    relief) and n_out outliers, pixels; the ground-truth F."""
    rng = np.random.default_rng(seed)
    K = np.array([[600.0, 0, 320], [0, 600, 240], [0, 0, 1]])
    uv = rng.uniform(-2, 2, (n_plane, 2))
    Xp = np.column_stack([uv, 6.0 + 0.3 * uv[:, 0] - 0.2 * uv[:, 1]])
    Xo = np.column_stack([rng.uniform(-2, 2, (n_off, 2)), rng.uniform(3.0, 9.0, n_off)])
    X = np.vstack([Xp, Xo])
    R = Rotation.from_rotvec([0.02, -0.12, 0.03])
    t = np.array([1.0, 0.1, 0.05])
    X2 = R.apply(X) + t
    u1 = _proj(X @ K.T) + rng.normal(0, noise, (len(X), 2))
    u2 = _proj(X2 @ K.T) + rng.normal(0, noise, (len(X), 2))
    out1 = rng.uniform([0, 0], [640, 480], (n_out, 2))
    out2 = rng.uniform([0, 0], [640, 480], (n_out, 2))
    Ki = np.linalg.inv(K)
    tx = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])
    Fg = Ki.T @ tx @ R.as_matrix() @ Ki
    return np.vstack([u1, out1]), np.vstack([u2, out2]), Fg / np.linalg.norm(Fg), n_plane, n_off


def _sampson_px(F, p1, p2):
    q1, q2 = np.column_stack([p1, np.ones(len(p1))]), np.column_stack([p2, np.ones(len(p2))])
    a, b = q1 @ F.T, q2 @ F
    return np.abs(np.sum(q2 * a, 1)) / np.sqrt(a[:, 0] ** 2 + a[:, 1] ** 2 + b[:, 0] ** 2 + b[:, 1] ** 2)


@pytest.mark.parametrize("native", [True, False])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_dominant_plane_recovers_f_by_plane_and_parallax(native, seed):
    """A noisy plane + 15 off-plane points + outliers: the off-plane points are inliers of
    the returned F, whose epipolar geometry is the ground truth's (the off-plane points'
    Sampson errors under F stay at the noise level)."""
    p1, p2, Fg, npl, noff = _plane_scene(seed)
    fn = lambda: gv.estimate_fundamental(p1, p2, ransac=dict(seed=seed))
    est = fn() if native else _reference(fn)
    assert bool(est.success), gv.Status(int(est.status))
    inl = np.asarray(est.inliers, bool)
    # 0.5 px noise, 1 px threshold: ~95 % of the true matches within it
    assert inl[npl:npl + noff].sum() >= noff - 4
    assert inl[:npl].sum() >= 0.85 * npl
    F = np.asarray(est.matrix)
    # the ground truth's off-plane matches fit F
    assert np.median(_sampson_px(F, p1[npl:npl + noff], p2[npl:npl + noff])) < 1.0


@pytest.mark.parametrize("native", [True, False])
def test_pure_plane_is_degenerate(native):
    """Only a plane (and outliers): F is undefined, DEGENERATE instead of an arbitrary F
    with success."""
    p1, p2, _, _, _ = _plane_scene(5, n_off=0)
    fn = lambda: gv.estimate_fundamental(p1, p2, ransac=True)
    est = fn() if native else _reference(fn)
    assert int(est.status) == int(gv.Status.DEGENERATE)
    assert not bool(est.success)
    np.testing.assert_array_equal(np.asarray(est.matrix), 0.0)


def test_plane_check_off_keeps_the_search():
    p1, p2, _, _, _ = _plane_scene(5, n_off=0)
    est = gv.estimate_fundamental(p1, p2, ransac=True, plane_check=False)
    assert int(est.status) == int(gv.Status.OK)  # the arbitrary F of a plane, as before


@needs_native
@pytest.mark.parametrize("case", ["plane", "plane_parallax", "general"])
def test_plane_check_native_matches_reference(case):
    if case == "general":
        rng = np.random.default_rng(11)
        X = rng.uniform(-1, 1, (4, 100, 3)) + [0, 0, 5]
        K = np.array([[500.0, 0, 320], [0, 500, 240], [0, 0, 1]])
        X2 = Rotation.from_rotvec([0.0, 0.1, 0.0]).apply(X.reshape(-1, 3)).reshape(X.shape) + [0.5, 0.0, 0.0]
        p1 = _proj(X @ K.T) + rng.normal(0, 0.5, X.shape[:-1] + (2,))
        p2 = _proj(X2 @ K.T) + rng.normal(0, 0.5, X.shape[:-1] + (2,))
    else:
        scenes = [_plane_scene(s, n_off=0 if case == "plane" else 15) for s in range(3)]
        p1 = np.stack([s[0] for s in scenes])
        p2 = np.stack([s[1] for s in scenes])
    a = gv.estimate_fundamental(p1, p2, ransac=True)
    b = _reference(lambda: gv.estimate_fundamental(p1, p2, ransac=True))
    np.testing.assert_array_equal(np.asarray(a.status), np.asarray(b.status))
    np.testing.assert_array_equal(np.asarray(a.inliers), np.asarray(b.inliers))
    Fa, Fb = np.asarray(a.matrix), np.asarray(b.matrix)
    sgn = np.sign(np.sum(Fa * Fb, axis=(-2, -1)))[:, None, None]
    np.testing.assert_allclose(Fa, Fb * np.where(sgn == 0, 1, sgn), atol=1e-7)
    np.testing.assert_allclose(np.asarray(a.cost), np.asarray(b.cost), rtol=1e-6, atol=1e-9)


# ------------------------------------------------------------------ properties
from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402


@settings(max_examples=12, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), noise=st.sampled_from([0.0, 1e-6, 0.3, 2.0]))
def test_forward_refinement_never_loses_on_the_forward_error(seed, noise):
    """Exact data, near-exact data and 2 px noise: the forward refinement's forward cost
    is at most the symmetric refinement's (both from the same DLT start)."""
    _, p1, p2 = _homography_scene(seed, n=30, noise=noise)
    fw = gv.estimate_homography(p1, p2, refine_error="forward")
    sy = gv.estimate_homography(p1, p2)
    c_fw = np.sum(_forward(np.asarray(fw.matrix), p1, p2) ** 2)
    c_sy = np.sum(_forward(np.asarray(sy.matrix), p1, p2) ** 2)
    assert c_fw <= c_sy * (1 + 1e-9) + 1e-18


@settings(max_examples=8, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), baseline=st.sampled_from([0.0, 0.05, 0.3, 1.0]),
       threshold=st.sampled_from([1e-3, 0.1, 1.0]))
def test_exact_data_pure_rotation_iff_zero_baseline(seed, baseline, threshold):
    """Exact matches, K = I, any threshold up to a focal length: PURE_ROTATION exactly
    when the baseline is zero, and the rotation is the ground truth's either way."""
    rng = np.random.default_rng(seed)
    X = rng.uniform(-1, 1, (60, 3)) + [0, 0, 5]
    R = Rotation.from_rotvec(rng.normal(size=3) * 0.1)
    d = rng.normal(size=3)
    X2 = R.apply(X) + baseline * d / np.linalg.norm(d)
    est = gv.estimate_relative_pose(_proj(X), _proj(X2), np.eye(3), ransac=dict(threshold=threshold, seed=seed))
    want = gv.Status.PURE_ROTATION if baseline == 0 else gv.Status.OK
    assert int(est.status) == int(want), gv.Status(int(est.status))
    assert _angle(est, R) < 1e-5


def test_masked_median_matches_numpy():
    from gavision.two_view import _masked_median

    rng = np.random.default_rng(0)
    r = rng.random((40, 31))
    m = rng.random((40, 31)) < 0.6
    m[3], m[4] = False, False
    m[4, 7] = True
    want = np.array([np.median(r[i][m[i]]) if m[i].any() else np.inf for i in range(40)])
    np.testing.assert_array_equal(_masked_median(r, m), want)
