"""Entry points of gavision.registration and gavision.metrics.

Oracles: an SVD Kabsch / Umeyama with the reflection fix written here (batched,
10^4 problems per configuration), scipy ``Rotation.align_vectors``, pycolmap
``estimate_rigid3d`` / ``estimate_sim3d``, OpenCV's Umeyama
(``estimateAffine3D(..., force_rotation=True)``), torch autograd gradcheck.
"""

from __future__ import annotations


import numpy as np
import pytest
from conftest import rotor_angle_between
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

import data_synth
from gavision import NonFiniteError, OptionError, ShapeError, Status
from gavision.kernels import rotor as K
from gavision.metrics import rotation_error, translation_error
from gavision.registration import (
    RigidEstimate,
    RotationEstimate,
    _closed_form,
    estimate_rigid,
    estimate_rotation,
    refine_rigid,
)

try:  # torch is an extra: torch tests skip one by one, the numpy ones still run
    import torch
except ImportError:
    torch = None
needs_torch = pytest.mark.skipif(torch is None, reason="torch not installed")

P = 10_000
CONFIGS = ["random", "coplanar", "near_pi", "exact_pi", "large_offset"]


def umeyama(a, b, w=None, scale=False):
    """Reference: weighted SVD Kabsch / Umeyama with the reflection fix (b ~ s R a + t)."""
    w = np.ones(a.shape[:-1]) if w is None else w
    wn = w / w.sum(-1, keepdims=True)
    ma = np.einsum("...n,...ni->...i", wn, a)
    mb = np.einsum("...n,...ni->...i", wn, b)
    ac, bc = a - ma[..., None, :], b - mb[..., None, :]
    h = np.einsum("...n,...ni,...nj->...ij", wn, ac, bc)
    u, s, vt = np.linalg.svd(h)
    v, ut = np.swapaxes(vt, -1, -2), np.swapaxes(u, -1, -2)
    d = np.ones(s.shape)
    d[..., -1] = np.sign(np.linalg.det(v @ ut))
    r = v @ (d[..., :, None] * ut)
    sc = (s * d).sum(-1) / np.einsum("...n,...ni,...ni->...", wn, ac, ac) if scale else np.ones(s.shape[:-1])
    t = mb - sc[..., None] * np.einsum("...ij,...j->...i", r, ma)
    return r, t, sc


def rotor_of(r):
    q = Rotation.from_matrix(r.reshape(-1, 3, 3)).as_quat(scalar_first=True)
    return K.rotor_from_quat_wxyz(q).reshape(r.shape[:-2] + (4,))


# ---------------------------------------------------------------------------
# oracles
# ---------------------------------------------------------------------------
@pytest.mark.parametrize("configuration", CONFIGS)
def test_rigid_matches_svd_kabsch(configuration):
    p = data_synth.make_3d3d(P, 10, noise=0.01, configuration=configuration, seed=1)
    w = np.random.default_rng(0).uniform(0.1, 2.0, (P, 10))
    est = estimate_rigid(p.src, p.dst, w)
    r, t, _ = umeyama(p.src, p.dst, w)
    assert est.success.all() and (est.status == Status.OK).all()
    assert rotor_angle_between(est.rotor.components, rotor_of(r)).max() < 1e-10
    scale_t = 1e6 if configuration == "large_offset" else 1.0
    np.testing.assert_allclose(est.translation, t, rtol=0, atol=1e-9 * scale_t)
    res = p.dst - est.apply(p.src)
    rmse = np.sqrt((w * (res**2).sum(-1)).sum(-1) / w.sum(-1))
    np.testing.assert_allclose(est.rmse, rmse, rtol=1e-9 * scale_t)
    assert est.conditioning.min() > 0.01
    assert est.num_inliers.tolist() == [10] * P and not est.num_iterations.any()


@pytest.mark.parametrize("configuration", CONFIGS)
def test_similarity_matches_umeyama(configuration):
    p = data_synth.make_3d3d(
        P, 10, noise=0.01, configuration=configuration, scale_range=(0.1, 10.0), seed=2
    )
    est = estimate_rigid(p.src, p.dst, scale=True)
    r, t, s = umeyama(p.src, p.dst, scale=True)
    assert est.success.all()
    assert rotor_angle_between(est.rotor.components, rotor_of(r)).max() < 1e-10
    np.testing.assert_allclose(est.scale, s, rtol=1e-11)
    scale_t = 1e7 if configuration == "large_offset" else 1.0
    np.testing.assert_allclose(est.translation, t, rtol=0, atol=1e-9 * scale_t)


