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
    from gavision.robust.sampling import _prosac_table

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
    # 2 inliers: the sample itself, no verifying point (default min_inliers = sample + 1)
    x = backend.asarray(np.stack([_mean_data(2, 100), _mean_data(40, 100)]))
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


# --------------------------------------------------------------------------
# geometric adapters


from conftest import rotor_angle_between
from scipy.spatial.transform import Rotation

KMAT = np.array([[800.0, 0.0, 320.0], [0.0, 780.0, 240.0], [0.0, 0.0, 1.0]])


def _rotor_of(rot: Rotation) -> np.ndarray:
    q = rot.as_quat(scalar_first=True)  # Hamilton wxyz -> rotor (w, -x, -y, -z)
    return np.concatenate([q[..., :1], -q[..., 1:]], axis=-1)


def _rigid_problem(rng, n, outlier_ratio, batch=(), scale=1.0, noise=0.0):
    rot = Rotation.random(int(np.prod(batch)) if batch else 1, random_state=rng)
    t = rng.normal(size=batch + (3,)) * 2.0
    src = rng.normal(size=batch + (n, 3))
    rv = rot.as_matrix().reshape(batch + (3, 3))
    dst = scale * np.einsum("...ij,...nj->...ni", rv, src) + t[..., None, :]
    dst = dst + rng.normal(size=dst.shape) * noise
    n_out = round(outlier_ratio * n)
    out = np.zeros(batch + (n,), bool)
    flat_out = out.reshape(-1, n)
    for row in flat_out:
        row[rng.permutation(n)[:n_out]] = True
    dst = np.where(out[..., None], rng.normal(size=dst.shape) * 3.0, dst)
    return src, dst, ~out, _rotor_of(rot).reshape(batch + (4,)), t


def test_rigid_exact_inliers_and_model(backend):
    import gavision as gv

    rng = np.random.default_rng(10)
    src, dst, inl, r_true, t_true = _rigid_problem(rng, 1000, 0.4)
    est = gv.estimate_rigid(backend.asarray(src), backend.asarray(dst),
                            ransac=RansacOptions(threshold=1e-3))
    assert bool(est.success) and int(est.status) == Status.OK
    np.testing.assert_array_equal(backend.to_numpy(est.inliers), inl)
    assert int(est.num_inliers) == inl.sum()
    assert rotor_angle_between(backend.to_numpy(est.rotor.components), r_true) < 1e-9
    np.testing.assert_allclose(backend.to_numpy(est.translation), t_true, atol=1e-9)
    assert float(est.scale) == 1.0 and float(est.rmse) < 1e-9
    assert int(est.num_iterations) >= 100


def test_similarity_and_rotation_exact(backend):
    import gavision as gv

    rng = np.random.default_rng(11)
    src, dst, inl, r_true, t_true = _rigid_problem(rng, 500, 0.3, scale=2.5)
    est = gv.estimate_rigid(backend.asarray(src), backend.asarray(dst), scale=True,
                            ransac=RansacOptions(threshold=1e-3))
    np.testing.assert_array_equal(backend.to_numpy(est.inliers), inl)
    assert abs(float(est.scale) - 2.5) < 1e-9
    assert rotor_angle_between(backend.to_numpy(est.rotor.components), r_true) < 1e-9
    np.testing.assert_allclose(backend.to_numpy(est.translation), t_true, atol=1e-9)
    # rotation only: dst = R src with 30% outliers
    src, dst, inl, r_true, _ = _rigid_problem(rng, 500, 0.0)
    rmat = Rotation.from_quat(np.r_[-r_true[1:], r_true[0]]).as_matrix()
    rot_dst = src @ rmat.T
    out = rng.random(500) < 0.3
    rot_dst[out] = rng.normal(size=(out.sum(), 3))
    est = gv.estimate_rotation(backend.asarray(src), backend.asarray(rot_dst),
                               ransac=RansacOptions(threshold=1e-3))
    np.testing.assert_array_equal(backend.to_numpy(est.inliers), ~out)
    assert rotor_angle_between(backend.to_numpy(est.rotor.components), r_true) < 1e-9
    assert bool(est.success) and est.conditioning > 0.5


