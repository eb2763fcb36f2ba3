"""Result types of every estimator: frozen dataclasses, the same fields for every flag setting.

Arrays have the problem's batch shape ``(...)`` (or ``(..., N)`` / ``(..., 3)`` where noted)
and come back in the input's library, device and dtype. Data-dependent failure is a
per-problem ``success = False`` with a :class:`gavision.Status` code and finite numbers.

* :class:`RotationEstimate` (``estimate_rotation``), :class:`RigidEstimate`
  (``estimate_rigid`` / ``refine_rigid``), :class:`AbsolutePoseEstimate`
  (``estimate_absolute_pose`` / ``refine_absolute_pose``);
* two-view: :class:`RelativePoseEstimate`, :class:`HomographyEstimate`,
  :class:`HomographyDecomposition`, :class:`FundamentalEstimate`, :class:`Triangulation`
  (historically defined in :mod:`gavision.two_view`, which re-exports them) and
  :class:`TwoViewGeometry` (``estimate_two_view_geometry``);
* :class:`RansacResult` (generic :func:`gavision.robust.ransac`) and
  :class:`RansacReport`, the RANSAC diagnostics that the robust entry points attach as
  ``ransac_report`` (``None`` when the estimate did not come from RANSAC).

This module imports only the rotor value type and the backend plumbing, so every layer
(solvers, robust, entry points) can build results without importing an entry point.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ._backend import as_floats, check_last_dim, is_torch
from .errors import ShapeError
from .kernels.rigid import rigid_transform
from .pose import Pose, Similarity
from .rotor import Rotor

Array = Any
Model = Any

__all__ = [
    "AbsolutePoseEstimate",
    "BatchResult",
    "FocalPoseEstimate",
    "FundamentalEstimate",
    "GeneralizedAbsolutePoseEstimate",
    "HomographyDecomposition",
    "HomographyEstimate",
    "MotorEstimate",
    "PrimitiveArrays",
    "RansacReport",
    "RansacResult",
    "RelativePoseEstimate",
    "RigidEstimate",
    "RotationEstimate",
    "Triangulation",
    "TwoViewGeometry",
]


def _zeros_like(x: Array) -> Array:
    if is_torch(x):
        import torch

        return torch.zeros_like(x)
    return np.zeros_like(x) if np.ndim(x) else np.float64(0.0)


def _to_numpy(x: Any) -> Any:
    if is_torch(x):
        return x.detach().cpu().numpy()
    return np.asarray(x)


def _index_value(value: Any, index: Any) -> Any:
    """One field indexed on its leading (batch) axes: arrays, rotors, nested results,
    tuples / dicts of those (model pytrees); ``None`` and plain scalars pass through."""
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    if isinstance(value, BatchResult):
        return value[index]
    if isinstance(value, Rotor):
        return value[index]
    if isinstance(value, tuple):
        return tuple(_index_value(v, index) for v in value)
    if isinstance(value, dict):
        return {k: _index_value(v, index) for k, v in value.items()}
    if isinstance(value, PrimitiveArrays):
        return PrimitiveArrays(*[_index_value(getattr(value, f.name), index)
                                 for f in dataclasses.fields(value)])
    return value[index]


def _export_value(name: str, value: Any, out: dict[str, Any]) -> None:
    if value is None:
        return
    if isinstance(value, BatchResult):
        for k, v in value.to_dict().items():
            out[f"{name}.{k}"] = v
    elif isinstance(value, Rotor) or (hasattr(value, "components") and hasattr(value, "log")):
        out[name] = _to_numpy(value.components)  # a Rotor or a Motor
    elif isinstance(value, PrimitiveArrays):
        for f in dataclasses.fields(value):
            out[f"{name}.{f.name}"] = _to_numpy(getattr(value, f.name))
    elif isinstance(value, tuple):
        for i, v in enumerate(value):
            _export_value(f"{name}.{i}", v, out)
    elif isinstance(value, dict):
        for k, v in value.items():
            _export_value(f"{name}.{k}", v, out)
    else:
        out[name] = _to_numpy(value)


class BatchResult:
    """What every result of a batch of problems can do (base of all result types).

    A result holds one entry per problem on the leading batch axes ``(...)`` of each
    field (per-point fields are ``(..., N)``, vectors ``(..., 3)``, rotors batch (...)).

    * ``est.shape``: the batch shape; ``len(est)``: its first axis (``TypeError`` for a
      single problem, as numpy's 0-d arrays);
    * ``est[i]``, ``est[2:5]``, ``est[mask]`` (a bool array of the batch shape),
      ``est[[0, 3]]``: the same result type holding the chosen problems (every field
      indexed on its batch axes, nested reports too);
    * ``for e in est``: the problems of the first axis, one result each;
    * ``est.to_dict()``: ``{field: numpy array}`` (rotors as their (..., 4) components,
      nested reports as ``"ransac_report.score"`` ...), ``None`` fields left out;
      ``est.to_dict(flat=True)`` for a 1-D batch gives one column of length B per
      scalar, ``name[j]`` columns for trailing axes: ``pandas.DataFrame(est.to_dict(
      flat=True))`` has one row per problem.

    Examples
    --------
    >>> import numpy as np, gavision as gv
    >>> rng = np.random.default_rng(0)
    >>> src = rng.normal(size=(5, 10, 3))
    >>> est = gv.estimate_rigid(src, src + 1.0)
    >>> len(est), est.shape, est[0].shape, len(est[est.success])
    (5, (5,), (), 5)
    >>> sorted(est.to_dict(flat=True))[:3]
    ['conditioning', 'inliers[0]', 'inliers[1]']
    """

    #: the field whose shape is the batch shape (every result has ``success`` or sets it)
    _batch_field = "success"

    @property
    def shape(self) -> tuple[int, ...]:
        """Batch shape ``(...)`` of the problems."""
        return tuple(np.shape(_to_numpy(getattr(self, self._batch_field))))

    def __len__(self) -> int:
        shp = self.shape
        if not shp:
            raise TypeError(f"a single {type(self).__name__} (batch shape ()) has no len()")
        return int(shp[0])

    def __getitem__(self, index: Any) -> Any:
        if not self.shape:
            raise TypeError(f"a single {type(self).__name__} (batch shape ()) is not subscriptable")
        if is_torch(getattr(self, self._batch_field)) and isinstance(index, np.ndarray):
            import torch

            index = torch.as_tensor(index, device=getattr(self, self._batch_field).device)
        values = {f.name: _index_value(getattr(self, f.name), index)
                  for f in dataclasses.fields(self) if f.init}
        return type(self)(**values)

    def __iter__(self) -> Any:
        for i in range(len(self)):
            yield self[i]

    def to_dict(self, flat: bool = False) -> dict[str, Any]:
        """The fields as numpy arrays (see the class docstring); ``flat=True`` needs a
        1-D batch and splits trailing axes into ``name[j]`` columns of length B."""
        out: dict[str, Any] = {}
        for f in dataclasses.fields(self):
            _export_value(f.name, getattr(self, f.name), out)
        if not flat:
            return out
        if len(self.shape) != 1:
            raise ShapeError(
                f"to_dict(flat=True): needs a 1-D batch, got batch shape {self.shape} "
                "(index or reshape the problems first)"
            )
        b = self.shape[0]
        cols: dict[str, Any] = {}
        for k, v in out.items():
            v = np.asarray(v).reshape(b, -1) if np.ndim(v) else np.full((b, 1), v)
            if v.shape[1] == 1:
                cols[k] = v[:, 0]
            else:
                for j in range(v.shape[1]):
                    cols[f"{k}[{j}]"] = v[:, j]
        return cols


@dataclass(frozen=True, eq=False)
class RansacReport(BatchResult):
    """Diagnostics of one RANSAC run (batch shape ``(...)`` of the problems).

    Attributes:
        score: (...) final cost of the returned model (MSAC: sum_i w_i min(r_i^2, tau^2);
            inlier counting: weighted number of outliers).
        chance_rate: (...) p0, the model's inlier rate on randomly re-paired data
            (1 when the estimator cannot break correspondences or the test is off).
        num_local_optimization_steps: (...) int64, LO refits run over the whole search.
        num_iterations: (...) int64, minimal-sample hypotheses drawn.
        refined: (...) bool, which step produced the returned model: True where it is
            the final refinement on the inliers (for PnP: the robust-loss LM, kept when
            its robust cost over all points is not above the plain fit's), False where
            it is the best RANSAC / LO model (refinement off, not finite, or worse).
    """

    _batch_field = "score"

    score: Array
    chance_rate: Array
    num_local_optimization_steps: Array
    num_iterations: Array
    refined: Array = None


@dataclass(frozen=True, eq=False)
class RansacResult(BatchResult):
    """Result of :func:`gavision.robust.ransac`, batch shape ``(...)`` of the data.

    Attributes:
        model: best model, (..., model dims); for a failed problem it is the best
            candidate found (possibly meaningless, possibly non-finite if no sample
            was valid): adapters replace it by a neutral model. ``None`` only when no
            problem of the batch had enough valid points to draw a single sample.
        inliers: (..., N) bool, residual <= threshold (and positive weight).
        num_inliers: (...) int64.
        num_iterations: (...) int64, hypotheses drawn.
        success: (...) bool; status: (...) int64 :class:`gavision.Status` codes.
        score: (...) final cost (MSAC: sum w min(r^2, tau^2); RANSAC: weighted outliers).
        chance_rate: (...) estimated chance inlier rate p0 (NaN-free; 1 if unknown).
        num_local_optimization_steps: (...) int64, LO refits run.
        refined: (...) bool, True where ``model`` is the estimator's final ``refine``
            (accepted when it keeps at least the inliers of the best model).
    Arrays are on the data's backend.
    """

    model: Model
    inliers: Array
    num_inliers: Array
    num_iterations: Array
    success: Array
    status: Array
    score: Array
    chance_rate: Array
    num_local_optimization_steps: Array = None
    refined: Array = None

    @property
    def report(self) -> RansacReport:
        """The diagnostics as a :class:`RansacReport` (what robust estimates carry)."""
        return RansacReport(
            score=self.score,
            chance_rate=self.chance_rate,
            num_local_optimization_steps=self.num_local_optimization_steps,
            num_iterations=self.num_iterations,
            refined=self.refined,
        )


@dataclass(frozen=True, eq=False)
class RotationEstimate(BatchResult):
    """Result of :func:`gavision.estimate_rotation` (batch shape ``(...)``).

    Attributes:
        rotor: :class:`Rotor` of batch shape (...), dst ~ R src R~ (scalar >= 0).
        rmse: (...) sqrt(sum w |dst - R src R~|^2 / sum w), units of the points.
        success: (...) bool, ``status == Status.OK``.
        status: (...) int64 :class:`Status` codes.
        conditioning: (...) normalised eigengap of Horn's K in [0, 1]
            (0 = the rotor is not unique; see :mod:`gavision.solvers.rigid`).
            For ``method="reciprocal"``: |det| of the unit-normalised source frame.
        weights: (..., N) the weights used (ones when none were given: then a
            read-only broadcast view, as is ``inliers``).
        inliers: (..., N) bool, ``weights > 0``.
        num_inliers: (...) int64, number of inliers.
        num_iterations: (...) int64, 0 for the closed forms, IRLS iterations for
            :func:`gavision.refine_rigid`, hypotheses drawn with ``ransac=``.
        ransac_report: :class:`RansacReport` with ``ransac=``, else ``None``
            (keyword-only).
        noise_ratio: (...) consistency of the residual with the noise level the
            caller passed as ``noise=`` (sigma, per coordinate, units of dst): the
            reduced chi-square rmse^2 n / (sigma^2 (3 n - p)), n = number of inliers,
            p = 3 (rotation), 6 (rigid), 7 (similarity). About 1 when the residuals
            are what the noise explains; much larger when they are not (outliers,
            wrong correspondences, pure noise). 0 when ``noise`` was not given or
            3 n <= p (keyword-only; always finite).
        covariance: (..., d, d) with ``return_covariance=True``, else ``None``
            (keyword-only): sigma^2 (J^T W J)^-1 at the estimate over the tangent
            coordinates (d theta, d t[, d sigma]) of rotor x translation (x log-scale):
            R <- exp(d theta) R (radians, dst frame; the convention of
            :func:`gavision.absolute_pose_covariance`), t <- t + d t (units of dst),
            s <- s exp(d sigma); d = 3 (rotation), 6 (rigid), 7 (similarity, log-scale
            last); J the Jacobian of s R src_i R~ + t, W the final weights, sigma^2 =
            sum w r^2 / (3 n - d) with n the points of positive weight. Zeros for failed
            problems, 3 n <= d or a singular J^T W J.
    """

    rotor: Rotor
    rmse: Array
    success: Array
    status: Array
    conditioning: Array
    weights: Array
    inliers: Array
    num_inliers: Array
    num_iterations: Array
    ransac_report: RansacReport | None = field(default=None, kw_only=True)
    noise_ratio: Array = field(default=None, kw_only=True)
    covariance: Array | None = field(default=None, kw_only=True)

    def __post_init__(self) -> None:
        if self.noise_ratio is None:
            object.__setattr__(self, "noise_ratio", _zeros_like(self.rmse))


@dataclass(frozen=True, eq=False)
class RigidEstimate(RotationEstimate):
    """Result of :func:`gavision.estimate_rigid` / :func:`gavision.refine_rigid`: the
    fields of :class:`RotationEstimate` plus

    Attributes:
        translation: (..., 3) t, units of ``dst``.
        scale: (...) s (exactly 1 when ``scale=False``).

    ``rmse`` is sqrt(sum w |dst - (s R src R~ + t)|^2 / sum w).
    """

    translation: Array
    scale: Array

    def apply(self, points: Array) -> Array:
        """s R p R~ + t for points (..., M, 3) in the source frame."""
        comps, t, s, p = as_floats(
            ("rotor", "translation", "scale", "points"),
            self.rotor.components,
            self.translation,
            self.scale,
            points,
        )
        check_last_dim(p, "points", 3)
        return rigid_transform(comps, t, s, p)

    @property
    def pose(self) -> Pose:
        """tgt_from_src as a :class:`~gavision.Pose` (rotor + translation; ignores ``scale``)."""
        return Pose.from_estimate(self)

    @property
    def similarity(self) -> Similarity:
        """tgt_from_src as a :class:`~gavision.Similarity` (scale, rotor, translation)."""
        return Similarity.from_estimate(self)


@dataclass(frozen=True, eq=False)
class AbsolutePoseEstimate(BatchResult):
    """Result of :func:`gavision.estimate_absolute_pose` /
    :func:`gavision.refine_absolute_pose` (batch (...)).

    Attributes:
        rotor: :class:`Rotor` of shape (...): cam_from_world rotation.
        translation: (..., 3) cam_from_world translation (world units):
            x_cam = R X R~ + t.
        reprojection_rmse: (...) root mean square pixel error over the points with
            non-zero input weight, sqrt(sum |pi(x_cam) - u|^2 / count).
        success: (...) bool, ``status == Status.OK``.
        status: (...) int :class:`Status` codes.
        num_iterations: (...) int: LM iterations when refined, orthogonal-iteration
            iterations otherwise, 0 for the closed-form P3P, hypotheses drawn with
            ``ransac=``.
        weights: (..., N) final weights used (input weight times the robust-loss IRLS
            weight at the solution).
        inliers: (..., N) bool, ``weights > 0``.
        num_inliers: (...) int.
        ransac_report: :class:`RansacReport` with ``ransac=``, else ``None``
            (keyword-only).
        noise_ratio: (...) reduced chi-square of the reprojection error against the
            pixel noise sigma passed as ``noise=``: rmse^2 n / (sigma^2 (2 n - 6)),
            n = number of inliers; about 1 when the noise explains the residuals, 0
            when ``noise`` was not given or 2 n <= 6 (keyword-only; always finite).
        covariance: (..., 6, 6) covariance of the cam_from_world pose over (d theta, d t)
            with ``return_covariance=True`` (else None; keyword-only): the rotation
            perturbed on the left, R <- exp(d theta) R (d theta a rotation vector in
            radians), the translation in world units; sigma^2 (J^T W J)^-1 at the pose
            with W = ``weights`` and sigma^2 = sum W |r|^2 / (2 n - 6), n = num_inliers
            (as :func:`gavision.absolute_pose_covariance`); zeros for failed problems and
            where undefined (2 n <= 6, J^T W J singular).
        line_inliers: (..., M) bool with line correspondences (``lines2d=`` /
            ``lines3d=``, the PnPL path): the lines kept as inliers, by the same threshold
            as the points' (every line of positive weight without ``ransac=``); None
            otherwise (keyword-only).
    """

    rotor: Rotor
    translation: Array
    reprojection_rmse: Array
    success: Array
    status: Array
    num_iterations: Array
    weights: Array
    inliers: Array
    num_inliers: Array
    ransac_report: RansacReport | None = field(default=None, kw_only=True)
    noise_ratio: Array = field(default=None, kw_only=True)
    covariance: Array = field(default=None, kw_only=True)
    line_inliers: Array | None = field(default=None, kw_only=True)

    def __post_init__(self) -> None:
        if self.noise_ratio is None:
            object.__setattr__(self, "noise_ratio", _zeros_like(self.reprojection_rmse))

    @property
    def pose(self) -> Pose:
        """cam_from_world as a :class:`~gavision.Pose`: x_cam = R X R~ + t."""
        return Pose.from_estimate(self)

    @property
    def cam_from_world(self) -> Pose:
        """The same :class:`~gavision.Pose` under COLMAP's name."""
        return Pose.from_estimate(self)


@dataclass(frozen=True, eq=False)
class PrimitiveArrays:
    """Per-correspondence arrays of a motor problem, one entry per primitive kind.

    Attributes:
        points, lines, planes, point_to_plane: (..., N_kind) arrays (shape (..., 0) for
            a kind that was not given).
    """

    points: Array
    lines: Array
    planes: Array
    point_to_plane: Array


@dataclass(frozen=True, eq=False)
class MotorEstimate(BatchResult):
    """Result of :func:`gavision.estimate_motor` (batch shape ``(...)``), a
    :class:`BatchResult` (indexing, ``len``, iteration, ``to_dict``: the motor as its
    (..., 8) components, ``weights.points`` ... per kind).

    Attributes:
        motor: :class:`~gavision.Motor` of batch (...), tgt_from_src (dst ~ M src M~).
        rotor: its :class:`Rotor` (scalar >= 0); translation: (..., 3) t, so that
            points map as R x R~ + t.
        cost: (...) the final weighted geometric cost sum_k w_k |r_k|^2 (the robust
            weights included), see :func:`gavision.estimate_motor` for r_k.
        rmse: (...) sqrt(cost / sum_k w_k).
        success: (...) bool, ``status == Status.OK``; status: (...) int64 codes.
        conditioning: (...) smallest / largest eigenvalue of the Jacobi-scaled
            Gauss-Newton information matrix at the solution, in [0, 1] (0: a direction
            of motion the data do not determine, status DEGENERATE).
        weights: :class:`PrimitiveArrays` of the final weights (prior x robust x inlier).
        inliers: :class:`PrimitiveArrays` of bool masks (weight > 0 and residual within
            the RANSAC threshold, or 3 loss_scale for a robust loss, else weight > 0).
        num_inliers: (...) int64, inliers over all kinds.
        num_iterations: (...) int64, Gauss-Newton iterations (hypotheses drawn with
            ``ransac=``).
        ransac_report: :class:`RansacReport` with ``ransac=``, else ``None``.
    """

    motor: Any
    rotor: Rotor
    translation: Array
    cost: Array
    rmse: Array
    success: Array
    status: Array
    conditioning: Array
    weights: PrimitiveArrays
    inliers: PrimitiveArrays
    num_inliers: Array
    num_iterations: Array
    ransac_report: RansacReport | None = field(default=None, kw_only=True)

    @property
    def pose(self) -> Pose:
        """The same map as a :class:`~gavision.Pose`."""
        return Pose(self.rotor, self.translation)


@dataclass(frozen=True, eq=False)
class GeneralizedAbsolutePoseEstimate(AbsolutePoseEstimate):
    """Result of :func:`gavision.estimate_generalized_absolute_pose`: the fields of
    :class:`AbsolutePoseEstimate` for the rig's pose, ``rotor`` / ``translation`` being
    rig_from_world (x_rig = R X R~ + t), and

    Attributes:
        covariance: (6, 6) covariance of the pose over (d theta, d t): the rotation
            perturbed on the left, R <- exp(d theta) R (d theta a rotation vector, radians),
            the translation in world units; sigma^2 (J^T J)^-1 at the optimum over the
            inliers, sigma^2 = sum r^2 / (2 n - 6) (pixels^2). Zeros where undefined
            (failure, 2 n <= 6).
    """

    covariance: Array = field(default=None, kw_only=True)

    @property
    def rig_from_world(self) -> Pose:
        """The rig's pose as a :class:`~gavision.Pose`: x_rig = R X R~ + t."""
        return Pose.from_estimate(self)


@dataclass(frozen=True, eq=False)
class FocalPoseEstimate(AbsolutePoseEstimate):
    """Result of :func:`gavision.estimate_absolute_pose_focal`: the fields of
    :class:`AbsolutePoseEstimate` (cam_from_world) and

    Attributes:
        focal: () focal length in pixels (square pixels, the given principal point).
        covariance: (6, 6) covariance of the pose over (d theta, d t) (as
            :class:`GeneralizedAbsolutePoseEstimate`), the focal marginalised out.
        focal_variance: () variance of the focal (pixels^2).
    """

    covariance: Array = field(default=None, kw_only=True)
    focal: Array = field(default=None, kw_only=True)
    focal_variance: Array = field(default=None, kw_only=True)


@dataclass(frozen=True, eq=False)
class GeneralizedRelativePoseEstimate(BatchResult):
    """Result of :func:`gavision.estimate_generalized_relative_pose` (batch shape (...)).

    Attributes:
        rotor: :class:`Rotor` (...): rig2_from_rig1 rotation R.
        translation: (..., 3) rig2_from_rig1 translation t in the rig's metric units
            (X_rig2 = R X_rig1 R~ + t); zero on failure.
        cost: (...) RMS Sampson error over the inliers (pixels: the normalised-plane
            error times the mean focal of the match's two cameras).
        success: (...) bool, ``status == Status.OK``.
        status: (...) int :class:`Status` codes (DEGENERATE where the metric scale is
            unobservable, see the estimator).
        num_iterations: (...) int: RANSAC hypotheses.
        weights: (..., N) final weights (1 on the inliers, 0 elsewhere).
        inliers: (..., N) bool; num_inliers: (...) int.
        ransac_report: :class:`RansacReport` (keyword-only).
        covariance: (..., 6, 6) covariance of rig2_from_rig1 over (d theta, d t): the
            rotation perturbed on the left, R <- exp(d theta) R (d theta a rotation
            vector, radians), t <- t + d t (rig units); sigma^2 (J^T J)^-1 at the optimum
            over the inliers, J (n, 6) the Jacobian of the pixel Sampson residuals,
            sigma^2 = sum r^2 / (n - 6). Zeros where undefined (failure, n <= 6, a
            singular J^T J). The convention of
            :attr:`GeneralizedAbsolutePoseEstimate.covariance`.
    """

    rotor: Rotor
    translation: Array
    cost: Array
    success: Array
    status: Array
    num_iterations: Array
    weights: Array
    inliers: Array
    num_inliers: Array
    ransac_report: RansacReport | None = field(default=None, kw_only=True)
    covariance: Array = field(default=None, kw_only=True)

    @property
    def rig2_from_rig1(self) -> Pose:
        """The motion as a :class:`~gavision.Pose`: X_rig2 = R X_rig1 R~ + t."""
        return Pose.from_estimate(self)


@dataclass(frozen=True, eq=False)
class RelativePoseEstimate(BatchResult):
    """Result of :func:`estimate_relative_pose` (batch shape (...)).

    Attributes:
        rotor: :class:`Rotor` (...): cam2_from_cam1 rotation R (X2 = R X1 R~ + t).
        translation: (..., 3) unit translation direction t (zero on failure without model
            and for a pure rotation, where the rotor is the rotation-only fit).
        essential_matrix: (..., 3, 3) E = [t]x R (x2^T E x1 = 0 on normalised points).
        success: (...) bool, ``status == Status.OK``.
        status: (...) int :class:`Status` codes (see the module docstring).
        inliers: (..., N) bool; num_inliers: (...) int.
        num_iterations: (...) int: RANSAC hypotheses (0 without RANSAC).
        points3d: (..., N, 3) optimally triangulated points in camera 1's frame (units of
            |t| = 1; points without parallax come back far along their ray).
        depths: (..., N, 2) depths of the points along the rays in cameras 1 and 2
            (midpoint depths; non-positive = behind).
        cost: (...) RMS Sampson error over the inliers, in the threshold's units (pixels
            for pixel input).
        covariance: (..., 6, 6) covariance of the pose over (d theta, d t): the rotation
            perturbed on the left, R <- exp(d theta) R (d theta a rotation vector,
            radians), d t the change of the unit translation (|t| = 1 units);
            sigma^2 T (J^T J)^-1 T^T at the returned pose over its inliers, J (n, 5) the
            Jacobian of the Sampson residuals in the 5-dof tangent basis (d theta, b1, b2)
            of rotor x unit sphere, T = diag(I_3, [b1 b2]) (6 x 5), sigma^2 = sum r^2 /
            (n - 5). Rank 5: the direction (0, t) (the unobserved scale of t) has zero
            variance. Zeros where undefined (failure, pure rotation, n <= 5). With RANSAC,
            sigma^2 comes from the inliers at the threshold and is low by the truncation
            of the noise (about 0.77 x at a 2-sigma threshold).
    """

    rotor: Rotor
    translation: Array
    essential_matrix: Array
    success: Array
    status: Array
    inliers: Array
    num_inliers: Array
    num_iterations: Array
    points3d: Array
    depths: Array
    cost: Array
    covariance: Array = field(default=None, kw_only=True)


@dataclass(frozen=True, eq=False)
class HomographyEstimate(BatchResult):
    """Result of :func:`estimate_homography` (batch (...)).

    Attributes:
        matrix: (..., 3, 3) H with x2 ~ H x1 (pixels), scaled so that H[2, 2] = 1 when it
            is not near zero (as ``cv2.findHomography``), identity on failure.
        success, status, inliers (..., N), num_inliers, num_iterations (RANSAC hypotheses).
        cost: (...) RMS symmetric transfer error over the inliers (pixels), per direction:
            sqrt(sum (|x2 - pi(H x1)|^2 + |x1 - pi(H^-1 x2)|^2) / (2 num_inliers)).
    """

    matrix: Array
    success: Array
    status: Array
    inliers: Array
    num_inliers: Array
    num_iterations: Array
    cost: Array


@dataclass(frozen=True, eq=False)
class HomographyDecomposition(BatchResult):
    """Result of :func:`decompose_homography` (batch (...), four solution slots).

    Attributes:
        rotors: :class:`Rotor` (..., 4): R of H = R + t n^T / d.
        translations: (..., 4, 3) t / d (d > 0 the plane's distance from camera 1).
        normals: (..., 4, 3) unit plane normals n in camera 1's frame (n^T X1 = d).
        valid: (..., 4) bool: all four without points; with points, the physically valid
            ones (plane in front of both cameras for every point).
        num_valid: (...) int.
        rotation_only: (...) bool, H is a rotation (t = 0, n undetermined).
    """

    _batch_field = "num_valid"

    rotors: Rotor
    translations: Array
    normals: Array
    valid: Array
    num_valid: Array
    rotation_only: Array


@dataclass(frozen=True, eq=False)
class FundamentalEstimate(BatchResult):
    """Result of :func:`estimate_fundamental` (batch (...)).

    Attributes:
        matrix: (..., 3, 3) rank-2 F with x2^T F x1 = 0 (pixels), unit Frobenius norm
            (F[2, 2] = 1 scaling is left to the OpenCV front end).
        success, status, inliers (..., N), num_inliers, num_iterations.
        cost: (...) RMS Sampson error over the inliers (pixels).
    """

    matrix: Array
    success: Array
    status: Array
    inliers: Array
    num_inliers: Array
    num_iterations: Array
    cost: Array


@dataclass(frozen=True, eq=False)
class Triangulation(BatchResult):
    """Result of :func:`triangulate_points` (batch (..., N)).

    Attributes:
        points3d: (..., N, 3) points in camera 1's frame.
        depths: (..., N, 2) depths z of the points in cameras 1 and 2.
        in_front: (..., N) bool, both depths positive.
        parallax: (..., N) angle (rad) between the two rays at the point.
    """

    _batch_field = "in_front"

    points3d: Array
    depths: Array
    in_front: Array
    parallax: Array


@dataclass(frozen=True, eq=False)
class TwoViewGeometry(BatchResult):
    """Result of :func:`gavision.two_view.estimate_two_view_geometry` (batch shape (...)).

    The configuration follows pycolmap's ``TwoViewGeometryConfiguration`` (the integer
    codes of :data:`gavision.two_view.CONFIGURATIONS`): ``DEGENERATE`` (no model has enough
    support), ``CALIBRATED`` (E, with cameras), ``UNCALIBRATED`` (F, without cameras),
    ``PLANAR`` (the homography explains at least ``PLANAR_RATIO`` of the epipolar inliers
    with parallax: relative pose defined), ``PANORAMIC`` (a pure rotation: the rotation is
    defined, the translation is not) and ``PLANAR_OR_PANORAMIC`` (H dominates without
    cameras, so the two cannot be told apart).

    Attributes:
        config: (...) int configuration code.
        E: (..., 3, 3) essential matrix (zero without cameras or without a model).
        F: (..., 3, 3) fundamental matrix in pixels (F = K2^-T E K1^-1 with cameras).
        H: (..., 3, 3) homography x2 ~ H x1 in pixels (identity without a model).
        inliers_epipolar: (..., N) bool, inliers of E (or F); inliers_homography: (..., N).
        num_inliers_epipolar, num_inliers_homography: (...) int.
        rotor: :class:`Rotor` (...): cam2_from_cam1 rotation where defined (CALIBRATED,
            PLANAR, PANORAMIC), identity otherwise.
        translation: (..., 3) unit translation where defined (CALIBRATED, PLANAR), zero
            otherwise (PANORAMIC: undefined).
        pose_defined: (...) bool, rotation and translation both defined.
    """

    _batch_field = "config"

    config: Array
    E: Array
    F: Array
    H: Array
    inliers_epipolar: Array
    inliers_homography: Array
    num_inliers_epipolar: Array
    num_inliers_homography: Array
    rotor: Rotor
    translation: Array
    pose_defined: Array
