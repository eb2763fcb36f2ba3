"""Tests of gavision.integrate: gyroscope integration (exact, RK4 order, drift, frames,
scipy composition), state-dependent rotor ODEs, Frenet frames on a helix, and the
elastic-rod example."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest
from conftest import rotor_angle_between
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation as SciRot

from gavision import OptionError, Rotor, ShapeError
from gavision.kernels import rotor as K
from gavision.integrate import (
    FrenetFrame,
    RotorTrajectory,
    frenet_frame,
    integrate_angular_velocity,
    integrate_rotor_ode,
)

ROOT = Path(__file__).resolve().parents[1]


def _sci(r: Rotor) -> SciRot:
    return SciRot.from_quat(np.asarray(Rotor(np.asarray(_np(r.components))).as_quat()))


def _np(x):
    try:
        import torch

        if isinstance(x, torch.Tensor):
            return x.detach().cpu().numpy()
    except ImportError:  # pragma: no cover
        pass
    return np.asarray(x)


def _omega_t(t):
    """A smooth angular velocity (rad/s) for order tests; t (..., K) -> (..., K, 3)."""
    return np.stack([np.sin(t), np.cos(2 * t), 0.5 + 0.3 * t], axis=-1)


# ---------------------------------------------------------------------------
# constant omega: exact solution and scipy
# ---------------------------------------------------------------------------
@pytest.mark.parametrize("frame", ["space", "body"])
@pytest.mark.parametrize("method", ["rk4", "exp"])
def test_constant_omega_exact(backend, frame, method):
    rng = np.random.default_rng(1)
    b, steps, h = 50, 200, 0.01
    w = rng.normal(size=(b, 3)) * 2.0
    r0s = SciRot.random(b, rng=rng)
    r0 = Rotor(backend.asarray(Rotor.from_quat(r0s.as_quat()).components))
    omega = backend.asarray(np.repeat(w[:, None, :], steps, axis=1))
    res = integrate_angular_velocity(omega, h, r0, frame=frame, method=method)
    assert isinstance(res, RotorTrajectory)
    assert res.rotors.shape == (b, steps + 1)
    assert tuple(res.norm_drift.shape) == (b, steps + 1)
    np.testing.assert_allclose(_np(res.times)[0], np.arange(steps + 1) * h, atol=1e-12)
    t = np.arange(steps + 1) * h
    turn = SciRot.from_rotvec((w[:, None, :] * t[None, :, None]).reshape(-1, 3))
    start = SciRot.from_quat(np.repeat(r0s.as_quat(), steps + 1, axis=0))
    ref = turn * start if frame == "space" else start * turn
    err = rotor_angle_between(_np(res.rotors.components).reshape(-1, 4),
                              Rotor.from_quat(ref.as_quat()).components)
    # RK4 per-step phase error ~ 2 (|w| h / 2)^5 / 120 accumulates linearly
    a = np.linalg.norm(w, axis=-1) * h / 2
    bound = 1e-13 if method == "exp" else (steps * a**5 / 30 + 1e-13)[:, None]
    assert np.all(err.reshape(b, steps + 1) < bound)
    if method == "rk4":
        assert err.max() > 1e-3 * np.max(bound)  # RK4's error is really there
    drift = _np(res.norm_drift)
    if method == "exp":
        assert np.abs(drift).max() < 1e-13
    else:
        # |P|^2 of the RK4 step for constant omega is exactly 1 - a^6/72 + a^8/576
        log_p = 0.5 * np.log1p(-a**6 / 72 + a**8 / 576)
        expect = np.expm1(log_p[:, None] * np.arange(steps + 1))
        np.testing.assert_allclose(drift, expect, rtol=1e-3, atol=3e-14)
        assert np.all(drift <= 1e-15) and np.abs(drift).max() > 1e-12


def test_sign_convention_quarter_turn():
    # +|w| t about w: e1 -> e2 after a quarter turn about e3 in either frame
    for frame in ("space", "body"):
        res = integrate_angular_velocity(np.tile([0.0, 0.0, np.pi / 2], (100, 1)), 0.01,
                                         frame=frame, method="rk4")
        np.testing.assert_allclose(res.rotors[-1].apply([1.0, 0.0, 0.0]), [0, 1, 0],
                                   atol=1e-10)


def test_against_scipy_composition_of_small_steps(backend):
    rng = np.random.default_rng(2)
    b, steps = 20, 500
    w = rng.normal(size=(b, steps, 3))
    dt = rng.uniform(1e-3, 1e-2, steps)
    r0s = SciRot.random(b, rng=rng)
    r0 = Rotor(backend.asarray(Rotor.from_quat(r0s.as_quat()).components))
    res_s = integrate_angular_velocity(backend.asarray(w), backend.asarray(dt), r0,
                                       method="exp", frame="space")
    res_b = integrate_angular_velocity(backend.asarray(w), backend.asarray(dt), r0,
                                       method="exp", frame="body")
    cur_s = cur_b = r0s
    out_s, out_b = [cur_s.as_quat()], [cur_b.as_quat()]
    for k in range(steps):
        step = SciRot.from_rotvec(w[:, k] * dt[k])
        cur_s = step * cur_s
        cur_b = cur_b * step
        out_s.append(cur_s.as_quat())
        out_b.append(cur_b.as_quat())
    for res, out in ((res_s, out_s), (res_b, out_b)):
        ref = Rotor.from_quat(np.stack(out, axis=1)).components
        assert rotor_angle_between(res.rotors.components, ref).max() < 1e-12
        np.testing.assert_allclose(_np(res.times)[..., -1], np.sum(dt), rtol=1e-12)
    # RK4 on the same piecewise-constant samples agrees to its truncation error
    res_rk = integrate_angular_velocity(backend.asarray(w), backend.asarray(dt), r0)
    assert rotor_angle_between(res_rk.rotors.components, res_s.rotors.components).max() < 1e-10


def test_space_and_body_frames_related(backend):
    """omega_space_k = R_k omega_body_k R_k~ (R at the step start) gives the same path."""
    rng = np.random.default_rng(3)
    w_b = rng.normal(size=(10, 300, 3))
    r0 = Rotor.from_quat(SciRot.random(10, rng=rng).as_quat())
    for method in ("exp", "rk4"):
        body = integrate_angular_velocity(backend.asarray(w_b), 0.01,
                                          Rotor(backend.asarray(r0.components)),
                                          frame="body", method=method)
        rk = Rotor(body.rotors.components[..., :-1, :])
        w_s = rk.apply(backend.asarray(w_b))
        space = integrate_angular_velocity(w_s, 0.01, Rotor(backend.asarray(r0.components)),
                                           frame="space", method=method)
        err = rotor_angle_between(body.rotors.components, space.rotors.components)
        assert err.max() < 1e-11


# ---------------------------------------------------------------------------
# convergence order, naive reference
# ---------------------------------------------------------------------------
@pytest.mark.parametrize("frame", ["space", "body"])
def test_rk4_order_four_and_exp_midpoint_order_two(frame):
    ref = integrate_angular_velocity(_omega_t, times=np.linspace(0, 2, 8193), frame=frame)
    errs = {"rk4": [], "exp": []}
    ns = [16, 32, 64, 128]
    for n in ns:
        for method, lst in errs.items():
            r = integrate_angular_velocity(_omega_t, times=np.linspace(0, 2, n + 1),
                                           frame=frame, method=method)
            lst.append(rotor_angle_between(r.rotors.components[-1], ref.rotors.components[-1]))
    order_rk4 = np.log2(np.array(errs["rk4"][:-1]) / np.array(errs["rk4"][1:]))
    order_exp = np.log2(np.array(errs["exp"][:-1]) / np.array(errs["exp"][1:]))
    assert np.all((order_rk4 > 3.7) & (order_rk4 < 4.3)), order_rk4
    assert np.all((order_exp > 1.8) & (order_exp < 2.2)), order_exp
    # the drift is RK4's own error indicator: same order, nonzero, reported per sample
    d = [np.abs(integrate_angular_velocity(_omega_t, times=np.linspace(0, 2, n + 1),
                                           frame=frame).norm_drift).max() for n in ns]
    assert d[0] > 1e-9 and np.all(np.array(d[:-1]) / np.array(d[1:]) > 8)


def _naive_rk4(omega_fn, times, psi0, frame):
    """Literal sequential RK4 on psi' = -1/2 I w psi (space) / -1/2 psi I w (body)."""
    def f(t, y):
        w = omega_fn(np.atleast_1d(t))[..., 0, :]
        a = np.concatenate([np.zeros(w.shape[:-1] + (1,)), -0.5 * w], axis=-1)
        return K.even_mul(a, y) if frame == "space" else K.even_mul(y, a)

    y = psi0
    out = [y]
    for k in range(len(times) - 1):
        t0, h = times[k], times[k + 1] - times[k]
        k1 = f(t0, y)
        k2 = f(t0 + h / 2, y + h / 2 * k1)
        k3 = f(t0 + h / 2, y + h / 2 * k2)
        k4 = f(t0 + h, y + h * k3)
        y = y + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        out.append(y)
    return np.stack(out, axis=-2)


