"""Parity of the native PnP kernels (cpp/include/gavision/{p3p,pnp_lm,pnp_estimate}.h) with
the reference path (gavision.solvers.p3p, gavision.absolute_pose) on hard regimes.

Tolerances. The native kernels evaluate the reference's formulas in the same order, but
sums (numpy's pairwise reductions and BLAS products against sequential loops) and the
6x6 solve (LAPACK LU against Cholesky) round differently, so agreement is to a few ulps
per operation, amplified by the conditioning:

* P3P: 1e-9 on the candidates (the cubic and quadratic roots are polished by Newton's
  method from closed forms whose rounding differs; near-degenerate triplets amplify it),
  identical validity masks away from the validity thresholds.
* estimate / refine: LM stops within its tolerances of the optimum (1e-8 rad on the step,
  1e-10 relative on the cost), so two evaluations that differ by rounding may stop one step
  apart; for N <= 6 every triplet gives an almost identical candidate and the argmin among
  near-ties can pick another one. Most problems agree to 1e-12; all agree to 1e-7.
"""

from __future__ import annotations

import numpy as np

from gavision.kernels.tuning import POSE_SCALE_BOUNDS
from gavision.validation import scale_factors
import pytest

from gavision import Status
from gavision import absolute_pose
from gavision.camera import Camera
from gavision.solvers.p3p import _p3p_kernel, p3p

from native_pnp_cases import (DISTORTED, PINHOLE, RATIONAL, estimate, native, reference, refine, scene,
                              single_scene)

# the reference path (GAVISION_NATIVE=off for the call), compared with the kernels
estimate_absolute_pose = reference(absolute_pose.estimate_absolute_pose)
refine_absolute_pose = reference(absolute_pose.refine_absolute_pose)


def _rotor_diff(a, b):
    """max |a - b| up to the sign of each rotor (..., 4)."""
    d1 = np.abs(a - b).max(-1)
    d2 = np.abs(a + b).max(-1)
    return np.minimum(d1, d2)


def _triplets(rng, B, kind):
    from scipy.spatial.transform import Rotation

    X = rng.uniform(-1, 1, (B, 3, 3)) + [0, 0, 5]
    if kind == "near_collinear":
        X[:, 2] = 0.5 * (X[:, 0] + X[:, 1]) + 1e-4 * rng.normal(size=(B, 3))
    elif kind == "near_equal_bearings":
        X[:, 2] = X[:, 1] + 1e-3 * rng.normal(size=(B, 3))
    elif kind == "offset":
        X = X + 1e6
    R = Rotation.random(B, random_state=rng.integers(1 << 31)).as_matrix()
    t = rng.normal(size=(B, 3))
    if kind == "offset":
        t = t - np.einsum("bij,j->bi", R, np.full(3, 1e6))
    xc = np.einsum("bij,bkj->bki", R, X) + t[:, None]
    xc[..., 2] = np.abs(xc[..., 2]) + 0.5
    y = xc / np.linalg.norm(xc, axis=-1, keepdims=True)
    return y, X, R


def _truth_error(rot, valid, R):
    """Per problem, the smallest rotation-matrix error of the valid candidates (inf if none)."""
    from gavision.kernels.rotor import rotor_to_matrix

    M = rotor_to_matrix(rot)  # (B, 4, 3, 3)
    e = np.abs(M - R[:, None]).max(axis=(-1, -2))
    return np.where(valid, e, np.inf).min(-1)


