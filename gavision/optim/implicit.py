"""Gradients of estimators without tracing their forward pass (torch, imported lazily).

The public entry points call :func:`wants_grad` on their inputs; where a torch tensor
requires grad, they run their own forward without autograd (native / fast path, values
unchanged) and hand the estimate to one of the ``*_with_grad`` functions here, which attach
an analytic backward:

* closed forms (rotation, rigid, similarity): the derivative of the top eigenvector psi of
  Horn's K(H) in the rotor basis (as roma's ``special_procrustes`` differentiates its SVD),

      d psi = (lambda_1 I - K)^+ dK psi,       d lambda_1 = psi^T dK psi,

  with the pseudo-inverse restricted to psi's complement and regularised,
  gap / (gap^2 + eps^2): at 180 degrees nothing is special (K has no singularity there) and
  a zero eigengap (collinear points, ``conditioning`` 0, DEGENERATE) gives a finite
  gradient, never NaN. One autograd node over the points (:func:`_closed_form_function`):
  the forward records nothing, the backward recomputes the weighted moments (means,
  H = sum w (src - mean)(dst - mean)^T, G_a), takes their cotangents through psi, lambda_1,
  s = lambda_1 / G_a and t = mean(dst) - s R mean(src) R~ on (B,)-sized tensors, and
  reaches the points and weights by a few batched products (closed form); the rmse by the
  envelope theorem.
* iterative optima (``refine_rigid``, ``refine_absolute_pose``, the LM of
  ``estimate_absolute_pose``, the exact P3P for N = 3): the implicit function theorem. At
  the optimum g(theta*, x) = d f / d theta = 0, so

      d theta* / d x = -H^-1 d g / d x,        H = d g / d theta (the full Hessian of f),

  with theta the pose's tangent (R <- exp(-I w / 2) R, t <- t + dt, s <- s (1 + sigma)) at
  the solution and f the cost the forward minimised, a small pure-torch function of the
  inputs (pixels, world points, weights, intrinsics fx fy cx cy and distortion). Backward,
  for an output cotangent y: y_theta = (d outputs / d theta)^T y, v = H^-1 y_theta,
  x_bar = -(d g / d x)^T v; H from d backward passes over the cost's double-backward graph
  (the problems of a batch are independent, so one pass gives one row of every problem's
  H), inverted by the same regularised eigen-solve (a singular H gives a finite gradient).
  Exact at an exact optimum; where the forward stopped on a tolerance the gradient carries
  an error of the order of that tolerance. The pinhole PnP (no distortion) skips the
  double-backward graph: its full Hessian is closed form (:func:`_pinhole_hessian`) and one
  reverse pass over the traced gradient gives x_bar (:func:`_pinhole_implicit`).
* RANSAC: the inlier selection is not differentiated; the gradient is that of the final
  fit on the selected inliers (weights x inlier mask), which the returned pose is.

Scale: every backward works in the units the forward normalises to. The closed forms take
moments of points shifted by their first point (exact by Sterbenz at any offset; the sums
then carry only the cancellation of the mean's distance from that point, never of the
offset) and solve the eigenvector system in units of |K|_F (a power of two), in float64; the implicit costs are written in x_n = (x - centroid) / L (L a power of
two nearest the rms spread, :func:`scene_frame`) and their Hessians are solved with a unit
diagonal (:func:`scaled_solve`), so the regularisation is dimensionless and the gradients
are those of the metre scene rescaled, exactly, at any unit. Where the forward's translation
carries the rounding of a large |t|, one Gauss-Newton step polishes it before the
linearisation (:func:`_polish_translation`, PnP; IRLS steps for ``refine_rigid``).

Devices: nothing here moves data to the host or synchronises (tests/test_torch_host_sync.py
records every backward's synchronisations without a GPU: none) except reading a tensor K
(``camera``, four numbers, once a call: :func:`_intrinsics`); per-call constants are built
on the inputs' device; there are no per-problem Python loops.

The forward passes are callables handed in by the entry points (this module sits below
them and imports none of them).
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from .._backend import is_torch
from ..camera import _DIST_NAMES, Camera, _parse_dist, as_camera
from ..errors import OptionError
from ..kernels.tuning import PNP_DEFAULT_THRESHOLD, PNP_FINAL_SCALE_RATIO
from ..rotor import Rotor
from ..status import Status


class _Torch:
    """torch, imported on first use (it is an optional dependency)."""

    def __getattr__(self, name: str) -> Any:
        import torch as _t

        return getattr(_t, name)


torch = _Torch()
Tensor = Any


def wants_grad(*xs: Any) -> bool:
    """True when any argument is a torch tensor that requires grad (no torch import).

    Raises:
        OptionError: an argument is a ``torch.func.vmap`` batched tensor. The estimators
            are batched already (leading axes of any shape) and take data-dependent
            decisions per problem (convergence, RANSAC), which vmap cannot trace: stack
            the problems on a leading axis instead.
    """
    grad = False
    for x in xs:
        if is_torch(x):
            if torch._C._functorch.is_batchedtensor(x):
                raise OptionError(
                    "torch.func.vmap is not supported by gavision's estimators: they are "
                    "batched already; stack the problems on a leading axis instead")
            grad = grad or x.requires_grad
    return grad



def num_points(points: Any) -> int:
    """N of an (..., N, k) array, tensor or nested list (0 if it has fewer than 2 axes)."""
    shape = np.shape(points)
    return int(shape[-2]) if len(shape) >= 2 else 0


def rotor_to_matrix(q: Tensor) -> Tensor:
    """Rotation matrices (..., 3, 3) of unit rotors q (..., 4) = (s, b23, b31, b12).

    The Hamilton quaternion of the same rotation is (s, -b23, -b31, -b12) (docs/conventions.md).
    """
    w, x, y, z = q[..., 0], -q[..., 1], -q[..., 2], -q[..., 3]
    rows = [
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
    ]
    return torch.stack(rows, dim=-1).reshape(q.shape[:-1] + (3, 3))


def skew(v: Tensor) -> Tensor:
    """[v]x (..., 3, 3) with [v]x p = v x p."""
    z = torch.zeros_like(v[..., 0])
    return torch.stack(
        [z, -v[..., 2], v[..., 1], v[..., 2], z, -v[..., 0], -v[..., 1], v[..., 0], z], dim=-1
    ).reshape(v.shape[:-1] + (3, 3))


def tangent_rotation(omega: Tensor) -> Tensor:
    """I + [w]x + [w]x^2 / 2: the rotation by the rotation vector w, exact to second
    order at w = 0 (all the implicit backward needs: it is only evaluated at w = 0, where
    the first and second derivatives of Rodrigues' formula are these)."""
    s = skew(omega)
    eye = torch.eye(3, dtype=omega.dtype, device=omega.device)
    return eye + s + 0.5 * (s @ s)


def left_tangent_rotor(omega: Tensor, q: Tensor) -> Tensor:
    """exp(-I w / 2) q to first order in w: (1 - I w / 2) q (rotor product).

    With psi = w0 + I v the even product is (w1 w2 - v1.v2) + I (w1 v2 + w2 v1 - v1 x v2).
    """
    v1 = -0.5 * omega
    s2, v2 = q[..., :1], q[..., 1:]
    s = s2 - (v1 * v2).sum(-1, keepdim=True)
    v = v2 + s2 * v1 - torch.linalg.cross(v1, v2, dim=-1)
    return torch.cat([s, v], dim=-1)


_D = (1.0, -1.0, -1.0, -1.0)


def horn_rotor_basis(h: Tensor) -> Tensor:
    """Horn's K(H) (..., 4, 4) in the rotor basis (s, b23, b31, b12): D K D with
    D = diag(1, -1, -1, -1). H = sum w src dst^T (..., 3, 3); the top eigenvector is the rotor
    R maximising sum w dst . (R src R~), its eigenvalue the maximum."""
    sxx, sxy, sxz = h[..., 0, 0], h[..., 0, 1], h[..., 0, 2]
    syx, syy, syz = h[..., 1, 0], h[..., 1, 1], h[..., 1, 2]
    szx, szy, szz = h[..., 2, 0], h[..., 2, 1], h[..., 2, 2]
    # off-diagonal entries of row/column 0 change sign under D; the rest do not
    k01, k02, k03 = -(syz - szy), -(szx - sxz), -(sxy - syx)
    k12, k13, k23 = sxy + syx, szx + sxz, syz + szy
    k00 = sxx + syy + szz
    k11 = sxx - syy - szz
    k22 = syy - sxx - szz
    k33 = szz - sxx - syy
    return torch.stack(
        [k00, k01, k02, k03, k01, k11, k12, k13, k02, k12, k22, k23, k03, k13, k23, k33], dim=-1
    ).reshape(h.shape[:-2] + (4, 4))


def regularised_solve(h: Tensor, rhs: Tensor, rel: float) -> Tensor:
    """x = sum_k mu_k / (mu_k^2 + eps^2) (v_k . rhs) v_k for symmetric h (B, d, d) = V mu V^T.

    The inverse where h is well conditioned (relative change (eps / mu)^2), a smooth
    pseudo-inverse where an eigenvalue vanishes (a zero eigenvalue contributes nothing), so
    a degenerate problem gets a finite gradient instead of NaN. eps = rel * max |mu|.
    """
    h = 0.5 * (h + h.transpose(-1, -2))
    mu, v = torch.linalg.eigh(h)
    big = mu.abs().amax(dim=-1, keepdim=True)
    e = rel * torch.where(big > 0, big, torch.ones_like(big))
    inv = mu / (mu * mu + e * e)
    c = (v.transpose(-1, -2) @ rhs[..., None])[..., 0] * inv
    return (v @ c[..., None])[..., 0]


def scaled_solve(h: Tensor, rhs: Tensor, dtype: Any) -> Tensor:
    """:func:`regularised_solve` of h x = rhs made invariant to the units of each
    coordinate: with D = diag |h| (1 where 0), x = D^-1/2 solve(D^-1/2 h D^-1/2, D^-1/2 rhs),
    the scaled matrix having a unit diagonal whatever the scene's unit (so the relative
    regularisation :func:`solve_rel` of ``dtype``, the inputs' dtype, is dimensionless: no
    absolute or scene-dependent constant). Runs in float64 (d x d per problem, small)."""
    h64, r64 = h.to(torch.float64), rhs.to(torch.float64)
    d = torch.diagonal(h64, dim1=-2, dim2=-1).abs()
    d = torch.where(d > 0, d, torch.ones_like(d))
    si = torch.rsqrt(d)
    hn = h64 * si[..., :, None] * si[..., None, :]
    x = regularised_solve(hn, r64 * si, solve_rel(dtype)) * si
    # a problem whose Hessian is not finite (placeholder values of a failed problem, masked
    # out of the outputs) contributes nothing, rather than NaN through shared inputs
    x = torch.where(torch.isfinite(x).all(-1, keepdim=True), x, torch.zeros_like(x))
    return x.to(rhs.dtype)


def solve_rel(dtype: Any) -> float:
    """Relative regularisation of the implicit solves (of the unit-diagonal scaled
    Hessian): far below the gradient's own accuracy in the dtype of the inputs."""
    return 1e-10 if dtype == torch.float64 else 1e-6


def _scale_of(scale: Any) -> Any:
    """The loss scale as a float, or a tensor broadcasting against (B, N) (one per problem)."""
    return scale[:, None] if is_torch(scale) else float(scale)


def robust_rho(sq: Tensor, loss: str, scale: Any) -> Tensor:
    """rho(r^2) of :mod:`gavision.losses`, written so that its first and second
    derivatives are finite everywhere (no sqrt of 0 on the branch that is not taken).
    ``scale``: a float or a (B,) tensor (one per problem, e.g. in normalised units)."""
    c = _scale_of(scale)
    c2 = c * c
    if loss == "l2":
        return sq
    if loss == "huber":
        outer = sq > c2
        r = torch.sqrt(torch.where(outer, sq, torch.ones_like(sq) * c2))
        return torch.where(outer, 2.0 * c * r - c2, sq)
    if loss == "cauchy":
        return c2 * torch.log1p(sq / c2)
    raise ValueError(loss)


def robust_weight(sq: Tensor, loss: str, scale: Any) -> Tensor:
    """IRLS weight rho'(r^2) of :mod:`gavision.losses`, with finite derivatives."""
    c = _scale_of(scale)
    c2 = c * c
    if loss == "l2":
        return torch.ones_like(sq)
    if loss == "huber":
        outer = sq > c2
        r = torch.sqrt(torch.where(outer, sq, torch.ones_like(sq) * c2))
        return torch.where(outer, c / r, torch.ones_like(sq))
    if loss == "cauchy":
        return 1.0 / (1.0 + sq / c2)
    raise ValueError(loss)


def scene_frame(x: Tensor, w: Tensor) -> tuple[Tensor, Tensor]:
    """(centroid (B, 3), L (B,)) of points (B, N, 3) with weights (B, N), detached: the
    frame the implicit backward works in, x_n = (x - centroid) / L, with L the power of two
    nearest the weighted rms spread (an exact rescaling; the centroid is accurate at any
    offset, :func:`_centred`). The backward's costs are written in these units, the same
    kind of normalisation as the forward's, and mapped back exactly (constants)."""
    with torch.no_grad():
        wd = w.detach()
        wsum = wd.sum(-1)
        safe = torch.where(wsum > 0, wsum, torch.ones_like(wsum))
        xc, c = _centred(x.detach(), wd, safe)
        spread = torch.sqrt(((xc * xc).sum(1) * wd).sum(-1) / safe)
        return c, pow2_scale(spread)


def flatten_batch(x: Tensor, batch: tuple, tail: tuple) -> Tensor:
    """Broadcast x to batch + tail and flatten the batch to one axis."""
    size = 1
    for d in batch:
        size *= int(d)
    return x.broadcast_to(batch + tail).reshape((size,) + tail)


def attach(value: Any, traced: Tensor) -> Tensor:
    """``value`` (the forward's number, exactly) carrying the gradient of ``traced``."""
    return value + (traced - traced.detach())



class ImplicitProblem:
    """What the implicit backward needs of one batched estimator.

    Attributes:
        dim: tangent dimension d (theta has shape (B, d)).
        outputs: the forward's solution, a tuple of (B, ...) tensors (returned as they are).
        cost: ``cost(theta (B, d), *inputs) -> scalar``: the sum over the batch of each
            problem's cost at the solution moved by theta.
        outputs_at: ``outputs_at(theta) -> tuple``: the outputs at the solution moved by
            theta, correct to first order at theta = 0.
    """

    def __init__(self, dim: int, outputs: Sequence[Tensor],
                 cost: Callable[..., Tensor], outputs_at: Callable[[Tensor], Sequence[Tensor]]):
        self.dim = dim
        self.outputs = tuple(outputs)
        self.cost = cost
        self.outputs_at = outputs_at


@functools.cache
def _implicit_function() -> Any:
  class _Implicit(torch.autograd.Function):
      @staticmethod
      def forward(ctx: Any, problem: ImplicitProblem, *inputs: Any) -> Any:
          ctx.problem = problem
          ctx.is_tensor = [is_torch(x) for x in inputs]
          ctx.save_for_backward(*[x for x in inputs if is_torch(x)])
          return tuple(o.detach().clone() for o in problem.outputs)

      @staticmethod
      def backward(ctx: Any, *grads: Any) -> Any:
          problem: ImplicitProblem = ctx.problem
          saved = iter(ctx.saved_tensors)
          inputs = [next(saved) if t else None for t in ctx.is_tensor]
          need = ctx.needs_input_grad[1:]
          ref = problem.outputs[0]
          b = int(ref.shape[0])
          with torch.enable_grad():
              xs = [
                  x.detach().requires_grad_(bool(n)) if is_torch(x) else x
                  for x, n in zip(inputs, need)
              ]
              theta = torch.zeros((b, problem.dim), dtype=ref.dtype, device=ref.device,
                                  requires_grad=True)
              outs = problem.outputs_at(theta)
              cot = [torch.zeros_like(o) if gr is None else gr for o, gr in zip(outs, grads)]
              (y_theta,) = torch.autograd.grad(outs, theta, cot, allow_unused=False)
              f = problem.cost(theta, *xs)
              (g,) = torch.autograd.grad(f, theta, create_graph=True)
              hess = _hessian_rows(g, theta, problem.dim)
              v = scaled_solve(hess.detach(), y_theta.detach(), ref.dtype)
              wanted = [x for x, n in zip(xs, need) if n and is_torch(x)]
              got = torch.autograd.grad(g, wanted, -v, allow_unused=True) if wanted else ()
          out: list[Any] = [None]
          it = iter(got)
          for x, n in zip(xs, need):
              if n and is_torch(x):
                  gx = next(it)
                  out.append(torch.zeros_like(x) if gx is None else gx)
              else:
                  out.append(None)
          return tuple(out)

  return _Implicit


def _hessian_rows(g: Tensor, theta: Tensor, d: int) -> Tensor:
    """H (B, d, d) with H[b, k] = d g[b, k] / d theta[b]: d backward passes, each giving row
    k of every problem's H (the problems are independent). (A single vmapped pass,
    ``is_grads_batched``, measured 1.5x slower on the PnP cost.)"""
    rows = [torch.autograd.grad(g[:, k].sum(), theta, retain_graph=True)[0] for k in range(d)]
    return torch.stack(rows, dim=1)


def implicit_outputs(problem: ImplicitProblem, *inputs: Any) -> tuple[Tensor, ...]:
    """The problem's outputs, differentiable with respect to ``inputs`` by the implicit
    function theorem (inputs that are not tensors, or None, are passed through)."""
    return _implicit_function().apply(problem, *inputs)



def pow2_scale(x: Tensor) -> Tensor:
    """2^round(log2 x) for x > 0 (1 where x is 0 or not finite): the power of two the
    backward divides by, so that the rescaling is exact in floating point."""
    ok = (x > 0) & torch.isfinite(x)
    e = torch.round(torch.log2(torch.where(ok, x, torch.ones_like(x))))
    return torch.where(ok, torch.exp2(e), torch.ones_like(x))


def horn_adjoint(gk: Tensor) -> Tensor:
    """The adjoint of the linear map H -> K(H) of :func:`horn_rotor_basis`: the cotangent
    (..., 3, 3) of H for the cotangent gk (..., 4, 4) of K (closed form, no autograd)."""
    g = gk + gk.transpose(-1, -2)
    d0, d1, d2, d3 = (0.5 * g[..., i, i] for i in range(4))
    e01, e02, e03 = g[..., 0, 1], g[..., 0, 2], g[..., 0, 3]
    e12, e13, e23 = g[..., 1, 2], g[..., 1, 3], g[..., 2, 3]
    rows = [d0 + d1 - d2 - d3, e12 - e03, e13 + e02,
            e12 + e03, d0 - d1 + d2 - d3, e23 - e01,
            e13 - e02, e23 + e01, d0 - d1 - d2 + d3]
    return torch.stack(rows, dim=-1).reshape(gk.shape[:-2] + (3, 3))


# relative regularisation of the eigenvector solve, in units of the spectrum of K / ||K||
# (dimensionless: the same at every scene scale); the solve runs in float64
_EIG_REL = 1e-7


def top_eigenvector_vjp(h: Tensor, psi: Tensor, g_psi: Tensor, g_lam: Tensor) -> Tensor:
    """Cotangent of H (B, 3, 3) for the cotangents of psi (B, 4), the top unit eigenvector of
    K(H), and of lambda_1 = psi^T K psi (B,):

        grad_K = sym(m psi^T) + g_lam psi psi^T,   (lambda_1 I - K + nu psi psi^T) m = P g_psi,

    with P = I - psi psi^T and the system solved in units of nu = 2^round(log2 |K|_F) (so
    the result is the same at every scene scale, exactly), in float64, as
    m = (A^2 + e^2 I)^-1 A P g_psi (e = 1e-7: the eigenvalue filter mu / (mu^2 + e^2), the
    inverse on the eigengaps, a finite pseudo-inverse at a zero gap). One 4 x 4 solve per
    problem."""
    dt = h.dtype
    h64, psi64 = h.to(torch.float64), psi.to(torch.float64)
    k = horn_rotor_basis(h64)
    nu = pow2_scale(torch.linalg.matrix_norm(k))[:, None, None]
    kn = k / nu
    outer = psi64[:, :, None] * psi64[:, None, :]
    lam = (kn * outer).sum((1, 2))
    eye = torch.eye(4, dtype=torch.float64, device=h.device)
    gp = g_psi.to(torch.float64)
    rhs = gp - psi64 * (psi64 * gp).sum(-1, keepdim=True)
    a = lam[:, None, None] * eye - kn + outer
    # 4 x 4 products elementwise (a batched matmul of tiny matrices costs several times more)
    sys_ = (a[:, :, :, None] * a[:, None, :, :]).sum(2) + (_EIG_REL * _EIG_REL) * eye
    # positive definite (smallest eigenvalue >= e^2, far above float64 rounding of A^2)
    m = torch.linalg.solve_ex(sys_, (a * rhs[:, None, :]).sum(-1, keepdim=True))[0][..., 0]
    m = torch.where(torch.isfinite(m), m, torch.zeros_like(m))
    m = m - psi64 * (psi64 * m).sum(-1, keepdim=True)
    m = m / nu[:, :, 0]
    mk = m[:, :, None] * psi64[:, None, :]
    gk = 0.5 * (mk + mk.transpose(1, 2)) + g_lam.to(torch.float64)[:, None, None] * outer
    return horn_adjoint(gk).to(dt)


def _centred(a: Tensor, w: Tensor, safe: Tensor) -> tuple[Tensor, Tensor]:
    """(a - mean_w(a) stored (B, 3, N), mean_w(a) (B, 3)) for points a (B, N, 3), accurate
    at any offset: the first point (a constant) is subtracted first, exactly where the
    points lie within a factor two of each other (Sterbenz), so the mean of the differences
    carries no cancellation. The subtraction writes the transposed layout in the same pass."""
    ref = a[:, :1, :].transpose(1, 2).clone()
    d = torch.empty((a.shape[0], 3, a.shape[1]), dtype=a.dtype, device=a.device)
    torch.sub(a.transpose(1, 2), ref, out=d)
    md = (d @ w[:, :, None]) / safe[:, None, None]
    return d.sub_(md), (ref + md)[..., 0]


def _moments(a: Tensor, b: Tensor, w: Tensor | None, center: bool):
    """(d_a, d_b, mean_w a, mean_w b, H = sum w a_c b_c^T, G_a = sum w |a_c|^2, W = sum w
    made safe (1 where 0), o_a, o_b) of points a, b (B, N, 3) with weights w (B, N) (None:
    all 1), where a_c = a - mean_w a. d_a = a - o_a, d_b = b - o_b are returned as
    (B, 3, N) (the points' axis last: the elementwise work then runs on contiguous rows of
    N, several times faster than on rows of 3), o the first point with ``center`` (exact
    by Sterbenz where the points lie within a factor two of each other, so the sums below
    carry the cancellation of (mean - first point) only, never of the offset) and 0
    without. One pass over each point set to subtract, one product for H and G_a:

        H = sum w d_a d_b^T - S_a S_b^T / W,   G_a = sum w |d_a|^2 - |S_a|^2 / W,

    with S = sum w d (B, 3); mean = o + S / W. The last two outputs are S_a / W, S_b / W
    (0 without ``center``: then a_c = a)."""
    bsz, n = a.shape[0], a.shape[1]
    z = torch.zeros((bsz, 3, 1), dtype=a.dtype, device=a.device)
    oa = a[:, :1, :].transpose(1, 2) if center else z
    ob = b[:, :1, :].transpose(1, 2) if center else z
    # written in the transposed layout by the subtraction itself (a plain a^T - o would
    # keep a's strides, making every later product several times slower)
    da = torch.empty((bsz, 3, n), dtype=a.dtype, device=a.device)
    db = torch.empty((bsz, 3, n), dtype=b.dtype, device=b.device)
    torch.sub(a.transpose(1, 2), oa, out=da)
    torch.sub(b.transpose(1, 2), ob, out=db)
    if w is None:
        wsum = torch.full((bsz,), float(n), dtype=a.dtype, device=a.device)
        wda = da
    else:
        wsum = w.sum(-1)
        wda = da * w[:, None, :]
    safe = torch.where(wsum > 0, wsum, torch.ones_like(wsum))
    h = wda @ db.transpose(1, 2)
    gaa = (wda.reshape(bsz, 1, -1) @ da.reshape(bsz, -1, 1))[:, 0, 0]
    if center:
        sa = wda.sum(-1)
        sb = db.sum(-1) if w is None else (db @ w[:, :, None])[..., 0]
        ma_, mb_ = sa / safe[:, None], sb / safe[:, None]
        h = h - sa[:, :, None] * mb_[:, None, :]
        gaa = gaa - (sa * ma_).sum(-1)
    else:  # about the origin: a_c = a
        ma_ = mb_ = oa[..., 0]
    return da, db, oa[..., 0] + ma_, ob[..., 0] + mb_, h, gaa, safe, ma_, mb_


def rotor_to_matrix_vjp(q: Tensor, g: Tensor) -> Tensor:
    """Cotangent (B, 4) of the rotor q (B, 4) for the cotangent g (B, 3, 3) of
    :func:`rotor_to_matrix` (q) (the polynomial map, closed form)."""
    w, x, y, z = q[..., 0], -q[..., 1], -q[..., 2], -q[..., 3]
    g00, g01, g02 = g[..., 0, 0], g[..., 0, 1], g[..., 0, 2]
    g10, g11, g12 = g[..., 1, 0], g[..., 1, 1], g[..., 1, 2]
    g20, g21, g22 = g[..., 2, 0], g[..., 2, 1], g[..., 2, 2]
    a01, a02, a12 = g10 - g01, g02 - g20, g21 - g12
    s01, s02, s12 = g01 + g10, g02 + g20, g12 + g21
    dw = z * a01 + y * a02 + x * a12
    dx = y * s01 + z * s02 + w * a12 - 2.0 * x * (g11 + g22)
    dy = x * s01 + z * s12 + w * a02 - 2.0 * y * (g00 + g22)
    dz = x * s02 + y * s12 + w * a01 - 2.0 * z * (g00 + g11)
    return 2.0 * torch.stack([dw, -dx, -dy, -dz], -1)


def closed_form_vjp(h: Tensor, ga: Tensor, ma: Tensor, psi: Tensor, s: Tensor, gq: Any,
                    gt: Any, gs: Any, center: bool, scale: bool) -> tuple[Tensor, ...]:
    """Cotangents (g_H, g_Ga, g_ma, g_mb) of the moments for the cotangents of
    q = psi (the top eigenvector of K(H)), t = mb - s R(q) ma (``center``) and
    s = lambda_1 / G_a (``scale``) (None: zero), in closed form on (B,)-sized tensors:

        g_mb = g_t,  g_ma = -s R^T g_t,  g_s' = g_s - (R ma) . g_t,
        g_q' = g_q + (d R / d q)^T (-s g_t ma^T),
        g_lambda = g_s' / G_a,  g_Ga = -g_s' s / G_a,

    then (g_q', g_lambda) through :func:`top_eigenvector_vjp`."""
    zb = torch.zeros_like(ga)
    gq_ = torch.zeros_like(psi) if gq is None else gq
    gma = gmb = torch.zeros_like(ma)
    gs_ = zb if gs is None or not scale else gs
    if center and gt is not None:
        m = rotor_to_matrix(psi)
        gmb = gt
        gma = -s[:, None] * (m.transpose(1, 2) @ gt[:, :, None])[..., 0]
        gs_ = gs_ - ((m @ ma[:, :, None])[..., 0] * gt).sum(-1)
        gq_ = gq_ + rotor_to_matrix_vjp(psi, -s[:, None, None] * gt[:, :, None] * ma[:, None, :])
    glam, gga = zb, zb
    if scale:
        pos = ga > 0
        inv = 1.0 / torch.where(pos, ga, torch.ones_like(ga))
        glam = torch.where(pos, gs_ * inv, zb)
        gga = torch.where(pos, -gs_ * s * inv, zb)
    return top_eigenvector_vjp(h, psi, gq_, glam), gga, gma, gmb


@functools.cache
def _closed_form_function() -> Any:
  class _ClosedForm(torch.autograd.Function):
      """(a, b, w) -> (q, t, s, rmse) of a weighted Horn / Umeyama fit, the values being
      the forward's (``values``), with a closed-form batched backward. Nothing is computed
      in the forward (the backward recomputes the moments), so enabling gradients costs
      the forward almost nothing. ``w`` None means unit weights. Backward, for cotangents
      (g_q, g_t, g_s, g_rmse):

      1. the moments (:func:`_moments`: one subtraction and one product a point set) and,
         on (B,)-sized tensors, their cotangents (g_H, g_Ga, g_ma, g_mb) in closed form
         (:func:`closed_form_vjp`; Horn's eigenvector derivative, one 4 x 4 solve a
         problem, :func:`top_eigenvector_vjp`);
      2. the chain rule to the points (sum w a_c = sum w b_c = 0 removes the means' own
         dependence):

             d/da_i = w_i (g_H b_ci + 2 g_Ga a_ci + g_ma / W - 2 c s R^T r_i)
             d/db_i = w_i (g_H^T a_ci + g_mb / W + 2 c r_i)
             d/dw_i = a_ci^T g_H b_ci + g_Ga |a_ci|^2 + (g_ma . a_ci + g_mb . b_ci) / W
                      + c (|r_i|^2 - rmse^2)

         with r_i = b_ci - s R a_ci and c = g_rmse / (2 rmse W) (the rmse term is the
         envelope theorem: the fitted pose minimises the mean square, so its own variation
         drops out; rmse is the forward's). Being affine in (a_ci, b_ci), the point
         gradients are one batched 3 x 3 product and one scaled add on the shifted points
         d = a - o (a_c = d - S / W), written straight into (B, N, 3) tensors.

      Problems not in ``ok`` get a zero gradient in q, t and s."""

      @staticmethod
      def forward(ctx: Any, a: Tensor, b: Tensor, w: Any, values: tuple, ok: Tensor,
                  center: bool, scale: bool) -> Any:
          psi, t, s, rmse = values
          ctx.cfg = (center, scale)
          ctx.set_materialize_grads(False)
          ctx.save_for_backward(a, b, w, psi, s, rmse, ok)
          outs = [psi.clone(), rmse.clone()]
          if center:
              outs.append(t.clone())
          if scale:
              outs.append(s.clone())
          return tuple(outs)

      @staticmethod
      def backward(ctx: Any, gq: Any, grm: Any, *rest: Any) -> Any:
          center, scale = ctx.cfg
          a, b, w, psi, s0, rm0, ok = ctx.saved_tensors
          gt = rest[0] if center else None
          gs = rest[-1] if scale else None
          okf = ok.to(a.dtype)
          gq = None if gq is None else gq * okf[:, None]
          gt = None if gt is None else gt * okf[:, None]
          gs = None if gs is None else gs * okf
          da, db, ma, mb, h, ga, safe, sa, sb = _moments(a, b, w, center)
          if gq is None and gt is None and gs is None:
              gh = torch.zeros_like(h)
              gga = torch.zeros_like(ga)
              gma = gmb = torch.zeros_like(ma)
          else:
              gh, gga, gma, gmb = closed_form_vjp(h, ga, ma, psi, s0, gq, gt, gs, center,
                                                  scale)
          na, nb, nw = ctx.needs_input_grad[:3]
          # d/da = w (A d_b + alpha d_a + k_a), d/db = w (A' d_a + beta d_b + k_b), with
          # the rmse's c folded in (a_c = d_a - sa, b_c = d_b - sb)
          amat, bmat = gh, gh.transpose(1, 2)
          alpha = 2.0 * gga
          beta = torch.zeros_like(gga)
          c = None
          if grm is not None:
              pos = rm0 > 0
              c = torch.where(pos, grm / (2.0 * torch.where(pos, rm0, torch.ones_like(rm0))),
                              torch.zeros_like(rm0)) / safe
              sm = s0[:, None, None] * rotor_to_matrix(psi)
              c2 = (2.0 * c)[:, None, None]
              amat = amat - c2 * sm.transpose(1, 2)
              bmat = bmat - c2 * sm
              alpha = alpha + 2.0 * c * s0 * s0
              beta = 2.0 * c
          ka = gma / safe[:, None] - (amat @ sb[:, :, None])[..., 0] - alpha[:, None] * sa
          kb = gmb / safe[:, None] - (bmat @ sa[:, :, None])[..., 0] - beta[:, None] * sb
          ga_ = gb_ = gw = None
          if na:
              p = torch.baddbmm(ka[:, :, None], amat, db).addcmul_(alpha[:, None, None], da)
              ga_ = _to_points(p, w, a)
          if nb:
              p = torch.baddbmm(kb[:, :, None], bmat, da)
              if grm is not None:
                  p.addcmul_(beta[:, None, None], db)
              gb_ = _to_points(p, w, b)
          if nw:
              ac = da - sa[:, :, None]
              bc = db - sb[:, :, None]
              gw = ((gh @ bc) * ac).sum(1) + gga[:, None] * (ac * ac).sum(1) \
                  + ((gma[:, :, None] * ac).sum(1) + (gmb[:, :, None] * bc).sum(1)) / safe[:, None]
              if c is not None:
                  r = bc - (s0[:, None, None] * rotor_to_matrix(psi)) @ ac
                  gw = gw + c[:, None] * ((r * r).sum(1) - (rm0 * rm0)[:, None])
          return ga_, gb_, gw, None, None, None, None

  return _ClosedForm


def _to_points(p: Tensor, w: Any, like: Tensor) -> Tensor:
    """p (B, 3, N) times w (B, N) (None: 1) written into a (B, N, 3) tensor like ``like``."""
    out = torch.empty_like(like)
    if w is None:
        out.transpose(1, 2).copy_(p)
    else:
        torch.mul(p, w[:, None, :], out=out.transpose(1, 2))
    return out


def _requires_grad(*xs: Any) -> bool:
    return any(is_torch(x) and x.requires_grad for x in xs)


def _detached(x: Any) -> Any:
    return x.detach() if is_torch(x) else x


def _flat_inputs(src: Tensor, dst: Tensor, weights: Any, batch: tuple, ones: bool = True):
    """(a, b, w) flattened to one batch axis; w None for no weights unless ``ones``."""
    n = int(src.shape[-2])
    a = flatten_batch(src, batch, (n, 3))
    b = flatten_batch(dst.to(src.dtype), batch, (n, 3))
    if weights is None:
        w = torch.ones(a.shape[:-1], dtype=a.dtype, device=a.device) if ones else None
    else:
        w = flatten_batch(torch.as_tensor(weights, dtype=a.dtype, device=a.device), batch, (n,))
    return a, b, w


def _closed_form_grad(est: Any, src: Tensor, dst: Tensor, weights: Any, center: bool,
                      scale: bool, weights_used: Any = None) -> dict:
    """The differentiable fields of a closed-form estimate ``est`` (values unchanged):
    one :func:`_closed_form_function` node over the points."""
    comps = est.rotor.components
    batch = tuple(comps.shape[:-1])
    a, b, w = _flat_inputs(src, dst, weights if weights_used is None else weights_used, batch,
                           ones=False)
    dt = a.dtype
    psi = comps.reshape(-1, 4).detach().to(dt)
    t0 = est.translation.reshape(-1, 3).detach().to(dt) if center else None
    s0 = (est.scale.reshape(-1).detach().to(dt) if scale
          else torch.ones_like(psi[:, 0]))
    rm0 = est.rmse.reshape(-1).detach().to(dt)
    ok = _differentiable(est.status).reshape(-1)
    outs = _closed_form_function().apply(a, b, w, (psi, t0, s0, rm0), ok, center, scale)
    out: dict = {"rotor": Rotor._unit(outs[0].reshape(batch + (4,))),
                 "rmse": outs[1].reshape(batch)}
    if center:
        out["translation"] = outs[2].reshape(batch + (3,))
    if scale:
        out["scale"] = outs[-1].reshape(batch)
    return out


def _replace(est: Any, fields: dict) -> Any:
    import dataclasses

    return dataclasses.replace(est, **fields)


def rotation_with_grad(forward: Callable[..., Any], src: Tensor, dst: Tensor,
                       weights: Tensor | None = None, *, method: str = "lsq",
                       ransac: Any = None) -> Any:
    """Differentiable :func:`gavision.estimate_rotation` (``forward``; torch tensors).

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
    _est = forward
    if method != "lsq":
        raise OptionError("method: the differentiable rotation fit supports 'lsq' only, "
                          f"got {method!r}")
    with torch.no_grad():
        est = _est(_detached(src), _detached(dst), _detached(weights), ransac=ransac)
    if not _requires_grad(src, dst, weights):
        return est
    if ransac is not None:
        wu = est.weights if weights is None else weights * est.inliers.to(est.weights.dtype)
        est = _refit_closed(forward, est, src, dst, wu, center=False, scale=False)
        fields = _closed_form_grad(est, src, dst, None, False, False, weights_used=wu)
    else:
        fields = _closed_form_grad(est, src, dst, weights, False, False)
    return _replace(est, fields)


def rigid_with_grad(forward: Callable[..., Any], src: Tensor, dst: Tensor,
                    weights: Tensor | None = None, *, scale: bool = False,
                    ransac: Any = None) -> Any:
    """Differentiable :func:`gavision.estimate_rigid` (``forward``; torch tensors).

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
    _est = forward
    with torch.no_grad():
        est = _est(_detached(src), _detached(dst), _detached(weights), scale=scale,
                   ransac=ransac)
    if not _requires_grad(src, dst, weights):
        return est
    if ransac is not None:
        wu = est.weights if weights is None else weights * est.inliers.to(est.weights.dtype)
        est = _refit_closed(forward, est, src, dst, wu, center=True, scale=scale)
        fields = _closed_form_grad(est, src, dst, None, True, scale, weights_used=wu)
    else:
        fields = _closed_form_grad(est, src, dst, weights, True, scale)
    return _replace(est, fields)


def _refit_closed(forward: Callable[..., Any], est: Any, src: Tensor, dst: Tensor, wu: Any,
                  center: bool, scale: bool) -> Any:
    """RANSAC's result with its pose replaced by the weighted fit on its inliers (the model
    the gradient describes; equal to RANSAC's final refit when the inlier set is stable)."""
    with torch.no_grad():
        if center:
            fit = forward(_detached(src), _detached(dst), _detached(wu), scale=scale)
        else:
            fit = forward(_detached(src), _detached(dst), _detached(wu))
    ok = est.success
    q = torch.where(ok[..., None], fit.rotor.components, est.rotor.components)
    fields: dict = {"rotor": Rotor._unit(q),
                    "rmse": torch.where(ok, fit.rmse, est.rmse)}
    if center:
        fields["translation"] = torch.where(ok[..., None], fit.translation, est.translation)
        fields["scale"] = torch.where(ok, fit.scale, est.scale)
    return _replace(est, fields)


def refine_rigid_with_grad(forward: Callable[..., Any], src: Tensor, dst: Tensor,
                           init: Any = None, weights: Tensor | None = None, *,
                           loss: str = "cauchy", loss_scale: float = 1.0, scale: bool = False,
                           max_iterations: int = 50, tolerance: float | None = None) -> Any:
    """Differentiable :func:`gavision.refine_rigid` (``forward``; torch tensors).

    The forward is :func:`gavision.refine_rigid` without autograd (same arguments, result
    and values). Gradients of ``rotor.components``, ``translation``, ``scale`` and
    ``rmse`` reach ``src``, ``dst`` and ``weights`` by the implicit function theorem on
    f(R, t, s) = sum w rho(|dst - (s R src R~ + t)|^2) at the returned optimum, the pose
    in its tangent space (R <- exp(-I w / 2) R, t <- t + dt, s <- s (1 + sigma)):
    d theta / d x = -H^-1 d g / d x. Exact at the optimum; a problem stopped by
    ``max_iterations`` (NO_CONVERGENCE) gets the gradient of the optimum it approached.
    The initial estimate ``init`` is not differentiated (the optimum does not depend on it).
    """
    _ref = forward
    init_d = init  # not differentiated (the optimum does not depend on it): no graph under no_grad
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
    # normalised units: a_n = (a - ca) / la, b_n = (b - cb) / lb (lb = la without scale),
    # so b_n = s_n R a_n + t_n with s_n = s la / lb; the cost is f / lb^2 (loss scale / lb)
    ca, la = scene_frame(a, w)
    cb, lb = scene_frame(b, w)
    if not scale:
        la = lb
    sn0 = s0 * la / lb
    cn = float(loss_scale) / lb
    with torch.no_grad():
        an0 = (a.detach() - ca[:, None, :]) / la[:, None, None]
        bn0 = (b.detach() - cb[:, None, :]) / lb[:, None, None]
        fit = sn0[:, None, None] * (an0 @ m0.transpose(-1, -2))
        tn0 = (t0 - cb + s0[:, None] * (m0 @ ca[:, :, None])[..., 0]) / lb[:, None]
        # polish t_n (the forward's t carries the rounding of |t|, large at large offsets):
        # IRLS steps of the translation at the fixed rotation and scale (exact for l2)
        for _ in range(2):
            res = bn0 - fit - tn0[:, None, :]
            wi = w.detach() * robust_weight((res * res).sum(-1), loss, cn)
            wis = wi.sum(-1)
            step = (wi[..., None] * res).sum(-2) / torch.where(wis > 0, wis, torch.ones_like(wis))[:, None]
            tn0 = tn0 + step

    def pose_at(theta: Tensor):
        m = tangent_rotation(theta[:, :3]) @ m0
        sn = sn0 * (1.0 + theta[:, 6]) if scale else sn0
        return m, tn0 + theta[:, 3:6], sn

    def cost(theta: Tensor, a: Tensor, b: Tensor, w: Tensor) -> Tensor:
        m, tn, sn = pose_at(theta)
        an = (a - ca[:, None, :]) / la[:, None, None]
        bn = (b - cb[:, None, :]) / lb[:, None, None]
        pred = sn[:, None, None] * (an @ m.transpose(-1, -2)) + tn[:, None, :]
        sq = ((bn - pred) ** 2).sum(-1)
        return (w * robust_rho(sq, loss, cn)).sum()

    def outputs_at(theta: Tensor):
        q = left_tangent_rotor(theta[:, :3], q0)
        sn = sn0 * (1.0 + theta[:, 6]) if scale else sn0 + 0.0 * theta[:, 0]
        return q, tn0 + theta[:, 3:6], sn

    problem = ImplicitProblem(dim, (q0, tn0, sn0), cost, outputs_at)
    q, tn, sn = implicit_outputs(problem, a, b, w)
    ok = _differentiable(est.status, converged=False).reshape(-1)
    q = torch.where(ok[:, None], q, q0)
    tn = torch.where(ok[:, None], tn, tn0)
    sn = torch.where(ok, sn, sn0)
    m = rotor_to_matrix(q)
    s = sn * lb / la
    # t = cb + lb t_n - s R ca: only its gradient is taken (the value is the forward's)
    t = attach(t0, lb[:, None] * tn - s[:, None] * (m @ ca[:, :, None])[..., 0])
    # rmse as the forward reports it (final weights prior x rho'(r^2)), in normalised units
    an = (a - ca[:, None, :]) / la[:, None, None]
    bn = (b - cb[:, None, :]) / lb[:, None, None]
    pred = sn[:, None, None] * (an @ m.transpose(-1, -2)) + tn[:, None, :]
    sq = ((bn - pred) ** 2).sum(-1)
    wf = w * robust_weight(sq, loss, cn)
    wsum = wf.sum(-1)
    ms = (wf * sq).sum(-1) / torch.where(wsum > 0, wsum, torch.ones_like(wsum))
    pos = ms > 0
    rm_ = lb * torch.sqrt(torch.where(pos, ms, torch.ones_like(ms))) * pos

    fields = {
        "rotor": Rotor._unit(q.reshape(batch + (4,))),
        "translation": t.reshape(batch + (3,)),
        "scale": attach(s0, s).reshape(batch) if scale else est.scale,
        "rmse": attach(est.rmse, rm_.reshape(batch)),
    }
    return _replace(est, fields)


def _differentiable(status: Tensor, converged: bool = True) -> Tensor:
    """Problems whose gradient is kept: OK and DEGENERATE (finite, regularised, flagged),
    and NO_CONVERGENCE unless ``converged`` (the iterate is close to the optimum). Others
    (too few points or inliers, non-finite) hold placeholder values: zero gradient."""

    keep = (status == int(Status.OK)) | (status == int(Status.DEGENERATE))
    if not converged:
        keep = keep | (status == int(Status.NO_CONVERGENCE))
    return keep


_NAMES = ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6",
          "s1", "s2", "s3", "s4")


