"""Seeded synthetic problems with ground truth (the ``data_synth`` generators).

``gavision.synth.make_3d3d(...)`` / ``make_absolute_pose(...)`` / ``load(path)`` are the
generators of the repository's ``data_synth/`` folder, which a wheel ships as
``gavision._extras.data_synth``; see that package for the problem definitions
(``dst = s R src R~ + t`` for 3D-3D, cam_from_world pixels for PnP).
"""

from __future__ import annotations

from ._extras import load_extra

_ds = load_extra("data_synth")

CONFIGURATIONS = _ds.CONFIGURATIONS
AbsolutePoseProblems = _ds.AbsolutePoseProblems
Correspondence3DProblems = _ds.Correspondence3DProblems
load = _ds.load
make_3d3d = _ds.make_3d3d
make_absolute_pose = _ds.make_absolute_pose
random_rotors = _ds.random_rotors
rotors_from_axis_angle = _ds.rotors_from_axis_angle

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
