"""Shared scenes and native-call adapters of the native PnP / RANSAC parity tests.

The adapters call the compiled kernels directly with the arguments the public entry points
pass (camera parameters, loss codes, options), so the parity tests compare the kernels
with the reference path on exactly the same inputs.
"""

from __future__ import annotations

import numpy as np

from gavision import _native
from gavision.camera import Camera

LOSS_CODES = {"l2": 0, "huber": 1, "cauchy": 2}

PINHOLE = Camera(fx=800.0, fy=810.0, cx=320.0, cy=240.0)
DISTORTED = Camera(fx=800.0, fy=810.0, cx=320.0, cy=240.0, k1=-0.2, k2=0.05, p1=1e-3, p2=-1e-3)
RATIONAL = Camera(fx=700.0, fy=700.0, cx=300.0, cy=250.0, k1=0.1, k2=-0.02, k3=0.001, k4=0.05,
                  k5=0.01, k6=0.001, p1=2e-4, p2=-3e-4)


def reference(fn):
    """``fn`` run on the reference (array-API) path: the native module disabled for the call."""
    from gavision.kernels.dispatch import native_enabled, set_native_enabled

    def call(*args, **kwargs):
        before = native_enabled()
        set_native_enabled(False)
        try:
            return fn(*args, **kwargs)
        finally:
            set_native_enabled(before)

    call.__name__ = getattr(fn, "__name__", "reference")
    return call


def native():
    mod = _native.get()
    assert mod is not None, "the C++ extension was not built (bash scripts/build_native.sh)"
    return mod


def camera_params(cam: Camera) -> np.ndarray:
    return np.array([cam.fx, cam.fy, cam.cx, cam.cy, cam.k1, cam.k2, cam.p1, cam.p2, cam.k3,
                     cam.k4, cam.k5, cam.k6, cam.max_radius], dtype=np.float64)


def camera_params_full(cam: Camera) -> np.ndarray:
    """The 26-number block of a thin-prism / tilted camera (Camera._param_block's layout)."""
    return np.concatenate([camera_params(cam), [cam.s1, cam.s2, cam.s3, cam.s4],
                           cam.tilt_matrix.reshape(-1)])


def camera_case(cam):
    """(the Camera, the camera argument of the public call) of a parametrised camera case:
    a Camera is passed as itself, the string "K" is PINHOLE passed as its 3x3 matrix."""
    c = PINHOLE if isinstance(cam, str) else cam
    return c, (c.K if isinstance(cam, str) else c)


def single_scene(seed, cam, n=200):
    """(pixels (N, 2), world points (N, 3), R (3, 3), t (3,), camera argument): one
    :func:`scene` problem from ``default_rng(seed)`` for the camera case ``cam``
    (:func:`camera_case`)."""
    c, cam_in = camera_case(cam)
    u, X, R, t = scene(np.random.default_rng(seed), 1, n, c)
    return u[0], X[0], R[0], t[0], cam_in


def scene(rng, batch, n, cam, *, noise=0.5, planar=False, offset=0.0, depth=5.0):
    """(pixels (B, N, 2), world points (B, N, 3), R (B, 3, 3), t (B, 3)): points in front
    of the camera (z in depth +- 1), a random pose, Gaussian pixel noise."""
    from scipy.spatial.transform import Rotation

    R = Rotation.random(batch, random_state=rng.integers(1 << 31)).as_matrix()
    t = rng.normal(size=(batch, 3))
    if planar:
        P = np.concatenate([rng.uniform(-1, 1, (batch, n, 2)), np.zeros((batch, n, 1))], -1)
        xc = np.einsum("bij,bkj->bki", R, P) + t[:, None]
        shift = depth - xc[..., 2].mean(-1)
        t = t + np.stack([np.zeros(batch), np.zeros(batch), shift], -1)
        xc = np.einsum("bij,bkj->bki", R, P) + t[:, None]
        X = P
    else:
        xc = rng.uniform(-1, 1, (batch, n, 3)) + [0.0, 0.0, depth]
        X = np.einsum("bji,bkj->bki", R, xc - t[:, None])
    u = cam.project(xc) + rng.normal(size=(batch, n, 2)) * noise
    if offset:
        off = np.array([offset, -offset, 0.5 * offset])
        X = X + off
        t = t - np.einsum("bij,j->bi", R, off)
    return u, X, R, t


def _arr(a):
    """None, or a C-contiguous array in its own float dtype (the kernels take both)."""
    return None if a is None else np.ascontiguousarray(a)


def estimate(u, X, cam, *, weights=None, refine=True, loss="l2", loss_scale=1.0,
             max_iterations=100, threads=1, with_flags=False):
    """The native estimate_absolute_pose call: the 8 result fields (and the input flags)."""
    from gavision.absolute_pose import _RETRY_POINTS, _RETRY_PX
    from gavision.kernels.tuning import POSE_SCALE_BOUNDS

    out, flags = native().pnp_estimate(
        _arr(u), _arr(X), _arr(weights), camera_params(cam), refine, LOSS_CODES[loss],
        float(loss_scale), int(max_iterations), *POSE_SCALE_BOUNDS, _RETRY_PX, _RETRY_POINTS,
        None, threads)
    out = out[:4] + out[5:9]  # drop success (status == OK) and the covariance: the reference tuple
    return (out, flags) if with_flags else out


def refine(u, X, cam, rotor, t, *, weights=None, loss="cauchy", loss_scale=1.0,
           max_iterations=100, tolerance=None, threads=1, with_flags=False):
    """The native refine_absolute_pose call: the 8 result fields (and the input flags)."""
    from gavision.kernels.tuning import POSE_SCALE_BOUNDS

    tol = float("nan") if tolerance is None else float(tolerance)
    dt = np.asarray(u).dtype
    out, flags = native().pnp_refine(
        _arr(u), _arr(X), _arr(weights), _arr(np.asarray(rotor, dtype=dt)),
        _arr(np.asarray(t, dtype=dt)), camera_params(cam), LOSS_CODES[loss], float(loss_scale),
        int(max_iterations), tol, *POSE_SCALE_BOUNDS, None, threads)
    out = out[:4] + out[5:9]  # drop success (status == OK) and the covariance
    return (out, flags) if with_flags else out


def ransac(u, X, cam, opts, *, weights=None, quality=None, refine=True, threads=1,
           native_bearings=False):
    """robust_estimate_absolute_pose(u, X, cam, opts, refine) natively (batched (B, N))."""
    f32 = u.dtype == np.float32
    c = lambda a: None if a is None else np.ascontiguousarray(a, dtype=np.float64)  # noqa: E731
    u64 = c(u)
    y = None if native_bearings else np.ascontiguousarray(cam.unproject(u64))
    from gavision.kernels.tuning import MIN_INLIERS_BEYOND_SAMPLE

    mi = opts.min_inliers if opts.min_inliers is not None else 3 + MIN_INLIERS_BEYOND_SAMPLE
    thr = 12.0 if opts.threshold is None else opts.threshold
    q = quality if quality is not None else (weights if opts.sampler == "prosac" else None)
    return native().pnp_ransac(
        u64, y, c(X), c(weights), c(q), camera_params(cam), thr, opts.confidence,
        opts.min_iterations, opts.max_iterations, opts.seed, opts.score == "msac",
        opts.local_optimization, opts.local_optimization_iterations, opts.sampler == "prosac",
        mi, opts.significance, opts.hypotheses_per_round, opts.max_round_elements, refine,
        LOSS_CODES["cauchy"], 0.5 * thr, 10, 100, f32, threads)  # the default loss scale: half the threshold
