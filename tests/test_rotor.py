"""Rotor: scipy-compatible conversions, exp/log, construction helpers, gradients, errors.

Oracle: scipy.spatial.transform.Rotation on 10^4 rotors per regime (uniform, near the
identity, near pi, exactly pi), on numpy and torch (the ``backend`` fixture).
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from conftest import Backend, rotor_angle_between
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation as S

from gavision import DTypeError, NonFiniteError, NotUnitError, OptionError, ShapeError
from gavision.algebra import Multivector, e12, e23, e31, reflect
from gavision.rotor import Rotor, exp, log

try:
    import torch
except ImportError:  # pragma: no cover
    torch = None


# scipy < 1.17 (the newest on Python 3.10 is 1.15) has neither N-d Rotation batches nor the
# from_matrix / Euler behaviour gavision follows: those oracle comparisons need scipy >= 1.17
try:
    import scipy as _scipy_version_probe

    _SCIPY_VERSION = tuple(int(x) for x in _scipy_version_probe.__version__.split(".")[:2])
except ImportError:
    _SCIPY_VERSION = (0, 0)
needs_scipy_117 = pytest.mark.skipif(_SCIPY_VERSION < (1, 17),
                                     reason="oracle needs scipy >= 1.17 behaviour")

N = 10_000
REGIMES = ["uniform", "identity", "near_pi", "pi"]
SEQS = ["xyz", "xzy", "yxz", "yzx", "zxy", "zyx", "xyx", "xzx", "yxy", "yzy", "zxz", "zyz"]
ALL_SEQS = SEQS + [s.upper() for s in SEQS]


def unit(x):
    return x / np.linalg.norm(x, axis=-1, keepdims=True)


def regime_quats(regime: str, n: int, seed: int = 0) -> np.ndarray:
    """Unit Hamilton quaternions xyzw in a regime; both signs of each rotation occur."""
    rng = np.random.default_rng(seed)
    if regime == "uniform":
        return S.random(n, rng=rng).as_quat()
    axis = unit(rng.normal(size=(n, 3)))
    if regime == "identity":
        theta = 10.0 ** rng.uniform(-9, -4, n)
    elif regime == "near_pi":
        theta = np.pi - 10.0 ** rng.uniform(-9, -4, n)
    else:
        theta = np.full(n, np.pi)
    q = np.concatenate([np.sin(theta / 2)[:, None] * axis, np.cos(theta / 2)[:, None]], axis=1)
    if regime == "pi":
        q[:, 3] = 0.0
    sign = np.where(rng.random(n) < 0.5, -1.0, 1.0)
    return q * sign[:, None]


def same_up_to_sign(a, b, atol):
    a, b = np.asarray(a), np.asarray(b)
    d = np.minimum(np.abs(a - b).max(axis=-1), np.abs(a + b).max(axis=-1))
    return d.max() <= atol, d.max()


def wrap(a):
    return (a + np.pi) % (2 * np.pi) - np.pi


# ------------------------------------------------------------------ conventions
def test_quaternion_map_pinned(backend):
    q = np.array([0.1, -0.2, 0.3, 0.9])  # xyzw
    R = Rotor.from_quat(backend.asarray(q))
    qn = q / np.linalg.norm(q)
    np.testing.assert_allclose(
        backend.to_numpy(R.components), [qn[3], -qn[0], -qn[1], -qn[2]], atol=1e-15
    )
    # exp(-theta I n / 2) is the right-handed rotation by theta about n
    R90 = exp(backend.asarray([0.0, 0.0, -np.pi / 4]))  # -theta n / 2 with n = e3
    np.testing.assert_allclose(
        backend.to_numpy(R90.apply(backend.asarray([1.0, 0, 0]))), [0, 1, 0], atol=1e-15
    )
    np.testing.assert_allclose(
        backend.to_numpy(R90.as_matrix()), S.from_rotvec([0, 0, np.pi / 2]).as_matrix(), atol=1e-15
    )


def test_lecture_identification_is_not_hamilton():
    """i = e23, j = -e31, k = e12 is an algebra isomorphism but does not give scipy's
    rotation matrices; i <-> -e23, j <-> -e31, k <-> -e12 does (docs/conventions.md)."""
    one = Multivector.from_scalar(1.0)
    for i, j, k in [(e23, -e31, e12), (-e23, -e31, -e12)]:
        for u in (i, j, k):
            assert (u * u).allclose(-one)
        assert (i * j * k).allclose(-one)
        assert (i * j).allclose(k) and (j * k).allclose(i) and (k * i).allclose(j)
    q = regime_quats("uniform", 200, seed=5)
    x, y, z, w = q.T
    lecture = np.stack([w, x, -y, z], axis=-1)  # w + x e23 - y e31 + z e12
    hamilton = np.stack([w, -x, -y, -z], axis=-1)  # w - x e23 - y e31 - z e12
    ref = S.from_quat(q).as_matrix()
    assert np.abs(Rotor(hamilton).as_matrix() - ref).max() < 1e-14
    assert np.abs(Rotor(lecture).as_matrix() - ref).max(axis=(-2, -1)).min() > 1e-3


def test_composition_order(backend):
    a, b = regime_quats("uniform", 2, seed=1)
    R1, R2 = Rotor.from_quat(backend.asarray(a)), Rotor.from_quat(backend.asarray(b))
    v = np.array([0.3, -1.0, 2.0])
    got = backend.to_numpy((R2 * R1).apply(backend.asarray(v)))
    want = (S.from_quat(b) * S.from_quat(a)).apply(v)
    np.testing.assert_allclose(got, want, atol=1e-14)
    np.testing.assert_allclose(
        got, backend.to_numpy(R2.apply(R1.apply(backend.asarray(v)))), atol=1e-14
    )


# ------------------------------------------------------------------ conversions vs scipy
@pytest.mark.parametrize("regime", REGIMES)
def test_conversions_against_scipy(backend, regime):
    q = regime_quats(regime, N, seed=hash(regime) % 1000)
    s = S.from_quat(q)
    R = Rotor.from_quat(backend.asarray(q))
    tn = backend.to_numpy
    np.testing.assert_allclose(tn(R.as_quat()), s.as_quat(), atol=2e-16 * 4)
    np.testing.assert_allclose(tn(R.as_quat(canonical=True)), s.as_quat(canonical=True), atol=1e-15)
    np.testing.assert_allclose(
        tn(R.as_quat(scalar_first=True, canonical=True)),
        s.as_quat(canonical=True, scalar_first=True),
        atol=1e-15,
    )
    R_wxyz = Rotor.from_quat(backend.asarray(s.as_quat(scalar_first=True)), scalar_first=True)
    np.testing.assert_allclose(tn(R_wxyz.components), tn(R.components), atol=1e-15)
    np.testing.assert_allclose(tn(R.as_matrix()), s.as_matrix(), atol=2e-15)
    np.testing.assert_allclose(tn(R.magnitude()), s.magnitude(), atol=2e-15)
    np.testing.assert_allclose(tn(R.as_rotvec()), s.as_rotvec(), atol=4e-15, rtol=1e-13)
    np.testing.assert_allclose(
        tn(R.as_rotvec(degrees=True)), s.as_rotvec(degrees=True), atol=1e-12, rtol=1e-13
    )
    np.testing.assert_allclose(tn(R.inv().as_matrix()), s.inv().as_matrix(), atol=2e-15)
    # factories: compared up to sign
    ok, err = same_up_to_sign(
        tn(Rotor.from_matrix(backend.asarray(s.as_matrix())).as_quat()), q, 2e-15
    )
    assert ok, err
    rv = s.as_rotvec()
    ok, err = same_up_to_sign(
        tn(Rotor.from_rotvec(backend.asarray(rv)).as_quat()), S.from_rotvec(rv).as_quat(), 2e-15
    )
    assert ok, err
    ok, err = same_up_to_sign(
        tn(Rotor.from_rotvec(backend.asarray(np.degrees(rv)), degrees=True).as_quat()),
        S.from_rotvec(rv).as_quat(),
        4e-15,
    )
    assert ok, err
    # apply / inverse apply / compose
    v = np.random.default_rng(7).normal(size=(N, 3))
    np.testing.assert_allclose(tn(R.apply(backend.asarray(v))), s.apply(v), atol=1e-14)
    np.testing.assert_allclose(
        tn(R.apply(backend.asarray(v), inverse=True)), s.apply(v, inverse=True), atol=1e-14
    )
    q2 = regime_quats("uniform", N, seed=11)
    R2 = Rotor.from_quat(backend.asarray(q2))
    np.testing.assert_allclose(
        tn((R2 * R).as_matrix()), (S.from_quat(q2) * s).as_matrix(), atol=4e-15
    )
    np.testing.assert_allclose(
        tn((R * R2).as_matrix()), (s * S.from_quat(q2)).as_matrix(), atol=4e-15
    )


@needs_scipy_117
def test_from_matrix_orthogonalises_like_scipy(backend):
    s = S.from_quat(regime_quats("uniform", 2000, seed=3))
    rng = np.random.default_rng(4)
    M = (
        s.as_matrix()
        + rng.normal(size=(2000, 3, 3)) * np.where(rng.random(2000) < 0.5, 0.1, 1e-9)[:, None, None]
    )
    M *= rng.uniform(0.5, 2.0, size=(2000, 1, 1))  # scaled too
    M = np.where((np.linalg.det(M) > 0)[:, None, None], M, -M)
    R = Rotor.from_matrix(backend.asarray(M))
    ok, err = same_up_to_sign(backend.to_numpy(R.as_quat()), S.from_matrix(M).as_quat(), 1e-13)
    assert ok, err
    # single matrix, non-orthogonal
    ok, err = same_up_to_sign(
        backend.to_numpy(Rotor.from_matrix(backend.asarray(M[0])).as_quat()),
        S.from_matrix(M[0]).as_quat(),
        1e-13,
    )
    assert ok, err
    assert Rotor.from_matrix(backend.asarray(M[0])).single
    # arbitrary (Gaussian) matrices with det > 0: the polar factor, as scipy's SVD
    G = rng.normal(size=(3000, 3, 3))
    G[np.linalg.det(G) < 0] *= -1
    ok, err = same_up_to_sign(
        backend.to_numpy(Rotor.from_matrix(backend.asarray(G)).as_quat()),
        S.from_matrix(G).as_quat(),
        1e-11,
    )
    assert ok, err


@pytest.mark.skipif(torch is None, reason="torch not installed")
def test_from_matrix_gradient_at_repeated_singular_values():
    """A scaled rotation has equal singular values: the SVD's gradient does not exist, the
    Newton polar iteration's does (and is the one of the projection)."""
    M = torch.tensor(S.random(4, rng=0).as_matrix())
    M = M * torch.tensor([1.0, 1.1, 0.5, 3.0], dtype=torch.float64)[:, None, None]
    M.requires_grad_()
    c = Rotor.from_matrix(M).components
    (g,) = torch.autograd.grad((c * c.detach()).sum(), M)
    assert torch.isfinite(g).all()

    def outer(m):
        c = Rotor.from_matrix(m).components
        return c[..., :, None] * c[..., None, :]

    assert torch.autograd.gradcheck(outer, (M.detach()[1:2].clone().requires_grad_(),), atol=1e-6)


