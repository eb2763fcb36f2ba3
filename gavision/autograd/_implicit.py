"""Gradients of an optimum by the implicit function theorem.

An estimator returns theta* = argmin_theta f(theta, x) (a pose). At the optimum
g(theta*, x) = d f / d theta = 0, so for a small change of the inputs

    d theta* / d x = -H^-1 d g / d x,        H = d g / d theta  (the full Hessian of f).

The pose is parametrised in its tangent space at the solution, theta = 0 <=> theta*, so
g, H and d g / d x are the derivatives of a small pure-torch cost evaluated at theta = 0:
:class:`ImplicitProblem` gives the cost and the map theta -> outputs (rotor, translation,
...). The forward pass (any solver, native or torch, run without autograd) is never
traced. Backward, for an output cotangent y:

    y_theta = (d outputs / d theta)^T y,   v = H^-1 y_theta,   x_bar = -(d g / d x)^T v,

H from d backward passes over the cost's double-backward graph (d = 3, 6 or 7, the
problems of a batch are independent so one pass gives one row of every problem's H), the
last product one vector-Jacobian product. H is inverted with
:func:`gavision.autograd._ops.regularised_solve`: a singular H (degenerate problem, already
flagged by the forward's status) gives a finite gradient, never NaN.

The result is exact at an exact optimum; where the forward stopped on a tolerance, the
gradient carries an error of the order of that tolerance.
"""

from __future__ import annotations

from typing import Any, Callable, Sequence

import torch

from ._ops import regularised_solve, solve_rel

Tensor = torch.Tensor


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


class _Implicit(torch.autograd.Function):
    @staticmethod
    def forward(ctx: Any, problem: ImplicitProblem, *inputs: Any) -> Any:
        ctx.problem = problem
        ctx.is_tensor = [isinstance(x, Tensor) for x in inputs]
        ctx.save_for_backward(*[x for x in inputs if isinstance(x, Tensor)])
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
                x.detach().requires_grad_(bool(n)) if isinstance(x, Tensor) else x
                for x, n in zip(inputs, need)
            ]
            theta = torch.zeros((b, problem.dim), dtype=ref.dtype, device=ref.device,
                                requires_grad=True)
            outs = problem.outputs_at(theta)
            cot = [torch.zeros_like(o) if gr is None else gr for o, gr in zip(outs, grads)]
            (y_theta,) = torch.autograd.grad(outs, theta, cot, allow_unused=False)
            f = problem.cost(theta, *xs)
            (g,) = torch.autograd.grad(f, theta, create_graph=True)
            rows = [
                torch.autograd.grad(g[:, k].sum(), theta, retain_graph=True)[0]
                for k in range(problem.dim)
            ]
            hess = torch.stack(rows, dim=1)
            v = regularised_solve(hess.detach(), y_theta.detach(), solve_rel(ref.dtype))
            wanted = [x for x, n in zip(xs, need) if n and isinstance(x, Tensor)]
            got = torch.autograd.grad(g, wanted, -v, allow_unused=True) if wanted else ()
        out: list[Any] = [None]
        it = iter(got)
        for x, n in zip(xs, need):
            if n and isinstance(x, Tensor):
                gx = next(it)
                out.append(torch.zeros_like(x) if gx is None else gx)
            else:
                out.append(None)
        return tuple(out)


def implicit_outputs(problem: ImplicitProblem, *inputs: Any) -> tuple[Tensor, ...]:
    """The problem's outputs, differentiable with respect to ``inputs`` by the implicit
    function theorem (inputs that are not tensors, or None, are passed through)."""
    return _Implicit.apply(problem, *inputs)
