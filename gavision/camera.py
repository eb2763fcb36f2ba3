"""Pinhole cameras with OpenCV's lens distortion, for numpy and torch.

Projection of a point ``X = (x, y, z)`` given in the camera frame (``x_in_cam``,
OpenCV axes: x right, y down, z forward), in pixels::

    xn, yn = x / z, y / z                                   (normalised coordinates)
    r2     = xn^2 + yn^2
    radial = (1 + k1 r2 + k2 r2^2 + k3 r2^3) / (1 + k4 r2 + k5 r2^2 + k6 r2^3)
    xd     = xn radial + 2 p1 xn yn + p2 (r2 + 2 xn^2)
    yd     = yn radial + p1 (r2 + 2 yn^2) + 2 p2 xn yn
    u, v   = fx xd + cx, fy yd + cy

This is OpenCV's model (``cv2.projectPoints`` with ``distCoeffs = (k1, k2, p1, p2[, k3[, k4,
k5, k6]])``; thin-prism and tilt terms are not supported) and COLMAP's ``OPENCV`` /
``FULL_OPENCV`` models. Pixel coordinates follow whatever convention ``cx, cy`` were
calibrated in (OpenCV: the centre of the top-left pixel is (0, 0); COLMAP: (0.5, 0.5)); the
formula is the same.

Parameters are stored as Python floats, so one :class:`Camera` serves numpy and torch
inputs alike: results come back in the input's library, device and dtype.

References: Brown, "Decentering distortion of lenses", 1966 (radial-tangential model);
OpenCV ``calib3d`` documentation (rational model ``CALIB_RATIONAL_MODEL``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from functools import cached_property
from typing import Any

import numpy as np

from ._backend import as_float, check_finite, check_last_dim, is_torch, namespace
from .errors import DTypeError, NonFiniteError, OptionError, ShapeError

Array = Any

__all__ = ["Camera", "as_camera"]

_DIST_NAMES = ("k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6")
_DIST_LENGTHS = (0, 4, 5, 8)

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
    """A pinhole camera with OpenCV radial-tangential(-rational) distortion.

    Attributes:
        fx, fy: focal lengths in pixels (non-zero, finite; normally positive).
        cx, cy: principal point in pixels.
        k1, k2, k3: radial coefficients (numerator); k4, k5, k6: rational denominator.
        p1, p2: tangential (decentering) coefficients.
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
    width: int | None = None
    height: int | None = None

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name in ("width", "height"):
                if value is None:
                    continue
                if isinstance(value, bool) or not float(value).is_integer() or value <= 0:
                    raise OptionError(
                        f"{f.name}: expected a positive integer or None, got {value!r}"
                    )
                object.__setattr__(self, f.name, int(value))
                continue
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
                Skew must be zero.
            dist: ``None`` or 0, 4, 5 or 8 coefficients ``(k1, k2, p1, p2[, k3[, k4, k5, k6]])``
                in OpenCV's order; shapes ``(k,)``, ``(1, k)`` or ``(k, 1)`` are accepted.
            width, height: image size in pixels, optional.

        Raises:
            ShapeError: ``K`` is not 3x3, or ``dist`` has an unsupported length.
            NonFiniteError: NaN or infinity in ``K`` or ``dist``.
            OptionError: ``K`` has skew, its last row is not (0, 0, 1), or a zero focal length.
        """
        k = np.asarray(_to_numpy_float(K, "K"))
        if k.shape != (3, 3):
            raise ShapeError(f"K: expected shape (3, 3), got {k.shape}")
        if not np.all(np.isfinite(k)):
            raise NonFiniteError("K: contains NaN or infinity")
        if k[2, 0] != 0 or k[2, 1] != 0 or k[2, 2] != 1 or k[1, 0] != 0:
            raise OptionError(
                f"K: expected [[fx, 0, cx], [0, fy, cy], [0, 0, 1]], got {k.tolist()}"
            )
        if k[0, 1] != 0:
            raise OptionError(f"K: skew K[0, 1] must be 0 (got {k[0, 1]})")
        coeffs = _parse_dist(dist)
        return cls(
            fx=k[0, 0],
            fy=k[1, 1],
            cx=k[0, 2],
            cy=k[1, 2],
            **dict(zip(_DIST_NAMES, coeffs)),
            width=width,
            height=height,
        )

    @classmethod
    def from_pycolmap(cls, camera: Any) -> Camera:
        """From a ``pycolmap.Camera``.

        Supported models: SIMPLE_PINHOLE, PINHOLE, SIMPLE_RADIAL (k), RADIAL (k1, k2), OPENCV,
        FULL_OPENCV; COLMAP's formulas for these are OpenCV's. ``cx, cy`` are copied as they
        are (COLMAP's pixel convention puts the top-left pixel's centre at (0.5, 0.5)).

        Raises:
            OptionError: any other camera model (fisheye, FOV, division, ...).
            DTypeError: ``camera`` is not a pycolmap camera.
        """
        try:
            name = camera.model_name
            params = np.asarray(camera.params, dtype=np.float64)
        except AttributeError:
            raise DTypeError(
                f"camera: expected a pycolmap.Camera, got {type(camera).__name__}"
            ) from None
        names = _COLMAP_MODELS.get(str(name))
        if names is None:
            raise OptionError(
                f"camera: pycolmap model {name} is not supported; supported: "
                + ", ".join(_COLMAP_MODELS)
            )
        if params.shape != (len(names),):
            raise ShapeError(
                f"camera.params: model {name} expects {len(names)} parameters, got {params.shape}"
            )
        values = dict(zip(names, params.tolist()))
        if "f" in values:
            f = values.pop("f")
            values["fx"] = values["fy"] = f
        w, h = int(camera.width), int(camera.height)
        return cls(**values, width=w if w > 0 else None, height=h if h > 0 else None)

    def to_pycolmap(self) -> Any:
        """A ``pycolmap.Camera``: PINHOLE without distortion, OPENCV when only k1, k2, p1, p2
        are used, FULL_OPENCV otherwise. Needs pycolmap; width/height 0 when unknown."""
        import pycolmap

        if not self.is_distorted:
            model, params = "PINHOLE", [self.fx, self.fy, self.cx, self.cy]
        elif self.k3 == 0.0 and not self.is_rational:
            model = "OPENCV"
            params = [self.fx, self.fy, self.cx, self.cy, self.k1, self.k2, self.p1, self.p2]
        else:
            model = "FULL_OPENCV"
            params = [self.fx, self.fy, self.cx, self.cy] + [getattr(self, n) for n in _DIST_NAMES]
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
        """OpenCV distortion coefficients: (5,) ``(k1, k2, p1, p2, k3)``, or (8,) when any of
        k4, k5, k6 is non-zero."""
        c = [getattr(self, n) for n in _DIST_NAMES]
        return np.array(c if self.is_rational else c[:5])

    @property
    def is_rational(self) -> bool:
        return any(getattr(self, n) != 0.0 for n in ("k4", "k5", "k6"))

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
        reproject onto the image. The small tangential terms are ignored.
        """
        P = np.polynomial.polynomial
        num = [0.0, 1.0, 0.0, self.k1, 0.0, self.k2, 0.0, self.k3]  # r a(r^2)
        den = [1.0, 0.0, self.k4, 0.0, self.k5, 0.0, self.k6]  # b(r^2)
        crit = P.polysub(P.polymul(P.polyder(num), den), P.polymul(num, P.polyder(den)))
        roots = np.concatenate([_poly_roots(crit), _poly_roots(den)])
        ok = (np.abs(roots.imag) <= 1e-9 * np.abs(roots)) & (roots.real > 0)
        return float(roots.real[ok].min()) if ok.any() else math.inf

    @property
    def image_size(self) -> tuple[int, int] | None:
        """(width, height), or None when either is unknown."""
        if self.width is None or self.height is None:
            return None
        return (self.width, self.height)

    # ---- distortion kernels (normalised coordinates, no validation) ----------------------
    def distort(self, xn: Array, yn: Array) -> tuple[Array, Array]:
        """Apply the lens distortion to normalised coordinates (element-wise arrays)."""
        xd, yd, _ = self._distort(xn, yn, derivatives=False)
        return xd, yd

    def _distort(self, xn: Array, yn: Array, *, derivatives: bool) -> tuple[Array, Array, Any]:
        r2 = xn * xn + yn * yn
        xy = xn * yn
        if not self.is_distorted:
            if not derivatives:
                return xn, yn, None
            one = xn * 0.0 + 1.0
            zero = xn * 0.0
            return xn, yn, (one, zero, zero, one)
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
        if not derivatives:
            return xd, yd, None
        da = self.k1 + r2 * (2.0 * self.k2 + 3.0 * self.k3 * r2)
        if self.is_rational:
            db = self.k4 + r2 * (2.0 * self.k5 + 3.0 * self.k6 * r2)
            dradial = (da * b - a * db) / (b * b)  # d radial / d r2
        else:
            dradial = da
        dxx = radial + 2.0 * xn * xn * dradial + 2.0 * self.p1 * yn + 6.0 * self.p2 * xn
        dxy = 2.0 * xy * dradial + 2.0 * self.p1 * xn + 2.0 * self.p2 * yn
        dyx = 2.0 * xy * dradial + 2.0 * self.p1 * xn + 2.0 * self.p2 * yn
        dyy = radial + 2.0 * yn * yn * dradial + 6.0 * self.p1 * yn + 2.0 * self.p2 * xn
        return xd, yd, (dxx, dxy, dyx, dyy)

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
        check_finite(X, "points_in_cam")
        xp = namespace(X)
        with np.errstate(over="ignore"):  # x / z may overflow to inf: clamped just below
            return self._project(X, xp, jacobian, return_valid)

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
        p = as_float(pixels, "pixels")
        check_last_dim(p, "pixels", 2)
        check_finite(p, "pixels")
        if int(max_iterations) < 0:
            raise OptionError(f"max_iterations: expected >= 0, got {max_iterations}")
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
        xy, conv = self.undistort(
            pixels, max_iterations=max_iterations, tolerance_px=tolerance_px, return_converged=True
        )
        xp = namespace(xy)
        v = xp.concat([xy, xp.ones_like(xy[..., :1])], axis=-1)
        v = v / xp.linalg.vector_norm(v, axis=-1, keepdims=True)
        return (v, conv) if return_converged else v