@pytest.mark.parametrize("seq", ALL_SEQS)
def test_euler_against_scipy(backend, seq):
    q = np.concatenate(
        [regime_quats("uniform", 2000, seed=9), regime_quats("near_pi", 200, seed=2)]
    )
    s = S.from_quat(q)
    R = Rotor.from_quat(backend.asarray(q))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        want = s.as_euler(seq)
        got = backend.to_numpy(R.as_euler(seq))
    assert np.abs(wrap(got - want)).max() < 1e-9
    np.testing.assert_allclose(
        backend.to_numpy(R.as_euler(seq, degrees=True, suppress_warnings=True)),
        np.degrees(backend.to_numpy(R.as_euler(seq, suppress_warnings=True))),
        atol=1e-9,
    )
    angles = np.random.default_rng(1).uniform(-np.pi, np.pi, size=(2000, 3))
    ok, err = same_up_to_sign(
        backend.to_numpy(Rotor.from_euler(seq, backend.asarray(angles)).as_quat()),
        S.from_euler(seq, angles).as_quat(),
        2e-15,
    )
    assert ok, err
    ok, err = same_up_to_sign(
        backend.to_numpy(
            Rotor.from_euler(seq, backend.asarray(np.degrees(angles)), degrees=True).as_quat()
        ),
        S.from_euler(seq, angles).as_quat(),
        4e-15,
    )
    assert ok, err


