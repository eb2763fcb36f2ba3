"""Gradients of estimate_relative_pose and estimate_homography (implicit function theorem at
the refinement's optimum, gavision.optim.implicit_two_view): torch's gradcheck and central
differences (float64) on noise-free scenes, where the forward's LM reaches its optimum to
rounding (with noise its stopping tolerance makes the finite differences, not the
gradient, noisy: there the check is at a wider step and tolerance); float32 against float64
gradients at several pixel units and offsets; zero, finite gradients for failed problems;
refine=False refused."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")

import gavision as gv  # noqa: E402
from gavision.errors import OptionError  # noqa: E402

K = np.array([[500.0, 0.0, 320.0], [0.0, 510.0, 240.0], [0.0, 0.0, 1.0]])


def _two_views(batch, n, noise=0.0, seed=0):
    """Normalised points (z = 1 dropped) of random scenes in front of two cameras."""
    rng = np.random.default_rng(seed)
    X1 = rng.uniform(-1, 1, (batch, n, 3)) + [0.0, 0.0, 6.0]
    R = gv.Rotor.from_rotvec(rng.normal(0, 0.2, (batch, 1, 3)))
    t = rng.normal(0, 1, (batch, 1, 3))
    t /= np.linalg.norm(t, axis=-1, keepdims=True)
    X2 = np.asarray(R.apply(X1)) + t
    x1, x2 = X1[..., :2] / X1[..., 2:], X2[..., :2] / X2[..., 2:]
    return (x1 + noise * rng.standard_normal(x1.shape),
            x2 + noise * rng.standard_normal(x2.shape))


def _pixels(x, k=K):
    return x @ k[:2, :2].T + k[:2, 2]


def _plane_pair(batch, n, noise=0.0, seed=0, unit=1.0, offset=0.0):
    rng = np.random.default_rng(seed)
    p1 = rng.uniform(0, 640, (batch, n, 2))
    H = np.array([[1.1, 0.05, 10.0], [-0.03, 0.95, 5.0], [1e-4, -2e-4, 1.0]])
    q = np.concatenate([p1, np.ones_like(p1[..., :1])], -1) @ H.T
    p2 = q[..., :2] / q[..., 2:] + noise * rng.standard_normal(p1.shape)
    return p1 * unit + offset, p2 * unit + offset


def _jacobian_error(fn, inputs, eps):
    """|J_autograd - J_central| / |J_central| (Frobenius) over every input."""
    xs = [torch.tensor(x, dtype=torch.float64) for x in inputs]
    flat = lambda *a: torch.cat([o.reshape(-1) for o in fn(*a)])  # noqa: E731
    an = torch.autograd.functional.jacobian(flat, tuple(xs))
    worst = 0.0
    for i, x in enumerate(xs):
        cols = []
        for j in range(x.numel()):
            args = [y.clone() for y in xs]
            args[i].view(-1)[j] += eps
            fp = flat(*args)
            args[i].view(-1)[j] -= 2 * eps
            fm = flat(*args)
            cols.append((fp - fm) / (2 * eps))
        fd = torch.stack(cols, -1)
        assert torch.isfinite(an[i]).all()
        worst = max(worst, float((an[i].reshape(fd.shape) - fd).norm() / fd.norm()))
    return worst


def _rel_fields(e, cost=True):
    out = (e.rotor.components, e.translation, e.essential_matrix)
    return out + (e.cost,) if cost else out


# ------------------------------------------------------------------------------------------
# relative pose
# ------------------------------------------------------------------------------------------
def test_relative_pose_gradcheck_normalised_points():
    x1, x2 = _two_views(2, 10)
    a = torch.tensor(x1, requires_grad=True)
    b = torch.tensor(x2, requires_grad=True)
    f = lambda a, b: _rel_fields(gv.estimate_relative_pose(a, b, None), cost=False)  # noqa: E731
    # eps 1e-5: the forward is converged to ~1e-10, which at eps 1e-6 puts ~1e-4 of noise
    # into the central differences (truncation error at 1e-5 is ~1e-10)
    assert torch.autograd.gradcheck(f, (a, b), eps=1e-5, atol=1e-5, rtol=1e-3)


@pytest.mark.parametrize("camera", ["K", "distorted"])
def test_relative_pose_pixels_match_central_differences(camera):
    x1, x2 = _two_views(2, 12, seed=1)
    if camera == "K":
        cam, u1, u2 = K, _pixels(x1), _pixels(x2)
    else:
        cam = gv.Camera(fx=500, fy=510, cx=320, cy=240, k1=-0.1, k2=0.02, p1=1e-3, p2=-5e-4)
        h = lambda x: np.asarray(cam.project(np.concatenate([x, np.ones_like(x[..., :1])], -1)))  # noqa: E731
        u1, u2 = h(x1), h(x2)
    f = lambda a, b: _rel_fields(gv.estimate_relative_pose(a, b, cam), cost=False)  # noqa: E731
    assert _jacobian_error(f, (u1, u2), 1e-4) <= 1e-5


def test_relative_pose_noisy_with_cost():
    # 0.5 px noise: the LM stops on a relative cost tolerance, so central differences carry
    # its noise divided by the step; a wider step keeps it below the tolerance
    x1, x2 = _two_views(2, 12, noise=1e-3, seed=2)
    f = lambda a, b: _rel_fields(gv.estimate_relative_pose(a, b, K))  # noqa: E731
    assert _jacobian_error(f, (_pixels(x1), _pixels(x2)), 5e-3) <= 1e-4


def test_relative_pose_ransac_gradient():
    # 25 % gross outliers: the gradient is that of the robust refinement on RANSAC's
    # support, which excludes them (their gradient is zero)
    x1, x2 = _two_views(1, 24, seed=3)
    rng = np.random.default_rng(3)
    x2[:, :6] = rng.uniform(-0.3, 0.3, (1, 6, 2))
    u1, u2 = _pixels(x1), _pixels(x2)
    opts = {"seed": 5, "threshold": 1.0}
    f = lambda a, b: _rel_fields(gv.estimate_relative_pose(a, b, K, ransac=opts), cost=False)  # noqa: E731
    assert _jacobian_error(f, (u1, u2), 1e-4) <= 1e-5
    b = torch.tensor(u2, requires_grad=True)
    e = gv.estimate_relative_pose(torch.tensor(u1), b, K, ransac=opts)
    assert bool(e.success.all())
    assert not bool(e.inliers[0, :6].any())
    e.rotor.components.sum().backward()
    assert float(b.grad[0, :6].abs().max()) == 0.0
    assert float(b.grad[0, 6:].abs().max()) > 0.0


# (at small units the forward's default 1 px threshold exceeds the scene's parallax)
@pytest.mark.parametrize("unit", [1.0, 10.0, 1e3])
def test_relative_pose_float32_matches_float64(unit):
    # pixels in another unit: K and the points scale together (the normalised points, and
    # so the pose, do not change; the gradients scale by 1 / unit)
    x1, x2 = _two_views(2, 15, noise=1e-3, seed=4)
    k = K.copy()
    k[:2] *= unit
    u1, u2 = (np.asarray(_pixels(x, k), np.float32) for x in (x1, x2))
    grads = {}
    for dt in (torch.float32, torch.float64):
        a = torch.tensor(u1, dtype=dt, requires_grad=True)
        b = torch.tensor(u2, dtype=dt, requires_grad=True)
        e = gv.estimate_relative_pose(a, b, k)
        assert e.rotor.components.dtype == dt and bool(e.success.all())
        (e.rotor.components[..., 1:].sum() + e.translation.sum() + e.cost.sum() / unit).backward()
        grads[dt] = (a.grad, b.grad)
    for g32, g64 in zip(grads[torch.float32], grads[torch.float64]):
        assert g32.dtype == torch.float32 and torch.isfinite(g32).all()
        assert float((g32.double() - g64).norm() / g64.norm()) <= 1e-3


def test_relative_pose_failed_problem_gets_zero_finite_gradient():
    x1, x2 = _two_views(2, 10, seed=6)
    x2[1] = x1[1]  # no motion at all: not OK (pure rotation / degenerate)
    a = torch.tensor(_pixels(x1), requires_grad=True)
    e = gv.estimate_relative_pose(a, torch.tensor(_pixels(x2)), K)
    assert bool(e.success[0]) and not bool(e.success[1])
    (e.rotor.components.sum() + e.translation.sum() + e.cost.sum()).backward()
    assert torch.isfinite(a.grad).all()
    assert float(a.grad[1].abs().max()) == 0.0 and float(a.grad[0].abs().max()) > 0.0


def test_values_unchanged_and_refine_false_refused():
    x1, x2 = _two_views(2, 10, noise=1e-3, seed=6)
    u1, u2 = _pixels(x1), _pixels(x2)
    plain = gv.estimate_relative_pose(torch.tensor(u1), torch.tensor(u2), K)
    diff = gv.estimate_relative_pose(torch.tensor(u1, requires_grad=True), torch.tensor(u2), K)
    assert torch.allclose(plain.rotor.components, diff.rotor.components.detach(), atol=1e-12)
    assert torch.allclose(plain.translation, diff.translation.detach(), atol=1e-12)
    assert torch.equal(plain.status, diff.status)
    with pytest.raises(OptionError, match="refine"):
        gv.estimate_relative_pose(torch.tensor(u1, requires_grad=True), torch.tensor(u2), K,
                                  refine=False)
    with pytest.raises(OptionError, match="refine"):
        gv.estimate_homography(torch.tensor(u1, requires_grad=True), torch.tensor(u2),
                               refine=False)


# ------------------------------------------------------------------------------------------
# homography
# ------------------------------------------------------------------------------------------
def test_homography_gradcheck():
    p1, p2 = _plane_pair(2, 8, noise=0.3, seed=7)
    a = torch.tensor(p1, requires_grad=True)
    b = torch.tensor(p2, requires_grad=True)
    f = lambda a, b: (lambda e: (e.matrix, e.cost))(gv.estimate_homography(a, b))  # noqa: E731
    assert torch.autograd.gradcheck(f, (a, b), eps=1e-4, atol=1e-6, rtol=1e-3)


def test_homography_ransac_matches_central_differences():
    p1, p2 = _plane_pair(1, 30, noise=0.3, seed=8)
    p2[:, :7] += np.random.default_rng(8).uniform(40, 80, (1, 7, 2))
    opts = {"seed": 2}
    f = lambda a, b: (lambda e: (e.matrix, e.cost))(gv.estimate_homography(a, b, ransac=opts))  # noqa: E731
    assert _jacobian_error(f, (p1, p2), 1e-4) <= 1e-5
    b = torch.tensor(p2, requires_grad=True)
    e = gv.estimate_homography(torch.tensor(p1), b, ransac=opts)
    assert not bool(e.inliers[0, :7].any())
    e.matrix.sum().backward()
    assert float(b.grad[0, :7].abs().max()) == 0.0


# refine_error="forward": the implicit backward at the forward-transfer optimum
def _forward_h(**kw):
    return lambda a, b: (lambda e: (e.matrix, e.cost))(  # noqa: E731
        gv.estimate_homography(a, b, refine_error="forward", **kw))


def test_forward_homography_gradcheck():
    """gradcheck in float64. The forward-transfer LM stops at a relative cost decrease of
    1e-12, which leaves up to ~1e-11 of |H| in H (6e-12 measured on this scene against
    scipy's least_squares polished to 1e-15); central differences at eps = 1e-4 px then
    carry ~1e-7 absolute noise, so eps = 1e-2 px: well above that noise, and small enough
    for the truncation error (O(eps^2), ~5e-6 relative here) to stay inside rtol."""
    p1, p2 = _plane_pair(2, 8, noise=0.3, seed=17)
    a = torch.tensor(p1, requires_grad=True)
    b = torch.tensor(p2, requires_grad=True)
    assert torch.autograd.gradcheck(_forward_h(), (a, b), eps=1e-2, atol=1e-6, rtol=1e-3)


def test_forward_homography_matches_central_differences_of_the_forward():
    """The finite-difference oracle is the non-differentiable forward itself (numpy / native
    LM on sum |x2 - pi(H x1)|^2); the symmetric optimum's Jacobian differs from it at this
    noise, so the test tells the two costs apart."""
    p1, p2 = _plane_pair(1, 12, noise=1.0, seed=18)
    assert _jacobian_error(_forward_h(), (p1, p2), 1e-2) <= 1e-4
    sym = lambda a, b: (lambda e: (e.matrix, e.cost))(gv.estimate_homography(a, b))  # noqa: E731
    a, b = torch.tensor(p1, requires_grad=True), torch.tensor(p2, requires_grad=True)
    jf = torch.autograd.functional.jacobian(lambda x, y: _forward_h()(x, y)[0], (a, b))
    js = torch.autograd.functional.jacobian(lambda x, y: sym(x, y)[0], (a, b))
    rel = float((jf[0] - js[0]).norm() / js[0].norm())
    assert rel > 1e-3  # different costs, different optima, different derivatives
    e = gv.estimate_homography(torch.tensor(p1), b, refine_error="forward")
    e.cost.sum().backward()
    assert torch.isfinite(b.grad).all() and float(b.grad.abs().max()) > 0


def test_forward_homography_ransac_matches_central_differences():
    p1, p2 = _plane_pair(1, 30, noise=0.3, seed=19)
    p2[:, :7] += np.random.default_rng(19).uniform(40, 80, (1, 7, 2))
    opts = {"seed": 2}
    assert _jacobian_error(_forward_h(ransac=opts), (p1, p2), 1e-2) <= 1e-4
    b = torch.tensor(p2, requires_grad=True)
    e = gv.estimate_homography(torch.tensor(p1), b, ransac=opts, refine_error="forward")
    assert not bool(e.inliers[0, :7].any())
    e.matrix.sum().backward()
    assert float(b.grad[0, :7].abs().max()) == 0.0


def test_forward_homography_values_equal_the_forward():
    p1, p2 = _plane_pair(2, 15, noise=0.5, seed=20)
    ref = gv.estimate_homography(p1, p2, refine_error="forward")
    e = gv.estimate_homography(torch.tensor(p1, requires_grad=True), torch.tensor(p2), refine_error="forward")
    np.testing.assert_allclose(e.matrix.detach().numpy(), ref.matrix, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(e.cost.detach().numpy(), ref.cost, rtol=1e-9)


@pytest.mark.parametrize("unit", [1e-3, 1.0, 1e3])
# offsets in image widths (at 1e3 widths the forward itself reports DEGENERATE)
@pytest.mark.parametrize("offset", [0.0, 100.0])
@pytest.mark.parametrize("refine_error", ["symmetric", "forward"])
def test_homography_float32_matches_float64(unit, offset, refine_error):
    if unit == 1e3 and offset > 0:
        # the forward's singular-value test runs on the pixel-unit H, whose entries then
        # span more than 1e12: it reports DEGENERATE in float64 too (a forward limit)
        pytest.skip("forward limit: estimate_homography's DEGENERATE test is not unit-free")
    p1, p2 = _plane_pair(2, 20, noise=0.3, seed=9, unit=unit, offset=offset * 640 * unit)
    p1, p2 = p1.astype(np.float32), p2.astype(np.float32)
    grads = {}
    for dt in (torch.float32, torch.float64):
        a = torch.tensor(p1, dtype=dt, requires_grad=True)
        b = torch.tensor(p2, dtype=dt, requires_grad=True)
        e = gv.estimate_homography(a, b, refine_error=refine_error)
        assert bool(e.success.all())
        (e.matrix[..., :2, :].sum() + e.cost.sum() / unit).backward()
        grads[dt] = (a.grad, b.grad)
    for g32, g64 in zip(grads[torch.float32], grads[torch.float64]):
        assert torch.isfinite(g32).all()
        assert float((g32.double() - g64).norm() / g64.norm()) <= 1e-3


def test_homography_failed_problem_gets_zero_finite_gradient():
    p1, p2 = _plane_pair(2, 8, noise=0.3, seed=10)
    p1[1, :, 1] = 2.0 * p1[1, :, 0] + 1.0  # collinear in both images: degenerate
    p2[1, :, 1] = 2.0 * p2[1, :, 0] + 1.0
    a = torch.tensor(p1, requires_grad=True)
    e = gv.estimate_homography(a, torch.tensor(p2))
    assert bool(e.success[0]) and not bool(e.success[1])
    (e.matrix.sum() + e.cost.sum()).backward()
    assert torch.isfinite(a.grad).all()
    assert float(a.grad[1].abs().max()) == 0.0 and float(a.grad[0].abs().max()) > 0.0


@pytest.mark.parametrize("half", ["float16", "bfloat16"])
def test_half_precision_refused_by_name(half):
    x1, x2 = _two_views(1, 10, seed=11)
    a = torch.tensor(_pixels(x1), dtype=getattr(torch, half), requires_grad=True)
    with pytest.raises(gv.errors.DTypeError, match="points1"):
        gv.estimate_relative_pose(a, torch.tensor(_pixels(x2), dtype=getattr(torch, half)), K)
    with pytest.raises(gv.errors.DTypeError, match="points1"):
        gv.estimate_homography(a, torch.tensor(_pixels(x2), dtype=getattr(torch, half)))