@pytest.mark.parametrize("kind", ["random", "near_collinear", "near_equal_bearings", "offset"])
@pytest.mark.parametrize("relaxed,mirror", [(False, False), (True, False), (True, True)])
def test_p3p_matches_reference(kind, relaxed, mirror):
    rng = np.random.default_rng(["random", "near_collinear", "near_equal_bearings", "offset"].index(kind))
    y, X, R = _triplets(rng, 3000, kind)
    ref = _p3p_kernel(y, X, relaxed=relaxed, mirror=mirror)
    out = native().p3p(y, X, relaxed, mirror, False)
    mism = ref[2] != out[2]
    # validity is decided by thresholds (distance residual 1e-6, discriminant >= 0): only
    # candidates on the edge may flip
    assert mism.mean() <= (0.0 if kind in ("random", "offset") else 0.002)
    both = ref[2] & out[2]
    er = np.abs(ref[0] - out[0]).max(-1)[both]
    et = (np.abs(ref[1] - out[1]).max(-1) / (1.0 + np.abs(ref[1]).max(-1)))[both]
    if kind in ("random", "offset"):
        assert np.quantile(er, 0.999) < 1e-10 and np.quantile(et, 0.999) < 1e-10
        assert er.max() < 1e-8 and et.max() < 1e-8
    else:
        # ill-conditioned triplets (world points 1e-4 off a line, bearings 1e-3 apart):
        # the reciprocal frame divides by |X01 x X02|^2 and the depths come from nearly
        # tangent conics, so rounding differences (FMA contraction in the AVX2 build
        # included) grow by 1e8 or more. Parity is then judged against the ground truth:
        # the native candidates are as accurate as the reference's.
        assert np.median(er) < 1e-6 and np.median(et) < 1e-6
        if not relaxed:
            e_ref = _truth_error(ref[0], ref[2], R)
            e_nat = _truth_error(out[0], out[2], R)
            ok = np.isfinite(e_ref) & np.isfinite(e_nat)
            assert np.median(e_nat[ok]) <= 2.0 * np.median(e_ref[ok]) + 1e-12
            assert np.quantile(e_nat[ok], 0.9) <= 2.0 * np.quantile(e_ref[ok], 0.9) + 1e-12
    # invalid slots are the identity with zero translation in both
    inv = ~out[2]
    np.testing.assert_array_equal(out[0][inv], np.broadcast_to([1.0, 0, 0, 0], out[0][inv].shape))
    np.testing.assert_array_equal(out[1][inv], 0.0)
    if mirror:
        em = np.abs(ref[3] - out[3]).max(-1)[both]
        assert np.median(em) < (1e-12 if kind in ("random", "offset") else 1e-6)


def test_p3p_random_is_tight():
    """On well-conditioned triplets the candidates agree to 1e-12."""
    rng = np.random.default_rng(1)
    y, X, _ = _triplets(rng, 2000, "random")
    ref = p3p(y, X)
    out = native().p3p(y, X, False, False, False)
    both = ref[2] & out[2]
    err = np.abs(ref[0] - out[0]).max(-1)[both]
    assert np.median(err) < 1e-14 and np.quantile(err, 0.99) < 1e-12  # FMA build included


def test_p3p_nan_gives_invalid_not_crash():
    y = np.full((2, 3, 3), np.nan)
    X = np.ones((2, 3, 3))
    rot, tr, valid, _, _ = native().p3p(y, X, False, False, False)
    assert not valid.any() and np.isfinite(rot).all() and np.isfinite(tr).all()


def _similar_iterations(ref_its, its):
    """Iteration counts of the two paths: the kernel sums in a different order than the
    reference, so a stopping test that sits at its threshold may fire one step apart; the
    poses are compared to tolerance by _compare_estimates."""
    d = np.abs(np.asarray(ref_its).astype(np.int64) - np.asarray(its).astype(np.int64))
    assert d.max() <= 1 and np.mean(d == 0) >= 0.9, (d.max(), np.mean(d == 0))


def _compare_estimates(ref, out, *, tight_fraction=0.9, tight=1e-12, rmse_atol=1e-12, rmse_rtol=1e-9):
    rot, t, rmse, status, its, weights, inl, ninl = out
    np.testing.assert_array_equal(np.asarray(ref.status), status)
    d = _rotor_diff(np.asarray(ref.rotor.components), rot)
    dt = np.abs(np.asarray(ref.translation) - t).max(-1) / (1.0 + np.abs(t).max(-1))
    # 1e-6: at world offsets of 1e6 R X + t cancels six digits (see the offset test)
    assert np.all(d < 1e-6) and np.all(dt < 1e-6), (d.max(), dt.max())
    assert np.mean(d < tight) >= tight_fraction, np.quantile(d, [0.5, 0.9])
    close = d < tight
    np.testing.assert_allclose(np.asarray(ref.reprojection_rmse)[close], rmse[close], rtol=rmse_rtol, atol=rmse_atol)
    np.testing.assert_array_equal(np.asarray(ref.inliers), inl)
    np.testing.assert_array_equal(np.asarray(ref.num_inliers), ninl)
    np.testing.assert_allclose(np.asarray(ref.weights), weights, rtol=1e-7, atol=1e-12)


