"""The one-problem fast path of ``estimate_absolute_pose(..., ransac=...)``
(``absolute_pose._ransac_single`` -> ``native_pose.native_ransac1`` -> binding
``pnp_ransac1``): one numpy float64 (N, 2) / (N, 3) problem, a Camera / 3x3 K, a
RansacOptions of the uniform sampler, no weights. Its result must be the general path's
(``robust_estimate_absolute_pose``, unbatched and batched) field by field: the same field
types, shapes and dtypes, the same statuses, inlier sets, counts and report, poses to
1e-12; every other structure falls back to the general path; no numpy pass over the points.
"""

from __future__ import annotations

import numpy as np
import pytest

from gavision import Status, absolute_pose
from gavision.errors import NonFiniteError, ShapeError
from gavision.optim import native_pose
from gavision.robust import RansacOptions
from gavision.robust import estimators

from native_pnp_cases import DISTORTED, PINHOLE, scene
from test_native_pnp import _numpy_passes

FLOAT_FIELDS = ("translation", "reprojection_rmse", "weights")
EXACT_FIELDS = ("success", "status", "num_iterations", "inliers", "num_inliers")
REPORT_FLOAT = ("score", "chance_rate")
REPORT_EXACT = ("num_local_optimization_steps", "num_iterations", "refined")


def _problem(seed, n=54, outliers=0.5, cam=PINHOLE, planar=False, scale=1.0):
    """A chessboard-sized problem: ``outliers`` of the pixels replaced by uniform ones
    (1.0: pure noise, no pose explains them); ``scale``: the world (and the translation)
    scaled by it, pixels unchanged (the kernel's power-of-two rescaling)."""
    rng = np.random.default_rng(seed)
    u, X, _, _ = scene(rng, 1, n, cam, planar=planar)
    u, X = u[0].copy(), X[0] * scale
    k = int(round(outliers * n))
    u[:k] = rng.uniform([0, 0], [640, 480], (k, 2))
    return u, X


def _same_array(a, b, exact, row=None):
    b = b if row is None else b[row]
    assert type(a) is type(b) or (row is not None and isinstance(a, np.ndarray)), (type(a), type(b))
    a, b = np.asarray(a), np.asarray(b)
    assert a.shape == b.shape and a.dtype == b.dtype, (a.shape, b.shape, a.dtype, b.dtype)
    if exact:
        np.testing.assert_array_equal(a, b)
    else:
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12)


def _assert_same(fast, gen, row=None):
    """``fast`` (one problem) equals ``gen`` (the general path's result; ``row``: its row
    of a batched result) field by field."""
    assert set(fast.__dict__) == set(gen.__dict__)
    _same_array(fast.rotor.components, gen.rotor.components, False, row)
    for f in FLOAT_FIELDS:
        _same_array(getattr(fast, f), getattr(gen, f), False, row)
    for f in EXACT_FIELDS:
        _same_array(getattr(fast, f), getattr(gen, f), True, row)
    for f in REPORT_FLOAT:
        _same_array(getattr(fast.ransac_report, f), getattr(gen.ransac_report, f), False, row)
    for f in REPORT_EXACT:
        _same_array(getattr(fast.ransac_report, f), getattr(gen.ransac_report, f), True, row)
    if row is None:
        assert type(fast.noise_ratio) is type(gen.noise_ratio) and fast.noise_ratio == gen.noise_ratio
        for f in ("covariance", "line_inliers"):
            assert getattr(fast, f) is None and getattr(gen, f) is None


class _Taken:
    """Counts the calls of ``native_pose.native_ransac1`` (the fast path) and of
    ``robust_estimate_absolute_pose`` (the general path) made through the public call."""

    def __init__(self, monkeypatch):
        self.fast = self.general = 0
        fast, gen = absolute_pose.native_ransac1, absolute_pose.robust_estimate_absolute_pose

        def f(*a, **k):
            out = fast(*a, **k)
            self.fast += out is not None
            return out

        def g(*a, **k):
            self.general += 1
            return gen(*a, **k)

        monkeypatch.setattr(absolute_pose, "native_ransac1", f)
        monkeypatch.setattr(absolute_pose, "robust_estimate_absolute_pose", g)


