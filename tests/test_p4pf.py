"""The minimal unknown-focal solver P4Pf (gavision.solvers.p4pf and its C++ twin p4pf.h):
exact on noise-free data, against PoseLib's p4pf, on the hard regimes (near-planar, wide
and narrow field of view), native against reference, and the three-quadrics elimination
against systems with known roots."""

from __future__ import annotations

import zlib

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from gavision import _native
from gavision.kernels.rotvec import rotvec_to_matrix
from gavision.solvers.p4pf import MAX_SOLUTIONS, p4pf, p4pf_best, three_quadrics

nat = _native.get()
has_native = nat is not None and hasattr(nat, "p4pf_solve")


def _problems(rng, B, f=800.0, thick=1.0, depth=5.0):
    """B problems: cam_from_world (R, t), four world points, their centred pixels."""
    R = rotvec_to_matrix(rng.normal(0, 1.5, (B, 3)))
    t = rng.normal(size=(B, 3))
    Xc = rng.uniform(-1, 1, (B, 4, 3))
    Xc[..., 2] *= thick
    Xc[..., 2] += depth
    Xw = np.einsum("bji,bnj->bni", R, Xc - t[:, None])  # X = R^T (Xc - t)
    x = f * Xc[..., :2] / Xc[..., 2:]
    return x, Xw, R, t


def _err(R, t, f, R0, t0, f0):
    """Largest of the relative focal, rotation-entry and relative translation errors."""
    ef = np.abs(f - f0) / f0
    eR = np.abs(R - R0).max((-1, -2))
    et = np.abs(t - t0).max(-1) / np.linalg.norm(t0, axis=-1)
    return np.maximum(np.maximum(ef, eR), et)


REGIMES = {
    # name: (generator kwargs, fraction exact to 1e-10, fraction within 1e-6)
    # (over 8 seeds of 600 problems the fraction within 1e-6 was at least 0.998 generic, 1.0
    # wide FOV, 0.99 narrow FOV, 0.975 near planar: a bound of 0.999 failed on one seed in 8)
    "generic": (dict(), 0.99, 0.995),
    "wide_fov": (dict(f=150.0, depth=1.5), 0.99, 0.995),
    "narrow_fov": (dict(f=8000.0, depth=60.0), 0.4, 0.98),
    "near_planar": (dict(thick=0.05), 0.8, 0.95),
}


@pytest.mark.parametrize("regime", list(REGIMES))
def test_best_candidate_exact_on_noise_free_data(regime):
    kw, frac10, frac6 = REGIMES[regime]
    rng = np.random.default_rng(zlib.crc32(regime.encode()))  # str hash() is salted per process
    f0 = kw.get("f", 800.0)
    x, X, R0, t0 = _problems(rng, 600, **kw)
    R, t, f, ok = p4pf_best(x, X)
    e = np.where(ok, _err(R, t, f, R0, t0, f0), np.inf)
    assert np.mean(e < 1e-10) >= frac10, np.quantile(e, [0.5, 0.9])
    assert np.mean(e < 1e-6) >= frac6, np.quantile(e, [0.5, 0.99])
    # the rotation is orthonormal with det +1 for every valid candidate
    Ra, ta, fa, asp, oka = p4pf(x, X)
    G = np.einsum("...ij,...kj->...ik", Ra, Ra)
    e = np.abs(G - np.eye(3)).max((-1, -2))[oka]
    assert e.max() < 1e-5 and np.median(e) < 1e-12
    assert np.all(np.linalg.det(Ra[oka]) > 0)


def test_solution_set_matches_poselib():
    poselib = pytest.importorskip("poselib")
    rng = np.random.default_rng(5)
    x, X, R0, t0 = _problems(rng, 200)
    R, t, f, asp, ok = p4pf(x, X)
    found = total = 0
    best_agree = 0
    for b in range(len(x)):
        poses, focals = poselib.p4pf(x[b], X[b], False)
        for P, fp in zip(poses, focals):
            total += 1
            d = np.where(ok[b], np.abs(f[b] - fp) / fp + np.abs(R[b] - P.R).max((-1, -2)), np.inf)
            found += d.min() < 1e-6
        poses, focals = poselib.p4pf(x[b], X[b], True)
        if focals:
            Rb, tb, fb, okb = p4pf_best(x[b], X[b])
            best_agree += bool(okb) and abs(float(fb) - focals[0]) < 1e-6 * focals[0]
    assert total > 200 * 2
    assert found >= 0.99 * total
    assert best_agree >= 0.99 * 200


