"""Differentiable 3D-3D registration: rotation, rigid and similarity fits, IRLS refinement.

Closed forms (:func:`estimate_rotation`, :func:`estimate_rigid`): the forward pass is the
public estimator run without autograd (native / fast path, values unchanged); the gradient
goes through the weighted moments (means, H = sum w (src - mean)(dst - mean)^T,
G_a = sum w |src - mean|^2, a few traced O(N) torch operations) and
:class:`_TopEigenvector`, the analytic derivative of the top eigenvector psi of Horn's
K(H) in the rotor basis (as roma's ``special_procrustes`` differentiates its SVD):

    d psi = (lambda_1 I - K)^+ dK psi,       d lambda_1 = psi^T dK psi,

with the pseudo-inverse restricted to psi's orthogonal complement and regularised,
gap / (gap^2 + eps^2) (:func:`gavision.autograd._ops.regularised_solve`): at 180 degrees
nothing is special (K has no singularity there), and a zero eigengap (collinear points,
``conditioning`` = 0, status DEGENERATE) gives a finite gradient rather than NaN.
Then s = lambda_1 / G_a (similarity) and t = mean(dst) - s R mean(src) R~.

:func:`refine_rigid` (robust IRLS): the implicit function theorem on
f = sum w rho(|dst - (s R src R~ + t)|^2) at the returned optimum (see
:mod:`gavision.autograd._implicit`).
"""

from __future__ import annotations

from typing import Any

import torch

from ._implicit import ImplicitProblem, implicit_outputs
from ._ops import (
    attach,
    flatten_batch,
    horn_rotor_basis,
    left_tangent_rotor,
    regularised_solve,
    robust_rho,
    robust_weight,
    rotor_to_matrix,
    solve_rel,
    tangent_rotation,
)

Tensor = torch.Tensor


class _TopEigenvector(torch.autograd.Function):
    """(H (B, 3, 3), psi (B, 4) the forward's unit rotor) -> (psi, lambda_1 = psi^T K psi)."""

    @staticmethod
    def forward(ctx: Any, h: Tensor, psi: Tensor) -> Any:
        k = horn_rotor_basis(h)
        lam = torch.einsum("bi,bij,bj->b", psi, k, psi)
        ctx.save_for_backward(h, psi, lam)
        return psi.clone(), lam

    @staticmethod
    def backward(ctx: Any, g_psi: Tensor | None, g_lam: Tensor | None) -> Any:
        h, psi, lam = ctx.saved_tensors
        k = horn_rotor_basis(h)
        b = int(psi.shape[0])
        eye = torch.eye(4, dtype=h.dtype, device=h.device)
        outer = psi[:, :, None] * psi[:, None, :]
        grad_k = torch.zeros_like(k)
        if g_psi is not None:
            proj = eye - outer
            rhs = (proj @ g_psi[:, :, None])[..., 0]
            # lambda_1 I - K is positive semi-definite with psi in its null space; lifting psi
            # by the spectral scale leaves the other eigenpairs (the gaps) untouched
            scale = torch.linalg.matrix_norm(k).reshape(b, 1, 1)
            scale = torch.where(scale > 0, scale, torch.ones_like(scale))
            a = lam[:, None, None] * eye - k + scale * outer
            m = regularised_solve(a, rhs, solve_rel(h.dtype))
            m = (proj @ m[:, :, None])[..., 0]
            mk = m[:, :, None] * psi[:, None, :]
            grad_k = grad_k + 0.5 * (mk + mk.transpose(1, 2))
        if g_lam is not None:
            grad_k = grad_k + g_lam[:, None, None] * outer
        with torch.enable_grad():
            hh = h.detach().requires_grad_(True)
            (grad_h,) = torch.autograd.grad(horn_rotor_basis(hh), hh, grad_k)
        return grad_h, None


def _requires_grad(*xs: Any) -> bool:
    return any(isinstance(x, Tensor) and x.requires_grad for x in xs)


def _detached(x: Any) -> Any:
    return x.detach() if isinstance(x, Tensor) else x


