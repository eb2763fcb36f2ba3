"""Tests of gavision.interpolate against scipy (Slerp, RotationSpline, CubicSpline),
finite differences and the Lie-path identity, on numpy and torch."""

from __future__ import annotations

import functools
import zlib

import numpy as np
import pytest
from conftest import rotor_angle_between
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.interpolate import CubicSpline
from scipy.spatial.transform import Rotation as SciRot
from scipy.spatial.transform import RotationSpline as SciSpline
from scipy.spatial.transform import Slerp as SciSlerp

from gavision import OptionError, Rotor, ShapeError
from gavision.errors import DTypeError
from gavision.interpolate import PoseSpline, RotorSpline, Slerp, lie_path, midpoint, slerp

N_ORACLE = 10_000


REGIMES = ["uniform", "near_identity", "near_pi", "exact_pi"]


def _rotor(backend, sci: SciRot) -> Rotor:
    return Rotor(backend.asarray(Rotor.from_quat(sci.as_quat()).components))


def _unit(rng, n):
    v = rng.normal(size=(n, 3))
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _pairs(regime: str, rng, n: int = N_ORACLE) -> tuple[SciRot, SciRot]:
    """Key pairs whose relative rotation angle lies in the regime."""
    a = SciRot.random(n, rng=rng)
    axis = _unit(rng, n)
    if regime == "uniform":
        return a, SciRot.random(n, rng=rng)
    if regime == "near_identity":
        ang = 10.0 ** rng.uniform(-9, -3, n)
    elif regime == "near_pi":
        ang = np.pi - 10.0 ** rng.uniform(-9, -3, n)
    else:
        ang = np.full(n, np.pi)
    return a, a * SciRot.from_rotvec(ang[:, None] * axis)


def _sci_slerp(a: SciRot, b: SciRot, t: np.ndarray, rotvec: np.ndarray | None = None) -> SciRot:
    """scipy's Slerp formula, vectorised over pairs: a * exp(t log(a^-1 b))."""
    rv = (a.inv() * b).as_rotvec() if rotvec is None else rotvec
    return a * SciRot.from_rotvec(t[:, None] * rv)


# ---------------------------------------------------------------------------
# slerp
# ---------------------------------------------------------------------------
@pytest.mark.parametrize("regime", REGIMES)
def test_slerp_against_scipy(backend, regime):
    rng = np.random.default_rng(zlib.crc32(regime.encode()))  # str hash() is salted per process
    a, b = _pairs(regime, rng)
    t = rng.uniform(-0.25, 1.25, N_ORACLE)
    t[:8] = [0.0, 1.0, 0.5, 0.0, 1.0, 0.5, 1e-12, 1 - 1e-12]
    ra, rb = _rotor(backend, a), _rotor(backend, b)
    out = slerp(ra, rb, backend.asarray(t))
    mine_rv = backend.to_numpy((ra.inv() * rb).as_rotvec())
    sci_rv = (a.inv() * b).as_rotvec()
    same_arc = np.all(np.abs(mine_rv - sci_rv) < 1e-6, axis=-1)
    if regime == "exact_pi":
        # both arcs are shortest; round-off in R~0 R1 picks one. Where scipy's pick is
        # the same (most cases) the results must agree; elsewhere we must follow ours.
        assert same_arc.mean() > 0.9
        np.testing.assert_allclose(np.linalg.norm(mine_rv, axis=-1), np.pi, atol=1e-7)
    else:
        assert same_arc.all()
    ref = _sci_slerp(a, b, t, np.where(same_arc[:, None], sci_rv, mine_rv))
    err = rotor_angle_between(out.components, Rotor.from_quat(ref.as_quat()).components)
    assert err.max() < 1e-12
    # the angle travelled is t * angle(R0, R1) (shortest arc)
    total = rotor_angle_between(ra.components, rb.components)
    went = rotor_angle_between(ra.components, out.components)
    tt = np.clip(np.abs(t), 0, 1)
    inside = (t >= 0) & (t <= 1)
    np.testing.assert_allclose(went[inside], (tt * total)[inside], atol=1e-9)


