"""gavision.dask: lazy batched estimators on dask arrays, on a 2-process LocalCluster.

The oracle is the single-process batched call of the same estimator: every field of the
result must be bit-for-bit identical (same dtype, shape and bits), whatever the chunking
and whichever worker (or retry) ran a chunk.
"""

from __future__ import annotations

import dataclasses
import os
import signal

import numpy as np

from gavision._native import available as native_available
from gavision.kernels.dispatch import native_enabled, set_native_enabled
import pytest

dask = pytest.importorskip("dask")
da = pytest.importorskip("dask.array")
distributed = pytest.importorskip("distributed")

import gavision as gv  # noqa: E402
import gavision.dask as gd  # noqa: E402
import gavision.io as gio  # noqa: E402
from gavision.robust import core  # noqa: E402
from data_synth.problems import make_3d3d, make_absolute_pose  # noqa: E402

HAS_OFFSET_HOOK = any(f.name == "problem_offset" for f in dataclasses.fields(gv.RansacOptions))
NO_HOOK = pytest.mark.xfail(
    not HAS_OFFSET_HOOK, strict=True, raises=gv.OptionError,
    reason="core lacks RansacOptions.problem_offset (the sampler's problem index of a chunk's "
    "first problem); the integrator adds it to robust/ and this test then passes",
)
# chunkings that start every chunk at a multiple of 4 problems, and some that do not:
# OpenBLAS computes the rows of a GEMM in groups of 4, so the numpy reference path's
# flattened (B, 3N) @ (3N, 3) moment products (solvers.rigid._raw_block) round a
# problem's sums differently when its row falls in another group; per-problem (native)
# kernels do not have this batch dependence.
ALIGNED = [(24,), (12, 4, 8)]
UNALIGNED = (5, 7, 12)
BATCH_DEPENDENT = pytest.mark.xfail(
    strict=True,
    reason="the numpy reference path of the 3D-3D moments is not batch-invariant (BLAS row "
    "blocking of the flattened (B, 3N) @ (3N, 3) GEMM in solvers.rigid._raw_block): last-bit "
    "differences for chunks not aligned to 4 problems; passes once the core computes each "
    "problem independently (per-problem native kernels)",
)

B, N = 24, 20


def leaves(res):
    tree = gd._tree(res)
    return {".".join(p): np.asarray(v) for p, v in gd._leaves(res, tree)}


def assert_identical(got, want, rows=None):
    assert type(got) is type(want)
    g, w = leaves(got), leaves(want)
    assert list(g) == list(w)
    for k in w:
        ref = w[k] if rows is None else w[k][rows]
        val = g[k] if rows is None else g[k][rows]
        assert val.dtype == ref.dtype, k
        assert val.shape == ref.shape, k
        assert np.array_equal(val, ref, equal_nan=True), (k, np.flatnonzero(val != ref)[:10])


@pytest.fixture(scope="module")
def client():
    c = gd.local_client(2, threads_per_worker=1, silence_logs=50)
    yield c
    cluster = c.cluster
    c.close()
    cluster.close()


@pytest.fixture(scope="module")
def rigid_data():
    p = make_3d3d(B, N, noise=0.01, outlier_ratio=0.25, scale_range=(0.5, 2.0), seed=11)
    return p.src, p.dst


@pytest.fixture(scope="module")
def pnp_data():
    q = make_absolute_pose(B, N, pixel_noise=0.5, outlier_ratio=0.25, seed=12)
    return q.points2d, q.points3d, q.camera


def chunked(x, chunks):
    return da.from_array(x, chunks=(chunks,) + x.shape[1:])


