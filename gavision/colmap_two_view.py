"""pycolmap-style two-view wrappers backed by gavision: the argument order and dictionary keys
of ``pycolmap.estimate_relative_pose``, ``estimate_essential_matrix``,
``estimate_fundamental_matrix`` and ``estimate_homography_matrix``.

Departure: pycolmap returns ``None`` when estimation fails; these return the same
dictionary with ``success = False`` (and the gavision ``status`` code), so callers never
branch on the type.

Relative pose / essential matrix: a PURE_ROTATION verdict that only a generous
``max_error`` causes (a rotation alone fits every match within it while the translation is
plain at the data's own scale; pycolmap has no such test) is re-examined at tighter
thresholds that keep the same support, and the pose returned with its inliers at
``max_error``; genuine pure rotations still fail.

``cam2_from_cam1`` is a :class:`Rigid` (rotor, translation) value with
:meth:`Rigid.to_pycolmap` (a ``pycolmap.Rigid3d``, imported only then). Options: a
:class:`gavision.RansacOptions`, a dict of its fields, or a ``pycolmap.RANSACOptions``
(``max_error``, ``confidence``, ``min_num_trials``, ``max_num_trials`` are read).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from .errors import OptionError
from .robust import RansacOptions
from .rotor import Rotor
from .two_view import estimate_relative_pose as _est
from .two_view import estimate_fundamental
from .two_view import estimate_homography
from .two_view import CONFIGURATIONS
from .two_view import estimate_two_view_geometry as _geometry

__all__ = ["Rigid", "estimate_relative_pose", "estimate_essential_matrix",
           "estimate_fundamental_matrix", "estimate_homography_matrix", "estimate_two_view_geometry"]


@dataclass(frozen=True, eq=False)
class Rigid:
    """A rigid transform tgt_from_src: x_tgt = R x_src R~ + t."""

    rotor: Rotor
    translation: np.ndarray

    def to_pycolmap(self) -> Any:
        """``pycolmap.Rigid3d`` (quaternion xyzw, translation)."""
        import pycolmap

        q = np.asarray(self.rotor.as_quat())  # scipy order xyzw
        return pycolmap.Rigid3d(pycolmap.Rotation3d(q), np.asarray(self.translation, np.float64))

    def matrix(self) -> np.ndarray:
        """(3, 4) [R | t]."""
        return np.concatenate([np.asarray(self.rotor.as_matrix()), np.asarray(self.translation).reshape(3, 1)], 1)


def _options(options: Any, default_threshold: float) -> RansacOptions:
    if options is None:
        return RansacOptions(threshold=default_threshold, confidence=0.99999, max_iterations=10000,
                             min_iterations=100)
    if isinstance(options, RansacOptions):
        return options if options.threshold is not None else options.replace(threshold=default_threshold)
    if isinstance(options, dict):
        o = RansacOptions.from_dict(options)
        return o if o.threshold is not None else o.replace(threshold=default_threshold)
    if hasattr(options, "max_error") and hasattr(options, "max_num_trials"):
        return RansacOptions(threshold=float(options.max_error),
                             confidence=min(float(options.confidence), 1.0 - 1e-12),
                             min_iterations=int(options.min_num_trials),
                             max_iterations=max(int(options.max_num_trials), int(options.min_num_trials)))
    raise OptionError(f"options: expected a RansacOptions, a dict or a pycolmap.RANSACOptions, "
                      f"got {type(options).__name__}")


def _pose_dict(est: Any, inliers: Any = None) -> dict[str, Any]:
    inl = np.asarray(est.inliers if inliers is None else inliers, bool)
    return {
        "cam2_from_cam1": Rigid(Rotor(np.asarray(est.rotor.components)), np.asarray(est.translation)),
        "num_inliers": int(inl.sum()),
        "inlier_mask": inl,
        "success": bool(est.success),
        "status": int(est.status),
    }


def _relative(points2D1: Any, points2D2: Any, camera1: Any, camera2: Any, options: Any
              ) -> tuple[Any, np.ndarray]:
    """gavision's relative pose with pycolmap's threshold (the pure-rotation test of the
    core measures the rotation-only model at the data's own scale, so a generous
    ``max_error`` does not turn exact data into PURE_ROTATION). Returns the estimate and
    its inlier mask at the caller's threshold."""
    opts = _options(options, 4.0)
    est = _est(points2D1, points2D2, camera1, camera2, ransac=opts)
    return est, np.asarray(est.inliers, bool)


def estimate_relative_pose(camera1: Any, points2D1: Any, camera2: Any, points2D2: Any,
                           options: Any = None) -> dict[str, Any]:
    """pycolmap's ``estimate_relative_pose(camera1, points2D1, camera2, points2D2, options)``:
    five-point LO-RANSAC + Sampson refinement (:func:`gavision.estimate_relative_pose`).

    Returns ``{"cam2_from_cam1": Rigid, "num_inliers", "inlier_mask", "success", "status"}``;
    default threshold 4 px (COLMAP's ``max_error``).
    """

    est, inl = _relative(points2D1, points2D2, camera1, camera2, options)
    return _pose_dict(est, inl)


