"""The native (C++) path of the absolute-pose entry points: one kernel call per batch.

The compiled kernels (``cpp/include/gavision/{p3p,pnp_lm,pnp_estimate,ransac_pnp}.h``)
evaluate the reference formulas of :mod:`gavision.solvers.p3p`, :mod:`gavision.solvers.pnp`,
:mod:`gavision.optim.lm_pose` and the P3P-RANSAC loop of :mod:`gavision.robust` per problem
(the same samples for the same seed), in double precision: float32 inputs are accumulated
in float64 with the float32 tolerances of the reference, and the results are cast back.

Functions here take checked arrays (the entry points validate), the module returned by
:func:`gavision.kernels.dispatch.native_for`, and build the same result objects as the
reference path. numpy arrays and CPU torch tensors without gradient are accepted (torch
results come back as tensors of the input's dtype).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..camera import Camera
from ..results import AbsolutePoseEstimate, RansacReport
from ..rotor import Rotor

Array = Any

__all__ = ["camera_params", "native_camera", "native_estimate_pose", "native_ransac_pose",
           "native_refine_pose"]

LOSS_CODES = {"l2": 0, "huber": 1, "cauchy": 2}


def native_camera(cam: Camera) -> bool:
    """Whether the kernels implement this camera's model: pinhole with the radial,
    tangential and rational terms (k1..k6, p1, p2); thin-prism (s1..s4) and tilted-sensor
    (tau_x, tau_y) cameras take the reference path."""
    return not (getattr(cam, "is_thin_prism", False) or getattr(cam, "is_tilted", False))


def camera_params(cam: Camera) -> np.ndarray:
    """The 13 camera parameters the kernels take: fx, fy, cx, cy, k1, k2, p1, p2, k3, k4,
    k5, k6 and ``Camera.max_radius`` (cached on the camera, a frozen value object, like
    its ``max_radius``)."""
    p = cam.__dict__.get("_native_params")
    if p is None:
        p = np.array([cam.fx, cam.fy, cam.cx, cam.cy, cam.k1, cam.k2, cam.p1, cam.p2, cam.k3,
                      cam.k4, cam.k5, cam.k6, cam.max_radius], dtype=np.float64)
        p.setflags(write=False)
        cam.__dict__["_native_params"] = p
    return p


class _IO:
    """Conversion of one call's arrays to C-contiguous float64 (B, ...) and back."""

    __slots__ = ("torch", "batch", "B", "f32")

    def __init__(self, like: Array, batch: tuple):
        self.torch = type(like) is not np.ndarray
        self.batch = batch
        B = 1
        for d in batch:
            B *= int(d)
        self.B = B
        if self.torch:
            import torch

            self.f32 = like.dtype == torch.float32
        else:
            self.f32 = like.dtype == np.float32

    def arr(self, x: Array | None, tail: tuple) -> np.ndarray | None:
        if x is None:
            return None
        if self.torch:
            x = x.detach().numpy()
        full = self.batch + tail
        if x.shape != full:
            x = np.broadcast_to(x, full)
        x = x.reshape((self.B,) + tail)
        if x.dtype != np.float64 or not x.flags.c_contiguous:
            x = np.ascontiguousarray(x, dtype=np.float64)
        return x

    def out(self, x: np.ndarray, tail: tuple = (), floating: bool = True) -> Array:
        x = x.reshape(self.batch + tail)
        if floating and self.f32:
            x = x.astype(np.float32)
        if self.torch:
            import torch

            # not np.ascontiguousarray: it turns a 0-d array (one problem) into shape (1,)
            return torch.from_numpy(x if x.flags.c_contiguous else x.copy())
        return x


