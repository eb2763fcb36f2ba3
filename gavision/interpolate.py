"""Rotor interpolation: slerp, the Lie path, Slerp / RotorSpline objects, pose splines.

Conventions (see ``docs/conventions.md``): rotor components
``(..., 4) = (s, b23, b31, b12)``; R = exp(-theta I n / 2) rotates by +theta about n,
identical to ``scipy.spatial.transform.Rotation.from_rotvec(theta n)``; composition
``R2 * R1`` applies R1 first.  A rotation vector ``rotvec = theta n`` corresponds to the
rotor ``exp(-I rotvec / 2)``, i.e. the bivector with components ``-rotvec / 2``.

Shortest path.  R and -R are the same rotation; every interpolant here first aligns
the relative rotor q = R~0 R1 to ``<q>_0 >= 0`` so that it turns through the smaller
angle (<= pi).  At exactly pi apart (``<q>_0 == 0``) both arcs are equally short; the
tie is broken as scipy's ``as_rotvec`` / canonical quaternion does (first non-zero
quaternion component positive, :meth:`Rotor.canonical`), so Slerp / RotorSpline pick
scipy's arc even there.
Interpolants reproduce the key *rotations*; the key rotor may come back as -R1.

Time-keyed objects (:class:`Slerp`, :class:`RotorSpline`, :class:`PoseSpline`) take
keys ``times`` of shape ``(N,)`` shared by the whole batch and rotors of batch shape
``(..., N)`` (the key axis is the last batch axis).  Evaluating at times of shape
``S`` gives batch shape ``(..., *S)``.

References: K. Shoemake, "Animating rotation with quaternion curves", SIGGRAPH 1985
(slerp); C. Doran, A. Lasenby, "Geometric Algebra for Physicists", CUP 2003, sections
2.7 and 4.2 (rotors, exponentials, Lie path); "Smooth attitude interpolation", the note
behind scipy's ``RotationSpline`` (https://github.com/scipy/scipy/files/2932755/
attitude_interpolation.pdf), whose C^2 spline is reproduced here.
"""

from __future__ import annotations

from typing import Any

import array_api_compat

from .kernels import rotor as K
from ._backend import as_float, as_floats, broadcast_batch, check_finite, check_last_dim, namespace
from .errors import DTypeError, OptionError, ShapeError
from .kernels import rotor_native
from .validation import check_int, check_real
from .pose import Pose
from .rotor import Rotor
from .rotor import exp as _rotor_exp
from .rotor import log as _rotor_log

Array = Any

__all__ = [
    "PoseSpline",
    "RotorSpline",
    "Slerp",
    "lie_path",
    "midpoint",
    "slerp",
]


# ---------------------------------------------------------------------------
# small helpers
# ---------------------------------------------------------------------------
def _components(r: Any, name: str) -> Array:
    if not isinstance(r, Rotor):
        raise DTypeError(f"{name}: expected a gavision.Rotor, got {type(r).__name__}")
    c = as_float(r.components, name)
    check_last_dim(c, name, 4)
    return c


def _const(x: Array, value: float) -> Array:
    xp = namespace(x)
    return xp.asarray(value, dtype=x.dtype, device=array_api_compat.device(x))


def _sq(v: Array) -> Array:
    xp = namespace(v)
    return xp.sum(v * v, axis=-1)


def _align(q: Array) -> Array:
    """Flip q to the hemisphere <q>_0 >= 0 (shortest arc), scipy's tie-break at 0."""
    return Rotor(q).canonical().components


def _relative(a: Array, b: Array) -> Array:
    """Shortest-arc relative rotor q = R~a R_b, aligned to <q>_0 >= 0."""
    return _align(K.even_mul(K.even_reverse(a), b))


def _poly(x2: Array, coeffs: tuple[float, ...]) -> Array:
    """sum_k coeffs[k] * x2**k by Horner."""
    out = coeffs[-1] + 0.0 * x2
    for c in coeffs[-2::-1]:
        out = out * x2 + c
    return out


def _rotor_pow(q: Array, t: Array) -> Array:
    """q**t = exp(t log q) for unit q with <q>_0 >= 0, branch-free and smooth.

    With q = w + I v, s = |v|, half-angle phi = atan2(s, w):
    q**t = cos(t phi) + v sin(t phi) / s = cos(y) + v t (phi / s) sinc(y), y = t phi.
    phi/s and sinc(y) are evaluated from s^2 and y^2 (Taylor series near 0), so the
    value and its gradient stay finite at s = 0 (identical endpoints).
    """
    xp = namespace(q, t)
    w = q[..., 0]
    v = q[..., 1:4]
    s2 = _sq(v)
    small = s2 < 1e-8
    one = _const(s2, 1.0)
    # phi / s: exact from atan2 away from 0; series of atan(x)/x / w with x = s/w near 0
    s_safe = xp.sqrt(xp.where(small, one, s2))
    w_safe = xp.where(small, w, one)
    x2 = s2 / (w_safe * w_safe)
    ratio_series = _poly(x2, (1.0, -1.0 / 3.0, 1.0 / 5.0, -1.0 / 7.0)) / w_safe
    ratio = xp.where(small, ratio_series, xp.atan2(s_safe, w) / s_safe)
    s = xp.where(s2 > 0, xp.sqrt(xp.where(s2 > 0, s2, one)), 0.0 * s2)
    y = t * ratio * s
    y2 = t * t * ratio * ratio * s2
    ysmall = y2 < 1e-6
    y_safe = xp.where(ysmall, one, y)
    sinc = xp.where(ysmall, _poly(y2, (1.0, -1.0 / 6.0, 1.0 / 120.0, -1.0 / 5040.0)),
                    xp.sin(y_safe) / y_safe)
    cos = xp.where(ysmall, _poly(y2, (1.0, -0.5, 1.0 / 24.0, -1.0 / 720.0)), xp.cos(y))
    return xp.concat([cos[..., None], v * (t * ratio * sinc)[..., None]], axis=-1)


