"""Parity of the native rotor kernels (cpp/include/gavision/rotor.h) with the reference
rotor kernels (gavision.kernels.rotor, gavision.rotor, gavision.interpolate) and with scipy's
Rotation, on the hard regimes: identity, tiny angles, near and exactly 180 degrees,
gimbal lock, float32; plus thread invariance."""

from __future__ import annotations

import contextlib
import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gavision import Rotor, _native
from gavision.kernels import dispatch
from gavision.kernels import rotor as K
from gavision.interpolate import slerp

Rotation = pytest.importorskip("scipy.spatial.transform").Rotation

mod = _native.get()
pytestmark = pytest.mark.skipif(mod is None, reason="native core not built")


# scipy < 1.17 (the newest on Python 3.10 is 1.15) has neither N-d Rotation batches nor the
# from_matrix / Euler behaviour gavision follows: those oracle comparisons need scipy >= 1.17
try:
    import scipy as _scipy_version_probe

    _SCIPY_VERSION = tuple(int(x) for x in _scipy_version_probe.__version__.split(".")[:2])
except ImportError:
    _SCIPY_VERSION = (0, 0)
needs_scipy_117 = pytest.mark.skipif(_SCIPY_VERSION < (1, 17),
                                     reason="oracle needs scipy >= 1.17 behaviour")

TOL = 1e-12


@contextlib.contextmanager
def reference_path():
    """The public functions on the reference (array-API) path, as GAVISION_NATIVE=off."""
    saved = dispatch.native_enabled()
    dispatch.set_native_enabled(False)
    try:
        yield
    finally:
        dispatch.set_native_enabled(saved)


