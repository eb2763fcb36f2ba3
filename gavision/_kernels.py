"""Alias of :mod:`gavision.kernels.rotor` (the rotor component kernels moved there).

Kept so that ``from gavision import _kernels as K`` and ``from ._kernels import _ew`` in
modules not yet switched to :mod:`gavision.kernels` keep working; new code imports
:mod:`gavision.kernels` directly. No code lives here.
"""

from __future__ import annotations

from .kernels.rotor import (  # noqa: F401
    _CHUNK,
    _prod,
    _ScalarNamespace,
    _SCALAR_NS,
    _xp,
    _assemble,
    _ew,
    _full,
    _ew_torch,
    _k_mul,
    _k_reverse,
    _k_cross,
    _k_apply,
    _apply_numpy,
    _k_matrix,
    _MATRIX_W,
    _matrix_numpy,
    _k_shepperd,
    _k_normalize,
    split4,
    _tiny_float64,
    _tiny_out,
    even_mul,
    _k_mul2,
    _flip_tail,
    even_reverse,
    rotor_from_quat_wxyz,
    rotor_to_quat_wxyz,
    _k_apply2,
    rotor_apply,
    _apply,
    _k_apply_inv,
    _k_matrix_raw,
    _k_cross2,
    cross,
    _k_matrix2,
    rotor_to_matrix,
    _k_shepperd2,
    matrix_to_rotor,
    _k_normalize2,
    normalize,
)
from .kernels.rotor import Array  # noqa: F401
