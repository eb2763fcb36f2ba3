"""The one-problem native call of estimate_absolute_pose (``pnp_estimate1``): the same
kernel as the batched ``pnp_estimate``, its outputs written into caller-allocated blocks
and the result filled without a generated ``__init__``; structure it does not take goes
to the general path; options are parsed once per distinct set (types included)."""

from __future__ import annotations

import numpy as np
import pytest

from gavision import Status, absolute_pose
from gavision.camera import param_block
from gavision.errors import NonFiniteError, OptionError, ShapeError

from native_pnp_cases import DISTORTED, PINHOLE, camera_case, estimate, native, reference, scene

_FIELDS = ("translation", "reprojection_rmse", "status", "success", "num_iterations", "weights",
           "inliers", "num_inliers")


def _same(a, b):
    np.testing.assert_array_equal(a.rotor.components, b.rotor.components)
    for f in _FIELDS:
        np.testing.assert_array_equal(np.asarray(getattr(a, f)), np.asarray(getattr(b, f)), err_msg=f)


@pytest.mark.parametrize("cam", [PINHOLE, DISTORTED, "K"], ids=["pinhole", "distorted", "K"])
@pytest.mark.parametrize("n", [3, 4, 7, 100])
def test_single_call_equals_the_batched_kernel(cam, n):
    c, cam_in = camera_case(cam)
    rng = np.random.default_rng(40 + n)
    u, X, _, _ = scene(rng, 1, n, c, noise=0.5)
    est = absolute_pose.estimate_absolute_pose(u[0], X[0], cam_in)
    out = estimate(u, X, c, weights=np.ones((1, n)))
    np.testing.assert_array_equal(est.rotor.components, out[0][0])
    np.testing.assert_array_equal(est.translation, out[1][0])
    assert float(est.reprojection_rmse) == pytest.approx(float(out[2][0]), rel=0, abs=0)
    assert int(est.status) == int(out[3][0]) and bool(est.success) == (int(out[3][0]) == 0)
    assert int(est.num_iterations) == int(out[4][0])
    np.testing.assert_array_equal(est.weights, out[5][0])
    np.testing.assert_array_equal(est.inliers, out[6][0])
    assert int(est.num_inliers) == int(out[7][0])
    # and the reference path agrees to tolerance
    ref = reference(absolute_pose.estimate_absolute_pose)(u[0], X[0], cam_in)
    assert int(ref.status) == int(est.status)
    d = np.abs(np.sum(ref.rotor.components * est.rotor.components))
    assert 1 - d < 1e-12
    np.testing.assert_allclose(est.translation, ref.translation, atol=1e-7 * (1 + np.abs(ref.translation).max()))


def test_single_call_result_fields_and_types():
    rng = np.random.default_rng(3)
    u, X, _, _ = scene(rng, 1, 30, PINHOLE)
    est = absolute_pose.estimate_absolute_pose(u[0], X[0], PINHOLE)
    assert est.rotor.components.shape == (4,) and est.translation.shape == (3,)
    assert est.weights.shape == (30,) and est.inliers.shape == (30,) and est.inliers.dtype == bool
    for f in ("reprojection_rmse", "status", "success", "num_iterations", "num_inliers", "noise_ratio"):
        assert np.ndim(getattr(est, f)) == 0, f
    assert est.status.dtype == np.int64 and est.num_inliers.dtype == np.int64
    assert est.ransac_report is None and est.covariance is None and float(est.noise_ratio) == 0.0
    assert est.success == (est.status == Status.OK)
    # frozen like any result, and dataclasses.replace rebuilds it
    with pytest.raises(AttributeError):
        est.translation = None  # type: ignore[misc]
    import dataclasses

    again = dataclasses.replace(est)
    _same(again, est)
    # two calls share no output memory
    est2 = absolute_pose.estimate_absolute_pose(u[0], X[0], PINHOLE)
    assert not np.shares_memory(est.translation, est2.translation)
    _same(est, est2)


def test_single_call_covariance_and_noise_match_the_batched_path():
    rng = np.random.default_rng(4)
    u, X, _, _ = scene(rng, 1, 60, DISTORTED, noise=1.0)
    one = absolute_pose.estimate_absolute_pose(u[0], X[0], DISTORTED, return_covariance=True, noise=1.0)
    two = absolute_pose.estimate_absolute_pose(u, X, DISTORTED, return_covariance=True, noise=1.0)
    np.testing.assert_array_equal(one.covariance, two.covariance[0])
    assert one.covariance.shape == (6, 6) and np.all(np.linalg.eigvalsh(one.covariance) > 0)
    np.testing.assert_allclose(float(one.noise_ratio), float(two.noise_ratio[0]), rtol=1e-12)
    ref = reference(absolute_pose.estimate_absolute_pose)(u[0], X[0], DISTORTED, return_covariance=True)
    np.testing.assert_allclose(one.covariance, ref.covariance, rtol=1e-5, atol=1e-14)


