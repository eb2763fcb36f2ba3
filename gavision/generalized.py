"""Pose problems beyond one calibrated pinhole: camera rigs and unknown focal length.

Generalized absolute pose (a multi-camera rig). Camera j of the rig has intrinsics
``camera_j`` and extrinsics cam_from_rig (R_j, t_j); point i, seen by camera c(i) at pixel
u_i, is the world point X_i. The unknown is rig_from_world (R, t):

    u_i ~= pi_{c(i)}( R_{c(i)} (R X_i R~ + t) R_{c(i)}~ + t_{c(i)} ).

:func:`estimate_generalized_absolute_pose` draws minimal samples of three rays for the
generalized P3P (:mod:`gavision.solvers.gp3p`, the octic of Nistér & Stewénius 2007),
scores them by the pixel reprojection error in each point's own camera (MSAC, the
generic RANSAC of :mod:`gavision.robust`, seeded, exact stopping rule, honest significance
test), and refines with Levenberg-Marquardt on the rotor manifold over all cameras
(R <- exp(d theta) R, a left rotation by the rotation vector d theta; robust Cauchy loss by
IRLS). A rig whose cameras share one centre is an ordinary central camera and is solved by
the same equations.

Unknown focal length. :func:`estimate_absolute_pose_focal` solves for (R, t, f) with square
pixels and a known principal point (PoseLib's p4pf setting):

    u_i ~= f (x_i / z_i, y_i / z_i) + pp,   (x_i, y_i, z_i) = R X_i R~ + t.

Samples: the minimal four-point P4Pf (:mod:`gavision.solvers.p4pf`; Larsson, Kukelova,
Oskarsson & Astrom, ICCV 2017, the problem of Bujnak, Kukelova & Pajdla, CVPR 2008): up to
eight (R, t, fx, fy) from three quadrics, of which the candidate of least aspect error
|fx / fy - 1| with the sample in front is the hypothesis. Without RANSAC the normalised DLT
(Hartley & Zisserman, 2nd ed., section 7.1) fits all points (at least six): the 3 x 4
projection matrix, whose left 3 x 3 block is f-scaled rows of R (rows 1 and 2 scaled by f,
row 3 by 1, up to a common scale); f is the ratio of the row norms and R, t follow by the
SVD projection onto SO(3). A planar scene (points on a plane, detected on the whole set;
P4Pf is singular there) uses the four-point homography
H ~ K [r1 r2 t] instead, f^2 from the orthogonality r1 . r2 = 0 (or |r1| = |r2| when that
is ill-conditioned; Zhang 2000, with one unknown). LM then refines (R, t, f).

Covariance. Every result carries ``covariance`` (..., 6, 6) over (d theta, d t) of the
reported pose: the rotation perturbed on the left (R <- exp(d theta) R, d theta in
radians), the translation in the scene's units, from sigma^2 (J^T W J)^-1 at the optimum,
sigma^2 = sum w r^2 / (2 n - p) the residual variance (p parameters; 6, or 7 with the
focal). The focal result also has ``focal_variance`` (the focal's marginal variance).

Native path. On numpy (and CPU torch without gradients) input each estimator is one C++
call per problem (``cpp/include/gavision/generalized_ransac.h`` with ``gp3p.h``, and
``focal_ransac.h``, through the one RANSAC template ``ransac.h``): input checks, rays, the
minimal solver, MSAC with the counter-based sampler (the same samples as the reference),
LO, the final LM, statuses, rmse and covariance. The numpy code below is the reference and
oracle (``GAVISION_NATIVE=off`` / ``set_native_enabled(False)``, or a PROSAC sampler); the
two agree to tolerance (tests/test_generalized_native.py): same statuses and inlier sets,
poses to ~1e-8 on clean data. Departures of the native minimal solvers, both polished
afterwards: gP3P and P4Pf take the real roots of their octics by Sturm bisection (the
reference's companion-matrix eigenvalues also keep nearly real complex pairs), and the DLT
null spaces of minimal samples come from elimination (the same spaces as the reference's
SVD; the planar four-point sample's exactly, and the six-point fit drops its last
equation). Results come back as numpy (no gradients through these
estimators yet).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property
from typing import Any

import numpy as np

from .camera import Camera, as_camera, param_block
from .errors import DTypeError, OptionError, ShapeError
from .kernels.dispatch import native_for
from .kernels.rotor import matrix_to_rotor, rotor_to_matrix
from .kernels.rotvec import rotvec_to_matrix
from .losses import check_loss, robust_cost, robust_weights
from .pose import Pose
from .results import FocalPoseEstimate, GeneralizedAbsolutePoseEstimate, RansacReport
from .robust.core import ransac as _ransac
from .robust.options import RansacOptions, as_ransac_options
from .rotor import Rotor
from .solvers.gp3p import MAX_SOLUTIONS, gp3p
from .solvers.p4pf import p4pf_best
from .status import Status
from .validation import check_int

__all__ = [
    "Rig",
    "as_rig",
    "estimate_generalized_absolute_pose",
    "estimate_absolute_pose_focal",
    "absolute_pose_covariance",
]

_DEFAULT_THRESHOLD = 12.0  # px, as COLMAP / PoseLib
_RIGID_TOL = 1e-6


# ------------------------------------------------------------------------------ the rig
@dataclass(frozen=True, eq=False)
class Rig:
    """A multi-camera rig: cameras and their cam_from_rig poses.

    Attributes:
        cameras: tuple of :class:`Camera` (C of them).
        cam_from_rig: :class:`Pose` of shape (C,): x_cam = R_j x_rig R_j~ + t_j.

    Build one from ``(camera, cam_from_rig)`` pairs with :meth:`from_pairs` (camera in any
    form :func:`as_camera` accepts, e.g. a 3x3 K; cam_from_rig a :class:`Pose`, a
    ``pycolmap.Rigid3d`` or a 4x4 / 3x4 rigid matrix).

    Example:
        >>> import numpy as np, gavision as gv
        >>> K = np.array([[500.0, 0, 320], [0, 500, 240], [0, 0, 1]])
        >>> T = np.eye(4); T[0, 3] = -0.5          # second camera 0.5 to the right
        >>> rig = gv.Rig.from_pairs([(K, np.eye(4)), (K, T)])
        >>> rig.num_cameras, (rig.centers[1] + 0.0).tolist()
        (2, [0.5, 0.0, 0.0])
    """

    cameras: tuple[Camera, ...]
    cam_from_rig: Pose

    @classmethod
    def from_pairs(cls, pairs: Sequence[tuple[Any, Any]]) -> Rig:
        if isinstance(pairs, Rig):
            return pairs
        try:
            items = list(pairs)
        except TypeError:
            raise DTypeError(f"rig: expected a sequence of (camera, cam_from_rig) pairs, got {type(pairs).__name__}") from None
        if not items:
            raise ShapeError("rig: expected at least one (camera, cam_from_rig) pair, got none")
        cams, rots, ts = [], [], []
        for j, item in enumerate(items):
            if not (isinstance(item, (tuple, list)) and len(item) == 2):
                raise ShapeError(f"rig[{j}]: expected a (camera, cam_from_rig) pair")
            cam = as_camera(item[0])
            pose = _as_pose(item[1], f"rig[{j}].cam_from_rig")
            cams.append(cam)
            rots.append(np.asarray(pose.rotor.components, dtype=np.float64))
            ts.append(np.asarray(pose.translation, dtype=np.float64))
        return cls(tuple(cams), Pose(Rotor(np.stack(rots)), np.stack(ts)))

    @property
    def num_cameras(self) -> int:
        return len(self.cameras)

    @property
    def centers(self) -> np.ndarray:
        """(C, 3) camera centres in the rig frame, -R_j~ t_j R_j."""
        return np.asarray(self.cam_from_rig.center)

    def _matrices(self) -> tuple[np.ndarray, np.ndarray]:
        return (np.asarray(rotor_to_matrix(np.asarray(self.cam_from_rig.rotor.components))),
                np.asarray(self.cam_from_rig.translation, dtype=np.float64))

    @cached_property
    def _native_blocks(self) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """(params (C, 13), cam_from_rig rotors (C, 4), translations (C, 3)) for the native
        kernels, built once per rig; None (the reference path) when a camera's block is not
        the 13-number one (thin-prism / tilt cameras: 26 numbers, not in the rig kernel)."""
        blocks = [param_block(c) for c in self.cameras]
        if any(b is None or b.shape != (13,) for b in blocks):
            return None
        return (np.ascontiguousarray(np.stack([b for b in blocks if b is not None]), dtype=np.float64),
                np.ascontiguousarray(np.asarray(self.cam_from_rig.rotor.components, dtype=np.float64)),
                np.ascontiguousarray(np.asarray(self.cam_from_rig.translation, dtype=np.float64)))


def as_rig(rig: Any) -> Rig:
    """A :class:`Rig` from a Rig or a sequence of ``(camera, cam_from_rig)`` pairs."""
    return rig if isinstance(rig, Rig) else Rig.from_pairs(rig)


def _as_pose(x: Any, name: str) -> Pose:
    if isinstance(x, Pose):
        if x.shape != ():
            raise ShapeError(f"{name}: expected one pose, got a batch of shape {x.shape}")
        return x
    if hasattr(x, "rotation") and hasattr(x, "translation"):
        return Pose.from_pycolmap(x)
    try:
        m = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError):
        raise DTypeError(f"{name}: expected a Pose, a pycolmap.Rigid3d or a 4x4 matrix, got {type(x).__name__}") from None
    if m.shape not in ((4, 4), (3, 4)):
        raise ShapeError(f"{name}: expected a 4x4 or 3x4 rigid matrix, got shape {m.shape}")
    if not np.all(np.isfinite(m)):
        raise ShapeError(f"{name}: contains NaN or infinity")
    M = m[:3, :3]
    if (np.abs(M @ M.T - np.eye(3)).max() > _RIGID_TOL or np.linalg.det(M) <= 0
            or (m.shape == (4, 4) and np.abs(m[3] - [0, 0, 0, 1]).max() > _RIGID_TOL)):
        raise ShapeError(f"{name}: not a rigid transform (its 3x3 block must be a rotation, last row [0, 0, 0, 1])")
    return Pose.from_matrix(m)


# ------------------------------------------------------------------------------ helpers
def _np_float(x: Any, name: str, tail: tuple[int, ...], check: bool = True) -> np.ndarray:
    """float64 C-contiguous (N, *tail) array; ``check`` False leaves the finiteness test
    to the native call (which reports it by a flag: no numpy pass over the points)."""
    if hasattr(x, "detach") and hasattr(x, "cpu"):
        x = x.detach().cpu().numpy()
    a = np.asarray(x)
    if a.dtype.kind not in "fiu" or a.dtype == np.float16:
        raise DTypeError(f"{name}: expected a float32/float64 (or integer) array, got dtype {a.dtype}")
    if a.ndim != len(tail) + 1 or tuple(a.shape[1:]) != tail:
        want = "(N, " + ", ".join(map(str, tail)) + ")"
        raise ShapeError(f"{name}: expected shape {want}, got {a.shape}")
    a = np.ascontiguousarray(a, dtype=np.float64)
    if check and not np.all(np.isfinite(a)):
        raise ShapeError(f"{name}: contains NaN or infinity")
    return a


def _options(ransac: Any) -> RansacOptions | None:
    """The one ``ransac=`` rule (:func:`gavision.robust.options.as_ransac_options`)."""
    opts = as_ransac_options(ransac)
    if opts is not None and not isinstance(opts, RansacOptions):
        raise OptionError(f"ransac: expected None, True, a RansacOptions or a mapping, got {type(ransac).__name__}")
    return opts


def _skew_neg(v: np.ndarray) -> np.ndarray:
    """-[v]x (..., 3, 3): d(exp(w) v)/dw at w = 0."""
    z = np.zeros(v.shape[:-1])
    x, y, w = v[..., 0], v[..., 1], v[..., 2]
    return -np.stack([np.stack([z, -w, y], -1), np.stack([w, z, -x], -1), np.stack([-y, x, z], -1)], -2)


def _covariance(H: np.ndarray, ss: np.ndarray, n: np.ndarray, p: int) -> np.ndarray:
    """sigma^2 H^-1 with sigma^2 = ss / (2 n - p); zeros where undefined."""
    dof = 2.0 * n - p
    ok = (dof > 0) & np.all(np.isfinite(H), (-1, -2)) & (np.linalg.cond(H) < 1e14)
    Hs = np.where(ok[..., None, None], H, np.eye(H.shape[-1]))
    cov = np.linalg.inv(Hs) * (ss / np.where(dof > 0, dof, 1.0))[..., None, None]
    return np.where(ok[..., None, None], cov, 0.0)


# ------------------------------------------------------------------------------ rig model
class _RigModel:
    """Per-point rig data: camera index, cam_from_rig matrices, projection with Jacobian."""

    def __init__(self, rig: Rig, cam_idx: np.ndarray) -> None:
        self.rig = rig
        self.idx = cam_idx
        Rj, tj = rig._matrices()
        self.Rj = Rj[cam_idx]  # (N, 3, 3)
        self.tj = tj[cam_idx]  # (N, 3)
        self.groups = [(c, np.nonzero(cam_idx == c)[0]) for c in range(rig.num_cameras)]
        self.groups = [(c, g) for c, g in self.groups if g.size]
        self.pinhole = all(not rig.cameras[c].is_distorted for c, _ in self.groups)
        K = np.stack([np.asarray(rig.cameras[c].K, dtype=np.float64) for c in cam_idx]) if len(cam_idx) else np.zeros((0, 3, 3))
        self.f = np.stack([K[:, 0, 0], K[:, 1, 1]], -1)
        self.pp = K[:, :2, 2]
        self.skew = K[:, 0, 1]

    def project(self, x_rig: np.ndarray, jacobian: bool = False):
        """Pixels (..., N, 2) of rig-frame points (..., N, 3), inf behind the camera;
        with ``jacobian`` also d pixel / d x_rig (..., N, 2, 3)."""
        xc = np.einsum("nij,...nj->...ni", self.Rj, x_rig) + self.tj
        front = xc[..., 2] > 0
        if self.pinhole:
            z = np.where(front, xc[..., 2], 1.0)
            xn = xc[..., 0] / z
            yn = xc[..., 1] / z
            u = np.stack([self.f[:, 0] * xn + self.skew * yn + self.pp[:, 0], self.f[:, 1] * yn + self.pp[:, 1]], -1)
            if jacobian:
                iz = 1.0 / z
                zero = np.zeros_like(xn)
                Jn = np.stack([np.stack([iz, zero, -xn * iz], -1), np.stack([zero, iz, -yn * iz], -1)], -2)
                A = np.stack([np.stack([self.f[:, 0], self.skew], -1), np.stack([np.zeros_like(self.skew), self.f[:, 1]], -1)], -2)
                Jc = np.einsum("nab,...nbc->...nac", A, Jn)
        else:
            u = np.empty(xc.shape[:-1] + (2,))
            Jc = np.empty(xc.shape[:-1] + (2, 3))
            for c, g in self.groups:
                sub = xc[..., g, :]
                zsafe = np.where(sub[..., 2:] > 0, sub, np.concatenate([sub[..., :2], np.ones_like(sub[..., 2:])], -1))
                if jacobian:
                    pu, J = self.rig.cameras[c].project(zsafe, jacobian=True)
                    Jc[..., g, :, :] = np.asarray(J)
                else:
                    pu = self.rig.cameras[c].project(zsafe)
                u[..., g, :] = np.asarray(pu)
        u = np.where(front[..., None], u, np.inf)
        if jacobian:
            J = np.einsum("...nac,ncd->...nad", Jc, self.Rj)
            return u, J, front
        return u

    def bearings(self, pixels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Ray origins and unit directions (N, 3) in the rig frame of the pixels."""
        y = np.empty(pixels.shape[:-1] + (3,))
        for c, g in self.groups:
            y[g] = np.asarray(self.rig.cameras[c].unproject(pixels[g]))
        d = np.einsum("nji,nj->ni", self.Rj, y)  # R_j^T y
        o = -np.einsum("nji,nj->ni", self.Rj, self.tj)
        return o, d


