"""Rotation only (dst = R src, no centring): gavision estimate_rotation vs scipy
align_vectors, numpy SVD Kabsch, roma special_procrustes; single problems N = 10 .. 10^6,
batches, the memory-read bound.  Accuracy: rotation error against the ground truth."""

from __future__ import annotations

from ..harness import Context
from ._threed import run_threed

NAME = "rotation"


def run(ctx: Context) -> None:
    run_threed(ctx, NAME)