def test_slerp_identical_endpoints_exact(backend):
    r = _rotor(backend, SciRot.random(100, rng=3))
    out = slerp(r, r, backend.asarray(np.linspace(-1, 2, 100)))
    np.testing.assert_allclose(backend.to_numpy(out.components),
                               backend.to_numpy(r.components), atol=2e-16)


def test_slerp_sign_of_input_irrelevant(backend):
    rng = np.random.default_rng(5)
    a, b = _pairs("uniform", rng, 500)
    ra, rb = _rotor(backend, a), _rotor(backend, b)
    t = backend.asarray(rng.uniform(0, 1, 500))
    neg = Rotor(-rb.components)
    err = rotor_angle_between(slerp(ra, rb, t).components, slerp(ra, neg, t).components)
    assert err.max() < 1e-13


def test_slerp_broadcasting_and_outer(backend):
    rng = np.random.default_rng(7)
    a = _rotor(backend, SciRot.random(4, rng=rng))
    b = _rotor(backend, SciRot.random(4, rng=rng))
    t = backend.asarray(np.linspace(0, 1, 7))
    out = slerp(a, b, t, outer=True)
    assert out.shape == (7, 4)
    a2 = Rotor(a.components[None, :, :])
    b2 = Rotor(b.components[None, :, :])
    t2 = t[:, None]
    ref = slerp(a2, b2, t2)
    assert ref.shape == (7, 4)
    np.testing.assert_allclose(backend.to_numpy(out.components), backend.to_numpy(ref.components))
    with pytest.raises(ShapeError, match="t"):
        slerp(a, b, t)  # (4,) against (7,) do not broadcast
    with pytest.raises(DTypeError, match="r0"):
        slerp(backend.to_numpy(a.components), b, 0.5)


def test_lie_path_equals_slerp_and_midpoint(backend):
    rng = np.random.default_rng(11)
    for regime in REGIMES:
        a, b = _pairs(regime, rng, 2000)
        ra, rb = _rotor(backend, a), _rotor(backend, b)
        t = backend.asarray(rng.uniform(-0.5, 1.5, 2000))
        s = slerp(ra, rb, t)
        lp = lie_path(ra, rb, t)
        assert rotor_angle_between(s.components, lp.components).max() < 1e-13
        mp = midpoint(ra, rb)
        half = slerp(ra, rb, 0.5)
        assert rotor_angle_between(mp.components, half.components).max() < 1e-13
        n = np.linalg.norm(backend.to_numpy(mp.components), axis=-1)
        np.testing.assert_allclose(n, 1.0, atol=1e-15)


@settings(max_examples=25, deadline=None)
@given(
    shape0=st.lists(st.integers(1, 3), min_size=0, max_size=3),
    drop=st.integers(0, 3),
    tdim=st.integers(0, 2),
    seed=st.integers(0, 2**31 - 1),
)
def test_slerp_batch_shapes_hypothesis(shape0, drop, tdim, seed):
    rng = np.random.default_rng(seed)
    s0 = tuple(shape0)
    s1 = s0[min(drop, len(s0)):]  # suffix broadcasts against s0
    st_ = s0[len(s0) - min(tdim, len(s0)):] if s0 else ()
    n0 = int(np.prod(s0)) if s0 else 1
    n1 = int(np.prod(s1)) if s1 else 1
    q0 = SciRot.random(n0, rng=rng).as_quat().reshape(s0 + (4,))
    q1 = SciRot.random(n1, rng=rng).as_quat().reshape(s1 + (4,))
    t = rng.uniform(0, 1, st_)
    out = slerp(Rotor.from_quat(q0), Rotor.from_quat(q1), t)
    assert out.shape == np.broadcast_shapes(s0, s1, st_)
    qb0 = np.broadcast_to(q0, out.shape + (4,)).reshape(-1, 4)
    qb1 = np.broadcast_to(q1, out.shape + (4,)).reshape(-1, 4)
    tb = np.broadcast_to(t, out.shape).reshape(-1)
    ref = _sci_slerp(SciRot.from_quat(qb0), SciRot.from_quat(qb1), tb)
    err = rotor_angle_between(out.components.reshape(-1, 4),
                              Rotor.from_quat(ref.as_quat()).components)
    assert err.max() < 1e-12