@pytest.mark.parametrize("cam", [PINHOLE, DISTORTED, RATIONAL], ids=["pinhole", "distorted", "rational"])
@pytest.mark.parametrize("planar", [False, True])
@pytest.mark.parametrize("n", [4, 6, 7, 20, 100])
def test_estimate_matches_reference(cam, planar, n):
    rng = np.random.default_rng(n + 10 * planar)
    u, X, _, _ = scene(rng, 40, n, cam, planar=planar)
    ref = estimate_absolute_pose(u, X, cam)
    _compare_estimates(ref, estimate(u, X, cam), tight_fraction=0.75 if n <= 6 else 0.9)


@pytest.mark.parametrize("cam", [PINHOLE, DISTORTED], ids=["pinhole", "distorted"])
def test_estimate_no_refine_and_robust_loss(cam):
    rng = np.random.default_rng(7)
    u, X, _, _ = scene(rng, 30, 25, cam)
    u[:, :3] += 40.0  # a few gross errors for the robust loss
    # no LM: the relaxed P3P pose itself (1e-10: root polishing, and undistortion for the
    # distorted camera, round differently; see the module docstring)
    ref = estimate_absolute_pose(u, X, cam, method="p3p", refine=False)
    _compare_estimates(ref, estimate(u, X, cam, refine=False), tight=1e-10)
    for loss in ("huber", "cauchy"):
        ref = estimate_absolute_pose(u, X, cam, loss=loss, loss_scale=2.0)
        _compare_estimates(ref, estimate(u, X, cam, loss=loss, loss_scale=2.0))


def test_estimate_three_points_statuses():
    rng = np.random.default_rng(3)
    u, X, _, _ = scene(rng, 200, 3, PINHOLE, noise=0.0)
    u2, X2, _, _ = scene(rng, 100, 3, PINHOLE, noise=2.0)
    u, X = np.concatenate([u, u2]), np.concatenate([X, X2])
    ref = estimate_absolute_pose(u, X, PINHOLE)
    out = estimate(u, X, PINHOLE)
    np.testing.assert_array_equal(np.asarray(ref.status), out[3])
    assert len(set(out[3].tolist())) >= 2  # OK and DEGENERATE both occur
    d = _rotor_diff(ref.rotor.components, out[0])
    assert np.all(d < 1e-9)


def test_estimate_masks_zero_weights_offsets_and_degenerate():
    rng = np.random.default_rng(11)
    u, X, _, _ = scene(rng, 30, 30, PINHOLE, offset=1e6)
    w = rng.uniform(0.2, 2.0, (30, 30))
    w[:, ::3] = 0.0
    w[0, :] = 0.0
    w[1, 3:] = 0.0  # three active points: INSUFFICIENT_WEIGHT
    X[2] = X[2, :1] + np.linspace(0, 1, 30)[:, None] * [1.0, 2.0, 3.0]  # collinear
    ref = estimate_absolute_pose(u, X, PINHOLE, weights=w)
    # both rescale the world by a power of two first (validation.scale_factors, and the
    # kernel's input pass: pixels are invariant to X -> X / k, t -> t / k)
    assert scale_factors(X, bounds=POSE_SCALE_BOUNDS) is not None
    out = estimate(u, X, PINHOLE, weights=w)
    assert out[3][1] == Status.INSUFFICIENT_WEIGHT and out[3][2] == Status.DEGENERATE
    # world coordinates of 1e6: R X + t cancels six digits, so pixels (and the rmse) agree
    # to ~1e-16 * 1e6 * fx / z ~ 1e-7 px
    # (the entry point's weight normalisation changes LM's stopping point by ~1e-9 here);
    # a pose 1e-8 apart moves a failed problem's ~100 px rmse by ~1e-8 relative
    _compare_estimates(ref, out, tight_fraction=0.8, tight=1e-8, rmse_atol=1e-6, rmse_rtol=1e-7)


def test_estimate_behind_camera():
    rng = np.random.default_rng(5)
    u, X, R, t = scene(rng, 20, 30, PINHOLE)
    # the mirrored scene -X through the camera centre projects to the same pixels
    Xm = -X - 2 * np.einsum("bji,bj->bi", R, t)[:, None]
    ref = estimate_absolute_pose(u, Xm, PINHOLE)
    out = estimate(u, Xm, PINHOLE)
    np.testing.assert_array_equal(np.asarray(ref.status), out[3])
    assert np.all(out[3] == Status.BEHIND_CAMERA)


