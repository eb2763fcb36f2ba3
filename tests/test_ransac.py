"""Tests of the generic RANSAC core (mock estimators), its options and the geometric adapters."""

from __future__ import annotations

import math

import numpy as np
import pytest

from gavision._backend import namespace
from gavision.errors import OptionError, ShapeError
from gavision.robust import RansacOptions, ransac, required_iterations, sample_indices
from gavision.status import Status

try:
    import torch
except ImportError:  # pragma: no cover
    torch = None


# --------------------------------------------------------------------------
# mock estimators (backend-generic)


class MeanEstimator:
    """1D location: a model is the mean of ``sample_size`` points; residual |x - m|."""

    max_candidates = 1

    def __init__(self, sample_size: int = 1, refit_mode: str = "mean"):
        self.sample_size = sample_size
        self.refit_mode = refit_mode
        self.solve_calls = 0

    def solve(self, data, idx):
        self.solve_calls += 1
        x = data[0][..., 0]  # (A, N)
        xp = namespace(x)
        a = x.shape[0]
        rows = xp.reshape(xp.arange(a, device=x.device), (a, 1, 1))
        m = xp.mean(x[rows, idx], axis=-1)  # (A, H)
        return m[..., None], xp.ones(m.shape + (1,), dtype=xp.bool)

    def residuals(self, data, models):
        x = data[0][..., 0]
        xp = namespace(x)
        return xp.abs(x[:, None, :] - models[:, :, None])

    def refit(self, data, w, model):
        x = data[0][..., 0]
        xp = namespace(x)
        if self.refit_mode == "same":
            return model
        sw = xp.sum(w, axis=-1)
        return xp.sum(w * x, axis=-1) / xp.where(sw > 0, sw, 1.0)


def _mean_data(n_in, n, backend=None):
    """n_in inliers at exactly 0, outliers at 1000 + 10 k (no two within 1)."""
    x = np.concatenate([np.zeros(n_in), 1000.0 + 10.0 * np.arange(n - n_in)])
    x = np.random.default_rng(n_in).permutation(x)
    return x[:, None]


def _expected_iterations(n_in, n, s, conf, mn, mx):
    p = math.comb(n_in, s) / math.comb(n, s)
    k = math.ceil(3.0 * math.log(1 - conf) / math.log(1 - p))
    return max(mn, min(k, mx))


# --------------------------------------------------------------------------
# stopping rule


def test_required_iterations_is_hypergeometric():
    # oracle: C(I, s) / C(N, s), times 3, as COLMAP / PoseLib
    for i, n, s in [(30, 100, 2), (500, 1000, 3), (100, 1000, 4), (7, 10, 3)]:
        p = math.comb(i, s) / math.comb(n, s)
        want = math.ceil(3 * math.log(1e-4) / math.log(1 - p))
        assert required_iterations(i, n, s, 0.9999) == want
        # and differs from the binomial approximation w^s for these sizes
        approx = math.ceil(3 * math.log(1e-4) / math.log(1 - (i / n) ** s))
        if (i, n) != (500, 1000):
            assert approx != want
    assert required_iterations(1, 100, 2, 0.99) == np.inf  # no all-inlier pair exists
    assert required_iterations(100, 100, 3, 0.99) == 1


@pytest.mark.parametrize("s", [1, 2])
def test_iteration_count_pinned(backend, s):
    n_in, n, conf = 30, 100, 0.999
    x = backend.asarray(_mean_data(n_in, n))
    opts = RansacOptions(threshold=1.0, confidence=conf, min_iterations=1, significance=0.0,
                         local_optimization=False)
    res = ransac(MeanEstimator(s), (x,), opts)
    want = _expected_iterations(n_in, n, s, conf, 1, 10000)
    assert int(res.num_iterations) == want
    assert int(res.num_inliers) == n_in
    assert bool(res.success) and int(res.status) == Status.OK
    assert abs(float(res.model)) == 0.0
    # floor and cap
    res = ransac(MeanEstimator(s), (x,), opts.replace(min_iterations=500, max_iterations=600))
    assert int(res.num_iterations) == 500
    res = ransac(MeanEstimator(s), (x,), opts.replace(max_iterations=20))
    assert int(res.num_iterations) == 20


