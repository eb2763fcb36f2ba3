"""Benchmark suites.  Each module has ``NAME`` and ``run(ctx)``, which appends records to
``ctx.records`` through :func:`measure`.

Every library in a case gets the same problems (generated once by ``data_synth`` with the
run's seed); a peer that is not installed, or a gavision module that has not landed, is
skipped with a printed line.
"""

from __future__ import annotations

import time
from typing import Any, Callable

import numpy as np

from ..harness import Context, guarded, rotor_angle_deg, summarize_errors, translation_error
from ..peers import Call, load

__all__ = ["SUITES", "DEFAULT_SUITES", "measure", "peer", "make_3d3d", "make_absolute_pose", "seed_for"]

SUITES = ("core", "rotation", "rigid", "pnp", "ransac", "batch", "real", "two_view")
SUITES += ("torch_",)  # torch CPU autograd rows (benchmarks/suites/torch_.py)
SUITES += ("dask_",)  # Dask throughput rows (benchmarks/suites/dask_.py)
SUITES += ("motor",)  # motors, mixed-primitive estimation, point-to-plane (benchmarks/suites/motor.py)
# what a plain `gavision bench` runs; the others (real photos, two-view, torch, Dask) on --only
DEFAULT_SUITES = ("core", "rotation", "rigid", "pnp", "ransac", "batch")

try:  # installed wheel: benchmarks and data_synth both ship under gavision._extras
    from ...data_synth import make_3d3d, make_absolute_pose
except ImportError:  # repository checkout: top-level packages
    from data_synth import make_3d3d, make_absolute_pose


def seed_for(ctx: Context, *parts: Any) -> int:
    """A stable per-case seed derived from the run seed, so cases do not share problems."""
    h = 0
    for p in (ctx.config.seed, *parts):
        for ch in str(p):
            h = (h * 131 + ord(ch)) % (2**31 - 1)
    return h


def peer(ctx: Context, name: str, what: str = "") -> Any | None:
    """The adapter module ``name`` or None (with a skip line) when its library is missing."""
    mod = load(name)
    if not mod.AVAILABLE:
        ctx.skip(f"{mod.LIBRARY}{' ' + what if what else ''}", f"not installed ({mod.WHY})")
        return None
    return mod


def pose_accuracy(pose: Any, gt_rotor: np.ndarray, gt_t: np.ndarray | None = None,
                  trans_scale: Any = 1.0, **kw: Any) -> dict[str, Any]:
    rot = rotor_angle_deg(pose.rotor, gt_rotor)
    tr = None
    if gt_t is not None and pose.translation is not None:
        tr = translation_error(pose.translation, gt_t)
    reported = np.broadcast_to(np.asarray(pose.success, bool), np.shape(rot))
    return summarize_errors(rot, tr, trans_scale, reported=reported, **kw)


def measure(ctx: Context, *, suite: str, case: str, library: str, method: str,
            build: Callable[[], Call], params: dict[str, Any],
            gt_rotor: np.ndarray | None = None, gt_translation: np.ndarray | None = None,
            trans_scale: Any = 1.0, problems_per_call: int = 1, reference: bool = False,
            note: str = "", timed: bool = True, accuracy: Callable[[Any], dict] | None = None,
            score_build: Callable[[], Call] | None = None,
            success_rot_deg: float | None = 1.0, success_trans_rel: float = 0.05) -> dict | None:
    """Build the Call, score its result against ground truth, time ``call.run``, record.

    ``score_build``, when given, builds a separate (untimed) Call whose result is scored
    instead, e.g. more problems than are timed.  Any exception (missing module, unsupported
    input) becomes a skip line naming the case.
    """
    label = f"{suite}/{case}: {library} {method}"
    ctx.tick(label)

    def go() -> dict:
        t0 = time.perf_counter()
        call = build()
        t1 = time.perf_counter()
        raw = call.run()  # the warm-up call, also scored
        first = time.perf_counter() - t1
        acc: dict[str, Any] = {}
        if accuracy is not None or gt_rotor is not None:
            pose = score_build().result() if score_build is not None else call.convert(raw)
            if accuracy is not None:
                acc = accuracy(pose)
            else:
                acc = pose_accuracy(pose, gt_rotor, gt_translation, trans_scale,
                                    success_rot_deg=success_rot_deg,
                                    success_trans_rel=success_trans_rel)
        timing = ctx.time(call.run, first_s=first) if timed else None
        rec = ctx.add(suite=suite, case=case, library=library, method=method, params=params,
                      timing=timing, problems_per_call=problems_per_call, accuracy=acc,
                      reference=reference, note=note)
        rec["wall_s"] = time.perf_counter() - t0  # what this row cost the run (budgeting)
        return rec

    return guarded(ctx, label, go)
