"""The native refine_relative_pose (one call: ``tv_relpose_refine``, relpose_finish.h
``load_points`` + ``refine`` on two_view_ransac.h's Sampson LM) against the array-API
reference path (native kernels off, numpy ``_lm_relpose``): the regimes (general, forward
motion, planar, noisy, outliers with a robust loss, a bad init far from the truth), the
input kinds (K, Camera, distortion, two cameras, normalised points, bearings), batch shapes
and broadcasting, torch, typed errors, and no numpy pass over the points."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as hst
from scipy.spatial.transform import Rotation as Rot

import gavision as gv
from gavision import _native
from gavision.camera import Camera
from gavision.errors import NonFiniteError, OptionError, ShapeError

from test_relpose_native import _forward_motion, _input_kind, _reference, _x
from test_two_view import K, make_pair, rot_err_deg, t_err_deg

nat = _native.get()
needs_native = pytest.mark.skipif(nat is None or not hasattr(nat, "tv_relpose_refine"),
                                  reason="native module not built")


def _perturbed(R, t, seed, angle, t_noise):
    """An init (rotor components (P, 4), t (P, 3)) off the truth by `angle` rad about a
    random axis and a t direction noise of `t_noise`."""
    rng = np.random.default_rng(seed)
    P = R.shape[0]
    axis = rng.normal(size=(P, 3))
    axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
    R0 = Rot.from_rotvec(axis * angle).as_matrix() @ R
    t0 = t + rng.normal(0, t_noise, t.shape)
    return np.asarray(gv.Rotor.from_matrix(R0).components), t0


# (P, N, seed, make_pair keywords, init rotation error rad, init t noise, loss, loss scale)
CASES = {
    "general": (5, 80, 1, dict(noise=0.5), 0.02, 0.05, "l2", 1.0),
    "forward": (4, 80, 8, dict(noise=0.5, angle=0.02), 0.02, 0.05, "l2", 1.0),
    "planar": (4, 80, 31, dict(noise=0.3, planar=True), 0.01, 0.03, "l2", 1.0),
    "noisy": (4, 100, 3, dict(noise=2.0), 0.02, 0.05, "l2", 1.0),
    "outliers_cauchy": (4, 120, 2, dict(noise=0.5, outliers=0.3), 0.01, 0.02, "cauchy", 1.0),
    "outliers_huber": (3, 120, 5, dict(noise=0.5, outliers=0.05), 0.01, 0.02, "huber", 2.0),
    "bad_init": (4, 80, 9, dict(noise=0.2), 0.35, 0.6, "l2", 1.0),
    "exact": (3, 60, 10, dict(), 0.05, 0.1, "l2", 1.0),
}


def _scene(case):
    P, N, seed, kw, ang, tn, loss, scale = CASES[case]
    u1, u2, R, t, X = make_pair(P, N, seed, **kw)
    if case == "forward":
        u1, u2, R, t = _forward_motion(u1, u2, R, t, X, seed)
    return u1, u2, R, t, _perturbed(R, t, seed + 100, ang, tn), loss, scale


def _sampson_cost(R, t, u1, u2):
    """sum_i r_i^2 of the Sampson errors (normalised units) of E = [t]x R, written out
    here (independent of gavision's)."""
    x1, x2 = _x(u1), _x(u2)
    tx = np.zeros(t.shape[:-1] + (3, 3))
    tx[..., 0, 1], tx[..., 0, 2], tx[..., 1, 2] = -t[..., 2], t[..., 1], -t[..., 0]
    tx = tx - np.swapaxes(tx, -1, -2)
    E = tx @ R
    Ex1 = np.einsum("pij,pnj->pni", E, x1)
    Etx2 = np.einsum("pji,pnj->pni", E, x2)
    c = np.sum(x2 * Ex1, -1)
    return np.sum(c * c / (Ex1[..., 0] ** 2 + Ex1[..., 1] ** 2 + Etx2[..., 0] ** 2 + Etx2[..., 1] ** 2), -1)


def _same_pose(a, b, tol):
    (ra, ta), (rb, tb) = a, b
    ca, cb = np.asarray(ra.components), np.asarray(rb.components)
    d = np.abs(np.sum(ca * cb, -1))
    assert np.all(np.abs(d - 1) < tol), np.abs(d - 1).max()
    s = np.sign(np.sum(ca * cb, -1))[..., None]
    np.testing.assert_allclose(ca, s * cb, atol=tol, rtol=0)
    np.testing.assert_allclose(np.asarray(ta), np.asarray(tb), atol=tol, rtol=0)


@needs_native
@pytest.mark.parametrize("case", list(CASES))
def test_public_call_matches_the_reference_path(case):
    u1, u2, R, t, init, loss, scale = _scene(case)
    call = lambda: gv.refine_relative_pose(u1, u2, K, init, loss=loss, loss_scale=scale)  # noqa: E731
    a, b = call(), _reference(call)
    assert isinstance(a[0], gv.Rotor) and np.asarray(a[1]).shape == t.shape
    _same_pose(a, b, 1e-8)
    np.testing.assert_allclose(np.linalg.norm(a[1], axis=-1), 1.0, atol=1e-12)
    # the refinement converges to the truth (an oracle apart from both paths)
    tol = {"exact": 1e-6, "noisy": 2.5, "bad_init": 0.3, "outliers_huber": 1.5}.get(case, 0.5)  # huber: outliers pull
    assert rot_err_deg(a[0], R).max() < tol
    if loss == "l2":  # a minimum of the Sampson cost: no worse than the truth or the init
        Ra = np.asarray(gv.Rotor(np.asarray(a[0].components)).as_matrix())
        R0 = np.asarray(gv.Rotor(init[0]).as_matrix())
        t0 = init[1] / np.linalg.norm(init[1], axis=-1, keepdims=True)
        ca, ct, c0 = (_sampson_cost(M, v, u1, u2) for M, v in ((Ra, a[1]), (R, t), (R0, t0)))
        assert np.all(ca <= ct * (1 + 1e-9) + 1e-20) and np.all(ca < c0)
    assert t_err_deg(a[1], t).max() < (1e-5 if case == "exact" else 20.0 if case == "forward" else 10.0)


@needs_native
@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=hst.integers(0, 10_000), n=hst.integers(5, 60), noise=hst.sampled_from([0.0, 0.5, 3.0]),
       baseline=hst.sampled_from([1.0, 0.05, 0.0]), planar=hst.booleans(), angle=hst.sampled_from([0.0, 0.05, 0.5]),
       loss=hst.sampled_from(["l2", "cauchy"]))
