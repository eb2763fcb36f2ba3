"""RotationEstimate / RigidEstimate ``covariance`` (return_covariance=True): sigma^2 (J^T W J)^-1
over (dtheta, dt[, dsigma]) with R <- exp(dtheta) R, t <- t + dt, s <- s exp(dsigma).

Oracles: Monte Carlo over the noise (the spread of the estimates), finite-difference
Jacobians of the prediction s R a R~ + t, and the array-API reference path (native off)."""

from __future__ import annotations

import numpy as np
import pytest

import gavision as gv
from gavision import Rotor, Status
from gavision.kernels.dispatch import set_native_enabled

KINDS = ("rotation", "rigid", "similarity")
DIM = {"rotation": 3, "rigid": 6, "similarity": 7}


def _problem(rng, n, kind, sigma=0.01, offset=(0.0, 0.0, 0.0)):
    a = rng.normal(size=(n, 3)) * [1.0, 0.7, 0.4] + offset
    R = Rotor.from_rotvec([0.3, -0.5, 0.8])
    t = np.zeros(3) if kind == "rotation" else np.array([0.5, -1.0, 2.0])
    s = 1.7 if kind == "similarity" else 1.0
    b = s * R.apply(a) + t
    return a, b, R, t, s, sigma


def _estimate(kind, a, b, w=None):
    if kind == "rotation":
        return gv.estimate_rotation(a, b, w, return_covariance=True)
    return gv.estimate_rigid(a, b, w, scale=kind == "similarity", return_covariance=True)


def _tangent_error(kind, est, R, t, s):
    """(..., d) tangent coordinates of the estimate relative to the truth."""
    dR = Rotor(est.rotor.components) * R.inv()  # R_est = exp(dtheta) R_true
    parts = [dR.as_rotvec()]
    if kind != "rotation":
        parts.append(np.asarray(est.translation) - t)
    if kind == "similarity":
        parts.append(np.log(np.asarray(est.scale) / s)[..., None])
    return np.concatenate(parts, axis=-1)


@pytest.mark.parametrize("kind", KINDS)
def test_covariance_matches_monte_carlo(kind):
    """2000 noisy draws: the sample covariance of the tangent errors has the predicted
    diagonal within 10 % (the sampling error of a variance from 2000 draws is ~3 %)."""
    rng = np.random.default_rng(11)
    a, b, R, t, s, sigma = _problem(rng, 25, kind, offset=(0.5, -0.3, 1.0))
    draws = 2000
    bb = b + sigma * rng.normal(size=(draws,) + b.shape)
    est = _estimate(kind, np.broadcast_to(a, bb.shape), bb)
    assert bool(np.all(est.success))
    assert est.covariance.shape == (draws, DIM[kind], DIM[kind])
    err = _tangent_error(kind, est, R, t, s)
    sample = np.cov(err, rowvar=False)
    predicted = est.covariance.mean(axis=0)
    np.testing.assert_allclose(np.diag(sample), np.diag(predicted), rtol=0.10)
    # off-diagonal structure too (correlations), loosely
    corr = lambda c: c / np.sqrt(np.outer(np.diag(c), np.diag(c)))
    np.testing.assert_allclose(corr(sample), corr(predicted), atol=0.1)


def _fd_covariance(kind, est, a, b, w):
    """sigma^2 (J^T W J)^-1 with J by central differences of the prediction."""
    q = np.asarray(est.rotor.components)
    t = np.zeros(3) if kind == "rotation" else np.asarray(est.translation)
    s = float(est.scale) if kind == "similarity" else 1.0
    d = DIM[kind]

    def pred(x):
        r = Rotor.from_rotvec(x[:3]) * Rotor(q)
        tt = t + (x[3:6] if d > 3 else 0.0)
        ss = s * (np.exp(x[6]) if d == 7 else 1.0)
        return (ss * r.apply(a) + tt).reshape(-1)

    h = 1e-6
    J = np.stack([(pred(h * e) - pred(-h * e)) / (2 * h) for e in np.eye(d)], axis=-1)
    wr = np.repeat(np.ones(len(a)) if w is None else w, 3)
    r = b.reshape(-1) - pred(np.zeros(d))
    nnz = int(np.sum((np.ones(len(a)) if w is None else w) > 0))
    sigma2 = np.sum(wr * r * r) / (3 * nnz - d)
    return sigma2 * np.linalg.inv(J.T @ (wr[:, None] * J))


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("weighted", [False, True])
def test_covariance_matches_finite_difference_jacobian(kind, weighted):
    rng = np.random.default_rng(3)
    a, b, R, t, s, sigma = _problem(rng, 30, kind, offset=(3.0, -2.0, 1.0))
    b = b + sigma * rng.normal(size=b.shape)
    w = rng.uniform(0.2, 2.0, size=30) if weighted else None
    if weighted:
        w[:4] = 0.0  # zero weights leave the fit and the count n
    est = _estimate(kind, a, b, w)
    np.testing.assert_allclose(est.covariance, _fd_covariance(kind, est, a, b, w), rtol=1e-5,
                               atol=1e-8 * np.abs(est.covariance).max())
    c = est.covariance
    np.testing.assert_allclose(c, c.T, rtol=1e-12, atol=0)
    assert np.all(np.linalg.eigvalsh(c) > 0)


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("case", ["single", "batch", "weights", "float32"])
def test_native_and_reference_covariance_agree(kind, case):
    rng = np.random.default_rng(8)
    shape = (5, 20) if case == "batch" else (20,)
    a = rng.normal(size=shape + (3,))
    b = 1.3 * Rotor.from_rotvec([0.1, 0.2, -0.3]).apply(a) + [1.0, 2.0, 3.0] + 0.02 * rng.normal(
        size=shape + (3,))
    w = rng.uniform(0.5, 1.5, size=shape) if case == "weights" else None
    if case == "float32":
        a, b = a.astype(np.float32), b.astype(np.float32)
    native = _estimate(kind, a, b, w)
    set_native_enabled(False)
    try:
        ref = _estimate(kind, a, b, w)
    finally:
        set_native_enabled(True)
    assert native.covariance.shape == shape[:-1] + (DIM[kind], DIM[kind])
    np.testing.assert_allclose(native.covariance, ref.covariance, rtol=1e-6 if case == "float32" else 1e-8,
                               atol=1e-14)