def _intrinsics(camera: Any, dist: Any, like: Tensor) -> tuple[Any, Tensor, bool]:
    """(Camera of floats for the forward, parameter tensor (12,) for the backward, whether any
    intrinsic requires grad)."""

    if is_torch(camera):
        # only fx, fy, cx, cy are read (perturbing the other entries changes nothing)
        kd = camera.detach().to(torch.float64).cpu()
        cam = as_camera(Camera(fx=float(kd[0, 0]), fy=float(kd[1, 1]), cx=float(kd[0, 2]),
                               cy=float(kd[1, 2])))
        if dist is not None:
            cam = dataclasses.replace(cam, **dict(zip(_DIST_NAMES, _dist_list(dist))))
    else:
        cam = as_camera(_detached(camera), _detached(dist))
    fixed = torch.tensor([getattr(cam, n) for n in _NAMES], dtype=like.dtype, device=like.device)
    grad = False
    parts = [fixed[:4], fixed[4:]]
    if is_torch(camera) and not isinstance(camera, Camera):
        k = camera.to(like.dtype)
        parts[0] = torch.stack([k[0, 0], k[1, 1], k[0, 2], k[1, 2]])
        grad = grad or camera.requires_grad
    if is_torch(dist):
        d = dist.to(like.dtype).reshape(-1)
        d = d[:12]  # tilt (tau_x, tau_y) is rejected below
        parts[1] = torch.cat([d, fixed[4 + d.shape[0]:]]) if d.shape[0] < 12 else d
        grad = grad or dist.requires_grad
    if cam.tau_x != 0.0 or cam.tau_y != 0.0:
        raise OptionError("camera: the differentiable projection does not model the tilted "
                          "sensor (tau_x, tau_y); use a camera without tilt")
    return cam, torch.cat(parts), grad


