"""MotorEstimate is a results.BatchResult: indexing (int, slice, mask, list), len,
iteration and to_dict, with the motor and the per-kind PrimitiveArrays indexed on the
batch axes; with and without RANSAC (nested report)."""

from __future__ import annotations

import numpy as np
import pytest

import gavision as gv
from gavision import Line, Motor, Plane, RansacOptions, Rotor
from gavision.results import BatchResult, MotorEstimate, PrimitiveArrays


def _problems(rng, B=4):
    M = Motor.from_rotor_translation(Rotor.from_quat(rng.normal(size=(B, 4))), rng.normal(size=(B, 3)))
    x = rng.normal(size=(B, 12, 3))
    L = Line.from_points(rng.normal(size=(B, 3, 3)), rng.normal(size=(B, 3, 3)))
    P = Plane.from_normal_offset(rng.normal(size=(B, 3, 3)), rng.normal(size=(B, 3)))
    return M, {"points": (x, M[:, None].apply(x)), "lines": (L, M[:, None].apply(L))}, P


@pytest.mark.parametrize("robust", [False, True])
def test_motor_estimate_is_a_batch_result(rng, robust):
    M, kw, _ = _problems(rng)
    est = gv.estimate_motor(**kw, ransac=RansacOptions(threshold=0.01, seed=1) if robust else None)
    assert isinstance(est, (BatchResult, MotorEstimate)) and len(est) == 4 and est.shape == (4,)
    one = est[2]
    assert type(one) is MotorEstimate and one.shape == ()
    np.testing.assert_array_equal(one.motor.components, est.motor.components[2])
    np.testing.assert_array_equal(one.rotor.components, est.rotor.components[2])
    assert isinstance(one.weights, PrimitiveArrays)
    np.testing.assert_array_equal(one.weights.points, est.weights.points[2])
    np.testing.assert_array_equal(one.inliers.lines, est.inliers.lines[2])
    assert one.weights.planes.shape == (0,)  # a kind that was not given
    if robust:
        assert one.ransac_report.shape == ()
    mask = np.array([True, False, False, True])
    sub = est[mask]
    assert len(sub) == 2 and sub.motor.shape == (2,)
    np.testing.assert_array_equal(sub.translation, est.translation[mask])
    assert len(est[1:3]) == 2 and len(est[[0, 0, 1]]) == 3
    items = list(est)
    assert len(items) == 4 and all(type(e) is MotorEstimate for e in items)
    np.testing.assert_allclose(items[3].translation, M.translation[3], atol=1e-9)
    d = est.to_dict()
    assert d["motor"].shape == (4, 8) and d["weights.points"].shape == (4, 12)
    assert all(isinstance(v, np.ndarray) for v in d.values())
    flat = est.to_dict(flat=True)
    assert all(np.shape(v) == (4,) for v in flat.values()) and "motor[7]" in flat
    with pytest.raises(TypeError):
        len(one)
    with pytest.raises(TypeError):
        one[0]
