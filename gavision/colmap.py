"""pycolmap-compatible front ends: switch ``pycolmap.estimate_and_refine_absolute_pose`` to
``gavision.colmap.estimate_and_refine_absolute_pose``.

The functions take pycolmap 4.2's argument names and option objects and return its result
types and dict keys, computed by gavision's estimators:

* ``estimate_and_refine_absolute_pose(points2D, points3D, camera, estimation_options=None,
  refinement_options=None)`` -> ``{"cam_from_world", "num_inliers", "inlier_mask"}``;
* ``estimate_absolute_pose`` (no refinement), ``refine_absolute_pose``;
* ``estimate_rigid3d`` / ``estimate_sim3d`` -> the transform, and the ``_robust`` variants
  -> ``{"tgt_from_src", "num_inliers", "inlier_mask"}``.

* ``estimate_relative_pose`` / ``estimate_essential_matrix`` / ``estimate_fundamental_matrix``
  / ``estimate_homography_matrix`` -> pycolmap's dicts (``cam2_from_cam1``, ``E``, ``F``,
  ``H``, ``num_inliers``, ``inlier_mask``); gavision's status-carrying versions are in
  :mod:`gavision.colmap_two_view`.

One return rule for every function: what pycolmap returns, with its keys, in pycolmap's
types (``pycolmap.Rigid3d`` / ``pycolmap.Sim3d``) when pycolmap is installed, else this
module's :class:`Rigid3d` / :class:`Sim3d`: a gavision :class:`~gavision.Pose` /
:class:`~gavision.Similarity` with pycolmap's names as aliases (``rotation`` with ``quat``
and ``matrix()``, ``translation``, ``scale``, ``params``, ``matrix()``, ``inverse()``).
Conventions are COLMAP's: cam_from_world, ``x_cam = R X + t``; ``tgt = s R src + t``;
quaternions xyzw in ``params``.

Failure: like pycolmap, ``None`` (the functions of this module are a compatibility layer;
gavision's own entry points report a per-problem status instead). ``None`` means
gavision's checks failed: degenerate data, too few inliers, support no better than
chance (pycolmap reports success with 4 inliers on pure noise). Correspondences with NaN
or infinite coordinates are excluded and reported as outliers (``inlier_mask`` False).

Cameras: ``pycolmap.Camera``, ``poselib.Camera``, a PoseLib camera dict, a
:class:`gavision.Camera`, a 3x3 K or a ``(K, dist)`` pair (:func:`gavision.as_camera`).
Pixels are in the camera's own convention (COLMAP: the centre of the top-left pixel is
(0.5, 0.5)); the projection formula does not depend on it.

Options (pycolmap objects or dicts with their keys; unknown keys raise ``OptionError``):

* ``AbsolutePoseEstimationOptions.ransac`` / ``RANSACOptions``: ``max_error`` ->
  ``RansacOptions.threshold``, ``confidence``, ``min_num_trials`` / ``max_num_trials`` ->
  ``min_iterations`` / ``max_iterations``, ``random_seed`` -> ``seed`` (-1: 0).
  ``dyn_num_trials_multiplier`` is 3 in gavision's exact stopping rule (as COLMAP's
  default); ``min_inlier_ratio`` and ``num_threads`` have no gavision counterpart and are
  ignored. ``estimate_focal_length=True`` (absolute pose, undistorted cameras) runs
  :func:`gavision.estimate_absolute_pose_focal` at the camera's principal point, writes the
  focal into a ``pycolmap.Camera`` passed in (as pycolmap does) and adds ``"focal_length"``
  to the returned dict.
* ``AbsolutePoseRefinementOptions``: ``max_num_iterations`` -> LM iterations,
  ``loss_function_scale`` -> Cauchy scale (COLMAP's loss), ``gradient_tolerance`` ignored
  (gavision's LM has its own convergence test); ``refine_focal_length`` = True only with
  ``estimate_focal_length`` (LM over pose and focal); ``refine_extra_params`` /
  ``use_position_prior`` = True are refused. ``estimate_and_refine_generalized_absolute_pose``
  honours the same keys (``max_num_iterations`` = 0: the RANSAC pose; Cauchy LM over the
  rig's inliers); its loss acts, as Ceres' does, on each point's squared pixel error (one
  two-row residual block), so the refined poses agree with pycolmap's to ~1e-7 at l2 and
  at Cauchy scales (tests/test_colmap_generalized.py).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

import gavision as gv

from .camera import as_camera
from .errors import OptionError, ShapeError
from .pose import Pose, Similarity
from .rotor import Rotor
from . import colmap_two_view as _two_view

Array = Any

__all__ = [
    "estimate_and_refine_absolute_pose",
    "estimate_absolute_pose",
    "estimate_generalized_absolute_pose",
    "estimate_and_refine_generalized_absolute_pose",
    "estimate_generalized_relative_pose",
    "refine_absolute_pose",
    "estimate_rigid3d",
    "estimate_rigid3d_robust",
    "estimate_sim3d",
    "estimate_sim3d_robust",
    "Rigid3d",
    "Sim3d",
    "Rotation3d",
    "estimate_relative_pose",
    "estimate_essential_matrix",
    "estimate_fundamental_matrix",
    "estimate_homography_matrix",
    "estimate_two_view_geometry",
]

_RANSAC_KEYS = {
    "max_error": None,
    "confidence": 0.99999,
    "min_num_trials": 100,
    "max_num_trials": 10000,
    "random_seed": -1,
    "min_inlier_ratio": 0.1,
    "dyn_num_trials_multiplier": 3.0,
    "num_threads": 1,
}
_REFINE_KEYS = {
    "gradient_tolerance": 1.0,
    "max_num_iterations": 100,
    "loss_function_scale": 1.0,
    "refine_focal_length": False,
    "refine_extra_params": False,
    "print_summary": False,
    "use_position_prior": False,
    "position_prior_in_world": None,
    "position_prior_covariance": None,
}


class Rotation3d(Rotor):
    """A gavision :class:`~gavision.Rotor` that also reads as ``pycolmap.Rotation3d``
    (used when pycolmap is absent): ``quat`` (xyzw), ``matrix()``, ``inverse()``,
    ``angle()``."""

    @property
    def quat(self) -> np.ndarray:
        """Hamilton quaternion, pycolmap's order xyzw (4,)."""
        return np.asarray(self.as_quat(), dtype=np.float64)

    def matrix(self) -> np.ndarray:
        """The (3, 3) rotation matrix."""
        return np.asarray(self.as_matrix(), dtype=np.float64)

    def inverse(self) -> Rotation3d:
        """R^-1 (the reverse rotor)."""
        return Rotation3d(self.inv().components)

    def angle(self) -> float:
        """Rotation angle in radians, in [0, pi]."""
        return float(np.linalg.norm(np.asarray(self.as_rotvec())))