@pytest.mark.parametrize("frame", ["space", "body"])
def test_scan_equals_sequential_rk4(backend, frame):
    times = np.cumsum(np.r_[0.0, np.random.default_rng(4).uniform(0.01, 0.05, 200)])
    r0 = Rotor.from_quat(SciRot.random(3, rng=5).as_quat())
    naive = _naive_rk4(_omega_t, times, r0.components, frame)
    tt = backend.asarray(times)

    def omega_fn(t):
        return backend.asarray(_omega_t(backend.to_numpy(t)))

    res = integrate_angular_velocity(omega_fn, times=tt, r0=Rotor(backend.asarray(r0.components)),
                                     frame=frame)
    norm = np.linalg.norm(naive, axis=-1)
    np.testing.assert_allclose(_np(res.norm_drift), norm - 1, atol=1e-13)
    np.testing.assert_allclose(_np(res.rotors.components), naive / norm[..., None], atol=1e-13)
    # integrate_rotor_ode with a state-independent rate runs the same RK4 stages
    ode = integrate_rotor_ode(lambda t, psi: omega_fn(t[None])[0] + 0 * psi[..., 1:],
                              Rotor(backend.asarray(r0.components)), tt, frame=frame)
    np.testing.assert_allclose(_np(ode.norm_drift), norm - 1, atol=1e-13)
    np.testing.assert_allclose(_np(ode.rotors.components), naive / norm[..., None], atol=1e-13)