def test_structure_the_single_call_does_not_take_goes_to_the_general_path():
    rng = np.random.default_rng(5)
    u, X, _, _ = scene(rng, 1, 40, PINHOLE)
    u1, X1 = u[0], X[0]
    base = absolute_pose.estimate_absolute_pose(u1, X1, PINHOLE)
    nat = native()
    o = absolute_pose._estimate_options("auto", True, "l2", 1.0, 100, False)
    cp = param_block(PINHOLE)
    out, inl = np.empty(8 + 40), np.empty(40, bool)
    assert nat.pnp_estimate1(u1, X1, None, cp, *o.args, out, inl, False) is not None
    # non-contiguous, mixed dtypes, wrong shapes, wrong output sizes: None (nothing written)
    uf = np.asfortranarray(u1)
    for args in ((uf, X1), (u1.astype(np.float32), X1), (u1[:, :1].copy(), X1), (u1[:39], X1),
                 (u1[:2], X1[:2])):
        assert nat.pnp_estimate1(*args, None, cp, *o.args, out, inl, False) is None
    assert nat.pnp_estimate1(u1, X1, None, cp, *o.args, np.empty(8 + 39), inl, False) is None
    assert nat.pnp_estimate1(u1, X1, None, cp, *o.args, out, np.empty(40), False) is None
    # ... and the public call still gives the same answer through the general path
    for uu, XX in ((uf, X1), (u1.astype(np.float32), X1.astype(np.float32)), (u1.tolist(), X1)):
        est = absolute_pose.estimate_absolute_pose(uu, XX, PINHOLE)
        d = 1 - abs(float(np.sum(est.rotor.components * base.rotor.components)))
        assert d < 1e-10 and int(est.status) == int(base.status)
    with pytest.raises(ShapeError):
        absolute_pose.estimate_absolute_pose(u1[:, :1], X1, PINHOLE)
    with pytest.raises(ShapeError):
        absolute_pose.estimate_absolute_pose(u1[:39], X1, PINHOLE)
    with pytest.raises(ShapeError):
        absolute_pose.estimate_absolute_pose(u1[:2], X1[:2], PINHOLE)


def test_single_call_raises_the_typed_errors():
    rng = np.random.default_rng(6)
    u, X, _, _ = scene(rng, 1, 20, PINHOLE)
    u1, X1 = u[0].copy(), X[0].copy()
    bad = u1.copy()
    bad[3, 1] = np.nan
    with pytest.raises(NonFiniteError, match="points2d"):
        absolute_pose.estimate_absolute_pose(bad, X1, PINHOLE)
    bad = X1.copy()
    bad[0, 0] = np.inf
    with pytest.raises(NonFiniteError, match="points3d"):
        absolute_pose.estimate_absolute_pose(u1, bad, PINHOLE)
    # a malformed K raises the camera's error; the points' shape error comes first
    with pytest.raises(OptionError):
        absolute_pose.estimate_absolute_pose(u1, X1, np.diag([0.0, 1.0, 1.0]))
    with pytest.raises(ShapeError, match="points"):
        absolute_pose.estimate_absolute_pose(u1[:, :1], X1, np.diag([0.0, 1.0, 1.0]))


@pytest.mark.parametrize("kw", [dict(method="lsq"), dict(refine=1), dict(refine="yes"),
                                dict(max_iterations=100.0), dict(max_iterations=True),
                                dict(max_iterations=0), dict(loss="l1"), dict(loss_scale=-1.0),
                                dict(loss_scale=float("nan")), dict(loss_scale=True),
                                dict(return_covariance=1), dict(loss_scale=[1.0])])
def test_cached_options_still_reject_every_bad_value(kw):
    rng = np.random.default_rng(7)
    u, X, _, _ = scene(rng, 1, 12, PINHOLE)
    # the valid look-alikes first (True for 1, 100 for 100.0, ...): they must not let the bad ones in
    absolute_pose.estimate_absolute_pose(u[0], X[0], PINHOLE, refine=True, max_iterations=100,
                                         loss_scale=1.0, return_covariance=False)
    with pytest.raises(OptionError):
        absolute_pose.estimate_absolute_pose(u[0], X[0], PINHOLE, **kw)
    with pytest.raises(OptionError):
        absolute_pose.estimate_absolute_pose(u[0], X[0], PINHOLE, **kw)  # and again (cache)


def test_options_are_built_once_per_distinct_set():
    a = absolute_pose._estimate_options("auto", True, "huber", 2.0, 50, False)
    assert a is absolute_pose._estimate_options("auto", True, "huber", 2.0, 50, False)
    b = absolute_pose._estimate_options("auto", True, "huber", 2, 50, False)  # int scale: its own entry
    assert b is not a and b.loss_scale == 2.0 and type(b.loss_scale) is float
    assert a.native and not absolute_pose._estimate_options("oi", True, "l2", 1.0, 100, False).native
    assert not absolute_pose._estimate_options("auto", False, "l2", 1.0, 100, False).native


def test_single_call_statuses_on_hard_inputs():
    """Degenerate and failing single problems through the one-problem call: the same
    statuses as the reference, finite numbers."""
    rng = np.random.default_rng(8)
    ref_fn = reference(absolute_pose.estimate_absolute_pose)
    cases = []
    u, X, _, _ = scene(rng, 1, 10, PINHOLE)
    Xc = X[0].copy()
    Xc[:, 1] = Xc[:, 0] * 0.5  # collinear
    Xc[:, 2] = 5.0 + Xc[:, 0] * 0.25
    cases.append((u[0], Xc))
    cases.append((u[0], np.repeat(X[0][:1], 10, axis=0)))  # coincident
    cases.append((rng.uniform(0, 640, (10, 2)), X[0]))  # pure noise
    cases.append((u[0], X[0] * 1e200))  # huge scale
    cases.append((u[0], X[0] * 1e-200))  # tiny scale
    for uu, XX in cases:
        est = absolute_pose.estimate_absolute_pose(uu, XX, PINHOLE)
        ref = ref_fn(uu, XX, PINHOLE)
        assert int(est.status) == int(ref.status), (int(est.status), int(ref.status))
        assert np.all(np.isfinite(est.rotor.components)) and np.all(np.isfinite(est.translation))
        assert bool(est.success) == (int(est.status) == Status.OK)