@pytest.mark.parametrize("configuration", ["random", "near_pi", "exact_pi"])
def test_noise_free_recovery(configuration):
    p = data_synth.make_3d3d(P, 6, configuration=configuration, scale_range=(0.5, 2.0), seed=3)
    est = estimate_rigid(p.src, p.dst, scale=True)
    assert rotor_angle_between(est.rotor.components, p.rotor).max() < 1e-12
    np.testing.assert_allclose(est.scale, p.scale, rtol=1e-13)
    np.testing.assert_allclose(est.translation, p.translation, atol=1e-12)
    assert est.rmse.max() < 1e-13


def test_collinear_is_degenerate_not_fabricated():
    p = data_synth.make_3d3d(P, 10, configuration="collinear", seed=4)
    est = estimate_rigid(p.src, p.dst)
    assert not est.success.any() and (est.status == Status.DEGENERATE).all()
    assert np.isfinite(est.rotor.components).all() and np.isfinite(est.translation).all()
    assert est.conditioning.max() < 1e-7
    # the rotor returned still attains the minimum: a member of the optimal family
    assert est.rmse.max() < 1e-12
    rot = estimate_rotation(np.tile([[1.0, 2.0, 3.0]], (5, 1)), np.tile([[0.0, 0.0, 14**0.5]], (5, 1)))
    assert rot.status == Status.DEGENERATE and not rot.success
    assert rot.rmse < 1e-12


def test_rotation_matches_scipy_align_vectors():
    rng = np.random.default_rng(5)
    p = data_synth.make_3d3d(300, 8, noise=0.05, seed=5)
    w = rng.uniform(0.1, 1.0, (300, 8))
    est = estimate_rotation(p.src, p.dst, w)
    # scipy's align_vectors(a, b) maps b onto a: our dst ~ R src is align_vectors(dst, src)
    ref = np.stack(
        [Rotation.align_vectors(p.dst[i], p.src[i], weights=w[i])[0].as_quat(scalar_first=True) for i in range(300)]
    )
    assert rotor_angle_between(est.rotor.components, K.rotor_from_quat_wxyz(ref)).max() < 1e-10
    # rigid == align_vectors of the centred sets
    est = estimate_rigid(p.src, p.dst)
    sc, dc = p.src - p.src.mean(1, keepdims=True), p.dst - p.dst.mean(1, keepdims=True)
    ref = np.stack([Rotation.align_vectors(dc[i], sc[i])[0].as_quat(scalar_first=True) for i in range(300)])
    assert rotor_angle_between(est.rotor.components, K.rotor_from_quat_wxyz(ref)).max() < 1e-10


def test_matches_pycolmap():
    pycolmap = pytest.importorskip("pycolmap")
    p = data_synth.make_3d3d(300, 12, noise=0.02, scale_range=(0.5, 3.0), seed=6)
    rig = estimate_rigid(p.src, p.dst)
    sim = estimate_rigid(p.src, p.dst, scale=True)
    for i in range(300):
        r = pycolmap.estimate_rigid3d(p.src[i], p.dst[i])
        m = r.matrix()
        assert rotation_error(rig.rotor.components[i], rotor_of(m[:, :3])) < 1e-9
        np.testing.assert_allclose(rig.translation[i], m[:, 3], atol=1e-9)
        s = pycolmap.estimate_sim3d(p.src[i], p.dst[i])
        m = s.matrix()
        assert abs(sim.scale[i] - s.scale) < 1e-9 * s.scale
        assert rotation_error(sim.rotor.components[i], rotor_of(m[:, :3] / s.scale)) < 1e-9
        np.testing.assert_allclose(sim.translation[i], m[:, 3], atol=1e-9)