def test_rigid_batched_outlier_ratios(backend):
    from gavision.robust.estimators import robust_estimate_rigid

    rng = np.random.default_rng(12)
    ratios = [0.0, 0.25, 0.5, 0.75]
    parts = [_rigid_problem(rng, 300, r) for r in ratios]
    src = np.stack([p[0] for p in parts])
    dst = np.stack([p[1] for p in parts])
    est = robust_estimate_rigid(backend.asarray(src), backend.asarray(dst), None, False,
                                RansacOptions(threshold=1e-3))
    np.testing.assert_array_equal(backend.to_numpy(est.inliers), np.stack([p[2] for p in parts]))
    ang = rotor_angle_between(backend.to_numpy(est.rotor.components), np.stack([p[3] for p in parts]))
    assert np.all(ang < 1e-9)
    its = backend.to_numpy(est.num_iterations)
    # each problem stops on its own rule: the iteration count grows with the outlier ratio
    assert its[0] == 100 and np.all(np.diff(its) >= 0) and its[-1] > 300
    for k, p in enumerate(parts):
        # exact data: the first all-inlier sample has the full support, so the count is pinned
        need = required_iterations(p[2].sum(), 300, 3, 0.9999)
        assert its[k] == max(100, min(need, 10000))


def test_rigid_noisy_high_outlier_large_threshold_succeeds():
    # 90% outliers and a threshold that lets many chance inliers in: still significant
    from gavision.robust.estimators import robust_estimate_rigid

    rng = np.random.default_rng(13)
    src, dst, inl, r_true, _t_true = _rigid_problem(rng, 1000, 0.9, noise=0.05)
    est = robust_estimate_rigid(src, dst, None, False, RansacOptions(threshold=0.3))
    assert bool(est.success)
    assert rotor_angle_between(est.rotor.components, r_true) < 0.02
    assert est.inliers[inl].mean() > 0.95


def test_rigid_pure_noise_fails_batched():
    from gavision.robust.estimators import robust_estimate_rigid

    rng = np.random.default_rng(14)
    b, n = 200, 30
    fails = 0
    for tau in (0.5,):
        src, dst = rng.normal(size=(b, n, 3)), rng.normal(size=(b, n, 3))
        est = robust_estimate_rigid(src, dst, None, False, RansacOptions(threshold=tau))
        fails += int(np.sum(~est.success))
        assert np.all(est.status[~est.success] == Status.TOO_FEW_INLIERS)
        # failed problems hold finite neutral values
        assert np.all(np.isfinite(est.rotor.components)) and np.all(np.isfinite(est.translation))
        np.testing.assert_array_equal(est.rotor.components[~est.success], [[1, 0, 0, 0]] * int(np.sum(~est.success)))
    assert fails >= 0.99 * b


def test_rigid_degenerate_and_tiny_inputs_never_raise(backend):
    from gavision.robust.estimators import robust_estimate_rigid

    line = np.linspace(0, 1, 30)[:, None] * np.array([1.0, 2.0, 3.0])
    src = np.stack([line, np.random.default_rng(0).normal(size=(30, 3))])
    dst = src + 1.0
    w = np.ones((2, 30))
    w[1, 2:] = 0.0  # two usable points < 3
    est = robust_estimate_rigid(backend.asarray(src), backend.asarray(dst), backend.asarray(w),
                                False, RansacOptions(threshold=1e-3))
    st = backend.to_numpy(est.status)
    assert not np.any(backend.to_numpy(est.success))
    assert st[0] == Status.TOO_FEW_INLIERS and st[1] == Status.INSUFFICIENT_WEIGHT
    assert np.all(np.isfinite(backend.to_numpy(est.translation)))
    with pytest.raises(OptionError, match="threshold"):
        robust_estimate_rigid(src, dst, None, False, RansacOptions())
    with pytest.raises(ShapeError, match="src, dst"):
        robust_estimate_rigid(src[:, :5], dst, None, False, RansacOptions(threshold=1.0))