def test_matches_the_reference_property(seed, n, noise, baseline, planar, angle, loss):
    """Near-minimal N, exact data, tiny / zero baseline (t unobservable), planes, inits
    up to 29 deg off: the two paths take the same LM steps."""
    u1, u2, R, t, X = make_pair(2, n, seed, noise=noise, baseline=baseline, planar=planar)
    if baseline == 0.0:
        t = np.tile([1.0, 0.0, 0.0], (2, 1))
    init = _perturbed(R, t, seed, angle, 0.1 * angle)
    call = lambda: gv.refine_relative_pose(u1, u2, K, init, loss=loss)  # noqa: E731
    a, b = call(), _reference(call)
    if baseline >= 0.3 and n >= 20:
        _same_pose(a, b, 1e-8)
    elif baseline > 0:
        # few points (n = 5: isolated exact solutions, cost ~ 0) or a 5 cm baseline (t weakly
        # observed): the LM stops at a relative decrease < 1e-12 (or cost <= 1e-30), which
        # leaves the weakest direction defined to ~1e-6 relative; the two paths' last
        # accepted steps may differ within that
        _same_pose(a, b, 1e-5)
    else:  # any t fits a pure rotation: the cost is flat in t, only the rotor is defined
        d = np.abs(np.sum(np.asarray(a[0].components) * np.asarray(b[0].components), -1))
        assert np.all(np.abs(d - 1) < 1e-8)
        np.testing.assert_allclose(np.linalg.norm(a[1], axis=-1), 1.0, atol=1e-12)


@needs_native
def test_few_iterations_and_refine_from_the_estimate():
    """A truncated LM (3 iterations) follows the reference's steps; refining the estimate's
    own pose on its inliers keeps it (the estimate ends with the same LM)."""
    u1, u2, R, t, init, _, _ = _scene("bad_init")
    call = lambda: gv.refine_relative_pose(u1, u2, K, init, max_iterations=3)  # noqa: E731
    _same_pose(call(), _reference(call), 1e-8)
    u1, u2, R, t, X = make_pair(2, 80, 14, noise=0.5)
    est = gv.estimate_relative_pose(u1, u2, K)
    a = gv.refine_relative_pose(u1, u2, K, (est.rotor, est.translation))
    _same_pose(a, (est.rotor, est.translation), 1e-7)


@needs_native
@pytest.mark.parametrize("kind", ["K", "camera", "distorted", "normalised", "bearings", "two_cameras"])
def test_input_kinds_match_the_reference(kind):
    u1, u2, R, t, X = make_pair(3, 80, 11, noise=0.4)
    init = _perturbed(R, t, 5, 0.03, 0.05)
    u1, u2, cam1, cam2 = _input_kind(kind, u1, u2)
    if kind == "bearings":  # points behind camera 1 carry no weight
        u1[:, 5, 0] = 1e3  # a far outlier, ignored only because it is behind
        u1[:, 5] *= -1.0
    call = lambda: gv.refine_relative_pose(u1, u2, cam1, init, cam2)  # noqa: E731
    a, b = call(), _reference(call)
    _same_pose(a, b, 1e-8)
    assert rot_err_deg(a[0], R).max() < 0.5


