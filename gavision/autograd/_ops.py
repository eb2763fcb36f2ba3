"""Small pure-torch pieces shared by the differentiable estimators.

Everything here is written for the tangent-space linearisations used in the backward
passes: rotor products, rotation matrices, Horn's matrix in the rotor basis, robust losses
with safe derivatives and a regularised symmetric solve. torch is imported by the callers
(this module is only imported from :mod:`gavision.autograd`, which needs torch).
"""

from __future__ import annotations

from typing import Any

import torch

Tensor = torch.Tensor


def rotor_to_matrix(q: Tensor) -> Tensor:
    """Rotation matrices (..., 3, 3) of unit rotors q (..., 4) = (s, b23, b31, b12).

    The Hamilton quaternion of the same rotation is (s, -b23, -b31, -b12) (REFERENCE 1).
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


def solve_rel(dtype: torch.dtype) -> float:
    """Regularisation of :func:`regularised_solve`: far below the gradient's own accuracy."""
    return 1e-10 if dtype == torch.float64 else 1e-5


def robust_rho(sq: Tensor, loss: str, scale: float) -> Tensor:
    """rho(r^2) of :mod:`gavision.losses`, written so that its first and second
    derivatives are finite everywhere (no sqrt of 0 on the branch that is not taken)."""
    c2 = float(scale) ** 2
    if loss == "l2":
        return sq
    if loss == "huber":
        outer = sq > c2
        r = torch.sqrt(torch.where(outer, sq, torch.full_like(sq, c2)))
        return torch.where(outer, 2.0 * float(scale) * r - c2, sq)
    if loss == "cauchy":
        return c2 * torch.log1p(sq / c2)
    raise ValueError(loss)


def robust_weight(sq: Tensor, loss: str, scale: float) -> Tensor:
    """IRLS weight rho'(r^2) of :mod:`gavision.losses`, with finite derivatives."""
    c2 = float(scale) ** 2
    if loss == "l2":
        return torch.ones_like(sq)
    if loss == "huber":
        outer = sq > c2
        r = torch.sqrt(torch.where(outer, sq, torch.full_like(sq, c2)))
        return torch.where(outer, float(scale) / r, torch.ones_like(sq))
    if loss == "cauchy":
        return 1.0 / (1.0 + sq / c2)
    raise ValueError(loss)


def flatten_batch(x: Tensor, batch: tuple, tail: tuple) -> Tensor:
    """Broadcast x to batch + tail and flatten the batch to one axis."""
    size = 1
    for d in batch:
        size *= int(d)
    return x.broadcast_to(batch + tail).reshape((size,) + tail)


def attach(value: Any, traced: Tensor) -> Tensor:
    """``value`` (the forward's number, exactly) carrying the gradient of ``traced``."""
    return value + (traced - traced.detach())
