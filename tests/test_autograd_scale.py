"""gavision.autograd at every scene scale: float32 gradients agree with float64 ones (on the
same float32 inputs) to float32 precision, whatever the unit (um, mm, m, km) and at offsets
of 1e3 - 1e6 times the spread; float64 gradients agree with central finite differences; the
real chessboard of the issue (25 mm squares, |t| ~ 350 mm, 0.5 px noise); degenerate
problems give finite gradients; half-precision tensors are refused by name.

The backward works in normalised scene units (centroid, power-of-two spread) with a
unit-free regularisation, so none of these depends on the unit; the limits are the
forward's own (documented where a case is left out)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")

import gavision as gv  # noqa: E402
from data_synth import make_3d3d, make_absolute_pose  # noqa: E402
from gavision import autograd as ga  # noqa: E402
from gavision.errors import DTypeError  # noqa: E402
from gavision.status import Status  # noqa: E402

DEV = os.environ.get("GAVISION_TEST_DEVICE", "cpu")
UNITS = {"um": 1e-6, "mm": 1e-3, "m": 1.0, "km": 1e3}
DATA = Path(__file__).resolve().parents[1] / "examples" / "data"
TOL32 = 1e-3  # float32 vs float64, relative to the gradient's norm
TOLFD = 1e-5  # float64 vs central differences, relative to the gradient's norm


def _grads(fn, inputs, dtype):
    """Gradients of the scalar fn(*tensors) w.r.t. every input, at the float32-rounded
    inputs held in ``dtype`` (so both dtypes differentiate the same numbers)."""
    xs = [torch.tensor(np.asarray(x, dtype=np.float32), dtype=dtype, device=DEV,
                       requires_grad=True) for x in inputs]
    out = fn(*xs)
    grads = torch.autograd.grad(out, xs, allow_unused=True)
    return [torch.zeros_like(x) if g is None else g for x, g in zip(xs, grads)]


def _agreement(fn, inputs):
    """max over the inputs of |g32 - g64| / |g64| (the float64 gradient must be finite and
    non-zero, the float32 one finite)."""
    g32 = _grads(fn, inputs, torch.float32)
    g64 = _grads(fn, inputs, torch.float64)
    worst = 0.0
    for a, b in zip(g32, g64):
        assert torch.isfinite(a).all() and torch.isfinite(b).all()
        nb = float(b.norm())
        if nb == 0.0:
            continue
        worst = max(worst, float((a.double() - b).norm()) / nb)
    assert any(float(b.norm()) > 0 for b in g64), "the loss does not depend on the inputs"
    return worst


def _scene(unit, offset, seed=1, scale=False):
    p = make_3d3d(3, 25, noise=0.01, seed=seed, scale_range=(0.5, 2.0) if scale else (1.0, 1.0))
    spread = float(np.std(p.src))
    shift = offset * spread * np.array([1.0, -0.7, 0.4])
    return (p.src + shift) * unit, (p.dst + shift) * unit


def _rot_loss(e):
    return e.rotor.components[..., 1:].sum()


# ------------------------------------------------------------------------------------------
# 3D-3D: rotation, rigid, similarity, refine_rigid
# ------------------------------------------------------------------------------------------
@pytest.mark.parametrize("unit", list(UNITS))
@pytest.mark.parametrize("offset", [0.0, 1e3, 1e6])
@pytest.mark.parametrize("what", ["rotor", "translation", "scale", "rmse"])
@pytest.mark.parametrize("scale", [False, True])
def test_rigid_float32_matches_float64_at_every_scale(unit, offset, what, scale):
    if what == "scale" and not scale:
        pytest.skip("rigid: scale is the constant 1")
    u = UNITS[unit]
    a, b = _scene(u, offset, scale=scale)
    w = np.random.default_rng(0).uniform(0.5, 1.0, a.shape[:-1])

    def loss(a, b, w):
        e = ga.estimate_rigid(a, b, w, scale=scale)
        return {"rotor": _rot_loss(e), "translation": e.translation.sum(),
                "scale": e.scale.sum(), "rmse": e.rmse.sum()}[what]

    assert _agreement(loss, [a, b, w]) <= TOL32


@pytest.mark.parametrize("unit", list(UNITS))
def test_rotation_float32_matches_float64_at_every_scale(unit):
    # estimate_rotation is about the origin (no centring): an offset is a different,
    # nearly degenerate problem, so only the unit varies here
    a, b = _scene(UNITS[unit], 0.0)
    w = np.random.default_rng(1).uniform(0.5, 1.0, a.shape[:-1])
    def f(a, b, w):
        e = ga.estimate_rotation(a, b, w)
        return _rot_loss(e) + e.rmse.sum() / UNITS[unit]

    assert _agreement(f, [a, b, w]) <= TOL32


@pytest.mark.parametrize("unit", list(UNITS))
@pytest.mark.parametrize("offset", [0.0, 1e3, 1e6])
@pytest.mark.parametrize("loss", ["l2", "cauchy"])
def test_refine_rigid_float32_matches_float64_at_every_scale(unit, offset, loss):
    if loss == "cauchy" and offset == 1e6:
        # float32 at 1e6 x the spread rounds the points by 1/16 of it, more than the
        # Cauchy scale here: the float32 IRLS forward stops at another iterate
        pytest.skip("float32 forward limit (points rounded beyond the loss scale)")
    u = UNITS[unit]
    a, b = _scene(u, offset, seed=2, scale=True)

    def f(a, b):
        e = ga.refine_rigid(a, b, loss=loss, loss_scale=0.05 * u, scale=True,
                            max_iterations=200)
        return _rot_loss(e) + e.translation.sum() / u + e.scale.sum()

    assert _agreement(f, [a, b]) <= TOL32


# ------------------------------------------------------------------------------------------
# absolute pose
# ------------------------------------------------------------------------------------------
def _pnp_scene(unit, offset, seed=3):
    q = make_absolute_pose(3, 30, pixel_noise=0.5, seed=seed)
    spread = float(np.std(q.points3d))
    return q, (q.points3d + offset * spread * np.array([0.3, -1.0, 0.6])) * unit


# world offsets up to 1e2 x the spread: beyond, the float32 *forward* pose itself differs
# from the float64 one (5e-4 rad at 1e3 x), which no backward can undo
@pytest.mark.parametrize("unit", list(UNITS))
@pytest.mark.parametrize("offset", [0.0, 10.0, 1e2])
def test_pnp_float32_matches_float64_at_every_scale(unit, offset):
    q, X = _pnp_scene(UNITS[unit], offset)
    for what in ("rotor", "translation"):
        def f(u, X, what=what):
            e = ga.estimate_absolute_pose(u, X, q.K)
            return _rot_loss(e) if what == "rotor" else e.translation.sum()

        assert _agreement(f, [q.points2d, X]) <= TOL32


@pytest.mark.parametrize("unit", ["mm", "km"])
def test_refine_absolute_pose_float32_matches_float64(unit):
    q, X = _pnp_scene(UNITS[unit], 10.0, seed=4)
    init = gv.estimate_absolute_pose(q.points2d, X, q.K)

    def f(u, X):
        e = ga.refine_absolute_pose(u, X, q.K, (init.rotor.components, init.translation),
                                    loss="huber", loss_scale=1.0)
        return _rot_loss(e) + e.translation.sum() / UNITS[unit]

    assert _agreement(f, [q.points2d, X]) <= TOL32


def _chessboard():
    cv2 = pytest.importorskip("cv2")
    gray = cv2.imread(str(DATA / "left01.jpg"), cv2.IMREAD_GRAYSCALE)
    if gray is None:
        pytest.skip("examples/data/left01.jpg not readable")
    found, corners = cv2.findChessboardCorners(gray, (9, 6))
    assert found
    corners = cv2.cornerSubPix(gray, corners, (11, 11), (-1, -1),
                               (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 30, 1e-3))
    obj = np.zeros((54, 3))
    obj[:, :2] = np.mgrid[0:9, 0:6].T.reshape(-1, 2) * 25.0  # mm
    # the OpenCV sample's calibration (stereo_calib of left*.jpg)
    K = np.array([[536.07, 0.0, 342.37], [0.0, 536.02, 235.54], [0.0, 0.0, 1.0]])
    px = corners.reshape(-1, 2).astype(np.float64)
    px = px + np.random.default_rng(0).normal(scale=0.5, size=px.shape)
    return px, obj, K


@pytest.mark.parametrize("unit", [1.0, 1e-3])  # mm (the issue's failing case), m
def test_chessboard_issue_case(unit):
    px, obj, K = _chessboard()
    X = obj * unit
    est = gv.estimate_absolute_pose(px, X, K)
    assert bool(est.success) and 250 < np.linalg.norm(est.translation) / unit < 450
    # the issue's call: estimate_absolute_pose(u32, X32.requires_grad_(), K).translation.sum()
    f = lambda u, X: ga.estimate_absolute_pose(u, X, K).translation.sum()
    assert _agreement(f, [px, X]) <= TOL32
    g = lambda u, X: _rot_loss(ga.estimate_absolute_pose(u, X, K))
    assert _agreement(g, [px, X]) <= TOL32


# ------------------------------------------------------------------------------------------
# float64 against central differences (forward values, no autograd), at each unit
# ------------------------------------------------------------------------------------------
def _fd_check(fn, x, h):
    """Analytic gradient of the scalar fn w.r.t. the float64 tensor x against fourth-order
    central differences of step h (a step large enough that the iterative forwards' own
    convergence noise, ~1e-10 relative, does not show); error relative to the gradient's
    norm."""
    xt = torch.tensor(x, dtype=torch.float64, device=DEV, requires_grad=True)
    (g,) = torch.autograd.grad(fn(xt), xt)
    flat = np.array(x, dtype=np.float64).ravel()
    fd = np.empty_like(flat)
    with torch.no_grad():
        for i in range(flat.size):
            vals = []
            for k in (2, 1, -1, -2):
                xk = flat.copy()
                xk[i] += k * h
                vals.append(float(fn(torch.tensor(xk.reshape(np.shape(x)), device=DEV))))
            fd[i] = (-vals[0] + 8 * vals[1] - 8 * vals[2] + vals[3]) / (12 * h)
    g = g.cpu().numpy().ravel()
    return float(np.linalg.norm(g - fd) / np.linalg.norm(g))


@pytest.mark.parametrize("unit", list(UNITS))
def test_float64_gradients_match_central_differences(unit):
    u = UNITS[unit]
    a, b = _scene(u, 1e3, seed=5, scale=True)
    a, b = a[:1, :8], b[:1, :8]
    bt = torch.tensor(b, device=DEV)
    h = 1e-3 * float(np.std(a - a.mean(-2, keepdims=True)))

    def sim(x):
        e = ga.estimate_rigid(x, bt, scale=True)
        return _rot_loss(e) + e.translation.sum() / u + e.scale.sum() + e.rmse.sum() / u

    assert _fd_check(sim, a, h) <= TOLFD

    def ref(x):
        e = ga.refine_rigid(x, bt, loss="cauchy", loss_scale=0.05 * u, scale=True,
                            max_iterations=500, tolerance=1e-15)
        return _rot_loss(e) + e.translation.sum() / u

    assert _fd_check(ref, a, h) <= TOLFD



def _pnp_refine_grad(u, X1, u1, K):
    init = gv.estimate_absolute_pose(u1, X1, K)
    ut = torch.tensor(u1, device=DEV)

    def pnp(x):
        e = ga.refine_absolute_pose(ut, x, K, (init.rotor.components, init.translation),
                                    loss="l2", max_iterations=200, tolerance=1e-15)
        return _rot_loss(e) + e.translation.sum() / u

    return pnp


@pytest.mark.parametrize("unit", list(UNITS))
def test_float64_pnp_gradient_central_differences_and_unit_equivariance(unit):
    u = UNITS[unit]
    q, X = _pnp_scene(1.0, 10.0, seed=6)
    X1, u1 = X[:1, :8], q.points2d[:1, :8]
    hx = 1e-3 * float(np.std(q.points3d))
    if unit in ("mm", "m"):
        # the LM forward's stopping test is not unit-free (its converged translation moves
        # by ~1e-8 relative between m and km), which only finite differences see: compare
        # with them where the forward converges to 1e-10, and elsewhere check that the
        # gradient is the metre one, rescaled
        assert _fd_check(_pnp_refine_grad(u, X1 * u, u1, q.K), X1 * u, hx * u) <= TOLFD
    grads = []
    for v in (1.0, u):
        xt = torch.tensor(X1 * v, device=DEV, requires_grad=True)
        (g,) = torch.autograd.grad(_pnp_refine_grad(v, X1 * v, u1, q.K)(xt), xt)
        grads.append(g * v)
    assert float((grads[1] - grads[0]).norm() / grads[0].norm()) <= 1e-6


# ------------------------------------------------------------------------------------------
# bad input
# ------------------------------------------------------------------------------------------
@pytest.mark.parametrize("unit", ["um", "km"])
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_degenerate_gives_finite_gradient_and_failure(unit, dtype):
    u = UNITS[unit]
    line = np.array([0.3, -0.5, 0.8])
    src = np.linspace(-1.0, 1.0, 7)[:, None] * line * u
    dst = src[:, [1, 2, 0]]
    a = torch.tensor(src + 1e3 * u, dtype=dtype, device=DEV, requires_grad=True)
    b = torch.tensor(dst + u, dtype=dtype, device=DEV, requires_grad=True)
    a0 = torch.tensor(src, dtype=dtype, device=DEV, requires_grad=True)
    b0 = torch.tensor(dst, dtype=dtype, device=DEV, requires_grad=True)
    for fit in (lambda: ga.estimate_rigid(a, b), lambda: ga.estimate_rigid(a, b, scale=True),
                lambda: ga.estimate_rotation(a0, b0)):
        e = fit()
        assert int(e.status) == int(Status.DEGENERATE) and not bool(e.success)
        rot = not hasattr(e, "translation")
        g = torch.autograd.grad(_rot_loss(e) + e.rmse.sum()
                                + (0 if rot else e.translation.sum()),
                                (a0, b0) if rot else (a, b))
        assert all(torch.isfinite(x).all() for x in g)
    # coincident points: nothing to fit, finite (zero) gradient
    z = torch.zeros((5, 3), dtype=dtype, device=DEV, requires_grad=True)
    e = ga.estimate_rigid(z, z + 1.0)
    assert not bool(e.success)
    (gz,) = torch.autograd.grad(_rot_loss(e) + e.translation.sum(), z)
    assert torch.isfinite(gz).all()


@pytest.mark.parametrize("half", [torch.float16, torch.bfloat16])
def test_half_precision_refused_by_name(half):
    p = make_3d3d(1, 6, seed=7)
    a = torch.tensor(p.src[0], device=DEV).to(half).requires_grad_(True)
    b = torch.tensor(p.dst[0], device=DEV)
    with pytest.raises(DTypeError, match="src"):
        ga.estimate_rigid(a, b)
    with pytest.raises(DTypeError, match="dst"):
        gv.estimate_rotation(b, a.detach())
    q = make_absolute_pose(1, 8, seed=8)
    u = torch.tensor(q.points2d[0], device=DEV).to(half)
    with pytest.raises(DTypeError, match="points2d"):
        ga.estimate_absolute_pose(u, torch.tensor(q.points3d[0], device=DEV), q.K)
