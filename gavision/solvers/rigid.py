"""Rotors, rigid motions and similarities from 3D-3D correspondences (kernels).

Problem. Given points a_i (source frame) and b_i (target frame), weights
w_i >= 0, find the rotor R (and optionally scale s, translation t) with

    b_i ~ s R a_i R~ + t        (tgt_from_src)

Two solvers live here, both branch-free and batched over leading axes:

* **Reciprocal frame** (exact, for three independent pairs). For a frame
  {a_k} with reciprocal frame {a^k} (a^k . a_j = delta_kj) and b_k = R a_k R~,
  for every even X

      psi_X = X + sum_k b_k X a^k = 4 <R~ X>_0 R.

  With M = sum_k b_k (a^k)^T (= B A^-1) the sum is sum_ij M_ij e_i X e_j, so
  the four choices X in {1, e23, e31, e12} give exactly the four candidates of
  Shepperd's method on M; the largest one is kept (``kernels.rotor.matrix_to_rotor``)
  so the error stays near machine precision at every angle, exactly 180 degrees
  included (X = 1 alone gives psi = 4 cos(theta/2) R, which vanishes at pi).
  det M < 0 means a reflection: no rotor exists.

* **Least squares** (any N): the weighted moments and QCP rotor, reference kernels in
  :mod:`gavision.kernels.moments`, re-exported here as the solver API.

Rotor components are (s, b23, b31, b12); the Hamilton quaternion of the
rotor is (s, -b23, -b31, -b12) (docs/conventions.md).
"""

from __future__ import annotations

from typing import Any

from ..kernels import rotor as K
from .._backend import as_floats, eps
from ..errors import ShapeError
from ..kernels.moments import (  # noqa: F401  (re-exported: the least-squares solver API)
    _BLOCK,
    _ONE_GEMM_BELOW,
    _columns,
    _device,
    Moments,
    degenerate_tolerance,
    fast_namespace,
    horn_matrix,
    moment_entries,
    qcp_entries,
    rotor_from_covariance,
    rotor_from_covariance_eigh,
    use_eigh,
    weighted_moments,
)

Array = Any

__all__ = [
    "degenerate_tolerance",
    "fast_namespace",
    "horn_matrix",
    "rigid_from_three_points",
    "rotor_from_covariance",
    "rotor_from_covariance_eigh",
    "rotor_from_frames",
    "weighted_moments",
]


# --------------------------------------------------------------------------
# reciprocal frame
# --------------------------------------------------------------------------
def rotor_from_frames(a: Array, b: Array) -> tuple[Array, Array, Array]:
    """Exact rotor R with b_k = R a_k R~ from two frames, by the reciprocal frame.

    Args:
        a: (..., 3, 3) source frame, row k is the vector a_k.
        b: (..., 3, 3) target frame, row k is b_k (same units as ``a``).

    Returns:
        (components, valid, reflection): rotor components (..., 4) with scalar
        >= 0; ``valid`` (...) bool, False where either frame is (numerically)
        degenerate (|det| <= 1e3 eps |a_1||a_2||a_3|) or the frames have
        opposite handedness; ``reflection`` (...) bool, True where both frames
        are non-degenerate but det(A) det(B) < 0 (no rotor exists). Invalid
        problems still get finite components (from M = B A^-1 with a safe
        determinant, identity if M vanishes).

    psi_X = X + b_k X a^k for X in {1, e23, e31, e12} (module docstring),
    evaluated as Shepperd's method on M = sum_k b_k (a^k)^T; exact for exact
    data at every angle including 180 degrees. Noisy frames give a rotor close
    to, but not equal to, the least-squares one.
    """
    a, b = as_floats(("a", "b"), a, b)
    for name, x in (("a", a), ("b", b)):
        if x.ndim < 2 or tuple(x.shape[-2:]) != (3, 3):
            raise ShapeError(f"{name}: expected shape (..., 3, 3), got {tuple(x.shape)}")
    return _rotor_from_frames(a, b)


