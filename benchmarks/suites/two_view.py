"""Two-view geometry: relative pose (essential matrix) and homography, gavision vs OpenCV
(findEssentialMat RANSAC / USAC_MAGSAC + recoverPose, findHomography RANSAC / USAC_MAGSAC),
pycolmap (estimate_relative_pose, estimate_homography_matrix), PoseLib
(estimate_relative_pose, estimate_homography) and kornia (find_fundamental,
find_homography_dlt; no RANSAC, so only in the outlier-free cases).

Cases (synthetic, K = [[500, 0, 320], [0, 520, 240]], N points in front of both cameras):
noise 0.5 / 1 / 2 px; outliers 0-90 % at 0.5 px; N = 1000 at 50 % outliers; a planar scene; a
pure rotation (baseline 0: the translation is undefined, an honest estimator reports failure
with the right rotation); a small baseline; the fundamental matrix at N = 1000 with 25 / 50 %
outliers (against findFundamentalMat USAC_MAGSAC / FM_RANSAC and PoseLib
estimate_fundamental; scored by the Sampson error of F on the noise-free true matches); the 13 real chessboard stereo pairs of OpenCV's
samples against stereoCalibrate; the rectified Middlebury 2014 Motorcycle pair of scikit-image
(``skimage.data.stereo_motorcycle()``, 4x down-sampled; skipped with a note without scikit-image):
1060 SIFT matches (ratio test 0.8, deterministic), K = [[994.978, 0, 311.193], [0, 994.978,
254.877], [0, 0, 1]] from skimage's docstring with the right view shifted by doffs = 31.086 px
so both views share K, ground truth R = I and unit t = (-1, 0, 0) (the right camera sits at
+x: X2 = X1 - (b, 0, 0)), with gavision's OpenCV drop-ins (gv.cv.findEssentialMat +
recoverPose) as a row of their own, as on the chessboard pairs; and the real pair graf1 / graf3
(OpenCV sample data with its ground-truth homography H1to3p) matched with SIFT and the ratio test. Every library gets the same points, the same threshold (2 sigma,
at least 1 px) and the same cap on RANSAC iterations.

Metrics: rotation error (deg), translation-direction error (deg), success (within 2 deg and
5 deg) against the rate each library reported, inliers, time. Homographies: the median
transfer error against the ground-truth homography on the clean points (px).

Timing: gavision solves the problems of a case in one batched call (problems_per_call = P);
the peers are timed one call per problem and the median per-problem time is reported. Each
call runs once (RANSAC calls cost up to seconds here; repeats would not change the ratios).
"""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np

from ..harness import Context, Timing, guarded, summarize_errors

NAME = "two_view"
K = np.array([[500.0, 0.0, 320.0], [0.0, 520.0, 240.0], [0.0, 0.0, 1.0]])
DATA = Path(__file__).resolve().parent.parent / "data" / "graf"


# ------------------------------------------------------------------------------------ problems
def _seed(ctx: Context, *parts: Any) -> int:
    h = 0
    for p in (ctx.config.seed, *parts):
        for ch in str(p):
            h = (h * 131 + ord(ch)) % (2**31 - 1)
    return h


def make_pair(P: int, N: int, seed: int, *, noise: float = 0.0, outliers: float = 0.0,
              planar: bool = False, baseline: float = 1.0, angle: float = 0.15,
              depth: float = 6.0) -> dict[str, np.ndarray]:
    """P two-view problems: pixels u1, u2 (P, N, 2), R (P, 3, 3), unit t (P, 3),
    clean pixels c1, c2, inlier mask (P, N)."""
    rng = np.random.default_rng(seed)
    from scipy.spatial.transform import Rotation as Rot

    R = Rot.from_rotvec(rng.normal(size=(P, 3)) * angle).as_matrix()
    c2 = rng.normal(size=(P, 3))
    c2 = c2 / np.linalg.norm(c2, axis=-1, keepdims=True) * baseline
    t = -(R @ c2[..., None])[..., 0]
    if planar:
        uv = rng.uniform(-0.5, 0.5, (P, N, 2)) * depth
        X = np.concatenate([uv, np.full((P, N, 1), depth)], -1)
        X[..., 2] += 0.3 * X[..., 0] - 0.2 * X[..., 1]
    else:
        X = rng.uniform(-2, 2, (P, N, 3)) + [0, 0, depth]
    X2 = X @ np.swapaxes(R, -1, -2) + t[:, None]
    f, c = np.array([K[0, 0], K[1, 1]]), K[:2, 2]
    c1 = X[..., :2] / X[..., 2:] * f + c
    c2p = X2[..., :2] / X2[..., 2:] * f + c
    u1 = c1 + rng.normal(size=c1.shape) * noise
    u2 = c2p + rng.normal(size=c1.shape) * noise
    no = int(round(outliers * N))
    inl = np.ones((P, N), bool)
    if no:
        u2[:, :no] = rng.uniform([0, 0], [640, 480], (P, no, 2))
        inl[:, :no] = False
    tn = np.linalg.norm(t, axis=-1, keepdims=True)
    return {"u1": u1, "u2": u2, "R": R, "t": t / np.where(tn > 0, tn, 1.0), "c1": c1, "c2": c2p,
            "inliers": inl}