def test_matches_opencv_umeyama():
    cv2 = pytest.importorskip("cv2")
    if int(cv2.__version__.split(".")[0]) < 5:  # the oracle itself is off there
        pytest.skip("OpenCV 4's estimateAffine3D(force_rotation=True) misses the optimum "
                    "by ~0.02 rad on some of these problems (measured with 4.11)")
    p = data_synth.make_3d3d(300, 12, noise=0.02, scale_range=(0.5, 3.0), seed=7)
    sim = estimate_rigid(p.src, p.dst, scale=True)
    for i in range(300):
        rt, s = cv2.estimateAffine3D(
            np.ascontiguousarray(p.src[i]), np.ascontiguousarray(p.dst[i]), force_rotation=True
        )
        assert abs(sim.scale[i] - s) < 1e-9 * s
        assert rotation_error(sim.rotor.components[i], rotor_of(rt[:, :3] / s)) < 1e-9
        np.testing.assert_allclose(sim.translation[i], rt[:, 3], atol=1e-9)


# ---------------------------------------------------------------------------
# reciprocal method
# ---------------------------------------------------------------------------
@pytest.mark.parametrize("configuration", ["random", "near_pi", "exact_pi"])
def test_reciprocal_exact(backend, configuration):
    p = data_synth.make_3d3d(P, 3, configuration=configuration, seed=8)
    a = np.random.default_rng(1).normal(size=(P, 3, 3))
    b = K.rotor_apply(p.rotor[:, None], a)
    est = estimate_rotation(backend.asarray(a), backend.asarray(b), method="reciprocal")
    good = backend.to_numpy(est.conditioning) > 0.05
    assert good.mean() > 0.9
    err = rotor_angle_between(est.rotor.components, p.rotor)
    assert err[good].max() <= 1e-12
    assert backend.to_numpy(est.success)[good].all()


def test_reciprocal_flags_reflection_degenerate_and_needs_three():
    rng = np.random.default_rng(9)
    a = rng.normal(size=(100, 3, 3))
    est = estimate_rotation(a, -a, method="reciprocal")
    assert (est.status == Status.REFLECTION).all() and not est.success.any()
    assert np.isfinite(est.rotor.components).all()
    flat = a.copy()
    flat[:, 2] = flat[:, 0] - flat[:, 1]
    est = estimate_rotation(flat, flat, method="reciprocal")
    assert (est.status == Status.DEGENERATE).all()
    est = estimate_rotation(a, a, np.array([1.0, 0.0, 1.0]), method="reciprocal")
    assert (est.status == Status.INSUFFICIENT_WEIGHT).all()
    with pytest.raises(ShapeError, match="exactly 3"):
        estimate_rotation(rng.normal(size=(4, 3)), rng.normal(size=(4, 3)), method="reciprocal")


# ---------------------------------------------------------------------------
# robust refinement
# ---------------------------------------------------------------------------
def test_refine_recovers_inlier_optimum_under_30_percent_outliers(backend):
    p = data_synth.make_3d3d(500, 100, noise=0.01, outlier_ratio=0.3, seed=10)
    src, dst = backend.asarray(p.src), backend.asarray(p.dst)
    est = refine_rigid(src, dst, loss="cauchy", loss_scale=0.05)
    inl = estimate_rigid(p.src, p.dst, p.inlier_mask.astype(float))
    lsq = estimate_rigid(p.src, p.dst)
    e_ref = rotor_angle_between(est.rotor.components, inl.rotor.components)
    e_lsq = rotor_angle_between(lsq.rotor.components, inl.rotor.components)
    e_gt = rotor_angle_between(inl.rotor.components, p.rotor)  # the inlier optimum's own error
    assert np.median(e_lsq) > 0.05  # the outliers do corrupt plain least squares
    assert e_ref.max() < 2e-3 and np.median(e_ref) < 0.25 * np.median(e_gt)
    np.testing.assert_allclose(backend.to_numpy(est.translation), inl.translation, atol=3e-3)
    assert backend.to_numpy(est.success).all()
    iters = backend.to_numpy(est.num_iterations)
    assert iters.min() >= 2 and iters.max() <= 50 and len(set(iters.tolist())) > 1  # per problem
    assert (backend.to_numpy(est.inliers) == p.inlier_mask).mean() > 0.999
    w = backend.to_numpy(est.weights)
    # outliers drawn near the inlier surface may keep some weight
    assert np.quantile(w[~p.inlier_mask], 0.99) < 0.05 and w[p.inlier_mask].min() > 0.5


