"""A realistic OpenCV pose pipeline whose solver calls switch to gavision by one import.

    calibrate (OpenCV) -> solvePnP per view -> solvePnPRansac on noisy matches
    -> findHomography on ORB matches (box.png -> box_in_scene.png)
    -> findEssentialMat -> recoverPose

Image I/O, corner detection, calibration and feature matching stay with OpenCV
(``cvio``); every solver call goes through ``cv2``. Replace the import line marked
``# solver`` by ``import gavision.cv as cv2`` and the script runs unchanged on gavision
(tests/test_swap_opencv.py runs both and compares; the tolerances are there).

Run: ``python examples/opencv_swap.py [--gavision]``; prints a JSON summary.
"""

from __future__ import annotations

import json
import pathlib
import sys

import cv2 as cvio  # images, corners, calibration, features: always OpenCV
import numpy as np

import cv2  # solver

DATA = pathlib.Path(__file__).resolve().parent / "data"
PATTERN = (9, 6)
SQUARE_MM = 25.0


def calibrate() -> dict:
    objp = np.zeros((PATTERN[0] * PATTERN[1], 3), np.float32)
    objp[:, :2] = np.mgrid[0:PATTERN[0], 0:PATTERN[1]].T.reshape(-1, 2) * SQUARE_MM
    obj_points, img_points = [], []
    for name in sorted(DATA.glob("left*.jpg")):
        gray = cvio.imread(str(name), cvio.IMREAD_GRAYSCALE)
        found, corners = cvio.findChessboardCorners(gray, PATTERN)
        if not found:
            continue
        corners = cvio.cornerSubPix(gray, corners, (11, 11), (-1, -1),
                                    (cvio.TERM_CRITERIA_EPS + cvio.TERM_CRITERIA_MAX_ITER, 30,
                                     1e-3))
        obj_points.append(objp)
        img_points.append(corners)
    rms, K, dist, _, _ = cvio.calibrateCamera(obj_points, img_points, gray.shape[::-1], None,
                                              None)
    return dict(objp=objp, img_points=img_points, K=K, dist=dist, rms=rms)


def pnp_per_view(cal: dict) -> list[dict]:
    out = []
    for corners in cal["img_points"]:
        ok, rvec, tvec = cv2.solvePnP(cal["objp"], corners, cal["K"], cal["dist"],
                                      flags=cv2.SOLVEPNP_ITERATIVE)
        proj, _ = cv2.projectPoints(cal["objp"], rvec, tvec, cal["K"], cal["dist"])
        d = proj.reshape(-1, 2) - corners.reshape(-1, 2)
        err = float(np.sqrt(np.mean(np.sum(d ** 2, axis=1))))
        out.append(dict(ok=bool(ok), rvec=rvec, tvec=tvec, rms_px=err))
    return out


def ransac_on_noisy_matches(cal: dict, seed: int = 0) -> list[dict]:
    """Each view's corners with 0.5 px noise and 12 of 54 replaced by wrong matches."""
    rng = np.random.default_rng(seed)
    out = []
    for corners in cal["img_points"]:
        u = corners.reshape(-1, 2).astype(np.float64) + rng.normal(0, 0.5, (54, 2))
        bad = rng.choice(54, 12, replace=False)
        u[bad] = rng.uniform([0, 0], [640, 480], (12, 2))
        ok, rvec, tvec, inliers = cv2.solvePnPRansac(cal["objp"], u, cal["K"], cal["dist"],
                                                     iterationsCount=500,
                                                     reprojectionError=3.0, confidence=0.999)
        out.append(dict(ok=bool(ok), rvec=rvec, tvec=tvec, bad=np.sort(bad),
                        inliers=None if inliers is None else np.sort(inliers.ravel())))
    return out