def test_estimate_float32():
    rng = np.random.default_rng(9)
    u, X, _, _ = scene(rng, 30, 50, PINHOLE)
    u32, X32 = u.astype(np.float32), X.astype(np.float32)
    ref = estimate_absolute_pose(u32, X32, PINHOLE)
    out = estimate(u32, X32, PINHOLE)
    np.testing.assert_array_equal(np.asarray(ref.status), out[3])
    # the reference computes in float32, the kernel accumulates float32 input in double
    assert np.all(_rotor_diff(ref.rotor.components.astype(np.float64), out[0]) < 2e-4)
    ref64 = estimate_absolute_pose(u32.astype(np.float64), X32.astype(np.float64), PINHOLE)
    assert np.all(_rotor_diff(ref64.rotor.components, out[0]) < 1e-5)


def test_non_finite_inside_kernel_is_status_not_crash():
    rng = np.random.default_rng(2)
    u, X, _, _ = scene(rng, 4, 20, PINHOLE)
    X[0, 3] = np.nan
    u[1, 2] = np.inf
    X[2] = 1e300  # overflows inside the kernel
    out, flags = estimate(u, X, PINHOLE, with_flags=True)
    assert flags == 3  # points2d and points3d both flagged by the input pass
    rot, t, rmse, status = out[0], out[1], out[2], out[3]
    assert np.isfinite(rot).all() and np.isfinite(t).all()
    assert status[3] == Status.OK
    assert np.all(status[:3] != Status.OK)
    assert status[0] == Status.NON_FINITE and status[1] == Status.NON_FINITE
    ref_out, rflags = refine(u, X, PINHOLE, rot, t, with_flags=True)
    assert rflags == 3
    assert np.isfinite(ref_out[0]).all() and np.isfinite(ref_out[1]).all()
    assert np.all(ref_out[3][:2] == Status.NON_FINITE)
    # one bad problem fails the public call with the reference path's error
    from gavision.errors import NonFiniteError

    for fn in (absolute_pose.estimate_absolute_pose, estimate_absolute_pose):
        with pytest.raises(NonFiniteError, match="^points3d"):
            fn(u[[0, 3]], X[[0, 3]], PINHOLE)
        with pytest.raises(NonFiniteError, match="^points2d"):
            fn(u[[1, 3]], X[[1, 3]], PINHOLE)


@pytest.mark.parametrize("cam", [PINHOLE, DISTORTED, RATIONAL], ids=["pinhole", "distorted", "rational"])
@pytest.mark.parametrize("loss", ["l2", "huber", "cauchy"])
def test_refine_matches_reference(cam, loss):
    rng = np.random.default_rng(4)
    u, X, R, t = scene(rng, 40, 60, cam, noise=1.0)
    u[:, :5] += rng.normal(size=(40, 5, 2)) * 30
    from scipy.spatial.transform import Rotation

    rv = Rotation.from_matrix(R).as_rotvec() + rng.normal(size=(40, 3)) * 0.02
    q = Rotation.from_rotvec(rv).as_quat(scalar_first=True)
    init_r = np.concatenate([q[:, :1], -q[:, 1:]], -1)
    init_t = t + rng.normal(size=(40, 3)) * 0.05
    w = rng.uniform(0.0, 1.0, (40, 60))
    for weights in (None, w):
        ref = refine_absolute_pose(u, X, cam, (init_r, init_t), weights=weights, loss=loss, loss_scale=1.5)
        out = refine(u, X, cam, init_r, init_t, weights=weights, loss=loss, loss_scale=1.5)
        _compare_estimates(ref, out, tight_fraction=0.95)
        _similar_iterations(ref.num_iterations, out[4])


