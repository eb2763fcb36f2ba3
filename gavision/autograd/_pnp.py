"""Differentiable absolute pose (PnP): Levenberg-Marquardt optimum by implicit differentiation.

The forward is :func:`gavision.refine_absolute_pose` / :func:`gavision.estimate_absolute_pose`
run without autograd (values unchanged). The backward applies the implicit function theorem
(:mod:`gavision.autograd._implicit`) to

    f(omega, dt; u, X, w, k) = sum_i w_i rho(|pi_k(R(omega) R* X_i R*~ + t* + dt) - u_i|^2),

the cost the forward minimised, around its solution (R*, t*): pi_k is the pinhole
projection with OpenCV distortion written in torch with the intrinsics
k = (fx, fy, cx, cy, k1, k2, p1, p2, k3, k4, k5, k6) as a tensor, so the gradient reaches the
pixels u, the world points X, the weights w and, when ``camera`` is a (3, 3) tensor K or
``dist`` a tensor, the intrinsics. The model is :meth:`gavision.Camera.project` (same
formula; the clamping of far off-axis points, which never applies at an optimum, is left
out).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import torch

from ._implicit import ImplicitProblem, implicit_outputs
from ._ops import attach, flatten_batch, left_tangent_rotor, robust_rho, rotor_to_matrix, tangent_rotation

Tensor = torch.Tensor

_NAMES = ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6")


def _detached(x: Any) -> Any:
    return x.detach() if isinstance(x, Tensor) else x


def _intrinsics(camera: Any, dist: Any, like: Tensor) -> tuple[Any, Tensor, bool]:
    """(Camera of floats for the forward, parameter tensor (12,) for the backward, whether any
    intrinsic requires grad)."""
    from ..camera import Camera, as_camera

    if isinstance(camera, Tensor):
        # only fx, fy, cx, cy are read (perturbing the other entries changes nothing)
        kd = camera.detach().to(torch.float64).cpu()
        cam = as_camera(Camera(fx=float(kd[0, 0]), fy=float(kd[1, 1]), cx=float(kd[0, 2]),
                               cy=float(kd[1, 2])))
        if dist is not None:
            cam = dataclasses.replace(cam, **dict(zip(_NAMES[4:], _dist_list(dist))))
    else:
        cam = as_camera(_detached(camera), _detached(dist))
    fixed = torch.tensor([getattr(cam, n) for n in _NAMES], dtype=like.dtype, device=like.device)
    grad = False
    parts = [fixed[:4], fixed[4:]]
    if isinstance(camera, Tensor) and not isinstance(camera, Camera):
        k = camera.to(like.dtype)
        parts[0] = torch.stack([k[0, 0], k[1, 1], k[0, 2], k[1, 2]])
        grad = grad or camera.requires_grad
    if isinstance(dist, Tensor):
        d = dist.to(like.dtype).reshape(-1)
        parts[1] = torch.cat([d, fixed[4 + d.shape[0]:]]) if d.shape[0] < 8 else d
        grad = grad or dist.requires_grad
    return cam, torch.cat(parts), grad


def _dist_list(dist: Any) -> list:
    from ..camera import _parse_dist

    return _parse_dist(_detached(dist))


def _project(xc: Tensor, k: Tensor, distorted: bool, rational: bool) -> Tensor:
    """Pixels (..., 2) of camera-frame points (..., 3) with intrinsics k (12,)."""
    z = xc[..., 2]
    zs = torch.where(z.abs() > 0, z, torch.ones_like(z))
    xn, yn = xc[..., 0] / zs, xc[..., 1] / zs
    if distorted:
        k1, k2, p1, p2, k3, k4, k5, k6 = (k[i] for i in range(4, 12))
        r2 = xn * xn + yn * yn
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        if rational:
            radial = radial / (1.0 + r2 * (k4 + r2 * (k5 + r2 * k6)))
        xy = xn * yn
        xd = xn * radial + 2.0 * p1 * xy + p2 * (r2 + 2.0 * xn * xn)
        yd = yn * radial + p1 * (r2 + 2.0 * yn * yn) + 2.0 * p2 * xy
    else:
        xd, yd = xn, yn
    return torch.stack([k[0] * xd + k[2], k[1] * yd + k[3]], dim=-1)


def project(points_in_cam: Tensor, camera: Any, dist: Tensor | None = None) -> Tensor:
    """Pixels (..., 2) of camera-frame points (..., 3), differentiable in the points and in
    the intrinsics: :meth:`gavision.Camera.project`'s model (pinhole + OpenCV distortion,
    module docstring of :mod:`gavision.camera`) with ``camera`` a :class:`gavision.Camera`,
    a (3, 3) K (tensor: differentiable fx, fy, cx, cy) and ``dist`` None or 4, 5 or 8
    OpenCV coefficients (tensor: differentiable). Points need z != 0."""
    x = torch.as_tensor(points_in_cam)
    if not x.is_floating_point():
        x = x.to(torch.float64)
    cam, k, _ = _intrinsics(camera, dist, x)
    return _project(x, k, cam.is_distorted or isinstance(dist, Tensor), cam.is_rational
                    or isinstance(dist, Tensor) and dist.numel() == 8)


def _requires_grad(*xs: Any) -> bool:
    return any(isinstance(x, Tensor) and x.requires_grad for x in xs)


def _keep(status: Tensor) -> Tensor:
    """Problems whose gradient is kept: OK and NO_CONVERGENCE (near the optimum); the
    others (behind the camera, too few points, non-finite, ...) get a zero gradient."""
    from ..status import Status

    return (status == int(Status.OK)) | (status == int(Status.NO_CONVERGENCE))


def _attach_pose(est: Any, points2d: Tensor, points3d: Tensor, weights: Any, camera: Any,
                 dist: Any, loss: str, loss_scale: float, keep: Tensor | None = None) -> Any:
    """``est`` with rotor, translation and reprojection_rmse differentiable by the implicit
    function theorem on the (loss, weights) reprojection cost at est's pose."""
    comps = est.rotor.components
    batch = tuple(comps.shape[:-1])
    like = comps
    n = int(points2d.shape[-2])
    u = flatten_batch(torch.as_tensor(points2d).to(like.dtype), batch, (n, 2))
    X = flatten_batch(torch.as_tensor(points3d).to(like.dtype), batch, (n, 3))
    w = (torch.ones(u.shape[:-1], dtype=like.dtype, device=like.device) if weights is None
         else flatten_batch(torch.as_tensor(weights).to(like.dtype), batch, (n,)))
    cam, k, _ = _intrinsics(camera, dist, like)
    distorted = cam.is_distorted or isinstance(dist, Tensor)
    rational = cam.is_rational or (isinstance(dist, Tensor) and dist.numel() == 8)
    q0 = comps.reshape(-1, 4).detach()
    t0 = est.translation.reshape(-1, 3).detach()
    m0 = rotor_to_matrix(q0)
    scale = float(loss_scale)

    def cost(theta: Tensor, u: Tensor, X: Tensor, w: Tensor, k: Tensor) -> Tensor:
        m = tangent_rotation(theta[:, :3]) @ m0
        xc = X @ m.transpose(-1, -2) + (t0 + theta[:, 3:])[:, None, :]
        r = _project(xc, k, distorted, rational) - u
        return (w * robust_rho((r * r).sum(-1), loss, scale)).sum()

    def outputs_at(theta: Tensor):
        return left_tangent_rotor(theta[:, :3], q0), t0 + theta[:, 3:]

    problem = ImplicitProblem(6, (q0, t0), cost, outputs_at)
    q, t = implicit_outputs(problem, u, X, w, k)
    ok = (_keep(est.status) if keep is None else keep).reshape(-1)
    q = torch.where(ok[:, None], q, q0)
    t = torch.where(ok[:, None], t, t0)
    # reprojection rmse over the points with non-zero weight (as the forward reports it)
    xc = X @ rotor_to_matrix(q).transpose(-1, -2) + t[:, None, :]
    r = _project(xc, k, distorted, rational) - u
    act = (w > 0).to(like.dtype)
    cnt = act.sum(-1)
    ms = (act * (r * r).sum(-1)).sum(-1) / torch.where(cnt > 0, cnt, torch.ones_like(cnt))
    pos = (ms > 0) & ok
    rm_ = torch.sqrt(torch.where(pos, ms, torch.ones_like(ms))) * pos
    from ..rotor import Rotor

    return dataclasses.replace(
        est,
        rotor=Rotor(q.reshape(batch + (4,))),
        translation=t.reshape(batch + (3,)),
        reprojection_rmse=attach(est.reprojection_rmse, rm_.reshape(batch)),
    )