def _rot_deg(Ra: np.ndarray, Rb: np.ndarray) -> np.ndarray:
    c = (np.trace(Ra @ np.swapaxes(Rb, -1, -2), axis1=-2, axis2=-1) - 1.0) / 2.0
    return np.degrees(np.arccos(np.clip(c, -1.0, 1.0)))


def _dir_deg(ta: np.ndarray, tb: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(ta, axis=-1) * np.linalg.norm(tb, axis=-1)
    c = np.sum(ta * tb, -1) / np.where(n > 0, n, 1.0)
    return np.where(n > 0, np.degrees(np.arccos(np.clip(c, -1.0, 1.0))), 180.0)


def _warm_up() -> None:
    """One small untimed two-view call first: gavision's lazy imports and the native module
    load once per process (the peers' medians over their per-problem calls exclude theirs)."""
    import gavision as gv

    w = make_pair(1, 30, 0, noise=0.5)
    opts = gv.RansacOptions(threshold=1.0, max_iterations=50, min_iterations=10)
    gv.estimate_relative_pose(w["u1"], w["u2"], K, ransac=opts)
    gv.estimate_homography(w["u1"], w["u2"], ransac=opts)


# ---------------------------------------------------------------------- relative pose methods
def _gv_relpose(prob: dict, tau: float, max_it: int, K: np.ndarray = K) -> Callable[[], tuple]:
    import gavision as gv

    opts = gv.RansacOptions(threshold=tau, max_iterations=max_it, seed=0)

    def run() -> tuple:
        est = gv.estimate_relative_pose(prob["u1"], prob["u2"], K, ransac=opts)
        return (np.asarray(est.rotor.as_matrix()), np.asarray(est.translation),
                np.asarray(est.success), np.asarray(est.num_inliers))

    return run


def _cv_relpose(method_name: str) -> Callable:
    import cv2

    method = getattr(cv2, method_name)

    def one(u1, u2, tau, max_it, K=K, size=(640, 480)):
        E, m = cv2.findEssentialMat(u1, u2, K, method, 0.9999, tau, max_it)
        if E is None or E.shape[0] < 3:
            return np.eye(3), np.zeros(3), False, 0
        n, R, t, mask = cv2.recoverPose(E[:3], u1, u2, K, mask=m)
        return R, t.ravel(), n > 0, int(np.count_nonzero(m))

    return one


def _gvcv_relpose(u1, u2, tau, max_it, K=K, size=(640, 480)):
    """gavision's OpenCV drop-ins, called as a cv2 pipeline calls them."""
    import gavision as gv

    E, m = gv.cv.findEssentialMat(u1, u2, K, gv.cv.RANSAC, 0.9999, tau, max_it)
    if E is None or E.shape[0] < 3:
        return np.eye(3), np.zeros(3), False, 0
    n, R, t, mask = gv.cv.recoverPose(E[:3], u1, u2, K, mask=m)
    return R, np.asarray(t).ravel(), n > 0, int(np.count_nonzero(m))


def _poselib_relpose(u1, u2, tau, max_it, K=K, size=(640, 480)):
    import poselib

    cam = {"model": "PINHOLE", "width": size[0], "height": size[1], "params": [K[0, 0], K[1, 1], K[0, 2], K[1, 2]]}
    pose, info = poselib.estimate_relative_pose(u1, u2, cam, cam,
                                                {"max_epipolar_error": tau, "max_iterations": max_it,
                                                 "min_iterations": min(1000, max_it)})
    return np.asarray(pose.R), np.asarray(pose.t), info.get("num_inliers", 0) > 0, int(info.get("num_inliers", 0))


def _pycolmap_relpose(u1, u2, tau, max_it, K=K, size=(640, 480)):
    import pycolmap

    cam = pycolmap.Camera(model="PINHOLE", width=size[0], height=size[1],
                          params=[K[0, 0], K[1, 1], K[0, 2], K[1, 2]])
    o = pycolmap.RANSACOptions()
    o.max_error = tau
    o.max_num_trials = max_it
    o.min_num_trials = min(o.min_num_trials, max_it)
    r = pycolmap.estimate_relative_pose(cam, u1, cam, u2, o)
    if r is None:
        return np.eye(3), np.zeros(3), False, 0
    rig = r["cam2_from_cam1"]
    return np.asarray(rig.rotation.matrix()), np.asarray(rig.translation), True, int(r["num_inliers"])


def _kornia_relpose(u1, u2, tau, max_it, K=K, size=(640, 480)):
    import torch
    from kornia.geometry.epipolar import essential_from_fundamental, find_fundamental
    from kornia.geometry.epipolar import motion_from_essential_choose_solution

    a = torch.as_tensor(u1[None], dtype=torch.float64)
    b = torch.as_tensor(u2[None], dtype=torch.float64)
    Kt = torch.as_tensor(K[None], dtype=torch.float64)
    F = find_fundamental(a, b)
    E = essential_from_fundamental(F, Kt, Kt)
    out = motion_from_essential_choose_solution(E, Kt, Kt, a, b)
    R, t = out[0], out[1]
    return R[0].numpy(), t[0].numpy().ravel(), True, u1.shape[0]


def _relpose_accuracy(R, t, rep, ninl, prob) -> dict[str, Any]:
    rot = _rot_deg(R, prob["R"])
    tdir = _dir_deg(t, prob["t"])
    acc = summarize_errors(rot, tdir, 1.0, success_rot_deg=2.0, success_trans_rel=5.0, reported=rep)
    acc["trans_dir_err_deg_median"] = acc.pop("trans_err_median")
    acc.pop("trans_err_rel_median", None)
    acc["inliers_mean"] = float(np.mean(ninl))
    return acc


def _record(ctx: Context, case: str, library: str, method: str, params: dict, times: list[float],
            problems_per_call: int, acc: dict, reference: bool, note: str = "") -> None:
    ts = sorted(times)
    med = float(np.median(ts))
    q1, q3 = float(np.percentile(ts, 25)), float(np.percentile(ts, 75))
    timing = Timing(median=med, q1=q1, q3=q3, min=ts[0], max=ts[-1], repeats=len(ts), number=1)
    ctx.add(suite=NAME, case=case, library=library, method=method, params=params, timing=timing,
            problems_per_call=problems_per_call, accuracy=acc, reference=reference, note=note)


def _relpose_case(ctx: Context, case: str, prob: dict, tau: float, max_it: int, params: dict,
                  kornia: bool = False, *, camera: np.ndarray = K, size: tuple[int, int] = (640, 480),
                  cv_front: bool = False, note: str = "") -> None:
    """One relative-pose case: gavision batched, then each peer one call per problem, all
    through the pinhole ``camera`` (3x3 K) of a ``size`` = (width, height) image;
    ``cv_front`` adds gavision's OpenCV drop-ins (gv.cv.findEssentialMat + recoverPose)."""
    P = prob["u1"].shape[0]
    label = f"{NAME}/{case}"

    def gv_go() -> None:
        ctx.tick(f"{label}: gavision")
        run = _gv_relpose(prob, tau, max_it, camera)
        _warm_up()
        t0 = time.perf_counter()
        R, t, rep, ninl = run()
        dt = time.perf_counter() - t0
        _record(ctx, case, "gavision", "estimate_relative_pose (5pt MSAC+LO, Sampson LM) [batched]",
                params, [dt], P, _relpose_accuracy(R, t, rep, ninl, prob), True, note)

    guarded(ctx, f"{label}: gavision", gv_go)
    peers: list[tuple[str, str, Callable]] = []
    if cv_front:
        peers.append(("gavision", "cv.findEssentialMat RANSAC + cv.recoverPose", _gvcv_relpose))
    try:
        import cv2  # noqa: F401

        peers.append(("opencv", "findEssentialMat RANSAC + recoverPose", _cv_relpose("RANSAC")))
        peers.append(("opencv", "findEssentialMat USAC_MAGSAC + recoverPose", _cv_relpose("USAC_MAGSAC")))
    except ImportError as exc:
        ctx.skip("opencv two-view", f"not installed ({exc})")
    for lib, meth, fn, mod in (("poselib", "estimate_relative_pose", _poselib_relpose, "poselib"),
                               ("pycolmap", "estimate_relative_pose", _pycolmap_relpose, "pycolmap")):
        try:
            __import__(mod)
            peers.append((lib, meth, fn))
        except ImportError as exc:
            ctx.skip(f"{lib} two-view", f"not installed ({exc})")
    if kornia:
        try:
            import kornia  # noqa: F401

            peers.append(("kornia", "find_fundamental (8pt, all points) + motion_from_essential", _kornia_relpose))
        except ImportError as exc:
            ctx.skip("kornia two-view", f"not installed ({exc})")
    for lib, meth, fn in peers:
        def go(fn=fn, lib=lib, meth=meth) -> None:
            ctx.tick(f"{label}: {lib} {meth}")
            out, times = [], []
            for i in range(P):
                t0 = time.perf_counter()
                out.append(fn(prob["u1"][i], prob["u2"][i], tau, max_it, K=camera, size=size))
                times.append(time.perf_counter() - t0)
            R = np.stack([o[0] for o in out])
            t = np.stack([np.asarray(o[1], float).reshape(3) for o in out])
            rep = np.array([bool(o[2]) for o in out])
            ninl = np.array([o[3] for o in out])
            _record(ctx, case, lib, meth, params, times, 1, _relpose_accuracy(R, t, rep, ninl, prob), False,
                    note)

        guarded(ctx, f"{label}: {lib} {meth}", go)


# ------------------------------------------------------------------------- homography methods
def _transfer(H: np.ndarray, p: np.ndarray) -> np.ndarray:
    q = np.concatenate([p, np.ones(p.shape[:-1] + (1,))], -1) @ np.swapaxes(H, -1, -2)
    z = q[..., 2:]
    return q[..., :2] / np.where(np.abs(z) > 1e-300, z, 1e-300)


def _h_accuracy(Hs: np.ndarray, rep: np.ndarray, ninl: np.ndarray, Hgt: np.ndarray, pts: np.ndarray) -> dict:
    """Median over problems of the median |pi(H x) - pi(Hgt x)| on the evaluation points (px)."""
    e = np.array([np.median(np.linalg.norm(_transfer(H, p) - _transfer(G, p), axis=-1)) if np.isfinite(H).all()
                  else np.inf for H, G, p in zip(Hs, Hgt, pts)])
    e = np.where(np.isfinite(e), e, 1e6)
    ok = e < 2.0
    return {"transfer_err_px_median": float(np.median(e)), "transfer_err_px_p90": float(np.percentile(e, 90)),
            "success_rate": float(np.mean(ok)), "reported_success_rate": float(np.mean(rep)),
            "false_success_rate": float(np.mean(rep & ~ok)), "inliers_mean": float(np.mean(ninl)),
            "num_problems": int(len(e))}


def _h_peers(ctx: Context, with_kornia: bool) -> list[tuple[str, str, Callable]]:
    out: list[tuple[str, str, Callable]] = []
    try:
        import cv2

        def cvh(method):
            def f(a, b, tau, max_it):
                H, m = cv2.findHomography(a, b, method, tau, maxIters=max_it, confidence=0.9999)
                if H is None:
                    return np.eye(3), False, 0
                return H, True, int(np.count_nonzero(m))

            return f

        out.append(("opencv", "findHomography RANSAC", cvh(cv2.RANSAC)))
        out.append(("opencv", "findHomography USAC_MAGSAC", cvh(cv2.USAC_MAGSAC)))
    except ImportError as exc:
        ctx.skip("opencv homography", f"not installed ({exc})")
    try:
        import pycolmap

        def pch(a, b, tau, max_it):
            o = pycolmap.RANSACOptions()
            o.max_error = tau
            o.max_num_trials = max_it
            o.min_num_trials = min(o.min_num_trials, max_it)
            r = pycolmap.estimate_homography_matrix(a, b, o)
            if r is None:
                return np.eye(3), False, 0
            return np.asarray(r["H"]), True, int(r["num_inliers"])

        out.append(("pycolmap", "estimate_homography_matrix", pch))
    except ImportError as exc:
        ctx.skip("pycolmap homography", f"not installed ({exc})")
    try:
        import poselib

        def plh(a, b, tau, max_it):
            H, info = poselib.estimate_homography(a, b, {"max_reproj_error": tau, "max_iterations": max_it,
                                                         "min_iterations": min(1000, max_it)})
            return np.asarray(H), info.get("num_inliers", 0) > 0, int(info.get("num_inliers", 0))

        out.append(("poselib", "estimate_homography", plh))
    except ImportError as exc:
        ctx.skip("poselib homography", f"not installed ({exc})")
    if with_kornia:
        try:
            import torch
            from kornia.geometry.homography import find_homography_dlt

            def kh(a, b, tau, max_it):
                H = find_homography_dlt(torch.as_tensor(a[None]), torch.as_tensor(b[None]))
                return H[0].numpy(), True, a.shape[0]

            out.append(("kornia", "find_homography_dlt (all points)", kh))
        except ImportError as exc:
            ctx.skip("kornia homography", f"not installed ({exc})")
    return out


def _homography_case(ctx: Context, case: str, u1: np.ndarray, u2: np.ndarray, Hgt: np.ndarray,
                     pts: np.ndarray, tau: float, max_it: int, params: dict, kornia: bool) -> None:
    import gavision as gv

    P = u1.shape[0]
    label = f"{NAME}/{case}"

    def gv_go() -> None:
        ctx.tick(f"{label}: gavision")
        opts = gv.RansacOptions(threshold=tau, max_iterations=max_it, seed=0)
        _warm_up()
        t0 = time.perf_counter()
        est = gv.estimate_homography(u1, u2, ransac=opts)
        dt = time.perf_counter() - t0
        acc = _h_accuracy(np.asarray(est.matrix), np.asarray(est.success), np.asarray(est.num_inliers), Hgt, pts)
        _record(ctx, case, "gavision", "estimate_homography (4pt MSAC+LO, symmetric-transfer LM) [batched]",
                params, [dt], P, acc, True)

    guarded(ctx, f"{label}: gavision", gv_go)
    for lib, meth, fn in _h_peers(ctx, kornia):
        def go(fn=fn, lib=lib, meth=meth) -> None:
            ctx.tick(f"{label}: {lib} {meth}")
            outs, times = [], []
            for i in range(P):
                t0 = time.perf_counter()
                outs.append(fn(np.ascontiguousarray(u1[i]), np.ascontiguousarray(u2[i]), tau, max_it))
                times.append(time.perf_counter() - t0)
            Hs = np.stack([o[0] for o in outs])
            acc = _h_accuracy(Hs, np.array([o[1] for o in outs]), np.array([o[2] for o in outs]), Hgt, pts)
            _record(ctx, case, lib, meth, params, times, 1, acc, False)

        guarded(ctx, f"{label}: {lib} {meth}", go)


# --------------------------------------------------------------------------- fundamental matrix
def _f_accuracy(Fs: np.ndarray, rep: np.ndarray, ninl: np.ndarray, prob: dict) -> dict:
    """Median over problems of the median Sampson error (px) of F on the noise-free
    projections of the true inliers; a problem counts as solved below 1 px."""
    errs = []
    for F, c1, c2, m in zip(Fs, prob["c1"], prob["c2"], prob["inliers"]):
        if F is None or not np.isfinite(F).all() or not np.any(F):
            errs.append(np.inf)
            continue
        x1 = np.concatenate([c1[m], np.ones((int(m.sum()), 1))], -1)
        x2 = np.concatenate([c2[m], np.ones((int(m.sum()), 1))], -1)
        l2, l1 = x1 @ F.T, x2 @ F
        r = np.abs(np.sum(x2 * l2, -1)) / np.sqrt(l2[:, 0] ** 2 + l2[:, 1] ** 2 + l1[:, 0] ** 2 + l1[:, 1] ** 2)
        errs.append(float(np.median(r)))
    e = np.where(np.isfinite(errs), errs, 1e6)
    ok = e < 1.0
    return {"sampson_err_px_median": float(np.median(e)), "sampson_err_px_p90": float(np.percentile(e, 90)),
            "success_rate": float(np.mean(ok)), "reported_success_rate": float(np.mean(rep)),
            "false_success_rate": float(np.mean(rep & ~ok)), "inliers_mean": float(np.mean(ninl)),
            "num_problems": int(len(e))}


def _f_peers(ctx: Context) -> list[tuple[str, str, Callable]]:
    out: list[tuple[str, str, Callable]] = []
    try:
        import cv2

        def cvf(flag):
            def f(a, b, tau, max_it):
                F, m = cv2.findFundamentalMat(a, b, flag, tau, 0.9999, max_it)
                F = None if F is None else np.asarray(F[:3], np.float64)
                return F, F is not None, 0 if m is None else int(np.count_nonzero(m))
            return f

        out.append(("opencv", "findFundamentalMat USAC_MAGSAC", cvf(cv2.USAC_MAGSAC)))
        out.append(("opencv", "findFundamentalMat FM_RANSAC", cvf(cv2.FM_RANSAC)))
    except ImportError as exc:
        ctx.skip("opencv fundamental", f"not installed ({exc})")
    try:
        import poselib

        def plf(a, b, tau, max_it):
            F, info = poselib.estimate_fundamental(a, b, {"max_epipolar_error": tau, "max_iterations": max_it,
                                                         "min_iterations": min(1000, max_it)})
            return np.asarray(F), info.get("num_inliers", 0) > 0, int(info.get("num_inliers", 0))

        out.append(("poselib", "estimate_fundamental", plf))
    except ImportError as exc:
        ctx.skip("poselib fundamental", f"not installed ({exc})")
    return out


def _fundamental_case(ctx: Context, case: str, prob: dict, tau: float, max_it: int, params: dict) -> None:
    import gavision as gv

    u1, u2 = prob["u1"], prob["u2"]
    P = u1.shape[0]
    label = f"{NAME}/{case}"

    def gv_go() -> None:
        ctx.tick(f"{label}: gavision")
        opts = gv.RansacOptions(threshold=tau, max_iterations=max_it, seed=0)
        _warm_up()
        t0 = time.perf_counter()
        est = gv.estimate_fundamental(u1, u2, ransac=opts)
        dt = time.perf_counter() - t0
        acc = _f_accuracy(np.asarray(est.matrix), np.asarray(est.success), np.asarray(est.num_inliers), prob)
        _record(ctx, case, "gavision", "estimate_fundamental (7pt MSAC+LO, Sampson-reweighted 8pt) [batched]",
                params, [dt], P, acc, True)

    guarded(ctx, f"{label}: gavision", gv_go)
    for lib, meth, fn in _f_peers(ctx):
        def go(fn=fn, lib=lib, meth=meth) -> None:
            ctx.tick(f"{label}: {lib} {meth}")
            outs, times = [], []
            for i in range(P):
                t0 = time.perf_counter()
                outs.append(fn(np.ascontiguousarray(u1[i]), np.ascontiguousarray(u2[i]), tau, max_it))
                times.append(time.perf_counter() - t0)
            acc = _f_accuracy([o[0] for o in outs], np.array([o[1] for o in outs]), np.array([o[2] for o in outs]),
                              prob)
            _record(ctx, case, lib, meth, params, times, 1, acc, False)

        guarded(ctx, f"{label}: {lib} {meth}", go)


# --------------------------------------------------------------------------------- real pair
def _graf_matches() -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """SIFT matches (ratio 0.8) of graf1 -> graf3 and the ground-truth H1to3p."""
    import cv2

    f1, f3, fx = DATA / "graf1.png", DATA / "graf3.png", DATA / "H1to3p.xml"
    if not (f1.exists() and f3.exists() and fx.exists()):
        return None
    im1 = cv2.imread(str(f1), cv2.IMREAD_GRAYSCALE)
    im3 = cv2.imread(str(f3), cv2.IMREAD_GRAYSCALE)
    fs = cv2.FileStorage(str(fx), cv2.FILE_STORAGE_READ)
    node = fs.getFirstTopLevelNode()
    H = node.mat()
    fs.release()
    if H is None:  # the file is a plain 3x3 text matrix in some releases
        H = np.loadtxt(str(fx))
    sift = cv2.SIFT_create(nfeatures=4000)
    k1, d1 = sift.detectAndCompute(im1, None)
    k3, d3 = sift.detectAndCompute(im3, None)
    m = cv2.BFMatcher().knnMatch(d1, d3, k=2)
    good = [a for a, b in m if a.distance < 0.8 * b.distance]
    p1 = np.array([k1[g.queryIdx].pt for g in good], np.float64)
    p3 = np.array([k3[g.trainIdx].pt for g in good], np.float64)
    return p1, p3, np.asarray(H, np.float64)


def run(ctx: Context) -> None:
    c = ctx.config
    P = c.pick(tiny=2, quick=8, full=30)
    N = c.pick(tiny=60, quick=200, full=500)
    max_it = c.pick(tiny=200, quick=5000, full=10000)
    noises = c.pick(tiny=[1.0], quick=[0.5, 1.0, 2.0], full=[0.5, 1.0, 2.0])
    outl = c.pick(tiny=[0.5], quick=[0.0, 0.25, 0.5, 0.75, 0.9], full=[0.0, 0.25, 0.5, 0.75, 0.9])
    for s in noises:
        prob = make_pair(P, N, _seed(ctx, NAME, "noise", s), noise=s)
        tau = max(1.0, 2.0 * s)
        _relpose_case(ctx, f"relpose noise {s:g}px", prob, tau, max_it,
                      {"P": P, "N": N, "noise_px": s, "outliers": 0.0, "threshold_px": tau}, kornia=True)
    for o in outl:
        prob = make_pair(P, N, _seed(ctx, NAME, "outl", o), noise=0.5, outliers=o)
        _relpose_case(ctx, f"relpose outliers {int(round(100 * o))}%", prob, 1.0, max_it,
                      {"P": P, "N": N, "noise_px": 0.5, "outliers": o, "threshold_px": 1.0}, kornia=o == 0.0)
    prob = make_pair(P, N, _seed(ctx, NAME, "planar"), noise=0.5, outliers=0.25, planar=True)
    _relpose_case(ctx, "relpose planar scene", prob, 1.0, max_it,
                  {"P": P, "N": N, "noise_px": 0.5, "outliers": 0.25, "planar": True, "threshold_px": 1.0})
    prob = make_pair(P, N, _seed(ctx, NAME, "small"), noise=0.5, outliers=0.25, baseline=0.25)
    _relpose_case(ctx, "relpose small baseline (0.25 / depth 6)", prob, 1.0, max_it,
                  {"P": P, "N": N, "noise_px": 0.5, "outliers": 0.25, "baseline": 0.25, "threshold_px": 1.0})
    # the hard regimes the two-view issue targets: N = 1000 at 50 % outliers (time), a pure
    # rotation (no translation: an honest answer reports failure with the right rotation)
    P1k = c.pick(tiny=1, quick=3, full=10)
    prob = make_pair(P1k, 1000, _seed(ctx, NAME, "n1000"), noise=0.5, outliers=0.5)
    _relpose_case(ctx, "relpose N=1000 outliers 50%", prob, 1.0, max_it,
                  {"P": P1k, "N": 1000, "noise_px": 0.5, "outliers": 0.5, "threshold_px": 1.0})
    prob = make_pair(P, N, _seed(ctx, NAME, "rot"), noise=0.5, outliers=0.25, baseline=0.0)
    _relpose_case(ctx, "relpose pure rotation (baseline 0)", prob, 1.0, max_it,
                  {"P": P, "N": N, "noise_px": 0.5, "outliers": 0.25, "baseline": 0.0, "threshold_px": 1.0})
    guarded(ctx, f"{NAME}/chessboard stereo", lambda: _chessboard_case(ctx, max_it))
    guarded(ctx, f"{NAME}/motorcycle", lambda: _motorcycle_case(ctx, max_it))
    # fundamental matrices (uncalibrated), N = 1000
    for o in (0.25, 0.5):
        prob = make_pair(P1k, 1000, _seed(ctx, NAME, "F1000", o), noise=0.5, outliers=o)
        _fundamental_case(ctx, f"fundamental N=1000 outliers {int(round(100 * o))}%", prob, 1.0, max_it,
                          {"P": P1k, "N": 1000, "noise_px": 0.5, "outliers": o, "threshold_px": 1.0})
    # homographies on planar scenes
    prob = make_pair(P1k, 1000, _seed(ctx, NAME, "H1000"), noise=0.5, outliers=0.5, planar=True)
    import gavision as gv

    Hgt = np.asarray(gv.estimate_homography(prob["c1"], prob["c2"], refine=False).matrix)
    _homography_case(ctx, "homography N=1000 outliers 50%", prob["u1"], prob["u2"], Hgt, prob["c1"], 2.0,
                     max_it, {"P": P1k, "N": 1000, "noise_px": 0.5, "outliers": 0.5, "threshold_px": 2.0}, kornia=False)
    for o in c.pick(tiny=[0.3], quick=[0.0, 0.3, 0.6], full=[0.0, 0.3, 0.6, 0.8]):
        prob = make_pair(P, N, _seed(ctx, NAME, "H", o), noise=0.5, outliers=o, planar=True)
        import gavision as gv

        Hgt = np.asarray(gv.estimate_homography(prob["c1"], prob["c2"], refine=False).matrix)
        _homography_case(ctx, f"homography outliers {int(round(100 * o))}%", prob["u1"], prob["u2"], Hgt,
                         prob["c1"], 2.0, max_it, {"P": P, "N": N, "noise_px": 0.5, "outliers": o,
                                                   "threshold_px": 2.0}, kornia=o == 0.0)
    # the real pair
    def real() -> None:
        got = _graf_matches()
        if got is None:
            ctx.skip(f"{NAME}/graf1-graf3", f"data not found under {DATA}")
            return
        p1, p3, H = got
        _homography_case(ctx, "homography real graf1-graf3 (SIFT)", p1[None], p3[None], H[None], p1[None],
                         2.0, max_it, {"N": int(len(p1)), "threshold_px": 2.0}, kornia=False)

    guarded(ctx, f"{NAME}/graf1-graf3", real)


# ---------------------------------------------------------------------- real stereo pairs
OPENCV_DATA = Path("/usr/share/doc/opencv-doc/examples/data")


def _chessboard_case(ctx: Context, max_it: int) -> None:
    """The 13 chessboard stereo pairs of OpenCV's samples (left/rightNN.jpg, 9 x 6 corners):
    each camera calibrated by cv2.calibrateCamera, the rig's rotation by stereoCalibrate
    (the reference); the corners are undistorted and re-projected through the suite's K so
    that every library sees the same pinhole problem."""
    import cv2

    if not (OPENCV_DATA / "left01.jpg").exists():
        ctx.skip(f"{NAME}/chessboard stereo", f"opencv-doc data not found under {OPENCV_DATA}")
        return
    obj = np.zeros((54, 3), np.float32)
    obj[:, :2] = np.mgrid[0:9, 0:6].T.reshape(-1, 2) * 25.0
    L, Rr, size = [], [], None
    crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 30, 1e-3)
    for k in range(1, 15):
        got = []
        for side in ("left", "right"):
            img = cv2.imread(str(OPENCV_DATA / f"{side}{k:02d}.jpg"), cv2.IMREAD_GRAYSCALE)
            ok, cc = (False, None) if img is None else cv2.findChessboardCorners(img, (9, 6))
            if not ok:
                break
            got.append(cv2.cornerSubPix(img, cc, (11, 11), (-1, -1), crit))
            size = img.shape[::-1]
        if len(got) == 2:
            L.append(got[0])
            Rr.append(got[1])
    objs = [obj] * len(L)
    _, K1, d1, _, _ = cv2.calibrateCamera(objs, L, size, None, None)
    _, K2, d2, _, _ = cv2.calibrateCamera(objs, Rr, size, None, None)
    out = cv2.stereoCalibrate(objs, L, Rr, K1, d1, K2, d2, size, flags=cv2.CALIB_FIX_INTRINSIC)
    Rrig, trig = out[5], out[6].reshape(3)

    def reproject(c, Kc, dc):
        x = cv2.undistortPoints(c, Kc, dc).reshape(-1, 2)
        return x * [K[0, 0], K[1, 1]] + K[:2, 2]

    u1 = np.stack([reproject(c, K1, d1) for c in L])
    u2 = np.stack([reproject(c, K2, d2) for c in Rr])
    P = len(L)
    prob = {"u1": u1, "u2": u2, "R": np.repeat(Rrig[None], P, 0),
            "t": np.repeat((trig / np.linalg.norm(trig))[None], P, 0)}
    _relpose_case(ctx, f"relpose real chessboard stereo ({P} pairs, vs stereoCalibrate)", prob, 1.0, max_it,
                  {"P": P, "N": 54, "threshold_px": 1.0, "real": True}, cv_front=True)


