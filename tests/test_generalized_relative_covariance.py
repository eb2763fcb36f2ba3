"""Covariance of the generalized relative pose against Monte Carlo (issue 25): over 2000
noise draws (1 px on both images) the empirical covariance of the estimates, as (d theta, d t)
with R_est = exp(d theta) R, t_est = t + d t, matches the mean predicted
sigma^2 (J^T J)^-1 within 10 % in every diagonal entry. The draws run through the public
estimator (the native kernel: the reference path takes minutes for 2000 problems; the two
covariances agree to 1e-5 relative in tests/test_generalized_relative_native.py)."""

from __future__ import annotations

import numpy as np
import pytest

import gavision as gv
from gavision import _native

from test_generalized_relative import _motion, _rig, _scene

nat = _native.get()


@pytest.mark.skipif(nat is None or not hasattr(nat, "genrel_estimate"),
                    reason="2000 problems need the native generalized relative pose kernel")
@pytest.mark.parametrize("cross", [True, False])
def test_covariance_monte_carlo_2000_draws(cross):
    rng = np.random.default_rng(13)
    rig = _rig(rng, 3)
    R, t = _motion(rng)
    p1, i1, p2, i2 = _scene(np.random.default_rng(14), rig, R, t, n=150, cross=cross)
    draws = 2000
    r = np.random.default_rng(7)
    d = np.empty((draws, 6))
    covs = np.empty((draws, 6, 6))
    opts = {"threshold": 4.0, "min_iterations": 10, "max_iterations": 20}  # clean data: few samples
    for k in range(draws):
        q1 = p1 + r.normal(0, 1.0, p1.shape)
        q2 = p2 + r.normal(0, 1.0, p2.shape)
        est = gv.estimate_generalized_relative_pose(q1, i1, q2, i2, rig, ransac={**opts, "seed": k})
        assert bool(est.success)
        Re = np.asarray(est.rotor.as_matrix())
        d[k, :3] = np.asarray(gv.Rotor.from_matrix(Re @ R.T).as_rotvec())
        d[k, 3:] = np.asarray(est.translation) - t
        covs[k] = np.asarray(est.covariance)
    emp = np.cov(d.T)
    pred = covs.mean(0)
    ratio = np.diag(emp) / np.diag(pred)
    assert np.all(np.abs(ratio - 1) < 0.10), ratio
    # full rank, symmetric; the estimates unbiased to within their spread
    assert np.all(np.linalg.eigvalsh(pred) > 0) and np.allclose(pred, pred.T)
    assert np.all(np.abs(d.mean(0)) < 0.15 * np.sqrt(np.diag(emp)))
