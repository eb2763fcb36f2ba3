"""Parity of the native fundamental-matrix RANSAC (two_view_ransac.h FundamentalEstimator
through ransac.h, bound as tv_fundamental_ransac) with the reference path of
gavision.two_view.estimate_fundamental (gavision.robust + FundamentalEstimator, run with
native kernels disabled): same statuses, same inlier sets, F equal up to scale and sign,
on clean, noisy, 25 / 50 / 75 % outliers, planar (degenerate for F), pure noise, float32,
batch vs single problems and the baseline (non-AVX2) build."""

from __future__ import annotations

import importlib

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import gavision as gv
from gavision import _native
from gavision import two_view as tvm
from gavision.status import Status

from conftest import run_reference

nat = _native.get()
pytestmark = pytest.mark.skipif(nat is None or not hasattr(nat, "tv_fundamental_ransac"),
                                reason="native module not built")

K = np.array([[800.0, 0, 320], [0, 800, 240], [0, 0, 1]])


def _pair(seed, N=150, frac=0.0, noise=0.0, planar=False, B=None):
    """Pixels of a random scene seen by two cameras; frac of the second image's points
    replaced by uniform outliers. B: a batch of independent scenes."""
    if B is not None:
        out = [_pair(seed + 1000 * b, N, frac, noise, planar) for b in range(B)]
        return tuple(np.stack([o[k] for o in out]) for k in range(4))
    rng = np.random.default_rng(seed)
    R = Rotation.from_rotvec(rng.normal(size=3) * 0.1).as_matrix()
    t = np.array([1.0, 0.0, 0.0]) + rng.normal(size=3) * 0.2
    X = rng.uniform(-2, 2, (N, 3)) + [0, 0, 8]
    if planar:
        X[:, 2] = 8 + 0.3 * X[:, 0] - 0.2 * X[:, 1]
    X2 = X @ R.T + t
    u1, u2 = X @ K.T, X2 @ K.T
    u1 = u1[:, :2] / u1[:, 2:]
    u2 = u2[:, :2] / u2[:, 2:]
    if noise:
        u1 = u1 + rng.normal(scale=noise, size=u1.shape)
        u2 = u2 + rng.normal(scale=noise, size=u2.shape)
    bad = rng.permutation(N) < int(round(frac * N))
    u2[bad] = rng.uniform(0, 640, (int(bad.sum()), 2))
    Kinv = np.linalg.inv(K)
    F = Kinv.T @ (np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]]) @ R) @ Kinv
    return u1, u2, ~bad, F / np.linalg.norm(F)


def _both(fn):
    return fn(), run_reference(fn)


def _fdiff(Fa, Fb):
    """max |Fa - s Fb| over the sign s (both unit Frobenius norm), per problem."""
    Fa, Fb = np.asarray(Fa), np.asarray(Fb)
    return np.minimum(np.abs(Fa - Fb).max((-2, -1)), np.abs(Fa + Fb).max((-2, -1)))


def _same(a, b, ftol):
    assert np.array_equal(np.asarray(a.status), np.asarray(b.status))
    assert np.array_equal(np.asarray(a.success), np.asarray(b.success))
    assert np.array_equal(np.asarray(a.inliers), np.asarray(b.inliers))
    assert np.array_equal(np.asarray(a.num_iterations), np.asarray(b.num_iterations))
    assert np.all(_fdiff(a.matrix, b.matrix) <= ftol)
    ca, cb = np.asarray(a.cost), np.asarray(b.cost)
    assert np.allclose(ca, cb, rtol=1e-6, atol=1e-9)


@pytest.mark.parametrize("refine", [True, False])
def test_clean_matches_reference_and_truth(refine):
    u1, u2, good, Ft = _pair(1)
    opts = gv.RansacOptions(seed=5)
    a, b = _both(lambda: tvm.estimate_fundamental(u1, u2, ransac=opts, refine=refine))
    _same(a, b, 1e-8)
    assert bool(a.success) and bool(np.all(np.asarray(a.inliers)))
    assert _fdiff(a.matrix, Ft) < 1e-8


@pytest.mark.parametrize("frac, noise, seed", [(0.0, 0.5, 2), (0.25, 0.5, 3), (0.5, 0.5, 4)])
def test_outliers_match_reference(frac, noise, seed):
    u1, u2, good, Ft = _pair(seed, B=3, frac=frac, noise=noise)
    opts = gv.RansacOptions(seed=7)
    a, b = _both(lambda: tvm.estimate_fundamental(u1, u2, ransac=opts))
    _same(a, b, 1e-8)
    assert bool(np.all(np.asarray(a.success)))
    inl = np.asarray(a.inliers)
    assert np.mean(inl[good]) > 0.9 and np.mean(inl[~good]) < 0.1 if frac else np.mean(inl) > 0.9


def test_75_percent_outliers_match_reference():
    # 25 % inliers: an all-inlier seven-point sample needs ~ 1 / 0.25^7 = 16,000 draws
    u1, u2, good, Ft = _pair(8, N=200, frac=0.75, noise=0.3)
    opts = gv.RansacOptions(seed=11, max_iterations=20000)
    a, b = _both(lambda: tvm.estimate_fundamental(u1, u2, ransac=opts))
    _same(a, b, 1e-8)
    inl = np.asarray(a.inliers)
    assert bool(a.success) and np.mean(inl[good]) > 0.9 and np.mean(inl[~good]) < 0.05


