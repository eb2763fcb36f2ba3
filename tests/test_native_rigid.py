"""Parity of the native 3D-3D kernels (cpp/include/gavision/rigid.h, qcp.h) with the
reference path (gavision.registration / gavision.solvers.rigid on numpy), on the hard
regimes: identity, near and exactly 180 degrees, coplanar, collinear, float32, offsets of
1e6, masks and zero weights, NaN input; plus independent oracles (scipy) and thread
invariance."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import gavision as gv
from gavision import Rotor, Status, _native
from gavision.kernels import dispatch
from gavision.errors import NonFiniteError
from gavision.solvers import rigid as R

import contextlib
import dataclasses
import zlib

from gavision import estimate_rigid, estimate_rotation, refine_rigid

mod = _native.get()


@contextlib.contextmanager
def reference_path():
    """Run the public functions on the reference (array-API) path, as GAVISION_NATIVE=off."""
    saved = dispatch.native_enabled()
    dispatch.set_native_enabled(False)
    try:
        yield
    finally:
        dispatch.set_native_enabled(saved)


def reference_estimate_rotation(a, b, w):
    with reference_path():
        return estimate_rotation(a, b, w)


def reference_estimate_rigid(a, b, w, scale=False):
    with reference_path():
        return estimate_rigid(a, b, w, scale=scale)


def reference_refine_rigid(*args, **kwargs):
    with reference_path():
        return refine_rigid(*args, **kwargs)
pytestmark = pytest.mark.skipif(mod is None, reason="native core not built")

MODES = {"rotation": 0, "rigid": 1, "similarity": 2}
REGIMES = ["generic", "identity", "near180", "exact180", "coplanar", "offset", "weights", "masked",
           "noisefree", "tiny_noise"]


def _rotation(rng, regime):
    if regime == "identity":
        return Rotor.identity()
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    if regime == "near180":
        return Rotor.from_rotvec((np.pi - 1e-7) * axis)
    if regime == "exact180":
        return Rotor(np.concatenate([[0.0], -axis]))
    return Rotor.from_rotvec(rng.uniform(0.1, 3.0) * axis)


def problem(rng, regime, n=20, mode="rigid"):
    """(src, dst, weights) of one problem in a regime."""
    a = rng.normal(size=(n, 3))
    if regime == "coplanar":
        a[:, 2] = 0.0
    if regime == "collinear":
        a = rng.normal(size=(n, 1)) * np.array([[0.3, -1.0, 2.0]])
    rot = _rotation(rng, regime)
    s = 1.7 if mode == "similarity" else 1.0
    t = np.zeros(3) if mode == "rotation" else rng.normal(size=3)
    if regime == "offset":
        a = a + 1e6
        t = t + np.array([1e6, -2e6, 5e5])
    b = s * rot.apply(a) + t
    if regime not in ("noisefree", "identity", "exact180", "collinear"):
        sigma = 1e-9 if regime == "tiny_noise" else 1e-2
        b = b + sigma * rng.normal(size=b.shape)
    w = None
    if regime == "weights":
        w = rng.uniform(0.0, 2.0, size=n)
    if regime == "masked":
        w = (rng.uniform(size=n) > 0.3).astype(np.float64)
        w[:4] = 1.0
        b[w == 0] += 100.0  # masked points are outliers: they must not matter
    return a, b, w


def same_rotor(q1, q2, atol):
    q1, q2 = np.asarray(q1, np.float64), np.asarray(q2, np.float64)
    d = np.minimum(np.abs(q1 - q2).max(axis=-1), np.abs(q1 + q2).max(axis=-1))
    assert np.all(d <= atol), f"rotors differ by {d.max()}"


def reference(a, b, w, mode):
    if mode == "rotation":
        e = reference_estimate_rotation(a, b, w)
        return e, np.zeros(np.shape(a)[:-2] + (3,)), np.ones(np.shape(a)[:-2])
    e = reference_estimate_rigid(a, b, w, scale=mode == "similarity")
    return e, e.translation, e.scale


def check_fit(native, ref, tol=1e-12, rmse_rtol=1e-8):
    q, t, s, rmse, cond, status, nnz = native
    e, rt, rs = ref
    np.testing.assert_array_equal(np.asarray(status), np.asarray(e.status))
    np.testing.assert_array_equal(np.asarray(nnz), np.asarray(e.num_inliers))
    ok = np.asarray(e.status) == Status.OK
    if np.any(ok):
        # the optimum moves by ~eps |H| / gap under rounding of H: both paths are that
        # close to it, so the parity tolerance grows as the conditioning (gap) shrinks
        gap = float(np.min(np.ravel(e.conditioning)[np.ravel(ok)]))
        tol = tol * max(1.0, 0.05 / gap)
        same_rotor(np.reshape(q, (-1, 4))[np.ravel(ok)],
                   np.reshape(e.rotor.components, (-1, 4))[np.ravel(ok)], tol)
        scale_t = max(1.0, float(np.max(np.abs(rt))))
        np.testing.assert_allclose(np.reshape(t, (-1, 3))[np.ravel(ok)],
                                   np.reshape(rt, (-1, 3))[np.ravel(ok)], rtol=0, atol=tol * scale_t * 10)
        np.testing.assert_allclose(np.ravel(s)[np.ravel(ok)], np.ravel(rs)[np.ravel(ok)], rtol=tol)
    np.testing.assert_allclose(np.ravel(cond), np.ravel(e.conditioning), rtol=0, atol=1e-10)
    np.testing.assert_allclose(np.ravel(rmse), np.ravel(e.rmse), rtol=rmse_rtol, atol=1e-12)


@pytest.mark.parametrize("mode", list(MODES))
@pytest.mark.parametrize("regime", REGIMES)
def test_single_problem_parity(mode, regime):
    rng = np.random.default_rng(zlib.crc32(f"{mode}-{regime}".encode()))
    for n in (3, 4, 10, 100):
        a, b, w = problem(rng, regime, n, mode)
        if regime == "masked" and n < 6:
            continue
        ref = reference(a, b, w, mode)
        check_fit(mod.rigid_fit1(a, b, w, MODES[mode]), ref)
        batched = mod.rigid_fit(a[None], b[None], None if w is None else w[None], MODES[mode])
        check_fit(tuple(x[0] for x in batched), ref)


@pytest.mark.parametrize("mode", ["rigid", "similarity"])
def test_offset_1e6_is_accurate(mode):
    """Offsets of 1e6 cost no accuracy: the recovered motion matches the truth."""
    rng = np.random.default_rng(1)
    a = rng.normal(size=(50, 3)) + 1e6
    rot = Rotor.from_rotvec([0.2, -0.4, 1.1])
    s = 1.3 if mode == "similarity" else 1.0
    t = np.array([3e6, -1e6, 2e5])
    b = s * rot.apply(a) + t
    q, tt, ss, rmse, cond, status, _ = mod.rigid_fit1(a, b, None, MODES[mode])
    assert status == Status.OK
    same_rotor(q, rot.canonical().components, 1e-9)
    np.testing.assert_allclose(ss, s, rtol=1e-11)
    assert rmse < 1e-8 * 1e6


@pytest.mark.parametrize("mode", ["rotation", "rigid"])
def test_collinear_is_degenerate_with_optimal_cost(mode):
    rng = np.random.default_rng(2)
    a, b, w = problem(rng, "collinear", 12, mode)
    q, t, s, rmse, cond, status, _ = mod.rigid_fit1(a, b, w, MODES[mode])
    e, _, _ = reference(a, b, w, mode)
    assert status == e.status == Status.DEGENERATE
    assert cond < R.degenerate_tolerance(a)
    # a member of the optimal family: same (zero) cost as the reference's rotor
    assert np.isfinite(q).all() and abs(np.linalg.norm(q) - 1) < 1e-12
    assert rmse < 1e-9 and float(e.rmse) < 1e-9


@pytest.mark.parametrize("mode", list(MODES))
def test_insufficient_weight(mode):
    rng = np.random.default_rng(3)
    a, b, _ = problem(rng, "generic", 8, mode)
    w = np.zeros(8)
    w[0] = 1.0
    native = mod.rigid_fit1(a, b, w, MODES[mode])
    check_fit(native, reference(a, b, w, mode))
    assert native[5] == Status.INSUFFICIENT_WEIGHT
    assert all(np.isfinite(np.asarray(x, dtype=float)).all() for x in native[:5])


@pytest.mark.parametrize("mode", list(MODES))
@pytest.mark.parametrize("where", ["src", "dst", "inf"])
def test_non_finite_input_gives_status(mode, where):
    rng = np.random.default_rng(4)
    a, b, _ = problem(rng, "generic", 10, mode)
    bad = np.inf if where == "inf" else np.nan
    (a if where == "src" else b)[3, 1] = bad
    native = mod.rigid_fit1(a, b, None, MODES[mode])
    assert native[5] == Status.NON_FINITE
    assert all(np.isfinite(np.asarray(x, dtype=float)).all() for x in native[:5])
    batched = mod.rigid_fit(np.stack([a, a * 0 + 1]), np.stack([b, b * 0 + 1]), None, MODES[mode])
    assert batched[5][0] == Status.NON_FINITE
    assert np.isfinite(batched[0]).all() and np.isfinite(batched[3]).all()
    with pytest.raises(NonFiniteError):  # the public reference path refuses it up front
        reference(a, b, None, mode)


@pytest.mark.parametrize("mode", list(MODES))
@pytest.mark.parametrize("regime", ["generic", "coplanar", "offset", "weights", "masked"])
def test_float32_numpy_parity(mode, regime):
    """numpy float32 input: the reference promotes it to float64; the native kernel reads
    float32 and accumulates in double, which is the same computation (1e-12 parity)."""
    rng = np.random.default_rng(5)
    a, b, w = problem(rng, regime, 40, mode)
    a32, b32 = a.astype(np.float32), b.astype(np.float32)
    w32 = None if w is None else w.astype(np.float32)
    check_fit(mod.rigid_fit1(a32, b32, w32, MODES[mode]), reference(a32, b32, w32, mode))
    check_fit(mod.rigid_fit(a32[None], b32[None], None if w32 is None else w32[None], MODES[mode]),
              reference(a32[None], b32[None], None if w32 is None else w32[None], mode))


@pytest.mark.parametrize("mode", list(MODES))
@pytest.mark.parametrize("regime", ["generic", "coplanar", "weights"])
def test_float32_tolerances_match_torch_float32(mode, regime):
    """tol32=True gives float32's tolerances (the torch float32 reference path): same status,
    rotor within float32 accuracy of the float32 reference and 1e-9 of the float64 solution."""
    torch = pytest.importorskip("torch")
    rng = np.random.default_rng(15)
    a, b, w = problem(rng, regime, 40, mode)
    a32, b32 = a.astype(np.float32), b.astype(np.float32)
    w32 = None if w is None else w.astype(np.float32)
    q, t, s, rmse, cond, status, nnz = mod.rigid_fit1(a32, b32, w32, MODES[mode], tol32=True)
    tw = None if w32 is None else torch.from_numpy(w32)
    e, rt, rs = reference(torch.from_numpy(a32), torch.from_numpy(b32), tw, mode)
    assert status == int(e.status)
    same_rotor(q, e.rotor.components.numpy(), 5e-6)
    e64, _, _ = reference(a32, b32, w32, mode)
    same_rotor(q, e64.rotor.components, 1e-12)


def test_rotation_matches_scipy_align_vectors():
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(6)
    a = rng.normal(size=(30, 3))
    b = Rotor.from_rotvec([1.0, 2.0, -0.5]).apply(a) + 0.05 * rng.normal(size=(30, 3))
    w = rng.uniform(0.1, 1.0, size=30)
    q = mod.rigid_fit1(a, b, w, 0)[0]
    rot, _ = Rotation.align_vectors(b, a, weights=w)
    m = np.empty(9)
    same_rotor(Rotor.from_matrix(rot.as_matrix()).components, q, 1e-10)
    del m


@settings(max_examples=25)
@given(
    batch=st.integers(1, 7), n=st.integers(3, 40), mode=st.sampled_from(list(MODES)),
    weighted=st.booleans(), broadcast_src=st.booleans(), seed=st.integers(0, 2**31),
)
def test_batched_parity_hypothesis(batch, n, mode, weighted, broadcast_src, seed):
    rng = np.random.default_rng(seed)
    a = rng.normal(size=(1 if broadcast_src else batch, n, 3))
    rots = Rotor.from_rotvec(rng.normal(size=(batch, 3)))
    b = rots[:, None].apply(np.broadcast_to(a, (batch, n, 3))) + 0.01 * rng.normal(size=(batch, n, 3))
    if mode != "rotation":
        b = b + rng.normal(size=(batch, 1, 3))
    w = rng.uniform(0, 1, size=(batch, n)) if weighted else None
    native = mod.rigid_fit(a, b, w, MODES[mode])
    ref = reference(np.broadcast_to(a, (batch, n, 3)), b, w, mode)
    check_fit(native, ref)


def test_threads_give_identical_results():
    rng = np.random.default_rng(7)
    a = rng.normal(size=(3000, 50, 3))
    b = a[:, :, ::-1] + 0.1 * rng.normal(size=a.shape)
    w = rng.uniform(size=(3000, 50))
    for mode in MODES.values():
        one = mod.rigid_fit(a, b, w, mode, num_threads=1)
        two = mod.rigid_fit(a, b, w, mode, num_threads=2)
        for x, y in zip(one, two):
            np.testing.assert_array_equal(x, y)


def test_large_problem_parity():
    rng = np.random.default_rng(8)
    a = rng.normal(size=(200_000, 3)) * 10 + 50
    b = Rotor.from_rotvec([0.1, 0.2, 0.3]).apply(a) + [1, 2, 3] + 0.01 * rng.normal(size=a.shape)
    check_fit(mod.rigid_fit1(a, b, None, 1), reference(a, b, None, "rigid"), tol=1e-11)


# ------------------------------------------------------------------ reciprocal frame
@pytest.mark.parametrize("regime", ["generic", "identity", "exact180", "near180"])
def test_frames_and_three_points_parity(regime):
    rng = np.random.default_rng(9)
    p = rng.normal(size=(64, 3, 3))
    rots = Rotor(np.stack([_rotation(rng, regime).components for _ in range(64)]))
    t = rng.normal(size=(64, 3))
    q = rots[:, None].apply(p) + t[:, None, :]
    rn, tn, vn = mod.rigid_three_points(p, q)
    rr, tr, vr = R.rigid_from_three_points(p, q)
    np.testing.assert_array_equal(vn, vr)
    same_rotor(rn, rr, 1e-13)
    np.testing.assert_allclose(tn, tr, atol=1e-13)
    same_rotor(rn, rots.components, 1e-12)  # exact at every angle, 180 degrees included
    # frames, reflections and degenerate frames
    fa, fb = p.copy(), rots[:, None].apply(p)
    fb[:8] = -fb[:8]  # reflections
    fa[8:12, 2] = fa[8:12, 0] + fa[8:12, 1]  # degenerate source frames
    qn, valid, refl, cond = mod.rigid_from_frames(fa, fb)
    qr, validr, reflr = R.rotor_from_frames(fa, fb)
    np.testing.assert_array_equal(valid, validr)
    np.testing.assert_array_equal(refl, reflr)
    # reflections have no rotor: Shepperd's candidates of M = -R tie in exact arithmetic
    # and rounding picks one, so only the non-reflections are compared
    same_rotor(qn[~refl], qr[~reflr], 1e-13)
    assert np.isfinite(qn).all()


def test_three_points_collinear_invalid():
    p = np.array([[0.0, 0, 0], [1, 1, 1], [2, 2, 2]])
    r, t, v = mod.rigid_three_points(p[None], p[None] + 1)
    assert not v[0] and np.isfinite(r).all() and np.isfinite(t).all()


# ------------------------------------------------------------------ residuals, IRLS
def test_sq_residuals():
    rng = np.random.default_rng(10)
    a = rng.normal(size=(5, 30, 3))
    b = rng.normal(size=(5, 30, 3))
    rots = Rotor.from_rotvec(rng.normal(size=(5, 3)))
    t = rng.normal(size=(5, 3))
    s = rng.uniform(0.5, 2, size=5)
    got = mod.rigid_sq_residuals(a, b, rots.components, t, s)
    want = np.sum((b - (s[:, None, None] * rots[:, None].apply(a) + t[:, None])) ** 2, axis=-1)
    np.testing.assert_allclose(got, want, rtol=1e-13, atol=1e-13)


LOSSES = {"l2": 0, "huber": 1, "cauchy": 2}


@pytest.mark.parametrize("loss", list(LOSSES))
@pytest.mark.parametrize("scale", [False, True])
@pytest.mark.parametrize("init", [False, True])
def test_refine_parity(loss, scale, init):
    rng = np.random.default_rng(11)
    B, n = 6, 60
    a = rng.normal(size=(B, n, 3))
    rots = Rotor.from_rotvec(rng.normal(size=(B, 3)))
    s = 1.4 if scale else 1.0
    b = s * rots[:, None].apply(a) + rng.normal(size=(B, 1, 3)) + 0.01 * rng.normal(size=(B, n, 3))
    b[:, :10] += rng.normal(size=(B, 10, 3))  # outliers
    w = rng.uniform(0.5, 1.0, size=(B, n))
    w[0, :5] = 0.0
    start = reference_estimate_rigid(a, b, w, scale=scale) if init else None
    e = reference_refine_rigid(a, b, start, w, loss=loss, loss_scale=0.05, scale=scale)
    args = (None, None, None) if start is None else (
        np.ascontiguousarray(start.rotor.components), np.ascontiguousarray(start.translation),
        np.ascontiguousarray(np.broadcast_to(start.scale, (B,))))
    got = mod.rigid_refine(a, b, w, *args, scale, LOSSES[loss], 0.05, 50, 1e-10)
    q, t, ss, rmse, cond, status, iters, wout, inl, ninl, nonfinite = got
    assert nonfinite is False  # finite input: no NaN / inf final weight
    np.testing.assert_array_equal(status, e.status)
    np.testing.assert_array_equal(inl, e.inliers)
    np.testing.assert_array_equal(ninl, e.num_inliers)
    assert np.all(np.abs(iters - e.num_iterations) <= 1)
    same_rotor(q, e.rotor.components, 1e-10)
    np.testing.assert_allclose(t, e.translation, atol=1e-10)
    np.testing.assert_allclose(ss, e.scale, rtol=1e-10)
    np.testing.assert_allclose(rmse, e.rmse, rtol=1e-8)
    np.testing.assert_allclose(wout, e.weights, atol=1e-9)
    np.testing.assert_allclose(cond, e.conditioning, atol=1e-9)


def test_refine_threads_identical():
    rng = np.random.default_rng(12)
    a = rng.normal(size=(2000, 40, 3))
    b = a + 0.05 * rng.normal(size=a.shape)
    one = mod.rigid_refine(a, b, None, None, None, None, False, 2, 0.1, 20, 1e-10, num_threads=1)
    two = mod.rigid_refine(a, b, None, None, None, None, False, 2, 0.1, 20, 1e-10, num_threads=2)
    for x, y in zip(one, two):
        np.testing.assert_array_equal(x, y)


def test_bad_calls_raise_python_errors():
    a = np.zeros((2, 5, 3))
    with pytest.raises(ValueError):
        mod.rigid_fit(a, np.zeros((2, 4, 3)), None, 1)
    with pytest.raises(ValueError):
        mod.rigid_fit(a, a, None, 7)
    with pytest.raises(TypeError):
        mod.rigid_fit(a, a.astype(np.float32), None, 1)
    with pytest.raises(TypeError):
        mod.rigid_fit(a.astype(np.int64), a.astype(np.int64), None, 1)
    with pytest.raises(ValueError):
        mod.rigid_fit(a, np.zeros((3, 5, 3)), None, 1)
    with pytest.raises(ValueError):
        mod.rigid_fit1(a, a, None, 1)


# ------------------------------------------------------------------ RANSAC (whole loop)
def native_ransac(a, b, w, mode, o, num_threads=0):
    return mod.rigid_ransac(
        a, b, w, MODES[mode], o.threshold, o.confidence, o.min_iterations, o.max_iterations, o.seed,
        o.score == "msac", o.local_optimization, o.local_optimization_iterations,
        -1 if o.min_inliers is None else o.min_inliers, o.significance, o.hypotheses_per_round,
        o.max_round_elements, num_threads=num_threads)


def ransac_problem(rng, mode, B, n, outliers):
    a = rng.normal(size=(B, n, 3))
    rots = Rotor.from_rotvec(rng.normal(size=(B, 3)))
    s = 1.5 if mode == "similarity" else 1.0
    t = 0.0 if mode == "rotation" else rng.normal(size=(B, 1, 3))
    b = s * rots[:, None].apply(a) + t + 0.01 * rng.normal(size=(B, n, 3))
    k = int(outliers * n)
    b[:, :k] = 3.0 * rng.normal(size=(B, k, 3))
    return a, b


def check_ransac(got, e, mode):
    """Native RANSAC (ransac.h, one problem at a time) against the Python loop: the same
    inlier sets, statuses and models to 1e-9. The Python loop sizes its rounds by the
    number of unfinished problems of the batch, the native one per problem, so in a batch
    LO may run at other hypotheses: the step counts are compared for single problems and
    wherever the round sizes cannot differ (one round of at most hypotheses_per_round)."""
    q, t, s, rmse, cond, status, success, ninl, nit, score, chance, inl, nlo, refined, wf, bad = got
    assert not bad.any()
    np.testing.assert_array_equal(wf, e.weights)  # the input weight (or 1) on the inliers
    same_rounds = np.shape(q)[0] == 1
    if e.ransac_report is not None:
        if same_rounds:
            # which step produced the model: the final refit on the inliers, or the search's
            np.testing.assert_array_equal(refined, e.ransac_report.refined)
            np.testing.assert_array_equal(nlo, e.ransac_report.num_local_optimization_steps)
        np.testing.assert_allclose(chance, e.ransac_report.chance_rate, rtol=1e-9)
        np.testing.assert_allclose(score, e.ransac_report.score, rtol=1e-9, atol=1e-15)
    np.testing.assert_array_equal(inl, e.inliers)  # the same inlier sets
    np.testing.assert_array_equal(status, e.status)
    np.testing.assert_array_equal(success, e.success)
    np.testing.assert_array_equal(ninl, e.num_inliers)
    if same_rounds:
        np.testing.assert_array_equal(nit, e.num_iterations)
    same_rotor(q, e.rotor.components, 1e-9)
    if mode != "rotation":
        np.testing.assert_allclose(t, e.translation, atol=1e-9 * max(1.0, np.abs(e.translation).max()))
        np.testing.assert_allclose(s, e.scale, rtol=1e-9)
    np.testing.assert_allclose(rmse, e.rmse, rtol=1e-8, atol=1e-14)
    ok = np.asarray(e.success)
    np.testing.assert_allclose(cond[ok], e.conditioning[ok], atol=1e-10)
    # failed problems: a few junk inliers, K near a double root, where the reference's eigh
    # gap and QCP's deflated cubic both resolve the gap only to ~sqrt(eps)
    np.testing.assert_allclose(cond[~ok], e.conditioning[~ok], atol=1e-6)


def reference_ransac(a, b, w, mode, o):
    with reference_path():
        if mode == "rotation":
            return estimate_rotation(a, b, w, ransac=o)
        return estimate_rigid(a, b, w, scale=mode == "similarity", ransac=o)


@pytest.mark.parametrize("mode", list(MODES))
@pytest.mark.parametrize("outliers", [0.0, 0.4, 0.8])
def test_ransac_parity(mode, outliers):
    from gavision.robust import RansacOptions

    rng = np.random.default_rng(zlib.crc32(f"ransac-{mode}-{outliers}".encode()))
    a, b = ransac_problem(rng, mode, 6, 60, outliers)
    o = RansacOptions(threshold=0.05, seed=3)
    check_ransac(native_ransac(a, b, None, mode, o), reference_ransac(a, b, None, mode, o), mode)


@pytest.mark.parametrize("opts", [
    dict(local_optimization=False), dict(score="ransac"), dict(significance=0.0, min_inliers=20),
    dict(hypotheses_per_round=7, max_round_elements=5000), dict(min_iterations=5, max_iterations=50),
    dict(confidence=0.5, seed=11),
])
def test_ransac_parity_options(opts):
    from gavision.robust import RansacOptions

    rng = np.random.default_rng(13)
    a, b = ransac_problem(rng, "rigid", 5, 80, 0.5)
    o = RansacOptions(threshold=0.05, **opts)
    check_ransac(native_ransac(a, b, None, "rigid", o), reference_ransac(a, b, None, "rigid", o), "rigid")


def test_ransac_parity_weights_pure_noise_and_too_few_points():
    from gavision.robust import RansacOptions

    rng = np.random.default_rng(14)
    a, b = ransac_problem(rng, "rigid", 4, 50, 0.3)
    b[1] = 3.0 * rng.normal(size=(50, 3))  # pure noise: honest failure
    w = rng.uniform(0.2, 2.0, size=(4, 50))
    w[:, ::3] = 0.0  # masked points are never sampled nor counted
    o = RansacOptions(threshold=0.05)
    got = native_ransac(a, b, w, "rigid", o)
    check_ransac(got, reference_ransac(a, b, w, "rigid", o), "rigid")
    assert got[5][1] == Status.TOO_FEW_INLIERS and not got[6][1]
    w2 = np.zeros((1, 50))
    w2[0, :2] = 1.0  # fewer valid points than a sample
    got = native_ransac(a[:1], b[:1], w2, "rigid", o)
    assert got[5][0] == Status.INSUFFICIENT_WEIGHT and not got[11].any()
    np.testing.assert_array_equal(got[0][0], [1.0, 0.0, 0.0, 0.0])


def test_ransac_large_problem_and_threads():
    from gavision.robust import RansacOptions

    rng = np.random.default_rng(15)
    a, b = ransac_problem(rng, "rigid", 1, 1000, 0.6)
    o = RansacOptions(threshold=0.05)
    check_ransac(native_ransac(a, b, None, "rigid", o), reference_ransac(a, b, None, "rigid", o), "rigid")
    a, b = ransac_problem(rng, "rigid", 64, 300, 0.5)
    one, two = native_ransac(a, b, None, "rigid", o, 1), native_ransac(a, b, None, "rigid", o, 2)
    for x, y in zip(one, two):
        np.testing.assert_array_equal(x, y)


# ------------------------------------------------------------------ public entry points
def _both(fn, *args, **kwargs):
    with reference_path():
        ref = fn(*args, **kwargs)
    return fn(*args, **kwargs), ref


def _same_estimate(got, ref, tol=1e-12):
    to = lambda x: np.asarray(x.detach().numpy() if hasattr(x, "detach") else x)  # noqa: E731
    np.testing.assert_array_equal(to(got.status), to(ref.status))
    np.testing.assert_array_equal(to(got.inliers), to(ref.inliers))
    np.testing.assert_array_equal(to(got.num_inliers), to(ref.num_inliers))
    np.testing.assert_array_equal(to(got.num_iterations), to(ref.num_iterations))
    same_rotor(to(got.rotor.components).reshape(-1, 4), to(ref.rotor.components).reshape(-1, 4), tol)
    np.testing.assert_allclose(to(got.rmse), to(ref.rmse), rtol=1e-7, atol=tol)
    np.testing.assert_allclose(to(got.weights), to(ref.weights), atol=tol)
    if hasattr(ref, "translation"):
        np.testing.assert_allclose(to(got.translation), to(ref.translation), atol=tol * 10)
        np.testing.assert_allclose(to(got.scale), to(ref.scale), rtol=tol)
    assert type(got) is type(ref)


@pytest.mark.parametrize("case", ["single", "batch", "weights", "broadcast", "torch64", "torch32"])
def test_public_entry_points_native_equals_reference(case):
    from gavision.robust import RansacOptions

    rng = np.random.default_rng(16)
    a, b = ransac_problem(rng, "similarity", 4, 40, 0.3)
    w = rng.uniform(0.1, 1.0, size=(4, 40))
    args = {"single": (a[0], b[0], None), "batch": (a, b, None), "weights": (a, b, w),
            "broadcast": (a[0], b, None)}.get(case)
    tol = 1e-12
    if case.startswith("torch"):
        torch = pytest.importorskip("torch")
        dt = torch.float64 if case == "torch64" else torch.float32
        args = (torch.as_tensor(a, dtype=dt), torch.as_tensor(b, dtype=dt), None)
        tol = 1e-12 if case == "torch64" else 1e-4
    for fn, kw in [(estimate_rigid, {}), (estimate_rigid, {"scale": True}), (estimate_rotation, {}),
                   (refine_rigid, {"loss": "huber", "loss_scale": 0.05})]:
        got, ref = _both(fn, *args, **kw) if fn is not refine_rigid else _both(
            fn, args[0], args[1], None, args[2], **kw)
        _same_estimate(got, ref, tol)
    if case != "torch32":
        o = RansacOptions(threshold=0.05)
        got, ref = _both(estimate_rigid, *args, scale=True, ransac=o)
        _same_estimate(got, ref, tol)
        got, ref = _both(estimate_rotation, *args, ransac=o)
        _same_estimate(got, ref, tol)


# --------------------------------------------------------------------------------------
# the public native entry point (rigid::estimate): one call does every pass over the data
def _public(mode, a, b, w):
    if mode == "rotation":
        return estimate_rotation(a, b, w)
    return estimate_rigid(a, b, w, scale=mode == "similarity")


def _hard_problem(rng, regime, mode, n=30):
    if regime in ("huge", "tiny", "heavy_weights", "reflection", "collinear"):
        a, b, w = problem(rng, "generic", n, mode)
        if regime == "huge":
            a, b = a * 2.0**400 * 1.3, b * 2.0**400 * 1.3
        elif regime == "tiny":
            a, b = a * 1e-130, b * 1e-130
        elif regime == "heavy_weights":
            w = rng.uniform(0.5, 2.0, size=n) * 1e150
        elif regime == "reflection":
            b = b * np.array([1.0, 1.0, -1.0])
        else:
            a, b, w = problem(rng, "collinear", n, mode)
        return a, b, w
    return problem(rng, regime, n, mode)


@pytest.mark.parametrize("mode", list(MODES))
@pytest.mark.parametrize("regime", REGIMES + ["collinear", "huge", "tiny", "heavy_weights", "reflection"])
@pytest.mark.parametrize("batched", [False, True])
def test_public_native_estimate_parity(mode, regime, batched):
    rng = np.random.default_rng(zlib.crc32(f"{mode}{regime}".encode()))
    a, b, w = _hard_problem(rng, regime, mode)
    if batched:
        a2, b2, w2 = _hard_problem(rng, regime, mode)
        a, b = np.stack([a, a2]), np.stack([b, b2])
        w = None if w is None else np.stack([w, w2])
    got = _public(mode, a, b, w)
    with reference_path():
        ref = _public(mode, a, b, w)
    np.testing.assert_array_equal(np.asarray(got.status), np.asarray(ref.status))
    np.testing.assert_array_equal(np.asarray(got.num_inliers), np.asarray(ref.num_inliers))
    np.testing.assert_array_equal(np.asarray(got.inliers), np.asarray(ref.inliers))
    np.testing.assert_allclose(np.asarray(got.weights), np.asarray(ref.weights), rtol=1e-15)
    assert np.shape(got.rmse) == np.shape(ref.rmse) and type(got.rmse) is type(ref.rmse)
    ok = np.ravel(np.asarray(ref.status) == Status.OK)
    if ok.any():
        gap = float(np.min(np.ravel(ref.conditioning)[ok]))
        tol = 1e-11 * max(1.0, 0.05 / gap)
        same_rotor(np.reshape(got.rotor.components, (-1, 4))[ok],
                   np.reshape(ref.rotor.components, (-1, 4))[ok], tol)
        if mode != "rotation":
            size = float(np.max(np.abs(b)))
            np.testing.assert_allclose(np.reshape(got.translation, (-1, 3))[ok],
                                       np.reshape(ref.translation, (-1, 3))[ok], rtol=0, atol=tol * size * 10)
            np.testing.assert_allclose(np.ravel(got.scale)[ok], np.ravel(ref.scale)[ok], rtol=tol)
    # noise-free data: both rmse are rounding noise, ~eps times the data's size
    np.testing.assert_allclose(np.ravel(got.rmse), np.ravel(ref.rmse), rtol=1e-6,
                               atol=1e-12 * float(np.max(np.abs(b))))
    np.testing.assert_allclose(np.ravel(got.conditioning), np.ravel(ref.conditioning), rtol=0, atol=1e-10)


def test_public_native_reflection_flagged():
    rng = np.random.default_rng(3)
    a = rng.normal(size=(50, 3))
    b = Rotor.from_rotvec([0.2, 0.5, -0.1]).apply(a) * np.array([1.0, -1.0, 1.0]) + 2.0
    for scale in (False, True):
        est = estimate_rigid(a, b, scale=scale)
        assert int(est.status) == Status.REFLECTION and not bool(est.success)
    assert int(estimate_rotation(a, -a).status) == Status.REFLECTION


@pytest.mark.parametrize("batched", [False, True])
def test_public_native_bad_data_raises_like_reference(batched):
    from gavision.errors import OptionError

    rng = np.random.default_rng(4)
    a = rng.normal(size=(2, 10, 3) if batched else (10, 3))
    b = a + 1.0
    w = np.ones(a.shape[:-1])
    wn = w.copy()
    wn[..., 3] = -1.0
    with pytest.raises(OptionError, match="weights"):
        estimate_rigid(a, b, wn)
    wn[..., 3] = np.nan
    with pytest.raises(NonFiniteError, match="weights"):
        estimate_rigid(a, b, wn)
    for name in ("src", "dst"):
        x = a.copy()
        x[..., 2, 1] = np.nan
        args = (x, b) if name == "src" else (a, x)
        with pytest.raises(NonFiniteError, match=name):
            estimate_rigid(*args, w)
        with pytest.raises(NonFiniteError, match=name):
            estimate_rotation(*args)


class _Counter:
    """Counts calls into numpy's reduction functions and numpy.linalg (ndarray methods and
    ufuncs cannot be patched: the allocation bound below catches their temporaries)."""

    NAMES = ("sum", "max", "min", "amax", "amin", "any", "all", "mean", "einsum", "matmul")

    def __init__(self, monkeypatch):
        self.calls = []
        for name in self.NAMES:
            if hasattr(np, name) and not isinstance(getattr(np, name), np.ufunc):
                monkeypatch.setattr(np, name, self._wrap(name, getattr(np, name)))
        for name in ("svd", "svdvals", "eigh", "det", "norm"):
            monkeypatch.setattr(np.linalg, name, self._wrap("linalg." + name, getattr(np.linalg, name)))

    def _wrap(self, name, fn):
        def counted(*args, **kwargs):
            self.calls.append(name)
            return fn(*args, **kwargs)
        return counted


@pytest.mark.parametrize("case", ["single", "single_weights", "batch", "batch_weights", "rotation",
                                  "similarity", "one_batch", "one_weights"])
def test_public_native_call_makes_no_numpy_pass_over_points(case, monkeypatch):
    """A native-path estimate_rigid / estimate_rotation reads the points only in C++: no
    numpy reduction runs and no array of the points' size is allocated in Python."""
    import tracemalloc

    rng = np.random.default_rng(5)
    shape = {"batch": (20, 5000, 3), "one": (1, 100_000, 3)}.get(case.split("_")[0], (100_000, 3))
    a = rng.normal(size=shape)
    b = Rotor.from_rotvec([0.1, 0.2, 0.3]).apply(a) + 1.0 + 0.01 * rng.normal(size=shape)
    w = rng.uniform(0.5, 1.0, size=shape[:-1]) if case.endswith("weights") else None
    fn = {"rotation": lambda: estimate_rotation(a, b, w),
          "similarity": lambda: estimate_rigid(a, b, w, scale=True)}.get(case, lambda: estimate_rigid(a, b, w))
    fn()  # warm caches (constant views, imports)
    counter = _Counter(monkeypatch)
    tracemalloc.start()
    try:
        est = fn()
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    monkeypatch.undo()
    assert counter.calls == [], counter.calls
    npts = int(np.prod(shape[:-1]))
    # a numpy pass would allocate >= one byte a point (a mask) and usually 8-24 (temporaries)
    assert peak < npts // 4, peak
    assert bool(np.all(est.success))