@dataclass(frozen=True, eq=False)
class Rigid3d(Pose):
    """tgt_from_src rigid motion x_tgt = R x_src R~ + t: a gavision :class:`~gavision.Pose`
    with pycolmap's ``Rigid3d`` names (returned when pycolmap is absent).

    ``rotation`` (a :class:`Rotation3d`: ``.quat`` xyzw, ``.matrix()``), ``translation``
    (3,), ``params`` = ``[qx, qy, qz, qw, tx, ty, tz]``, ``matrix()`` = [R | t],
    ``inverse()``; and every :class:`~gavision.Pose` method (``rotor``, ``apply``,
    ``inv``, composition).

    Examples
    --------
    >>> import numpy as np, gavision as gv
    >>> T = Rigid3d(gv.Rotor.identity(), np.array([1.0, 2.0, 3.0]))
    >>> (T.params + 0.0).tolist(), T.inverse().translation.tolist()
    ([0.0, 0.0, 0.0, 1.0, 1.0, 2.0, 3.0], [-1.0, -2.0, -3.0])
    """

    @property
    def rotation(self) -> Rotation3d:
        """pycolmap's name for the rotor (as a :class:`Rotation3d`)."""
        return Rotation3d(self.rotor.components)

    @property
    def params(self) -> np.ndarray:
        """pycolmap's layout ``[qx, qy, qz, qw, tx, ty, tz]``."""
        return np.concatenate([self.rotation.quat, np.asarray(self.translation, np.float64)])

    def matrix(self) -> np.ndarray:
        """[R | t] (3, 4)."""
        return np.concatenate([self.rotation.matrix(),
                               np.asarray(self.translation, np.float64).reshape(3, 1)], 1)

    def inverse(self) -> Rigid3d:
        """src_from_tgt (pycolmap's ``inverse()``)."""
        p = self.inv()
        return Rigid3d(p.rotor, p.translation)


@dataclass(frozen=True, eq=False)
class Sim3d(Similarity):
    """tgt_from_src similarity x_tgt = s R x_src R~ + t: a gavision
    :class:`~gavision.Similarity` with pycolmap's ``Sim3d`` names (returned when pycolmap
    is absent; constructor order ``(scale, rotor, translation)`` as pycolmap's).

    ``rotation``, ``translation``, ``scale`` (float), ``params`` = ``[qx, qy, qz, qw, tx,
    ty, tz, s]`` (pycolmap's layout), ``matrix()`` = [s R | t], ``inverse()``.
    """

    @property
    def rotation(self) -> Rotation3d:
        """pycolmap's name for the rotor (as a :class:`Rotation3d`)."""
        return Rotation3d(self.rotor.components)

    @property
    def params(self) -> np.ndarray:
        """pycolmap's layout ``[qx, qy, qz, qw, tx, ty, tz, s]``."""
        return np.concatenate([self.rotation.quat, np.asarray(self.translation, np.float64),
                               [float(self.scale)]])

    def matrix(self) -> np.ndarray:
        """[s R | t] (3, 4)."""
        return np.concatenate([float(self.scale) * self.rotation.matrix(),
                               np.asarray(self.translation, np.float64).reshape(3, 1)], 1)

    def inverse(self) -> Sim3d:
        """src_from_tgt (pycolmap's ``inverse()``)."""
        p = self.inv()
        return Sim3d(p.scale, p.rotor, p.translation)