def hard_rotors(rng, n=200):
    """Unit rotor components (n, 4) covering the hard regimes (both signs of the scalar)."""
    axes = rng.normal(size=(n, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    angles = np.concatenate([
        np.zeros(10), np.full(10, 1e-12), np.full(10, 1e-7), rng.uniform(0, np.pi, n - 60),
        np.full(10, np.pi - 1e-7), np.full(10, np.pi), np.full(10, 2 * np.pi - 1e-3),
    ])[:n]
    c = np.concatenate([np.cos(angles / 2)[:, None], -np.sin(angles / 2)[:, None] * axes], axis=1)
    c[::7] *= -1.0  # the other sign of the same rotations
    c[0] = [1, 0, 0, 0]
    c[1] = [0, 1, 0, 0]  # exactly 180 degrees about basis axes
    c[2] = [0, 0, -1, 0]
    c[3] = [0, 0, 0, 1]
    return c


def up_to_sign(a, b, atol=TOL):
    d = np.minimum(np.abs(a - b).max(axis=-1), np.abs(a + b).max(axis=-1))
    assert d.max() <= atol, d.max()


def test_mul_inv_apply():
    rng = np.random.default_rng(0)
    a, b = hard_rotors(rng), hard_rotors(rng)[::-1].copy()
    np.testing.assert_allclose(mod.rotor_mul(a, b), K.even_mul(a, b), atol=TOL, rtol=0)
    np.testing.assert_allclose(mod.rotor_mul(a[:1], b), K.even_mul(a[:1], b), atol=TOL, rtol=0)
    np.testing.assert_array_equal(mod.rotor_inv(a), K.even_reverse(a))
    v = rng.normal(size=(200, 3)) * 10
    for inverse in (False, True):
        want = Rotor(a).apply(v, inverse=inverse)
        np.testing.assert_allclose(mod.rotor_apply(a, v, inverse), want, atol=1e-11, rtol=0)
    sc = Rotation.from_quat(Rotor(a).as_quat()).apply(v)
    np.testing.assert_allclose(mod.rotor_apply(a, v), sc, atol=1e-11, rtol=0)
    # one rotor on many vectors and many rotors on one vector (broadcast leading extent 1)
    np.testing.assert_allclose(mod.rotor_apply(a[5:6], v), Rotor(a[5]).apply(v), atol=1e-11)
    np.testing.assert_allclose(mod.rotor_apply(a, v[:1]), Rotor(a).apply(v[0]), atol=1e-11)


def test_matrix_roundtrip_and_scipy():
    rng = np.random.default_rng(1)
    c = hard_rotors(rng)
    m = mod.rotor_to_matrix(c).reshape(-1, 3, 3)
    np.testing.assert_allclose(m, Rotor(c).as_matrix(), atol=TOL, rtol=0)
    np.testing.assert_allclose(m, Rotation.from_quat(Rotor(c).as_quat()).as_matrix(), atol=TOL)
    got, det = mod.rotor_from_matrix(m)
    np.testing.assert_allclose(det, 1.0, atol=1e-13)
    ref = Rotor.from_matrix(m).components
    up_to_sign(got, ref)
    up_to_sign(got, c)  # Shepperd: exact at every angle, 180 degrees included
    assert np.all(got[:, 0] >= 0)
    sc = Rotation.from_matrix(m).as_quat(canonical=True)
    up_to_sign(got, Rotor.from_quat(sc).components)


@needs_scipy_117
def test_from_matrix_non_orthogonal_is_projected_like_scipy():
    rng = np.random.default_rng(2)
    c = hard_rotors(rng, 100)
    m = Rotor(c).as_matrix() * rng.uniform(0.5, 2.0, size=(100, 1, 1))
    m = m + 1e-3 * rng.normal(size=m.shape)
    got, det = mod.rotor_from_matrix(m)
    up_to_sign(got, Rotor.from_matrix(m).components, 1e-12)
    up_to_sign(got, Rotor.from_quat(Rotation.from_matrix(m).as_quat()).components, 1e-10)


def test_from_matrix_reports_determinant():
    m = np.stack([np.eye(3), -np.eye(3), np.zeros((3, 3))])
    _, det = mod.rotor_from_matrix(m)
    np.testing.assert_array_equal(det, [1.0, -1.0, 0.0])


@pytest.mark.parametrize("scalar_first", [False, True])
@pytest.mark.parametrize("canonical", [False, True])
def test_quat(scalar_first, canonical):
    rng = np.random.default_rng(3)
    c = hard_rotors(rng)
    q = mod.rotor_as_quat(c, canonical, scalar_first)
    np.testing.assert_array_equal(q, Rotor(c).as_quat(canonical, scalar_first=scalar_first))
    qq = rng.normal(size=(50, 4)) * 3
    got, n2 = mod.rotor_from_quat(qq, scalar_first)
    np.testing.assert_allclose(got, Rotor.from_quat(qq, scalar_first=scalar_first).components, atol=TOL)
    np.testing.assert_allclose(n2, np.sum(qq * qq, axis=1), rtol=1e-15)
    if not scalar_first:
        np.testing.assert_allclose(mod.rotor_as_quat(got, canonical, False),
                                   Rotation.from_quat(qq).as_quat(canonical=canonical)
                                   if canonical else Rotation.from_quat(qq).as_quat(), atol=TOL)


def test_canonical_and_magnitude():
    rng = np.random.default_rng(4)
    c = hard_rotors(rng)
    np.testing.assert_array_equal(mod.rotor_canonical(c), Rotor(c).canonical().components)
    np.testing.assert_allclose(mod.rotor_magnitude(c), Rotor(c).magnitude(), atol=TOL, rtol=0)


def test_rotvec_exp_log():
    rng = np.random.default_rng(5)
    c = hard_rotors(rng)
    rv = mod.rotor_as_rotvec(c)
    np.testing.assert_allclose(rv, Rotor(c).as_rotvec(), atol=TOL, rtol=0)
    sc = Rotation.from_quat(Rotor(c).as_quat()).as_rotvec()
    # scipy's rotvec at exactly pi may pick -axis: compare as rotations there
    ok = np.abs(np.linalg.norm(sc, axis=1) - np.pi) > 1e-6
    np.testing.assert_allclose(rv[ok], sc[ok], atol=1e-11)
    vecs = np.concatenate([rv, rng.normal(size=(50, 3)) * 1e-9, np.zeros((3, 3)),
                           rng.normal(size=(50, 3)) * 3])
    got = mod.rotor_exp(vecs, -0.5)
    np.testing.assert_allclose(got, Rotor.from_rotvec(vecs).components, atol=TOL, rtol=0)
    np.testing.assert_allclose(got, Rotor.from_quat(Rotation.from_rotvec(vecs).as_quat()).components,
                               atol=TOL)
    np.testing.assert_allclose(mod.rotor_exp(vecs, -0.5 * np.pi / 180), Rotor.from_rotvec(vecs, degrees=True).components,
                               atol=TOL)
    # tiny angles: the Taylor branch is exact to rounding
    tiny = np.array([[1e-300, 0, 0], [0, 2e-9, -1e-9], [1e-5, 0, 0]])
    np.testing.assert_allclose(mod.rotor_exp(tiny, -0.5),
                               Rotor.from_quat(Rotation.from_rotvec(tiny).as_quat()).components,
                               rtol=1e-15, atol=1e-300)
    from gavision.rotor import exp as rexp, log as rlog

    np.testing.assert_allclose(mod.rotor_log(c), rlog(Rotor(c)), atol=TOL, rtol=0)
    np.testing.assert_allclose(mod.rotor_exp(vecs), rexp(vecs).components, atol=TOL, rtol=0)
    np.testing.assert_allclose(mod.rotor_log(np.array([[-1.0, 0, 0, 0]])), [[0, 0, np.pi]])


def same_angles(a, b, atol=1e-9):
    """Angles equal modulo 2 pi (pi and -pi are the same angle; rounding picks one)."""
    d = np.remainder(a - b + np.pi, 2 * np.pi) - np.pi
    assert np.abs(d).max() <= atol, np.abs(d).max()


SEQS = ["".join(p) for p in itertools.product("xyz", repeat=3) if p[0] != p[1] and p[1] != p[2]]


@pytest.mark.parametrize("seq", SEQS + [s.upper() for s in SEQS])
def test_euler_all_sequences(seq):
    rng = np.random.default_rng(6)
    axes = ["xyz".index(ch) for ch in seq.lower()]
    intrinsic = seq.isupper()
    ang = rng.uniform(-np.pi, np.pi, size=(300, 3))
    ang[:20, 1] = 0.0  # gimbal lock (symmetric sequences)
    ang[20:40, 1] = np.pi / 2 if seq[0] != seq[2] else np.pi  # gimbal lock
    got = mod.rotor_from_euler(ang, axes, intrinsic)
    np.testing.assert_allclose(got, Rotor.from_euler(seq, ang).components, atol=TOL, rtol=0)
    up_to_sign(got, Rotor.from_quat(Rotation.from_euler(seq, ang).as_quat()).components)
    out, ok = mod.rotor_as_euler(got, axes, intrinsic)
    with pytest.warns(UserWarning):
        want = Rotor(got).as_euler(seq)
    same_angles(out, want)
    with pytest.warns(UserWarning):
        sc = Rotation.from_quat(Rotor(got).as_quat()).as_euler(seq)
    same_angles(out, sc)
    assert not ok[:40].all() and ok[40:].all()
    deg = mod.rotor_as_euler(got[40:], axes, intrinsic, 180 / np.pi)[0]
    np.testing.assert_allclose(deg, np.degrees(out[40:]), rtol=1e-15, atol=1e-12)


@pytest.mark.parametrize("seq", ["x", "Z", "xy", "YX"])
def test_from_euler_short_sequences(seq):
    rng = np.random.default_rng(7)
    ang = rng.uniform(-4, 4, size=(20, len(seq)))
    axes = ["xyz".index(ch) for ch in seq.lower()]
    got = mod.rotor_from_euler(ang, axes, seq.isupper())
    np.testing.assert_allclose(got, Rotor.from_euler(seq, ang).components, atol=TOL)


def test_slerp():
    rng = np.random.default_rng(8)
    a, b = hard_rotors(rng, 100), hard_rotors(rng, 100)[::-1].copy()
    b[:10] = a[:10]  # identical endpoints
    b[10:20] = -a[10:20]  # the same rotation, other sign
    t = rng.uniform(-0.5, 1.5, size=100)
    t[20:25] = 0.0
    t[25:30] = 1.0
    got = mod.rotor_slerp(a, b, t)
    np.testing.assert_allclose(got, slerp(Rotor(a), Rotor(b), t).components, atol=TOL, rtol=0)
    from scipy.spatial.transform import Slerp

    tt = np.linspace(0, 1, 11)
    key = Rotation.from_quat(Rotor(np.stack([a[50], b[50]])).as_quat())
    sc = Slerp([0, 1], key)(tt).as_quat()
    up_to_sign(mod.rotor_slerp(a[50:51], b[50:51], tt), Rotor.from_quat(sc).components, 1e-12)


def test_float32_inputs_compute_in_double():
    rng = np.random.default_rng(9)
    c = hard_rotors(rng).astype(np.float32)
    v = rng.normal(size=(200, 3)).astype(np.float32)
    out = mod.rotor_apply(c, v, False)
    assert out.dtype == np.float32
    want = mod.rotor_apply(c.astype(np.float64), v.astype(np.float64), False)
    np.testing.assert_allclose(out, want, rtol=0, atol=4e-6)
    np.testing.assert_allclose(out, Rotor(c).apply(v), rtol=0, atol=4e-6)
    assert mod.rotor_exp(v, -0.5).dtype == np.float32
    assert mod.rotor_from_matrix(Rotor(c).as_matrix().astype(np.float32))[0].dtype == np.float32


@settings(max_examples=20)
@given(n=st.integers(1, 3000), seed=st.integers(0, 2**31), bcast=st.booleans())
def test_batch_shapes_hypothesis(n, seed, bcast):
    rng = np.random.default_rng(seed)
    a = hard_rotors(rng, 200)[rng.integers(0, 200, size=n)]
    b = hard_rotors(rng, 200)[rng.integers(0, 200, size=1 if bcast else n)]
    np.testing.assert_allclose(mod.rotor_mul(a, b), K.even_mul(a, b), atol=TOL)
    v = rng.normal(size=(n, 3))
    np.testing.assert_allclose(mod.rotor_apply(b, v), Rotor(b).apply(v), atol=1e-11)


def test_threads_give_identical_results():
    rng = np.random.default_rng(10)
    c = Rotor.random(200_000, rng=rng).components if hasattr(Rotor, "random") else None
    c = np.ascontiguousarray(c)
    v = rng.normal(size=(200_000, 3))
    m = mod.rotor_to_matrix(c).reshape(-1, 3, 3)
    for f, args in [(mod.rotor_apply, (c, v, False)), (mod.rotor_mul, (c, c[::-1].copy())),
                    (mod.rotor_as_rotvec, (c,)), (mod.rotor_from_matrix, (m,)),
                    (mod.rotor_as_euler, (c, [0, 1, 2], False))]:
        one, two = f(*args, num_threads=1), f(*args, num_threads=2)
        for x, y in zip(one if isinstance(one, tuple) else (one,), two if isinstance(two, tuple) else (two,)):
            np.testing.assert_array_equal(x, y)


def test_bad_calls_raise_python_errors():
    with pytest.raises(ValueError):
        mod.rotor_mul(np.zeros((3, 4)), np.zeros((2, 4)))
    with pytest.raises(ValueError):
        mod.rotor_apply(np.zeros((3, 3)), np.zeros((3, 3)))
    with pytest.raises(TypeError):
        mod.rotor_mul(np.zeros((3, 4), np.int32), np.zeros((3, 4), np.int32))
    with pytest.raises(ValueError):
        mod.rotor_from_euler(np.zeros((3, 3)), [0, 0, 5], False)


# ------------------------------------------------------------------ public Rotor methods
def _both(fn):
    with reference_path():
        ref = fn()
    return fn(), ref


def _close(got, ref, atol):
    if isinstance(got, Rotor):
        assert isinstance(ref, Rotor) and got.shape == ref.shape
        up_to_sign(np.reshape(got.components, (-1, 4)), np.reshape(ref.components, (-1, 4)), atol)
        return
    assert np.shape(got) == np.shape(ref) and np.asarray(got).dtype == np.asarray(ref).dtype
    np.testing.assert_allclose(got, ref, atol=atol, rtol=0)


@pytest.mark.parametrize("shape", [(), (7,), (2, 3)])
@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_public_rotor_methods_native_equal_reference(shape, dtype):
    """Every Rotor method on numpy goes to the native kernels; the reference (array-API)
    path gives the same values on the hard regimes (identity, tiny angles, 180 degrees)."""
    rng = np.random.default_rng(21)
    n = int(np.prod(shape)) if shape else 1
    c = hard_rotors(rng)[rng.choice(200, size=n, replace=False)].astype(dtype)
    c2 = hard_rotors(rng)[rng.choice(200, size=n, replace=False)].astype(dtype)
    R, R2 = Rotor(c.reshape(shape + (4,))), Rotor(c2.reshape(shape + (4,)))
    v = rng.normal(size=shape + (3,)).astype(dtype)
    tol = 1e-12 if dtype == np.float64 else 2e-6
    q = R.as_quat()
    cases = [
        lambda: R.as_quat(), lambda: R.as_quat(canonical=True, scalar_first=True),
        lambda: R.as_matrix(), lambda: R.as_rotvec(), lambda: R.as_rotvec(degrees=True),
        lambda: R.magnitude(), lambda: R.inv(), lambda: R * R2, lambda: R.apply(v),
        lambda: R.apply(v, inverse=True), lambda: Rotor.from_quat(q),
        lambda: Rotor.from_rotvec(R.as_rotvec()), lambda: Rotor.from_matrix(R.as_matrix()),
        lambda: Rotor.from_matrix(2.0 * R.as_matrix() + 0.01), lambda: Rotor.from_euler("zyx", R.as_euler(
            "zyx", suppress_warnings=True)),
    ]
    for fn in cases:
        got, ref = _both(fn)
        _close(got, ref, tol if dtype == np.float64 else 2e-5)
    with pytest.warns(UserWarning):  # gimbal lock is reported on the native path too
        Rotor.from_euler("xyz", [0.3, np.pi / 2, 0.1]).as_euler("xyz")


def test_public_rotor_native_bad_input_raises():
    from gavision.errors import NonFiniteError, NotUnitError

    with pytest.raises(NonFiniteError):
        Rotor.from_rotvec(np.array([[0.0, np.nan, 1.0]]))
    with pytest.raises(NonFiniteError):
        Rotor.from_quat(np.array([0.0, np.inf, 0.0, 1.0]))
    with pytest.raises(NotUnitError):
        Rotor.from_quat(np.zeros(4))
    with pytest.raises(NonFiniteError):
        Rotor.from_euler("xyz", [0.1, np.nan, 0.2])
    with pytest.raises(NonFiniteError):
        Rotor.identity().apply(np.array([np.inf, 0.0, 0.0]))
    with pytest.raises(NotUnitError):
        Rotor.from_matrix(-np.eye(3))
    with pytest.raises(NonFiniteError):
        Rotor.from_matrix(np.full((3, 3), np.nan))
    # a long chain of compositions stays unit (renormalised like the reference)
    R = Rotor.from_rotvec([0.1, 0.2, 0.3])
    acc = Rotor.identity()
    for _ in range(2000):
        acc = acc * R
    assert abs(float(np.sum(acc.components ** 2)) - 1.0) < 1e-14


def _ulp_distance(a, b):
    """|a - b| in units in the last place (float64 bit patterns ordered as integers, the
    difference taken in int64; +0 and -0 are the same point). Only for a close to b."""
    def ordered(x):
        i = np.ascontiguousarray(x, dtype=np.float64).view(np.int64)
        return np.where(i < 0, np.int64(-(2**63)) - i, i)
    np.testing.assert_allclose(a, b, rtol=1e-14, atol=1e-300)  # (no int64 overflow below)
    return np.abs(ordered(a) - ordered(b))


def test_sincos_ulp():
    """gv::vmath::sincos (the vectorised sin / cos of rotor exp) is within 2 ulp of numpy's
    (glibc's) sin / cos over its whole range: small, tiny and subnormal arguments, near
    multiples of pi / 2 (cancellation in the reduction), up to 8.2e5; beyond it (and for
    inf / NaN) it reports the argument out of range for the scalar fallback."""
    rng = np.random.default_rng(11)
    lim = 524288.0 * np.pi / 2
    k = rng.integers(-300_000, 300_000, size=50_000).astype(np.float64)
    x = np.concatenate([
        rng.uniform(-4, 4, 100_000), rng.uniform(-1e5, 1e5, 50_000), rng.uniform(-lim, lim, 50_000),
        np.ldexp(rng.uniform(0.5, 1.0, 50_000), rng.integers(-1074, 0, 50_000)),
        k * (np.pi / 2), np.nextafter(k * (np.pi / 2), np.inf), k * (np.pi / 2) + rng.normal(size=k.size) * 1e-9,
        [0.0, -0.0, 5e-324, np.pi / 4, -np.pi / 4, np.pi, lim, -lim],
    ])
    s, c, ok = mod.vmath_sincos(x)
    assert ok.all()
    assert _ulp_distance(s, np.sin(x)).max() <= 2
    assert _ulp_distance(c, np.cos(x)).max() <= 2
    out = np.array([np.nextafter(lim, np.inf), 1e6, -1e10, 1e300, np.inf, -np.inf, np.nan])
    assert not mod.vmath_sincos(out)[2].any()


def _rotvec_cases(rng):
    axes = rng.normal(size=(4100, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    ang = np.concatenate([
        np.zeros(100), np.full(100, 1e-300), np.full(100, 1e-9), np.full(100, 1.9999e-4),
        np.full(100, 2.0001e-4), rng.uniform(0, 2 * np.pi, 2000), np.full(100, np.pi),
        np.full(100, 2 * np.pi), np.full(100, 2 * np.pi - 1e-9), rng.uniform(-100, 100, 900),
        np.full(100, 4 * np.pi), np.full(100, 1e5), np.full(100, 1.6e6), np.full(100, 1e12),
    ])
    return axes[: ang.size] * ang[:, None]


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_from_rotvec_vectorised_parity(dtype):
    """Rotor.from_rotvec on the native path (vectorised sincos, scalar fallback beyond its
    range) equals the reference path and scipy to rounding over the hard regimes: zero and
    tiny angles (both sides of the Taylor cut), pi, 2 pi, many turns, huge angles (absolute
    error ~ eps |theta|, the rounding of theta itself)."""
    rng = np.random.default_rng(12)
    rv = _rotvec_cases(rng)
    rng.shuffle(rv)  # fallback rows spread over blocks and block edges
    x = rv.astype(dtype)
    got = Rotor.from_rotvec(x)  # (numpy float32 input is computed and returned in float64)
    with reference_path():
        ref = Rotor.from_rotvec(x)
    theta = np.linalg.norm(x.astype(np.float64), axis=1)
    tol = 4 * np.finfo(np.float64).eps * np.maximum(1.0, theta)[:, None]
    eps = np.finfo(dtype).eps
    d = np.abs(got.components.astype(np.float64) - ref.components.astype(np.float64))
    assert (d <= tol).all(), float((d / tol).max())
    sc = Rotor.from_quat(Rotation.from_rotvec(x.astype(np.float64)).as_quat()).components
    ds = np.minimum(np.abs(got.components - sc), np.abs(got.components + sc))
    assert (ds <= tol).all(), float((ds / tol).max())
    # the kernel alone, exactly at the block edges (256 rows a block), with fallbacks
    for n in (1, 255, 256, 257, 1000):
        v = rv[:n].astype(dtype).copy()
        v[n - 1] = [3e6, 0, 0]
        c, bad = mod.rotor_exp_checked(v, -0.5)
        assert bad == 0 and c.dtype == dtype
        with reference_path():
            r = Rotor.from_rotvec(v).components
        np.testing.assert_allclose(c, r, rtol=0, atol=4 * eps * 3e6)
        np.testing.assert_allclose(c[n - 1], [np.cos(1.5e6), -np.sin(1.5e6), 0, 0], rtol=0,
                                   atol=4 * eps)


def test_from_rotvec_non_finite_and_overflow():
    """NaN / inf rotation vectors raise as on the reference path; components whose square
    overflows (|rotvec| > 1e154) take the reference path's rescaled angle (not NaN)."""
    from gavision.errors import NonFiniteError

    for bad in ([np.nan, 0, 0], [0, np.inf, 0]):
        v = np.zeros((300, 3))
        v[257] = bad
        with pytest.raises(NonFiniteError, match="rotvec"):
            Rotor.from_rotvec(v)
        c, n = mod.rotor_exp_checked(v, -0.5)
        assert n == 1 and np.isnan(c[257]).any() and np.isfinite(np.delete(c, 257, axis=0)).all()
    v = np.array([[1e200, 0.0, 0.0], [0.1, 0.2, 0.3]])
    got = Rotor.from_rotvec(v)
    assert np.isfinite(got.components).all()
    np.testing.assert_allclose(np.linalg.norm(got.components, axis=1), 1.0, rtol=1e-15)
    np.testing.assert_allclose(got.components[1], Rotor.from_rotvec(v[1]).components, rtol=1e-15)


def test_exp_threads_identical():
    v = np.random.default_rng(13).normal(size=(70_000, 3)) * 3
    c1, _ = mod.rotor_exp_checked(v, -0.5, num_threads=1)
    c2, _ = mod.rotor_exp_checked(v, -0.5, num_threads=2)
    np.testing.assert_array_equal(c1, c2)


def test_atan2_ulp():
    """gv::vmath::atan2 (rotor log / as_rotvec / magnitude) is within 2 ulp of numpy's
    arctan2 over every quadrant, ratios from 2^-200 to 2^200, signed zeros."""
    rng = np.random.default_rng(14)
    y = np.concatenate([rng.normal(size=200_000), np.ldexp(rng.normal(size=100_000), rng.integers(-100, 100, 100_000)),
                        np.abs(rng.normal(size=50_000)) * 1e-8, [0.0, -0.0, 0.0, -0.0, 1.0, -1.0, 0.0]])
    x = np.concatenate([rng.normal(size=200_000), np.ldexp(rng.normal(size=100_000), rng.integers(-100, 100, 100_000)),
                        rng.normal(size=50_000), [1.0, 1.0, -1.0, -1.0, 0.0, -0.0, -0.0]])
    got = mod.vmath_atan2(y, x)
    assert _ulp_distance(got, np.arctan2(y, x)).max() <= 2


# ------------------------------------------------------------------ output allocation
@pytest.mark.parametrize("dtype", [np.float64, np.float32])
@pytest.mark.parametrize("n", [0, 1, 2, 3, 5, 63, 64, 65, 127, 129, 1001])
def test_outputs_match_reference_small_and_odd_batches(dtype, n):
    """The map1 / map2 / map1_aux bindings (as_matrix, as_quat in its four forms, inv, mul,
    apply, as_rotvec, from_quat) give the reference (array-API) values for empty, single,
    odd and 2-row-vector-edge batch sizes, in the input dtype and batch shape."""
    rng = np.random.default_rng(40 + n)
    c = hard_rotors(rng)[rng.integers(0, 200, size=n)].astype(dtype)
    c2 = hard_rotors(rng)[rng.integers(0, 200, size=n)].astype(dtype)
    v = rng.normal(size=(n, 3)).astype(dtype)
    tol = 1e-12 if dtype == np.float64 else 2e-6
    with reference_path():
        R, R2 = Rotor(c), Rotor(c2)
        want = {"as_matrix": R.as_matrix(), "inv": R.inv().components, "mul": (R2 * R).components,
                "apply": R.apply(v), "as_rotvec": R.as_rotvec()}
        for canon, first in itertools.product((False, True), (False, True)):
            want[f"as_quat{canon:d}{first:d}"] = R.as_quat(canon, scalar_first=first)
        want["from_quat"] = Rotor.from_quat(want["as_quat00"]).components
    R, R2 = Rotor(c), Rotor(c2)
    got = {"as_matrix": R.as_matrix(), "inv": R.inv().components, "mul": (R2 * R).components,
           "apply": R.apply(v), "as_rotvec": R.as_rotvec(),
           "from_quat": Rotor.from_quat(want["as_quat00"]).components,
           "as_matrix_unit_formula": mod.rotor_to_matrix(c, False).reshape(n, 3, 3),
           "as_matrix_normalised": mod.rotor_to_matrix(c).reshape(n, 3, 3)}
    want["as_matrix_unit_formula"] = want["as_matrix_normalised"] = want["as_matrix"]
    for canon, first in itertools.product((False, True), (False, True)):
        got[f"as_quat{canon:d}{first:d}"] = R.as_quat(canon, scalar_first=first)
    for name, g in got.items():
        w = want[name]
        assert g.dtype == w.dtype and g.shape == w.shape, name
        if name.startswith(("as_", "inv", "mul")):  # (apply / from_quat follow as_float's rule)
            assert g.dtype == dtype, name
        if n and name in ("inv", "mul", "from_quat"):
            up_to_sign(g, w, tol)
        else:
            np.testing.assert_allclose(g, w, atol=tol, rtol=0, err_msg=name)


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_large_outputs_huge_page_blocks(dtype):
    """Outputs from 4 MiB on come from the rotor bindings' own allocator (cpp/bind/rotor.cpp
    alloc_out: a fresh mapping becomes a 2 MiB-aligned block, as from 32 MiB with glibc); values equal the reference on
    sampled rows, in both dtypes; thread chunks that start mid-row-group (2 threads over an
    odd count) give the one-thread result; the arrays own their memory (writeable, freed
    with the array)."""
    rng = np.random.default_rng(43)
    n = 470_001  # float64 as_matrix: 33.8 MB (aligned block); float32: 16.9 MB
    c = hard_rotors(rng)[rng.integers(0, 200, size=n)].astype(dtype)
    R = Rotor(c)
    tol = 1e-12 if dtype == np.float64 else 2e-6
    rows = np.r_[0:5, rng.integers(0, n, size=200), n - 5:n]
    with reference_path():
        Rs = Rotor(c[rows])
        want_m, want_q, want_i = Rs.as_matrix(), Rs.as_quat(), Rs.inv().components
    m, q, i = R.as_matrix(), R.as_quat(), R.inv().components
    np.testing.assert_allclose(m[rows], want_m, atol=tol, rtol=0)
    np.testing.assert_allclose(q[rows], want_q, atol=tol, rtol=0)
    np.testing.assert_allclose(i[rows], want_i, atol=tol, rtol=0)
    # (whether the block is a fresh mapping, and so 2 MiB-aligned, depends on the process's
    # malloc state: torch, for one, changes glibc's mmap threshold; not asserted)
    for out in (m, q, i):
        assert out.flags.writeable and out.flags.c_contiguous
    m2 = mod.rotor_to_matrix_unit(c, num_threads=2)
    np.testing.assert_allclose(m2.reshape(n, 3, 3), m, atol=0, rtol=0)
    m[:] = 0.0  # the caller may write the whole block
    del m, q, i, m2


def test_non_contiguous_input_is_made_contiguous():
    """A strided components array reaching the binding is copied to C order by nanobind
    (the binding declares c_contig) and gives the reference values."""
    rng = np.random.default_rng(44)
    c = hard_rotors(rng)
    with reference_path():
        want = Rotor(c[::3]).as_matrix()
    np.testing.assert_allclose(mod.rotor_to_matrix(c[::3], False).reshape(-1, 3, 3), want, atol=1e-12, rtol=0)
    np.testing.assert_allclose(mod.rotor_as_quat(c[::3], False, False), Rotor(c[::3]).as_quat(), atol=0, rtol=0)


def test_as_matrix_homogeneous_form_exact_quarter_turns():
    """Rotor.as_matrix (rotor_to_matrix_unit, no division) gives zeros to 1e-16 where scipy's
    homogeneous form does (quarter turns about basis axes), and the normalised kernel's
    matrices to rounding on the hard regimes."""
    for axis in range(3):
        rv = np.zeros(3)
        rv[axis] = np.pi / 2
        m = Rotor.from_rotvec(rv).as_matrix()
        want = Rotation.from_rotvec(rv).as_matrix()
        # scipy's own tolerance (tests/scipy_conformance): the sandwich form's 1 - 2 b3^2 left
        # 2.2e-16 on the diagonal
        np.testing.assert_allclose(m, want, atol=1e-16, rtol=6e-8)
    c = hard_rotors(np.random.default_rng(45))
    np.testing.assert_allclose(mod.rotor_to_matrix_unit(c), mod.rotor_to_matrix(c), atol=4e-15, rtol=0)
    np.testing.assert_allclose(mod.rotor_to_matrix_unit(c.astype(np.float32)), mod.rotor_to_matrix(c), atol=2e-6,
                               rtol=0)