@pytest.mark.parametrize("mode", list(MODES))
def test_ransac_chunking_invariant(mode):
    """The native loop (ransac.h) runs each problem on its own: splitting a batch into
    chunks with problem_offset gives the same results, run after run."""
    rng = np.random.default_rng(17)
    a, b = ransac_problem(rng, mode, 6, 50, 0.4)
    args = (MODES[mode], 0.05, 0.9999, 20, 2000, 5, True, True, 10, -1, 0.01, 100, 1 << 22)
    whole = mod.rigid_ransac(a, b, None, *args)
    parts = [mod.rigid_ransac(a[lo:lo + 2], b[lo:lo + 2], None, *args, problem_offset=lo) for lo in (0, 2, 4)]
    again = mod.rigid_ransac(a, b, None, *args)
    for k, x in enumerate(whole):
        np.testing.assert_array_equal(x, np.concatenate([p[k] for p in parts]))
        np.testing.assert_array_equal(x, again[k])


def test_refine_reports_non_finite_weights_from_the_kernel():
    """rigid_refine flags NaN / inf points from its own weight pass (the caller raises
    without scanning the (B, N) weights in Python)."""
    rng = np.random.default_rng(9)
    a = rng.normal(size=(3, 20, 3))
    b = a + 1.0
    assert mod.rigid_refine(a, b, None, None, None, None, False, 2, 0.1, 20, 1e-10)[-1] is False
    a[1, 4, 2] = np.nan
    assert mod.rigid_refine(a, b, None, None, None, None, False, 2, 0.1, 20, 1e-10)[-1] is True
    with pytest.raises(NonFiniteError, match="src"):
        refine_rigid(a, b)