def _dist_list(dist: Any) -> list:
    return _parse_dist(_detached(dist))


def _project(xc: Tensor, k: Tensor, distorted: bool, rational: bool) -> Tensor:
    """Pixels (..., 2) of camera-frame points (..., 3) with intrinsics k (12,)."""
    z = xc[..., 2]
    zs = torch.where(z.abs() > 0, z, torch.ones_like(z))
    xn, yn = xc[..., 0] / zs, xc[..., 1] / zs
    if distorted:
        k1, k2, p1, p2, k3, k4, k5, k6, s1, s2, s3, s4 = (k[i] for i in range(4, 16))
        r2 = xn * xn + yn * yn
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        if rational:
            radial = radial / (1.0 + r2 * (k4 + r2 * (k5 + r2 * k6)))
        xy = xn * yn
        xd = xn * radial + 2.0 * p1 * xy + p2 * (r2 + 2.0 * xn * xn)
        yd = yn * radial + p1 * (r2 + 2.0 * yn * yn) + 2.0 * p2 * xy
        xd = xd + r2 * (s1 + s2 * r2)  # thin prism
        yd = yd + r2 * (s3 + s4 * r2)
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
    return _project(x, k, cam.is_distorted or is_torch(dist), cam.is_rational
                    or is_torch(dist) and dist.numel() >= 8)