def test_refine_l2_is_the_closed_form_and_no_convergence_is_reported():
    p = data_synth.make_3d3d(200, 30, noise=0.01, outlier_ratio=0.3, seed=11)
    est = refine_rigid(p.src, p.dst, loss="l2")
    ref = estimate_rigid(p.src, p.dst)
    assert rotor_angle_between(est.rotor.components, ref.rotor.components).max() < 1e-12
    assert est.num_iterations.max() <= 2 and est.success.all()
    short = refine_rigid(p.src, p.dst, loss="cauchy", loss_scale=0.05, max_iterations=2)
    assert (short.status == Status.NO_CONVERGENCE).all() and not short.success.any()
    assert np.isfinite(short.rotor.components).all()
    # init is honoured: starting at the answer converges at once
    again = refine_rigid(p.src, p.dst, est, loss="l2")
    assert again.num_iterations.max() == 1
    with pytest.raises(TypeError, match="init"):
        refine_rigid(p.src, p.dst, init="nope")
    with pytest.raises(ShapeError, match="init"):
        refine_rigid(p.src[0], p.dst[0], init=est)
    with pytest.raises(OptionError, match="loss"):
        refine_rigid(p.src, p.dst, loss="tukey")
    with pytest.raises(OptionError, match="max_iterations"):
        refine_rigid(p.src, p.dst, max_iterations=0)
    with pytest.raises(OptionError, match="tolerance"):
        refine_rigid(p.src, p.dst, tolerance=-1.0)


# ---------------------------------------------------------------------------
# backends, batching, weights
# ---------------------------------------------------------------------------
def test_numpy_torch_parity(backend):
    p = data_synth.make_3d3d(2000, 9, noise=0.02, scale_range=(0.5, 2.0), seed=12)
    w = np.random.default_rng(2).uniform(0, 1, (2000, 9))
    ref = estimate_rigid(p.src, p.dst, w, scale=True)
    est = estimate_rigid(backend.asarray(p.src), backend.asarray(p.dst), backend.asarray(w), scale=True)
    assert type(est.rotor.components) is type(backend.asarray(p.src))
    assert rotor_angle_between(est.rotor.components, ref.rotor.components).max() < 1e-12
    for name in ("translation", "scale", "rmse", "conditioning"):
        np.testing.assert_allclose(backend.to_numpy(getattr(est, name)), getattr(ref, name), atol=1e-11)
    np.testing.assert_array_equal(backend.to_numpy(est.status), ref.status)


def _fit_with(src, dst, w, scale, solver):
    """estimate_rigid with the least-squares solver pinned ("qcp" or "eigh")."""
    fields, t, s = _closed_form(src, dst, w, 3, "estimate_rigid", scale, solver, True)
    return RigidEstimate(**fields, translation=t, scale=s)


@needs_torch
def test_torch_float32_within_1e6_rad():
    p = data_synth.make_3d3d(P, 20, noise=0.01, seed=13)
    a = torch.tensor(p.src, dtype=torch.float32)
    b = torch.tensor(p.dst, dtype=torch.float32)
    est = estimate_rigid(a, b)
    assert est.rotor.components.dtype == torch.float32 and est.translation.dtype == torch.float32
    ref = _fit_with(a.double(), b.double(), None, False, "eigh")
    assert rotor_angle_between(est.rotor.components, ref.rotor.components).max() < 1e-6
    assert bool(est.success.all())


@needs_torch
@pytest.mark.parametrize("solver", ["qcp", "eigh"])
def test_torch_gradcheck_float64(solver):
    rng = np.random.default_rng(14)
    p = data_synth.make_3d3d(3, 7, noise=0.05, scale_range=(0.5, 2.0), seed=14)
    src = torch.tensor(p.src, requires_grad=True)
    dst = torch.tensor(p.dst, requires_grad=True)
    w = torch.tensor(rng.uniform(0.5, 1.5, (3, 7)), requires_grad=True)

    def f(s, d, ww):
        e = _fit_with(s, d, ww, True, solver)
        return e.rotor.components, e.translation, e.scale, e.rmse

    assert torch.autograd.gradcheck(f, (src, dst, w), eps=1e-6, atol=1e-6)

    def g(s, d):
        fields, _, _ = _closed_form(s, d, None, 2, "estimate_rotation", False, solver, False)
        return fields["rotor"].components

    assert torch.autograd.gradcheck(g, (src, dst), eps=1e-6, atol=1e-6)
    out = f(src, dst, w)
    sum(x.sum() for x in out).backward()
    assert torch.isfinite(src.grad).all() and torch.isfinite(w.grad).all()


