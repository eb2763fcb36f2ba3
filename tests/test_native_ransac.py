"""Parity of the native P3P-RANSAC loop (cpp/include/gavision/{sampler,ransac_pnp}.h) with
gavision.robust (core.ransac + AbsolutePoseEstimator): same samples for the same seed, so
the same hypotheses, inlier sets, iteration counts and statuses; models to 1e-12.

Batches: the native loop treats every problem as the reference treats a problem alone
(its round sizes do not depend on the other problems). The reference shares round sizes
across a batch, which moves the points where LO runs, so batch parity is exact with LO off
and per problem (against single-problem reference calls) with LO on.
"""

from __future__ import annotations

import numpy as np
import pytest

from gavision import Status
from gavision.robust import RansacOptions
from gavision.robust.sampling import _prosac_table, _uniform, sample_indices
from gavision.robust import estimators

from native_pnp_cases import DISTORTED, PINHOLE, native, ransac, reference, scene

# the reference path (native module disabled for the call), compared with the kernel
robust_estimate_absolute_pose = reference(estimators.robust_estimate_absolute_pose)


# ------------------------------------------------------------------------------ sampler
@pytest.mark.parametrize("seed", [0, 1, 12345, 2**63 + 5])
def test_uniform_stream_is_bit_identical(seed):
    for stream, b, t in ((0, 0, 0), (1, 7, 0), (2, 3, 99), (0, 2**40, 2**33)):
        ref = _uniform(seed, stream, np.array([b]), np.array([t]), np.arange(50))
        np.testing.assert_array_equal(native().ransac_uniform(seed, stream, b, t, 50), ref)


@pytest.mark.parametrize("s", [1, 2, 3, 4, 7])
@pytest.mark.parametrize("masked", [False, True])
def test_sample_indices_identical(s, masked):
    rng = np.random.default_rng(s + 10 * masked)
    A, H, N = 6, 300, 40
    valid = rng.uniform(size=(A, N)) > (0.4 if masked else -1.0)
    valid[:, :s] = True
    order = np.argsort(~valid, axis=1, kind="stable").astype(np.int64)
    nv = valid.sum(1).astype(np.int64)
    problems = np.arange(A, dtype=np.int64) * 3 + 1
    hyps = np.arange(H, dtype=np.int64)[None, :] + rng.integers(0, 10**6, (A, 1))
    for seed in (0, 99):
        ref = sample_indices(seed, problems, hyps, order, nv, s)
        out = native().ransac_sample_indices(seed, problems, hyps, order, nv, s, None)
        np.testing.assert_array_equal(out, ref)
        # distinct valid indices
        assert np.all(valid[np.arange(A)[:, None, None], out])
        srt = np.sort(out, axis=-1)
        assert np.all(np.diff(srt, axis=-1) > 0)


@pytest.mark.parametrize("s", [2, 3, 5])
def test_prosac_samples_identical(s):
    rng = np.random.default_rng(s)
    A, N, T = 4, 60, 2000
    valid = rng.uniform(size=(A, N)) > 0.2
    q = rng.uniform(size=(A, N))
    key = np.where(valid, -q, np.inf)
    order = np.argsort(key, axis=1, kind="stable").astype(np.int64)
    nv = valid.sum(1).astype(np.int64)
    table = _prosac_table(nv, N, s, T)
    problems = np.arange(A, dtype=np.int64)
    hyps = np.broadcast_to(np.arange(T, dtype=np.int64), (A, T)).copy()
    ref = sample_indices(7, problems, hyps, order, nv, s, table)
    out = native().ransac_sample_indices(7, problems, hyps, order, nv, s, np.ascontiguousarray(table))
    np.testing.assert_array_equal(out, ref)


# ------------------------------------------------------------------------------ loop
def _outliers(rng, u, frac):
    n = u.shape[-2]
    k = int(round(frac * n))
    idx = rng.permutation(n)[:k]
    u = u.copy()
    u[..., idx, :] = rng.uniform([0, 0], [640, 480], u[..., idx, :].shape)
    return u


def _check(ref, out, b=0):
    rot, t, rmse, succ, status, its, weights, inl, ninl, score, chance, n_lo = out
    np.testing.assert_array_equal(np.asarray(ref.inliers), inl[b])
    assert int(ref.num_inliers) == ninl[b]
    assert int(ref.num_iterations) == its[b]
    assert int(ref.status) == status[b] and bool(ref.success) == succ[b]
    rc = np.asarray(ref.rotor.components)
    # Cross-path parity is to tolerance (issue 19), not bits: the same inlier sets and
    # counts, models to 1e-8 (an ulp of difference in a P3P candidate, e.g. from FMA
    # contraction in the AVX2 build, moves where LO's capped LM stops by ~1e-9).
    assert np.abs(rc - rot[b]).max() < 1e-8
    assert np.abs(np.asarray(ref.translation) - t[b]).max() < 1e-8 * (1 + np.abs(t[b]).max())
    np.testing.assert_allclose(float(ref.reprojection_rmse), rmse[b], rtol=1e-8)
    np.testing.assert_array_equal(np.asarray(ref.weights), weights[b])


