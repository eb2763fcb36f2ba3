"""Estimate a rigid motion (a :class:`~gavision.Motor`) from any mix of points, lines and planes.

One weighted least-squares problem over whatever correspondences are given
(:func:`estimate_motor`), a closed form exact on noise-free data, Gauss-Newton / IRLS
refinement of the geometric cost, RANSAC over mixed minimal samples, and the
point-to-plane ICP step (:func:`refine_point_to_plane`, reached through
``gavision.refine_rigid(..., dst_normals=...)``).

Closed form: the linearised psi of the rotor estimators, generalised to the motor
--------------------------------------------------------------------------------
For a unit motor M and a correspondence Y -> Y' (points, lines or planes as PGA elements,
see :mod:`gavision.motor`), M Y M~ = Y'  <=>  Y' M - M Y = 0, which is *linear* in the
eight motor components. With M = R + eps E (eps = e0123, R and E even elements of
Cl(3,0)) the e0-free and the e0 parts of Y' M - M Y split into Cl(3,0) equations:

* point x -> y:        (y R - R x) + 2 I E = 0                       (4 equations)
* line (d, m) -> (d', m'):  d' R - R d = 0,  (m' R - R m) - (d' E - E d) = 0      (4 + 4)
* plane (n, d) -> (n', d'): n' R - R n = 0,  (d' - d) R + I (n' E + E n) = 0      (4 + 4)

(b psi - psi a is the seed's 4x4 matrix [[0, (b-a)^T], [b-a, -[a+b]x]] in the even
coordinates (s, b23, b31, b12)). Stacking them with weights gives sum_k w_k |A_k m|^2 =
m^T S m; E is eliminated exactly (E = -S_EE^-1 S_ER R, a Schur complement) and R is the
eigenvector of the smallest eigenvalue of the reduced 4x4 matrix: exact (to rounding)
whenever the data are exact and determine the motion. For points the relaxation loses
nothing (|y R - R x + 2 I E| = |y - R x R~ - t| for a unit motor); for lines and planes
the closed form is algebraic, so it is followed by Gauss-Newton on the geometric cost.
Point-to-plane pairs have no linear form and enter only the refinement. Both src and dst
are first centred on the mean of their anchors (points, closest points of lines and
planes), so the closed form and the information matrix do not see large offsets.

Geometric cost (what the returned motor minimises)
--------------------------------------------------
Let c be the weighted mean of the src anchors (the points, the point-to-plane points, and
the feet of the perpendiculars from the src origin to the src lines and planes). Each src
line and plane gets the anchor p_k, the foot of the perpendicular from c onto it. With
x' = R x R~ + t and rho the robust loss (``loss``, ``loss_scale``) the residuals are

* points:           r = R x R~ + t - y                                      (3)
* lines (oriented, unit d):  r = (R d R~ - d',  (R p R~ + t) x d' - m')      (3 + 3)
  (direction error, and the perpendicular offset of the moved anchor from the dst line:
  |x x d' - m'| is the distance of x from the line (d', m'))
* planes (oriented, unit n): r = (R n R~ - n',  n' . (R p R~ + t) - d')      (3 + 1)
  (normal error, and the signed distance of the moved anchor from the dst plane)
* point-to-plane (x in src, plane (n', d') in dst):  r = n' . (R x R~ + t) - d'  (1)

and the cost is sum_k w_k rho(|r_k|^2) over every correspondence k (one loss term per
correspondence), w_k the prior weights of ``weights``. The cost does not depend on the
dst origin, and on the src origin only through c (which moves with the src data).
Directions are unit-free and distances are in the units of the points: scale the data so
that one unit of distance error weighs like one radian, or weight the kinds.
Gauss-Newton runs on R <- exp(omega) R, t <- t + tau (a left perturbation), with IRLS
weights rho'(|r_k|^2) for the robust losses.

Degeneracy
----------
A problem is DEGENERATE when the Jacobi-scaled Gauss-Newton information matrix at the
solution has a relative smallest eigenvalue below ``MOTOR_DEGENERATE_TOL``
(:mod:`gavision.kernels.tuning`): some motion does not change the cost to first order.
Examples: only parallel lines (sliding along them), one or two planes, two points, planes
whose normals are coplanar (sliding along the common direction), collinear points.

Robust estimation
-----------------
``ransac=`` runs the one RANSAC loop of gavision (:func:`gavision.robust.ransac` with the
:class:`~gavision.robust.estimators.MotorEstimator` adapter; natively ransac.h with the
estimator of cpp/include/gavision/motor_ransac.h, one call for the batch, the same
samples, inlier sets and motors to tolerance). The pool is the points, lines and planes
(samples of 3 drawn among all of them, the closed form on each; a sample of 2 non-parallel
lines plus anything determines the motion, 3 parallel lines or 3 planes with coplanar
normals do not and lose to better samples), or the point-to-plane pairs when those are
fewer than 3 (samples of 6, Gauss-Newton from the identity: small motions only). A datum
is an inlier when its |r_k| (the geometric residual above, anchors taken from the centre
c of all the data) is at most the threshold, the same for every kind; MSAC scores
sum_k w_k min(|r_k|^2, tau^2) over the pool; LO and the final step refine on the inliers
(kinds outside the pool join the final step by the same threshold). The test against
chance re-pairs data across the pool. Statuses: INSUFFICIENT_WEIGHT (fewer positive-weight
pool data than a sample), TOO_FEW_INLIERS (RANSAC's tests, or fewer than ``min_inliers``,
default sample size + 1, within the threshold after the refinement), then DEGENERATE /
NO_CONVERGENCE of the refinement.

Differentiability
-----------------
With torch inputs the whole computation (closed form through ``torch.linalg.eigh``, the
Gauss-Newton iterations) is plain autograd through the array-API reference; gradients are
finite when the smallest eigenvalue of the reduced matrix is simple (the problem is not
degenerate). float64 numpy input (numpy float32 is converted to float64, as everywhere)
runs the same steps in one native call (cpp/include/gavision/motor_estimate.h; the
point-to-plane refinement in cpp/include/gavision/point_to_plane.h), tied to this
reference to tolerance; ``ransac=`` runs :func:`gavision.robust.ransac` with the
:class:`~gavision.robust.estimators.MotorEstimator` adapter (the reference), natively the
same loop (cpp/include/gavision/ransac.h) with the estimator of
cpp/include/gavision/motor_ransac.h, one call for the batch.
"""

from __future__ import annotations

import math
from typing import Any, Mapping

import numpy as np

from ._backend import (as_float, as_floats, broadcast_batch, check_finite, check_last_dim, is_torch, namespace)
from .errors import DTypeError, NonFiniteError, NotUnitError, OptionError, ShapeError
from .kernels import motor_native, native3d, tuning
from .kernels.dispatch import native_for
from .kernels.rotor import _k_mul, rotor_apply
from .losses import check_loss, robust_weights
from .motor import Motor, _k_from_rt, _run
from .primitives import Line, Plane
from .results import MotorEstimate, PrimitiveArrays, RansacReport, RigidEstimate
from .robust.core import ransac as robust_ransac
from .robust.estimators import MotorEstimator
from .robust.options import RansacOptions
from .rotor import Rotor, _exp_components
from .status import Status
from .validation import check_int, check_tolerance, check_weights, status_codes

Array = Any

__all__ = ["estimate_motor", "point_to_plane_steps", "refine_point_to_plane"]

KINDS = ("points", "lines", "planes", "point_to_plane")
_OK = int(Status.OK)
_DIMS = {"points": (3, 3), "lines": (6, 6), "planes": (4, 4), "point_to_plane": (3, 4)}


# ----------------------------------------------------------------------- small algebra
def _skew(xp: Any, v: Array) -> Array:
    z = xp.zeros_like(v[..., 0])
    r0 = xp.stack([z, -v[..., 2], v[..., 1]], axis=-1)
    r1 = xp.stack([v[..., 2], z, -v[..., 0]], axis=-1)
    r2 = xp.stack([-v[..., 1], v[..., 0], z], axis=-1)
    return xp.stack([r0, r1, r2], axis=-2)


def _cross(xp: Any, a: Array, b: Array) -> Array:
    return xp.stack([a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1],
                     a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2],
                     a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]], axis=-1)


def _dot(xp: Any, a: Array, b: Array) -> Array:
    return xp.sum(a * b, axis=-1)


def _eye(xp: Any, n: int, like: Array) -> Array:
    e = xp.eye(n, dtype=like.dtype)
    return e.to(like.device) if is_torch(like) else e


