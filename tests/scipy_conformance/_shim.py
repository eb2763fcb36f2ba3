"""The thin adaptation that runs SciPy's own Rotation / Slerp / RotationSpline tests
against gavision: scipy's names bound to gavision's classes, nothing re-implemented.

* ``Rotation`` is :class:`gavision.Rotor` seen through a metaclass: attribute access
  (``Rotation.from_quat``, ``Rotation.inv``, ...) is forwarded to ``Rotor``,
  ``isinstance(x, Rotation)`` is ``isinstance(x, Rotor)``, and only the raw constructor
  differs, because scipy's ``Rotation(quat)`` takes an xyzw quaternion where
  ``Rotor(components)`` takes (s, b23, b31, b12): ``Rotation(q)`` is
  ``Rotor.from_quat(q)``.
* ``Slerp`` is :class:`gavision.Slerp`; ``RotationSpline`` is :class:`gavision.RotorSpline`.
* scipy's array-API test decorators (``make_xp_test_case`` ...) become no-ops: the suite
  runs on numpy only (see README.md).
"""

from __future__ import annotations

from typing import Any

import gavision as gv

Rotor = gv.Rotor


# scipy API gavision deliberately does not offer (see README.md): Davenport angles, and
# item assignment on an immutable value type.
_NOT_PROVIDED = {"as_davenport", "from_davenport", "__setitem__"}


def _not_provided(name: str) -> Any:
    def f(*args: Any, **kwargs: Any) -> Any:
        raise NotImplementedError(f"gavision.Rotor does not provide {name}")

    f.__name__ = name
    return f


class _RotationMeta(type):
    def __instancecheck__(cls, obj: Any) -> bool:
        return isinstance(obj, Rotor)

    def __subclasscheck__(cls, sub: type) -> bool:
        return issubclass(sub, Rotor)

    def __getattr__(cls, name: str) -> Any:
        if name in _NOT_PROVIDED:  # referenced by excluded tests' decorators only
            return _not_provided(name)
        return getattr(Rotor, name)

    def __call__(cls, quat: Any, normalize: bool = True, copy: bool = True, *,
                 scalar_first: bool = False) -> Any:
        return Rotor.from_quat(quat, scalar_first=scalar_first)


class Rotation(metaclass=_RotationMeta):
    """scipy's name for :class:`gavision.Rotor` (see the module docstring)."""


Slerp = gv.Slerp
RotationSpline = gv.RotorSpline


def make_xp_test_case(*funcs: Any, **kwargs: Any) -> Any:
    return lambda f: f


def make_xp_pytest_marks(*funcs: Any, **kwargs: Any) -> list:
    return []


class _NoBackend:
    """Stands in for scipy's private backend modules (only used by excluded tests)."""


cython_backend = _NoBackend()
xp_backend = _NoBackend()