def _fields(est):
    names = [f.name for f in dataclasses.fields(est)]
    return {k: getattr(est, k) for k in names}


@pytest.mark.parametrize("mode", list(MODES))
@pytest.mark.parametrize("weighted", [False, True])
@pytest.mark.parametrize("dtype", [np.float64, np.float32])
@pytest.mark.parametrize("cov", [False, True])
def test_batch_of_one_equals_general_batch_path(mode, weighted, dtype, cov):
    """A (1, N, 3) batch takes the single-problem binding (registration._single, rigid_single): the
    same fields, shapes, dtypes and values (to rounding) as the general batched call, of
    which it is the first row, and as the reference path."""
    rng = np.random.default_rng(zlib.crc32(f"{mode}{weighted}".encode()))
    a, b, w = problem(rng, "generic", 12, mode)
    w = rng.uniform(0.2, 2.0, size=12) if weighted else None
    a1, b1 = a[None].astype(dtype), b[None].astype(dtype)
    w1 = None if w is None else w[None].astype(dtype)
    a2, b2 = np.concatenate([a1, a1[:, ::-1]]), np.concatenate([b1, b1[:, ::-1]])
    w2 = None if w is None else np.concatenate([w1, w1[:, ::-1]])
    def pub(a, b, w):
        if mode == "rotation":
            return estimate_rotation(a, b, w, return_covariance=cov)
        return estimate_rigid(a, b, w, scale=mode == "similarity", return_covariance=cov)

    one, two = pub(a1, b1, w1), pub(a2, b2, w2)
    with reference_path():
        ref = pub(a1, b1, w1)
    f1, f2, fr = _fields(one), _fields(two), _fields(ref)
    assert type(one) is type(two) and f1.keys() == f2.keys()
    for k, v in f1.items():
        v2 = f2[k]
        if v2 is None:
            assert v is None, k
            continue
        if k == "rotor":
            v, v2 = v.components, v2.components
            assert type(one.rotor) is Rotor and one.rotor.shape == (1,)
        x, y = np.asarray(v), np.asarray(v2)[:1]
        assert type(v) is np.ndarray, (k, type(v))
        assert x.shape == y.shape and x.dtype == y.dtype, (k, x.shape, y.shape, x.dtype, y.dtype)
        if x.dtype == bool or x.dtype.kind == "i":
            np.testing.assert_array_equal(x, y, err_msg=k)
        else:
            np.testing.assert_allclose(x, y, rtol=1e-12, atol=1e-12, err_msg=k)
        xr = np.asarray(fr[k].components if k == "rotor" else fr[k])
        assert xr.shape == x.shape, (k, xr.shape, x.shape)
    np.testing.assert_array_equal(one.status, ref.status)
    same_rotor(one.rotor.components.reshape(-1, 4), np.asarray(ref.rotor.components).reshape(-1, 4),
               1e-6 if dtype == np.float32 else 1e-10)