def test_rotor_ode_free_rigid_body_invariants():
    """Euler's free rigid body in the body frame: |L| and the energy are conserved."""
    inertia = np.array([1.0, 2.0, 3.0])
    l_space = np.array([[0.1, 1.0, 0.2], [1.0, 0.0, 0.3]])

    def rate(t, psi):
        r = Rotor(psi / np.linalg.norm(psi, axis=-1, keepdims=True))
        return r.apply(l_space, inverse=True) / inertia

    res = integrate_rotor_ode(rate, Rotor.identity(2), np.linspace(0, 10, 1001), frame="body")
    lb = res.rotors.apply(l_space[:, None, :], inverse=True)
    energy = 0.5 * np.sum(lb * lb / inertia, axis=-1)
    assert np.abs(energy - energy[:, :1]).max() < 1e-9
    assert np.abs(res.norm_drift).max() < 1e-9
    # the space angular momentum stays put (= R (I w) R~ is what we integrated)
    assert res.rotors.shape == (2, 1001)


@settings(max_examples=25, deadline=None)
@given(batch=st.lists(st.integers(1, 3), min_size=0, max_size=2),
       steps=st.integers(1, 9), dt_kind=st.sampled_from(["scalar", "steps", "full", "times"]),
       r0_batched=st.booleans(), frame=st.sampled_from(["space", "body"]),
       method=st.sampled_from(["rk4", "exp"]), seed=st.integers(0, 2**31 - 1))
def test_batch_shapes_hypothesis(batch, steps, dt_kind, r0_batched, frame, method, seed):
    rng = np.random.default_rng(seed)
    b = tuple(batch)
    w = rng.normal(size=b + (steps, 3))
    dtf = rng.uniform(0.01, 0.1, b + (steps,))
    kw = {}
    if dt_kind == "scalar":
        dtf = np.full(b + (steps,), 0.05)
        kw["dt"] = 0.05
    elif dt_kind == "steps":
        dtf = np.broadcast_to(dtf[(0,) * len(b)], b + (steps,)) if b else dtf
        kw["dt"] = dtf[(0,) * len(b)] if b else dtf
    elif dt_kind == "full":
        kw["dt"] = dtf
    else:
        kw["times"] = np.concatenate([np.zeros(b + (1,)), np.cumsum(dtf, axis=-1)], axis=-1)
    nb = int(np.prod(b)) if b else 1
    q0 = SciRot.random(nb, rng=rng).as_quat().reshape(b + (4,)) if r0_batched else \
        SciRot.random(rng=rng).as_quat()
    r0 = Rotor.from_quat(q0)
    res = integrate_angular_velocity(w, r0=r0, frame=frame, method=method, **kw)
    assert res.rotors.shape == b + (steps + 1,)
    assert res.norm_drift.shape == b + (steps + 1,)
    # each problem alone, by sequential scipy composition of exact steps
    wf = w.reshape(nb, steps, 3)
    df = np.broadcast_to(dtf, b + (steps,)).reshape(nb, steps)
    qf = np.broadcast_to(q0, b + (4,)).reshape(nb, 4)
    got = res.rotors.components.reshape(nb, steps + 1, 4)
    for i in range(nb):
        cur = SciRot.from_quat(qf[i])
        for k in range(steps):
            st_ = SciRot.from_rotvec(wf[i, k] * df[i, k])
            cur = st_ * cur if frame == "space" else cur * st_
        err = rotor_angle_between(got[i, -1], Rotor.from_quat(cur.as_quat()).components)
        assert err < (1e-12 if method == "exp" else 1e-5)