# Middlebury 2014 "Motorcycle" as scikit-image ships it (down-sampled 4x; calibration from
# skimage.data.stereo_motorcycle's docstring): focal 994.978 px, principal point
# (311.193, 254.877) in the left view, the right view's principal point doffs = 31.086 px
# further along x, baseline 193.001 mm. Rectified: R = I; the right camera sits at +x of the
# left one, so X2 = X1 - (b, 0, 0) and the unit t of cam2_from_cam1 is (-1, 0, 0).
MOTORCYCLE_K = np.array([[994.978, 0.0, 311.193], [0.0, 994.978, 254.877], [0.0, 0.0, 1.0]])
MOTORCYCLE_DOFFS = 31.086
MOTORCYCLE_SIZE = (741, 500)


def motorcycle_matches() -> dict[str, Any] | None:
    """SIFT matches of the Middlebury Motorcycle pair (cv2.SIFT_create() defaults, brute
    force L2, Lowe's ratio test at 0.8; deterministic: no random step), the right view's
    pixels shifted by -doffs so that both views share ``MOTORCYCLE_K``. Returns None when
    scikit-image or its data are missing. ``agrees``: the matches whose x-disparity is
    within 2 px of the ground-truth disparity map at the left keypoint and whose rows
    differ by < 2 px (missing disparities are inf in skimage's file: those count as
    unknown, not as agreeing)."""
    try:
        from skimage import data as skdata
    except ImportError:
        return None
    import cv2

    left, right, disp = skdata.stereo_motorcycle()
    g1 = cv2.cvtColor(left, cv2.COLOR_RGB2GRAY)
    g2 = cv2.cvtColor(right, cv2.COLOR_RGB2GRAY)
    sift = cv2.SIFT_create()
    k1, d1 = sift.detectAndCompute(g1, None)
    k2, d2 = sift.detectAndCompute(g2, None)
    good = [a for a, b in cv2.BFMatcher().knnMatch(d1, d2, k=2) if a.distance < 0.8 * b.distance]
    p1 = np.array([k1[g.queryIdx].pt for g in good], np.float64)
    p2 = np.array([k2[g.trainIdx].pt for g in good], np.float64)
    h, w = disp.shape
    ix = np.clip(np.rint(p1[:, 0]).astype(int), 0, w - 1)
    iy = np.clip(np.rint(p1[:, 1]).astype(int), 0, h - 1)
    d = np.asarray(disp, np.float64)[iy, ix]
    known = np.isfinite(d)
    agrees = known & (np.abs(p1[:, 0] - p2[:, 0] - np.where(known, d, 0.0)) < 2.0) \
        & (np.abs(p1[:, 1] - p2[:, 1]) < 2.0)
    p2 = p2 - [MOTORCYCLE_DOFFS, 0.0]
    return {"u1": p1, "u2": p2, "agrees": agrees, "known": known}


