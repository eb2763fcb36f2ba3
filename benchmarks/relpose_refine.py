"""refine_relative_pose as one native call vs the previous layout and the LM kernel alone,
on the same problems, interleaved round by round (not a test; compare the ratios of one
run).

    python benchmarks/relpose_refine.py [--repeats R]

Rows, per call (best of R rounds; each round times every contender once per case): the
public ``refine_relative_pose`` (one native call, ``tv_relpose_refine``), the previous
layout (the same public call with its native dispatch off: numpy ``_normalised`` and the
numpy ``_lm_relpose``, the array-API reference; Camera.undistort stays native) and the LM
kernel alone (``tv_lm_relpose`` on pre-normalised points, no input pass). Cases: one
problem of N = 100 and N = 1000 pixels through K (0.5 px noise, init 1 deg / 3 % off), a
batch of 100 x 100; l2 loss, 100 iterations at most.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

import gavision as gv  # noqa: E402
from gavision import _native  # noqa: E402
from gavision import two_view as tvm  # noqa: E402
from test_two_view import K, make_pair  # noqa: E402
from scipy.spatial.transform import Rotation as Rot  # noqa: E402


def _case(P, N, seed):
    u1, u2, R, t, _ = make_pair(P, N, seed, noise=0.5)
    rng = np.random.default_rng(seed)
    R0 = Rot.from_rotvec(rng.normal(size=(P, 3)) * 0.01).as_matrix() @ R
    t0 = t + rng.normal(0, 0.03, t.shape)
    q0 = np.asarray(gv.Rotor.from_matrix(R0).components)
    if P == 1:
        return u1[0], u2[0], (q0[0], t0[0]), R0, t0
    return u1, u2, (q0, t0), R0, t0


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=7)
    a = ap.parse_args()
    nat = _native.get()
    cam = tvm._camera(K, "K")
    cases = {"N=100": _case(1, 100, 1), "N=1000": _case(1, 1000, 2), "100x100": _case(100, 100, 3)}

    def public(c):
        u1, u2, init, *_ = c
        return gv.refine_relative_pose(u1, u2, K, init)

    def previous(c):
        saved = tvm._native_path
        tvm._native_path = lambda *x: None  # the reference branch of the same public call
        try:
            return public(c)
        finally:
            tvm._native_path = saved

    pre = {}
    for k, (u1, u2, init, R0, t0) in cases.items():
        x1 = np.ascontiguousarray(tvm._normalised(u1.reshape(-1, *u1.shape[-2:]), cam, "p")[0])
        x2 = np.ascontiguousarray(tvm._normalised(u2.reshape(-1, *u2.shape[-2:]), cam, "p")[0])
        R0 = np.asarray(gv.Rotor(init[0]).as_matrix())  # the init the public call starts from
        pre[k] = (np.ascontiguousarray(R0.reshape(-1, 3, 3)), np.ascontiguousarray(t0.reshape(-1, 3)), x1, x2)

    def kernel(k):
        R0, t0, x1, x2 = pre[k]
        return nat.tv_lm_relpose(R0, t0 / np.linalg.norm(t0, axis=-1, keepdims=True), x1, x2, None, 0, 1.0 / 500.0, 100)

    rows = {"public (native)": lambda k: public(cases[k]), "previous (numpy LM)": lambda k: previous(cases[k]),
            "LM kernel alone": kernel}
    best = {(r, k): np.inf for r in rows for k in cases}
    for fn in rows.values():  # warm
        for k in cases:
            fn(k)
    for _ in range(a.repeats):
        for k in cases:
            for r, fn in rows.items():
                t = time.perf_counter()
                fn(k)
                best[r, k] = min(best[r, k], time.perf_counter() - t)
    print(f"{'row':24s}" + "".join(f"{k:>22s}" for k in cases))
    for r in rows:
        cells = "".join(f"{best[r, k] * 1e6:12.0f} us {best[r, k] / best['public (native)', k]:6.2f}x"
                        for k in cases)
        print(f"{r:24s}{cells}")
    print("(ratio: time / the public native call's time, same run)")


if __name__ == "__main__":
    main()