@pytest.mark.parametrize("seq", ["xyz", "ZXZ", "yzy", "XZY"])
def test_euler_gimbal_lock_matches_scipy(backend, seq):
    symmetric = seq[0].lower() == seq[2].lower()
    mids = [0.0, np.pi] if symmetric else [np.pi / 2, -np.pi / 2]
    angles = np.array([[0.3, m, -0.7] for m in mids] + [[1.0, m + 5e-8, 2.0] for m in mids])
    R = Rotor.from_euler(seq, backend.asarray(angles))
    s = S.from_euler(seq, angles)
    with pytest.warns(UserWarning, match="Gimbal lock detected"):
        got = backend.to_numpy(R.as_euler(seq))
    with pytest.warns(UserWarning, match="Gimbal lock detected"):
        want = s.as_euler(seq)
    assert np.abs(wrap(got - want)).max() < 1e-7
    ok, err = same_up_to_sign(
        backend.to_numpy(Rotor.from_euler(seq, backend.asarray(got)).as_quat()), s.as_quat(), 1e-7
    )
    assert ok, err
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        R.as_euler(seq, suppress_warnings=True)
        Rotor.from_euler(seq, backend.asarray([[0.1, 0.2, 0.3]])).as_euler(
            seq
        )  # no lock: no warning


@needs_scipy_117
def test_euler_short_sequences_like_scipy(backend):
    for seq, angles in [
        ("x", 0.3),
        ("Y", [0.2]),
        ("xz", [[0.1, 0.2], [0.3, -0.4]]),
        ("ZX", [0.5, 0.6]),
    ]:
        R = Rotor.from_euler(seq, backend.asarray(angles))
        s = S.from_euler(seq, angles)
        assert R.single == s.single
        ok, err = same_up_to_sign(backend.to_numpy(R.as_quat()), s.as_quat(), 1e-15)
        assert ok, err


# ------------------------------------------------------------------ exp / log
@pytest.mark.parametrize("regime", REGIMES)
def test_exp_log_round_trip(backend, regime):
    q = regime_quats(regime, N, seed=13)
    R = Rotor.from_quat(backend.asarray(q))
    B = log(R)
    np.testing.assert_allclose(
        backend.to_numpy(exp(B).components), backend.to_numpy(R.components), atol=2e-15
    )
    # log of the canonical sign is -rotvec / 2 (scipy)
    np.testing.assert_allclose(
        backend.to_numpy(log(R.canonical())),
        -S.from_quat(q).as_rotvec() / 2,
        atol=2e-15,
        rtol=1e-13,
    )
    # log(exp(B)) = B for |B| < pi
    rng = np.random.default_rng(14)
    b = (
        unit(rng.normal(size=(N, 3)))
        * {
            "uniform": rng.uniform(0, np.pi - 1e-3, (N, 1)),
            "identity": 10.0 ** rng.uniform(-9, -4, (N, 1)),
            "near_pi": np.pi / 2 + rng.uniform(-1e-4, 1e-4, (N, 1)),
            "pi": np.full((N, 1), np.pi / 2),
        }[regime]
    )
    np.testing.assert_allclose(
        backend.to_numpy(log(exp(backend.asarray(b)))), b, atol=4e-15, rtol=1e-13
    )
    # exp(-rotvec/2) = from_rotvec
    np.testing.assert_allclose(
        backend.to_numpy(exp(backend.asarray(-b)).as_matrix()),
        S.from_rotvec(2 * b).as_matrix(),
        atol=4e-15,
    )


def test_log_at_minus_one_and_multivector_input(backend):
    m1 = Rotor(backend.asarray([[-1.0, 0, 0, 0], [1.0, 0, 0, 0]]))
    B = backend.to_numpy(log(m1))
    np.testing.assert_allclose(B, [[0, 0, np.pi], [0, 0, 0]], atol=0)
    np.testing.assert_allclose(
        backend.to_numpy(exp(backend.asarray(B)).components),
        [[-1, 0, 0, 0], [1, 0, 0, 0]],
        atol=1e-15,
    )
    Bm = Multivector.from_bivector(backend.asarray([0.1, -0.2, 0.3]))
    np.testing.assert_allclose(
        backend.to_numpy(exp(Bm).components),
        backend.to_numpy(exp(backend.asarray([0.1, -0.2, 0.3])).components),
        atol=0,
    )
    # GA definition: exp(B) = sum B^k / k!
    acc, term = Multivector.from_scalar(1.0), Multivector.from_scalar(1.0)
    Bn = Multivector.from_bivector([0.4, -0.9, 0.3])
    for k in range(1, 30):
        term = term * Bn / k
        acc = acc + term
    got = exp(Bn).components
    np.testing.assert_allclose(
        Multivector.from_rotor(Rotor(got)).components, acc.components, atol=1e-15
    )
    assert np.allclose(log(Rotor(got)), [0.4, -0.9, 0.3], atol=1e-15)
    with pytest.raises(ShapeError, match="B: expected a pure bivector"):
        exp(Bn + 1.0)
    assert np.allclose(Rotor.from_bivector([0.4, -0.9, 0.3]).as_bivector(), [0.4, -0.9, 0.3])


