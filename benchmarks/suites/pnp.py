"""Absolute pose (PnP) without outliers: gavision estimate_absolute_pose vs OpenCV solvePnP
(SQPNP, EPNP, ITERATIVE), pycolmap estimate_and_refine_absolute_pose, PoseLib
estimate_absolute_pose, kornia solve_pnp_dlt.

Cases: single problems N = 10, 100, 1000 (1 px noise); a batch (loops for the per-problem
peers, native batches for gavision and kornia); accuracy against pixel noise 0-5 px.
pycolmap and PoseLib always run their LO-RANSAC before refining, even on clean data, with
their default thresholds; that is how they are called in practice, and it is noted.
"""

from __future__ import annotations

from typing import Any, Callable

import numpy as np

from ..harness import Context
from ..peers import Call, Pose, loop
from . import make_absolute_pose, measure, peer, seed_for

NAME = "pnp"
NOISE_PX = 1.0
_RANSAC_NOTE = "pycolmap / PoseLib: LO-RANSAC (their default thresholds) + refinement."


def _entries(ctx: Context, N: int) -> list[tuple[str, str, Callable | None, Callable | None, bool]]:
    """(library, method, one-problem builder, batch builder or None, reference?)."""
    gv, cv = peer(ctx, "gavision_"), peer(ctx, "opencv_")
    pc, pl, ko = peer(ctx, "pycolmap_"), peer(ctx, "poselib_"), peer(ctx, "kornia_")
    out: list[tuple[str, str, Callable | None, Callable | None, bool]] = []
    if gv is not None:
        out.append(("gavision", "estimate_absolute_pose (auto)",
                    lambda x, X, K, d: gv.pnp(x, X, K, d),
                    lambda x, X, K, d: gv.pnp(x, X, K, d), True))
        out.append(("gavision", "native call alone (share inside the public call)",
                    lambda x, X, K, d: _kernel(x, X, K, d),
                    lambda x, X, K, d: _kernel(x, X, K, d), False))
        out.append(("gavision (torch)", "estimate_absolute_pose (auto)", None,
                    lambda x, X, K, d: gv.pnp(x, X, K, d, backend="torch"), False))
        out.append(("gavision", "method=oi, refine=False",
                    lambda x, X, K, d: gv.pnp(x, X, K, d, method="oi", refine=False),
                    lambda x, X, K, d: gv.pnp(x, X, K, d, method="oi", refine=False), False))
    if cv is not None:
        for m in ("SQPNP", "EPNP", "ITERATIVE"):
            out.append(("opencv", f"solvePnP {m}",
                        lambda x, X, K, d, m=m: cv.pnp(x, X, K, d, method=m), None, False))
    if pc is not None:
        out.append(("pycolmap", "estimate_and_refine_absolute_pose",
                    lambda x, X, K, d: pc.absolute_pose(x, X, K, d), None, False))
    if pl is not None:
        out.append(("poselib", "estimate_absolute_pose",
                    lambda x, X, K, d: pl.absolute_pose(x, X, K, d), None, False))
    if ko is not None and N >= 6:
        out.append(("kornia", "solve_pnp_dlt",
                    lambda x, X, K, d: ko.pnp_dlt(x, X, K),
                    lambda x, X, K, d: ko.pnp_dlt(x, X, K), False))
    return out