def _exp_bivector(b: Array) -> Array:
    """Rotor components of exp(B), B with components (b23, b31, b12) (rotor.exp)."""
    return _rotor_exp(b).components


def _log_rotor(c: Array) -> Array:
    """Bivector components (..., 3) of the principal log of unit components (rotor.log)."""
    return _rotor_log(Rotor(c))


def _rotvec_of(q: Array) -> Array:
    """Rotation vector theta n, theta in [0, pi], of rotor components (scipy as_rotvec)."""
    return Rotor(q).as_rotvec()


def _rotor_of_rotvec(rv: Array) -> Array:
    return Rotor.from_rotvec(rv).components


# ---------------------------------------------------------------------------
# two-point interpolation
# ---------------------------------------------------------------------------
def slerp(r0: Rotor, r1: Rotor, t: Any, *, outer: bool = False) -> Rotor:
    """Spherical linear interpolation along the shortest arc.

    R(t) = R0 (R~0 R1)^t = R0 exp(t log(R~0 R1)), with R~0 R1 sign-aligned so that its
    scalar part is >= 0 (turn angle <= pi).  Equivalent to Shoemake's
    (sin((1-t)W) R0 + sin(t W) R1) / sin W, but evaluated through the relative rotor with
    series near W = 0, so identical endpoints give exact results and finite gradients.
    ``t`` outside [0, 1] extrapolates along the same great circle.

    Args:
        r0, r1: Rotors of batch shapes ``B0`` and ``B1``.
        t: interpolation parameter(s) (dimensionless), array of shape ``S``.
        outer: output batch shape rule.  False (default): NumPy broadcasting,
            result batch ``broadcast(B0, B1, S)``.  True: every t against every rotor
            pair, result batch ``S + broadcast(B0, B1)`` (roma's ``steps`` rule).

    Returns:
        Rotor of the batch shape above; R(0) = R0, R(1) = +-R1 (same rotation).

    Raises:
        DTypeError (not Rotors / bad dtype), ShapeError (shapes do not broadcast),
        NonFiniteError (t not finite).

    Example:
        >>> import numpy as np
        >>> from gavision import Rotor
        >>> r1 = Rotor(np.array([0.0, 0.0, 0.0, -1.0]))       # pi about e3
        >>> r = slerp(Rotor.identity(), r1, 0.5)
        >>> np.round(r.apply([1.0, 0.0, 0.0]), 12) + 0.0       # quarter turn
        array([0., 1., 0.])
    """
    a = _components(r0, "r0")
    b = _components(r1, "r1")
    a, b, tt = as_floats(("r0", "r1", "t"), a, b, t)
    check_finite(tt, "t")
    xp = namespace(a, b, tt)
    batch = broadcast_batch(("r0", "r1"), tuple(a.shape[:-1]), tuple(b.shape[:-1]))
    if outer:
        tt = xp.reshape(tt, tuple(tt.shape) + (1,) * len(batch))
    else:
        broadcast_batch(("r0, r1", "t"), batch, tuple(tt.shape))
        # numpy: the native kernel (None: not eligible); a scalar t as one element
        out = rotor_native.slerp(a, b, tt.reshape(1) if tt.ndim == 0 else tt)
        if out is not None:
            return Rotor._unit(out)
    q = _relative(a, b)
    return Rotor(K.even_mul(a, _rotor_pow(q, tt)))


def lie_path(r0: Rotor, r1: Rotor, t: Any) -> Rotor:
    """The one-parameter-subgroup path R(t) = R0 exp(t B) with exp(B) = R~0 R1.

    B = log(R~0 R1) is taken on the shortest arc (scalar part of R~0 R1 made >= 0),
    so this is the geodesic of SO(3) and equals :func:`slerp` (tests pin this to
    ~1e-15).  It is computed literally with :func:`gavision.rotor.exp` / ``log``;
    use :func:`slerp` for gradients at identical endpoints.

    Args:
        r0, r1: Rotors, batch shapes broadcasting with the shape of ``t``.
        t: path parameter(s), any shape broadcasting with the rotors.

    Returns:
        Rotor, batch ``broadcast(B0, B1, S)``.

    Examples
    --------
    >>> import numpy as np
    >>> from gavision import Rotor
    >>> r0, r1 = Rotor.identity(), Rotor.from_rotvec([np.pi / 2, 0.0, 0.0])
    >>> np.round(lie_path(r0, r1, 0.5).as_rotvec(), 12) + 0.0
    array([0.78539816, 0.        , 0.        ])
    """
    a = _components(r0, "r0")
    b = _components(r1, "r1")
    a, b, tt = as_floats(("r0", "r1", "t"), a, b, t)
    check_finite(tt, "t")
    broadcast_batch(("r0", "r1", "t"), tuple(a.shape[:-1]), tuple(b.shape[:-1]), tuple(tt.shape))
    bv = _log_rotor(_relative(a, b))
    return Rotor(K.even_mul(a, _exp_bivector(bv * tt[..., None])))