def _seed(xp: Any, a: Array, b: Array) -> Array:
    """psi -> b psi - psi a as a 4x4 matrix (even coords (s, b23, b31, b12) -> odd
    coords (e1, e2, e3, I)): [[b - a, -[a + b]x], [0, (b - a)^T]]."""
    d = b - a
    top = xp.concat([d[..., :, None], -_skew(xp, a + b)], axis=-1)
    bottom = xp.concat([xp.zeros_like(d[..., :1]), d], axis=-1)[..., None, :]
    return xp.concat([top, bottom], axis=-2)


def _blocks(xp: Any, kind: str, a: Array, b: Array) -> tuple[Array | None, Array, Array]:
    """(P, Q, D): the rows [[P, 0], [Q, D]] acting on (R, E) of Y' M - M Y = 0."""
    if kind == "points":
        q = _seed(xp, a, b)
        d = np.zeros((4, 4))
        d[0:3, 1:4] = -2.0 * np.eye(3)
        d[3, 0] = 2.0
        dd = xp.broadcast_to(as_float(d, "d", like=a if is_torch(a) else None), q.shape)
        return None, q, dd
    if kind == "lines":
        p = _seed(xp, a[..., :3], b[..., :3])
        return p, _seed(xp, a[..., 3:], b[..., 3:]), -p
    # planes: I (n' E + E n) = [[0, -(n'+n)^T], [n'+n, -[n'-n]x]] on E = (w, v)
    n, n2 = a[..., :3], b[..., :3]
    s = n + n2
    top = xp.concat([xp.zeros_like(s[..., :1]), -s], axis=-1)[..., None, :]
    low = xp.concat([s[..., :, None], -_skew(xp, n2 - n)], axis=-1)
    dd = xp.concat([top, low], axis=-2)
    q = (b[..., 3] - a[..., 3])[..., None, None] * _eye(xp, 4, a)
    return _seed(xp, n, n2), q, dd


def _gram(xp: Any, x: Array, y: Array, w: Array) -> Array:
    return xp.sum(w[..., None, None] * xp.matmul(xp.matrix_transpose(x), y), axis=-3)


def _closed_form(xp: Any, data: dict, like: Array) -> tuple[Array, Array]:
    """The linearised-psi motor in the centred frames: (rotor (..., 4), translation (..., 3))."""
    srr = ser = see = None
    for kind, (a, b, w) in data.items():
        if kind == "point_to_plane":
            continue
        p, q, d = _blocks(xp, kind, a, b)
        rr = _gram(xp, q, q, w) + (_gram(xp, p, p, w) if p is not None else 0.0)
        re, ee = _gram(xp, q, d, w), _gram(xp, d, d, w)
        srr = rr if srr is None else srr + rr
        ser = re if ser is None else ser + re
        see = ee if see is None else see + ee
    batch = tuple(like.shape[:-2])
    if srr is None:  # only point-to-plane pairs: start from the identity
        r = xp.broadcast_to(as_float(np.array([1.0, 0.0, 0.0, 0.0]), "r", like=like if is_torch(like) else None), batch + (4,))
        return r, xp.zeros_like(r[..., 1:])
    tr = xp.sum(xp.stack([see[..., k, k] for k in range(4)], axis=-1), axis=-1)
    ridge = (tuning.MOTOR_RIDGE * tr + 1e-300)[..., None, None] * _eye(xp, 4, like)
    x = xp.linalg.solve(see + ridge, xp.matrix_transpose(ser))
    red = srr - xp.matmul(ser, x)
    red = 0.5 * (red + xp.matrix_transpose(red))
    _, vecs = xp.linalg.eigh(red)
    r = vecs[..., :, 0]
    e = -xp.matmul(x, r[..., :, None])[..., :, 0]
    # unit motor: R / |R|, E / |R| without its component along R; t = 2 <E R~>_2
    nr = xp.linalg.vector_norm(r, axis=-1)[..., None]
    r, e = r / nr, e / nr
    e = e - _dot(xp, e, r)[..., None] * r
    rc = [r[..., 0], -r[..., 1], -r[..., 2], -r[..., 3]]
    u = _k_mul([e[..., k] for k in range(4)], rc)
    t = 2.0 * xp.stack(u[1:], axis=-1)
    sign = xp.where(r[..., :1] < 0, -xp.ones_like(r[..., :1]), xp.ones_like(r[..., :1]))
    return r * sign, t


# ------------------------------------------------------------------ residuals, Jacobians
def _residuals(xp: Any, kind: str, a: Array, b: Array, r: Array, t: Array,
               jac: bool) -> tuple[Array, Array | None]:
    """r_k (..., n, k) of the geometric cost and dr/d(omega, tau) (..., n, k, 6)."""
    rr = r[..., None, :]
    tt = t[..., None, :]
    if kind == "points":
        y = rotor_apply(rr, a)
        res = y + tt - b
        if not jac:
            return res, None
        eye = xp.broadcast_to(_eye(xp, 3, a), res.shape + (3,))
        return res, xp.concat([-_skew(xp, y), eye], axis=-1)
    if kind == "lines":  # direction error; offset (x x d' - m') of the moved anchor p = d x m
        d = rotor_apply(rr, a[..., :3])
        y = rotor_apply(rr, _cross(xp, a[..., :3], a[..., 3:]))
        d2 = b[..., :3]
        res = xp.concat([d - d2, _cross(xp, y + tt, d2) - b[..., 3:]], axis=-1)
        if not jac:
            return res, None
        sd, s2 = _skew(xp, d), _skew(xp, d2)
        top = xp.concat([-sd, xp.zeros_like(sd)], axis=-1)
        low = xp.concat([xp.matmul(s2, _skew(xp, y)), -s2], axis=-1)
        return res, xp.concat([top, low], axis=-2)
    if kind == "planes":  # normal error; signed distance of the moved anchor q = d n from P'
        n = rotor_apply(rr, a[..., :3])
        y = rotor_apply(rr, a[..., :3] * a[..., 3:])
        n2 = b[..., :3]
        off = _dot(xp, n2, y + tt) - b[..., 3]
        res = xp.concat([n - n2, off[..., None]], axis=-1)
        if not jac:
            return res, None
        sn = _skew(xp, n)
        top = xp.concat([-sn, xp.zeros_like(sn)], axis=-1)
        low = xp.concat([_cross(xp, y, n2), n2], axis=-1)[..., None, :]
        return res, xp.concat([top, low], axis=-2)
    # point to plane
    y = rotor_apply(rr, a)
    n = b[..., :3]
    res = (_dot(xp, n, y + tt) - b[..., 3])[..., None]
    if not jac:
        return res, None
    return res, xp.concat([_cross(xp, y, n), n], axis=-1)[..., None, :]


def _normal_equations(xp: Any, data: dict, weights: dict, r: Array, t: Array
                      ) -> tuple[Array, Array, dict]:
    h = g = None
    sq = {}
    for kind, (a, b, _) in data.items():
        res, jac = _residuals(xp, kind, a, b, r, t, True)
        n, k = res.shape[-2], res.shape[-1]
        # one GEMM per kind: J (..., N k, 6), rows weighted by their correspondence's w
        jf = xp.reshape(jac, tuple(jac.shape[:-3]) + (n * k, 6))
        wf = xp.reshape(xp.broadcast_to(weights[kind][..., None], res.shape), tuple(res.shape[:-2]) + (n * k,))
        jw = xp.matrix_transpose(jf * wf[..., None])
        hk = xp.matmul(jw, jf)
        gk = xp.matmul(jw, xp.reshape(res, tuple(res.shape[:-2]) + (n * k,))[..., None])[..., 0]
        h = hk if h is None else h + hk
        g = gk if g is None else g + gk
        sq[kind] = xp.sum(res * res, axis=-1)
    return h, g, sq


def _sq_residuals(xp: Any, data: dict, r: Array, t: Array) -> dict:
    out = {}
    for kind, (a, b, _) in data.items():
        res, _ = _residuals(xp, kind, a, b, r, t, False)
        out[kind] = xp.sum(res * res, axis=-1)
    return out


