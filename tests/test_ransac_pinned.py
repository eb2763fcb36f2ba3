"""RANSAC outputs pinned (recorded on the reference path; the native path must give the same).

The sampler is counter-based and the round loop deterministic, so the same seed must give the
same inlier masks, iteration counts and statuses after any restructuring: those integer
outputs are pinned exactly. The models (rotor, translation, scale) are least-squares refits
on those inlier sets, whose last bits depend on the BLAS kernel, SIMD width and FMA
contraction of the machine (OpenBLAS picks a kernel per CPU family), so they are pinned to
``FLOAT_ATOL``: far above rounding (1e-15 here), far below any change of inlier set or model.
A failure here means a refactor changed the numbers: find out why before re-recording with
``PYTHONPATH=$PWD python tests/test_ransac_pinned.py`` (prints ``PINNED``).
"""

from __future__ import annotations

import numpy as np
import pytest

import gavision as gv
from gavision.robust import RansacOptions

# models agree with the recording to rounding on every CPU / BLAS; 1e-9 leaves 6 orders of
# margin and still catches any change of the fitted inlier set (a changed model moves ~1e-3)
FLOAT_ATOL = 1e-9

# recorded on the reference path (AMD EPYC, OpenBLAS from the numpy 2.4 wheel)
PINNED = {'rigid': {'inliers': 'bfe8bd8a400183f8db01fc1c28f63ea70239c504d9ac5d2b34',
           'num_iterations': 249,
           'status': 0,
           'rotor': [0.3828508104411969,
                     -0.31654480341836594,
                     -0.8504163192337767,
                     -0.17325336462597746],
           'translation': [0.31009764630768405, 1.8594097434599408, -0.0221841890486503]},
 'sim': {'inliers': 'bfe8bd8a400183f8db01fc1c28f63ea70239c504d9ac5d2b34',
         'num_iterations': 249,
         'status': 0,
         'rotor': [0.3828508104411969,
                   -0.31654480341836594,
                   -0.8504163192337767,
                   -0.17325336462597746],
         'translation': [0.31012350470641237, 1.8593545006402943, -0.022262363033363625],
         'scale': 1.0004172432987286},
 'rigid_prosac': {'inliers': 'bfe8bd8a400183f8db01fc1c28f63ea70239c504d9ac5d2b34',
                  'num_iterations': 249,
                  'status': 0,
                  'rotor': [0.3828508104411969,
                            -0.31654480341836594,
                            -0.8504163192337767,
                            -0.17325336462597746],
                  'translation': [0.31009764630768405, 1.8594097434599408, -0.0221841890486503]},
 'rigid_nolo': {'inliers': 'bfe8bd8a400183f8db01fc1c28f63ea70239c504d9ac5d2b34',
                'num_iterations': 249,
                'status': 0,
                'rotor': [0.3828508104411969,
                          -0.31654480341836594,
                          -0.8504163192337767,
                          -0.17325336462597746],
                'translation': [0.31009764630768405, 1.8594097434599408, -0.0221841890486503]},
 'rigid_batch': {'inliers': '777bb257a6ffff846eb8bd4f2a582e6e9c671e75bf9cb0',
                 'num_iterations': [100, 197, 108],
                 'status': [0, 0, 0],
                 'rotor': [[0.7686479375215708,
                            -0.16381644332561174,
                            -0.6173205698304315,
                            0.03549415591635112],
                           [0.35546197224480963,
                            0.24657398375786044,
                            0.90081228974998,
                            -0.037219288776214304],
                           [0.8484131409088398,
                            0.4594487616060069,
                            0.043712065424639734,
                            -0.2592127179137165]],
                 'translation': [[1.8906553345979693, 0.20586617746371055, -1.4168082084162903],
                                 [0.1338144250329188, -0.5937191927369004, 0.40072190701827737],
                                 [-0.685729499787978, -0.7084415851367147, -0.5108367220297478]]},
 'rot': {'inliers': '0000000000003ffffffffffffffffffffffffc',
         'num_iterations': 100,
         'status': 0,
         'rotor': [0.02186655428963972,
                   -0.7758505664499049,
                   0.5266607877833526,
                   0.3467076101764685]},
 'pose': {'inliers': '00000000000000000000ffffffffffffffffffffffffffffff',
          'num_iterations': 115,
          'status': 0,
          'rotor': [0.9658778891813817,
                    0.18428489722867164,
                    -0.1462860431723319,
                    -0.10825605487417049],
          'translation': [-1.114116134198786, -2.138145904984444, 0.8527995948701896]},
 'pose_norefine': {'inliers': '00000000000000000000ffffffffffffffffffffffffffffff',
                   'num_iterations': 115,
                   'status': 0,
                   'rotor': [0.9658586897910346,
                             0.18433249110568475,
                             -0.14633675386682599,
                             -0.10827778417403322],
                   'translation': [-1.1144154209483188, -2.1386089009153633, 0.8529793625174433]}}


def mask_hex(mask) -> str:
    """A boolean inlier mask, exactly, as hex (np.packbits of the flattened mask)."""
    m = np.asarray(mask, dtype=bool).ravel()
    return np.packbits(m).tobytes().hex()