def test_batch_of_one_bad_input_and_structure_fall_back():
    """Structure the batch-of-one path does not take (non-contiguous, broadcast weights,
    N too small, mixed dtypes) reaches the general path, with its results and errors."""
    from gavision.errors import OptionError, ShapeError

    rng = np.random.default_rng(9)
    a = rng.normal(size=(1, 10, 3))
    b = Rotor.from_rotvec([0.3, -0.2, 0.1]).apply(a) + 1.0
    base = estimate_rigid(a, b)
    for args in [(a[:, ::-1], b[:, ::-1]), (a, b, np.ones(10)), (a.astype(np.float32), b),
                 (np.asfortranarray(a), b)]:
        est = estimate_rigid(*args)
        assert est.rotor.shape == (1,) and bool(est.success[0])
        same_rotor(est.rotor.components.reshape(-1, 4), base.rotor.components.reshape(-1, 4), 1e-6)
    with pytest.raises(ShapeError):
        estimate_rigid(a[:, :2], b[:, :2])
    x = a.copy()
    x[0, 3, 1] = np.nan
    with pytest.raises(NonFiniteError, match="src"):
        estimate_rigid(x, b)
    w = np.ones((1, 10))
    w[0, 2] = -1.0
    with pytest.raises(OptionError, match="weights"):
        estimate_rigid(a, b, w)