def cases(rigid, pnp):
    """(name, in-process thunk, dask thunk(chunks)) for every estimator."""
    src, dst = rigid
    u, X, cam = pnp
    r0 = gv.estimate_rigid(src, dst, scale=True)
    p0 = gv.estimate_absolute_pose(u, X, cam, refine=False)
    return {
        "estimate_rotation": (lambda: gv.estimate_rotation(src, dst),
                              lambda c: gd.estimate_rotation(chunked(src, c), chunked(dst, c))),
        "estimate_rigid": (lambda: gv.estimate_rigid(src, dst, scale=True),
                           lambda c: gd.estimate_rigid(chunked(src, c), chunked(dst, c),
                                                       scale=True)),
        "refine_rigid": (lambda: gv.refine_rigid(src, dst, r0, loss="huber", loss_scale=0.02),
                         lambda c: gd.refine_rigid(chunked(src, c), chunked(dst, c), r0,
                                                   loss="huber", loss_scale=0.02)),
        "estimate_absolute_pose": (lambda: gv.estimate_absolute_pose(u, X, cam),
                                   lambda c: gd.estimate_absolute_pose(chunked(u, c),
                                                                       chunked(X, c), cam)),
        "refine_absolute_pose": (lambda: gv.refine_absolute_pose(u, X, cam, p0),
                                 lambda c: gd.refine_absolute_pose(chunked(u, c), chunked(X, c),
                                                                   cam, p0)),
    }


_REFS: dict = {}  # in-process results, computed once per estimator
NAMES = ["estimate_rotation", "estimate_rigid", "refine_rigid", "estimate_absolute_pose",
         "refine_absolute_pose"]


def test_every_estimator_has_a_twin():
    assert set(gd.estimators()) == set(NAMES)
    for name in NAMES:
        assert getattr(gd, name).__name__ == name


def test_result_is_the_estimators_dataclass_with_lazy_fields(rigid_data):
    src, dst = rigid_data
    res = gd.estimate_rigid(chunked(src, (8, 8, 8)), chunked(dst, (8, 8, 8)))
    assert type(res) is gv.RigidEstimate and type(res.rotor) is gv.Rotor
    ref = gv.estimate_rigid(src, dst)
    for f in dataclasses.fields(res):
        v = getattr(res, f.name)
        if getattr(ref, f.name) is None:  # an optional part (e.g. a RANSAC report) stays None
            assert v is None, f.name
            continue
        arr = v.components if isinstance(v, gv.Rotor) else v
        assert isinstance(arr, da.Array), f.name
        assert arr.chunks[0] == (8, 8, 8), f.name
    assert res.weights.shape == (B, N) and res.rotor.components.shape == (B, 4)
    assert res.translation.chunks[1:] == ((3,),)
    # each lazy field on its own gives what gd.compute (packed chunks) gives
    with dask.config.set(scheduler="sync"):
        want = gd.compute(res)
        lazy = [a for _, a in gd._leaves(res, gd._tree(res))]
        fields = dict(zip(leaves(res), dask.compute(*lazy)))
    assert list(fields) == list(leaves(want))
    for k, v in leaves(want).items():
        assert fields[k].dtype == v.dtype and np.array_equal(fields[k], v), k


@pytest.mark.parametrize("name,chunks", [(n, c) for n in NAMES for c in ALIGNED] + [
    # the native 3D-3D kernels solve each problem on its own, so unaligned chunks are exact
    # too (BATCH_DEPENDENT stays for the reference path, GAVISION_NATIVE=off)
    pytest.param(n, UNALIGNED, marks=BATCH_DEPENDENT if (
        n in ("estimate_rigid", "refine_rigid") and not native_available()) else ())
    for n in NAMES])
def test_cluster_equals_in_process(client, rigid_data, pnp_data, name, chunks):
    ref_fn, lazy_fn = cases(rigid_data, pnp_data)[name]
    if name not in _REFS:
        _REFS[name] = ref_fn()
    got = gd.compute(lazy_fn(chunks))  # runs on the LocalCluster (the active client)
    assert_identical(got, _REFS[name])


def test_one_chunk_ransac_equals_in_process(client, rigid_data, pnp_data):
    src, dst = (x[:12] for x in rigid_data)
    u, X, cam = pnp_data
    u, X = u[:12], X[:12]
    opts = gv.RansacOptions(threshold=0.05, seed=3)
    got = gd.compute(gd.estimate_rigid(chunked(src, (12,)), chunked(dst, (12,)), ransac=opts))
    assert_identical(got, gv.estimate_rigid(src, dst, ransac=opts))
    popts = gv.RansacOptions(threshold=3.0, seed=4)
    got = gd.compute(gd.estimate_absolute_pose(chunked(u, (12,)), chunked(X, (12,)), cam,
                                               ransac=popts))
    assert_identical(got, gv.estimate_absolute_pose(u, X, cam, ransac=popts))