def _conditioning(xp: Any, h: Array) -> Array:
    """lambda_min / lambda_max of the Jacobi-scaled information matrix, in [0, 1]."""
    diag = xp.stack([h[..., k, k] for k in range(6)], axis=-1)
    ok = xp.all(diag > 0, axis=-1)
    s = 1.0 / xp.sqrt(xp.where(diag > 0, diag, xp.ones_like(diag)))
    hs = h * s[..., :, None] * s[..., None, :]
    ev = xp.linalg.eigvalsh(0.5 * (hs + xp.matrix_transpose(hs)))
    c = ev[..., 0] / xp.where(ev[..., -1] > 0, ev[..., -1], xp.ones_like(ev[..., -1]))
    return xp.where(ok, xp.clip(c, 0.0, 1.0), xp.zeros_like(c))


def _gauss_newton(xp: Any, data: dict, r: Array, t: Array, length: Array, loss: str,
                  scale: float, max_iterations: int, tol: float
                  ) -> tuple[Array, Array, dict, Array, Array, Array]:
    """IRLS Gauss-Newton on the geometric cost from (r, t); returns (r, t, weights,
    information matrix, iterations, converged)."""
    prior = {k: v[2] for k, v in data.items()}
    batch = tuple(r.shape[:-1])
    iters = xp.zeros(batch, dtype=xp.int64) if not is_torch(r) else xp.zeros(batch, dtype=xp.int64, device=r.device)
    conv = xp.zeros(batch, dtype=xp.bool) if not is_torch(r) else xp.zeros(batch, dtype=xp.bool, device=r.device)
    weights = dict(prior)
    if loss != "l2":
        sq = _sq_residuals(xp, data, r, t)
        weights = {k: prior[k] * robust_weights(sq[k], loss, scale) for k in data}
    h = None
    for _ in range(max_iterations):
        h, g, sq = _normal_equations(xp, data, weights, r, t)
        tr = xp.sum(xp.stack([h[..., k, k] for k in range(6)], axis=-1), axis=-1)
        damp = (1e-12 * tr + 1e-300)[..., None, None] * _eye(xp, 6, r)
        step = -xp.linalg.solve(h + damp, g[..., :, None])[..., :, 0]
        step = xp.where(conv[..., None], xp.zeros_like(step), step)
        dr = _exp_components(step[..., :3], -0.5)
        r = xp.stack(_k_mul([dr[..., k] for k in range(4)], [r[..., k] for k in range(4)]), axis=-1)
        r = r / xp.linalg.vector_norm(r, axis=-1)[..., None]
        t = t + step[..., 3:]
        size = xp.linalg.vector_norm(step[..., :3], axis=-1) + xp.linalg.vector_norm(step[..., 3:], axis=-1) / length
        iters = iters + xp.astype(~conv, xp.int64)
        conv = conv | (size <= tol)
        if loss != "l2":
            sq = _sq_residuals(xp, data, r, t)
            weights = {k: prior[k] * robust_weights(sq[k], loss, scale) for k in data}
        if bool(xp.all(conv)):
            break
    return r, t, weights, h, iters, conv


# ------------------------------------------------------------------------- validation
def _side(value: Any, kind: str, side: int, name: str) -> Any:
    if kind in ("lines",) and isinstance(value, Line):
        return value.components
    if kind in ("planes",) and isinstance(value, Plane):
        return value.components
    if kind == "point_to_plane" and side == 1 and isinstance(value, Plane):
        return value.components
    if isinstance(value, (Line, Plane)):
        raise DTypeError(f"{name}: got a {type(value).__name__}, which does not fit {kind}")
    return value


def _parse(given: dict, weights: Any) -> tuple[dict, tuple[int, ...], Any]:
    """Convert and check every given correspondence set: kind -> (src, dst, weights)."""
    if weights is not None and not isinstance(weights, Mapping):
        raise DTypeError("weights: expected None or a mapping {kind: (..., N_kind) weights}, "
                         f"kind among {KINDS}; got {type(weights).__name__}")
    weights = dict(weights or {})
    unknown = sorted(set(weights) - set(KINDS))
    if unknown:
        raise OptionError(f"weights: unknown keys {unknown}; expected keys among {KINDS}")
    names, arrays, kinds = [], [], []
    for kind in KINDS:
        pair = given[kind]
        if pair is None:
            if weights.get(kind) is not None:
                raise OptionError(f"weights: {kind!r} weights given without {kind} correspondences")
            continue
        if not isinstance(pair, (tuple, list)) or len(pair) != 2:
            raise DTypeError(f"{kind}: expected a pair (src, dst), got {type(pair).__name__}")
        kinds.append(kind)
        names += [f"{kind}[0]", f"{kind}[1]"]
        arrays += [_side(pair[0], kind, 0, f"{kind}[0]"), _side(pair[1], kind, 1, f"{kind}[1]")]
        if weights.get(kind) is not None:
            names.append(f"weights[{kind!r}]")
            arrays.append(weights[kind])
    if not kinds:
        raise ShapeError("estimate_motor: give at least one of points, lines, planes, point_to_plane")
    conv = list(as_floats(names, *arrays))
    data, shapes, shape_names, pos = {}, [], [], 0
    for kind in kinds:
        a, b = conv[pos], conv[pos + 1]
        na, nb = names[pos], names[pos + 1]
        pos += 2
        da, db = _DIMS[kind]
        check_last_dim(a, na, da, min_ndim=2)
        check_last_dim(b, nb, db, min_ndim=2)
        if a.shape[-2] != b.shape[-2]:
            raise ShapeError(f"{na}, {nb}: numbers of {kind} differ ({a.shape[-2]} vs {b.shape[-2]})")
        check_finite(a, na)
        check_finite(b, nb)
        w = None
        if pos < len(names) and names[pos] == f"weights[{kind!r}]":
            w = conv[pos]
            pos += 1
            if w.ndim < 1 or w.shape[-1] != a.shape[-2]:
                raise ShapeError(f"weights[{kind!r}]: expected shape (..., {a.shape[-2]}), got {tuple(w.shape)}")
            check_weights(w, f"weights[{kind!r}]")
            shapes.append(tuple(w.shape[:-1]))
            shape_names.append(f"weights[{kind!r}]")
        a, b = _normalise(kind, a, b, na, nb)
        data[kind] = [a, b, w]
        shapes += [tuple(a.shape[:-2]), tuple(b.shape[:-2])]
        shape_names += [na, nb]
    batch = broadcast_batch(tuple(shape_names), *shapes)
    like = conv[0]
    xp = namespace(like)
    out = {}
    for kind, (a, b, w) in data.items():
        n = a.shape[-2]
        a = xp.broadcast_to(a, batch + tuple(a.shape[-2:]))
        b = xp.broadcast_to(b, batch + tuple(b.shape[-2:]))
        w = xp.ones(batch + (n,), dtype=a.dtype) if w is None else xp.broadcast_to(w, batch + (n,))
        if is_torch(a):
            w = w.to(a.device)
        out[kind] = (a, b, w)
    return out, batch, xp


def _normalise(kind: str, a: Array, b: Array, na: str, nb: str) -> tuple[Array, Array]:
    """Unit directions / normals (typed errors for zero ones), Plücker-orthogonal moments."""
    if kind == "lines":
        return Line(a).components, Line(b).components
    if kind == "planes":
        return Plane(a).components, Plane(b).components
    if kind == "point_to_plane":
        return a, Plane(b).components
    return a, b


def _anchors(xp: Any, kind: str, a: Array, b: Array) -> tuple[Array | None, Array | None]:
    if kind == "points":
        return a, b
    if kind == "lines":
        return _cross(xp, a[..., :3], a[..., 3:]), _cross(xp, b[..., :3], b[..., 3:])
    if kind == "planes":
        return a[..., :3] * a[..., 3:], b[..., :3] * b[..., 3:]
    return a, b[..., :3] * b[..., 3:]


def _centre(xp: Any, data: dict, cb: Array | None = None) -> tuple[dict, Array, Array, Array]:
    """Shift src and dst to the (weighted) mean of their anchors (dst to ``cb`` when
    given); returns the shifted data, the two centres and a length scale (RMS anchor
    radius, > 0)."""
    sa, sb, sw = 0.0, 0.0, 0.0
    for kind, (a, b, w) in data.items():
        pa, pb = _anchors(xp, kind, a, b)
        sa = sa + xp.sum(w[..., None] * pa, axis=-2)
        sb = sb + xp.sum(w[..., None] * pb, axis=-2)
        sw = sw + xp.sum(w, axis=-1)
    sw = xp.where(sw > 0, sw, xp.ones_like(sw))
    ca = sa / sw[..., None]
    cb = sb / sw[..., None] if cb is None else cb
    return _shift(xp, data, ca, cb, sw)