def as_camera(camera_or_K: Any, dist: Array | None = None) -> Camera:
    """A :class:`Camera` from a Camera (returned as is), a 3x3 K (+ optional ``dist``) or a
    ``pycolmap.Camera``.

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
    if isinstance(camera_or_K, (np.ndarray, list, tuple)) or is_torch(camera_or_K):
        return Camera.from_matrix(camera_or_K, dist)
    raise DTypeError(
        f"camera: expected a Camera, a 3x3 intrinsic matrix or a pycolmap.Camera, got "
        f"{type(camera_or_K).__name__}"
    )


def _to_numpy_float(x: Any, name: str) -> np.ndarray:
    if is_torch(x):
        x = x.detach().cpu().numpy()
    try:
        arr = np.asarray(x)
    except (TypeError, ValueError) as exc:
        raise DTypeError(f"{name}: cannot convert to an array ({exc})") from None
    if arr.dtype.kind not in "biuf":
        raise DTypeError(f"{name}: expected real numbers, got dtype {arr.dtype}")
    return arr.astype(np.float64)


def _parse_dist(dist: Array | None) -> list[float]:
    if dist is None:
        return [0.0] * 8
    d = _to_numpy_float(dist, "dist")
    if d.ndim == 2 and 1 in d.shape:
        d = d.reshape(-1)
    if d.ndim != 1 or d.shape[0] not in _DIST_LENGTHS:
        raise ShapeError(
            f"dist: expected 0, 4, 5 or 8 coefficients (k1, k2, p1, p2[, k3[, k4, k5, k6]]), "
            f"got shape {d.shape}"
        )
    if not np.all(np.isfinite(d)):
        raise NonFiniteError("dist: contains NaN or infinity")
    return d.tolist() + [0.0] * (8 - d.shape[0])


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
