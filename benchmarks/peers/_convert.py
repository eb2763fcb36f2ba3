"""Explicit convention conversions from peer formats to gavision's, in plain numpy.

Independent of gavision's own kernels on purpose: the adapters are oracles for gavision, so
they must not share its conversion code.

gavision rotor components: (s, b23, b31, b12).  Hamilton quaternion q = (w, x, y, z) of the
same rotation matrix: (w, x, y, z) = (s, -b23, -b31, -b12)  (docs/conventions.md).
"""

from __future__ import annotations

import numpy as np

__all__ = ["rotor_from_wxyz", "rotor_from_xyzw", "rotor_to_wxyz", "rotor_from_matrix",
           "rotor_from_rotvec", "matrix_from_rotor"]


def rotor_from_wxyz(q) -> np.ndarray:
    """Hamilton (w, x, y, z) -> rotor (s, b23, b31, b12) = (w, -x, -y, -z), normalised."""
    q = np.asarray(q, dtype=np.float64)
    r = np.concatenate([q[..., :1], -q[..., 1:4]], axis=-1)
    return r / np.linalg.norm(r, axis=-1, keepdims=True)


def rotor_from_xyzw(q) -> np.ndarray:
    """Hamilton (x, y, z, w) (scipy default, pycolmap, roma) -> rotor."""
    q = np.asarray(q, dtype=np.float64)
    return rotor_from_wxyz(np.concatenate([q[..., 3:4], q[..., :3]], axis=-1))


def rotor_to_wxyz(r) -> np.ndarray:
    r = np.asarray(r, dtype=np.float64)
    return np.concatenate([r[..., :1], -r[..., 1:4]], axis=-1)


def rotor_to_xyzw(r) -> np.ndarray:
    r = np.asarray(r, dtype=np.float64)
    return np.concatenate([-r[..., 1:4], r[..., :1]], axis=-1)


def rotor_from_rotvec(v) -> np.ndarray:
    """Axis-angle theta n (OpenCV rvec, scipy rotvec) -> rotor exp(-theta I n / 2)."""
    v = np.asarray(v, dtype=np.float64)
    th = np.linalg.norm(v, axis=-1, keepdims=True)
    # sin(th/2)/th with its Taylor series near 0
    k = np.where(th > 1e-8, np.sin(th / 2) / np.where(th > 1e-8, th, 1.0), 0.5 - th**2 / 48)
    return np.concatenate([np.cos(th / 2), -k * v], axis=-1)


def rotor_from_matrix(m) -> np.ndarray:
    """Rotation matrix (..., 3, 3) -> rotor, Shepperd's method (largest of w, x, y, z)."""
    m = np.asarray(m, dtype=np.float64)
    tr = np.trace(m, axis1=-2, axis2=-1)
    d = np.stack([tr, m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]], axis=-1)
    i = np.argmax(d, axis=-1)
    q = np.empty(m.shape[:-2] + (4,))
    # four candidate quaternions (w, x, y, z); pick the well-conditioned one
    c = np.stack([
        np.stack([1 + tr, m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0],
                  m[..., 1, 0] - m[..., 0, 1]], -1),
        np.stack([m[..., 2, 1] - m[..., 1, 2], 1 + 2 * m[..., 0, 0] - tr,
                  m[..., 0, 1] + m[..., 1, 0], m[..., 0, 2] + m[..., 2, 0]], -1),
        np.stack([m[..., 0, 2] - m[..., 2, 0], m[..., 0, 1] + m[..., 1, 0],
                  1 + 2 * m[..., 1, 1] - tr, m[..., 1, 2] + m[..., 2, 1]], -1),
        np.stack([m[..., 1, 0] - m[..., 0, 1], m[..., 0, 2] + m[..., 2, 0],
                  m[..., 1, 2] + m[..., 2, 1], 1 + 2 * m[..., 2, 2] - tr], -1),
    ], axis=-2)
    q = np.take_along_axis(c, i[..., None, None], axis=-2)[..., 0, :]
    return rotor_from_wxyz(q)


def matrix_from_rotor(r) -> np.ndarray:
    """Rotor -> rotation matrix via the Hamilton quaternion formula."""
    w, x, y, z = np.moveaxis(rotor_to_wxyz(r), -1, 0)
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], -2)