def _shift(xp: Any, data: dict, ca: Array, cb: Array, sw: Array) -> tuple[dict, Array, Array, Array]:
    out, rad = {}, 0.0
    for kind, (a, b, w) in data.items():
        A, B = ca[..., None, :], cb[..., None, :]
        if kind == "points":
            a2, b2 = a - A, b - B
        elif kind == "lines":
            a2 = xp.concat([a[..., :3], a[..., 3:] - _cross(xp, xp.broadcast_to(A, a[..., :3].shape), a[..., :3])], axis=-1)
            b2 = xp.concat([b[..., :3], b[..., 3:] - _cross(xp, xp.broadcast_to(B, b[..., :3].shape), b[..., :3])], axis=-1)
        elif kind == "planes":
            a2 = xp.concat([a[..., :3], (a[..., 3] - _dot(xp, a[..., :3], A))[..., None]], axis=-1)
            b2 = xp.concat([b[..., :3], (b[..., 3] - _dot(xp, b[..., :3], B))[..., None]], axis=-1)
        else:
            a2 = a - A
            b2 = xp.concat([b[..., :3], (b[..., 3] - _dot(xp, b[..., :3], B))[..., None]], axis=-1)
        out[kind] = (a2, b2, w)
        pa, pb = _anchors(xp, kind, a2, b2)
        rad = rad + xp.sum(w * (_dot(xp, pa, pa) + _dot(xp, pb, pb)), axis=-1)
    length = xp.sqrt(rad / (2.0 * sw))
    length = xp.where(length > 0, length, xp.ones_like(length))
    return out, ca, cb, length


# ------------------------------------------------------------------------ entry points
def _weight_sum(xp: Any, data: dict) -> Array:
    sw = sum(xp.sum(w, axis=-1) for _, _, w in data.values())
    return xp.where(sw > 0, sw, xp.ones_like(sw))


def _solve(xp: Any, data: dict, loss: str, scale: float, max_iterations: int, tol: float,
           init: tuple[Array, Array] | None = None) -> dict:
    """Closed form (or ``init``) + refinement, in the original frames."""
    cdata, ca, cb, length = _centre(xp, data)
    if init is None:
        r, t = _closed_form(xp, cdata, next(iter(cdata.values()))[0])
        t = t + cb - rotor_apply(r, ca)
    else:
        r, t = init
    # Gauss-Newton in frames where the current motion maps the src centre onto the dst
    # centre (translation 0): its Jacobians and the information matrix do not see the
    # offsets of the data (a line's closest point to the origin is not where the motion
    # takes the src line's closest point)
    sw = _weight_sum(xp, data)
    cdata, ca, cb, _ = _shift(xp, data, ca, rotor_apply(r, ca) + t, sw)
    r, t, w, h, iters, conv = _gauss_newton(xp, cdata, r, xp.zeros_like(t), length, loss, scale,
                                            max_iterations, tol)
    t = t + cb - rotor_apply(r, ca)
    cdata, ca, cb, _ = _shift(xp, data, ca, rotor_apply(r, ca) + t, sw)
    h, _, sq = _normal_equations(xp, cdata, w, r, xp.zeros_like(t))
    sign = xp.where(r[..., :1] < 0, -xp.ones_like(r[..., :1]), xp.ones_like(r[..., :1]))
    r = r * sign
    return {"r": r, "t": t, "w": w, "h": h, "iters": iters, "conv": conv, "sq": sq}


def _finish(xp: Any, data: dict, sol: dict, batch: tuple, loss: str, scale: float,
            thresh: float | None, report: Any, extra_status: Any = None) -> MotorEstimate:
    r, t, w, sq = sol["r"], sol["t"], sol["w"], sol["sq"]
    cost = sum(xp.sum(w[k] * sq[k], axis=-1) for k in data)
    wsum = sum(xp.sum(w[k], axis=-1) for k in data)
    rmse = xp.sqrt(cost / xp.where(wsum > 0, wsum, xp.ones_like(wsum)))
    cond = _conditioning(xp, sol["h"])
    finite = xp.all(xp.isfinite(r), axis=-1) & xp.all(xp.isfinite(t), axis=-1) & xp.isfinite(cost)
    cut = (3.0 * scale) ** 2 if thresh is None and loss != "l2" else (None if thresh is None else thresh ** 2)
    inl = {}
    for k in KINDS:
        if k in data:
            m = data[k][2] > 0
            inl[k] = m & (sq[k] <= cut) if cut is not None else m & (w[k] > 0)
    checks = [(~finite, Status.NON_FINITE)] + list(extra_status or [])
    checks += [(cond < tuning.MOTOR_DEGENERATE_TOL, Status.DEGENERATE), (~sol["conv"], Status.NO_CONVERGENCE)]
    status = status_codes(xp, checks, like=cond)
    ok = status == int(Status.OK)
    ident = xp.zeros_like(r) + as_float(np.array([1.0, 0.0, 0.0, 0.0]), "id", like=r if is_torch(r) else None)
    r = xp.where(finite[..., None], r, ident)
    t = xp.where(finite[..., None], t, xp.zeros_like(t))
    comps = _run(_k_from_rt, (r, t), 8)

    def arr(d: dict, k: str, dtype: Any) -> Array:
        if k in d:
            return d[k]
        z = xp.zeros(batch + (0,), dtype=dtype)
        return z.to(r.device) if is_torch(r) else z

    num = sum(xp.sum(xp.astype(inl[k], xp.int64), axis=-1) for k in inl)
    return MotorEstimate(
        motor=Motor._unit(comps), rotor=Rotor._unit(r), translation=t, cost=cost, rmse=rmse,
        success=ok, status=status, conditioning=cond,
        weights=PrimitiveArrays(*[arr(w, k, r.dtype) for k in KINDS]),
        inliers=PrimitiveArrays(*[arr(inl, k, xp.bool) for k in KINDS]),
        num_inliers=num, num_iterations=sol["iters"], ransac_report=report)


