"""Minimal-sample generation for RANSAC: the counter-based generator, uniform and PROSAC.

Indices come from a counter-based generator (SplitMix64 of ``(seed, problem, hypothesis,
draw)``) evaluated with numpy, so numpy and torch (and the native RANSAC) see the same
samples, the same seed gives bit-identical results, and a problem's samples do not depend
on the round size nor on when the other problems of its batch finish. Each hypothesis
draws ``sample_size`` distinct indices among the points of positive weight (the r-th
unselected index: an exact uniform draw without replacement).

Samplers are objects with ``prepare(valid, num_valid, sample_size, quality,
max_iterations)`` (once per call) and ``draw(problems, hypotheses) -> (A, H, s)``
indices; :func:`make_sampler` builds the one named by ``RansacOptions.sampler``.
PROSAC: Chum & Matas, CVPR 2005.
"""

from __future__ import annotations

import math

import numpy as np

from ..errors import OptionError

__all__ = ["ProsacSampler", "UniformSampler", "make_sampler", "sample_indices"]


_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)


def _mix(z: np.ndarray) -> np.ndarray:
    z = (z ^ (z >> np.uint64(30))) * _M1
    z = (z ^ (z >> np.uint64(27))) * _M2
    return z ^ (z >> np.uint64(31))


def _uniform(seed: int, stream: int, b: np.ndarray, t: np.ndarray, k: np.ndarray) -> np.ndarray:
    """Uniform [0, 1) doubles, a hash of (seed, stream, problem b, hypothesis t, draw k)."""
    with np.errstate(over="ignore"):
        b, t, k = np.broadcast_arrays(
            np.asarray(b, np.uint64), np.asarray(t, np.uint64), np.asarray(k, np.uint64)
        )
        h = _mix(np.atleast_1d(np.full(b.shape, seed, np.uint64)) + _GOLDEN)
        h = _mix(h + np.uint64(stream) * _GOLDEN)
        h = _mix(h ^ (b + _GOLDEN))
        h = _mix(h ^ (t + _GOLDEN))
        h = _mix(h ^ (k + _GOLDEN))
    return (h >> np.uint64(11)).astype(np.float64) * (1.0 / 9007199254740992.0)


def _draw_distinct(u: np.ndarray, pop: np.ndarray, k: int) -> np.ndarray:
    """k distinct integers in [0, pop) from uniforms u (..., >=k); pop (...) >= k.

    Draw j takes the r-th (0-based) value not yet chosen, r uniform in [0, pop - j),
    found by stepping r past the earlier picks in ascending order.
    """
    picks: list[np.ndarray] = []
    for j in range(k):
        r = np.floor(u[..., j] * (pop - j)).astype(np.int64)
        r = np.minimum(r, pop - j - 1)
        if picks:
            prev = np.sort(np.stack(picks, axis=-1), axis=-1)
            for c in range(j):
                r = r + (r >= prev[..., c])
        picks.append(r)
    return np.stack(picks, axis=-1) if picks else np.zeros(u.shape[:-1] + (0,), np.int64)


def _prosac_table(nv: np.ndarray, n: int, s: int, t_n: int) -> np.ndarray:
    """PROSAC schedule T'_m for m = s..n, per problem: (B, n - s + 1) int64.

    T_m = T_N C(m, s) / C(N, s), T'_s = 1, T'_{m+1} = T'_m + ceil(T_{m+1} - T_m)
    (Chum & Matas 2005, eq. 3-5); entries with m > N_valid are set huge.
    """
    m = np.arange(s, n + 1, dtype=np.float64)[None, :]
    nvf = nv.astype(np.float64)[:, None]
    logt = np.full((nv.shape[0], m.shape[1]), math.log(t_n))
    with np.errstate(divide="ignore", invalid="ignore"):
        for i in range(s):
            logt = logt + np.log(np.maximum(m - i, 1e-300)) - np.log(np.maximum(nvf - i, 1e-300))
    tm = np.exp(np.minimum(logt, 700.0))
    inc = np.maximum(np.ceil(tm[:, 1:] - tm[:, :-1]), 1.0)
    tp = np.concatenate([np.ones((nv.shape[0], 1)), 1.0 + np.cumsum(inc, axis=1)], axis=1)
    tp = np.minimum(tp, 2.0**50)
    tp = np.where(m <= nvf, tp, 2.0**52)
    return tp.astype(np.int64)