class _GeneralizedEstimator:
    """The generic RANSAC's Estimator for gP3P (refits and refinement: l2 LM on the inliers). ``data = (X (A, N, 3),)`` (world points;
    the pixels, rays and cameras are fixed per point); models are (R (.., 3, 3), t (.., 3))."""

    sample_size = 3
    max_candidates = MAX_SOLUTIONS
    default_threshold = _DEFAULT_THRESHOLD

    def __init__(self, model: _RigModel, u: np.ndarray, o: np.ndarray, d: np.ndarray) -> None:
        self.m, self.u, self.o, self.d = model, u, o, d

    def solve(self, data, idx):
        i = np.asarray(idx)  # (A, H, 3)
        X = np.take_along_axis(data[0][:, None], i[..., None], axis=2)  # (A, H, 3, 3)
        comps, t, valid = gp3p(self.o[i], self.d[i], X)
        return (np.asarray(rotor_to_matrix(comps)), t), valid

    def residuals(self, data, models):
        R, t = models  # (A, M, 3, 3), (A, M, 3)
        xr = np.einsum("amij,anj->amni", R, data[0]) + t[..., None, :]
        e = self.m.project(xr) - self.u
        r = np.sqrt(np.sum(e * e, -1))
        return np.where(np.isfinite(r), r, np.inf)

    def refit(self, data, weights, model):
        R, t = model
        return _lm_rig(self.m, data[0], self.u, np.asarray(weights), R, t, "l2", 1.0, 10)[:2]

    def refine(self, data, weights, model):
        R, t = model
        return _lm_rig(self.m, data[0], self.u, np.asarray(weights), R, t, "l2", 1.0, 100)[:2]

    def break_correspondences(self, data, perm):
        return (np.take_along_axis(data[0], np.asarray(perm)[..., None], axis=1),)


