"""Issue 12: every case of the reliability report, as a test.

Each test states the contract it pins: a typed error naming the argument for structural
misuse, or success=False with a status code and finite numbers for data-dependent failure,
never NaN or a wrong answer dressed as success.
"""

from __future__ import annotations

import dataclasses
import warnings

import numpy as np
import pytest

import gavision as gv
from data_synth import make_3d3d, make_absolute_pose
from gavision import Status
from gavision.errors import DTypeError, NonFiniteError, OptionError, ShapeError
from gavision.losses import robust_cost
from gavision.metrics import rotation_error
from gavision.robust import RansacOptions, ransac
from gavision.camera import Camera
from gavision.solvers.p3p import p3p

try:  # torch is an extra: torch-only tests skip one by one, the numpy ones still run
    import torch
except ImportError:
    torch = None
needs_torch = pytest.mark.skipif(torch is None, reason="torch not installed")
LIBS = ["numpy", pytest.param("torch", marks=needs_torch)]


def _cloud(n=20, seed=0):
    return np.random.default_rng(seed).normal(size=(n, 3))


def _pnp(n=30, seed=1, **kw):
    p = make_absolute_pose(1, n, seed=seed, **kw)
    return p.points2d[0], p.points3d[0], p.camera, p


# ------------------------------------------------------------------ confident wrong answers
def test_pnp_local_minimum_is_not_reported_as_success():
    # 25 % of the points behind the camera: the angular score once picked a 165 px basin
    u, X, cam, p = _pnp(12, seed=11, behind_camera_ratio=0.25)
    est = gv.estimate_absolute_pose(u, X, cam)
    if bool(est.success):
        assert float(est.reprojection_rmse) < 1e-6
        assert float(rotation_error(est.rotor, p.as_rotor()[0])) < 1e-6
        np.testing.assert_allclose(est.translation, p.translation[0], atol=1e-6)
    else:
        assert int(est.status) != int(Status.OK)


@pytest.mark.parametrize("case", ["identical", "two_points", "collinear"])
def test_refine_absolute_pose_on_degenerate_points(case):
    u, X, cam, p = _pnp(12, seed=2)
    if case == "identical":
        u, X = np.repeat(u[:1], 12, 0), np.repeat(X[:1], 12, 0)
    elif case == "two_points":
        u, X = np.tile(u[:2], (6, 1)), np.tile(X[:2], (6, 1))
    else:
        c = p.points_in_cam[0]
        d = c[1] - c[0]
        xc = c[0] + np.linspace(0, 1, 12)[:, None] * d
        R = p.as_rotor()[0]
        X = R.inv().apply(xc - p.translation[0])
        u = cam.project(xc)
    init = (p.as_rotor()[0], p.translation[0] + 0.01)
    est = gv.refine_absolute_pose(u, X, cam, init)
    assert not bool(est.success)
    assert int(est.status) == int(Status.DEGENERATE)
    assert np.all(np.isfinite(est.translation)) and np.isfinite(float(est.reprojection_rmse))


def test_refine_degenerate_does_not_spoil_batch_mates():
    u, X, cam, p = _pnp(12, seed=3)
    ub = np.stack([u, np.repeat(u[:1], 12, 0)])
    Xb = np.stack([X, np.repeat(X[:1], 12, 0)])
    init = (p.as_rotor()[0], p.translation[0])
    est = gv.refine_absolute_pose(ub, Xb, cam, init)
    assert est.success.tolist() == [True, False]
    assert int(est.status[1]) == int(Status.DEGENERATE)
    one = gv.refine_absolute_pose(u, X, cam, init)
    np.testing.assert_allclose(est.translation[0], one.translation, atol=1e-12)


def test_p3p_ambiguity_under_ransac_repeated_triplet():
    q = make_absolute_pose(1, 3, seed=3)
    u, X = np.tile(q.points2d[0], (14, 1)), np.tile(q.points3d[0], (14, 1))
    est = gv.estimate_absolute_pose(u, X, q.camera, ransac=RansacOptions())
    assert not bool(est.success)
    assert int(est.status) == int(Status.DEGENERATE)
    # and without RANSAC (N >= 4 path)
    est = gv.estimate_absolute_pose(u, X, q.camera)
    assert not bool(est.success) and int(est.status) == int(Status.DEGENERATE)


@pytest.mark.parametrize("fn", ["rotation", "rigid", "similarity"])
def test_reflection_is_flagged(fn):
    src = _cloud()
    dst = src * np.array([1.0, 1.0, -1.0])
    if fn == "rotation":
        est = gv.estimate_rotation(src, dst)
    else:
        est = gv.estimate_rigid(src, dst + 3.0, scale=fn == "similarity")
    assert not bool(est.success)
    assert int(est.status) == int(Status.REFLECTION)
    # the best proper rotation is still returned (finite, unit)
    assert abs(float(np.linalg.norm(est.rotor.components)) - 1.0) < 1e-12
    assert float(est.rmse) > 0.5