def _frame_det(a: Array) -> tuple[Array, Array, Array]:
    """Reciprocal-frame numerators (a2 x a3, a3 x a1, a1 x a2), det and a scale."""
    xp = fast_namespace(a)
    a1, a2, a3 = a[..., 0, :], a[..., 1, :], a[..., 2, :]
    c1, c2, c3 = K.cross(a2, a3), K.cross(a3, a1), K.cross(a1, a2)
    det = xp.sum(a1 * c1, axis=-1)
    n = xp.linalg.vector_norm
    size = n(a1, axis=-1) * n(a2, axis=-1) * n(a3, axis=-1)
    return xp.stack([c1, c2, c3], axis=-2), det, size


def _rotor_from_frames(a: Array, b: Array) -> tuple[Array, Array, Array]:
    xp = fast_namespace(a, b)
    tol = 1e3 * eps(a)
    num_a, det_a, size_a = _frame_det(a)
    _, det_b, size_b = _frame_det(b)
    ok_a = xp.abs(det_a) > tol * size_a
    ok_b = xp.abs(det_b) > tol * size_b
    reflection = ok_a & ok_b & ((det_a > 0) != (det_b > 0))
    valid = ok_a & ok_b & ~reflection
    safe = xp.where(ok_a, det_a, xp.ones_like(det_a))
    recip = num_a / safe[..., None, None]  # rows a^k
    # M_ij = sum_k b_k[i] a^k[j]
    m = xp.matmul(xp.matrix_transpose(b), recip)
    eye = xp.eye(3, dtype=m.dtype, device=_device(m))
    m = xp.where(ok_a[..., None, None], m, eye)
    return K.matrix_to_rotor(m), valid, reflection


def rigid_from_three_points(src3: Array, dst3: Array) -> tuple[Array, Array, Array]:
    """Minimal rigid solver: R, t with dst_k = R src_k R~ + t from three pairs.

    Args:
        src3: (..., 3, 3) three source points (rows), any length unit.
        dst3: (..., 3, 3) the three matching target points (same unit).

    Returns:
        (components (..., 4), translation (..., 3), valid (...)). The frames
        (p2 - p1, p3 - p1, (p2 - p1) x (p3 - p1)) are built on both sides (the
        centred points of a triangle are coplanar, so they cannot serve as a
        frame themselves) and passed to the reciprocal-frame solver;
        t = mean(dst) - R mean(src) R~. ``valid`` is False for (near-)collinear
        samples on either side; their outputs are finite but meaningless.
        Both frames are right-handed by construction, so no reflection arises.
        With noisy points the result is close to, but not, the least-squares
        fit (use it as a RANSAC hypothesis and refit on the inliers).
    """
    src3, dst3 = as_floats(("src3", "dst3"), src3, dst3)
    for name, x in (("src3", src3), ("dst3", dst3)):
        if x.ndim < 2 or tuple(x.shape[-2:]) != (3, 3):
            raise ShapeError(f"{name}: expected shape (..., 3, 3), got {tuple(x.shape)}")
    xp = fast_namespace(src3, dst3)

    def frame(p: Array) -> Array:
        d1 = p[..., 1, :] - p[..., 0, :]
        d2 = p[..., 2, :] - p[..., 0, :]
        return xp.stack([d1, d2, K.cross(d1, d2)], axis=-2)

    # For (d1, d2, d1 x d2), det = |d1 x d2|^2 and the size is |d1||d2||d1 x d2|,
    # so the validity test compares sin(angle) with 1e3 eps.
    comps, valid, _ = _rotor_from_frames(frame(src3), frame(dst3))
    ca = xp.mean(src3, axis=-2)
    cb = xp.mean(dst3, axis=-2)
    t = cb - K.rotor_apply(comps, ca)
    return comps, t, valid
