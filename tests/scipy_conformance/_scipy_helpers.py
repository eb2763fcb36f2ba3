"""SciPy's private test helpers the ported tests use, vendored (numpy / array-api-compat only).

The ported test files import these names from here instead of from ``scipy._lib`` and
``scipy.spatial.transform._rotation_spline``, which are private and move between SciPy
releases (``scipy._lib.array_api_extra`` is gone from the layout 1.18 resolves). The
functions below are copied from SciPy 1.17.1 (``scipy/_lib/_array_api.py``,
``scipy/_lib/array_api_extra``, ``scipy/spatial/transform/_rotation_spline.py``),
reduced to the numpy branch that ``conftest.py``'s ``xp`` fixture exercises.

Copyright (c) 2001-2002 Enthought, Inc. 2003, SciPy Developers.
All rights reserved.

Redistribution and use in source and binary forms, with or without
modification, are permitted provided that the following conditions
are met:

1. Redistributions of source code must retain the above copyright
   notice, this list of conditions and the following disclaimer.

2. Redistributions in binary form must reproduce the above
   copyright notice, this list of conditions and the following
   disclaimer in the documentation and/or other materials provided
   with the distribution.

3. Neither the name of the copyright holder nor the names of its
   contributors may be used to endorse or promote products derived
   from this software without specific prior written permission.

THIS SOFTWARE IS PROVIDED BY THE COPYRIGHT HOLDERS AND CONTRIBUTORS
"AS IS" AND ANY EXPRESS OR IMPLIED WARRANTIES, INCLUDING, BUT NOT
LIMITED TO, THE IMPLIED WARRANTIES OF MERCHANTABILITY AND FITNESS FOR
A PARTICULAR PURPOSE ARE DISCLAIMED. IN NO EVENT SHALL THE COPYRIGHT
OWNER OR CONTRIBUTORS BE LIABLE FOR ANY DIRECT, INDIRECT, INCIDENTAL,
SPECIAL, EXEMPLARY, OR CONSEQUENTIAL DAMAGES (INCLUDING, BUT NOT
LIMITED TO, PROCUREMENT OF SUBSTITUTE GOODS OR SERVICES; LOSS OF USE,
DATA, OR PROFITS; OR BUSINESS INTERRUPTION) HOWEVER CAUSED AND ON ANY
THEORY OF LIABILITY, WHETHER IN CONTRACT, STRICT LIABILITY, OR TORT
(INCLUDING NEGLIGENCE OR OTHERWISE) ARISING IN ANY WAY OUT OF THE USE
OF THIS SOFTWARE, EVEN IF ADVISED OF THE POSSIBILITY OF SUCH DAMAGE.
"""
# ruff: noqa

from __future__ import annotations

import types

import array_api_compat
import array_api_compat.numpy as _np_compat
import numpy as np
import pytest

__all__ = [
    "array_namespace", "eager_warns", "is_lazy_array", "is_numpy", "xp_assert_close",
    "xp_assert_equal", "xp_default_dtype", "xp_device_type", "xp_vector_norm", "xpx",
    "_angular_rate_to_rotvec_dot_matrix", "_rotvec_dot_to_angular_rate_matrix",
    "_matrix_vector_product_of_stacks", "_angular_acceleration_nonlinear_term",
    "_create_block_3_diagonal_matrix",
]


# ---- scipy/_lib/_array_api.py (numpy branch; SCIPY_ARRAY_API unset) ----

def array_namespace(*arrays):
    """numpy arrays, scalars and lists -> array_api_compat.numpy (scipy's default mode)."""
    for a in arrays:
        if array_api_compat.is_array_api_obj(a) and not isinstance(a, (np.ndarray, np.generic)):
            return array_api_compat.array_namespace(a)
    return _np_compat


def is_numpy(xp):
    return xp.__name__ in ("numpy", "array_api_compat.numpy")


def is_lazy_array(x):
    return False  # numpy, the only backend the fixture yields, is eager


def eager_warns(warning_type, *, match=None, xp):
    return pytest.warns(warning_type, match=match)


def _strict_check(actual, desired, xp, *, check_namespace=True, check_dtype=True,
                  check_shape=True, check_0d=True):
    __tracebackhide__ = True
    if xp is None:
        xp = array_namespace(desired)
    if check_namespace:
        assert array_namespace(desired) == xp, "namespace of desired array does not match"
        assert array_namespace(actual) == xp, "namespaces of actual and desired do not match"
    if is_numpy(xp) and check_0d:
        _msg = ("Array-ness does not match:\n Actual: "
                f"{type(actual)}\n Desired: {type(desired)}")
        assert ((xp.isscalar(actual) and xp.isscalar(desired))
                or (not xp.isscalar(actual) and not xp.isscalar(desired))), _msg
    actual = xp.asarray(actual)
    desired = xp.asarray(desired)
    if check_dtype:
        _msg = f"dtypes do not match.\nActual: {actual.dtype}\nDesired: {desired.dtype}"
        assert actual.dtype == desired.dtype, _msg
    if check_shape:
        _msg = f"Shapes do not match.\nActual: {actual.shape}\nDesired: {desired.shape}"
        assert actual.shape == desired.shape, _msg
    desired = xp.broadcast_to(desired, actual.shape)
    return actual, desired, xp


