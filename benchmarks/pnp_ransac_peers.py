"""PnP RANSAC N = 1000 at 0-90 % outliers: gavision vs PoseLib vs pycolmap through the
ransac suite's adapters (benchmarks/peers: the same threshold, confidence, iteration bounds
and seed as ``python -m benchmarks --only ransac``), run interleaved so the three share the
machine's state; per problem the median of repeated calls in process CPU time (robust on a
shared machine), averaged over the problems. Not a test: compare the ratios of one run.

    PYTHONPATH=$PWD python -m benchmarks.pnp_ransac_peers [problems] [repeats] [ratios]

e.g. ``... 20 3 0,0.25,0.5,0.75,0.9``. Prints per ratio each library's time, successes,
median rotation error (deg) and relative translation error, and the time ratios
peer / gavision (> 1: gavision faster).
"""

from __future__ import annotations

import sys
import time

import numpy as np

from .peers import gavision_ as G
from .peers import poselib_ as PL
from .peers import pycolmap_ as PC
from .suites import make_absolute_pose

OPTIONS = dict(threshold=4.0, confidence=0.9999, max_iterations=10000, min_iterations=100, seed=0)


def _rot_err(q: np.ndarray, qg: np.ndarray) -> float:
    return float(np.degrees(2 * np.arccos(np.clip(np.abs(np.sum(q * qg, -1)), 0, 1))))


def main(argv: list[str]) -> None:
    P = int(argv[0]) if argv else 3
    reps = int(argv[1]) if len(argv) > 1 else 3
    ratios = [float(r) for r in argv[2].split(",")] if len(argv) > 2 else [0.0, 0.25, 0.5, 0.75, 0.9]
    for ratio in ratios:
        prob = make_absolute_pose(P, 1000, pixel_noise=1.0, outlier_ratio=ratio, seed=int(1000 * ratio) + 11)
        x, X, K, d = prob.points2d, prob.points3d, prob.K, prob.dist
        calls = {"gavision": [G.pnp_ransac(a, b, K, d, **OPTIONS) for a, b in zip(x, X)],
                 "poselib": [PL.absolute_pose(a, b, K, d, **OPTIONS) for a, b in zip(x, X)],
                 "pycolmap": [PC.absolute_pose(a, b, K, d, **OPTIONS) for a, b in zip(x, X)]}
        times: dict[str, list[list[float]]] = {k: [[] for _ in range(P)] for k in calls}
        poses = {}
        for _ in range(reps):
            for k, cs in calls.items():
                for i, c in enumerate(cs):
                    t0 = time.process_time()
                    res = c.run()
                    times[k][i].append(time.process_time() - t0)
                    poses[(k, i)] = c.convert(res)
        med = {k: float(np.mean([np.median(ts) for ts in times[k]])) for k in calls}
        line = f"{int(round(100 * ratio)):3d}%: "
        for k in calls:
            ps = [poses[(k, i)] for i in range(P)]
            re = np.median([_rot_err(np.asarray(p.rotor), np.asarray(prob.rotor[i])) for i, p in enumerate(ps)])
            te = np.median([np.linalg.norm(np.asarray(p.translation) - prob.translation[i])
                            / np.linalg.norm(prob.translation[i]) for i, p in enumerate(ps)])
            ok = sum(bool(np.all(p.success)) for p in ps)
            line += f"{k} {1e3 * med[k]:7.2f} ms ok {ok}/{P} rot {re:.2e} t {te:.2e} | "
        line += f"poselib/gv {med['poselib'] / med['gavision']:.2f}x pycolmap/gv {med['pycolmap'] / med['gavision']:.2f}x"
        print(line, flush=True)


if __name__ == "__main__":
    main(sys.argv[1:])
