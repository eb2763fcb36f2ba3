"""PnPL: camera pose from 2D-3D point and 2D-3D line correspondences (RANSAC + refinement).

Reached through ``gavision.estimate_absolute_pose(points2d, points3d, camera,
lines2d=..., lines3d=...)``. Pose convention: cam_from_world, x_cam = R X R~ + t.

Geometry, in the plane-based (PGA) picture of :mod:`gavision.motor`
------------------------------------------------------------------
* an observed pixel u has the unit bearing b = unproject(u); the world point X must lie
  on the ray (b, moment 0), i.e. on the two planes through the camera centre with unit
  normals n1, n2 orthogonal to b;
* an image line through the pixels u1, u2 back-projects to the plane through the camera
  centre with normal l = b1 x b2 / |b1 x b2|; both endpoints X1, X2 of the 3D line
  must lie on it.

So every correspondence is a set of point-to-plane constraints n . (R X R~ + t) = 0, and
the pose is the motor of :func:`gavision.motor_estimation.refine_point_to_plane` with
weights f^2 / z^2 (z the current depth of the point, f the mean focal length), re-solved a
few times as the depths change: then n . x_cam / z * f is the pixel distance (to first
order, pinhole) of the projected point from the observed ray or image line, so the cost is
the reprojection error

    sum_i w_i (|pi(x_i) - u_i|^2) + sum_j w_j sum_{k=1,2} dist(pi(X_jk), image line j)^2 .

Hypotheses: P3P (Ding et al. 2023; the C++ solver of cpp/include/gavision/p3p.h for
numpy, :mod:`gavision.solvers.p3p` otherwise) on three points drawn by the counter-based
sampler of :mod:`gavision.robust.sampling` (problem k + ``problem_offset``, hypothesis j:
the same triplets however the problems are batched); scoring (MSAC, threshold in pixels,
default 12 px) on point reprojection errors and on the RMS distance of a line's two
projected endpoints from its observed image line, first over every other point, then in
full only for the candidates whose partial cost does not already exceed a full one (MSAC
terms are non-negative: the same best candidate). This reference path needs three points
(fewer: DEGENERATE); batches run one problem after the other; the refinement runs in the
C++ point-to-plane Gauss-Newton where the extension is built.

The numpy CPU path runs instead the C++ PnPL RANSAC (cpp/include/gavision/pnpl_ransac.h),
one call for the batch: minimal samples of three correspondences drawn from points and
lines together, solved by P3P (3 points) or by the mixed solvers P2P1L, P1P2L and P3L (three
linear equations in the entries of R reduced to one octic; lines only are solved), the same
MSAC residuals and threshold, LO, and a final Levenberg-Marquardt on the rotor manifold on
the inliers over the exact pixel cost: reprojection errors of the points and, for each
line, the distances of its two observed pixels from the projected 3D line (the
maximum-likelihood cost for noise on the observed pixels, as PoseLib's; the reference's
refinement uses the projected endpoints' distances from the observed line instead, equal
on exact data); the stopping rule and the test of
the support against chance of gavision.robust (``RansacOptions.significance``).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ._backend import as_floats, check_finite, to_numpy
from .camera import as_camera, param_block
from .errors import ShapeError
from .kernels.dispatch import native_for
from .motor_estimation import point_to_plane_steps
from .results import AbsolutePoseEstimate, RansacReport
from .robust.options import RansacOptions
from .robust.sampling import UniformSampler
from .rotor import Rotor
from .solvers.p3p import p3p
from .status import Status
from .validation import check_weights

Array = Any

__all__ = ["estimate_absolute_pose_pnpl"]

_REWEIGHT = 4  # depth re-weightings of the object-space refinement
# native LM line cost: the observed pixels' distances from the projected line (True) or the
# projected endpoints' distances from the observed line (False, the reference's)
_OBSERVED_LINE_COST = True


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _ray_planes(b: np.ndarray) -> np.ndarray:
    """Two unit normals orthogonal to each bearing b (N, 3) -> (N, 2, 3)."""
    a = np.where(np.abs(b[:, :1]) < 0.9, np.array([[1.0, 0, 0]]), np.array([[0.0, 1, 0]]))
    n1 = _unit(np.cross(b, a))
    return np.stack([n1, np.cross(b, n1)], axis=1)


def _project(cam: Any, x: np.ndarray) -> np.ndarray:
    if not cam.is_distorted:  # pinhole: u = fx x / z + cx, v = fy y / z + cy (as cam.project)
        inv = 1.0 / x[..., 2]
        return np.stack([cam.fx * x[..., 0] * inv + cam.cx, cam.fy * x[..., 1] * inv + cam.cy], axis=-1)
    return np.asarray(to_numpy(cam.project(x)))


def _residuals(cam: Any, r: np.ndarray, t: np.ndarray, X: np.ndarray, u: np.ndarray,
               L3: np.ndarray, lines_h: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Squared pixel errors of points (..., N) and mean squared endpoint-to-line distances
    of lines (..., M) for candidate poses r (..., 4), t (..., 3); points behind the camera
    score (1e6 px)^2."""
    nat = native_for(X)
    blk = param_block(cam) if nat is not None else None
    if blk is not None:  # the C++ projection of every candidate (cpp/include/gavision/pnp_math.h)
        return _residuals_native(nat, blk, r, t, X, u, L3, lines_h)
    Rm = np.asarray(to_numpy(Rotor._unit(r).as_matrix()))  # (..., 3, 3): one matmul per candidate
    xc = np.swapaxes(Rm @ X.T, -1, -2) + t[..., None, :]
    front = xc[..., 2] > 1e-12
    pix = _project(cam, np.where(front[..., None], xc, np.array([0, 0, 1.0])))
    ep = np.where(front, np.sum((pix - u) ** 2, -1), 1e12)
    if len(L3):
        lc = np.swapaxes(Rm @ L3.reshape(-1, 3).T, -1, -2) + t[..., None, :]
        lf = lc[..., 2] > 1e-12
        lp = _project(cam, np.where(lf[..., None], lc, np.array([0, 0, 1.0])))
        h = np.repeat(lines_h, 2, axis=0)
        d2 = (np.sum(h[:, :2] * lp, -1) + h[:, 2]) ** 2 / np.sum(h[:, :2] ** 2, -1)
        d2 = np.where(lf, d2, 1e12).reshape(d2.shape[:-1] + (-1, 2))
        el = np.mean(d2, -1)
    else:
        el = np.zeros(ep.shape[:-1] + (0,))
    return ep, el, np.all(front, axis=-1)