@pytest.mark.parametrize("kind", KINDS)
def test_covariance_zero_for_failed_problems_and_none_by_default(kind):
    rng = np.random.default_rng(1)
    line = np.outer(rng.normal(size=12), [1.0, 2.0, -1.0])  # collinear: DEGENERATE
    a = np.stack([rng.normal(size=(12, 3)), line])
    b = a + 0.5
    est = _estimate(kind, a, b)
    assert est.status[1] == Status.DEGENERATE
    assert np.all(est.covariance[1] == 0.0)
    assert np.all(np.diag(est.covariance[0]) > 0)
    plain = gv.estimate_rotation(a, b) if kind == "rotation" else gv.estimate_rigid(a, b)
    assert plain.covariance is None
    assert _estimate(kind, a[0], b[0]).covariance.shape == (DIM[kind], DIM[kind])


@pytest.mark.parametrize("kind", ["rigid", "similarity"])
def test_covariance_units_under_rescaling(kind):
    """Scaling the scene by k scales the translation block by k^2 (and the cross block by
    k), leaves the rotation and log-scale blocks: also for scenes rescaled internally."""
    rng = np.random.default_rng(4)
    a, b, R, t, s, sigma = _problem(rng, 15, kind)
    b = b + sigma * rng.normal(size=b.shape)
    base = _estimate(kind, a, b).covariance
    for k in (2.0 ** -400, 1e120):
        c = _estimate(kind, a * k, b * k).covariance
        u = np.ones(DIM[kind])
        u[3:6] = k
        np.testing.assert_allclose(c / np.outer(u, u), base, rtol=1e-8, atol=1e-10 * np.abs(base).max())


def test_covariance_with_ransac_and_refine_uses_final_weights():
    rng = np.random.default_rng(2)
    a, b, R, t, s, sigma = _problem(rng, 60, "rigid")
    b = b + sigma * rng.normal(size=b.shape)
    b[:6] += 5.0  # gross outliers
    est = gv.estimate_rigid(a, b, ransac={"threshold": 0.05}, return_covariance=True)
    assert bool(est.success) and est.covariance.shape == (6, 6)
    keep = np.asarray(est.inliers)
    clean = gv.estimate_rigid(a[keep], b[keep], return_covariance=True)
    np.testing.assert_allclose(est.covariance, clean.covariance, rtol=1e-6)
    with pytest.raises(gv.errors.OptionError, match="return_covariance"):
        gv.estimate_rigid(a, b, return_covariance="yes")


def test_refine_rigid_covariance_is_that_of_its_final_weights():
    rng = np.random.default_rng(6)
    a, b, R, t, s, sigma = _problem(rng, 40, "rigid")
    b = b + sigma * rng.normal(size=b.shape)
    est = gv.refine_rigid(a, b, loss="huber", loss_scale=0.02, return_covariance=True)
    again = gv.estimate_rigid(a, b, np.asarray(est.weights), return_covariance=True)
    np.testing.assert_allclose(est.covariance, again.covariance, rtol=1e-6)
    with pytest.raises(gv.errors.OptionError, match="return_covariance"):
        gv.refine_rigid(a, b, dst_normals=b, return_covariance=True)


def test_covariance_on_torch_follows_numpy():
    torch = pytest.importorskip("torch")
    rng = np.random.default_rng(12)
    a = rng.normal(size=(4, 15, 3))
    b = Rotor.from_rotvec([0.2, 0.1, 0.0]).apply(a) + 1.0 + 0.01 * rng.normal(size=a.shape)
    ref = gv.estimate_rigid(a, b, return_covariance=True).covariance
    got = gv.estimate_rigid(torch.from_numpy(a), torch.from_numpy(b), return_covariance=True).covariance
    assert isinstance(got, torch.Tensor) and got.dtype == torch.float64
    np.testing.assert_allclose(got.numpy(), ref, rtol=1e-8, atol=1e-16)
    ta, tb = (torch.from_numpy(x).requires_grad_(True) for x in (a, b))  # reference path
    grad = gv.estimate_rigid(ta, tb, return_covariance=True).covariance
    np.testing.assert_allclose(grad.detach().numpy(), ref, rtol=1e-8, atol=1e-16)
