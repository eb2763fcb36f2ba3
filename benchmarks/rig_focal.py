"""Rigs and unknown focal length: gavision vs PoseLib and pycolmap, accuracy and time, one run.

    PYTHONPATH=. python benchmarks/rig_focal.py [--seeds 10] [--only focal|relrig] [--p4pf-problems 2000]

Generalized absolute pose: 4 cameras, N = 200, 1 px noise, 0 / 25 / 50 / 75 % outliers,
gavision ``estimate_generalized_absolute_pose`` vs PoseLib
``estimate_generalized_absolute_pose`` (both 4 px threshold). Unknown focal: N = 100, 1 px,
0 / 30 / 50 % outliers, gavision ``estimate_absolute_pose_focal`` vs pycolmap
``estimate_and_refine_absolute_pose`` (estimate + refine focal; PoseLib has only the
minimal ``p4pf``, no robust entry point; it is compared with gavision's P4Pf in the
minimal-solver table: share of noise-free problems exact to 1e-10 / 1e-6 and time per
problem), with the ML bound (LM on exactly the true inliers) and the number of hypotheses
gavision's RANSAC drew. Generalized relative pose: 3 cameras, N = 150
matches (cross-camera included), 1 px noise, 0 / 25 / 50 % outliers, threshold 2 px Sampson,
gavision ``estimate_generalized_relative_pose`` (native, and its numpy reference) vs PoseLib
``estimate_generalized_relative_pose``: rotation (deg) and metric translation errors.
Medians over seeds: rotation error (deg), focal error (relative), time per call (ms) of
the native path (numpy input, the default) and of the array-API reference path (the same
call with native kernels off) in the same run; ratios are gavision / peer time. One
warm-up call per case before timing; the generalized relative pose rows keep the best of
``--repeats`` (3) calls per problem for gavision and PoseLib alike.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

import gavision as gv  # noqa: E402
from gavision.kernels.dispatch import set_native_enabled  # noqa: E402
from test_generalized import _focal_scene, _rig, _scene  # noqa: E402
import test_generalized_relative as _grel  # noqa: E402


def _rot_deg(Ra: np.ndarray, Rb: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip((np.trace(Ra.T @ Rb) - 1) / 2, -1, 1))))


def _timed(f):
    t0 = time.perf_counter()
    out = f()
    return out, (time.perf_counter() - t0) * 1e3


def _best_ms(f, repeats: int):
    """The call's output and its best time of `repeats` calls (ms): the least disturbed
    by other processes on a shared machine."""
    out, best = None, np.inf
    for _ in range(max(repeats, 1)):
        out, ms = _timed(f)
        best = min(best, ms)
    return out, best


def _reference_ms(f) -> float:
    set_native_enabled(False)
    try:
        return _timed(f)[1]
    finally:
        set_native_enabled(True)


def rig_rows(seeds: int) -> list[str]:
    import poselib

    rows = ["| outliers | gavision rot err (deg) | PoseLib rot err | gavision ms | reference ms | PoseLib ms "
            "| gavision / PoseLib time | gavision success |",
            "|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for frac in (0.0, 0.25, 0.5, 0.75):
        ge, pe, gt, rt, pt, gs = [], [], [], [], [], []
        for seed in range(seeds):
            rng = np.random.default_rng(1000 + seed)
            rig = _rig(rng)
            u, idx, X, R, t = _scene(rng, rig, 200, noise=1.0, outliers=frac)
            call = lambda: gv.estimate_generalized_absolute_pose(  # noqa: E731
                u, idx, X, rig, ransac=gv.RansacOptions(threshold=4.0, seed=seed))
            call()
            est, ms = _timed(call)
            rt.append(_reference_ms(call))
            ge.append(_rot_deg(np.asarray(est.rotor.as_matrix()), R))
            gt.append(ms)
            gs.append(bool(est.success))
            Rj, tj = rig._matrices()
            exts = []
            for j in range(rig.num_cameras):
                e = poselib.CameraPose()
                e.R, e.t = Rj[j], tj[j]
                exts.append(e)
            cams = [{"model": "PINHOLE", "width": 640, "height": 480, "params": [600, 600, 320, 240]}] * rig.num_cameras
            p2 = [u[idx == j] for j in range(rig.num_cameras)]
            p3 = [X[idx == j] for j in range(rig.num_cameras)]
            pcall = lambda: poselib.estimate_generalized_absolute_pose(  # noqa: E731
                p2, p3, exts, cams, {"max_reproj_error": 4.0}, {})
            pcall()
            (pose, _), ms = _timed(pcall)
            pe.append(_rot_deg(pose.R, R))
            pt.append(ms)
        rows.append(f"| {frac:.0%} | {np.median(ge):.4f} | {np.median(pe):.4f} | {np.median(gt):.1f} | "
                    f"{np.median(rt):.1f} | {np.median(pt):.1f} | {np.median(gt) / np.median(pt):.2f} | "
                    f"{np.mean(gs):.0%} |")
    return rows


def focal_rows(seeds: int) -> list[str]:
    import pycolmap

    rows = ["| outliers | gavision focal err | pycolmap focal err | ML on the true inliers focal err "
            "| gavision rot err (deg) | pycolmap rot err "
            "| gavision ms | reference ms | pycolmap ms | gavision / pycolmap time | gavision hypotheses |",
            "|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for frac in (0.0, 0.3, 0.5):
        gf, pf, of, gr, pr, gt, rt, pt, hy = [], [], [], [], [], [], [], [], []
        for seed in range(seeds):
            rng = np.random.default_rng(2000 + seed)
            u, X, R, t = _focal_scene(rng, 100, noise=1.0, outliers=frac)
            call = lambda: gv.estimate_absolute_pose_focal(  # noqa: E731
                u, X, [320, 240], ransac=gv.RansacOptions(threshold=4.0, seed=seed))
            call()
            est, ms = _timed(call)
            rt.append(_reference_ms(call))
            gf.append(abs(float(est.focal) - 900) / 900)
            hy.append(int(est.ransac_report.num_iterations))
            # the bound: LM (no RANSAC) on exactly the true inliers (_focal_scene puts the
            # outliers first)
            k = int(round(frac * 100))
            of.append(abs(float(gv.estimate_absolute_pose_focal(u[k:], X[k:], [320, 240]).focal) - 900) / 900)
            gr.append(_rot_deg(np.asarray(est.rotor.as_matrix()), R))
            gt.append(ms)
            cam = pycolmap.Camera(model="SIMPLE_PINHOLE", width=640, height=480, params=[500.0, 320, 240])
            eo = pycolmap.AbsolutePoseEstimationOptions()
            eo.estimate_focal_length = True
            eo.ransac.max_error = 4.0
            ro = pycolmap.AbsolutePoseRefinementOptions()
            ro.refine_focal_length = True
            warm = pycolmap.Camera(model="SIMPLE_PINHOLE", width=640, height=480, params=[500.0, 320, 240])
            pycolmap.estimate_and_refine_absolute_pose(u, X, warm, eo, ro)  # warm-up
            out, ms = _timed(lambda: pycolmap.estimate_and_refine_absolute_pose(u, X, cam, eo, ro))
            pt.append(ms)
            if out is None:
                pf.append(np.inf)
                pr.append(np.inf)
            else:
                pf.append(abs(cam.params[0] - 900) / 900)
                pr.append(_rot_deg(out["cam_from_world"].rotation.matrix(), R))
        rows.append(f"| {frac:.0%} | {np.median(gf):.2e} | {np.median(pf):.2e} | {np.median(of):.2e} | "
                    f"{np.median(gr):.4f} | {np.median(pr):.4f} | {np.median(gt):.1f} | {np.median(rt):.1f} | "
                    f"{np.median(pt):.1f} | {np.median(gt) / np.median(pt):.2f} | {int(np.median(hy))} |")
    return rows


def relrig_rows(seeds: int, repeats: int = 3) -> list[str]:
    from scipy.spatial.transform import Rotation

    rows = ["| outliers | gavision rot err (deg) | PoseLib rot err | gavision t err | PoseLib t err "
            "| gavision ms | reference ms | PoseLib ms | gavision / PoseLib time | gavision success |",
            "|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for frac in (0.0, 0.25, 0.5):
        ge, pe, gte, pte, gt, rt, pt, gs = [], [], [], [], [], [], [], []
        for seed in range(seeds):
            rng = np.random.default_rng(100 + seed)
            rig = _grel._rig(rng, 3)
            R, t = _grel._motion(rng)
            p1, i1, p2, i2 = _grel._scene(rng, rig, R, t, n=150, noise=1.0, outliers=frac)
            call = lambda: gv.estimate_generalized_relative_pose(  # noqa: E731
                p1, i1, p2, i2, rig, ransac=gv.RansacOptions(threshold=2.0, seed=seed))
            call()
            est, ms = _best_ms(call, repeats)
            ge.append(_rot_deg(np.asarray(est.rotor.as_matrix()), R))
            gte.append(float(np.linalg.norm(np.asarray(est.translation) - t)))
            gt.append(ms)
            rt.append(_reference_ms(call) if seed < 3 else np.nan)  # the numpy path: 3 seeds
            gs.append(bool(est.success))
            poselib, matches, exts, cams = _grel._poselib_inputs(rig, p1, i1, p2, i2)
            pcall = lambda: poselib.estimate_generalized_relative_pose(  # noqa: E731
                matches, exts, cams, exts, cams, {"max_epipolar_error": 2.0, "seed": seed}, {})
            pcall()
            (pose, _), ms = _best_ms(pcall, repeats)
            pe.append(_rot_deg(Rotation.from_quat(pose.q, scalar_first=True).as_matrix(), R))
            pte.append(float(np.linalg.norm(np.asarray(pose.t) - t)))
            pt.append(ms)
        rows.append(f"| {frac:.0%} | {np.median(ge):.4f} | {np.median(pe):.4f} | {np.median(gte):.4f} | "
                    f"{np.median(pte):.4f} | {np.median(gt):.2f} | {np.nanmedian(rt):.1f} | {np.median(pt):.2f} | "
                    f"{np.median(gt) / np.median(pt):.2f} | {np.mean(gs):.0%} |")
    return rows


def p4pf_rows(problems: int) -> list[str]:
    """The minimal solver alone: gavision's P4Pf (native batch, native one problem a call,
    the array-API reference batch) against PoseLib's ``p4pf(x, X, filter_solutions=True)``
    on noise-free problems (points in a 2 m cube in front of the camera): share of problems whose
    best candidate is exact to 1e-10 / 1e-6 (pose entries and relative focal) and time per
    problem."""
    import poselib

    from gavision import _native
    from gavision.kernels.rotvec import rotvec_to_matrix
    from gavision.solvers.p4pf import p4pf_best

    nat = _native.get()
    rows = ["| regime | solver | exact 1e-10 | within 1e-6 | us per problem |", "|---|---|---:|---:|---:|"]
    rng = np.random.default_rng(7)
    for name, f0, depth, thick in (("generic", 800.0, 5.0, 1.0), ("near-planar (5 %)", 800.0, 5.0, 0.05),
                                    ("narrow FOV", 8000.0, 60.0, 1.0)):
        R0 = rotvec_to_matrix(rng.normal(0, 1.5, (problems, 3)))
        t0 = rng.normal(size=(problems, 3))
        Xc = rng.uniform(-1, 1, (problems, 4, 3))
        Xc[..., 2] = Xc[..., 2] * thick + depth
        X = np.ascontiguousarray(np.einsum("bji,bnj->bni", R0, Xc - t0[:, None]))
        x = np.ascontiguousarray(f0 * Xc[..., :2] / Xc[..., 2:])

        def err(R, t, f, b=slice(None)):
            return np.maximum(np.maximum(np.abs(f - f0) / f0, np.abs(R - R0[b]).max((-1, -2))),
                              np.abs(t - t0[b]).max(-1) / np.linalg.norm(t0[b], axis=-1))

        results = {}
        (Rb, tb, fb, _, okb), ms = _timed(lambda: nat.p4pf_solve(x, X, True))
        results["gavision native (batch)"] = (np.where(okb[:, 0], err(Rb[:, 0], tb[:, 0], fb[:, 0]), np.inf), ms)
        x1, X1 = x[:1].copy(), X[:1].copy()
        _, ms1 = _timed(lambda: [nat.p4pf_solve(x1, X1, True) for _ in range(problems)])
        results["gavision native (one a call)"] = (results["gavision native (batch)"][0], ms1)
        (Rr, tr, fr, okr), msr = _timed(lambda: p4pf_best(x, X))
        results["gavision reference (numpy batch)"] = (np.where(okr, err(Rr, tr, fr), np.inf), msr)
        pe = np.full(problems, np.inf)
        t_start = time.perf_counter()
        out = [poselib.p4pf(x[b], X[b], True) for b in range(problems)]
        msp = (time.perf_counter() - t_start) * 1e3
        for b, (poses, fs) in enumerate(out):
            if fs:
                pe[b] = err(poses[0].R, poses[0].t, fs[0], b)
        results["PoseLib p4pf (one a call)"] = (pe, msp)
        for solver, (e, ms) in results.items():
            rows.append(f"| {name} | {solver} | {np.mean(e < 1e-10):.1%} | {np.mean(e < 1e-6):.1%} | "
                        f"{1e3 * ms / problems:.2f} |")
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--only", choices=("relrig", "focal"), default=None,
                    help="run only the generalized relative pose rows, or only the unknown-focal rows")
    ap.add_argument("--p4pf-problems", type=int, default=2000, help="problems of the P4Pf minimal-solver table")
    ap.add_argument("--repeats", type=int, default=3,
                    help="generalized relative pose: calls timed per problem and library (the best is kept)")
    a = ap.parse_args()
    if a.only == "focal":
        print("Unknown focal, N = 100, 1 px, threshold 4 px, f = 900 px")
        print("\n".join(focal_rows(a.seeds)))
        print(f"\nP4Pf minimal solver, {a.p4pf_problems} noise-free problems a regime")
        print("\n".join(p4pf_rows(a.p4pf_problems)))
        return
    if a.only == "relrig":
        print("Generalized relative pose, 3 cameras, N = 150, 1 px, threshold 2 px (medians over seeds)")
        print("\n".join(relrig_rows(a.seeds, a.repeats)))
        return
    print("Generalized absolute pose, 4 cameras, N = 200, 1 px, threshold 4 px (medians over seeds)")
    print("\n".join(rig_rows(a.seeds)))
    print("\nUnknown focal, N = 100, 1 px, threshold 4 px, f = 900 px")
    print("\n".join(focal_rows(a.seeds)))
    print(f"\nP4Pf minimal solver, {a.p4pf_problems} noise-free problems a regime")
    print("\n".join(p4pf_rows(a.p4pf_problems)))
    print("\nGeneralized relative pose, 3 cameras, N = 150, 1 px, threshold 2 px")
    print("\n".join(relrig_rows(a.seeds, a.repeats)))


if __name__ == "__main__":
    main()