@needs_native
def test_non_finite_and_structural_misuse_raise_the_same_typed_errors():
    u1, u2, R, t, X = make_pair(2, 40, 12, noise=0.3)
    init = _perturbed(R, t, 1, 0.02, 0.02)
    paths = (lambda f: f(), _reference)
    for name in ("points1", "points2"):
        a, b = u1.copy(), u2.copy()
        (a if name == "points1" else b)[1, 7, 0] = np.nan
        for run in paths:
            with pytest.raises(NonFiniteError, match=name):
                run(lambda: gv.refine_relative_pose(a, b, K, init))
    bad_t = init[1].copy()
    bad_t[0, 1] = np.inf
    cases = [((u1, u2, K, (init[0], bad_t)), NonFiniteError, "init"),
             ((u1, u2, K, (init[0][:, :3], init[1])), ShapeError, "init"),
             ((u1, u2, K, (np.stack([init[0]] * 3), init[1])), ShapeError, "init"),
             ((u1[:, :4], u2[:, :4], K, init), ShapeError, "N >= 5"),
             ((_x(u1), _x(u2), K, init), ShapeError, "points1"),
             ((_x(u1), _x(u2), None, init, K), OptionError, "camera2")]
    for args, err, match in cases:
        for run in paths:
            with pytest.raises(err, match=match):
                run(lambda: gv.refine_relative_pose(*args))
    with pytest.raises(Exception, match="loss"):
        gv.refine_relative_pose(u1, u2, K, init, loss="tukey")


@needs_native
def test_batch_shapes_broadcasting_and_torch():
    u1, u2, R, t, X = make_pair(6, 60, 13, noise=0.4)
    q0, t0 = _perturbed(R, t, 2, 0.03, 0.05)
    flat = gv.refine_relative_pose(u1, u2, K, (q0, t0))
    full = gv.refine_relative_pose(u1.reshape(2, 3, 60, 2), u2.reshape(2, 3, 60, 2), K,
                                   (q0.reshape(2, 3, 4), t0.reshape(2, 3, 3)))
    assert np.asarray(full[0].components).shape == (2, 3, 4) and np.asarray(full[1]).shape == (2, 3, 3)
    np.testing.assert_allclose(np.asarray(full[0].components).reshape(6, 4), flat[0].components, atol=1e-15)
    np.testing.assert_allclose(np.asarray(full[1]).reshape(6, 3), flat[1], atol=1e-15)
    # one points1 and one init for three problems: as if given three times
    shared = gv.refine_relative_pose(u1[0], np.stack([u2[0]] * 3), K, (q0[0], t0[0]))
    rep = gv.refine_relative_pose(np.stack([u1[0]] * 3), np.stack([u2[0]] * 3), K,
                                  (np.stack([q0[0]] * 3), np.stack([t0[0]] * 3)))
    _same_pose(shared, rep, 1e-15)
    _same_pose(shared, _reference(lambda: gv.refine_relative_pose(u1[0], np.stack([u2[0]] * 3), K,
                                                                    (q0[0], t0[0]))), 1e-8)
    # float32 points are read as float64 on both paths
    f32 = lambda: gv.refine_relative_pose(u1.astype(np.float32), u2.astype(np.float32), K, (q0, t0))  # noqa: E731
    _same_pose(f32(), _reference(f32), 1e-8)
    torch = pytest.importorskip("torch")
    tt = gv.refine_relative_pose(torch.as_tensor(u1), torch.as_tensor(u2), K, (torch.as_tensor(q0), t0))
    assert isinstance(tt[1], torch.Tensor) and tt[1].dtype == torch.float64
    np.testing.assert_allclose(tt[0].components.numpy(), flat[0].components, atol=0)
    np.testing.assert_allclose(tt[1].numpy(), flat[1], atol=0)


@needs_native
@pytest.mark.parametrize("kind", ["K", "distorted", "bearings"])
def test_native_public_call_makes_no_numpy_pass_over_the_points(kind):
    from test_native_pnp import _numpy_passes

    n = 300
    u1, u2, R, t, X = make_pair(1, n, 14, noise=0.5, outliers=0.2)
    q0, t0 = _perturbed(R, t, 3, 0.02, 0.05)
    init = (gv.Rotor(q0[0]), t0[0])
    u1, u2 = u1[0], u2[0]
    cam = K
    if kind == "bearings":
        u1, u2, cam = np.ascontiguousarray(_x(u1)), np.ascontiguousarray(_x(u2)), None
    elif kind == "distorted":
        cam = Camera(fx=500.0, fy=500.0, cx=320.0, cy=240.0, k1=-0.02)
    fn = lambda: gv.refine_relative_pose(u1, u2, cam, init, loss="cauchy")  # noqa: E731
    assert np.isfinite(fn()[1]).all()  # warm (imports, caches)
    seen = _numpy_passes(fn, n)
    assert seen == [], seen
    assert _reference(lambda: _numpy_passes(fn, n))  # the detector is not blind