@pytest.mark.parametrize("mode", list(MODES))
@pytest.mark.parametrize("weighted", [False, True, "tiny"])
@pytest.mark.parametrize("dtype", [np.float64, np.float32])
@pytest.mark.parametrize("cov", [False, True])
def test_single_problem_result_built_natively_equals_general_path(mode, weighted, dtype, cov):
    """One (N, 3) problem: the result rigid_single builds in C++ (registration._single) has
    the general batched call's first row in every field, of the same types (numpy scalars
    for the batch-shaped fields), dtypes and values (to rounding), the reference path's
    shapes and status, and behaves as a frozen dataclass (replace, no assignment)."""
    rng = np.random.default_rng(zlib.crc32(f"single{mode}{weighted}{dtype}".encode()))
    a, b, _ = problem(rng, "generic", 11, mode)
    w = None
    if weighted:  # "tiny": weights the kernel rescales by a power of two
        w = rng.uniform(0.2, 2.0, size=11) * (1e-200 if weighted == "tiny" else 1.0)
    a, b = a.astype(dtype), b.astype(dtype)
    w = None if w is None or (weighted == "tiny" and dtype == np.float32) else w.astype(dtype)

    def pub(a, b, w):
        if mode == "rotation":
            return estimate_rotation(a, b, w, return_covariance=cov)
        return estimate_rigid(a, b, w, scale=mode == "similarity", return_covariance=cov)

    one = pub(a, b, w)
    two = pub(np.stack([a, a[::-1]]), np.stack([b, b[::-1]]), None if w is None else np.stack([w, w[::-1]]))
    with reference_path():
        ref = pub(a, b, w)
    assert type(one) is type(two) is type(ref)
    f1, f2, fr = _fields(one), _fields(two), _fields(ref)
    assert list(one.__dict__) == list(f1), "fields stored in declaration order"
    for k, v in f1.items():
        if f2[k] is None:
            assert v is None and fr[k] is None, k
            continue
        if k == "rotor":
            assert type(v) is Rotor and v.shape == ()
            v, v2, vr = v.components, f2[k].components[0], fr[k].components
        else:
            v2, vr = f2[k][0], fr[k]
        # numpy scalars of the same dtype (the batched call's int64 rows may be longlong)
        assert type(v) is type(v2) or (isinstance(v, np.generic) and isinstance(v2, np.generic)), (k, type(v))
        x, y = np.asarray(v), np.asarray(v2)
        assert x.shape == y.shape == np.shape(vr) and x.dtype == y.dtype, (k, x.shape, y.shape, x.dtype)
        if x.dtype == bool or x.dtype.kind == "i":
            np.testing.assert_array_equal(x, y, err_msg=k)
        else:
            np.testing.assert_allclose(x, y, rtol=1e-12, atol=1e-12, err_msg=k)
    if w is not None:  # the weights used: w, or w over the power of two the kernel scaled by
        k = w[0] / one.weights[0]
        assert k == 1.0 if weighted is True else k == 2.0 ** np.round(np.log2(k)) and k < 1e-150
        np.testing.assert_allclose(one.weights * k, w, rtol=1e-15, atol=0)
        np.testing.assert_array_equal(one.inliers, w > 0)
    assert int(one.status) == int(ref.status) == int(Status.OK)
    same_rotor(one.rotor.components[None], np.asarray(ref.rotor.components)[None],
               1e-6 if dtype == np.float32 else 1e-10)
    with pytest.raises(dataclasses.FrozenInstanceError):
        one.rmse = 0.0
    assert dataclasses.replace(one, noise_ratio=np.float64(2.0)).noise_ratio == 2.0