def _motorcycle_case(ctx: Context, max_it: int) -> None:
    got = motorcycle_matches()
    if got is None:
        ctx.skip(f"{NAME}/motorcycle", "scikit-image not installed (pip install gavision[bench])")
        return
    N = int(len(got["u1"]))
    prob = {"u1": got["u1"][None], "u2": got["u2"][None], "R": np.eye(3)[None],
            "t": np.array([[-1.0, 0.0, 0.0]])}
    # the truth's own fit: the Sampson error of F = K^-T [t]x K^-1 (R = I, t = -x) on the
    # matches that agree with the disparity map (px): errors below it are not resolved
    Ki = np.linalg.inv(MOTORCYCLE_K)
    F = Ki.T @ np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]]) @ Ki
    a = got["agrees"]
    x1 = np.c_[got["u1"][a], np.ones(int(a.sum()))]
    x2 = np.c_[got["u2"][a], np.ones(int(a.sum()))]
    l2, l1 = x1 @ F.T, x2 @ F
    gt_err = float(np.median(np.abs(np.sum(x2 * l2, 1)) / np.sqrt(l2[:, 0] ** 2 + l2[:, 1] ** 2 + l1[:, 0] ** 2
                                                                  + l1[:, 1] ** 2)))
    note = (f"Middlebury 2014 Motorcycle (skimage, 4x down-sampled), {N} SIFT matches, "
            f"{int(a.sum())} within 2 px of the ground-truth disparity "
            f"({int(got['known'].sum())} with a disparity; the truth's median Sampson error on them "
            f"{gt_err:.3f} px); K = [[994.978, 0, 311.193], [0, 994.978, 254.877]], right view shifted by "
            f"doffs 31.086 px; truth R = I, t = -x")
    _relpose_case(ctx, "relpose real motorcycle (SIFT, R = I, t = -x)", prob, 1.0, max_it,
                  {"P": 1, "N": N, "threshold_px": 1.0, "real": True}, camera=MOTORCYCLE_K,
                  size=MOTORCYCLE_SIZE, cv_front=True, note=note)