CASES = [  # (seed, outlier fraction, camera, refine, options[, problem keywords])
    (0, 0.5, "K", True, RansacOptions(threshold=4.0, seed=1)),
    (6, 0.5, "K", True, RansacOptions(threshold=4.0, seed=1), {"planar": True}),  # a chessboard
    (7, 0.4, "camera", True, RansacOptions(threshold=4.0), {"scale": 1e9}),  # huge world
    (8, 0.4, "K", True, RansacOptions(threshold=4.0), {"scale": 1e-9, "planar": True}),  # tiny world
    (1, 0.75, "K", True, RansacOptions(threshold=4.0, seed=3)),
    (2, 0.0, "camera", True, RansacOptions(threshold=2.0)),
    (3, 0.5, "distorted", False, RansacOptions(threshold=4.0, score="ransac", seed=7)),
    (4, 0.3, "camera", True, RansacOptions(local_optimization=False, problem_offset=5)),
    (5, 1.0, "K", True, RansacOptions(threshold=2.0, seed=2, max_iterations=400)),  # pure noise
]


@pytest.mark.parametrize("case", range(len(CASES)))
def test_fast_path_equals_general_path(case, monkeypatch):
    seed, frac, cam_kind, refine, opts, *kw = CASES[case]
    cam = DISTORTED if cam_kind == "distorted" else PINHOLE
    cam_in = cam.K if cam_kind == "K" else cam
    u, X = _problem(seed, outliers=frac, cam=cam, **(kw[0] if kw else {}))
    taken = _Taken(monkeypatch)
    fast = absolute_pose.estimate_absolute_pose(u, X, cam_in, ransac=opts, refine=refine)
    assert (taken.fast, taken.general) == (1, 0)
    monkeypatch.undo()
    gen = estimators.robust_estimate_absolute_pose(u, X, cam_in, opts, refine)
    _assert_same(fast, gen)
    batched = estimators.robust_estimate_absolute_pose(u[None], X[None], cam_in, opts, refine)
    _assert_same(fast, batched, row=0)
    if frac == 1.0:
        assert not bool(fast.success) and int(fast.status) != Status.OK
    elif frac <= 0.5:
        assert bool(fast.success)
    # a second call reuses the parsed options and gives the same result
    again = absolute_pose.estimate_absolute_pose(u, X, cam_in, ransac=opts, refine=refine)
    _assert_same(again, fast)


def test_problem_offset_draws_the_batch_row_samples():
    opts = RansacOptions(threshold=4.0, seed=11, local_optimization=False)
    pr = [_problem(20 + k, outliers=0.6) for k in range(3)]
    u, X = np.stack([p[0] for p in pr]), np.stack([p[1] for p in pr])
    batched = estimators.robust_estimate_absolute_pose(u, X, PINHOLE.K, opts)
    for k in range(3):
        o = RansacOptions(threshold=4.0, seed=11, local_optimization=False, problem_offset=k)
        _assert_same(absolute_pose.estimate_absolute_pose(u[k], X[k], PINHOLE.K, ransac=o), batched, row=k)


def test_options_parsed_once_per_options_object():
    opts = RansacOptions(threshold=3.0, seed=4)
    a = estimators.ransac1_args(opts, True)
    assert a is estimators.ransac1_args(opts, True)
    assert a is not estimators.ransac1_args(opts, False) and a[12] is True
    assert estimators.ransac1_args(RansacOptions(threshold=3.0, seed=4), True) == a  # equal options, equal args
    assert a[0] == 3.0 and a[14] == 1.5  # the Cauchy scale is half the threshold, as the general path's
    assert estimators.ransac1_args(RansacOptions(sampler="prosac"), True) is None
    assert estimators.ransac1_args({"threshold": 3.0}, True) is None


