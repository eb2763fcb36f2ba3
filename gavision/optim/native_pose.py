"""The native (C++) path of the absolute-pose entry points: the whole public call in one
kernel call per batch.

``estimate_absolute_pose`` (method "p3p", N = 3), ``refine_absolute_pose`` and
``robust_estimate_absolute_pose`` reach :func:`native_estimate_pose`,
:func:`native_refine_pose` and :func:`native_ransac_call` after their O(1) checks (types,
shapes, dtypes, options). The kernels (``cpp/include/gavision/{pnp_estimate,ransac_pnp}.h``)
then do every pass over the data: the input pass (NaN / infinity flagged, the caller raises
:class:`NonFiniteError` naming the argument), the power-of-two rescaling of the world,
P3P + LM or the RANSAC template with LO and the final robust refinement, the collinear /
distinct-point checks, the wider second search, rmse, weights and statuses, and return the
fields in the batch shape and the input's dtype (numpy float32 / float64, CPU torch
without gradient: tensors sharing the kernel's arrays). The numerics run in double; float32
inputs use the float32 tolerances of the reference, so both paths make the same decisions.
The reference formulas are those of :mod:`gavision.solvers.p3p`, :mod:`gavision.solvers.pnp`,
:mod:`gavision.optim.lm_pose` and :mod:`gavision.robust` (parity tests:
tests/test_native_pnp.py, tests/test_native_ransac.py).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..camera import Camera, param_block
from ..errors import NonFiniteError
from ..results import AbsolutePoseEstimate, RansacReport
from ..rotor import Rotor

Array = Any

__all__ = ["camera_params", "native_camera", "native_estimate_pose", "native_ransac_call",
           "native_ransac_pose", "native_refine_pose"]

LOSS_CODES = {"l2": 0, "huber": 1, "cauchy": 2}


def native_camera(cam: Camera) -> bool:
    """Whether the kernels implement this camera's model: pinhole with the radial,
    tangential and rational terms (k1..k6, p1, p2); thin-prism (s1..s4) and tilted-sensor
    (tau_x, tau_y) cameras take the reference path."""
    return not (getattr(cam, "is_thin_prism", False) or getattr(cam, "is_tilted", False))


def camera_params(cam: Camera) -> np.ndarray:
    """The 13 camera parameters the kernels take: fx, fy, cx, cy, k1, k2, p1, p2, k3, k4,
    k5, k6 and ``Camera.max_radius`` (:func:`gavision.camera.param_block`, cached on the
    camera)."""
    p = param_block(cam)
    if p is None:  # thin prism / tilt: the kernels ignore those terms
        p = np.array([cam.fx, cam.fy, cam.cx, cam.cy, cam.k1, cam.k2, cam.p1, cam.p2, cam.k3,
                      cam.k4, cam.k5, cam.k6, cam.max_radius], dtype=np.float64)
    return p


class _IO:
    """Conversion of one call's arrays to C-contiguous float64 (B, ...) and back."""

    __slots__ = ("torch", "batch", "B", "f32", "keep")

    def __init__(self, like: Array, batch: tuple, keep_dtype: bool = False):
        self.keep = keep_dtype  # the kernel takes float32 / float64 as given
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
        if self.keep:
            if not x.flags.c_contiguous:
                x = np.ascontiguousarray(x)
        elif x.dtype != np.float64 or not x.flags.c_contiguous:
            x = np.ascontiguousarray(x, dtype=np.float64)
        return x

    def out(self, x: np.ndarray, tail: tuple = (), floating: bool = True) -> Array:
        x = x.reshape(self.batch + tail)
        if floating and self.f32 and x.dtype != np.float32:
            x = x.astype(np.float32)
        if self.torch:
            import torch

            return torch.from_numpy(np.ascontiguousarray(x))
        return x


