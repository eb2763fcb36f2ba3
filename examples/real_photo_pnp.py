"""Camera pose from real photographs: detect -> gavision PnP + RANSAC -> pose, inliers,
reprojection error -> a PNG with the reprojected model drawn on the photo.

Two cases on OpenCV's sample photos (shipped in ``examples/data`` with their licence,
``COPYRIGHT.opencv-doc``):

1. **Chessboard** (``left01..14.jpg``, 9 x 6 inner corners, 25 mm squares): corners by
   ``cv2.findChessboardCorners`` + ``cornerSubPix``, intrinsics and distortion by
   ``cv2.calibrateCamera``, then per photo the pose by ``gavision.cv.solvePnPRansac``
   (the OpenCV drop-in) and by the native API ``gavision.estimate_absolute_pose(...,
   ransac=RansacOptions(...))`` followed by ``refine_absolute_pose(loss="l2")`` on the
   inliers (the drop-in's own last step); the two agree to rounding. Drawn: the
   reprojected corners and a 50 mm cube standing on the board.
2. **Textured box** (``box.png`` the object, ``box_in_scene.png`` the scene): SIFT
   matches with Lowe's ratio test (0.75), the object's face as a plane z = 0 (1 unit = 1
   pixel of ``box.png``), a nominal camera (f = image width, centred principal point: no
   calibration exists for this photo), pose by RANSAC at 3 px. Drawn: the face's outline
   and the inlier matches.

Run:  python examples/real_photo_pnp.py --out real_photo_out   (writes the PNGs there)
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np

import gavision as gv
import gavision.cv

DATA = Path(__file__).resolve().parent / "data"
PATTERN = (9, 6)
SQUARE_MM = 25.0


def chessboard_points(images: Sequence[Path]) -> tuple[np.ndarray, list, list, tuple]:
    objp = np.zeros((PATTERN[0] * PATTERN[1], 3), np.float32)
    objp[:, :2] = np.mgrid[0 : PATTERN[0], 0 : PATTERN[1]].T.reshape(-1, 2) * SQUARE_MM
    found_names, corners_all = [], []
    size = None
    for name in images:
        gray = cv2.imread(str(name), cv2.IMREAD_GRAYSCALE)
        size = gray.shape[::-1]
        ok, corners = cv2.findChessboardCorners(gray, PATTERN)
        if not ok:
            continue
        crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 30, 1e-3)
        corners_all.append(cv2.cornerSubPix(gray, corners, (11, 11), (-1, -1), crit).reshape(-1, 2))
        found_names.append(name)
    return objp, found_names, corners_all, size


def draw_cube(img: np.ndarray, rvec: Any, tvec: Any, K: np.ndarray, dist: np.ndarray) -> None:
    s = 2 * SQUARE_MM
    base = np.array([[0, 0, 0], [s, 0, 0], [s, s, 0], [0, s, 0]], np.float64)
    cube = np.concatenate([base, base - [0, 0, s]])  # z < 0 is towards the camera
    p = gv.cv.projectPoints(cube, rvec, tvec, K, dist)[0].reshape(-1, 2)
    p = np.round(p).astype(int)
    for i, j in [(0, 1), (1, 2), (2, 3), (3, 0), (4, 5), (5, 6), (6, 7), (7, 4),
                 (0, 4), (1, 5), (2, 6), (3, 7)]:
        cv2.line(img, tuple(p[i]), tuple(p[j]), (0, 0, 255) if i >= 4 else (255, 0, 0), 2)


def run_chessboard(out: Path, limit: int | None = None) -> list[dict]:
    objp, names, corners_all, size = chessboard_points(sorted(DATA.glob("left*.jpg")))
    rms, K, dist, _, _ = cv2.calibrateCamera([objp] * len(names), corners_all, size, None, None)
    print(f"chessboard: {len(names)} photos, calibration RMS {rms:.3f} px, fx = {K[0, 0]:.1f}")
    camera = gv.Camera.from_matrix(K, dist, width=size[0], height=size[1])
    results = []
    for name, corners in list(zip(names, corners_all))[:limit]:
        t0 = time.perf_counter()
        ok, rvec, tvec, inliers = gv.cv.solvePnPRansac(objp, corners, K, dist,
                                                       reprojectionError=2.0)
        t_cv = time.perf_counter() - t0
        t0 = time.perf_counter()
        u64, X64 = corners.astype(np.float64), objp.astype(np.float64)
        est = gv.estimate_absolute_pose(u64, X64, camera, ransac=gv.RansacOptions(threshold=2.0))
        # what solvePnPRansac adds: least squares on RANSAC's inliers (OpenCV's last step)
        est = gv.refine_absolute_pose(u64, X64, camera, est, weights=est.inliers.astype(float),
                                      loss="l2")
        t_native = time.perf_counter() - t0
        native_rvec = np.asarray(est.rotor.as_rotvec())
        proj = gv.cv.projectPoints(objp, rvec, tvec, K, dist)[0].reshape(-1, 2)
        err = np.linalg.norm(proj - corners, axis=1)
        inl = err[inliers[:, 0]] if ok else err
        rec = {
            "image": name.name, "success": bool(ok), "num_inliers": 0 if inliers is None else len(inliers),
            "num_points": len(objp), "rmse_px": float(np.sqrt(np.mean(inl**2))),
            "max_err_px": float(err.max()), "rvec": rvec.ravel().tolist(),
            "tvec_mm": tvec.ravel().tolist(), "native_success": bool(est.success),
            "native_vs_cv_rad": float(np.linalg.norm(
                cv2.Rodrigues(cv2.Rodrigues(native_rvec)[0].T @ cv2.Rodrigues(rvec)[0])[0])),
            "time_cv_ms": 1e3 * t_cv, "time_native_ms": 1e3 * t_native,
        }
        results.append(rec)
        img = cv2.imread(str(name))
        for (x, y) in proj:
            cv2.circle(img, (int(round(x)), int(round(y))), 3, (0, 255, 0), -1)
        draw_cube(img, rvec, tvec, K, dist)
        cv2.putText(img, f"{rec['num_inliers']}/{rec['num_points']} inliers, inlier RMSE {rec['rmse_px']:.2f} px",
                    (10, 25), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (0, 255, 255), 2)
        path = out / f"chessboard_{name.stem}.png"
        cv2.imwrite(str(path), img)
        rec["png"] = str(path)
        print(f"  {name.name}: {rec['num_inliers']}/{rec['num_points']} inliers, inlier RMSE "
              f"{rec['rmse_px']:.3f} px, |t| = {np.linalg.norm(tvec):.1f} mm, native vs cv "
              f"{rec['native_vs_cv_rad']:.1e} rad -> {path}")
    return results


def run_box(out: Path) -> dict:
    obj = cv2.imread(str(DATA / "box.png"), cv2.IMREAD_GRAYSCALE)
    scene = cv2.imread(str(DATA / "box_in_scene.png"), cv2.IMREAD_GRAYSCALE)
    sift = cv2.SIFT_create()
    k1, d1 = sift.detectAndCompute(obj, None)
    k2, d2 = sift.detectAndCompute(scene, None)
    matches = cv2.BFMatcher(cv2.NORM_L2).knnMatch(d1, d2, k=2)
    good = [m for m, n in matches if m.distance < 0.75 * n.distance]  # Lowe's ratio test
    X = np.array([[*k1[m.queryIdx].pt, 0.0] for m in good])  # object face: plane z = 0
    u = np.array([k2[m.trainIdx].pt for m in good])
    h, w = scene.shape
    K = np.array([[w, 0.0, (w - 1) / 2], [0.0, w, (h - 1) / 2], [0.0, 0.0, 1.0]])
    t0 = time.perf_counter()
    ok, rvec, tvec, inliers = gv.cv.solvePnPRansac(X, u, K, None, reprojectionError=3.0,
                                                   iterationsCount=1000)
    elapsed = time.perf_counter() - t0
    est = gv.estimate_absolute_pose(u, X, K, ransac=gv.RansacOptions(threshold=3.0))
    rec: dict[str, Any] = {"success": bool(ok), "num_matches": len(good),
                           "num_inliers": 0 if inliers is None else len(inliers),
                           "native_success": bool(est.success),
                           "native_num_inliers": int(est.num_inliers), "time_ms": 1e3 * elapsed}
    img = cv2.cvtColor(scene, cv2.COLOR_GRAY2BGR)
    if ok:
        idx = inliers[:, 0]
        proj = gv.cv.projectPoints(X[idx], rvec, tvec, K, None)[0].reshape(-1, 2)
        rec["rmse_px"] = float(np.sqrt(np.mean(np.sum((proj - u[idx]) ** 2, axis=1))))
        oh, ow = obj.shape
        outline = np.array([[0, 0, 0], [ow, 0, 0], [ow, oh, 0], [0, oh, 0]], np.float64)
        q = np.round(gv.cv.projectPoints(outline, rvec, tvec, K, None)[0].reshape(-1, 2)).astype(int)
        cv2.polylines(img, [q.reshape(-1, 1, 2)], True, (0, 255, 0), 3)
        for (x, y) in u[idx]:
            cv2.circle(img, (int(round(x)), int(round(y))), 3, (0, 0, 255), -1)
        cv2.putText(img, f"{rec['num_inliers']}/{len(good)} inliers, inlier RMSE {rec['rmse_px']:.2f} px",
                    (10, 25), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (0, 255, 255), 2)
    path = out / "box_in_scene.png"
    cv2.imwrite(str(path), img)
    rec["png"] = str(path)
    print(f"box: {len(good)} SIFT matches after the ratio test, {rec['num_inliers']} inliers, "
          f"RMSE {rec.get('rmse_px', float('nan')):.2f} px, success {ok} -> {path}")
    return rec


def main(argv: Sequence[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default="real_photo_out", help="folder for the PNGs")
    ap.add_argument("--limit", type=int, default=None, help="chessboard photos to draw (all)")
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    return {"chessboard": run_chessboard(out, args.limit), "box": run_box(out)}


if __name__ == "__main__":
    main()
