"""The one-call native point-to-plane refinement (cpp/include/gavision/point_to_plane.h)
against the array-API reference of gavision.motor_estimation (native off), over the hard
regimes, robust losses, batches with broadcasting, init, errors; and the public call makes
no numpy pass over the points."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import gavision as gv
from gavision import Motor, Rotor, refine_point_to_plane
from gavision.errors import NonFiniteError, NotUnitError, OptionError, ShapeError
from gavision.kernels import dispatch
from gavision.kernels import motor_native as nat

from conftest import both_paths

pytestmark = pytest.mark.skipif(not nat.available(), reason="compiled core not built")
BUNNY = Path(__file__).resolve().parents[1] / "benchmarks" / "data" / "bunny" / "bunny_points_normals.txt"


def _both(*args, **kw):
    return both_paths(refine_point_to_plane, *args, **kw)


def _same(fast, ref, atol=1e-10, rmse_atol=1e-13):
    s = np.where(np.sum(fast.rotor.components * ref.rotor.components, -1, keepdims=True) < 0, -1.0, 1.0)
    np.testing.assert_allclose(fast.rotor.components * s, ref.rotor.components, atol=atol)
    np.testing.assert_allclose(fast.translation, ref.translation, atol=atol * 10)
    np.testing.assert_allclose(fast.rmse, ref.rmse, rtol=1e-7, atol=rmse_atol)
    np.testing.assert_allclose(fast.conditioning, ref.conditioning, rtol=1e-6, atol=1e-12)
    np.testing.assert_array_equal(fast.status, ref.status)
    np.testing.assert_array_equal(fast.inliers, ref.inliers)
    np.testing.assert_array_equal(fast.num_inliers, ref.num_inliers)
    np.testing.assert_allclose(fast.weights, ref.weights, rtol=1e-7, atol=1e-12)
    assert np.all(np.abs(np.asarray(fast.num_iterations) - np.asarray(ref.num_iterations)) <= 1)


def _problem(rng, batch=(), n=200, angle=0.3, offset=0.0, noise=0.01):
    src = rng.normal(size=batch + (n, 3)) + offset
    rv = rng.normal(size=batch + (3,))
    rv = angle * rv / np.linalg.norm(rv, axis=-1, keepdims=True)
    M = Motor.from_rotor_translation(Rotor.from_rotvec(rv), rng.normal(size=batch + (3,)))
    Mb = M[..., None] if batch else M
    dst = Mb.apply(src) + noise * rng.normal(size=src.shape)
    return src, dst, rng.normal(size=src.shape), M


@pytest.mark.parametrize("loss", ["l2", "huber", "cauchy"])
def test_parity_losses_and_batches(rng, loss):
    src, dst, nrm, _ = _problem(rng, (2, 3))
    w = rng.uniform(0.0, 2.0, size=(3, 200))  # broadcast over the first batch axis
    _same(*_both(src, dst, nrm, weights=w, loss=loss, loss_scale=0.02))


@pytest.mark.parametrize("angle", [0.0, 1e-9, 1.0, np.pi - 1e-6, np.pi])
def test_parity_hard_angles_and_offsets(rng, angle):
    src, dst, nrm, _ = _problem(rng, (), angle=angle, offset=1e4, noise=0.0)
    fast, ref = _both(src, dst, nrm)
    _same(fast, ref, atol=1e-9, rmse_atol=1e-10)  # noise-free: rmse is rounding at |x| ~ 1e4
    assert bool(fast.success)


def test_exact_and_init_and_shared_normals(rng):
    src, dst, nrm, M = _problem(rng, (4,), noise=0.0)
    est = refine_point_to_plane(src, dst, nrm)
    assert np.all(est.success)
    np.testing.assert_allclose(est.translation, M.translation, atol=1e-10)
    # a start (Motor, Pose), one shared src for every problem, zero-weight points
    w = np.ones((4, 200))
    w[:, :20] = 0.0
    for init in (Motor.identity(), M.as_pose()):
        _same(*_both(src[0], dst, nrm, init=init, weights=w))
    fast = refine_point_to_plane(src, dst, nrm, weights=w)
    assert not np.any(fast.inliers[:, :20]) and np.all(fast.num_inliers == 180)


def test_degenerate_and_no_convergence(rng):
    src, dst, _, _ = _problem(rng, (2,))
    par = np.broadcast_to([0.0, 0.0, 1.0], src.shape)  # one plane: slides on itself
    fast, ref = _both(src, dst, par)
    assert np.all(fast.status == int(gv.Status.DEGENERATE))
    np.testing.assert_array_equal(fast.status, ref.status)
    src, dst, nrm, _ = _problem(rng, (2,), angle=1.0)
    fast, ref = _both(src, dst, nrm, init=Motor.identity(), max_iterations=1)
    _same(fast, ref)
    assert np.all(fast.status == int(gv.Status.NO_CONVERGENCE))


def test_empty_batch_and_float32(rng):
    src = np.zeros((0, 5, 3))
    est = refine_point_to_plane(src, src, src + 1.0)
    assert est.rotor.components.shape == (0, 4) and est.status.shape == (0,)
    a, b, n, _ = _problem(rng, ())
    a32, b32, n32 = a.astype(np.float32), b.astype(np.float32), n.astype(np.float32)
    fast, ref = _both(a32, b32, n32)  # numpy float32 computes in float64 on both paths
    _same(fast, ref)
    np.testing.assert_allclose(fast.translation, refine_point_to_plane(a, b, n).translation, atol=1e-4)


def test_errors_name_the_argument(rng):
    src, dst, nrm, _ = _problem(rng, ())
    for name, arr in (("src", src), ("dst", dst), ("dst_normals", nrm)):
        bad = arr.copy()
        bad[3, 1] = np.nan
        args = {"src": src, "dst": dst, "dst_normals": nrm, name: bad}
        with pytest.raises(NonFiniteError, match=name):
            refine_point_to_plane(args["src"], args["dst"], args["dst_normals"])
    z = nrm.copy()
    z[5] = 0.0
    with pytest.raises(NotUnitError, match="dst_normals"):
        refine_point_to_plane(src, dst, z)
    w = np.ones(200)
    w[0] = -1.0
    with pytest.raises(OptionError, match="weights"):
        refine_point_to_plane(src, dst, nrm, weights=w)
    w[0] = np.inf
    with pytest.raises(NonFiniteError, match="weights"):
        refine_point_to_plane(src, dst, nrm, weights=w)
    with pytest.raises(ShapeError, match="weights"):
        refine_point_to_plane(src, dst, nrm, weights=np.ones(199))
    with pytest.raises(ShapeError, match="src"):
        refine_point_to_plane(src[:, :2], dst, nrm)
    with pytest.raises(ShapeError, match="differ"):
        refine_point_to_plane(src[:-1], dst, nrm)
    with pytest.raises(ShapeError):
        refine_point_to_plane(np.stack([src] * 2), np.stack([dst] * 3), nrm)


def test_bunny_matches_scipy_oracle_through_refine_rigid(rng):
    from scipy.optimize import least_squares

    data = np.loadtxt(BUNNY)
    dst, nrm = data[:, :3], data[:, 3:]
    M = Motor.from_rotor_translation(Rotor.from_rotvec([0.05, -0.08, 0.03]), [0.01, -0.005, 0.008])
    src = M.inv().apply(dst + 1e-4 * rng.normal(size=(len(dst), 1)) * nrm)

    def f(z):
        return np.sum(nrm * (Rotor.from_rotvec(z[:3]).apply(src) + z[3:] - dst), -1)

    z = least_squares(f, np.zeros(6), xtol=1e-15, ftol=1e-15, gtol=1e-15, method="lm").x
    est = gv.refine_rigid(src, dst, loss="l2", dst_normals=nrm)
    assert bool(est.success)
    np.testing.assert_allclose(est.rotor.as_matrix(), Rotor.from_rotvec(z[:3]).as_matrix(), atol=1e-9)
    np.testing.assert_allclose(est.translation, z[3:], atol=1e-9)


def _peak_bytes(fn):
    import tracemalloc

    fn()  # warm caches
    tracemalloc.start()
    try:
        est = fn()
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    return est, peak


def test_no_numpy_pass_over_the_points(rng):
    """The native public call reads the points only in C++: Python allocates nothing of
    the points' size (a numpy pass would allocate at least a mask, one byte a point; the
    reference path allocates tens of bytes a point)."""
    n = 100_000
    src, dst, nrm, _ = _problem(rng, (), n=n)
    fn = lambda: gv.refine_rigid(src, dst, loss="cauchy", loss_scale=0.05, dst_normals=nrm)
    est, peak = _peak_bytes(fn)
    assert bool(est.success) and peak < n // 4, peak
    dispatch.set_native_enabled(False)
    try:
        _, peak_ref = _peak_bytes(fn)
    finally:
        dispatch.set_native_enabled(True)
    assert peak_ref > 8 * n  # the measure sees a numpy pass


def test_torch_cpu_float64_is_native_and_matches_the_reference(rng):
    torch = pytest.importorskip("torch")
    src, dst, nrm, M = _problem(rng, (2,))
    ts = [torch.from_numpy(a) for a in (src, dst, nrm)]
    fast, ref = _both(*ts, loss="huber", loss_scale=0.02)
    assert isinstance(fast.translation, torch.Tensor) and isinstance(fast.weights, torch.Tensor)
    np.testing.assert_allclose(fast.translation.numpy(), ref.translation.numpy(), atol=1e-10)
    np.testing.assert_array_equal(fast.status.numpy(), ref.status.numpy())
    np.testing.assert_array_equal(fast.inliers.numpy(), ref.inliers.numpy())
    init = Motor(torch.from_numpy(M.components))
    a = refine_point_to_plane(*ts, init=init)
    np.testing.assert_allclose(a.translation.numpy(), refine_point_to_plane(src, dst, nrm).translation, atol=1e-9)


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(3, 40), angle=st.sampled_from([0.0, 1e-7, 0.5, 3.1415]),
       loss=st.sampled_from(["l2", "huber", "cauchy"]))
def test_parity_property(seed, n, angle, loss):
    rng = np.random.default_rng(seed)
    src, dst, nrm, _ = _problem(rng, (2,), n=n, angle=angle, noise=0.01)
    fast, ref = _both(src, dst, nrm, loss=loss, loss_scale=0.05)
    ok = (fast.status == 0) & (ref.status == 0)
    np.testing.assert_array_equal(fast.status, ref.status)
    s = np.where(np.sum(fast.rotor.components * ref.rotor.components, -1, keepdims=True) < 0, -1.0, 1.0)
    np.testing.assert_allclose((fast.rotor.components * s)[ok], ref.rotor.components[ok], atol=1e-8)
    np.testing.assert_allclose(fast.translation[ok], ref.translation[ok], atol=1e-7)


@pytest.mark.parametrize("init_kind", ["none", "motor", "pose", "estimate"])
def test_single_problem_fast_path_matches_batch_and_reference(rng, init_kind):
    """One (N, 3) float64 problem takes motor_refine_point_to_plane1 (O(1) Python); it
    agrees with the same problem in a batch of one (the batched binding), with the
    reference, and with inputs the fast path does not take (float32, non-contiguous)."""
    src, dst, nrm, M = _problem(rng, n=120, angle=0.2)
    w = rng.uniform(0.5, 2.0, size=120)
    start = Motor.from_rotor_translation(Rotor.from_rotvec([0.01, -0.02, 0.0]), [0.01, 0.0, 0.02]) * M
    init = {"none": None, "motor": start, "pose": start.as_pose(),
            "estimate": refine_point_to_plane(src, dst, nrm, max_iterations=1)}[init_kind]
    for kw in ({}, {"weights": w}, {"loss": "cauchy", "loss_scale": 0.05}, {"max_iterations": 1}):
        one = refine_point_to_plane(src, dst, nrm, init, **kw)
        b = refine_point_to_plane(src[None], dst[None], nrm[None], init,
                                  **{k: (v[None] if k == "weights" else v) for k, v in kw.items()})
        _same(one, b[0], atol=1e-13, rmse_atol=1e-15)
        assert type(one.rmse) is type(b[0].rmse) and one.rotor.components.shape == (4,)
        dispatch.set_native_enabled(False)
        try:
            ref = refine_point_to_plane(src, dst, nrm, init, **kw)
        finally:
            dispatch.set_native_enabled(True)
        _same(one, ref)
        other = refine_point_to_plane(np.asfortranarray(src), dst, nrm.astype(np.float32), init, **kw)
        _same(one, other, atol=1e-12)
        packed = np.concatenate([dst, nrm], axis=-1)  # column slices (strided rows)
        sl = refine_point_to_plane(src, packed[:, :3], packed[:, 3:], init,
                                   **{k: (np.repeat(v, 2)[::2] if k == "weights" else v) for k, v in kw.items()})
        _same(one, sl, atol=1e-15, rmse_atol=1e-16)
    step = gv.refine_rigid(src, dst, init=start, loss="l2", dst_normals=nrm, max_iterations=1)
    assert int(step.num_iterations) == 1 and np.all(np.isfinite(step.translation))


def test_single_problem_fast_path_errors_and_cached_options(rng):
    src, dst, nrm, _ = _problem(rng, n=20)
    bad = src.copy()
    bad[3, 1] = np.nan
    with pytest.raises(NonFiniteError, match="src"):
        refine_point_to_plane(bad, dst, nrm)
    zero = nrm.copy()
    zero[2] = 0.0
    with pytest.raises(NotUnitError, match="dst_normals"):
        refine_point_to_plane(src, dst, zero)
    with pytest.raises(OptionError, match="weights"):
        refine_point_to_plane(src, dst, nrm, weights=-np.ones(20))
    for _ in range(2):  # a refused option is refused every time (never cached)
        with pytest.raises(OptionError):
            refine_point_to_plane(src, dst, nrm, loss="nope")
        with pytest.raises(OptionError):
            refine_point_to_plane(src, dst, nrm, max_iterations=0)
    with pytest.raises(ShapeError, match="numbers of points"):
        refine_point_to_plane(src, dst[:-1], nrm)