def test_reflection_check_has_no_false_positives():
    for seed in range(40):
        r = np.random.default_rng(seed)
        src = r.normal(size=(int(r.integers(3, 30)), 3))
        if seed % 3 == 0:
            src[:, 2] = 0.0  # planar: a reflection through the plane fits equally well
        q = r.normal(size=4)
        R = gv.Rotor.from_quat(q / np.linalg.norm(q))
        dst = R.apply(src) + r.normal(size=src.shape) * [0.0, 1e-3, 0.1][seed % 3]
        for est in (gv.estimate_rotation(src, dst), gv.estimate_rigid(src, dst + 2.0)):
            assert int(est.status) != int(Status.REFLECTION), seed


def test_reflection_batch_isolated():
    src = _cloud()
    good = gv.Rotor.from_quat([0.0, 0.0, np.sin(0.3), np.cos(0.3)]).apply(src)
    bad = src * np.array([1.0, -1.0, 1.0])
    est = gv.estimate_rigid(np.stack([src, src]), np.stack([good, bad]))
    assert est.success.tolist() == [True, False]
    assert est.status.tolist() == [int(Status.OK), int(Status.REFLECTION)]


# ------------------------------------------------------------------------------- options
def _pose_args():
    u, X, cam, p = _pnp(30, seed=1)
    return u, X, cam


@pytest.mark.parametrize("kw, name", [
    (dict(method="bad"), "method"), (dict(loss="bad"), "loss"),
    (dict(max_iterations=0), "max_iterations"), (dict(loss_scale=-1), "loss_scale"),
])
def test_estimate_absolute_pose_ransac_validates_options(kw, name):
    u, X, cam = _pose_args()
    with pytest.raises(OptionError, match=name):
        gv.estimate_absolute_pose(u, X, cam, ransac=RansacOptions(), **kw)


BAD_COMMON = [
    (dict(max_iterations=2.5), "max_iterations"), (dict(max_iterations=True), "max_iterations"),
    (dict(max_iterations="a"), "max_iterations"), (dict(max_iterations=0), "max_iterations"),
    (dict(loss_scale="1"), "loss_scale"), (dict(loss_scale=float("nan")), "loss_scale"),
    (dict(loss_scale=float("inf")), "loss_scale"), (dict(loss_scale=0.0), "loss_scale"),
    (dict(loss=None), "loss"),
]


@pytest.mark.parametrize("kw, name", BAD_COMMON + [
    (dict(refine="no"), "refine"), (dict(refine=2), "refine"), (dict(method=3), "method")])
def test_estimate_absolute_pose_options(kw, name):
    u, X, cam = _pose_args()
    with pytest.raises(OptionError, match=name):
        gv.estimate_absolute_pose(u, X, cam, **kw)


@pytest.mark.parametrize("kw, name", BAD_COMMON + [
    (dict(tolerance=-1), "tolerance"), (dict(tolerance=float("nan")), "tolerance"),
    (dict(tolerance="1e-8"), "tolerance")])
def test_refine_absolute_pose_options(kw, name):
    u, X, cam = _pose_args()
    with pytest.raises(OptionError, match=name):
        gv.refine_absolute_pose(u, X, cam, (gv.Rotor.identity(), np.zeros(3)), **kw)


@pytest.mark.parametrize("kw, name", BAD_COMMON + [
    (dict(tolerance=-1), "tolerance"), (dict(tolerance=float("nan")), "tolerance"),
    (dict(scale=1), "scale")])
def test_refine_rigid_options(kw, name):
    src = _cloud()
    with pytest.raises(OptionError, match=name):
        gv.refine_rigid(src, src, **kw)


@pytest.mark.parametrize("kw, name", [
    (dict(seed=2**70), "seed"), (dict(seed=-1), "seed"), (dict(seed=1.5), "seed"),
    (dict(threshold=float("nan")), "threshold"), (dict(threshold="1"), "threshold"),
    (dict(confidence=float("nan")), "confidence"), (dict(max_iterations=True), "max_iterations"),
    (dict(significance=float("nan")), "significance"), (dict(score="x"), "score"),
    (dict(local_optimization=1), "local_optimization"), (dict(sampler=None), "sampler"),
])
def test_ransac_options(kw, name):
    with pytest.raises(OptionError, match=name):
        RansacOptions(**kw)


def test_estimate_rotation_method_and_scale_flag():
    src = _cloud()
    with pytest.raises(OptionError, match="method"):
        gv.estimate_rotation(src, src, method=["lsq"])
    with pytest.raises(OptionError, match="scale"):
        gv.estimate_rigid(src, src, scale="yes")


