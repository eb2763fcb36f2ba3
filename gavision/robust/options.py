"""Options of the robust (RANSAC) estimators: one frozen, validated dataclass.

Every field is checked in ``__post_init__``; an invalid value raises
:class:`gavision.errors.OptionError` naming the field and the value it got.
Unknown keys are rejected by the constructor (a ``TypeError`` from Python) and
by :meth:`RansacOptions.from_dict` (an ``OptionError`` listing them), unlike
PoseLib, whose option dicts silently ignore unknown keys.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from ..errors import OptionError
from ..kernels.tuning import RANSAC_THRESHOLD_BOUNDS

__all__ = ["SAMPLERS", "SCORES", "RansacOptions", "as_ransac_options"]

SCORES = ("msac", "ransac")
SAMPLERS = ("uniform", "prosac")
_MAX_SEED = 2**63 - 1


def _is_int(x: Any) -> bool:
    return isinstance(x, numbers.Integral) and not isinstance(x, bool)


def _check_int(name: str, value: Any, lo: int) -> int:
    if not _is_int(value):
        raise OptionError(f"{name}: expected an integer >= {lo}, got {value!r}")
    v = int(value)
    if v < lo:
        raise OptionError(f"{name}: expected an integer >= {lo}, got {value!r}")
    return v


def _check_float(name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise OptionError(f"{name}: expected a number, got {value!r}")
    return float(value)


@dataclass(frozen=True)
class RansacOptions:
    """Options of :func:`gavision.robust.ransac` and the robust entry points.

    Attributes:
        threshold: inlier threshold tau on the (unsquared) residual, in the
            estimator's units: a Euclidean distance in the units of ``dst`` for
            3D-3D (rotation, rigid, similarity: ``|dst_i - (s R src_i R~ + t)|``),
            pixels for PnP (reprojection error ``|Camera.project(R X R~ + t) - x|``).
            ``None`` (default) takes the estimator's default: 12 px for PnP (as
            COLMAP and PoseLib); 3D-3D has no unit-free default, so ``None`` there
            raises :class:`OptionError` when the estimator runs. Limited to
            ``kernels.tuning.RANSAC_THRESHOLD_BOUNDS`` (1e-150 .. 1e150: tau^2 must be a
            normal float64); rescale scenes beyond that.
        confidence: probability in (0, 1) that at least one all-inlier sample was
            drawn when the stopping rule fires (default 0.9999, as PoseLib).
        min_iterations: hypotheses always drawn per problem (default 100); must not
            exceed ``max_iterations``.
        max_iterations: hard cap on the hypotheses drawn per problem (default 10000).
        seed: seed of the counter-based sampler (integer in [0, 2**63 - 1]). The same
            seed gives bit-identical results on the same backend, and the same
            samples on numpy and torch.
        problem_offset: added to each problem's flat batch index before it is hashed by
            the sampler (default 0). A slice of a batch starting at problem k solved with
            ``problem_offset=k`` draws the samples the whole batch would draw for it
            (``gavision.dask`` sets it per chunk).
        score: ``"msac"`` (default, cost sum_i min(r_i^2, tau^2), Torr & Zisserman
            2000) or ``"ransac"`` (inlier counting).
        local_optimization: run LO (Chum et al. 2003): refit on the inliers of each new
            best model, iterated while the score improves (IRLS on the truncated
            quadratic loss, whose IRLS weights are exactly the inlier indicator); a
            refit that lowers the cost only by a rounding-level amount (relative 1e-9)
            is kept but not iterated on.
        local_optimization_iterations: cap on LO refits per new best model (default 10).
        sampler: ``"uniform"`` (default) or ``"prosac"`` (Chum & Matas 2005), which
            needs per-point quality scores (larger = better), see
            :func:`gavision.robust.ransac` ``quality``.
        min_inliers: a problem succeeds only with at least this many inliers;
            ``None`` (default) means ``sample_size + 1`` of the estimator (one point
            beyond the minimal sample verifies it: 4 for PnP, 5 for homographies, 6 for
            essential matrices, 8 for fundamental matrices, 4 for rigid motions; OpenCV
            and pycolmap solve these sizes). ``sample_size`` itself accepts an
            unverified minimal fit, as OpenCV's front ends do.
        significance: the support of the best model must also be unlikely under
            chance: with p0 the chance inlier rate of the model, measured on data
            whose correspondences were shuffled, success needs
            ``P[Binomial(N - s, p0') >= num_inliers - s] <= significance / K``
            with p0' = p0 min(1, r_max / tau) the chance rate at the inliers' own
            scale (r_max their largest residual: a model fitting far below the
            threshold is not refused because the threshold is generous)
            (Chernoff bound, K = hypotheses tried, a Bonferroni correction), so pure
            noise fails in about ``1 - significance`` of trials or more. ``0`` turns
            the test off (then only ``min_inliers`` guards against noise).
            Default 0.01.
        hypotheses_per_round: hypotheses solved and scored per problem in the first
            vectorised round (default 100); each later round is 4 times larger, never
            more than the stopping rule can still need, and lowered automatically so
            that problems x hypotheses x candidates x points stays under
            ``max_round_elements``. With LO off, results do not depend on it (the
            stopping rule is applied hypothesis by hypothesis).
        max_round_elements: cap (array elements) on a round's problems x hypotheses x
            candidates x points, default 2**22 (the residuals themselves are scored in
            smaller cache-sized blocks).

    Examples
    --------
    >>> opts = RansacOptions(threshold=2.0, seed=0)
    >>> opts.threshold, opts.seed
    (2.0, 0)
    >>> RansacOptions.from_dict({"threshold": 2.0, "treshold": 3.0})  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    gavision.errors.OptionError: ...
    """

    threshold: float | None = None
    confidence: float = 0.9999
    min_iterations: int = 100
    max_iterations: int = 10000
    seed: int = 0
    score: str = "msac"
    local_optimization: bool = True
    local_optimization_iterations: int = 10
    sampler: str = "uniform"
    min_inliers: int | None = None
    significance: float = 0.01
    hypotheses_per_round: int = 100
    max_round_elements: int = 2**22
    problem_offset: int = 0

    def __post_init__(self) -> None:
        if self.threshold is not None:
            t = _check_float("threshold", self.threshold)
            if not (t > 0.0 and math.isfinite(t)):
                raise OptionError(
                    f"threshold: expected a positive finite residual (not squared), got {self.threshold!r}"
                )
            lo, hi = RANSAC_THRESHOLD_BOUNDS
            if not (lo <= t <= hi):
                raise OptionError(
                    f"threshold: expected a value in [{lo:g}, {hi:g}] (its square is compared "
                    f"with squared residuals and must be a normal float), got {self.threshold!r}; "
                    "rescale the data"
                )
            object.__setattr__(self, "threshold", t)
        c = _check_float("confidence", self.confidence)
        if not (0.0 < c < 1.0):
            raise OptionError(f"confidence: expected a number in (0, 1), got {self.confidence!r}")
        object.__setattr__(self, "confidence", c)
        mn = _check_int("min_iterations", self.min_iterations, 1)
        mx = _check_int("max_iterations", self.max_iterations, 1)
        if mn > mx:
            raise OptionError(
                f"min_iterations: must not exceed max_iterations, got min_iterations={mn} > "
                f"max_iterations={mx}"
            )
        object.__setattr__(self, "min_iterations", mn)
        object.__setattr__(self, "max_iterations", mx)
        off = _check_int("problem_offset", self.problem_offset, 0)
        if off > 2**62:
            raise OptionError(f"problem_offset: expected an integer in [0, 2**62], got {off!r}")
        object.__setattr__(self, "problem_offset", off)
        seed = _check_int("seed", self.seed, 0)
        if seed > _MAX_SEED:
            # the counter-based sampler (and its native port) hashes the seed as a 64-bit word
            raise OptionError(f"seed: expected an integer in [0, 2**63 - 1], got {self.seed!r}")
        object.__setattr__(self, "seed", seed)
        if self.score not in SCORES:
            raise OptionError(f"score: expected one of {SCORES}, got {self.score!r}")
        if not isinstance(self.local_optimization, bool):
            raise OptionError(
                f"local_optimization: expected True or False, got {self.local_optimization!r}"
            )
        object.__setattr__(
            self,
            "local_optimization_iterations",
            _check_int("local_optimization_iterations", self.local_optimization_iterations, 1),
        )
        if self.sampler not in SAMPLERS:
            raise OptionError(f"sampler: expected one of {SAMPLERS}, got {self.sampler!r}")
        if self.min_inliers is not None:
            object.__setattr__(self, "min_inliers", _check_int("min_inliers", self.min_inliers, 1))
        a = _check_float("significance", self.significance)
        if not (0.0 <= a < 1.0):
            raise OptionError(f"significance: expected a number in [0, 1), got {self.significance!r}")
        object.__setattr__(self, "significance", a)
        object.__setattr__(
            self,
            "hypotheses_per_round",
            _check_int("hypotheses_per_round", self.hypotheses_per_round, 1),
        )
        object.__setattr__(
            self, "max_round_elements", _check_int("max_round_elements", self.max_round_elements, 1)
        )

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> RansacOptions:
        """Build options from a mapping; unknown keys raise :class:`OptionError` naming them.

        >>> RansacOptions.from_dict({"threshold": 2.0, "max_iterations": 500}).max_iterations
        500
        >>> RansacOptions.from_dict({"treshold": 2.0})
        Traceback (most recent call last):
        ...
        gavision.errors.OptionError: RansacOptions: unknown option(s) 'treshold'; known: ...
        """
        if not isinstance(d, Mapping):
            raise OptionError(f"RansacOptions.from_dict: expected a mapping, got {type(d).__name__}")
        known = [f.name for f in dataclasses.fields(cls)]
        unknown = [k for k in d if k not in known]
        if unknown:
            names = ", ".join(repr(k) for k in unknown)
            raise OptionError(
                f"RansacOptions: unknown option(s) {names}; known: {', '.join(known)}"
            )
        return cls(**dict(d))

    def replace(self, **changes: Any) -> RansacOptions:
        """A copy with some fields changed (validated; unknown keys raise OptionError)."""
        known = [f.name for f in dataclasses.fields(self)]
        unknown = [k for k in changes if k not in known]
        if unknown:
            names = ", ".join(repr(k) for k in unknown)
            raise OptionError(f"RansacOptions: unknown option(s) {names}; known: {', '.join(known)}")
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def as_ransac_options(value: Any) -> RansacOptions | None:
    """The one rule for every estimator's ``ransac=`` argument.

    ``None`` / ``False``: no RANSAC; ``True``: ``RansacOptions()`` (the estimator's default
    threshold); a mapping through :meth:`RansacOptions.from_dict`; a :class:`RansacOptions`
    (or another options object, which the estimator validates) as is. A string or a number
    raises :class:`OptionError`.

    >>> as_ransac_options(True).max_iterations, as_ransac_options(None)
    (10000, None)
    >>> as_ransac_options({"threshold": 2.0}).threshold
    2.0
    """
    if value is None or value is False:
        return None
    if value is True:
        return RansacOptions()
    if isinstance(value, Mapping):
        return RansacOptions.from_dict(value)
    if not isinstance(value, (str, bytes, numbers.Number)):
        return value
    raise OptionError(
        f"ransac: expected None, False, True, a RansacOptions or a mapping of its fields, got "
        f"{type(value).__name__}"
    )