@pytest.mark.skipif(torch is None, reason="torch not installed")
def test_rigid_numpy_torch_parity_and_float32():
    from gavision.robust.estimators import robust_estimate_rigid

    rng = np.random.default_rng(15)
    src, dst, _inl, r_true, _ = _rigid_problem(rng, 400, 0.5, batch=(3,), noise=0.01)
    o = RansacOptions(threshold=0.05)
    en = robust_estimate_rigid(src, dst, None, False, o)
    et = robust_estimate_rigid(torch.as_tensor(src), torch.as_tensor(dst), None, False, o)
    np.testing.assert_array_equal(en.num_iterations, et.num_iterations.numpy())
    np.testing.assert_array_equal(en.inliers, et.inliers.numpy())
    assert np.all(rotor_angle_between(en.rotor.components, et.rotor.components) < 1e-12)
    np.testing.assert_allclose(en.translation, et.translation.numpy(), atol=1e-12)
    e32 = robust_estimate_rigid(torch.as_tensor(src, dtype=torch.float32),
                                torch.as_tensor(dst, dtype=torch.float32), None, False, o)
    assert e32.translation.dtype == torch.float32 and bool(e32.success.all())
    assert np.all(rotor_angle_between(e32.rotor.components.numpy(), r_true) < 0.01)
    # bit-identical repeat
    et2 = robust_estimate_rigid(torch.as_tensor(src), torch.as_tensor(dst), None, False, o)
    assert et2.rotor.components.numpy().tobytes() == et.rotor.components.numpy().tobytes()


def _pnp_problem(rng, n, outlier_ratio, noise=0.0):
    rot = Rotation.from_rotvec(rng.normal(size=3) * 0.5)
    t = rng.normal(size=3) * 0.3
    xc = np.c_[rng.uniform(-2, 2, (n, 2)), rng.uniform(4, 8, n)]
    X = rot.inv().apply(xc - t)
    u = xc[:, :2] / xc[:, 2:] * KMAT[[0, 1], [0, 1]] + KMAT[:2, 2]
    u = u + rng.normal(size=u.shape) * noise
    out = np.zeros(n, bool)
    out[rng.permutation(n)[: round(outlier_ratio * n)]] = True
    u[out] = rng.uniform([0, 0], [640, 480], (out.sum(), 2))
    return u, X, ~out, _rotor_of(rot), t


def test_pnp_exact_inliers_and_model(backend):
    import gavision as gv

    rng = np.random.default_rng(20)
    u, X, inl, r_true, t_true = _pnp_problem(rng, 1000, 0.4)
    est = gv.estimate_absolute_pose(backend.asarray(u), backend.asarray(X), KMAT,
                                    ransac=RansacOptions(threshold=1.0))
    assert bool(est.success)
    np.testing.assert_array_equal(backend.to_numpy(est.inliers), inl)
    assert rotor_angle_between(backend.to_numpy(est.rotor.components), r_true) < 1e-9
    np.testing.assert_allclose(backend.to_numpy(est.translation), t_true, atol=1e-9)
    assert float(est.reprojection_rmse) < 1e-6


def test_pnp_pure_noise_fails_and_default_threshold():
    from gavision.robust.estimators import robust_estimate_absolute_pose

    rng = np.random.default_rng(21)
    b, n = 100, 25
    u = rng.uniform([0, 0], [640, 480], (b, n, 2))
    X = np.c_[rng.uniform(-2, 2, (b * n, 2)), rng.uniform(4, 8, b * n)].reshape(b, n, 3)
    est = robust_estimate_absolute_pose(u, X, KMAT, RansacOptions())  # 12 px default
    assert np.mean(~est.success) >= 0.99
    assert np.all(np.isfinite(est.translation))
    # a real model at the default threshold succeeds
    u1, X1, _inl, r_true, _ = _pnp_problem(rng, 200, 0.5, noise=0.5)
    e1 = robust_estimate_absolute_pose(u1, X1, KMAT, RansacOptions())
    assert bool(e1.success) and rotor_angle_between(e1.rotor.components, r_true) < 1e-2