def estimate_motor(
    points: tuple[Any, Any] | None = None,
    lines: tuple[Any, Any] | None = None,
    planes: tuple[Any, Any] | None = None,
    point_to_plane: tuple[Any, Any] | None = None,
    weights: Mapping[str, Any] | None = None,
    ransac: RansacOptions | None = None,
    *,
    loss: str = "l2",
    loss_scale: float = 1.0,
    max_iterations: int = 30,
    tolerance: float | None = None,
) -> MotorEstimate:
    """The rigid motion (a :class:`~gavision.Motor`, tgt_from_src) that best maps every
    given src primitive onto its dst counterpart, in one weighted least-squares problem.

    Minimises sum_k w_k rho(|r_k|^2) over the correspondences k of every kind given (the
    residuals r_k and the closed form that starts the refinement are stated in the module
    docstring of :mod:`gavision.motor_estimation`): noise-free data that determine the
    motion are fitted exactly (to rounding).

    Parameters
    ----------
    points : (src (..., N, 3), dst (..., N, 3)), dst ~ R src R~ + t.
    lines : (src, dst), each a :class:`~gavision.Line` of batch (..., M) or (..., M, 6)
        Plücker arrays (d, m) (normalised here). Lines are oriented: give dst lines with
        the orientation that src lines map to.
    planes : (src, dst), each a :class:`~gavision.Plane` of batch (..., K) or (..., K, 4)
        (n, d) arrays for n . x = d (normalised here); oriented like lines.
    point_to_plane : (points (..., P, 3) in src, planes (..., P, 4) or a Plane in dst):
        the point R x R~ + t must lie on the plane.
    weights : None or a mapping {kind: (..., N_kind) non-negative weights}, kind among
        "points", "lines", "planes", "point_to_plane".
    ransac : None or :class:`~gavision.RansacOptions` (``threshold`` required, the same
        threshold on |r_k| for every kind): :func:`gavision.robust.ransac` (natively the
        same loop, cpp/include/gavision/ransac.h) over mixed minimal samples (three
        correspondences drawn from the points, lines and planes together, solved by the
        closed form; six point-to-plane pairs when fewer than three of those are given),
        MSAC scoring, LO, the test against chance, then the refinement with ``loss`` on
        the inliers (module docstring, "Robust estimation").
    loss, loss_scale : robust loss ("l2", "huber", "cauchy") of the IRLS refinement and
        its scale (units of |r_k|).
    max_iterations, tolerance : Gauss-Newton iterations at most; the step size
        (rad + translation / RMS radius) at which a problem has converged (None: 1e-12 in
        float64, 1e-6 in float32).

    Returns
    -------
    :class:`~gavision.MotorEstimate` with ``motor``, ``rotor``, ``translation``, cost,
    rmse, per-kind weights and inliers, ``success`` and ``status``: DEGENERATE when the data
    do not determine the motion (parallel lines only, one plane, collinear points, ...),
    NO_CONVERGENCE, NON_FINITE, TOO_FEW_INLIERS (RANSAC); failed problems carry finite
    values (the identity where nothing finite was found).

    Raises
    ------
    ShapeError (wrong shapes, mismatched counts, nothing given), DTypeError,
    NonFiniteError, NotUnitError (zero direction / normal), OptionError (bad options).

    Examples
    --------
    >>> import numpy as np
    >>> from gavision import Motor, Rotor, Line, Plane
    >>> M = Motor.from_rotor_translation(Rotor.from_rotvec([0.1, -0.2, 0.3]), [1.0, 2.0, 3.0])
    >>> L = Line.from_points([[0, 0, 0], [0, 1, 0.]], [[1, 0, 0], [0, 1, 1.]])
    >>> P = Plane.from_normal_offset([[1, 0, 0], [0, 1, 0], [0, 0, 1.]], [1, 2, 3.])
    >>> est = estimate_motor(lines=(L, M.apply(L)), planes=(P, M.apply(P)))
    >>> bool(est.success), bool(np.allclose(est.translation, [1.0, 2.0, 3.0], atol=1e-12))
    (True, True)
    """
    scale = check_loss(loss, loss_scale)
    max_iterations = check_int("max_iterations", max_iterations, 1)
    tol = check_tolerance("tolerance", tolerance)
    if ransac is not None and not isinstance(ransac, RansacOptions):
        raise DTypeError(f"ransac: expected None or RansacOptions, got {type(ransac).__name__}")
    given = {"points": points, "lines": lines, "planes": planes, "point_to_plane": point_to_plane}
    fast_in = None if ransac is not None and ransac.threshold is None else _parse_native(given, weights)
    if fast_in is not None:  # float64 numpy: the checks and the fit in native calls
        fdata, fbatch = fast_in
        ftol = tuning.MOTOR_STEP_TOL_F64 if tol is None else tol
        if ransac is not None:
            pool, size = _pool(fdata)
            fast = _ransac_native(fdata, fbatch, pool, size, ransac, loss, scale, max_iterations, ftol)
        else:
            fast = _estimate_native(fdata, fbatch, loss, scale, max_iterations, ftol)
        if fast is not None:
            return fast
    data, batch, xp = _parse(given, weights)
    like = next(iter(data.values()))[0]
    if tol is None:
        tol = tuning.MOTOR_STEP_TOL_F32 if str(like.dtype).endswith("float32") else tuning.MOTOR_STEP_TOL_F64
    if ransac is not None:
        return _ransac(xp, data, batch, ransac, loss, scale, max_iterations, tol)
    fast = _estimate_native(data, batch, loss, scale, max_iterations, tol)
    if fast is not None:
        return fast
    sol = _solve(xp, data, loss, scale, max_iterations, tol)
    return _finish(xp, data, sol, batch, loss, scale, None, None)


def _estimate_native(data: dict, batch: tuple, loss: str, scale: float, max_iterations: int,
                     tol: float) -> MotorEstimate | None:
    """The closed form, the refinement and the statuses of :func:`estimate_motor` in one
    native call (cpp/include/gavision/motor_estimate.h) for float64 numpy data; None when
    the call is not native (the reference runs)."""
    view, sets = _native_sets(data)
    if view is None:
        return None
    nat = native_for(*view[0])
    if nat is None or math.prod(batch) == 0:
        return None
    F, I, wo, io = motor_native.estimate_motor(
        nat, [sets.get(k) for k in KINDS], batch, loss, scale, max_iterations, tol, tuning.MOTOR_RIDGE,
        tuning.MOTOR_DEGENERATE_TOL)
    if view[1]:
        F, I = _as_torch(F), _as_torch(I)
        wo, io = [_as_torch(x) for x in wo], [_as_torch(x) for x in io]
    r, t, st = F[..., 0:4], F[..., 4:7], I[..., 0]
    return MotorEstimate(
        motor=Motor._unit(_run(_k_from_rt, (r, t), 8)), rotor=Rotor._unit(r), translation=t,
        cost=F[..., 7], rmse=F[..., 8], success=st == _OK, status=st, conditioning=F[..., 9],
        weights=PrimitiveArrays(*wo), inliers=PrimitiveArrays(*io), num_inliers=I[..., 2],
        num_iterations=I[..., 1], ransac_report=None)


# ----------------------------------------------------------------------------- RANSAC
def _pool(data: dict) -> tuple[list, int]:
    """The kinds RANSAC samples from and the sample size: three correspondences among the
    points, lines and planes; six point-to-plane pairs when those are fewer than three."""
    kinds = [k for k in ("points", "lines", "planes") if k in data]
    if "point_to_plane" in data and sum(int(data[k][0].shape[-2]) for k in kinds) < 3:
        return ["point_to_plane"], 6
    return kinds, 3


def _pack(xp: Any, data: dict, kinds: list) -> tuple[Array, Array, Array]:
    """src, dst (..., N, 6) zero-padded and weights (..., N) of the pool, kind by kind."""
    def pad(x: Array) -> Array:
        z = xp.zeros(tuple(x.shape[:-1]) + (6 - x.shape[-1],), dtype=x.dtype)
        return xp.concat([x, z.to(x.device) if is_torch(x) else z], axis=-1)

    src = [pad(data[k][0]) for k in kinds]
    dst = [pad(data[k][1]) for k in kinds]
    w = [data[k][2] for k in kinds]
    cat = (lambda xs, ax: xs[0]) if len(kinds) == 1 else (lambda xs, ax: xp.concat(xs, axis=ax))
    return cat(src, -2), cat(dst, -2), cat(w, -1)