def test_planar_sample_is_reported_not_nan():
    rng = np.random.default_rng(9)
    x, X, _, _ = _problems(rng, 20, thick=0.0)
    R, t, f, asp, ok = p4pf(x, X)
    assert not np.any(ok)
    assert np.all(np.isfinite(R)) and np.all(np.isfinite(t)) and np.all(np.isfinite(f))
    Rb, tb, fb, okb = p4pf_best(x, X)
    assert not np.any(okb) and np.all(fb == 0) and np.all(np.isfinite(Rb))


def test_batch_shapes_and_torch_match_numpy():
    torch = pytest.importorskip("torch")
    rng = np.random.default_rng(3)
    x, X, R0, t0 = _problems(rng, 12)
    x, X = x.reshape(3, 4, 4, 2), X.reshape(3, 4, 4, 3)
    R, t, f, ok = p4pf_best(x, X)
    assert R.shape == (3, 4, 3, 3) and t.shape == (3, 4, 3) and f.shape == ok.shape == (3, 4)
    Rt, tt, ft, okt = p4pf_best(torch.as_tensor(x), torch.as_tensor(X))
    assert isinstance(Rt, torch.Tensor) and bool(torch.all(okt == torch.as_tensor(ok)))
    assert np.abs(Rt.numpy() - R).max() < 1e-9 and np.abs(ft.numpy() - f).max() < 1e-6


def _plane_product_system(rng):
    """Three quadrics, each the product of two planes: the eight triple intersections are
    the known solutions."""
    planes = rng.normal(size=(3, 2, 4))  # (a . v + d) per factor
    C = np.zeros((3, 10))
    idx = {(0, 0): 0, (0, 1): 1, (0, 2): 2, (1, 1): 3, (1, 2): 4, (2, 2): 5, (0, 3): 6, (1, 3): 7, (2, 3): 8,
           (3, 3): 9}
    for e in range(3):
        p, q = planes[e]
        for i in range(4):
            for j in range(4):
                C[e, idx[tuple(sorted((i, j)))]] += p[i] * q[j]
    sols = []
    for a in range(2):
        for b in range(2):
            for c in range(2):
                M = np.stack([planes[0, a], planes[1, b], planes[2, c]])
                sols.append(np.linalg.solve(M[:, :3], -M[:, 3]))
    return C, np.array(sols)


@given(st.integers(0, 2**31 - 1))
def test_three_quadrics_finds_every_known_root(seed):
    rng = np.random.default_rng(seed)
    C, truth = _plane_product_system(rng)
    s, ok = three_quadrics(C)
    assert int(ok.sum()) >= 7
    # well-separated known roots are all found
    sep = np.min(np.linalg.norm(truth[:, None] - truth[None], axis=-1) + np.eye(8) * 1e9, 1)
    mags = np.linalg.norm(truth, axis=-1)
    for k in range(8):
        if sep[k] > 1e-2 * (1 + mags[k]) and mags[k] < 1e3:
            d = np.linalg.norm(np.where(ok[:, None], s - truth[k], np.inf), axis=-1).min()
            assert d < 1e-6 * (1 + mags[k]), (k, d)


@pytest.mark.skipif(not has_native, reason="native module without p4pf_solve")
@pytest.mark.parametrize("regime", list(REGIMES))
def test_native_matches_reference(regime):
    kw = REGIMES[regime][0]
    rng = np.random.default_rng(40 + len(regime))
    f0 = kw.get("f", 800.0)
    x, X, R0, t0 = _problems(rng, 400, **kw)
    Rn, tn, fn, an, okn = nat.p4pf_solve(np.ascontiguousarray(x), np.ascontiguousarray(X), False)
    Rr, tr, fr, ar, okr = p4pf(x, X)
    # every native candidate has a reference twin (rare near-double roots aside; near-planar
    # samples have clusters of spurious roots, where the two root finders differ more)
    need = 0.95 if regime == "near_planar" else 0.99
    matched = total = 0
    for b in range(len(x)):
        for s in np.nonzero(okn[b])[0]:
            total += 1
            d = np.abs(fr[b] - fn[b, s]) / fn[b, s] + np.abs(Rr[b] - Rn[b, s]).max((-1, -2))
            matched += np.where(okr[b], d, np.inf).min() < 1e-6
    assert matched >= need * total
    # the best candidates agree, and the native one is exact as often as the reference
    Rb, tb, fb, ab, okb = nat.p4pf_solve(np.ascontiguousarray(x), np.ascontiguousarray(X), True)
    Rr1, tr1, fr1, okr1 = p4pf_best(x, X)
    both = okb[:, 0] & okr1
    assert both.mean() >= 0.97
    d = np.abs(fb[both, 0] - fr1[both]) / fr1[both]
    assert np.mean(d < 1e-8) >= 0.97
    en = np.where(okb[:, 0], _err(Rb[:, 0], tb[:, 0], fb[:, 0], R0, t0, f0), np.inf)
    er = np.where(okr1, _err(Rr1, tr1, fr1, R0, t0, f0), np.inf)
    assert np.mean(en < 1e-6) >= np.mean(er < 1e-6) - 0.02
    assert fb.shape == (len(x), 1) and Rn.shape == (len(x), MAX_SOLUTIONS, 3, 3)