# ------------------------------------------------------------------- untyped exceptions
@pytest.mark.parametrize("k", [1e-160, 1e-300, 1e150, 1e300])
def test_extreme_scales_solve_like_unit_scenes(k):
    src = _cloud()
    R = gv.Rotor.from_quat([0.0, np.sin(0.6), 0.0, np.cos(0.6)])
    dst = R.apply(src) + [1.0, -2.0, 0.5]
    ref = gv.estimate_rigid(src, dst)
    est = gv.estimate_rigid(src * k, dst * k)
    assert bool(est.success)
    assert float(rotation_error(est.rotor, ref.rotor)) < 1e-12
    np.testing.assert_allclose(est.translation / k, ref.translation, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(float(est.rmse) / k, float(ref.rmse), atol=1e-12)
    rot = gv.estimate_rotation(src * k, R.apply(src) * k)
    assert bool(rot.success) and float(rotation_error(rot.rotor, R)) < 1e-12


@needs_torch
def test_torch_float32_huge_points():
    src = torch.tensor(_cloud(), dtype=torch.float32)
    R = gv.Rotor.from_quat([0.0, 0.0, np.sin(0.4), np.cos(0.4)])
    dst = torch.tensor(R.apply(_cloud()), dtype=torch.float32)
    for est in (gv.estimate_rotation(src * 1e20, dst * 1e20), gv.estimate_rigid(src * 1e20, dst * 1e20)):
        assert bool(est.success)
        assert float(rotation_error(gv.Rotor(est.rotor.components.double().numpy()), R)) < 1e-5


@pytest.mark.parametrize("lib", LIBS)
def test_empty_batch(lib):
    z = np.zeros((0, 5, 3))
    a = z if lib == "numpy" else torch.zeros((0, 5, 3), dtype=torch.float64)
    for est in (gv.estimate_rotation(a, a), gv.estimate_rigid(a, a), gv.refine_rigid(a, a)):
        assert tuple(est.rmse.shape) == (0,) and tuple(est.rotor.components.shape) == (0, 4)
        assert tuple(est.weights.shape) == (0, 5)
    u = np.zeros((0, 5, 2)) if lib == "numpy" else torch.zeros((0, 5, 2), dtype=torch.float64)
    K = np.array([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]])
    est = gv.estimate_absolute_pose(u, a, K)
    assert tuple(est.translation.shape) == (0, 3)


def test_no_points_under_ransac():
    z = np.zeros((0, 3))
    for f in (lambda: gv.estimate_rigid(z, z, ransac=RansacOptions(threshold=1.0)),
              lambda: gv.estimate_rotation(z, z, ransac=RansacOptions(threshold=1.0))):
        with pytest.raises(ShapeError, match="src"):
            f()


def test_ransac_rejects_a_non_estimator():
    with pytest.raises(DTypeError, match="estimator"):
        ransac(None, (_cloud(),), RansacOptions(threshold=1.0))
    with pytest.raises(DTypeError, match="estimator"):
        ransac(object(), (_cloud(),), RansacOptions(threshold=1.0))


SYNTH_BAD = [
    ("pnp", dict(num_problems="a"), "num_problems"), ("pnp", dict(num_points="a"), "num_points"),
    ("pnp", dict(fx="a"), "fx"), ("pnp", dict(fx=float("nan")), "fx"), ("pnp", dict(fy=-1.0), "fy"),
    ("pnp", dict(cx="a"), "cx"), ("pnp", dict(cy=float("inf")), "cy"),
    ("pnp", dict(image_size=("a", 2)), "image_size"), ("pnp", dict(image_size=5), "image_size"),
    ("pnp", dict(depth_range="ab"), "depth_range"), ("pnp", dict(pixel_noise="a"), "pixel_noise"),
    ("pnp", dict(outlier_ratio="x"), "outlier_ratio"),
    ("pnp", dict(behind_camera_ratio=None), "behind_camera_ratio"),
    ("pnp", dict(planar="yes"), "planar"), ("pnp", dict(seed="a"), "seed"),
    ("3d", dict(num_problems=2.5), "num_problems"), ("3d", dict(num_points=None), "num_points"),
    ("3d", dict(noise="a"), "noise"), ("3d", dict(outlier_ratio=[1]), "outlier_ratio"),
    ("3d", dict(scale_range=3), "scale_range"), ("3d", dict(scale_range=("a", 1)), "scale_range"),
    ("3d", dict(configuration=3), "configuration"), ("3d", dict(seed=1.5), "seed"),
    ("3d", dict(dtype="abc"), "dtype"), ("3d", dict(through_origin="x"), "through_origin"),
]


@pytest.mark.parametrize("kind, kw, name", SYNTH_BAD)
def test_data_synth_arguments(kind, kw, name):
    base = dict(num_problems=1, num_points=10)
    base.update(kw)
    f = make_absolute_pose if kind == "pnp" else make_3d3d
    with pytest.raises(OptionError, match=name):
        f(**base)


def test_infinite_weights_blame_weights():
    src = _cloud()
    w = np.ones(20)
    w[3] = np.inf
    u, X, cam = _pose_args()
    calls = [lambda: gv.estimate_rigid(src, src, w), lambda: gv.estimate_rotation(src, src, w),
             lambda: gv.refine_rigid(src, src, weights=w),
             lambda: gv.estimate_rigid(src, src, w, ransac=RansacOptions(threshold=1.0)),
             lambda: gv.estimate_absolute_pose(u[:20], X[:20], cam, weights=w)]
    for f in calls:
        with pytest.raises(NonFiniteError, match="^weights"):
            f()


@needs_torch
def test_mixed_numpy_torch_returns_torch():
    src = _cloud()
    t = torch.tensor(src)
    assert isinstance(gv.estimate_rigid(src, t).rmse, torch.Tensor)
    assert isinstance(gv.estimate_rotation(t, src).rotor.components, torch.Tensor)
    u, X, cam = _pose_args()
    assert isinstance(gv.estimate_absolute_pose(u, torch.tensor(X), cam).translation, torch.Tensor)