def test_single_problem_structure_it_does_not_take_returns_none():
    """rigid_single gives None (the general path then converts or raises) for structure it
    does not take, and the public call still answers through the general path."""
    from gavision import registration

    rng = np.random.default_rng(3)
    a = rng.normal(size=(10, 3))
    b = Rotor.from_rotvec([0.3, -0.2, 0.1]).apply(a) + 1.0
    base = estimate_rigid(a, b)
    assert registration._single(a, b, None, 1, False) is not None
    for args in [(a[::-1], b[::-1], None), (a.astype(np.float32), b, None), (a, b, np.ones(9)),
                 (a, b, np.ones(10, dtype=np.float32)), (a[:2], b[:2], None), (np.asfortranarray(a), b, None),
                 (a[None, None], b[None, None], None), (np.stack([a, a]), np.stack([b, b]), None)]:
        assert registration._single(*args, 1, False) is None
    for args in [(a[::-1], b[::-1]), (a.astype(np.float32), b), (np.asfortranarray(a), b)]:
        est = estimate_rigid(*args)
        assert est.rotor.shape == () and bool(est.success)
        same_rotor(est.rotor.components[None], base.rotor.components[None], 1e-6)
    with pytest.raises(ValueError, match="mode"):
        _native.get().rigid_single(a, b, None, 3, False)


