"""Robust losses for iteratively reweighted least squares.

Each loss rho acts on the squared residual r^2 (scale c, residual units):

* ``"l2"``:     rho = r^2
* ``"huber"``:  rho = r^2 for |r| <= c, 2 c |r| - c^2 beyond
* ``"cauchy"``: rho = c^2 log(1 + r^2 / c^2)

The IRLS weight is rho'(r^2) (1 for l2 at r = 0 for all three), so a weighted
least-squares solve with these weights is one reweighting step.
"""

from __future__ import annotations

from typing import Any

from ._backend import namespace
from .errors import OptionError
from .validation import check_choice, check_real

Array = Any

__all__ = ["LOSSES", "check_loss", "robust_cost", "robust_weights"]

LOSSES = ("l2", "huber", "cauchy")


def check_loss(loss: str, loss_scale: float) -> float:
    """Check a loss name and its scale (a positive finite real, not a string or bool);
    returns the scale as a float."""
    check_choice("loss", loss, LOSSES)
    return check_real("loss_scale", loss_scale)


def robust_cost(sq: Array, loss: str, scale: float) -> Array:
    """rho(r^2) element-wise."""
    xp = namespace(sq)
    c2 = float(scale) ** 2
    if loss == "l2":
        return sq
    if loss == "huber":
        r = xp.sqrt(sq)
        return xp.where(r <= scale, sq, 2.0 * scale * r - c2)
    if loss == "cauchy":
        return c2 * xp.log1p(sq / c2)
    raise OptionError(f"loss: expected one of {LOSSES}, got {loss!r}")


def robust_weights(sq: Array, loss: str, scale: float) -> Array:
    """IRLS weights rho'(r^2) element-wise, in [0, 1]."""
    xp = namespace(sq)
    c2 = float(scale) ** 2
    if loss == "l2":
        return xp.ones_like(sq)
    if loss == "huber":
        r = xp.sqrt(sq)
        return xp.where(r <= scale, xp.ones_like(sq), scale / xp.where(r > 0, r, 1.0))
    if loss == "cauchy":
        return 1.0 / (1.0 + sq / c2)
    raise OptionError(f"loss: expected one of {LOSSES}, got {loss!r}")