def test_refine_iteration_cap_and_tolerance():
    rng = np.random.default_rng(6)
    u, X, R, t = scene(rng, 20, 40, PINHOLE)
    est = estimate_absolute_pose(u, X, PINHOLE, method="p3p", refine=False)
    for its in (1, 2, 3):
        ref = refine_absolute_pose(u, X, PINHOLE, est, loss="l2", max_iterations=its)
        out = refine(u, X, PINHOLE, est.rotor.components, est.translation, loss="l2", max_iterations=its)
        _compare_estimates(ref, out, tight_fraction=1.0)
        # the cap binds on both paths (no problem converges within 3 steps from P3P here)
        assert np.all(out[4] <= its) and np.all(np.asarray(ref.num_iterations) <= its)
        _similar_iterations(ref.num_iterations, out[4])
    ref = refine_absolute_pose(u, X, PINHOLE, est, tolerance=1e-3)
    out = refine(u, X, PINHOLE, est.rotor.components, est.translation, tolerance=1e-3)
    _compare_estimates(ref, out, tight_fraction=1.0)


def test_residuals_match_camera_project():
    rng = np.random.default_rng(8)
    for cam in (PINHOLE, DISTORTED, RATIONAL):
        u, X, R, t = scene(rng, 5, 50, cam)
        from scipy.spatial.transform import Rotation

        q = Rotation.from_matrix(R).as_quat(scalar_first=True)
        rot = np.concatenate([q[:, :1], -q[:, 1:]], -1)
        r, z = native().pnp_reprojection_residuals(u, X, rot, t, __import__("native_pnp_cases").camera_params(cam))
        xc = np.einsum("bij,bkj->bki", R, X) + t[:, None]
        np.testing.assert_allclose(r, cam.project(xc) - u, atol=1e-9)
        np.testing.assert_allclose(z, xc[..., 2], atol=1e-12)


@pytest.mark.parametrize("threads", [2, 3])
def test_threads_give_identical_results(threads):
    rng = np.random.default_rng(12)
    u, X, _, _ = scene(rng, 200, 30, DISTORTED)
    a = estimate(u, X, DISTORTED, threads=1)
    b = estimate(u, X, DISTORTED, threads=threads)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)


def test_malformed_calls_raise():
    mod = native()
    from native_pnp_cases import camera_params

    cp = camera_params(PINHOLE)
    u = np.zeros((2, 5, 2))
    X = np.zeros((2, 5, 3))
    rest = (1e-6, 1e6, 8.0, 8)
    with pytest.raises((ValueError, TypeError)):
        mod.pnp_estimate(u, X[:1], None, cp, True, 0, 1.0, 10, *rest)
    with pytest.raises((ValueError, TypeError)):
        mod.pnp_estimate(u, X, None, cp[:5], True, 0, 1.0, 10, *rest)
    with pytest.raises((ValueError, TypeError)):
        mod.pnp_estimate(u, X, None, cp, True, 7, 1.0, 10, *rest)
    with pytest.raises((ValueError, TypeError)):
        mod.p3p(np.zeros((2, 3, 2)), np.zeros((2, 3, 3)), False, False, False)
    with pytest.raises((ValueError, TypeError)):
        mod.pnp_refine(u, X, None, np.zeros((2, 3)), np.zeros((2, 3)), cp, 0, 1.0, 10, 1e-8, 1e-6, 1e6)


# ------------------------------------------------------------------ public entry points
def _public_vs_reference(fn, *args, **kwargs):
    nat = fn(*args, **kwargs)
    ref = reference(fn)(*args, **kwargs)
    return nat, ref


@pytest.mark.parametrize("cam", [PINHOLE, DISTORTED], ids=["pinhole", "distorted"])
def test_public_entry_points_take_the_native_path(cam):
    rng = np.random.default_rng(13)
    u, X, _, _ = scene(rng, 6, 40, cam)
    nat, ref = _public_vs_reference(absolute_pose.estimate_absolute_pose, u, X, cam)
    # bit-identical to the kernel called directly: the public call is that one kernel call
    direct = estimate(u, X, cam, weights=np.ones(u.shape[:-1]))
    np.testing.assert_array_equal(nat.rotor.components, direct[0])
    np.testing.assert_array_equal(nat.translation, direct[1])
    _compare_estimates(ref, (nat.rotor.components, nat.translation, nat.reprojection_rmse, nat.status,
                             nat.num_iterations, nat.weights, nat.inliers, nat.num_inliers))
    init = (ref.rotor.components, ref.translation)
    nr, rr = _public_vs_reference(absolute_pose.refine_absolute_pose, u, X, cam, init, loss="huber")
    direct = refine(u, X, cam, ref.rotor.components, ref.translation, weights=np.ones(u.shape[:-1]),
                    loss="huber")
    np.testing.assert_array_equal(nr.rotor.components, direct[0])
    _compare_estimates(rr, (nr.rotor.components, nr.translation, nr.reprojection_rmse, nr.status,
                            nr.num_iterations, nr.weights, nr.inliers, nr.num_inliers))