# ------------------------------------------------------------------------------ table helper
def tables(path: str) -> str:
    """Markdown tables of this suite's rows in a results.json (``python -m
    benchmarks.suites.two_view bench-out/results.json`` prints them and writes
    ``bench-out/two_view_tables.md``)."""
    import json

    recs = [r for r in json.loads(Path(path).read_text())["records"] if r["suite"] == NAME]
    lines: list[str] = []
    for kind, cols in (("relpose", ("rot_err_deg_median", "trans_dir_err_deg_median", "success_rate",
                                    "reported_success_rate", "false_success_rate", "inliers_mean")),
                       ("homography", ("transfer_err_px_median", "transfer_err_px_p90", "success_rate",
                                       "reported_success_rate", "false_success_rate", "inliers_mean"))):
        rows = [r for r in recs if r["case"].startswith(kind)]
        if not rows:
            continue
        lines += ["", f"| case | library | method | {' | '.join(cols)} | ms / problem |",
                  "|" + "---|" * (len(cols) + 4)]
        for r in rows:
            a = r["accuracy"]
            vals = [f"{a[c]:.3g}" if isinstance(a.get(c), float) else str(a.get(c, "")) for c in cols]
            ms = "" if r["per_problem_s"] is None else f"{1e3 * r['per_problem_s']:.1f}"
            lines.append(f"| {r['case']} | {r['library']} | {r['method']} | {' | '.join(vals)} | {ms} |")
    return "\n".join(lines)


if __name__ == "__main__":  # pragma: no cover
    import sys

    md = tables(sys.argv[1])
    (Path(sys.argv[1]).parent / "two_view_tables.md").write_text(md + "\n")  # beside results.json
    print(md)
