"""kornia adapter (torch): ``solve_pnp_dlt``, batched; kornia has no Kabsch/Umeyama.

Conventions: ``solve_pnp_dlt(world_points (B, N, 3), img_points (B, N, 2), K (B, 3, 3))``
returns world_to_cam (B, 3, 4) = [R | t], i.e. cam_from_world.  Needs N >= 6 and a
non-planar scene; no distortion.
"""

from __future__ import annotations

import numpy as np

from . import Call, Pose, as_f64
from ._convert import rotor_from_matrix

try:
    import kornia
    import torch
    from kornia.geometry.calibration import solve_pnp_dlt

    AVAILABLE, VERSION, WHY = True, kornia.__version__, ""
except ImportError as exc:
    AVAILABLE, VERSION, WHY = False, None, str(exc)

LIBRARY = "kornia"


def pnp_dlt(points2d, points3d, K) -> Call:
    """Batched DLT: points (B, N, 2) / (B, N, 3) (or unbatched (N, ...)); K (3, 3) or (B, 3, 3)."""
    x, X = as_f64(points2d), as_f64(points3d)
    single = X.ndim == 2
    if single:
        x, X = x[None], X[None]
    k = np.broadcast_to(as_f64(K), (X.shape[0], 3, 3)).copy()
    xt, Xt, kt = torch.from_numpy(x), torch.from_numpy(X), torch.from_numpy(k)

    def run():
        with torch.no_grad():
            return solve_pnp_dlt(Xt, xt, kt)

    def convert(P) -> Pose:
        P = P.detach().cpu().numpy()
        ok = np.all(np.isfinite(P), axis=(-2, -1))
        Pm = np.where(ok[:, None, None], P, np.eye(3, 4))
        r, t = rotor_from_matrix(Pm[:, :, :3]), Pm[:, :, 3]
        if single:
            return Pose(rotor=r[0], translation=t[0], success=bool(ok[0]))
        return Pose(rotor=r, translation=t, success=ok)

    return Call(run, convert)