@pytest.mark.parametrize("lib", LIBS)
def test_float16_refused_naming_the_argument(lib):
    src = _cloud()
    h = src.astype(np.float16) if lib == "numpy" else torch.tensor(src, dtype=torch.float16)
    with pytest.raises(DTypeError, match="dst"):
        gv.estimate_rigid(src, h)
    u, X, cam = _pose_args()
    uh = u.astype(np.float16) if lib == "numpy" else torch.tensor(u, dtype=torch.float16)
    with pytest.raises(DTypeError, match="points2d"):
        gv.estimate_absolute_pose(uh, X, cam)


@pytest.mark.parametrize("k", [1e-200, 1e-100, 1e-20, 1e-8, 1e8, 1e100, 1e150])
def test_pose_at_extreme_world_scales_no_warning(k):
    u, X, cam, p = _pnp(8, seed=4)
    R0, t0 = p.as_rotor()[0], p.translation[0]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        rot, tr, ok = p3p(cam.unproject(u[:3]), X[:3] * k)
        ests = [gv.estimate_absolute_pose(u, X * k, cam),
                gv.estimate_absolute_pose(u, X * k, cam, ransac=RansacOptions(max_iterations=200)),
                gv.refine_absolute_pose(u, X * k, cam, (R0, t0 * k * 1.001))]
    assert bool(np.any(ok)) and np.all(np.isfinite(tr))
    for est in ests:
        assert bool(est.success)
        assert float(rotation_error(est.rotor, R0)) < 1e-7
        assert np.max(np.abs(est.translation / k - t0)) < 1e-6


# ------------------------------------------------------------ final RANSAC refinement step
def test_final_refinement_accepted_on_robust_cost():
    p = make_absolute_pose(4, 200, pixel_noise=1.0, outlier_ratio=0.3, seed=7)
    opts = RansacOptions(threshold=2.0)
    est = gv.estimate_absolute_pose(p.points2d, p.points3d, p.camera, ransac=opts)
    plain = gv.estimate_absolute_pose(p.points2d, p.points3d, p.camera, ransac=opts, refine=False)
    assert est.ransac_report.refined is not None
    assert est.ransac_report.refined.shape == (4,)
    assert plain.ransac_report.refined.tolist() == [False] * 4

    def cost(e):
        xc = e.rotor[..., None].apply(p.points3d) + e.translation[:, None, :]
        sq = np.sum((p.camera.project(xc) - p.points2d) ** 2, axis=-1)
        return robust_cost(sq, "cauchy", 1.0).sum(-1)

    c_est, c_plain = cost(est), cost(plain)
    assert np.all(c_est <= c_plain * (1 + 1e-12))
    r = est.ransac_report.refined
    assert np.all(c_est[r] <= c_plain[r])  # refined problems: the robust cost decided
    assert bool(np.all(est.success))
    # inliers are those of the returned model
    xc = est.rotor[..., None].apply(p.points3d) + est.translation[:, None, :]
    res = np.linalg.norm(p.camera.project(xc) - p.points2d, axis=-1)
    np.testing.assert_array_equal(est.inliers, res <= 2.0)


def test_rigid_report_says_which_step():
    prob = make_3d3d(3, 60, noise=0.01, outlier_ratio=0.3, seed=2)
    est = gv.estimate_rigid(prob.src, prob.dst, ransac=RansacOptions(threshold=0.05))
    assert est.ransac_report.refined.dtype == bool and est.ransac_report.refined.shape == (3,)


# --------------------------------------------------------------------- noise consistency
def test_noise_ratio_field_always_present_and_zero_without_noise():
    src = _cloud()
    u, X, cam = _pose_args()
    ests = [gv.estimate_rotation(src, src), gv.estimate_rotation(src[:3], src[:3], method="reciprocal"),
            gv.estimate_rigid(src, src), gv.refine_rigid(src, src),
            gv.estimate_rigid(src, src, ransac=RansacOptions(threshold=0.1)),
            gv.estimate_absolute_pose(u, X, cam), gv.estimate_absolute_pose(u, X, cam, refine=False),
            gv.estimate_absolute_pose(u, X, cam, ransac=RansacOptions()),
            gv.refine_absolute_pose(u, X, cam, (gv.Rotor.identity(), np.array([0, 0, 5.0])))]
    for e in ests:
        assert float(e.noise_ratio) == 0.0
    names = {f.name for f in dataclasses.fields(ests[0])}
    assert "noise_ratio" in names


