"""gavision.batching: ragged problems padded with zero weights solve as one batch and give
the per-problem answers."""

from __future__ import annotations

import numpy as np
import pytest

import gavision as gv
from gavision.batching import pad_batch, unpad
from gavision.errors import ShapeError

K = np.array([[800.0, 0, 320], [0, 800.0, 240], [0, 0, 1]])


def test_padded_pnp_batch_equals_per_problem_solves(rng):
    us, Xs = [], []
    for n in (7, 9, 25):
        X = rng.uniform(-1, 1, (n, 3)) + [0, 0, 5]
        xc = gv.Rotor.from_rotvec(rng.normal(0, 0.3, 3)).apply(X) + rng.normal(0, 0.1, 3)
        us.append(xc[:, :2] / xc[:, 2:] * 800 + [320, 240] + rng.normal(0, 0.5, (n, 2)))
        Xs.append(X)
    (u, X), w = pad_batch(us, Xs, fill=(0.0, 1.0))
    assert u.shape == (3, 25, 2) and X.shape == (3, 25, 3) and w.sum(1).tolist() == [7, 9, 25]
    est = gv.estimate_absolute_pose(u, X, K, weights=w)
    for b in range(3):
        one = gv.estimate_absolute_pose(us[b], Xs[b], K)
        assert bool(est.success[b]) and bool(one.success)
        np.testing.assert_allclose(np.asarray(est.rotor.components)[b] * np.sign(
            np.asarray(est.rotor.components)[b, 0]), np.asarray(one.rotor.components) * np.sign(
            np.asarray(one.rotor.components)[0]), atol=1e-9)
    parts = unpad(est.inliers, [7, 9, 25])
    assert [p.shape for p in parts] == [(7,), (9,), (25,)] and all(p.all() for p in parts)


def test_padded_rigid_with_weights(rng):
    src = [rng.normal(size=(n, 3)) for n in (3, 8)]
    dst = [s @ gv.Rotor.from_rotvec([0.0, 0.0, 1.0]).as_matrix().T + 2.0 for s in src]
    ws = [np.ones(3), np.r_[np.ones(7), 0.0]]
    (a, b), w = pad_batch(src, dst, weights=ws)
    assert w[1, 7] == 0.0 and w[0, 3:].sum() == 0.0
    est = gv.estimate_rigid(a, b, w)
    np.testing.assert_allclose(est.translation, 2.0, atol=1e-12)


def test_errors():
    with pytest.raises(ShapeError, match="groups"):
        pad_batch()
    with pytest.raises(ShapeError, match="different numbers of rows"):
        pad_batch([np.zeros((3, 2))], [np.zeros((4, 3))])
    with pytest.raises(ShapeError, match=r"groups\[1\]: 1 problems"):
        pad_batch([np.zeros((3, 2))] * 2, [np.zeros((3, 3))])
    with pytest.raises(ShapeError, match="weights"):
        pad_batch([np.zeros((3, 2))], weights=[np.ones(4)])
    with pytest.raises(ShapeError, match="sizes"):
        unpad(np.zeros((2, 5)), [5, 6])


@pytest.mark.xfail(strict=True, reason="core: estimate_absolute_pose chooses 'every triplet' "
                   "(N <= 6) or 'two spread triplets' (N > 6) by the padded N, not by the "
                   "number of non-zero weights, so a padded 4-point problem tries 2 of its 4 "
                   "triplets and can end in a wrong minimum; fix in absolute_pose / "
                   "solvers.pnp (see the frontend report)")
def test_padding_never_changes_a_small_pnp_problem():
    rng = np.random.default_rng(12345)
    worst = 0.0
    for _ in range(30):
        X = rng.uniform(-1, 1, (4, 3)) + [0, 0, 5]
        xc = gv.Rotor.from_rotvec(rng.normal(0, 0.3, 3)).apply(X) + rng.normal(0, 0.1, 3)
        u = xc[:, :2] / xc[:, 2:] * 800 + [320, 240] + rng.normal(0, 0.5, (4, 2))
        (up, Xp), w = pad_batch([u, np.zeros((25, 2))], [X, np.ones((25, 3))], fill=(0.0, 1.0))
        est = gv.estimate_absolute_pose(up, Xp, K, weights=w)
        one = gv.estimate_absolute_pose(u, X, K)
        if bool(est.success[0]):
            worst = max(worst, float(est.reprojection_rmse[0]) - float(one.reprojection_rmse))
    assert worst < 1e-6
