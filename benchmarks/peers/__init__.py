"""Peer adapters: one module per library, each converting its conventions to gavision's.

Every adapter function takes the problem's numpy arrays and returns a :class:`Call`:
``call.run()`` is the bare library call that the suites time (inputs are prepared when the
Call is built, outputs are converted afterwards, neither is timed), and ``call.result()``
runs it once and converts the output to a :class:`Pose` in gavision's conventions:
rotor components (s, b23, b31, b12), 3D-3D poses tgt_from_src (dst = s R src R~ + t),
absolute poses cam_from_world (x_cam = R X R~ + t).

A module whose library is not importable sets ``AVAILABLE = False`` and ``WHY`` (the import
error); its functions are never called then.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable, Sequence

import numpy as np

__all__ = ["Pose", "Call", "loop", "PEERS", "load"]

PEERS = ("scipy_", "opencv_", "pycolmap_", "poselib_", "roma_", "kornia_", "numpy_",
         "gavision_")


@dataclass
class Pose:
    """Estimated pose(s) in gavision conventions; batch shape (...) or () for one problem."""

    rotor: np.ndarray  # (..., 4)
    translation: np.ndarray | None = None  # (..., 3)
    scale: np.ndarray | float = 1.0
    success: np.ndarray | bool = True  # what the library itself reported
    inliers: np.ndarray | None = None  # (..., N) bool
    extra: dict[str, Any] = field(default_factory=dict)


@dataclass
class Call:
    """A prepared library call: ``run()`` is timed, ``convert(run())`` gives a Pose."""

    run: Callable[[], Any]
    convert: Callable[[Any], Pose]

    def result(self) -> Pose:
        return self.convert(self.run())


def loop(calls: Sequence[Call]) -> Call:
    """One Call that runs per-problem Calls in a Python loop (for peers without batching)."""
    runs = [c.run for c in calls]
    convs = [c.convert for c in calls]

    def run() -> list[Any]:
        return [r() for r in runs]

    def convert(raws: list[Any]) -> Pose:
        poses = [f(x) for f, x in zip(convs, raws)]
        t = None if poses[0].translation is None else np.stack([p.translation for p in poses])
        inl = None if poses[0].inliers is None else np.stack([p.inliers for p in poses])
        return Pose(
            rotor=np.stack([p.rotor for p in poses]),
            translation=t,
            scale=np.asarray([p.scale for p in poses], dtype=float),
            success=np.asarray([p.success for p in poses], dtype=bool),
            inliers=inl,
        )

    return Call(run, convert)


def load(name: str) -> Any:
    """Import ``benchmarks.peers.<name>`` (always succeeds; check ``AVAILABLE``)."""
    import importlib

    return importlib.import_module(f"{__name__}.{name}")


def identity_rotor() -> np.ndarray:
    return np.array([1.0, 0.0, 0.0, 0.0])


def as_f64(x: Any) -> np.ndarray:
    return np.ascontiguousarray(np.asarray(x, dtype=np.float64))