def test_noise_ratio_is_about_one_for_the_stated_noise_and_large_for_pure_noise():
    sigma = 0.01
    prob = make_3d3d(200, 50, noise=sigma, seed=3)
    est = gv.estimate_rigid(prob.src, prob.dst, noise=sigma)
    assert 0.95 < float(np.mean(est.noise_ratio)) < 1.05
    assert np.all(np.isfinite(est.noise_ratio))
    # pure noise: least squares still "succeeds" (it cannot know), the ratio says otherwise
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=(50, 3)), rng.normal(size=(50, 3))
    noise_fit = gv.estimate_rigid(a, b, noise=sigma)
    assert bool(noise_fit.success)
    assert float(noise_fit.noise_ratio) > 1e3
    p = make_absolute_pose(100, 40, pixel_noise=1.0, seed=5)
    pe = gv.estimate_absolute_pose(p.points2d, p.points3d, p.camera, noise=1.0)
    assert 0.9 < float(np.mean(pe.noise_ratio)) < 1.1
    bad = gv.estimate_absolute_pose(rng.uniform(0, 640, (40, 2)), p.points3d[0], p.camera, noise=1.0)
    assert float(bad.noise_ratio) > 100 or not bool(bad.success)


def test_noise_option_validated():
    src = _cloud()
    for bad, err in ((-1.0, OptionError), (float("nan"), NonFiniteError), ("a", DTypeError),
                     (np.ones(3), ShapeError)):
        with pytest.raises(err, match="noise"):
            gv.estimate_rigid(src, src, noise=bad)


# ---------------------------------------------------------------- issue 23: every option
_CAM = Camera.from_matrix(np.array([[500.0, 0, 320], [0, 500, 240], [0, 0, 1]]),
                          [0.1, 0.01, 0.0, 0.0, 0.0])
_PX = np.array([[100.0, 200.0], [320.0, 240.0]])
_BAD_NEWTON = [("max_iterations", v) for v in (2.5, "a", None, -1, True)] + [
    ("tolerance_px", v) for v in (-1.0, float("nan"), float("inf"), "x")] + [
    ("return_converged", v) for v in ("yes", 2, None)]


@pytest.mark.parametrize("method", ["unproject", "undistort"])
@pytest.mark.parametrize("option, value", _BAD_NEWTON)
def test_camera_newton_options_typed(method, option, value):
    with pytest.raises(OptionError, match=option):
        getattr(_CAM, method)(_PX, **{option: value})


@pytest.mark.parametrize("method", ["unproject", "undistort"])
def test_camera_newton_options_valid_edges(method):
    # max_iterations=0 is the undistorted first guess; tolerance 0 asks for rounding level
    a = getattr(_CAM, method)(_PX, max_iterations=0)
    b = getattr(_CAM, method)(_PX, tolerance_px=0.0, max_iterations=np.int64(30))
    assert np.all(np.isfinite(a)) and np.all(np.isfinite(b))


@pytest.mark.parametrize("option, value", [("max_iter", v) for v in (2.5, "a", None, 0, True)]
                         + [("tol", v) for v in (-1.0, 0.0, float("nan"), float("inf"), "x", None)])
def test_rotor_spline_options_typed(option, value):
    R = gv.Rotor.random(4, rng=0)
    with pytest.raises(OptionError, match=option):
        gv.RotorSpline(np.arange(4.0), R, **{option: value})


@pytest.mark.parametrize("kw", ["rng", "random_state"])
@pytest.mark.parametrize("value", ["a", 1.5, object(), True, -1, [1.5]])
def test_rotor_random_rng_typed(kw, value):
    with pytest.raises(OptionError, match=kw):
        gv.Rotor.random(2, **{kw: value})


def test_rotor_random_rng_accepts_seeds_and_generators():
    a = gv.Rotor.random(3, rng=np.random.default_rng(5)).components
    b = gv.Rotor.random(3, rng=5).components
    np.testing.assert_allclose(a, b, atol=1e-15)
    assert gv.Rotor.random(3, random_state=np.random.RandomState(1)).shape == (3,)


@pytest.mark.parametrize("field", ["width", "height"])
@pytest.mark.parametrize("value", ["a", 2.5, -1, 0, float("nan"), float("inf"), True, [640]])
def test_camera_size_typed(field, value):
    with pytest.raises(OptionError, match=field):
        Camera(500.0, 500.0, 320.0, 240.0, **{field: value})


@pytest.mark.parametrize("tol", [0, 0.0, -1e-3, float("nan"), "x"])
def test_refine_tolerance_must_be_positive(tol):
    src = _cloud()
    with pytest.raises(OptionError, match="tolerance"):
        gv.refine_rigid(src, src + 1.0, tolerance=tol)
    u, X, cam = _pose_args()
    with pytest.raises(OptionError, match="tolerance"):
        gv.refine_absolute_pose(u, X, cam, (gv.Rotor.identity(), np.array([0, 0, 5.0])),
                                tolerance=tol)


_HALF = ["numpy_f16"] + ([] if torch is None else ["torch_f16", "torch_bf16"])


def _half(x, kind):
    if kind == "numpy_f16":
        return np.asarray(x, dtype=np.float16)
    return torch.tensor(np.asarray(x), dtype=torch.float16 if kind == "torch_f16"
                        else torch.bfloat16)