def _residuals_native(nat: Any, blk: np.ndarray, r: np.ndarray, t: np.ndarray, X: np.ndarray,
                      u: np.ndarray, L3: np.ndarray, lines_h: np.ndarray
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """_residuals with the projections of points and line endpoints in one native call."""
    lead = r.shape[:-1]
    rr, tt = np.ascontiguousarray(r.reshape(-1, 4)), np.ascontiguousarray(t.reshape(-1, 3))
    c, n = len(rr), len(X)
    pts = np.concatenate([X, L3.reshape(-1, 3)])
    tgt = np.concatenate([u, np.zeros((len(pts) - n, 2))])  # endpoints: residual = pixel
    res, z = nat.pnp_reprojection_residuals(np.ascontiguousarray(np.broadcast_to(tgt, (c,) + tgt.shape)),
                                            np.ascontiguousarray(np.broadcast_to(pts, (c,) + pts.shape)),
                                            rr, tt, blk)
    front = z > 1e-12
    ep = np.where(front[:, :n], np.sum(res[:, :n] ** 2, -1), 1e12)
    if len(L3):
        h = np.repeat(lines_h, 2, axis=0)
        d2 = (np.sum(h[:, :2] * res[:, n:], -1) + h[:, 2]) ** 2 / np.sum(h[:, :2] ** 2, -1)
        el = np.mean(np.where(front[:, n:], d2, 1e12).reshape(c, -1, 2), -1)
    else:
        el = np.zeros((c, 0))
    return (ep.reshape(lead + (n,)), el.reshape(lead + (el.shape[-1],)),
            np.all(front[:, :n], axis=-1).reshape(lead))


def _refine(cam: Any, f: float, r: np.ndarray, t: np.ndarray, X: np.ndarray, rays: np.ndarray,
            L3: np.ndarray, lnorm: np.ndarray, wp: np.ndarray, wl: np.ndarray
            ) -> tuple[np.ndarray, np.ndarray, int]:
    src = np.concatenate([np.repeat(X, 2, axis=0), L3.reshape(-1, 3)])
    normals = np.concatenate([rays.reshape(-1, 3), np.repeat(lnorm, 2, axis=0)])
    planes = np.concatenate([normals, np.zeros((len(normals), 1))], axis=-1)  # n . x = 0
    prior = np.concatenate([np.repeat(wp, 2), np.repeat(wl, 2)])
    iters = 0
    for _ in range(_REWEIGHT):
        z = src @ np.asarray(to_numpy(Rotor._unit(r).as_matrix()))[2] + t[2]  # depths: row 3 of R
        w = prior * (f / np.where(z > 1e-9 * f, z, 1e-9 * f)) ** 2
        r2, t2, it = point_to_plane_steps(src, planes, w, r, t)
        iters += int(it)
        if not (np.all(np.isfinite(r2)) and np.all(np.isfinite(t2))):
            break
        r2, t2 = np.asarray(r2), np.asarray(t2)
        moved = max(float(np.max(np.abs(r2 - r))), float(np.max(np.abs(t2 - t))) / (1.0 + float(np.max(np.abs(t)))))
        r, t = r2, t2
        if moved <= 1e-12:  # the depths (hence the weights) no longer change
            break
    return r, t, iters


def _axis_angle(n: np.ndarray, c: float, s: float) -> np.ndarray:
    """Rot_n(theta) = n n^T + cos(theta) (I - n n^T) + sin(theta) [n]x."""
    K = np.array([[0, -n[2], n[1]], [n[2], 0, -n[0]], [-n[1], n[0], 0]])
    return np.outer(n, n) + c * (np.eye(3) - np.outer(n, n)) + s * K


def _orth(a: np.ndarray) -> np.ndarray:
    e = np.eye(3)[0] if abs(a[0]) < 0.6 else (np.eye(3)[1] if abs(a[1]) < 0.6 else np.eye(3)[2])
    return _unit(np.cross(a, e))


def _rotations_from_linear(a1: np.ndarray, c1: np.ndarray, G2: np.ndarray, G3: np.ndarray) -> list:
    """Every rotation R with a1 . R c1 = 0, <G2, R> = 0 and <G3, R> = 0 (the numpy twin of
    cpp/include/gavision/pnpl_ransac.h rotations_from_linear, same reduction, np.roots for
    the octic): R = Rot_a1(alpha) Rot_e1(beta) R0 with R0 c1 = e1 orthogonal to a1; with
    s = tan(alpha / 2) the two equations are p_k1 cos(beta) + p_k2 sin(beta) + p_k0 = 0,
    whose Cramer solution on the unit circle gives an octic in s. Returns a list of (3, 3).
    """
    G2, G3 = G2 / np.linalg.norm(G2), G3 / np.linalg.norm(G3)
    e1 = _orth(a1)
    ax = np.cross(c1, e1)
    sn, cs = float(np.linalg.norm(ax)), float(c1 @ e1)
    R0 = _axis_angle(ax / sn, cs, sn) if sn > 1e-12 else (np.eye(3) if cs > 0 else _axis_angle(_orth(c1), -1.0, 0.0))
    A = [np.outer(a1, a1), np.eye(3) - np.outer(a1, a1), _axis_angle(a1, 0.0, 1.0) - np.outer(a1, a1)]
    Bm = [np.outer(e1, e1), np.eye(3) - np.outer(e1, e1), _axis_angle(e1, 0.0, 1.0) - np.outer(e1, e1)]
    C = np.array([[[np.sum(G * (A[i] @ Bm[j] @ R0)) for j in range(3)] for i in range(3)] for G in (G2, G3)])
    P = [[np.polynomial.Polynomial([C[k, 0, j] + C[k, 1, j], 2 * C[k, 2, j], C[k, 0, j] - C[k, 1, j]])
          for j in range(3)] for k in range(2)]
    a, b, c, d, e, f = P[0][1], P[0][2], P[0][0], P[1][1], P[1][2], P[1][0]
    Nc, Ns, D = b * f - c * e, c * d - a * f, a * e - b * d
    poly = Nc**2 + Ns**2 - D**2
    co = poly.coef
    co = co[: int(np.max(np.flatnonzero(np.abs(co) > 1e-14 * np.max(np.abs(co))))) + 1] if np.any(co) else co[:1]
    out = []
    for r in np.roots(co[::-1]) if len(co) > 1 else []:
        if abs(r.imag) > 1e-6 * (1 + abs(r)):
            continue
        s_ = float(r.real)
        # polish the root of the octic by Newton
        for _ in range(3):
            dv = np.polynomial.Polynomial(co).deriv()(s_)
            if dv != 0:
                s_ -= np.polynomial.Polynomial(co)(s_) / dv
        Dv = D(s_)
        if abs(Dv) <= 1e-300:
            continue
        cb, sb = Nc(s_) / Dv, Ns(s_) / Dv
        h = np.hypot(cb, sb)
        ca, sa = (1 - s_**2) / (1 + s_**2), 2 * s_ / (1 + s_**2)
        out.append(_axis_angle(a1, ca, sa) @ _axis_angle(e1, cb / h, sb / h) @ R0)
    return out


def _mixed_minimal(kind: int, b: np.ndarray, X: np.ndarray, ln: np.ndarray, L3: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray]:
    """The mixed minimal solvers of the native PnPL RANSAC, in numpy (the reference of the
    parity tests; equations in cpp/include/gavision/pnpl_ransac.h): kind 1 P2P1L (bearings /
    points rows 0-1, line 0), 2 P1P2L (point 0, lines 0-1), 3 P3L. ln: unit normals of the
    lines' back-projected planes, L3 (L, 2, 3) two points on each 3D line. Returns rotors
    (K, 4) and translations (K, 3) with positive depths."""
    d = _unit(L3[:, 1] - L3[:, 0])
    P = L3[:, 0]
    Rs, ts = [], []
    if kind == 1:
        v, n = X[1] - X[0], _unit(np.cross(b[0], b[1]))
        bn2, bn1 = np.cross(b[1], n), np.cross(b[0], n)
        m = bn2 / (bn2 @ b[0])
        G3 = np.outer(ln[0], P[0] - X[0]) - (ln[0] @ b[0]) * np.outer(m, v)
        for R in _rotations_from_linear(n, _unit(v), np.outer(ln[0], d[0]), G3):
            l1, l2 = -(bn2 @ (R @ v)) / (bn2 @ b[0]), (bn1 @ (R @ v)) / (bn1 @ b[1])
            if l1 > 0 and l2 > 0:
                Rs.append(R)
                ts.append(l1 * b[0] - R @ X[0])
    elif kind == 2:
        ab, bb = ln[0] @ b[0], ln[1] @ b[0]
        G3 = bb * np.outer(ln[0], P[0] - X[0]) - ab * np.outer(ln[1], P[1] - X[0])
        for R in _rotations_from_linear(ln[0], d[0], np.outer(ln[1], d[1]), G3):
            ea, eb = ln[0] @ (R @ (P[0] - X[0])), ln[1] @ (R @ (P[1] - X[0]))
            lam = -(ab * ea + bb * eb) / (ab**2 + bb**2)
            if lam > 0:
                Rs.append(R)
                ts.append(lam * b[0] - R @ X[0])
    else:
        for R in _rotations_from_linear(ln[0], d[0], np.outer(ln[1], d[1]), np.outer(ln[2], d[2])):
            t = np.linalg.solve(ln, -np.einsum("kj,kj->k", ln, P @ R.T))
            if np.all(((0.5 * (L3[:, 0] + L3[:, 1])) @ R.T + t)[:, 2] > 0):
                Rs.append(R)
                ts.append(t)
    if not Rs:
        return np.zeros((0, 4)), np.zeros((0, 3))
    r = np.asarray(Rotor.from_matrix(np.stack(Rs)).components)
    return r * np.where(r[:, :1] < 0, -1.0, 1.0), np.stack(ts)


def _image_lines(l2: np.ndarray) -> np.ndarray:
    """Homogeneous pixel lines (M, 3) through the two observed pixels of each line."""
    p = np.concatenate([l2, np.ones(l2.shape[:-1] + (1,))], axis=-1)
    return np.cross(p[:, 0], p[:, 1])


def estimate_absolute_pose_pnpl(
    points2d: Array,
    points3d: Array,
    camera: Any,
    lines2d: Array | None,
    lines3d: Array | None,
    *,
    ransac: RansacOptions | None = None,
    weights: Array | None = None,
    line_weights: Array | None = None,
) -> AbsolutePoseEstimate:
    """Camera pose (cam_from_world) from points and lines (see the module docstring).

    Parameters
    ----------
    points2d : (..., N, 2) pixels; points3d : (..., N, 3) world points; N + M >= 3 (N may
        be 0 on the native path; the reference path needs N >= 3, else DEGENERATE).
    camera : a :class:`~gavision.Camera`, a 3x3 K or anything :func:`~gavision.as_camera` takes.
    lines2d : (..., M, 2, 2) two pixels on each image line (any two distinct pixels).
    lines3d : (..., M, 2, 3) two distinct world points on each 3D line.
    ransac : None (all correspondences are inliers; hypotheses from 50 seeded point
        triplets) or :class:`~gavision.RansacOptions` (``threshold`` in pixels, default 12).
    weights, line_weights : (..., N) and (..., M) non-negative weights.

    The refinement is least squares on the inliers (RANSAC's, or all correspondences):
    robust losses are not offered on this path.

    Returns
    -------
    :class:`~gavision.AbsolutePoseEstimate` (``weights`` / ``inliers`` are the points',
    ``line_inliers`` (..., M) the lines'; ``reprojection_rmse`` over the point inliers). Fails (success False) with
    TOO_FEW_INLIERS or BEHIND_CAMERA, finite values.

    Examples
    --------
    >>> import numpy as np
    >>> from gavision import Camera, Rotor, estimate_absolute_pose
    >>> rng = np.random.default_rng(0)
    >>> cam = Camera(fx=500.0, fy=500.0, cx=320.0, cy=240.0)
    >>> R, t = Rotor.from_rotvec([0.1, -0.2, 0.05]), np.array([0.2, -0.1, 5.0])
    >>> X = rng.uniform(-1, 1, (10, 3)); L = rng.uniform(-1, 1, (4, 2, 3))
    >>> u = np.asarray(cam.project(R.apply(X) + t)); ul = np.asarray(cam.project(R.apply(L) + t))
    >>> est = estimate_absolute_pose(u, X, cam, lines2d=ul, lines3d=L)
    >>> bool(est.success), bool(np.allclose(est.translation, t, atol=1e-8))
    (True, True)
    """
    cam = as_camera(camera)
    if lines2d is None or lines3d is None:
        raise ShapeError("lines2d, lines3d: give both (or neither) for PnPL")
    names = ("points2d", "points3d", "lines2d", "lines3d")
    u, X, l2, l3 = as_floats(names, points2d, points3d, lines2d, lines3d)
    if u.ndim < 2 or u.shape[-1] != 2:
        raise ShapeError(f"points2d: expected shape (..., N, 2), got {tuple(u.shape)}")
    if X.ndim < 2 or X.shape[-1] != 3 or X.shape[-2] != u.shape[-2]:
        raise ShapeError(f"points3d: expected shape (..., {u.shape[-2]}, 3), got {tuple(X.shape)}")
    if l2.ndim < 3 or tuple(l2.shape[-2:]) != (2, 2):
        raise ShapeError(f"lines2d: expected shape (..., M, 2, 2), got {tuple(l2.shape)}")
    if l3.ndim < 3 or tuple(l3.shape[-2:]) != (2, 3) or l3.shape[-3] != l2.shape[-3]:
        raise ShapeError(f"lines3d: expected shape (..., {l2.shape[-3]}, 2, 3), got {tuple(l3.shape)}")
    if u.shape[-2] + l2.shape[-3] < 3:
        raise ShapeError("points2d, lines2d: PnPL needs at least 3 correspondences (points + lines), "
                         f"got N = {u.shape[-2]}, M = {l2.shape[-3]}")
    for a, n in zip((u, X, l2, l3), names):
        check_finite(a, n)
    if np.any(np.linalg.norm(to_numpy(l3)[..., 1, :] - to_numpy(l3)[..., 0, :], axis=-1) == 0):
        raise ShapeError("lines3d: the two points of a 3D line coincide")
    if np.any(np.linalg.norm(to_numpy(l2)[..., 1, :] - to_numpy(l2)[..., 0, :], axis=-1) == 0):
        raise ShapeError("lines2d: the two pixels of an image line coincide")
    wp = np.ones(u.shape[:-1]) if weights is None else np.asarray(to_numpy(weights), float)
    wl = np.ones(l2.shape[:-2]) if line_weights is None else np.asarray(to_numpy(line_weights), float)
    for w, n, m in ((wp, "weights", u.shape[-2]), (wl, "line_weights", l2.shape[-3])):
        if w.ndim < 1 or w.shape[-1] != m:
            raise ShapeError(f"{n}: expected shape (..., {m}), got {w.shape}")
        check_weights(w, n)
    un, Xn, l2n, l3n = (np.asarray(to_numpy(a)) for a in (u, X, l2, l3))
    batch = np.broadcast_shapes(un.shape[:-2], Xn.shape[:-2], l2n.shape[:-3], l3n.shape[:-3],
                                wp.shape[:-1], wl.shape[:-1])
    N, M = un.shape[-2], l2n.shape[-3]
    nb = math.prod(batch)
    bc = lambda a, tail: np.broadcast_to(a, batch + tail).reshape((nb,) + tail)
    flat = [bc(un, (N, 2)), bc(Xn, (N, 3)), bc(l2n, (M, 2, 2)), bc(l3n, (M, 2, 3)),
            bc(wp, (N,)), bc(wl, (M,))]
    nat = native_for(un, Xn, l2n, l3n) if un.dtype == np.float64 else None
    if (nat is not None and hasattr(nat, "pnpl_ransac")
            and (ransac is None or ransac.sampler == "uniform")):
        return _native_call(nat, cam, flat, batch, N, M, ransac)
    outs = [_one(cam, *[f[k] for f in flat], ransac, k) for k in range(len(flat[0]))]
    stack = lambda i, tail: np.stack([o[i] for o in outs]).reshape(batch + tail)
    r, t = stack(0, (4,)), stack(1, (3,))
    rmse, status, iters = stack(2, ()), stack(3, ()).astype(np.int64), stack(4, ()).astype(np.int64)
    inl, wout, linl = stack(5, (N,)), stack(6, (N,)), stack(9, (M,))
    report = None
    if ransac is not None:
        hyps = stack(7, ()).astype(np.int64)
        report = RansacReport(score=stack(8, ()), chance_rate=np.ones(batch),
                              num_local_optimization_steps=np.zeros(batch, np.int64),
                              num_iterations=hyps, refined=np.ones(batch, bool))
    return AbsolutePoseEstimate(
        rotor=Rotor._unit(r), translation=t, reprojection_rmse=rmse, success=status == int(Status.OK),
        status=status, num_iterations=iters, weights=wout, inliers=inl,
        num_inliers=np.sum(inl, axis=-1).astype(np.int64), ransac_report=report, line_inliers=linl)


def _native_call(nat: Any, cam: Any, flat: list, batch: tuple, N: int, M: int,
                 opts: RansacOptions | None) -> AbsolutePoseEstimate:
    """The whole batch in one call of the C++ PnPL RANSAC (cpp/include/gavision/pnpl_ransac.h):
    mixed minimal samples (P3P, P2P1L, P1P2L, P3L), MSAC over points and lines, LO and the
    final Levenberg-Marquardt over points and lines."""
    u, X, l2, l3, wp, wl = flat
    B = len(u)
    b = _unit(np.asarray(to_numpy(cam.unproject(u.reshape(-1, 2))))).reshape(B, N, 3)
    e = np.asarray(to_numpy(cam.unproject(l2.reshape(-1, 2)))).reshape(B, M, 2, 3)
    lnorm = _unit(np.cross(e[:, :, 0], e[:, :, 1]))
    p = np.concatenate([l2, np.ones(l2.shape[:-1] + (1,))], axis=-1)
    lines_h = np.cross(p[:, :, 0], p[:, :, 1])
    c = np.ascontiguousarray
    robust = opts is not None
    o = opts if robust else RansacOptions()
    tau = o.threshold if robust and o.threshold is not None else 12.0
    rot, t, rmse, status, inl, hyps, nlo, iters, score, chance, refined = nat.pnpl_ransac(
        c(u), c(b), c(X), c(wp, dtype=np.float64), c(lines_h), c(lnorm), c(l3), c(wl, dtype=np.float64),
        param_block(cam), robust, float(tau), float(o.confidence),
        int(o.min_iterations) if robust else 50, int(o.max_iterations) if robust else 50,
        int(o.seed), int(o.problem_offset), o.score == "msac", bool(o.local_optimization),
        int(o.local_optimization_iterations),
        int(o.min_inliers) if robust and o.min_inliers is not None else 6,
        float(o.significance), int(o.hypotheses_per_round), int(o.max_round_elements), 50,
        c(l2) if _OBSERVED_LINE_COST else None)
    ip, il = inl[:, :N].astype(bool), inl[:, N:].astype(bool)
    shp = lambda a, tail=(): np.asarray(a).reshape(batch + tail)
    status = status.astype(np.int64)
    report = None
    if robust:
        report = RansacReport(score=shp(score), chance_rate=shp(chance),
                              num_local_optimization_steps=shp(nlo), num_iterations=shp(hyps),
                              refined=shp(refined))
    return AbsolutePoseEstimate(
        rotor=Rotor._unit(shp(rot, (4,))), translation=shp(t, (3,)), reprojection_rmse=shp(rmse),
        success=shp(status == int(Status.OK)), status=shp(status), num_iterations=shp(iters),
        weights=shp(wp * ip, (N,)), inliers=shp(ip, (N,)), num_inliers=shp(np.sum(ip, -1).astype(np.int64)),
        ransac_report=report, line_inliers=shp(il, (M,)))


def _one(cam: Any, u: np.ndarray, X: np.ndarray, l2: np.ndarray, l3: np.ndarray, wp: np.ndarray,
         wl: np.ndarray, opts: RansacOptions | None, k: int) -> tuple:
    f = 0.5 * (abs(cam.fx) + abs(cam.fy))
    b = _unit(np.asarray(to_numpy(cam.unproject(u))))
    e = np.asarray(to_numpy(cam.unproject(l2.reshape(-1, 2)))).reshape(-1, 2, 3)
    lnorm = _unit(np.cross(e[:, 0], e[:, 1]))
    rays = _ray_planes(b)
    lines_h = _image_lines(l2)
    tau = (opts.threshold if opts is not None and opts.threshold is not None else 12.0)
    # counter-based samples (gavision.robust.sampling): problem k + problem_offset,
    # hypothesis j -> the same triplets on every backend and batching
    sampler = UniformSampler(opts.seed if opts is not None else 0,
                             (opts.problem_offset if opts is not None else 0) + k)  # row 0 is problem k
    N = len(u)
    best = (math.inf, np.array([1.0, 0, 0, 0]), np.zeros(3))
    drawn = 0
    cap = opts.max_iterations if opts is not None else 50
    need = opts.min_iterations if opts is not None else 50
    valid = wp > 0
    nvalid = int(np.sum(valid))
    sub = np.arange(0, N, 2)  # the scoring subset (every other point)
    if nvalid >= 3:
        sampler.prepare(valid[None], np.array([nvalid], np.int64), 3, None, cap)
    while drawn < min(cap, max(need, 1)) and nvalid >= 3:
        h = min(opts.hypotheses_per_round if opts is not None else 50, cap - drawn)
        idx = sampler.draw(np.zeros(1, np.int64), np.arange(drawn, drawn + h, dtype=np.int64)[None])[0]
        nat = native_for(b, X)
        if nat is not None:  # the C++ P3P of the same paper (cpp/include/gavision/p3p.h)
            rs, ts, ok = nat.p3p(np.ascontiguousarray(b[idx]), np.ascontiguousarray(X[idx]))[:3]
        else:
            rs, ts, ok = (np.asarray(to_numpy(a)) for a in p3p(b[idx], X[idx]))
        drawn += h
        if not np.any(ok):
            continue
        rc, tc = rs[ok], ts[ok]  # (C, 4), (C, 3): every valid candidate of the round
        # MSAC terms are >= 0, so a candidate whose score over a subset of the points already
        # exceeds a full score cannot be the best: score the subset first, then in full only
        # the candidates still in the running (the same argmin as scoring all in full)
        ep_s, _, _ = _residuals(cam, rc, tc, X[sub], u[sub], l3[:0], lines_h[:0])
        part = np.sum(wp[sub] * np.minimum(ep_s, tau**2), -1)
        c0 = int(np.argmin(part))
        ep0, el0, _ = _residuals(cam, rc[c0], tc[c0], X, u, l3, lines_h)
        full0 = float(np.sum(wp * np.minimum(ep0, tau**2)) + np.sum(wl * np.minimum(el0, tau**2)))
        keep = np.flatnonzero(part <= full0)
        ep, el, _ = _residuals(cam, rc[keep], tc[keep], X, u, l3, lines_h)
        scores = (np.sum(wp * np.minimum(ep, tau**2), -1) + np.sum(wl * np.minimum(el, tau**2), -1))
        j = int(np.argmin(scores))
        c = int(keep[j])
        if scores[j] < best[0]:
            best = (float(scores[j]), rc[c], tc[c])
            if opts is not None:
                frac = (np.sum(ep[j] <= tau**2) + np.sum(el[j] <= tau**2)) / max(N + len(l2), 1)
                if frac >= 1.0:
                    need = opts.min_iterations
                else:
                    den = math.log1p(-min(frac**3, 1 - 1e-16))
                    need = max(opts.min_iterations,
                               int(math.ceil(math.log(1 - opts.confidence) / den)) if den < 0 else cap)
    score, r, t = best
    ep, el, _ = _residuals(cam, r, t, X, u, l3, lines_h)
    ip = (ep <= tau**2) & (wp > 0) if opts is not None else wp > 0
    il = (el <= tau**2) & (wl > 0) if opts is not None else wl > 0
    iters = 0
    if math.isfinite(score):
        for _ in range(2 if opts is not None else 1):  # refit on the inliers, re-select once
            r, t, it = _refine(cam, f, r, t, X, rays, l3, lnorm, wp * ip, wl * il)
            iters += it
            ep, el, _ = _residuals(cam, r, t, X, u, l3, lines_h)
            if opts is not None:
                ip, il = (ep <= tau**2) & (wp > 0), (el <= tau**2) & (wl > 0)
    ep, el, front = _residuals(cam, r, t, X, u, l3, lines_h)
    cnt = max(float(np.sum(ip)), 1.0)
    rmse = float(np.sqrt(np.sum(ip * ep) / cnt))
    min_inl = (opts.min_inliers if opts is not None and opts.min_inliers is not None else 6)
    if not math.isfinite(score):
        st = Status.DEGENERATE
    elif not (np.all(np.isfinite(r)) and np.all(np.isfinite(t))):
        st, r, t = Status.NON_FINITE, np.array([1.0, 0, 0, 0]), np.zeros(3)
    elif opts is not None and int(np.sum(ip) + np.sum(il)) < min_inl:
        st = Status.TOO_FEW_INLIERS
    elif not np.all(((Rotor._unit(r).apply(X) + t)[:, 2] > 0) | ~ip):
        st = Status.BEHIND_CAMERA
    else:
        st = Status.OK
    return (r, t, rmse, int(st), iters, ip, wp * ip, drawn, score, il)