def fields(e, *ints, **floats):
    """Integer outputs exactly (masks as hex), floats as lists."""
    out = {}
    for n in ints:
        v = np.asarray(getattr(e, n))
        out[n] = mask_hex(v) if v.dtype == bool else np.asarray(v, dtype=np.int64).tolist()
    for n, v in floats.items():
        out[n] = np.asarray(v, dtype=np.float64).tolist()
    return out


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
    res["rigid"] = fields(e, "inliers", "num_iterations", "status", rotor=e.rotor.components, translation=e.translation)
    e = gv.estimate_rigid(src, dst, scale=True, ransac=RansacOptions(threshold=0.05, seed=4))
    res["sim"] = fields(e, "inliers", "num_iterations", "status", rotor=e.rotor.components, translation=e.translation, scale=e.scale)
    from gavision.robust.estimators import robust_estimate_rigid, robust_estimate_rotation
    e = robust_estimate_rigid(src, dst, None, False, RansacOptions(threshold=0.05, seed=5, sampler="prosac"), quality=qual)
    res["rigid_prosac"] = fields(e, "inliers", "num_iterations", "status", rotor=e.rotor.components, translation=e.translation)
    e = gv.estimate_rigid(src, dst, ransac=RansacOptions(threshold=0.05, seed=6, local_optimization=False, score="ransac"))
    res["rigid_nolo"] = fields(e, "inliers", "num_iterations", "status", rotor=e.rotor.components, translation=e.translation)
    s2, d2, _ = data3d(2, 60, 0.4, (3,))
    e = gv.estimate_rigid(s2, d2, ransac=RansacOptions(threshold=0.05, seed=8))
    res["rigid_batch"] = fields(e, "inliers", "num_iterations", "status", rotor=e.rotor.components, translation=e.translation)
    rng = np.random.default_rng(3)
    a = rng.normal(size=(150, 3)); q = rng.normal(size=4); q /= np.linalg.norm(q)
    b = gv.Rotor(q).apply(a) + 0.01 * rng.normal(size=a.shape)
    b[:50] = rng.normal(size=(50, 3))
    e = gv.estimate_rotation(a, b, ransac=RansacOptions(threshold=0.05, seed=9))
    res["rot"] = fields(e, "inliers", "num_iterations", "status", rotor=e.rotor.components)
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
    res["pose"] = fields(e, "inliers", "num_iterations", "status", rotor=e.rotor.components, translation=e.translation)
    e = gv.estimate_absolute_pose(u, X, Kmat, ransac=RansacOptions(threshold=4.0, seed=12), refine=False)
    res["pose_norefine"] = fields(e, "inliers", "num_iterations", "status", rotor=e.rotor.components, translation=e.translation)
    return res



INT_FIELDS = ("inliers", "num_iterations", "status")


def _check(got: dict, pinned: dict) -> None:
    assert got.keys() == pinned.keys()
    for case, want in pinned.items():
        g = got[case]
        assert g.keys() == want.keys(), case
        for n in want:
            if n in INT_FIELDS:
                assert g[n] == want[n], f"{case}.{n}: integer output changed"
            else:
                np.testing.assert_allclose(np.asarray(g[n]), np.asarray(want[n]), rtol=0,
                                           atol=FLOAT_ATOL, err_msg=f"{case}.{n}")


@pytest.mark.parametrize("native", [False, True], ids=["reference", "native"])
def test_ransac_outputs_match_recorded(native):
    # recorded on the reference (array-API) path; the native RANSAC gives the same inlier
    # sets, iteration counts and statuses and the same models to rounding
    from gavision.kernels import dispatch

    saved = dispatch.native_enabled()
    dispatch.set_native_enabled(native)
    try:
        got = run()
    finally:
        dispatch.set_native_enabled(saved)
    _check(got, PINNED)


def test_pinned_problems_are_solved():
    # the pins must describe successful estimates, not a failure mode
    src, dst, _ = data3d(1, 200, 0.5)
    e = gv.estimate_rigid(src, dst, ransac=RansacOptions(threshold=0.05, seed=3))
    assert bool(e.success) and 80 < int(e.num_inliers) < 120
    for case, want in PINNED.items():
        assert all(s == int(gv.Status.OK) for s in np.ravel(want["status"])), case


def test_pin_check_can_fail():
    # the comparison is not vacuous: one flipped inlier or a model moved by 1e-6 fails it
    bad = {k: dict(v) for k, v in PINNED.items()}
    m = bytearray(bytes.fromhex(bad["rigid"]["inliers"]))
    m[0] ^= 1
    bad["rigid"]["inliers"] = m.hex()
    with pytest.raises(AssertionError):
        _check(bad, PINNED)
    bad = {k: dict(v) for k, v in PINNED.items()}
    bad["rot"]["rotor"] = (np.asarray(bad["rot"]["rotor"]) + 1e-6).tolist()
    with pytest.raises(AssertionError):
        _check(bad, PINNED)


if __name__ == "__main__":  # re-record (reference path)
    import pprint

    from gavision.kernels import dispatch

    dispatch.set_native_enabled(False)
    print("PINNED = ", end="")
    pprint.pprint(run(), width=100, sort_dicts=False)