def _keep(status: Tensor) -> Tensor:
    """Problems whose gradient is kept: OK and NO_CONVERGENCE (near the optimum); the
    others (behind the camera, too few points, non-finite, ...) get a zero gradient."""

    return (status == int(Status.OK)) | (status == int(Status.NO_CONVERGENCE))


def _projection_jacobian(xc: Tensor, k: Tensor, distorted: bool,
                         rational: bool) -> tuple[Tensor, Tensor]:
    """(pixels (..., 2), d pixels / d xc (..., 2, 3)) of camera-frame points xc (..., 3):
    closed form for the pinhole; with distortion, the 2 x 2 Jacobian of the distortion
    map by two reverse passes over its elementwise graph (no graph over the points kept)."""
    z = xc[..., 2]
    zs = torch.where(z.abs() > 0, z, torch.ones_like(z))
    xn, yn = xc[..., 0] / zs, xc[..., 1] / zs
    iz = 1.0 / zs
    # d(xn, yn) / d xc: [[1/z, 0, -xn/z], [0, 1/z, -yn/z]]
    zero = torch.zeros_like(iz)
    dn = torch.stack([iz, zero, -xn * iz, zero, iz, -yn * iz], -1).reshape(xc.shape[:-1] + (2, 3))
    if distorted:
        with torch.enable_grad():
            p = torch.stack([xn, yn], -1).detach().requires_grad_(True)
            kk = k.detach()
            pix = _project(torch.cat([p, torch.ones_like(p[..., :1])], -1), kk, True, rational)
            rows = [torch.autograd.grad(pix[..., i].sum(), p, retain_graph=i == 0)[0]
                    for i in range(2)]
        jd = torch.stack(rows, -2)  # (..., 2, 2): d pixels / d (xn, yn)
        return pix.detach(), jd @ dn
    f = torch.stack([k[0], k[1]]).to(xc.dtype)
    pix = torch.stack([k[0] * xn + k[2], k[1] * yn + k[3]], -1)
    return pix, f[:, None] * dn


