"""``AbsolutePoseEstimate.covariance`` (issue 25 item 3 for PnP): the native kernel's
covariance against the reference path's, against ``gavision.absolute_pose_covariance``
(the generalized module's formula) and against Monte Carlo over pixel noise."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import gavision as gv
from gavision import absolute_pose
from gavision.errors import OptionError

from native_pnp_cases import DISTORTED, PINHOLE, RATIONAL, reference, scene

ref_estimate = reference(absolute_pose.estimate_absolute_pose)
ref_refine = reference(absolute_pose.refine_absolute_pose)


def _rel(a, b):
    """max |a - b| relative to the largest entry of each 6x6 block."""
    scale = np.abs(b).max(axis=(-1, -2), keepdims=True)
    return float((np.abs(a - b) / np.where(scale > 0, scale, 1.0)).max())


def test_default_is_none_and_option_checked():
    u, X, _, _ = scene(np.random.default_rng(0), 1, 20, PINHOLE)
    assert gv.estimate_absolute_pose(u[0], X[0], PINHOLE.K).covariance is None
    with pytest.raises(OptionError, match="return_covariance"):
        gv.estimate_absolute_pose(u[0], X[0], PINHOLE.K, return_covariance=1)


@pytest.mark.parametrize("cam", [PINHOLE, DISTORTED, RATIONAL], ids=["pinhole", "distorted", "rational"])
@pytest.mark.parametrize("loss", ["l2", "cauchy"])
def test_native_matches_reference(cam, loss):
    rng = np.random.default_rng(3)
    u, X, _, _ = scene(rng, 12, 40, cam, noise=1.0)
    u[:, :3] += 25.0  # a few outliers for the robust loss
    w = rng.uniform(0.2, 1.0, (12, 40))
    for weights in (None, w):
        nat = absolute_pose.estimate_absolute_pose(u, X, cam, loss=loss, weights=weights,
                                                   return_covariance=True)
        ref = ref_estimate(u, X, cam, loss=loss, weights=weights, return_covariance=True)
        assert nat.covariance.shape == (12, 6, 6) and ref.covariance.shape == (12, 6, 6)
        np.testing.assert_array_equal(nat.status, ref.status)
        assert _rel(nat.covariance, ref.covariance) < 1e-6
        np.testing.assert_allclose(nat.covariance, np.swapaxes(nat.covariance, -1, -2), rtol=1e-12, atol=0)
        assert np.all(np.linalg.eigvalsh(nat.covariance[nat.success]) > 0)
        init = (ref.rotor.components, ref.translation)
        nr = absolute_pose.refine_absolute_pose(u, X, cam, init, loss=loss, weights=weights,
                                                return_covariance=True)
        rr = ref_refine(u, X, cam, init, loss=loss, weights=weights, return_covariance=True)
        assert _rel(nr.covariance, rr.covariance) < 1e-6


def test_matches_absolute_pose_covariance_and_units():
    rng = np.random.default_rng(5)
    u, X, _, _ = scene(rng, 3, 30, DISTORTED, noise=0.7)
    est1 = gv.estimate_absolute_pose(u, X, DISTORTED, loss="huber", return_covariance=True)
    for b in range(3):
        C = gv.absolute_pose_covariance(u[b], X[b], DISTORTED, est1[b], weights=est1.weights[b])
        assert _rel(est1.covariance[b], C) < 1e-6
    for k in (1e7, 1e-8):  # world units far from 1: solved as X / 2^j, reported in world units
        s = np.array([1, 1, 1, k, k, k])
        for fn in (gv.estimate_absolute_pose, ref_estimate):
            est = fn(u, X * k, DISTORTED, loss="huber", return_covariance=True)
            assert _rel(est.covariance / (s[:, None] * s[None, :]), est1.covariance) < 1e-5, k


def test_failures_and_tiny_problems_give_zeros():
    rng = np.random.default_rng(6)
    u, X, _, _ = scene(rng, 2, 3, PINHOLE, noise=0.0)
    est = gv.estimate_absolute_pose(u, X, PINHOLE, return_covariance=True)  # N = 3: 2n - 6 = 0
    assert np.all(est.covariance == 0)
    u, X, _, _ = scene(rng, 2, 10, PINHOLE)
    X[1] = X[1, :1] + np.linspace(0, 1, 10)[:, None] * np.array([1.0, 2.0, 0.5])  # collinear
    est = gv.estimate_absolute_pose(u, X, PINHOLE, return_covariance=True)
    assert not est.success[1] and np.all(est.covariance[1] == 0)
    assert est.success[0] and np.all(np.isfinite(est.covariance[0]))


def test_ransac_and_torch_paths():
    torch = pytest.importorskip("torch")
    rng = np.random.default_rng(8)
    u, X, _, _ = scene(rng, 1, 60, PINHOLE, noise=0.5)
    u, X = u[0], X[0]
    u[:6] += 50.0
    est = gv.estimate_absolute_pose(u, X, PINHOLE, ransac=gv.RansacOptions(threshold=4.0, seed=1),
                                    return_covariance=True)
    C = gv.absolute_pose_covariance(u, X, PINHOLE, est, weights=est.weights)
    assert est.success and _rel(est.covariance, C) < 1e-9
    et = gv.estimate_absolute_pose(torch.from_numpy(u), torch.from_numpy(X), PINHOLE,
                                   return_covariance=True)
    en = gv.estimate_absolute_pose(u, X, PINHOLE, return_covariance=True)
    assert isinstance(et.covariance, torch.Tensor)
    assert _rel(et.covariance.numpy(), en.covariance) < 1e-6


@pytest.mark.parametrize("planar", [False, True])
def test_monte_carlo(planar):
    """2000 noise draws on one scene (issue 25's check): the empirical covariance of the
    estimated poses' (d theta, d t), d theta the left rotation vector R_est R_true^T, matches
    the mean predicted covariance within 10 % on every diagonal entry (a variance estimate
    from 2000 draws has a relative standard error of 3.2 %)."""
    rng = np.random.default_rng(11 + planar)
    n, draws, sigma = 40, 2000, 1.0
    u0, X, R, t = scene(rng, 1, n, PINHOLE, noise=0.0, planar=planar)
    u = u0 + rng.normal(size=(draws, n, 2)) * sigma
    Xb = np.broadcast_to(X, (draws, n, 3))
    est = gv.estimate_absolute_pose(u, Xb, PINHOLE, return_covariance=True)
    assert est.success.all()
    Re = est.rotor.as_matrix()
    dth = Rotation.from_matrix(Re @ R[0].T).as_rotvec()
    d = np.concatenate([dth, est.translation - t[0]], -1)
    emp = np.cov(d.T)
    pred = est.covariance.mean(0)
    ratio = np.diag(emp) / np.diag(pred)
    assert np.all(np.abs(ratio - 1) < 0.1), ratio