def test_iterations_independent_of_round_size():
    x = _mean_data(20, 200)
    base = RansacOptions(threshold=1.0, min_iterations=1, significance=0.0, local_optimization=False)
    outs = []
    for h in (1, 7, 64, 1000):
        r = ransac(MeanEstimator(2), (x,), base.replace(hypotheses_per_round=h))
        outs.append((int(r.num_iterations), float(r.model), int(r.num_inliers)))
    assert len(set(outs)) == 1
    assert outs[0][0] == _expected_iterations(20, 200, 2, 0.9999, 1, 10000)


def test_batched_problems_stop_independently(backend):
    # three problems with 90%, 60% and 20% inliers; chunking over problems must not matter
    n = 100
    n_in = [90, 60, 20]
    x = backend.asarray(np.stack([_mean_data(k, n) for k in n_in]))
    opts = RansacOptions(threshold=1.0, min_iterations=1, significance=0.0, local_optimization=False,
                         hypotheses_per_round=16)
    res = ransac(MeanEstimator(2), (x,), opts)
    want = [_expected_iterations(k, n, 2, 0.9999, 1, 10000) for k in n_in]
    assert backend.to_numpy(res.num_iterations).tolist() == want
    assert backend.to_numpy(res.num_inliers).tolist() == n_in
    small = ransac(MeanEstimator(2), (x,), opts.replace(max_round_elements=100))
    for f in ("num_iterations", "num_inliers", "model", "inliers"):
        np.testing.assert_array_equal(backend.to_numpy(getattr(res, f)),
                                      backend.to_numpy(getattr(small, f)))
    # a batch of shape (3, 1) gives the same as (3,) (flat problem numbers agree)
    res2 = ransac(MeanEstimator(2), (x[:, None],), opts)
    np.testing.assert_array_equal(backend.to_numpy(res2.num_iterations)[:, 0], want)


def test_same_seed_bit_identical_and_seed_matters(backend):
    rng = np.random.default_rng(0)
    x = np.concatenate([rng.normal(0, 0.1, 60), rng.uniform(-50, 50, 40)])[:, None]
    xb = backend.asarray(x)
    opts = RansacOptions(threshold=0.3, local_optimization=False)
    r1 = ransac(MeanEstimator(2), (xb,), opts)
    r2 = ransac(MeanEstimator(2), (xb,), opts)
    for f in ("model", "inliers", "num_iterations", "score"):
        a, b = backend.to_numpy(getattr(r1, f)), backend.to_numpy(getattr(r2, f))
        assert a.tobytes() == b.tobytes()
    r3 = ransac(MeanEstimator(2), (xb,), opts.replace(seed=1))
    assert float(r3.model) != float(r1.model)  # different samples, different noisy fit


@pytest.mark.skipif(torch is None, reason="torch not installed")
def test_numpy_torch_parity_same_samples():
    rng = np.random.default_rng(1)
    x = np.concatenate([rng.normal(0, 0.1, (4, 70)), rng.uniform(-50, 50, (4, 30))], axis=1)[..., None]
    opts = RansacOptions(threshold=0.3)
    rn = ransac(MeanEstimator(2), (x,), opts)
    rt = ransac(MeanEstimator(2), (torch.as_tensor(x),), opts)
    np.testing.assert_array_equal(rn.num_iterations, rt.num_iterations.numpy())
    np.testing.assert_array_equal(rn.inliers, rt.inliers.numpy())
    np.testing.assert_allclose(rn.model, rt.model.numpy(), rtol=0, atol=1e-12)
    assert isinstance(rt.model, torch.Tensor) and rt.num_inliers.dtype == torch.int64


