"""Native generalized relative pose (cpp/include/gavision/generalized_relative.h) against the
numpy reference of gavision.generalized_relative (run with native kernels off): same
statuses, same inlier sets, poses to tolerance, over the hard regimes (exact data, 1 px
noise with 0 / 50 % outliers, two rigs, different focals, pure noise, central rig, a
single camera pair, a pure translation of same-camera matches: DEGENERATE)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

import gavision as gv
from gavision import _native
from gavision.status import Status

from conftest import run_reference as _reference
from test_generalized_relative import W, H, _motion, _rig, _scene

nat = _native.get()
pytestmark = pytest.mark.skipif(nat is None or not hasattr(nat, "genrel_estimate"),
                                reason="native module without the generalized relative pose kernel")


def _both(*args, **kw):
    f = lambda: gv.estimate_generalized_relative_pose(*args, **kw)  # noqa: E731
    return f(), _reference(f)


def _rotor_close(a, b, tol):
    a, b = np.asarray(a.components), np.asarray(b.components)
    return min(np.abs(a - b).max(), np.abs(a + b).max()) < tol


def _same(a, b, tol, inlier_diff=0):
    assert int(a.status) == int(b.status), (Status(int(a.status)), Status(int(b.status)))
    assert bool(a.success) == bool(b.success)
    assert int(np.sum(a.inliers != b.inliers)) <= inlier_diff
    assert _rotor_close(a.rotor, b.rotor, tol)
    assert np.abs(np.asarray(a.translation) - np.asarray(b.translation)).max() < tol
    for x in (a, b):
        assert np.all(np.isfinite(x.translation)) and np.all(np.isfinite(x.covariance))
    if bool(a.success):
        assert abs(float(a.cost) - float(b.cost)) < tol * max(1.0, float(b.cost))
        ca, cb = np.asarray(a.covariance), np.asarray(b.covariance)
        assert np.abs(ca - cb).max() <= 1e-5 * np.abs(cb).max() + 1e-20  # exact data: ~1e-32
        assert a.ransac_report is not None and b.ransac_report is not None


@pytest.mark.parametrize("C,cross,seed", [(2, True, 0), (3, True, 1), (4, False, 2)])
def test_native_matches_reference_exact(C, cross, seed):
    rng = np.random.default_rng(seed)
    rig = _rig(rng, C)
    R, t = _motion(rng)
    p1, i1, p2, i2 = _scene(rng, rig, R, t, n=120, cross=cross)
    a, b = _both(p1, i1, p2, i2, rig, ransac={"seed": 1})
    _same(a, b, 1e-9)
    assert bool(a.success) and int(a.num_inliers) == 120
    assert np.abs(np.asarray(a.translation) - t).max() < 1e-9


@pytest.mark.parametrize("outliers,seed", [(0.0, 20), (0.25, 21), (0.5, 22), (0.5, 23)])
def test_native_matches_reference_noisy(outliers, seed):
    rng = np.random.default_rng(seed)
    rig = _rig(rng, 3, focals=[450.0, 520.0, 600.0] if seed % 2 else None)
    R, t = _motion(rng)
    p1, i1, p2, i2 = _scene(rng, rig, R, t, n=150, noise=1.0, outliers=outliers)
    a, b = _both(p1, i1, p2, i2, rig, ransac={"seed": seed, "threshold": 2.0})
    _same(a, b, 1e-7)
    assert bool(a.success)
    assert int(a.num_iterations) == int(b.num_iterations)


def test_native_matches_reference_two_rigs_and_loss():
    rng = np.random.default_rng(5)
    rig = _rig(rng, 3)
    R, t = _motion(rng)
    p1, i1, p2, i2 = _scene(rng, rig, R, t, n=90, noise=0.5, outliers=0.2)
    perm = np.array([2, 0, 1])
    rig2 = gv.Rig.from_pairs([(rig.cameras[k], gv.Pose(rig.cam_from_rig.rotor[k], rig.cam_from_rig.translation[k]))
                              for k in perm])
    a, b = _both(p1, i1, p2, np.argsort(perm)[i2], rig, rig2, ransac={"seed": 4, "threshold": 2.0},
                 loss="cauchy", loss_scale=1.5)
    _same(a, b, 1e-7)
    assert bool(a.success)
    a, b = _both(p1, i1, p2, i2, rig, ransac={"seed": 4, "threshold": 2.0}, refine=False)
    _same(a, b, 1e-7)


def test_native_matches_reference_pure_noise():
    rng = np.random.default_rng(3)
    rig = _rig(rng, 3)
    n = 150
    p1, p2 = rng.uniform([0, 0], [W, H], (n, 2)), rng.uniform([0, 0], [W, H], (n, 2))
    i1, i2 = rng.integers(0, 3, n), rng.integers(0, 3, n)
    a, b = _both(p1, i1, p2, i2, rig, ransac={"seed": 0, "max_iterations": 500})
    assert not bool(a.success) and int(a.status) == int(b.status)
    assert int(a.status) in (Status.TOO_FEW_INLIERS, Status.DEGENERATE)
    assert np.all(a.translation == 0) and np.all(a.covariance == 0) and float(a.cost) == np.inf


def test_native_matches_reference_unobservable_scale():
    rng = np.random.default_rng(4)
    rig = _rig(rng, 3, cocentred=True)  # central rig
    R, t = _motion(rng)
    p1, i1, p2, i2 = _scene(rng, rig, R, t, n=120, noise=0.5)
    a, b = _both(p1, i1, p2, i2, rig, ransac={"seed": 0})
    _same(a, b, 1e-12)
    assert int(a.status) == Status.DEGENERATE
    rng = np.random.default_rng(6)  # pure translation, same-camera matches: scale-free
    rig = _rig(rng, 3)
    p1, i1, p2, i2 = _scene(rng, rig, np.eye(3), np.array([0.3, 0.1, 0.5]), n=120, cross=False)
    a, b = _both(p1, i1, p2, i2, rig, ransac={"seed": 0})
    assert int(a.status) == int(b.status) == Status.DEGENERATE
    assert np.all(a.translation == 0) and np.all(a.covariance == 0)
    assert int(np.sum(a.inliers != b.inliers)) == 0
    rng = np.random.default_rng(8)  # one camera pair; fewer than six matches
    rig = _rig(rng, 2)
    R, t = _motion(rng)
    p1, i1, p2, i2 = _scene(rng, rig, R, t, n=60)
    sel = (i1 == 0) & (i2 == 1)
    a, b = _both(p1[sel], i1[sel], p2[sel], i2[sel], rig)
    _same(a, b, 1e-12)
    assert int(a.status) == Status.DEGENERATE
    a, b = _both(p1[:5], i1[:5], p2[:5], i2[:5], rig)
    _same(a, b, 1e-12)
    assert int(a.status) == Status.INSUFFICIENT_WEIGHT


@settings(max_examples=4, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), C=st.integers(2, 4), angle=st.sampled_from([1e-9, 1e-4, 0.1, 0.5]),
       cross=st.booleans())
def test_native_matches_reference_property(seed, C, angle, cross):
    """Exact data over rig sizes, near-identity to large rotations, with and without
    cross-camera matches: the same status; on success both the truth to 1e-8."""
    rng = np.random.default_rng(seed)
    rig = _rig(rng, C)
    R, t = _motion(rng, angle=angle)
    p1, i1, p2, i2 = _scene(rng, rig, R, t, n=40, cross=cross)
    a, b = _both(p1, i1, p2, i2, rig, ransac={"seed": seed % 1000})
    assert int(a.status) == int(b.status)
    if bool(a.success):
        for x in (a, b):
            assert np.abs(np.asarray(x.translation) - t).max() < 1e-8
            assert np.abs(np.asarray(x.rotor.as_matrix()) - R).max() < 1e-8


@pytest.mark.parametrize("extra", [{"score": "ransac"}, {"local_optimization": False},
                                   {"problem_offset": 7, "min_inliers": 50}])
def test_native_matches_reference_options(extra):
    rng = np.random.default_rng(31)
    rig = _rig(rng, 3)
    R, t = _motion(rng)
    p1, i1, p2, i2 = _scene(rng, rig, R, t, n=120, noise=1.0, outliers=0.3)
    a, b = _both(p1, i1, p2, i2, rig, ransac={"seed": 2, "threshold": 2.0, **extra})
    _same(a, b, 1e-7)
    assert bool(a.success) and int(a.num_iterations) == int(b.num_iterations)