def _ransac(xp: Any, data: dict, batch: tuple, opts: RansacOptions, loss: str, scale: float,
            max_iterations: int, tol: float) -> MotorEstimate:
    """RANSAC over mixed minimal samples (:func:`gavision.robust.ransac` with
    :class:`~gavision.robust.estimators.MotorEstimator`), then the refinement on the inliers.

    The pool is the points, lines and planes (samples of three, the closed form on each)
    or, when those are fewer than three, the point-to-plane pairs (samples of six, the
    closed form then Gauss-Newton); LO refits are least-squares refinements on the
    inliers. The correspondences outside the pool are not scored in the search. Final
    step (the same in the native call): the inliers of the search's motor (pool: its
    inlier mask; other kinds: |r_k| <= threshold there) start the refinement with
    ``loss``; the final inliers are those within the threshold at the refined motor
    (and of positive refinement weight); TOO_FEW_INLIERS when they are fewer than
    ``min_inliers`` (default sample size + 1) or the search failed (RANSAC's tests,
    the chance test included); INSUFFICIENT_WEIGHT when the pool has fewer
    positive-weight correspondences than a sample. The search runs in the frames centred
    on the weighted means of the anchors (of every kind), where the residuals of lines and
    planes take their anchors (the feet of the perpendiculars from the centre), as the
    refinement's do.
    """
    if opts.threshold is None:
        raise OptionError("ransac.threshold: estimate_motor needs a threshold on |r_k| (units of the data)")
    tau2 = float(opts.threshold) ** 2
    pool, size = _pool(data)
    fast = _ransac_native(data, batch, pool, size, opts, loss, scale, max_iterations, tol)
    if fast is not None:
        return fast

    def hypotheses(sample: dict) -> tuple[Array, Array]:
        if size == 6:  # point-to-plane pairs have no closed form: Gauss-Newton from it
            sol = _solve(xp, sample, "l2", 1.0, max_iterations, tol)
            return sol["r"], sol["t"]
        return _hypotheses(xp, sample)

    def sq_residuals(kind: str, a: Array, b: Array, r: Array, t: Array) -> Array:
        res, _ = _residuals(xp, kind, a, b, r, t, False)
        return xp.sum(res * res, axis=-1)

    def refit(sets: dict, r: Array, t: Array) -> tuple[Array, Array]:
        sol = _solve(xp, sets, "l2", 1.0, max_iterations, tol, init=(r, t))
        return sol["r"], sol["t"]

    counts = tuple(int(data[k][0].shape[-2]) for k in pool)
    est = MotorEstimator(tuple(pool), counts, size, hypotheses, sq_residuals, refit)
    # the search runs in frames centred on the anchors' means (residuals of lines and planes
    # take their anchors there, as the refinement's do), its motor is mapped back after it
    cdata, ca, cb, _ = _centre(xp, data)
    src, dst, w = _pack(xp, cdata, pool)
    res = robust_ransac(est, (src, dst), opts, weights=w)
    like = src
    if res.model is None:  # nothing was solvable: start the refinement from the identity
        model = xp.zeros(batch + (7,), dtype=like.dtype)
        model = model.to(like.device) if is_torch(like) else model
        model = model + as_float(np.array([1.0, 0, 0, 0, 0, 0, 0]), "id", like=like if is_torch(like) else None)
    else:
        model = res.model
    r0, t0 = model[..., :4], model[..., 4:]
    sq0 = _sq_residuals(xp, cdata, r0, t0)
    t0 = t0 + cb - rotor_apply(r0, ca)
    inl_data, lo = {}, 0
    for k in KINDS:
        if k not in data:
            continue
        a, b, wk = data[k]
        if k in pool:
            m = res.inliers[..., lo:lo + a.shape[-2]]
            lo += a.shape[-2]
        else:
            m = sq0[k] <= tau2
        inl_data[k] = (a, b, wk * xp.astype(m, wk.dtype))
    sol = _solve(xp, inl_data, loss, scale, max_iterations, tol, init=(r0, t0))
    sq = sol["sq"]  # the geometric cost's residuals at the refined motor (anchors as there)
    w_final = {k: data[k][2] * xp.astype((sq[k] <= tau2) & (sol["w"][k] > 0), data[k][2].dtype) for k in data}
    num = sum(xp.sum(xp.astype(w_final[k] > 0, xp.int64), axis=-1) for k in data)
    min_inl = opts.min_inliers if opts.min_inliers is not None else size + tuning.MIN_INLIERS_BEYOND_SAMPLE
    sol = dict(sol, w=w_final, sq=sq)
    report = RansacReport(score=res.score, chance_rate=res.chance_rate,
                          num_local_optimization_steps=res.num_local_optimization_steps,
                          num_iterations=res.num_iterations, refined=xp.ones_like(res.success))
    data_w = {k: (v[0], v[1], w_final[k]) for k, v in data.items()}
    extra = [(res.status == int(Status.INSUFFICIENT_WEIGHT), Status.INSUFFICIENT_WEIGHT),
             (~res.success | (num < min_inl), Status.TOO_FEW_INLIERS)]
    return _finish(xp, data_w, sol, batch, loss, scale, opts.threshold, report, extra)


def _ransac_native(data: dict, batch: tuple, pool: list, size: int, opts: RansacOptions, loss: str,
                   scale: float, max_iterations: int, tol: float) -> MotorEstimate | None:
    """:func:`_ransac` in one native call (cpp/include/gavision/motor_ransac.h on ransac.h)
    for float64 numpy data and the uniform sampler; None when the call is not native."""
    if opts.sampler != "uniform":
        return None
    view, sets = _native_sets(data)
    if view is None:
        return None
    nat = native_for(*view[0])
    if nat is None or math.prod(batch) == 0 or sum(int(data[k][0].shape[-2]) for k in pool) == 0:
        return None
    F, I, wo, io = motor_native.ransac_motor(
        nat, [sets.get(k) for k in KINDS], batch, pool == ["point_to_plane"], opts, loss, scale,
        max_iterations, tol, tuning.MOTOR_RIDGE, tuning.MOTOR_DEGENERATE_TOL)
    if view[1]:
        F, I = _as_torch(F), _as_torch(I)
        wo, io = [_as_torch(x) for x in wo], [_as_torch(x) for x in io]
    r, t, st = F[..., 0:4], F[..., 4:7], I[..., 0]
    report = RansacReport(score=F[..., 10], chance_rate=F[..., 11], num_local_optimization_steps=I[..., 4],
                          num_iterations=I[..., 3], refined=st == st)
    return MotorEstimate(
        motor=Motor._unit(_run(_k_from_rt, (r, t), 8)), rotor=Rotor._unit(r), translation=t,
        cost=F[..., 7], rmse=F[..., 8], success=st == _OK, status=st, conditioning=F[..., 9],
        weights=PrimitiveArrays(*wo), inliers=PrimitiveArrays(*io), num_inliers=I[..., 2],
        num_iterations=I[..., 1], ransac_report=report)


def _hypotheses(xp: Any, sample: dict) -> tuple[Array, Array]:
    """The closed form on a batch of minimal samples (centred per hypothesis)."""
    cdata, ca, cb, _ = _centre(xp, sample)
    r, t = _closed_form(xp, cdata, next(iter(cdata.values()))[0])
    return r, t + cb - rotor_apply(r, ca)


# ------------------------------------------------------------------ point-to-plane ICP step
def point_to_plane_steps(src: Array, planes: Array, weights: Array, rotor: Array,
                         translation: Array, max_iterations: int = 30,
                         tol: float = tuning.MOTOR_STEP_TOL_F64) -> tuple[Array, Array, Array]:
    """Unvalidated least-squares point-to-plane fit for callers that validated already
    (PnPL's reweighted refinement): src (..., P, 3), unit planes (..., P, 4), weights
    (..., P), start (rotor (..., 4), translation (..., 3)); returns (rotor, translation,
    Gauss-Newton iterations)."""
    xp = namespace(src, planes)
    nat = motor_native.point_to_plane(src, planes[..., :3] * planes[..., 3:], planes[..., :3],
                                      weights, rotor, translation, max_iterations, tol)
    if nat is not None:  # the C++ Gauss-Newton (dst points n d lie on the planes)
        return nat[0], nat[1], nat[2]
    sol = _solve(xp, {"point_to_plane": (src, planes, weights)}, "l2", 1.0, max_iterations, tol,
                 init=(rotor, translation))
    return sol["r"], sol["t"], sol["iters"]


def _native_sets(data: dict) -> tuple[Any, dict]:
    """(view, sets): :func:`_numpy_view` of the data's arrays (weights None: ones) and the
    (src, dst, weights) numpy sets by kind, or (None, {}) when the call is not native."""
    view = _numpy_view(tuple(x for v in data.values() for x in v if x is not None))
    if view is None or any(a.dtype != np.float64 for a in view[0]):
        return None, {}
    it = iter(view[0])
    return view, {k: tuple(None if x is None else next(it) for x in v) for k, v in data.items()}


def _parse_native(given: dict, weights: Any) -> tuple[dict, tuple[int, ...]] | None:
    """:func:`_parse` for float64 numpy inputs in O(1) Python: the structure checked here,
    the values (NaN / inf, negative weights, zero directions / normals) and the
    normalisation of lines and planes by one native pass (``motor_prepare``), the typed
    errors as :func:`_parse` raises them. Returns kind -> (src, dst, weights or None
    (ones)) broadcast to the batch, and the batch; None for anything else (``_parse``
    converts, or raises the structural error)."""
    if weights is not None and (not isinstance(weights, Mapping) or set(weights) - set(KINDS)):
        return None
    weights = weights or {}
    kinds: list = []
    arrays: list[Any] = [None] * 12
    shapes: list = []
    for j, kind in enumerate(KINDS):
        pair = given[kind]
        w = weights.get(kind)
        if pair is None:
            if w is not None:
                return None
            continue
        if not isinstance(pair, (tuple, list)) or len(pair) != 2:
            return None
        a, b = _side(pair[0], kind, 0, f"{kind}[0]"), _side(pair[1], kind, 1, f"{kind}[1]")
        da, db = _DIMS[kind]
        for x, d in ((a, da), (b, db)):
            if type(x) is not np.ndarray or x.dtype != _F64 or x.ndim < 2 or x.shape[-1] != d:
                return None
        n = a.shape[-2]
        if b.shape[-2] != n:
            return None
        if w is not None and (type(w) is not np.ndarray or w.dtype != _F64 or w.ndim < 1 or w.shape[-1] != n):
            return None
        kinds.append((kind, a, b, w))
        arrays[3 * j:3 * j + 3] = [np.ascontiguousarray(a).reshape(-1, da), np.ascontiguousarray(b).reshape(-1, db),
                                   None if w is None else np.ascontiguousarray(w).reshape(-1)]
        shapes += [a.shape[:-2], b.shape[:-2]] + ([] if w is None else [w.shape[:-1]])
    if not kinds:
        return None
    try:
        batch = tuple(np.broadcast_shapes(*shapes))
    except ValueError:
        return None
    nat = native_for(arrays[next(i for i, x in enumerate(arrays) if x is not None)])
    if nat is None or math.prod(batch) == 0:
        return None
    out, flags = nat.motor_prepare(arrays)
    data = {}
    for kind, a, b, w in kinds:
        j = KINDS.index(kind)
        for k, name in ((0, f"{kind}[0]"), (1, f"{kind}[1]")):
            if flags[3 * j + k] & 1:
                raise NonFiniteError(f"{name}: contains NaN or infinity")
        fw = flags[3 * j + 2]
        if fw & 1:
            raise NonFiniteError(f"weights[{kind!r}]: contains NaN or infinity")
        if fw & 4:
            raise OptionError(f"weights[{kind!r}]: expected non-negative values, got a negative weight")
        for k, name in ((0, f"{kind}[0]"), (1, f"{kind}[1]")):
            if flags[3 * j + k] & 2:
                what = "direction" if kind == "lines" else "normal"
                raise NotUnitError(f"{name}: zero {what} (the components' first three entries are 0)")
        a = a if out[3 * j] is None else out[3 * j].reshape(a.shape)
        b = b if out[3 * j + 1] is None else out[3 * j + 1].reshape(b.shape)
        n = a.shape[-2]
        data[kind] = (np.broadcast_to(a, batch + a.shape[-2:]), np.broadcast_to(b, batch + b.shape[-2:]),
                      None if w is None else np.broadcast_to(w, batch + (n,)))
    return data, batch