def estimate_essential_matrix(points2D1: Any, points2D2: Any, camera1: Any, camera2: Any,
                              options: Any = None) -> dict[str, Any]:
    """pycolmap's ``estimate_essential_matrix(points2D1, points2D2, camera1, camera2, options)``:
    the dictionary of :func:`estimate_relative_pose` plus ``"E"`` (3, 3)."""

    est, inl = _relative(points2D1, points2D2, camera1, camera2, options)
    out = _pose_dict(est, inl)
    out["E"] = np.asarray(est.essential_matrix, np.float64)
    return out


def estimate_fundamental_matrix(points2D1: Any, points2D2: Any, options: Any = None) -> dict[str, Any]:
    """pycolmap's ``estimate_fundamental_matrix(points2D1, points2D2, options)``:
    ``{"F", "num_inliers", "inlier_mask", "success", "status"}``."""

    est = estimate_fundamental(points2D1, points2D2, ransac=_options(options, 4.0))
    return {"F": np.asarray(est.matrix, np.float64), "num_inliers": int(est.num_inliers),
            "inlier_mask": np.asarray(est.inliers, bool), "success": bool(est.success),
            "status": int(est.status)}


def estimate_homography_matrix(points2D1: Any, points2D2: Any, options: Any = None) -> dict[str, Any]:
    """pycolmap's ``estimate_homography_matrix(points2D1, points2D2, options)``:
    ``{"H", "num_inliers", "inlier_mask", "success", "status"}`` (H[2, 2] = 1)."""

    est = estimate_homography(points2D1, points2D2, ransac=_options(options, 4.0))
    return {"H": np.asarray(est.matrix, np.float64), "num_inliers": int(est.num_inliers),
            "inlier_mask": np.asarray(est.inliers, bool), "success": bool(est.success),
            "status": int(est.status)}


_CONFIG_NAMES = {v: k for k, v in CONFIGURATIONS.items()}


def estimate_two_view_geometry(camera1: Any, points1: Any, camera2: Any, points2: Any,
                               matches: Any = None, options: Any = None) -> dict[str, Any]:
    """pycolmap's ``estimate_two_view_geometry(camera1, points1, camera2, points2, matches,
    options)``: E, F and H with the configuration that holds
    (:func:`gavision.estimate_two_view_geometry`).

    Args:
        camera1, camera2: cameras (``pycolmap.Camera``, :class:`gavision.Camera` or 3x3 K).
        points1, points2: (N1, 2), (N2, 2) pixels.
        matches: (M, 2) integer index pairs into points1 / points2 (None: row i with row i).
        options: a ``pycolmap.TwoViewGeometryOptions`` (its ``ransac.max_error`` etc. are
            read), a ``pycolmap.RANSACOptions``, a :class:`gavision.RansacOptions` or a dict;
            default threshold 4 px (COLMAP's ``max_error``).

    Returns:
        ``{"config": int (pycolmap's TwoViewGeometryConfiguration value), "config_name",
        "E", "F", "H", "cam2_from_cam1": Rigid (identity rotation / zero translation where
        undefined), "inlier_matches": (K, 2) int64 (the epipolar inliers; the homography
        inliers for PLANAR_OR_PANORAMIC), "pose_defined", "success"}``; ``success`` is False
        for DEGENERATE (pycolmap then reports config DEGENERATE as well).
    """
    p1 = np.asarray(points1, np.float64)
    p2 = np.asarray(points2, np.float64)
    if matches is None:
        m = np.stack([np.arange(len(p1)), np.arange(len(p1))], -1)
        if len(p1) != len(p2):
            raise OptionError(f"points1, points2: {len(p1)} vs {len(p2)} points need matches")
    else:
        m = np.asarray(matches).astype(np.int64).reshape(-1, 2)
        if m.size and (m.min() < 0 or m[:, 0].max() >= len(p1) or m[:, 1].max() >= len(p2)):
            raise OptionError("matches: index out of range of points1 / points2")
    ransac = getattr(options, "ransac", options)
    geo = _geometry(p1[m[:, 0]], p2[m[:, 1]], camera1, camera2, ransac=_options(ransac, 4.0))
    code = int(geo.config)
    inl = np.asarray(geo.inliers_homography if code == CONFIGURATIONS["PLANAR_OR_PANORAMIC"]
                     else geo.inliers_epipolar, bool)
    return {
        "config": code,
        "config_name": _CONFIG_NAMES[code],
        "E": np.asarray(geo.E, np.float64),
        "F": np.asarray(geo.F, np.float64),
        "H": np.asarray(geo.H, np.float64),
        "cam2_from_cam1": Rigid(Rotor(np.asarray(geo.rotor.components)), np.asarray(geo.translation)),
        "inlier_matches": m[inl],
        "pose_defined": bool(geo.pose_defined),
        "success": code != CONFIGURATIONS["DEGENERATE"],
    }
