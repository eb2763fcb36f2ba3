"""The native PnP RANSAC's vectorised MSAC scoring (ransac_pnp.h score_bounded: 8 lanes in
two 4-double vectors, bound checks every 64 points, a scalar tail, the inlier count on a
second pass) against the reference loop (gavision.robust with the native module off): the
same hypotheses, inlier sets, iteration counts and statuses, models to tolerance, for point
counts that exercise every part of the loop (below one lane block, between bound checks,
ragged tails), weights with zeros, points behind the camera, and the outlier counting
score."""

from __future__ import annotations

import numpy as np
import pytest

from gavision import Status
from gavision.robust import RansacOptions, estimators

from native_pnp_cases import PINHOLE, ransac, reference, scene

robust_estimate_absolute_pose = reference(estimators.robust_estimate_absolute_pose)


def _outliers(rng, u, frac):
    n = u.shape[-2]
    idx = rng.permutation(n)[: int(round(frac * n))]
    u = u.copy()
    u[..., idx, :] = rng.uniform([0, 0], [640, 480], u[..., idx, :].shape)
    return u


def _check(ref, out):
    rot, t, rmse, succ, status, its, weights, inl, ninl, score, chance, n_lo = out
    np.testing.assert_array_equal(np.asarray(ref.inliers), inl[0])
    assert int(ref.num_inliers) == ninl[0]
    assert int(ref.num_iterations) == its[0]
    assert int(ref.status) == status[0] and bool(ref.success) == succ[0]
    rc = np.asarray(ref.rotor.components)
    assert np.abs(rc - rot[0]).max() < 1e-8
    assert np.abs(np.asarray(ref.translation) - t[0]).max() < 1e-8 * (1 + np.abs(t[0]).max())
    np.testing.assert_allclose(float(ref.ransac_report.score), score[0], rtol=1e-6)


@pytest.mark.parametrize("n", [6, 13, 64, 71, 200, 517])
@pytest.mark.parametrize("weighted", [False, True])
def test_scoring_matches_reference_over_point_counts(n, weighted):
    rng = np.random.default_rng(n + 1000 * weighted)
    u, X, _, _ = scene(rng, 1, n, PINHOLE)
    u = _outliers(rng, u, 0.3 if n > 10 else 0.0)
    kw, w = {}, None
    if weighted:
        w = rng.uniform(0.5, 2.0, (1, n))
        w[0, 1::5] = 0.0
        kw = {"weights": w[0]}
    opts = RansacOptions(threshold=3.0, seed=n, max_iterations=2000)
    ref = robust_estimate_absolute_pose(u[0], X[0], PINHOLE, opts, **kw)
    out = ransac(u, X, PINHOLE, opts, weights=w)
    _check(ref, out)
    if n >= 13:
        assert bool(ref.success)


def test_points_behind_the_camera_are_outliers_in_the_vector_loop():
    """A block of points mirrored behind the camera (their residual is infinite, so each
    costs tau^2): same result on both paths, and none of them is an inlier."""
    rng = np.random.default_rng(3)
    u, X, R, t = scene(rng, 1, 150, PINHOLE)
    Xb = X.copy()
    behind = np.arange(40, 90)
    xc = X[0] @ R[0].T + t[0]  # camera frame; mirrored through the centre: negative depth
    Xb[0, behind] = (-xc[behind] - t[0]) @ R[0]
    opts = RansacOptions(threshold=3.0, seed=9, max_iterations=2000)
    ref = robust_estimate_absolute_pose(u[0], Xb[0], PINHOLE, opts)
    out = ransac(u, Xb, PINHOLE, opts)
    _check(ref, out)
    assert bool(ref.success) and not np.any(out[7][0][behind])


@pytest.mark.parametrize("score", ["msac", "ransac"])
def test_high_outlier_rate_matches_reference(score):
    rng = np.random.default_rng(11)
    u, X, _, _ = scene(rng, 1, 300, PINHOLE)
    u = _outliers(rng, u, 0.8)
    opts = RansacOptions(threshold=3.0, seed=4, max_iterations=4000, score=score)
    ref = robust_estimate_absolute_pose(u[0], X[0], PINHOLE, opts)
    out = ransac(u, X, PINHOLE, opts)
    _check(ref, out)
    assert int(ref.status) == int(Status.OK)
