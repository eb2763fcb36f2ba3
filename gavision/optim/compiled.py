"""torch.compile support: the estimators as opaque torch custom ops (no graph breaks).

Tracing an estimator op by op breaks dynamo's graph at every data-dependent decision
(convergence tests, per-problem branches, numpy scalars), dozens of times for the LM.
Under ``torch.compile`` the entry points instead call one custom op per estimator
(``gavision::estimate_rigid``, ``gavision::refine_absolute_pose``): dynamo records a single
node whose eager implementation is the entry point itself (run on real tensors, native or
torch path) and whose fake implementation gives the output shapes and dtypes. Validation
errors are raised when the op runs. The ops carry no autograd formula: inputs that require
grad take the eager differentiable path (:mod:`gavision.optim.implicit`).

The ops are registered when this module is imported with torch already loaded, or on the
first eager torch call (:func:`ensure_registered`); registering while dynamo traces is
not possible, so before that, a compiled call simply traces the eager path.
"""

from __future__ import annotations

import sys
from typing import Any, Callable

from ..camera import Camera
from ..results import AbsolutePoseEstimate, RigidEstimate
from ..rotor import Rotor

_FORWARD: dict[str, Callable[..., Any]] = {}
_STATE: dict[str, Any] = {"torch": None, "ops": None}
_CAMERA = ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6", "s1", "s2",
           "s3", "s4", "tau_x", "tau_y")


def set_forward(name: str, fn: Callable[..., Any]) -> None:
    """The eager implementation of op ``name`` (the public entry point, set at its import)."""
    _FORWARD[name] = fn


def compiling(*xs: Any) -> bool:
    """True while dynamo traces, the ops are registered, the first argument is a tensor and
    no argument requires grad."""
    t = _STATE["torch"]
    if t is None or _STATE["ops"] is None or not t.compiler.is_compiling():
        return False
    if not isinstance(xs[0], t.Tensor):
        return False
    return not any(isinstance(x, t.Tensor) and x.requires_grad for x in xs)


def _batch(t: Any, *shapes: Any) -> tuple:
    return tuple(t.broadcast_shapes(*shapes))


def ensure_registered() -> None:
    """Register the custom ops (once; needs torch)."""
    if _STATE["ops"] is not None:
        return
    import torch

    Tensor = torch.Tensor

    # explicit schemas: the annotations are strings here (postponed evaluation)
    @torch.library.custom_op(
        "gavision::estimate_rigid", mutates_args=(),
        schema="(Tensor src, Tensor dst, Tensor? weights, bool scale) -> (" + ", ".join(["Tensor"] * 11) + ")")
    def rigid_op(src: Tensor, dst: Tensor, weights: Tensor | None,
                 scale: bool) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor, Tensor, Tensor,
                                       Tensor, Tensor, Tensor, Tensor]:
        e = _FORWARD["estimate_rigid"](src, dst, weights, scale=scale)
        return tuple(x.clone() for x in (
            e.rotor.components, e.translation, e.scale, e.rmse, e.success, e.status,
            e.conditioning, e.weights, e.inliers, e.num_inliers, e.num_iterations))

    @rigid_op.register_fake
    def _(src, dst, weights, scale):
        n = src.shape[-2]
        shapes = [src.shape[:-2], dst.shape[:-2]] + ([] if weights is None else [weights.shape[:-1]])
        b = _batch(torch, *shapes)
        f, i = src.new_empty, torch.int64
        return (f(b + (4,)), f(b + (3,)), f(b), f(b), f(b, dtype=torch.bool), f(b, dtype=i),
                f(b), f(b + (n,)), f(b + (n,), dtype=torch.bool), f(b, dtype=i), f(b, dtype=i))

    @torch.library.custom_op(
        "gavision::refine_absolute_pose", mutates_args=(),
        schema="(Tensor points2d, Tensor points3d, float[] intrinsics, Tensor init_rotor, "
               "Tensor init_translation, Tensor? weights, str loss, float loss_scale, "
               "int max_iterations, float? tolerance) -> (" + ", ".join(["Tensor"] * 9) + ")")
    def refine_op(points2d: Tensor, points3d: Tensor, intrinsics: list[float],
                  init_rotor: Tensor, init_translation: Tensor, weights: Tensor | None,
                  loss: str, loss_scale: float, max_iterations: int,
                  tolerance: float | None) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor,
                                                    Tensor, Tensor, Tensor, Tensor]:
        cam = Camera(**dict(zip(_CAMERA, intrinsics)))
        e = _FORWARD["refine_absolute_pose"](
            points2d, points3d, cam, (init_rotor, init_translation), weights=weights,
            loss=loss, loss_scale=loss_scale, max_iterations=max_iterations,
            tolerance=tolerance)
        return tuple(x.clone() for x in (
            e.rotor.components, e.translation, e.reprojection_rmse, e.success, e.status,
            e.num_iterations, e.weights, e.inliers, e.num_inliers))

    @refine_op.register_fake
    def _(points2d, points3d, intrinsics, init_rotor, init_translation, weights, loss,
          loss_scale, max_iterations, tolerance):
        n = points2d.shape[-2]
        shapes = [points2d.shape[:-2], points3d.shape[:-2], init_rotor.shape[:-1],
                  init_translation.shape[:-1]] + ([] if weights is None else [weights.shape[:-1]])
        b = _batch(torch, *shapes)
        f, i = points2d.new_empty, torch.int64
        return (f(b + (4,)), f(b + (3,)), f(b), f(b, dtype=torch.bool), f(b, dtype=i),
                f(b, dtype=i), f(b + (n,)), f(b + (n,), dtype=torch.bool), f(b, dtype=i))

    _STATE["ops"] = (rigid_op, refine_op)
    _STATE["torch"] = torch


def estimate_rigid(src: Any, dst: Any, weights: Any, scale: bool) -> RigidEstimate:
    """:func:`gavision.estimate_rigid` (no RANSAC) as one custom-op node."""
    out = _STATE["ops"][0](src, dst, weights, scale)
    c, t, s, rmse, ok, st, cond, w, inl, nin, its = out
    return RigidEstimate(rotor=Rotor._unit(c), rmse=rmse, success=ok, status=st, conditioning=cond,
                         weights=w, inliers=inl, num_inliers=nin, num_iterations=its,
                         translation=t, scale=s)


def refine_absolute_pose(points2d: Any, points3d: Any, camera: Camera, init: Any,
                         weights: Any, loss: str, loss_scale: float, max_iterations: int,
                         tolerance: float | None) -> AbsolutePoseEstimate:
    """:func:`gavision.refine_absolute_pose` as one custom-op node (``camera`` a Camera;
    ``init`` an estimate or a (rotor components / Rotor, translation) pair)."""
    if isinstance(init, AbsolutePoseEstimate):
        r, t = init.rotor.components, init.translation
    else:
        r, t = init
        r = r.components if isinstance(r, Rotor) else r
    intr = [float(getattr(camera, n)) for n in _CAMERA]
    out = _STATE["ops"][1](points2d, points3d, intr, r, t, weights, loss, float(loss_scale),
                           int(max_iterations), None if tolerance is None else float(tolerance))
    c, tt, rmse, ok, st, its, w, inl, nin = out
    return AbsolutePoseEstimate(rotor=Rotor._unit(c), translation=tt, reprojection_rmse=rmse,
                                success=ok, status=st, num_iterations=its, weights=w,
                                inliers=inl, num_inliers=nin)


if "torch" in sys.modules:
    ensure_registered()
