"""Per-problem status codes carried by every estimate's ``status`` field.

``success`` is ``status == Status.OK``; the code says why a problem failed.
"""

from __future__ import annotations

from enum import IntEnum

__all__ = ["Status"]


class Status(IntEnum):
    """Why a problem of a batch failed; ``success`` is ``status == Status.OK``.

    Every estimate carries ``status`` (an integer array of the batch shape) and
    ``success``; data-dependent failure is reported here and never raised. The codes:
    OK (0), DEGENERATE (1: the answer is not unique, e.g. collinear points), REFLECTION
    (2: the data fit a reflection markedly better than a rotation), INSUFFICIENT_WEIGHT
    (3: fewer non-zero-weight points than the method needs), NO_CONVERGENCE (4),
    TOO_FEW_INLIERS (5: RANSAC found no model whose support beats chance),
    BEHIND_CAMERA (6), NON_FINITE (7: the solve produced NaN / infinity).

    Examples
    --------
    >>> import numpy as np
    >>> import gavision as gv
    >>> line = np.c_[np.arange(5.0), np.zeros(5), np.zeros(5)]
    >>> est = gv.estimate_rotation(line, line)
    >>> bool(est.success), Status(int(est.status)).name
    (False, 'DEGENERATE')
    """

    OK = 0
    DEGENERATE = 1  # collinear points / parallel vectors: the rotor is not unique
    REFLECTION = 2  # the data are related by a reflection, no rotor exists
    INSUFFICIENT_WEIGHT = 3  # fewer effective (non-zero weight) points than the method needs
    NO_CONVERGENCE = 4  # an iterative refinement did not converge
    TOO_FEW_INLIERS = 5  # RANSAC found no model with enough support
    BEHIND_CAMERA = 6  # all / most points have non-positive depth
    NON_FINITE = 7  # the solve produced NaN/inf (never reported as success)
    PURE_ROTATION = 8  # two views related by a rotation alone: rotation found, translation undefined