def _pose_result(io: _IO, n: int, rot, t, rmse, status, its, weights, inl, ninl,
                 report: RansacReport | None = None) -> AbsolutePoseEstimate:
    st = io.out(status, floating=False)
    return AbsolutePoseEstimate(
        rotor=Rotor._unit(io.out(rot, (4,))),  # unit by construction (the kernel normalises)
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


def _call_result(torch_out: bool, out: tuple) -> AbsolutePoseEstimate:
    """The result object from the fields a pnp_estimate / pnp_refine call returns (already
    in the batch shape and the input's dtype; tensors sharing the arrays for torch input)."""
    if torch_out:
        import torch

        out = tuple(torch.from_numpy(x) for x in out)
    rot, t, rmse, status, ok, its, weights, inl, ninl = out
    return AbsolutePoseEstimate(
        rotor=Rotor._unit(rot),  # unit by construction (the kernel normalises)
        translation=t, reprojection_rmse=rmse, success=ok, status=status, num_iterations=its,
        weights=weights, inliers=inl, num_inliers=ninl)


def _raise_flags(flags: int) -> None:
    """The kernel's input flags (NaN / infinity found in its input pass) as the error the
    reference path's checks raise."""
    if flags & 1:
        raise NonFiniteError("points2d: contains NaN or infinity")
    if flags & 2:
        raise NonFiniteError("points3d: contains NaN or infinity")


def native_estimate_pose(nat: Any, params: np.ndarray, u: Array, X: Array, w: Array | None,
                         batch: tuple, *, refine: bool, loss: str, loss_scale: float,
                         max_iterations: int, scale_bounds: tuple[float, float], retry_px: float,
                         retry_points: int) -> AbsolutePoseEstimate:
    """estimate_absolute_pose with method "p3p" (and N = 3), the whole call in one kernel
    call (pnp_estimate.h ``estimate_pose_call``: input pass, power-of-two rescaling into
    ``scale_bounds``, P3P + LM, distinct-point check, the wider search above ``retry_px``)
    on shape-checked arrays (``w`` None: unit weights; NaN / infinity raise
    :class:`NonFiniteError` naming the argument). ``params``: the camera's parameter block."""
    io = _IO(u, batch, keep_dtype=True)
    n = int(u.shape[-2])
    out, flags = nat.pnp_estimate(io.arr(u, (n, 2)), io.arr(X, (n, 3)), io.arr(w, (n,)), params,
                                  bool(refine), LOSS_CODES[loss], float(loss_scale),
                                  int(max_iterations), float(scale_bounds[0]),
                                  float(scale_bounds[1]), float(retry_px), int(retry_points), batch)
    if flags:
        _raise_flags(flags)
    return _call_result(io.torch, out)


def native_refine_pose(nat: Any, params: np.ndarray, u: Array, X: Array, w: Array | None, R: Array,
                       t: Array, batch: tuple, *, loss: str, loss_scale: float, max_iterations: int,
                       tolerance: float | None,
                       scale_bounds: tuple[float, float]) -> AbsolutePoseEstimate:
    """refine_absolute_pose, the whole call in one kernel call (pnp_estimate.h
    ``refine_pose_call``: input pass, rescaling, LM, collinear / distinct-point checks) on
    shape-checked arrays (R rotor components (..., 4), t (..., 3) in the points' dtype)."""
    io = _IO(u, batch, keep_dtype=True)
    n = int(u.shape[-2])
    tol = float("nan") if tolerance is None else float(tolerance)
    out, flags = nat.pnp_refine(io.arr(u, (n, 2)), io.arr(X, (n, 3)), io.arr(w, (n,)),
                                io.arr(R, (4,)), io.arr(t, (3,)), params, LOSS_CODES[loss],
                                float(loss_scale), int(max_iterations), tol,
                                float(scale_bounds[0]), float(scale_bounds[1]), batch)
    if flags:
        _raise_flags(flags)
    return _call_result(io.torch, out)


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
        score=io.out(score, floating=False),
        chance_rate=io.out(chance, floating=False),
        num_local_optimization_steps=io.out(n_lo, floating=False),
        num_iterations=io.out(its, floating=False),
    )
    return _pose_result(io, n, rot, t, rmse, status, its, weights, inl, ninl, report)


def native_ransac_call(nat: Any, params: np.ndarray, u: Array, X: Array, w: Array | None,
                       quality: Array | None, batch: tuple, opts: Any, *, refine: bool, loss: str,
                       loss_scale: float, threshold: float, min_inliers: int,
                       lo_max_iterations: int, max_iterations: int,
                       scale_bounds: tuple[float, float]) -> AbsolutePoseEstimate:
    """robust_estimate_absolute_pose, the whole call in one kernel call (ransac_pnp.h via
    ``pnp_ransac_call``: input pass, rescaling into ``scale_bounds``, P3P-RANSAC/MSAC + LO,
    the final robust refinement, distinct support, rmse and weights) on shape-checked
    arrays (``w`` None: unweighted scoring; NaN / infinity raise :class:`NonFiniteError`
    naming the argument)."""
    io = _IO(u, batch, keep_dtype=True)
    n = int(u.shape[-2])
    out, flags = nat.pnp_ransac_call(
        io.arr(u, (n, 2)), io.arr(X, (n, 3)), io.arr(w, (n,)), io.arr(quality, (n,)), params,
        float(threshold), opts.confidence, opts.min_iterations, opts.max_iterations, opts.seed,
        opts.score == "msac", opts.local_optimization, opts.local_optimization_iterations,
        opts.sampler == "prosac", int(min_inliers), opts.significance, opts.hypotheses_per_round,
        opts.max_round_elements, bool(refine), LOSS_CODES[loss], float(loss_scale),
        int(lo_max_iterations), int(max_iterations), float(scale_bounds[0]),
        float(scale_bounds[1]), int(opts.problem_offset), batch)
    if flags:
        _raise_flags(flags)
        if flags & 4:
            raise NonFiniteError("quality: contains NaN or infinity")
    if io.torch:
        import torch

        out = tuple(torch.from_numpy(x) for x in out)
    rot, t, rmse, status, ok, its, weights, inl, ninl, score, chance, n_lo, refined = out
    return AbsolutePoseEstimate(
        rotor=Rotor._unit(rot), translation=t, reprojection_rmse=rmse, success=ok,
        status=status, num_iterations=its, weights=weights, inliers=inl, num_inliers=ninl,
        ransac_report=RansacReport(score=score, chance_rate=chance,
                                   num_local_optimization_steps=n_lo, num_iterations=its,
                                   refined=refined))
