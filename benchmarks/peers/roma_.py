"""roma adapter (torch): rigid_points_registration (batched), special_procrustes, slerp.

Conventions: ``rigid_points_registration(x, y)`` returns (R, t[, s]) with y ~ s R x + t,
R as (..., 3, 3) matrices; quaternions are Hamilton xyzw.  Inputs are converted to torch
float64 with ``torch.from_numpy`` (zero-copy) when the Call is built.
"""

from __future__ import annotations

import numpy as np

from . import Call, Pose, as_f64
from ._convert import rotor_from_matrix

try:
    import roma
    import torch

    AVAILABLE, VERSION, WHY = True, roma.__version__, ""
except ImportError as exc:
    AVAILABLE, VERSION, WHY = False, None, str(exc)

LIBRARY = "roma"


def _np(t) -> np.ndarray:
    return t.detach().cpu().numpy()


def rigid(src, dst, *, scale: bool = False) -> Call:
    """(..., N, 3) batched Kabsch / Umeyama."""
    x, y = torch.from_numpy(as_f64(src)), torch.from_numpy(as_f64(dst))

    def run():
        with torch.no_grad():
            return roma.rigid_points_registration(x, y, compute_scaling=scale)

    def convert(out) -> Pose:
        r, t = out[0], out[1]
        s = _np(out[2]) if scale else np.ones(r.shape[:-2])
        return Pose(rotor=rotor_from_matrix(_np(r)), translation=_np(t), scale=s,
                    success=np.ones(r.shape[:-2], bool))

    return Call(run, convert)


def rotation(src, dst) -> Call:
    """dst ~ R src without centring: special_procrustes(sum dst src^T), batched."""
    x, y = torch.from_numpy(as_f64(src)), torch.from_numpy(as_f64(dst))

    def run():
        with torch.no_grad():
            return roma.special_procrustes(y.transpose(-1, -2) @ x)

    return Call(run, lambda r: Pose(rotor=rotor_from_matrix(_np(r))))


def slerp_pairs(q0, q1, t: float):
    """Slerp of B xyzw quaternion pairs (B, 4) at one common time ``t``.

    ``unitquat_slerp(q0, q1, steps)`` returns (len(steps), B, 4): an outer product over
    steps, so one step is the element-wise case.
    """
    steps = torch.tensor([float(t)], dtype=q0.dtype)
    with torch.no_grad():
        return roma.unitquat_slerp(q0, q1, steps, shortest_arc=True)[0]