def test_public_results_keep_library_dtype_and_shapes():
    torch = pytest.importorskip("torch")
    rng = np.random.default_rng(14)
    u, X, _, _ = scene(rng, 6, 30, PINHOLE)
    u, X = u.reshape(2, 3, 30, 2), X.reshape(2, 3, 30, 3)
    for conv in (lambda a: a, lambda a: a.astype(np.float32), torch.from_numpy,
                 lambda a: torch.from_numpy(a.astype(np.float32))):
        uu, XX = conv(u), conv(X)
        nat, ref = _public_vs_reference(absolute_pose.estimate_absolute_pose, uu, XX, PINHOLE)
        for f in ("translation", "reprojection_rmse", "status", "num_iterations", "weights",
                  "inliers", "num_inliers", "success"):
            a, b = getattr(nat, f), getattr(ref, f)
            assert type(a) is type(b) and a.dtype == b.dtype and tuple(a.shape) == tuple(b.shape), f
        assert nat.rotor.components.dtype == ref.rotor.components.dtype
        np.testing.assert_array_equal(np.asarray(nat.status), np.asarray(ref.status))
        d = _rotor_diff(np.asarray(nat.rotor.components, dtype=np.float64),
                        np.asarray(ref.rotor.components, dtype=np.float64))
        assert d.max() < (2e-4 if nat.translation.dtype in (np.float32, torch.float32) else 1e-7)
        init = (nat.rotor.components, nat.translation)
        nr, rr = _public_vs_reference(absolute_pose.refine_absolute_pose, uu, XX, PINHOLE, init)
        assert type(nr.translation) is type(rr.translation) and nr.translation.dtype == rr.translation.dtype
        np.testing.assert_array_equal(np.asarray(nr.status), np.asarray(rr.status))


def test_torch_with_grad_stays_on_reference():
    torch = pytest.importorskip("torch")
    from gavision.kernels.dispatch import native_for

    x = torch.zeros(3, 3, dtype=torch.float64, requires_grad=True)
    assert native_for(x) is None


def test_thin_prism_and_tilted_cameras_take_the_native_path():
    from native_pnp_cases import camera_params_full

    for cam in (Camera(fx=800.0, fy=800.0, cx=320.0, cy=240.0, k1=-0.1, s1=1e-3, s3=-1e-3),
                Camera(fx=800.0, fy=800.0, cx=320.0, cy=240.0, tau_x=0.03, tau_y=0.01)):
        rng = np.random.default_rng(15)
        u, X, _, _ = scene(rng, 3, 30, cam)
        nat, ref = _public_vs_reference(absolute_pose.estimate_absolute_pose, u, X, cam)
        out, _ = native().pnp_estimate(u, X, np.ones(u.shape[:-1]), camera_params_full(cam), True, 0, 1.0,
                                       100, *POSE_SCALE_BOUNDS, absolute_pose._RETRY_PX,
                                       absolute_pose._RETRY_POINTS, None, 1)
        np.testing.assert_array_equal(nat.rotor.components, out[0])  # the one kernel call
        _compare_estimates(ref, (nat.rotor.components, nat.translation, nat.reprojection_rmse, nat.status,
                                 nat.num_iterations, nat.weights, nat.inliers, nat.num_inliers))


