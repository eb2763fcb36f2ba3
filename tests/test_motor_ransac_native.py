"""estimate_motor(ransac=...): the native loop (cpp/include/gavision/motor_ransac.h on
ransac.h) against the reference (gavision.robust.ransac with robust.estimators.MotorEstimator,
native off): statuses, inlier sets and motors to tolerance on the hard regimes (mixed kinds
with 50-75 % outliers, pure noise, parallel lines only, one plane, point-to-plane pairs),
batches against single problems, typed errors on both paths."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import gavision as gv
from gavision import Line, Motor, Plane, RansacOptions, Rotor, Status
from gavision.errors import OptionError
from gavision.kernels import dispatch
from gavision.kernels import motor_native as nat

from conftest import both_paths

pytestmark = pytest.mark.skipif(not nat.available(), reason="compiled core not built")

KINDS = ("points", "lines", "planes", "point_to_plane")


def _motor(rng):
    return Motor.from_rotor_translation(Rotor.from_quat(rng.normal(size=4)), 2.0 * rng.normal(size=3))


def _scene(rng, M, n=(30, 8, 6, 0), outliers=0.5, noise=1e-3):
    """Mixed correspondences, a fraction ``outliers`` of each kind replaced by random ones."""
    out = {}
    if n[0]:
        x = rng.normal(size=(n[0], 3))
        y = M.apply(x) + noise * rng.normal(size=x.shape)
        k = int(outliers * n[0])
        y[:k] = 3.0 * rng.normal(size=(k, 3))
        out["points"] = (x, y)
    if n[1]:
        L = Line.from_points(rng.normal(size=(n[1], 3)), rng.normal(size=(n[1], 3)))
        L2 = M.apply(L).components.copy()
        k = int(outliers * n[1])
        L2[:k] = Line.from_points(rng.normal(size=(k, 3)), rng.normal(size=(k, 3))).components
        out["lines"] = (L, L2)
    if n[2]:
        P = Plane.from_normal_offset(rng.normal(size=(n[2], 3)), rng.normal(size=n[2]))
        P2 = M.apply(P).components.copy()
        k = int(outliers * n[2])
        P2[:k] = Plane.from_normal_offset(rng.normal(size=(k, 3)), rng.normal(size=k)).components
        out["planes"] = (P, P2)
    if n[3]:
        q = rng.normal(size=(n[3], 3))
        Q = Plane.from_normal_offset(rng.normal(size=(n[3], 3)), np.zeros(n[3]))
        Q = Plane.from_normal_offset(Q.normal, np.sum(Q.normal * M.apply(q), -1))
        out["point_to_plane"] = (q, Q)
    return out


def _both(**kw):
    return both_paths(gv.estimate_motor, **kw)


def _same(fast, ref, atol=1e-8):
    np.testing.assert_array_equal(fast.status, ref.status)
    for k in KINDS:
        np.testing.assert_array_equal(getattr(fast.inliers, k), getattr(ref.inliers, k))
    np.testing.assert_array_equal(fast.num_inliers, ref.num_inliers)
    ok = np.asarray(ref.status) != int(Status.DEGENERATE)  # a degenerate motor is not unique
    r, w = np.asarray(fast.rotor.components), np.asarray(ref.rotor.components)
    s = np.where(np.sum(r * w, -1, keepdims=True) < 0, -1.0, 1.0)
    np.testing.assert_allclose((r * s)[ok], w[ok], atol=atol)
    np.testing.assert_allclose(np.asarray(fast.translation)[ok], np.asarray(ref.translation)[ok], atol=10 * atol)
    np.testing.assert_allclose(np.asarray(fast.cost)[ok], np.asarray(ref.cost)[ok], rtol=1e-6, atol=1e-12)
    fr, rr = fast.ransac_report, ref.ransac_report
    np.testing.assert_array_equal(fr.num_iterations, rr.num_iterations)
    np.testing.assert_allclose(fr.score, rr.score, rtol=1e-6, atol=1e-12)
    np.testing.assert_allclose(fr.chance_rate, rr.chance_rate, rtol=1e-9)
    for x in (fast.rotor.components, fast.translation, fast.cost, fast.rmse, fast.conditioning):
        assert np.all(np.isfinite(x))


@pytest.mark.parametrize("outliers", [0.5, 0.75])
@pytest.mark.parametrize("n", [(30, 8, 6, 0), (40, 0, 0, 0), (0, 20, 0, 0), (0, 0, 16, 0), (20, 6, 6, 10)])
def test_parity_outliers(rng, n, outliers):
    M = _motor(rng)
    sc = _scene(rng, M, n=n, outliers=outliers)
    opts = RansacOptions(threshold=0.01, seed=5, max_iterations=2000)
    fast, ref = _both(**sc, ransac=opts)
    _same(fast, ref)
    assert bool(fast.success)
    # the inliers are exactly the uncorrupted correspondences of the sampled kinds
    for k in sc:
        m = np.asarray(getattr(fast.inliers, k))
        bad = 0 if k == "point_to_plane" else int(outliers * m.shape[-1])
        assert not m[:bad].any() and m[bad:].all(), k
    assert np.abs(fast.motor.as_matrix() - M.as_matrix()).max() < 1e-2


def test_parity_pure_noise(rng):
    sc = {"points": (rng.normal(size=(40, 3)), rng.normal(size=(40, 3))),
          "lines": (Line.from_points(rng.normal(size=(8, 3)), rng.normal(size=(8, 3))),
                    Line.from_points(rng.normal(size=(8, 3)), rng.normal(size=(8, 3))))}
    fast, ref = _both(**sc, ransac=RansacOptions(threshold=0.01, seed=2, max_iterations=500))
    _same(fast, ref)
    assert int(fast.status) == int(Status.TOO_FEW_INLIERS) and not bool(fast.success)


def test_parity_parallel_lines_only(rng):
    M = _motor(rng)
    d = np.array([0.0, 0.0, 1.0])
    p = rng.normal(size=(10, 3))
    L = Line.from_points(p, p + d)
    fast, ref = _both(lines=(L, M.apply(L)), ransac=RansacOptions(threshold=0.01, seed=1, max_iterations=300))
    _same(fast, ref)
    assert int(fast.status) == int(Status.DEGENERATE)
    assert np.asarray(fast.inliers.lines).all()


def test_parity_one_plane(rng):
    M = _motor(rng)
    P = Plane.from_normal_offset([[0.0, 0.0, 1.0]], [0.5])
    fast, ref = _both(planes=(P, M.apply(P)), ransac=RansacOptions(threshold=0.01))
    _same(fast, ref)
    assert int(fast.status) == int(Status.INSUFFICIENT_WEIGHT)


def test_parity_point_to_plane_pool(rng):
    # small motion: the six-pair samples start Gauss-Newton at the identity
    M = Motor.from_rotor_translation(Rotor.from_rotvec([0.05, -0.03, 0.02]), [0.1, 0.0, -0.1])
    q = rng.normal(size=(40, 3))
    Q = Plane.from_normal_offset(rng.normal(size=(40, 3)), np.zeros(40))
    d = np.sum(Q.normal * M.apply(q), -1)
    d[:10] += rng.uniform(0.5, 1.0, size=10) * rng.choice([-1, 1], size=10)
    Q = Plane.from_normal_offset(Q.normal, d)
    fast, ref = _both(point_to_plane=(q, Q), ransac=RansacOptions(threshold=0.01, seed=4, max_iterations=300))
    _same(fast, ref)
    assert bool(fast.success)
    assert np.asarray(fast.inliers.point_to_plane)[10:].all() and not np.asarray(fast.inliers.point_to_plane)[:10].any()


def test_batch_equals_single_problems(rng):
    Ms = [_motor(rng) for _ in range(3)]
    scenes = [_scene(rng, M, n=(20, 6, 0, 0), outliers=0.4) for M in Ms]
    pts = (np.stack([s["points"][0] for s in scenes]), np.stack([s["points"][1] for s in scenes]))
    lns = (np.stack([s["lines"][0].components for s in scenes]), np.stack([s["lines"][1] for s in scenes]))
    w = np.ones((3, 20))
    w[:, :2] = 0.0
    opts = RansacOptions(threshold=0.01, seed=9)
    batch = gv.estimate_motor(points=pts, lines=lns, weights={"points": w}, ransac=opts)
    dispatch.set_native_enabled(False)
    try:
        ref = gv.estimate_motor(points=pts, lines=lns, weights={"points": w}, ransac=opts)
    finally:
        dispatch.set_native_enabled(True)
    _same(batch, ref)
    for k in range(3):
        one = gv.estimate_motor(points=(pts[0][k], pts[1][k]), lines=(lns[0][k], lns[1][k]),
                                weights={"points": w[k]},
                                ransac=RansacOptions(threshold=0.01, seed=9, problem_offset=k))
        np.testing.assert_allclose(one.motor.as_matrix(), batch.motor.as_matrix()[k], atol=1e-12)
        np.testing.assert_array_equal(one.inliers.points, batch.inliers.points[k])
        assert not np.asarray(batch.inliers.points)[k, :2].any()


def test_robust_loss_and_seed_reproducible(rng):
    M = _motor(rng)
    sc = _scene(rng, M, n=(30, 6, 6, 0), outliers=0.5, noise=3e-3)
    opts = RansacOptions(threshold=0.02, seed=3)
    fast, ref = _both(**sc, ransac=opts, loss="cauchy", loss_scale=0.005)
    _same(fast, ref)
    again = gv.estimate_motor(**sc, ransac=opts, loss="cauchy", loss_scale=0.005)
    np.testing.assert_array_equal(again.motor.components, fast.motor.components)


def test_typed_errors_both_paths(rng):
    x = rng.normal(size=(10, 3))
    for on in (True, False):
        dispatch.set_native_enabled(on)
        try:
            with pytest.raises(OptionError, match="threshold"):
                gv.estimate_motor(points=(x, x), ransac=RansacOptions())
        finally:
            dispatch.set_native_enabled(True)


def test_torch_reference_and_float64_torch_native(rng):
    torch = pytest.importorskip("torch")
    M = _motor(rng)
    sc = _scene(rng, M, n=(24, 6, 0, 0), outliers=0.5)
    x, y = sc["points"]
    L, L2 = sc["lines"][0].components, sc["lines"][1]
    opts = RansacOptions(threshold=0.01, seed=7, max_iterations=500)
    ref = gv.estimate_motor(points=(x, y), lines=(L, L2), ransac=opts)
    t64 = gv.estimate_motor(points=(torch.from_numpy(x), torch.from_numpy(y)),
                            lines=(torch.from_numpy(L), torch.from_numpy(L2)), ransac=opts)
    assert isinstance(t64.translation, torch.Tensor)  # CPU float64 torch: the native call
    np.testing.assert_allclose(t64.translation.numpy(), ref.translation, atol=1e-12)
    t32 = gv.estimate_motor(points=(torch.from_numpy(x).float(), torch.from_numpy(y).float()),
                            lines=(torch.from_numpy(L).float(), torch.from_numpy(L2).float()), ransac=opts)
    assert t32.translation.dtype == torch.float32  # the array-API reference in float32
    np.testing.assert_array_equal(t32.inliers.points.numpy(), np.asarray(ref.inliers.points))
    np.testing.assert_array_equal(t32.status.numpy(), np.asarray(ref.status))
    np.testing.assert_allclose(t32.translation.numpy(), ref.translation, atol=1e-3)


@settings(max_examples=12, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.tuples(st.integers(0, 12), st.integers(0, 6), st.integers(0, 6)),
       outliers=st.sampled_from([0.0, 0.3, 0.6]), offset=st.sampled_from([0.0, 1e3]))
def test_parity_property(seed, n, outliers, offset):
    """Random mixes (some too small to sample), outlier rates and far-off data: the same
    statuses, inlier sets and reports on both paths, motors to tolerance."""
    rng = np.random.default_rng(seed)
    M = _motor(rng)
    sc = _scene(rng, M, n=n + (0,), outliers=outliers)
    if not sc:
        return
    if offset:  # the whole scene moved far from the origin (the search centres on the data)
        T = Motor.from_rotor_translation(Rotor.identity(), [offset, -offset, 0.5 * offset])
        wrap = {"points": np.asarray, "lines": Line, "planes": Plane}
        lift = lambda k, x: x if isinstance(x, (Line, Plane)) else wrap[k](x)
        sc = {k: (T.apply(lift(k, a)), T.apply(lift(k, b))) for k, (a, b) in sc.items()}
        sc = {k: tuple(getattr(x, "components", x) for x in v) for k, v in sc.items()}
    fast, ref = _both(**sc, ransac=RansacOptions(threshold=0.01, seed=seed % 1000, max_iterations=400))
    _same(fast, ref, atol=1e-7)


def test_threads_do_not_change_results(rng):
    Ms = [_motor(rng) for _ in range(4)]
    scenes = [_scene(rng, M, n=(16, 0, 6, 0), outliers=0.4) for M in Ms]
    pts = (np.stack([s["points"][0] for s in scenes]), np.stack([s["points"][1] for s in scenes]))
    pls = (np.stack([s["planes"][0].components for s in scenes]), np.stack([s["planes"][1] for s in scenes]))
    opts = RansacOptions(threshold=0.01, seed=4)
    one = gv.estimate_motor(points=pts, planes=pls, ransac=opts)
    gv.set_num_threads(2)
    try:
        two = gv.estimate_motor(points=pts, planes=pls, ransac=opts)
    finally:
        gv.set_num_threads(1)
    np.testing.assert_array_equal(one.motor.components, two.motor.components)
    np.testing.assert_array_equal(one.inliers.points, two.inliers.points)
    np.testing.assert_array_equal(one.status, two.status)
