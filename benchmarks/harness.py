"""Benchmark plumbing: timer, thread pinning, machine and version records, progress, errors.

Nothing here knows geometry except the two error metrics at the bottom, which every suite
uses so that every library is scored the same way.

Timing protocol (:func:`time_call`): one warm-up call (imports, caches, JIT paths, allocator),
then an inner loop count ``number`` chosen so that one sample lasts at least ``min_sample_s``
(timer resolution and Python overhead stop mattering), then as many samples as fit in
``budget_s``, clamped to ``[min_repeats, max_repeats]``.  The reported figure is the median of
the per-call times; the spread is the inter-quartile range plus min and max.

Threads: every benchmark runs single-threaded by default (``threads=1``).  Reason: the peers
(pycolmap, PoseLib, OpenCV's per-call solvers) run one problem on one core, so a one-core
comparison is the like-for-like one, and one-core figures are stable on a shared 2-core
machine.  The count actually applied to each thread pool is recorded in the JSON.
"""

from __future__ import annotations

import ctypes
import dataclasses
import importlib
import json
import os
import platform
import statistics
import sys
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Iterable

import numpy as np

__all__ = [
    "Timing",
    "time_call",
    "set_threads",
    "machine_info",
    "library_versions",
    "Progress",
    "Config",
    "Context",
    "rotor_angle_deg",
    "translation_error",
    "skip_line",
    "guarded",
    "summarize_errors",
    "dumps",
]

_THREAD_ENV = (
    "OMP_NUM_THREADS",
    "OPENBLAS_NUM_THREADS",
    "MKL_NUM_THREADS",
    "VECLIB_MAXIMUM_THREADS",
    "NUMEXPR_NUM_THREADS",
)


# --------------------------------------------------------------------------------------------
# timer
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Timing:
    """Per-call wall times in seconds (``time.perf_counter``)."""

    median: float
    q1: float
    q3: float
    min: float
    max: float
    repeats: int  # number of samples
    number: int  # calls per sample

    @property
    def iqr(self) -> float:
        return self.q3 - self.q1

    def to_dict(self) -> dict[str, float | int]:
        return dataclasses.asdict(self)


def _quartiles(xs: list[float]) -> tuple[float, float, float]:
    if len(xs) == 1:
        return xs[0], xs[0], xs[0]
    q = statistics.quantiles(xs, n=4, method="inclusive")
    return q[0], statistics.median(xs), q[2]


def time_call(
    fn: Callable[[], Any],
    *,
    budget_s: float = 0.5,
    min_repeats: int = 5,
    max_repeats: int = 200,
    warmup: int = 1,
    min_sample_s: float = 2e-4,
    first_s: float | None = None,
    slow_factor: float = 10.0,
    clock: Callable[[], float] = time.perf_counter,
) -> Timing:
    """Time ``fn()`` (no arguments): warm-up, adaptive inner loop, adaptive repeat count.

    ``budget_s`` bounds the total measuring time (after warm-up) except that at least
    ``min_repeats`` samples are taken.  ``first_s``: the duration of a call the caller has
    just made (it served as the warm-up; no further warm-up is run).  A call so slow that
    ``min_repeats`` samples would exceed ``slow_factor * budget_s`` is measured once: the
    first call is then the only sample (``repeats == 1``; warm-up effects are negligible
    against seconds-long calls).  Returns per-call statistics (sample time / ``number``).
    """
    if min_repeats < 1 or max_repeats < min_repeats:
        raise ValueError("min_repeats/max_repeats: need 1 <= min <= max, got "
                         f"{min_repeats}, {max_repeats}")
    if first_s is None:
        t0 = clock()
        for _ in range(max(warmup, 1)):
            fn()
        first = max((clock() - t0) / max(warmup, 1), 1e-9)
    else:
        first = max(first_s, 1e-9)
        if first * min_repeats > slow_factor * budget_s:
            return Timing(first, first, first, first, first, 1, 1)
    number = 1 if first >= min_sample_s else int(np.ceil(min_sample_s / first))
    sample_s = first * number
    repeats = int(np.clip(budget_s / sample_s, min_repeats, max_repeats))
    if first_s is None and first * min_repeats > slow_factor * budget_s:
        repeats = 1
    samples = []
    for _ in range(repeats):
        t = clock()
        for _ in range(number):
            fn()
        samples.append((clock() - t) / number)
    q1, med, q3 = _quartiles(samples)
    return Timing(med, q1, q3, min(samples), max(samples), repeats, number)


