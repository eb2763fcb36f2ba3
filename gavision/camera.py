"""Pinhole cameras with OpenCV's lens distortion, for numpy and torch.

Projection of a point ``X = (x, y, z)`` given in the camera frame (``x_in_cam``,
OpenCV axes: x right, y down, z forward), in pixels::

    xn, yn = x / z, y / z                                   (normalised coordinates)
    r2     = xn^2 + yn^2
    radial = (1 + k1 r2 + k2 r2^2 + k3 r2^3) / (1 + k4 r2 + k5 r2^2 + k6 r2^3)
    xd     = xn radial + 2 p1 xn yn + p2 (r2 + 2 xn^2) + s1 r2 + s2 r2^2
    yd     = yn radial + p1 (r2 + 2 yn^2) + 2 p2 xn yn + s3 r2 + s4 r2^2
    (xt, yt, wt) = T(tau_x, tau_y) (xd, yd, 1)              (tilted sensor, a homography)
    u, v   = fx xt / wt + cx, fy yt / wt + cy

with ``T = P_z(R) R``, ``R = R_y(tau_y) R_x(tau_x)`` and ``P_z(R) = [[R22, 0, -R02],
[0, R22, -R12], [0, 0, 1]]`` (identity for tau = 0). This is OpenCV's full model
(``cv2.projectPoints`` with ``distCoeffs = (k1, k2, p1, p2[, k3[, k4, k5, k6[, s1, s2, s3,
s4[, tau_x, tau_y]]]])``: 4, 5, 8, 12 or 14 coefficients; rational ``CALIB_RATIONAL_MODEL``,
thin prism ``CALIB_THIN_PRISM_MODEL``, tilt ``CALIB_TILTED_MODEL``) and COLMAP's ``OPENCV`` /
``FULL_OPENCV`` models (no thin prism, no tilt). Pixel coordinates follow whatever convention
``cx, cy`` were calibrated in (OpenCV: the centre of the top-left pixel is (0, 0); COLMAP:
(0.5, 0.5)); the formula is the same.

Parameters are stored as Python floats, so one :class:`Camera` serves numpy and torch
inputs alike: results come back in the input's library, device and dtype.

Two implementations, one model: numpy input to :meth:`Camera.project`,
:meth:`Camera.undistort` and :meth:`Camera.unproject` runs the compiled model
(``cpp/include/gavision/camera_model.h``, the one P3P, LM and RANSAC scoring use; one pass
over the points with the NaN check, the camera's cached parameter block); torch input, and
numpy with the native module disabled (``GAVISION_NATIVE=off``), runs the array-API code
below, the oracle of the parity tests (tests/test_camera_native.py: pixels, Jacobians and
``valid`` to ~1e-12 relative; undistortion to the same tolerance and ``converged`` rule,
per point where the reference decides its backtracking batch-wide).

Skew: ``K[0, 1]`` is not part of the model (OpenCV's ``projectPoints`` and
``calibrateCamera`` have none either); :meth:`Camera.from_matrix` accepts a skew up to
``SKEW_TOLERANCE`` (1e-9) times the focal length, the rounding residue that
``cv2.decomposeProjectionMatrix`` and RQ decompositions leave, and drops it (at most
1e-9 x |yd| x f pixels, i.e. below 1e-6 px at f = 1000 for points inside a 90 degree field of
view).

References: Brown, "Decentering distortion of lenses", 1966 (radial-tangential model);
OpenCV ``calib3d`` documentation (rational, thin-prism and tilted-sensor models; the tilt
after Louhichi et al., "Self-calibration of Scheimpflug cameras", 2007).
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, fields
from functools import cached_property
from typing import Any, Mapping

import numpy as np

from ._backend import as_float, check_finite, check_last_dim, is_torch, namespace
from .errors import DTypeError, NonFiniteError, OptionError, ShapeError
from .kernels.dispatch import native_for
from .validation import check_bool, check_int, check_real

Array = Any

__all__ = ["Camera", "as_camera", "SKEW_TOLERANCE"]

_DIST_NAMES = (
    "k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6", "s1", "s2", "s3", "s4", "tau_x", "tau_y"
)
_DIST_LENGTHS = (0, 4, 5, 8, 12, 14)

#: Largest |K[0, 1]| / max(|fx|, |fy|) that :meth:`Camera.from_matrix` treats as zero skew.
SKEW_TOLERANCE = 1e-9

# pycolmap model name -> (parameter names in order); f means fx = fy = f.
_COLMAP_MODELS: dict[str, tuple[str, ...]] = {
    "SIMPLE_PINHOLE": ("f", "cx", "cy"),
    "PINHOLE": ("fx", "fy", "cx", "cy"),
    "SIMPLE_RADIAL": ("f", "cx", "cy", "k1"),
    "RADIAL": ("f", "cx", "cy", "k1", "k2"),
    "OPENCV": ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2"),
    "FULL_OPENCV": ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6"),
}


def _clamp_bound(x: Array) -> float:
    """Largest |normalised coordinate| that keeps pixels and Jacobians finite.

    1e12 in float64 (r2^3 ~ 1e72), 1e3 in float32 (r2^3 ~ 1e18, pixels and Jacobian
    entries well below float32's 3e38 even with 1/z up to 1/_tiny_depth). Points that far
    from the optical axis (more than 89.94 degrees) are clamped; see ``project``.
    """
    return 1e3 if _is_float32(x) else 1e12


def _tiny_depth(x: Array) -> float:
    """|z| at or below which a depth counts as 0 (1 / z := 1, as OpenCV does at z == 0)."""
    return 1e-10 if _is_float32(x) else 1e-150


@dataclass(frozen=True)
class Camera:
    """A pinhole camera with OpenCV's full lens distortion model (see the module docstring).

    Attributes:
        fx, fy: focal lengths in pixels (non-zero, finite; normally positive).
        cx, cy: principal point in pixels.
        k1, k2, k3: radial coefficients (numerator); k4, k5, k6: rational denominator.
        p1, p2: tangential (decentering) coefficients.
        s1, s2, s3, s4: thin-prism coefficients.
        tau_x, tau_y: sensor tilt angles in radians (OpenCV's ``tauX``, ``tauY``).
        width, height: image size in pixels, optional (``None`` when unknown).

    The camera is a value object: frozen, hashable, compared by value. Construct it
    directly with keywords, or with :meth:`from_matrix` / :meth:`from_pycolmap` /
    :func:`as_camera`.

    Example:
        >>> cam = Camera(fx=500.0, fy=500.0, cx=320.0, cy=240.0, k1=-0.1)
        >>> X = np.array([[0.1, -0.2, 2.0]])
        >>> px = cam.project(X)
        >>> bool(np.abs(cam.unproject(px) - X / np.linalg.norm(X)).max() < 1e-12)
        True
    """

    fx: float
    fy: float
    cx: float
    cy: float
    k1: float = 0.0
    k2: float = 0.0
    p1: float = 0.0
    p2: float = 0.0
    k3: float = 0.0
    k4: float = 0.0
    k5: float = 0.0
    k6: float = 0.0
    s1: float = 0.0
    s2: float = 0.0
    s3: float = 0.0
    s4: float = 0.0
    tau_x: float = 0.0
    tau_y: float = 0.0
    width: int | None = None
    height: int | None = None

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name in ("width", "height"):
                if value is None:
                    continue
                if (isinstance(value, (bool, np.bool_))
                        or not isinstance(value, (numbers.Real, np.integer, np.floating))
                        or not math.isfinite(float(value)) or not float(value).is_integer()
                        or value <= 0):
                    raise OptionError(
                        f"{f.name}: expected a positive integer or None, got {value!r}"
                    )
                object.__setattr__(self, f.name, int(value))
                continue
            _refuse_half(value, f.name)
            try:
                fv = float(value)
            except (TypeError, ValueError):
                raise DTypeError(f"{f.name}: expected a real number, got {value!r}") from None
            if not math.isfinite(fv):
                raise NonFiniteError(f"{f.name}: must be finite, got {fv}")
            object.__setattr__(self, f.name, fv)
        if self.fx == 0.0 or self.fy == 0.0:
            raise OptionError(
                f"fx, fy: focal lengths must be non-zero, got fx={self.fx}, fy={self.fy}"
            )

    # ---- factories ---------------------------------------------------------------------
    @classmethod
    def from_matrix(
        cls,
        K: Array,
        dist: Array | None = None,
        width: int | None = None,
        height: int | None = None,
    ) -> Camera:
        """From a 3x3 intrinsic matrix and OpenCV distortion coefficients.

        Args:
            K: ``[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]`` (numpy, torch or nested lists).
                A skew ``|K[0, 1]| <= SKEW_TOLERANCE * max(|fx|, |fy|)`` (and entries below
                the diagonal within the same relative tolerance) is rounding residue and is
                dropped; a larger one is refused.
            dist: ``None`` or 0, 4, 5, 8, 12 or 14 coefficients ``(k1, k2, p1, p2[, k3[, k4,
                k5, k6[, s1, s2, s3, s4[, tau_x, tau_y]]]])`` in OpenCV's order; shapes
                ``(k,)``, ``(1, k)`` or ``(k, 1)`` are accepted.
            width, height: image size in pixels, optional.

        Raises:
            ShapeError: ``K`` is not 3x3, or ``dist`` has an unsupported length.
            NonFiniteError: NaN or infinity in ``K`` or ``dist``.
            OptionError: ``K`` has skew, its last row is not (0, 0, 1), or a zero focal length.
        """
        fx, fy, cx, cy = _k_entries(K)
        coeffs = _parse_dist(dist)
        return cls(
            fx=fx,
            fy=fy,
            cx=cx,
            cy=cy,
            **dict(zip(_DIST_NAMES, coeffs)),
            width=width,
            height=height,
        )

    @classmethod
    def from_pycolmap(cls, camera: Any) -> Camera:
        """From a ``pycolmap.Camera`` (or a ``poselib.Camera``, which has the same models).

        Supported models: SIMPLE_PINHOLE, PINHOLE, SIMPLE_RADIAL (k), RADIAL (k1, k2), OPENCV,
        FULL_OPENCV; COLMAP's formulas for these are OpenCV's. ``cx, cy`` are copied as they
        are (COLMAP's pixel convention puts the top-left pixel's centre at (0.5, 0.5)).

        Raises:
            OptionError: any other camera model (fisheye, FOV, division, ...).
            DTypeError: ``camera`` is not a pycolmap camera.
        """
        try:
            name = camera.model_name
            if callable(name):  # poselib.Camera: a method, not a property
                name = name()
            params = np.asarray(camera.params, dtype=np.float64)
        except AttributeError:
            raise DTypeError(
                f"camera: expected a pycolmap.Camera, got {type(camera).__name__}"
            ) from None
        return cls._from_model(str(name), params, int(camera.width), int(camera.height))

    @classmethod
    def from_poselib(cls, camera: Mapping[str, Any]) -> Camera:
        """From a PoseLib camera dict ``{"model": ..., "width": ..., "height": ...,
        "params": [...]}``; PoseLib's models and parameter orders are COLMAP's (the same
        models as :meth:`from_pycolmap` are supported).

        Raises:
            OptionError: an unsupported model or missing key. ShapeError: wrong number of
            parameters.
        """
        missing = [k for k in ("model", "params") if k not in camera]
        if missing:
            raise OptionError(f"camera: PoseLib camera dict lacks key(s) {missing}")
        name = str(camera["model"])
        params = np.asarray(_to_numpy_float(camera["params"], "camera['params']")).reshape(-1)
        return cls._from_model(
            name, params, int(camera.get("width", 0) or 0), int(camera.get("height", 0) or 0)
        )

    @classmethod
    def _from_model(cls, name: str, params: np.ndarray, w: int, h: int) -> Camera:
        names = _COLMAP_MODELS.get(name)
        if names is None:
            raise OptionError(
                f"camera: model {name} is not supported; supported: " + ", ".join(_COLMAP_MODELS)
            )
        if params.shape != (len(names),):
            raise ShapeError(
                f"camera.params: model {name} expects {len(names)} parameters, got {params.shape}"
            )
        values = dict(zip(names, params.tolist()))
        if "f" in values:
            f = values.pop("f")
            values["fx"] = values["fy"] = f
        return cls(**values, width=w if w > 0 else None, height=h if h > 0 else None)

    def to_poselib(self) -> dict[str, Any]:
        """A PoseLib camera dict (PINHOLE, OPENCV or FULL_OPENCV, as :meth:`to_pycolmap`);
        width/height 0 when unknown."""
        model, params = self._colmap_model()
        return {"model": model, "width": self.width or 0, "height": self.height or 0,
                "params": params}

    def _colmap_model(self) -> tuple[str, list[float]]:
        if self.is_thin_prism or self.is_tilted:
            raise OptionError(
                "camera: COLMAP and PoseLib have no model with thin-prism (s1..s4) or tilt "
                "(tau_x, tau_y) terms"
            )
        if not self.is_distorted:
            return "PINHOLE", [self.fx, self.fy, self.cx, self.cy]
        if self.k3 == 0.0 and not self.is_rational:
            return "OPENCV", [self.fx, self.fy, self.cx, self.cy, self.k1, self.k2, self.p1,
                              self.p2]
        return "FULL_OPENCV", [self.fx, self.fy, self.cx, self.cy] + [
            getattr(self, n) for n in _DIST_NAMES[:8]
        ]

    def to_pycolmap(self) -> Any:
        """A ``pycolmap.Camera``: PINHOLE without distortion, OPENCV when only k1, k2, p1, p2
        are used, FULL_OPENCV otherwise. Needs pycolmap; width/height 0 when unknown.

        Raises:
            OptionError: thin-prism or tilt coefficients (no COLMAP model has them).
        """
        model, params = self._colmap_model()  # OptionError first, with or without pycolmap
        import pycolmap

        cam = pycolmap.Camera.create_from_model_name(
            1, model, self.fx, self.width or 0, self.height or 0
        )
        cam.params = params
        return cam

    # ---- views ---------------------------------------------------------------------------
    @property
    def K(self) -> np.ndarray:
        """The 3x3 intrinsic matrix (numpy float64)."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def dist(self) -> np.ndarray:
        """OpenCV distortion coefficients, the shortest of OpenCV's layouts that holds them:
        (5,) ``(k1, k2, p1, p2, k3)``, (8,) with k4..k6, (12,) with s1..s4, (14,) with
        tau_x, tau_y."""
        c = [getattr(self, n) for n in _DIST_NAMES]
        n = 14 if self.is_tilted else 12 if self.is_thin_prism else 8 if self.is_rational else 5
        return np.array(c[:n])

    @property
    def is_rational(self) -> bool:
        return any(getattr(self, n) != 0.0 for n in ("k4", "k5", "k6"))

    @property
    def is_thin_prism(self) -> bool:
        return any(getattr(self, n) != 0.0 for n in ("s1", "s2", "s3", "s4"))

    @property
    def is_tilted(self) -> bool:
        return self.tau_x != 0.0 or self.tau_y != 0.0

    @cached_property
    def tilt_matrix(self) -> np.ndarray:
        """OpenCV's tilt homography ``T = P_z(R) R``, ``R = R_y(tau_y) R_x(tau_x)`` (3x3,
        numpy float64; the identity without tilt)."""
        cx, sx = math.cos(self.tau_x), math.sin(self.tau_x)
        cy, sy = math.cos(self.tau_y), math.sin(self.tau_y)
        rx = np.array([[1.0, 0.0, 0.0], [0.0, cx, sx], [0.0, -sx, cx]])
        ry = np.array([[cy, 0.0, -sy], [0.0, 1.0, 0.0], [sy, 0.0, cy]])
        r = ry @ rx
        pz = np.array([[r[2, 2], 0.0, -r[0, 2]], [0.0, r[2, 2], -r[1, 2]], [0.0, 0.0, 1.0]])
        return pz @ r

    @property
    def is_distorted(self) -> bool:
        """False for a plain pinhole (all distortion coefficients zero)."""
        return any(getattr(self, n) != 0.0 for n in _DIST_NAMES)

    @cached_property
    def max_radius(self) -> float:
        """Normalised radius ``r = |(x/z, y/z)|`` up to which the radial distortion is
        invertible (``inf`` when it never folds).

        The smallest positive root of ``d/dr [r radial(r^2)]`` or of the rational denominator;
        beyond it the distorted radius decreases again, so far-off-axis points would
        reproject onto the image. The small tangential, thin-prism and tilt terms are
        ignored.
        """
        if not (self.k1 or self.k2 or self.k3 or self.k4 or self.k5 or self.k6):
            return math.inf  # r radial(r^2) = r: no critical point, no pole
        P = np.polynomial.polynomial
        num = [0.0, 1.0, 0.0, self.k1, 0.0, self.k2, 0.0, self.k3]  # r a(r^2)
        den = [1.0, 0.0, self.k4, 0.0, self.k5, 0.0, self.k6]  # b(r^2)
        crit = P.polysub(P.polymul(P.polyder(num), den), P.polymul(num, P.polyder(den)))
        roots = np.concatenate([_poly_roots(crit), _poly_roots(den)])
        ok = (np.abs(roots.imag) <= 1e-9 * np.abs(roots)) & (roots.real > 0)
        return float(roots.real[ok].min()) if ok.any() else math.inf

    @cached_property
    def _param_block(self) -> np.ndarray:
        """The native kernels' parameter block (read-only float64), built once per camera:
        (13,) fx, fy, cx, cy, k1, k2, p1, p2, k3, k4, k5, k6, max_radius; with thin-prism or
        tilt terms (26,), followed by s1, s2, s3, s4 and the 9 entries of
        :attr:`tilt_matrix` (row-major; the kernels' camera_model.h). ``max_radius`` is
        only computed for a camera with radial distortion."""
        rad = self.max_radius if (self.k1 or self.k2 or self.k3 or self.k4 or self.k5
                                  or self.k6) else math.inf
        c = [self.fx, self.fy, self.cx, self.cy, self.k1, self.k2, self.p1, self.p2,
             self.k3, self.k4, self.k5, self.k6, rad]
        if self.is_thin_prism or self.is_tilted:
            c += [self.s1, self.s2, self.s3, self.s4] + self.tilt_matrix.reshape(-1).tolist()
        p = np.array(c, dtype=np.float64)
        p.setflags(write=False)
        return p

    @property
    def image_size(self) -> tuple[int, int] | None:
        """(width, height), or None when either is unknown."""
        if self.width is None or self.height is None:
            return None
        return (self.width, self.height)

    # ---- distortion kernels (normalised coordinates, no validation) ----------------------
    def distort(self, xn: Array, yn: Array) -> tuple[Array, Array]:
        """Apply the lens distortion (radial, tangential, thin prism, then the tilt) to
        normalised coordinates (element-wise arrays); pixels are ``fx x + cx, fy y + cy``."""
        xd, yd, _ = self._distort(xn, yn, derivatives=False)
        return xd, yd

    def _distort(self, xn: Array, yn: Array, *, derivatives: bool) -> tuple[Array, Array, Any]:
        """The full map (xn, yn) -> (xt / wt, yt / wt) of the module docstring, and with
        ``derivatives`` its 2x2 Jacobian as ``(dxx, dxy, dyx, dyy)`` (d out_x / d xn, ...)."""
        if not self.is_distorted:
            if not derivatives:
                return xn, yn, None
            one = xn * 0.0 + 1.0
            zero = xn * 0.0
            return xn, yn, (one, zero, zero, one)
        r2 = xn * xn + yn * yn
        xy = xn * yn
        a = 1.0 + r2 * (self.k1 + r2 * (self.k2 + r2 * self.k3))
        if self.is_rational:
            b = 1.0 + r2 * (self.k4 + r2 * (self.k5 + r2 * self.k6))
            xp = namespace(b)
            b = xp.where(b == 0, _tiny_depth(b), b)  # on the pole (beyond max_radius): finite
            radial = a / b
        else:
            radial = a
        xd = xn * radial + 2.0 * self.p1 * xy + self.p2 * (r2 + 2.0 * xn * xn)
        yd = yn * radial + self.p1 * (r2 + 2.0 * yn * yn) + 2.0 * self.p2 * xy
        prism = self.is_thin_prism
        if prism:
            xd = xd + r2 * (self.s1 + self.s2 * r2)
            yd = yd + r2 * (self.s3 + self.s4 * r2)
        if self.is_tilted:
            xt, yt, inv_w, T = self._tilt(xd, yd)
        if not derivatives:
            return (xt, yt, None) if self.is_tilted else (xd, yd, None)
        da = self.k1 + r2 * (2.0 * self.k2 + 3.0 * self.k3 * r2)
        if self.is_rational:
            db = self.k4 + r2 * (2.0 * self.k5 + 3.0 * self.k6 * r2)
            dradial = (da * b - a * db) / (b * b)  # d radial / d r2
        else:
            dradial = da
        dxx = radial + 2.0 * xn * xn * dradial + 2.0 * self.p1 * yn + 6.0 * self.p2 * xn
        dxy = 2.0 * xy * dradial + 2.0 * self.p1 * xn + 2.0 * self.p2 * yn
        dyx = dxy
        dyy = radial + 2.0 * yn * yn * dradial + 6.0 * self.p1 * yn + 2.0 * self.p2 * xn
        if prism:
            gx = 2.0 * (self.s1 + 2.0 * self.s2 * r2)  # d(s1 r2 + s2 r2^2) / d r2, times 2
            gy = 2.0 * (self.s3 + 2.0 * self.s4 * r2)
            dxx, dxy = dxx + gx * xn, dxy + gx * yn
            dyx, dyy = dyx + gy * xn, dyy + gy * yn
        if not self.is_tilted:
            return xd, yd, (dxx, dxy, dyx, dyy)
        # chain rule through the homography: d(xt/wt)/d xd = (T00 - out_x T20) / wt, ...
        t00 = (T[0][0] - xt * T[2][0]) * inv_w
        t01 = (T[0][1] - xt * T[2][1]) * inv_w
        t10 = (T[1][0] - yt * T[2][0]) * inv_w
        t11 = (T[1][1] - yt * T[2][1]) * inv_w
        return xt, yt, (
            t00 * dxx + t01 * dyx,
            t00 * dxy + t01 * dyy,
            t10 * dxx + t11 * dyx,
            t10 * dxy + t11 * dyy,
        )

    def _tilt(self, xd: Array, yd: Array) -> tuple[Array, Array, Array, list]:
        """OpenCV's tilt: (T (xd, yd, 1))[:2] / (T (xd, yd, 1))[2], with 1 / w := 1 at w = 0
        (as OpenCV). Returns (x, y, 1 / w, T as nested Python floats)."""
        T = self.tilt_matrix.tolist()
        w = T[2][0] * xd + T[2][1] * yd + T[2][2]
        xp = namespace(w)
        inv_w = 1.0 / xp.where(w == 0, 1.0, w)
        xt = (T[0][0] * xd + T[0][1] * yd + T[0][2]) * inv_w
        yt = (T[1][0] * xd + T[1][1] * yd + T[1][2]) * inv_w
        return xt, yt, inv_w, T

    # ---- projection --------------------------------------------------------------------------
    def project(
        self,
        points_in_cam: Array,
        *,
        jacobian: bool = False,
        return_valid: bool = False,
    ) -> Any:
        """Project camera-frame points to (distorted) pixels.

        ``u = fx xd + cx, v = fy yd + cy`` with ``(xd, yd)`` the distortion of
        ``(x / z, y / z)`` (see the module docstring).

        Args:
            points_in_cam: (..., 3) points in the camera frame (world units), numpy, torch or
                lists.
            jacobian: also return ``d pixel / d point``, shape (..., 2, 3).
            return_valid: also return a bool mask (...): ``z > 0`` (in front of the camera;
                precisely ``z > 1e-150``, float32 ``1e-10``), not clamped (see below), and
                ``|(x/z, y/z)| < max_radius`` (inside the region where the distortion is
                one-to-one; beyond it a point would fold back onto the image).

        Returns:
            ``pixels`` (..., 2); with ``jacobian=True`` ``(pixels, J)``; with
            ``return_valid=True`` ``(pixels, valid)``; with both ``(pixels, J, valid)``.
            Same library, device and dtype as the input (numpy float64 for lists).

        Points with ``z <= 0`` never raise and give finite values: like OpenCV, ``z < 0``
        is divided through (so a point behind the camera lands where its mirror image in
        front would) and ``z == 0`` (``|z| <= 1e-150``, float32 ``1e-10``) is treated as
        ``1 / z = 1``, as OpenCV does. Normalised coordinates are clamped to +/-1e12
        (float32: +/-1e3) so the polynomial cannot overflow; the Jacobian is the derivative
        of this clamped map. Use ``return_valid`` (or check ``z``).

        Raises:
            ShapeError: last dimension is not 3. NonFiniteError: NaN or infinity in the input.
        """
        X = as_float(points_in_cam, "points_in_cam")
        check_last_dim(X, "points_in_cam", 3)
        nat = native_for(X) if type(X) is np.ndarray else None
        if nat is not None:  # numpy (float64 after as_float): camera_model.h, one pass
            return self._project_native(nat, X, bool(jacobian), bool(return_valid))
        check_finite(X, "points_in_cam")
        xp = namespace(X)
        with np.errstate(over="ignore"):  # x / z may overflow to inf: clamped just below
            return self._project(X, xp, jacobian, return_valid)

    def _project_native(self, nat: Any, X: np.ndarray, jacobian: bool, return_valid: bool) -> Any:
        """:meth:`project` of a numpy float64 array by the native camera model
        (``camera_model.h`` ``project`` / ``project_valid``, the one used by P3P, LM and
        RANSAC scoring): the points are viewed as (M, 3) rows (a copy only when not
        C-contiguous), the outputs reshaped to the batch shape."""
        batch = X.shape[:-1]
        rows = np.ascontiguousarray(X).reshape(-1, 3)
        pix, J, valid, bad = nat.camera_project(rows, self._param_block, jacobian, return_valid)
        if bad:
            raise NonFiniteError("points_in_cam: contains NaN or infinity")
        out: list[Any] = [pix.reshape(batch + (2,))]
        if jacobian:
            out.append(J.reshape(batch + (2, 3)))
        if return_valid:
            out.append(valid.reshape(batch))
        return out[0] if len(out) == 1 else tuple(out)

    def _project(self, X: Array, xp: Any, jacobian: bool, return_valid: bool) -> Any:
        x, y, z = X[..., 0], X[..., 1], X[..., 2]
        nz = xp.abs(z) > _tiny_depth(X)
        z_safe = xp.where(nz, z, xp.ones_like(z))
        inv_z = 1.0 / z_safe
        bound = _clamp_bound(X)
        xn_raw, yn_raw = x / z_safe, y / z_safe
        xn = xp.clip(xn_raw, -bound, bound)
        yn = xp.clip(yn_raw, -bound, bound)
        xd, yd, d = self._distort(xn, yn, derivatives=jacobian)
        pixels = xp.stack([self.fx * xd + self.cx, self.fy * yd + self.cy], axis=-1)
        out: list[Any] = [pixels]
        if jacobian:
            dxx, dxy, dyx, dyy = d
            # d(xn)/dX = gx (1, 0, -xn), d(yn)/dX = gy (0, 1, -yn) with gx = gy = 1/z, set to 0
            # where the coordinate was clamped; where z == 0 (1/z := 1, a constant) the
            # z column is 0.
            zero = xp.zeros_like(inv_z)
            gx = xp.where(xp.abs(xn_raw) <= bound, inv_z, zero)
            gy = xp.where(xp.abs(yn_raw) <= bound, inv_z, zero)
            a, b = (self.fx * dxx) * gx, (self.fx * dxy) * gy
            c, e = (self.fy * dyx) * gx, (self.fy * dyy) * gy
            zc_u = xp.where(nz, -(a * xn + b * yn), zero)
            zc_v = xp.where(nz, -(c * xn + e * yn), zero)
            J = xp.stack([a, b, zc_u, c, e, zc_v], axis=-1)
            J = xp.reshape(J, tuple(J.shape[:-1]) + (2, 3))
            out.append(J)
        if return_valid:
            valid = (z > _tiny_depth(X)) & (xp.abs(xn_raw) < bound) & (xp.abs(yn_raw) < bound)
            if math.isfinite(self.max_radius):
                valid = valid & (xn * xn + yn * yn < self.max_radius**2)
            out.append(valid)
        return out[0] if len(out) == 1 else tuple(out)

    # ---- inverse ---------------------------------------------------------------------------------
    def undistort(
        self,
        pixels: Array,
        *,
        max_iterations: int = 20,
        tolerance_px: float | None = None,
        return_converged: bool = False,
    ) -> Any:
        """Normalised undistorted coordinates ``(xn, yn)`` of distorted pixels.

        Solves ``distort(xn, yn) = ((u - cx) / fx, (v - cy) / fy)`` by Newton's method on the
        2x2 system, started at the distorted coordinates. A step is accepted only if it
        lowers the residual; where the full Newton step does not, steps 1/2 and 1/4 are tried
        and the best kept (or the old iterate if none improves).
        Like ``cv2.undistortPoints(pixels, K, dist)`` (with ``P=None``), but iterated to
        convergence.

        Args:
            pixels: (..., 2) pixel coordinates (numpy, torch or lists).
            max_iterations: Newton iterations at most (the loop stops early once every point
                has converged).
            tolerance_px: convergence threshold on the reprojection residual, in pixels.
                Default 1e-9 px (float64) or 1e-3 px (float32), plus 16 ulps of the pixel's
                offset from the principal point (the forward map's own rounding).
            return_converged: also return a bool mask (...).

        Returns:
            ``xn_yn`` (..., 2), or ``(xn_yn, converged)``. Points where Newton did not reach
            the tolerance (e.g. outside the region where the distortion is invertible) keep
            the best finite iterate and are flagged ``converged = False``; they never raise.

        Raises:
            ShapeError: last dimension is not 2. NonFiniteError: NaN or infinity.
        """
        max_iterations = check_int("max_iterations", max_iterations, 0)
        if tolerance_px is not None:
            tolerance_px = check_real("tolerance_px", tolerance_px, positive=True, allow_zero=True)
        return_converged = check_bool("return_converged", return_converged)
        p = as_float(pixels, "pixels")
        check_last_dim(p, "pixels", 2)
        nat = native_for(p) if type(p) is np.ndarray else None
        if nat is not None:  # numpy (float64 after as_float): camera_model.h, one pass
            return self._undistort_native(nat, p, False, int(max_iterations), tolerance_px,
                                          return_converged)
        check_finite(p, "pixels")
        xp = namespace(p)
        xd = (p[..., 0] - self.cx) / self.fx
        yd = (p[..., 1] - self.cy) / self.fy
        if tolerance_px is None:
            tolerance_px = 1e-3 if _is_float32(p) else 1e-9
        if not self.is_distorted:
            xy = xp.stack([xd, yd], axis=-1)
            if return_converged:
                return xy, xp.ones(xd.shape, dtype=xp.bool, device=_device(p))
            return xy
        # overflow in a diverging Newton step is caught by the clip and the isfinite tests
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            return self._undistort(
                xp, p, xd, yd, int(max_iterations), float(tolerance_px), return_converged
            )

    def _undistort_native(self, nat: Any, p: np.ndarray, bearings: bool, max_iterations: int,
                          tolerance_px: float | None, return_converged: bool) -> Any:
        """:meth:`undistort` (``bearings`` False) or :meth:`unproject` (True) of a numpy
        float64 array by the native camera model (``camera_model.h``
        ``undistort_checked`` / ``unproject_checked``: the same safeguarded Newton,
        tolerance and ``converged`` rule, per point)."""
        batch = p.shape[:-1]
        rows = np.ascontiguousarray(p).reshape(-1, 2)
        tol = math.nan if tolerance_px is None else float(tolerance_px)
        v, conv, bad = nat.camera_unproject(rows, self._param_block, max_iterations, tol, bearings,
                                            return_converged)
        if bad:
            raise NonFiniteError("pixels: contains NaN or infinity")
        v = v.reshape(batch + ((3,) if bearings else (2,)))
        return (v, conv.reshape(batch)) if return_converged else v

    def _undistort(
        self,
        xp: Any,
        p: Array,
        xd: Array,
        yd: Array,
        max_iterations: int,
        tolerance_px: float,
        return_converged: bool,
    ) -> Any:
        bound = _clamp_bound(p)
        # residual measured in pixels
        sx, sy = abs(self.fx), abs(self.fy)

        def residual(x: Array, y: Array) -> tuple[Array, Array, Array]:
            fx_, fy_, _ = self._distort(x, y, derivatives=False)
            ex, ey = fx_ - xd, fy_ - yd
            return ex, ey, (sx * ex) ** 2 + (sy * ey) ** 2

        x, y = xp.clip(xd, -bound, bound), xp.clip(yd, -bound, bound)
        ex, ey, err = residual(x, y)
        # the forward map cannot be evaluated better than a few ulps of the pixel offset
        ulp = 16.0 * (1.2e-7 if _is_float32(p) else 2.3e-16)
        tol2 = (float(tolerance_px) + ulp * (sx * xp.abs(xd) + sy * xp.abs(yd))) ** 2
        tiny = 1e-30 if not _is_float32(p) else 1e-20
        for _ in range(int(max_iterations)):
            active = err > tol2
            if not bool(xp.any(active)):
                break
            _, _, (a, b, c, d) = self._distort(x, y, derivatives=True)
            det = a * d - b * c
            det = xp.where(xp.abs(det) < tiny, xp.where(det < 0, -tiny, tiny), det)
            dx = (d * ex - b * ey) / det
            dy = (a * ey - c * ex) / det
            nx = xp.clip(x - dx, -bound, bound)
            ny = xp.clip(y - dy, -bound, bound)
            nex, ney, nerr = residual(nx, ny)
            better = xp.isfinite(nerr) & (nerr < err)
            if not bool(xp.all(better | ~active)):
                # backtracking (steps 1/2, 1/4) where the full Newton step did not help
                bx, by, bex, bey, berr = nx, ny, nex, ney, xp.where(better, nerr, err)
                for alpha in (0.5, 0.25):
                    hx = xp.clip(x - alpha * dx, -bound, bound)
                    hy = xp.clip(y - alpha * dy, -bound, bound)
                    hex_, hey, herr = residual(hx, hy)
                    hb = xp.isfinite(herr) & (herr < berr)
                    bx, by = xp.where(hb, hx, bx), xp.where(hb, hy, by)
                    bex, bey = xp.where(hb, hex_, bex), xp.where(hb, hey, bey)
                    berr = xp.where(hb, herr, berr)
                    better = better | hb
                nx, ny, nex, ney, nerr = bx, by, bex, bey, berr
            x, y = xp.where(better, nx, x), xp.where(better, ny, y)
            ex, ey = xp.where(better, nex, ex), xp.where(better, ney, ey)
            err = xp.where(better, nerr, err)
        xy = xp.stack([x, y], axis=-1)
        if return_converged:
            conv = xp.isfinite(err) & (err <= tol2)
            if math.isfinite(self.max_radius):
                # a root beyond the fold is not the physical ray
                conv = conv & (x * x + y * y < self.max_radius**2)
            return xy, conv
        return xy

    def unproject(
        self,
        pixels: Array,
        *,
        max_iterations: int = 20,
        tolerance_px: float | None = None,
        return_converged: bool = False,
    ) -> Any:
        """Unit bearing vectors (camera frame) of distorted pixels.

        ``normalise((xn, yn, 1))`` with ``(xn, yn)`` from :meth:`undistort` (same arguments).

        Returns:
            ``bearings`` (..., 3) unit vectors with positive z, or ``(bearings, converged)``
            with ``converged`` (...) bool (False where undistortion did not reach the
            tolerance; the bearing is then the best finite estimate).
        """
        return_converged = check_bool("return_converged", return_converged)
        nat = native_for(pixels) if type(pixels) is np.ndarray else None
        if nat is not None:
            # numpy (float64 after as_float): the native model's unproject, one pass, the
            # same checks as undistort's
            max_iterations = check_int("max_iterations", max_iterations, 0)
            if tolerance_px is not None:
                tolerance_px = check_real("tolerance_px", tolerance_px, positive=True,
                                          allow_zero=True)
            p = as_float(pixels, "pixels")
            check_last_dim(p, "pixels", 2)
            return self._undistort_native(nat, p, True, int(max_iterations), tolerance_px,
                                          return_converged)
        xy, conv = self.undistort(
            pixels, max_iterations=max_iterations, tolerance_px=tolerance_px, return_converged=True
        )
        xp = namespace(xy)
        # scaled by max(|xn|, |yn|, 1) first: pixels near 1e300 would overflow |v|^2 to inf
        # and give a zero bearing (the direction is exact either way)
        m = xp.maximum(xp.max(xp.abs(xy), axis=-1, keepdims=True), xp.ones_like(xy[..., :1]))
        v = xp.concat([xy / m, 1.0 / m], axis=-1)
        v = v / xp.linalg.vector_norm(v, axis=-1, keepdims=True)
        return (v, conv) if return_converged else v


def as_camera(camera_or_K: Any, dist: Array | None = None) -> Camera:
    """A :class:`Camera` from a Camera (returned as is), a 3x3 K (+ optional ``dist``, any
    of OpenCV's layouts), a ``(K, dist)`` pair, a ``pycolmap.Camera`` or a PoseLib camera
    dict.

    Raises:
        ShapeError: an array that is not 3x3. DTypeError: anything else.
        OptionError: ``dist`` given together with a Camera.
    """
    if isinstance(camera_or_K, Camera):
        if dist is not None:
            raise OptionError("dist: cannot be combined with a Camera (it has its own distortion)")
        return camera_or_K
    if hasattr(camera_or_K, "model_name") and hasattr(camera_or_K, "params"):
        if dist is not None:
            raise OptionError("dist: cannot be combined with a pycolmap.Camera")
        return Camera.from_pycolmap(camera_or_K)
    if isinstance(camera_or_K, Mapping):
        if dist is not None:
            raise OptionError("dist: cannot be combined with a PoseLib camera dict")
        return Camera.from_poselib(camera_or_K)
    if (isinstance(camera_or_K, tuple) and len(camera_or_K) == 2
            and np.shape(_to_numpy_float(camera_or_K[0], "K")) == (3, 3)):
        if dist is not None:
            raise OptionError("dist: given twice (in the (K, dist) pair and as dist=)")
        return Camera.from_matrix(camera_or_K[0], camera_or_K[1])
    if isinstance(camera_or_K, (np.ndarray, list, tuple)) or is_torch(camera_or_K):
        return Camera.from_matrix(camera_or_K, dist)
    raise DTypeError(
        "camera: expected a Camera, a 3x3 intrinsic matrix, a (K, dist) pair, a "
        "pycolmap.Camera or a PoseLib camera dict, got "
        f"{type(camera_or_K).__name__}"
    )


def param_block(camera_or_K: Any) -> np.ndarray:
    """The native kernels' camera parameter block of anything :func:`as_camera` takes
    (same errors), parsed once: a :class:`Camera` caches it, a 3x3 K (numpy, torch or
    nested lists, no distortion) maps to a pinhole block without building a Camera.
    Every model of :class:`Camera` has one (13 numbers, 26 with thin-prism or tilt terms).

    Examples
    --------
    >>> K = np.array([[800.0, 0, 320], [0, 810.0, 240], [0, 0, 1]])
    >>> param_block(K)[:4].tolist()
    [800.0, 810.0, 320.0, 240.0]
    >>> cam = Camera(fx=800.0, fy=810.0, cx=320.0, cy=240.0, k1=-0.1)
    >>> param_block(cam) is param_block(cam)  # built once per camera
    True
    """
    if isinstance(camera_or_K, Camera):
        return camera_or_K._param_block
    key = None
    if type(camera_or_K) is np.ndarray and camera_or_K.dtype == np.float64 and camera_or_K.shape == (3, 3):
        key = camera_or_K.tobytes()  # the values decide the block (and every check on it)
        p = _K_BLOCKS.get(key)
        if p is not None:
            return p
    if isinstance(camera_or_K, (np.ndarray, list)) or is_torch(camera_or_K):
        fx, fy, cx, cy = _k_entries(camera_or_K)
        if fx == 0.0 or fy == 0.0:
            raise OptionError(f"fx, fy: focal lengths must be non-zero, got fx={fx}, fy={fy}")
        p = np.array([fx, fy, cx, cy, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, math.inf])
        p.setflags(write=False)
        if key is not None:
            if len(_K_BLOCKS) >= _MATRIX_CAMERAS_MAX:
                _K_BLOCKS.pop(next(iter(_K_BLOCKS)), None)
            _K_BLOCKS[key] = p
        return p
    return as_camera(camera_or_K)._param_block


_K_BLOCKS: dict[bytes, np.ndarray] = {}  # param_block's memo of float64 3x3 K values (bounded, FIFO)


_MATRIX_CAMERAS: dict[tuple, Camera] = {}  # camera_from_matrix's memo (bounded, FIFO)
_MATRIX_CAMERAS_MAX = 64


def camera_from_matrix(K: Any, dist: Any = None) -> Camera:
    """:meth:`Camera.from_matrix` (same checks and errors) memoised on the values of ``K``
    and ``dist``: a front end that is handed the same K and distortion on every call (as
    ``cv2.solvePnP``'s arguments are) parses 9 + k numbers and gets the camera built the
    first time, with its cached parameter block and ``max_radius``.

    Examples
    --------
    >>> K = np.array([[800.0, 0, 320], [0, 800.0, 240], [0, 0, 1]])
    >>> camera_from_matrix(K, [-0.1, 0.01, 0, 0]) is camera_from_matrix(K.copy(), [-0.1, 0.01, 0, 0])
    True
    """
    k = _to_numpy_float(K, "K")
    d = None if dist is None else _to_numpy_float(dist, "dist")
    key = (k.shape, k.tobytes(), None if d is None else (d.shape, d.tobytes()))
    cam = _MATRIX_CAMERAS.get(key)
    if cam is None:
        cam = Camera.from_matrix(k, d)
        if len(_MATRIX_CAMERAS) >= _MATRIX_CAMERAS_MAX:
            _MATRIX_CAMERAS.pop(next(iter(_MATRIX_CAMERAS)), None)
        _MATRIX_CAMERAS[key] = cam
    return cam


def _k_entries(K: Any) -> tuple[float, float, float, float]:
    """(fx, fy, cx, cy) of a checked 3x3 intrinsic matrix (see :meth:`Camera.from_matrix`)."""
    k = K if type(K) is np.ndarray and K.dtype == np.float64 else _to_numpy_float(K, "K")
    if k.shape != (3, 3):
        raise ShapeError(f"K: expected shape (3, 3), got {k.shape}")
    (k00, k01, k02), (k10, k11, k12), (k20, k21, k22) = k.tolist()
    if not all(map(math.isfinite, (k00, k01, k02, k10, k11, k12, k20, k21, k22))):
        raise NonFiniteError("K: contains NaN or infinity")
    tol = SKEW_TOLERANCE * max(abs(k00), abs(k11))
    if abs(k20) > SKEW_TOLERANCE or abs(k21) > SKEW_TOLERANCE or k22 != 1 or abs(k10) > tol:
        raise OptionError(
            f"K: expected [[fx, 0, cx], [0, fy, cy], [0, 0, 1]], got {k.tolist()}"
        )
    if abs(k01) > tol:
        raise OptionError(
            f"K: skew K[0, 1] = {k01} exceeds SKEW_TOLERANCE * focal = {tol:.3g}; "
            "skewed pixels are not supported"
        )
    return k00, k11, k02, k12


def _refuse_half(x: Any, name: str) -> None:
    """float16 / bfloat16 (numpy or torch) is refused as the array inputs refuse it."""
    dt = getattr(x, "dtype", None)
    if dt is None:
        return
    if is_torch(x):
        as_float(x, name)  # raises DTypeError for float16, bfloat16 and complex
    elif np.dtype(dt).kind == "f" and np.dtype(dt).itemsize < 4:
        raise DTypeError(f"{name}: dtype {dt} is not supported; use float32 or float64")


def _to_numpy_float(x: Any, name: str) -> np.ndarray:
    if is_torch(x):
        as_float(x, name)  # float16 / bfloat16 / complex refused here, by name
        x = x.detach().cpu().numpy()
    try:
        arr = np.asarray(x)
    except (TypeError, ValueError) as exc:
        raise DTypeError(f"{name}: cannot convert to an array ({exc})") from None
    if arr.dtype.kind not in "biuf":
        raise DTypeError(f"{name}: expected real numbers, got dtype {arr.dtype}")
    _refuse_half(arr, name)
    return arr.astype(np.float64)


def _parse_dist(dist: Array | None) -> list[float]:
    if dist is None:
        return [0.0] * 8
    d = _to_numpy_float(dist, "dist")
    if d.ndim == 2 and 1 in d.shape:
        d = d.reshape(-1)
    if d.ndim != 1 or d.shape[0] not in _DIST_LENGTHS:
        raise ShapeError(
            "dist: expected 0, 4, 5, 8, 12 or 14 coefficients (k1, k2, p1, p2[, k3[, k4, k5, "
            f"k6[, s1, s2, s3, s4[, tau_x, tau_y]]]]), got shape {d.shape}"
        )
    if not np.all(np.isfinite(d)):
        raise NonFiniteError("dist: contains NaN or infinity")
    return d.tolist() + [0.0] * (len(_DIST_NAMES) - d.shape[0])


def _poly_roots(coeffs: Any) -> np.ndarray:
    """Complex roots of an ascending-coefficient polynomial (trailing zeros trimmed)."""
    c = np.asarray(coeffs, dtype=np.float64)
    # leading coefficients negligible against the others only move roots out to radii of
    # order (1 / tiny)^(1 / degree): drop them (they would overflow the companion matrix)
    big = np.abs(c).max(initial=0.0)
    keep = np.nonzero(np.abs(c) > 1e-13 * big)[0]
    if keep.size == 0:
        return np.zeros(0, dtype=complex)
    c = c[: keep[-1] + 1]
    if c.size <= 1:
        return np.zeros(0, dtype=complex)
    return np.polynomial.polynomial.polyroots(c).astype(complex)


def _is_float32(x: Array) -> bool:
    if is_torch(x):
        import torch

        return x.dtype == torch.float32
    return x.dtype == np.float32


def _device(x: Array) -> Any:
    return x.device if is_torch(x) else None