@NO_HOOK
@pytest.mark.parametrize("chunks", [(12, 12), (8, 8, 8), (4,) * 6])
def test_ransac_any_chunking_equals_in_process(client, rigid_data, pnp_data, chunks):
    src, dst = rigid_data
    u, X, cam = pnp_data
    opts = gv.RansacOptions(threshold=0.05, seed=3)
    got = gd.compute(gd.estimate_rigid(chunked(src, chunks), chunked(dst, chunks), ransac=opts))
    assert_identical(got, gv.estimate_rigid(src, dst, ransac=opts))
    popts = gv.RansacOptions(threshold=3.0, seed=4)
    got = gd.compute(gd.estimate_absolute_pose(chunked(u, chunks), chunked(X, chunks), cam,
                                               ransac=popts))
    assert_identical(got, gv.estimate_absolute_pose(u, X, cam, ransac=popts))


@pytest.mark.skipif(HAS_OFFSET_HOOK, reason="the core has RansacOptions.problem_offset")
def test_ransac_over_chunks_without_the_hook_refuses(rigid_data):
    src, dst = rigid_data
    with pytest.raises(gv.OptionError, match="problem_offset"):
        gd.estimate_rigid(chunked(src, (12, 12)), chunked(dst, (12, 12)),
                          ransac=gv.RansacOptions(threshold=0.05))


# --- the problem numbering of chunks, against an emulation of the core's hook -------------
@dataclasses.dataclass(frozen=True)
class _OffsetOptions(gv.RansacOptions):
    problem_offset: int = 0


@pytest.fixture
def emulated_hook(monkeypatch):
    """The hook as the integrator adds it: the sampler hashes problem_offset + b."""
    if HAS_OFFSET_HOOK:
        yield gv.RansacOptions
        return
    state = {"offset": 0}
    ransac = core._ransac
    # the counter-based generator, wherever the core keeps it (core, or robust.sampling)
    homes = [m for m in (core, getattr(gv.robust, "sampling", None)) if hasattr(m, "_uniform")]
    uniform = homes[0]._uniform

    def _ransac(estimator, data, options=None, **kw):
        state["offset"] = getattr(options, "problem_offset", 0)
        return ransac(estimator, data, options, **kw)

    def _uniform(seed, stream, b, t, k):
        return uniform(seed, stream, np.asarray(b) + state["offset"], t, k)

    monkeypatch.setattr(core, "_ransac", _ransac)
    for m in homes:
        monkeypatch.setattr(m, "_uniform", _uniform)
    yield _OffsetOptions


def test_chunks_use_global_problem_numbers(emulated_hook):
    """Hard RANSAC (60 % outliers), a 2-D batch (6, 4) chunked along its first axis:
    chunk k must solve flat problems 4k.. under those numbers."""
    p = make_3d3d(24, 30, noise=0.005, outlier_ratio=0.6, seed=21)
    src, dst = p.src.reshape(6, 4, 30, 3), p.dst.reshape(6, 4, 30, 3)
    # LO on (the default), and a short run whose result hangs on the samples drawn
    # the emulated hook patches the reference sampler: run that path (in process, "sync")
    saved = native_enabled()
    set_native_enabled(False)
    try:
        _global_numbers(emulated_hook, src, dst)
    finally:
        set_native_enabled(saved)