def xp_assert_equal(actual, desired, *, check_namespace=True, check_dtype=True,
                    check_shape=True, check_0d=True, err_msg='', xp=None):
    __tracebackhide__ = True
    actual, desired, xp = _strict_check(
        actual, desired, xp, check_namespace=check_namespace, check_dtype=check_dtype,
        check_shape=check_shape, check_0d=check_0d)
    return np.testing.assert_array_equal(actual, desired, err_msg=err_msg)


def xp_assert_close(actual, desired, *, rtol=None, atol=0, check_namespace=True,
                    check_dtype=True, check_shape=True, check_0d=True, err_msg='', xp=None):
    __tracebackhide__ = True
    actual, desired, xp = _strict_check(
        actual, desired, xp, check_namespace=check_namespace, check_dtype=check_dtype,
        check_shape=check_shape, check_0d=check_0d)
    floating = xp.isdtype(actual.dtype, ('real floating', 'complex floating'))
    if rtol is None and floating:
        rtol = xp.finfo(actual.dtype).eps ** 0.5 * 4
    elif rtol is None:
        rtol = 1e-7
    return np.testing.assert_allclose(actual, desired, rtol=rtol, atol=atol, err_msg=err_msg)


def xp_vector_norm(x, /, *, axis=None, keepdims=False, ord=2, xp=None):
    return np.linalg.norm(x, ord=ord, axis=axis, keepdims=keepdims)


def xp_default_dtype(xp):
    return xp.float64


def xp_device_type(a):
    if isinstance(a, (np.ndarray, np.generic)):
        return "cpu"
    if array_api_compat.is_torch_array(a):
        return a.device.type
    return None


# ---- scipy/_lib/array_api_extra (at, default_dtype, isclose; eager numpy) ----

class _AtIndexed:
    def __init__(self, x, idx):
        self._x, self._idx = x, idx

    def _apply(self, op, y):
        out = np.array(self._x, copy=True)
        if op is None:
            out[self._idx] = y
        else:
            out[self._idx] = op(out[self._idx], y)
        return out

    def set(self, y, /, **kw):
        return self._apply(None, y)

    def add(self, y, /, **kw):
        return self._apply(np.add, y)

    def subtract(self, y, /, **kw):
        return self._apply(np.subtract, y)

    def multiply(self, y, /, **kw):
        return self._apply(np.multiply, y)

    def divide(self, y, /, **kw):
        return self._apply(np.divide, y)


class _At:
    def __init__(self, x, idx=None):
        self._x = x

    def __getitem__(self, idx):
        return _AtIndexed(self._x, idx)


def _default_dtype(xp, kind="real floating", *, device=None):
    return xp.__array_namespace_info__().default_dtypes(device=device)[kind]


def _isclose(a, b, *, rtol=1e-05, atol=1e-08, equal_nan=False, xp=None):
    return np.isclose(a, b, rtol=rtol, atol=atol, equal_nan=equal_nan)


xpx = types.SimpleNamespace(at=_At, default_dtype=_default_dtype, isclose=_isclose)


# ---- scipy/spatial/transform/_rotation_spline.py (the private helpers its tests check) ----

def _create_skew_matrix(x):
    """Create skew-symmetric matrices corresponding to vectors.

    Parameters
    ----------
    x : ndarray, shape (n, 3)
        Set of vectors.

    Returns
    -------
    ndarray, shape (n, 3, 3)
    """
    result = np.zeros((len(x), 3, 3))
    result[:, 0, 1] = -x[:, 2]
    result[:, 0, 2] = x[:, 1]
    result[:, 1, 0] = x[:, 2]
    result[:, 1, 2] = -x[:, 0]
    result[:, 2, 0] = -x[:, 1]
    result[:, 2, 1] = x[:, 0]
    return result


def _matrix_vector_product_of_stacks(A, b):
    """Compute the product of stack of matrices and vectors."""
    return np.einsum("ijk,ik->ij", A, b)


def _angular_rate_to_rotvec_dot_matrix(rotvecs):
    """Compute matrices to transform angular rates to rot. vector derivatives.

    The matrices depend on the current attitude represented as a rotation
    vector.

    Parameters
    ----------
    rotvecs : ndarray, shape (n, 3)
        Set of rotation vectors.

    Returns
    -------
    ndarray, shape (n, 3, 3)
    """
    norm = np.linalg.norm(rotvecs, axis=1)
    k = np.empty_like(norm)

    mask = norm > 1e-4
    nm = norm[mask]
    k[mask] = (1 - 0.5 * nm / np.tan(0.5 * nm)) / nm**2
    mask = ~mask
    nm = norm[mask]
    k[mask] = 1/12 + 1/720 * nm**2

    skew = _create_skew_matrix(rotvecs)

    result = np.empty((len(rotvecs), 3, 3))
    result[:] = np.identity(3)
    result[:] += 0.5 * skew
    result[:] += k[:, None, None] * np.matmul(skew, skew)

    return result


