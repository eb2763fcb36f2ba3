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

from ..errors import NonFiniteError, OptionError
from ..results import AbsolutePoseEstimate, RansacReport
from ..rotor import Rotor

Array = Any

__all__ = ["LOSS_CODES", "native_estimate_pose", "native_ransac1", "native_ransac_call",
           "native_refine_pose", "raise_input_flags"]

LOSS_CODES = {"l2": 0, "huber": 1, "cauchy": 2}


class _IO:
    """One call's input arrays as C-contiguous (B, ...) numpy views in their own dtype (a
    copy only for broadcast or non-contiguous input); ``torch``: the results go back as
    tensors."""

    __slots__ = ("torch", "batch", "B")

    def __init__(self, like: Array, batch: tuple):
        self.torch = type(like) is not np.ndarray
        self.batch = batch
        B = 1
        for d in batch:
            B *= int(d)
        self.B = B

    def arr(self, x: Array | None, tail: tuple) -> np.ndarray | None:
        if x is None:
            return None
        if self.torch:
            x = x.detach().numpy()
        full = self.batch + tail
        if x.shape != full:
            x = np.broadcast_to(x, full)
        x = x.reshape((self.B,) + tail)
        if not x.flags.c_contiguous:
            x = np.ascontiguousarray(x)
        return x


def _call_result(torch_out: bool, out: tuple) -> AbsolutePoseEstimate:
    """The result object from the fields a pnp_estimate / pnp_refine call returns (already
    in the batch shape and the input's dtype; tensors sharing the arrays for torch input)."""
    if torch_out:
        import torch

        out = tuple(None if x is None else torch.from_numpy(x) for x in out)
    rot, t, rmse, status, ok, its, weights, inl, ninl, cov = out
    return AbsolutePoseEstimate(
        rotor=Rotor._unit(rot),  # unit by construction (the kernel normalises)
        translation=t, reprojection_rmse=rmse, success=ok, status=status, num_iterations=its,
        weights=weights, inliers=inl, num_inliers=ninl, covariance=cov)


def raise_input_flags(flags: int) -> None:
    """The kernel's input flags (NaN / infinity found in its input pass) as the error the
    reference path's checks raise (the weights first, as ``correspondences`` checks them)."""
    if flags & 8:
        raise NonFiniteError("weights: contains NaN or infinity")
    if flags & 16:
        raise OptionError("weights: expected non-negative values, got a negative weight")
    if flags & 1:
        raise NonFiniteError("points2d: contains NaN or infinity")
    if flags & 2:
        raise NonFiniteError("points3d: contains NaN or infinity")


def native_estimate_pose(nat: Any, params: np.ndarray, u: Array, X: Array, w: Array | None,
                         batch: tuple, *, refine: bool, loss: str, loss_scale: float,
                         max_iterations: int, scale_bounds: tuple[float, float], retry_px: float,
                         retry_points: int, covariance: bool = False) -> AbsolutePoseEstimate:
    """estimate_absolute_pose with method "p3p" (and N = 3), the whole call in one kernel
    call (pnp_estimate.h ``estimate_pose_call``: input pass, power-of-two rescaling into
    ``scale_bounds``, P3P + LM, distinct-point check, the wider search above ``retry_px``)
    on shape-checked arrays (``w`` None: unit weights; NaN / infinity raise
    :class:`NonFiniteError` naming the argument). ``params``: the camera's parameter block;
    ``covariance``: also the kernel's pose covariance (pnp_estimate.h ``pose_covariance``)."""
    io = _IO(u, batch)
    n = int(u.shape[-2])
    out, flags = nat.pnp_estimate(io.arr(u, (n, 2)), io.arr(X, (n, 3)), io.arr(w, (n,)), params,
                                  bool(refine), LOSS_CODES[loss], float(loss_scale),
                                  int(max_iterations), float(scale_bounds[0]),
                                  float(scale_bounds[1]), float(retry_px), int(retry_points), batch,
                                  covariance=bool(covariance))
    if flags:
        raise_input_flags(flags)
    return _call_result(io.torch, out)


