"""Plain numpy baselines: batched SVD Kabsch / Umeyama and the memory-read bound.

Not a peer library but the textbook method every reader would write first (Kabsch 1976
with the reflection fix; Umeyama 1991 for the scale), batched with ``np.linalg.svd``.
"""

from __future__ import annotations

import numpy as np

from . import Call, Pose, as_f64
from ._convert import rotor_from_matrix

AVAILABLE, VERSION, WHY = True, np.__version__, ""
LIBRARY = "numpy"


def kabsch(src, dst, *, centre: bool = True, scale: bool = False):
    """(R (..., 3, 3), t (..., 3), s (...)) minimising sum |dst - s R src - t|^2."""
    a, b = np.asarray(src, float), np.asarray(dst, float)
    if centre:
        ma, mb = a.mean(axis=-2, keepdims=True), b.mean(axis=-2, keepdims=True)
        a, b = a - ma, b - mb
    h = np.swapaxes(a, -1, -2) @ b  # sum a b^T
    u, sig, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(np.swapaxes(vt, -1, -2) @ np.swapaxes(u, -1, -2)))
    sig = sig.copy()
    sig[..., 2] *= d
    vt = vt.copy()
    vt[..., 2, :] *= d[..., None]
    r = np.swapaxes(vt, -1, -2) @ np.swapaxes(u, -1, -2)
    s = np.ones(r.shape[:-2])
    if scale:
        s = sig.sum(axis=-1) / np.sum(a * a, axis=(-2, -1))
    if not centre:
        return r, np.zeros(r.shape[:-2] + (3,)), s
    t = mb[..., 0, :] - s[..., None] * np.einsum("...ij,...j->...i", r, ma[..., 0, :])
    return r, t, s


def rigid(src, dst, *, scale: bool = False) -> Call:
    s, d = as_f64(src), as_f64(dst)
    return Call(lambda: kabsch(s, d, scale=scale),
                lambda out: Pose(rotor=rotor_from_matrix(out[0]), translation=out[1],
                                 scale=out[2], success=np.ones(out[0].shape[:-2], bool)))


def rotation(src, dst) -> Call:
    s, d = as_f64(src), as_f64(dst)
    return Call(lambda: kabsch(s, d, centre=False),
                lambda out: Pose(rotor=rotor_from_matrix(out[0])))


def read_bound(src, dst) -> Call:
    """One pass over both arrays (a sum): the memory-read lower bound of any 3D-3D solver."""
    s, d = as_f64(src), as_f64(dst)
    return Call(lambda: s.sum() + d.sum(), lambda out: Pose(rotor=np.array([1.0, 0, 0, 0])))