def homography_on_orb_matches() -> dict:
    img1 = cvio.imread(str(DATA / "box.png"), cvio.IMREAD_GRAYSCALE)
    img2 = cvio.imread(str(DATA / "box_in_scene.png"), cvio.IMREAD_GRAYSCALE)
    orb = cvio.ORB_create(1500)
    k1, d1 = orb.detectAndCompute(img1, None)
    k2, d2 = orb.detectAndCompute(img2, None)
    matches = cvio.BFMatcher(cvio.NORM_HAMMING, crossCheck=True).match(d1, d2)
    src = np.float32([k1[m.queryIdx].pt for m in matches]).reshape(-1, 1, 2)
    dst = np.float32([k2[m.trainIdx].pt for m in matches]).reshape(-1, 1, 2)
    H, mask = cv2.findHomography(src, dst, cv2.RANSAC, 3.0)
    h, w = img1.shape
    box = np.float32([[0, 0], [w, 0], [w, h], [0, h]])
    q = np.concatenate([box, np.ones((4, 1), np.float32)], 1) @ H.T if H is not None else None
    return dict(H=H, mask=mask, n_matches=len(matches),
                points=(src.reshape(-1, 2).astype(np.float64), dst.reshape(-1, 2).astype(np.float64)),
                box_in_scene=None if q is None else q[:, :2] / q[:, 2:])


def two_view(cal: dict, seed: int = 1) -> dict:
    """Two calibrated views (the poses of photos 1 and 2) of a 3D point cloud around the
    board, with 0.5 px noise and 20 % wrong matches: E, then (R, t) of camera 2."""
    rng = np.random.default_rng(seed)
    K = cal["K"]
    X = rng.uniform([-50, -50, -100], [250, 180, 50], (200, 3))
    poses = []
    for corners in cal["img_points"][:2]:
        _, r, t = cvio.solvePnP(cal["objp"], corners, K, None)
        poses.append((cvio.Rodrigues(r)[0], t.ravel()))
    (R1, t1), (R2, t2) = poses
    x1 = (X @ R1.T + t1) @ K.T
    x2 = (X @ R2.T + t2) @ K.T
    p1 = x1[:, :2] / x1[:, 2:] + rng.normal(0, 0.5, (200, 2))
    p2 = x2[:, :2] / x2[:, 2:] + rng.normal(0, 0.5, (200, 2))
    bad = rng.choice(200, 40, replace=False)
    p2[bad] = rng.uniform([0, 0], [640, 480], (40, 2))
    E, mask = cv2.findEssentialMat(p1, p2, K, cv2.RANSAC, 0.999, 1.0)
    n, R, t, pose_mask = cv2.recoverPose(E, p1, p2, K, mask=mask)
    R_true = R2 @ R1.T
    t_true = t2 - R_true @ t1
    return dict(E=E, mask=mask, n_front=int(n), R=R, t=t, R_true=R_true,
                t_true=t_true / np.linalg.norm(t_true), bad=np.sort(bad))


def run() -> dict:
    cal = calibrate()
    return dict(calibration=cal, pnp=pnp_per_view(cal), ransac=ransac_on_noisy_matches(cal),
                homography=homography_on_orb_matches(), two_view=two_view(cal))


def _summary(res: dict) -> dict:
    tv = res["two_view"]
    ang = float(np.degrees(np.linalg.norm(cvio.Rodrigues(tv["R"] @ tv["R_true"].T)[0])))
    return {
        "calibration_rms_px": float(res["calibration"]["rms"]),
        "pnp_rms_px": [round(p["rms_px"], 4) for p in res["pnp"]],
        "ransac_ok": [p["ok"] for p in res["ransac"]],
        "ransac_inliers": [None if p["inliers"] is None else len(p["inliers"])
                           for p in res["ransac"]],
        "homography_inliers": int(res["homography"]["mask"].sum()),
        "homography_matches": res["homography"]["n_matches"],
        "essential_inliers": int(tv["mask"].sum()),
        "recover_pose_in_front": tv["n_front"],
        "rotation_error_deg": round(ang, 4),
    }


if __name__ == "__main__":  # pragma: no cover
    if "--gavision" in sys.argv[1:]:
        import gavision.cv as cv2  # noqa: F811  (the one-line swap)
    print(json.dumps(_summary(run()), indent=1))