def test_single_problem_overflow_keeps_finite_numbers():
    """Finite data whose fit overflows: NON_FINITE with finite numbers (no NaN dressed as a
    result), as the general path reports it; NaN data raise naming the argument."""
    a = np.array([[1e308, 0, 0], [-1e308, 0, 0], [0, 1e308, 0], [0, 0, -1e308]])
    est, ref = estimate_rigid(a, a[::-1].copy(), scale=True), None
    with reference_path():
        ref = estimate_rigid(a, a[::-1].copy(), scale=True)
    assert int(est.status) == int(ref.status)
    for k in ("rmse", "scale", "conditioning"):
        assert np.isfinite(getattr(est, k)), k
    x = a.copy()
    x[1, 1] = np.inf
    with pytest.raises(NonFiniteError, match="src"):
        estimate_rigid(x, a)


@pytest.mark.parametrize("what", ["rotation", "rigid", "similarity"])
def test_native_ransac_public_call_makes_no_numpy_pass_and_flags_non_finite(what):
    # the kernel checks finiteness, writes the weights field and the no-model score, so the
    # public RANSAC call makes no numpy pass over the points; NaN raises naming the argument
    from test_native_pnp import _numpy_passes

    from gavision.errors import NonFiniteError

    rng = np.random.default_rng(3)
    n = 120
    a = rng.normal(size=(n, 3))
    b = gv.Rotor.from_rotvec([0.2, -0.1, 0.3]).apply(a) + (0.0 if what == "rotation" else 1.0)
    b[:30] = rng.normal(size=(30, 3))
    opts = gv.RansacOptions(threshold=0.05, seed=1)
    fn = {"rotation": lambda x, y: gv.estimate_rotation(x, y, ransac=opts),
          "rigid": lambda x, y: gv.estimate_rigid(x, y, ransac=opts),
          "similarity": lambda x, y: gv.estimate_rigid(x, y, scale=True, ransac=opts)}[what]
    assert _numpy_passes(lambda: fn(a, b), n) == []
    est = fn(a, b)
    assert bool(est.success) and int(est.num_inliers) >= 85
    np.testing.assert_array_equal(np.asarray(est.weights), np.asarray(est.inliers).astype(float))
    for name, (x, y) in (("src", (np.where(np.arange(n)[:, None] == 7, np.nan, a), b)),
                         ("dst", (a, np.where(np.arange(n)[:, None] == 9, np.inf, b)))):
        with pytest.raises(NonFiniteError, match=name):
            fn(x, y)