def test_structural_errors():
    w = np.zeros((5, 3))
    with pytest.raises(OptionError, match="frame"):
        integrate_angular_velocity(w, 0.1, frame="world")
    with pytest.raises(OptionError, match="method"):
        integrate_angular_velocity(w, 0.1, method="euler")
    with pytest.raises(ShapeError, match="exactly one"):
        integrate_angular_velocity(w, 0.1, times=np.arange(6.0))
    with pytest.raises(ShapeError, match="exactly one"):
        integrate_angular_velocity(w)
    with pytest.raises(ShapeError, match="times"):
        integrate_angular_velocity(w, times=np.arange(5.0))
    with pytest.raises(ShapeError, match="omega"):
        integrate_angular_velocity(np.zeros((5, 4)), 0.1)
    with pytest.raises(ShapeError, match="dt"):
        integrate_angular_velocity(w, np.ones(4))
    with pytest.raises(ShapeError, match="times"):
        integrate_angular_velocity(_omega_t, 0.1)
    with pytest.raises(ShapeError, match="r0"):
        integrate_angular_velocity(np.zeros((2, 5, 3)), 0.1, Rotor.identity(3))


def test_gradients_through_exp_integration():
    torch = pytest.importorskip("torch")
    w = torch.tensor(np.random.default_rng(6).normal(size=(6, 3)), requires_grad=True)
    w0 = torch.zeros(6, 3, dtype=torch.float64, requires_grad=True)

    def f(x):
        return integrate_angular_velocity(x, 0.1, method="exp").rotors.components

    def g(x):
        return integrate_angular_velocity(x, 0.1, method="rk4").rotors.components

    assert torch.autograd.gradcheck(f, (w,), eps=1e-6, atol=1e-6)
    assert torch.autograd.gradcheck(f, (w0,), eps=1e-6, atol=1e-6)  # zero rate
    assert torch.autograd.gradcheck(g, (w,), eps=1e-6, atol=1e-6)


# ---------------------------------------------------------------------------
# Frenet frames
# ---------------------------------------------------------------------------
def _helix(n, a=2.0, b=0.5, turns=1.6):
    t = np.linspace(0, 2 * np.pi * turns, n)
    pts = np.stack([a * np.cos(t), a * np.sin(t), b * t], axis=-1)
    return t, pts


def test_frenet_helix_against_analytic(backend):
    a, b = 2.0, 0.5
    c2 = a * a + b * b
    errs = []
    for n in (500, 1000):
        t, pts = _helix(n, a, b)
        fr = frenet_frame(backend.asarray(pts), backend.asarray(t))
        assert isinstance(fr, FrenetFrame)
        kappa, tau = _np(fr.curvature), _np(fr.torsion)
        h = t[1] - t[0]
        np.testing.assert_allclose(kappa, a / c2, atol=h**2 / 100)
        np.testing.assert_allclose(tau, b / c2, atol=h**2 / 2)  # ends included
        assert _np(fr.valid).all()
        tan = np.stack([-a * np.sin(t), a * np.cos(t), b + 0 * t], -1) / np.sqrt(c2)
        nor = np.stack([-np.cos(t), -np.sin(t), 0 * t], -1)
        tol = h**2 / 10
        np.testing.assert_allclose(_np(fr.tangent), tan, atol=tol)
        np.testing.assert_allclose(_np(fr.normal), nor, atol=tol)
        np.testing.assert_allclose(_np(fr.binormal), np.cross(tan, nor), atol=tol)
        # Darboux vector of a helix is constant: (0, 0, 1/c)
        np.testing.assert_allclose(_np(fr.darboux), np.broadcast_to([0, 0, 1 / np.sqrt(c2)],
                                   (n, 3)), atol=h**2 / 2)
        np.testing.assert_allclose(_np(fr.arclength)[-1], np.sqrt(c2) * t[-1], rtol=tol)
        # the pointwise rotor maps e1, e2, e3 to T, N, B
        np.testing.assert_allclose(_np(fr.rotors.apply(backend.asarray([1.0, 0.0, 0.0]))),
                                   _np(fr.tangent), atol=1e-12)
        # the rotor equation transports the frame
        trans = Rotor(_np(fr.transported.components))
        assert rotor_angle_between(_np(fr.rotors.components), trans.components).max() < 10 * h**2
        # relative to its start it turns about e3 by s / c exactly (helix), to O(h^2)
        rel = trans * Rotor(trans.components[:1]).inv()
        s_len = _np(fr.arclength)
        exact = Rotor.from_rotvec(np.outer(s_len / np.sqrt(c2), [0.0, 0.0, 1.0]))
        errs.append(rotor_angle_between(rel.components, exact.components).max())
        assert np.abs(_np(fr.norm_drift)).max() < 1e-12
    assert 3.0 < errs[0] / errs[1] < 5.0, errs  # O(h^2)