def _pycolmap() -> Any:
    try:
        import pycolmap
    except ImportError:
        return None
    return pycolmap


def _rigid(rotor: Any, translation: Any) -> Any:
    R = Rotor(np.asarray(rotor.components, dtype=np.float64))
    t = np.asarray(translation, dtype=np.float64).reshape(3)
    pc = _pycolmap()
    if pc is None:
        return Rigid3d(R, t)
    return pc.Rigid3d(pc.Rotation3d(np.asarray(R.as_quat(), dtype=np.float64)), t)


def _sim(rotor: Any, translation: Any, scale: float) -> Any:
    R = Rotor(np.asarray(rotor.components, dtype=np.float64))
    t = np.asarray(translation, dtype=np.float64).reshape(3)
    pc = _pycolmap()
    if pc is None:
        return Sim3d(float(scale), R, t)
    return pc.Sim3d(float(scale), pc.Rotation3d(np.asarray(R.as_quat(), dtype=np.float64)), t)


def _pose_in(cam_from_world: Any) -> tuple[Rotor, np.ndarray]:
    """(Rotor, t) from a pycolmap.Rigid3d, this module's Rigid3d or a (rotor, t) pair."""
    if isinstance(cam_from_world, Pose):
        return cam_from_world.rotor, np.asarray(cam_from_world.translation)
    if hasattr(cam_from_world, "rotation") and hasattr(cam_from_world, "translation"):
        q = np.asarray(cam_from_world.rotation.quat, dtype=np.float64)  # xyzw
        return Rotor.from_quat(q), np.asarray(cam_from_world.translation, dtype=np.float64)
    try:
        r, t = cam_from_world
    except (TypeError, ValueError):
        raise OptionError(
            "cam_from_world: expected a pycolmap.Rigid3d, a gavision.colmap.Rigid3d or a "
            f"(rotor, translation) pair, got {type(cam_from_world).__name__}"
        ) from None
    return (r if isinstance(r, Rotor) else Rotor(np.asarray(r, dtype=np.float64))), np.asarray(t)


def _as_dict(options: Any, defaults: dict, name: str) -> dict:
    if options is None:
        return dict(defaults)
    if hasattr(options, "todict"):
        options = options.todict()
    if not isinstance(options, Mapping):
        raise OptionError(f"{name}: expected a pycolmap options object or a dict, got "
                          f"{type(options).__name__}")
    unknown = [k for k in options if k not in defaults]
    if unknown:
        raise OptionError(f"{name}: unknown key(s) {unknown}; known: {sorted(defaults)}")
    return {**defaults, **dict(options)}


def _ransac_options(options: Any, name: str, default_error: float) -> Any:
    d = _as_dict(options, _RANSAC_KEYS, name)
    err = default_error if d["max_error"] is None else float(d["max_error"])
    seed = int(d["random_seed"])
    return gv.RansacOptions(
        threshold=err,
        confidence=float(d["confidence"]),
        min_iterations=int(d["min_num_trials"]),
        max_iterations=int(d["max_num_trials"]),
        seed=seed if seed >= 0 else 0,
    )


def _focal_flag(options: Any, key: str) -> bool:
    """The boolean ``key`` of a pycolmap options object or dict (False when absent)."""
    if options is not None and hasattr(options, "todict"):
        options = options.todict()
    return bool(options.get(key, False)) if isinstance(options, Mapping) else False


def _estimation_options(options: Any, allow_focal: bool = False) -> Any:
    if options is not None and hasattr(options, "todict"):
        options = options.todict()
    d = {"estimate_focal_length": False, "ransac": None}
    if options is not None:
        if not isinstance(options, Mapping):
            raise OptionError("estimation_options: expected pycolmap.AbsolutePoseEstimationOptions "
                              f"or a dict, got {type(options).__name__}")
        unknown = [k for k in options if k not in d]
        if unknown:
            raise OptionError(f"estimation_options: unknown key(s) {unknown}; known: {sorted(d)}")
        d.update(options)
    if d["estimate_focal_length"] and not allow_focal:
        raise OptionError("estimation_options.estimate_focal_length: not supported by gavision here")
    return _ransac_options(d["ransac"], "estimation_options.ransac", 12.0)