# ------------------------------------------------------------------------------ LM
def _lm(residual_jacobian, update, state, weights, loss, scale, iterations, p, block=1):
    """Levenberg-Marquardt with IRLS robust weights, batched over the leading axis.

    ``residual_jacobian(state) -> (r (B, M), J (B, M, p))``; ``update(state, delta) ->
    state``. The loss acts on the squared norm s of each ``block`` of consecutive residuals
    (2: a point's pixel error, Ceres' residual block; 1: each residual): IRLS steps with
    the weights rho'(s), accepted when sum w rho(s) does not increase. Returns (state,
    final r, final J, converged (B,), iterations (B,)).
    """
    r, J = residual_jacobian(state)
    B = r.shape[0]

    def cost_of(rr, ww):
        # the robust cost sum ww rho(s) over the blocks (each of a block's rows carries
        # rho / block), on which steps are accepted; the IRLS weights rho'(s)
        sq = rr * rr
        sq_block = sq if block == 1 else np.repeat(sq.reshape(sq.shape[0], -1, block).sum(-1), block, axis=-1)
        w = ww * robust_weights(sq_block, loss, scale)
        rho = sq if loss == "l2" else robust_cost(sq_block, loss, scale) / block
        return np.sum(np.where(ww > 0, ww * rho, 0.0), -1), w

    cost, w = cost_of(r, weights)
    lam = np.full(B, 1e-4)
    conv = np.zeros(B, bool)
    its = np.zeros(B, np.int64)
    for _ in range(iterations):
        act = ~conv
        if not np.any(act):
            break
        Wr = np.where(weights > 0, w * r, 0.0)
        Jw = J * np.where(weights > 0, w, 0.0)[..., None]
        H = np.einsum("bmi,bmj->bij", Jw, J)
        g = np.einsum("bmi,bm->bi", J, Wr)
        Hd = H + lam[:, None, None] * (np.eye(p) * np.maximum(np.diagonal(H, axis1=-2, axis2=-1), 1e-12)[:, None, :])
        ok = np.all(np.isfinite(Hd), (-1, -2))
        delta = -np.linalg.solve(np.where(ok[:, None, None], Hd, np.eye(p)), g[..., None])[..., 0]
        delta = np.where((ok & act)[:, None], delta, 0.0)
        trial = update(state, delta)
        r2, J2 = residual_jacobian(trial)
        c2, w2 = cost_of(r2, weights)
        better = act & np.isfinite(c2) & (c2 <= cost)
        rel = (cost - c2) / np.maximum(cost, 1e-300)
        state = tuple(np.where(better.reshape((B,) + (1,) * (a.ndim - 1)), a2, a) for a, a2 in zip(state, trial))
        r = np.where(better[:, None], r2, r)
        J = np.where(better[:, None, None], J2, J)
        w = np.where(better[:, None], w2, w)
        newcost = np.where(better, c2, cost)
        small = np.max(np.abs(delta), -1) < 1e-12 * (1 + np.max(np.abs(np.concatenate([a.reshape(B, -1) for a in state], -1)), -1))
        conv |= act & ((better & (rel < 1e-12)) | small | (~better & (lam > 1e8)))
        lam = np.where(better, np.maximum(lam / 10, 1e-12), lam * 10)
        its += act
        cost = newcost
    return state, r, J, w, conv, its


def _lm_rig(m: _RigModel, X, u, weights, R, t, loss, scale, iterations):
    """LM for rig_from_world over (d theta, d t); batch (..., ) of models."""
    shp = R.shape[:-2]
    Rb = R.reshape((-1, 3, 3))
    tb = t.reshape((-1, 3))
    wb = np.broadcast_to(weights, shp + (X.shape[-2],)).reshape((-1, X.shape[-2]))

    Xb = np.broadcast_to(X, (Rb.shape[0],) + X.shape[-2:]) if X.ndim == 2 else X.reshape((-1,) + X.shape[-2:])

    def rj(state):
        Rs, ts = state
        RX = np.einsum("bij,bnj->bni", Rs, Xb)
        px, Jp, front = m.project(RX + ts[:, None, :], jacobian=True)
        e = px - u  # (B, N, 2)
        Jth = np.einsum("bnac,bncd->bnad", Jp, _skew_neg(RX))
        Jfull = np.concatenate([Jth, Jp], -1)  # (B, N, 2, 6)
        e = np.where(front[..., None], e, 0.0)
        Jfull = np.where(front[..., None, None], Jfull, 0.0)
        return e.reshape(e.shape[0], -1), Jfull.reshape(e.shape[0], -1, 6)

    def upd(state, delta):
        Rs, ts = state
        return (rotvec_to_matrix(delta[:, :3]) @ Rs, ts + delta[:, 3:])

    w2 = np.repeat(wb, 2, axis=-1)
    # the loss on each point's squared pixel error (generalized_ransac.h evaluate)
    (Rn, tn), r, J, w, conv, its = _lm(rj, upd, (Rb, tb), w2, loss, scale, iterations, 6, block=2)
    return Rn.reshape(R.shape), tn.reshape(t.shape), r, J, w, conv, its