# ------------------------------------------------------------------ construction helpers
def test_identity_random_like_scipy(backend):
    assert Rotor.identity().single and Rotor.identity(3).shape == (3,)
    assert Rotor.identity(shape=(2, 3)).shape == (2, 3)
    np.testing.assert_array_equal(Rotor.identity(2).as_quat(), S.identity(2).as_quat())
    for seed in (0, 1, 12345):
        np.testing.assert_allclose(
            Rotor.random(5, rng=seed).as_quat(), S.random(5, rng=seed).as_quat(), atol=1e-16
        )
    np.testing.assert_allclose(
        Rotor.random(rng=np.random.default_rng(3)).as_quat(),
        S.random(rng=np.random.default_rng(3)).as_quat(),
    )
    assert Rotor.random(shape=(2, 2), rng=0).shape == (2, 2)
    # uniform on S^3: E[q q^T] = I / 4 and mean of |trace| statistics
    c = Rotor.random(200_000, rng=1).components
    np.testing.assert_allclose(c.T @ c / len(c), np.eye(4) / 4, atol=4e-3)
    ang = Rotor.random(200_000, rng=2).magnitude()
    # Haar: P(angle <= t) = (t - sin t) / pi
    for t in (0.5, 1.5, 2.5):
        assert abs(np.mean(ang <= t) - (t - np.sin(t)) / np.pi) < 4e-3
    if backend.name == "torch":
        like = torch.zeros((), dtype=torch.float32)
        r = Rotor.random(4, rng=0, like=like)
        assert isinstance(r.components, torch.Tensor) and r.components.dtype == torch.float32
        assert Rotor.identity(like=like).components.dtype == torch.float32


@needs_scipy_117
def test_batch_structure(backend):
    q = regime_quats("uniform", 24, seed=2).reshape(2, 3, 4, 4)
    R = Rotor.from_quat(backend.asarray(q))
    s = S.from_quat(q)
    assert R.shape == (2, 3, 4) and len(R) == 2 and not R.single
    assert R[0].shape == (3, 4) and R[0, 1].shape == (4,) and R[0, 1, 2].single
    assert R[..., 1].shape == (2, 3) and R[:, None].shape == (2, 1, 3, 4)
    np.testing.assert_allclose(
        backend.to_numpy(R[1, ..., 2].as_quat()), q[1, ..., 2, :], atol=1e-16
    )
    np.testing.assert_allclose(backend.to_numpy(R[1, 2].as_quat()), s[1][2].as_quat(), atol=1e-16)
    assert [r.shape for r in R] == [(3, 4), (3, 4)]
    with pytest.raises(IndexError):
        R[0, 0, 0, 0]
    single = Rotor.from_quat(backend.asarray(q[0, 0, 0]))
    with pytest.raises(TypeError, match="no len"):
        len(single)
    with pytest.raises(TypeError, match="not subscriptable"):
        single[0]
    assert "Rotor(shape=(2, 3, 4)" in repr(R)
    cat = Rotor.concatenate([R[0, 0], single, R[1, 2]])
    assert cat.shape == (9,)
    np.testing.assert_allclose(
        backend.to_numpy(cat.as_quat()), S.concatenate([s[0][0], s[0][0][0], s[1][2]]).as_quat()
    )


def test_mean_and_approx_equal_like_scipy(backend):
    q = regime_quats("uniform", 50, seed=8)
    w = np.random.default_rng(0).uniform(0, 1, 50)
    R, s = Rotor.from_quat(backend.asarray(q)), S.from_quat(q)
    ok, err = same_up_to_sign(backend.to_numpy(R.mean().as_quat()), s.mean().as_quat(), 1e-12)
    assert ok, err
    ok, err = same_up_to_sign(
        backend.to_numpy(R.mean(backend.asarray(w)).as_quat()), s.mean(w).as_quat(), 1e-12
    )
    assert ok, err
    with pytest.raises(OptionError, match="weights: must be non-negative"):
        R.mean(backend.asarray(-w))
    with pytest.raises(ShapeError, match="weights: expected a shape broadcasting to"):
        R.mean(backend.asarray(w[:3]))
    small = S.from_rotvec(
        unit(np.random.default_rng(1).normal(size=(50, 3))) * np.geomspace(1e-10, 1e-6, 50)[:, None]
    )
    R2 = Rotor.from_quat(backend.asarray((small * s).as_quat() * -1.0))  # other sign
    np.testing.assert_array_equal(backend.to_numpy(R.approx_equal(R2)), s.approx_equal(small * s))
    np.testing.assert_array_equal(
        backend.to_numpy(R.approx_equal(R2, atol=1e-7, degrees=True)),
        s.approx_equal(small * s, atol=1e-7, degrees=True),
    )


@pytest.mark.parametrize("regime", REGIMES)
def test_mrp_and_power_like_scipy(backend, regime):
    q = regime_quats(regime, 2000, seed=31)
    s, R = S.from_quat(q), Rotor.from_quat(backend.asarray(q))
    np.testing.assert_allclose(backend.to_numpy(R.as_mrp()), s.as_mrp(), atol=2e-15)
    ok, err = same_up_to_sign(
        backend.to_numpy(Rotor.from_mrp(backend.asarray(s.as_mrp())).as_quat()), q, 2e-15
    )
    assert ok, err
    for n in (0, 1, -1, 2, 0.5, -2.5, 3.0):
        ok, err = same_up_to_sign(backend.to_numpy((R**n).as_quat()), (s**n).as_quat(), 1e-14)
        assert ok, (n, err)
    assert (R ** backend.asarray([0.5])).shape == R.shape
    with pytest.raises(ShapeError, match="n: expected a scalar exponent"):
        R ** np.array([1.0, 2.0])