def _polish_translation(tn: Tensor, base: Tensor, u: Tensor, w: Tensor, k: Tensor,
                        distorted: bool, rational: bool, loss: str, scale: float,
                        iterations: int = 1) -> Tensor:
    """Gauss-Newton steps (IRLS weights of ``loss``) on the camera translation t_n (B, 3)
    of sum w rho(|pi(base + t_n) - u|^2) at the fixed rotation (base = R X_n, (B, N, 3)),
    with the projection's Jacobian of :func:`_projection_jacobian`. Steps that are not
    finite (failed problems) are dropped (:func:`scaled_solve`)."""
    with torch.no_grad():
        for _ in range(iterations):
            pix, jm = _projection_jacobian(base + tn[:, None, :], k, distorted, rational)
            r = pix - u
            wi = w * robust_weight((r * r).sum(-1), loss, scale)
            b_ = jm.shape[0]
            jf = jm.reshape(b_, -1, 3)  # (B, 2N, 3)
            wj = jf * wi.repeat_interleave(2, dim=-1)[..., None]
            hh = wj.transpose(1, 2) @ jf
            gg = (wj.transpose(1, 2) @ r.reshape(b_, -1, 1))[..., 0]
            tn = tn - scaled_solve(hh, gg, tn.dtype)
    return tn


