"""Shared body of the rotation and rigid suites (3D-3D least squares, no outliers)."""

from __future__ import annotations

from typing import Any, Callable

from ..harness import Context
import numpy as np

from ..peers import Call, loop
from . import make_3d3d, measure, peer, seed_for

NOISE = 0.01  # world units on points in [-1, 1]^3: a realistic QCP/Newton workload


def _sizes(ctx: Context) -> list[int]:
    return ctx.config.pick(tiny=[10, 100], quick=[10, 100, 1000, 100_000],
                           full=[10, 100, 1000, 1_000_000])


def _batches(ctx: Context) -> list[tuple[int, int]]:
    return ctx.config.pick(tiny=[(20, 10)], quick=[(200, 100), (1000, 10)],
                           full=[(1000, 100), (10_000, 10)])


def native_share(ctx: Context, public: dict, suite: str, case: str, src: Any, dst: Any, mode: int,
                 N: int, P: int) -> None:
    """The native call alone (``rigid_estimate1``, what the public call wraps), recorded with
    the share of the public call's time spent outside it (validation, result assembly)."""
    from gavision import _native

    nat = _native.get()
    if nat is None or public.get("time_s") is None:
        return
    pairs = [(np.ascontiguousarray(s), np.ascontiguousarray(d)) for s, d in zip(src, dst)]
    rec = measure(ctx, suite=suite, case=case, library="gavision",
                  method="native call alone (rigid_estimate1)",
                  build=lambda: Call(lambda: [nat.rigid_estimate1(s, d, None, mode, np.empty(10)) for s, d in pairs],
                                     lambda raw: None),
                  params={"N": N, "B": 1, "noise": NOISE, "problems": P}, problems_per_call=P)
    if rec is not None and rec.get("time_s") is not None:
        tp, tn = public["time_s"]["median"], rec["time_s"]["median"]
        share = max(0.0, 1.0 - tn / tp) if tp > 0 else 0.0
        public["outside_native_share"] = share
        rec["note"] = f"public call {tp / P * 1e6:.2f} us, of which {share:.0%} outside the native call"


def run_threed(ctx: Context, suite: str) -> None:
    """suite: "rotation" (dst = R src, uncentred) or "rigid" (dst = R src + t)."""
    rot_only = suite == "rotation"
    gv = peer(ctx, "gavision_")
    sp = peer(ctx, "scipy_")
    npy = peer(ctx, "numpy_")
    rm = peer(ctx, "roma_")
    pc = None if rot_only else peer(ctx, "pycolmap_")
    cv = None if rot_only else peer(ctx, "opencv_")
    p_small = ctx.config.pick(tiny=3, quick=10, full=20)
    ctx.skip(f"kornia ({suite})", "kornia has no Kabsch/Umeyama solver")

    def problems(P: int, N: int, **kw: Any):
        prob = make_3d3d(P, N, noise=NOISE, seed=seed_for(ctx, suite, P, N, kw), **kw)
        dst = prob.dst - prob.translation[:, None, :] if rot_only else prob.dst
        gt_t = None if rot_only else prob.translation
        return prob.src, dst, prob.rotor, gt_t, prob

    # per library: (library, method, builder for one problem or None, builder for a whole
    # batch or None (then a loop of single calls), gavision's reference row?, note)
    Entry = tuple[str, str, "Callable | None", "Callable | None", bool, str]

    def entries(scale: bool = False) -> list[Entry]:
        out = []
        if gv is not None:
            if rot_only:
                many = lambda s, d, b="numpy": gv.rotation(s, d, backend=b)  # noqa: E731
                name = "estimate_rotation"
            else:
                many = lambda s, d, b="numpy": gv.rigid(s, d, scale=scale, backend=b)  # noqa: E731
                name = f"estimate_rigid(scale={scale})"
            # the same function serves one problem (N, 3) and a batch (B, N, 3)
            out.append(("gavision", name, many, many, True, ""))
            out.append(("gavision (torch)", name, None,
                        lambda s, d, m=many: m(s, d, "torch"), False, ""))
        if sp is not None and not scale:
            out.append(("scipy", "align_vectors" + ("" if rot_only else " (centred)"),
                        sp.rotation if rot_only else sp.rigid, None, False, ""))
        if npy is not None:
            f = npy.rotation if rot_only else (lambda s, d: npy.rigid(s, d, scale=scale))
            out.append(("numpy", "SVD Kabsch" + (" + Umeyama scale" if scale else ""), f, f,
                        False, ""))
        if rm is not None:
            f = rm.rotation if rot_only else (lambda s, d: rm.rigid(s, d, scale=scale))
            out.append(("roma", "special_procrustes" if rot_only else
                        "rigid_points_registration", f, f, False, ""))
        if pc is not None:
            out.append(("pycolmap", "estimate_sim3d" if scale else "estimate_rigid3d",
                        pc.similarity if scale else pc.rigid, None, False, ""))
        if cv is not None:
            out.append(("opencv", "estimateAffine3D(force_rotation) [Umeyama]", cv.umeyama,
                        None, False, "" if scale else "OpenCV's Umeyama also estimates a scale."))
        return out

    def single_cases(prefix: str, sizes: list[int], scale: bool, bound: bool) -> None:
        for N in sizes:
            P = p_small if N <= 10_000 else 1
            src, dst, gt_r, gt_t, _ = problems(P, N)
            case = f"{prefix} N={N}"
            for lib, method, one, _many, ref, note in entries(scale):
                if one is None:
                    continue
                rec = measure(ctx, suite=suite, case=case, library=lib, method=method,
                              build=lambda one=one: loop([one(s, d) for s, d in zip(src, dst)]),
                              params={"N": N, "B": 1, "noise": NOISE, "problems": P},
                              gt_rotor=gt_r, gt_translation=gt_t, problems_per_call=P,
                              reference=ref, note=note, success_rot_deg=None)
                if lib == "gavision" and rec is not None:
                    native_share(ctx, rec, suite, case, src, dst, 0 if rot_only else (2 if scale else 1), N, P)
            if bound and N == max(sizes) and npy is not None:
                measure(ctx, suite=suite, case=case, library="numpy",
                        method="sum over src and dst (memory-read bound)",
                        build=lambda: npy.read_bound(src[0], dst[0]),
                        params={"N": N, "B": 1}, problems_per_call=1,
                        note="read bound: one pass over the 48 N bytes of input")

    single_cases("single", _sizes(ctx), scale=False, bound=True)
    for B, N in _batches(ctx):
        src, dst, gt_r, gt_t, _ = problems(B, N)
        case = f"batch {B}x{N}"
        for lib, method, one, many, ref, note in entries(False):
            if many is not None:
                build, how = (lambda many=many: many(src, dst)), "batched"
            else:
                build, how = (lambda one=one: loop([one(s, d) for s, d in zip(src, dst)])), "loop"
            measure(ctx, suite=suite, case=case, library=lib, method=f"{method} [{how}]",
                    build=build, params={"N": N, "B": B, "noise": NOISE},
                    gt_rotor=gt_r, gt_translation=gt_t, problems_per_call=B,
                    reference=ref, note=note, success_rot_deg=None)
    if not rot_only:
        single_cases("similarity", ctx.config.pick(tiny=[20], quick=[100], full=[100, 1000]),
                     scale=True, bound=False)