def _init_detached(init: Any) -> Any:
    from ..rotor import Rotor

    if isinstance(init, (tuple, list)) and len(init) == 2:
        r, t = init
        r = Rotor(_detached(r.components)) if isinstance(r, Rotor) else _detached(r)
        return (r, _detached(t))
    if dataclasses.is_dataclass(init) and hasattr(init, "rotor"):
        return (Rotor(_detached(init.rotor.components)), _detached(init.translation))
    return init


def refine_absolute_pose(points2d: Tensor, points3d: Tensor, camera: Any, init: Any, *,
                         weights: Tensor | None = None, loss: str = "cauchy",
                         loss_scale: float = 1.0, max_iterations: int = 100,
                         tolerance: float | None = None, dist: Tensor | None = None) -> Any:
    """Differentiable :func:`gavision.refine_absolute_pose` (torch tensors).

    Same arguments, result and values (the forward is that function without autograd),
    plus ``dist``: OpenCV distortion coefficients to combine with a K given as ``camera``
    (a tensor to differentiate them). ``rotor.components``, ``translation`` and
    ``reprojection_rmse`` are differentiable in ``points2d`` (..., N, 2) pixels,
    ``points3d`` (..., N, 3), ``weights`` (..., N) and the intrinsics (``camera`` a (3, 3)
    tensor K: fx, fy, cx, cy; ``dist`` a tensor), by the implicit function theorem at the
    LM optimum of sum w rho(|pi(R X R~ + t) - u|^2) (module docstring). ``init`` is not
    differentiated. Problems that are not OK / NO_CONVERGENCE get a zero gradient.
    """
    from ..absolute_pose import refine_absolute_pose as _ref

    with torch.no_grad():
        cam, _, grad_k = _intrinsics(camera, dist, torch.as_tensor(_detached(points2d)).double())
        est = _ref(_detached(points2d), _detached(points3d), cam, _init_detached(init),
                   weights=_detached(weights), loss=loss, loss_scale=loss_scale,
                   max_iterations=max_iterations, tolerance=tolerance)
    if not (_requires_grad(points2d, points3d, weights) or grad_k):
        return est
    return _attach_pose(est, points2d, points3d, weights, camera, dist, loss, loss_scale)


