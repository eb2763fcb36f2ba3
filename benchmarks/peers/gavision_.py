"""gavision itself, behind the same Call interface as the peers (numpy or torch backend).

Its results already use the project's conventions; the adapter only moves them to numpy.
The modules it calls land in parallel: an ImportError here is reported by the suites as a
skip, never a crash.
"""

from __future__ import annotations

import importlib
from typing import Any

import numpy as np

from . import Call, Pose, as_f64

try:
    import gavision

    AVAILABLE, VERSION, WHY = True, gavision.__version__, ""
except ImportError as exc:  # pragma: no cover
    AVAILABLE, VERSION, WHY = False, None, str(exc)

LIBRARY = "gavision"


def module(name: str) -> Any:
    """``gavision.<name>``; raises ImportError when that module has not landed."""
    return importlib.import_module(f"gavision.{name}")


def _to_backend(x: np.ndarray, backend: str) -> Any:
    if backend == "numpy":
        return as_f64(x)
    if backend == "torch":
        import torch

        return torch.from_numpy(as_f64(x))
    raise ValueError(f"backend: expected 'numpy' or 'torch', got {backend!r}")


def to_numpy(x: Any) -> np.ndarray:
    if hasattr(x, "detach"):
        return x.detach().cpu().numpy()
    return np.asarray(x)


def _field(res: Any, name: str, default: Any = None) -> Any:
    v = getattr(res, name, None)
    return default if v is None else to_numpy(v)


def _pose(res: Any) -> Pose:
    rotor = res.rotor.components if hasattr(res.rotor, "components") else res.rotor
    return Pose(
        rotor=to_numpy(rotor),
        translation=_field(res, "translation"),
        scale=_field(res, "scale", 1.0),
        success=_field(res, "success", True),
        inliers=_field(res, "inliers"),
        extra={"num_iterations": _field(res, "num_iterations")},
    )


def rotation(src, dst, *, backend: str = "numpy", **kw: Any) -> Call:
    reg = module("registration")
    s, d = _to_backend(src, backend), _to_backend(dst, backend)
    return Call(lambda: reg.estimate_rotation(s, d, **kw), _pose)


def rigid(src, dst, *, scale: bool = False, backend: str = "numpy", **kw: Any) -> Call:
    reg = module("registration")
    s, d = _to_backend(src, backend), _to_backend(dst, backend)
    return Call(lambda: reg.estimate_rigid(s, d, scale=scale, **kw), _pose)


def ransac_options(*, threshold: float, confidence: float, max_iterations: int,
                   min_iterations: int, seed: int) -> Any:
    robust = module("robust")
    return robust.RansacOptions(threshold=threshold, confidence=confidence,
                                max_iterations=max_iterations, min_iterations=min_iterations,
                                seed=seed)


def rigid_ransac(src, dst, *, backend: str = "numpy", **ransac: Any) -> Call:
    return rigid(src, dst, backend=backend, ransac=ransac_options(**ransac))


def pnp(points2d, points3d, K, dist=None, *, backend: str = "numpy", **kw: Any) -> Call:
    ap = module("absolute_pose")
    x, X = _to_backend(points2d, backend), _to_backend(points3d, backend)
    cam: Any = _to_backend(K, backend)
    if dist is not None and np.any(np.asarray(dist)):
        cam = module("camera").Camera.from_matrix(cam, dist=_to_backend(dist, backend))
    return Call(lambda: ap.estimate_absolute_pose(x, X, cam, **kw), _pose)


def pnp_ransac(points2d, points3d, K, dist=None, *, backend: str = "numpy",
               refine: Any = None, **ransac: Any) -> Call:
    kw: dict[str, Any] = {"ransac": ransac_options(**ransac)}
    if refine is not None:
        kw["refine"] = refine
    return pnp(points2d, points3d, K, dist, backend=backend, **kw)
