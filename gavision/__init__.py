"""gavision: pose estimation from correspondences, built on geometric algebra.

Public names are imported lazily (PEP 562) so that ``import gavision`` stays
cheap and never imports torch, OpenCV or any other optional dependency.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from ._version import __version__
from .errors import (
    DTypeError,
    GavisionError,
    NonFiniteError,
    NotInvertibleError,
    NotUnitError,
    OptionError,
    ShapeError,
)
from .rotor import Rotor
from .status import Status

# public name -> submodule that defines it
_LAZY: dict[str, str] = {
    # algebra
    "Multivector": "algebra",
    "e1": "algebra",
    "e2": "algebra",
    "e3": "algebra",
    "e23": "algebra",
    "e31": "algebra",
    "e12": "algebra",
    "I": "algebra",
    "reflect": "algebra",
    "GradeError": "algebra",
    # rigid and similarity transforms
    "Pose": "pose",
    "Similarity": "pose",
    # rotors
    "exp": "rotor",
    "log": "rotor",
    # interpolation
    "slerp": "interpolate",
    "Slerp": "interpolate",
    "RotorSpline": "interpolate",
    "lie_path": "interpolate",
    "midpoint": "interpolate",
    "PoseSpline": "interpolate",
    # rotor equations
    "integrate_angular_velocity": "integrate",
    "integrate_rotor_ode": "integrate",
    "frenet_frame": "integrate",
    "RotorTrajectory": "integrate",
    "FrenetFrame": "integrate",
    # 3D-3D
    "estimate_rotation": "registration",
    "estimate_rigid": "registration",
    "refine_rigid": "registration",
    "RotationEstimate": "registration",
    "RigidEstimate": "registration",
    # camera / PnP
    "Camera": "camera",
    "as_camera": "camera",
    "estimate_absolute_pose": "absolute_pose",
    "refine_absolute_pose": "absolute_pose",
    "AbsolutePoseEstimate": "absolute_pose",
    # rigs and unknown focal length
    "Rig": "generalized",
    "estimate_generalized_absolute_pose": "generalized",
    "estimate_absolute_pose_focal": "generalized",
    "absolute_pose_covariance": "generalized",
    "GeneralizedAbsolutePoseEstimate": "results",
    "FocalPoseEstimate": "results",
    # generalized relative pose (a rig at two positions)
    "estimate_generalized_relative_pose": "generalized_relative",
    "pairwise_matches_to_arrays": "generalized_relative",
    "GeneralizedRelativePoseEstimate": "results",
    # two-view
    "estimate_relative_pose": "two_view",
    "refine_relative_pose": "two_view",
    "estimate_homography": "two_view",
    "decompose_homography": "two_view",
    "estimate_fundamental": "two_view",
    "triangulate_points": "two_view",
    "RelativePoseEstimate": "two_view",
    "HomographyEstimate": "two_view",
    "HomographyDecomposition": "two_view",
    "FundamentalEstimate": "two_view",
    "Triangulation": "two_view",
    "estimate_two_view_geometry": "two_view",
    "TwoViewGeometry": "two_view",
    # robust
    "ransac": "robust",
    "RansacOptions": "robust",
    "RansacReport": "results",
    # native core
    "set_num_threads": "_native",
    "get_num_threads": "_native",
    # ragged batches
    "pad_batch": "batching",
    # motors (projective GA Cl(3,0,1)), lines and planes, estimation from mixed primitives
    "Motor": "motor",
    "MotorSpline": "motor",
    "sclerp": "motor",
    "Line": "primitives",
    "Plane": "primitives",
    "estimate_motor": "motor_estimation",
    "refine_point_to_plane": "motor_estimation",
    "MotorEstimate": "results",
}
# front-end submodules reachable as attributes (gv.cv.solvePnP) without an explicit import
_SUBMODULES = ("cv", "colmap")

__all__ = [
    "__version__",
    "GavisionError",
    "ShapeError",
    "DTypeError",
    "NonFiniteError",
    "NotUnitError",
    "NotInvertibleError",
    "OptionError",
    "Rotor",
    "Status",
    "Multivector",
    "e1",
    "e2",
    "e3",
    "e23",
    "e31",
    "e12",
    "I",
    "reflect",
    "GradeError",
    "Pose",
    "Similarity",
    "exp",
    "log",
    "slerp",
    "Slerp",
    "RotorSpline",
    "lie_path",
    "midpoint",
    "PoseSpline",
    "integrate_angular_velocity",
    "integrate_rotor_ode",
    "frenet_frame",
    "RotorTrajectory",
    "FrenetFrame",
    "estimate_rotation",
    "estimate_rigid",
    "refine_rigid",
    "RotationEstimate",
    "RigidEstimate",
    "Camera",
    "as_camera",
    "estimate_absolute_pose",
    "refine_absolute_pose",
    "AbsolutePoseEstimate",
    "Rig",
    "estimate_generalized_absolute_pose",
    "estimate_absolute_pose_focal",
    "absolute_pose_covariance",
    "GeneralizedAbsolutePoseEstimate",
    "FocalPoseEstimate",
    "estimate_generalized_relative_pose",
    "pairwise_matches_to_arrays",
    "GeneralizedRelativePoseEstimate",
    "ransac",
    "RansacOptions",
    "RansacReport",
    "set_num_threads",
    "get_num_threads",
    "pad_batch",
    "estimate_relative_pose",
    "refine_relative_pose",
    "estimate_homography",
    "decompose_homography",
    "estimate_fundamental",
    "triangulate_points",
    "RelativePoseEstimate",
    "HomographyEstimate",
    "HomographyDecomposition",
    "FundamentalEstimate",
    "Triangulation",
    "estimate_two_view_geometry",
    "TwoViewGeometry",
    "Motor",
    "MotorSpline",
    "sclerp",
    "Line",
    "Plane",
    "estimate_motor",
    "refine_point_to_plane",
    "MotorEstimate",
]


def __getattr__(name: str) -> Any:
    if name in _SUBMODULES:
        return importlib.import_module(f".{name}", __name__)
    mod = _LAZY.get(name)
    if mod is None:
        raise AttributeError(f"module 'gavision' has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{mod}", __name__), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(__all__)


if TYPE_CHECKING:  # pragma: no cover
    from .absolute_pose import AbsolutePoseEstimate, estimate_absolute_pose, refine_absolute_pose
    from .algebra import GradeError, I, Multivector, e1, e2, e3, e12, e23, e31, reflect
    from .pose import Pose, Similarity
    from .camera import Camera, as_camera
    from .generalized import (
        Rig,
        absolute_pose_covariance,
        estimate_absolute_pose_focal,
        estimate_generalized_absolute_pose,
    )
    from .results import FocalPoseEstimate, GeneralizedAbsolutePoseEstimate
    from .generalized_relative import estimate_generalized_relative_pose, pairwise_matches_to_arrays
    from .results import GeneralizedRelativePoseEstimate
    from .integrate import (
        FrenetFrame,
        RotorTrajectory,
        frenet_frame,
        integrate_angular_velocity,
        integrate_rotor_ode,
    )
    from .motor import Motor, MotorSpline, sclerp
    from .motor_estimation import estimate_motor, refine_point_to_plane
    from .primitives import Line, Plane
    from .results import MotorEstimate
    from .interpolate import PoseSpline, RotorSpline, Slerp, lie_path, midpoint, slerp
    from .registration import (
        RigidEstimate,
        RotationEstimate,
        estimate_rigid,
        estimate_rotation,
        refine_rigid,
    )
    from .robust import RansacOptions, ransac
    from .rotor import exp, log
    from .two_view import (
        FundamentalEstimate,
        HomographyDecomposition,
        HomographyEstimate,
        RelativePoseEstimate,
        Triangulation,
        TwoViewGeometry,
        decompose_homography,
        estimate_fundamental,
        estimate_homography,
        estimate_relative_pose,
        estimate_two_view_geometry,
        refine_relative_pose,
        triangulate_points,
    )