def _pose_result(io: _IO, n: int, rot, t, rmse, status, its, weights, inl, ninl,
                 report: RansacReport | None = None) -> AbsolutePoseEstimate:
    st = io.out(status, floating=False)
    return AbsolutePoseEstimate(
        rotor=Rotor(io.out(rot, (4,))),
        translation=io.out(t, (3,)),
        reprojection_rmse=io.out(rmse),
        success=st == 0,
        status=st,
        num_iterations=io.out(its, floating=False),
        weights=io.out(weights, (n,)),
        inliers=io.out(inl, (n,), floating=False),
        num_inliers=io.out(ninl, floating=False),
        ransac_report=report,
    )


def native_estimate_pose(nat: Any, cam: Camera, u: Array, X: Array, w: Array | None, batch: tuple, *,
                         refine: bool, loss: str, loss_scale: float,
                         max_iterations: int) -> AbsolutePoseEstimate:
    """estimate_absolute_pose with method "p3p" (and N = 3) on checked arrays (``w`` None:
    unit weights)."""
    io = _IO(u, batch)
    n = int(u.shape[-2])
    out = nat.pnp_estimate(io.arr(u, (n, 2)), io.arr(X, (n, 3)), io.arr(w, (n,)), None,
                           camera_params(cam), bool(refine), LOSS_CODES[loss], float(loss_scale),
                           int(max_iterations), io.f32)
    return _pose_result(io, n, *out)


def native_refine_pose(nat: Any, cam: Camera, u: Array, X: Array, w: Array, R: Array, t: Array,
                       batch: tuple, *, loss: str, loss_scale: float, max_iterations: int,
                       tolerance: float | None) -> AbsolutePoseEstimate:
    """refine_absolute_pose on checked arrays (R rotor components (..., 4), t (..., 3))."""
    io = _IO(u, batch)
    n = int(u.shape[-2])
    tol = float("nan") if tolerance is None else float(tolerance)
    out = nat.pnp_refine(io.arr(u, (n, 2)), io.arr(X, (n, 3)), io.arr(w, (n,)), io.arr(R, (4,)),
                         io.arr(t, (3,)), camera_params(cam), LOSS_CODES[loss], float(loss_scale),
                         int(max_iterations), tol, io.f32)
    return _pose_result(io, n, *out)


def native_ransac_pose(nat: Any, cam: Camera, u: Array, X: Array, w: Array | None,
                       quality: Array | None, batch: tuple, opts: Any, *, refine: bool,
                       loss: str, loss_scale: float, threshold: float, min_inliers: int,
                       lo_max_iterations: int, max_iterations: int) -> AbsolutePoseEstimate:
    """robust_estimate_absolute_pose on checked arrays: the whole P3P-RANSAC/MSAC + LO loop
    per problem, the final robust LM and the result fields in one kernel call.

    ``w``: the user's weights or None (None scores unweighted, as the reference);
    ``quality``: PROSAC quality (already defaulted to the weights by the caller).
    """
    io = _IO(u, batch)
    n = int(u.shape[-2])
    res = nat.pnp_ransac(
        io.arr(u, (n, 2)), None, io.arr(X, (n, 3)), io.arr(w, (n,)), io.arr(quality, (n,)),
        camera_params(cam), float(threshold), opts.confidence, opts.min_iterations,
        opts.max_iterations, opts.seed, opts.score == "msac", opts.local_optimization,
        opts.local_optimization_iterations, opts.sampler == "prosac", int(min_inliers),
        opts.significance, opts.hypotheses_per_round, opts.max_round_elements, bool(refine),
        LOSS_CODES[loss], float(loss_scale), int(lo_max_iterations), int(max_iterations), io.f32,
        problem_offset=int(opts.problem_offset))
    rot, t, rmse, succ, status, its, weights, inl, ninl, score, chance, n_lo = res
    report = RansacReport(
        score=io.out(score),  # floating fields in the data's dtype (the mixed-input rule)
        chance_rate=io.out(chance),
        num_local_optimization_steps=io.out(n_lo, floating=False),
        num_iterations=io.out(its, floating=False),
    )
    return _pose_result(io, n, rot, t, rmse, status, its, weights, inl, ninl, report)
