"""Parity of the C++ motor kernels (cpp/include/gavision/motor.h) with the array-API
reference kernels of gavision.motor, over the hard regimes."""

from __future__ import annotations

import numpy as np
import pytest

from gavision import Motor, Rotor
from gavision import motor as M
from gavision.kernels import motor_native as nat

pytestmark = pytest.mark.skipif(not nat.available(), reason="compiled core not built")


def _motors(rng, n, angle=None):
    if angle is None:
        R = Rotor.from_quat(rng.normal(size=(n, 4)))
    else:
        ax = rng.normal(size=(n, 3))
        R = Rotor.from_rotvec(angle * ax / np.linalg.norm(ax, axis=-1, keepdims=True))
    return Motor.from_rotor_translation(R, 10 * rng.normal(size=(n, 3))).components


@pytest.mark.parametrize("angle", [None, 0.0, 1e-9, 1e-3, 2e-3, np.pi - 1e-7, np.pi])
def test_parity_with_reference(rng, angle):
    a, b = _motors(rng, 300, angle), _motors(rng, 300)
    x = rng.normal(size=(300, 3)) * 5
    np.testing.assert_allclose(nat.mul(a, b), M._run(M._k_motor_mul_unit, (a, b), 8), atol=1e-12)
    np.testing.assert_allclose(nat.apply(a, x), M._run(M._k_apply_points, (a, x), 3), atol=1e-12)
    np.testing.assert_allclose(nat.translation(a), M._run(M._k_translation, (a,), 3), atol=1e-12)
    np.testing.assert_allclose(nat.log(a), M._run(M._k_motor_log, (a,), 6), atol=1e-10)
    bv = M._run(M._k_motor_log, (a,), 6)
    np.testing.assert_allclose(nat.exp(bv), M._run(M._k_motor_exp, (bv,), 8), atol=1e-12)


def test_broadcast_float32_and_fallback(rng):
    a, b = _motors(rng, 50), _motors(rng, 1)
    np.testing.assert_allclose(nat.mul(a, b[0]), M._run(M._k_motor_mul_unit, (a, b[0]), 8), atol=1e-12)
    got = nat.apply(a.astype(np.float32), rng.normal(size=(50, 3)).astype(np.float32))
    assert got.dtype == np.float32
    assert nat.mul(a, b.astype(np.float32)) is None  # mixed dtypes: the reference runs
    assert nat.mul(a.reshape(5, 10, 8), a[:5].reshape(5, 1, 8)) is None  # real broadcast
    # the public path gives the same either way
    m = Motor(a.reshape(5, 10, 8)) * Motor(a[:5].reshape(5, 1, 8))
    ref = M._run(M._k_motor_mul_unit, (a.reshape(5, 10, 8), a[:5].reshape(5, 1, 8)), 8)
    np.testing.assert_allclose(m.components, ref, atol=1e-12)


def test_point_to_plane_parity_with_reference(rng):
    from gavision import refine_point_to_plane
    from gavision.kernels import dispatch

    src = rng.normal(size=(3, 200, 3))
    Mt = Motor.from_rotor_translation(Rotor.from_rotvec(0.2 * rng.normal(size=(3, 3))), rng.normal(size=(3, 3)))
    dst = Mt[:, None].apply(src) + 0.01 * rng.normal(size=src.shape)
    nrm = rng.normal(size=src.shape)
    w = rng.uniform(0.5, 2.0, size=(3, 200))
    fast = refine_point_to_plane(src, dst, nrm, weights=w)
    dispatch.set_native_enabled(False)
    try:
        ref = refine_point_to_plane(src, dst, nrm, weights=w)
    finally:
        dispatch.set_native_enabled(True)
    np.testing.assert_allclose(fast.rotor.components, ref.rotor.components, atol=1e-12)
    np.testing.assert_allclose(fast.translation, ref.translation, atol=1e-12)
    np.testing.assert_allclose(fast.rmse, ref.rmse, rtol=1e-10)
    np.testing.assert_allclose(fast.conditioning, ref.conditioning, rtol=1e-8)
    np.testing.assert_array_equal(fast.status, ref.status)
    np.testing.assert_array_equal(fast.num_iterations, ref.num_iterations)
    # a degenerate problem (all normals parallel) is DEGENERATE on both paths
    par = np.broadcast_to([0.0, 0.0, 1.0], src.shape)
    assert np.all(refine_point_to_plane(src, dst, par).status == 1)