@pytest.mark.parametrize("kind", _HALF)
def test_half_precision_cameras_and_rotors_refused(kind):
    K = np.array([[500.0, 0, 320], [0, 500, 240], [0, 0, 1]])
    with pytest.raises(DTypeError, match="K"):
        Camera.from_matrix(_half(K, kind))
    with pytest.raises(DTypeError, match="dist"):
        Camera.from_matrix(K, _half(np.zeros(5), kind))
    with pytest.raises(DTypeError, match="fx"):
        Camera(_half(500.0, kind), 500.0, 320.0, 240.0)
    with pytest.raises(DTypeError):
        gv.as_camera(_half(K, kind))
    with pytest.raises(DTypeError, match="pixels"):
        _CAM.unproject(_half(_PX, kind))
    for make in (gv.Rotor, gv.Rotor.from_quat):
        with pytest.raises(DTypeError):
            make(_half([1.0, 0.0, 0.0, 0.0], kind))
    with pytest.raises(DTypeError, match="like"):
        gv.Rotor.random(2, like=_half(np.zeros(1), kind))


# ----------------------------------------------------- issue 23: extreme magnitudes
@pytest.mark.parametrize("k", [1e-200, 1e200, 1e300])
def test_reflect_is_scale_free_in_the_normal(k):
    a = np.array([[1.0, 2.0, 3.0], [-4.0, 0.5, 2.0]])
    n = np.array([0.3, -1.0, 0.2])
    want = a - 2.0 * (a @ n)[:, None] * n / (n @ n)
    np.testing.assert_allclose(gv.reflect(a, n * k), want, atol=1e-14)
    mv = gv.Multivector.from_vector(a)
    got = mv.reflect(gv.Multivector.from_vector(n * k))
    np.testing.assert_allclose(got.vector, want, atol=1e-14)
    np.testing.assert_allclose(got.components[..., [0, 4, 5, 6, 7]], 0.0, atol=1e-14)


@pytest.mark.parametrize("k", [1e-300, 1e200, 1e300, 1e307])
def test_between_is_scale_free(k):
    rng = np.random.default_rng(3)
    a, b = rng.normal(size=(5, 3)), rng.normal(size=(5, 3))
    R = gv.Rotor.between(a * k, b * k)
    np.testing.assert_allclose(R.components, gv.Rotor.between(a, b).components, atol=1e-14)
    bn = b / np.linalg.norm(b, axis=-1, keepdims=True)
    np.testing.assert_allclose(R.apply(a / np.linalg.norm(a, axis=-1, keepdims=True)), bn,
                               atol=1e-12)


@pytest.mark.parametrize("norm", [2.0**540, 2.0**997, 2.0**1023])
@pytest.mark.parametrize("axis", [0, 1, 2])
def test_exp_of_huge_bivectors(norm, axis):
    # cos / sin of a huge float are exact numbers (exact argument reduction): the rotor is
    # (cos |B|, B^ sin |B|), unit and finite, never NaN. Axis-aligned powers of two make
    # |B| exact: beyond 1/eps any rounding of |B| moves the angle by more than 2 pi (the
    # answer is then that of the rounded |B|, as for np.cos of a huge float)
    d = np.zeros(3)
    d[axis] = 1.0
    want = np.concatenate([[np.cos(norm)], d * np.sin(norm)])
    for B in (d * norm, -d * norm, gv.Multivector.from_bivector(d * norm)):
        sign = -1.0 if isinstance(B, np.ndarray) and B[axis] < 0 else 1.0
        c = gv.exp(B).components
        np.testing.assert_allclose(c, want * np.array([1.0, sign, sign, sign]), atol=1e-12)
    # from_rotvec(r) = exp(-r / 2): r = -2 |B| d
    r = gv.Rotor.from_rotvec(-d * norm)  # angle |r| / 2 = norm / 2, exact
    np.testing.assert_allclose(r.components, [np.cos(norm / 2)] + list(d * np.sin(norm / 2)),
                               atol=1e-12)


@pytest.mark.parametrize("k", [1e200, 1e300])
@pytest.mark.parametrize("native", [True, False], ids=["native", "reference"])
def test_estimate_rigid_on_scaled_scenes(k, native):
    from gavision.kernels import dispatch

    src = _cloud()
    R = gv.Rotor.from_quat([0.2, 0.4, -0.1, 0.9] / np.linalg.norm([0.2, 0.4, -0.1, 0.9]))
    dst = R.apply(src) + np.array([1.0, -2.0, 0.5])
    saved = dispatch.native_enabled()
    dispatch.set_native_enabled(native)
    try:
        for scale in (False, True):
            e = gv.estimate_rigid(src * k, dst * k, scale=scale)
            assert bool(e.success)
            assert rotation_error(e.rotor.components, R.components) < 1e-9
            np.testing.assert_allclose(e.translation / k, [1.0, -2.0, 0.5], atol=1e-9)
            assert np.isfinite(e.rmse / k)
    finally:
        dispatch.set_native_enabled(saved)


@pytest.mark.parametrize("tau", [1e151, 1e300, 1e-151, 1e-300])
def test_ransac_threshold_beyond_squaring_range_is_typed(tau):
    with pytest.raises(OptionError, match="threshold"):
        RansacOptions(threshold=tau)
    src = _cloud()
    with pytest.raises(OptionError, match="threshold"):
        gv.estimate_rigid(src, src, ransac={"threshold": tau})