# ------------------------------------------------------------------------------ generalized
def estimate_generalized_absolute_pose(
    points2d: Any,
    camera_index: Any,
    points3d: Any,
    rig: Any,
    *,
    ransac: Any = None,
    refine: bool = True,
    loss: str | None = None,
    loss_scale: float = 1.0,
    max_iterations: int = 100,
) -> GeneralizedAbsolutePoseEstimate:
    """Pose of a multi-camera rig (rig_from_world) from 2D-3D correspondences.

    Solves u_i ~= pi_{c(i)}(R_{c(i)} (R X_i R~ + t) R_{c(i)}~ + t_{c(i)}) for (R, t):
    generalized P3P (:func:`gavision.solvers.gp3p.gp3p`) hypotheses, MSAC RANSAC with
    ``ransac=`` (threshold in pixels, default 12 px), then Levenberg-Marquardt over all
    cameras with the robust ``loss`` (default Cauchy, 1 px, on the inliers).

    Args:
        points2d: (N, 2) pixels, each in the image of its camera.
        camera_index: (N,) ints in [0, C): which camera saw point i.
        points3d: (N, 3) world points (world units).
        rig: a :class:`Rig` or a sequence of ``(camera, cam_from_rig)`` pairs.
        ransac: None (every point is an inlier: least squares from the best gP3P
            candidate of spread triplets), True or a :class:`RansacOptions`.
        refine: run the final LM (default True).
        loss, loss_scale: robust loss of the final LM ("l2", "huber", "cauchy"; scale in
            pixels), rho(|e_i|^2) on each point's squared pixel error (one weight for
            both components, as Ceres' loss on COLMAP's two-row residual block); default
            "l2", on the inliers with ``ransac=`` (the maximum-likelihood
            pose for Gaussian pixel noise once the outliers are out; a Cauchy 1 px loss
            at 1 px noise gave 1.4x the rotation error in benchmarks/rig_focal.py).
        max_iterations: LM iterations.

    Returns:
        :class:`GeneralizedAbsolutePoseEstimate`: ``rotor`` / ``translation``
        rig_from_world (x_rig = R X R~ + t), ``reprojection_rmse`` (px, inliers),
        ``inliers``, ``success`` / ``status`` per the failure model, ``covariance``
        (6, 6) over (d theta, d t), ``ransac_report`` with ``ransac=``.
        Fewer than 4 distinct usable points, collinear world points: DEGENERATE /
        INSUFFICIENT_WEIGHT; no support: TOO_FEW_INLIERS; never NaN.

    Raises:
        ShapeError: malformed arrays, mismatched N, camera index out of range, a
            non-rigid cam_from_rig. DTypeError: non-numeric input. OptionError: bad options.

    Example (two cameras, exact data):
        >>> import numpy as np, gavision as gv
        >>> K = np.array([[500.0, 0, 320], [0, 500, 240], [0, 0, 1]])
        >>> T = np.eye(4); T[0, 3] = -0.5
        >>> rig = gv.Rig.from_pairs([(K, np.eye(4)), (K, T)])
        >>> rng = np.random.default_rng(0)
        >>> X = rng.uniform(-1, 1, (40, 3)) + [0, 0, 6]
        >>> idx = np.arange(40) % 2
        >>> u = rig.cameras[0].project(X - rig.centers[idx])   # cam_from_rig here is a pure shift
        >>> est = gv.estimate_generalized_absolute_pose(u, idx, X, rig, ransac=True)
        >>> bool(est.success), float(np.abs(est.translation).max()) < 1e-8
        (True, True)
    """
    r = as_rig(rig)
    opts = _options(ransac)
    loss = loss if loss is not None else "l2"
    scale = check_loss(loss, loss_scale)
    iters = check_int("max_iterations", max_iterations, lo=0)
    blocks = r._native_blocks
    nat = native_for(np.zeros(1)) if blocks is not None and (opts is None or opts.sampler == "uniform") else None
    u = _np_float(points2d, "points2d", (2,), check=nat is None)
    X = _np_float(points3d, "points3d", (3,), check=nat is None)
    ci = np.asarray(camera_index.detach().cpu().numpy() if hasattr(camera_index, "detach") else camera_index)
    if ci.dtype.kind not in "iu":
        raise DTypeError(f"camera_index: expected integers, got dtype {ci.dtype}")
    if ci.shape != (u.shape[0],):
        raise ShapeError(f"camera_index: expected shape ({u.shape[0]},) (one per point), got {ci.shape}")
    if X.shape[0] != u.shape[0]:
        raise ShapeError(f"points3d: numbers of points differ ({X.shape[0]} vs {u.shape[0]} in points2d)")
    if nat is not None and blocks is not None:
        return _rig_native(nat, blocks, u, np.ascontiguousarray(ci, dtype=np.int64), X, r, opts, refine, loss,
                           scale, iters)
    if ci.size and (ci.min() < 0 or ci.max() >= r.num_cameras):
        raise ShapeError(f"camera_index: values must lie in [0, {r.num_cameras}), got [{ci.min()}, {ci.max()}]")
    n = u.shape[0]
    m = _RigModel(r, ci.astype(np.int64))
    o, d = m.bearings(u)
    est = _GeneralizedEstimator(m, u, o, d)
    report = None
    status = Status.OK
    if n < 3 or _collinear(X):
        return _rig_failure(n, Status.INSUFFICIENT_WEIGHT if n < 4 else Status.DEGENERATE, report)
    if opts is not None:
        tau = opts.threshold if opts.threshold is not None else _DEFAULT_THRESHOLD
        res = _ransac(est, (X[None],), opts.replace(threshold=tau))
        report = _scalar_report(res.report)
        inl = np.asarray(res.inliers)[0]
        R0, t0 = (np.asarray(res.model[0])[0], np.asarray(res.model[1])[0]) if res.model is not None else (np.eye(3), np.zeros(3))
        ok = bool(np.asarray(res.success).reshape(-1)[0])
        if not ok:
            status = Status(int(np.asarray(res.status).reshape(-1)[0]))
        w = inl.astype(np.float64)
    else:
        tau = np.inf
        R0, t0 = _best_triplet(est, X, n)
        w = np.ones(n)
        if R0 is None:
            return _rig_failure(n, Status.DEGENERATE, report)
    if refine and status == Status.OK and iters > 0:
        Rn, tn, _, _, _, conv, its = _lm_rig(m, X, u, w, R0[None], t0[None], loss, scale, iters)
        Rf, tf = Rn[0], tn[0]
        if np.all(np.isfinite(Rf)) and np.all(np.isfinite(tf)):
            if opts is not None:
                e = est.residuals((X[None],), (Rf[None, None], tf[None, None]))[0, 0]
                if np.sum(e <= tau) >= np.sum(w > 0):
                    R0, t0, w = Rf, tf, (e <= tau).astype(np.float64)
            else:
                R0, t0 = Rf, tf
    return _rig_result(m, est, X, u, R0, t0, w, status, report)


_LOSS_CODES = {"l2": 0, "huber": 1, "cauchy": 2}  # cpp/include/gavision/pnp_lm.h Loss


def _native_report(ran: bool, score: float, chance: float, n_lo: int, its: int, refined: bool) -> RansacReport | None:
    """The RANSAC report of a native call (None where RANSAC did not run)."""
    if not ran:
        return None
    return RansacReport(np.asarray(score), np.asarray(chance), np.asarray(n_lo, dtype=np.int64),
                        np.asarray(its, dtype=np.int64), refined=np.asarray(bool(refined)))


