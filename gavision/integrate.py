"""Rotor equations: gyroscope integration, state-dependent rotor ODEs, Frenet frames.

The attitude rotor R(t) of a body turning with angular velocity omega (rad/s) obeys

* space frame (omega in the fixed frame):   dR/dt = -1/2 Omega R,   Omega = I omega;
* body frame  (omega in the moving frame):  dR/dt = -1/2 R Omega.

Sign check: for constant omega the space-frame solution is R(t) = exp(-t I omega / 2) R0,
a rotation by +|omega| t about omega applied after R0, i.e.
``Rotation.from_rotvec(omega t) * R0`` in scipy; the body-frame one is
R0 exp(-t I omega / 2) = ``R0 * Rotation.from_rotvec(omega t)``.  (Doran & Lasenby,
"Geometric Algebra for Physicists", CUP 2003, section 6.1, eq. (6.9) and (6.12).)

The bivector I omega has components (b23, b31, b12) = (omega_1, omega_2, omega_3), because
I e1 = e23, I e2 = e31, I e3 = e12.

Both equations are linear in the (unnormalised) even element psi, so one RK4 step with
omega frozen or varying inside the step is the product of psi with an even element P_k
(left for the space frame, right for the body frame).  The steps are formed for all k at
once and chained with a parallel prefix product (log2 T vectorised rounds), which equals
the sequential RK4 recursion up to round-off.  psi is never renormalised inside the
integration: ``norm_drift = |psi_k| - 1`` is the integrator's own error indicator
(for RK4 with piecewise-constant omega it is -(|omega| h / 2)^6 / 144 per step); the
rotors are returned normalised.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import array_api_compat

from .kernels import rotor as K
from ._backend import (
    as_float,
    as_floats,
    broadcast_batch,
    check_finite,
    check_last_dim,
    eps,
    is_torch,
    namespace,
)
from .errors import DTypeError, OptionError, ShapeError
from .rotor import Rotor, _unit_components
from .rotor import exp as _rotor_exp

Array = Any

__all__ = [
    "FrenetFrame",
    "RotorTrajectory",
    "frenet_frame",
    "integrate_angular_velocity",
    "integrate_rotor_ode",
]


@dataclass(frozen=True, eq=False)
class RotorTrajectory:
    """Result of a rotor integration (same fields for every option).

    Attributes:
        rotors: Rotor, batch ``(..., T+1)``: R at every sample time, normalised;
            ``rotors[..., 0]`` is the initial rotor.
        norm_drift: ``(..., T+1)``: |psi_k| - 1 of the unnormalised integrated even
            element (0 at the start; round-off only for ``method="exp"``).
        times: ``(..., T+1)``: the sample times (``cumsum(dt)`` from 0 when ``dt`` was
            given), seconds or whatever unit omega is per.
    """

    rotors: Rotor
    norm_drift: Array
    times: Array


# ---------------------------------------------------------------------------
# helpers
# ---------------------------------------------------------------------------
def _even(v: Array, scale: float) -> Array:
    """The even element (0, scale * v) (a pure bivector) from (..., 3)."""
    xp = namespace(v)
    return xp.concat([0.0 * v[..., :1], scale * v], axis=-1)


def _one_like(e: Array) -> Array:
    xp = namespace(e)
    return xp.concat([0.0 * e[..., :1] + 1.0, 0.0 * e[..., 1:]], axis=-1)


def _prefix_product(p: Array, *, left: bool) -> Array:
    """Inclusive prefix products along axis -2 of even elements (..., T, 4).

    left=True: C_k = P_k ... P_1 P_0 (later steps on the left, space frame);
    left=False: C_k = P_0 P_1 ... P_k (body frame).  Hillis-Steele scan.
    """
    xp = namespace(p)
    n = p.shape[-2]
    d = 1
    while d < n:
        later, earlier = p[..., d:, :], p[..., :-d, :]
        prod = K.even_mul(later, earlier) if left else K.even_mul(earlier, later)
        p = xp.concat([p[..., :d, :], prod], axis=-2)
        d *= 2
    return p


def _rk4_step_elements(a1: Array, a2: Array, a3: Array, h: Array, *, left: bool) -> Array:
    """The even element P of one RK4 step for psi' = a(t) psi (left) or psi a(t).

    a1, a2, a3: the rate elements -1/2 Omega at t, t + h/2 and t + h; h (..., T).
    k1 = a1 psi, k2 = a2 (psi + h/2 k1), ...  =>  psi_next = P psi with
    P = 1 + h/6 (K1 + 2 K2 + 2 K3 + K4), K1 = a1, K2 = a2 (1 + h/2 K1),
    K3 = a2 (1 + h/2 K2), K4 = a3 (1 + h K3); mirror order for the body frame.
    """
    one = _one_like(a1)
    hh = h[..., None]

    def mul(rate: Array, x: Array) -> Array:
        return K.even_mul(rate, x) if left else K.even_mul(x, rate)

    k1 = a1
    k2 = mul(a2, one + 0.5 * hh * k1)
    k3 = mul(a2, one + 0.5 * hh * k2)
    k4 = mul(a3, one + hh * k3)
    return one + hh / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


def _check_frame_method(frame: str, method: str) -> None:
    if frame not in ("space", "body"):
        raise OptionError(f"frame: expected 'space' or 'body', got {frame!r}")
    if method not in ("rk4", "exp"):
        raise OptionError(f"method: expected 'rk4' or 'exp', got {method!r}")


def _initial(r0: Any, like: Array) -> Array:
    xp = namespace(like)
    if r0 is None:
        return _one_like(xp.zeros((4,), dtype=like.dtype, device=array_api_compat.device(like)))
    if not isinstance(r0, Rotor):
        raise DTypeError(f"r0: expected a gavision.Rotor or None, got {type(r0).__name__}")
    return _unit_components(as_float(r0.components, "r0", like=like), "r0")


def _with_torch_of(name: str, x: Any, *others: Any) -> Array:
    """``x`` converted; onto torch (device, float64 if any tensor is) when ``x`` or any of
    ``others`` is a tensor: the mixed-input rule of :mod:`gavision._backend`."""
    tensors = [o for o in others if is_torch(o)]
    if not tensors or is_torch(x):
        return as_float(x, name)
    return as_floats((name,) + ("like",) * len(tensors), x, *tensors)[0]


def _finish(psi0: Array, c: Array, times: Array, left: bool) -> RotorTrajectory:
    xp = namespace(psi0, c)
    psi0b = psi0[..., None, :]
    tail = K.even_mul(c, psi0b) if left else K.even_mul(psi0b, c)
    # r0 broadcast to the batch (an explicit shape: with T = 0 steps, tail[..., :1, :] is
    # empty and would broadcast the head away; the docstring promises T + 1 rotors)
    lead = broadcast_batch(("r0", "omega"), tuple(psi0b.shape[:-2]), tuple(tail.shape[:-2]))
    head = xp.broadcast_to(psi0b, lead + (1, 4))
    psi = xp.concat([head, tail], axis=-2)
    norm = xp.linalg.vector_norm(psi, axis=-1)
    return RotorTrajectory(Rotor(psi / norm[..., None]), norm - 1.0, times)


# ---------------------------------------------------------------------------
# gyroscope integration
# ---------------------------------------------------------------------------
def integrate_angular_velocity(
    omega: Array | Callable[[Array], Array],
    dt: Any = None,
    r0: Rotor | None = None,
    *,
    times: Any = None,
    frame: str = "space",
    method: str = "rk4",
) -> RotorTrajectory:
    """Integrate an angular velocity into rotors: dR/dt = -1/2 I omega R (or -1/2 R I omega).

    Args:
        omega: angular velocity in rad per time unit, either

            * an array ``(..., T, 3)`` of samples held constant over each step
              (zero-order hold, as gyroscope samples: sample k acts on
              [t_k, t_{k+1})), or
            * a callable ``omega(t)``: given sample times of shape ``(..., T)`` (the
              shape of ``times[..., :-1]``) it returns ``(..., T, 3)``; RK4 then
              evaluates it at t_k, t_k + h/2 and t_{k+1} (classical order 4), and
              ``"exp"`` uses the midpoint value (exponential midpoint rule, order 2).
        dt: step lengths, scalar or broadcasting to ``(..., T)`` (arrays only).
        r0: initial Rotor, batch broadcasting with ``(...)``; identity if None.
        times: sample times ``(..., T+1)`` instead of ``dt`` (required for a callable).
        frame: ``"space"`` (omega in the fixed frame, dR/dt = -1/2 Omega R) or
            ``"body"`` (omega in the rotating frame, dR/dt = -1/2 R Omega).
        method: ``"rk4"`` (classical RK4 on the unnormalised psi) or ``"exp"`` (exact
            step exp(-h I omega / 2), exact for piecewise-constant omega).

    Returns:
        :class:`RotorTrajectory` with rotors ``(..., T+1)``, norm_drift ``(..., T+1)``,
        times ``(..., T+1)``.

    Raises:
        ShapeError (omega not (..., T, 3), dt / times / r0 not broadcasting, both or
        neither of dt and times), OptionError (frame / method), NonFiniteError,
        DTypeError.

    Example:
        >>> import numpy as np
        >>> res = integrate_angular_velocity(np.tile([0.0, 0.0, np.pi / 2], (4, 1)), 0.25,
        ...                                  method="exp")
        >>> np.round(res.rotors[-1].apply([1.0, 0.0, 0.0]), 12) + 0.0  # quarter turn
        array([0., 1., 0.])
    """
    _check_frame_method(frame, method)
    left = frame == "space"
    if (dt is None) == (times is None):
        raise ShapeError("dt, times: give exactly one of them")
    # mixed inputs: a torch r0 / dt / times with numpy samples gives torch rotors
    r0c = r0.components if isinstance(r0, Rotor) else None
    if callable(omega):
        if times is None:
            raise ShapeError("times: required when omega is a callable")
        tt = _with_torch_of("times", times, r0c)
        if tt.ndim < 1 or tt.shape[-1] < 2:
            raise ShapeError(f"times: expected shape (..., T+1) with T >= 1, got {tuple(tt.shape)}")
        check_finite(tt, "times")
        t0, t1 = tt[..., :-1], tt[..., 1:]
        h = t1 - t0
        w_mid = as_float(omega(t0 + 0.5 * h), "omega(t)", like=tt)
        check_last_dim(w_mid, "omega(t)", 3, min_ndim=2)
        if method == "exp":
            w0 = w1 = w_mid
        else:
            w0 = as_float(omega(t0), "omega(t)", like=tt)
            w1 = as_float(omega(t1), "omega(t)", like=tt)
        w0, w_mid, w1, tt = as_floats(("omega(t)",) * 3 + ("times",), w0, w_mid, w1, tt)
        xp = namespace(tt)
        sample_times = tt
    else:
        w = _with_torch_of("omega", omega, r0c, dt, times)
        check_last_dim(w, "omega", 3, min_ndim=2)
        check_finite(w, "omega")
        nsteps = w.shape[-2]
        if times is not None:
            w, tt = as_floats(("omega", "times"), w, times)
            if tt.ndim < 1 or tt.shape[-1] != nsteps + 1:
                raise ShapeError(
                    f"times: expected shape (..., {nsteps + 1}) for omega with T = {nsteps} "
                    f"samples, got {tuple(tt.shape)}"
                )
            check_finite(tt, "times")
            h = tt[..., 1:] - tt[..., :-1]
            sample_times = tt
        else:
            w, h = as_floats(("omega", "dt"), w, dt)
            check_finite(h, "dt")
            xp = namespace(w, h)
            broadcast_batch(("omega (..., T)", "dt"), tuple(w.shape[:-1]), tuple(h.shape))
            h = h + 0.0 * w[..., 0]
            zero = xp.zeros(tuple(h.shape[:-1]) + (1,), dtype=h.dtype,
                            device=array_api_compat.device(h))
            sample_times = xp.concat([zero, xp.cumulative_sum(h, axis=-1)], axis=-1)
        w0 = w_mid = w1 = w
    xp = namespace(w0, h)
    broadcast_batch(("omega", "dt/times"), tuple(w0.shape[:-1]), tuple(h.shape))
    psi0 = _initial(r0, w0)
    broadcast_batch(("omega (...)", "r0"), tuple(w0.shape[:-2]), tuple(psi0.shape[:-1]))
    if method == "exp":
        steps = _rotor_exp(-0.5 * w_mid * h[..., None]).components
    else:
        steps = _rk4_step_elements(_even(w0, -0.5), _even(w_mid, -0.5), _even(w1, -0.5), h,
                                   left=left)
    c = _prefix_product(steps, left=left)
    return _finish(psi0, c, sample_times, left)


# ---------------------------------------------------------------------------
# state-dependent rotor equation
# ---------------------------------------------------------------------------
def integrate_rotor_ode(
    rate: Callable[[Array, Array], Array],
    r0: Rotor,
    times: Any,
    *,
    frame: str = "body",
) -> RotorTrajectory:
    """RK4 for a rotor equation whose angular velocity depends on the state.

    Solves dpsi/dt = -1/2 psi I omega(t, psi) (``frame="body"``) or
    -1/2 I omega(t, psi) psi (``"space"``) with classical RK4 on the unnormalised
    even element psi (no renormalisation inside; the drift is reported).  Steps are
    sequential (a Python loop over the T steps, each vectorised over the batch).

    Args:
        rate: ``rate(t, psi) -> omega``; t a scalar array (the stage time, broadcast
            to the batch if ``times`` is batched: shape ``(...)``), psi the current
            unnormalised components ``(..., 4)``; returns omega ``(..., 3)``.
        r0: initial Rotor, batch ``(...)``.
        times: sample times ``(T+1,)`` or ``(..., T+1)``.
        frame: ``"body"`` or ``"space"``.

    Returns:
        :class:`RotorTrajectory` (rotors ``(..., T+1)`` normalised, norm_drift, times).

    Raises:
        ShapeError, OptionError, NonFiniteError, DTypeError as
        :func:`integrate_angular_velocity`.

    Examples
    --------
    >>> import numpy as np
    >>> from gavision import Rotor
    >>> spin = lambda t, psi: np.array([0.0, 0.0, 1.0])   # constant body rate about e3
    >>> traj = integrate_rotor_ode(spin, Rotor.identity(), np.linspace(0.0, np.pi / 2, 51))
    >>> np.round(traj.rotors[-1].apply([1.0, 0.0, 0.0]), 8) + 0.0
    array([0., 1., 0.])
    """
    _check_frame_method(frame, "rk4")
    left = frame == "space"
    if not isinstance(r0, Rotor):
        raise DTypeError(f"r0: expected a gavision.Rotor, got {type(r0).__name__}")
    psi, tt = as_floats(("r0", "times"), r0.components, times)
    check_last_dim(psi, "r0", 4)
    check_finite(psi, "r0")
    check_finite(tt, "times")
    if tt.ndim < 1 or tt.shape[-1] < 2:
        raise ShapeError(f"times: expected shape (..., T+1) with T >= 1, got {tuple(tt.shape)}")
    xp = namespace(psi, tt)

    def deriv(t: Array, y: Array) -> Array:
        om = as_float(rate(t, y), "rate(t, psi)", like=y)
        check_last_dim(om, "rate(t, psi)", 3)
        a = _even(om, -0.5)
        return K.even_mul(a, y) if left else K.even_mul(y, a)

    out = [psi + 0.0 * tt[..., :1]]
    y = out[0]
    for k in range(tt.shape[-1] - 1):
        t0, t1 = tt[..., k], tt[..., k + 1]
        h = (t1 - t0)[..., None]
        tm = t0 + 0.5 * (t1 - t0)
        k1 = deriv(t0, y)
        k2 = deriv(tm, y + 0.5 * h * k1)
        k3 = deriv(tm, y + 0.5 * h * k2)
        k4 = deriv(t1, y + h * k3)
        y = y + h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        out.append(y)
    full = xp.stack(out, axis=-2)
    norm = xp.linalg.vector_norm(full, axis=-1)
    return RotorTrajectory(Rotor(full / norm[..., None]), norm - 1.0, tt)


# ---------------------------------------------------------------------------
# Frenet frames
# ---------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class FrenetFrame:
    """Frenet-Serret frame of a sampled space curve (same fields for every option).

    Attributes:
        tangent, normal, binormal: ``(..., T, 3)`` unit vectors T, N, B = T x N.
        curvature: ``(..., T)`` kappa = |r' x r''| / |r'|^3 (1 / length unit).
        torsion: ``(..., T)`` tau = (r' x r'') . r''' / |r' x r''|^2 (0 where invalid).
        arclength: ``(..., T)`` s, cumulative trapezoid of |r'| du from 0.
        darboux: ``(..., T, 3)`` Darboux vector d = tau T + kappa B (rad per unit
            length): T' = d x T, N' = d x N, B' = d x B (derivatives in s).
        rotors: Rotor ``(..., T)`` with R e1 R~ = T, R e2 R~ = N, R e3 R~ = B.
        transported: Rotor ``(..., T)``: the frame evolved by the rotor equation
            dR/ds = -1/2 I d R from ``rotors[..., 0]`` (exact exponential steps of the
            step-averaged Darboux bivector); agrees with ``rotors`` to O(h^2).
        norm_drift: ``(..., T)`` of that integration.
        valid: ``(..., T)`` bool: curvature above the noise floor, so N, B, tau are
            defined.  Where False (straight pieces), N is an arbitrary unit normal to
            T, B = T x N and tau = 0 (all finite).
    """

    tangent: Array
    normal: Array
    binormal: Array
    curvature: Array
    torsion: Array
    arclength: Array
    darboux: Array
    rotors: Rotor
    transported: Rotor
    norm_drift: Array
    valid: Array


def _local_derivatives(f: Array, u: Array) -> tuple[Array, Array, Array, Array]:
    """First three derivatives d^m f / du^m along axis -2 of (..., T, C).

    At every sample a quartic is interpolated through 5 consecutive samples (centred,
    shifted inwards at the two ends) and differentiated: exact for quartics; errors
    O(h^4), O(h^3)/O(h^4) centred, O(h^2) for m = 1, 2, 3.  The 5x5 Vandermonde
    systems depend on u only and are inverted once (in offsets scaled by the local
    spacing, for conditioning).  Also returns that spacing (T,).
    """
    xp = namespace(f, u)
    n = u.shape[0]
    dev = array_api_compat.device(u)
    start = xp.clip(xp.arange(n, device=dev) - 2, 0, n - 5)
    win = start[:, None] + xp.arange(5, device=dev)[None, :]  # (T, 5)
    uw = xp.reshape(xp.take(u, xp.reshape(win, (-1,))), (n, 5))
    scale = (uw[:, 4] - uw[:, 0]) / 4.0
    delta = (uw - u[:, None]) / scale[:, None]  # (T, 5), dimensionless
    fact = xp.asarray([1.0, 1.0, 2.0, 6.0, 24.0], dtype=u.dtype, device=dev)
    powers = xp.stack([delta**m for m in range(5)], axis=-1) / fact  # V[k, m]
    weights = xp.linalg.inv(powers)  # (T, 5 coeffs, 5 samples)
    fw = xp.take(f, xp.reshape(win, (-1,)), axis=-2)
    fw = xp.reshape(fw, tuple(f.shape[:-2]) + (n, 5, f.shape[-1]))
    coef = xp.matmul(weights, fw)  # (..., T, 5, C): scaled derivatives
    sc = scale[:, None]
    return coef[..., 1, :] / sc, coef[..., 2, :] / sc**2, coef[..., 3, :] / sc**3, scale


def _any_normal(t: Array) -> Array:
    """A unit vector orthogonal to unit t, branch-free (cross with the least-aligned axis)."""
    xp = namespace(t)
    a = xp.abs(t)
    ex = xp.asarray([1.0, 0.0, 0.0], dtype=t.dtype, device=array_api_compat.device(t))
    ey = xp.asarray([0.0, 1.0, 0.0], dtype=t.dtype, device=array_api_compat.device(t))
    ez = xp.asarray([0.0, 0.0, 1.0], dtype=t.dtype, device=array_api_compat.device(t))
    use_x = (a[..., 0] <= a[..., 1]) & (a[..., 0] <= a[..., 2])
    use_y = ~use_x & (a[..., 1] <= a[..., 2])
    axis = xp.where(use_x[..., None], ex, xp.where(use_y[..., None], ey, ez))
    n = K.cross(t, axis)
    return n / xp.linalg.vector_norm(n, axis=-1, keepdims=True)


def frenet_frame(points: Array, u: Any = None) -> FrenetFrame:
    """Frenet-Serret frame, curvature, torsion and Darboux rotor transport of a curve.

    r(u) sampled at parameters u (any regular parametrisation); derivatives from the
    quartic through 5 consecutive samples (centred; shifted inwards at the ends), so
    kappa and tau are O(h^2) accurate or better at every sample, ends included.
    Round-off in the samples is amplified like eps |r| / h^3 in tau (and / h^2 in
    kappa): in float32 a helix sampled at h = 0.03 gives tau to ~3e-2 only, so sample
    coarser or pass float64 points for torsion.  The frame rotor R(s) solves the rotor equation
    dR/ds = -1/2 I d R with the Darboux vector d = tau T + kappa B, which is the
    Frenet-Serret system written for the rotor: x = R e_i R~ gives x' = d x x
    (Doran & Lasenby 2003, section 6.1; the Darboux bivector is I d).

    Args:
        points: ``(..., T, 3)`` curve samples, T >= 5.
        u: parameter values ``(T,)`` strictly increasing; default ``0, 1, ..., T-1``.

    Returns:
        :class:`FrenetFrame`.

    Raises:
        ShapeError (points not (..., T, 3) with T >= 5, u not (T,)), OptionError (u not
        increasing), NonFiniteError.  Straight pieces are flagged ``valid == False``.

    Examples
    --------
    >>> import numpy as np
    >>> u = np.linspace(0.0, 2 * np.pi, 201)
    >>> helix = np.stack([np.cos(u), np.sin(u), 0.5 * u], axis=-1)   # radius 1, pitch 0.5
    >>> fr = frenet_frame(helix, u)
    >>> round(float(np.median(fr.curvature)), 3), round(float(np.median(fr.torsion)), 3)
    (0.8, 0.4)
    """
    p = as_float(points, "points")
    check_last_dim(p, "points", 3, min_ndim=2)
    check_finite(p, "points")
    n = p.shape[-2]
    if n < 5:
        raise ShapeError(f"points: need at least 5 samples along axis -2, got {n}")
    xp = namespace(p)
    if u is None:
        uu = xp.arange(n, dtype=p.dtype, device=array_api_compat.device(p))
    else:
        uu = as_float(u, "u", like=p)
        if uu.ndim != 1 or uu.shape[0] != n:
            raise ShapeError(f"u: expected shape ({n},), got {tuple(uu.shape)}")
        check_finite(uu, "u")
        if bool(xp.any(uu[1:] - uu[:-1] <= 0)):
            raise OptionError("u: values must be strictly increasing")
    d1, d2, d3, spacing = _local_derivatives(p, uu)
    speed = xp.linalg.vector_norm(d1, axis=-1)
    tangent = d1 / speed[..., None]
    cr = K.cross(d1, d2)
    crn2 = xp.sum(cr * cr, axis=-1)
    crn = xp.sqrt(crn2)
    # noise floor of |r' x r''|: round-off in r'' is ~ 10 eps |r| / h^2 (5-point weights)
    mag = xp.linalg.vector_norm(p, axis=-1) + speed * spacing
    floor = 1e3 * _eps(p) * speed * mag / spacing**2
    valid = crn > floor
    one = 0.0 * crn + 1.0
    crn_safe = xp.where(valid, crn, one)
    binormal = xp.where(valid[..., None], cr / crn_safe[..., None], 0.0 * cr)
    fallback_n = _any_normal(tangent)
    normal = xp.where(valid[..., None], K.cross(binormal, tangent), fallback_n)
    binormal = xp.where(valid[..., None], binormal, K.cross(tangent, fallback_n))
    curvature = crn / speed**3
    torsion = xp.where(valid, xp.sum(cr * d3, axis=-1) / (crn_safe * crn_safe), 0.0 * crn)
    darboux = torsion[..., None] * tangent + curvature[..., None] * binormal
    ds = 0.5 * (speed[..., 1:] + speed[..., :-1]) * (uu[1:] - uu[:-1])
    arclength = xp.concat([0.0 * ds[..., :1], xp.cumulative_sum(ds, axis=-1)], axis=-1)
    frame_m = xp.stack([tangent, normal, binormal], axis=-1)  # columns T, N, B
    rotors = Rotor(K.matrix_to_rotor(frame_m))
    dmid = 0.5 * (darboux[..., 1:, :] + darboux[..., :-1, :])
    traj = integrate_angular_velocity(dmid, ds, Rotor(rotors.components[..., 0, :]),
                                      frame="space", method="exp")
    return FrenetFrame(tangent, normal, binormal, curvature, torsion, arclength, darboux,
                       rotors, traj.rotors, traj.norm_drift, valid)


def _eps(x: Array) -> float:
    return eps(x)