def test_ransac_threshold_at_the_bounds_works():
    src = _cloud()
    # a threshold that accepts any model is no evidence: the chance-rate test says so
    # (success=False with a status, finite fields), never an OverflowError
    e = gv.estimate_rigid(src, src + 1.0, ransac=RansacOptions(threshold=1e150, seed=1))
    assert np.all(np.isfinite(e.translation)) and int(e.num_inliers) == 20
    assert bool(e.success) == (int(e.status) == int(Status.OK))
    k = 2.0**-480  # a scene at 1e-145 with a threshold at the lower bound: it completes
    e = gv.estimate_rigid(src * k, (src + 1.0) * k, ransac=RansacOptions(threshold=1e-150, seed=1))
    assert np.all(np.isfinite(e.translation)) and np.all(np.isfinite(e.rmse))
    assert bool(e.success) == (int(e.status) == int(Status.OK))


@pytest.mark.parametrize("p", [1e200, 1e300, 1e308, -1e308])
def test_unproject_huge_pixels_gives_unit_bearings(p):
    for dist in (None, [0.1, 0.01, 0.0, 0.0, 0.0]):
        cam = Camera.from_matrix(np.array([[500.0, 0, 320], [0, 500, 240], [0, 0, 1]]), dist)
        v, conv = cam.unproject(np.array([[p, p], [p, 0.0]]), return_converged=True)
        assert np.all(np.isfinite(v))
        np.testing.assert_allclose(np.linalg.norm(v, axis=-1), 1.0, atol=1e-15)
        np.testing.assert_allclose(v[0, :2], np.sign(p) * np.sqrt(0.5), atol=1e-12)
        if dist is None:
            assert np.all(conv)


# ----------------------------------------- issue 23: wrong inputs that were accepted
@pytest.mark.parametrize("field", ["translation", "scale"])  # a Rotor refuses NaN itself
@pytest.mark.parametrize("bad", [float("nan"), float("inf")])
def test_refine_rigid_refuses_non_finite_init(field, bad):
    src = _cloud()
    e0 = gv.estimate_rigid(src, src + 1.0)
    if field == "scale":
        init = dataclasses.replace(e0, scale=np.array(bad))
    else:
        init = dataclasses.replace(e0, translation=np.array([bad, 0.0, 0.0]))
    with pytest.raises(NonFiniteError, match=f"init.{field}"):
        gv.refine_rigid(src, src + 1.0, init, scale=True)


@pytest.mark.parametrize("native", [True, False], ids=["native", "reference"])
def test_refine_rigid_flags_reflections_like_estimate_rigid(native):
    from gavision.kernels import dispatch

    src = _cloud()
    mirror = np.array([1.0, 1.0, -1.0])
    saved = dispatch.native_enabled()
    dispatch.set_native_enabled(native)
    try:
        for scale in (False, True):
            for init in (None, gv.estimate_rigid(src, src + 1.0)):
                e = gv.refine_rigid(src, src * mirror + np.array([1.0, 2.0, 3.0]), init,
                                    scale=scale)
                assert not bool(e.success) and int(e.status) == int(Status.REFLECTION)
            # a proper motion is not flagged; a batch mixes both
            R = gv.Rotor.from_quat([0.1, 0.2, 0.3, 0.9] / np.linalg.norm([0.1, 0.2, 0.3, 0.9]))
            good = R.apply(src) + 1.0
            assert bool(gv.refine_rigid(src, good, scale=scale).success)
            b = gv.refine_rigid(np.stack([src, src]), np.stack([good, src * mirror]), scale=scale)
            assert [Status(int(s)) for s in b.status] == [Status.OK, Status.REFLECTION]
    finally:
        dispatch.set_native_enabled(saved)


@pytest.mark.parametrize("method", ["rk4", "exp"])
@pytest.mark.parametrize("lib", LIBS)
def test_integrate_zero_samples_returns_the_initial_rotor(method, lib):
    w = np.zeros((0, 3)) if lib == "numpy" else torch.zeros((0, 3), dtype=torch.float64)
    r0 = gv.Rotor.from_quat([0.0, 0.0, np.sqrt(0.5), np.sqrt(0.5)])
    res = gv.integrate_angular_velocity(w, 0.1, r0, method=method)
    assert res.rotors.shape == (1,) and tuple(res.times.shape) == (1,)
    np.testing.assert_allclose(_np_of(res.rotors.components)[0], r0.components, atol=1e-15)
    assert float(_np_of(res.times)[0]) == 0.0
    b = gv.integrate_angular_velocity(np.zeros((2, 0, 3)), 0.1, method=method)
    assert b.rotors.shape == (2, 1) and tuple(b.norm_drift.shape) == (2, 1)


def _np_of(x):
    return x.detach().cpu().numpy() if torch is not None and isinstance(x, torch.Tensor) \
        else np.asarray(x)