def test_between_and_reflections(backend):
    rng = np.random.default_rng(21)
    a = rng.normal(size=(1000, 3)) * rng.uniform(0.1, 10, (1000, 1))
    b = rng.normal(size=(1000, 3))
    b[:5] = -a[:5] * 3.0  # antiparallel
    b[5:10] = a[5:10] * 2.0  # parallel
    R = Rotor.between(backend.asarray(a), backend.asarray(b))
    np.testing.assert_allclose(
        backend.to_numpy(R.apply(backend.asarray(unit(a)))), unit(b), atol=1e-14
    )
    # shortest arc: the angle equals the angle between a and b
    ang = np.arccos(np.clip(np.sum(unit(a) * unit(b), -1), -1, 1))
    np.testing.assert_allclose(backend.to_numpy(R.magnitude()), ang, atol=2e-7)
    np.testing.assert_allclose(
        backend.to_numpy(R.magnitude())[:10], [np.pi] * 5 + [0.0] * 5, atol=1e-15
    )
    # antiparallel axis: perpendicular to a, deterministic a x e_k (k = argmin |a_k|)
    axis = -backend.to_numpy(R.bivector)[:5]
    k = np.argmin(np.abs(a[:5]), axis=1)
    np.testing.assert_allclose(axis, unit(np.cross(unit(a[:5]), np.eye(3)[k])), atol=1e-15)
    # from_reflections: m n applied = reflect in n, then in m
    m, n = unit(rng.normal(size=(100, 3))), rng.normal(size=(100, 3)) * 3.0
    v = rng.normal(size=(100, 3))
    Rr = Rotor.from_reflections(backend.asarray(m), backend.asarray(n))
    np.testing.assert_allclose(
        backend.to_numpy(Rr.apply(backend.asarray(v))), reflect(reflect(v, n), m), atol=1e-13
    )
    # components are the normalised geometric product m n = m.n + I (m x n)
    mn = np.linalg.norm(m, axis=1) * np.linalg.norm(n, axis=1)
    expect = np.concatenate([np.sum(m * n, axis=1)[:, None], np.cross(m, n)], axis=1) / mn[:, None]
    np.testing.assert_allclose(backend.to_numpy(Rr.components), expect, atol=1e-15)
    with pytest.raises(NotUnitError, match="a: zero-length vector"):
        Rotor.between(backend.asarray([[0.0, 0, 0]]), backend.asarray([[1.0, 0, 0]]))
    with pytest.raises(NotUnitError, match="n: zero-length vector"):
        Rotor.from_reflections(backend.asarray([1.0, 0, 0]), backend.asarray([0.0, 0, 0]))


# ------------------------------------------------------------------ hypothesis: batch shapes
batch_shapes = st.lists(st.integers(1, 3), min_size=0, max_size=3).map(tuple)


@needs_scipy_117
@settings(max_examples=25, deadline=None)
@given(shape=batch_shapes, seed=st.integers(0, 2**31 - 1), regime=st.sampled_from(REGIMES))
def test_batch_shapes_hypothesis(shape, seed, regime):
    n = int(np.prod(shape)) if shape else 1
    q = regime_quats(regime, n, seed=seed).reshape(shape + (4,))
    v = np.random.default_rng(seed).normal(size=shape + (3,))
    R, s = Rotor.from_quat(q), S.from_quat(q)
    assert R.shape == shape and R.single == (shape == ())
    assert R.as_matrix().shape == shape + (3, 3)
    np.testing.assert_allclose(R.as_matrix(), s.as_matrix(), atol=2e-15)
    np.testing.assert_allclose(R.apply(v), s.apply(v), atol=1e-14)
    np.testing.assert_allclose(R.as_rotvec(), s.as_rotvec(), atol=4e-15)
    assert log(R).shape == shape + (3,) and exp(log(R)).shape == shape
    assert Rotor.from_matrix(s.as_matrix()).shape == shape
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        eul = s.as_euler("zyx")
    assert Rotor.from_euler("zyx", eul).shape == shape
    np.testing.assert_allclose(
        np.abs(np.sum(Rotor.from_euler("zyx", eul).components * R.components, -1)), 1.0, atol=1e-12
    )
    # broadcasting a (2, 1)-batch of rotors against the vectors
    R1 = Rotor.random(2, rng=seed % 1000)[(slice(None),) + (None,) * len(shape)]
    assert R1.apply(v).shape == (2,) + shape + (3,)
    assert (R1 * R).shape == (2,) + shape
    # torch parity
    if torch is not None:
        Rt = Rotor.from_quat(torch.as_tensor(q))
        assert isinstance(Rt.as_matrix(), torch.Tensor)
        np.testing.assert_allclose(Rt.apply(torch.as_tensor(v)).numpy(), R.apply(v), atol=1e-15)
        np.testing.assert_allclose(log(Rt).numpy(), log(R), atol=1e-15)


def test_broadcasting(backend):
    R = Rotor.from_quat(backend.asarray(regime_quats("uniform", 6, seed=1).reshape(2, 1, 3, 4)))
    v = backend.asarray(np.ones((4, 1, 3)))
    assert tuple(R.apply(v).shape) == (2, 4, 3, 3)
    assert (
        R * Rotor.from_quat(backend.asarray(regime_quats("uniform", 4, seed=2).reshape(4, 1, 4)))
    ).shape == (2, 4, 3)
    with pytest.raises(
        ShapeError, match=r"batch shapes do not broadcast: rotor \(2, 1, 3\), vectors \(2, 2\)"
    ):
        R.apply(backend.asarray(np.ones((2, 2, 3))))
    with pytest.raises(ShapeError, match="batch shapes do not broadcast: self"):
        R * Rotor.identity(5)
    # single rotor on many vectors and many rotors on one vector
    Rs = Rotor.random(rng=0)
    w = np.random.default_rng(0).normal(size=(50_000, 3))  # large: the blocked numpy path
    np.testing.assert_allclose(
        backend.to_numpy(Rs.apply(backend.asarray(w))), S.random(rng=0).apply(w), atol=1e-14
    )
    Rm = Rotor.random(50_000, rng=1)
    np.testing.assert_allclose(Rm.apply(w[0]), S.random(50_000, rng=1).apply(w[0]), atol=1e-14)