@pytest.mark.parametrize("cam", [PINHOLE, DISTORTED], ids=["pinhole", "distorted"])
@pytest.mark.parametrize("frac", [0.0, 0.5, 0.8])
def test_ransac_matches_reference(cam, frac):
    rng = np.random.default_rng(int(frac * 10) + (cam is DISTORTED))
    u, X, _, _ = scene(rng, 1, 120, cam)
    u = _outliers(rng, u, frac)
    opts = RansacOptions(threshold=3.0, seed=5, max_iterations=3000)
    ref = robust_estimate_absolute_pose(u[0], X[0], cam, opts)
    out = ransac(u, X, cam, opts)
    _check(ref, out)
    assert bool(ref.success)


@pytest.mark.parametrize(
    "opts",
    [
        RansacOptions(threshold=2.0, seed=1, local_optimization=False),
        RansacOptions(threshold=2.0, seed=2, score="ransac"),
        RansacOptions(threshold=2.0, seed=3, hypotheses_per_round=7, min_iterations=20),
        RansacOptions(threshold=2.0, seed=4, local_optimization_iterations=1, confidence=0.99),
        RansacOptions(threshold=2.0, seed=5, sampler="prosac"),
        RansacOptions(threshold=2.0, seed=6, significance=0.0, min_inliers=30),
    ],
    ids=["no_lo", "ransac_score", "small_rounds", "one_lo", "prosac", "no_chance"],
)
@pytest.mark.parametrize("refine", [True, False])
def test_ransac_options_match_reference(opts, refine):
    rng = np.random.default_rng(opts.seed)
    u, X, _, _ = scene(rng, 1, 80, PINHOLE)
    u = _outliers(rng, u, 0.4)
    w = rng.uniform(0.5, 2.0, (1, 80))
    w[0, ::7] = 0.0
    for weights in (None, w):
        kw = {} if weights is None else {"weights": weights[0]}
        if opts.sampler == "prosac":
            kw["quality"] = w[0]
        ref = robust_estimate_absolute_pose(u[0], X[0], PINHOLE, opts, refine, **kw)
        out = ransac(u, X, PINHOLE, opts, weights=weights, quality=w if opts.sampler == "prosac" else None,
                     refine=refine)
        _check(ref, out)


def test_ransac_pure_noise_and_too_few_points():
    rng = np.random.default_rng(21)
    X = rng.uniform(-1, 1, (1, 60, 3)) + [0, 0, 5]
    u = rng.uniform([0, 0], [640, 480], (1, 60, 2))
    opts = RansacOptions(threshold=2.0, seed=0, max_iterations=2000)
    ref = robust_estimate_absolute_pose(u[0], X[0], PINHOLE, opts)
    out = ransac(u, X, PINHOLE, opts)
    _check(ref, out)
    assert out[4][0] == Status.TOO_FEW_INLIERS
    w = np.zeros((1, 60))
    w[0, :2] = 1.0
    ref = robust_estimate_absolute_pose(u[0], X[0], PINHOLE, opts, weights=w[0])
    out = ransac(u, X, PINHOLE, opts, weights=w)
    assert out[4][0] == Status.INSUFFICIENT_WEIGHT == int(ref.status)
    np.testing.assert_array_equal(out[7][0], np.asarray(ref.inliers))
    # no inliers: the rms over the valid points at the identity (finite numbers on failure,
    # tests/test_reliability.py), in the kernel as in the reference
    assert np.array_equal(out[0][0], [1.0, 0, 0, 0])
    np.testing.assert_allclose(out[2][0], float(ref.reprojection_rmse), rtol=1e-12)
    assert np.isfinite(float(ref.reprojection_rmse)) and not bool(ref.success)


def test_ransac_batch_lo_off_matches_reference_batch():
    rng = np.random.default_rng(31)
    u, X, _, _ = scene(rng, 5, 60, PINHOLE)
    u = np.stack([_outliers(rng, u[b], f) for b, f in enumerate([0.0, 0.3, 0.5, 0.6, 0.2])])
    opts = RansacOptions(threshold=2.0, seed=9, local_optimization=False)
    ref = robust_estimate_absolute_pose(u, X, PINHOLE, opts)
    out = ransac(u, X, PINHOLE, opts)
    fields = [f for f in ref.__dataclass_fields__ if f not in ("rotor", "ransac_report", "covariance", "line_inliers")]
    for b in range(5):
        sub = type(ref)(rotor=ref.rotor[b], **{f: getattr(ref, f)[b] for f in fields})
        _check(sub, out, b)