def midpoint(r0: Rotor, r1: Rotor) -> Rotor:
    """Geodesic midpoint by add-and-normalise: normalise(R0 + sign R1).

    sign = sign(<R~0 R1>_0) (shortest arc; at exactly pi scipy's tie-break, as
    :func:`slerp`), computed as R0 (1 + q) with q = sign R~0 R1.  Since
    |1 + q|^2 = 2 + 2 <q>_0 >= 2 this never divides by zero, and it equals
    slerp(r0, r1, 1/2): the sum of two unit rotors bisects their arc.

    Args:
        r0, r1: Rotors with broadcasting batch shapes.

    Returns:
        Rotor, batch ``broadcast(B0, B1)``.

    Examples
    --------
    >>> import numpy as np
    >>> from gavision import Rotor
    >>> m = midpoint(Rotor.identity(), Rotor.from_rotvec([0.0, 1.0, 0.0]))
    >>> np.round(m.as_rotvec(), 12) + 0.0
    array([0. , 0.5, 0. ])
    """
    a = _components(r0, "r0")
    b = _components(r1, "r1")
    a, b = as_floats(("r0", "r1"), a, b)
    xp = namespace(a, b)
    broadcast_batch(("r0", "r1"), tuple(a.shape[:-1]), tuple(b.shape[:-1]))
    q = _relative(a, b)
    one = xp.concat([q[..., :1] * 0.0 + 1.0, q[..., 1:] * 0.0], axis=-1)
    return Rotor(K.normalize(K.even_mul(a, one + q)))


# ---------------------------------------------------------------------------
# keyed interpolators
# ---------------------------------------------------------------------------
def _check_keys(times: Any, rotors: Any, cls: str, *, cubic: bool = False
                ) -> tuple[Array, Array]:
    c = _components(rotors, "rotors")
    tt, c = as_floats(("times", "rotors"), times, c)
    if tt.ndim != 1:
        raise ShapeError(f"times: expected a 1-dimensional array, got shape {tuple(tt.shape)}")
    n = tt.shape[0]
    if n < 2:
        raise ShapeError(f"times: {cls} needs at least 2 keys, got {n}")
    if c.ndim < 2 or c.shape[-2] != n:
        raise ShapeError(
            f"rotors: expected batch shape (..., {n}) (one rotor per key time), "
            f"got {tuple(c.shape[:-1])}"
        )
    check_finite(tt, "times")
    check_finite(c, "rotors")
    xp = namespace(tt)
    dt = tt[1:] - tt[:-1]
    if bool(xp.any(dt <= 0)):
        raise OptionError("times: values must be in strictly increasing order")
    lo, hi = _SPACING[str(tt.dtype).endswith("float32")]
    if cubic and not bool(xp.all((dt >= lo) & (dt <= hi))):
        # the cubic's coefficients carry dt^-3 .. dt^3: outside this range they over- or
        # underflow; rescale the time axis instead
        raise OptionError(
            f"times: key spacing must lie within [{lo:g}, {hi:g}] (got spacings from "
            f"{float(xp.min(dt)):g} to {float(xp.max(dt)):g}); rescale the times"
        )
    return tt, c


# usable key spacings (float64, float32): dt^3 and dt^-3 stay finite and normal
_SPACING = {False: (1e-60, 1e60), True: (1e-8, 1e8)}


def _eval_times(t: Any, keys: Array, name: str = "times") -> tuple[Array, Array, tuple[int, ...]]:
    """Evaluation times flattened to (M,), the keys in their library, and t's shape.

    Mixed inputs follow the package rule: a torch ``t`` on a numpy-keyed object (or the
    reverse) computes in torch; stored arrays are moved with :func:`_match`.
    """
    tt, kk = as_floats((name, "keys"), t, keys)
    check_finite(tt, name)
    xp = namespace(tt)
    shape = tuple(tt.shape)
    return xp.reshape(tt, (-1,)), kk, shape


def _rotations_alias(rotors: Any, rotations: Any) -> Any:
    """``rotations=`` is scipy's keyword for the key rotors; accept either name."""
    if rotations is None:
        if rotors is None:
            raise ShapeError("rotors: the key rotors are required")
        return rotors
    if rotors is not None:
        raise OptionError("rotations: give rotors or rotations (scipy's name), not both")
    return rotations


def _match(x: Array, like: Array) -> Array:
    """A stored array moved to the library / device / dtype of the evaluation times."""
    return as_float(x, "times", like=like)