def _global_numbers(emulated_hook, src, dst):
    for opts in (emulated_hook(threshold=0.03, seed=5),
                 emulated_hook(threshold=0.03, seed=5, min_iterations=8, max_iterations=8,
                               local_optimization=False)):
        want = gv.estimate_rigid(src, dst, ransac=opts)
        with dask.config.set(scheduler="sync"):
            for chunks in [(1,) * 6, (2, 4), (3, 3)]:
                got = gd.compute(gd.estimate_rigid(
                    da.from_array(src, chunks=(chunks, 4, 30, 3)),
                    da.from_array(dst, chunks=(chunks, 4, 30, 3)), ransac=opts))
                assert_identical(got, want)
    # the control: the second row solved alone under problem numbers 0..3 draws other
    # samples and ends elsewhere (so the comparison above can fail)
    alone = leaves(gv.estimate_rigid(src[1:2], dst[1:2], ransac=opts))
    ref = leaves(want)
    assert any(not np.array_equal(alone[k][0], ref[k][1]) for k in ref)


# --- malformed problems -------------------------------------------------------------------
def test_malformed_problems_fail_alone(client, rigid_data):
    src, dst = (x.copy() for x in rigid_data)
    src[13] = src[13, :1]  # all points equal: degenerate (the core's own per-problem failure)
    dst[13] = dst[13, :1]
    want = gv.estimate_rigid(src, dst)  # in process, before the non-finite damage
    src[2, 5, 1] = np.nan
    dst[9, 0, 0] = np.inf
    with pytest.raises(gv.NonFiniteError):  # in process, one bad problem kills the batch
        gv.estimate_rigid(src, dst)
    got = gd.compute(gd.estimate_rigid(chunked(src, (8, 8, 8)), chunked(dst, (8, 8, 8))))
    bad = [2, 9]
    assert not got.success[bad].any()
    assert (got.status[bad] == gv.Status.NON_FINITE).all()
    assert np.array_equal(got.rotor.components[bad], np.tile([1.0, 0, 0, 0], (2, 1)))
    assert not got.inliers[bad].any() and (got.num_inliers[bad] == 0).all()
    assert (got.weights[bad] == 0.0).all()
    assert (got.scale[bad] == 1.0).all() and (got.translation[bad] == 0.0).all()
    for k, v in leaves(got).items():
        if v.dtype.kind == "f":
            assert np.isfinite(v).all(), k
    assert got.status[13] == gv.Status.DEGENERATE and not got.success[13]
    assert_identical(got, want, rows=np.setdiff1d(np.arange(B), bad))


def test_malformed_problem_in_ransac_and_pnp(client, pnp_data):
    u, X, cam = (x.copy() if isinstance(x, np.ndarray) else x for x in pnp_data)
    X[4, 7] = np.nan
    opts = gv.RansacOptions(threshold=3.0, seed=4)
    got = gd.compute(gd.estimate_absolute_pose(chunked(u, (B,)), chunked(X, (B,)), cam,
                                               ransac=opts))
    assert not got.success[4] and got.status[4] == gv.Status.NON_FINITE
    assert got.success.sum() >= B - 3
    assert np.isfinite(got.translation).all() and np.isfinite(got.reprojection_rmse).all()


def test_overflowing_problem_is_isolated_problem_by_problem(rigid_data):
    """Finite values whose squares overflow: the core rejects the whole batch; the chunk is
    then solved problem by problem and only that problem fails."""
    src, dst = (x.copy() for x in rigid_data)
    src[3] *= 1e200
    with dask.config.set(scheduler="sync"):
        got = gd.compute(gd.estimate_rigid(chunked(src, (12, 12)), chunked(dst, (12, 12))))
    # the core now rescales each problem (validation.scale_factors), so the problem is
    # solved, and fails honestly: src scaled by 1e200 against an unscaled dst
    assert not got.success[3] and got.status[3] != gv.Status.OK
    ok = np.setdiff1d(np.arange(B), [3])
    want = gv.estimate_rigid(src[ok], dst[ok])
    assert np.array_equal(got.success[ok], want.success)
    np.testing.assert_allclose(got.rotor.components[ok], want.rotor.components, atol=1e-12)


def test_a_chunk_of_only_bad_problems(rigid_data):
    src, dst = (x.copy() for x in rigid_data)
    src[:8] = np.nan
    with dask.config.set(scheduler="sync"):
        got = gd.compute(gd.estimate_rigid(chunked(src, (8, 16)), chunked(dst, (8, 16))))
    assert (got.status[:8] == gv.Status.NON_FINITE).all() and got.success[8:].all()


