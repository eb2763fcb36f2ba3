"""Rigid (dst = R src + t) and similarity: gavision estimate_rigid vs pycolmap
estimate_rigid3d / estimate_sim3d, OpenCV Umeyama, scipy align_vectors on centred points,
numpy SVD Kabsch, roma rigid_points_registration; single problems N = 10 .. 10^6, batches,
the memory-read bound.  Accuracy: rotation and translation error against the ground truth."""

from __future__ import annotations

from ..harness import Context
from ._threed import run_threed

NAME = "rigid"


def run(ctx: Context) -> None:
    run_threed(ctx, NAME)