# ------------------------------------------------------- no numpy pass in a native call
def _numpy_passes(fn, n):
    """Calls that could pass over the points made during ``fn()``: any Python function of
    numpy or array_api_compat (np.sum, np.any, np.linalg.*, the xp.* wrappers), any
    ndarray method called on an array of >= n elements (x.max(), x.any(), x.astype(), ...),
    gavision's own point-wise checks (validation.scale_factors / distinct_points /
    check_weights, _backend.check_finite, Camera.unproject / project), and numpy ufuncs
    called on such arrays (np.isfinite, np.abs, ... wrapped for the call)."""
    import sys

    import numpy as _np

    seen = []
    np_dir = _np.__file__.rsplit("/", 1)[0]
    import array_api_compat

    aac_dir = array_api_compat.__file__.rsplit("/", 1)[0]
    # O(1): type tests and views
    o1 = {"is_torch_array", "is_numpy_array", "is_array_api_obj", "is_cupy_array",
          "is_jax_array", "is_dask_array", "is_ndonnx_array", "is_pydata_sparse_array",
          "_is_jax_zero_gradient_array", "array_namespace", "device", "ndim", "_ndim_dispatcher", "shape", "_shape_dispatcher",
          "broadcast_to", "_broadcast_to", "_broadcast_to_dispatcher", "_maybe_view_as_subclass"}  # views
    views = {"reshape", "view", "transpose", "setflags", "__array__"}
    watched = {("validation.py", "scale_factors"), ("validation.py", "distinct_points"),
               ("validation.py", "check_weights"), ("_backend.py", "check_finite"),
               ("camera.py", "unproject"), ("camera.py", "project"), ("camera.py", "_project")}

    def big(frame):  # an argument of >= n elements (a pass over the init pose is O(B))
        return any(isinstance(v, _np.ndarray) and v.size >= n for v in frame.f_locals.values())

    def prof(frame, event, arg):
        if event == "call":
            f = frame.f_code.co_filename
            name = frame.f_code.co_name
            if (f.startswith(np_dir) or f.startswith(aac_dir)) and name not in o1 and big(frame):
                seen.append(f"{f.rsplit('/', 1)[-1]}:{name}")
            elif (f.rsplit("/", 1)[-1], name) in watched and big(frame):
                seen.append(name)
        elif event == "c_call":
            owner = getattr(arg, "__self__", None)
            if isinstance(owner, _np.ndarray) and owner.size >= n and arg.__name__ not in views:
                seen.append(f"ndarray.{arg.__name__}")

    # (not the ufuncs numpy's own reductions look up by name: add, multiply, maximum, ...)
    names = ["isfinite", "isnan", "abs", "absolute", "sqrt", "square", "subtract", "divide",
             "less", "greater", "less_equal", "greater_equal", "equal", "not_equal"]
    saved = {k: getattr(_np, k) for k in names}

    def wrap(name, f):
        def call(*args, **kwargs):
            if any(isinstance(a, _np.ndarray) and a.size >= n for a in args):
                seen.append(f"np.{name}")
            return f(*args, **kwargs)
        return call

    for k, f in saved.items():
        setattr(_np, k, wrap(k, f))
    sys.setprofile(prof)
    try:
        fn()
    finally:
        sys.setprofile(None)
        for k, f in saved.items():
            setattr(_np, k, f)
    return seen


@pytest.mark.parametrize("cam", [PINHOLE, DISTORTED, "K"], ids=["camera", "distorted", "K"])
def test_native_public_call_makes_no_numpy_pass_over_the_points(cam):
    n = 200
    u, X, _, _, cam_in = single_scene(21, cam, n)
    est = absolute_pose.estimate_absolute_pose(u, X, cam_in)  # warm (imports, caches)
    assert bool(est.success)
    init = (est.rotor.components, est.translation)
    calls = {
        "estimate": lambda: absolute_pose.estimate_absolute_pose(u, X, cam_in),
        "estimate_no_refine": lambda: absolute_pose.estimate_absolute_pose(u, X, cam_in, method="p3p",
                                                                    refine=False),
        "refine": lambda: absolute_pose.refine_absolute_pose(u, X, cam_in, init),
    }
    for name, fn in calls.items():
        seen = _numpy_passes(fn, n)
        assert seen == [], (name, seen)
    # the detector is not blind: the reference path makes such passes
    assert _numpy_passes(lambda: estimate_absolute_pose(u, X, cam_in), n)