# --- chunking, dtypes, structural misuse --------------------------------------------------
def test_chunked_point_axis_is_rechunked_with_a_warning(rigid_data):
    src, dst = rigid_data
    with pytest.warns(gd.ChunkingWarning, match="src: axis"):
        res = gd.estimate_rigid(da.from_array(src, chunks=(8, 10, 3)), chunked(dst, (8, 8, 8)))
    assert res.weights.chunks == ((8, 8, 8), (N,))
    with dask.config.set(scheduler="sync"):
        assert_identical(gd.compute(res), gv.estimate_rigid(src, dst))


def test_float32_and_weights_and_numpy_inputs(rigid_data):
    src, dst = (x.astype(np.float32) for x in rigid_data)
    w = np.random.default_rng(0).uniform(0.0, 2.0, (B, N)).astype(np.float32)
    with dask.config.set(scheduler="sync"):
        got = gd.compute(gd.estimate_rigid(chunked(src, (8, 16)), dst, chunked(w, (8, 16))))
    want = gv.estimate_rigid(src, dst, w)
    assert_identical(got, want)


def test_structural_misuse_raises_typed_errors(rigid_data):
    src, dst = rigid_data
    with pytest.raises(gv.ShapeError, match="src: gavision.dask needs a batch axis"):
        gd.estimate_rigid(da.from_array(src[0]), dst[0])
    with pytest.raises(gv.ShapeError, match="dst: expected leading batch shape"):
        gd.estimate_rigid(chunked(src, (12, 12)), dst[:5])
    with pytest.raises(gv.OptionError, match="name: no Dask twin"):
        gd.map_estimator("estimate_nothing", src, dst)
    with pytest.raises(gv.DTypeError, match="init: gavision.dask takes a result"):
        gd.refine_rigid(chunked(src, (12, 12)), dst, (np.zeros((B, 4)), np.zeros((B, 3))))
    with pytest.raises(TypeError):
        gd.estimate_rigid(chunked(src, (12, 12)), dst, no_such_argument=1)
    with pytest.raises(gv.OptionError, match="ransac: expected"):
        gd.estimate_rigid(chunked(src, (24,)), dst, ransac="yes")
    with pytest.raises(gv.OptionError, match="unknown option"):
        gd.estimate_rigid(chunked(src, (24,)), dst, ransac={"treshold": 0.1})
    with pytest.raises(gv.ShapeError):  # the estimator's own check, at graph construction
        gd.estimate_rigid(chunked(src, (12, 12)), da.from_array(dst[..., :2]))


# --- shards ---------------------------------------------------------------------------------
@pytest.mark.parametrize("fmt", gio.FORMATS)
def test_shards_roundtrip(tmp_path, fmt):
    if fmt == "parquet":
        pytest.importorskip("pyarrow")
    rng = np.random.default_rng(1)
    arrays = {"a": rng.standard_normal((5, 4, 3)), "m": rng.uniform(size=(5, 4)) > 0.5,
              "k": rng.integers(0, 9, 5), "f": rng.standard_normal((5, 2)).astype(np.float32)}
    for i, (lo, hi) in enumerate([(0, 2), (2, 5)]):
        gio.write_shard(tmp_path / f"s{i}.{fmt}", {k: v[lo:hi] for k, v in arrays.items()})
    info = gio.shard_info(tmp_path / f"s1.{fmt}")
    assert info["a"] == ((3, 4, 3), np.dtype(np.float64)) and info["m"][1] == np.bool_
    lazy, paths = gio.read_shards(tmp_path)
    assert [p.name for p in paths] == [f"s0.{fmt}", f"s1.{fmt}"]
    assert lazy["a"].chunks[0] == (2, 3)
    for k, v in arrays.items():
        got = lazy[k].compute(scheduler="sync")
        assert got.dtype == v.dtype and np.array_equal(got, v), k
    gio.write_shard(tmp_path / f"s2.{fmt}", {k: v[:1, ..., :1] if v.ndim > 2 else v[:1]
                                             for k, v in arrays.items()})
    with pytest.raises(gv.ShapeError, match="same trailing shape"):
        gio.read_shards(tmp_path)