def _numpy_view(arrs: tuple) -> tuple[tuple, bool] | None:
    """numpy views of CPU float64 torch tensors without gradient (the native path's torch
    inputs), or the numpy arrays themselves; None when the call is not native here."""
    if all(type(a) is np.ndarray for a in arrs):
        return arrs, False
    if not all(type(a).__module__.startswith("torch") for a in arrs):
        return None
    if any(str(a.dtype) != "torch.float64" for a in arrs) or native_for(*arrs) is None:
        return None  # float32 torch, CUDA or gradients: the reference
    return tuple(a.detach().numpy() for a in arrs), True


def _as_torch(x: Any) -> Any:
    import torch

    return torch.from_numpy(np.ascontiguousarray(x))


def _refine_point_to_plane_native(src: Any, dst: Any, nrm: Any, init: Any, weights: Any,
                                  loss: str, scale: float, max_iterations: int,
                                  tol: float | None) -> RigidEstimate | None:
    """refine_point_to_plane on float64 numpy data as O(1) structure checks around one
    native call (cpp/include/gavision/point_to_plane.h does the value checks, the start, the
    iterations and the statuses); None when the call is not native (the reference runs)."""
    arrs = (src, dst, nrm) if weights is None else (src, dst, nrm, weights)
    view = _numpy_view(arrs)
    if view is None:
        return None
    arrs, torch_out = view
    if any(a.dtype not in (np.float64, np.float32) for a in arrs):
        return None
    if any(a.dtype == np.float32 for a in arrs):  # numpy computes in float64 (as_floats' rule)
        arrs = tuple(a.astype(np.float64) for a in arrs)
    src, dst, nrm = arrs[:3]
    weights = arrs[3] if weights is not None else None
    r0 = t0 = None
    if init is not None:
        rot, tr = getattr(init, "rotor", None), getattr(init, "translation", None)
        r0 = getattr(rot, "components", None)
        iv = None if r0 is None or tr is None else _numpy_view((r0, tr))
        if iv is None or iv[1] != torch_out:
            return None  # mixed libraries follow the reference's rule
        r0, t0 = iv[0]
        if not (r0.dtype == t0.dtype == np.float64 and r0.ndim >= 1 and r0.shape[-1] == 4
                and t0.ndim >= 1 and t0.shape[-1] == 3):
            return None
    nat = native_for(*arrs)
    if nat is None:
        return None
    for a, name in ((src, "src"), (dst, "dst"), (nrm, "dst_normals")):
        check_last_dim(a, name, 3, min_ndim=2)
    n = src.shape[-2]
    if not (n == dst.shape[-2] == nrm.shape[-2]):
        raise ShapeError(f"src, dst, dst_normals: numbers of points differ ({n}, "
                         f"{dst.shape[-2]}, {nrm.shape[-2]})")
    names, shapes = ["src", "dst", "dst_normals"], [src.shape[:-2], dst.shape[:-2], nrm.shape[:-2]]
    if weights is not None:
        if weights.ndim < 1 or weights.shape[-1] != n:
            raise ShapeError(f"weights['point_to_plane']: expected shape (..., {n}), got {tuple(weights.shape)}")
        names.append("weights")
        shapes.append(weights.shape[:-1])
    batch = shapes[0] if all(sh == shapes[0] for sh in shapes) else broadcast_batch(names, *shapes)
    if init is not None and not (r0.shape[:-1] in ((), batch) and t0.shape[:-1] in ((), batch)) and \
            broadcast_batch(("init.rotor", "init.translation", "data"), r0.shape[:-1], t0.shape[:-1],
                            batch) != batch:
        return None  # the reference reports the mismatch
    if tol is None:
        tol = tuning.MOTOR_STEP_TOL_F64
    out = motor_native.refine_point_to_plane(
        nat, src, dst, nrm, weights, None if init is None else (r0, t0), batch, loss, scale,
        max_iterations, tol, tuning.MOTOR_DEGENERATE_TOL)
    flags = out[-1]
    if flags:
        _raise_flags(flags)
    F, I, w, inl = out[:4]
    if torch_out:
        F, I, w, inl = (_as_torch(x) for x in (F, I, w, inl))
    st = I[..., 0]
    return RigidEstimate(
        rotor=Rotor._unit(F[..., 0:4]), rmse=F[..., 7], success=st == _OK, status=st,
        conditioning=F[..., 8], weights=w, inliers=inl, num_inliers=I[..., 2], num_iterations=I[..., 1],
        translation=F[..., 4:7], scale=F[..., 9], noise_ratio=F[..., 10])


_ND = np.ndarray
_F64 = np.dtype(np.float64)
_P2P_OPTIONS: dict = {}  # (loss, loss_scale, max_iterations, tolerance) -> validated values
_STATUS = tuple(np.int64(k) for k in range(64))
_SUCCESS = (np.True_,) + (np.False_,) * 63
_FLAG_ERRORS = ((motor_native.SRC_NONFINITE, NonFiniteError, "src: contains NaN or infinity"),
                (motor_native.DST_NONFINITE, NonFiniteError, "dst: contains NaN or infinity"),
                (motor_native.NORMALS_NONFINITE, NonFiniteError, "dst_normals: contains NaN or infinity"),
                (motor_native.ZERO_NORMAL, NotUnitError, "dst_normals: zero normal"),
                (motor_native.WEIGHTS_NONFINITE, NonFiniteError,
                 "weights['point_to_plane']: contains NaN or infinity"),
                (motor_native.WEIGHTS_NEGATIVE, OptionError,
                 "weights['point_to_plane']: expected non-negative values, got a negative weight"))


def _raise_flags(flags: int) -> None:
    for bit, err, msg in _FLAG_ERRORS:
        if flags & bit:
            raise err(msg)