@settings(max_examples=25, deadline=None)
@given(
    shapes=st.lists(st.sampled_from([(), (1,), (3,), (2, 1), (1, 4), (2, 4)]), min_size=3, max_size=3),
    n=st.integers(3, 7),
    use_torch=st.booleans() if torch is not None else st.just(False),
)
def test_batch_shapes_broadcast(shapes, n, use_torch):
    sa, sb, sw = shapes
    try:
        batch = np.broadcast_shapes(sa, sb, sw)
    except ValueError:
        batch = None
    rng = np.random.default_rng(len(sa) + 10 * n)
    a = rng.normal(size=sa + (n, 3))
    b = rng.normal(size=sb + (n, 3))
    w = rng.uniform(0.1, 1.0, size=sw + (n,))
    conv = (lambda x: torch.tensor(x)) if use_torch else (lambda x: x)
    if batch is None:
        with pytest.raises(ShapeError, match="broadcast"):
            estimate_rigid(conv(a), conv(b), conv(w))
        return
    est = estimate_rigid(conv(a), conv(b), conv(w), scale=True)
    assert tuple(est.rotor.shape) == batch and tuple(est.translation.shape) == batch + (3,)
    for name in ("rmse", "success", "status", "conditioning", "scale", "num_inliers", "num_iterations"):
        assert tuple(getattr(est, name).shape) == batch, name
    assert tuple(est.weights.shape) == batch + (n,) and tuple(est.inliers.shape) == batch + (n,)
    # every problem equals its own unbatched solve
    ab = np.broadcast_to(a, batch + (n, 3))
    bb = np.broadcast_to(b, batch + (n, 3))
    wb = np.broadcast_to(w, batch + (n,))
    flat = estimate_rigid(ab.reshape(-1, n, 3), bb.reshape(-1, n, 3), wb.reshape(-1, n), scale=True)
    got = np.asarray(est.rotor.components).reshape(-1, 4)
    assert rotor_angle_between(got, flat.rotor.components).max() < 1e-10
    rot = estimate_rotation(conv(a), conv(b), conv(w))
    assert tuple(rot.rotor.shape) == batch


def test_zero_weight_padding_equals_unpadded(backend):
    p = data_synth.make_3d3d(1000, 8, noise=0.02, seed=15)
    rng = np.random.default_rng(3)
    junk_a = rng.normal(size=(1000, 5, 3)) * 100
    junk_b = rng.normal(size=(1000, 5, 3)) * 100
    a = np.concatenate([p.src, junk_a], 1)
    b = np.concatenate([p.dst, junk_b], 1)
    w = np.concatenate([np.ones((1000, 8)), np.zeros((1000, 5))], 1)
    for fn in (estimate_rigid, estimate_rotation):
        ref = fn(p.src, p.dst)
        est = fn(backend.asarray(a), backend.asarray(b), backend.asarray(w))
        assert rotor_angle_between(est.rotor.components, ref.rotor.components).max() < 1e-12
        np.testing.assert_allclose(backend.to_numpy(est.rmse), ref.rmse, rtol=1e-10)
        assert backend.to_numpy(est.num_inliers).tolist() == [8] * 1000
    # integer weights are repeated points
    w2 = rng.integers(1, 4, (1000, 8)).astype(float)
    rep = [np.repeat(p.src[i], w2[i].astype(int), 0) for i in range(50)]
    rep_b = [np.repeat(p.dst[i], w2[i].astype(int), 0) for i in range(50)]
    est = estimate_rigid(p.src, p.dst, w2)
    for i in range(50):
        one = estimate_rigid(rep[i], rep_b[i])
        assert rotor_angle_between(one.rotor.components, est.rotor.components[i]) < 1e-12


