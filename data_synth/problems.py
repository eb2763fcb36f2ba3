"""Seeded synthetic problems with ground truth: 3D-3D correspondences and absolute pose.

Everything is drawn from ``numpy.random.default_rng(seed)`` in a fixed order, generated in
float64 and fully vectorised over problems and points (no Python loop over either), so the
same arguments always give bit-identical arrays.

Conventions (gavision's, see ARCHITECTURE.md):

* rotors are components ``(s, b23, b31, b12)``, ``R v R~`` = scipy
  ``Rotation.from_quat((-b23, -b31, -b12, s))``;
* 3D-3D: ``dst = scale R src R~ + translation (+ noise)`` (``tgt_from_src``);
* PnP: ``x_cam = R X R~ + translation`` (``cam_from_world``), pixels by
  :class:`gavision.camera.Camera` (OpenCV's model).
"""

from __future__ import annotations

import dataclasses
import json
import numbers
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from gavision.kernels import rotor as _K
from gavision.camera import Camera
from gavision.errors import OptionError
from gavision.rotor import Rotor

__all__ = [
    "CONFIGURATIONS",
    "AbsolutePoseProblems",
    "Correspondence3DProblems",
    "load",
    "make_3d3d",
    "make_absolute_pose",
    "random_rotors",
    "rotors_from_axis_angle",
]

CONFIGURATIONS = ("random", "coplanar", "collinear", "near_pi", "exact_pi", "large_offset")

LARGE_OFFSET = 1e6  # magnitude of the point offset and translation in "large_offset"


# ---------------------------------------------------------------------------------------------
# rotors
# ---------------------------------------------------------------------------------------------
def random_rotors(rng: np.random.Generator, num: int) -> np.ndarray:
    """(num, 4) rotors uniform on S^3 (normalised 4D gaussians), canonical sign s >= 0."""
    g = rng.standard_normal((num, 4))
    g /= np.linalg.norm(g, axis=-1, keepdims=True)
    return np.where(g[:, :1] < 0, -g, g)