@pytest.mark.parametrize("kind", ["float32", "strided", "weights", "dict", "covariance", "prosac",
                                  "batched", "torch"])
def test_other_structures_take_the_general_path(kind, monkeypatch):
    u, X = _problem(8, outliers=0.4)
    opts = RansacOptions(threshold=4.0, seed=1)
    kw = {}
    if kind == "float32":
        u, X = u.astype(np.float32), X.astype(np.float32)
    elif kind == "strided":
        u = np.asfortranarray(u)
    elif kind == "weights":
        kw["weights"] = np.ones(len(u))
    elif kind == "dict":
        opts = {"threshold": 4.0, "seed": 1}
    elif kind == "covariance":
        kw["return_covariance"] = True
    elif kind == "prosac":
        opts = RansacOptions(threshold=4.0, sampler="prosac")
        kw["weights"] = np.linspace(1.0, 2.0, len(u))
    elif kind == "batched":
        u, X = u[None], X[None]
    elif kind == "torch":
        torch = pytest.importorskip("torch")
        u, X = torch.from_numpy(u), torch.from_numpy(X)
    taken = _Taken(monkeypatch)
    est = absolute_pose.estimate_absolute_pose(u, X, PINHOLE.K, ransac=opts, **kw)
    assert (taken.fast, taken.general) == (0, 1)
    assert bool(est.success)


def test_bad_input_raises_as_the_general_path():
    u, X = _problem(9)
    opts = RansacOptions(threshold=4.0)
    for bad_u, bad_X, err, name in ((u[:-1], X, ShapeError, None), (u[:, :1].copy(), X, ShapeError, None),
                                    (u[:2].copy(), X[:2].copy(), ShapeError, None)):
        with pytest.raises(err):
            absolute_pose.estimate_absolute_pose(bad_u, bad_X, PINHOLE.K, ransac=opts)
    for which in ("points2d", "points3d"):
        uu, XX = u.copy(), X.copy()
        (uu if which == "points2d" else XX)[3, 1] = np.nan
        with pytest.raises(NonFiniteError, match=which):
            absolute_pose.estimate_absolute_pose(uu, XX, PINHOLE.K, ransac=opts)
    with pytest.raises(NonFiniteError, match="points3d"):
        XX = X.copy()
        XX[0, 0] = np.inf
        absolute_pose.estimate_absolute_pose(u, XX, PINHOLE, ransac=opts)


def test_fast_path_makes_no_numpy_pass_over_the_points():
    n = 200
    u, X = _problem(10, n=n, outliers=0.5)
    opts = RansacOptions(threshold=4.0, seed=1)
    for cam in (PINHOLE.K, PINHOLE, DISTORTED):
        est = absolute_pose.estimate_absolute_pose(u, X, cam, ransac=opts)  # warm (imports, caches)
        assert _numpy_passes(lambda: absolute_pose.estimate_absolute_pose(u, X, cam, ransac=opts), n) == []
    assert bool(est.success) or cam is DISTORTED
    # weighted: the general path's structure checks, the kernel checks the weights' values
    w = np.random.default_rng(2).uniform(0.5, 1.5, n)
    assert _numpy_passes(lambda: absolute_pose.estimate_absolute_pose(u, X, PINHOLE.K, ransac=opts, weights=w), n) == []
    # the detector is not blind: the reference path makes such passes
    from gavision.kernels.dispatch import set_native_enabled

    set_native_enabled(False)
    try:
        assert _numpy_passes(lambda: absolute_pose.estimate_absolute_pose(u, X, PINHOLE.K, ransac=opts, weights=w), n)
    finally:
        set_native_enabled(True)