def test_multivector_non_finite_and_zero_division_semantics():
    x = gv.e1 * 2.0 + gv.e12 + 1.0
    for k in (1e-200, 1.0, 1e200):  # inverse is scale-free
        y = x * k
        np.testing.assert_allclose((y.inverse() * y).components, [1.0] + [0.0] * 7, atol=1e-12)
        np.testing.assert_allclose(((gv.e12 + 1.0) * k).to_rotor().components,
                                   [np.sqrt(0.5), 0, 0, np.sqrt(0.5)], atol=1e-15)
    nan = x * 1.0
    nan = gv.Multivector(nan.components * np.array([1, 1, 1, 1, 1, 1, 1, np.nan]))
    for f in (lambda: nan.inverse(), lambda: nan.to_rotor(), lambda: nan.as_rotor(),
              lambda: x.reflect(gv.e1 * float("nan")),
              lambda: gv.reflect(x, np.array([float("nan"), 0.0, 0.0]))):
        with pytest.raises(NonFiniteError):
            f()
    # ring operations propagate NaN as numpy does (no check, no warning)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert np.isnan((nan + x).components[7]) and np.isnan((nan * x).components).any()
    for f in (lambda: x / 0.0, lambda: x / np.zeros(1), lambda: x / (gv.e1 + 1.0),
              lambda: (gv.e1 + 1.0).inverse(), lambda: x.reflect(gv.e1 * 0.0)):
        with pytest.raises(gv.NotInvertibleError):
            f()
    for f in (lambda: x * float("inf"), lambda: x / float("nan"), lambda: x + float("nan")):
        with pytest.raises(NonFiniteError):
            f()


# ---------------------------------------------------------- issue 23: big-batch load
@pytest.mark.parametrize("batch, use_ransac", [(200_000, False), (20_000, True)])
def test_big_batches_add_at_most_twice_the_outputs(batch, use_ransac):
    # the full-size row (10^6 x 10, 10^5 RANSAC) is benchmarks/load_memory.py --full; the
    # bound per call does not depend on the batch size (temporaries are per chunk or O(B)
    # with the outputs' constant), so a fifth of it checks the same rule
    from benchmarks.load_memory import measure
    from gavision import _native
    from gavision.kernels import dispatch

    # the reference path's rounds hold (B, H, N) blocks (also under GAVISION_NATIVE=off):
    if not dispatch.native_enabled() or _native.get() is None:
        pytest.skip("bounded on the native path; reference RANSAC: max_round_elements")
    m = measure(batch, use_ransac)
    assert m["all_success"]
    assert m["peak_added_bytes"] <= 2.0 * m["output_bytes"], m


# ------------------------------------------------- issue 23: tests hold on any machine
def test_no_test_imports_a_private_module_of_a_dependency():
    # private modules move between releases (scipy 1.18 broke collection this way)
    import ast
    import pathlib

    bad = []
    for path in pathlib.Path(__file__).parent.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import) else
                     [node.module or ""] if isinstance(node, ast.ImportFrom) and not node.level
                     else [])
            for name in names:
                parts = name.split(".")
                if parts[0] not in ("gavision", "data_synth", "benchmarks") and any(
                        p.startswith("_") and not p.startswith("__") for p in parts[1:]):
                    bad.append(f"{path.name}: {name}")
    assert not bad, bad


def test_no_test_pins_digests_of_floats():
    import pathlib

    banned = "hash" + "lib"  # spelled apart so that this file does not match itself
    for path in pathlib.Path(__file__).parent.rglob("*.py"):
        assert banned not in path.read_text(), path.name


# ------------------------------- native 3D-3D: found by hypothesis 6.100 on the 3.10 leg
def test_refine_rigid_refuses_nan_and_inf_points():
    rng = np.random.default_rng(0)
    src = rng.normal(size=(5, 3))
    dst = src + 1.0
    for bad in (np.nan, np.inf):
        for which in ("src", "dst"):
            a, b = src.copy(), dst.copy()
            (a if which == "src" else b)[0, 0] = bad
            with pytest.raises(NonFiniteError, match=which):
                gv.refine_rigid(a, b)


def test_overflowing_similarity_is_a_per_problem_status_with_finite_numbers():
    rng = np.random.default_rng(0)
    src = rng.normal(size=(3, 3))
    dst = src @ np.eye(3) + rng.normal(size=3)
    # scale 1e160: the rmse overflows (the reference path's arithmetic warns on the way;
    # the native path computes it after the power-of-two rescaling and does not)
    with np.errstate(over="ignore"):
        one = gv.estimate_rigid(src * 1e-160, dst, scale=True)
        batch = gv.estimate_rigid(np.stack([src * 1e-160, src]), np.stack([dst, dst]), scale=True)
    # a similarity of scale 1e160 is representable: solved (OK) or, where an intermediate
    # overflows, NON_FINITE per problem (the native path); never an exception, never inf / NaN
    ok_or_nf = {int(gv.Status.OK), int(gv.Status.NON_FINITE)}
    assert int(one.status) in ok_or_nf and int(np.asarray(batch.status)[0]) in ok_or_nf
    assert int(np.asarray(batch.status)[1]) == int(gv.Status.OK)
    for est in (one, batch):
        np.testing.assert_array_equal(np.asarray(est.success), np.asarray(est.status) == 0)
        for f in (est.rmse, est.scale, est.translation, est.rotor.components):
            assert np.all(np.isfinite(np.asarray(f)))
