"""gavision.cv.solvePnP's multi-start on the 14-coefficient chessboard calibration, one run.

    PYTHONPATH=$PWD python benchmarks/cv_multistart.py

CPU time per call (``benchmarks.pnp_public.cpu_us``) on left02 with OpenCV's
14-coefficient (rational + thin prism + tilt) calibration of the 13 photos: cv2.solvePnP
ITERATIVE, gv.cv.solvePnP, its first answer (estimate_absolute_pose) and the multi-start
alone, native (one call, ``pnp_multi_start1``) and the Python reference, screened (as
shipped: ``tuning.MULTI_START_SCREEN_ITERATIONS``) and unscreened (every start to the full
iteration cap, the behaviour before the screening). Ratios are to cv2's time.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

import gavision as gv  # noqa: E402
import gavision.cv as gcv  # noqa: E402
from benchmarks.pnp_public import cpu_us  # noqa: E402
from benchmarks.suites import real  # noqa: E402


def main() -> None:
    import cv2

    cv2.setNumThreads(1)
    gv.set_num_threads(1)
    info, rows = real._chessboard(99)
    flags = cv2.CALIB_RATIONAL_MODEL | cv2.CALIB_THIN_PRISM_MODEL | cv2.CALIB_TILTED_MODEL
    obj32 = info["objp"].astype(np.float32)
    _, K, d, _, _ = cv2.calibrateCamera([obj32] * len(rows), [r[1].astype(np.float32) for r in rows],
                                        info["size"], None, None, flags=flags)
    d = d.ravel()
    X = info["objp"]
    u = rows[[r[0] for r in rows].index("left02")][1].copy()
    cam = gv.camera.camera_from_matrix(K, d)
    est = gv.estimate_absolute_pose(u, X, cam, loss="l2")
    c = cpu_us(lambda: cv2.solvePnP(X, u, K, d, flags=cv2.SOLVEPNP_ITERATIVE), 30)
    g = cpu_us(lambda: gcv.solvePnP(X, u, K, d), 30)
    e = cpu_us(lambda: gv.estimate_absolute_pose(u, X, cam, loss="l2"), 30)
    ms = cpu_us(lambda: gcv._multi_start(X, u, cam, est), 30)
    mr = cpu_us(lambda: gcv._multi_start_reference(X, u, cam, est), 10)
    screen = gcv.MULTI_START_SCREEN_ITERATIONS
    gcv.MULTI_START_SCREEN_ITERATIONS = 100  # no screening (the iteration cap)
    try:
        g0 = cpu_us(lambda: gcv.solvePnP(X, u, K, d), 10)
        ms0 = cpu_us(lambda: gcv._multi_start(X, u, cam, est), 10)
        mr0 = cpu_us(lambda: gcv._multi_start_reference(X, u, cam, est), 5)
    finally:
        gcv.MULTI_START_SCREEN_ITERATIONS = screen
    print(f"cv2 ITERATIVE {c:.0f} us; gv.cv.solvePnP {g:.0f} us ({g / c:.2f}x), unscreened "
          f"{g0:.0f} us ({g0 / c:.2f}x)")
    print(f"estimate_absolute_pose {e:.0f} us ({e / c:.2f}x); multi-start native {ms:.0f} us "
          f"({ms / c:.2f}x), Python reference {mr:.0f} us ({mr / c:.2f}x); unscreened native "
          f"{ms0:.0f} us ({ms0 / c:.2f}x), unscreened Python {mr0:.0f} us ({mr0 / c:.2f}x)")


if __name__ == "__main__":
    main()