# ------------------------------------------------------------------ numpy / torch parity
@pytest.mark.skipif(torch is None, reason="torch not installed")
def test_torch_parity_and_float32():
    q = regime_quats("uniform", 3000, seed=5)
    v = np.random.default_rng(0).normal(size=(3000, 3))
    Rn, Rt = Rotor.from_quat(q), Rotor.from_quat(torch.as_tensor(q))
    pairs = [
        (Rn.as_matrix(), Rt.as_matrix()),
        (Rn.apply(v), Rt.apply(torch.as_tensor(v))),
        (Rn.as_rotvec(), Rt.as_rotvec()),
        (Rn.as_euler("xyz"), Rt.as_euler("xyz")),
        (log(Rn), log(Rt)),
        (Rn.magnitude(), Rt.magnitude()),
        (
            Rotor.from_matrix(Rn.as_matrix()).components,
            Rotor.from_matrix(Rt.as_matrix()).components,
        ),
    ]
    for a, b in pairs:
        assert isinstance(b, torch.Tensor) and b.dtype == torch.float64
        np.testing.assert_allclose(b.numpy(), a, atol=1e-14)
    R32 = Rotor.from_quat(torch.as_tensor(q, dtype=torch.float32))
    for name, out in [
        ("matrix", R32.as_matrix()),
        ("rotvec", R32.as_rotvec()),
        ("apply", R32.apply(torch.as_tensor(v, dtype=torch.float32))),
    ]:
        assert out.dtype == torch.float32, name
    np.testing.assert_allclose(R32.as_matrix().numpy(), Rn.as_matrix(), atol=2e-6)
    np.testing.assert_allclose(R32.as_rotvec().numpy(), Rn.as_rotvec(), atol=2e-5)
    np.testing.assert_allclose(exp(log(R32)).components.numpy(), R32.components.numpy(), atol=1e-6)
    tiny = torch.tensor([[1e-20, 0, 0], [0, 0, 0], [1e-3, -2e-3, 0]], dtype=torch.float32)
    Rt = Rotor.from_rotvec(tiny)
    assert torch.isfinite(Rt.components).all() and Rt.components.dtype == torch.float32
    np.testing.assert_allclose(Rt.as_rotvec().numpy(), tiny.numpy(), rtol=1e-5, atol=1e-30)
    ok, err = same_up_to_sign(
        Rotor.from_matrix(R32.as_matrix()).components.numpy(), Rn.components, 2e-6
    )
    assert ok, err
    # mixed numpy rotor / torch vectors -> torch
    assert isinstance(Rn.apply(torch.as_tensor(v)), torch.Tensor)


# ------------------------------------------------------------------ gradients
@pytest.mark.skipif(torch is None, reason="torch not installed")
@pytest.mark.parametrize("where", ["identity", "pi"])
def test_gradcheck(where):
    from torch.autograd import gradcheck

    dt = torch.float64
    n = torch.tensor([0.36, -0.48, 0.8], dtype=dt)
    if where == "identity":
        comps = torch.tensor([1.0, 0, 0, 0], dtype=dt)
        rotvec = torch.zeros(3, dtype=dt)
        near = torch.tensor([1.0, 1e-7, -2e-7, 0.0], dtype=dt)
    else:
        comps = torch.cat([torch.zeros(1, dtype=dt), -n])
        rotvec = np.pi * n
        near = torch.cat(
            [torch.tensor([np.sin(5e-4)], dtype=dt), -np.cos(5e-4) * n]
        )  # angle pi - 1e-3
    v = torch.tensor([[0.3, -1.2, 0.5], [1.0, 2.0, -0.4]], dtype=dt)
    M = Rotor(comps).as_matrix().detach()
    assert gradcheck(
        lambda c, x: Rotor(c).apply(x), (comps.clone().requires_grad_(), v.clone().requires_grad_())
    )
    assert gradcheck(lambda c: Rotor(c).as_matrix(), (comps.clone().requires_grad_(),))
    assert gradcheck(lambda r: Rotor.from_rotvec(r).components, (rotvec.clone().requires_grad_(),))
    assert gradcheck(lambda b: exp(b).components, ((-rotvec / 2).clone().requires_grad_(),))
    assert gradcheck(lambda c: log(Rotor(c)), (comps.clone().requires_grad_(),))
    assert gradcheck(lambda c: Rotor(c).as_rotvec(), (near.clone().requires_grad_(),))

    def outer(m):  # sign-invariant function of the rotor
        c = Rotor.from_matrix(m).components
        return c[..., :, None] * c[..., None, :]

    assert gradcheck(outer, (M.clone().requires_grad_(),), atol=1e-6)
    if where == "identity":  # exact values and Jacobians at the identity
        z = torch.zeros(3, dtype=dt, requires_grad=True)
        assert torch.equal(exp(z).components.detach(), torch.tensor([1.0, 0, 0, 0], dtype=dt))
        J = torch.autograd.functional.jacobian(lambda b: exp(b).components, z)
        assert torch.equal(J, torch.cat([torch.zeros(1, 3, dtype=dt), torch.eye(3, dtype=dt)]))
        Jl = torch.autograd.functional.jacobian(lambda c: log(Rotor(c)), comps)
        assert torch.equal(Jl, torch.cat([torch.zeros(3, 1, dtype=dt), torch.eye(3, dtype=dt)], 1))
        assert torch.equal(log(Rotor(comps)), torch.zeros(3, dtype=dt))
        c = comps.clone().requires_grad_()
        (g,) = torch.autograd.grad(Rotor(c).magnitude(), c)
        assert torch.equal(g, torch.zeros(4, dtype=dt)) and Rotor(c).magnitude().item() == 0.0
    # exactly at the point: finite gradients of as_rotvec and log
    for f in (
        lambda c: Rotor(c).as_rotvec(),
        lambda c: log(Rotor(c)),
        lambda c: Rotor(c).magnitude() if where == "pi" else Rotor(c).as_rotvec(),
    ):
        c = comps.clone().requires_grad_()
        (g,) = torch.autograd.grad(f(c).sum(), c)
        assert torch.isfinite(g).all()