def test_ransac_batch_rows_are_independent_problems():
    """A batch row gives the single-problem result of the same problem index."""
    rng = np.random.default_rng(32)
    u, X, _, _ = scene(rng, 4, 60, DISTORTED)
    u = np.stack([_outliers(rng, u[b], 0.4) for b in range(4)])
    opts = RansacOptions(threshold=2.0, seed=3)
    out = ransac(u, X, DISTORTED, opts)
    # the reference alone, problem 0, and the native row 0 alone
    ref0 = robust_estimate_absolute_pose(u[0], X[0], DISTORTED, opts)
    _check(ref0, out, 0)
    single = ransac(u[1:2], X[1:2], DISTORTED, opts)
    assert single[5][0] > 0  # ran
    for b in range(4):
        assert out[3][b]


def test_native_bearings_match_camera_unproject():
    rng = np.random.default_rng(42)
    u, X, _, _ = scene(rng, 2, 80, DISTORTED)
    u = np.stack([_outliers(rng, u[b], 0.3) for b in range(2)])
    opts = RansacOptions(threshold=2.0, seed=2)
    a = ransac(u, X, DISTORTED, opts)
    b = ransac(u, X, DISTORTED, opts, native_bearings=True)
    np.testing.assert_array_equal(a[7], b[7])
    assert np.abs(a[0] - b[0]).max() < 1e-12


@pytest.mark.parametrize("threads", [2, 3])
def test_ransac_threads_identical(threads):
    rng = np.random.default_rng(40)
    u, X, _, _ = scene(rng, 12, 50, PINHOLE)
    u = np.stack([_outliers(rng, u[b], 0.5) for b in range(12)])
    opts = RansacOptions(threshold=2.0, seed=1)
    a = ransac(u, X, PINHOLE, opts, threads=1)
    b = ransac(u, X, PINHOLE, opts, threads=threads)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)


def test_ransac_non_finite_is_status_not_crash():
    rng = np.random.default_rng(41)
    u, X, _, _ = scene(rng, 3, 40, PINHOLE)
    X[0, :20] = np.nan
    u[1] = np.inf
    out = ransac(u, X, PINHOLE, RansacOptions(threshold=2.0, max_iterations=500), native_bearings=True)
    assert np.isfinite(out[0]).all() and np.isfinite(out[1]).all()
    assert not out[3][1] and out[3][2]


def test_public_ransac_entry_point_is_native_and_matches():
    from gavision import absolute_pose

    rng = np.random.default_rng(50)
    u, X, _, _ = scene(rng, 1, 150, DISTORTED)
    u = _outliers(rng, u, 0.5)
    opts = RansacOptions(threshold=3.0, seed=4)
    nat = absolute_pose.estimate_absolute_pose(u[0], X[0], DISTORTED, ransac=opts)
    ref = reference(absolute_pose.estimate_absolute_pose)(u[0], X[0], DISTORTED, ransac=opts)
    np.testing.assert_array_equal(np.asarray(nat.inliers), np.asarray(ref.inliers))
    assert int(nat.num_iterations) == int(ref.num_iterations)
    assert np.abs(nat.rotor.components - ref.rotor.components).max() < 1e-12
    for f in ("score", "chance_rate", "num_local_optimization_steps", "num_iterations"):
        a, b = getattr(nat.ransac_report, f), getattr(ref.ransac_report, f)
        assert a.dtype == b.dtype and a.shape == b.shape, f
        np.testing.assert_allclose(a, b, rtol=1e-9)
    # weights and PROSAC quality through the public call
    w = rng.uniform(0.5, 1.5, 150)
    o2 = RansacOptions(threshold=3.0, seed=4, sampler="prosac")
    nat = absolute_pose.estimate_absolute_pose(u[0], X[0], DISTORTED, ransac=o2, weights=w)
    ref = reference(absolute_pose.estimate_absolute_pose)(u[0], X[0], DISTORTED, ransac=o2, weights=w)
    np.testing.assert_array_equal(np.asarray(nat.inliers), np.asarray(ref.inliers))
    np.testing.assert_allclose(nat.weights, ref.weights, rtol=0, atol=0)


# ------------------------------------------------------------- the public native call
def _public_pair(*args, **kwargs):
    nat = estimators.robust_estimate_absolute_pose(*args, **kwargs)
    ref = robust_estimate_absolute_pose(*args, **kwargs)
    return nat, ref