# --------------------------------------------------------------------------
# sampling


def test_samples_distinct_valid_and_uniform():
    n, s, h = 12, 3, 20000
    valid = np.ones((1, n), bool)
    valid[0, [2, 7]] = False
    order = np.argsort(~valid, axis=1, kind="stable")
    idx = sample_indices(5, np.array([0]), np.arange(h)[None], order, valid.sum(1), s)
    assert idx.shape == (1, h, s)
    srt = np.sort(idx[0], axis=1)
    assert np.all(srt[:, 1:] != srt[:, :-1])  # distinct within a sample
    assert not np.isin(idx, [2, 7]).any()
    freq = np.bincount(idx.ravel(), minlength=n)[valid[0]] / (h * s)
    np.testing.assert_allclose(freq, 1 / 10, atol=0.01)
    # every unordered triple appears, about equally often
    codes = srt @ np.array([n * n, n, 1])
    counts = np.unique(codes, return_counts=True)[1]
    assert counts.size == math.comb(10, 3)
    assert counts.min() > 0.6 * h / 120 and counts.max() < 1.4 * h / 120
    # same seed same samples; different seed different
    again = sample_indices(5, np.array([0]), np.arange(h)[None], order, valid.sum(1), s)
    np.testing.assert_array_equal(idx, again)
    other = sample_indices(6, np.array([0]), np.arange(h)[None], order, valid.sum(1), s)
    assert (other != idx).any()


def test_prosac_starts_with_best_quality():
    from gavision.robust.core import _prosac_table

    n, s = 50, 3
    quality = np.random.default_rng(3).random((1, n))
    order = np.argsort(-quality, axis=1, kind="stable")
    table = _prosac_table(np.array([n]), n, s, 10000)
    idx = sample_indices(0, np.array([0]), np.arange(200)[None], order, np.array([n]), s, table)
    top = set(order[0, :s].tolist())
    assert set(idx[0, 0].tolist()) == top  # t = 1 draws the s best
    # sample t (1-based) lies in the top n(t) points and contains the n(t)-th
    for t in range(1, 200):
        m = s + int(np.sum(table[0] < t))
        if m <= n:
            ranks = np.searchsorted(np.argsort(order[0]).argsort(), 0)  # noqa: F841
            pos = np.argsort(order[0])[idx[0, t - 1]]  # rank of each sampled point
            assert pos.max() == m - 1 and len(set(pos.tolist())) == s


def test_prosac_end_to_end_needs_quality():
    x = _mean_data(30, 100)
    with pytest.raises(OptionError, match="prosac"):
        ransac(MeanEstimator(1), (x,), RansacOptions(threshold=1.0, sampler="prosac"))
    q = (x[:, 0] == 0).astype(float) + 0.01  # inliers first
    res = ransac(MeanEstimator(1), (x,), RansacOptions(threshold=1.0, sampler="prosac",
                                                       significance=0.0), quality=q)
    assert int(res.num_inliers) == 30 and float(res.model) == 0.0


# --------------------------------------------------------------------------
# weights and failure


def test_zero_weights_never_sampled_or_counted(backend):
    x = _mean_data(30, 100)
    w = np.ones(100)
    w[x[:, 0] == 0] = 0.0  # drop every inlier: the outliers are all isolated
    w[np.flatnonzero(x[:, 0] == 0)[:5]] = 1.0  # keep 5 inliers
    res = ransac(MeanEstimator(1), (backend.asarray(x),),
                 RansacOptions(threshold=1.0, significance=0.0, min_inliers=5),
                 weights=backend.asarray(w))
    inl = backend.to_numpy(res.inliers)
    assert inl.sum() == 5 and np.all(w[inl] > 0)
    assert bool(res.success)