def test_insufficient_weight_and_all_zero_input():
    rng = np.random.default_rng(16)
    a = rng.normal(size=(4, 6, 3))
    w = np.zeros((4, 6))
    w[:, :2] = 1.0
    est = estimate_rigid(a, a, w)
    assert (est.status == Status.INSUFFICIENT_WEIGHT).all()
    assert np.isfinite(est.rotor.components).all() and np.isfinite(est.translation).all()
    est = estimate_rigid(np.zeros((5, 3)), np.zeros((5, 3)))
    assert est.status == Status.DEGENERATE
    np.testing.assert_array_equal(est.rotor.components, [1.0, 0.0, 0.0, 0.0])
    np.testing.assert_array_equal(est.translation, 0.0)
    est = estimate_rotation(a, a, np.zeros((4, 6)))
    assert (est.status == Status.INSUFFICIENT_WEIGHT).all() and np.isfinite(est.rmse).all()


# ---------------------------------------------------------------------------
# misuse -> typed errors naming the argument
# ---------------------------------------------------------------------------
def test_structural_errors():
    a = np.zeros((5, 3))
    with pytest.raises(ShapeError, match=r"src: expected shape \(\.\.\., N, 3\)"):
        estimate_rigid(np.zeros((5, 2)), a)
    with pytest.raises(ShapeError, match="dst"):
        estimate_rigid(a, np.zeros((4, 3)))
    with pytest.raises(ShapeError, match="weights"):
        estimate_rigid(a, a, np.ones(4))
    with pytest.raises(ShapeError, match="at least 3"):
        estimate_rigid(a[:2], a[:2])
    with pytest.raises(ShapeError, match="at least 2"):
        estimate_rotation(a[:1], a[:1])
    with pytest.raises(OptionError, match="method"):
        estimate_rotation(a, a, method="svd")
    with pytest.raises(OptionError, match="weights: expected non-negative"):
        estimate_rigid(a, a, -np.ones(5))
    bad = a.copy()
    bad[2, 1] = np.nan
    with pytest.raises(NonFiniteError, match="src"):
        estimate_rigid(bad, a)
    with pytest.raises(NonFiniteError, match="dst"):
        estimate_rotation(a + 1, bad)
    bad[2, 1] = np.inf
    with pytest.raises(NonFiniteError, match="dst"):
        estimate_rigid(a, bad, np.ones(5))
    with pytest.raises(NonFiniteError, match="weights"):
        estimate_rigid(a, a, np.array([1.0, np.nan, 1, 1, 1]))
    if torch is not None:
        with pytest.raises(NonFiniteError, match="src"):
            estimate_rigid(torch.full((5, 3), float("nan")), a)
    with pytest.raises(TypeError, match="src"):
        estimate_rigid([["a", "b", "c"]] * 3, a[:3])
    with pytest.raises(OptionError, match="scale"):
        estimate_rigid(a, a, scale="yes")


def test_ransac_keyword_delegates(monkeypatch):
    calls = []
    import gavision.registration as reg

    # the entry points import the robust adapters at top level: replace them there
    monkeypatch.setattr(reg, "robust_estimate_rotation",
                        lambda *args: calls.append(("rotation", args)) or "rot")
    monkeypatch.setattr(reg, "robust_estimate_rigid",
                        lambda *args: calls.append(("rigid", args)) or "rig")
    opts = object()
    a = np.zeros((5, 3))
    assert estimate_rotation(a, a, None, ransac=opts) == "rot"
    assert estimate_rigid(a, a, np.ones(5), scale=True, ransac=opts) == "rig"
    assert calls[0] == ("rotation", (a, a, None, opts))
    assert calls[1][0] == "rigid" and calls[1][1][3] is True and calls[1][1][4] is opts


def test_results_are_frozen_and_rigid_apply():
    p = data_synth.make_3d3d(4, 5, scale_range=(2.0, 2.0), seed=17)
    est = estimate_rigid(p.src, p.dst, scale=True)
    assert isinstance(est, RigidEstimate) and isinstance(est, RotationEstimate)
    with pytest.raises(AttributeError):
        est.rmse = 0  # frozen
    np.testing.assert_allclose(est.apply(p.src), p.dst, atol=1e-12)