def robust_d2(sq: Tensor, loss: str, scale: float) -> Tensor:
    """rho''(r^2) of :func:`robust_rho` (0 for l2 and inside Huber's quadratic zone)."""
    c = float(scale)
    c2 = c * c
    if loss == "l2":
        return torch.zeros_like(sq)
    if loss == "huber":
        outer = sq > c2
        r = torch.sqrt(torch.where(outer, sq, torch.ones_like(sq) * c2))
        return torch.where(outer, -0.5 * c / (r * r * r), torch.zeros_like(sq))
    if loss == "cauchy":
        d = 1.0 + sq / c2
        return -1.0 / (c2 * d * d)
    raise ValueError(loss)


def _pinhole_gradient(u: Tensor, X: Tensor, w: Tensor, k: Tensor, m0: Tensor, tn: Tensor,
                      c: Tensor, L: Tensor, loss: str, scale: float):
    """g = d f / d theta (B, 6) at theta = 0 of the pinhole reprojection cost
    f = sum w rho(|pi(R X_n + t_n) - u|^2), traced in (u, X, w, k), and the pieces of its
    Hessian (:func:`_pinhole_hessian`): the two residual Jacobian rows J_x, J_y (B, N, 6),
    r (B, N, 2), rho'(r^2), r^2, p = R X_n, xc = p + t_n. Every tensor over the points is
    contiguous with a short last axis only where unavoidable (torch's CPU kernels are
    several times slower on strided small axes)."""
    p = ((X - c[:, None, :]) / L[:, None, None]) @ m0.transpose(-1, -2)
    xc = p + tn[:, None, :]
    z = xc[..., 2]
    zs = torch.where(z.abs() > 0, z, torch.ones_like(z))
    iz = 1.0 / zs
    xn, yn = xc[..., 0] * iz, xc[..., 1] * iz
    fx, fy = k[0], k[1]
    r0 = fx * xn + k[2] - u[..., 0]
    r1 = fy * yn + k[3] - u[..., 1]
    px, py, pz = p[..., 0], p[..., 1], p[..., 2]
    # d pi / d xc rows a = (fx/z, 0, -fx xn/z), (0, fy/z, -fy yn/z); d xc / d theta =
    # [-[p]x, I], so a row gives (-(a x p), a) = (p x a, a)
    ax, az = fx * iz, -fx * xn * iz
    by, bz = fy * iz, -fy * yn * iz
    zero = torch.zeros_like(iz)
    jr0 = torch.stack([py * az, pz * ax - px * az, -py * ax, ax, zero, az], -1)
    jr1 = torch.stack([py * bz - pz * by, -px * bz, px * by, zero, by, bz], -1)
    sq = r0 * r0 + r1 * r1
    d1 = robust_weight(sq, loss, scale)
    c1 = 2.0 * w * d1
    g = ((c1 * r0)[:, None, :] @ jr0 + (c1 * r1)[:, None, :] @ jr1)[:, 0, :]
    return g, (jr0, jr1, r0, r1, d1, sq, p, xc, iz, xn, yn)


