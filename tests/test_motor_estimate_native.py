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


@pytest.mark.parametrize("ransac", [None, "ransac"])
def test_native_call_makes_no_numpy_pass_and_normalises_raw_primitives(ransac):
    """float64 numpy inputs: the value checks and the normalisation of raw lines (d, m not
    unit / not orthogonal) and planes (|n| != 1) run in the native input pass
    (``motor_prepare``): no numpy pass over the primitives, and the result is the
    reference's (which normalises through Line / Plane)."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).parent))
    from test_native_pnp import _numpy_passes

    rng = np.random.default_rng(31)
    M = _motor(rng)
    n = 60
    sc = _scene(rng, M, noise=1e-3, n=(n, n, n, n))
    raw_l = [np.concatenate([3.0 * L.components[..., :3], 3.0 * L.components[..., 3:] + 0.5 * L.components[..., :3]],
                            -1) for L in (sc["lines"][0], sc["lines"][1])]
    raw_p = [2.5 * P.components for P in (sc["planes"][0], sc["planes"][1])]
    w = {"points": rng.uniform(0.5, 1.5, n), "lines": rng.uniform(0.5, 1.5, n)}
    opts = gv.RansacOptions(threshold=0.05, seed=3) if ransac else None
    kw = dict(points=sc["points"], lines=tuple(raw_l), planes=tuple(raw_p), weights=w, ransac=opts)
    fast, ref = _both(**kw)
    assert bool(fast.success)
    _same(fast, ref, atol=1e-8, cost_atol=1e-10)
    np.testing.assert_array_equal(np.asarray(fast.inliers.lines), np.asarray(ref.inliers.lines))
    assert _numpy_passes(lambda: gv.estimate_motor(**kw), n) == []


@pytest.mark.parametrize("case", ["nan_src", "inf_dst", "zero_direction", "zero_normal", "negative_weight",
                                  "nan_weight"])
def test_native_input_pass_raises_the_reference_error(case):
    from gavision.errors import NonFiniteError, NotUnitError, OptionError

    rng = np.random.default_rng(32)
    M = _motor(rng)
    sc = _scene(rng, M, n=(8, 8, 8, 8))
    L0, L1 = (np.array(L.components) for L in sc["lines"])
    P0, P1 = (np.array(P.components) for P in sc["planes"])
    x0, x1 = (np.array(v) for v in sc["points"])
    w = {"lines": np.ones(8)}
    err, name = {"nan_src": (NonFiniteError, "points\\[0\\]"), "inf_dst": (NonFiniteError, "lines\\[1\\]"),
                 "zero_direction": (NotUnitError, "zero"), "zero_normal": (NotUnitError, "zero"),
                 "negative_weight": (OptionError, "weights\\['lines'\\]"),
                 "nan_weight": (NonFiniteError, "weights\\['lines'\\]")}[case]
    if case == "nan_src":
        x0[2, 1] = np.nan
    elif case == "inf_dst":
        L1[3, 4] = np.inf
    elif case == "zero_direction":
        L0[1, :3] = 0.0
    elif case == "zero_normal":
        P1[5, :3] = 0.0
    elif case == "negative_weight":
        w["lines"][4] = -1.0
    else:
        w["lines"][4] = np.nan
    kw = dict(points=(x0, x1), lines=(L0, L1), planes=(P0, P1), weights=w)
    with pytest.raises(err, match=name):
        gv.estimate_motor(**kw)
    dispatch.set_native_enabled(False)
    try:
        with pytest.raises(err, match=name):
            gv.estimate_motor(**kw)
    finally:
        dispatch.set_native_enabled(True)