def rotors_from_axis_angle(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Rotor ``exp(-angle I n / 2) = cos(angle/2) - sin(angle/2) I n`` for unit axes n.

    ``I n`` has components ``(n1, n2, n3)`` on ``(e23, e31, e12)``, so the bivector part is
    ``-sin(angle/2) n``. For ``angle == pi`` the scalar is set to exactly 0.
    """
    half = 0.5 * np.asarray(angle, dtype=np.float64)
    s = np.where(half == 0.5 * np.pi, 0.0, np.cos(half))
    return np.concatenate([s[..., None], -np.sin(half)[..., None] * axis], axis=-1)


def _unit_vectors(rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
    g = rng.standard_normal(shape + (3,))
    return g / np.linalg.norm(g, axis=-1, keepdims=True)


def _rotation_angle(rotor: np.ndarray) -> np.ndarray:
    return 2.0 * np.arctan2(np.linalg.norm(rotor[..., 1:], axis=-1), np.abs(rotor[..., 0]))


def _count(ratio: float, n: int) -> int:
    """round(ratio * n), halves rounded up (not Python's banker's rounding)."""
    return int(np.floor(ratio * n + 0.5))


def _random_subsets(rng: np.random.Generator, p: int, n: int) -> np.ndarray:
    """(p, n) independent random permutations of range(n), one a row."""
    return np.argsort(rng.random((p, n)), axis=-1, kind="stable")


# argument checks: every one raises OptionError naming the argument (never a builtin
# int() / float() error); integral floats such as 10.0 are accepted for counts
def _check_int(value: Any, name: str, minimum: int) -> int:
    ok = not isinstance(value, (bool, np.bool_)) and isinstance(value, (numbers.Real, np.number))
    if ok:
        v = float(value)
        ok = np.isfinite(v) and v.is_integer() and int(v) >= minimum
    if not ok:
        raise OptionError(f"{name}: expected an integer >= {minimum}, got {value!r}")
    return int(value)


def _check_real(value: Any, name: str) -> float:
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (numbers.Real, np.number)):
        raise OptionError(f"{name}: expected a finite real number, got {value!r}")
    v = float(value)
    if not np.isfinite(v):
        raise OptionError(f"{name}: expected a finite real number, got {value!r}")
    return v


def _check_ratio(value: float, name: str) -> float:
    v = _check_real(value, name)
    if not 0.0 <= v <= 1.0:
        raise OptionError(f"{name}: expected a value in [0, 1], got {value!r}")
    return v


def _check_nonneg(value: float, name: str) -> float:
    v = _check_real(value, name)
    if not v >= 0.0:
        raise OptionError(f"{name}: expected a finite value >= 0, got {value!r}")
    return v


def _check_positive(value: float, name: str) -> float:
    v = _check_real(value, name)
    if not v > 0.0:
        raise OptionError(f"{name}: expected a positive finite number, got {value!r}")
    return v


def _check_pair(value: Any, name: str) -> tuple[float, float]:
    if isinstance(value, (str, bytes)) or not isinstance(value, (Sequence, np.ndarray)) or len(value) != 2:
        raise OptionError(f"{name}: expected a pair (lo, hi) of numbers, got {value!r}")
    return _check_real(value[0], name), _check_real(value[1], name)


def _check_seed(value: Any) -> int:
    return _check_int(value, "seed", 0)


def _check_flag(value: Any, name: str, allow_none: bool = False) -> Any:
    if (value is None and allow_none) or isinstance(value, (bool, np.bool_)):
        return value if value is None else bool(value)
    raise OptionError(f"{name}: expected True or False{' or None' if allow_none else ''}, got {value!r}")


def _check_dtype(value: Any) -> np.dtype:
    try:
        dt = np.dtype(value)
    except TypeError:
        raise OptionError(f"dtype: expected a floating dtype, got {value!r}") from None
    if dt.kind != "f":
        raise OptionError(f"dtype: expected a floating dtype, got {dt}")
    return dt


# ---------------------------------------------------------------------------------------------
# common dataset behaviour
# ---------------------------------------------------------------------------------------------
class _Dataset:
    """Shared save / load / subset for the frozen problem dataclasses.

    Array fields are stored as ``.npz`` entries, the scalar generation parameters as one JSON
    string (entry ``__meta__``), so a round trip is exact.
    """

    _ARRAYS: ClassVar[tuple[str, ...]] = ()
    _KIND: ClassVar[str] = ""

    def __len__(self) -> int:
        return int(getattr(self, self._ARRAYS[0]).shape[0])

    def as_rotor(self) -> Rotor:
        """The ground-truth rotors as a :class:`gavision.Rotor` of shape (P,)."""
        return Rotor(self.rotor)

    @property
    def num_problems(self) -> int:
        return len(self)

    @property
    def num_points(self) -> int:
        return int(getattr(self, self._ARRAYS[0]).shape[1])

    def _meta(self) -> dict[str, Any]:
        out = {}
        for f in dataclasses.fields(self):  # type: ignore[arg-type]
            if f.name not in self._ARRAYS:
                v = getattr(self, f.name)
                out[f.name] = list(v) if isinstance(v, tuple) else v
        return out

    def subset(self, index: Any) -> Any:
        """The problems ``index`` (int, slice, int array or bool mask), as the same type.

        An int keeps the problem axis (P = 1)."""
        if isinstance(index, (int, np.integer)):
            index = [int(index)]
        arrays = {n: getattr(self, n)[index] for n in self._ARRAYS}
        return dataclasses.replace(self, **arrays)  # type: ignore[type-var]

    def save(self, path: str | Path) -> None:
        """Write an ``.npz`` file (uncompressed, exact) that :meth:`load` reads back."""
        meta = {"kind": self._KIND, "params": self._meta()}
        arrays = {n: getattr(self, n) for n in self._ARRAYS}
        with open(path, "wb") as fh:
            np.savez(fh, __meta__=np.array(json.dumps(meta)), **arrays)

    @classmethod
    def load(cls, path: str | Path) -> Any:
        """Read a file written by :meth:`save`; ``ValueError`` if it holds another kind."""
        with np.load(path, allow_pickle=False) as z:
            meta = json.loads(str(z["__meta__"]))
            if meta.get("kind") != cls._KIND:
                raise ValueError(f"{path}: holds a {meta.get('kind')!r} dataset, not {cls._KIND!r}")
            arrays = {n: z[n] for n in cls._ARRAYS}
        params = meta["params"]
        for f in dataclasses.fields(cls):  # type: ignore[arg-type]
            if f.name in params and isinstance(params[f.name], list):
                params[f.name] = tuple(params[f.name])
        return cls(**arrays, **params)


# ---------------------------------------------------------------------------------------------
# 3D-3D
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class Correspondence3DProblems(_Dataset):
    """P problems of N 3D-3D correspondences with ground truth.

    Attributes:
        src: (P, N, 3) source points.
        dst: (P, N, 3) target points; inliers are ``scale R src R~ + translation + noise``,
            outliers are uniform in the scaled-up bounding box of the problem's clean targets.
        rotor: (P, 4) float64 ground-truth rotor components (s, b23, b31, b12), s >= 0
            (except "exact_pi", where s == 0 exactly).
        translation: (P, 3) float64. scale: (P,) float64 (1 unless ``scale_range`` says so).
        inlier_mask: (P, N) bool, False exactly at the round(outlier_ratio * N) outliers.
        noise, outlier_ratio, scale_range, configuration, seed: the generation parameters.
        through_origin: for "coplanar", which problems' planes pass through the origin
            (``None`` = even-indexed problems do, odd ones do not).
        dtype: name of the dtype of ``src`` / ``dst``.
    """

    src: np.ndarray
    dst: np.ndarray
    rotor: np.ndarray
    translation: np.ndarray
    scale: np.ndarray
    inlier_mask: np.ndarray
    noise: float = 0.0
    outlier_ratio: float = 0.0
    scale_range: tuple[float, float] = (1.0, 1.0)
    configuration: str = "random"
    seed: int = 0
    through_origin: bool | None = None
    dtype: str = "float64"

    _ARRAYS: ClassVar[tuple[str, ...]] = (
        "src",
        "dst",
        "rotor",
        "translation",
        "scale",
        "inlier_mask",
    )
    _KIND: ClassVar[str] = "3d3d"

    @property
    def rotation_matrix(self) -> np.ndarray:
        """(P, 3, 3) ground-truth rotation matrices."""
        return _K.rotor_to_matrix(self.rotor)

    @property
    def angle(self) -> np.ndarray:
        """(P,) ground-truth rotation angles in radians, in [0, pi]."""
        return _rotation_angle(self.rotor)

    def transform(self, points: np.ndarray) -> np.ndarray:
        """Apply the ground truth ``scale R p R~ + translation`` to (P, M, 3) points."""
        p = np.asarray(points, dtype=np.float64)
        return (
            self.scale[:, None, None] * _K.rotor_apply(self.rotor[:, None, :], p)
            + self.translation[:, None, :]
        )


def make_3d3d(
    num_problems: int,
    num_points: int,
    *,
    noise: float = 0.0,
    outlier_ratio: float = 0.0,
    scale_range: Sequence[float] = (1.0, 1.0),
    configuration: str = "random",
    seed: int = 0,
    dtype: Any = np.float64,
    through_origin: bool | None = None,
) -> Correspondence3DProblems:
    """Generate seeded 3D-3D registration problems ``dst = s R src R~ + t + noise``.

    Args:
        num_problems: P >= 1. num_points: N >= 1 (>= 2 for "collinear", >= 3 for "coplanar").
        noise: isotropic gaussian sigma added to every ``dst`` (world units) before outliers.
        outlier_ratio: in [0, 1]; exactly ``round(outlier_ratio * N)`` targets per problem
            (halves up) are replaced by points uniform in the problem's clean-target bounding
            box enlarged 1.5x about its centre (each half-extent at least 10% of the largest).
        scale_range: (lo, hi) with 0 < lo <= hi: scales uniform in it (exactly lo if lo == hi).
        configuration:
            "random": src uniform in the cube [-1, 1]^3, rotors uniform on S^3;
            "coplanar": src uniform on a 2x2 square of a random plane (normal uniform on S^2);
                per ``through_origin`` the plane passes through the origin (pycolmap rejects
                these) or lies at distance 0.5..2 from it;
            "collinear": src on a random line (direction uniform, offset gaussian), |lambda|<=1;
            "near_pi": rotation angle pi - delta, delta log-uniform in [1e-6, 1e-3];
            "exact_pi": angle exactly pi (rotor scalar exactly 0, unit random axis);
            "large_offset": src cube shifted by a random vector of norm 1e6, translation
                gaussian with sigma 1e6.
            Other than "large_offset", translations are standard gaussian.
        seed: seed of ``numpy.random.default_rng``.
        dtype: dtype of ``src`` and ``dst`` (generated in float64, then cast); ground truth
            stays float64.
        through_origin: see "coplanar" (None: alternate, True: all, False: none).

    Returns:
        :class:`Correspondence3DProblems`.

    Raises:
        OptionError: invalid counts, ratios, ranges or configuration.
    """
    P = _check_int(num_problems, "num_problems", 1)
    min_points = {"collinear": 2, "coplanar": 3}.get(configuration, 1) if isinstance(
        configuration, str) else 1
    N = _check_int(num_points, "num_points", min_points)
    noise = _check_nonneg(noise, "noise")
    outlier_ratio = _check_ratio(outlier_ratio, "outlier_ratio")
    if not isinstance(configuration, str) or configuration not in CONFIGURATIONS:
        raise OptionError(f"configuration: expected one of {CONFIGURATIONS}, got {configuration!r}")
    lo, hi = _check_pair(scale_range, "scale_range")
    if not (0.0 < lo <= hi):
        raise OptionError(f"scale_range: expected 0 < lo <= hi, got {tuple(scale_range)!r}")
    out_dtype = _check_dtype(dtype)
    through_origin = _check_flag(through_origin, "through_origin", allow_none=True)
    seed = _check_seed(seed)
    rng = np.random.default_rng(seed)

    # rotors
    if configuration == "near_pi":
        delta = 10.0 ** rng.uniform(-6.0, -3.0, P)
        rotor = rotors_from_axis_angle(_unit_vectors(rng, (P,)), np.pi - delta)
    elif configuration == "exact_pi":
        axis = _unit_vectors(rng, (P,))
        rotor = np.concatenate([np.zeros((P, 1)), -axis], axis=-1)
    else:
        rotor = random_rotors(rng, P)

    # source points
    if configuration == "coplanar":
        normal = _unit_vectors(rng, (P,))
        helper = np.where(np.abs(normal[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
        u = np.cross(normal, helper)
        u /= np.linalg.norm(u, axis=-1, keepdims=True)
        v = np.cross(normal, u)
        ab = rng.uniform(-1.0, 1.0, (P, N, 2))
        dist = rng.uniform(0.5, 2.0, P)
        if through_origin is None:
            dist = np.where(np.arange(P) % 2 == 0, 0.0, dist)
        elif through_origin:
            dist = np.zeros(P)
        src = (
            dist[:, None, None] * normal[:, None, :]
            + ab[..., :1] * u[:, None, :]
            + ab[..., 1:] * v[:, None, :]
        )
    elif configuration == "collinear":
        direction = _unit_vectors(rng, (P,))
        offset = rng.standard_normal((P, 3))
        lam = rng.uniform(-1.0, 1.0, (P, N, 1))
        src = offset[:, None, :] + lam * direction[:, None, :]
    else:
        src = rng.uniform(-1.0, 1.0, (P, N, 3))
        if configuration == "large_offset":
            src = src + LARGE_OFFSET * _unit_vectors(rng, (P,))[:, None, :]

    t_sigma = LARGE_OFFSET if configuration == "large_offset" else 1.0
    translation = t_sigma * rng.standard_normal((P, 3))
    scale = np.full(P, lo) if lo == hi else rng.uniform(lo, hi, P)

    dst = scale[:, None, None] * _K.rotor_apply(rotor[:, None, :], src) + translation[:, None, :]
    if noise > 0:
        dst = dst + noise * rng.standard_normal((P, N, 3))

    inlier_mask = np.ones((P, N), dtype=bool)
    m = _count(outlier_ratio, N)
    if m > 0:
        idx = _random_subsets(rng, P, N)[:, :m]
        np.put_along_axis(inlier_mask, idx, False, axis=-1)
        lo_b, hi_b = dst.min(axis=1), dst.max(axis=1)
        centre, half = 0.5 * (lo_b + hi_b), 0.5 * (hi_b - lo_b)
        half = 1.5 * np.maximum(half, 0.1 * half.max(axis=-1, keepdims=True))
        fake = centre[:, None, :] + half[:, None, :] * rng.uniform(-1.0, 1.0, (P, m, 3))
        rows = np.arange(P)[:, None]
        dst = dst.copy()
        dst[rows, idx] = fake

    return Correspondence3DProblems(
        src=src.astype(out_dtype),
        dst=dst.astype(out_dtype),
        rotor=rotor,
        translation=translation,
        scale=scale,
        inlier_mask=inlier_mask,
        noise=noise,
        outlier_ratio=outlier_ratio,
        scale_range=(lo, hi),
        configuration=configuration,
        seed=int(seed),
        through_origin=through_origin,
        dtype=out_dtype.name,
    )


# ---------------------------------------------------------------------------------------------
# absolute pose
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class AbsolutePoseProblems(_Dataset):
    """P absolute-pose (PnP) problems of N 2D-3D correspondences with ground truth.

    Attributes:
        points2d: (P, N, 2) observed pixels (distorted when ``dist`` is non-zero, OpenCV
            model); inliers are the projection of ``points3d`` (+ pixel noise), outliers are
            uniform random pixels in the image.
        points3d: (P, N, 3) world points.
        rotor: (P, 4) and translation: (P, 3): cam_from_world, ``x_cam = R X R~ + t``.
        inlier_mask: (P, N) bool, False exactly at the round(outlier_ratio * N) outliers.
        in_front_mask: (P, N) bool, False exactly at the round(behind_camera_ratio * N)
            points placed behind the camera (disjoint from the outliers). Their pixels are
            still the (noisy) projection of ``x_cam`` computed by division by z, i.e. the pixel
            of the mirrored point in front: they reproject perfectly but violate cheirality.
            They count as inliers in ``inlier_mask``.
        K: (3, 3) intrinsics. dist: (5,) or (8,) OpenCV coefficients (zeros if none).
        image_size: (width, height) in pixels.
        pixel_noise, outlier_ratio, behind_camera_ratio, planar, depth_range, seed: the
            generation parameters.
    """

    points2d: np.ndarray
    points3d: np.ndarray
    rotor: np.ndarray
    translation: np.ndarray
    inlier_mask: np.ndarray
    in_front_mask: np.ndarray
    K: np.ndarray
    dist: np.ndarray
    image_size: tuple[int, int] = (640, 480)
    pixel_noise: float = 0.0
    outlier_ratio: float = 0.0
    behind_camera_ratio: float = 0.0
    planar: bool = False
    depth_range: tuple[float, float] = (2.0, 10.0)
    seed: int = 0

    _ARRAYS: ClassVar[tuple[str, ...]] = (
        "points2d",
        "points3d",
        "rotor",
        "translation",
        "inlier_mask",
        "in_front_mask",
    )
    _KIND: ClassVar[str] = "absolute_pose"

    def subset(self, index: Any) -> AbsolutePoseProblems:
        if isinstance(index, (int, np.integer)):
            index = [int(index)]
        arrays = {n: getattr(self, n)[index] for n in self._ARRAYS}
        return dataclasses.replace(self, **arrays)

    def save(self, path: str | Path) -> None:
        meta = {"kind": self._KIND, "params": self._meta()}
        arrays = {n: getattr(self, n) for n in self._ARRAYS}
        with open(path, "wb") as fh:
            np.savez(fh, __meta__=np.array(json.dumps(meta)), K=self.K, dist=self.dist, **arrays)

    @classmethod
    def load(cls, path: str | Path) -> AbsolutePoseProblems:
        with np.load(path, allow_pickle=False) as z:
            meta = json.loads(str(z["__meta__"]))
            if meta.get("kind") != cls._KIND:
                raise ValueError(f"{path}: holds a {meta.get('kind')!r} dataset, not {cls._KIND!r}")
            arrays = {n: z[n] for n in cls._ARRAYS + ("K", "dist")}
        params = meta["params"]
        for key in ("image_size", "depth_range"):
            params[key] = tuple(params[key])
        params.pop("K", None)
        params.pop("dist", None)
        return cls(**arrays, **params)

    def _meta(self) -> dict[str, Any]:
        out = super()._meta()
        out.pop("K", None)
        out.pop("dist", None)
        return out

    @property
    def camera(self) -> Camera:
        """The :class:`gavision.camera.Camera` (with image size)."""
        w, h = self.image_size
        return Camera.from_matrix(self.K, self.dist, width=w, height=h)

    @property
    def points_in_cam(self) -> np.ndarray:
        """(P, N, 3) ground-truth camera-frame points ``R X R~ + t``."""
        return _K.rotor_apply(self.rotor[:, None, :], self.points3d) + self.translation[:, None, :]

    @property
    def rotation_matrix(self) -> np.ndarray:
        return _K.rotor_to_matrix(self.rotor)


def make_absolute_pose(
    num_problems: int,
    num_points: int,
    *,
    fx: float = 800.0,
    fy: float = 800.0,
    cx: float | None = None,
    cy: float | None = None,
    image_size: tuple[int, int] = (640, 480),
    dist: Sequence[float] | np.ndarray | None = None,
    depth_range: tuple[float, float] = (2.0, 10.0),
    pixel_noise: float = 0.0,
    outlier_ratio: float = 0.0,
    planar: bool = False,
    behind_camera_ratio: float = 0.0,
    seed: int = 0,
) -> AbsolutePoseProblems:
    """Generate seeded PnP problems with ground-truth cam_from_world poses.

    Non-planar: pixels are drawn uniform in the image ``[0, w] x [0, h]``, undistorted
    (:meth:`Camera.unproject`), lifted to depths (z) uniform in ``depth_range`` and mapped to
    the world by the inverse of a random pose (rotor uniform on S^3, translation standard
    gaussian). ``points2d`` is then recomputed by projecting the camera-frame points, so
    noise-free inliers reproduce it to rounding (even where undistortion is inexact).

    Planar (``planar=True``): the world points lie exactly on the world plane z = 0. The plane
    is seen tilted by up to 45 degrees (less for wide fields of view, so every image ray meets
    it in front), crossing the optical axis at a depth uniform in ``depth_range``; the pixels
    are uniform in the image and the depths follow from the plane (they may leave
    ``depth_range``). Points mirrored behind the camera (``behind_camera_ratio``) leave the
    plane (their world z is not 0).

    With a distortion that folds inside the image (``Camera.max_radius`` smaller than the
    corners' radius), pixels beyond the fold have no preimage: their points are lifted along
    the best-effort bearing, so their ``points2d`` (the exact projection) lie elsewhere.

    Args:
        num_problems, num_points: P >= 1, N >= 1.
        fx, fy, cx, cy: intrinsics in pixels; cx, cy default to the image centre.
        image_size: (width, height).
        dist: OpenCV coefficients (4, 5 or 8) or None.
        depth_range: (near, far) with 0 < near <= far, camera z in world units.
        pixel_noise: gaussian sigma (pixels) added to every inlier pixel.
        outlier_ratio: exactly round(ratio * N) points (halves up) get a uniform random pixel.
        planar: see above.
        behind_camera_ratio: exactly round(ratio * N) points, disjoint from the outliers, are
            mirrored through the camera centre (x_cam -> -x_cam): negative depth, same pixel
            (see :class:`AbsolutePoseProblems`). outlier count + behind count must be <= N.
        seed: seed of ``numpy.random.default_rng``.

    Raises:
        OptionError: invalid counts, ratios, ranges or intrinsics.
    """
    P = _check_int(num_problems, "num_problems", 1)
    N = _check_int(num_points, "num_points", 1)
    if isinstance(image_size, (str, bytes)) or not isinstance(image_size, (Sequence, np.ndarray)) \
            or len(image_size) != 2:
        raise OptionError(f"image_size: expected (width, height), got {image_size!r}")
    w, h = (_check_int(v, "image_size", 1) for v in image_size)
    fx, fy = _check_positive(fx, "fx"), _check_positive(fy, "fy")
    cx = None if cx is None else _check_real(cx, "cx")
    cy = None if cy is None else _check_real(cy, "cy")
    pixel_noise = _check_nonneg(pixel_noise, "pixel_noise")
    outlier_ratio = _check_ratio(outlier_ratio, "outlier_ratio")
    behind_camera_ratio = _check_ratio(behind_camera_ratio, "behind_camera_ratio")
    planar = _check_flag(planar, "planar")
    seed = _check_seed(seed)
    near, far = _check_pair(depth_range, "depth_range")
    if not (0.0 < near <= far):
        raise OptionError(f"depth_range: expected 0 < near <= far, got {tuple(depth_range)!r}")
    m_out, m_behind = _count(outlier_ratio, N), _count(behind_camera_ratio, N)
    if m_out + m_behind > N:
        raise OptionError(
            f"outlier_ratio, behind_camera_ratio: {m_out} outliers + {m_behind} points behind "
            f"the camera exceed num_points={N}"
        )
    cx = w / 2.0 if cx is None else float(cx)
    cy = h / 2.0 if cy is None else float(cy)
    cam = Camera.from_matrix(
        [[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]], dist, width=w, height=h
    )
    rng = np.random.default_rng(seed)

    rotor = random_rotors(rng, P)
    pix = rng.uniform(0.0, 1.0, (P, N, 2)) * np.array([w, h], dtype=np.float64)
    bearings = cam.unproject(pix)
    rays = bearings / bearings[..., 2:3]  # (xn, yn, 1)
    if planar:
        # plane normal in the camera frame, tilted from the optical axis by <= max_tilt
        corners = np.array([[0.0, 0.0], [w, 0.0], [0.0, h], [w, h]])
        half_fov = float(np.max(np.arccos(np.clip(cam.unproject(corners)[:, 2], -1, 1))))
        max_tilt = min(np.deg2rad(45.0), max(0.0, np.deg2rad(80.0) - half_fov))
        tilt = rng.uniform(0.0, max_tilt, P)
        phi = rng.uniform(0.0, 2 * np.pi, P)
        n_c = np.stack([np.sin(tilt) * np.cos(phi), np.sin(tilt) * np.sin(phi), np.cos(tilt)], -1)
        z0 = rng.uniform(near, far, P)  # depth where the optical axis meets the plane
        # plane n.x = n.(0, 0, z0); ray lambda (xn, yn, 1): lambda = n_z z0 / (n . ray)
        lam = (n_c[:, 2] * z0)[:, None] / np.einsum("pk,pnk->pn", n_c, rays)
        x_cam = lam[..., None] * rays
        # world frame: origin at (0, 0, z0), world e3 = n_c, random in-plane rotation:
        # the cam_from_world rotation R maps e3 -> n_c; t = (0, 0, z0).
        spin = rng.uniform(0.0, 2 * np.pi, P)
        r_spin = rotors_from_axis_angle(np.array([[0.0, 0.0, 1.0]]), spin)
        axis = np.cross(np.array([0.0, 0.0, 1.0]), n_c)
        an = np.linalg.norm(axis, axis=-1, keepdims=True)
        axis = np.where(an > 0, axis / np.where(an > 0, an, 1.0), [[1.0, 0.0, 0.0]])
        r_tilt = rotors_from_axis_angle(axis, tilt)
        rotor = _K.even_mul(r_tilt, r_spin)  # spin about world z first, then tilt
        rotor = np.where(rotor[:, :1] < 0, -rotor, rotor)
        translation = np.stack([np.zeros(P), np.zeros(P), z0], -1)
        X = _K.rotor_apply(_K.even_reverse(rotor)[:, None, :], x_cam - translation[:, None, :])
        X[..., 2] = 0.0
    else:
        depth = rng.uniform(near, far, (P, N, 1))
        x_cam = depth * rays
        translation = rng.standard_normal((P, 3))
        X = _K.rotor_apply(_K.even_reverse(rotor)[:, None, :], x_cam - translation[:, None, :])

    perm = _random_subsets(rng, P, N)
    rows = np.arange(P)[:, None]
    in_front = np.ones((P, N), dtype=bool)
    inlier = np.ones((P, N), dtype=bool)
    if m_behind > 0:
        behind_idx = perm[:, m_out : m_out + m_behind]
        in_front[rows, behind_idx] = False
        # mirror through the camera centre in the camera frame; keep exactly R X + t consistent
        xc = _K.rotor_apply(rotor[:, None, :], X) + translation[:, None, :]
        xc = np.where(in_front[..., None], xc, -xc)
        X = _K.rotor_apply(_K.even_reverse(rotor)[:, None, :], xc - translation[:, None, :])
        if planar:
            X[..., 2] = np.where(in_front, 0.0, X[..., 2])
    x_cam = _K.rotor_apply(rotor[:, None, :], X) + translation[:, None, :]
    points2d = cam.project(x_cam)
    if pixel_noise > 0:
        points2d = points2d + pixel_noise * rng.standard_normal((P, N, 2))
    if m_out > 0:
        out_idx = perm[:, :m_out]
        inlier[rows, out_idx] = False
        fake = rng.uniform(0.0, 1.0, (P, m_out, 2)) * np.array([w, h], dtype=np.float64)
        points2d[rows, out_idx] = fake

    return AbsolutePoseProblems(
        points2d=points2d,
        points3d=X,
        rotor=rotor,
        translation=translation,
        inlier_mask=inlier,
        in_front_mask=in_front,
        K=cam.K,
        dist=cam.dist,
        image_size=(w, h),
        pixel_noise=pixel_noise,
        outlier_ratio=outlier_ratio,
        behind_camera_ratio=behind_camera_ratio,
        planar=bool(planar),
        depth_range=(near, far),
        seed=int(seed),
    )


def load(path: str | Path) -> Correspondence3DProblems | AbsolutePoseProblems:
    """Load either dataset kind from an ``.npz`` file written by ``save``."""
    with np.load(path, allow_pickle=False) as z:
        kind = json.loads(str(z["__meta__"])).get("kind")
    for cls in (Correspondence3DProblems, AbsolutePoseProblems):
        if cls._KIND == kind:
            return cls.load(path)
    raise ValueError(f"{path}: unknown dataset kind {kind!r}")