def _pinhole_hessian(w: Tensor, parts: tuple, k: Tensor, loss: str, scale: float) -> Tensor:
    """The full Hessian (B, 6, 6) of the pinhole cost at theta = 0 (closed form):

        H = sum w [2 rho' (J^T J + sum_k r_k d^2 r_k) + 4 rho'' (J^T r)(J^T r)^T],
        sum_k r_k d^2 r_k = Jx^T M Jx + (omega block) (lam p^T + p lam^T) / 2 - (lam . p) I,

    with Jx = [-[p]x, I], M = sum_k r_k d^2 pi_k / d xc^2 (pinhole: only the xz, yz, zz
    entries) and lam = (d pi / d xc)^T r; the second-order term of R(omega) =
    I + [omega]x + [omega]x^2 / 2 gives the omega block. Sums over the points are batched
    matrix products."""
    jr0, jr1, r0, r1, d1, sq, p, _xc, iz, xn, yn = parts
    c1 = 2.0 * w * d1
    cc = c1[..., None]
    h = jr0.transpose(1, 2) @ (jr0 * cc) + jr1.transpose(1, 2) @ (jr1 * cc)
    gn = jr0 * r0[..., None] + jr1 * r1[..., None]
    h = h + gn.transpose(1, 2) @ (gn * (4.0 * w * robust_d2(sq, loss, scale))[..., None])
    a, bb = r0 * k[0], r1 * k[1]
    iz2 = iz * iz
    mxz, myz = -a * iz2, -bb * iz2
    mzz = 2.0 * (a * xn + bb * yn) * iz2
    px, py, pz = p[..., 0], p[..., 1], p[..., 2]
    zero, one = torch.zeros_like(px), torch.ones_like(px)
    # rows of Jx = [-[p]x, I]; Jx^T M Jx = mxz (j0 j2^T + j2 j0^T) + myz (j1 j2^T + ...) +
    # mzz j2 j2^T
    j0 = torch.stack([zero, pz, -py, one, zero, zero], -1)
    j1 = torch.stack([-pz, zero, px, zero, one, zero], -1)
    j2 = torch.stack([py, -px, zero, zero, zero, one], -1)
    s1 = (j0 * (c1 * mxz)[..., None] + j1 * (c1 * myz)[..., None]).transpose(1, 2) @ j2
    h = h + s1 + s1.transpose(1, 2) + (j2 * (c1 * mzz)[..., None]).transpose(1, 2) @ j2
    fx_iz, fy_iz = k[0] * iz, k[1] * iz
    lam = torch.stack([fx_iz * r0, fy_iz * r1, -(fx_iz * xn * r0 + fy_iz * yn * r1)], -1)
    sl = (lam * cc).transpose(1, 2) @ p  # sum c lam p^T (B, 3, 3)
    lp = torch.diagonal(sl, dim1=-2, dim2=-1).sum(-1)
    eye = torch.eye(3, dtype=w.dtype, device=w.device)
    hw = 0.5 * (sl + sl.transpose(1, 2)) - lp[:, None, None] * eye
    return h + torch.nn.functional.pad(hw, (0, 3, 0, 3))


class _PinholeState:
    """What :func:`_pinhole_implicit` needs of one problem batch (plain Python object):
    the forward's pose and rmse, which problems keep a gradient, the loss."""

    def __init__(self, q0: Tensor, t0: Tensor, rm0: Tensor, ok: Tensor, loss: str,
                 scale: float):
        self.q0, self.t0, self.rm0, self.ok = q0, t0, rm0, ok
        self.loss, self.scale = loss, scale


@functools.cache
def _pinhole_implicit() -> Any:
  class _PinholeImplicit(torch.autograd.Function):
      """(u, X, w, k) -> (q, t, reprojection rmse) of the pinhole PnP optimum (values: the
      forward's). Nothing is computed in the forward; the backward works in normalised
      world units (:func:`scene_frame`, t_n = (R c + t) / L, polished by
      :func:`_polish_translation`), applies the implicit function theorem with the
      Hessian in closed form (:func:`_pinhole_hessian`) and takes one reverse pass over the
      traced gradient g (:func:`_pinhole_gradient`):

          x_bar = -(d g / d x)^T H^-1 y_theta + (d rmse / d x)|_theta g_rmse,

      y_theta the outputs' cotangents pulled to the tangent theta = (omega, dt_n)
      (t = L t_n - R c, q = exp(-I omega / 2) q0), the rmse's included. Problems not in
      ``ok`` get a zero gradient; no double-backward graph."""

      @staticmethod
      def forward(ctx: Any, u: Tensor, X: Tensor, w: Tensor, k: Tensor, st: Any) -> Any:
          ctx.st = st
          ctx.set_materialize_grads(False)
          ctx.save_for_backward(u, X, w, k)
          return st.q0.clone(), st.t0.clone(), st.rm0.clone()

      @staticmethod
      def backward(ctx: Any, gq: Any, gt: Any, grm: Any) -> Any:
          st: _PinholeState = ctx.st
          u, X, w, k = ctx.saved_tensors
          need = ctx.needs_input_grad[:4]
          okf = st.ok.to(u.dtype)
          gq = torch.zeros_like(st.q0) if gq is None else gq * okf[:, None]
          gt = torch.zeros_like(st.t0) if gt is None else gt * okf[:, None]
          m0 = rotor_to_matrix(st.q0)
          c, L = scene_frame(X, torch.ones_like(w))
          with torch.no_grad():
              tn0 = (st.t0 + (m0 @ c[:, :, None])[..., 0]) / L[:, None]
              base = ((X - c[:, None, :]) / L[:, None, None]) @ m0.transpose(-1, -2)
              tn = _polish_translation(tn0, base, u, w, k, False, False, st.loss, st.scale)
              # t = L t_n - R c with R = (I + [omega]x) R0: d t / d omega = [R0 c]x
              y_om_t = torch.linalg.cross(gt, (m0 @ c[:, :, None])[..., 0], dim=-1)
          with torch.enable_grad():
              om = torch.zeros_like(st.t0).requires_grad_(True)
              (y_om,) = torch.autograd.grad(left_tangent_rotor(om, st.q0), om, gq)
              xs = [x.detach().requires_grad_(bool(nd)) for x, nd in zip((u, X, w, k), need)]
              g, parts = _pinhole_gradient(xs[0], xs[1], xs[2], xs[3], m0, tn, c, L,
                                           st.loss, st.scale)
              scalar_parts = []
              y = torch.cat([y_om + y_om_t, L[:, None] * gt], -1)
              if grm is not None:
                  jr0, jr1, r0, r1 = parts[:4]
                  act = (w > 0).to(u.dtype)
                  cnt = act.sum(-1)
                  cnt = torch.where(cnt > 0, cnt, torch.ones_like(cnt))
                  ms = (act * (r0 * r0 + r1 * r1)).sum(-1) / cnt
                  pos = ms.detach() > 0
                  rm = torch.sqrt(torch.where(pos, ms, torch.ones_like(ms)))
                  ge = torch.where(pos, grm * okf, torch.zeros_like(grm))
                  with torch.no_grad():
                      wr = (act / cnt[:, None])[:, None, :]
                      drm = ((wr * r0.detach()[:, None, :]) @ jr0.detach()
                             + (wr * r1.detach()[:, None, :]) @ jr1.detach())[:, 0, :]
                      y = y + (ge / rm.detach())[:, None] * drm
                  scalar_parts.append((ge * rm).sum())
              with torch.no_grad():
                  h = _pinhole_hessian(w, tuple(x.detach() for x in parts), k, st.loss,
                                       st.scale)
                  v = scaled_solve(h, y, u.dtype)
              total = -(v * g).sum()
              for sp in scalar_parts:
                  total = total + sp
              wanted = [x for x, nd in zip(xs, need) if nd]
              got = iter(torch.autograd.grad(total, wanted, allow_unused=True)
                         if wanted else ())
          out = []
          for x, nd in zip(xs, need):
              if nd:
                  gx = next(got)
                  out.append(torch.zeros_like(x) if gx is None else gx)
              else:
                  out.append(None)
          return (*out, None)

  return _PinholeImplicit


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
    distorted = cam.is_distorted or is_torch(dist)
    rational = cam.is_rational or (is_torch(dist) and dist.numel() >= 8)
    q0 = comps.reshape(-1, 4).detach()
    t0 = est.translation.reshape(-1, 3).detach()
    scale = float(loss_scale)
    ok = (_keep(est.status) if keep is None else keep).reshape(-1)
    if not distorted:  # the pinhole: one node, closed-form Hessian, nothing in the forward
        rm0 = est.reprojection_rmse.reshape(-1).detach().to(like.dtype)
        q, t, rm = _pinhole_implicit().apply(u, X, w, k, _PinholeState(q0, t0, rm0, ok, loss,
                                                                       scale))
        return dataclasses.replace(
            est, rotor=Rotor._unit(q.reshape(batch + (4,))),
            translation=t.reshape(batch + (3,)),
            reprojection_rmse=attach(est.reprojection_rmse, rm.reshape(batch)))
    m0 = rotor_to_matrix(q0)
    # normalised world units X_n = (X - c) / L: the camera-frame point R X + t equals
    # L (R X_n + t_n) with t_n = (R c + t) / L, and the projection divides the scale out
    c, L = scene_frame(X, torch.ones_like(w))
    tn0 = (t0 + (m0 @ c[:, :, None])[..., 0]) / L[:, None]

    def normalised(X: Tensor) -> Tensor:
        return (X - c[:, None, :]) / L[:, None, None]

    # t_n from the forward's t cancels |t| ~ the scene's offset: polish it at the fixed
    # rotation (the gradient is exact at the optimum only); done in the backward, once
    polished: dict = {}

    def base() -> Tensor:
        if "tn" not in polished:
            polished["tn"] = _polish_translation(
                tn0, normalised(X.detach()) @ m0.transpose(-1, -2), u.detach(), w.detach(),
                k.detach(), distorted, rational, loss, scale)
        return polished["tn"]

    def cost(theta: Tensor, u: Tensor, X: Tensor, w: Tensor, k: Tensor) -> Tensor:
        m = tangent_rotation(theta[:, :3]) @ m0
        xc = normalised(X) @ m.transpose(-1, -2) + (base() + theta[:, 3:])[:, None, :]
        r = _project(xc, k, distorted, rational) - u
        return (w * robust_rho((r * r).sum(-1), loss, scale)).sum()

    def outputs_at(theta: Tensor):
        return left_tangent_rotor(theta[:, :3], q0), tn0 + theta[:, 3:]

    problem = ImplicitProblem(6, (q0, tn0), cost, outputs_at)
    q, tn = implicit_outputs(problem, u, X, w, k)
    q = torch.where(ok[:, None], q, q0)
    tn = torch.where(ok[:, None], tn, tn0)
    m = rotor_to_matrix(q)
    # t = L t_n - R c: its gradient (the value is the forward's)
    t = attach(t0, L[:, None] * tn - (m @ c[:, :, None])[..., 0])
    # reprojection rmse over the points with non-zero weight (as the forward reports it)
    xc = normalised(X) @ m.transpose(-1, -2) + tn[:, None, :]
    r = _project(xc, k, distorted, rational) - u
    act = (w > 0).to(like.dtype)
    cnt = act.sum(-1)
    ms = (act * (r * r).sum(-1)).sum(-1) / torch.where(cnt > 0, cnt, torch.ones_like(cnt))
    pos = (ms > 0) & ok
    rm_ = torch.sqrt(torch.where(pos, ms, torch.ones_like(ms))) * pos

    return dataclasses.replace(
        est,
        rotor=Rotor._unit(q.reshape(batch + (4,))),
        translation=t.reshape(batch + (3,)),
        reprojection_rmse=attach(est.reprojection_rmse, rm_.reshape(batch)),
    )


