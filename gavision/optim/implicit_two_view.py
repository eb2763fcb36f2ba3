"""Gradients of the two-view estimators by the implicit function theorem (torch, lazily).

:func:`gavision.estimate_relative_pose` and :func:`gavision.estimate_homography` solve their
problems in float64 numpy (native or reference). Given torch points that require grad,
they hand over to the functions here, which run that forward without autograd (values
unchanged, except the RANSAC polish below) and attach the derivative of the optimum the
returned model satisfies, as :mod:`gavision.optim.implicit` does for PnP:

    g(theta*, x) = d f / d theta = 0   =>   d theta* / d x = -H^-1 d g / d x,

with H the full Hessian of the cost f (second-order terms included; d backward passes of
the generic :func:`gavision.optim.implicit.implicit_outputs`), solved with a unit diagonal
(:func:`gavision.optim.implicit.scaled_solve`: no absolute regularisation).

* Relative pose: f = sum_i w_i rho(r_i^2), r_i the Sampson error of x2^T E x1 = 0 with
  E = [t]x R on the normalised points (x / z, y / z, 1) (dimensionless: the same at any
  pixel unit), theta = (omega, beta) (5 dof): R <- (I + [omega]x + [omega]x^2 / 2) R0,
  t <- t0 + b1 beta_1 + b2 beta_2 (b1, b2 an orthonormal basis of t0's complement; the
  Sampson error is invariant to |t|, so the chart is exact to second order once the output
  is normalised). Without RANSAC rho is l2 on the valid points (the forward's LM); with
  RANSAC the Cauchy loss at the threshold on the points within ``support`` x threshold of
  RANSAC's model, and the returned pose is that cost's optimum, polished from RANSAC's pose
  by ``lm`` (equal to RANSAC's own refinement to the LM tolerance when its support is
  stable). Pixels reach the normalised points through the camera: (u - c) / f for a
  pinhole, and through the inverse of the distortion map's 2 x 2 Jacobian otherwise.
* Homography: f = sum_i w_i (|x2 - pi(H x1)|^2 + |x1 - pi(H^-1 x2)|^2) in pixels
  (``refine_error="symmetric"``; with ``"forward"`` f = sum_i w_i |x2 - pi(H x1)|^2), written in
  Hartley-normalised coordinates (n = T x, T constant: a chart, the optimum does not depend
  on it) with the pixel weights 1 / s^2 of each image, theta (8 dof) on the sphere
  |H_n| = 1 (the tangent basis of vec H_n). Without RANSAC w = 1 (the forward's LM); with
  RANSAC w = the final inlier mask and the pose is polished by ``lm`` on it.

Differentiable outputs: relative pose ``rotor``, ``translation``, ``essential_matrix``,
``cost``; homography ``matrix`` and ``cost``. Not differentiated: the inlier selection,
``points3d`` and ``depths`` of the relative pose, the intrinsics. Problems whose status is
not OK get a zero gradient. ``refine=False`` (a linear or minimal solver's output, not the
optimum of a cost) raises :class:`gavision.errors.OptionError`.

Devices: the forward is numpy float64 (it moves the points to the host once a call, as the
non-differentiable call does); the backward runs in float64 on the inputs' device and casts
the gradients to the inputs' dtype.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import numpy as np

from .._backend import is_torch
from ..camera import as_camera
from ..errors import OptionError
from ..rotor import Rotor
from ..solvers.fundamental import hartley_normalisation
from ..status import Status
from .implicit import (
    ImplicitProblem,
    _intrinsics,
    _projection_jacobian,
    attach,
    flatten_batch,
    implicit_outputs,
    left_tangent_rotor,
    robust_rho,
    rotor_to_matrix,
    skew,
    tangent_rotation,
    torch,
    wants_grad,
)

__all__ = ["homography_with_grad", "relative_pose_with_grad", "sampson", "wants_grad"]

Tensor = Any


def _detached(x: Any) -> Any:
    return x.detach() if is_torch(x) else x


def _as64(x: Any) -> Any:
    """x detached, as float64 when a floating torch tensor: the forward runs in float64
    anyway, and its float64 model (not one rounded to the inputs' float32) is the optimum
    the backward linearises about."""
    if is_torch(x):
        x = x.detach()
        # float32 only: other dtypes (float16 / bfloat16 refused by name) reach the forward
        return x.to(torch.float64) if x.dtype == torch.float32 else x
    return x


def _dtype_of(*xs: Any) -> Any:
    for x in xs:
        if is_torch(x) and x.is_floating_point():
            return x.dtype
    return torch.float64


def _cast(est: Any, dtype: Any) -> Any:
    """``est`` with every floating tensor field (rotors included) cast to ``dtype``
    (differentiably)."""
    fields = {}
    for f in dataclasses.fields(est):
        v = getattr(est, f.name)
        if isinstance(v, Rotor):
            fields[f.name] = Rotor._unit(v.components.to(dtype))
        elif is_torch(v) and v.is_floating_point():
            fields[f.name] = v.to(dtype)
    return dataclasses.replace(est, **fields)


def _need_refine(refine: bool, what: str) -> None:
    if not refine:
        raise OptionError(
            f"refine: the differentiable {what} needs refine=True (the linear / minimal "
            "solver's model is not the optimum of a cost, so there is no implicit gradient)")


def _homogeneous(p: Tensor) -> Tensor:
    return torch.cat([p, torch.ones_like(p[..., :1])], -1)


def _normalised_points(p: Tensor, camera: Any) -> tuple[Tensor, Tensor]:
    """(x (B, N, 3) float64 with z = 1, differentiable in p; valid (B, N) bool), the points
    the forward solves on (two_view._normalised)."""
    p64 = p.to(torch.float64)
    if camera is None:
        if p64.shape[-1] == 2:
            return _homogeneous(p64), torch.ones(p64.shape[:-1], dtype=torch.bool,
                                                 device=p.device)
        z = p64[..., 2]
        ok = (z > 1e-12 * torch.linalg.vector_norm(p64, dim=-1)).detach()
        x = p64 / torch.where(ok, z, torch.ones_like(z))[..., None]
        x = torch.where(ok[..., None], x, torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64,
                                                       device=p.device))
        return x, ok
    cam = as_camera(camera)
    _, k, _ = _intrinsics(cam, None, p64)
    if not cam.is_distorted:
        xy = torch.stack([(p64[..., 0] - k[2]) / k[0], (p64[..., 1] - k[3]) / k[1]], -1)
        return _homogeneous(xy), torch.ones(p64.shape[:-1], dtype=torch.bool, device=p.device)
    # distorted: x0 = undistort(u) (the forward's), then d x = J^-1 d u with J = d pi / d x
    # at x0 (2 x 2 a point): first-order exact, all the backward differentiates
    x0 = torch.as_tensor(np.asarray(cam.undistort(p64.detach().cpu().numpy()), np.float64),
                         device=p.device)
    ok = torch.isfinite(x0).all(-1)
    x0 = torch.where(ok[..., None], x0, torch.zeros_like(x0))
    _, jm = _projection_jacobian(_homogeneous(x0), k, True, cam.is_rational)
    jd = jm[..., :2]  # z = 1: the first two columns are d pixels / d (x, y)
    du = (p64 - p64.detach())[..., None]
    eye = torch.eye(2, dtype=torch.float64, device=p.device)
    jd = torch.where(ok[..., None, None], jd, eye)
    xy = x0 + torch.linalg.solve(jd, du)[..., 0]
    return _homogeneous(xy), ok


def sampson(E: Tensor, x1: Tensor, x2: Tensor) -> Tensor:
    """Signed Sampson errors (B, N) of x2^T E x1 = 0 (two_view.sampson_errors, in torch)."""
    ex1 = x1 @ E.transpose(-1, -2)
    etx2 = x2 @ E
    c = (x2 * ex1).sum(-1)
    d2 = ex1[..., 0] ** 2 + ex1[..., 1] ** 2 + etx2[..., 0] ** 2 + etx2[..., 1] ** 2
    return c / torch.sqrt(torch.where(d2 > 0, d2, torch.ones_like(d2)))


def _tangent_basis(t: Tensor) -> Tensor:
    """(B, 3, 2): an orthonormal basis of the plane orthogonal to t (B, 3) (unit)."""
    e1 = torch.tensor([1.0, 0.0, 0.0], dtype=t.dtype, device=t.device)
    e2 = torch.tensor([0.0, 1.0, 0.0], dtype=t.dtype, device=t.device)
    ax = torch.where(t[..., :1].abs() < 0.9, e1, e2)
    b1 = torch.linalg.cross(ax, t, dim=-1)
    b1 = b1 / torch.linalg.vector_norm(b1, dim=-1, keepdim=True)
    b2 = torch.linalg.cross(t, b1, dim=-1)
    return torch.stack([b1, b2], -1)


def relative_pose_with_grad(forward: Callable[..., Any], lm: Callable[..., Any],
                            points1: Tensor, points2: Tensor, camera1: Any, camera2: Any, *,
                            ransac: Any, refine: bool, threshold: float,
                            support: float) -> Any:
    """Differentiable :func:`gavision.estimate_relative_pose` (``forward``; module docstring).

    ``lm(R, t, x1, x2, w, loss, scale, iterations) -> (R, t, used)`` is the forward's
    Levenberg-Marquardt on the Sampson error (numpy, normalised points), used to polish the
    RANSAC pose to the optimum the gradient describes; ``threshold`` the RANSAC threshold
    in the forward's units (pixels with a camera), ``support`` the refinement's support in
    thresholds.
    """
    _need_refine(refine, "estimate_relative_pose")
    with torch.no_grad():
        est = forward(_as64(points1), _as64(points2), camera1, camera2,
                      ransac=ransac, refine=refine)
    comps = est.rotor.components
    batch = tuple(comps.shape[:-1])
    n = int(est.inliers.shape[-1])
    d1, d2 = int(points1.shape[-1]), int(points2.shape[-1])
    p1 = flatten_batch(torch.as_tensor(points1), batch, (n, d1))
    p2 = flatten_batch(torch.as_tensor(points2), batch, (n, d2))
    cam1 = None if camera1 is None else as_camera(_detached(camera1))
    cam2 = cam1 if camera2 is None else as_camera(_detached(camera2))
    f = 1.0
    if cam1 is not None and cam2 is not None:  # (camera2 without camera1 was refused)
        f = 0.25 * (abs(cam1.fx) + abs(cam1.fy) + abs(cam2.fx) + abs(cam2.fy))
    with torch.no_grad():
        x1d, ok1 = _normalised_points(p1.detach(), cam1)
        x2d, ok2 = _normalised_points(p2.detach(), cam2)
    valid = ok1 & ok2
    q0 = comps.reshape(-1, 4).detach().to(torch.float64)
    t0 = est.translation.reshape(-1, 3).detach().to(torch.float64)
    ok = (est.status == int(Status.OK)).reshape(-1).to(q0.device)
    # a problem without a usable model keeps its placeholder values and a zero gradient
    t0 = torch.where(ok[:, None], t0, torch.tensor([1.0, 0.0, 0.0], dtype=torch.float64,
                                                   device=t0.device))
    m0 = rotor_to_matrix(q0)
    if ransac is None:
        w = (valid & ok[:, None]).to(torch.float64)
        loss, scale = "l2", 1.0
    else:
        tau_n = float(threshold) / f
        r0 = sampson(skew(t0) @ m0, x1d, x2d).abs()
        w = (valid & ok[:, None] & (r0 <= support * tau_n)).to(torch.float64)
        loss, scale = "cauchy", tau_n
        Rn, tn, _ = lm(m0.cpu().numpy(), t0.cpu().numpy(), x1d.cpu().numpy(),
                       x2d.cpu().numpy(), w.cpu().numpy(), loss, scale, 50)
        Rn = torch.as_tensor(Rn, device=q0.device)
        tn = torch.as_tensor(tn, device=q0.device)
        good = ok & torch.isfinite(Rn).all(-1).all(-1) & torch.isfinite(tn).all(-1)
        m0 = torch.where(good[:, None, None], Rn, m0)
        t0 = torch.where(good[:, None], tn, t0)
        qn = _matrix_to_rotor_like(m0, q0)
        q0 = torch.where(good[:, None], qn, q0)
        m0 = rotor_to_matrix(q0)
    basis = _tangent_basis(t0)

    def pose_at(theta: Tensor) -> tuple[Tensor, Tensor]:
        m = tangent_rotation(theta[:, :3]) @ m0
        t = t0 + (basis @ theta[:, 3:, None])[..., 0]
        return m, t

    def cost(theta: Tensor, p1: Tensor, p2: Tensor) -> Tensor:
        m, t = pose_at(theta)
        x1, _ = _normalised_points(p1, cam1)
        x2, _ = _normalised_points(p2, cam2)
        r = sampson(skew(t) @ m, x1, x2)
        return (w * robust_rho(r * r, loss, scale)).sum()

    def outputs_at(theta: Tensor):
        return left_tangent_rotor(theta[:, :3], q0), t0 + (basis @ theta[:, 3:, None])[..., 0]

    problem = ImplicitProblem(5, (q0, t0), cost, outputs_at)
    q, t = implicit_outputs(problem, p1, p2)
    q = torch.where(ok[:, None], q, q0)
    t = torch.where(ok[:, None], t, t0)
    t = t / torch.linalg.vector_norm(t, dim=-1, keepdim=True)
    E = skew(t) @ rotor_to_matrix(q)
    x1, _ = _normalised_points(p1, cam1)
    x2, _ = _normalised_points(p2, cam2)
    inl = est.inliers.reshape(-1, n).to(q.device)
    r = sampson(E, x1, x2) * f
    ninl = inl.sum(-1).clamp(min=1).to(torch.float64)
    ms = torch.where(inl, r * r, torch.zeros_like(r)).sum(-1) / ninl
    pos = (ms > 0) & ok
    cost_ = torch.sqrt(torch.where(pos, ms, torch.ones_like(ms))) * pos
    like = est.translation
    okb = ok.reshape(batch)

    def out(value: Tensor, traced: Tensor, tail: tuple) -> Tensor:
        traced = traced.reshape(batch + tail).to(like.dtype)
        keep = okb.reshape(batch + (1,) * len(tail))
        return torch.where(keep, attach(value.to(like.dtype), traced), value)

    qv = torch.where(okb[..., None], q0.reshape(batch + (4,)).to(like.dtype), comps)
    tv = torch.where(okb[..., None], t0.reshape(batch + (3,)).to(like.dtype), est.translation)
    Ev = torch.where(okb[..., None, None],
                     (skew(t0) @ m0).reshape(batch + (3, 3)).to(like.dtype),
                     est.essential_matrix)
    return _cast(dataclasses.replace(
        est, rotor=Rotor._unit(out(qv, q, (4,))), translation=out(tv, t, (3,)),
        essential_matrix=out(Ev, E, (3, 3)), cost=out(est.cost, cost_, ())),
        _dtype_of(points1, points2))


def _matrix_to_rotor_like(m: Tensor, q_ref: Tensor) -> Tensor:
    """Unit rotors (B, 4) of rotation matrices m (B, 3, 3) (Shepperd: the largest of the
    four candidate components), signed like q_ref (B, 4)."""
    tr = m[:, 0, 0] + m[:, 1, 1] + m[:, 2, 2]
    # Hamilton (w, x, y, z) candidates, then (s, b) = (w, -x, -y, -z)
    cands = torch.stack([
        torch.stack([1 + tr, m[:, 2, 1] - m[:, 1, 2], m[:, 0, 2] - m[:, 2, 0],
                     m[:, 1, 0] - m[:, 0, 1]], -1),
        torch.stack([m[:, 2, 1] - m[:, 1, 2], 1 + 2 * m[:, 0, 0] - tr, m[:, 0, 1] + m[:, 1, 0],
                     m[:, 0, 2] + m[:, 2, 0]], -1),
        torch.stack([m[:, 0, 2] - m[:, 2, 0], m[:, 0, 1] + m[:, 1, 0], 1 + 2 * m[:, 1, 1] - tr,
                     m[:, 1, 2] + m[:, 2, 1]], -1),
        torch.stack([m[:, 1, 0] - m[:, 0, 1], m[:, 0, 2] + m[:, 2, 0], m[:, 1, 2] + m[:, 2, 1],
                     1 + 2 * m[:, 2, 2] - tr], -1),
    ], 1)  # (B, 4, 4)
    norms = torch.linalg.vector_norm(cands, dim=-1)
    k = norms.argmax(-1)
    h = cands[torch.arange(m.shape[0], device=m.device), k]
    h = h / torch.linalg.vector_norm(h, dim=-1, keepdim=True)
    q = h * torch.tensor([1.0, -1.0, -1.0, -1.0], dtype=m.dtype, device=m.device)
    sign = torch.where((q * q_ref).sum(-1, keepdim=True) < 0, -1.0, 1.0).to(m.dtype)
    return q * sign


def _tangent_of_sphere(h: Tensor) -> Tensor:
    """(B, 9, 8): an orthonormal basis of the complement of the unit vectors h (B, 9)."""
    eye = torch.eye(9, dtype=h.dtype, device=h.device)
    _, v = torch.linalg.eigh(eye - h[:, :, None] * h[:, None, :])
    return v[..., 1:]  # eigenvalues (0, 1, ..., 1): drop h itself


def _transfer(Hm: Tensor, n1: Tensor, n2: Tensor) -> tuple[Tensor, Tensor]:
    """(|x2 - pi(H x1)|^2, |x1 - pi(H^-1 x2)|^2) (B, N) for points (B, N, 2)."""
    f = _homogeneous(n1) @ Hm.transpose(-1, -2)
    b = _homogeneous(n2) @ torch.linalg.inv(Hm).transpose(-1, -2)
    fz = torch.where(f[..., 2].abs() > 0, f[..., 2], torch.ones_like(f[..., 2]))
    bz = torch.where(b[..., 2].abs() > 0, b[..., 2], torch.ones_like(b[..., 2]))
    rf = f[..., :2] / fz[..., None] - n2
    rb = b[..., :2] / bz[..., None] - n1
    return (rf * rf).sum(-1), (rb * rb).sum(-1)


def homography_with_grad(forward: Callable[..., Any], lm: Callable[..., Any], points1: Tensor,
                         points2: Tensor, *, ransac: Any, refine: bool, symmetric: bool = True) -> Any:
    """Differentiable :func:`gavision.estimate_homography` (``forward``; module docstring).

    ``lm(H, p1, p2, w, iterations, symmetric) -> H`` is the forward's LM on the transfer
    error (numpy pixels), used to polish RANSAC's model on its inliers. ``symmetric=False``
    (``refine_error="forward"``): the cost is sum_i w_i |x2 - pi(H x1)|^2 alone (the
    backward terms get weight 0 in f, its Hessian and ``cost``, the RMS over the inliers of
    that error per point), the optimum the forward-transfer LM returns.
    """
    _need_refine(refine, "estimate_homography")
    with torch.no_grad():
        est = forward(_as64(points1), _as64(points2), ransac=ransac, refine=refine,
                      refine_error="symmetric" if symmetric else "forward")
    batch = tuple(est.matrix.shape[:-2])
    n = int(est.inliers.shape[-1])
    p1 = flatten_batch(torch.as_tensor(points1), batch, (n, 2))
    p2 = flatten_batch(torch.as_tensor(points2), batch, (n, 2))
    dev = p1.device
    H0 = est.matrix.reshape(-1, 3, 3).detach().to(torch.float64)
    ok = (est.status == int(Status.OK)).reshape(-1).to(dev)
    inl = est.inliers.reshape(-1, n).to(dev)
    w = (inl if ransac is not None else torch.ones_like(inl)) & ok[:, None]
    w = w.to(torch.float64)
    a1 = p1.detach().to(torch.float64).cpu().numpy()
    a2 = p2.detach().to(torch.float64).cpu().numpy()
    wn = w.cpu().numpy()
    if ransac is not None:
        Hn = torch.as_tensor(lm(H0.cpu().numpy(), a1, a2, wn, 50, symmetric), device=dev)
        good = ok & torch.isfinite(Hn).all(-1).all(-1)
        Hn = Hn / torch.where(Hn[:, 2:, 2:].abs() > 1e-8, Hn[:, 2:, 2:],
                              torch.ones_like(Hn[:, 2:, 2:]))
        H0 = torch.where(good[:, None, None], Hn, H0)
    T1 = torch.as_tensor(hartley_normalisation(a1, wn), device=dev)
    T2 = torch.as_tensor(hartley_normalisation(a2, wn), device=dev)
    s1, s2 = T1[:, 0, 0], T2[:, 0, 0]
    Hn0 = T2 @ H0 @ torch.linalg.inv(T1)
    Hn0 = Hn0 / torch.linalg.matrix_norm(Hn0)[:, None, None]
    P = _tangent_of_sphere(Hn0.reshape(-1, 9))
    T2i = torch.linalg.inv(T2)

    def normalised(p: Tensor, T: Tensor) -> Tensor:
        return p.to(torch.float64) * T[:, None, 0, 0, None] + T[:, None, :2, 2]

    def hn_at(theta: Tensor) -> Tensor:
        return Hn0 + (P @ theta[:, :, None]).reshape(-1, 3, 3)

    def cost(theta: Tensor, p1: Tensor, p2: Tensor) -> Tensor:
        ef, eb = _transfer(hn_at(theta), normalised(p1, T1), normalised(p2, T2))
        back = eb / (s1 * s1)[:, None] if symmetric else torch.zeros_like(eb)
        return (w * (ef / (s2 * s2)[:, None] + back)).sum()

    def pixels(hn: Tensor) -> Tensor:
        hp = T2i @ hn @ T1
        h22 = hp[:, 2:, 2:]
        big = h22.abs() > 1e-8 * torch.linalg.matrix_norm(hp)[:, None, None]
        return hp / torch.where(big, h22, torch.ones_like(h22))

    problem = ImplicitProblem(8, (pixels(Hn0),), cost, lambda th: (pixels(hn_at(th)),))
    (H,) = implicit_outputs(problem, p1, p2)
    H = torch.where(ok[:, None, None], H, H0)
    ef, eb = _transfer(H, p1.to(torch.float64), p2.to(torch.float64))
    ninl = inl.sum(-1).clamp(min=1).to(torch.float64)
    ms = (torch.where(inl, ef + eb, torch.zeros_like(ef)).sum(-1) / (2.0 * ninl) if symmetric
          else torch.where(inl, ef, torch.zeros_like(ef)).sum(-1) / ninl)
    pos = (ms > 0) & ok
    cost_ = torch.sqrt(torch.where(pos, ms, torch.ones_like(ms))) * pos
    like = est.matrix
    okb = ok.reshape(batch)
    Hv = torch.where(okb[..., None, None], H0.reshape(batch + (3, 3)).to(like.dtype), like)
    Ht = H.reshape(batch + (3, 3)).to(like.dtype)
    return _cast(dataclasses.replace(
        est, matrix=torch.where(okb[..., None, None], attach(Hv, Ht), Hv),
        cost=torch.where(okb, attach(est.cost, cost_.reshape(batch).to(like.dtype)), est.cost)),
        _dtype_of(points1, points2))
