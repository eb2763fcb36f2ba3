"""Robust estimation with outliers: rigid (N = 1000) and PnP (N = 1000) at outlier ratios
0-90 %, every library with the same threshold, confidence and iteration limits.

Rigid: gavision estimate_rigid(ransac=...) vs pycolmap estimate_rigid3d_robust (LO-RANSAC)
and OpenCV estimateAffine3D (a 12-dof *affine* RANSAC, labelled so; OpenCV has no rigid
RANSAC and no iteration cap for it).  PnP: gavision estimate_absolute_pose(ransac=...) vs
pycolmap estimate_and_refine_absolute_pose, PoseLib estimate_absolute_pose, OpenCV
solvePnPRansac (classic, EPnP) and USAC_MAGSAC.

Success = rotation error < 1 degree and translation error < 5 % (PnP: of |t_gt|; rigid: of
the unit scene size).  ``reported_success_rate`` is what each library claimed and
``false_success_rate`` the claimed successes that were wrong.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..harness import Context
from ..peers import loop
from . import make_3d3d, make_absolute_pose, measure, peer, seed_for

NAME = "ransac"
RIGID_NOISE, RIGID_THRESHOLD = 0.01, 0.05  # world units; threshold ~ 3 sigma of |e| in 3D
PNP_NOISE, PNP_THRESHOLD = 1.0, 4.0  # pixels
CONFIDENCE, MAX_ITERATIONS, MIN_ITERATIONS = 0.9999, 10_000, 100


def _ratios(ctx: Context) -> list[float]:
    return ctx.config.pick(tiny=[0.0, 0.5], quick=[0.0, 0.25, 0.5, 0.75, 0.9],
                           full=[0.0, 0.25, 0.5, 0.75, 0.9])


def _gavision_rows(ctx, gv, case, params, batch_build, one_build, common) -> None:
    """gavision batched over the problems when it can, else a loop (recorded as such)."""
    rec = measure(ctx, case=case, library="gavision", method="RANSAC [batched]",
                  build=batch_build, reference=True, params=params, **common)
    if rec is None:
        measure(ctx, case=case, library="gavision", method="RANSAC [loop]", build=one_build,
                reference=True, params=params, **common)


def run(ctx: Context) -> None:
    gv, pc = peer(ctx, "gavision_"), peer(ctx, "pycolmap_")
    cv, pl = peer(ctx, "opencv_"), peer(ctx, "poselib_")
    P = ctx.config.pick(tiny=2, quick=3, full=20)
    N = ctx.config.pick(tiny=100, quick=1000, full=1000)
    opts = {"confidence": CONFIDENCE, "max_iterations": MAX_ITERATIONS,
            "min_iterations": MIN_ITERATIONS, "seed": ctx.config.seed % 100_000}

    # ---------------------------------------------------------------- rigid
    for ratio in _ratios(ctx):
        prob = make_3d3d(P, N, noise=RIGID_NOISE, outlier_ratio=ratio,
                         seed=seed_for(ctx, NAME, "rigid", ratio))
        src, dst = prob.src, prob.dst
        case = f"rigid {int(round(100 * ratio))}% outliers"
        params = {"N": N, "problems": P, "outlier_ratio": ratio, "noise": RIGID_NOISE,
                  "threshold": RIGID_THRESHOLD, **opts}
        common: dict[str, Any] = dict(suite=NAME, gt_rotor=prob.rotor,
                                      gt_translation=prob.translation, trans_scale=1.0,
                                      problems_per_call=P)
        ro = dict(threshold=RIGID_THRESHOLD, **opts)
        if gv is not None:
            _gavision_rows(ctx, gv, case, params,
                           lambda: gv.rigid_ransac(src, dst, **ro),
                           lambda: loop([gv.rigid_ransac(s, d, **ro) for s, d in zip(src, dst)]),
                           common)
        if pc is not None:
            measure(ctx, case=case, library="pycolmap", method="estimate_rigid3d_robust",
                    build=lambda: loop([pc.rigid_robust(s, d, **ro) for s, d in zip(src, dst)]),
                    params=params, **common)
        if cv is not None:
            measure(ctx, case=case, library="opencv", method="estimateAffine3D [affine RANSAC]",
                    build=lambda: loop([cv.affine_ransac(s, d, threshold=RIGID_THRESHOLD,
                                                         confidence=CONFIDENCE)
                                        for s, d in zip(src, dst)]),
                    params=params, note="OpenCV: 12-dof affine model, fixed internal "
                    "iteration cap; rotation = polar factor of its linear part.", **common)

    # ---------------------------------------------------------------- PnP
    for ratio in _ratios(ctx):
        prob = make_absolute_pose(P, N, pixel_noise=PNP_NOISE, outlier_ratio=ratio,
                                  seed=seed_for(ctx, NAME, "pnp", ratio))
        x, X, K, dist = prob.points2d, prob.points3d, prob.K, prob.dist
        case = f"pnp {int(round(100 * ratio))}% outliers"
        params = {"N": N, "problems": P, "outlier_ratio": ratio, "pixel_noise": PNP_NOISE,
                  "threshold": PNP_THRESHOLD, **opts}
        common = dict(suite=NAME, gt_rotor=prob.rotor, gt_translation=prob.translation,
                      trans_scale=np.linalg.norm(prob.translation, axis=-1),
                      problems_per_call=P)
        ro = dict(threshold=PNP_THRESHOLD, **opts)
        if gv is not None:
            _gavision_rows(ctx, gv, case, params,
                           lambda: gv.pnp_ransac(x, X, K, dist, **ro),
                           lambda: loop([gv.pnp_ransac(a, b, K, dist, **ro)
                                         for a, b in zip(x, X)]),
                           common)
        if pc is not None:
            measure(ctx, case=case, library="pycolmap",
                    method="estimate_and_refine_absolute_pose",
                    build=lambda: loop([pc.absolute_pose(a, b, K, dist, **ro)
                                        for a, b in zip(x, X)]), params=params, **common)
        if pl is not None:
            measure(ctx, case=case, library="poselib", method="estimate_absolute_pose",
                    build=lambda: loop([pl.absolute_pose(a, b, K, dist, **ro)
                                        for a, b in zip(x, X)]), params=params, **common)
        if cv is not None:
            cvo = dict(threshold=PNP_THRESHOLD, confidence=CONFIDENCE,
                       max_iterations=MAX_ITERATIONS, seed=opts["seed"])
            for m, label in (("classic", "solvePnPRansac (EPnP)"),
                             ("magsac", "solvePnPRansac USAC_MAGSAC")):
                measure(ctx, case=case, library="opencv", method=label,
                        build=lambda m=m: loop([cv.pnp_ransac(a, b, K, dist, method=m, **cvo)
                                                for a, b in zip(x, X)]),
                        params=params, note="OpenCV RANSAC has no minimum iteration count.",
                        **common)