def _init_detached(init: Any) -> Any:

    if isinstance(init, (tuple, list)) and len(init) == 2:
        r, t = init
        r = Rotor._unit(_detached(r.components)) if isinstance(r, Rotor) else _detached(r)
        return (r, _detached(t))
    if dataclasses.is_dataclass(init) and hasattr(init, "rotor"):
        return (Rotor._unit(_detached(init.rotor.components)), _detached(init.translation))
    return init


def refine_pose_with_grad(forward: Callable[..., Any], points2d: Tensor, points3d: Tensor,
                          camera: Any, init: Any, *, weights: Tensor | None = None,
                          loss: str = "cauchy", loss_scale: float = 1.0,
                          max_iterations: int = 100, tolerance: float | None = None,
                          dist: Tensor | None = None) -> Any:
    """Differentiable :func:`gavision.refine_absolute_pose` (``forward``; torch tensors).

    Same arguments, result and values (the forward is that function without autograd),
    plus ``dist``: OpenCV distortion coefficients to combine with a K given as ``camera``
    (a tensor to differentiate them). ``rotor.components``, ``translation`` and
    ``reprojection_rmse`` are differentiable in ``points2d`` (..., N, 2) pixels,
    ``points3d`` (..., N, 3), ``weights`` (..., N) and the intrinsics (``camera`` a (3, 3)
    tensor K: fx, fy, cx, cy; ``dist`` a tensor), by the implicit function theorem at the
    LM optimum of sum w rho(|pi(R X R~ + t) - u|^2) (module docstring). ``init`` is not
    differentiated. Problems that are not OK / NO_CONVERGENCE get a zero gradient.
    """
    _ref = forward
    with torch.no_grad():
        cam, _, grad_k = _intrinsics(camera, dist, torch.as_tensor(_detached(points2d)).double())
        est = _ref(_detached(points2d), _detached(points3d), cam, _init_detached(init),
                   weights=_detached(weights), loss=loss, loss_scale=loss_scale,
                   max_iterations=max_iterations, tolerance=tolerance)
    if not (_requires_grad(points2d, points3d, weights) or grad_k):
        return est
    return _attach_pose(est, points2d, points3d, weights, camera, dist, loss, loss_scale)


def pose_with_grad(forward: Callable[..., Any], refine_fn: Callable[..., Any],
                   points2d: Tensor, points3d: Tensor, camera: Any, *, method: str = "auto",
                   refine: bool = True, ransac: Any = None, weights: Tensor | None = None,
                   loss: str = "l2", loss_scale: float = 1.0, max_iterations: int = 100,
                   dist: Tensor | None = None) -> Any:
    """Differentiable :func:`gavision.estimate_absolute_pose` (``forward``, with
    ``refine_fn`` = :func:`gavision.refine_absolute_pose` for the RANSAC refit)."""
    return _pose_with_grad(forward, refine_fn, points2d, points3d, camera, method=method,
                           refine=refine, ransac=ransac, weights=weights, loss=loss,
                           loss_scale=loss_scale, max_iterations=max_iterations, dist=dist)


def _pose_with_grad(forward: Callable[..., Any], refine_fn: Callable[..., Any],
                    points2d: Tensor, points3d: Tensor, camera: Any, *, method: str,
                    refine: bool, ransac: Any, weights: Any, loss: str, loss_scale: float,
                    max_iterations: int, dist: Any) -> Any:
    """Body of :func:`pose_with_grad`.

    Same arguments, result and values (the forward is that function without autograd),
    plus ``dist`` as in :func:`refine_absolute_pose`. Gradients of ``rotor.components``,
    ``translation`` and ``reprojection_rmse`` reach pixels, world points, weights and
    intrinsics by the implicit function theorem on the cost the final pose minimises:

    * N >= 4 with ``refine``: the LM's sum w rho(r^2) with ``loss`` / ``loss_scale``;
    * N == 3: the exact P3P solution is the zero of the reprojection error, so its
      derivative is that of the l2 cost's optimum (a 6 x 6 system of full rank);
    * ``ransac``: the inlier selection is not differentiated. The returned pose is the
      final refinement on the selected inliers (weights x inlier mask; the robust loss of
      the RANSAC refinement, Cauchy at half the threshold, or l2 with ``refine=False``), polished from
      RANSAC's pose to the optimum the gradient describes (equal to RANSAC's own pose to
      the LM tolerance when its inlier set is stable).

    Raises:
        OptionError: ``refine=False`` with N >= 4 and no RANSAC: the initialiser's pose
            (P3P on chosen triplets, or a truncated orthogonal iteration) is not the
            optimum of a cost, so there is no implicit gradient; refine, or differentiate
            by tracing.
    """
    _est, _ref = forward, refine_fn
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
        keep = (est.status == int(Status.OK)) | (est.status == int(Status.DEGENERATE))
        return _attach_pose(est, points2d, points3d, weights, camera, dist, "l2", 1.0, keep)
    if ransac is None:
        if not refine:
            raise OptionError(
                "refine: the differentiable estimate_absolute_pose needs refine=True for "
                "N >= 4 (the initialiser's pose is not the optimum of a cost)")
        return _attach_pose(est, points2d, points3d, weights, camera, dist, loss, loss_scale)
    # the final refinement of robust_estimate_absolute_pose: Cauchy at half the threshold
    tau = PNP_DEFAULT_THRESHOLD if ransac.threshold is None else float(ransac.threshold)
    floss, fscale = ("cauchy", PNP_FINAL_SCALE_RATIO * tau) if refine else ("l2", 1.0)
    inl = est.inliers.to(est.translation.dtype)
    wu = inl if weights is None else weights * inl
    with torch.no_grad():
        fit = _ref(_detached(points2d), _detached(points3d), cam,
                   (est.rotor.components, est.translation), weights=_detached(wu),
                   loss=floss, loss_scale=fscale, max_iterations=max_iterations)
    ok = est.success
    q = torch.where(ok[..., None], fit.rotor.components, est.rotor.components)
    est = dataclasses.replace(
        est, rotor=Rotor._unit(q),
        translation=torch.where(ok[..., None], fit.translation, est.translation),
        reprojection_rmse=torch.where(ok, fit.reprojection_rmse, est.reprojection_rmse))
    return _attach_pose(est, points2d, points3d, wu, camera, dist, floss, fscale, keep=ok)