# --------------------------------------------------------------------------------------------
# threads
# --------------------------------------------------------------------------------------------
def _blas_set_threads_ctypes(n: int) -> list[str]:
    """Set BLAS pools already loaded in this process (what threadpoolctl does), via ctypes.

    Environment variables are read only when a BLAS library loads, and numpy has loaded its
    OpenBLAS by the time a benchmark starts, so the library's own setter must be called.
    """
    done: list[str] = []
    try:
        with open("/proc/self/maps") as f:
            paths = {line.split()[-1] for line in f if ".so" in line}
    except OSError:  # not Linux
        return done
    setters = (
        "scipy_openblas_set_num_threads64_",
        "scipy_openblas_set_num_threads",
        "openblas_set_num_threads64_",
        "openblas_set_num_threads",
        "MKL_Set_Num_Threads",
    )
    for path in sorted(p for p in paths if "blas" in p.lower() or "mkl" in p.lower()):
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for name in setters:
            fn = getattr(lib, name, None)
            if fn is not None:
                fn(ctypes.c_int(n))
                done.append(f"{os.path.basename(path)}:{name}")
                break
    return done


def set_threads(n: int) -> dict[str, Any]:
    """Pin every thread pool we can reach to ``n`` threads and return what was applied."""
    if n < 1:
        raise ValueError(f"threads: need >= 1, got {n}")
    record: dict[str, Any] = {"requested": n}
    for var in _THREAD_ENV:
        os.environ[var] = str(n)
    record["env"] = {v: os.environ[v] for v in _THREAD_ENV}
    try:
        import threadpoolctl  # type: ignore[import-not-found]

        threadpoolctl.threadpool_limits(n)
        record["blas"] = {
            "method": "threadpoolctl",
            "pools": [
                {"api": p["internal_api"], "threads": p["num_threads"]}
                for p in threadpoolctl.threadpool_info()
            ],
        }
    except ImportError:
        record["blas"] = {"method": "ctypes", "pools": _blas_set_threads_ctypes(n)}
    try:
        import torch

        torch.set_num_threads(n)
        record["torch"] = torch.get_num_threads()
    except ImportError:
        record["torch"] = None
    try:
        import cv2

        cv2.setNumThreads(n)
        record["cv2"] = cv2.getNumThreads()
    except ImportError:
        record["cv2"] = None
    return record


# --------------------------------------------------------------------------------------------
# allocator
# --------------------------------------------------------------------------------------------
MALLOC_POLICIES = ("fresh", "warm")


def set_malloc_policy(policy: str) -> dict[str, Any]:
    """Make every library's large outputs land in pages of the same kind (glibc ``mallopt``).

    With glibc's defaults a block above the (dynamic, at most 32 MiB) mmap threshold is a
    fresh mapping, first-touched page by page on write, unless an earlier free left a hole
    large enough in the heap: whether a 72 MB output (10^6 rotation matrices) costs its page
    faults then depends on what ran before. scipy's ``Rotation.as_matrix`` writes into a
    Cython array (plain ``malloc``, no huge-page advice): 18k faults a call on fresh pages
    (8x its time on warm ones), where numpy and gavision outputs advise huge pages.

    ``"fresh"``: every block of 1 MiB or more is a new mapping and is unmapped on free (the
    cost a caller who keeps each result pays). ``"warm"``: every block comes from the heap,
    which is never trimmed, so a freed output's pages serve the next call (a loop that drops
    its results). Set it before the first large allocation; returns what was applied
    (``{"policy": None}`` off glibc)."""
    if policy not in MALLOC_POLICIES:
        raise ValueError(f"malloc policy: expected one of {MALLOC_POLICIES}, got {policy!r}")
    import ctypes
    import ctypes.util

    m_trim_threshold, m_mmap_threshold = -1, -3  # glibc malloc.h
    # (mmap threshold, trim threshold); either setting also stops glibc's dynamic threshold
    mmap_t, trim_t = {"fresh": (1 << 20, 1 << 20), "warm": (1 << 30, (1 << 31) - 1)}[policy]
    try:
        mallopt = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6").mallopt
    except (OSError, AttributeError):
        return {"policy": None}
    mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
    ok = bool(mallopt(m_mmap_threshold, mmap_t)) and bool(mallopt(m_trim_threshold, trim_t))
    return {"policy": policy if ok else None, "mmap_threshold": mmap_t, "trim_threshold": trim_t}


# --------------------------------------------------------------------------------------------
# machine and versions
# --------------------------------------------------------------------------------------------
def _cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.lower().startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def machine_info() -> dict[str, Any]:
    mem = None
    try:
        mem = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        pass
    return {
        "platform": platform.platform(),
        "machine": platform.machine(),
        "python": sys.version.split()[0],
        "cpu_model": _cpu_model(),
        "logical_cores": os.cpu_count(),
        "usable_cores": len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None,
        "memory_bytes": mem,
    }


