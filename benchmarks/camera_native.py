"""Camera.project / unproject on numpy: the native model against the array-API reference
and OpenCV, one run, one thread.

    PYTHONPATH=$PWD python benchmarks/camera_native.py

CPU time per call (``benchmarks.pnp_public.cpu_us``) of a 14-coefficient camera (rational,
thin prism, tilt) at N = 54 (a chessboard) and N = 10^4 points: ``Camera.project`` (with and
without the Jacobian) and ``Camera.unproject`` with the native module (the default for
numpy) and without it (``set_native_enabled(False)``: the reference), and
``cv2.projectPoints`` / ``cv2.undistortPoints`` (OpenCV's fixed 5-iteration undistortion;
gavision's iterates to 1e-9 px).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks.pnp_public import cpu_us  # noqa: E402
from gavision.camera import Camera  # noqa: E402
from gavision.kernels.dispatch import set_native_enabled  # noqa: E402


def main() -> None:
    import cv2

    cv2.setNumThreads(1)
    cam = Camera(fx=650.0, fy=660.0, cx=320.0, cy=240.0, k1=-0.2, k2=0.05, p1=1e-3, p2=-5e-4,
                 k3=0.01, k4=0.05, k5=0.01, k6=0.001, s1=1e-3, s2=-1e-3, s3=2e-3, s4=1e-4,
                 tau_x=0.03, tau_y=-0.02)
    rng = np.random.default_rng(0)
    for n in (54, 10_000):
        X = rng.uniform([-1, -1, 2], [1, 1, 6], (n, 3))
        px = cam.project(X)
        reps = 50 if n < 1000 else 5
        r = {}
        for nat in (True, False):
            set_native_enabled(nat)
            try:
                r[nat] = (cpu_us(lambda: cam.project(X), reps),
                          cpu_us(lambda: cam.project(X, jacobian=True), reps),
                          cpu_us(lambda: cam.unproject(px), max(reps // 2, 2)))
            finally:
                set_native_enabled(True)
        cvp = cpu_us(lambda: cv2.projectPoints(X, np.zeros(3), np.zeros(3), cam.K, cam.dist), reps)
        cvu = cpu_us(lambda: cv2.undistortPoints(px, cam.K, cam.dist), max(reps // 2, 2))
        (p, j, u), (pr, jr, ur) = r[True], r[False]
        print(f"N={n}: project native {p:.1f} us, reference {pr:.1f} us ({pr / p:.1f}x), "
              f"cv2.projectPoints {cvp:.1f} us ({cvp / p:.1f}x); with Jacobian {j:.1f} / {jr:.1f} us "
              f"({jr / j:.1f}x); unproject {u:.1f} / {ur:.1f} us ({ur / u:.1f}x), "
              f"cv2.undistortPoints {cvu:.1f} us ({cvu / u:.2f}x)")


if __name__ == "__main__":
    main()