def test_planar_and_pure_noise_match_reference():
    # a plane: every F = [e2]x H fits, a degenerate family: both paths give the same answer
    u1, u2, _, _ = _pair(9, N=80, noise=0.3, planar=True)
    opts = gv.RansacOptions(seed=2, max_iterations=500)
    a, b = _both(lambda: tvm.estimate_fundamental(u1, u2, ransac=opts))
    _same(a, b, 1e-6)
    # pure noise: no significant support on either path
    rng = np.random.default_rng(3)
    n1, n2 = rng.uniform(0, 640, (2, 100, 2))
    a, b = _both(lambda: tvm.estimate_fundamental(n1, n2, ransac=gv.RansacOptions(seed=4, max_iterations=500)))
    _same(a, b, 1e-6)
    assert not bool(a.success) and int(a.status) == int(Status.TOO_FEW_INLIERS)
    assert np.all(np.asarray(a.matrix) == 0)


def test_float32_matches_reference():
    u1, u2, good, Ft = _pair(12, frac=0.3, noise=0.5)
    u1, u2 = u1.astype(np.float32), u2.astype(np.float32)
    a, b = _both(lambda: tvm.estimate_fundamental(u1, u2, ransac=gv.RansacOptions(seed=1)))
    _same(a, b, 1e-8)
    assert bool(a.success)


def test_batch_equals_single_problems():
    u1, u2, _, _ = _pair(13, B=4, frac=0.4, noise=0.5)
    opts = gv.RansacOptions(seed=9)
    batch = tvm.estimate_fundamental(u1, u2, ransac=opts)
    for i in range(4):
        one = tvm.estimate_fundamental(u1[i], u2[i], ransac=gv.RansacOptions(seed=9, problem_offset=i))
        assert int(one.status) == int(np.asarray(batch.status)[i])
        assert np.array_equal(np.asarray(one.inliers), np.asarray(batch.inliers)[i])
        assert _fdiff(one.matrix, np.asarray(batch.matrix)[i]) < 1e-12


def test_baseline_build_matches(monkeypatch):
    u1, u2, _, _ = _pair(14, frac=0.3, noise=0.5)
    opts = gv.RansacOptions(seed=3)
    a = tvm.estimate_fundamental(u1, u2, ransac=opts)
    monkeypatch.setattr(_native, "_module", importlib.import_module("gavision._native_base"))
    b = tvm.estimate_fundamental(u1, u2, ransac=opts)
    _same(a, b, 1e-10)


def test_native_call_is_used(monkeypatch):
    # the numpy path must not run the Python RANSAC core when the native module is there
    u1, u2, _, _ = _pair(15, frac=0.2, noise=0.5)
    monkeypatch.setattr(tvm, "_run_ransac", lambda *a, **k: (_ for _ in ()).throw(AssertionError("Python core")))
    r = tvm.estimate_fundamental(u1, u2, ransac=gv.RansacOptions(seed=0))
    assert bool(r.success)


def test_torch_cpu_input_takes_the_native_path():
    torch = pytest.importorskip("torch")
    u1, u2, _, _ = _pair(16, frac=0.3, noise=0.5)
    opts = gv.RansacOptions(seed=2)
    a = tvm.estimate_fundamental(u1, u2, ransac=opts)
    b = tvm.estimate_fundamental(torch.from_numpy(u1), torch.from_numpy(u2), ransac=opts)
    assert isinstance(b.matrix, torch.Tensor)
    assert np.array_equal(np.asarray(a.inliers), b.inliers.numpy())
    assert _fdiff(a.matrix, b.matrix.numpy()) < 1e-12


from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402


@settings(max_examples=8, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 10_000), frac=st.sampled_from([0.0, 0.3, 0.6, 1.0]),
       noise=st.sampled_from([0.0, 0.3, 2.0]), planar=st.booleans())
def test_property_native_matches_reference(seed, frac, noise, planar):
    if planar and noise == 0 and 0 < frac < 1:
        # an exact plane plus outliers: every F = [e2]x H through one outlier ties, and the
        # eight-point refits are ill-conditioned (a 3-dimensional near-null space): the
        # answer is arbitrary on either path (see test_exact_plane_has_no_solution)
        noise = 0.3
    u1, u2, _, _ = _pair(seed, N=60, frac=frac, noise=noise, planar=planar)
    opts = gv.RansacOptions(seed=seed, max_iterations=300)
    a, b = _both(lambda: tvm.estimate_fundamental(u1, u2, ransac=opts))
    assert np.array_equal(np.asarray(a.status), np.asarray(b.status))
    if bool(a.success):
        # near-ties at the threshold may flip a point; the models agree to tolerance
        assert np.mean(np.asarray(a.inliers) == np.asarray(b.inliers)) >= 0.95
        assert _fdiff(a.matrix, b.matrix) < 1e-6
    else:
        assert np.all(np.asarray(a.matrix) == 0) and np.all(np.asarray(b.matrix) == 0)


def test_exact_plane_has_no_solution():
    # noise-free coplanar points: the seven-point system is rank-deficient (the F family
    # [e2]x H), so neither solver returns a candidate and both paths report failure
    from gavision.solvers.fundamental import fundamental_seven_point

    u1, u2, _, _ = _pair(17, N=40, planar=True)
    _, v = fundamental_seven_point(u1[:7], u2[:7])
    _, vn = nat.tv_fundamental7(np.ascontiguousarray(u1[None, :7]), np.ascontiguousarray(u2[None, :7]))
    assert not v.any() and not vn.any()
    a, b = _both(lambda: tvm.estimate_fundamental(u1, u2, ransac=gv.RansacOptions(seed=1, max_iterations=200)))
    _same(a, b, 0.0)
    assert not bool(a.success) and int(a.status) == int(Status.TOO_FEW_INLIERS)