def _native_ransac_args(opts: RansacOptions | None) -> tuple:
    """The RansacOptions fields of the native rig / focal calls (cpp/bind/generalized.cpp)."""
    o = opts if opts is not None else RansacOptions()
    tau = o.threshold if o.threshold is not None else _DEFAULT_THRESHOLD
    return (opts is not None, float(tau), float(o.confidence), int(o.min_iterations), int(o.max_iterations),
            int(o.seed), int(o.problem_offset), o.score == "msac", bool(o.local_optimization),
            int(o.local_optimization_iterations), -1 if o.min_inliers is None else int(o.min_inliers),
            float(o.significance), int(o.hypotheses_per_round), int(o.max_round_elements))


def _rig_native(nat: Any, blocks: tuple[np.ndarray, np.ndarray, np.ndarray], u: np.ndarray, ci: np.ndarray, X: np.ndarray, rig: Rig,
                opts: RansacOptions | None, refine: bool, loss: str, scale: float,
                iters: int) -> GeneralizedAbsolutePoseEstimate:
    """The whole call for one problem in C++ (cpp/include/gavision/generalized_ransac.h)."""
    params, rot, trans = blocks
    (flags, comps, t, rmse, status, its, w, inl, k, cov, score, chance, n_lo, refined, ran) = nat.rig_estimate(
        u, ci, X, params, rot, trans, *_native_ransac_args(opts), bool(refine), _LOSS_CODES[loss], float(scale),
        int(iters))
    if flags:
        if flags & 1:
            raise ShapeError("points2d: contains NaN or infinity")
        if flags & 2:
            raise ShapeError("points3d: contains NaN or infinity")
        raise ShapeError(f"camera_index: values must lie in [0, {rig.num_cameras}), got [{ci.min()}, {ci.max()}]")
    report = _native_report(ran, score, chance, n_lo, its, refined)
    return GeneralizedAbsolutePoseEstimate(
        Rotor._unit(comps), t, np.asarray(rmse), np.asarray(status == 0), np.asarray(status),
        np.asarray(its if ran else 0), w, inl, np.asarray(k), ransac_report=report, covariance=cov)


def _scalar_report(rep: RansacReport) -> RansacReport:
    """The core's report of one problem (fields of shape (1,)) with scalar fields."""
    def one(x: Any) -> np.ndarray:
        return np.asarray(x).reshape(())

    return RansacReport(one(rep.score), one(rep.chance_rate), one(rep.num_local_optimization_steps),
                        one(rep.num_iterations), refined=None if rep.refined is None else one(rep.refined))


def _collinear(X: np.ndarray) -> bool:
    c = X - X.mean(0)
    s = np.linalg.svd(c, compute_uv=False)
    return not (s.size >= 2 and s[1] > 1e-10 * max(s[0], 1e-300))


def _best_triplet(est: _GeneralizedEstimator, X: np.ndarray, n: int):
    """The gP3P candidate of spread triplets with the lowest squared-pixel cost on all points."""
    k = min(n, 12)
    pick = np.unique(np.linspace(0, n - 1, k).round().astype(np.int64))
    trip = np.array([c for c in _triples(len(pick))], dtype=np.int64)
    idx = pick[trip][None]  # (1, T, 3)
    (R, t), valid = est.solve((X[None],), idx)
    R = R.reshape((1, -1, 3, 3))
    t = t.reshape((1, -1, 3))
    valid = valid.reshape((1, -1))
    e = est.residuals((X[None],), (R, t))[0]  # (M, N)
    cost = np.sum(np.minimum(e, 1e6) ** 2, -1)
    cost = np.where(valid[0], cost, np.inf)
    if not np.any(np.isfinite(cost)):
        return None, None
    b = int(np.argmin(cost))
    return R[0, b], t[0, b]


def _triples(k: int):
    for a in range(k):
        for b in range(a + 1, k):
            for c in range(b + 1, k):
                yield (a, b, c)


def _rig_failure(n: int, status: Status, report) -> GeneralizedAbsolutePoseEstimate:
    return GeneralizedAbsolutePoseEstimate(
        Rotor.identity(), np.zeros(3), np.asarray(np.inf), np.asarray(False), np.asarray(int(status)),
        np.asarray(0), np.zeros(n), np.zeros(n, bool), np.asarray(0), ransac_report=report,
        covariance=np.zeros((6, 6)))


def _rig_result(m, est, X, u, R, t, w, status, report) -> GeneralizedAbsolutePoseEstimate:
    e = est.residuals((X[None],), (R[None, None], t[None, None]))[0, 0]
    inl = (w > 0) & np.isfinite(e)
    k = int(inl.sum())
    if status == Status.OK and k < 4:
        status = Status.TOO_FEW_INLIERS if report is not None else Status.DEGENERATE
    behind = ~np.isfinite(e) & (w > 0)
    if status == Status.OK and behind.sum() * 2 > (w > 0).sum():
        status = Status.BEHIND_CAMERA
    rmse = float(np.sqrt(np.sum(np.where(inl, e, 0.0) ** 2) / max(k, 1))) if k else math.inf
    # covariance at the reported pose (l2 on the inliers)
    _, _, rr, J, _, _, _ = _lm_rig(m, X, u, inl.astype(np.float64), R[None], t[None], "l2", 1.0, 0)
    w2 = np.repeat(inl.astype(np.float64), 2)
    H = np.einsum("bmi,bmj->bij", J * w2[None, :, None], J)
    ss = np.sum(w2 * rr[0] ** 2)
    cov = _covariance(H, np.asarray(ss)[None], np.asarray(k)[None], 6)[0]
    ok = status == Status.OK and np.all(np.isfinite(R)) and np.all(np.isfinite(t))
    if not ok:
        R, t = np.eye(3), np.zeros(3)
        cov = np.zeros((6, 6))
        if status == Status.OK:
            status = Status.NON_FINITE
    comps = np.asarray(matrix_to_rotor(R))
    comps = np.where(comps[:1] < 0, -comps, comps)
    return GeneralizedAbsolutePoseEstimate(
        Rotor._unit(comps), t, np.asarray(rmse if np.isfinite(rmse) else np.inf), np.asarray(ok),
        np.asarray(int(status)), np.asarray(report.num_iterations if report is not None else 0),
        np.where(inl, w, 0.0), inl, np.asarray(k), ransac_report=report, covariance=cov)