def native_refine_pose(nat: Any, params: np.ndarray, u: Array, X: Array, w: Array | None, R: Array,
                       t: Array, batch: tuple, *, loss: str, loss_scale: float, max_iterations: int,
                       tolerance: float | None, scale_bounds: tuple[float, float],
                       covariance: bool = False) -> AbsolutePoseEstimate:
    """refine_absolute_pose, the whole call in one kernel call (pnp_estimate.h
    ``refine_pose_call``: input pass, rescaling, LM, collinear / distinct-point checks) on
    shape-checked arrays (R rotor components (..., 4), t (..., 3) in the points' dtype)."""
    io = _IO(u, batch)
    n = int(u.shape[-2])
    tol = float("nan") if tolerance is None else float(tolerance)
    out, flags = nat.pnp_refine(io.arr(u, (n, 2)), io.arr(X, (n, 3)), io.arr(w, (n,)),
                                io.arr(R, (4,)), io.arr(t, (3,)), params, LOSS_CODES[loss],
                                float(loss_scale), int(max_iterations), tol,
                                float(scale_bounds[0]), float(scale_bounds[1]), batch,
                                covariance=bool(covariance))
    if flags:
        raise_input_flags(flags)
    return _call_result(io.torch, out)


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
    io = _IO(u, batch)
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
        raise_input_flags(flags)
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


_EMPTY = np.empty
_NEW = object.__new__
_I64 = np.dtype(np.int64)
_BOOL = np.dtype(bool)
_ZERO = np.float64(0.0)  # the noise_ratio of a 0-d result (results._zeros_like)
_E = Ellipsis


def native_ransac1(nat: Any, params: np.ndarray, u: Any, X: Any,
                   args: tuple) -> AbsolutePoseEstimate | None:
    """One unweighted numpy float64 (N, 2) / (N, 3) problem of :func:`native_ransac_call`
    (uniform sampler) by one native call (``pnp_ransac1``), or None when the points do not
    have exactly that structure (C-contiguous float64, N >= 3): the caller's general path
    then converts or raises. ``args``: the option arguments after the camera block, parsed
    once per options object (``robust.estimators.ransac1_args``).

    O(1) in Python: the binding writes the float fields into one preallocated float64
    block (rotor, translation, rmse, score, chance_rate, weights), the int fields into an
    int64 block (status, num_iterations, num_inliers, num_local_optimization_steps) and the
    bool fields into a bool block (success, refined, inliers); the result's fields are
    views of these blocks with the general path's shapes, types and dtypes (0-d arrays for
    the per-problem fields, ``ransac_report.num_iterations`` the same array as the
    result's), filled through ``__dict__`` (no generated ``__init__``, no validation of
    kernel output: the rotor is unit by construction)."""
    n = u.shape[0] if u.ndim == 2 else 0
    out = _EMPTY(10 + n)
    iout = _EMPTY(4, _I64)
    bout = _EMPTY(2 + n, _BOOL)
    flags = nat.pnp_ransac1(u, X, params, *args, out, iout, bout)
    if flags is None:
        return None
    if flags:
        raise_input_flags(flags)
    its = iout[1, _E]
    rep = _NEW(RansacReport)
    r = rep.__dict__
    r["score"] = out[8, _E]
    r["chance_rate"] = out[9, _E]
    r["num_local_optimization_steps"] = iout[3, _E]
    r["num_iterations"] = its
    r["refined"] = bout[1, _E]
    rot = _NEW(Rotor)
    rot.__dict__["components"] = out[:4]
    est = _NEW(AbsolutePoseEstimate)
    d = est.__dict__
    d["rotor"] = rot
    d["translation"] = out[4:7]
    d["reprojection_rmse"] = out[7, _E]
    d["success"] = bout[0, _E]
    d["status"] = iout[0, _E]
    d["num_iterations"] = its
    d["weights"] = out[10:]
    d["inliers"] = bout[2:]
    d["num_inliers"] = iout[2, _E]
    d["ransac_report"] = rep
    d["noise_ratio"] = _ZERO
    d["covariance"] = None
    d["line_inliers"] = None
    return est