_LIBS = ("gavision", "numpy", "scipy", "torch", "cv2", "pycolmap", "poselib", "kornia", "roma",
         "matplotlib", "array_api_compat")


def library_versions(names: Iterable[str] = _LIBS) -> dict[str, str | None]:
    """Version string of each library, or None when it is not installed."""
    out: dict[str, str | None] = {}
    for name in names:
        try:
            mod = importlib.import_module(name)
        except Exception:  # noqa: BLE001 - a broken optional install is "not available"
            out[name] = None
            continue
        out[name] = str(getattr(mod, "__version__", "unknown"))
    return out


# --------------------------------------------------------------------------------------------
# progress and configuration
# --------------------------------------------------------------------------------------------
class Progress:
    """A progress bar on stderr: tqdm when installed, else a one-line counter."""

    def __init__(self, total: int, enabled: bool = True, desc: str = "bench"):
        self.total, self.n, self.enabled, self.desc = total, 0, enabled, desc
        self._bar = None
        if enabled:
            try:
                from tqdm import tqdm

                self._bar = tqdm(total=total, desc=desc, file=sys.stderr, leave=False,
                                 dynamic_ncols=True)
            except ImportError:
                pass

    def update(self, label: str = "") -> None:
        """Advance by one step."""
        self.n += 1
        if self._bar is not None:
            self._bar.update(1)
        self.label(label)

    def label(self, label: str) -> None:
        """Show ``label`` next to the bar without advancing."""
        if not self.enabled:
            return
        if self._bar is not None:
            self._bar.set_postfix_str(label[:48])
        else:
            width = 30
            done = int(width * self.n / max(self.total, 1))
            sys.stderr.write(f"\r{self.desc} [{'#' * done}{'.' * (width - done)}] "
                             f"{self.n}/{self.total} {label[:48]:<48}")
            sys.stderr.flush()

    def write(self, line: str) -> None:
        if self._bar is not None:
            self._bar.write(line, file=sys.stderr)
        else:
            sys.stderr.write(("\n" if self.enabled and self.n else "") + line + "\n")

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
        elif self.enabled:
            sys.stderr.write("\n")


@dataclass(frozen=True)
class Config:
    """What a run measures.  ``mode``: "tiny" (tests), "quick" (default) or "full"."""

    mode: str = "quick"
    seed: int = 20260214
    threads: int = 1
    budget_s: float = 0.3  # per timed case
    min_repeats: int = 3
    max_repeats: int = 100

    @classmethod
    def for_mode(cls, mode: str, seed: int = 20260214, threads: int = 1) -> "Config":
        budgets = {"tiny": (0.005, 1, 3), "quick": (0.15, 3, 50), "full": (1.0, 5, 200)}
        if mode not in budgets:
            raise ValueError(f"mode: expected one of {sorted(budgets)}, got {mode!r}")
        b, lo, hi = budgets[mode]
        return cls(mode=mode, seed=seed, threads=threads, budget_s=b, min_repeats=lo,
                   max_repeats=hi)

    def pick(self, *, tiny: Any, quick: Any, full: Any) -> Any:
        return {"tiny": tiny, "quick": quick, "full": full}[self.mode]


@dataclass
class Context:
    """Passed to every suite: configuration, the timer, a record sink and a skip log."""

    config: Config
    progress: Progress | None = None
    records: list[dict[str, Any]] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    quiet: bool = False

    def time(self, fn: Callable[[], Any], first_s: float | None = None) -> Timing:
        c = self.config
        return time_call(fn, budget_s=c.budget_s, min_repeats=c.min_repeats,
                         max_repeats=c.max_repeats, first_s=first_s)

    def skip(self, what: str, reason: str) -> None:
        line = f"skip: {what}: {reason}"
        if line in self.skipped:
            return
        self.skipped.append(line)
        if self.quiet:
            return
        if self.progress is not None:
            self.progress.write(line)
        else:
            print(line, file=sys.stderr)

    def tick(self, label: str) -> None:
        """Show what is being measured now (the bar advances once a suite ends)."""
        if self.progress is not None:
            self.progress.label(label)

    def add(self, *, suite: str, case: str, library: str, method: str,
            params: dict[str, Any], timing: Timing | None = None,
            problems_per_call: int = 1, accuracy: dict[str, Any] | None = None,
            reference: bool = False, note: str = "") -> dict[str, Any]:
        """Append one result row (the JSON schema of every figure)."""
        rec: dict[str, Any] = {
            "suite": suite,
            "case": case,
            "library": library,
            "method": method,
            "params": params,
            "reference": reference,
            "note": note,
            "time_s": timing.to_dict() if timing is not None else None,
            "problems_per_call": problems_per_call,
            "per_problem_s": (timing.median / problems_per_call) if timing is not None else None,
            "accuracy": accuracy or {},
        }
        self.records.append(rec)
        return rec