# ------------------------------------------------------------------ errors
def test_errors(backend):
    A = backend.asarray
    with pytest.raises(ShapeError, match=r"quat: expected shape \(\.\.\., 4\), got \(3,\)"):
        Rotor.from_quat(A([1.0, 0, 0]))
    with pytest.raises(NotUnitError, match=r"quat: found a zero-norm quaternion at index \(1,\)"):
        Rotor.from_quat(A([[0, 0, 0, 1.0], [0, 0, 0, 0]]))
    with pytest.raises(NonFiniteError, match="quat: contains NaN or infinity"):
        Rotor.from_quat(A([0, np.nan, 0, 1.0]))
    with pytest.raises(NonFiniteError, match="quat: contains NaN or infinity"):
        Rotor.from_quat(A([0, np.inf, 0, 1.0]))
    with pytest.raises(ShapeError, match=r"matrix: expected shape \(\.\.\., 3, 3\), got \(3, 4\)"):
        Rotor.from_matrix(A(np.zeros((3, 4))))
    with pytest.raises(NotUnitError, match=r"matrix: non-positive determinant .* at index \(1,\)"):
        Rotor.from_matrix(A(np.stack([np.eye(3), np.diag([1.0, 1, -1])])))
    with pytest.raises(NonFiniteError, match="matrix: contains NaN"):
        Rotor.from_matrix(A(np.full((3, 3), np.nan)))
    with pytest.raises(ShapeError, match=r"rotvec: expected shape \(\.\.\., 3\), got \(2, 4\)"):
        Rotor.from_rotvec(A(np.zeros((2, 4))))
    with pytest.raises(NonFiniteError, match="rotvec"):
        Rotor.from_rotvec(A([np.inf, 0, 0]))
    with pytest.raises(OptionError, match="seq: expected axes all from 'xyz'"):
        Rotor.from_euler("xYz", A([0.1, 0.2, 0.3]))
    with pytest.raises(OptionError, match="seq: consecutive axes must differ"):
        Rotor.from_euler("xxz", A([0.1, 0.2, 0.3]))
    with pytest.raises(OptionError, match="seq: expected 3 axes, got 'xy'"):
        Rotor.identity().as_euler("xy")
    with pytest.raises(OptionError, match="seq: expected a string"):
        Rotor.identity().as_euler(3)
    with pytest.raises(OptionError, match="seq: expected 1 to 3 axes"):
        Rotor.from_euler("xyzx", A([0.1, 0.2, 0.3, 0.4]))
    with pytest.raises(
        ShapeError, match=r"angles: expected shape \(\.\.\., 3\) for seq 'xyz', got \(2,\)"
    ):
        Rotor.from_euler("xyz", A([0.1, 0.2]))
    with pytest.raises(ShapeError, match=r"vectors: expected shape \(\.\.\., 3\), got \(4,\)"):
        Rotor.identity().apply(A([1.0, 2, 3, 4]))
    with pytest.raises(NonFiniteError, match="vectors"):
        Rotor.identity().apply(A([1.0, np.nan, 3]))
    with pytest.raises(ShapeError, match=r"R: expected shape \(\.\.\., 4\)"):
        log(A([1.0, 0, 0]))
    with pytest.raises(ShapeError, match=r"B: expected shape \(\.\.\., 3\)"):
        exp(A([1.0, 0, 0, 0]))
    with pytest.raises(DTypeError, match="B: expected a bivector, got a Rotor"):
        exp(Rotor.identity())
    with pytest.raises(DTypeError, match="quat: expected real numbers"):
        Rotor.from_quat(np.array([1j, 0, 0, 1]))
    with pytest.raises(DTypeError, match="other: expected a Rotor"):
        Rotor.identity().approx_equal(np.zeros(4))
    with pytest.raises(OptionError, match="give num or shape"):
        Rotor.identity(2, shape=(2,))


def test_rotor_angle_between_helper_agrees():
    q = regime_quats("uniform", 100, seed=1)
    R = Rotor.from_quat(q)
    assert rotor_angle_between(R.components, -R.components).max() < 1e-7
    assert isinstance(Backend("numpy").asarray(q), np.ndarray)


# ------------------------------------------------------------------ issues 11 / 12
def test_construction_validates_and_normalises(backend):
    c = backend.asarray([[2.0, 0.0, 0.0, 2.0], [0.3, -0.1, 0.2, 0.5]])
    R = Rotor(c)
    np.testing.assert_allclose(np.linalg.norm(backend.to_numpy(R.components), axis=-1), 1.0,
                               rtol=1e-15)
    v = np.array([[0.3, -1.0, 2.0]] * 2)
    # every method sees the same unit rotor: apply == matrix @ v == scipy
    np.testing.assert_allclose(backend.to_numpy(R.apply(backend.asarray(v))),
                               np.einsum("nij,nj->ni", backend.to_numpy(R.as_matrix()), v),
                               atol=1e-14)
    sc = S.from_quat(R.as_quat() if backend.name == "numpy" else backend.to_numpy(R.as_quat()))
    np.testing.assert_allclose(backend.to_numpy(R.apply(backend.asarray(v))), sc.apply(v),
                               atol=1e-14)
    # already-unit components pass unchanged (exact round trips survive)
    u = Rotor.random(50, rng=0).components
    np.testing.assert_array_equal(Rotor(u).components, u)
    # huge and tiny finite components: rescaled, not overflowed
    np.testing.assert_allclose(Rotor(np.array([1e300, 0, 0, 1e300])).components,
                               [2**-0.5, 0, 0, 2**-0.5], rtol=1e-15)
    np.testing.assert_allclose(Rotor(np.array([1e-300, 0, 0, 0])).components, [1, 0, 0, 0])
    with pytest.raises(NonFiniteError, match="components"):
        Rotor(backend.asarray([np.nan, 0.0, 0.0, 0.0]))
    with pytest.raises(NotUnitError, match="components: zero rotor"):
        Rotor(backend.asarray([[1.0, 0, 0, 0], [0.0, 0, 0, 0]]))
    with pytest.raises(ShapeError, match="components"):
        Rotor(backend.asarray([1.0, 0, 0]))