def _rotvec_dot_to_angular_rate_matrix(rotvecs):
    """Compute matrices to transform rot. vector derivatives to angular rates.

    The matrices depend on the current attitude represented as a rotation
    vector.

    Parameters
    ----------
    rotvecs : ndarray, shape (n, 3)
        Set of rotation vectors.

    Returns
    -------
    ndarray, shape (n, 3, 3)
    """
    norm = np.linalg.norm(rotvecs, axis=1)
    k1 = np.empty_like(norm)
    k2 = np.empty_like(norm)

    mask = norm > 1e-4
    nm = norm[mask]
    k1[mask] = (1 - np.cos(nm)) / nm ** 2
    k2[mask] = (nm - np.sin(nm)) / nm ** 3

    mask = ~mask
    nm = norm[mask]
    k1[mask] = 0.5 - nm ** 2 / 24
    k2[mask] = 1 / 6 - nm ** 2 / 120

    skew = _create_skew_matrix(rotvecs)

    result = np.empty((len(rotvecs), 3, 3))
    result[:] = np.identity(3)
    result[:] -= k1[:, None, None] * skew
    result[:] += k2[:, None, None] * np.matmul(skew, skew)

    return result


def _angular_acceleration_nonlinear_term(rotvecs, rotvecs_dot):
    """Compute the non-linear term in angular acceleration.

    The angular acceleration contains a quadratic term with respect to
    the derivative of the rotation vector. This function computes that.

    Parameters
    ----------
    rotvecs : ndarray, shape (n, 3)
        Set of rotation vectors.
    rotvecs_dot : ndarray, shape (n, 3)
        Set of rotation vector derivatives.

    Returns
    -------
    ndarray, shape (n, 3)
    """
    norm = np.linalg.norm(rotvecs, axis=1)
    dp = np.sum(rotvecs * rotvecs_dot, axis=1)
    cp = np.cross(rotvecs, rotvecs_dot)
    ccp = np.cross(rotvecs, cp)
    dccp = np.cross(rotvecs_dot, cp)

    k1 = np.empty_like(norm)
    k2 = np.empty_like(norm)
    k3 = np.empty_like(norm)

    mask = norm > 1e-4
    nm = norm[mask]
    k1[mask] = (-nm * np.sin(nm) - 2 * (np.cos(nm) - 1)) / nm ** 4
    k2[mask] = (-2 * nm + 3 * np.sin(nm) - nm * np.cos(nm)) / nm ** 5
    k3[mask] = (nm - np.sin(nm)) / nm ** 3

    mask = ~mask
    nm = norm[mask]
    k1[mask] = 1/12 - nm ** 2 / 180
    k2[mask] = -1/60 + nm ** 2 / 12604
    k3[mask] = 1/6 - nm ** 2 / 120

    dp = dp[:, None]
    k1 = k1[:, None]
    k2 = k2[:, None]
    k3 = k3[:, None]

    return dp * (k1 * cp + k2 * ccp) + k3 * dccp



def _create_block_3_diagonal_matrix(A, B, d):
    """Create a 3-diagonal block matrix as banded.

    The matrix has the following structure:

        DB...
        ADB..
        .ADB.
        ..ADB
        ...AD

    The blocks A, B and D are 3-by-3 matrices. The D matrices has the form
    d * I.

    Parameters
    ----------
    A : ndarray, shape (n, 3, 3)
        Stack of A blocks.
    B : ndarray, shape (n, 3, 3)
        Stack of B blocks.
    d : ndarray, shape (n + 1,)
        Values for diagonal blocks.

    Returns
    -------
    ndarray, shape (11, 3 * (n + 1))
        Matrix in the banded form as used by `scipy.linalg.solve_banded`.
    """
    ind = np.arange(3)
    ind_blocks = np.arange(len(A))

    A_i = np.empty_like(A, dtype=int)
    A_i[:] = ind[:, None]
    A_i += 3 * (1 + ind_blocks[:, None, None])

    A_j = np.empty_like(A, dtype=int)
    A_j[:] = ind
    A_j += 3 * ind_blocks[:, None, None]

    B_i = np.empty_like(B, dtype=int)
    B_i[:] = ind[:, None]
    B_i += 3 * ind_blocks[:, None, None]

    B_j = np.empty_like(B, dtype=int)
    B_j[:] = ind
    B_j += 3 * (1 + ind_blocks[:, None, None])

    diag_i = diag_j = np.arange(3 * len(d))
    i = np.hstack((A_i.ravel(), B_i.ravel(), diag_i))
    j = np.hstack((A_j.ravel(), B_j.ravel(), diag_j))
    values = np.hstack((A.ravel(), B.ravel(), np.repeat(d, 3)))

    u = 5
    l = 5
    result = np.zeros((u + l + 1, 3 * len(d)))
    result[u + i - j, j] = values
    return result


