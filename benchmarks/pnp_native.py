"""Measurement of the native PnP kernels against the peers (not a test; numbers vary by
machine and load: compare the ratios of one run).

    python benchmarks/pnp_native.py [--quick] [--out FILE.json]

Rows: single problem N = 10 / 100 / 1000 (native estimate = P3P start + LM, one native
call through the kernel bindings, and the public gavision.estimate_absolute_pose on the
same data, vs cv2.solvePnP SQPNP and SQPNP + solvePnPRefineLM);
batch 1000 x 100 (native batched vs a Python loop of SQPNP and kornia solve_pnp_dlt
batched); RANSAC N = 1000 at 0 / 50 / 90 % outliers (native vs poselib
estimate_absolute_pose and pycolmap estimate_and_refine_absolute_pose at the same
threshold, confidence and iteration bounds). Medians of repeated calls, one thread.
Accuracy: median rotation error (deg) against the ground truth, and success rates.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from gavision import _native  # noqa: E402
from native_pnp_cases import PINHOLE, camera_params, scene  # noqa: E402
from gavision.absolute_pose import _RETRY_POINTS, _RETRY_PX  # noqa: E402
from gavision.kernels.tuning import POSE_SCALE_BOUNDS  # noqa: E402

# the public call's settings after the LM ones: scale bounds, wider-search gate and points
_REST = (*POSE_SCALE_BOUNDS, _RETRY_PX, _RETRY_POINTS)


def median_time(fn, repeat, warmup=2):
    for _ in range(warmup):
        fn()
    ts = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts)), float(np.quantile(ts, 0.25)), float(np.quantile(ts, 0.75))


def rot_err_deg(R_est, R_true):
    d = np.einsum("...ij,...ij->...", R_est, R_true)
    return np.degrees(np.arccos(np.clip((d - 1) / 2, -1, 1)))


def R_from_rotor(r):
    from scipy.spatial.transform import Rotation

    return Rotation.from_quat(np.concatenate([r[..., :1], -r[..., 1:]], -1), scalar_first=True).as_matrix()


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    import cv2

    mod = _native.get()
    cam = PINHOLE
    K = cam.K
    cp = camera_params(cam)
    rng = np.random.default_rng(0)
    rep = 20 if args.quick else 100
    rows = []

    def row(case, impl, t, err=None, extra=None):
        r = {"case": case, "impl": impl, "median_us": t[0] * 1e6, "q25_us": t[1] * 1e6,
             "q75_us": t[2] * 1e6}
        if err is not None:
            r["median_rot_err_deg"] = err
        if extra:
            r.update(extra)
        rows.append(r)
        e = "" if err is None else f"  err {err:.2e} deg"
        x = "" if not extra else "  " + " ".join(f"{k}={v}" for k, v in extra.items())
        print(f"{case:28s} {impl:34s} {t[0] * 1e6:12.1f} us{e}{x}", flush=True)

    # ---------------------------------------------------------------- single problem
    for n in (10, 100, 1000):
        u, X, R, t = scene(rng, 1, n, cam, noise=0.5)
        u1, X1 = np.ascontiguousarray(u), np.ascontiguousarray(X)
        call = lambda: mod.pnp_estimate(u1, X1, None, cp, True, 0, 1.0, 100, *_REST, None, 1)[0]  # noqa: E731
        out = call()
        row(f"single N={n}", "native estimate (P3P + LM)", median_time(call, rep),
            float(rot_err_deg(R_from_rotor(out[0][0]), R[0])), {"its": int(out[5][0])})
        x2, x3 = np.ascontiguousarray(u[0]), np.ascontiguousarray(X[0])
        import gavision as gv

        pub = lambda: gv.estimate_absolute_pose(x2, x3, cam)  # noqa: E731
        est = pub()
        row(f"single N={n}", "gavision.estimate_absolute_pose", median_time(pub, rep),
            float(rot_err_deg(R_from_rotor(np.asarray(est.rotor.components)), R[0])))
        sq = lambda: cv2.solvePnP(x3, x2, K, None, flags=cv2.SOLVEPNP_SQPNP)  # noqa: E731
        ok, rv, tv = sq()
        row(f"single N={n}", "cv2 SQPNP", median_time(sq, rep), float(rot_err_deg(cv2.Rodrigues(rv)[0], R[0])))

        def sqlm():
            ok, rv, tv = cv2.solvePnP(x3, x2, K, None, flags=cv2.SOLVEPNP_SQPNP)
            return cv2.solvePnPRefineLM(x3, x2, K, None, rv, tv)

        rv, tv = sqlm()
        row(f"single N={n}", "cv2 SQPNP + solvePnPRefineLM", median_time(sqlm, rep),
            float(rot_err_deg(cv2.Rodrigues(rv)[0], R[0])))

    # ---------------------------------------------------------------- batch
    B, n = (200 if args.quick else 1000), 100
    u, X, R, t = scene(rng, B, n, cam, noise=0.5)
    brep = 3 if args.quick else 7
    call = lambda: mod.pnp_estimate(u, X, None, cp, True, 0, 1.0, 100, *_REST, None, 1)[0]  # noqa: E731
    out = call()
    err = float(np.median(rot_err_deg(R_from_rotor(out[0]), R)))
    row(f"batch {B}x{n}", "native batched (1 thread)", median_time(call, brep, 1), err)
    call2 = lambda: mod.pnp_estimate(u, X, None, cp, True, 0, 1.0, 100, *_REST, None, 2)[0]  # noqa: E731
    row(f"batch {B}x{n}", "native batched (2 threads)", median_time(call2, brep, 1), err)
    us = [np.ascontiguousarray(a) for a in u]
    Xs = [np.ascontiguousarray(a) for a in X]

    def loop():
        return [cv2.solvePnP(Xs[i], us[i], K, None, flags=cv2.SOLVEPNP_SQPNP) for i in range(B)]

    res = loop()
    err = float(np.median([rot_err_deg(cv2.Rodrigues(r[1])[0], R[i]) for i, r in enumerate(res)]))
    row(f"batch {B}x{n}", "loop of cv2 SQPNP", median_time(loop, brep, 1), err)
    try:
        import torch
        import kornia

        torch.set_num_threads(1)
        Xt, ut, Kt = torch.as_tensor(X), torch.as_tensor(u), torch.as_tensor(K).expand(B, 3, 3)
        kc = lambda: kornia.geometry.solve_pnp_dlt(Xt, ut, Kt)  # noqa: E731
        P = kc().numpy()
        err = float(np.median(rot_err_deg(P[:, :3, :3], R)))
        row(f"batch {B}x{n}", "kornia solve_pnp_dlt batched", median_time(kc, brep, 1), err)
    except Exception as exc:  # noqa: BLE001
        print("kornia skipped:", exc)

    # ---------------------------------------------------------------- RANSAC
    import poselib
    import pycolmap

    n = 1000
    thr, conf, mx, mn = 4.0, 0.9999, 10000, 100
    rrep = 3 if args.quick else 9
    pcam = {"model": "PINHOLE", "width": 640, "height": 480, "params": [cam.fx, cam.fy, cam.cx, cam.cy]}
    ccam = pycolmap.Camera(model="PINHOLE", width=640, height=480, params=[cam.fx, cam.fy, cam.cx, cam.cy])
    est_opts = pycolmap.AbsolutePoseEstimationOptions()
    est_opts.ransac.max_error = thr
    est_opts.ransac.confidence = conf
    est_opts.ransac.max_num_trials = mx
    est_opts.ransac.min_num_trials = mn
    est_opts.ransac.min_inlier_ratio = 0.01
    ref_opts = pycolmap.AbsolutePoseRefinementOptions()
    for frac in (0.0, 0.5, 0.9):
        trials = 3 if args.quick else 5
        stats = {k: [[], [], []] for k in ("native", "poselib", "pycolmap")}
        for trial in range(trials):
            u, X, R, t = scene(rng, 1, n, cam, noise=0.5)
            k = int(frac * n)
            u[0, :k] = rng.uniform([0, 0], [640, 480], (k, 2))
            u1, X1 = np.ascontiguousarray(u), np.ascontiguousarray(X)
            nat = lambda: mod.pnp_ransac(u1, None, X1, None, None, cp, thr, conf, mn, mx, trial, True, True, 10,  # noqa: E731
                                         False, 6, 0.01, 100, 1 << 22, True, 2, 1.0, 10, 100, False, 1)
            o = nat()
            tm = median_time(nat, rrep, 1)
            stats["native"][0].append(tm[0])
            stats["native"][1].append(float(rot_err_deg(R_from_rotor(o[0][0]), R[0])))
            stats["native"][2].append(bool(o[3][0]))
            x2, x3 = np.ascontiguousarray(u[0]), np.ascontiguousarray(X[0])
            ro = {"max_reproj_error": thr, "success_prob": conf, "max_iterations": mx, "min_iterations": mn,
                  "seed": trial}
            pl = lambda: poselib.estimate_absolute_pose(x2, x3, pcam, ro, {})  # noqa: E731
            pose, info = pl()
            stats["poselib"][0].append(median_time(pl, rrep, 1)[0])
            stats["poselib"][1].append(float(rot_err_deg(pose.R, R[0])))
            stats["poselib"][2].append(info["num_inliers"] > 0)
            est_opts.ransac.random_seed = trial
            pc = lambda: pycolmap.estimate_and_refine_absolute_pose(x2, x3, ccam, est_opts, ref_opts)  # noqa: E731
            r = pc()
            stats["pycolmap"][0].append(median_time(pc, rrep, 1)[0])
            if r is None:
                stats["pycolmap"][1].append(float("nan"))
                stats["pycolmap"][2].append(False)
            else:
                q = np.asarray(r["cam_from_world"].rotation.quat)
                from scipy.spatial.transform import Rotation

                stats["pycolmap"][1].append(float(rot_err_deg(Rotation.from_quat(q).as_matrix(), R[0])))
                stats["pycolmap"][2].append(True)
        for impl, (ts, es, ss) in stats.items():
            tmed = float(np.median(ts))
            row(f"RANSAC N={n} {int(frac * 100)}% out", impl, (tmed, min(ts), max(ts)), float(np.nanmedian(es)),
                {"success": f"{sum(ss)}/{len(ss)}"})

    meta = {"python": sys.version.split()[0], "machine": platform.machine(), "native": _native.build_info(),
            "threshold_px": thr, "confidence": conf, "max_iterations": mx, "min_iterations": mn,
            "time": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
    if args.out:
        Path(args.out).write_text(json.dumps({"meta": meta, "rows": rows}, indent=1))


if __name__ == "__main__":
    main()