def _flat_inputs(src: Tensor, dst: Tensor, weights: Any, batch: tuple):
    n = int(src.shape[-2])
    a = flatten_batch(src, batch, (n, 3))
    b = flatten_batch(dst.to(src.dtype), batch, (n, 3))
    if weights is None:
        w = torch.ones(a.shape[:-1], dtype=a.dtype, device=a.device)
    else:
        w = flatten_batch(torch.as_tensor(weights, dtype=a.dtype, device=a.device), batch, (n,))
    return a, b, w


def _moments(a: Tensor, b: Tensor, w: Tensor, center: bool):
    wsum = w.sum(-1)
    safe = torch.where(wsum > 0, wsum, torch.ones_like(wsum))
    if center:
        ma = (w[..., None] * a).sum(-2) / safe[:, None]
        mb = (w[..., None] * b).sum(-2) / safe[:, None]
        a = a - ma[:, None, :]
        b = b - mb[:, None, :]
    else:
        ma = mb = None
    h = torch.einsum("bn,bni,bnj->bij", w, a, b)
    ga = (w[..., None] * a * a).sum((-1, -2))
    return h, ga, ma, mb, wsum


def _rmse(a: Tensor, b: Tensor, w: Tensor, q: Tensor, t: Tensor | None, s: Tensor | None,
          wsum: Tensor) -> Tensor:
    pred = a @ rotor_to_matrix(q).transpose(-1, -2)
    if s is not None:
        pred = pred * s[:, None, None]
    if t is not None:
        pred = pred + t[:, None, :]
    ms = (w * ((b - pred) ** 2).sum(-1)).sum(-1) / torch.where(wsum > 0, wsum, torch.ones_like(wsum))
    pos = ms > 0
    return torch.sqrt(torch.where(pos, ms, torch.ones_like(ms))) * pos


def _closed_form_grad(est: Any, src: Tensor, dst: Tensor, weights: Any, center: bool,
                      scale: bool, weights_used: Any = None) -> dict:
    """The differentiable fields of a closed-form estimate ``est`` (values unchanged)."""
    comps = est.rotor.components
    batch = tuple(comps.shape[:-1])
    a, b, w = _flat_inputs(src, dst, weights if weights_used is None else weights_used, batch)
    h, ga, ma, mb, wsum = _moments(a, b, w, center)
    psi = comps.reshape(-1, 4).detach().to(a.dtype)
    q, lam = _TopEigenvector.apply(h, psi)
    ok = _differentiable(est.status).reshape(-1)
    out: dict = {}
    s = None
    if center:
        if scale:
            s = lam / torch.where(ga > 0, ga, torch.ones_like(ga))
            s = torch.where(ga > 0, s, torch.ones_like(s))
        rm = (ma[:, None, :] @ rotor_to_matrix(q).transpose(-1, -2))[:, 0]
        t = mb - (rm if s is None else s[:, None] * rm)
        out["translation"] = attach(est.translation, t.reshape(batch + (3,)))
        if s is not None:
            out["scale"] = attach(est.scale, s.reshape(batch))
    else:
        t = None
    rm_ = _rmse(a - ma[:, None, :] if center else a, b - mb[:, None, :] if center else b,
                w, q, None, s, wsum)
    out["rmse"] = attach(est.rmse, rm_.reshape(batch))
    q = torch.where(ok[:, None], q, psi)
    from ..rotor import Rotor

    out["rotor"] = Rotor(q.reshape(batch + (4,)))
    if "translation" in out:
        out["translation"] = torch.where(ok.reshape(batch + (1,)), out["translation"],
                                         est.translation)
    return out


def _replace(est: Any, fields: dict) -> Any:
    import dataclasses

    return dataclasses.replace(est, **fields)


