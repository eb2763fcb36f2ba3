"""Seeded synthetic problems with ground truth for gavision tests and benchmarks.

* :func:`make_3d3d` -> :class:`Correspondence3DProblems` (``dst = s R src R~ + t``),
* :func:`make_absolute_pose` -> :class:`AbsolutePoseProblems` (cam_from_world, pixels),
* :func:`load` reads either kind back from ``.npz``;
* ``python -m data_synth {3d3d,pnp,info} ...`` writes / describes dataset files.

Outside the ``gavision`` package: it imports gavision, never the other way round.
"""

from .problems import (
    CONFIGURATIONS,
    AbsolutePoseProblems,
    Correspondence3DProblems,
    load,
    make_3d3d,
    make_absolute_pose,
    random_rotors,
    rotors_from_axis_angle,
)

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