def _p2p_single(src: np.ndarray, dst: np.ndarray, nrm: np.ndarray, init: Any, weights: Any, loss: str,
                scale: float, max_iterations: int, tol: float | None) -> RigidEstimate | None:
    """refine_point_to_plane of one (N, 3) float64 numpy problem in O(1) Python: the binding
    (motor_refine_point_to_plane1) checks the structure (None when it does not fit: the
    general path runs), the C++ does every pass; the result is filled through ``__dict__``
    from views of one output array (no generated ``__init__``, no re-validation)."""
    if weights is not None and type(weights) is not _ND:
        return None
    if init is None:
        c = None
    elif type(init) is Motor:
        c = init.components
    else:
        rot, tr = getattr(init, "rotor", None), getattr(init, "translation", None)
        rc = getattr(rot, "components", None)
        if type(rc) is not _ND or type(tr) is not _ND or rc.shape != (4,) or tr.shape != (3,):
            return None
        c = np.concatenate([rc, tr])
    if c is not None and (type(c) is not _ND or c.dtype != _F64):
        return None
    nat = native_for(src)
    if nat is None:
        return None
    out = np.empty(11)
    r = nat.motor_refine_point_to_plane1(
        src, dst, nrm, weights, c, motor_native.LOSS_CODES[loss], scale, max_iterations,
        tuning.MOTOR_STEP_TOL_F64 if tol is None else tol, tuning.MOTOR_DEGENERATE_TOL, out)
    if r is None:
        return None
    st, iters, ninl, flags, w, inl = r
    if flags:
        _raise_flags(flags)
    obj = object.__new__(RigidEstimate)
    rot = object.__new__(Rotor)
    rot.__dict__["components"] = out[:4]
    d = obj.__dict__
    d["rotor"] = rot
    d["rmse"] = out[7]
    d["success"] = _SUCCESS[st]
    d["status"] = _STATUS[st]
    d["conditioning"] = out[8]
    d["weights"] = w
    d["inliers"] = inl
    d["num_inliers"] = np.int64(ninl)
    d["num_iterations"] = np.int64(iters)
    d["ransac_report"] = None
    d["noise_ratio"] = out[10]
    d["covariance"] = None
    d["translation"] = out[4:7]
    d["scale"] = out[9]
    return obj


def refine_point_to_plane(
    src: Any,
    dst: Any,
    dst_normals: Any,
    init: Any = None,
    weights: Any = None,
    *,
    loss: str = "l2",
    loss_scale: float = 1.0,
    max_iterations: int = 30,
    tolerance: float | None = None,
) -> RigidEstimate:
    """Point-to-plane rigid fit (the inner step of point-to-plane ICP), fixed correspondences.

    Minimises sum_i w_i rho((n_i . (R src_i R~ + t - dst_i))^2) over (R, t), n_i the unit
    normal at dst_i (normalised here), by Gauss-Newton / IRLS on R <- exp(omega) R,
    t <- t + tau, iterated to convergence (Open3D's ``TransformationEstimationPointToPlane``
    takes one linearised step of the same cost per ICP iteration; iterating it converges to
    this minimum). On numpy data the whole call (value checks, the point-to-point start,
    the iterations with one pass over the points each, the conditioning and the statuses)
    is one native call (cpp/include/gavision/point_to_plane.h); torch runs this module's
    array-API reference, which it matches to tolerance.

    Parameters
    ----------
    src, dst : (..., N, 3) corresponding points (tgt_from_src: dst ~ R src R~ + t).
    dst_normals : (..., N, 3) normals at dst (any non-zero length).
    init : None (start from the point-to-point closed form of src -> dst), a
        :class:`~gavision.Pose`, a :class:`~gavision.Motor` or an estimate with ``rotor``
        and ``translation``.
    weights : None or (..., N) non-negative weights.
    loss, loss_scale, max_iterations, tolerance : as :func:`estimate_motor`.

    Returns
    -------
    :class:`~gavision.RigidEstimate` (scale 1): ``rmse`` is the weighted RMS point-to-plane
    distance, ``conditioning`` the relative smallest eigenvalue of the Jacobi-scaled
    information matrix (DEGENERATE below tolerance: e.g. all normals parallel, a plane or a
    cylinder sliding on itself), ``inliers`` = weight > 0 (and residual within 3 loss_scale
    for a robust loss), ``num_iterations`` the Gauss-Newton iterations.

    Examples
    --------
    >>> import numpy as np
    >>> from gavision import Rotor
    >>> rng = np.random.default_rng(0)
    >>> src = rng.normal(size=(50, 3)); n = rng.normal(size=(50, 3))
    >>> R = Rotor.from_rotvec([0.1, 0.2, -0.1]); dst = R.apply(src) + [0.5, 0.0, -0.2]
    >>> est = refine_point_to_plane(src, dst, n)
    >>> bool(np.allclose(est.translation, [0.5, 0.0, -0.2], atol=1e-10))
    True
    """
    key = (loss, loss_scale, max_iterations, tolerance)
    try:
        opts = _P2P_OPTIONS.get(key)
    except TypeError:  # unhashable arguments: validated below (and refused there)
        key, opts = None, None
    if opts is None:
        opts = (check_loss(loss, loss_scale), check_int("max_iterations", max_iterations, 1),
                check_tolerance("tolerance", tolerance))
        if key is not None and len(_P2P_OPTIONS) < 64:
            _P2P_OPTIONS[key] = opts
    scale, max_iterations, tol = opts
    if type(src) is _ND and type(dst) is _ND and type(dst_normals) is _ND:
        fast = _p2p_single(src, dst, dst_normals, init, weights, loss, scale, max_iterations, tol)
        if fast is not None:
            return fast
    fast = _refine_point_to_plane_native(src, dst, dst_normals, init, weights, loss, scale,
                                         max_iterations, tol)
    if fast is not None:
        return fast
    x, y, nrm = as_floats(("src", "dst", "dst_normals"), src, dst, dst_normals)
    for a, name in ((x, "src"), (y, "dst"), (nrm, "dst_normals")):
        check_last_dim(a, name, 3, min_ndim=2)
        check_finite(a, name)
    if not (x.shape[-2] == y.shape[-2] == nrm.shape[-2]):
        raise ShapeError(f"src, dst, dst_normals: numbers of points differ ({x.shape[-2]}, "
                         f"{y.shape[-2]}, {nrm.shape[-2]})")
    xp = namespace(x, y, nrm)
    ln = xp.linalg.vector_norm(nrm, axis=-1)
    if nrm.size and not bool(xp.all(ln > 0)):
        raise NotUnitError("dst_normals: zero normal")
    planes = xp.concat([nrm / ln[..., None], (_dot(xp, nrm, y) / ln)[..., None]], axis=-1)
    w = {} if weights is None else {"point_to_plane": weights}
    data, batch, xp = _parse({"points": None, "lines": None, "planes": None,
                              "point_to_plane": (x, planes)}, w)
    like = data["point_to_plane"][0]
    if tol is None:
        tol = tuning.MOTOR_STEP_TOL_F32 if str(like.dtype).endswith("float32") else tuning.MOTOR_STEP_TOL_F64
    nat3 = native_for(x, y, data["point_to_plane"][2]) if init is None else None
    if nat3 is not None and type(x) is np.ndarray:  # the native point-to-point closed form
        xs, _, w = data["point_to_plane"]
        r0, t0 = native3d.fit(nat3, xs, xp.broadcast_to(y, xs.shape), w, batch, native3d.RIGID)[:2]
    elif init is None:
        pts, _, _ = _parse({"points": (x, y), "lines": None, "planes": None, "point_to_plane": None},
                           {} if weights is None else {"points": weights})
        cd, ca, cb, _ = _centre(xp, pts)
        r0, t0 = _closed_form(xp, cd, like)
        t0 = t0 + cb - rotor_apply(r0, ca)
    else:
        try:
            rot, tr = init.rotor, init.translation
        except AttributeError:
            raise DTypeError(f"init: expected a Pose, Motor or estimate, got {type(init).__name__}") from None
        r0, t0 = as_floats(("init.rotor", "init.translation"), rot.components, tr)
        r0, t0 = as_float(r0, "init", like=like), as_float(t0, "init", like=like)
        r0 = xp.broadcast_to(r0, batch + (4,))
        t0 = xp.broadcast_to(t0, batch + (3,))
    nat = None
    if loss == "l2":  # the C++ Gauss-Newton for numpy float64 (same steps, same contract)
        xs, _, w = data["point_to_plane"]
        nat = motor_native.point_to_plane(xs, xp.broadcast_to(y, xs.shape),
                                          data["point_to_plane"][1][..., :3], w, r0, t0,
                                          max_iterations, tol)
    if nat is not None:
        r, t, iters, conv, h, sq = nat
        sol = {"r": r, "t": t, "w": {"point_to_plane": data["point_to_plane"][2]}, "h": h,
               "iters": iters, "conv": conv, "sq": {"point_to_plane": sq}}
    else:
        sol = _solve(xp, data, loss, scale, max_iterations, tol, init=(r0, t0))
    est = _finish(xp, data, sol, batch, loss, scale, None, None)
    return RigidEstimate(
        rotor=est.rotor, rmse=est.rmse, success=est.success, status=est.status,
        conditioning=est.conditioning, weights=est.weights.point_to_plane,
        inliers=est.inliers.point_to_plane, num_inliers=est.num_inliers,
        num_iterations=est.num_iterations, translation=est.translation,
        scale=xp.ones_like(est.rmse))