def estimate_rotation(src: Tensor, dst: Tensor, weights: Tensor | None = None, *,
                      method: str = "lsq", ransac: Any = None) -> Any:
    """Differentiable :func:`gavision.estimate_rotation` (torch tensors).

    dst_i ~ R src_i R~ in the weighted least-squares sense; the same arguments, result
    and failure rules as :func:`gavision.estimate_rotation` (same values: the forward is
    that function, run without autograd). Gradients of ``rotor.components`` and ``rmse``
    reach ``src`` (..., N, 3), ``dst`` (..., N, 3) and ``weights`` (..., N) through the
    analytic derivative of Horn's top eigenvector (module docstring). With ``ransac``, the
    inlier selection is not differentiated: the gradient is that of the weighted fit on the
    selected inliers (weights x inlier mask), which the returned rotor solves.
    ``method="reciprocal"`` (three exact pairs) is an explicit formula: differentiate it
    by tracing, with :func:`gavision.estimate_rotation` on tensors that require grad.
    """
    from ..registration import estimate_rotation as _est

    if method != "lsq":
        from ..errors import OptionError

        raise OptionError("method: the differentiable rotation fit supports 'lsq' only, "
                          f"got {method!r}")
    with torch.no_grad():
        est = _est(_detached(src), _detached(dst), _detached(weights), ransac=ransac)
    if not _requires_grad(src, dst, weights):
        return est
    if ransac is not None:
        wu = est.weights if weights is None else weights * est.inliers.to(est.weights.dtype)
        est = _refit_closed(est, src, dst, wu, center=False, scale=False)
        fields = _closed_form_grad(est, src, dst, None, False, False, weights_used=wu)
    else:
        fields = _closed_form_grad(est, src, dst, weights, False, False)
    return _replace(est, fields)


def estimate_rigid(src: Tensor, dst: Tensor, weights: Tensor | None = None, *,
                   scale: bool = False, ransac: Any = None) -> Any:
    """Differentiable :func:`gavision.estimate_rigid` (torch tensors).

    dst_i ~ s R src_i R~ + t (least squares, Umeyama scale when ``scale``); arguments,
    result and failure rules are those of :func:`gavision.estimate_rigid`, and so are the
    values (the forward is that function run without autograd). Gradients of
    ``rotor.components``, ``translation``, ``scale`` and ``rmse`` reach ``src``, ``dst``
    and ``weights`` (analytic eigenvector derivative, module docstring); problems that did
    not succeed get a zero gradient in rotor and translation except DEGENERATE ones, whose
    gradient is finite (regularised) and flagged by ``conditioning``. With ``ransac`` the
    inlier selection is not differentiated: the returned pose is the weighted fit on the
    selected inliers and its gradient is that fit's.
    """
    from ..registration import estimate_rigid as _est

    with torch.no_grad():
        est = _est(_detached(src), _detached(dst), _detached(weights), scale=scale,
                   ransac=ransac)
    if not _requires_grad(src, dst, weights):
        return est
    if ransac is not None:
        wu = est.weights if weights is None else weights * est.inliers.to(est.weights.dtype)
        est = _refit_closed(est, src, dst, wu, center=True, scale=scale)
        fields = _closed_form_grad(est, src, dst, None, True, scale, weights_used=wu)
    else:
        fields = _closed_form_grad(est, src, dst, weights, True, scale)
    return _replace(est, fields)


def _refit_closed(est: Any, src: Tensor, dst: Tensor, wu: Any, center: bool,
                  scale: bool) -> Any:
    """RANSAC's result with its pose replaced by the weighted fit on its inliers (the model
    the gradient describes; equal to RANSAC's final refit when the inlier set is stable)."""
    from ..registration import estimate_rigid as _rig, estimate_rotation as _rot

    with torch.no_grad():
        if center:
            fit = _rig(_detached(src), _detached(dst), _detached(wu), scale=scale)
        else:
            fit = _rot(_detached(src), _detached(dst), _detached(wu))
    ok = est.success
    q = torch.where(ok[..., None], fit.rotor.components, est.rotor.components)
    fields: dict = {"rotor": type(est.rotor)(q),
                    "rmse": torch.where(ok, fit.rmse, est.rmse)}
    if center:
        fields["translation"] = torch.where(ok[..., None], fit.translation, est.translation)
        fields["scale"] = torch.where(ok, fit.scale, est.scale)
    return _replace(est, fields)


