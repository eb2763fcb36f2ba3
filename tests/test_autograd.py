"""gavision.autograd: analytic gradients of every estimator, checked against finite
differences (torch.autograd.gradcheck in float64, and central differences of the numpy
path), in the hard regimes (near / exactly 180 degrees, planar, collinear, distortion,
weights, robust losses, RANSAC), plus parity of the forward values."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")

import gavision as gv  # noqa: E402
from gavision import autograd as ga  # noqa: E402
from gavision.optim import implicit  # noqa: E402
from gavision.status import Status  # noqa: E402

from data_synth import make_3d3d, make_absolute_pose  # noqa: E402

import os  # noqa: E402

# GAVISION_TEST_DEVICE=cuda runs these on a GPU (scripts/gpu_check.sh)
DEV = os.environ.get("GAVISION_TEST_DEVICE", "cpu")


def t64(x, grad=True):
    return torch.tensor(np.asarray(x, dtype=np.float64), device=DEV, requires_grad=grad)


def gradcheck(f, inputs, **kw):
    kw.setdefault("atol", 1e-6)
    kw.setdefault("rtol", 1e-4)
    # fast mode compares random directional derivatives (a few forward solves instead of
    # one per input entry: the forwards here are whole estimators)
    kw.setdefault("fast_mode", True)
    return torch.autograd.gradcheck(f, inputs, **kw)


def rigid_fields(e):
    return e.rotor.components, e.translation, e.scale, e.rmse


def _no_scale(e):
    return e.rotor.components, e.translation, e.rmse


def pose_fields(e):
    return e.rotor.components, e.translation, e.reprojection_rmse


# ------------------------------------------------------------------------------------------
# closed forms: rotation, rigid, similarity
# ------------------------------------------------------------------------------------------
@pytest.mark.parametrize("configuration", ["random", "near_pi", "exact_pi", "coplanar"])
@pytest.mark.parametrize("scale", [False, True])
def test_rigid_gradcheck(configuration, scale):
    p = make_3d3d(2, 7, noise=0.05, configuration=configuration, seed=3,
                  scale_range=(0.5, 2.0) if scale else (1.0, 1.0))
    a, b = t64(p.src), t64(p.dst)
    w = t64(np.random.default_rng(0).uniform(0.2, 1.0, (2, 7)))
    k = 4 if scale else 3  # without scale, est.scale is the constant 1
    assert gradcheck(lambda a, b, w: rigid_fields(ga.estimate_rigid(a, b, w, scale=scale))[:k]
                     if scale else _no_scale(ga.estimate_rigid(a, b, w)), (a, b, w))


@pytest.mark.parametrize("configuration", ["random", "exact_pi"])
def test_rotation_gradcheck(configuration):
    p = make_3d3d(3, 6, noise=0.05, configuration=configuration, seed=4)
    a, b = t64(p.src), t64(p.dst)
    w = t64(np.random.default_rng(1).uniform(0.2, 1.0, (3, 6)))
    f = lambda a, b, w: (lambda e: (e.rotor.components, e.rmse))(ga.estimate_rotation(a, b, w))  # noqa: E731
    assert gradcheck(f, (a, b, w))


def _numpy_fd(fn, x, h=1e-6):
    """Central differences of a numpy function fn(x) -> array, over every entry of x."""
    x = np.array(x, dtype=np.float64)
    out = []
    for i in range(x.size):
        xp, xm = x.copy(), x.copy()
        xp.flat[i] += h
        xm.flat[i] -= h
        out.append((fn(xp) - fn(xm)) / (2 * h))
    return np.stack(out, axis=0).reshape(x.shape + np.shape(out[0]))


def test_rigid_gradient_matches_numpy_finite_differences():
    p = make_3d3d(1, 8, noise=0.02, scale_range=(0.7, 1.5), seed=5)
    src, dst = p.src[0], p.dst[0]

    def f_np(s):
        e = gv.estimate_rigid(s, dst, scale=True)
        c = e.rotor.components * np.sign(e.rotor.components[0])
        return np.concatenate([c, e.translation, [e.scale]])

    fd = _numpy_fd(f_np, src)  # (8, 3, 8)
    a = t64(src)
    e = ga.estimate_rigid(a, t64(dst, False), scale=True)
    out = torch.cat([e.rotor.components, e.translation, e.scale[None]])
    jac = torch.stack([torch.autograd.grad(out[k], a, retain_graph=True)[0] for k in range(8)], -1)
    np.testing.assert_allclose(jac.detach().cpu().numpy(), fd, atol=1e-7, rtol=1e-5)


def test_degenerate_gives_finite_gradient_and_flag():
    # collinear points: the rotation about the line is not determined (zero eigengap)
    rng = np.random.default_rng(2)
    line = rng.normal(size=(1, 3))
    src = np.linspace(-1, 1, 6)[:, None] * line
    dst = src[:, [1, 2, 0]] + [1.0, 0.0, 0.0]
    a, b = t64(src), t64(dst)
    e = ga.estimate_rigid(a, b)
    assert int(e.status) == int(Status.DEGENERATE) and float(e.conditioning) < 1e-6
    (e.rotor.components.sum() + e.translation.sum()).backward()
    assert torch.isfinite(a.grad).all() and torch.isfinite(b.grad).all()


def test_closed_form_parity_and_values_unchanged():
    p = make_3d3d(4, 20, noise=0.01, seed=6, scale_range=(0.5, 2.0))
    for scale in (False, True):
        ref = gv.estimate_rigid(torch.tensor(p.src, device=DEV), torch.tensor(p.dst, device=DEV),
                                scale=scale)
        got = ga.estimate_rigid(t64(p.src), t64(p.dst), scale=scale)
        for x, y in zip(rigid_fields(ref), rigid_fields(got)):
            assert torch.equal(x, y.detach())
        assert torch.equal(ref.status, got.status)


def test_float32_gradients_finite_and_close():
    p = make_3d3d(8, 12, noise=0.01, seed=7)
    a64 = t64(p.src)
    a32 = torch.tensor(p.src, dtype=torch.float32, device=DEV, requires_grad=True)
    for a in (a64, a32):
        e = ga.estimate_rigid(a, torch.as_tensor(p.dst, dtype=a.dtype, device=DEV))
        (e.rotor.components[:, 1].sum() + e.translation.sum()).backward()
    assert torch.isfinite(a32.grad).all()
    np.testing.assert_allclose(a32.grad.cpu().numpy(), a64.grad.cpu().numpy(), atol=2e-3)


# ------------------------------------------------------------------------------------------
# IRLS refinement
# ------------------------------------------------------------------------------------------
@pytest.mark.parametrize("loss", ["l2", "huber", "cauchy"])
def test_refine_rigid_gradcheck(loss):
    p = make_3d3d(2, 8, noise=0.05, outlier_ratio=0.25, seed=8, scale_range=(0.5, 2.0))
    a, b = t64(p.src), t64(p.dst)
    w = t64(np.random.default_rng(3).uniform(0.2, 1.0, (2, 8)))
    f = lambda a, b, w: rigid_fields(ga.refine_rigid(  # noqa: E731
        a, b, None, w, loss=loss, loss_scale=0.1, scale=True, max_iterations=500,
        tolerance=1e-14))
    assert gradcheck(f, (a, b, w))


def test_refine_rigid_parity():
    p = make_3d3d(3, 10, noise=0.05, seed=9)
    ref = gv.refine_rigid(torch.tensor(p.src, device=DEV), torch.tensor(p.dst, device=DEV))
    got = ga.refine_rigid(t64(p.src), t64(p.dst))
    for x, y in zip(rigid_fields(ref), rigid_fields(got)):
        assert torch.equal(x, y.detach())


# ------------------------------------------------------------------------------------------
# absolute pose
# ------------------------------------------------------------------------------------------
def test_issue_snippet_pnp_gradient_equals_finite_differences():
    q = make_absolute_pose(1, 8, pixel_noise=0.5, seed=10)
    points2d, points3d, K = q.points2d[0], q.points3d[0], q.K
    # the issue's snippet, on the public entry point
    u = torch.tensor(points2d, requires_grad=True, device=DEV)
    gv.estimate_absolute_pose(u, torch.tensor(points3d, device=DEV), K).rotor.components.sum().backward()
    assert torch.isfinite(u.grad).all()

    def f_np(px):
        c = gv.estimate_absolute_pose(px, points3d, K).rotor.components
        return np.sum(c * np.sign(c[0]))

    fd = _numpy_fd(f_np, points2d, h=1e-4)
    np.testing.assert_allclose(u.grad.cpu().numpy(), fd, atol=1e-7, rtol=1e-4)


@pytest.mark.parametrize("case", ["pinhole", "distorted", "planar", "weighted"])
def test_pnp_gradcheck(case):
    dist = [-0.1, 0.02, 0.001, -0.002, 0.001] if case == "distorted" else None
    q = make_absolute_pose(2, 8, pixel_noise=1.0, seed=11, dist=dist, planar=case == "planar")
    u, X, K = t64(q.points2d), t64(q.points3d), t64(q.K)
    args = [u, X, K]
    kw = {}
    if case == "distorted":
        args.append(t64(q.dist))
    if case == "weighted":
        args.append(t64(np.random.default_rng(4).uniform(0.2, 1.0, (2, 8))))

    def f(u, X, K, extra=None):
        if case == "distorted":
            kw["dist"] = extra
        if case == "weighted":
            kw["weights"] = extra
        if case == "planar":
            # planar scenes stop at ~1e-7 rad of the optimum by default: finite differences
            # of the forward need it converged
            e = gv.estimate_absolute_pose(q.points2d, q.points3d, q.K)
            init = (torch.tensor(e.rotor.components), torch.tensor(e.translation))
            return pose_fields(ga.refine_absolute_pose(u, X, K, init, loss="l2",
                                                       tolerance=1e-14, max_iterations=200))
        return pose_fields(ga.estimate_absolute_pose(u, X, K, **kw))

    assert gradcheck(f, tuple(args), atol=1e-5)


@pytest.mark.parametrize("loss", ["huber", "cauchy"])
def test_refine_absolute_pose_gradcheck(loss):
    # robust weights active (noise ~ loss_scale) but no gross outliers: with them the LM
    # stops further from the optimum than finite differences of its forward can resolve
    q = make_absolute_pose(2, 8, pixel_noise=2.0, seed=12)
    init = gv.estimate_absolute_pose(q.points2d, q.points3d, q.K)
    u, X = t64(q.points2d), t64(q.points3d)
    w = t64(np.random.default_rng(5).uniform(0.2, 1.0, (2, 8)))
    r0 = torch.tensor(init.rotor.components, device=DEV)
    t0 = torch.tensor(init.translation, device=DEV)
    # rotor and translation: the LM stops on a relative decrease of 1e-10, which leaves the
    # rmse's finite differences ~1e-4 off with robust losses (rmse is checked with l2 above)
    f = lambda u, X, w: pose_fields(ga.refine_absolute_pose(  # noqa: E731
        u, X, q.K, (r0, t0), weights=w, loss=loss, loss_scale=2.0, max_iterations=200,
        tolerance=1e-14))[:2]
    assert gradcheck(f, (u, X, w), atol=1e-5)


def test_p3p_gradcheck():
    q = make_absolute_pose(2, 3, seed=16)
    u, X = t64(q.points2d), t64(q.points3d)
    ref = gv.estimate_absolute_pose(q.points2d, q.points3d, q.K)
    keep = np.asarray(ref.status) == int(Status.OK)
    assert keep.any()
    f = lambda u, X: pose_fields(ga.estimate_absolute_pose(u, X, q.K))[:2]  # noqa: E731
    assert gradcheck(f, (u, X), atol=1e-5)


def test_pnp_parity_and_refine_false_rejected():
    q = make_absolute_pose(3, 12, pixel_noise=1.0, seed=14)
    ref = gv.estimate_absolute_pose(torch.tensor(q.points2d, device=DEV),
                                    torch.tensor(q.points3d, device=DEV), q.K)
    got = ga.estimate_absolute_pose(t64(q.points2d), t64(q.points3d), q.K)
    for x, y in zip(pose_fields(ref), pose_fields(got)):
        assert torch.equal(x, y.detach())
    # refine=False: the initialiser's pose is no optimum; the implicit path refuses it, so
    # the entry point keeps the traced path (finite gradients, no error)
    with pytest.raises(gv.OptionError, match="refine"):
        implicit.pose_with_grad(gv.estimate_absolute_pose, gv.refine_absolute_pose,
                                t64(q.points2d), t64(q.points3d), q.K, refine=False)
    u = t64(q.points2d)
    gv.estimate_absolute_pose(u, t64(q.points3d), q.K, refine=False).translation.sum().backward()
    assert torch.isfinite(u.grad).all()


# ------------------------------------------------------------------------------------------
# RANSAC: gradient of the final fit on the selected inliers
# ------------------------------------------------------------------------------------------
def test_ransac_rigid_gradcheck():
    p = make_3d3d(2, 12, noise=0.01, outlier_ratio=0.25, seed=15)
    opts = gv.RansacOptions(threshold=0.1, seed=0)
    a, b = t64(p.src), t64(p.dst)
    e = ga.estimate_rigid(a, b, ransac=opts)
    assert bool(e.success.all())
    assert np.array_equal(e.inliers.cpu().numpy(), p.inlier_mask)
    assert gradcheck(lambda a, b: _no_scale(ga.estimate_rigid(a, b, ransac=opts))[:2], (a, b))
    f = lambda a, b: (lambda e: (e.rotor.components,))(ga.estimate_rotation(a, b, ransac=opts))  # noqa: E731
    assert gradcheck(f, (a, b))


def test_ransac_pnp_gradcheck():
    q = make_absolute_pose(2, 12, pixel_noise=0.5, outlier_ratio=0.25, seed=16)
    opts = gv.RansacOptions(threshold=4.0, seed=0)
    u, X = t64(q.points2d), t64(q.points3d)
    e = ga.estimate_absolute_pose(u, X, q.K, ransac=opts)
    assert bool(e.success.all())
    ref = gv.estimate_absolute_pose(q.points2d, q.points3d, q.K, ransac=opts)
    np.testing.assert_allclose(e.translation.detach().cpu().numpy(), ref.translation, atol=1e-6)
    f = lambda u, X: pose_fields(ga.estimate_absolute_pose(u, X, q.K, ransac=opts))[:2]  # noqa: E731
    assert gradcheck(f, (u, X), atol=1e-5)


# ------------------------------------------------------------------------------------------
# camera model
# ------------------------------------------------------------------------------------------
def test_camera_project_unproject_gradcheck():
    cam = gv.Camera(fx=500.0, fy=520.0, cx=320.0, cy=240.0, k1=-0.1, k2=0.02, p1=1e-3,
                    p2=-2e-3, k3=1e-3)
    rng = np.random.default_rng(6)
    X = t64(rng.uniform(-1, 1, (5, 3)) + [0, 0, 4])
    assert gradcheck(lambda x: cam.project(x), (X,))
    px = t64(cam.project(X.detach().cpu().numpy()))
    assert gradcheck(lambda p: cam.unproject(p, tolerance_px=1e-13), (px,))


def test_autograd_project_matches_camera_and_gradchecks_intrinsics():
    q = make_absolute_pose(1, 6, seed=17, dist=[-0.1, 0.02, 0.001, -0.002, 0.001, 0.01, 0.0, 0.0])
    cam = gv.Camera.from_matrix(q.K, q.dist)
    rng = np.random.default_rng(7)
    X = rng.uniform(-1, 1, (6, 3)) + [0, 0, 4]
    np.testing.assert_allclose(ga.project(torch.tensor(X), cam).numpy(), cam.project(X),
                               rtol=0, atol=1e-10)
    f = lambda X, K, d: ga.project(X, K, d)  # noqa: E731
    assert gradcheck(f, (t64(X), t64(q.K), t64(q.dist)))


# ------------------------------------------------------------------------------------------
# torch.func.vmap: a clear error (the estimators are batched themselves)
# ------------------------------------------------------------------------------------------
def test_vmap_raises_a_clear_error():
    p = make_3d3d(3, 6, seed=18)
    a, b = torch.tensor(p.src, device=DEV), torch.tensor(p.dst, device=DEV)
    with pytest.raises(gv.OptionError, match="vmap"):
        torch.func.vmap(lambda x, y: gv.estimate_rigid(x, y).rotor.components)(a, b)
    q = make_absolute_pose(2, 8, seed=19)
    u, X = torch.tensor(q.points2d, device=DEV), torch.tensor(q.points3d, device=DEV)
    init = (torch.tensor([1.0, 0, 0, 0], device=DEV), torch.tensor([0.0, 0, 5], device=DEV))
    with pytest.raises(gv.OptionError, match="stack the problems"):
        torch.func.vmap(lambda x, y: gv.refine_absolute_pose(x, y, q.K, init).translation)(u, X)


def test_thin_prism_projection_and_tilt_rejected():
    cam = gv.Camera(fx=500.0, fy=520.0, cx=320.0, cy=240.0, k1=-0.1, p1=1e-3, s1=2e-3,
                    s2=-1e-3, s3=1e-3, s4=5e-4)
    X = np.random.default_rng(8).uniform(-1, 1, (6, 3)) + [0, 0, 4]
    np.testing.assert_allclose(ga.project(torch.tensor(X), cam).numpy(), cam.project(X),
                               rtol=0, atol=1e-10)
    tilted = gv.Camera(fx=500.0, fy=500.0, cx=320.0, cy=240.0, tau_x=0.01)
    with pytest.raises(gv.OptionError, match="tilt"):
        ga.project(torch.tensor(X), tilted)