@pytest.mark.parametrize("fmt", gio.FORMATS)
def test_solve_shards_on_the_cluster(client, tmp_path, pnp_data, fmt):
    if fmt == "parquet":
        pytest.importorskip("pyarrow")
    u, X, cam = pnp_data
    (tmp_path / "in").mkdir()
    for i, lo in enumerate(range(0, B, 8)):
        gio.write_shard(tmp_path / "in" / f"part{i}.{fmt}",
                        {"points2d": u[lo:lo + 8], "points3d": X[lo:lo + 8]})
    # npz through the cluster's client, parquet on dask's current scheduler (the same
    # cluster: a Client is the default once created)
    summary = gd.solve_shards("estimate_absolute_pose" if fmt == "npz" else "auto",
                              tmp_path / "in", tmp_path / "out",
                              scheduler=client if fmt == "npz" else None, camera=cam)
    want = gv.estimate_absolute_pose(u, X, cam)
    assert summary.problems == B and summary.succeeded == int(want.success.sum())
    assert [os.path.basename(s) for s in summary.shards] == [f"part{i}.{fmt}" for i in range(3)]
    out, _ = gio.read_shards(tmp_path / "out")
    got = {k: v.compute(scheduler="sync") for k, v in out.items()}
    assert np.array_equal(got["rotor"], want.rotor.components)
    for k in ("translation", "reprojection_rmse", "success", "status", "num_iterations",
              "weights", "inliers", "num_inliers"):
        assert got[k].dtype == np.asarray(getattr(want, k)).dtype, k
        assert np.array_equal(got[k], getattr(want, k)), k


# last: the cluster is left restarting a worker
# --- a worker killed mid-job --------------------------------------------------------------
def test_worker_killed_mid_job_gives_the_same_results(client, pnp_data):
    u, X, cam = pnp_data
    reps = 2  # 48 problems in 24 chunks: long enough to kill a worker in the middle
    uu, XX = np.concatenate([u] * reps), np.concatenate([X] * reps)
    want = gv.estimate_absolute_pose(uu, XX, cam)
    chunks = (2,) * (B * reps // 2)
    lazy = gd.estimate_absolute_pose(chunked(uu, chunks), chunked(XX, chunks), cam)
    comps = lazy.rotor.components.persist()
    futures = distributed.futures_of(comps)
    pids = client.run(os.getpid)
    distributed.wait(futures, return_when="FIRST_COMPLETED")
    busy = client.processing()
    victim = max(busy, key=lambda w: len(busy[w]))
    unfinished = sum(f.status != "finished" for f in futures)
    os.kill(pids[victim], signal.SIGKILL)
    got = comps.compute()
    assert unfinished > 0  # the kill happened while chunks were still to do
    assert np.array_equal(got, want.rotor.components)
    # the rest of the result (recomputed on the surviving / restarted workers) agrees too
    assert_identical(gd.compute(lazy), want)
    with pytest.raises(ProcessLookupError):  # it really was killed (the nanny restarts it)
        os.kill(pids[victim], 0)


def test_cli_solve_dask_round_trip(client, tmp_path, rigid_data):
    """`gavision solve SHARDS --dask ADDRESS -o OUT` gives the in-process results."""
    from gavision.cli import main

    src, dst = rigid_data
    (tmp_path / "in").mkdir()
    for i, lo in enumerate(range(0, B, 12)):
        gio.write_shard(tmp_path / "in" / f"part{i}.npz", {"src": src[lo:lo + 12],
                                                             "dst": dst[lo:lo + 12]})
    rc = main(["solve", str(tmp_path / "in"), "--dask", client.scheduler.address,
               "--output", str(tmp_path / "out")])
    assert rc == 0
    got, _ = gio.read_shards(tmp_path / "out")
    want = gv.estimate_rigid(src, dst)
    key = next(k for k in got if "rotor" in k)
    np.testing.assert_array_equal(np.asarray(got[key].compute(scheduler="sync")),
                                  want.rotor.components)