def refine_rigid(src: Tensor, dst: Tensor, init: Any = None, weights: Tensor | None = None,
                 *, loss: str = "cauchy", loss_scale: float = 1.0, scale: bool = False,
                 max_iterations: int = 50, tolerance: float | None = None) -> Any:
    """Differentiable :func:`gavision.refine_rigid` (torch tensors).

    The forward is :func:`gavision.refine_rigid` without autograd (same arguments, result
    and values). Gradients of ``rotor.components``, ``translation``, ``scale`` and
    ``rmse`` reach ``src``, ``dst`` and ``weights`` by the implicit function theorem on
    f(R, t, s) = sum w rho(|dst - (s R src R~ + t)|^2) at the returned optimum, the pose
    in its tangent space (R <- exp(-I w / 2) R, t <- t + dt, s <- s (1 + sigma)):
    d theta / d x = -H^-1 d g / d x. Exact at the optimum; a problem stopped by
    ``max_iterations`` (NO_CONVERGENCE) gets the gradient of the optimum it approached.
    The initial estimate ``init`` is not differentiated (the optimum does not depend on it).
    """
    from ..registration import refine_rigid as _ref

    init_d = init
    if init is not None:
        init_d = _replace(init, {"rotor": type(init.rotor)(_detached(init.rotor.components)),
                                 "translation": _detached(init.translation),
                                 "scale": _detached(init.scale)})
    with torch.no_grad():
        est = _ref(_detached(src), _detached(dst), init_d, _detached(weights), loss=loss,
                   loss_scale=loss_scale, scale=scale, max_iterations=max_iterations,
                   tolerance=tolerance)
    if not _requires_grad(src, dst, weights):
        return est
    comps = est.rotor.components
    batch = tuple(comps.shape[:-1])
    a, b, w = _flat_inputs(src, dst, weights, batch)
    q0 = comps.reshape(-1, 4).detach()
    t0 = est.translation.reshape(-1, 3).detach()
    s0 = est.scale.reshape(-1).detach()
    m0 = rotor_to_matrix(q0)
    dim = 7 if scale else 6
    loss_s = float(loss_scale)

    def pose_at(theta: Tensor):
        m = tangent_rotation(theta[:, :3]) @ m0
        t = t0 + theta[:, 3:6]
        s = s0 * (1.0 + theta[:, 6]) if scale else s0
        return m, t, s

    def cost(theta: Tensor, a: Tensor, b: Tensor, w: Tensor) -> Tensor:
        m, t, s = pose_at(theta)
        pred = s[:, None, None] * (a @ m.transpose(-1, -2)) + t[:, None, :]
        sq = ((b - pred) ** 2).sum(-1)
        return (w * robust_rho(sq, loss, loss_s)).sum()

    def outputs_at(theta: Tensor):
        q = left_tangent_rotor(theta[:, :3], q0)
        s = s0 * (1.0 + theta[:, 6]) if scale else s0 + 0.0 * theta[:, 0]
        return q, t0 + theta[:, 3:6], s

    problem = ImplicitProblem(dim, (q0, t0, s0), cost, outputs_at)
    q, t, s = implicit_outputs(problem, a, b, w)
    ok = _differentiable(est.status, converged=False).reshape(-1)
    q = torch.where(ok[:, None], q, q0)
    t = torch.where(ok[:, None], t, t0)
    s = torch.where(ok, s, s0)
    # rmse as the forward reports it: with the final weights prior x rho'(r^2)
    pred = s[:, None, None] * (a @ rotor_to_matrix(q).transpose(-1, -2)) + t[:, None, :]
    sq = ((b - pred) ** 2).sum(-1)
    wf = w * robust_weight(sq, loss, loss_s)
    wsum = wf.sum(-1)
    ms = (wf * sq).sum(-1) / torch.where(wsum > 0, wsum, torch.ones_like(wsum))
    pos = ms > 0
    rm_ = torch.sqrt(torch.where(pos, ms, torch.ones_like(ms))) * pos
    from ..rotor import Rotor

    fields = {
        "rotor": Rotor(q.reshape(batch + (4,))),
        "translation": t.reshape(batch + (3,)),
        "scale": s.reshape(batch) if scale else est.scale,
        "rmse": attach(est.rmse, rm_.reshape(batch)),
    }
    return _replace(est, fields)


def _differentiable(status: Tensor, converged: bool = True) -> Tensor:
    """Problems whose gradient is kept: OK and DEGENERATE (finite, regularised, flagged),
    and NO_CONVERGENCE unless ``converged`` (the iterate is close to the optimum). Others
    (too few points or inliers, non-finite) hold placeholder values: zero gradient."""
    from ..status import Status

    keep = (status == int(Status.OK)) | (status == int(Status.DEGENERATE))
    if not converged:
        keep = keep | (status == int(Status.NO_CONVERGENCE))
    return keep