@pytest.mark.parametrize("batch", [(), (2,), (2, 3)])
def test_batch_shapes_round_trip(batch):
    rng = np.random.default_rng(30)
    x = np.stack([_mean_data(k, 50) for k in rng.integers(20, 50, int(np.prod(batch)))])
    x = x.reshape(batch + (50, 1))
    res = ransac(MeanEstimator(1), (x,), RansacOptions(threshold=1.0, significance=0.0))
    for f in ("model", "num_inliers", "num_iterations", "success", "status", "score"):
        assert np.shape(getattr(res, f)) == batch, f
    assert res.inliers.shape == batch + (50,)
    np.testing.assert_array_equal(res.num_inliers, np.sum(x[..., 0] == 0, axis=-1))


@pytest.mark.skipif(torch is None, reason="torch not installed")
def test_pnp_numpy_torch_parity():
    from gavision.robust.estimators import robust_estimate_absolute_pose

    rng = np.random.default_rng(31)
    u, X, _inl, r_true, _t_true = _pnp_problem(rng, 300, 0.5, noise=0.3)
    o = RansacOptions(threshold=2.0)
    en = robust_estimate_absolute_pose(u, X, KMAT, o)
    et = robust_estimate_absolute_pose(torch.as_tensor(u), torch.as_tensor(X), KMAT, o)
    assert int(en.num_iterations) == int(et.num_iterations)
    np.testing.assert_array_equal(en.inliers, et.inliers.numpy())
    assert rotor_angle_between(en.rotor.components, et.rotor.components) < 1e-9
    assert rotor_angle_between(en.rotor.components, r_true) < 5e-3
    e32 = robust_estimate_absolute_pose(torch.as_tensor(u, dtype=torch.float32),
                                        torch.as_tensor(X, dtype=torch.float32), KMAT, o)
    assert bool(e32.success) and e32.translation.dtype == torch.float32
    assert rotor_angle_between(e32.rotor.components, r_true) < 1e-2


def test_all_problems_too_small_and_bad_weights():
    from gavision.robust.estimators import robust_estimate_rigid

    src = np.random.default_rng(0).normal(size=(4, 2, 3))
    est = robust_estimate_rigid(src, src + 1.0, None, False, RansacOptions(threshold=0.1))
    assert np.all(est.status == Status.INSUFFICIENT_WEIGHT) and not est.success.any()
    np.testing.assert_array_equal(est.rotor.components, np.tile([1.0, 0, 0, 0], (4, 1)))
    assert np.all(est.num_iterations == 0) and np.all(est.scale == 1.0)
    x = _mean_data(30, 100)
    with pytest.raises(OptionError, match="weights"):
        ransac(MeanEstimator(1), (x,), RansacOptions(threshold=1.0), weights=-np.ones(100))
    # options may also come as a dict (unknown keys rejected)
    s3 = np.random.default_rng(1).normal(size=(50, 3))
    ok = robust_estimate_rigid(s3, s3 + 1.0, None, False, {"threshold": 0.1})
    assert bool(ok.success)
    with pytest.raises(OptionError, match="unknown"):
        robust_estimate_rigid(s3, s3 + 1.0, None, False, {"threshold": 0.1, "iters": 5})


def test_sampler_property_random_masks():
    hyp = pytest.importorskip("hypothesis")
    st = hyp.strategies

    @hyp.settings(max_examples=40, deadline=None)
    @hyp.given(n=st.integers(3, 40), s=st.integers(1, 4), seed=st.integers(0, 2**32),
               data=st.data())
    def check(n, s, seed, data):
        s = min(s, n)  # the core never samples problems with fewer valid points than s
        mask = np.array(data.draw(st.lists(st.booleans(), min_size=n, max_size=n)))
        if mask.sum() < s:
            mask[:s] = True
        order = np.argsort(~mask, kind="stable")[None]
        idx = sample_indices(seed, np.array([3]), np.arange(50)[None], order,
                             np.array([mask.sum()]), s)
        assert mask[idx].all()
        srt = np.sort(idx[0], axis=-1)
        assert np.all(srt[:, 1:] > srt[:, :-1])

    check()