@pytest.mark.skipif(not has_native, reason="native module without p4pf_solve")
def test_native_planar_and_bad_shapes():
    rng = np.random.default_rng(2)
    x, X, _, _ = _problems(rng, 5, thick=0.0)
    R, t, f, a, ok = nat.p4pf_solve(np.ascontiguousarray(x), np.ascontiguousarray(X), False)
    assert not ok.any() and np.all(np.isfinite(R)) and np.all(f == 0)
    with pytest.raises(ValueError, match="points3d"):
        nat.p4pf_solve(np.ascontiguousarray(x), np.ascontiguousarray(X[:, :3]), True)


# ------------------------------------------------------------------------------ estimator
def _scene(rng, n, f, depth, thick=1.0, outliers=0.0):
    R = rotvec_to_matrix(rng.normal(0, 0.5, 3))
    t = rng.normal(0, 1.0, 3)
    Xc = rng.uniform(-1, 1, (n, 3)) * [1, 1, thick] + [0, 0, depth]
    X = (Xc - t) @ R  # world points whose camera coordinates are the cube in front
    xc = X @ R.T + t
    u = f * xc[:, :2] / xc[:, 2:] + [320, 240]
    k = int(round(outliers * n))
    u[:k] = rng.uniform([0, 0], [640, 480], (k, 2))
    return u, X, R, t


@pytest.mark.parametrize("native", [True, False])
@pytest.mark.parametrize("case", [(900.0, 4.0), (150.0, 1.5), (8000.0, 60.0)], ids=["normal", "wide", "narrow"])
def test_estimator_exact_to_1e10_on_noise_free_data(native, case):
    import gavision as gv
    from gavision.kernels.dispatch import set_native_enabled
    if native and not has_native:
        pytest.skip("no native module")
    f0, depth = case
    rng = np.random.default_rng(int(f0))
    u, X, R, t = _scene(rng, 60, f0, depth, outliers=0.3)
    set_native_enabled(native)
    try:
        est = gv.estimate_absolute_pose_focal(u, X, [320, 240], ransac=gv.RansacOptions(threshold=2.0, seed=1))
    finally:
        set_native_enabled(True)
    assert bool(est.success) and int(est.num_inliers) == 42
    assert abs(float(est.focal) - f0) <= 1e-10 * f0
    assert np.abs(np.asarray(est.rotor.as_matrix()) - R).max() <= 1e-10
    assert np.abs(np.asarray(est.translation) - t).max() <= 1e-10 * np.linalg.norm(t)


def test_pixel_at_principal_point_is_an_invalid_sample():
    # this formulation needs one equation on p3 per point; a pixel at (0, 0) gives none
    X = np.array([[0.0, 0.0, 5.0], [1, 0, 6], [0, 1, 4], [1, 1, 7]])
    x = 800.0 * X[:, :2] / X[:, 2:]
    R, t, f, ok = p4pf_best(x, X)
    assert not bool(ok) and float(f) == 0.0 and np.all(np.isfinite(R))
    if has_native:
        Rn, tn, fn, an, okn = nat.p4pf_solve(x[None], X[None], True)
        assert not okn.any() and np.all(np.isfinite(Rn))


@given(st.integers(0, 2**31 - 1), st.floats(1.5, 4.3), st.sampled_from(["random", "identity", "half_turn"]))
def test_best_candidate_recovers_pose_over_focals_and_rotations(seed, log_f, rot):
    rng = np.random.default_rng(seed)
    f0 = 10.0**log_f  # 30 px .. 20000 px
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    angle = {"random": rng.uniform(0, np.pi), "identity": 0.0, "half_turn": np.pi}[rot]
    R0 = rotvec_to_matrix(angle * axis)
    t0 = rng.normal(size=3)
    depth = max(2.0, 1e-3 * f0)  # keep the image about 800 px wide: narrow FOV for large f
    Xc = rng.uniform(-1, 1, (4, 3)) + [0, 0, depth]
    X = (Xc - t0) @ R0
    x = f0 * Xc[:, :2] / Xc[:, 2:]
    R, t, f, ok = p4pf_best(x, X)
    assert bool(ok)
    assert abs(float(f) - f0) <= 1e-6 * f0
    assert np.abs(R - R0).max() <= 1e-6 and np.abs(t - t0).max() <= 1e-6 * (1 + np.linalg.norm(t0))
