"""Absolute pose on real photographs (OpenCV's sample photos in ``examples/data``).

Per image, gavision (``gavision.cv.solvePnP`` / ``solvePnPRansac`` drop-ins and the native
``estimate_absolute_pose(ransac=...)``) against ``cv2.solvePnP`` (ITERATIVE, SQPNP),
``cv2.solvePnPRansac`` (classic, and USAC MAGSAC++ through ``UsacParams``), pycolmap
``estimate_and_refine_absolute_pose`` and PoseLib ``estimate_absolute_pose``:

* ``chessboard <image>``: the 9 x 6 corners of ``left01..14.jpg`` (cornerSubPix);
  intrinsics and 5 distortion coefficients from ``cv2.calibrateCamera`` over all photos,
  whose per-image extrinsics are the reference pose (the joint bundle optimum).
* ``chessboard+25% outliers <image>``: the same with a quarter of the corners displaced
  by 20-80 px (seeded), the RANSAC methods only.
* ``box``: SIFT matches (ratio test 0.75) of ``box.png`` in ``box_in_scene.png``, the
  object's face as the plane z = 0, a nominal camera (no calibration exists); no ground
  truth, so the pose difference is to gavision's native estimate.

Every RANSAC runs at the same threshold (3 px) except ``solvePnPRansac defaults`` (8 px,
OpenCV's). Reported: rotation / translation difference to the reference (deg, mm),
reprojection RMSE over the reference inliers (px), inliers, and the time of one call. The
cameras are passed to pycolmap and PoseLib as FULL_OPENCV (the calibration has k3).
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any, Callable

import numpy as np

from ..harness import Context, guarded, rotor_angle_deg

NAME = "real"
DATA = Path(__file__).resolve().parents[2] / "examples" / "data"
THRESHOLD_PX = 3.0


def _rotor(rvec: Any) -> np.ndarray:
    import gavision as gv

    return np.asarray(gv.Rotor.from_rotvec(np.asarray(rvec, float).reshape(3)).components)


def _chessboard(limit: int) -> tuple[dict, list[tuple[str, np.ndarray, np.ndarray, np.ndarray]]]:
    import cv2

    objp = np.zeros((54, 3), np.float32)
    objp[:, :2] = np.mgrid[0:9, 0:6].T.reshape(-1, 2) * 25.0
    names, corners_all, size = [], [], None
    for path in sorted(DATA.glob("left*.jpg")):
        gray = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        size = gray.shape[::-1]
        ok, c = cv2.findChessboardCorners(gray, (9, 6))
        if ok:
            crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 30, 1e-3)
            corners_all.append(cv2.cornerSubPix(gray, c, (11, 11), (-1, -1), crit).reshape(-1, 2))
            names.append(path.stem)
    rms, K, dist, rvecs, tvecs = cv2.calibrateCamera([objp] * len(names), corners_all, size,
                                                     None, None)
    calib = {"K": K, "dist": dist.ravel(), "size": size, "rms": rms}
    items = [(n, c.astype(np.float64), r.ravel(), t.ravel())
             for n, c, r, t in zip(names, corners_all, rvecs, tvecs)][:limit]
    return calib | {"objp": objp.astype(np.float64)}, items


def _methods(K: np.ndarray, dist: np.ndarray | None, size: tuple, ransac_only: bool
             ) -> list[tuple[str, str, Callable[[np.ndarray, np.ndarray], Callable], bool]]:
    """(library, method, make(u, X) -> run() returning (rvec, tvec, ok, mask | None), ref?)."""
    import cv2

    import gavision as gv
    import gavision.cv as gcv

    n_dist = dist if dist is not None else np.zeros(5)
    cam = gv.Camera.from_matrix(K, dist, width=size[0], height=size[1])
    out: list = []

    def mask_of(n: int, idx: Any) -> np.ndarray:
        m = np.zeros(n, bool)
        if idx is not None and len(idx):
            m[np.asarray(idx).ravel()] = True
        return m

    if not ransac_only:
        out.append(("gavision", "cv.solvePnP", lambda u, X: (
            lambda: (lambda r: (r[1], r[2], r[0], None))(gcv.solvePnP(X, u, K, n_dist))), False))
        for flag in ("ITERATIVE", "SQPNP"):
            f = getattr(cv2, f"SOLVEPNP_{flag}")
            out.append(("opencv", f"solvePnP {flag}", lambda u, X, f=f: (
                lambda: (lambda r: (r[1], r[2], r[0], None))(cv2.solvePnP(X, u, K, n_dist, flags=f))),
                False))
    out.append(("gavision", "cv.solvePnPRansac", lambda u, X: (
        lambda: (lambda r: (r[1], r[2], r[0], mask_of(len(X), r[3])))(
            gcv.solvePnPRansac(X, u, K, n_dist, reprojectionError=THRESHOLD_PX,
                               iterationsCount=1000))), True))
    out.append(("gavision", "cv.solvePnPRansac defaults (8 px)", lambda u, X: (
        lambda: (lambda r: (r[1], r[2], r[0], mask_of(len(X), r[3])))(
            gcv.solvePnPRansac(X, u, K, n_dist))), False))

    def native(u, X):
        opts = gv.RansacOptions(threshold=THRESHOLD_PX)

        def run():
            e = gv.estimate_absolute_pose(u, X, cam, ransac=opts)
            return (np.asarray(e.rotor.as_rotvec()), np.asarray(e.translation), bool(e.success),
                    np.asarray(e.inliers, bool))
        return run

    out.append(("gavision", "estimate_absolute_pose ransac", native, False))
    out.append(("opencv", "solvePnPRansac classic", lambda u, X: (
        lambda: (lambda r: (r[1], r[2], r[0], mask_of(len(X), r[3])))(
            cv2.solvePnPRansac(X, u, K, n_dist, iterationsCount=1000,
                               reprojectionError=THRESHOLD_PX, confidence=0.999))), False))
    out.append(("opencv", "solvePnPRansac defaults (8 px)", lambda u, X: (
        lambda: (lambda r: (r[1], r[2], r[0], mask_of(len(X), r[3])))(
            cv2.solvePnPRansac(X, u, K, n_dist))), False))

    def usac(u, X):
        p = cv2.UsacParams()
        p.sampler, p.score, p.loMethod = (cv2.SAMPLING_UNIFORM, cv2.SCORE_METHOD_MAGSAC,
                                          cv2.LOCAL_OPTIM_SIGMA)
        p.threshold, p.confidence, p.maxIterations = THRESHOLD_PX, 0.999, 1000
        return lambda: (lambda r: (r[2], r[3], r[0], mask_of(len(X), r[4])))(
            cv2.solvePnPRansac(X, u, K.copy(), n_dist, params=p))

    out.append(("opencv", "solvePnPRansac USAC MAGSAC", usac, False))
    try:
        import pycolmap
    except ImportError:
        pycolmap = None
    if pycolmap is not None:
        pc_cam = cam.to_pycolmap()
        est = pycolmap.AbsolutePoseEstimationOptions()
        est.ransac.max_error = THRESHOLD_PX

        def colmap(u, X):
            def run():
                r = pycolmap.estimate_and_refine_absolute_pose(u, X, pc_cam, est)
                if r is None:
                    return np.zeros(3), np.zeros(3), False, np.zeros(len(X), bool)
                T = r["cam_from_world"]
                rv = gv.Rotor.from_quat(np.asarray(T.rotation.quat)).as_rotvec()  # xyzw
                return (np.asarray(rv), np.asarray(T.translation), True,
                        np.asarray(r["inlier_mask"], bool))
            return run

        out.append(("pycolmap", "estimate_and_refine_absolute_pose", colmap, False))
    try:
        import poselib
    except ImportError:
        poselib = None
    if poselib is not None:
        pl_cam = cam.to_poselib()
        opts = {"max_reproj_error": THRESHOLD_PX}

        def pose_lib(u, X):
            def run():
                pose, info = poselib.estimate_absolute_pose(u, X, pl_cam, opts, {})
                q = np.asarray(pose.q, float)  # wxyz
                rv = gv.Rotor.from_quat(q, scalar_first=True).as_rotvec()
                return (np.asarray(rv), np.asarray(pose.t, float), info.get("num_inliers", 0) > 0,
                        np.asarray(info["inliers"], bool))
            return run

        out.append(("poselib", "estimate_absolute_pose", pose_lib, False))
    return out


def _record(ctx: Context, case: str, lib: str, method: str, run: Callable, cam: Any,
            u: np.ndarray, X: np.ndarray, ref: tuple[np.ndarray, np.ndarray], ref_inl: np.ndarray,
            params: dict, reference: bool, note: str) -> None:
    label = f"{NAME}/{case}: {lib} {method}"
    ctx.tick(label)

    def go() -> None:
        t0 = time.perf_counter()
        rvec, tvec, ok, mask = run()
        first = time.perf_counter() - t0
        rvec, tvec = np.asarray(rvec, float).ravel(), np.asarray(tvec, float).ravel()
        R = _rotor(rvec)
        import gavision as gv

        xc = gv.Rotor(R).apply(X) + tvec
        err = np.linalg.norm(cam.project(xc) - u, axis=1)
        acc = {
            "rot_err_deg_median": float(rotor_angle_deg(R, _rotor(ref[0]))),
            "trans_err_median": float(np.linalg.norm(tvec - ref[1])),
            "trans_err_rel_median": float(np.linalg.norm(tvec - ref[1]) / np.linalg.norm(ref[1])),
            "reprojection_rmse_px": float(np.sqrt(np.mean(err[ref_inl] ** 2))),
            "num_inliers": None if mask is None else int(np.sum(mask)),
            "num_points": int(len(X)),
            "reported_success_rate": float(bool(ok)),
            "num_problems": 1,
        }
        timing = ctx.time(run, first_s=first)
        ctx.add(suite=NAME, case=case, library=lib, method=method, params=params,
                timing=timing, accuracy=acc, reference=reference, note=note)

    guarded(ctx, label, go)


def _box() -> tuple[np.ndarray, np.ndarray, np.ndarray, tuple] | None:
    import cv2

    obj = cv2.imread(str(DATA / "box.png"), cv2.IMREAD_GRAYSCALE)
    scene = cv2.imread(str(DATA / "box_in_scene.png"), cv2.IMREAD_GRAYSCALE)
    sift = cv2.SIFT_create()
    k1, d1 = sift.detectAndCompute(obj, None)
    k2, d2 = sift.detectAndCompute(scene, None)
    good = [m for m, n in cv2.BFMatcher(cv2.NORM_L2).knnMatch(d1, d2, k=2)
            if m.distance < 0.75 * n.distance]
    X = np.array([[*k1[m.queryIdx].pt, 0.0] for m in good])
    u = np.array([k2[m.trainIdx].pt for m in good])
    h, w = scene.shape
    K = np.array([[w, 0.0, (w - 1) / 2], [0.0, w, (h - 1) / 2], [0.0, 0.0, 1.0]])
    return u, X, K, (w, h)


def run(ctx: Context) -> None:
    try:
        import cv2  # noqa: F401
    except ImportError as exc:
        ctx.skip("suite real", f"needs OpenCV for detection ({exc})")
        return
    import gavision as gv

    if not (DATA / "left01.jpg").exists():
        ctx.skip("suite real", f"photos not found in {DATA}")
        return
    limit = ctx.config.pick(tiny=1, quick=13, full=13)
    calib, items = _chessboard(limit)
    K, dist, size, objp = calib["K"], calib["dist"], calib["size"], calib["objp"]
    cam = gv.Camera.from_matrix(K, dist, width=size[0], height=size[1])
    methods = _methods(K, dist, size, ransac_only=False)
    rng = np.random.default_rng(ctx.config.seed)
    note = f"reference: cv2.calibrateCamera extrinsics (calibration RMS {calib['rms']:.3f} px)"
    for name, u, rvec, tvec in items:
        params = {"image": name, "N": len(u), "threshold_px": THRESHOLD_PX}
        all_in = np.ones(len(u), bool)
        for lib, method, make, ref in methods:
            _record(ctx, f"chessboard {name}", lib, method, make(u, objp), cam, u, objp,
                    (rvec, tvec), all_in, params, ref, note)
        bad = rng.choice(len(u), len(u) // 4, replace=False)
        uo = u.copy()
        ang = rng.uniform(0, 2 * np.pi, len(bad))
        uo[bad] += np.c_[np.cos(ang), np.sin(ang)] * rng.uniform(20, 80, (len(bad), 1))
        clean = np.ones(len(u), bool)
        clean[bad] = False
        for lib, method, make, ref in _methods(K, dist, size, ransac_only=True):
            _record(ctx, f"chessboard+25% outliers {name}", lib, method, make(uo, objp), cam, uo,
                    objp, (rvec, tvec), clean, params | {"outliers": len(bad)}, ref, note)
    box = guarded(ctx, "real/box: SIFT matching", _box)
    if box is None:
        return
    u, X, Kb, sz = box
    camb = gv.Camera.from_matrix(Kb, width=sz[0], height=sz[1])
    e = gv.estimate_absolute_pose(u, X, camb, ransac=gv.RansacOptions(threshold=THRESHOLD_PX))
    ref = (np.asarray(e.rotor.as_rotvec()), np.asarray(e.translation))
    inl = np.asarray(e.inliers, bool)
    for lib, method, make, is_ref in _methods(Kb, None, sz, ransac_only=True):
        _record(ctx, "box", lib, method, make(u, X), camb, u, X, ref, inl,
                {"N": len(u), "threshold_px": THRESHOLD_PX}, method == "estimate_absolute_pose ransac",
                "no ground truth: differences are to gavision's native estimate; nominal K")