@pytest.mark.parametrize("with_init", [False, True])
def test_native_refine_rigid_makes_no_numpy_pass(with_init):
    # the IRLS and the post-solve reflection check both run in the kernel (rigid.h refine)
    from test_native_pnp import _numpy_passes

    rng = np.random.default_rng(5)
    n = 150
    a = rng.normal(size=(n, 3))
    b = gv.Rotor.from_rotvec([0.3, 0.1, -0.2]).apply(a) + 2.0 + 0.01 * rng.normal(size=(n, 3))
    init = gv.estimate_rigid(a, b) if with_init else None
    assert _numpy_passes(lambda: gv.refine_rigid(a, b, init), n) == []
    assert bool(gv.refine_rigid(a, b, init).success)


@pytest.mark.parametrize("call", ["estimate_mixed_dtype", "ransac", "refine", "refine_init", "batch_ransac"])
def test_weighted_native_calls_make_no_numpy_pass_and_check_the_weights(call):
    """The kernels check the weights (>= 0, finite) in their input pass: a weighted call
    makes no numpy pass over the points, and a bad weight raises the reference path's
    typed error naming ``weights`` (negative: OptionError; NaN / inf: NonFiniteError)."""
    from test_native_pnp import _numpy_passes

    from gavision.errors import OptionError

    rng = np.random.default_rng(8)
    n = 140
    batch = (2,) if call == "batch_ransac" else ()
    a = rng.normal(size=batch + (n, 3))
    b = gv.Rotor.from_rotvec([0.1, 0.4, -0.2]).apply(a) + 1.5 + 0.001 * rng.normal(size=a.shape)
    b[..., :20, :] = rng.normal(size=batch + (20, 3))
    w = rng.uniform(0.5, 2.0, batch + (n,))
    opts = gv.RansacOptions(threshold=0.05, seed=2)
    init = gv.estimate_rigid(a, b, ransac=opts)
    fn = {"estimate_mixed_dtype": lambda ww: gv.estimate_rigid(a, b, weights=ww),
          "ransac": lambda ww: gv.estimate_rigid(a, b, weights=ww, ransac=opts),
          "refine": lambda ww: gv.refine_rigid(a, b, weights=ww, loss_scale=0.05),
          "refine_init": lambda ww: gv.refine_rigid(a, b, init, weights=ww, loss_scale=0.05),
          "batch_ransac": lambda ww: gv.estimate_rotation(a, b - 1.5, weights=ww, ransac=opts)}[call]
    if call == "estimate_mixed_dtype":  # float64 points, float32 weights: the converted call
        w = w.astype(np.float32)
    fn(w)  # warm
    assert _numpy_passes(lambda: fn(w), n) == []
    est = fn(w)
    with reference_path():
        ref = fn(w)
    assert np.array_equal(np.asarray(est.status), np.asarray(ref.status))
    if call != "estimate_mixed_dtype":
        assert np.all(np.asarray(est.success))
        np.testing.assert_array_equal(np.asarray(est.inliers), np.asarray(ref.inliers))
        np.testing.assert_allclose(np.asarray(est.rotor.components), np.asarray(ref.rotor.components),
                                   atol=1e-7)
    for bad, err in ((-1.0, OptionError), (np.nan, NonFiniteError), (np.inf, NonFiniteError)):
        wb = w.copy()
        wb[..., 11] = bad
        for path in ("native", "reference"):
            with pytest.raises(err, match="weights"):
                if path == "native":
                    fn(wb)
                else:
                    with reference_path():
                        fn(wb)
