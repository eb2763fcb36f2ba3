"""Branch-free kernels on raw component arrays (array API, any backend).

Rotor / even-element components are ``(..., 4) = (s, b23, b31, b12)``, i.e.
psi = s + b23 e23 + b31 e31 + b12 e12 = s + I v with v = (b23, b31, b12)
(because I e1 = e23, I e2 = e31, I e3 = e12).  The Hamilton quaternion with
the same rotation matrix is q = (s, -b23, -b31, -b12) (REFERENCE section 1).

These functions do no validation; the public layer validates once.
"""

from __future__ import annotations

from typing import Any

from ._backend import namespace

Array = Any


def split4(r: Array) -> tuple[Array, Array, Array, Array]:
    return r[..., 0], r[..., 1], r[..., 2], r[..., 3]


def even_mul(a: Array, b: Array) -> Array:
    """Geometric product of two even elements (s + I v).

    (w1 + I v1)(w2 + I v2) = (w1 w2 - v1.v2) + I (w1 v2 + w2 v1 - v1 x v2).
    """
    xp = namespace(a, b)
    w1, x1, y1, z1 = split4(a)
    w2, x2, y2, z2 = split4(b)
    return xp.stack(
        [
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
            w1 * x2 + w2 * x1 - (y1 * z2 - z1 * y2),
            w1 * y2 + w2 * y1 - (z1 * x2 - x1 * z2),
            w1 * z2 + w2 * z1 - (x1 * y2 - y1 * x2),
        ],
        axis=-1,
    )


def even_reverse(a: Array) -> Array:
    """Reverse of an even element: s + I v -> s - I v."""
    xp = namespace(a)
    return xp.concat([a[..., :1], -a[..., 1:]], axis=-1)


def rotor_from_quat_wxyz(q: Array) -> Array:
    """Hamilton (w, x, y, z) -> rotor components (w, -x, -y, -z)."""
    return even_reverse(q)


def rotor_to_quat_wxyz(r: Array) -> Array:
    return even_reverse(r)


def rotor_apply(r: Array, v: Array) -> Array:
    """Sandwich R v R~ for unit rotors, vectorised.

    With q = (w, u) = (s, -b) the Hamilton quaternion, R v R~ = v + 2w (u x v)
    + 2 u x (u x v).
    """
    xp = namespace(r, v)
    w = r[..., 0:1]
    u = -r[..., 1:4]
    t = 2.0 * cross(u, v)
    return v + w * t + cross(u, t)


def cross(a: Array, b: Array) -> Array:
    xp = namespace(a, b)
    a1, a2, a3 = a[..., 0], a[..., 1], a[..., 2]
    b1, b2, b3 = b[..., 0], b[..., 1], b[..., 2]
    return xp.stack([a2 * b3 - a3 * b2, a3 * b1 - a1 * b3, a1 * b2 - a2 * b1], axis=-1)


def rotor_to_matrix(r: Array) -> Array:
    """Rotation matrix (..., 3, 3) of (not necessarily unit) rotor components.

    Divides by |r|^2, so any non-zero even element gives its rotation.
    """
    xp = namespace(r)
    w, x, y, z = r[..., 0], -r[..., 1], -r[..., 2], -r[..., 3]
    n = w * w + x * x + y * y + z * z
    s = 2.0 / n
    xx, yy, zz = x * x * s, y * y * s, z * z * s
    xy, xz, yz = x * y * s, x * z * s, y * z * s
    wx, wy, wz = w * x * s, w * y * s, w * z * s
    rows = [
        xp.stack([1.0 - (yy + zz), xy - wz, xz + wy], axis=-1),
        xp.stack([xy + wz, 1.0 - (xx + zz), yz - wx], axis=-1),
        xp.stack([xz - wy, yz + wx, 1.0 - (xx + yy)], axis=-1),
    ]
    return xp.stack(rows, axis=-2)


def matrix_to_rotor(m: Array) -> Array:
    """Rotor of a rotation matrix (..., 3, 3), Shepperd's branch-free form.

    All four candidate (unnormalised) quaternions are formed and the one with
    the largest norm is kept (selection by ``where``), then normalised. The
    sign is made canonical (scalar >= 0).
    """
    xp = namespace(m)
    m00, m01, m02 = m[..., 0, 0], m[..., 0, 1], m[..., 0, 2]
    m10, m11, m12 = m[..., 1, 0], m[..., 1, 1], m[..., 1, 2]
    m20, m21, m22 = m[..., 2, 0], m[..., 2, 1], m[..., 2, 2]
    tr = m00 + m11 + m22
    # candidates as Hamilton (w, x, y, z), each = 4 * (component) * q
    c0 = xp.stack([1.0 + tr, m21 - m12, m02 - m20, m10 - m01], axis=-1)
    c1 = xp.stack([m21 - m12, 1.0 + m00 - m11 - m22, m01 + m10, m02 + m20], axis=-1)
    c2 = xp.stack([m02 - m20, m01 + m10, 1.0 - m00 + m11 - m22, m12 + m21], axis=-1)
    c3 = xp.stack([m10 - m01, m02 + m20, m12 + m21, 1.0 - m00 - m11 + m22], axis=-1)
    d = xp.stack([1.0 + tr, 1.0 + m00 - m11 - m22, 1.0 - m00 + m11 - m22, 1.0 - m00 - m11 + m22], axis=-1)
    best = xp.argmax(d, axis=-1)
    q = xp.where((best == 0)[..., None], c0, c1)
    q = xp.where((best == 2)[..., None], c2, q)
    q = xp.where((best == 3)[..., None], c3, q)
    q = q / xp.linalg.vector_norm(q, axis=-1, keepdims=True)
    q = xp.where(q[..., 0:1] < 0, -q, q)
    return rotor_from_quat_wxyz(q)


def normalize(r: Array) -> Array:
    xp = namespace(r)
    return r / xp.linalg.vector_norm(r, axis=-1, keepdims=True)