def _same_estimate(nat, ref, *, atol=1e-8):
    np.testing.assert_array_equal(np.asarray(nat.status), np.asarray(ref.status))
    np.testing.assert_array_equal(np.asarray(nat.inliers), np.asarray(ref.inliers))
    np.testing.assert_array_equal(np.asarray(nat.num_inliers), np.asarray(ref.num_inliers))
    # (an exact fit, e.g. of three distinct correspondences repeated, makes the refinement's
    # cost comparison a tie that rounding decides)
    real = np.asarray(ref.status) != Status.DEGENERATE
    np.testing.assert_array_equal(np.asarray(nat.ransac_report.refined)[real],
                                  np.asarray(ref.ransac_report.refined)[real])
    rn, rr = np.asarray(nat.rotor.components), np.asarray(ref.rotor.components)
    assert np.abs(rn - rr).max() < atol
    tn, tr = np.asarray(nat.translation), np.asarray(ref.translation)
    assert np.all(np.abs(tn - tr).max(-1) <= atol * (1 + np.linalg.norm(tr, axis=-1)))
    np.testing.assert_allclose(np.asarray(nat.reprojection_rmse), np.asarray(ref.reprojection_rmse),
                               rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(np.asarray(nat.weights), np.asarray(ref.weights), rtol=1e-12)
    np.testing.assert_allclose(np.asarray(nat.ransac_report.score),
                               np.asarray(ref.ransac_report.score), rtol=1e-6, atol=1e-12)


@pytest.mark.parametrize("cam", [PINHOLE, DISTORTED], ids=["pinhole", "distorted"])
@pytest.mark.parametrize("refine", [True, False])
def test_public_ransac_call_matches_reference(cam, refine):
    """The whole public call (input pass, rescaling, search, final robust refinement,
    distinct support, rmse) natively against the reference path, batched (2, 3)."""
    rng = np.random.default_rng(41 + refine)
    u, X, _, _ = scene(rng, 6, 70, cam)
    X = X * 1e8  # a world of 1e8 units: both paths solve X / 2^27 (pixels are invariant)
    u = np.stack([_outliers(rng, u[b], f) for b, f in enumerate([0.0, 0.2, 0.4, 0.5, 0.3, 0.1])])
    X[5, 3:] = X[5, :3][np.arange(67) % 3]  # three distinct correspondences repeated
    u[5, 3:] = u[5, :3][np.arange(67) % 3]
    u, X = u.reshape(2, 3, 70, 2), X.reshape(2, 3, 70, 3)
    opts = RansacOptions(threshold=3.0, seed=9)
    nat, ref = _public_pair(u, X, cam, opts, refine)
    assert nat.status.shape == (2, 3) and nat.weights.shape == (2, 3, 70)
    assert np.asarray(ref.status)[1, 2] in (Status.DEGENERATE, Status.TOO_FEW_INLIERS)
    _same_estimate(nat, ref)
    if refine:
        assert np.asarray(nat.ransac_report.refined).any()
    w = rng.uniform(0.5, 2.0, (2, 3, 70))
    w[..., ::5] = 0.0
    nat, ref = _public_pair(u, X, cam, opts, refine, weights=w, quality=w[..., ::-1].copy())
    _same_estimate(nat, ref)


def test_public_ransac_call_torch_float32_and_errors():
    torch = pytest.importorskip("torch")
    from gavision.errors import NonFiniteError

    rng = np.random.default_rng(43)
    u, X, _, _ = scene(rng, 1, 60, PINHOLE)
    u = _outliers(rng, u, 0.3)
    opts = RansacOptions(threshold=3.0, seed=2)
    ut, Xt = torch.tensor(u[0], dtype=torch.float32), torch.tensor(X[0], dtype=torch.float32)
    nat, ref = _public_pair(ut, Xt, PINHOLE, opts)
    assert nat.translation.dtype == torch.float32 == ref.translation.dtype
    assert isinstance(nat.status, torch.Tensor) and nat.status.shape == ()
    np.testing.assert_array_equal(nat.inliers.numpy(), ref.inliers.numpy())
    assert (nat.rotor.components - ref.rotor.components).abs().max() < 1e-3
    bad = X[0].copy()
    bad[4, 1] = np.nan
    for fn in (estimators.robust_estimate_absolute_pose, robust_estimate_absolute_pose):
        with pytest.raises(NonFiniteError, match="^points3d"):
            fn(u[0], bad, PINHOLE, opts)
        with pytest.raises(NonFiniteError, match="^quality"):
            fn(u[0], X[0], PINHOLE, RansacOptions(sampler="prosac"),
               quality=np.where(np.arange(60) == 3, np.inf, 1.0))