class Slerp:
    """Piecewise slerp between key rotors, with scipy ``Slerp`` semantics.

    R(t) = R_k (R~_k R_{k+1})^alpha, alpha = (t - t_k) / (t_{k+1} - t_k) for
    t_k <= t <= t_{k+1} (shortest arc on every segment).  Evaluation outside
    ``[times[0], times[-1]]`` raises, like scipy.

    Args:
        times: key times, shape ``(N,)``, N >= 2, strictly increasing.
        rotors: Rotor of batch shape ``(..., N)`` (key axis last).

    Raises:
        ShapeError (times not 1-D, N < 2, rotors not ``(..., N)``), OptionError (times
        not strictly increasing), NonFiniteError.

    Calling ``slerp_obj(t)`` with ``t`` of shape ``S`` (scalar allowed) returns a Rotor of
    batch shape ``(..., *S)``; OptionError (a ValueError) if any t is out of range.

    Examples
    --------
    >>> import numpy as np
    >>> from gavision import Rotor
    >>> keys = Rotor.from_rotvec([[0.0, 0.0, 0.0], [0.0, 0.0, np.pi / 2]])
    >>> s = Slerp([0.0, 1.0], keys)
    >>> np.round(s(0.5).as_rotvec(), 12) + 0.0
    array([0.        , 0.        , 0.78539816])
    >>> s([0.0, 0.25, 1.0]).shape
    (3,)
    """

    def __init__(self, times: Any, rotors: Rotor | None = None, *,
                 rotations: Rotor | None = None) -> None:
        rotors = _rotations_alias(rotors, rotations)
        tt, c = _check_keys(times, rotors, "Slerp")
        self.times = tt
        self._dt = tt[1:] - tt[:-1]
        self._left = c[..., :-1, :]
        self._rel = _relative(c[..., :-1, :], c[..., 1:, :])

    def __call__(self, times: Any) -> Rotor:
        tf, keys, shape = _eval_times(times, self.times)
        xp = namespace(tf)
        idx = xp.searchsorted(keys, tf, side="left") - 1
        idx = xp.where(tf == keys[0], 0 * idx, idx)
        bad = (idx < 0) | (idx > keys.shape[0] - 2)
        if bool(xp.any(bad)):
            raise OptionError(
                f"times: interpolation times must be within the range "
                f"[{float(keys[0])}, {float(keys[-1])}], both inclusive"
            )
        alpha = (tf - xp.take(keys, idx)) / xp.take(_match(self._dt, tf), idx)
        left = xp.take(_match(self._left, tf), idx, axis=-2)
        rel = xp.take(_match(self._rel, tf), idx, axis=-2)
        out = K.even_mul(left, _rotor_pow(rel, alpha))
        lead = tuple(out.shape[:-2])
        return Rotor(xp.reshape(out, lead + shape + (4,)))


# ---- scipy RotationSpline machinery, branch-free -----------------------------------
# Series (in x^2, x = |rotvec|) used below x^2 < 0.5, where the closed forms cancel.
_RK1 = (1 / 2, -1 / 24, 1 / 720, -1 / 40320, 1 / 3628800, -1 / 479001600, 1 / 87178291200)
_RK2 = (1 / 6, -1 / 120, 1 / 5040, -1 / 362880, 1 / 39916800, -1 / 6227020800,
        1 / 1307674368000)
_AK = (1 / 12, 1 / 720, 1 / 30240, 1 / 1209600, 1 / 47900160, 691 / 1307674368000,
       1 / 74724249600)
_N1 = (1 / 12, -1 / 180, 1 / 6720, -1 / 453600, 1 / 47900160, -1 / 7264857600,
       1 / 1494484992000)
_N2 = (-1 / 60, 1 / 1260, -1 / 60480, 1 / 4989600, -1 / 622702080, 1 / 108972864000,
       -1 / 25406244864000)
_SERIES_X2 = 0.5


def _coeffs(rv: Array) -> dict[str, Array]:
    """k-factors of the rotation-vector kinematics at rv (..., 3), keyed by name."""
    xp = namespace(rv)
    x2 = _sq(rv)
    one = _const(x2, 1.0)
    small = x2 < _SERIES_X2
    x = xp.sqrt(xp.where(small, one, x2))
    sx, cx = xp.sin(x), xp.cos(x)
    exact = {
        "rk1": (1 - cx) / x**2,
        "rk2": (x - sx) / x**3,
        "ak": (1 - 0.5 * x / xp.tan(0.5 * x)) / x**2,
        "n1": (2 * (1 - cx) - x * sx) / x**4,
        "n2": (-2 * x + 3 * sx - x * cx) / x**5,
    }
    series = {"rk1": _RK1, "rk2": _RK2, "ak": _AK, "n1": _N1, "n2": _N2}
    return {k: xp.where(small, _poly(x2, series[k]), exact[k]) for k in exact}


def _rate_from_rvdot(rv: Array, rvd: Array, k: dict[str, Array] | None = None) -> Array:
    """Body angular rate J_r(rv) rvd = rvd - k1 rv x rvd + k2 rv x (rv x rvd)."""
    k = _coeffs(rv) if k is None else k
    c = K.cross(rv, rvd)
    return rvd - k["rk1"][..., None] * c + k["rk2"][..., None] * K.cross(rv, c)


def _nonlinear(rv: Array, rvd: Array, k: dict[str, Array] | None = None) -> Array:
    """Quadratic term of the angular acceleration (scipy's delta_beta)."""
    xp = namespace(rv, rvd)
    k = _coeffs(rv) if k is None else k
    dp = xp.sum(rv * rvd, axis=-1)[..., None]
    cp = K.cross(rv, rvd)
    ccp = K.cross(rv, cp)
    dccp = K.cross(rvd, cp)
    return dp * (k["n1"][..., None] * cp + k["n2"][..., None] * ccp) + k["rk2"][..., None] * dccp


def _skew(v: Array) -> Array:
    xp = namespace(v)
    z = 0.0 * v[..., 0]
    x, y, w = v[..., 0], v[..., 1], v[..., 2]
    return xp.stack(
        [xp.stack([z, -w, y], axis=-1), xp.stack([w, z, -x], axis=-1),
         xp.stack([-y, x, z], axis=-1)], axis=-2)


def _eye3(like: Array) -> Array:
    xp = namespace(like)
    return xp.eye(3, dtype=like.dtype, device=array_api_compat.device(like))


def _matvec(m: Array, v: Array) -> Array:
    xp = namespace(m, v)
    return xp.matmul(m, v[..., None])[..., 0]


