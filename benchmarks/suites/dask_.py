"""Throughput through Dask: rigid (N = 20) and PnP (N = 20) batches on local clusters of
1 and 2 worker processes (one thread each) against the in-process batched call.

The inputs are persisted on the cluster first (as data read from shards on the workers
would be) and every Dask row is warmed up once before it is timed (worker imports, first
transfers), so a timed call is: build the graph (one-problem layout probe included),
schedule one task per chunk, solve, and gather the results to the client.

Rows per chunk size C: the in-process estimator called on C-problem slices in a loop (the
estimator's own fixed cost per call, which any chunking pays), then Dask with 1 and 2
workers. The 1-worker note gives the overhead per chunk against the single in-process
call, (t_dask - t_in_process) / chunks, and Dask's own share, (t_dask - t_loop) / chunks;
each case ends with a summary row: the smallest C where one worker is within 10 % of the
in-process call (the overhead has vanished) and the 2-worker speed-up at the largest C.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..harness import Context
from ..peers import Call, Pose
from . import make_3d3d, make_absolute_pose, measure, seed_for

NAME = "dask_"
N = 20


def _pose(res: Any) -> Pose:
    return Pose(rotor=np.asarray(res.rotor.components),
                translation=np.asarray(res.translation),
                success=np.asarray(res.success))


def _warm(call: Call) -> Call:
    """Run once untimed: the harness times a slow call only once, from its first run."""
    call.run()
    return call


def _concat(results: list) -> Pose:
    poses = [_pose(r) for r in results]
    return Pose(rotor=np.concatenate([p.rotor for p in poses]),
                translation=np.concatenate([p.translation for p in poses]),
                success=np.concatenate([p.success for p in poses]))


def run(ctx: Context) -> None:
    try:
        import dask.array as da
        import distributed
    except ImportError as exc:
        ctx.skip("dask suite", f"dask / distributed not installed ({exc})")
        return
    import gavision as gv
    import gavision.dask as gd

    sizes = ctx.config.pick(
        tiny={"rigid": (64, [16, 64]), "pnp": (32, [16, 32])},
        quick={"rigid": (8192, [64, 256, 1024, 4096]), "pnp": (1024, [16, 64, 256, 1024])},
        full={"rigid": (65536, [64, 256, 1024, 4096, 16384]),
              "pnp": (8192, [16, 64, 256, 1024, 4096])},
    )
    B, _ = sizes["rigid"]
    p3 = make_3d3d(B, N, noise=0.01, seed=seed_for(ctx, NAME, "rigid", B))
    Bp, _ = sizes["pnp"]
    pp = make_absolute_pose(Bp, N, pixel_noise=1.0, seed=seed_for(ctx, NAME, "pnp", Bp))
    cam = pp.camera
    families = {
        "rigid": (p3, (p3.src, p3.dst), lambda a, b: gv.estimate_rigid(a, b),
                  lambda a, b: gd.estimate_rigid(a, b), "estimate_rigid"),
        "pnp": (pp, (pp.points2d, pp.points3d), lambda a, b: gv.estimate_absolute_pose(a, b, cam),
                lambda a, b: gd.estimate_absolute_pose(a, b, cam), "estimate_absolute_pose"),
    }
    base: dict[str, float] = {}
    loops: dict[tuple[str, int], float] = {}
    for fam, (prob, arrays, inproc, lazy, method) in families.items():
        nb = arrays[0].shape[0]
        common = dict(suite=NAME, case=f"{fam} B={nb}", gt_rotor=prob.rotor,
                      gt_translation=prob.translation, problems_per_call=nb,
                      success_rot_deg=None)
        if fam == "pnp":
            common["trans_scale"] = np.linalg.norm(prob.translation, axis=-1)
        rec = measure(ctx, library="gavision", method=f"{method} [in-process]",
                      build=lambda a=arrays, f=inproc: _warm(Call(lambda: f(*a), _pose)),
                      params={"B": nb, "N": N, "workers": 0}, reference=True, **common)
        if rec is not None and rec.get("time_s"):
            base[fam] = rec["time_s"]["median"]
        for c in sizes[fam][1]:
            def split(a=arrays, f=inproc, c=c, nb=nb) -> list:
                return [f(*(x[i:i + c] for x in a)) for i in range(0, nb, c)]

            rec = measure(ctx, library="gavision", method=f"{method} [in-process loop "
                          f"chunk={c}]", build=lambda s=split: _warm(Call(s, _concat)),
                          params={"B": nb, "N": N, "workers": 0, "chunk": c}, **common)
            if rec is not None and rec.get("time_s"):
                loops[(fam, c)] = rec["time_s"]["median"]
    figures: dict[tuple[str, int], dict[int, float]] = {}
    for workers in (1, 2):
        client = gd.local_client(workers, threads_per_worker=1, silence_logs=50)
        try:
            for fam, (prob, arrays, inproc, lazy, method) in families.items():
                nb, chunk_sizes = sizes[fam]
                common = dict(suite=NAME, case=f"{fam} B={nb}", gt_rotor=prob.rotor,
                              gt_translation=prob.translation, problems_per_call=nb,
                              success_rot_deg=None)
                if fam == "pnp":
                    common["trans_scale"] = np.linalg.norm(prob.translation, axis=-1)
                for c in chunk_sizes:
                    xs = [client.persist(da.from_array(x, chunks=(c,) + x.shape[1:]))
                          for x in arrays]
                    distributed.wait(xs)
                    nchunks = len(xs[0].chunks[0])

                    def build(xs=xs, lazy=lazy) -> Call:
                        gd.compute(lazy(*xs))  # warm-up, untimed (the harness times once
                        return Call(lambda: gd.compute(lazy(*xs)), _pose)  # if slow)

                    rec = measure(ctx, library="gavision", method=f"{method} [dask {workers}w "
                                  f"chunk={c}]", build=build,
                                  params={"B": nb, "N": N, "workers": workers, "chunk": c,
                                          "chunks": nchunks}, **common)
                    if rec is not None and rec.get("time_s") and fam in base:
                        t = rec["time_s"]["median"]
                        figures.setdefault((fam, workers), {})[c] = t
                        loop_t = loops.get((fam, c))
                        own = ("" if loop_t is None else
                               f", Dask's own {1e3 * (t - loop_t) / nchunks:.2f} ms")
                        rec["note"] = (f"overhead/chunk {1e3 * (t - base[fam]) / nchunks:.2f} ms"
                                       f"{own}" if workers == 1 else
                                       f"{base[fam] / t:.2f}x the in-process throughput")
                    del xs
        finally:
            cluster = client.cluster
            client.close()
            cluster.close()
    for fam in families:
        one, two = figures.get((fam, 1), {}), figures.get((fam, 2), {})
        if not one or fam not in base:
            continue
        vanish = next((c for c in sorted(one) if one[c] <= 1.1 * base[fam]), None)
        top = max(one)
        ctx.add(suite=NAME, case=f"{fam} B={sizes[fam][0]}", library="gavision",
                method="dask summary", params={"B": sizes[fam][0], "N": N},
                note=(f"1 worker within 10% of in-process from chunk={vanish}; "
                      if vanish is not None else "1 worker never within 10% of in-process; ")
                + (f"2 workers at chunk={top}: {one[top] / two[top]:.2f}x one worker, "
                   f"{base[fam] / two[top]:.2f}x in-process" if top in two else ""))