def test_camera_parameter_block_is_parsed_once(monkeypatch):
    from gavision import camera as camera_mod
    from gavision.errors import NonFiniteError, OptionError, ShapeError

    cam = camera_mod.Camera(fx=800.0, fy=800.0, cx=320.0, cy=240.0, p1=1e-3)
    p = camera_mod.param_block(cam)
    assert p is camera_mod.param_block(cam) and not p.flags.writeable
    assert "max_radius" not in cam.__dict__  # no radial terms: no root finding
    dcam = camera_mod.Camera(fx=800.0, fy=800.0, cx=320.0, cy=240.0, k1=-0.3, k2=0.1)
    assert camera_mod.param_block(dcam)[12] == dcam.max_radius
    full = camera_mod.Camera(fx=1.0, fy=1.0, cx=0.0, cy=0.0, s1=0.1, tau_x=0.01)
    pf = camera_mod.param_block(full)
    assert pf.shape == (26,) and pf[13] == 0.1
    np.testing.assert_array_equal(pf[17:].reshape(3, 3), full.tilt_matrix)
    # a 3x3 K maps to a block without building a Camera (on the native path)
    rng = np.random.default_rng(5)
    u, X, _, _ = scene(rng, 1, 30, PINHOLE)
    ref = absolute_pose.estimate_absolute_pose(u[0], X[0], PINHOLE)

    def no_camera(self):
        raise AssertionError("a Camera was built")

    monkeypatch.setattr(camera_mod.Camera, "__post_init__", no_camera)
    est = absolute_pose.estimate_absolute_pose(u[0], X[0], PINHOLE.K)
    np.testing.assert_array_equal(est.rotor.components, ref.rotor.components)
    monkeypatch.undo()
    # the same errors as Camera.from_matrix
    for bad, err in ((np.eye(2), ShapeError), (np.full((3, 3), np.nan), NonFiniteError),
                     (np.array([[1.0, 0.5, 0], [0, 1, 0], [0, 0, 1]]), OptionError),
                     (np.diag([0.0, 1.0, 1.0]), OptionError)):
        with pytest.raises(err):
            camera_mod.param_block(bad)
        with pytest.raises(err):
            camera_mod.as_camera(bad)


# ------------------------------------------------------------------ 14-coefficient model
FULL = Camera(fx=700.0, fy=710.0, cx=310.0, cy=245.0, k1=0.3, k2=-2.5, p1=1e-3, p2=-2e-3, k3=4.0,
              k4=0.25, k5=-2.0, k6=3.5, s1=2e-3, s2=-1e-3, s3=-1.5e-3, s4=5e-4, tau_x=0.02, tau_y=-0.015)


def test_full_model_projection_matches_opencv_and_reference():
    """camera_model.h's rational + thin-prism + tilt projection (pnp_reprojection_residuals
    with u = 0) against cv2.projectPoints and Camera.project, and its Jacobian (through the
    LM's normal equations: refine parity below) against finite differences of Camera.project."""
    cv2 = pytest.importorskip("cv2")
    from native_pnp_cases import camera_params_full

    rng = np.random.default_rng(21)
    xc = np.concatenate([rng.uniform(-0.6, 0.6, (1, 200, 2)), np.ones((1, 200, 1))], -1) * rng.uniform(2, 6, (1, 200, 1))
    ident = np.array([[1.0, 0.0, 0.0, 0.0]])
    r, z = native().pnp_reprojection_residuals(np.zeros((1, 200, 2)), xc, ident, np.zeros((1, 3)),
                                              camera_params_full(FULL))
    ocv, _ = cv2.projectPoints(xc[0], np.zeros(3), np.zeros(3), FULL.K, FULL.dist)
    np.testing.assert_allclose(r[0], ocv[:, 0], atol=1e-8)
    np.testing.assert_allclose(r[0], FULL.project(xc[0]), atol=1e-9)


@pytest.mark.parametrize("loss", ["l2", "cauchy"])
def test_full_model_estimate_and_refine_match_reference(loss):
    rng = np.random.default_rng(22)
    u, X, _, _ = scene(rng, 20, 40, FULL, noise=0.5)
    nat = absolute_pose.estimate_absolute_pose(u, X, FULL, loss=loss)
    ref = estimate_absolute_pose(u, X, FULL, loss=loss)
    _compare_estimates(ref, (nat.rotor.components, nat.translation, nat.reprojection_rmse, nat.status,
                             nat.num_iterations, nat.weights, nat.inliers, nat.num_inliers))
    init = (ref.rotor.components * 0.999 + 0.001, ref.translation + 0.01)
    nr = absolute_pose.refine_absolute_pose(u, X, FULL, init, loss=loss)
    rr = refine_absolute_pose(u, X, FULL, init, loss=loss)
    _compare_estimates(rr, (nr.rotor.components, nr.translation, nr.reprojection_rmse, nr.status,
                            nr.num_iterations, nr.weights, nr.inliers, nr.num_inliers))
    assert nat.success.all()
