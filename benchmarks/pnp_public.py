"""Public-call timings of the PnP entry points against their C++ peers, one run, one thread.

    PYTHONPATH=$PWD python benchmarks/pnp_public.py [--quick]

CPU time per call (``time.process_time``, the minimum over repeats of a timed loop: the
machine may be shared, and CPU time is what the other processes do not inflate), for:
single estimate_absolute_pose N = 100 vs OpenCV SQPnP (and the native call alone: the
share outside it is the Python shell), a batch 1000 x 100 vs a loop over SQPnP, PnP
RANSAC on a real chessboard (examples/data left01.jpg, 54 corners, 10 % displaced) and on
N = 1000 at 0 / 50 / 90 % outliers vs pycolmap and PoseLib, and gavision.cv.solvePnP /
solvePnPRansac vs cv2 on the chessboard photos. Ratios are gavision time / peer time.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

import gavision as gv  # noqa: E402
from gavision import _native  # noqa: E402
from gavision import cv as gcv  # noqa: E402
from gavision.absolute_pose import _estimate_options  # noqa: E402
from gavision.camera import param_block  # noqa: E402
from native_pnp_cases import PINHOLE, scene  # noqa: E402


def cpu_us(f, reps: int, k: int = 5) -> float:
    f()
    best = float("inf")
    for _ in range(k):
        t = time.process_time()
        for _ in range(reps):
            f()
        best = min(best, (time.process_time() - t) / reps)
    return best * 1e6


def rot_err(a, b):
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    return float(np.degrees(2 * np.arccos(np.clip(np.abs(np.sum(a * b, -1)), 0, 1))).max())


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--only14", action="store_true", help="only the 14-coefficient row")
    args = ap.parse_args()
    if args.only14:
        fourteen_coefficients()
        return
    import cv2
    import poselib
    import pycolmap

    cv2.setNumThreads(1)
    gv.set_num_threads(1)
    q = args.quick
    nat = _native.get()
    rng = np.random.default_rng(0)
    cam, K = PINHOLE, PINHOLE.K
    cp = param_block(cam)

    # single N = 100
    u, X, R, t = scene(rng, 1, 100, cam, noise=0.5)
    u1, X1 = u[0].copy(), X[0].copy()
    pub = cpu_us(lambda: gv.estimate_absolute_pose(u1, X1, cam), 300 if not q else 100)
    pubK = cpu_us(lambda: gv.estimate_absolute_pose(u1, X1, K), 300 if not q else 100)
    o = _estimate_options("auto", True, "l2", 1.0, 100, False)
    buf, inl = np.empty(8 + 100), np.empty(100, bool)  # the one-problem call's outputs
    ker = cpu_us(lambda: nat.pnp_estimate1(u1, X1, None, cp, *o.args, buf, inl, False),
                 300 if not q else 100)
    sq = cpu_us(lambda: cv2.solvePnP(X1, u1, K, None, flags=cv2.SOLVEPNP_SQPNP), 300 if not q else 100)
    est = gv.estimate_absolute_pose(u1, X1, cam)
    _, rv, _ = cv2.solvePnP(X1, u1, K, None, flags=cv2.SOLVEPNP_SQPNP)
    from scipy.spatial.transform import Rotation

    truth = Rotation.from_matrix(R[0]).as_quat(scalar_first=True) * [1, -1, -1, -1]
    sq_rot = Rotation.from_rotvec(rv.ravel()).as_quat(scalar_first=True) * [1, -1, -1, -1]
    print(f"single N=100: public {pub:.1f} us (K: {pubK:.1f}), native call {ker:.1f} us "
          f"(outside share {1 - ker / pub:.0%}), SQPnP {sq:.1f} us -> public/SQPnP "
          f"{pub / sq:.2f}; rot err gv {rot_err(est.rotor.components, truth):.2e} deg, "
          f"SQPnP {rot_err(sq_rot, truth):.2e} deg")

    # batch 1000 x 100
    B = 200 if q else 1000
    ub, Xb, _, _ = scene(rng, B, 100, cam, noise=0.5)
    tb = cpu_us(lambda: gv.estimate_absolute_pose(ub, Xb, cam), 1, 3)
    us, Xs = [a.copy() for a in ub], [a.copy() for a in Xb]
    tl = cpu_us(lambda: [cv2.solvePnP(Xs[i], us[i], K, None, flags=cv2.SOLVEPNP_SQPNP)
                         for i in range(B)], 1, 3)
    print(f"batch {B}x100: gavision {tb / 1e3:.2f} ms, loop of SQPnP {tl / 1e3:.2f} ms -> "
          f"{tl / tb:.1f}x faster")

    # RANSAC
    from benchmarks.suites import real

    info, rows = real._chessboard(3)
    Kc, dist, objp = info["K"], info["dist"], info["objp"]
    camc = gv.Camera.from_matrix(Kc, dist)
    opts = gv.RansacOptions(threshold=12.0, seed=0)
    cases = []
    uc = rows[0][1].copy()
    idx = rng.permutation(54)[:5]
    uc[idx] += rng.uniform(30, 80, (5, 2)) * rng.choice([-1, 1], (5, 2))
    cases.append(("chessboard N=54 10% out", uc, objp, camc))
    for frac in (0.0, 0.5, 0.9):
        ur, Xr, _, _ = scene(rng, 1, 1000, cam, noise=0.5)
        ur, Xr = ur[0].copy(), Xr[0].copy()
        k = int(frac * 1000)
        j = rng.permutation(1000)[:k]
        ur[j] = rng.uniform([0, 0], [640, 480], (k, 2))
        cases.append((f"N=1000 {int(frac * 100)}% out", ur, Xr, cam))
    for name, uu, XX, cc in cases:
        reps = 20 if "90" not in name else 3
        g = cpu_us(lambda: gv.estimate_absolute_pose(uu, XX, cc, ransac=opts), reps)
        e = gv.estimate_absolute_pose(uu, XX, cc, ransac=opts)
        pcam = cc.to_pycolmap()
        pc = cpu_us(lambda: pycolmap.estimate_and_refine_absolute_pose(uu, XX, pcam), reps)
        plc = cc.to_poselib()
        pl = cpu_us(lambda: poselib.estimate_absolute_pose(uu, XX, plc, {"max_reproj_error": 12.0}, {}), reps)
        rp = pycolmap.estimate_and_refine_absolute_pose(uu, XX, pcam)
        print(f"RANSAC {name}: gavision {g:.0f} us (success {bool(e.success)}, "
              f"{int(e.num_inliers)} inliers), pycolmap {pc:.0f} us ({int(rp['num_inliers'])}), "
              f"PoseLib {pl:.0f} us -> {g / pc:.2f}x pycolmap's time, {g / pl:.2f}x PoseLib's")

    # OpenCV front end on the chessboard photos
    ra, rb, rc, rd = [], [], [], []
    for _, uc, *_ in rows:
        uc = uc.copy()
        ra.append(cpu_us(lambda: gcv.solvePnP(objp, uc, Kc, dist), 50))
        rb.append(cpu_us(lambda: cv2.solvePnP(objp, uc, Kc, dist, flags=cv2.SOLVEPNP_ITERATIVE), 50))
        rc.append(cpu_us(lambda: gcv.solvePnPRansac(objp, uc, Kc, dist), 50))
        rd.append(cpu_us(lambda: cv2.solvePnPRansac(objp, uc, Kc, dist), 50))
    a, b, c, d = map(np.median, (ra, rb, rc, rd))
    print(f"chessboard photos ({len(rows)}): gv.cv.solvePnP {a:.0f} us vs cv2 ITERATIVE {b:.0f} us "
          f"-> {a / b:.2f}; gv.cv.solvePnPRansac {c:.0f} us vs cv2.solvePnPRansac {d:.0f} us "
          f"-> {c / d:.2f}")

    fourteen_coefficients()


def fourteen_coefficients() -> None:
    """gavision.cv.solvePnP against cv2.solvePnP (ITERATIVE, SQPNP) on left02 with OpenCV's
    14-coefficient camera (rational, thin prism, tilt: calibrateCamera over every photo)."""
    import cv2
    from scipy.spatial.transform import Rotation

    from benchmarks.suites import real

    cv2.setNumThreads(1)
    gv.set_num_threads(1)
    info14, rows14 = real._chessboard(99)
    size = info14["size"]
    flags14 = cv2.CALIB_RATIONAL_MODEL | cv2.CALIB_THIN_PRISM_MODEL | cv2.CALIB_TILTED_MODEL
    obj32 = info14["objp"].astype(np.float32)
    _, K14, d14, rv14, tv14 = cv2.calibrateCamera(
        [obj32] * len(rows14), [r[1].astype(np.float32) for r in rows14], size, None, None,
        flags=flags14)
    d14 = d14.ravel()
    objp = info14["objp"]
    k = [r[0] for r in rows14].index("left02")
    u2 = rows14[k][1].copy()
    truth = rv14[k].ravel()
    g14 = cpu_us(lambda: gcv.solvePnP(objp, u2, K14, d14), 50)
    c14 = cpu_us(lambda: cv2.solvePnP(objp, u2, K14, d14, flags=cv2.SOLVEPNP_ITERATIVE), 50)
    s14 = cpu_us(lambda: cv2.solvePnP(objp, u2, K14, d14, flags=cv2.SOLVEPNP_SQPNP), 50)
    errs = []
    for r in (gcv.solvePnP(objp, u2, K14, d14)[1],
              cv2.solvePnP(objp, u2, K14, d14, flags=cv2.SOLVEPNP_ITERATIVE)[1],
              cv2.solvePnP(objp, u2, K14, d14, flags=cv2.SOLVEPNP_SQPNP)[1]):
        a_ = Rotation.from_rotvec(np.ravel(r)) * Rotation.from_rotvec(truth).inv()
        errs.append(np.degrees(a_.magnitude()))
    print(f"14-coefficient camera, left02 (N={len(u2)}, {len(d14)} coefficients): gv.cv.solvePnP "
          f"{g14:.0f} us vs cv2 ITERATIVE {c14:.0f} us -> {g14 / c14:.2f} (SQPNP {s14:.0f} us -> "
          f"{g14 / s14:.2f}); rot diff to the calibration's pose: gv {errs[0]:.1e}, ITERATIVE "
          f"{errs[1]:.1e}, SQPNP {errs[2]:.1e} deg")


if __name__ == "__main__":
    main()