def test_slerp_float32_torch():
    torch = pytest.importorskip("torch")
    rng = np.random.default_rng(2)
    a, b = _pairs("uniform", rng, 1000)
    ra = Rotor(torch.as_tensor(Rotor.from_quat(a.as_quat()).components, dtype=torch.float32))
    rb = Rotor(torch.as_tensor(Rotor.from_quat(b.as_quat()).components, dtype=torch.float32))
    t = torch.as_tensor(rng.uniform(0, 1, 1000), dtype=torch.float32)
    out = slerp(ra, rb, t)
    assert out.components.dtype == torch.float32
    ref = _sci_slerp(a, b, t.double().numpy())
    err = rotor_angle_between(out.components, Rotor.from_quat(ref.as_quat()).components)
    assert err.max() < 2e-6


def test_slerp_gradcheck_identical_and_near_pi():
    torch = pytest.importorskip("torch")
    rng = np.random.default_rng(4)
    base = torch.as_tensor(Rotor.from_quat(SciRot.random(3, rng=rng).as_quat()).components)

    def f(c0, c1, t):
        return slerp(Rotor(c0), Rotor(c1), t).components

    t = torch.tensor([0.0, 0.3, 1.0], dtype=torch.float64, requires_grad=True)
    # identical endpoints (relative rotor exactly 1): gradients finite and correct
    c0 = base.clone().requires_grad_(True)
    c1 = base.clone().requires_grad_(True)
    assert torch.autograd.gradcheck(f, (c0, c1, t), eps=1e-7, atol=1e-6)
    out = f(c0, c1, t).sum()
    grads = torch.autograd.grad(out, (c0, c1, t))
    assert all(torch.isfinite(g).all() for g in grads)
    # endpoints 1e-3 rad short of pi (the sign alignment is smooth there)
    turn = torch.as_tensor(Rotor.from_rotvec((np.pi - 1e-3) * _unit(rng, 3)).components)
    c1 = torch.stack([torch.as_tensor(
        (Rotor(base[i]) * Rotor(turn[i])).components) for i in range(3)]).requires_grad_(True)
    assert torch.autograd.gradcheck(f, (c0, c1, t), eps=1e-7, atol=1e-6)
    # exactly pi apart: the path is defined; its derivative in t is finite and exact
    half_turn = torch.as_tensor(Rotor.from_rotvec(np.pi * _unit(rng, 3)).components)
    c1 = (Rotor(base) * Rotor(half_turn)).components.detach()
    tt = torch.tensor([0.2, 0.5, 0.9], dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda t_: f(base, c1, t_), (tt,), eps=1e-7, atol=1e-6)