def _block_cr_solve(low: Array, diag: Array, up: Array, rhs: Array) -> Array:
    """Solve a block-tridiagonal system by block cyclic reduction (vectorised).

    Row r reads  low_r x_{r-1} + diag_r x_r + up_r x_{r+1} = rhs_r  (r = 0..m-1), with
    blocks (..., m, k, k) and rhs (..., m, k); ``low[..., 0]`` and ``up[..., m-1]`` are
    ignored.  Each level eliminates the odd unknowns from the even rows
    (log2 m levels, every level one batched pass), then back-substitutes them.
    Needs the odd diagonal blocks invertible at every level, which holds for the block
    diagonally dominant systems of the splines here (no pivoting).
    """
    xp = namespace(low, diag, up, rhs)
    m = diag.shape[-3]
    zero_blk = 0.0 * diag[..., :1, :, :]
    low = xp.concat([zero_blk, low[..., 1:, :, :]], axis=-3)
    up = xp.concat([up[..., :-1, :, :], zero_blk], axis=-3)
    return _cr(low, diag, up, rhs, m)


def _cr(low: Array, diag: Array, up: Array, rhs: Array, m: int) -> Array:
    xp = namespace(low, diag, up, rhs)
    if m == 1:
        return _matvec(xp.linalg.inv(diag[..., 0, :, :]), rhs[..., 0, :])[..., None, :]
    mo, me = m // 2, (m + 1) // 2
    dinv = xp.linalg.inv(diag[..., 1::2, :, :])  # (..., mo, k, k)
    lo, uo, bo = low[..., 1::2, :, :], up[..., 1::2, :, :], rhs[..., 1::2, :]
    zb = 0.0 * diag[..., :1, :, :]
    zv = 0.0 * rhs[..., :1, :]
    # for even row e the odd neighbours are odd items e-1 (left) and e (right)

    def left(a: Array, z: Array, axis: int) -> Array:  # odd item e-1 for even e
        a = xp.concat([z, a], axis=axis)
        return a[..., :me, :, :] if axis == -3 else a[..., :me, :]

    def right(a: Array, z: Array, axis: int) -> Array:  # odd item e for even e
        if me > mo:
            a = xp.concat([a, z], axis=axis)
        return a

    le, de, ue = low[..., 0::2, :, :], diag[..., 0::2, :, :], up[..., 0::2, :, :]
    be = rhs[..., 0::2, :]
    alpha = -xp.matmul(le, left(dinv, zb, -3))
    gamma = -xp.matmul(ue, right(dinv, zb, -3))
    new_d = de + xp.matmul(alpha, left(uo, zb, -3)) + xp.matmul(gamma, right(lo, zb, -3))
    new_l = xp.matmul(alpha, left(lo, zb, -3))
    new_u = xp.matmul(gamma, right(uo, zb, -3))
    new_b = be + _matvec(alpha, left(bo, zv, -2)) + _matvec(gamma, right(bo, zv, -2))
    xe = _cr(new_l, new_d, new_u, new_b, me)  # (..., me, k)
    x_right = xe[..., 1:, :] if me > mo else xp.concat([xe[..., 1:, :], 0.0 * xe[..., :1, :]],
                                                       axis=-2)
    xo = _matvec(dinv, bo - _matvec(lo, xe[..., :mo, :]) - _matvec(uo, x_right[..., :mo, :]))
    pair = xp.stack([xe[..., :mo, :], xo], axis=-2)  # (..., mo, 2, k)
    out = xp.reshape(pair, tuple(pair.shape[:-3]) + (2 * mo, pair.shape[-1]))
    if me > mo:
        out = xp.concat([out, xe[..., mo:, :]], axis=-2)
    return out


