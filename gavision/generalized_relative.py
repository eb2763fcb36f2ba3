"""Generalized relative pose: the motion of a camera rig between two positions.

Problem. A rig (cameras j with cam_from_rig (A_j, a_j), centres c_j = -A_j~ a_j in the rig
frame) is seen at two positions; match k relates pixel u1_k of camera i(k) at position 1
to pixel u2_k of camera j(k) at position 2 (i(k) = j(k) or not). The unknown is
rig2_from_rig1 (R, t), X_rig2 = R X_rig1 R~ + t, with t in the rig's metric units.

Plücker-line (generalized epipolar) constraint. With x1, x2 the normalised image points
(z = 1) in their cameras, u1 = A_i~ x1 and u2 = A_j~ x2 the ray directions in the rig frames,
and b = R c_i + t - c_j, the two rays meet iff

    e = u2 . (b x R u1) = x2^T E_c x1 = 0,   E_c = [t_c]x R_c,
    R_c = A_j R A_i~,  t_c = A_j b  (cam2_from_cam1 of the two cameras).

The residual is the Sampson error of E_c, in pixels:

    r = s e / sqrt(|P l1|^2 + |P l2|^2),  l2 = A_j (b x R u1),  l1 = A_i R~ (u2 x b),

P keeping the first two components and s the mean focal of the two cameras (PoseLib's
``GeneralizedRelativePoseEstimator`` scores the same error per camera pair).

Method (PoseLib's, Larsson et al.). A minimal sample is five matches of one camera pair
(i, j) and one match of another pair. The five rays of pair (i, j) leave c_i / c_j, so the
five-point solver (:mod:`gavision.solvers.essential5`) on the rig-frame directions gives R
and the unit direction t5 of b: t = a + gamma t5 with a = c_j - R c_i. The sixth match
(i', j') fixes gamma in closed form: with w = u2' x R u1' (orthogonal to both rays),
w . (R c_i' + a + gamma t5 - c_j') = 0, so

    gamma = w . (c_j' - R c_i' - a) / (w . t5),

kept when gamma > 0 (the five points in front, the sign the five-point cheirality chose).
The samples come from :class:`_PairSampler` (counter-based, seeded: the pair with
probability proportional to its matches, five of its matches, one of the other matches).
MSAC (the generic RANSAC core of :mod:`gavision.robust`, exact stopping rule with the
six-point hypergeometric, the chance test against re-paired matches) with PoseLib's LO
(the matches within sqrt(5) tau, truncated loss at tau, Gauss-Newton / LM steps with the
inliers re-selected each step). The truncated cost has several basins near the optimum
(the scale comes from one sixth match) that a hypothesis's raw score ranks poorly, so LO
also starts from the 8 best raw hypotheses among RANSAC's samples (:func:`_multistart`,
the same seeded samples), keeping the lowest MSAC cost. Then Levenberg-Marquardt on
rotor x translation, R <- exp(d theta) R, t <- t + d t, over the inliers (the analytic
Jacobian of r), re-selecting them until the set is stable. On the CPU (numpy input, a
rig of 13-number camera blocks) the whole call is one native call
(``cpp/include/gavision/generalized_relative.h``, ``genrel_estimate``); this module is
the reference (native kernels off), the two agree to tolerance
(``tests/test_generalized_relative_native.py``).

Scale. t is metric when the rays are not all through one point per rig position. A rig
whose used cameras share one centre in both positions is a central camera (the scale is
unobservable whatever the pairs: use :func:`gavision.estimate_relative_pose`); matches of a
single camera pair and, with same-camera matches only, a pure translation leave it
unobservable too. These give ``success=False`` with ``Status.DEGENERATE`` and a zero
translation: the central rig, the single pair and a pair-less sample set are detected
before RANSAC (identity rotor); a scale-free refinement after it (rotor and inliers of
the estimate still reported).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from .errors import DTypeError, ShapeError
from .generalized import (_LOSS_CODES, Rig, _covariance, _lm, _native_report, _np_float, _options, _scalar_report,
                          as_rig)
from .kernels import tuning
from .kernels.dispatch import native_for
from .kernels.rotor import matrix_to_rotor
from .kernels.rotvec import rotvec_to_matrix
from .losses import check_loss
from .results import GeneralizedRelativePoseEstimate, RansacReport
from .robust.core import _ransac
from .robust.options import RansacOptions
from .robust.sampling import _draw_distinct, _uniform
from .rotor import Rotor
from .solvers.essential5 import MAX_SOLUTIONS, relative_pose_five_point
from .status import Status
from .validation import check_int

__all__ = ["estimate_generalized_relative_pose", "pairwise_matches_to_arrays"]

_SAMPLE = 6
_STREAM = 25  # hash stream of the pair sampler (distinct from the uniform sampler's 0)


# ------------------------------------------------------------------------------ inputs
def pairwise_matches_to_arrays(matches: Sequence[Any]) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """PoseLib's per-camera-pair matches as the flat arrays of the estimator.

    Args:
        matches: a sequence of ``(cam_index1, cam_index2, points2d_1 (n, 2),
            points2d_2 (n, 2))`` tuples or ``poselib.PairwiseMatches`` (``cam_id1``,
            ``cam_id2``, ``x1``, ``x2``).

    Returns:
        ``(points2d_1 (N, 2), camera_index_1 (N,), points2d_2 (N, 2), camera_index_2 (N,))``,
        the pairs concatenated in order.

    Example:
        >>> import numpy as np, gavision as gv
        >>> p1, c1, p2, c2 = gv.pairwise_matches_to_arrays([(0, 1, np.zeros((2, 2)), np.ones((2, 2)))])
        >>> p1.shape, c1.tolist(), c2.tolist()
        ((2, 2), [0, 0], [1, 1])
    """
    try:
        items = list(matches)
    except TypeError:
        raise DTypeError(f"matches: expected a sequence of pairwise matches, got {type(matches).__name__}") from None
    p1, c1, p2, c2 = [], [], [], []
    for k, m in enumerate(items):
        if hasattr(m, "cam_id1") and hasattr(m, "x1"):
            i, j, x1, x2 = m.cam_id1, m.cam_id2, m.x1, m.x2
        elif isinstance(m, (tuple, list)) and len(m) == 4:
            i, j, x1, x2 = m
        else:
            raise ShapeError(f"matches[{k}]: expected (cam_index1, cam_index2, points2d_1, points2d_2)")
        a = _np_float(np.asarray(x1, dtype=np.float64).reshape(-1, 2) if np.size(x1) == 0 else x1,
                      f"matches[{k}].points2d_1", (2,))
        b = _np_float(np.asarray(x2, dtype=np.float64).reshape(-1, 2) if np.size(x2) == 0 else x2,
                      f"matches[{k}].points2d_2", (2,))
        if a.shape != b.shape:
            raise ShapeError(f"matches[{k}]: points2d_1 and points2d_2 differ in length ({a.shape[0]} vs {b.shape[0]})")
        for name, v in (("cam_index1", i), ("cam_index2", j)):
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
                raise DTypeError(f"matches[{k}].{name}: expected an integer, got {type(v).__name__}")
        p1.append(a)
        p2.append(b)
        c1.append(np.full(a.shape[0], int(i), np.int64))
        c2.append(np.full(a.shape[0], int(j), np.int64))
    if not items:
        return np.zeros((0, 2)), np.zeros(0, np.int64), np.zeros((0, 2)), np.zeros(0, np.int64)
    return np.concatenate(p1), np.concatenate(c1), np.concatenate(p2), np.concatenate(c2)


def _camera_index(ci: Any, n: int, rig: Rig, name: str) -> np.ndarray:
    a = np.asarray(ci.detach().cpu().numpy() if hasattr(ci, "detach") else ci)
    if a.dtype.kind not in "iu":
        raise DTypeError(f"{name}: expected integers, got dtype {a.dtype}")
    if a.shape != (n,):
        raise ShapeError(f"{name}: expected shape ({n},) (one per match), got {a.shape}")
    if a.size and (a.min() < 0 or a.max() >= rig.num_cameras):
        raise ShapeError(f"{name}: values must lie in [0, {rig.num_cameras}), got [{a.min()}, {a.max()}]")
    return a.astype(np.int64)


def _rays(rig: Rig, ci: np.ndarray, pixels: np.ndarray):
    """Per match: rig-frame direction u = A~ x (x the z = 1 normalised point), camera
    centre c (rig frame), the cam_from_rig rotation A (N, 3, 3) and the mean focal (N,)."""
    Rj, tj = rig._matrices()
    y = np.empty(pixels.shape[:-1] + (3,))
    for c in np.unique(ci):
        g = np.nonzero(ci == c)[0]
        y[g] = np.asarray(rig.cameras[c].unproject(pixels[g]))
    z = y[:, 2:3]
    x = y / np.where(z > 0, z, np.nan)
    A = Rj[ci]
    centres = -np.einsum("nji,nj->ni", Rj, tj)
    foc = np.array([0.5 * (float(cam.K[0, 0]) + float(cam.K[1, 1])) for cam in rig.cameras])
    return np.einsum("nji,nj->ni", A, x), centres[ci], A, foc[ci]


# ------------------------------------------------------------------------------ residual
def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a x b over the last axis (broadcast); np.cross's axis handling costs more here."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], -1)


def _sampson(R, t, view1, view2, jac: bool = False):
    """Pixel Sampson errors r (..., N) of rig2_from_rig1 (R (..., 3, 3), t (..., 3));
    ``view1 = (u1, c1, A1, s)`` (N, ...) and ``view2 = (u2, c2, A2)`` broadcastable to
    (..., N, ...). With ``jac`` also dr / d(d theta, d t) (..., N, 6)."""
    u1, c1, A1, s = view1
    u2, c2, A2 = view2
    Rb = R[..., None, :, :]
    p = (Rb @ c1[..., None])[..., 0]  # R c1
    v = (Rb @ u1[..., None])[..., 0]  # R u1
    b = p + t[..., None, :] - c2
    n = _cross(b, v)
    m = _cross(u2, b)
    Rtm = (np.swapaxes(Rb, -1, -2) @ m[..., None])[..., 0]
    P1, P2 = A1[..., :2, :], A2[..., :2, :]
    l1 = (P1 @ Rtm[..., None])[..., 0]
    l2 = (P2 @ n[..., None])[..., 0]
    e = np.sum(u2 * n, -1)
    D = np.sum(l1 * l1, -1) + np.sum(l2 * l2, -1)
    with np.errstate(all="ignore"):
        sq = np.sqrt(D)
        r = s * e / sq
    if not jac:
        return r
    cols = []
    eye = np.eye(3)
    for k in range(6):
        if k < 3:
            w = eye[k]
            db = _cross(w, p)
            dv = _cross(w, v)
            dRtm = (np.swapaxes(Rb, -1, -2) @ (_cross(u2, db) - _cross(w, m))[..., None])[..., 0]
            dn = _cross(db, v) + _cross(b, dv)
        else:
            db = np.broadcast_to(eye[k - 3], b.shape)
            dRtm = (np.swapaxes(Rb, -1, -2) @ _cross(u2, db)[..., None])[..., 0]
            dn = _cross(db, v)
        de = np.sum(u2 * dn, -1)
        dD = 2.0 * (np.sum(l1 * (P1 @ dRtm[..., None])[..., 0], -1) + np.sum(l2 * (P2 @ dn[..., None])[..., 0], -1))
        with np.errstate(all="ignore"):
            cols.append(s * (de / sq - 0.5 * e * dD / (sq * D)))
    return r, np.stack(cols, -1)


def _lm_rel(view1, view2, weights, R, t, loss, scale, iterations):
    """LM for rig2_from_rig1 over (d theta, d t) on sum w rho(r^2); R (B, 3, 3), t (B, 3)."""
    def rj(state):
        Rs, ts = state
        r, J = _sampson(Rs, ts, view1, view2, jac=True)
        ok = np.isfinite(r) & np.all(np.isfinite(J), -1)
        return np.where(ok, r, 0.0), np.where(ok[..., None], J, 0.0)

    def upd(state, delta):
        Rs, ts = state
        return (rotvec_to_matrix(delta[:, :3]) @ Rs, ts + delta[:, 3:])

    w = np.broadcast_to(weights, (R.shape[0], weights.shape[-1]))
    return _lm(rj, upd, (R, t), w, loss, scale, iterations, 6)


# ------------------------------------------------------------------------------ sampler
class _PairSampler:
    """Minimal samples of five matches of one camera pair plus one match of another pair.

    Counter-based (SplitMix64 of (seed, problem, hypothesis, draw), the generator of
    :mod:`gavision.robust.sampling`): seeded, independent of the round size. The pair is
    drawn with probability proportional to its number of matches among the pairs with at
    least five and the sixth match uniformly among the matches of the other pairs."""

    def __init__(self, pair: np.ndarray, seed: int, problem_offset: int = 0) -> None:
        self.seed, self.offset = int(seed), int(problem_offset)
        self.order = np.argsort(pair, kind="stable")
        _, start, count = np.unique(pair[self.order], return_index=True, return_counts=True)
        self.start, self.count = start.astype(np.int64), count.astype(np.int64)
        self.n = pair.shape[0]
        w = np.where((count >= 5) & (self.n - count >= 1), count, 0).astype(np.float64)
        self.cum = np.cumsum(w)

    @property
    def usable(self) -> bool:
        return bool(self.cum.size and self.cum[-1] > 0)

    def prepare(self, valid, num_valid, sample_size, quality, max_iterations) -> None:
        pass

    def draw(self, problems: np.ndarray, hypotheses: np.ndarray) -> np.ndarray:
        u = _uniform(self.seed, _STREAM, (problems.astype(np.int64) + self.offset)[:, None, None],
                     hypotheses[:, :, None], np.arange(7)[None, None, :])
        g = np.searchsorted(self.cum, u[..., 0] * self.cum[-1], side="right")
        g = np.minimum(g, self.cum.size - 1)
        st, cnt = self.start[g], self.count[g]
        five = _draw_distinct(u[..., 1:6], cnt, 5) + st[..., None]
        r = np.floor(u[..., 6] * (self.n - cnt)).astype(np.int64)
        six = np.where(r < st, r, r + cnt)
        pos = np.concatenate([five, six[..., None]], -1)
        return self.order[pos]


# ------------------------------------------------------------------------------ estimator
class _GenRelEstimator:
    """The generic RANSAC's Estimator: ``data = (V2 (A, N, 15),)`` the second view's
    per-match (u2, c2, A2 flattened), re-paired by the chance test; the first view fixed."""

    sample_size = _SAMPLE
    max_candidates = MAX_SOLUTIONS
    default_threshold = 1.0

    def __init__(self, view1, tau: float) -> None:
        self.view1, self.tau = view1, float(tau)
        u1 = view1[0]
        self.d1 = u1 / np.linalg.norm(u1, axis=-1, keepdims=True)

    @staticmethod
    def _view2(v: np.ndarray):
        return v[..., 0:3], v[..., 3:6], v[..., 6:15].reshape(v.shape[:-1] + (3, 3))

    def solve(self, data, idx):
        i = np.asarray(idx)  # (A, H, 6)
        V = np.take_along_axis(data[0][:, None], i[..., None], axis=2)  # (A, H, 6, 15)
        u2, c2, _ = self._view2(V)
        d2 = u2 / np.linalg.norm(u2, axis=-1, keepdims=True)
        d1, c1 = self.d1[i], self.view1[1][i]
        R, t5, valid = relative_pose_five_point(d1[..., :5, :], d2[..., :5, :])  # (A, H, S, ...)
        Rc = lambda x: np.einsum("...sij,...j->...si", R, x)  # noqa: E731
        a = c2[..., None, 0, :] - Rc(c1[..., 0, :])
        w = _cross(d2[..., None, 5, :], Rc(d1[..., 5, :]))
        num = np.sum(w * (c2[..., None, 5, :] - Rc(c1[..., 5, :]) - a), -1)
        den = np.sum(w * t5, -1)
        with np.errstate(all="ignore"):
            gamma = num / den
        valid = valid & np.isfinite(gamma) & (gamma > 0) & (np.abs(den) > 1e-12 * np.linalg.norm(w, axis=-1))
        t = a + np.where(valid, gamma, 0.0)[..., None] * t5
        return (R, np.where(valid[..., None], t, 0.0)), valid

    def squared_residuals(self, data, models):
        R, t = models  # (A, M, 3, 3), (A, M, 3)
        r = _sampson(R, t, self.view1, tuple(x[:, None] for x in self._view2(data[0])))
        r2 = r * r
        return np.where(np.isfinite(r2), r2, np.inf)

    def residuals(self, data, models):
        return np.sqrt(self.squared_residuals(data, models))

    def _fit(self, data, weights, model, iterations):
        """LM from ``model`` over the matches within sqrt(5) tau of it with the truncated
        loss at tau (PoseLib's LO): one Gauss-Newton / LM step, then the inliers
        re-selected, ``iterations`` times. ``weights`` (the core's inlier mask) unused."""
        R, t = model
        v2 = self._view2(data[0])
        Rn, tn = R.copy(), t.copy()
        for a in range(R.shape[0]):  # one problem in practice
            va = tuple(x[a] for x in v2)
            r = _sampson(R[a], t[a], self.view1, va)
            near = np.isfinite(r) & (r * r <= tuning.GENREL_LO_WIDEN * self.tau * self.tau)
            Ra, ta = R[a][None], t[a][None]
            for _ in range(iterations):  # truncated loss: re-select r <= tau every step
                rr = _sampson(Ra[0], ta[0], self.view1, va)
                wa = (near & (rr * rr <= self.tau * self.tau)).astype(np.float64)
                if wa.sum() < _SAMPLE:
                    break
                (Ra, ta), *_ = _lm_rel(self.view1, va, wa[None], Ra, ta, "l2", 1.0, 1)
            Rn[a], tn[a] = Ra[0], ta[0]
        return Rn, tn

    def refit(self, data, weights, model):
        return self._fit(data, weights, model, 10)

    def refine(self, data, weights, model):
        return self._fit(data, weights, model, 25)

    def break_correspondences(self, data, perm):
        return (np.take_along_axis(data[0], np.asarray(perm)[..., None], axis=1),)


# ------------------------------------------------------------------------------ entry point
def estimate_generalized_relative_pose(
    points2d_1: Any,
    camera_index_1: Any,
    points2d_2: Any,
    camera_index_2: Any,
    rig: Any,
    rig2: Any = None,
    *,
    ransac: Any = None,
    refine: bool = True,
    loss: str | None = None,
    loss_scale: float = 1.0,
    max_iterations: int = 100,
) -> GeneralizedRelativePoseEstimate:
    """Motion of a camera rig between two positions (rig2_from_rig1, metric translation).

    Solves u2_k . ((R c_i + t - c_j) x R u1_k) = 0 for every match k (the two rays, in
    the rig frames, meet; :mod:`gavision.generalized_relative`) for (R, t), X_rig2 =
    R X_rig1 R~ + t: 5 + 1 point minimal samples (five matches of one camera pair give
    R and the direction of t by the five-point solver, one match of another pair the
    scale in closed form), MSAC on the pixel Sampson error of each match's camera pair
    (threshold ``ransac.threshold``, default 1 px as PoseLib's ``max_epipolar_error``),
    LO, then Levenberg-Marquardt on rotor x translation over the inliers.

    Args:
        points2d_1: (N, 2) pixels of the matches at position 1, each in the image of its
            camera. camera_index_1: (N,) ints in [0, C): the camera of each.
        points2d_2, camera_index_2: the same at position 2 (cameras of ``rig2``).
        rig: a :class:`~gavision.Rig` or a sequence of ``(camera, cam_from_rig)`` pairs.
        rig2: the rig at position 2 if it differs (default ``rig``).
        ransac: None or True (``RansacOptions()``: the minimal samples need RANSAC
            anyway), a :class:`~gavision.RansacOptions` or a mapping of its fields
            (the sampler is always the pair sampler; ``sampler`` is ignored).
        refine: run the final LM (default True).
        loss, loss_scale: robust loss of the final LM ("l2" default, on the inliers;
            "huber", "cauchy" with the scale in pixels).
        max_iterations: LM iterations.

    Returns:
        :class:`~gavision.GeneralizedRelativePoseEstimate`: ``rotor`` / ``translation``
        rig2_from_rig1, ``cost`` (RMS Sampson px over the inliers), ``inliers``,
        ``covariance`` (6, 6) over (d theta, d t) (R <- exp(d theta) R), ``ransac_report``.
        Fewer than six matches: INSUFFICIENT_WEIGHT; the metric scale unobservable
        (one centre per rig position, a single camera pair, no pair with five matches,
        detected before RANSAC, identity rotor; or a singular / scale-free refinement
        such as a pure translation seen by same-camera matches only, rotor and inliers
        still reported): DEGENERATE with a zero translation; no support:
        TOO_FEW_INLIERS. Never NaN.

    Raises:
        ShapeError: malformed arrays, mismatched N, a camera index out of range, a
            non-rigid cam_from_rig. DTypeError: non-numeric input. OptionError: bad
            options.

    Example (a two-camera rig, exact matches; the scale is metric):
        >>> import numpy as np, gavision as gv
        >>> K = np.array([[500.0, 0, 320], [0, 500, 240], [0, 0, 1]])
        >>> T = np.eye(4); T[0, 3] = -0.5                # camera 1 0.5 to the right
        >>> rig = gv.Rig.from_pairs([(K, np.eye(4)), (K, T)])
        >>> rng = np.random.default_rng(0)
        >>> X = rng.uniform(-2, 2, (60, 3)) + [0, 0, 8]  # rig-1 frame
        >>> motion = gv.Pose(gv.Rotor.from_rotvec([0.0, 0.1, 0.0]), [0.3, 0.0, -0.2])
        >>> X2 = np.asarray(motion.apply(X))
        >>> i, j = np.arange(60) % 2, (np.arange(60) // 2) % 2
        >>> c = rig.centers
        >>> u1 = rig.cameras[0].project(X - c[i]); u2 = rig.cameras[0].project(X2 - c[j])
        >>> est = gv.estimate_generalized_relative_pose(u1, i, u2, j, rig)
        >>> bool(est.success), np.allclose(est.translation, [0.3, 0.0, -0.2], atol=1e-8)
        (True, True)
    """
    r1 = as_rig(rig)
    r2 = r1 if rig2 is None else as_rig(rig2)
    opts = _options(ransac)
    opts = RansacOptions() if opts is None else opts
    loss = loss if loss is not None else "l2"
    lscale = check_loss(loss, loss_scale)
    iters = check_int("max_iterations", max_iterations, lo=0)
    x1 = _np_float(points2d_1, "points2d_1", (2,))
    x2 = _np_float(points2d_2, "points2d_2", (2,))
    if x2.shape[0] != x1.shape[0]:
        raise ShapeError(f"points2d_2: numbers of matches differ ({x2.shape[0]} vs {x1.shape[0]} in points2d_1)")
    n = x1.shape[0]
    ci1 = _camera_index(camera_index_1, n, r1, "camera_index_1")
    ci2 = _camera_index(camera_index_2, n, r2, "camera_index_2")
    tau = float(opts.threshold) if opts.threshold is not None else _GenRelEstimator.default_threshold
    b1, b2 = r1._native_blocks, r2._native_blocks
    nat = native_for(np.zeros(1)) if b1 is not None and b2 is not None else None
    if nat is not None and b1 is not None and b2 is not None and hasattr(nat, "genrel_estimate"):
        return _genrel_native(nat, b1, b2, x1, ci1, x2, ci2, opts, tau, refine, loss, lscale, iters)
    if n < _SAMPLE:
        return _failure(n, Status.INSUFFICIENT_WEIGHT, None, np.eye(3), np.zeros(n, bool))
    u1, c1, A1, f1 = _rays(r1, ci1, x1)
    u2, c2, A2, f2 = _rays(r2, ci2, x2)
    finite = np.all(np.isfinite(u1), -1) & np.all(np.isfinite(u2), -1)
    view1 = (np.where(finite[:, None], u1, 0.0), c1, A1, 0.5 * (f1 + f2))
    V2 = np.concatenate([np.where(finite[:, None], u2, 0.0), c2, A2.reshape(n, 9)], -1)
    pair = ci1 * r2.num_cameras + ci2
    sampler = _PairSampler(pair, opts.seed, opts.problem_offset)
    if not sampler.usable:  # one camera pair, or no pair with five matches: no scale
        return _failure(n, Status.DEGENERATE, None, np.eye(3), np.zeros(n, bool))
    span = _spread(c1) + _spread(c2)
    if span <= tuning.GENREL_CENTRAL_TOL * max(1.0, float(np.abs(c1).max()), float(np.abs(c2).max())):
        # one centre per rig position: a central camera, the scale is unobservable
        return _failure(n, Status.DEGENERATE, None, np.eye(3), np.zeros(n, bool))
    est = _GenRelEstimator(view1, tau)
    res = _ransac(est, (V2[None],), opts.replace(threshold=tau, sampler="uniform"),
                  weights=finite.astype(np.float64)[None], sampler=sampler)
    report = _scalar_report(res.report)
    inl = np.asarray(res.inliers)[0] & finite
    if res.model is None or not bool(np.asarray(res.success).reshape(-1)[0]):
        st = Status(int(np.asarray(res.status).reshape(-1)[0]))
        return _failure(n, st if st != Status.OK else Status.TOO_FEW_INLIERS, report, np.eye(3), inl)
    R0, t0 = np.asarray(res.model[0])[0], np.asarray(res.model[1])[0]
    view2 = est._view2(V2)
    R0, t0 = _multistart(est, sampler, V2, R0, t0, tau, int(report.num_iterations))
    e0 = np.abs(_sampson(R0, t0, view1, view2))
    inl = (e0 <= tau) & finite
    if refine and iters > 0:
        # a robust fit over the widened set (wide basin), then LM on the inliers,
        # re-selecting them at the threshold, until the set is stable
        Rw, tw = est.refine((V2[None],), inl.astype(np.float64)[None], (R0[None], t0[None]))
        if np.all(np.isfinite(Rw)) and np.all(np.isfinite(tw)):
            ew = np.abs(_sampson(Rw[0], tw[0], view1, view2))
            if np.sum((ew <= tau) & finite) >= _SAMPLE:
                R0, t0, inl = Rw[0], tw[0], (ew <= tau) & finite
        for _ in range(tuning.GENREL_FINAL_ROUNDS):
            (Rn, tn), *_ = _lm_rel(view1, view2, inl.astype(np.float64)[None], R0[None], t0[None], loss, lscale,
                                   iters)
            if not (np.all(np.isfinite(Rn)) and np.all(np.isfinite(tn))):
                break
            e = np.abs(_sampson(Rn[0], tn[0], view1, view2))
            new = (e <= tau) & finite
            if new.sum() < _SAMPLE:
                break
            same = bool(np.array_equal(new, inl))
            R0, t0, inl = Rn[0], tn[0], new
            if same:
                break
    return _result(R0, t0, inl, view1, view2, c1, c2, report)


def _genrel_native(nat: Any, b1: tuple, b2: tuple, x1: np.ndarray, ci1: np.ndarray, x2: np.ndarray,
                   ci2: np.ndarray, opts: RansacOptions, tau: float, refine: bool, loss: str, lscale: float,
                   iters: int) -> GeneralizedRelativePoseEstimate:
    """The whole call for one problem in C++ (cpp/include/gavision/generalized_relative.h)."""
    o = opts
    (comps, t, rmse, status, its, w, inl, k, cov, score, chance, n_lo, refined, ran) = nat.genrel_estimate(
        np.ascontiguousarray(x1, dtype=np.float64), np.ascontiguousarray(ci1, dtype=np.int64),
        np.ascontiguousarray(x2, dtype=np.float64), np.ascontiguousarray(ci2, dtype=np.int64), *b1, *b2,
        tau, float(o.confidence), int(o.min_iterations), int(o.max_iterations), int(o.seed),
        int(o.problem_offset), o.score == "msac", bool(o.local_optimization), int(o.local_optimization_iterations),
        -1 if o.min_inliers is None else int(o.min_inliers), float(o.significance), int(o.hypotheses_per_round),
        int(o.max_round_elements), bool(refine), _LOSS_CODES[loss], float(lscale), int(iters),
        float(tuning.GENREL_CENTRAL_TOL), float(tuning.GENREL_MAX_CONDITION), float(tuning.GENREL_MAX_SCALE_STD),
        float(tuning.GENREL_LO_WIDEN), int(tuning.GENREL_FINAL_ROUNDS), int(tuning.GENREL_MULTISTART_SAMPLES),
        int(tuning.GENREL_MULTISTART_TOP))
    report = _native_report(ran, score, chance, n_lo, its, refined)
    ok = status == int(Status.OK)
    return GeneralizedRelativePoseEstimate(
        Rotor._unit(comps), t, np.asarray(rmse if ok else np.inf), np.asarray(ok), np.asarray(status),
        np.asarray(its if ran else 0), w, inl, np.asarray(k), ransac_report=report, covariance=cov)


def _msac(est: _GenRelEstimator, V2: np.ndarray, R: np.ndarray, t: np.ndarray, tau: float) -> np.ndarray:
    """MSAC costs sum min(r^2, tau^2) of models R (M, 3, 3), t (M, 3)."""
    return np.sum(np.minimum(est.squared_residuals((V2[None],), (R[None], t[None]))[0], tau * tau), -1)


def _multistart(est: _GenRelEstimator, sampler: _PairSampler, V2: np.ndarray, R0: np.ndarray, t0: np.ndarray,
                tau: float, num_iterations: int) -> tuple[np.ndarray, np.ndarray]:
    """LO from the best raw hypotheses among RANSAC's samples, kept if it lowers the MSAC
    cost of RANSAC's model.

    The truncated cost of this problem has several basins near the optimum (a noisy
    scale from a single sixth match) and the raw score of a hypothesis ranks them
    poorly, so local optimisation from the one best hypothesis of a round (what the core
    does) often stops in a worse basin than from another good one (PoseLib runs LO on
    every new best instead). The candidates are those of the first min(num_iterations,
    GENREL_MULTISTART_SAMPLES) samples of the same counter-based sampler, i.e. the
    samples RANSAC drew (no new randomness; the native kernel records them instead of
    solving them again): the GENREL_MULTISTART_TOP lowest MSAC costs (stable order),
    each refit (10 LO steps)."""
    h = min(tuning.GENREL_MULTISTART_SAMPLES, int(num_iterations))
    Rs, ts, cs = [], [], []
    for a in range(0, h, 1000):  # chunks bound the memory of the batched solver
        idx = sampler.draw(np.zeros(1, np.int64), np.arange(a, min(h, a + 1000), dtype=np.int64)[None])
        (R, t), valid = est.solve((V2[None],), idx)
        R, t, valid = R.reshape(-1, 3, 3), t.reshape(-1, 3), valid.reshape(-1)
        if np.any(valid):
            Rs.append(R[valid])
            ts.append(t[valid])
            cs.append(_msac(est, V2, R[valid], t[valid], tau))
    if not Rs:
        return R0, t0
    R, t, cost = np.concatenate(Rs), np.concatenate(ts), np.concatenate(cs)
    top = np.argsort(cost, kind="stable")[: tuning.GENREL_MULTISTART_TOP]
    Rl, tl = R[top], t[top]
    ones = np.ones((1, V2.shape[0]))
    for k in range(Rl.shape[0]):
        a, b = est.refit((V2[None],), ones, (Rl[k][None], tl[k][None]))
        Rl[k], tl[k] = a[0], b[0]
    ok = np.all(np.isfinite(Rl), (-1, -2)) & np.all(np.isfinite(tl), -1)
    if not np.any(ok):
        return R0, t0
    Rl, tl = Rl[ok], tl[ok]
    cl = _msac(est, V2, Rl, tl, tau)
    c0 = _msac(est, V2, R0[None], t0[None], tau)[0]
    b = int(np.argmin(cl))
    return (Rl[b], tl[b]) if cl[b] < c0 else (R0, t0)


def _failure(n: int, status: Status, report: RansacReport | None, R: np.ndarray,
             inl: np.ndarray) -> GeneralizedRelativePoseEstimate:
    comps = np.asarray(matrix_to_rotor(R))
    comps = np.where(comps[:1] < 0, -comps, comps)
    return GeneralizedRelativePoseEstimate(
        Rotor._unit(comps), np.zeros(3), np.asarray(np.inf), np.asarray(False), np.asarray(int(status)),
        np.asarray(report.num_iterations if report is not None else 0), inl.astype(np.float64), inl,
        np.asarray(int(inl.sum())), ransac_report=report, covariance=np.zeros((6, 6)))


def _spread(c: np.ndarray) -> float:
    return float(np.max(np.linalg.norm(c - c.mean(0), axis=-1))) if c.size else 0.0


def _result(R, t, inl, view1, view2, c1, c2, report) -> GeneralizedRelativePoseEstimate:
    k = int(inl.sum())
    n = inl.shape[0]
    if k < _SAMPLE:
        return _failure(n, Status.TOO_FEW_INLIERS, report, R, inl)
    r, J = _sampson(R[None], t[None], view1, view2, jac=True)
    r, J = r[0], J[0]
    w = inl.astype(np.float64)
    H = np.einsum("mi,mj->ij", J * w[:, None], J)
    ss = float(np.sum(w * r * r))
    cov = _covariance(H[None], np.asarray(ss)[None], np.asarray(k / 2.0)[None], 6)[0]  # dof = k - 6
    rmse = math.sqrt(ss / k)
    # metric scale: a central rig in both positions, a singular (scale-free) J^T J, or a
    # translation whose standard deviation exceeds the rig's size + the motion
    span = _spread(c1[inl]) + _spread(c2[inl])
    L = float(np.linalg.norm(t)) + span
    Dg = np.array([1.0] * 3 + [L] * 3)
    Hs = H * Dg[:, None] * Dg[None, :]
    with np.errstate(all="ignore"):
        cond = np.linalg.cond(Hs) if np.all(np.isfinite(Hs)) else np.inf
    sd = math.sqrt(max(float(np.max(np.linalg.eigvalsh(cov[3:, 3:]))), 0.0))
    scale_free = (span <= tuning.GENREL_CENTRAL_TOL * max(L, 1e-300) or not np.isfinite(cond)
                  or cond > tuning.GENREL_MAX_CONDITION or sd > tuning.GENREL_MAX_SCALE_STD * L)
    if scale_free:
        return _failure(n, Status.DEGENERATE, report, R, inl)
    if not (np.all(np.isfinite(R)) and np.all(np.isfinite(t)) and np.isfinite(rmse)):
        return _failure(n, Status.NON_FINITE, report, np.eye(3), inl)
    comps = np.asarray(matrix_to_rotor(R))
    comps = np.where(comps[:1] < 0, -comps, comps)
    return GeneralizedRelativePoseEstimate(
        Rotor._unit(comps), t, np.asarray(rmse), np.asarray(True), np.asarray(int(Status.OK)),
        np.asarray(report.num_iterations if report is not None else 0), w, inl, np.asarray(k),
        ransac_report=report, covariance=cov)