def test_small_real_problems_pass_the_significance_test():
    # honest failure must not cost real models: 10 inliers among 20 or 50 points succeed
    from gavision.robust.estimators import robust_estimate_rigid

    rng = np.random.default_rng(40)
    for n, ratio in ((20, 0.5), (50, 0.8)):
        parts = [_rigid_problem(rng, n, ratio, noise=0.01) for _ in range(20)]
        src = np.stack([p[0] for p in parts])
        dst = np.stack([p[1] for p in parts])
        est = robust_estimate_rigid(src, dst, None, False, RansacOptions(threshold=0.05))
        assert est.success.all(), (n, ratio)
        np.testing.assert_array_equal(est.inliers, np.stack([p[2] for p in parts]))


def test_ransac_score_and_min_inliers(backend):
    x = backend.asarray(_mean_data(60, 100))
    o = RansacOptions(threshold=1.0, significance=0.0, score="ransac", min_iterations=1,
                      local_optimization=False)
    res = ransac(MeanEstimator(1), (x,), o)
    assert int(res.num_inliers) == 60 and float(res.score) == 40.0  # outliers counted
    assert int(res.num_iterations) == _expected_iterations(60, 100, 1, 0.9999, 1, 10000)
    res = ransac(MeanEstimator(1), (x,), o.replace(min_inliers=61))
    assert not bool(res.success) and int(res.status) == Status.TOO_FEW_INLIERS
    assert int(res.num_inliers) == 60  # the support is still reported


# --------------------------------------------------------------------------
# speed machinery: growing rounds, blocked scoring, reuse of LO evaluations


def test_rigid_results_independent_of_rounds_and_blocks():
    # LO off: growing rounds and the scoring block size must not change anything
    from gavision.kernels import tuning as core  # the block size is a tuning knob there
    from gavision.robust.estimators import robust_estimate_rigid

    rng = np.random.default_rng(50)
    src, dst, inl, _r, _t = _rigid_problem(rng, 300, 0.75, batch=(2,), noise=0.01)
    o = RansacOptions(threshold=0.05, local_optimization=False)
    ref = robust_estimate_rigid(src, dst, None, False, o)
    old = core.SCORE_BLOCK
    try:
        outs = []
        for h, blk in ((1000, old), (7, old), (100, 2**10), (100, 2**30)):
            core.SCORE_BLOCK = blk
            outs.append(robust_estimate_rigid(src, dst, None, False,
                                              o.replace(hypotheses_per_round=h)))
    finally:
        core.SCORE_BLOCK = old
    for e in outs:
        np.testing.assert_array_equal(e.num_iterations, ref.num_iterations)
        np.testing.assert_array_equal(e.inliers, ref.inliers)
        assert e.rotor.components.tobytes() == ref.rotor.components.tobytes()
    assert (ref.inliers == inl).mean() > 0.99 and ref.success.all()


def test_lo_reuse_is_bit_identical():
    # the final step reuses LO's last refit / evaluation: same bits as recomputing them
    import gavision.robust.core as core
    from gavision.robust.estimators import RigidEstimator, RotationEstimator

    rng = np.random.default_rng(51)
    src, dst, *_ = _rigid_problem(rng, 400, 0.5, batch=(3,), noise=0.01)
    o = RansacOptions(threshold=0.05)
    cs, cd = src - src.mean(-2, keepdims=True), dst - dst.mean(-2, keepdims=True)
    for est, data in ((RigidEstimator(scale=False), (src, dst)), (RotationEstimator(), (cs, cd))):
        x = core._ransac(est, data, o, reuse_lo=False)
        y = core._ransac(est, data, o, reuse_lo=True)
        assert np.asarray(x.model).tobytes() == np.asarray(y.model).tobytes()
        np.testing.assert_array_equal(x.inliers, y.inliers)
        np.testing.assert_array_equal(x.num_iterations, y.num_iterations)
        assert np.asarray(x.score).tobytes() == np.asarray(y.score).tobytes()
        assert np.all(y.num_local_optimization_steps > 0)
    assert bool(np.all(core._ransac(RigidEstimator(scale=False), (src, dst), o).success))