class RotorSpline:
    """C^2 rotor spline with continuous angular rate and acceleration (scipy RotationSpline).

    On segment k, R(t) = R_k exp(-I theta_k(tau) / 2), tau = t - t_k, with theta_k a cubic
    rotation-vector curve: theta_k(0) = 0, theta_k(dt_k) = rotvec(R~_k R_{k+1}) (shortest
    arc), theta_k'(0) = w_k and theta_k'(dt_k) = A(rotvec_k) w_{k+1}, where w_k is the
    body angular rate at key k and A(rv) = I + [rv]x/2 + ((1 - (x/2) cot(x/2))/x^2)[rv]x^2
    maps rates to rotation-vector derivatives.  Continuity of the angular acceleration
    at the inner keys gives a block-tridiagonal system in w_1..w_{N-2} (boundary rates
    w_0 = rotvec_0 / dt_0 and w_{N-1} = rotvec_{N-2} / dt_{N-2}, as scipy), nonlinear
    through the quadratic acceleration term; it is solved by scipy's fixed-point
    iteration (at most ``max_iter`` block-Thomas solves, stop when every change is below
    ``tol (1 + |w|)``), per problem of the batch exactly as scipy iterates it alone.
    Body angular rate (order 1) and acceleration (order 2) are in the rotating frame:
    dR/dt = -1/2 R (I omega_body), rad/s and rad/s^2, as scipy's.

    Failure: the fixed-point iteration can diverge when keys are far apart relative to
    uneven time steps (scipy then raises or returns inf/NaN).  Such a problem is marked
    ``converged == False`` and keeps its first iterate: a finite C^1 spline through the
    keys whose acceleration is not continuous.  Problems that do not meet the tolerance
    within ``max_iter`` are also ``converged == False`` but keep their last iterate,
    as scipy does silently (with scipy's 10 iterations this is common for large random
    turns between keys: the acceleration is then continuous only to the last change;
    raise ``max_iter`` for an exactly C^2 result).

    Departures from scipy (at round-off level, tested): batched over leading dims; the
    k-factors use series below |rotvec|^2 < 0.5 instead of scipy's closed forms down to
    |rotvec| = 1e-4, which lose up to ~1e-8 relative accuracy there to cancellation
    (and scipy's series coefficient ``nm**2 / 12604`` should read ``/ 1260``).

    Attributes:
        times: the key times ``(N,)``.
        converged: bool array, batch shape ``(...)``: the C^2 solve converged.

    Args:
        times: key times ``(N,)``, N >= 2, strictly increasing (seconds).
        rotors: Rotor of batch shape ``(..., N)``.
        max_iter, tol: fixed-point iteration controls (scipy: 10, 1e-9): an integer >= 1 and
            a positive finite number (OptionError otherwise).

    Call ``spline(t, order=0)``: t of shape ``S``; order 0 -> Rotor ``(..., *S)``,
    1 -> angular rate ``(..., *S, 3)`` rad/s, 2 -> angular acceleration ``(..., *S, 3)``.
    Times outside the key range extrapolate the end cubics (as scipy).

    Raises:
        ShapeError, OptionError, NonFiniteError as :class:`Slerp`; OptionError for an
        order other than 0, 1, 2.

    Examples
    --------
    >>> import numpy as np
    >>> from gavision import Rotor
    >>> keys = Rotor.from_rotvec([[0.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, 1.0, 1.0]])
    >>> spline = RotorSpline([0.0, 1.0, 2.0], keys)
    >>> bool(np.allclose(spline([0.0, 1.0, 2.0]).as_matrix(), keys.as_matrix()))
    True
    >>> spline([0.5, 1.5], 1).shape    # angular rate (..., 3)
    (2, 3)
    """

    # scipy RotationSpline's class attributes (the defaults of max_iter and tol)
    MAX_ITER = 10
    TOL = 1e-9

    def __init__(self, times: Any, rotors: Rotor | None = None, *, max_iter: int = 10,
                 tol: float = 1e-9, rotations: Rotor | None = None):
        max_iter = check_int("max_iter", max_iter, 1)
        tol = check_real("tol", tol, positive=True, allow_zero=False)
        rotors = _rotations_alias(rotors, rotations)
        tt, c = _check_keys(times, rotors, "RotorSpline", cubic=True)
        xp = namespace(tt, c)
        dt = tt[1:] - tt[:-1]
        rv = _rotvec_of(_relative(c[..., :-1, :], c[..., 1:, :]))  # (..., N-1, 3)
        rates = rv / dt[:, None]
        if tt.shape[0] == 2:
            w_start, rv_dot_end = rates, rates
            ok = xp.ones(tuple(rates.shape[:-2]), dtype=xp.bool,
                         device=array_api_compat.device(rates))
        else:
            w_start, rv_dot_end, ok = self._solve(dt, rates, rv, max_iter, tol)
        self.converged = ok
        d = dt[:, None]
        c0 = (-2 * rv + d * w_start + d * rv_dot_end) / d**3
        c1 = (3 * rv - 2 * d * w_start - d * rv_dot_end) / d**2
        self.times = tt
        self._left = c
        self._coef = xp.stack([c0, c1, w_start], axis=-2)  # (..., N-1, 3, 3)

    @staticmethod
    def _solve(dt: Array, rates: Array, rv: Array, max_iter: int,
               tol: float) -> tuple[Array, Array, Array]:
        xp = namespace(dt, rates, rv)
        eye = _eye3(rv)
        k = _coeffs(rv)
        sk = _skew(rv)
        sk2 = xp.matmul(sk, sk)
        amat = eye + 0.5 * sk + k["ak"][..., None, None] * sk2  # rate -> rotvec dot
        ainv = eye - k["rk1"][..., None, None] * sk + k["rk2"][..., None, None] * sk2
        m = dt.shape[0] - 1  # unknown inner rates w_1 .. w_{N-2}
        dtc = dt[:, None, None]
        low = 2 * ainv[..., :m, :, :] / dtc[:m]  # multiplies w_r (row r)
        up = 2 * amat[..., 1:, :, :] / dtc[1:]  # multiplies w_{r+2} (row r)
        diag = 4 * (1 / dt[:-1] + 1 / dt[1:])  # (m,)
        w0 = rates[..., 0, :]
        wl = rates[..., -1, :]
        b0 = 6 * (rv[..., :-1, :] / dt[:-1, None] ** 2 + rv[..., 1:, :] / dt[1:, None] ** 2)
        fix0 = 2 / dt[0] * _matvec(ainv[..., 0, :, :], w0)
        fixl = 2 / dt[-1] * _matvec(amat[..., -1, :, :], wl)
        zeros = 0.0 * b0
        b0 = b0 - xp.concat([fix0[..., None, :], zeros[..., 1:, :]], axis=-2)
        b0 = b0 - xp.concat([zeros[..., :-1, :], fixl[..., None, :]], axis=-2)
        dblk = diag[:, None, None] * eye + 0.0 * low
        # Fixed-point iteration, per problem exactly scipy's: a problem stops updating
        # once it meets scipy's test; one whose iterate blows up (scipy would produce
        # inf/NaN or raise) is frozen and falls back to its first iterate.
        w = rates  # rows 0..m-1 hold w_1..w_{N-2}; last row w_{N-1} fixed
        batch = tuple(rates.shape[:-2])
        active = xp.ones(batch, dtype=xp.bool, device=array_api_compat.device(rates))
        diverged = ~active
        bound = 1e8 * (1.0 + xp.max(xp.abs(rates), axis=(-2, -1)))
        first = None
        for _ in range(max_iter):
            rvd = _matvec(amat, w)
            rhs = b0 - _nonlinear(rv[..., :-1, :], rvd[..., :-1, :], None)
            new = _block_cr_solve(low, dblk, up, rhs)
            finite = xp.all(xp.abs(new) < bound[..., None, None], axis=(-2, -1))
            new = xp.where(finite[..., None, None], new, w[..., :-1, :])
            if first is None:
                first = new
            delta = xp.abs(new - w[..., :-1, :])
            done = xp.all(delta < tol * (1 + xp.abs(new)), axis=(-2, -1))
            upd = (active & finite)[..., None, None]
            w = xp.concat([xp.where(upd, new, w[..., :-1, :]), wl[..., None, :]], axis=-2)
            diverged = diverged | (active & ~finite)
            active = active & finite & ~done
            if not bool(xp.any(active)):
                break
        failed = active | diverged
        inner = xp.where(diverged[..., None, None], first, w[..., :-1, :])
        w = xp.concat([inner, wl[..., None, :]], axis=-2)
        rvd = _matvec(amat, w)
        w_start = xp.concat([w0[..., None, :], w[..., :-1, :]], axis=-2)
        return w_start, rvd, ~failed

    def _segments(self, t: Any) -> tuple[Array, Array, Array, tuple[int, ...]]:
        tf, keys, shape = _eval_times(t, self.times)
        xp = namespace(tf)
        nseg = keys.shape[0] - 1
        idx = xp.searchsorted(keys, tf, side="right") - 1
        idx = xp.clip(idx, 0, nseg - 1)
        tau = tf - xp.take(keys, idx)
        coef = xp.take(_match(self._coef, tf), idx, axis=-3)  # (..., M, 3, 3)
        return idx, tau, coef, shape

    def __call__(self, times: Any, order: int = 0) -> Any:
        if order not in (0, 1, 2):
            raise OptionError(f"order: must be 0, 1 or 2, got {order!r}")
        idx, tau, coef, shape = self._segments(times)
        xp = namespace(tau, coef)
        tc = tau[:, None]
        c0, c1, c2 = coef[..., 0, :], coef[..., 1, :], coef[..., 2, :]
        rv = ((c0 * tc + c1) * tc + c2) * tc
        if order == 0:
            left = xp.take(_match(self._left, tau), idx, axis=-2)
            out = K.even_mul(left, _rotor_of_rotvec(rv))
            return Rotor(xp.reshape(out, tuple(out.shape[:-2]) + shape + (4,)))
        rvd = (3 * c0 * tc + 2 * c1) * tc + c2
        k = _coeffs(rv)
        if order == 1:
            out = _rate_from_rvdot(rv, rvd, k)
        else:
            rvdd = 6 * c0 * tc + 2 * c1
            out = _rate_from_rvdot(rv, rvdd, k) + _nonlinear(rv, rvd, k)
        return xp.reshape(out, tuple(out.shape[:-2]) + shape + (3,))


