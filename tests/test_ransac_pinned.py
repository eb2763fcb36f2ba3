"""RANSAC outputs pinned bit for bit (recorded on main at 8cfc813 before the robust/ split).

The sampler is counter-based and the round loop deterministic, so the same seed must give the
same inlier masks, rotors, translations and iteration counts after any restructuring. A digest
change here means the refactor changed numbers: find out why before re-recording.
"""

from __future__ import annotations

import hashlib

import numpy as np

import gavision as gv
from gavision.robust import RansacOptions

PINNED = {
 "rigid": "0b17628d394f12e7d06298575c4f8e48",
 "sim": "434392cbcdb77345eac51df36acb1436",
 "rigid_prosac": "a973d13210ab52cc1628ed0f71a0fa73",
 "rigid_nolo": "0b17628d394f12e7d06298575c4f8e48",
 "rigid_batch": "b3954442f45cbfe08d7b3bcce7bf8e65",
 "rot": "cc73d2e0fd6d4ddac72d91cd4bc8f7cc",
 "pose": "f4df0b656c2f9742c291db721e23cf24",
 "pose_norefine": "ca710dd94971055a784f5ae5b9e6ee54"
}


def digest(*arrs):
    h = hashlib.sha256()
    for a in arrs:
        a = np.ascontiguousarray(np.asarray(a))
        h.update(str(a.dtype).encode()); h.update(str(a.shape).encode()); h.update(a.tobytes())
    return h.hexdigest()[:32]

def data3d(seed, n, ratio, batch=()):
    rng = np.random.default_rng(seed)
    src = rng.normal(size=batch + (n, 3)) * 2
    q = rng.normal(size=batch + (4,)); q /= np.linalg.norm(q, axis=-1, keepdims=True)
    R = gv.Rotor(q)
    t = rng.normal(size=batch + (3,))
    dst = R.apply(src) if not batch else gv.Rotor(q[..., None, :]).apply(src)
    dst = dst + t[..., None, :] + 0.01 * rng.normal(size=dst.shape)
    m = rng.random(batch + (n,)) < ratio
    dst = np.where(m[..., None], rng.normal(size=dst.shape) * 5, dst)
    return src, dst, rng.random(batch + (n,))

def run():
    res = {}
    src, dst, qual = data3d(1, 200, 0.5)
    e = gv.estimate_rigid(src, dst, ransac=RansacOptions(threshold=0.05, seed=3))
    res["rigid"] = digest(e.inliers, e.rotor.components, e.translation, e.num_iterations)
    e = gv.estimate_rigid(src, dst, scale=True, ransac=RansacOptions(threshold=0.05, seed=4))
    res["sim"] = digest(e.inliers, e.rotor.components, e.translation, e.scale)
    from gavision.robust.estimators import robust_estimate_rigid, robust_estimate_rotation
    e = robust_estimate_rigid(src, dst, None, False, RansacOptions(threshold=0.05, seed=5, sampler="prosac"), quality=qual)
    res["rigid_prosac"] = digest(e.inliers, e.rotor.components, e.translation)
    e = gv.estimate_rigid(src, dst, ransac=RansacOptions(threshold=0.05, seed=6, local_optimization=False, score="ransac"))
    res["rigid_nolo"] = digest(e.inliers, e.rotor.components, e.translation, e.num_iterations)
    s2, d2, _ = data3d(2, 60, 0.4, (3,))
    e = gv.estimate_rigid(s2, d2, ransac=RansacOptions(threshold=0.05, seed=8))
    res["rigid_batch"] = digest(e.inliers, e.rotor.components, e.translation, e.status)
    rng = np.random.default_rng(3)
    a = rng.normal(size=(150, 3)); q = rng.normal(size=4); q /= np.linalg.norm(q)
    b = gv.Rotor(q).apply(a) + 0.01 * rng.normal(size=a.shape)
    b[:50] = rng.normal(size=(50, 3))
    e = gv.estimate_rotation(a, b, ransac=RansacOptions(threshold=0.05, seed=9))
    res["rot"] = digest(e.inliers, e.rotor.components, e.num_iterations)
    # pose
    rng = np.random.default_rng(4)
    X = rng.uniform(-1, 1, size=(200, 3)) + np.array([0, 0, 5.0])
    q = rng.normal(size=4); q /= np.linalg.norm(q); q[0] = abs(q[0]) + 3; q /= np.linalg.norm(q)
    Rt = gv.Rotor(q); t = np.array([0.1, -0.2, 0.3])
    Kmat = np.array([[500., 0, 320], [0, 500, 240], [0, 0, 1]])
    xc = Rt.apply(X - np.array([0, 0, 5.0])) + np.array([0, 0, 5.0]) + t
    u = (xc[:, :2] / xc[:, 2:]) * 500 + np.array([320, 240]) + 0.5 * rng.normal(size=(200, 2))
    u[:80] = rng.uniform(0, 640, size=(80, 2))
    e = gv.estimate_absolute_pose(u, X, Kmat, ransac=RansacOptions(threshold=4.0, seed=11))
    res["pose"] = digest(e.inliers, e.rotor.components, e.translation, e.num_iterations)
    e = gv.estimate_absolute_pose(u, X, Kmat, ransac=RansacOptions(threshold=4.0, seed=12), refine=False)
    res["pose_norefine"] = digest(e.inliers, e.rotor.components, e.translation)
    return res



def test_ransac_outputs_bit_identical_to_recorded():
    got = run()
    assert got == PINNED


def test_pinned_problems_are_solved():
    # the pins must describe successful estimates, not a failure mode
    src, dst, _ = data3d(1, 200, 0.5)
    e = gv.estimate_rigid(src, dst, ransac=RansacOptions(threshold=0.05, seed=3))
    assert bool(e.success) and 80 < int(e.num_inliers) < 120