def sample_indices(
    seed: int,
    problems: np.ndarray,
    hypotheses: np.ndarray,
    order: np.ndarray,
    num_valid: np.ndarray,
    sample_size: int,
    prosac: np.ndarray | None = None,
) -> np.ndarray:
    """Point indices of minimal samples (numpy int64, (A, H, s)).

    Args:
        seed: options.seed.
        problems: (A,) flat problem numbers (hash input).
        hypotheses: (A, H) 0-based hypothesis numbers within each problem.
        order: (A, N) point indices, valid points first (PROSAC: by decreasing quality).
        num_valid: (A,) number of valid points (>= sample_size).
        sample_size: s.
        prosac: optional (A, N - s + 1) PROSAC schedule T'; None = uniform.
    """
    s = sample_size
    a, h = hypotheses.shape
    u = _uniform(seed, 0, problems[:, None, None], hypotheses[:, :, None], np.arange(s)[None, None, :])
    nv = num_valid[:, None] + np.zeros((1, h), np.int64)
    ranks = _draw_distinct(u, nv, s)
    if prosac is not None and s > 0:
        t1 = hypotheses + 1
        off = np.int64(2**53)
        rows = np.arange(a, dtype=np.int64)[:, None]
        flat = (prosac + rows * off).ravel()
        cnt = np.searchsorted(flat, (t1 + rows * off).ravel(), side="left").reshape(a, h)
        cnt = cnt - rows * prosac.shape[1]
        m = s + cnt  # subset size n(t): smallest m with T'_m >= t
        phase = m <= nv
        m_safe = np.clip(m, s, None)
        inner = _draw_distinct(u, m_safe - 1, s - 1)
        pr = np.concatenate([inner, (m_safe - 1)[..., None]], axis=-1)
        ranks = np.where(phase[..., None], pr, ranks)
    return np.take_along_axis(order, ranks.reshape(a, h * s), axis=1).reshape(a, h, s)



class UniformSampler:
    """Uniform minimal samples among the valid points (counter-based, seeded)."""

    def __init__(self, seed: int, problem_offset: int = 0):
        self.seed = int(seed)
        self.problem_offset = int(problem_offset)
        self.order: np.ndarray | None = None
        self.table: np.ndarray | None = None
        self.num_valid: np.ndarray | None = None
        self.sample_size = 0

    def prepare(self, valid: np.ndarray, num_valid: np.ndarray, sample_size: int,
                quality: np.ndarray | None, max_iterations: int) -> None:
        """valid (B, N) bool, num_valid (B,) int64; quality is ignored."""
        b, n = valid.shape
        if bool(valid.all()):
            self.order = np.broadcast_to(np.arange(n, dtype=np.int64), (b, n))
        else:
            self.order = np.argsort(~valid, axis=1, kind="stable")
        self.num_valid, self.sample_size = num_valid, int(sample_size)

    def draw(self, problems: np.ndarray, hypotheses: np.ndarray) -> np.ndarray:
        """(A, H, s) point indices for flat problems (A,) and hypothesis numbers (A, H)."""
        return sample_indices(
            self.seed, problems.astype(np.int64) + self.problem_offset, hypotheses,
            self.order[problems],
            self.num_valid[problems], self.sample_size,
            None if self.table is None else self.table[problems],
        )


class ProsacSampler(UniformSampler):
    """PROSAC: samples grow from the best-quality points (needs quality scores)."""

    def prepare(self, valid: np.ndarray, num_valid: np.ndarray, sample_size: int,
                quality: np.ndarray | None, max_iterations: int) -> None:
        if quality is None:
            raise OptionError("sampler: 'prosac' needs quality scores (quality= or weights=)")
        n = valid.shape[1]
        key = np.where(valid, -quality.astype(np.float64), np.inf)
        self.order = np.argsort(key, axis=1, kind="stable")
        s = int(sample_size)
        self.table = _prosac_table(num_valid, n, s, max_iterations) if n >= s else None
        self.num_valid, self.sample_size = num_valid, s


_SAMPLERS = {"uniform": UniformSampler, "prosac": ProsacSampler}


def make_sampler(name: str, seed: int, problem_offset: int = 0) -> UniformSampler:
    """The sampler named by ``RansacOptions.sampler`` ("uniform" or "prosac")."""
    try:
        return _SAMPLERS[name](seed, problem_offset)
    except KeyError:
        raise OptionError(f"sampler: expected one of {tuple(_SAMPLERS)}, got {name!r}") from None