# ------------------------------------------------------------------------------ focal
def estimate_absolute_pose_focal(
    points2d: Any,
    points3d: Any,
    principal_point: Any,
    *,
    ransac: Any = None,
    refine: bool = True,
    loss: str | None = None,
    loss_scale: float = 1.0,
    max_iterations: int = 100,
) -> FocalPoseEstimate:
    """Camera pose and focal length (square pixels, known principal point) from 2D-3D points.

    Solves u_i ~= f (x_i / z_i, y_i / z_i) + pp with (x_i, y_i, z_i) = R X_i R~ + t
    (cam_from_world) for (R, t, f): hypotheses from four points (the minimal P4Pf,
    :mod:`gavision.solvers.p4pf`; non-planar scenes) or the four-point homography with f
    from r1 . r2 = 0 (planar scenes), MSAC RANSAC with
    ``ransac=`` (pixels, default 12 px), then LM on (rotor, t, log f) with ``loss``
    (default "l2", on the inliers with ``ransac=``).

    Args:
        points2d: (N, 2) pixels. points3d: (N, 3) world points.
        principal_point: (2,) pixels (cx, cy).
        ransac, refine, loss, loss_scale, max_iterations: as
            :func:`estimate_generalized_absolute_pose`.

    Returns:
        :class:`FocalPoseEstimate`: the pose fields of :class:`AbsolutePoseEstimate`,
        ``focal`` (pixels), ``covariance`` (6, 6) of the pose over (d theta, d t) and
        ``focal_variance``. Too few points (N < 6, or 4 on a plane), collinear points, a
        plane seen edge-on or a focal that is not positive: ``success=False`` with
        DEGENERATE / INSUFFICIENT_WEIGHT; never NaN.

    Example:
        >>> import numpy as np, gavision as gv
        >>> rng = np.random.default_rng(1)
        >>> X = rng.uniform(-1, 1, (30, 3)) + [0, 0, 5]
        >>> u = 800.0 * X[:, :2] / X[:, 2:] + [320, 240]
        >>> est = gv.estimate_absolute_pose_focal(u, X, [320, 240])
        >>> bool(est.success), round(float(est.focal), 6)
        (True, 800.0)
    """
    opts = _options(ransac)
    loss = loss if loss is not None else "l2"
    scale = check_loss(loss, loss_scale)
    iters = check_int("max_iterations", max_iterations, lo=0)
    nat = native_for(np.zeros(1)) if opts is None or opts.sampler == "uniform" else None
    u = _np_float(points2d, "points2d", (2,), check=nat is None)
    X = _np_float(points3d, "points3d", (3,), check=nat is None)
    pp = np.asarray(principal_point, dtype=np.float64).reshape(-1)
    if pp.shape != (2,) or not np.all(np.isfinite(pp)):
        raise ShapeError(f"principal_point: expected 2 finite numbers, got shape {np.shape(principal_point)}")
    if X.shape[0] != u.shape[0]:
        raise ShapeError(f"points3d: numbers of points differ ({X.shape[0]} vs {u.shape[0]} in points2d)")
    if nat is not None:
        return _focal_native(nat, u, X, pp, opts, refine, loss, scale, iters)
    n = u.shape[0]
    xn = u - pp
    planar = _planar(X)
    need = 4 if planar else 6
    if n < need or _collinear(X):
        return _focal_failure(n, Status.INSUFFICIENT_WEIGHT if n < need else Status.DEGENERATE, None)
    est = _FocalEstimator(X, xn, planar)
    report = None
    status = Status.OK
    if opts is not None:
        tau = opts.threshold if opts.threshold is not None else _DEFAULT_THRESHOLD
        res = _ransac(est, (X[None],), opts.replace(threshold=tau))
        report = _scalar_report(res.report)
        inl = np.asarray(res.inliers)[0]
        mdl = tuple(np.asarray(a)[0] for a in res.model)
        if not bool(np.asarray(res.success).reshape(-1)[0]):
            status = Status(int(np.asarray(res.status).reshape(-1)[0]))
        w = inl.astype(np.float64)
    else:
        tau = np.inf
        w = np.ones(n)
        (R, t, f), valid = est.solve((X[None],), np.arange(n)[None, None, :])
        mdl = (R[0, 0, 0], t[0, 0, 0], f[0, 0, 0])
        if not bool(valid[0, 0, 0]):
            return _focal_failure(n, Status.DEGENERATE, None)
    R0, t0, f0 = mdl
    if refine and status == Status.OK and iters > 0:
        Rn, tn, fn, *_ = _lm_focal(X, xn, w, R0[None], t0[None], np.asarray(f0)[None], loss, scale, iters)
        if np.all(np.isfinite(Rn)) and np.all(np.isfinite(tn)) and np.isfinite(fn[0]) and fn[0] > 0:
            if opts is not None:
                e = est.residuals((X[None],), (Rn[None], tn[None], fn[None]))[0, 0]
                if np.sum(e <= tau) >= np.sum(w > 0):
                    R0, t0, f0, w = Rn[0], tn[0], fn[0], (e <= tau).astype(np.float64)
            else:
                R0, t0, f0 = Rn[0], tn[0], fn[0]
    return _focal_result(est, X, xn, R0, t0, float(f0), w, status, report, need)


def _focal_native(nat: Any, u: np.ndarray, X: np.ndarray, pp: np.ndarray, opts: RansacOptions | None,
                  refine: bool, loss: str, scale: float, iters: int) -> FocalPoseEstimate:
    """The whole call for one problem in C++ (cpp/include/gavision/focal_ransac.h)."""
    (flags, comps, t, f, rmse, status, its, w, inl, k, cov, fvar, score, chance, n_lo, refined,
     ran) = nat.focal_estimate(u, X, float(pp[0]), float(pp[1]), *_native_ransac_args(opts), bool(refine),
                               _LOSS_CODES[loss], float(scale), int(iters))
    if flags & 1:
        raise ShapeError("points2d: contains NaN or infinity")
    if flags & 2:
        raise ShapeError("points3d: contains NaN or infinity")
    return FocalPoseEstimate(
        Rotor._unit(comps), t, np.asarray(rmse), np.asarray(status == 0), np.asarray(status),
        np.asarray(its if ran else 0), w, inl, np.asarray(k), ransac_report=_native_report(ran, score, chance, n_lo, its, refined),
        covariance=cov, focal=np.asarray(f), focal_variance=np.asarray(fvar))


def _planar(X: np.ndarray) -> bool:
    c = X - X.mean(0)
    s = np.linalg.svd(c, compute_uv=False)
    return bool(s.size == 3 and s[2] <= 1e-9 * max(s[0], 1e-300))


def _normalise2(x: np.ndarray):
    """Similarity T (..., 3, 3) with mean 0 and mean distance sqrt(2) (Hartley)."""
    m = x.mean(-2, keepdims=True)
    dist = np.mean(np.linalg.norm(x - m, axis=-1), -1)
    s = np.sqrt(2.0) / np.maximum(dist, 1e-300)
    T = np.zeros(x.shape[:-2] + (3, 3))
    T[..., 0, 0] = s
    T[..., 1, 1] = s
    T[..., :2, 2] = -s[..., None] * m[..., 0, :]
    T[..., 2, 2] = 1.0
    return T


def _normalise3(X: np.ndarray):
    m = X.mean(-2, keepdims=True)
    dist = np.mean(np.linalg.norm(X - m, axis=-1), -1)
    s = np.sqrt(3.0) / np.maximum(dist, 1e-300)
    T = np.zeros(X.shape[:-2] + (4, 4))
    for k in range(3):
        T[..., k, k] = s
        T[..., k, 3] = -s * m[..., 0, k]
    T[..., 3, 3] = 1.0
    return T


def _hom(x: np.ndarray) -> np.ndarray:
    return np.concatenate([x, np.ones(x.shape[:-1] + (1,))], -1)


