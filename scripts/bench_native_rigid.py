"""Measure the native 3D-3D and rotor kernels against peers (not a test; prints a table).

    python scripts/bench_native_rigid.py [--quick]

Rigid single problems (N = 10 / 100 / 1000) vs pycolmap.estimate_rigid3d; batches
1000 x 100 and 10^4 x 10 vs a pycolmap loop and roma batched; N = 10^6 vs one streaming
read of src and dst; rotor ops on B = 10^6 vs scipy Rotation. Medians of repeated calls,
one thread unless stated; compare ratios from one run only (the machine is shared).
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from gavision import Rotor, _native


def timeit(fn, repeat=7, min_time=0.05):
    fn()
    n = 1
    while True:
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        dt = time.perf_counter() - t0
        if dt >= min_time or n >= 1 << 16:
            break
        n *= 4
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        times.append((time.perf_counter() - t0) / n)
    return statistics.median(times)


def us(t):
    return f"{t * 1e6:10.2f} us"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args()
    rep = 3 if args.quick else 7
    mod = _native.get()
    print("native build:", _native.build_info())
    rng = np.random.default_rng(0)
    rot = Rotor.from_rotvec([0.3, -0.2, 1.0])
    try:
        import pycolmap
    except ImportError:
        pycolmap = None

    print("\n## rigid single problem (us)")
    print(f"{'N':>8} {'native':>13} {'pycolmap':>13} {'ratio':>8}")
    for n in (10, 100, 1000):
        a = rng.normal(size=(n, 3))
        b = rot.apply(a) + [1, 2, 3] + 0.01 * rng.normal(size=(n, 3))
        tn = timeit(lambda: mod.rigid_fit1(a, b, None, 1), rep)
        tp = timeit(lambda: pycolmap.estimate_rigid3d(a, b), rep) if pycolmap else float("nan")
        print(f"{n:>8} {us(tn)} {us(tp)} {tp / tn:8.2f}x")

    print("\n## public estimate_rigid / estimate_rotation, one problem (us)")
    from gavision import estimate_rigid, estimate_rotation

    print(f"{'N':>8} {'rigid':>13} {'native call':>13} {'outside':>8} {'rotation':>13} {'pycolmap':>13}"
          f" {'rigid/pycolmap':>15}")
    for n in (10, 100, 1000):
        a = rng.normal(size=(n, 3))
        b = rot.apply(a) + [1, 2, 3] + 0.01 * rng.normal(size=(n, 3))
        tr = timeit(lambda: estimate_rigid(a, b), rep)
        tk = timeit(lambda: mod.rigid_estimate1(a, b, None, 1, np.empty(10)), rep)
        to = timeit(lambda: estimate_rotation(a, b), rep)
        tp = timeit(lambda: pycolmap.estimate_rigid3d(a, b), rep) if pycolmap else float("nan")
        print(f"{n:>8} {us(tr)} {us(tk)} {max(0.0, 1 - tk / tr):7.0%} {us(to)} {us(tp)} {tr / tp:14.2f}x")

    print("\n## public estimate_rigid batches (ms)")
    try:
        import roma
        import torch

        torch.set_num_threads(1)
    except ImportError:
        roma = None
    for B, n in ((1000, 100), (10_000, 10)):
        a = rng.normal(size=(B, n, 3))
        b = np.einsum("ij,bnj->bni", rot.as_matrix(), a) + 0.01 * rng.normal(size=(B, n, 3))
        t1 = timeit(lambda: estimate_rigid(a, b), rep, 0.0)
        row = f"{B}x{n}: estimate_rigid {t1 * 1e3:8.3f} ms"
        if pycolmap:
            tl = timeit(lambda: [pycolmap.estimate_rigid3d(a[i], b[i]) for i in range(B)], 3, 0.0)
            row += f"; pycolmap loop {tl * 1e3:8.2f} ms ({tl / t1:5.1f}x)"
        if roma:
            ta, tb = torch.from_numpy(a), torch.from_numpy(b)
            tr = timeit(lambda: roma.rigid_points_registration(ta, tb), 3, 0.0)
            row += f"; roma batched {tr * 1e3:8.2f} ms ({tr / t1:5.1f}x)"
        print(row)

    print("\n## public estimate_rigid N = 10^6 (ms)")
    n = 1_000_000
    a = rng.normal(size=(n, 3)) + 5
    b = rot.apply(a) + 0.01 * rng.normal(size=(n, 3))
    tn = timeit(lambda: estimate_rigid(a, b), 5, 0.0)
    tread = timeit(lambda: (a.sum(), b.sum()), 5, 0.0)
    print(f"estimate_rigid {tn * 1e3:.3f} ms; one streaming read of src and dst (numpy sum) "
          f"{tread * 1e3:.3f} ms; ratio {tn / tread:.2f}")

    print("\n## RANSAC rigid, N = 1000, threshold 0.05 (ms; native = whole loop in C++)")
    from gavision.robust import RansacOptions

    o = RansacOptions(threshold=0.05)
    for outl in (0.0, 0.3, 0.6, 0.9):
        a = rng.normal(size=(1, 1000, 3))
        b = rot.apply(a) + 0.01 * rng.normal(size=(1, 1000, 3))
        k = int(outl * 1000)
        b[:, :k] = 3.0 * rng.normal(size=(1, k, 3))
        args = (a, b, None, 1, o.threshold, o.confidence, o.min_iterations, o.max_iterations, o.seed,
                True, True, 10, -1, o.significance, o.hypotheses_per_round, o.max_round_elements)
        tn = timeit(lambda: mod.rigid_ransac(*args), 3, 0.0)
        res = mod.rigid_ransac(*args)
        row = f"outliers {outl:.0%}: native {tn * 1e3:8.2f} ms ({int(res[8][0])} hypotheses, {int(res[7][0])} inliers)"
        if pycolmap:
            po = pycolmap.RANSACOptions()
            po.max_error = 0.05
            tp = timeit(lambda: pycolmap.estimate_rigid3d_robust(a[0], b[0], po), 3, 0.0)
            row += f"; pycolmap {tp * 1e3:8.2f} ms ({tp / tn:5.1f}x)"
        print(row)

    print("\n## public Rotor methods vs scipy Rotation: B = 10^6 (ms) and one rotor (us)")
    from scipy.spatial.transform import Rotation

    from gavision.interpolate import slerp

    for B in (1_000_000, 1):
        R = Rotor.random(B, rng=1) if B > 1 else Rotor.random(rng=1)
        R2 = Rotor.random(B, rng=2) if B > 1 else Rotor.random(rng=2)
        q, q2 = R.as_quat(), R2.as_quat()
        S, S2 = Rotation.from_quat(q), Rotation.from_quat(q2)
        v = rng.normal(size=(B, 3) if B > 1 else 3)
        m, rv, eul = R.as_matrix(), R.as_rotvec(), R.as_euler("xyz")
        tt = rng.uniform(size=B) if B > 1 else 0.3
        ts = tt[:, None] if B > 1 else tt
        cases = [
            ("apply", lambda: R.apply(v), lambda: S.apply(v)),
            ("compose", lambda: R * R2, lambda: S * S2),
            ("inv", lambda: R.inv(), lambda: S.inv()),
            ("as_quat", lambda: R.as_quat(), lambda: S.as_quat()),
            ("from_quat", lambda: Rotor.from_quat(q), lambda: Rotation.from_quat(q)),
            ("as_matrix", lambda: R.as_matrix(), lambda: S.as_matrix()),
            ("from_matrix", lambda: Rotor.from_matrix(m), lambda: Rotation.from_matrix(m)),
            ("as_rotvec", lambda: R.as_rotvec(), lambda: S.as_rotvec()),
            ("from_rotvec", lambda: Rotor.from_rotvec(rv), lambda: Rotation.from_rotvec(rv)),
            ("as_euler", lambda: R.as_euler("xyz"), lambda: S.as_euler("xyz")),
            ("from_euler", lambda: Rotor.from_euler("xyz", eul), lambda: Rotation.from_euler("xyz", eul)),
            ("magnitude", lambda: R.magnitude(), lambda: S.magnitude()),
            # scipy has no element-wise two-rotor slerp; R0 (R0^-1 R1)^t is its equivalent
            ("slerp", lambda: slerp(R, R2, tt), lambda: S * Rotation.from_rotvec((S.inv() * S2).as_rotvec() * ts)),
        ]
        unit, k = ("ms", 1e3) if B > 1 else ("us", 1e6)
        print(f"B = {B}: {'op':>12} {'gavision':>10} {'scipy':>10} ({unit}) {'speed-up':>9}")
        for name, fn, ref in cases:
            big = B > 1
            tn = timeit(fn, 3, 0.0) if big else timeit(fn, rep)
            tsc = timeit(ref, 3, 0.0) if big else timeit(ref, rep)
            print(f"{'':>8} {name:>12} {tn * k:10.2f} {tsc * k:10.2f}      {tsc / tn:8.2f}x")


if __name__ == "__main__":
    main()
