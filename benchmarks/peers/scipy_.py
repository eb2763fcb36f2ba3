"""scipy.spatial.transform adapter: Rotation (xyzw), align_vectors, Slerp.

Conventions: ``Rotation.as_quat()`` is Hamilton xyzw -> rotor (w, -x, -y, -z).
``Rotation.align_vectors(a, b)`` returns R with a ~ R b, i.e. it maps **b onto a**: for
tgt_from_src we call ``align_vectors(dst, src)``.
"""

from __future__ import annotations

import numpy as np

from . import Call, Pose, as_f64
from ._convert import rotor_from_xyzw, rotor_to_xyzw

try:
    import scipy
    from scipy.spatial.transform import Rotation, Slerp  # noqa: F401 (re-exported)

    AVAILABLE, VERSION, WHY = True, scipy.__version__, ""
except ImportError as exc:  # pragma: no cover - scipy is a bench dependency
    AVAILABLE, VERSION, WHY = False, None, str(exc)

LIBRARY = "scipy"


def to_rotation(rotor) -> "Rotation":
    return Rotation.from_quat(rotor_to_xyzw(rotor))


def from_rotation(rot: "Rotation") -> np.ndarray:
    return rotor_from_xyzw(rot.as_quat())


def rotation(src, dst) -> Call:
    """Least-squares rotation, dst ~ R src (no centring): ``align_vectors(dst, src)``."""
    a, b = as_f64(dst), as_f64(src)
    return Call(lambda: Rotation.align_vectors(a, b)[0],
                lambda rot: Pose(rotor=from_rotation(rot)))


def rigid(src, dst) -> Call:
    """Kabsch via align_vectors on centred points; t = mean(dst) - R mean(src)."""
    s, d = as_f64(src), as_f64(dst)

    def run():
        ms, md = s.mean(axis=0), d.mean(axis=0)
        rot = Rotation.align_vectors(d - md, s - ms)[0]
        return rot, md - rot.apply(ms)

    return Call(run, lambda out: Pose(rotor=from_rotation(out[0]), translation=out[1]))


def slerp_pairs(r0: "Rotation", r1: "Rotation", t: np.ndarray) -> "Rotation":
    """Element-wise slerp of B pairs at B times: r0 exp(t log(r0^-1 r1)), vectorised scipy."""
    return r0 * Rotation.from_rotvec((r0.inv() * r1).as_rotvec() * t[:, None])