# ---------------------------------------------------------------------------
# Slerp object
# ---------------------------------------------------------------------------
@pytest.mark.parametrize("regime", REGIMES)
def test_slerp_object_against_scipy(backend, regime):
    rng = np.random.default_rng(100 + REGIMES.index(regime))
    n = N_ORACLE
    times = np.cumsum(rng.uniform(0.1, 1.0, n))
    keys = SciRot.from_quat(_spline_keys(regime, rng, 1, n)[0])
    ref_obj = SciSlerp(times, keys)
    tq = rng.uniform(times[0], times[-1], 2 * n)
    tq[:4] = [times[0], times[-1], times[1], times[n // 2]]
    mine = Slerp(backend.asarray(times), _rotor(backend, keys))(backend.asarray(tq))
    assert mine.shape == (2 * n,)
    sci_rv = (keys[:-1].inv() * keys[1:]).as_rotvec()
    rk = _rotor(backend, keys)
    mine_rv = backend.to_numpy((Rotor(rk.components[:-1]).inv() * Rotor(rk.components[1:]))
                               .as_rotvec())
    same = np.all(np.abs(mine_rv - sci_rv) < 1e-6, axis=-1)
    idx = np.clip(np.searchsorted(times, tq) - 1, 0, n - 2)
    ok = same[idx]
    if regime != "exact_pi":
        assert ok.all()
    ref = ref_obj(tq[ok])
    err = rotor_angle_between(backend.to_numpy(mine.components)[ok],
                              Rotor.from_quat(ref.as_quat()).components)
    assert err.max() < 1e-12
    with pytest.raises(OptionError, match="within the range"):
        Slerp(times, Rotor.from_quat(keys.as_quat()))(times[-1] + 1e-9)
    with pytest.raises(ValueError):  # OptionError is a ValueError, like scipy's
        Slerp(times, Rotor.from_quat(keys.as_quat()))(backend.asarray([times[0] - 1.0]))


def test_slerp_object_batched_and_scalar(backend):
    rng = np.random.default_rng(8)
    times = np.array([0.0, 0.5, 2.0, 3.0])
    q = SciRot.random(12, rng=rng).as_quat().reshape(3, 4, 4)
    obj = Slerp(backend.asarray(times), Rotor(backend.asarray(Rotor.from_quat(q).components)))
    tq = rng.uniform(0, 3, (2, 5))
    out = obj(backend.asarray(tq))
    assert out.shape == (3, 2, 5)
    scalar = obj(1.25)
    assert scalar.shape == (3,)
    for i in range(3):
        ref = SciSlerp(times, SciRot.from_quat(q[i]))(tq.ravel())
        err = rotor_angle_between(backend.to_numpy(out.components[i]).reshape(-1, 4),
                                  Rotor.from_quat(ref.as_quat()).components)
        assert err.max() < 1e-13
        ref1 = SciSlerp(times, SciRot.from_quat(q[i]))(1.25)
        assert rotor_angle_between(backend.to_numpy(scalar.components[i]),
                                   Rotor.from_quat(ref1.as_quat()).components) < 1e-13


def test_keyed_structural_errors():
    r = Rotor.from_quat(SciRot.random(4, rng=1).as_quat())
    with pytest.raises(OptionError, match="increasing"):
        Slerp([0.0, 1.0, 1.0, 2.0], r)
    with pytest.raises(ShapeError, match="rotors"):
        Slerp([0.0, 1.0, 2.0], r)
    with pytest.raises(ShapeError, match="times"):
        RotorSpline([[0.0, 1.0, 2.0, 3.0]], r)
    with pytest.raises(ShapeError, match="at least 2"):
        Slerp([0.0], Rotor(r.components[:1]))
    with pytest.raises(OptionError, match="order"):
        RotorSpline([0.0, 1.0, 2.0, 3.0], r)(1.0, order=3)
    with pytest.raises(OptionError, match="translation"):
        PoseSpline([0.0, 1.0, 2.0, 3.0], r, np.zeros((4, 3)), translation="quintic")
    with pytest.raises(ShapeError, match="translations"):
        PoseSpline([0.0, 1.0, 2.0, 3.0], r, np.zeros((3, 3)))


# ---------------------------------------------------------------------------
# RotorSpline
# ---------------------------------------------------------------------------
def _spline_keys(regime: str, rng, batch: int, n: int) -> np.ndarray:
    """(batch, n, 4) xyzw keys whose consecutive relative angles lie in the regime."""
    first = SciRot.random(batch, rng=rng).as_matrix()
    if regime == "uniform":
        return SciRot.random(batch * n, rng=rng).as_quat().reshape(batch, n, 4)
    a, b = _pairs(regime, rng, batch * (n - 1))
    rel = (a.inv() * b).as_matrix().reshape(batch, n - 1, 3, 3)
    mats = [first]
    for k in range(n - 1):
        mats.append(np.matmul(mats[-1], rel[:, k]))
    m = np.stack(mats, axis=1)
    return SciRot.from_matrix(m.reshape(-1, 3, 3)).as_quat().reshape(batch, n, 4)


@functools.cache
def _spline_case(regime: str):
    """Keys (batch, n, 4), times, query times and scipy's RotationSpline values (cached:
    the same oracle serves both backends)."""
    rng = np.random.default_rng(200 + REGIMES.index(regime))
    batch, n = 100, 100  # 10^4 key rotors
    times = np.cumsum(rng.uniform(0.8, 1.2, n))
    q = _spline_keys(regime, rng, batch, n)
    if regime == "exact_pi":
        # keep the problems whose every segment takes scipy's arc (see slerp test)
        sci_rv = np.stack([(SciRot.from_quat(q[i, :-1]).inv() * SciRot.from_quat(q[i, 1:]))
                           .as_rotvec() for i in range(batch)])
        rk = Rotor.from_quat(q)
        mine_rv = (Rotor(rk.components[:, :-1]).inv() * Rotor(rk.components[:, 1:])).as_rotvec()
        same = np.all(np.abs(sci_rv - mine_rv) < 1e-6, axis=-1)  # (batch, n-1)
        assert same.mean() > 0.9
        # cut every problem at its first disagreeing segment: keep the first 30 keys of
        # the problems that agree on them
        keep = np.all(same[:, :29], axis=-1)
        assert keep.sum() >= 20
        q = q[keep][:, :30]
        times = times[:30]
    tq = np.concatenate([times, rng.uniform(times[0], times[-1], 200)])
    refs = [[], [], []]
    for i in range(q.shape[0]):
        sp = SciSpline(times, SciRot.from_quat(q[i]))
        refs[0].append(Rotor.from_quat(sp(tq).as_quat()).components)
        refs[1].append(sp(tq, 1))
        refs[2].append(sp(tq, 2))
    return q, times, tq, [np.stack(r) for r in refs]


@pytest.mark.parametrize("regime", REGIMES)
def test_rotor_spline_against_scipy(backend, regime):
    q, times, tq, refs = _spline_case(regime)
    spline = RotorSpline(backend.asarray(times), Rotor(backend.asarray(Rotor.from_quat(q).components)))
    if regime == "near_identity":  # large turns need more than scipy's 10 iterations
        assert bool(np.all(backend.to_numpy(spline.converged)))
    got = [backend.to_numpy(spline(backend.asarray(tq), order=o).components if o == 0
                            else spline(backend.asarray(tq), order=o)) for o in range(3)]
    worst = [rotor_angle_between(got[0], refs[0]).max()]
    for o in (1, 2):
        worst.append((np.abs(got[o] - refs[o]).max(axis=(-2, -1))
                      / (1 + np.abs(refs[o]).max(axis=(-2, -1)))).max())
    # scipy's closed-form k-factors cancel for small increments (see RotorSpline docs)
    tol = [1e-11, 1e-9, 1e-8] if regime != "near_identity" else [1e-11, 1e-7, 1e-6]
    assert all(w < t for w, t in zip(worst, tol)), worst


def _fd_rate(spline, t, h):
    """Body angular rate by central differences of the interpolant: -2 <R~ R'>_2."""
    rp = spline(t + h).components
    rm = spline(t - h).components
    r = spline(t).components
    rp = np.where(np.sum(rp * r, -1, keepdims=True) < 0, -rp, rp)
    rm = np.where(np.sum(rm * r, -1, keepdims=True) < 0, -rm, rm)
    d = (rp - rm) / (2 * h)
    rr = Rotor(r).inv().components
    from gavision.kernels import rotor as K

    return -2.0 * K.even_mul(rr, d)[..., 1:]


def test_rotor_spline_rates_against_finite_differences(backend):
    rng = np.random.default_rng(31)
    times = np.cumsum(rng.uniform(0.5, 1.5, 8))
    q = SciRot.random((20 * 8), rng=rng).as_quat().reshape(20, 8, 4)
    sp = RotorSpline(times, Rotor.from_quat(q), max_iter=200)
    assert np.all(sp.converged)
    tq = rng.uniform(times[0] + 1e-3, times[-1] - 1e-3, 50)
    h = 1e-5
    w_fd = _fd_rate(sp, tq, h)
    np.testing.assert_allclose(sp(tq, 1), w_fd, atol=1e-7 * (1 + np.abs(w_fd).max()))
    acc_fd = (sp(tq + h, 1) - sp(tq - h, 1)) / (2 * h)
    np.testing.assert_allclose(sp(tq, 2), acc_fd, atol=1e-5 * (1 + np.abs(acc_fd).max()))
    # C^2: rate and acceleration continuous across the keys
    for o in (1, 2):
        left = sp(times[1:-1] - 1e-9, o)
        right = sp(times[1:-1] + 1e-9, o)
        np.testing.assert_allclose(left, right, atol=1e-6 * (1 + np.abs(left).max()))
    # interpolates the keys (as rotations)
    assert rotor_angle_between(sp(times).components, Rotor.from_quat(q).components).max() < 1e-13
    # backend parity
    spb = RotorSpline(backend.asarray(times), Rotor(backend.asarray(Rotor.from_quat(q).components)),
                      max_iter=200)
    for o in range(3):
        a = spb(backend.asarray(tq), o)
        b = sp(tq, o)
        a = a.components if o == 0 else a
        b = b.components if o == 0 else b
        np.testing.assert_allclose(backend.to_numpy(a), b, atol=1e-12)


def test_rotor_spline_divergence_flagged():
    # uneven steps with large turns: scipy's fixed-point iteration blows up
    rng = np.random.default_rng(0)
    bad = None
    for s in range(200):
        times = np.sort(rng.uniform(0, 20, 20))
        keys = SciRot.random(20, rng=s)
        try:
            with np.errstate(all="ignore"):
                v = SciSpline(times, keys)(times, 1)
            if not np.all(np.isfinite(v)):
                raise ValueError
        except ValueError:
            bad = (times, keys)
            break
    assert bad is not None
    times, keys = bad
    good = SciRot.random(20, rng=1234)
    q = np.stack([keys.as_quat(), SciRot.from_rotvec(0.1 * np.ones((20, 3)) * np.arange(20)[:, None]
                                                     / 20).as_quat()])
    del good
    sp = RotorSpline(times, Rotor.from_quat(q))
    conv = np.asarray(sp.converged)
    assert conv.tolist() == [False, True]
    tq = np.linspace(times[0], times[-1], 200)
    for o in range(3):
        v = sp(tq, o)
        v = v.components if o == 0 else v
        assert np.all(np.isfinite(v))
    # the failed problem still interpolates its keys; the good one matches scipy alone
    assert rotor_angle_between(sp(times).components[0], Rotor.from_quat(q[0]).components).max() < 1e-12
    ref = SciSpline(times, SciRot.from_quat(q[1]))
    np.testing.assert_allclose(sp(tq, 1)[1], ref(tq, 1), atol=1e-10)


@settings(max_examples=15, deadline=None)
@given(batch=st.lists(st.integers(1, 3), min_size=0, max_size=2),
       n=st.integers(2, 6), m=st.integers(0, 4), seed=st.integers(0, 2**31 - 1))
def test_rotor_spline_batch_shapes_hypothesis(batch, n, m, seed):
    rng = np.random.default_rng(seed)
    b = tuple(batch)
    nb = int(np.prod(b)) if b else 1
    times = np.cumsum(rng.uniform(0.5, 1.5, n))
    q = SciRot.random(nb * n, rng=rng).as_quat().reshape(b + (n, 4))
    sp = RotorSpline(times, Rotor.from_quat(q))
    tq = rng.uniform(times[0], times[-1], m) if m else times[0] + 0.3
    out = sp(tq, 0)
    rate = sp(tq, 1)
    shape_t = (m,) if m else ()
    assert out.shape == b + shape_t
    assert rate.shape == b + shape_t + (3,)
    assert np.asarray(sp.converged).shape == b
    flat_q = q.reshape(-1, n, 4)
    flat_r = np.reshape(rate, (nb,) + shape_t + (3,))
    for i in range(nb):
        ref = SciSpline(times, SciRot.from_quat(flat_q[i]))
        np.testing.assert_allclose(flat_r[i], ref(tq, 1), atol=1e-9)


# ---------------------------------------------------------------------------
# PoseSpline
# ---------------------------------------------------------------------------
def test_pose_spline_cubic_and_linear(backend):
    rng = np.random.default_rng(41)
    n = 12
    times = np.cumsum(rng.uniform(0.2, 1.0, n))
    q = SciRot.random(2 * n, rng=rng).as_quat().reshape(2, n, 4)
    tr = rng.normal(size=(2, n, 3))
    keys = Rotor(backend.asarray(Rotor.from_quat(q).components))
    tq = np.concatenate([times, rng.uniform(times[0], times[-1], 100)])
    ps = PoseSpline(backend.asarray(times), keys, backend.asarray(tr))
    rot, pos = ps(backend.asarray(tq))
    assert rot.shape == (2, tq.size) and tuple(pos.shape) == (2, tq.size, 3)
    for i in range(2):
        cs = CubicSpline(times, tr[i], bc_type="natural")
        for o in range(3):
            _, pp = ps(backend.asarray(tq), o)
            np.testing.assert_allclose(backend.to_numpy(pp)[i], cs(tq, o),
                                       atol=1e-10 * (1 + np.abs(cs(tq, o)).max()))
        sc = SciSpline(times, SciRot.from_quat(q[i]))
        assert rotor_angle_between(backend.to_numpy(rot.components)[i],
                                   Rotor.from_quat(sc(tq).as_quat()).components).max() < 1e-11
        np.testing.assert_allclose(backend.to_numpy(ps(backend.asarray(tq), 1)[0])[i], sc(tq, 1),
                                   atol=1e-9)
    lin = PoseSpline(backend.asarray(times), keys, backend.asarray(tr),
                     rotation="slerp", translation="linear")
    rot_l, pos_l = lin(backend.asarray(tq))
    for i in range(2):
        ref = np.stack([np.interp(tq, times, tr[i, :, c]) for c in range(3)], -1)
        np.testing.assert_allclose(backend.to_numpy(pos_l)[i], ref, atol=1e-12)
        sl = SciSlerp(times, SciRot.from_quat(q[i]))(tq)
        assert rotor_angle_between(backend.to_numpy(rot_l.components)[i],
                                   Rotor.from_quat(sl.as_quat()).components).max() < 1e-12
    # slerp rate is the segment's constant body rate; FD of the interpolant agrees
    mid = 0.5 * (times[3] + times[4])
    w = backend.to_numpy(lin(backend.asarray([mid]), 1)[0])[:, 0]
    w_fd = _fd_rate(lambda t: Rotor(backend.to_numpy(lin(backend.asarray(np.atleast_1d(t)))[0]
                                                    .components)), np.array([mid]), 1e-6)
    np.testing.assert_allclose(w, w_fd[:, 0], atol=1e-6)
    with pytest.raises(OptionError, match="within the range"):
        ps(times[-1] + 1.0)


@settings(max_examples=20, deadline=None)
@given(m=st.integers(1, 70), k=st.integers(1, 3), seed=st.integers(0, 2**31 - 1))
def test_block_cyclic_reduction_against_dense_solve(m, k, seed):
    from gavision.interpolate import _block_cr_solve

    rng = np.random.default_rng(seed)
    low, up = rng.normal(size=(2, 2, m, k, k))
    diag = rng.normal(size=(2, m, k, k)) + 3 * k * np.eye(k)
    b = rng.normal(size=(2, m, k))
    a = np.zeros((2, m * k, m * k))
    for r in range(m):
        a[:, r * k:(r + 1) * k, r * k:(r + 1) * k] = diag[:, r]
        if r > 0:
            a[:, r * k:(r + 1) * k, (r - 1) * k:r * k] = low[:, r]
        if r < m - 1:
            a[:, r * k:(r + 1) * k, (r + 1) * k:(r + 2) * k] = up[:, r]
    ref = np.linalg.solve(a, b.reshape(2, -1)[..., None])[..., 0].reshape(2, m, k)
    np.testing.assert_allclose(_block_cr_solve(low, diag, up, b), ref, atol=1e-11)


def test_rotor_spline_long_sequence_against_scipy(backend):
    rng = np.random.default_rng(77)
    n = 3000
    times = np.cumsum(rng.uniform(0.5, 1.0, n))
    keys = SciRot.from_rotvec(np.cumsum(rng.normal(size=(n, 3)) * 0.2, axis=0))
    ref = SciSpline(times, keys)
    sp = RotorSpline(backend.asarray(times), _rotor(backend, keys))
    tq = rng.uniform(times[0], times[-1], 5000)
    err = rotor_angle_between(sp(backend.asarray(tq)).components,
                              Rotor.from_quat(ref(tq).as_quat()).components)
    assert err.max() < 1e-11
    np.testing.assert_allclose(backend.to_numpy(sp(backend.asarray(tq), 2)), ref(tq, 2),
                               atol=1e-8)


# ------------------------------------------------------------------ issue 12 / 11
def test_spline_extreme_spacing_and_messages():
    import warnings

    from gavision import NonFiniteError, OptionError, PoseSpline, RotorSpline, Slerp
    from gavision.pose import Pose

    R = Rotor.random(4, rng=0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no RuntimeWarning may escape on valid input
        for h in (1e-50, 1.0, 1e50):
            t = np.arange(4.0) * h
            sp = RotorSpline(t, R)
            for order in (0, 1, 2):
                out = sp(np.array([0.0, 0.5 * h, 3 * h]), order)
                out = out.components if order == 0 else out
                assert np.isfinite(out).all()
            ps = PoseSpline(t, R, np.ones((4, 3)) * 1e150)
            assert np.isfinite(ps(1.5 * h)[1]).all()
        # identical keys and antipodal signs
        same = Rotor(np.tile(R.components[:1], (4, 1)))
        assert np.allclose(RotorSpline(np.arange(4.0), same)(np.linspace(0, 3, 5), 2), 0)
        Slerp(np.array([0.0, 1e-300, 2e-300]), R[:3])(np.array([0.0, 5e-301]))
    for h in (1e200, 1e-200):
        with pytest.raises(OptionError, match="times: key spacing"):
            PoseSpline(np.arange(4.0) * h, R, np.zeros((4, 3)))
        with pytest.raises(OptionError, match="times: key spacing"):
            RotorSpline(np.arange(4.0) * h, R)
    # failures name the user's argument, never an internal variable
    for obj in (RotorSpline(np.arange(4.0), R), Slerp(np.arange(4.0), R),
                PoseSpline(np.arange(4.0), R, np.zeros((4, 3)))):
        with pytest.raises(NonFiniteError, match="^times:"):
            obj(np.array([0.5, np.nan]))
    # a Pose is accepted as the keys
    P = Pose(R, np.arange(12.0).reshape(4, 3))
    sp = PoseSpline(np.arange(4.0), P)
    np.testing.assert_allclose(sp.pose(np.arange(4.0)).as_matrix(), P.as_matrix(), atol=1e-12)


def test_pose_spline_mixed_backends():
    torch = pytest.importorskip("torch")
    from gavision import PoseSpline

    R = Rotor.random(4, rng=1)
    t = np.arange(4.0)
    tr = np.random.default_rng(2).normal(size=(4, 3))
    ref_r, ref_t = PoseSpline(t, R, tr)(np.array([0.5, 2.5]))
    for args in ((t, R, torch.tensor(tr)), (torch.tensor(t), R, tr),
                 (t, Rotor(torch.tensor(R.components)), tr)):
        r, x = PoseSpline(*args)(np.array([0.5, 2.5]))
        assert isinstance(x, torch.Tensor) and isinstance(r.components, torch.Tensor)
        np.testing.assert_allclose(x.numpy(), ref_t, atol=1e-12)
        np.testing.assert_allclose(r.components.numpy(), ref_r.components, atol=1e-12)


def test_scipy_keyword_names_and_class_attributes():
    R = Rotor.random(4, rng=3)
    t = np.arange(4.0)
    a = Slerp(t, rotations=R)(1.5).components
    np.testing.assert_array_equal(a, Slerp(t, R)(1.5).components)
    np.testing.assert_array_equal(RotorSpline(t, rotations=R)(1.5).components,
                                  RotorSpline(t, R)(1.5).components)
    assert (RotorSpline.MAX_ITER, RotorSpline.TOL) == (SciSpline.MAX_ITER, SciSpline.TOL)
    np.testing.assert_array_equal(Rotor.concatenate(rotations=[R, R]).components,
                                  Rotor.concatenate([R, R]).components)
    with pytest.raises(OptionError, match="rotations"):
        Slerp(t, R, rotations=R)
    with pytest.raises(ShapeError, match="rotors"):
        Slerp(t)
