"""The native estimate_motor (cpp/include/gavision/motor_estimate.h) against the array-API
reference of gavision.motor_estimation (native off): every mix of kinds, noise, robust
losses, weights, batches with broadcasting, huge offsets, hard angles, degeneracy."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import gavision as gv
from gavision import Line, Motor, Plane, Rotor, Status
from gavision.kernels import dispatch
from gavision.kernels import motor_native as nat

from conftest import both_paths

pytestmark = pytest.mark.skipif(not nat.available(), reason="compiled core not built")


def _motor(rng, shape=(), scale=3.0, angle=None):
    if angle is None:
        R = Rotor.from_quat(rng.normal(size=shape + (4,)))
    else:
        ax = rng.normal(size=shape + (3,))
        R = Rotor.from_rotvec(angle * ax / np.linalg.norm(ax, axis=-1, keepdims=True))
    return Motor.from_rotor_translation(R, scale * rng.normal(size=shape + (3,)))


def _scene(rng, M, shape=(), noise=0.0, offset=0.0, n=(6, 4, 4, 12)):
    Mb = M[..., None] if shape else M
    x = rng.normal(size=shape + (n[0], 3)) + offset
    L = Line.from_points(rng.normal(size=shape + (n[1], 3)) + offset, rng.normal(size=shape + (n[1], 3)) + offset)
    P = Plane.from_normal_offset(rng.normal(size=shape + (n[2], 3)), rng.normal(size=shape + (n[2],)) + offset)
    q = rng.normal(size=shape + (n[3], 3)) + offset
    Q = Plane.from_normal_offset(rng.normal(size=shape + (n[3], 3)), np.zeros(shape + (n[3],)))
    Q = Plane.from_normal_offset(Q.normal, np.sum(Q.normal * Mb.apply(q), -1))  # planes through M q
    return {"points": (x, Mb.apply(x) + noise * rng.normal(size=x.shape)),
            "lines": (L, Mb.apply(L)), "planes": (P, Mb.apply(P)), "point_to_plane": (q, Q)}


def _both(**kw):
    return both_paths(gv.estimate_motor, **kw)


def _same(fast, ref, atol=1e-9, cost_atol=1e-12):
    r, w = np.asarray(fast.rotor.components), np.asarray(ref.rotor.components)
    s = np.where(np.sum(r * w, -1, keepdims=True) < 0, -1.0, 1.0)
    np.testing.assert_allclose(r * s, w, atol=atol)
    np.testing.assert_allclose(fast.translation, ref.translation, atol=10 * atol)
    np.testing.assert_allclose(fast.motor.as_matrix(), ref.motor.as_matrix(), atol=10 * atol)
    np.testing.assert_allclose(fast.cost, ref.cost, rtol=1e-6, atol=cost_atol)
    np.testing.assert_allclose(fast.rmse, ref.rmse, rtol=1e-6, atol=np.sqrt(cost_atol))
    np.testing.assert_allclose(fast.conditioning, ref.conditioning, rtol=1e-6, atol=1e-12)
    np.testing.assert_array_equal(fast.status, ref.status)
    np.testing.assert_array_equal(fast.num_inliers, ref.num_inliers)
    for k in ("points", "lines", "planes", "point_to_plane"):
        np.testing.assert_array_equal(getattr(fast.inliers, k), getattr(ref.inliers, k))
        np.testing.assert_allclose(getattr(fast.weights, k), getattr(ref.weights, k), rtol=1e-6, atol=1e-12)
    assert np.all(np.abs(np.asarray(fast.num_iterations) - np.asarray(ref.num_iterations)) <= 1)


KIND_SETS = [("points",), ("lines",), ("planes",), ("point_to_plane",), ("points", "lines", "planes"),
             ("lines", "planes"), ("points", "point_to_plane"), ("points", "lines", "planes", "point_to_plane")]


@pytest.mark.parametrize("kinds", KIND_SETS)
def test_parity_every_mix(rng, kinds):
    M = _motor(rng, (3,))
    sc = _scene(rng, M, (3,), noise=0.01)
    fast, ref = _both(**{k: sc[k] for k in kinds})
    _same(fast, ref)
    if kinds != ("point_to_plane",):  # alone, it starts from the identity and may not converge
        assert np.all(fast.success)


@pytest.mark.parametrize("loss", ["huber", "cauchy"])
def test_parity_robust_and_weights(rng, loss):
    M = _motor(rng, (2,))
    sc = _scene(rng, M, (2,), noise=0.02)
    x, y = sc["points"]
    y = y.copy()
    y[:, 0] += 3.0  # a gross outlier
    w = {"points": rng.uniform(0.5, 2.0, size=(2, 6)), "lines": rng.uniform(0.0, 1.0, size=(4,))}
    fast = gv.estimate_motor(points=(x, y), lines=sc["lines"], planes=sc["planes"], weights=w, loss=loss,
                             loss_scale=0.05)
    dispatch.set_native_enabled(False)
    try:
        ref = gv.estimate_motor(points=(x, y), lines=sc["lines"], planes=sc["planes"], weights=w, loss=loss,
                                loss_scale=0.05)
    finally:
        dispatch.set_native_enabled(True)
    _same(fast, ref, atol=1e-8)
    assert not np.any(fast.inliers.points[:, 0])


@pytest.mark.parametrize("angle", [0.0, 1e-9, np.pi - 1e-7, np.pi])
def test_parity_hard_angles_and_offsets(rng, angle):
    M = _motor(rng, (), angle=angle)
    sc = _scene(rng, M, offset=1e3)
    fast, ref = _both(points=sc["points"], lines=sc["lines"], planes=sc["planes"])
    _same(fast, ref, atol=1e-8, cost_atol=1e-10)
    assert bool(fast.success)
    np.testing.assert_allclose(fast.motor.as_matrix(), M.as_matrix(), atol=1e-9)


def test_exact_and_broadcast_and_degenerate(rng):
    M = _motor(rng, (4,))
    sc = _scene(rng, M, (4,))
    L = sc["lines"]
    shared = (Line(L[0].components[0]), L[1])  # one src set shared by every problem
    fast, ref = _both(points=sc["points"], lines=(shared[0], M[:, None].apply(shared[0])))
    _same(fast, ref)
    np.testing.assert_allclose(fast.translation, M.translation, atol=1e-12)
    d = np.array([0.3, -0.2, 0.9])
    par = Line.from_point_direction(rng.normal(size=(4, 3)), np.broadcast_to(d, (4, 3)))
    fast, ref = _both(lines=(par, M[0].apply(par)))
    assert int(fast.status) == Status.DEGENERATE == int(ref.status)
    one = Plane.from_normal_offset(rng.normal(size=(1, 3)), [0.3])
    fast, ref = _both(planes=(one, M[0].apply(one)))
    assert int(fast.status) == Status.DEGENERATE == int(ref.status)


def test_torch_cpu_agrees_and_gradients_take_the_reference(rng):
    torch = pytest.importorskip("torch")
    M = _motor(rng)
    sc = _scene(rng, M, noise=0.01)
    x, y = sc["points"]
    L0, L1 = sc["lines"]
    fast = gv.estimate_motor(points=(x, y), lines=(L0, L1))
    tt = gv.estimate_motor(points=(torch.from_numpy(x), torch.from_numpy(y)),
                           lines=(torch.from_numpy(L0.components), torch.from_numpy(L1.components)))
    assert isinstance(tt.translation, torch.Tensor) and isinstance(tt.weights.points, torch.Tensor)
    np.testing.assert_allclose(tt.translation.numpy(), fast.translation, atol=1e-9)
    xg = torch.from_numpy(x).requires_grad_(True)  # gradients: the autograd reference
    tg = gv.estimate_motor(points=(xg, torch.from_numpy(y)), lines=(torch.from_numpy(L0.components),
                                                                    torch.from_numpy(L1.components)))
    tg.translation.sum().backward()
    assert xg.grad is not None and bool(torch.all(torch.isfinite(xg.grad)))
    np.testing.assert_allclose(tg.translation.detach().numpy(), fast.translation, atol=1e-9)


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), noise=st.sampled_from([0.0, 1e-3, 0.05]),
       mix=st.sampled_from(KIND_SETS[4:]), loss=st.sampled_from(["l2", "cauchy"]))
def test_parity_property(seed, noise, mix, loss):
    rng = np.random.default_rng(seed)
    M = _motor(rng, (2,))
    sc = _scene(rng, M, (2,), noise=noise)
    fast, ref = _both(**{k: sc[k] for k in mix}, loss=loss, loss_scale=0.1)
    np.testing.assert_array_equal(fast.status, ref.status)
    ok = np.asarray(fast.success)
    np.testing.assert_allclose(fast.motor.as_matrix()[ok], ref.motor.as_matrix()[ok], atol=1e-8)