def test_too_few_points_and_too_few_inliers_fail_quietly(backend):
    x = backend.asarray(np.stack([_mean_data(3, 100), _mean_data(40, 100)]))
    w = np.ones((2, 100))
    res = ransac(MeanEstimator(2), (x,), RansacOptions(threshold=1.0, significance=0.0),
                 weights=backend.asarray(w))
    assert backend.to_numpy(res.success).tolist() == [False, True]
    assert backend.to_numpy(res.status).tolist() == [Status.TOO_FEW_INLIERS, Status.OK]
    w[0, 1:] = 0.0  # one valid point < sample size 2
    res = ransac(MeanEstimator(2), (x,), RansacOptions(threshold=1.0, significance=0.0),
                 weights=backend.asarray(w))
    assert int(backend.to_numpy(res.status)[0]) == Status.INSUFFICIENT_WEIGHT
    assert int(backend.to_numpy(res.num_iterations)[0]) == 0
    assert bool(backend.to_numpy(res.success)[1])


def test_local_optimization_improves_and_counts():
    rng = np.random.default_rng(2)
    x = np.concatenate([rng.normal(0, 0.2, 300), rng.uniform(-100, 100, 100)])[:, None]
    on = ransac(MeanEstimator(1), (x,), RansacOptions(threshold=0.5, significance=0.0))
    off = ransac(MeanEstimator(1), (x,), RansacOptions(threshold=0.5, significance=0.0,
                                                       local_optimization=False))
    assert float(on.score) <= float(off.score)
    # LO refit is the inlier mean: close to the true location 0
    assert abs(float(on.model)) < 0.05


# --------------------------------------------------------------------------
# options


def test_options_defaults_and_validation():
    o = RansacOptions()
    assert (o.confidence, o.min_iterations, o.max_iterations, o.seed, o.score) == (
        0.9999, 100, 10000, 0, "msac")
    assert o.local_optimization and o.sampler == "uniform" and o.threshold is None
    with pytest.raises(TypeError):
        RansacOptions(treshold=1.0)
    with pytest.raises(OptionError, match=r"unknown option\(s\) 'treshold', 'foo'"):
        RansacOptions.from_dict({"treshold": 1.0, "foo": 2, "seed": 3})
    with pytest.raises(OptionError, match="unknown option"):
        o.replace(max_iter=3)
    assert RansacOptions.from_dict({"threshold": 2, "seed": 4}).threshold == 2.0
    bad = [
        ({"threshold": -1.0}, "threshold"),
        ({"threshold": 0.0}, "threshold"),
        ({"threshold": float("nan")}, "threshold"),
        ({"threshold": "1"}, "threshold"),
        ({"confidence": 1.0}, "confidence"),
        ({"confidence": 0}, "confidence"),
        ({"min_iterations": 0}, "min_iterations"),
        ({"min_iterations": 2.5}, "min_iterations"),
        ({"max_iterations": True}, "max_iterations"),
        ({"min_iterations": 50, "max_iterations": 10}, "min_iterations"),
        ({"seed": -1}, "seed"),
        ({"score": "lmeds"}, "score"),
        ({"sampler": "napsac"}, "sampler"),
        ({"local_optimization": 1}, "local_optimization"),
        ({"min_inliers": 0}, "min_inliers"),
        ({"significance": 1.0}, "significance"),
        ({"hypotheses_per_round": 0}, "hypotheses_per_round"),
    ]
    for kw, name in bad:
        with pytest.raises(OptionError, match=name):
            RansacOptions(**kw)
    with pytest.raises(OptionError, match="mapping"):
        RansacOptions.from_dict([("seed", 1)])


def test_missing_threshold_and_bad_shapes():
    x = _mean_data(30, 100)
    with pytest.raises(OptionError, match="threshold"):
        ransac(MeanEstimator(1), (x,), RansacOptions())
    with pytest.raises(ShapeError, match="weights"):
        ransac(MeanEstimator(1), (x,), RansacOptions(threshold=1.0), weights=np.ones(99))
    with pytest.raises(OptionError, match="options"):
        ransac(MeanEstimator(1), (x,), {"threshold": 1.0})
