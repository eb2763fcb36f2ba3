"""Time per problem against batch size B: rigid (N = 10) and PnP (N = 20).

gavision (numpy and torch), numpy SVD Kabsch, roma and kornia run each batch in one call;
pycolmap, scipy and OpenCV have no batch API and run a Python loop (capped at the sizes
where a loop still finishes in reasonable time).
"""

from __future__ import annotations

from ..harness import Context
from ..peers import loop
from . import make_3d3d, make_absolute_pose, measure, peer, seed_for

NAME = "batch"
RIGID_N, PNP_N = 10, 20


def run(ctx: Context) -> None:
    gv, npy, rm = peer(ctx, "gavision_"), peer(ctx, "numpy_"), peer(ctx, "roma_")
    pc, sp = peer(ctx, "pycolmap_"), peer(ctx, "scipy_")
    cv, ko = peer(ctx, "opencv_"), peer(ctx, "kornia_")
    loop_cap = ctx.config.pick(tiny=10, quick=1000, full=10_000)

    for B in ctx.config.pick(tiny=[1, 10, 100], quick=[1, 10, 100, 1000, 10_000],
                             full=[1, 10, 100, 1000, 10_000, 100_000]):
        prob = make_3d3d(B, RIGID_N, noise=0.01, seed=seed_for(ctx, NAME, "rigid", B))
        s, d = prob.src, prob.dst
        case = f"rigid B={B}"
        common = dict(suite=NAME, case=case, params={"B": B, "N": RIGID_N, "noise": 0.01},
                      gt_rotor=prob.rotor, gt_translation=prob.translation,
                      problems_per_call=B, success_rot_deg=None)
        rows = []
        if gv is not None:
            rows += [("gavision", "estimate_rigid [batched]", lambda: gv.rigid(s, d), True),
                     ("gavision (torch)", "estimate_rigid [batched]",
                      lambda: gv.rigid(s, d, backend="torch"), False)]
        if npy is not None:
            rows.append(("numpy", "SVD Kabsch [batched]", lambda: npy.rigid(s, d), False))
        if rm is not None:
            rows.append(("roma", "rigid_points_registration [batched]",
                         lambda: rm.rigid(s, d), False))
        if B <= loop_cap:
            if pc is not None:
                rows.append(("pycolmap", "estimate_rigid3d [loop]",
                             lambda: loop([pc.rigid(a, b) for a, b in zip(s, d)]), False))
            if sp is not None and B <= loop_cap // 10 + 1:
                rows.append(("scipy", "align_vectors [loop]",
                             lambda: loop([sp.rigid(a, b) for a, b in zip(s, d)]), False))
        for lib, method, build, ref in rows:
            measure(ctx, library=lib, method=method, build=build, reference=ref, **common)

    for B in ctx.config.pick(tiny=[1, 10], quick=[1, 10, 100, 1000],
                             full=[1, 10, 100, 1000, 10_000]):
        prob = make_absolute_pose(B, PNP_N, pixel_noise=1.0, seed=seed_for(ctx, NAME, "pnp", B))
        x, X, K, dist = prob.points2d, prob.points3d, prob.K, prob.dist
        case = f"pnp B={B}"
        import numpy as np

        common = dict(suite=NAME, case=case, params={"B": B, "N": PNP_N, "pixel_noise": 1.0},
                      gt_rotor=prob.rotor, gt_translation=prob.translation,
                      trans_scale=np.linalg.norm(prob.translation, axis=-1),
                      problems_per_call=B, success_rot_deg=None)
        rows = []
        if gv is not None:
            rows += [("gavision", "estimate_absolute_pose [batched]",
                      lambda: gv.pnp(x, X, K, dist), True),
                     ("gavision (torch)", "estimate_absolute_pose [batched]",
                      lambda: gv.pnp(x, X, K, dist, backend="torch"), False)]
        if ko is not None:
            rows.append(("kornia", "solve_pnp_dlt [batched]", lambda: ko.pnp_dlt(x, X, K), False))
        if cv is not None and B <= loop_cap:
            rows.append(("opencv", "solvePnP SQPNP [loop]",
                         lambda: loop([cv.pnp(a, b, K, dist) for a, b in zip(x, X)]), False))
        for lib, method, build, ref in rows:
            measure(ctx, library=lib, method=method, build=build, reference=ref, **common)