def test_multiplication_stability():
    """scipy's test_multiplication_stability: 50 rounds of rs = rs * r * rs."""
    qs = Rotor.random(10, rng=0)
    rs = Rotor.from_rotvec(np.random.default_rng(1).normal(size=(10, 3)) * 0.5)
    for _ in range(50):
        rs = rs * qs * rs
    np.testing.assert_allclose(np.linalg.norm(rs.components, axis=1), 1.0, atol=1e-14)


def test_malformed_inputs_typed_errors():
    R = Rotor.from_rotvec([0.1, 0.2, 0.3])
    with pytest.raises(NonFiniteError, match="^n:"):
        R ** np.nan
    with pytest.raises(NonFiniteError, match="^n:"):
        R ** np.inf
    with pytest.raises(NotImplementedError):
        pow(R, 1, 1)
    with pytest.raises(OptionError, match="weights: all zero"):
        Rotor.random(5, rng=0).mean(np.zeros(5))
    with pytest.raises(NonFiniteError, match="weights"):
        Rotor.random(5, rng=0).mean(np.array([1.0, np.inf, 1, 1, 1]))
    # huge finite weights are fine (normalised before the eigenproblem)
    m = Rotor.random(5, rng=0).mean(np.array([1e300, 1e300, 1, 1, 1]))
    assert np.isfinite(m.components).all()
    for bad in (2.5, True, -1, "3"):
        with pytest.raises(ShapeError):
            Rotor.identity(bad)
        with pytest.raises(ShapeError):
            Rotor.random(shape=bad)
    with pytest.raises(OptionError, match="atol"):
        R.approx_equal(R, atol=np.nan)
    with pytest.raises(OptionError, match="atol"):
        R.approx_equal(R, atol=-1.0)
    with pytest.warns(UserWarning, match="atol must be set"):
        R.approx_equal(R, degrees=True)
    with pytest.raises(NotUnitError, match="R: zero rotor"):
        log(np.zeros(4))
    with pytest.raises(NonFiniteError, match="^R:"):
        log(np.array([np.nan, 0, 0, 0]))
    # scipy returns the identity for a scaled identity: normalise the scale first
    np.testing.assert_allclose(Rotor.from_matrix(np.eye(3) * 1e100).components, [1, 0, 0, 0])
    np.testing.assert_allclose(Rotor.from_matrix(np.eye(3) * 1e-200).components, [1, 0, 0, 0])
    M0 = S.random(4, rng=3).as_matrix()
    M = M0 * np.array([1e150, 1e-150, 3.0, 1.0])[:, None, None]
    np.testing.assert_allclose(Rotor.from_matrix(M).as_matrix(), M0, atol=1e-14)


@needs_scipy_117
def test_scipy_divergences_fixed():
    assert bool(Rotor.identity()) and bool(Rotor.random(0, rng=0))
    m = Rotor.from_rotvec([0.0, 0.0, 0.3]).magnitude()
    assert isinstance(m, np.floating) and not isinstance(m, np.ndarray)
    assert isinstance(Rotor.identity().approx_equal(Rotor.identity()), np.bool_)
    r = Rotor.random(3, rng=0)
    c = Rotor.concatenate(r)
    assert c is not r and np.array_equal(c.components, r.components)
    np.testing.assert_array_equal(Rotor.random(3, random_state=4).components,
                                  Rotor.random(3, rng=4).components)
    # mean over axes, against scipy
    q = S.random(12, rng=5).as_quat().reshape(3, 4, 4)
    ours = Rotor.from_quat(q).mean(axis=1)
    theirs = S.from_quat(q).mean(axis=1)
    assert rotor_angle_between(ours.components, Rotor.from_quat(theirs.as_quat()).components).max() < 1e-12
    # from_matrix(assume_valid=True) skips the projection
    M = S.random(5, rng=6).as_matrix()
    np.testing.assert_allclose(Rotor.from_matrix(M, assume_valid=True).as_matrix(), M, atol=1e-15)
    # align_vectors: scipy's direction (b onto a) and values
    rng = np.random.default_rng(7)
    b = rng.normal(size=(10, 3))
    a = S.random(rng=8).apply(b) + 0.01 * rng.normal(size=(10, 3))
    w = rng.uniform(size=10)
    ours, rssd, sens = Rotor.align_vectors(a, b, w, return_sensitivity=True)
    theirs, trssd, tsens = S.align_vectors(a, b, w, return_sensitivity=True)
    np.testing.assert_allclose(ours.as_quat(), theirs.as_quat(), atol=1e-12)
    np.testing.assert_allclose([rssd], [trssd], rtol=1e-10)
    np.testing.assert_allclose(sens, tsens, rtol=1e-9)
    import gavision as gv

    est = gv.estimate_rotation(b, a, w)
    assert rotor_angle_between(est.rotor.components, ours.components) < 1e-10
    # groups and reduce against scipy
    for g in ("I", "O", "T", "C5", "D4"):
        G = Rotor.create_group(g)
        Gs = S.create_group(g)
        assert len(G) == len(Gs)
        d = rotor_angle_between(G.components[:, None], Rotor.from_quat(Gs.as_quat())[None].components)
        assert np.all(np.sort(d, axis=1)[:, 0] < 1e-12)
    G = Rotor.create_group("O")
    p = Rotor.random(20, rng=9)
    red, li, ri = p.reduce(G, G, return_indices=True)
    sred, sli, sri = S.from_quat(p.as_quat()).reduce(S.create_group("O"), S.create_group("O"),
                                                     return_indices=True)
    np.testing.assert_allclose(red.magnitude(), sred.magnitude(), atol=1e-12)


def test_algebra_rotor_import_direction():
    """algebra sits below rotor: rotor imports algebra, never the other way (issue 10)."""
    import ast
    import pathlib

    import gavision.rotor as rot

    tree = ast.parse(pathlib.Path(rot.__file__).read_text())
    top = {n.module for n in tree.body if isinstance(n, ast.ImportFrom)}
    assert "algebra" in top
    nested = [n for f in ast.walk(tree) if isinstance(f, ast.FunctionDef)
              for n in ast.walk(f) if isinstance(n, (ast.Import, ast.ImportFrom))]
    assert not nested, [ast.dump(n) for n in nested]