# ---------------------------------------------------------------------------
# metrics
# ---------------------------------------------------------------------------
def test_rotation_error_matches_scipy_and_is_sign_invariant(backend):
    r1 = Rotation.random(1000, random_state=1)
    r2 = Rotation.random(1000, random_state=2)
    c1 = K.rotor_from_quat_wxyz(r1.as_quat(scalar_first=True))
    c2 = K.rotor_from_quat_wxyz(r2.as_quat(scalar_first=True))
    ref = (r1 * r2.inv()).magnitude()
    got = backend.to_numpy(rotation_error(backend.asarray(c1), backend.asarray(-c2)))
    np.testing.assert_allclose(got, ref, atol=1e-12)
    # precise near pi and near 0, where arccos would lose half the digits
    for angle in (np.pi - 1e-9, 1e-9, np.pi):
        axis = np.array([0.36, 0.48, 0.8])
        c = K.rotor_from_quat_wxyz(Rotation.from_rotvec(angle * axis).as_quat(scalar_first=True))
        e = float(rotation_error(c, np.array([1.0, 0, 0, 0])))
        assert abs(e - angle) < 1e-15 * 4
    np.testing.assert_allclose(translation_error(np.ones((2, 3)), np.zeros(3)), [3**0.5] * 2)
    with pytest.raises(ShapeError, match="r2"):
        rotation_error(c1, np.zeros((1000, 3)))
    with pytest.raises(ShapeError, match="t1"):
        translation_error(np.zeros(2), np.zeros(3))


@pytest.mark.parametrize("configuration", ["random", "large_offset", "collinear"])
@pytest.mark.parametrize("noise", [0.0, 0.01])
def test_single_problem_float_path_equals_batched(configuration, noise):
    # one numpy problem runs the element-wise stages on Python floats: it must give
    # what the same problem gives inside a batch (every field, every status)
    p = data_synth.make_3d3d(6, 11, noise=noise, configuration=configuration, seed=4)
    w = np.random.default_rng(1).uniform(0.1, 2.0, (6, 11))
    for weights in (None, w):
        for scale in (False, True):
            batch = estimate_rigid(p.src, p.dst, weights, scale=scale)
            rot = estimate_rotation(p.src, p.dst, weights)
            for i in range(6):
                wi = None if weights is None else weights[i]
                one = estimate_rigid(p.src[i], p.dst[i], wi, scale=scale)
                assert one.rotor.components.shape == (4,) and one.translation.shape == (3,)
                assert np.shape(one.rmse) == () and np.shape(one.status) == ()
                assert int(one.status) == int(batch.status[i])
                scale_t = 1e6 if configuration == "large_offset" else 1.0
                # degenerate problems: any (nearly) optimal rotor; the residual is unique
                ok = int(one.status) == int(Status.OK)
                np.testing.assert_allclose(one.rmse, batch.rmse[i], rtol=1e-7 if ok else 1e-5,
                                           atol=1e-12 * scale_t)
                # (at a near-double root the gap itself carries ~sqrt(eps))
                np.testing.assert_allclose(one.conditioning, batch.conditioning[i],
                                           atol=1e-9 if ok else 1e-7)
                if ok:
                    assert rotor_angle_between(one.rotor.components, batch.rotor.components[i]) < 1e-12
                    np.testing.assert_allclose(one.translation, batch.translation[i], atol=1e-9 * scale_t)
                    np.testing.assert_allclose(one.scale, batch.scale[i], rtol=1e-12)
                r1 = estimate_rotation(p.src[i], p.dst[i], wi)
                assert int(r1.status) == int(rot.status[i])
                np.testing.assert_allclose(r1.rmse, rot.rmse[i], rtol=1e-7, atol=1e-12 * scale_t)
                if int(r1.status) == int(Status.OK):
                    assert rotor_angle_between(r1.rotor.components, rot.rotor.components[i]) < 1e-12


def test_unweighted_outputs_are_read_only_ones():
    p = data_synth.make_3d3d(4, 7, noise=0.01, seed=3)
    for src, dst in ((p.src, p.dst), (p.src[0], p.dst[0])):
        est = estimate_rigid(src, dst)
        assert est.weights.shape == src.shape[:-1] and np.all(est.weights == 1.0)
        assert est.inliers.shape == src.shape[:-1] and est.inliers.all()
        with pytest.raises(ValueError):
            est.weights[..., 0] = 2.0
        with pytest.raises(ValueError):
            est.weights.flags.writeable = True
    np.testing.assert_array_equal(estimate_rigid(p.src, p.dst).num_inliers, [7] * 4)