def skip_line(what: str, reason: str) -> str:
    return f"skip: {what}: {reason}"


def guarded(ctx: Context, what: str, fn: Callable[[], Any]) -> Any:
    """Run ``fn``; on any exception log a skip line naming ``what`` and return None.

    Used around each peer call so that one broken or missing peer (or a gavision module that
    has not landed yet) never stops a suite.  Set ``GAVISION_BENCH_TRACEBACK=1`` to print
    the traceback as well.
    """
    try:
        return fn()
    except ImportError as exc:
        ctx.skip(what, f"not importable ({exc})")
    except Exception as exc:  # noqa: BLE001 - reported, not hidden
        ctx.skip(what, f"{type(exc).__name__}: {exc}")
        if os.environ.get("GAVISION_BENCH_TRACEBACK"):
            import traceback

            traceback.print_exc()
    return None


# --------------------------------------------------------------------------------------------
# metrics (numpy, independent of gavision)
# --------------------------------------------------------------------------------------------
def rotor_angle_deg(r1: Any, r2: Any) -> np.ndarray:
    """Angle in degrees of the relative rotation between rotor arrays (..., 4), sign-free.

    2 atan2(|<R2~ R1>_2|, |<R2~ R1>_0|): accurate near 0 and near 180 degrees.
    """
    a = np.asarray(r1, dtype=np.float64)
    b = np.asarray(r2, dtype=np.float64)
    w1, v1 = a[..., 0], a[..., 1:]
    w2, v2 = b[..., 0], -b[..., 1:]
    s = w2 * w1 - np.sum(v2 * v1, axis=-1)
    v = w2[..., None] * v1 + w1[..., None] * v2 - np.cross(v2, v1)
    n = np.linalg.norm(a, axis=-1) * np.linalg.norm(b, axis=-1)
    return np.degrees(2.0 * np.arctan2(np.linalg.norm(v, axis=-1), np.abs(s))) * (n > 0) + \
        180.0 * (n == 0)


def translation_error(t1: Any, t2: Any) -> np.ndarray:
    return np.linalg.norm(np.asarray(t1, float) - np.asarray(t2, float), axis=-1)


def summarize_errors(rot_deg: np.ndarray, trans: np.ndarray | None = None,
                     trans_scale: np.ndarray | float = 1.0,
                     success_rot_deg: float | None = 1.0, success_trans_rel: float = 0.05,
                     reported: np.ndarray | None = None) -> dict[str, Any]:
    """Median / p90 / max errors and, unless ``success_rot_deg`` is None, the rate of problems
    within the success tolerances (rotation error < success_rot_deg degrees and translation
    error < success_trans_rel |t_gt|), the rate the library itself reported, and the rate of
    reported successes that were wrong (``false_success_rate``)."""
    rot = np.asarray(rot_deg, float).ravel()
    bad = ~np.isfinite(rot)
    rot = np.where(bad, 180.0, rot)
    out: dict[str, Any] = {
        "rot_err_deg_median": float(np.median(rot)),
        "rot_err_deg_p90": float(np.percentile(rot, 90)),
        "rot_err_deg_max": float(np.max(rot)),
        "num_problems": int(rot.size),
    }
    ok = rot < (success_rot_deg if success_rot_deg is not None else np.inf)
    if trans is not None:
        tr = np.asarray(trans, float).ravel()
        tr = np.where(np.isfinite(tr), tr, np.inf)
        rel = tr / np.asarray(trans_scale, float).ravel()
        out["trans_err_median"] = float(np.median(tr))
        out["trans_err_rel_median"] = float(np.median(rel))
        ok &= rel < success_trans_rel
    if success_rot_deg is None:
        return out
    out["success_rate"] = float(np.mean(ok))
    if reported is not None:
        rep = np.asarray(reported, bool).ravel()
        out["reported_success_rate"] = float(np.mean(rep))
        out["false_success_rate"] = float(np.mean(rep & ~ok))
    return out


def dumps(obj: Any) -> str:
    """JSON with numpy scalars converted."""

    def default(o: Any) -> Any:
        if isinstance(o, np.generic):
            return o.item()
        if isinstance(o, np.ndarray):
            return o.tolist()
        raise TypeError(f"not JSON serialisable: {type(o).__name__}")

    return json.dumps(obj, indent=1, default=default, allow_nan=True)