# ---------------------------------------------------------------------------
# rigid poses
# ---------------------------------------------------------------------------
class PoseSpline:
    """Interpolate rigid poses (rotor, translation) keyed by time, e.g. camera trajectories.

    Scheme: the rotor part and the translation part are interpolated separately on the
    same key times (a "split" interpolation, not the SE(3)/screw one):

    * ``rotation="spline"`` (default): :class:`RotorSpline` (C^2 rotation);
      ``rotation="slerp"``: :class:`Slerp` (piecewise geodesic);
    * ``translation="cubic"`` (default): natural cubic spline per coordinate (C^2,
      zero second derivative at the end keys; equals
      ``scipy.interpolate.CubicSpline(times, t, bc_type="natural")``);
      ``translation="linear"``: piecewise linear.

    The translation is interpolated as given.  For ``cam_from_world`` poses
    (x_cam = R X R~ + t) the camera centre is c = -R~ t R; interpolating centres
    (pass ``R~ t R`` negated, then convert back) gives physically smoother camera paths
    than interpolating t, which mixes rotation into position.

    Args:
        times: key times ``(N,)``, strictly increasing.
        rotors: Rotor, batch ``(..., N)``.
        translations: ``(..., N, 3)`` (same units as wanted out).

    Call ``pose(t, order=0)`` with t of shape ``S`` within ``[times[0], times[-1]]``
    (OptionError otherwise): order 0 -> (Rotor ``(..., *S)``, translations
    ``(..., *S, 3)``); order 1 -> (body angular rate, translational velocity), each
    ``(..., *S, 3)``; order 2 -> (angular acceleration, translational acceleration).
    With ``rotation="slerp"`` the rate is piecewise constant and the acceleration is 0.

    Examples
    --------
    >>> import numpy as np
    >>> from gavision import Rotor
    >>> rotors = Rotor.from_rotvec([[0.0, 0.0, 0.0], [0.0, 0.0, 0.5], [0.0, 0.0, 1.0]])
    >>> spline = PoseSpline([0.0, 1.0, 2.0], rotors, [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0],
    ...                                               [2.0, 0.0, 0.0]])
    >>> R, t = spline([0.5, 1.5])
    >>> R.shape, np.round(t, 12) + 0.0
    ((2,), array([[0.5, 0. , 0. ],
           [1.5, 0. , 0. ]]))
    """

    def __init__(self, times: Any, rotors: Rotor | Pose, translations: Any = None, *,
                 rotation: str = "spline", translation: str = "cubic") -> None:
        if isinstance(rotors, Pose):
            if translations is not None:
                raise OptionError("translations: give a Pose, or rotors and translations")
            rotors, translations = rotors.rotor, rotors.translation
        elif translations is None:
            raise ShapeError("translations: required when rotors is a Rotor (or pass a Pose)")
        if rotation not in ("spline", "slerp"):
            raise OptionError(f"rotation: expected 'spline' or 'slerp', got {rotation!r}")
        if translation not in ("cubic", "linear"):
            raise OptionError(f"translation: expected 'cubic' or 'linear', got {translation!r}")
        tt, c = _check_keys(times, rotors, "PoseSpline", cubic=True)
        # one library for all three (torch if any is torch)
        tt, c, tr = as_floats(("times", "rotors", "translations"), tt, c, translations)
        check_last_dim(tr, "translations", 3, min_ndim=2)
        check_finite(tr, "translations")
        if tr.shape[-2] != tt.shape[0]:
            raise ShapeError(
                f"translations: expected shape (..., {tt.shape[0]}, 3), got {tuple(tr.shape)}"
            )
        self.times = tt
        self.rotation = rotation
        self.translation = translation
        self._rot = RotorSpline(tt, Rotor(c)) if rotation == "spline" else Slerp(tt, Rotor(c))
        self._rot_keys = c
        self._y = tr
        self._m = _natural_second_derivatives(tt, tr) if translation == "cubic" else None

    def __call__(self, times: Any, order: int = 0) -> tuple[Any, Array]:
        if order not in (0, 1, 2):
            raise OptionError(f"order: must be 0, 1 or 2, got {order!r}")
        tf, keys, shape = _eval_times(times, self.times)
        xp = namespace(tf)
        if bool(xp.any((tf < keys[0]) | (tf > keys[-1]))):
            raise OptionError(
                f"times: interpolation times must be within the range "
                f"[{float(keys[0])}, {float(keys[-1])}], both inclusive"
            )
        idx = xp.clip(xp.searchsorted(keys, tf, side="right") - 1, 0, keys.shape[0] - 2)
        t0 = xp.take(keys, idx)
        h = xp.take(keys[1:] - keys[:-1], idx)
        ys = _match(self._y, tf)
        y0 = xp.take(ys, idx, axis=-2)
        y1 = xp.take(ys, idx + 1, axis=-2)
        a = ((tf - t0) / h)[:, None]
        hc = h[:, None]
        if self._m is None:
            vals = [y0 + a * (y1 - y0), (y1 - y0) / hc, 0.0 * y0][order]
        else:
            ms = _match(self._m, tf)
            m0 = xp.take(ms, idx, axis=-2)
            m1 = xp.take(ms, idx + 1, axis=-2)
            b = 1 - a
            if order == 0:
                vals = b * y0 + a * y1 + hc**2 / 6 * ((b**3 - b) * m0 + (a**3 - a) * m1)
            elif order == 1:
                vals = (y1 - y0) / hc + hc / 6 * ((1 - 3 * b**2) * m0 + (3 * a**2 - 1) * m1)
            else:
                vals = b * m0 + a * m1
        vals = xp.reshape(vals, tuple(vals.shape[:-2]) + shape + (3,))
        if self.rotation == "spline":
            rot = self._rot(times, order)
        elif order == 0:
            rot = self._rot(times)
        else:
            rk = _match(self._rot_keys, tf)
            rel = _relative(xp.take(rk, idx, axis=-2), xp.take(rk, idx + 1, axis=-2))
            rate = _rotvec_of(rel) / hc
            rate = rate if order == 1 else 0.0 * rate
            rot = xp.reshape(rate, tuple(rate.shape[:-2]) + shape + (3,))
        return rot, vals

    def pose(self, times: Any) -> Pose:
        """The interpolated poses at ``times`` (shape S) as a :class:`~gavision.Pose`
        of batch shape (..., *S) (same values as ``self(times)``)."""
        rot, vals = self(times)
        return Pose(rot, vals)


def _natural_second_derivatives(t: Array, y: Array) -> Array:
    """Second derivatives M (..., N, 3) at the knots of the natural cubic spline.

    h_{i-1} M_{i-1} + 2 (h_{i-1} + h_i) M_i + h_i M_{i+1} = 6 (d_i - d_{i-1}),
    d_i = (y_{i+1} - y_i) / h_i, M_0 = M_{N-1} = 0; solved by cyclic reduction
    (the scalar system, as 3x3 blocks h I acting on the three coordinates at once;
    diagonally dominant).
    """
    xp = namespace(t, y)
    n = t.shape[0]
    if n < 3:
        return 0.0 * y
    h = t[1:] - t[:-1]
    d = (y[..., 1:, :] - y[..., :-1, :]) / h[:, None]
    rhs = 6 * (d[..., 1:, :] - d[..., :-1, :])  # rows i = 1..n-2
    eye = _eye3(t)
    low = h[:-1, None, None] * eye
    diag = 2 * (h[:-1] + h[1:])[:, None, None] * eye
    up = h[1:, None, None] * eye
    inner = _block_cr_solve(low, diag, up, rhs)
    zero = 0.0 * y[..., :1, :]
    return xp.concat([zero, inner, zero], axis=-2)