def _project_so3(M: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Nearest rotation (..., 3, 3) and the mean singular value."""
    U, S, Vt = np.linalg.svd(M)
    d = np.sign(np.linalg.det(U @ Vt))
    D = np.ones(M.shape[:-2] + (3,))
    D[..., 2] = d
    return (U * D[..., None, :]) @ Vt, S.mean(-1)


def _dlt_null_space(X: np.ndarray, x: np.ndarray, k: int):
    """The normalised DLT (..., 2 n, 12) of n points: the right singular vectors of its k
    smallest singular values as projections P (..., k, 3, 4) in the input coordinates
    (x centred pixels, P X ~ x), P = Tx^-1 Pn TX."""
    Tx = _normalise2(x)
    TX = _normalise3(X)
    xh = np.einsum("...ij,...nj->...ni", Tx, _hom(x))
    Xh = np.einsum("...ij,...nj->...ni", TX, _hom(X))
    z = np.zeros_like(Xh)
    rows1 = np.concatenate([Xh, z, -xh[..., 0:1] * Xh], -1)
    rows2 = np.concatenate([z, Xh, -xh[..., 1:2] * Xh], -1)
    A = np.concatenate([rows1, rows2], -2)
    _, _, Vt = np.linalg.svd(A)  # (..., 12, 12)
    Pn = Vt[..., 12 - k:, :].reshape(A.shape[:-2] + (k, 3, 4))
    return np.linalg.solve(Tx[..., None, :, :], Pn) @ TX[..., None, :, :]


def _focal_from_projection(P: np.ndarray):
    """(R, t, f, valid) from P (..., 3, 4) ~ diag(f, f, 1) [R | t] (centred pixels)."""
    M = P[..., :3, :3]
    # rows: f r1, f r2, r3 times a common scale c
    n1 = np.linalg.norm(M[..., 0, :], axis=-1)
    n2 = np.linalg.norm(M[..., 1, :], axis=-1)
    n3 = np.linalg.norm(M[..., 2, :], axis=-1)
    f = 0.5 * (n1 + n2) / np.maximum(n3, 1e-300)
    c = n3
    sign = np.where(np.linalg.det(M) < 0, -1.0, 1.0)
    Kinv = np.stack([1 / f, 1 / f, np.ones_like(f)], -1)
    Mr = M * Kinv[..., :, None] * (sign / np.maximum(c, 1e-300))[..., None, None]
    R, sv = _project_so3(Mr)
    t = P[..., :3, 3] * Kinv * (sign / np.maximum(c, 1e-300))[..., None] / np.maximum(sv, 1e-300)[..., None]
    valid = np.isfinite(f) & (f > 0) & np.all(np.isfinite(R), (-1, -2)) & np.all(np.isfinite(t), -1)
    return R, t, f, valid


def _focal_from_dlt(X: np.ndarray, x: np.ndarray):
    """(R, t, f, valid) from the normalised DLT on (..., n >= 6) non-planar points; x centred pixels."""
    return _focal_from_projection(_dlt_null_space(X, x, 1)[..., 0, :, :])


def _focal_from_homography(X: np.ndarray, x: np.ndarray, frame: np.ndarray, origin: np.ndarray):
    """(R, t, f, valid) for planar points: H ~ K [r1 r2 t] in the plane's frame."""
    P2 = np.einsum("ij,...nj->...ni", frame[:2], X - origin)  # plane coordinates
    Tx = _normalise2(x)
    TP = _normalise2(P2)
    xh = np.einsum("...ij,...nj->...ni", Tx, _hom(x))
    ph = np.einsum("...ij,...nj->...ni", TP, _hom(P2))
    z = np.zeros_like(ph)
    rows1 = np.concatenate([ph, z, -xh[..., 0:1] * ph], -1)
    rows2 = np.concatenate([z, ph, -xh[..., 1:2] * ph], -1)
    A = np.concatenate([rows1, rows2], -2)
    _, _, Vt = np.linalg.svd(A)
    Hn = Vt[..., -1, :].reshape(A.shape[:-2] + (3, 3))
    H = np.linalg.solve(Tx, Hn) @ TP
    h1, h2 = H[..., :, 0], H[..., :, 1]
    # K^-1 h = c r: (h1x h2x + h1y h2y) / f^2 + h1z h2z = 0 ;  |r1| = |r2|
    num = -(h1[..., 0] * h2[..., 0] + h1[..., 1] * h2[..., 1])
    den = h1[..., 2] * h2[..., 2]
    f2a = num / np.where(np.abs(den) > 1e-300, den, 1e-300)
    num2 = (h2[..., 0] ** 2 + h2[..., 1] ** 2) - (h1[..., 0] ** 2 + h1[..., 1] ** 2)
    den2 = h1[..., 2] ** 2 - h2[..., 2] ** 2
    f2b = num2 / np.where(np.abs(den2) > 1e-300, den2, 1e-300)
    wa = np.abs(den) / np.maximum(np.abs(den) + np.abs(den2), 1e-300)
    f2 = np.where((f2a > 0) & (wa >= 0.5), f2a, np.where(f2b > 0, f2b, f2a))
    f = np.sqrt(np.maximum(f2, 0.0))
    fs = np.where(f2 > 0, f, 1.0)  # safe where invalid (f2 <= 0): no overflow, result unused
    Kinv = np.stack([1 / fs, 1 / fs, np.ones_like(f)], -1)
    r1 = h1 * Kinv
    r2 = h2 * Kinv
    c = 0.5 * (np.linalg.norm(r1, axis=-1) + np.linalg.norm(r2, axis=-1))
    tt = H[..., :, 2] * Kinv / np.maximum(c, 1e-300)[..., None]
    sign = np.where(tt[..., 2] < 0, -1.0, 1.0)
    r1 = r1 * (sign / np.maximum(c, 1e-300))[..., None]
    r2 = r2 * (sign / np.maximum(c, 1e-300))[..., None]
    tt = tt * sign[..., None]
    Rp, _ = _project_so3(np.stack([r1, r2, np.cross(r1, r2)], -1))  # cam_from_plane
    # X = origin + frame^T [p; 0]: R_cw = Rp frame, t = tt - R_cw origin
    Rcw = Rp @ frame
    t = tt - np.einsum("...ij,j->...i", Rcw, origin)
    valid = (f2 > 0) & np.isfinite(f) & np.all(np.isfinite(Rcw), (-1, -2)) & np.all(np.isfinite(t), -1)
    return Rcw, t, f, valid


class _FocalEstimator:
    """RANSAC Estimator for (R, t, f): the minimal P4Pf (:func:`gavision.solvers.p4pf.p4pf_best`),
    or the four-point homography on a plane.
    ``data = (X (A, N, 3),)``; the centred pixels are fixed per point."""

    max_candidates = 1
    default_threshold = _DEFAULT_THRESHOLD

    def __init__(self, X: np.ndarray, x: np.ndarray, planar: bool) -> None:
        self.x, self.planar = x, planar
        self.sample_size = 4
        if planar:
            c = X - X.mean(0)
            _, _, Vt = np.linalg.svd(c)
            frame = Vt.copy()
            if np.linalg.det(frame) < 0:
                frame[2] = -frame[2]
            self.frame, self.origin = frame, X.mean(0)

    def solve(self, data, idx):
        i = np.asarray(idx)
        X = np.take_along_axis(data[0][:, None], i[..., None], axis=2)
        if self.planar:
            R, t, f, v = _focal_from_homography(X, self.x[i], self.frame, self.origin)
        else:
            # minimal samples: P4Pf; all points (the call without RANSAC): the DLT, as in C++
            R, t, f, v = p4pf_best(self.x[i], X) if i.shape[-1] == 4 else _focal_from_dlt(X, self.x[i])
        return (R[..., None, :, :], t[..., None, :], f[..., None]), v[..., None]

    def residuals(self, data, models):
        R, t, f = models
        xc = np.einsum("...ij,...nj->...ni", R, data[0][:, None]) + t[..., None, :]
        front = xc[..., 2] > 0
        z = np.where(front, xc[..., 2], 1.0)
        e = f[..., None, None] * xc[..., :2] / z[..., None] - self.x
        r = np.sqrt(np.sum(e * e, -1))
        return np.where(front & np.isfinite(r), r, np.inf)

    def refit(self, data, weights, model):
        R, t, f = model
        return _lm_focal(data[0], self.x, np.asarray(weights), R, t, f, "l2", 1.0, 10)[:3]

    def refine(self, data, weights, model):
        R, t, f = model
        return _lm_focal(data[0], self.x, np.asarray(weights), R, t, f, "l2", 1.0, 100)[:3]

    def break_correspondences(self, data, perm):
        return (np.take_along_axis(data[0], np.asarray(perm)[..., None], axis=1),)


def _lm_focal(X, x, weights, R, t, f, loss, scale, iterations):
    """LM over (d theta, d t, d log f) on u - pp = f (x / z, y / z)."""
    shp = R.shape[:-2]
    Rb, tb, fb = R.reshape((-1, 3, 3)), t.reshape((-1, 3)), np.asarray(f, dtype=np.float64).reshape((-1,))
    wb = np.broadcast_to(weights, shp + (X.shape[-2],)).reshape((-1, X.shape[-2]))
    Xb = np.broadcast_to(X, (Rb.shape[0],) + X.shape[-2:]) if X.ndim == 2 else X.reshape((-1,) + X.shape[-2:])

    def rj(state):
        Rs, ts, fs = state
        RX = np.einsum("bij,bnj->bni", Rs, Xb)
        xc = RX + ts[:, None, :]
        front = xc[..., 2] > 0
        z = np.where(front, xc[..., 2], 1.0)
        xn, yn = xc[..., 0] / z, xc[..., 1] / z
        fz = fs[:, None] / z
        e = np.stack([fs[:, None] * xn - x[..., 0], fs[:, None] * yn - x[..., 1]], -1)
        zero = np.zeros_like(xn)
        Jp = np.stack([np.stack([fz, zero, -fz * xn], -1), np.stack([zero, fz, -fz * yn], -1)], -2)
        Jth = np.einsum("bnac,bncd->bnad", Jp, _skew_neg(RX))
        Jf = np.stack([fs[:, None] * xn, fs[:, None] * yn], -1)[..., None]  # d/d log f
        J = np.concatenate([Jth, Jp, Jf], -1)
        e = np.where(front[..., None], e, 0.0)
        J = np.where(front[..., None, None], J, 0.0)
        return e.reshape(e.shape[0], -1), J.reshape(e.shape[0], -1, 7)

    def upd(state, delta):
        Rs, ts, fs = state
        return (rotvec_to_matrix(delta[:, :3]) @ Rs, ts + delta[:, 3:6], fs * np.exp(delta[:, 6]))

    w2 = np.repeat(wb, 2, axis=-1)
    (Rn, tn, fn), r, J, w, conv, its = _lm(rj, upd, (Rb, tb, fb), w2, loss, scale, iterations, 7)
    return Rn.reshape(R.shape), tn.reshape(t.shape), fn.reshape(np.shape(f)), r, J, conv, its


def _focal_failure(n: int, status: Status, report) -> FocalPoseEstimate:
    return FocalPoseEstimate(
        Rotor.identity(), np.zeros(3), np.asarray(np.inf), np.asarray(False), np.asarray(int(status)),
        np.asarray(0), np.zeros(n), np.zeros(n, bool), np.asarray(0), ransac_report=report,
        covariance=np.zeros((6, 6)), focal=np.asarray(0.0), focal_variance=np.asarray(0.0))


def _focal_result(est, X, x, R, t, f, w, status, report, need) -> FocalPoseEstimate:
    e = est.residuals((X[None],), (R[None, None], t[None, None], np.asarray(f)[None, None]))[0, 0]
    inl = (w > 0) & np.isfinite(e)
    k = int(inl.sum())
    if status == Status.OK and k < need:
        status = Status.TOO_FEW_INLIERS if report is not None else Status.DEGENERATE
    if status == Status.OK and not (np.isfinite(f) and f > 0):
        status = Status.DEGENERATE
    rmse = float(np.sqrt(np.sum(np.where(inl, e, 0.0) ** 2) / max(k, 1))) if k else math.inf
    _, _, _, rr, J, _, _ = _lm_focal(X, x, inl.astype(np.float64), R[None], t[None], np.asarray([f]), "l2", 1.0, 0)
    w2 = np.repeat(inl.astype(np.float64), 2)
    H = np.einsum("bmi,bmj->bij", J * w2[None, :, None], J)
    ss = np.sum(w2 * rr[0] ** 2)
    cov7 = _covariance(H, np.asarray(ss)[None], np.asarray(k)[None], 7)[0]
    ok = status == Status.OK and np.all(np.isfinite(R)) and np.all(np.isfinite(t))
    if not ok:
        R, t, f = np.eye(3), np.zeros(3), 0.0
        cov7 = np.zeros((7, 7))
        if status == Status.OK:
            status = Status.NON_FINITE
    comps = np.asarray(matrix_to_rotor(R))
    comps = np.where(comps[:1] < 0, -comps, comps)
    return FocalPoseEstimate(
        Rotor._unit(comps), t, np.asarray(rmse if np.isfinite(rmse) else np.inf), np.asarray(ok),
        np.asarray(int(status)), np.asarray(report.num_iterations if report is not None else 0),
        np.where(inl, w, 0.0), inl, np.asarray(k), ransac_report=report,
        covariance=cov7[:6, :6], focal=np.asarray(f), focal_variance=np.asarray(cov7[6, 6] * f * f))


# ------------------------------------------------------------------------------ covariance
def absolute_pose_covariance(points2d: Any, points3d: Any, camera: Any, pose: Any,
                             weights: Any = None) -> np.ndarray:
    """Covariance (6, 6) of a cam_from_world pose over (d theta, d t), from its data.

    sigma^2 (J^T W J)^-1 at ``pose`` (the rotation perturbed on the left, R <- exp(d theta)
    R, d theta in radians; the translation in world units), J the Jacobian of the pixel
    residuals pi(R X_i R~ + t) - u_i, W the weights (default all ones; zero excludes a
    point, e.g. an outlier), sigma^2 = sum w r^2 / (2 n - 6). The convention of
    :attr:`GeneralizedAbsolutePoseEstimate.covariance`; zeros where undefined (fewer than
    four weighted points, a singular J^T W J).

    Args:
        points2d: (N, 2) pixels. points3d: (N, 3) world points.
        camera: anything :func:`gavision.as_camera` takes.
        pose: a :class:`~gavision.Pose`, or an estimate with ``rotor`` / ``translation``.
        weights: optional (N,) non-negative weights (an estimate's ``inliers`` or ``weights``).

    Example:
        >>> import numpy as np, gavision as gv
        >>> rng = np.random.default_rng(0)
        >>> X = rng.uniform(-1, 1, (50, 3)) + [0, 0, 5]
        >>> K = np.array([[600.0, 0, 320], [0, 600, 240], [0, 0, 1]])
        >>> u = 600 * X[:, :2] / X[:, 2:] + [320, 240] + rng.normal(0, 1, (50, 2))
        >>> est = gv.estimate_absolute_pose(u, X, K)
        >>> C = gv.absolute_pose_covariance(u, X, K, est)
        >>> C.shape, bool(np.all(np.linalg.eigvalsh(C) > 0))
        ((6, 6), True)
    """
    u = _np_float(points2d, "points2d", (2,))
    X = _np_float(points3d, "points3d", (3,))
    if X.shape[0] != u.shape[0]:
        raise ShapeError(f"points3d: numbers of points differ ({X.shape[0]} vs {u.shape[0]} in points2d)")
    p = pose if isinstance(pose, Pose) else Pose.from_estimate(pose)
    if p.shape != ():
        raise ShapeError(f"pose: expected one pose, got a batch of shape {p.shape}")
    w = np.ones(u.shape[0]) if weights is None else np.asarray(weights, dtype=np.float64).reshape(-1)
    if w.shape != (u.shape[0],) or not np.all(np.isfinite(w)) or np.any(w < 0):
        raise ShapeError(f"weights: expected {u.shape[0]} finite non-negative values, got shape {np.shape(weights)}")
    rig = Rig.from_pairs([(camera, np.eye(4))])
    m = _RigModel(rig, np.zeros(u.shape[0], np.int64))
    R = np.asarray(rotor_to_matrix(np.asarray(p.rotor.components, dtype=np.float64)))
    t = np.asarray(p.translation, dtype=np.float64)
    _, _, r, J, _, _, _ = _lm_rig(m, X, u, w, R[None], t[None], "l2", 1.0, 0)
    w2 = np.repeat(w, 2)
    H = np.einsum("bmi,bmj->bij", J * w2[None, :, None], J)
    ss = np.sum(w2 * r[0] ** 2)
    k = int(np.sum(w > 0))
    return _covariance(H, np.asarray(ss)[None], np.asarray(k)[None], 6)[0]