def _kernel(x: np.ndarray, X: np.ndarray, K: np.ndarray, dist: Any) -> Call:
    """The native call of estimate_absolute_pose alone (pnp_estimate on prepared arrays):
    its time against the public call's is the share spent outside the native call."""
    from gavision import _native
    from gavision.absolute_pose import _RETRY_POINTS, _RETRY_PX
    from gavision.camera import camera_from_matrix, param_block
    from gavision.kernels.tuning import POSE_SCALE_BOUNDS

    nat = _native.get()
    if nat is None:
        raise ImportError("the native module is not built")
    params = param_block(camera_from_matrix(K, dist))
    u3 = np.ascontiguousarray(np.asarray(x, dtype=np.float64).reshape(-1, *x.shape[-2:]))
    X3 = np.ascontiguousarray(np.asarray(X, dtype=np.float64).reshape(-1, *X.shape[-2:]))
    rest = (*POSE_SCALE_BOUNDS, _RETRY_PX, _RETRY_POINTS, tuple(x.shape[:-2]))

    if x.ndim == 2:  # one problem: the one-problem call the public function makes
        from gavision.absolute_pose import _estimate_options

        o = _estimate_options("auto", True, "l2", 1.0, 100, False)
        u1, X1 = u3[0], X3[0]
        n = u1.shape[0]

        def run1() -> Any:
            out, inl = np.empty(8 + n), np.empty(n, bool)
            st = nat.pnp_estimate1(u1, X1, None, params, *o.args, out, inl, False)[0]
            return out, inl, st

        def convert1(r: Any) -> Pose:
            out, inl, st = r
            return Pose(rotor=out[:4], translation=out[4:7], success=np.bool_(st == 0), inliers=inl)

        return Call(run1, convert1)

    def run() -> Any:
        return nat.pnp_estimate(u3, X3, None, params, True, 0, 1.0, 100, *rest)[0]

    def convert(out: Any) -> Pose:
        return Pose(rotor=out[0], translation=out[1], success=out[4], inliers=out[7])

    return Call(run, convert)


def _problems(ctx: Context, P: int, N: int, noise: float) -> Any:
    return make_absolute_pose(P, N, pixel_noise=noise, seed=seed_for(ctx, NAME, P, N, noise))


def _run_case(ctx: Context, case: str, prob: Any, params: dict, *, batched: bool,
              timed: bool = True) -> None:
    P, N = prob.points2d.shape[:2]
    K, dist = prob.K, prob.dist
    scale = np.linalg.norm(prob.translation, axis=-1)
    for lib, method, one, many, ref in _entries(ctx, N):
        if batched and many is not None:
            build, how = (lambda many=many: many(prob.points2d, prob.points3d, K, dist)), "batched"
        elif one is not None:
            def build(one=one):
                return loop([one(x, X, K, dist) for x, X in zip(prob.points2d, prob.points3d)])

            how = "loop"
        else:
            continue
        label = f"{method} [{how}]" if batched else method
        measure(ctx, suite=NAME, case=case, library=lib, method=label, build=build,
                params=params, gt_rotor=prob.rotor, gt_translation=prob.translation,
                trans_scale=scale, problems_per_call=P, reference=ref, timed=timed,
                note=_RANSAC_NOTE if lib in ("pycolmap", "poselib") else "",
                success_rot_deg=None)


def run(ctx: Context) -> None:
    P = ctx.config.pick(tiny=3, quick=10, full=20)
    for N in ctx.config.pick(tiny=[10, 50], quick=[10, 100, 1000], full=[10, 100, 1000]):
        _run_case(ctx, f"single N={N}", _problems(ctx, P, N, NOISE_PX),
                  {"N": N, "B": 1, "pixel_noise": NOISE_PX, "problems": P}, batched=False)
    B, N = ctx.config.pick(tiny=(10, 20), quick=(100, 100), full=(1000, 100))
    _run_case(ctx, f"batch {B}x{N}", _problems(ctx, B, N, NOISE_PX),
              {"N": N, "B": B, "pixel_noise": NOISE_PX}, batched=True)
    P = ctx.config.pick(tiny=3, quick=30, full=200)
    for s in ctx.config.pick(tiny=[0.0, 2.0], quick=[0.0, 1.0, 2.0, 5.0],
                             full=[0.0, 0.5, 1.0, 2.0, 3.0, 5.0]):
        _run_case(ctx, f"noise {s:g}px N=100", _problems(ctx, P, 100, s),
                  {"N": 100, "pixel_noise": s, "problems": P}, batched=True, timed=False)