def test_gemm_residual_kernels_match_direct_forms(backend):
    # the (A, M, N) GEMM forms against the direct transform (oracle), with a cache hit
    from gavision.robust import estimators as E
    from gavision.camera import as_camera

    rng = np.random.default_rng(52)
    a, m, n = 2, 20, 50
    q = rng.normal(size=(a, m, 4))
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    t = rng.normal(size=(a, m, 3))
    sc = rng.uniform(0.5, 2.0, (a, m))
    src, dst = rng.normal(size=(a, n, 3)), rng.normal(size=(a, n, 3)) * 2 + 1
    bq, bt, bs, bsrc, bdst = (backend.asarray(x) for x in (q, t, sc, src, dst))
    cache = E._FeatureCache()
    cache.set_enabled(True)  # as inside ransac(): the second pass is a cache hit
    for _ in range(2):
        got = backend.to_numpy(E._sq_dist_gemm(bq, bt, bs, bsrc, bdst, cache))
        want = backend.to_numpy(E._sq_dist_to(E._transform_all(bq, bt, bs, bsrc), bdst))
        assert got.shape == (a, m, n)
        np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-10)
    cam = as_camera(KMAT)
    X = np.c_[rng.uniform(-2, 2, (a * n, 2)), rng.uniform(-1, 8, a * n)].reshape(a, n, 3)
    u = rng.uniform(0, 640, (a, n, 2))
    models = backend.asarray(np.concatenate([q, t * 0.1], axis=-1))
    bu, bX = backend.asarray(u), backend.asarray(X)
    got = backend.to_numpy(E._sq_reproj_gemm(cam, models, bu, bX, E._FeatureCache()))
    xc = backend.to_numpy(E._transform_all(models[..., :4], models[..., 4:7], None, bX))
    z = xc[:, :, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        du = KMAT[0, 0] * xc[:, :, 0] / z + KMAT[0, 2] - u[:, :, None, 0]
        dv = KMAT[1, 1] * xc[:, :, 1] / z + KMAT[1, 2] - u[:, :, None, 1]
    want = np.where(z > 0, du * du + dv * dv, np.inf).transpose(0, 2, 1)
    np.testing.assert_array_equal(np.isinf(got), np.isinf(want))
    fin = np.isfinite(want)
    assert (~fin).any() and fin.any()
    np.testing.assert_allclose(got[fin], want[fin], rtol=1e-8, atol=1e-8)


def test_feature_cache_only_inside_ransac():
    # outside ransac() nothing is cached: data modified in place is never scored stale
    from gavision.robust.estimators import RigidEstimator

    rng = np.random.default_rng(53)
    src, dst = rng.normal(size=(1, 40, 3)), rng.normal(size=(1, 40, 3))
    models = np.concatenate([np.tile([1.0, 0, 0, 0], (1, 10, 1)), rng.normal(size=(1, 10, 3)),
                             np.ones((1, 10, 1))], axis=-1)
    est = RigidEstimator()
    r1 = est.squared_residuals((src, dst), models)
    dst += 1.0  # in place, same array objects
    r2 = est.squared_residuals((src, dst), models)
    want = np.sum((src[:, None] + models[..., None, 4:7] - dst[:, None]) ** 2, axis=-1)
    np.testing.assert_allclose(r2, want, rtol=1e-10, atol=1e-12)
    assert not np.allclose(r1, r2)
    # ransac() switches the cache on for its duration only
    res = ransac(est, (src, dst), RansacOptions(threshold=0.1, significance=0.0, max_iterations=200))
    assert res.num_iterations.min() >= 100 and not est._cache.enabled and est._cache._val is None


def test_single_problem_fast_paths_match_batched_forms():
    """The one-problem numpy paths of the rigid adapter (QCP on Python floats for the
    weighted refit, the one-model residual kernel) agree with the batched forms: the
    refit within rounding (scale and rigid, random and far-offset data, sparse weights),
    the residuals bit for bit."""
    from gavision.robust import estimators as E

    rng = np.random.default_rng(5)
    for scale in (False, True):
        est = E.RigidEstimator(scale=scale)
        for n, off in ((3, 0.0), (50, 0.0), (1000, 1e5), (999, 3.0)):
            src = rng.normal(size=(1, n, 3)) + off
            q = rng.normal(size=4)
            q /= np.linalg.norm(q)
            dst = 1.7 * (src @ E.K.rotor_to_matrix(q).T) + rng.normal(size=3)
            dst = dst + 1e-3 * rng.normal(size=dst.shape)
            w = (rng.random((1, n)) < 0.7).astype(float)
            w[0, :3] = 1.0
            m1, c1 = est._lsq_one(src[0], dst[0], w[0])
            # reference: the batched path on a batch of two identical problems
            m2, c2 = est._lsq((np.repeat(src, 2, 0), np.repeat(dst, 2, 0)), np.repeat(w, 2, 0))
            scl = 1.0 + off
            np.testing.assert_allclose(m1[0, :4], m2[0, :4], atol=1e-12)
            np.testing.assert_allclose(m1[0, 4:], m2[0, 4:], atol=1e-12 * scl, rtol=1e-12)
            np.testing.assert_allclose(c1, c2[:1], atol=1e-9)
            models = np.concatenate([m1[:, None], m2[:1, None]], axis=0)  # (2, 1, 8)
            a2, b2 = np.repeat(src, 2, 0), np.repeat(dst, 2, 0)
            fast = est.squared_residuals((a2, b2), models)
            ref = E._sq_dist_to(E._transform_all(models[..., :4], models[..., 4:7],
                                                 models[..., 7], a2), b2)
            assert fast.shape == (2, 1, n)
            np.testing.assert_array_equal(fast, ref)


@pytest.mark.parametrize("native", [True, False])
def test_problem_offset_makes_a_slice_draw_the_whole_batch_samples(native):
    import gavision as gv

    """Problems k.. of a batch solved alone with problem_offset=k give the batch's results."""
    from data_synth import make_3d3d, make_absolute_pose
    from gavision.kernels.dispatch import native_enabled, set_native_enabled

    saved = native_enabled()
    set_native_enabled(native)
    try:
        p = make_3d3d(6, 40, noise=0.005, outlier_ratio=0.5, seed=3)
        opts = RansacOptions(threshold=0.03, seed=7)
        whole = gv.estimate_rigid(p.src, p.dst, ransac=opts)
        part = gv.estimate_rigid(p.src[4:], p.dst[4:], ransac=opts.replace(problem_offset=4))
        np.testing.assert_array_equal(part.inliers, whole.inliers[4:])
        np.testing.assert_array_equal(part.num_iterations, whole.num_iterations[4:])
        np.testing.assert_array_equal(part.ransac_report.chance_rate,
                                      whole.ransac_report.chance_rate[4:])
        # the control: the sampler's draws do depend on the offset
        from gavision.robust.sampling import make_sampler

        draws = []
        for off in (0, 4):
            smp = make_sampler("uniform", 7, off)
            smp.prepare(np.ones((1, 40), bool), np.array([40]), 3, None, 10)
            draws.append(smp.draw(np.array([0]), np.arange(5)[None, :]))
        assert not np.array_equal(draws[0], draws[1])
        q = make_absolute_pose(4, 60, pixel_noise=0.5, outlier_ratio=0.4, seed=5)
        po = RansacOptions(threshold=2.0, seed=1)
        whole = gv.estimate_absolute_pose(q.points2d, q.points3d, q.K, ransac=po)
        part = gv.estimate_absolute_pose(q.points2d[3:], q.points3d[3:], q.K,
                                         ransac=po.replace(problem_offset=3))
        np.testing.assert_array_equal(part.inliers, whole.inliers[3:])
    finally:
        set_native_enabled(saved)
    with pytest.raises(gv.OptionError, match="problem_offset"):
        RansacOptions(problem_offset=-1)