def estimate_absolute_pose(points2d: Tensor, points3d: Tensor, camera: Any, *,
                           method: str = "auto", refine: bool = True, ransac: Any = None,
                           weights: Tensor | None = None, loss: str = "l2",
                           loss_scale: float = 1.0, max_iterations: int = 100,
                           dist: Tensor | None = None) -> Any:
    """Differentiable :func:`gavision.estimate_absolute_pose` (torch tensors).

    Same arguments, result and values (the forward is that function without autograd),
    plus ``dist`` as in :func:`refine_absolute_pose`. Gradients of ``rotor.components``,
    ``translation`` and ``reprojection_rmse`` reach pixels, world points, weights and
    intrinsics by the implicit function theorem on the cost the final pose minimises:

    * N >= 4 with ``refine``: the LM's sum w rho(r^2) with ``loss`` / ``loss_scale``;
    * N == 3: the exact P3P solution is the zero of the reprojection error, so its
      derivative is that of the l2 cost's optimum (a 6 x 6 system of full rank);
    * ``ransac``: the inlier selection is not differentiated. The returned pose is the
      final refinement on the selected inliers (weights x inlier mask; the robust loss of
      the RANSAC refinement, Cauchy at 1 px, or l2 with ``refine=False``), polished from
      RANSAC's pose to the optimum the gradient describes (equal to RANSAC's own pose to
      the LM tolerance when its inlier set is stable).

    Raises:
        OptionError: ``refine=False`` with N >= 4 and no RANSAC: the initialiser's pose
            (P3P on chosen triplets, or a truncated orthogonal iteration) is not the
            optimum of a cost, so there is no implicit gradient; refine, or differentiate
            by tracing.
    """
    from ..absolute_pose import estimate_absolute_pose as _est, refine_absolute_pose as _ref
    from ..errors import OptionError

    with torch.no_grad():
        cam, _, grad_k = _intrinsics(camera, dist, torch.as_tensor(_detached(points2d)).double())
        kw = {} if weights is None else {"weights": _detached(weights)}
        est = _est(_detached(points2d), _detached(points3d), cam, method=method, refine=refine,
                   ransac=ransac, loss=loss, loss_scale=loss_scale,
                   max_iterations=max_iterations, **kw)
    if not (_requires_grad(points2d, points3d, weights) or grad_k):
        return est
    n = int(est.weights.shape[-1])
    if ransac is None and n == 3:
        from ..status import Status

        keep = (est.status == int(Status.OK)) | (est.status == int(Status.DEGENERATE))
        return _attach_pose(est, points2d, points3d, weights, camera, dist, "l2", 1.0, keep)
    if ransac is None:
        if not refine:
            raise OptionError(
                "refine: the differentiable estimate_absolute_pose needs refine=True for "
                "N >= 4 (the initialiser's pose is not the optimum of a cost)")
        return _attach_pose(est, points2d, points3d, weights, camera, dist, loss, loss_scale)
    floss, fscale = ("cauchy", 1.0) if refine else ("l2", 1.0)
    inl = est.inliers.to(est.translation.dtype)
    wu = inl if weights is None else weights * inl
    with torch.no_grad():
        fit = _ref(_detached(points2d), _detached(points3d), cam,
                   (est.rotor.components, est.translation), weights=_detached(wu),
                   loss=floss, loss_scale=fscale, max_iterations=max_iterations)
    ok = est.success
    q = torch.where(ok[..., None], fit.rotor.components, est.rotor.components)
    est = dataclasses.replace(
        est, rotor=type(est.rotor)(q),
        translation=torch.where(ok[..., None], fit.translation, est.translation),
        reprojection_rmse=torch.where(ok, fit.reprojection_rmse, est.reprojection_rmse))
    return _attach_pose(est, points2d, points3d, wu, camera, dist, floss, fscale, keep=ok)
