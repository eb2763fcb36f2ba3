"""Raw rotor kernels of gavision.kernels.rotor against independent oracles.

Oracles: scipy Rotation (matrices, rotations, composition), numpy's cross, and plain
whole-array reference formulas. Every batch regime of the block driver ``_ew`` is hit:
one element (numpy scalars), a single block (n <= _CHUNK), several blocks with a ragged
last one, empty batches and broadcast operands; on numpy and torch, float64 and float32.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation as S

from gavision.kernels import rotor as K

SIZES = [(), (1,), (1, 1), (7,), (3, 5), (2 * K._CHUNK + 17,), (0,)]


def rand_rotors(shape, seed=0, unit=True):
    rng = np.random.default_rng(seed)
    c = rng.normal(size=tuple(shape) + (4,))
    return c / np.linalg.norm(c, axis=-1, keepdims=True) if unit else 3.0 * c


def to_quat_xyzw(c):
    return np.concatenate([-c[..., 1:4], c[..., 0:1]], axis=-1)


def ref_mul(a, b):
    w1, v1 = a[..., :1], a[..., 1:]
    w2, v2 = b[..., :1], b[..., 1:]
    s = w1 * w2 - np.sum(v1 * v2, axis=-1, keepdims=True)
    return np.concatenate([s, w1 * v2 + w2 * v1 - np.cross(v1, v2)], axis=-1)


@pytest.mark.parametrize("shape", SIZES)
def test_kernels_against_scipy(backend, shape):
    c = rand_rotors(shape, 1)
    d = rand_rotors(shape, 2)
    v = np.random.default_rng(3).normal(size=tuple(shape) + (3,)) * 10.0
    cc, dd, vv = backend.asarray(c), backend.asarray(d), backend.asarray(v)
    n = int(np.prod(shape)) if shape else 1
    flat = lambda x: np.asarray(x).reshape(n, -1)
    m = backend.to_numpy(K.rotor_to_matrix(cc))
    assert m.shape == tuple(shape) + (3, 3)
    ap = backend.to_numpy(K.rotor_apply(cc, vv))
    prod = backend.to_numpy(K.even_mul(cc, dd))
    assert ap.shape == tuple(shape) + (3,) and prod.shape == tuple(shape) + (4,)
    if n:
        sr, sd = S.from_quat(flat(to_quat_xyzw(c))), S.from_quat(flat(to_quat_xyzw(d)))
        np.testing.assert_allclose(flat(m), sr.as_matrix().reshape(n, 9), atol=1e-14)
        np.testing.assert_allclose(flat(ap), sr.apply(flat(v)), atol=1e-13)
        comp = (sr * sd).as_quat()
        got = to_quat_xyzw(flat(prod))
        err = np.minimum(np.abs(got - comp).max(-1), np.abs(got + comp).max(-1))
        assert err.max() < 1e-14
    np.testing.assert_allclose(prod, ref_mul(c, d), atol=1e-15)
    w = np.random.default_rng(4).normal(size=v.shape)
    np.testing.assert_allclose(backend.to_numpy(K.cross(vv, backend.asarray(w))),
                               np.cross(v, w), rtol=1e-14, atol=1e-12)
    rev = backend.to_numpy(K.even_reverse(cc))
    np.testing.assert_array_equal(rev, np.concatenate([c[..., :1], -c[..., 1:]], axis=-1))
    np.testing.assert_array_equal(backend.to_numpy(K.rotor_to_quat_wxyz(cc)), rev)
    back = backend.to_numpy(K.matrix_to_rotor(backend.asarray(m)))
    ref = np.where(c[..., :1] < 0, -c, c)
    np.testing.assert_allclose(back, ref, atol=1e-14)
    nz = backend.to_numpy(K.normalize(backend.asarray(3.0 * c)))
    np.testing.assert_allclose(nz, c, atol=1e-15)


def test_non_unit_and_broadcasting(backend):
    c = rand_rotors((4, 1), 5, unit=False)  # rotor_to_matrix divides by |r|^2
    v = np.random.default_rng(6).normal(size=(4, 9, 3))
    m = backend.to_numpy(K.rotor_to_matrix(backend.asarray(c)))
    u = c / np.linalg.norm(c, axis=-1, keepdims=True)
    ref = S.from_quat(to_quat_xyzw(u).reshape(4, 4)).as_matrix().reshape(4, 1, 3, 3)
    np.testing.assert_allclose(m, ref, atol=1e-14)
    # broadcasting: (4, 1) rotors on (4, 9) vectors, a single rotor on all of them
    ap = backend.to_numpy(K.rotor_apply(backend.asarray(u), backend.asarray(v)))
    np.testing.assert_allclose(ap, np.einsum("bnij,bnj->bni", np.broadcast_to(ref, (4, 9, 3, 3)), v),
                               atol=1e-13)
    one = backend.to_numpy(K.rotor_apply(backend.asarray(u[0, 0]), backend.asarray(v)))
    np.testing.assert_allclose(one, v @ ref[0, 0].T, atol=1e-13)
    prod = backend.to_numpy(K.even_mul(backend.asarray(u), backend.asarray(u[0, 0])))
    np.testing.assert_allclose(prod, ref_mul(u, u[0, 0]), atol=1e-15)


def test_rotor_apply_kernel_bit_identical_across_regimes():
    """numpy's in-place kernel rounds exactly like the generic (torch) formula, in every
    driver regime (synthetic data must not depend on the batch size)."""
    c = rand_rotors((3 * K._CHUNK + 5,), 7)
    v = np.random.default_rng(8).normal(size=c.shape[:-1] + (3,)) * 1e6
    big = K.rotor_apply(c, v)
    small = np.concatenate([K.rotor_apply(c[i:i + 100], v[i:i + 100]) for i in range(0, 300, 100)])
    single = np.stack([K.rotor_apply(c[i], v[i]) for i in range(5)])
    np.testing.assert_array_equal(big[:300], small)
    np.testing.assert_array_equal(big[:5], single)
    torch = pytest.importorskip("torch")
    tt = K.rotor_apply(torch.as_tensor(c), torch.as_tensor(v)).numpy()
    np.testing.assert_array_equal(big, tt)


@pytest.mark.parametrize("n", [1, 5, 2 * K._CHUNK + 3])
def test_dtype_preserved(n):
    c32 = rand_rotors((n,), 9).astype(np.float32)
    v32 = np.ones((n, 3), dtype=np.float32)
    for out in (K.even_mul(c32, c32), K.rotor_apply(c32, v32), K.rotor_to_matrix(c32),
                K.cross(v32, v32), K.even_reverse(c32), K.normalize(c32),
                K.matrix_to_rotor(K.rotor_to_matrix(c32))):
        assert out.dtype == np.float32
    torch = pytest.importorskip("torch")
    t = torch.as_tensor(c32, dtype=torch.float32).requires_grad_(True)
    y = K.rotor_apply(t, torch.ones(n, 3)).sum() + K.rotor_to_matrix(t).sum()
    y.backward()
    assert t.grad is not None and t.grad.dtype == torch.float32
    assert bool(torch.isfinite(t.grad).all())