@pytest.mark.parametrize("call", ["estimate", "ransac", "refine", "batch_estimate"])
def test_weighted_pnp_checks_the_weights_in_the_kernel(call):
    """Weighted PnP calls: the kernel's input pass checks the weights (finite, >= 0), so
    no numpy pass runs, and a bad weight raises the reference path's typed error naming
    ``weights`` (negative: OptionError; NaN / inf: NonFiniteError), weights before points."""
    from gavision.errors import OptionError
    from gavision.kernels.dispatch import set_native_enabled

    n = 120
    u, X = _problem(11, n=n, outliers=0.2)
    w = np.random.default_rng(3).uniform(0.5, 1.5, n)
    opts = RansacOptions(threshold=4.0, seed=1)
    init = absolute_pose.estimate_absolute_pose(u, X, PINHOLE.K, ransac=opts)
    if call == "batch_estimate":
        u, X, w = np.stack([u, u]), np.stack([X, X]), np.stack([w, w])
    fn = {"estimate": lambda ww: absolute_pose.estimate_absolute_pose(u, X, PINHOLE.K, weights=ww),
          "ransac": lambda ww: absolute_pose.estimate_absolute_pose(u, X, PINHOLE.K, weights=ww, ransac=opts),
          "refine": lambda ww: absolute_pose.refine_absolute_pose(u, X, PINHOLE.K, init, weights=ww),
          "batch_estimate": lambda ww: absolute_pose.estimate_absolute_pose(u, X, PINHOLE.K, weights=ww)}[call]
    fn(w)
    assert _numpy_passes(lambda: fn(w), n) == []
    for bad, err in ((-1.0, OptionError), (np.nan, NonFiniteError), (np.inf, NonFiniteError)):
        wb = w.copy()
        wb[..., 7] = bad
        uu = u.copy()
        uu[..., 3, 0] = np.nan  # a bad point too: the weights' error comes first, as on the reference
        for native in (True, False):
            set_native_enabled(native)
            try:
                with pytest.raises(err, match="weights"):
                    fn(wb)
                with pytest.raises(err, match="weights"):
                    {"estimate": lambda: absolute_pose.estimate_absolute_pose(uu, X, PINHOLE.K, weights=wb),
                     "ransac": lambda: absolute_pose.estimate_absolute_pose(uu, X, PINHOLE.K, weights=wb, ransac=opts),
                     "refine": lambda: absolute_pose.refine_absolute_pose(uu, X, PINHOLE.K, init, weights=wb),
                     "batch_estimate": lambda: absolute_pose.estimate_absolute_pose(uu, X, PINHOLE.K,
                                                                                    weights=wb)}[call]()
            finally:
                set_native_enabled(True)


def test_malformed_binding_calls_give_none_or_raise():
    from gavision.kernels.dispatch import native_for

    u, X = _problem(12)
    nat = native_for(u)
    args = estimators.ransac1_args(RansacOptions(threshold=4.0), True)
    p = native_pose.np.asarray(absolute_pose._camera_block(PINHOLE.K))
    n = len(u)
    good = (np.empty(10 + n), np.empty(4, np.int64), np.empty(2 + n, bool))
    assert nat.pnp_ransac1(u, X, p, *args, *good) == 0
    assert nat.pnp_ransac1(u, X, p, *args, np.empty(9 + n), good[1], good[2]) is None
    assert nat.pnp_ransac1(u, X, p, *args, good[0], np.empty(4, np.int32), good[2]) is None
    assert nat.pnp_ransac1(u, X[:-1], p, *args, *good) is None
    assert nat.pnp_ransac1(u.astype(np.float32), X, p, *args, *good) is None
    with pytest.raises(ValueError):
        nat.pnp_ransac1(u, X, p[:5].copy(), *args, *good)
    bad = list(args)
    bad[13] = 7  # loss code
    with pytest.raises(ValueError):
        nat.pnp_ransac1(u, X, p, *bad, *good)