def test_frenet_derivatives_exact_on_quartics_and_straight_line():
    rng = np.random.default_rng(7)
    u = np.cumsum(rng.uniform(0.5, 1.5, 30))
    c = rng.normal(size=(2, 5, 3))  # two random quartic space curves
    pw = np.stack([u**m for m in range(5)], axis=-1)  # (T, 5)
    pts = np.einsum("tm,bmc->btc", pw, c)
    from gavision.integrate import _local_derivatives

    d1, d2, d3, _ = _local_derivatives(pts, u)
    dp = [np.stack([m * u ** max(m - 1, 0) for m in range(5)], -1),
          np.stack([m * (m - 1) * u ** max(m - 2, 0) for m in range(5)], -1),
          np.stack([m * (m - 1) * (m - 2) * u ** max(m - 3, 0) for m in range(5)], -1)]
    for got, w in zip((d1, d2, d3), dp):
        ref = np.einsum("tm,bmc->btc", w, c)
        np.testing.assert_allclose(got, ref, atol=1e-7 * np.abs(ref).max())
    line = np.outer(np.linspace(0, 1, 20), [1.0, 2.0, 3.0])
    fr = frenet_frame(line)
    assert not np.asarray(fr.valid).any()
    for x in (fr.normal, fr.binormal, fr.torsion, fr.curvature, fr.transported.components):
        assert np.all(np.isfinite(x))
    np.testing.assert_allclose(np.sum(fr.normal * fr.tangent, -1), 0, atol=1e-12)
    np.testing.assert_allclose(fr.curvature, 0, atol=1e-9)
    with pytest.raises(ShapeError, match="points"):
        frenet_frame(line[:4])
    with pytest.raises(OptionError, match="u"):
        frenet_frame(line, u=np.r_[np.arange(19.0), 0.0])


# ---------------------------------------------------------------------------
# elastic rod example
# ---------------------------------------------------------------------------
def test_elastic_rod_example_smoke(tmp_path):
    pytest.importorskip("matplotlib")  # the example draws its figure
    spec = importlib.util.spec_from_file_location("elastic_rod", ROOT / "examples" / "elastic_rod.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    out = tmp_path / "rod.png"
    result = mod.main(["--out", str(out), "--steps", "400", "--length", "15"])
    assert out.exists() and out.stat().st_size > 10_000
    assert np.abs(result["norm_drift"]).max() < 1e-7
    assert result["energy_drift"].max() < 1e-7
    assert result["x_error"].max() < 1e-5
    # the centre line has unit speed: consecutive samples ~ h apart
    steps = np.linalg.norm(np.diff(result["x"], axis=0), axis=-1)
    np.testing.assert_allclose(steps, 15 / 400, rtol=1e-3)


def test_zero_initial_rotor_is_rejected():
    """A zero r0 cannot be built (Rotor validates) and is rejected by name if smuggled in."""
    from gavision import NotUnitError, integrate_angular_velocity

    with pytest.raises(NotUnitError, match="components: zero rotor"):
        Rotor(np.zeros(4))
    with pytest.raises(NotUnitError, match="^r0: zero rotor"):
        integrate_angular_velocity(np.zeros((3, 3)), 0.1, Rotor._unit(np.zeros(4)))