def _refinement_options(options: Any, allow_focal: bool = False) -> tuple[int, float]:
    d = _as_dict(options, _REFINE_KEYS, "refinement_options")
    for key in ("refine_focal_length", "refine_extra_params", "use_position_prior"):
        if d[key] and not (allow_focal and key == "refine_focal_length"):
            raise OptionError(f"refinement_options.{key}: not supported by gavision")
    return int(d["max_num_iterations"]), float(d["loss_function_scale"])


def _points(x: Any, k: int, name: str) -> np.ndarray:
    a = np.asarray(x, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != k:
        raise ShapeError(f"{name}: expected shape (N, {k}), got {a.shape}")
    return a


def _pnp_inputs(points2D: Any, points3D: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    u = _points(points2D, 2, "points2D")
    X = _points(points3D, 3, "points3D")
    if len(u) != len(X):
        raise ShapeError(f"points2D, points3D: numbers of points differ ({len(u)} vs {len(X)})")
    keep = np.isfinite(u).all(axis=1) & np.isfinite(X).all(axis=1)
    return u, X, keep


def _robust_pose(points2D: Any, points3D: Any, camera: Any, estimation_options: Any,
                 refinement: tuple[int, float] | None, refine_focal: bool = False) -> dict | None:
    u, X, keep = _pnp_inputs(points2D, points3D)
    focal = _focal_flag(estimation_options, "estimate_focal_length")
    opts = _estimation_options(estimation_options, allow_focal=True)
    cam = as_camera(camera)
    if refine_focal and not focal:
        raise OptionError("refinement_options.refine_focal_length: supported together with "
                          "estimation_options.estimate_focal_length only")
    if focal:
        return _robust_focal_pose(u, X, keep, camera, cam, opts, refinement, refine_focal)
    if keep.sum() < 4:
        return None
    est = gv.estimate_absolute_pose(u[keep], X[keep], cam, ransac=opts)
    if not bool(est.success):
        return None
    inl = np.asarray(est.inliers, dtype=bool)
    if refinement is not None:
        # COLMAP's refinement: Cauchy loss on the RANSAC inliers
        its, scale = refinement
        fin = gv.refine_absolute_pose(u[keep], X[keep], cam, est, weights=inl.astype(np.float64),
                                      loss="cauchy", loss_scale=scale, max_iterations=its)
        if not bool(fin.success):
            return None
        est = fin
    mask = np.zeros(len(u), dtype=bool)
    mask[keep] = inl
    return {"cam_from_world": _rigid(est.rotor, est.translation),
            "num_inliers": int(mask.sum()), "inlier_mask": mask}


def _robust_focal_pose(u: np.ndarray, X: np.ndarray, keep: np.ndarray, camera: Any, cam: Any, opts: Any,
                       refinement: tuple[int, float] | None, refine_focal: bool) -> dict | None:
    """``estimate_focal_length=True``: :func:`gavision.estimate_absolute_pose_focal` (square
    pixels at the camera's principal point), then COLMAP's Cauchy refinement of the pose
    and, with ``refine_focal_length``, of the focal. The focal is written into a
    ``pycolmap.Camera`` passed in (as pycolmap does) and returned as ``"focal_length"``."""
    if cam.is_distorted:
        raise OptionError("estimation_options.estimate_focal_length: needs an undistorted camera")
    if keep.sum() < 6:
        return None
    its, scale = refinement if refinement is not None else (100, 1.0)
    est = gv.estimate_absolute_pose_focal(u[keep], X[keep], [cam.cx, cam.cy], ransac=opts,
                                          refine=refinement is not None and refine_focal,
                                          loss="cauchy", loss_scale=scale, max_iterations=its)
    if not bool(est.success):
        return None
    f = float(est.focal)
    inl = np.asarray(est.inliers, dtype=bool)
    if refinement is not None and not refine_focal:
        # the pose refined at the estimated focal
        fixed = gv.Camera(fx=f, fy=f, cx=cam.cx, cy=cam.cy)
        fin = gv.refine_absolute_pose(u[keep], X[keep], fixed, est, weights=inl.astype(np.float64),
                                      loss="cauchy", loss_scale=scale, max_iterations=its)
        if not bool(fin.success):
            return None
        pose: Any = fin
    else:
        pose = est
    if hasattr(camera, "focal_length") and hasattr(camera, "focal_length_idxs"):
        try:
            camera.focal_length = f
        except (AttributeError, TypeError, ValueError):
            camera.focal_length_x = f
            camera.focal_length_y = f
    mask = np.zeros(len(u), dtype=bool)
    mask[keep] = inl
    return {"cam_from_world": _rigid(pose.rotor, pose.translation),
            "num_inliers": int(mask.sum()), "inlier_mask": mask, "focal_length": f}


def estimate_and_refine_absolute_pose(
    points2D: Array,
    points3D: Array,
    camera: Any,
    estimation_options: Any = None,
    refinement_options: Any = None,
    return_covariance: bool = False,
) -> dict | None:
    """pycolmap's ``estimate_and_refine_absolute_pose``: LO-RANSAC, then refinement.

    gavision's RANSAC (:func:`gavision.estimate_absolute_pose` with ``ransac=``; COLMAP's
    defaults: 12 px, confidence 0.99999, 100..10000 trials), then
    :func:`gavision.refine_absolute_pose` minimising sum over inliers of
    c^2 log(1 + |project(R X + t) - u|^2 / c^2) (COLMAP's Cauchy loss, c =
    ``loss_function_scale``).

    Args:
        points2D: (N, 2) pixels. points3D: (N, 3) world points.
        camera: see the module docstring.
        estimation_options, refinement_options: pycolmap option objects or dicts.
        return_covariance: also return ``"covariance"`` (6, 6) of cam_from_world, in
            pycolmap's units (rotation in the quaternion tangent: half of gavision's
            rotation vector; see :func:`gavision.absolute_pose_covariance`).

    Returns:
        ``{"cam_from_world": Rigid3d, "num_inliers": int, "inlier_mask": (N,) bool}`` (and
        ``"covariance"``) or ``None`` where gavision reports failure.
    """
    out = _robust_pose(points2D, points3D, camera, estimation_options,
                       _refinement_options(refinement_options, allow_focal=True),
                       _focal_flag(refinement_options, "refine_focal_length"))
    if return_covariance and out is not None:
        u, X, keep = _pnp_inputs(points2D, points3D)
        cam = as_camera(camera)
        if "focal_length" in out:
            cam = gv.Camera(fx=out["focal_length"], fy=out["focal_length"], cx=cam.cx, cy=cam.cy)
        C = gv.absolute_pose_covariance(np.where(keep[:, None], u, 0.0), np.where(keep[:, None], X, 1.0),
                                        cam, gv.Pose(*_pose_in(out["cam_from_world"])),
                                        weights=out["inlier_mask"].astype(np.float64))
        out["covariance"] = _colmap_covariance(C)
    return out


def _colmap_covariance(C: np.ndarray) -> np.ndarray:
    """gavision's (d theta, d t) covariance in pycolmap's units: the rotation block in the
    quaternion tangent (half the rotation vector), D C D with D = diag(1/2, 1/2, 1/2, 1, 1, 1).
    One departure kept: the residual variance is the unbiased sum r^2 / (2 n - 6), where
    pycolmap divides by 2 n (its values are (2 n - 6) / (2 n) of these)."""
    D = np.diag([0.5, 0.5, 0.5, 1.0, 1.0, 1.0])
    return D @ C @ D


def estimate_absolute_pose(
    points2D: Array, points3D: Array, camera: Any, estimation_options: Any = None
) -> dict | None:
    """pycolmap's ``estimate_absolute_pose``: LO-RANSAC without the final refinement (the
    pose is RANSAC's, after its local optimisation). Same returns as
    :func:`estimate_and_refine_absolute_pose`."""
    return _robust_pose(points2D, points3D, camera, estimation_options, None)


def _rig_inputs(points2D, points3D, camera_idxs, cams_from_rig, cameras):
    u, X, keep = _pnp_inputs(points2D, points3D)
    idx = np.asarray(camera_idxs)
    if idx.shape != (len(u),):
        raise ShapeError(f"camera_idxs: expected {len(u)} indices, got shape {idx.shape}")
    cams, exts = list(cameras), list(cams_from_rig)
    if len(cams) != len(exts):
        raise ShapeError(f"cams_from_rig, cameras: numbers differ ({len(exts)} vs {len(cams)})")
    rig = gv.Rig.from_pairs([(c, gv.Pose(*_pose_in(e))) for c, e in zip(cams, exts)])
    return u, X, keep, idx, rig


def _robust_rig(points2D, points3D, camera_idxs, cams_from_rig, cameras, estimation_options,
                refinement: tuple[int, float] | None, return_covariance: bool) -> dict | None:
    """RANSAC, then (``refinement = (max_num_iterations, loss_function_scale)``) COLMAP's
    refinement: LM with the Cauchy loss at that scale on the RANSAC inliers, none where
    ``refinement`` is None or ``max_num_iterations`` is 0."""
    u, X, keep, idx, rig = _rig_inputs(points2D, points3D, camera_idxs, cams_from_rig, cameras)
    opts = _ransac_options(estimation_options, "estimation_options", 12.0)
    if keep.sum() < 4:
        return None
    its, scale = refinement if refinement is not None else (0, 1.0)
    if its < 0:
        raise OptionError(f"refinement_options.max_num_iterations: expected >= 0, got {its}")
    if not (np.isfinite(scale) and scale > 0):
        raise OptionError(f"refinement_options.loss_function_scale: expected a positive number, got {scale}")
    est = gv.estimate_generalized_absolute_pose(u[keep], idx[keep], X[keep], rig, ransac=opts,
                                                refine=its > 0, loss="cauchy", loss_scale=scale,
                                                max_iterations=max(its, 0))
    if not bool(est.success):
        return None
    mask = np.zeros(len(u), dtype=bool)
    mask[keep] = np.asarray(est.inliers, dtype=bool)
    out = {"rig_from_world": _rigid(est.rotor, est.translation), "num_inliers": int(mask.sum()),
           "inlier_mask": mask}
    if return_covariance:
        out["covariance"] = _colmap_covariance(np.asarray(est.covariance))
    return out


def estimate_and_refine_generalized_absolute_pose(
    points2D: Array, points3D: Array, camera_idxs: Any, cams_from_rig: Any, cameras: Any,
    estimation_options: Any = None, refinement_options: Any = None, return_covariance: bool = False,
) -> dict | None:
    """pycolmap's ``estimate_and_refine_generalized_absolute_pose``: the pose of a camera rig.

    :func:`gavision.estimate_generalized_absolute_pose` (generalized P3P, RANSAC with
    pycolmap's ``RANSACOptions`` fields, LM over all cameras); ``camera_idxs`` (N,) the
    camera of each point, ``cams_from_rig`` the cameras' ``Rigid3d`` extrinsics,
    ``cameras`` anything :func:`gavision.as_camera` takes (pycolmap cameras included).

    ``refinement_options`` (``AbsolutePoseRefinementOptions`` or a dict of its keys) as
    COLMAP's ``RefineGeneralizedAbsolutePose``: Levenberg-Marquardt over (rotor, t) on the
    RANSAC inliers minimising sum rho(|r|^2) with the Cauchy loss of scale
    ``loss_function_scale`` (pixels), at most ``max_num_iterations`` iterations (0: the
    RANSAC pose, unrefined); ``gradient_tolerance`` is not used (gavision's LM stops on a
    relative cost decrease or step below 1e-12); ``refine_focal_length`` /
    ``refine_extra_params`` / ``use_position_prior`` = True raise ``OptionError``.

    Returns:
        ``{"rig_from_world": Rigid3d, "num_inliers": int, "inlier_mask": (N,) bool}`` (and
        ``"covariance"`` (6, 6) in pycolmap's units with ``return_covariance``) or ``None``.
    """
    return _robust_rig(points2D, points3D, camera_idxs, cams_from_rig, cameras, estimation_options,
                       _refinement_options(refinement_options), return_covariance)


def estimate_generalized_absolute_pose(
    points2D: Array, points3D: Array, camera_idxs: Any, cams_from_rig: Any, cameras: Any,
    estimation_options: Any = None,
) -> dict | None:
    """pycolmap's ``estimate_generalized_absolute_pose``: RANSAC (with its LO) without the
    final refinement. Same returns as :func:`estimate_and_refine_generalized_absolute_pose`."""
    return _robust_rig(points2D, points3D, camera_idxs, cams_from_rig, cameras, estimation_options,
                       None, False)


def estimate_generalized_relative_pose(
    points2D1: Array, points2D2: Array, camera_idxs1: Any, camera_idxs2: Any, cams_from_rig: Any,
    cameras: Any, estimation_options: Any = None,
) -> dict | None:
    """pycolmap's ``estimate_generalized_relative_pose``: the motion of a camera rig.

    :func:`gavision.estimate_generalized_relative_pose` (5 + 1 point samples, MSAC on the
    pixel Sampson error with pycolmap's ``RANSACOptions`` fields, default ``max_error``
    4 px as pycolmap's, LM over all inliers); match k joins ``points2D1[k]`` of camera
    ``camera_idxs1[k]`` at position 1 to ``points2D2[k]`` of camera ``camera_idxs2[k]`` at
    position 2 of the same rig (``cams_from_rig`` Rigid3d extrinsics, ``cameras``).

    Returns:
        ``{"rig2_from_rig1": Rigid3d (metric t), "num_inliers": int, "inlier_mask": (N,)
        bool}`` or ``None`` where gavision reports failure (unobservable scale included).
    """
    u1 = np.asarray(points2D1, dtype=np.float64)
    u2 = np.asarray(points2D2, dtype=np.float64)
    i1 = np.asarray(list(camera_idxs1) if not hasattr(camera_idxs1, "shape") else camera_idxs1)
    i2 = np.asarray(list(camera_idxs2) if not hasattr(camera_idxs2, "shape") else camera_idxs2)
    cams, exts = list(cameras), list(cams_from_rig)
    if len(cams) != len(exts):
        raise ShapeError(f"cams_from_rig, cameras: numbers differ ({len(exts)} vs {len(cams)})")
    rig = gv.Rig.from_pairs([(c, gv.Pose(*_pose_in(e))) for c, e in zip(cams, exts)])
    opts = _ransac_options(estimation_options, "estimation_options", 4.0)
    if _too_few(u1, 6):
        return None
    est = gv.estimate_generalized_relative_pose(u1, i1.astype(np.int64), u2, i2.astype(np.int64), rig,
                                                ransac=opts)
    if not bool(est.success):
        return None
    mask = np.asarray(est.inliers, dtype=bool)
    return {"rig2_from_rig1": _rigid(est.rotor, est.translation), "num_inliers": int(mask.sum()),
            "inlier_mask": mask}


def refine_absolute_pose(
    cam_from_world: Any,
    points2D: Array,
    points3D: Array,
    inlier_mask: Array,
    camera: Any,
    refinement_options: Any = None,
    return_covariance: bool = False,
) -> dict | None:
    """pycolmap's ``refine_absolute_pose``: Cauchy-loss LM over the masked points from
    ``cam_from_world`` (a Rigid3d). Returns ``{"cam_from_world": Rigid3d}`` or ``None``."""
    if return_covariance:
        raise OptionError("return_covariance: the pose covariance is not implemented")
    its, scale = _refinement_options(refinement_options)
    u, X, keep = _pnp_inputs(points2D, points3D)
    m = np.asarray(inlier_mask, dtype=bool).reshape(-1)
    if m.shape != (len(u),):
        raise ShapeError(f"inlier_mask: expected {len(u)} values, got {np.shape(inlier_mask)}")
    m = m & keep
    u, X = np.where(keep[:, None], u, 0.0), np.where(keep[:, None], X, 1.0)
    est = gv.refine_absolute_pose(u, X, as_camera(camera), _pose_in(cam_from_world),
                                  weights=m.astype(np.float64), loss="cauchy", loss_scale=scale,
                                  max_iterations=its)
    if not bool(est.success):
        return None
    return {"cam_from_world": _rigid(est.rotor, est.translation)}


def _pairs(src: Any, tgt: Any) -> tuple[np.ndarray, np.ndarray]:
    a = _points(src, 3, "src")
    b = _points(tgt, 3, "tgt")
    if len(a) != len(b):
        raise ShapeError(f"src, tgt: numbers of points differ ({len(a)} vs {len(b)})")
    if len(a) < 3:
        raise ShapeError(f"src, tgt: need at least 3 points, got {len(a)}")
    return a, b


def _closed_form(src: Any, tgt: Any, scale: bool) -> Any:
    a, b = _pairs(src, tgt)
    est = gv.estimate_rigid(a, b, scale=scale)
    if not bool(est.success):
        return None
    if scale:
        return _sim(est.rotor, est.translation, float(est.scale))
    return _rigid(est.rotor, est.translation)


def _robust(src: Any, tgt: Any, options: Any, scale: bool) -> dict | None:
    a, b = _pairs(src, tgt)
    opts = _ransac_options(options, "estimation_options", 4.0)  # RANSACOptions' default
    keep = np.isfinite(a).all(axis=1) & np.isfinite(b).all(axis=1)
    if keep.sum() < 3:
        return None
    est = gv.estimate_rigid(a[keep], b[keep], scale=scale, ransac=opts)
    if not bool(est.success):
        return None
    mask = np.zeros(len(a), dtype=bool)
    mask[keep] = np.asarray(est.inliers, dtype=bool)
    T = (_sim(est.rotor, est.translation, float(est.scale)) if scale
         else _rigid(est.rotor, est.translation))
    return {"tgt_from_src": T, "num_inliers": int(mask.sum()), "inlier_mask": mask}


def estimate_rigid3d(src: Array, tgt: Array) -> Any:
    """pycolmap's ``estimate_rigid3d``: least-squares tgt_from_src, tgt ~ R src + t
    (:func:`gavision.estimate_rigid`). ``None`` for collinear points (pycolmap also
    returns ``None`` for coplanar ones, which have a unique answer; gavision gives it)."""
    return _closed_form(src, tgt, False)


def estimate_sim3d(src: Array, tgt: Array) -> Any:
    """pycolmap's ``estimate_sim3d``: Umeyama tgt ~ s R src + t, or ``None``."""
    return _closed_form(src, tgt, True)


def estimate_rigid3d_robust(src: Array, tgt: Array, estimation_options: Any = None) -> dict | None:
    """pycolmap's ``estimate_rigid3d_robust``: RANSAC (``RANSACOptions``; default
    ``max_error`` 4 in tgt units, as pycolmap). Returns ``{"tgt_from_src", "num_inliers",
    "inlier_mask"}`` or ``None``."""
    return _robust(src, tgt, estimation_options, False)


def estimate_sim3d_robust(src: Array, tgt: Array, estimation_options: Any = None) -> dict | None:
    """pycolmap's ``estimate_sim3d_robust``: as :func:`estimate_rigid3d_robust` with a
    scale; ``tgt_from_src`` is a Sim3d."""
    return _robust(src, tgt, estimation_options, True)


# --------------------------------------------------------------------------------------------
# two-view: pycolmap's return rule on top of gavision.colmap_two_view
# --------------------------------------------------------------------------------------------
def _too_few(points: Any, minimal: int) -> bool:
    """pycolmap returns None (no exception) below the minimal sample."""
    shape = np.shape(points)
    return len(shape) >= 1 and shape[0] < minimal


def _two_view_out(d: dict, pose_key: str | None, matrix_key: str | None) -> dict | None:
    """pycolmap's dict (``None`` on failure): the transform as ``Rigid3d`` (pycolmap's or
    this module's), ``num_inliers`` int, ``inlier_mask`` (N,) bool, and the matrix."""
    if not bool(d["success"]):
        return None
    out: dict[str, Any] = {}
    if matrix_key is not None:
        out[matrix_key] = np.asarray(d[matrix_key], dtype=np.float64)
    if pose_key is not None:
        rig = d[pose_key]
        out[pose_key] = _rigid(rig.rotor, rig.translation)
    out["num_inliers"] = int(d["num_inliers"])
    out["inlier_mask"] = np.asarray(d["inlier_mask"], dtype=bool)
    return out


def estimate_relative_pose(camera1: Any, points2D1: Array, camera2: Any, points2D2: Array,
                           options: Any = None) -> dict | None:
    """pycolmap's ``estimate_relative_pose(camera1, points2D1, camera2, points2D2,
    options)``: five-point LO-RANSAC (:func:`gavision.estimate_relative_pose`; default
    ``max_error`` 4 px).

    Returns ``{"cam2_from_cam1": Rigid3d (unit t), "num_inliers": int, "inlier_mask": (N,)
    bool}`` or ``None`` where gavision reports failure (pycolmap's types and keys; the
    gavision status is in :func:`gavision.colmap_two_view.estimate_relative_pose`).
    """
    if _too_few(points2D1, 5):
        return None
    return _two_view_out(_two_view.estimate_relative_pose(camera1, points2D1, camera2,
                                                          points2D2, options),
                         "cam2_from_cam1", None)


def estimate_essential_matrix(points2D1: Array, points2D2: Array, camera1: Any, camera2: Any,
                              options: Any = None) -> dict | None:
    """pycolmap's ``estimate_essential_matrix``: ``{"E" (3, 3), "cam2_from_cam1",
    "num_inliers", "inlier_mask"}`` or ``None``."""
    if _too_few(points2D1, 5):
        return None
    return _two_view_out(_two_view.estimate_essential_matrix(points2D1, points2D2, camera1,
                                                             camera2, options),
                         "cam2_from_cam1", "E")


def estimate_fundamental_matrix(points2D1: Array, points2D2: Array,
                                options: Any = None) -> dict | None:
    """pycolmap's ``estimate_fundamental_matrix``: ``{"F" (3, 3), "num_inliers",
    "inlier_mask"}`` or ``None``."""
    if _too_few(points2D1, 7):
        return None
    return _two_view_out(_two_view.estimate_fundamental_matrix(points2D1, points2D2, options),
                         None, "F")


def estimate_homography_matrix(points2D1: Array, points2D2: Array,
                               options: Any = None) -> dict | None:
    """pycolmap's ``estimate_homography_matrix``: ``{"H" (3, 3), "num_inliers",
    "inlier_mask"}`` or ``None``."""
    if _too_few(points2D1, 4):
        return None
    return _two_view_out(_two_view.estimate_homography_matrix(points2D1, points2D2, options),
                         None, "H")


def estimate_two_view_geometry(camera1: Any, points1: Array, camera2: Any, points2: Array,
                               matches: Any = None, options: Any = None) -> dict:
    """pycolmap's ``estimate_two_view_geometry(camera1, points1, camera2, points2, matches,
    options)``: E, F, H and the configuration that holds
    (:func:`gavision.colmap_two_view.estimate_two_view_geometry`). Always a dict, as
    pycolmap always returns a ``TwoViewGeometry`` (``config`` DEGENERATE on failure):
    ``{"config", "config_name", "E", "F", "H", "cam2_from_cam1": Rigid3d, "inlier_matches",
    "pose_defined", "success"}``."""
    d = dict(_two_view.estimate_two_view_geometry(camera1, points1, camera2, points2, matches, options))
    rig = d["cam2_from_cam1"]
    d["cam2_from_cam1"] = _rigid(rig.rotor, rig.translation)
    return d
