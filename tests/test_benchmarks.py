"""Benchmark harness, peer adapters and the ``gavision bench`` command.

The adapter tests are convention tests: on a noise-free problem every peer, once converted
by its adapter, must return the ground-truth pose in gavision's conventions (rotor
components (s, b23, b31, b12), tgt_from_src, cam_from_world).  No test asserts a timing.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from benchmarks import harness
from benchmarks.peers import load, loop
from benchmarks.peers import _convert as cv

try:
    from data_synth import make_3d3d, make_absolute_pose
except ImportError:  # data_synth/__init__ not landed yet
    from data_synth.problems import make_3d3d, make_absolute_pose

ROT_TOL_DEG = 1e-6


@pytest.fixture(autouse=True)
def _restore_thread_pools():
    """The CLI pins thread pools to 1; give other test modules their pools back."""
    import os

    env = {k: os.environ.get(k) for k in harness._THREAD_ENV}
    try:
        import torch

        n_torch = torch.get_num_threads()
    except ImportError:
        torch, n_torch = None, None
    yield
    for k, v in env.items():
        if v is None:
            os.environ.pop(k, None)
        else:
            os.environ[k] = v
    if torch is not None:
        torch.set_num_threads(n_torch)
    harness._blas_set_threads_ctypes(os.cpu_count() or 1)  # OpenBLAS's default


def _peer(name):
    mod = load(name)
    if not mod.AVAILABLE:
        pytest.skip(f"{name}: {mod.WHY}")
    return mod


@pytest.fixture(scope="module")
def p3d():
    return make_3d3d(4, 40, seed=3)


@pytest.fixture(scope="module")
def psim():
    return make_3d3d(4, 40, scale_range=(0.5, 3.0), seed=4)


@pytest.fixture(scope="module")
def ppnp():
    return make_absolute_pose(4, 50, seed=5)


# ---------------------------------------------------------------- conversions (oracle: scipy)
def test_convert_matches_scipy():
    from scipy.spatial.transform import Rotation

    rot = Rotation.random(500, random_state=1)
    ref = cv.rotor_from_xyzw(rot.as_quat())
    # rotor = (w, -x, -y, -z) of scipy's Hamilton quaternion
    q = rot.as_quat(scalar_first=True)
    mine = np.concatenate([q[:, :1], -q[:, 1:]], 1)
    np.testing.assert_allclose(np.abs(np.sum(ref * mine, 1)), 1, atol=1e-12)
    for other in (cv.rotor_from_matrix(rot.as_matrix()), cv.rotor_from_rotvec(rot.as_rotvec()),
                  cv.rotor_from_wxyz(q)):
        assert np.max(harness.rotor_angle_deg(ref, other)) < 1e-9
    np.testing.assert_allclose(cv.matrix_from_rotor(ref), rot.as_matrix(), atol=1e-12)
    # exactly 180 degrees and identity survive the matrix route
    m = np.stack([np.diag([1.0, -1, -1]), np.eye(3), np.diag([-1.0, -1, 1])])
    np.testing.assert_allclose(cv.matrix_from_rotor(cv.rotor_from_matrix(m)), m, atol=1e-12)


def test_convert_matches_gavision_rotor():
    import gavision

    rng = np.random.default_rng(0)
    q = rng.normal(size=(100, 4))
    r = gavision.Rotor.from_quat(q, scalar_first=True)
    v = rng.normal(size=(100, 3))
    m = cv.matrix_from_rotor(r.components)
    np.testing.assert_allclose(np.asarray(r.apply(v)), np.einsum("pij,pj->pi", m, v), atol=1e-12)


# ---------------------------------------------------------------- 3D-3D adapters
def _check_3d(pose, prob, i, scale=False):
    assert harness.rotor_angle_deg(pose.rotor, prob.rotor[i]) < ROT_TOL_DEG
    if pose.translation is not None:
        np.testing.assert_allclose(pose.translation, prob.translation[i], atol=1e-8)
    if scale:
        np.testing.assert_allclose(pose.scale, prob.scale[i], rtol=1e-8)


@pytest.mark.parametrize("peer, fn", [("scipy_", "rigid"), ("opencv_", "umeyama"),
                                      ("pycolmap_", "rigid"), ("numpy_", "rigid"),
                                      ("roma_", "rigid")])
def test_rigid_adapters_recover_ground_truth(peer, fn, p3d):
    mod = _peer(peer)
    for i in range(len(p3d)):
        _check_3d(getattr(mod, fn)(p3d.src[i], p3d.dst[i]).result(), p3d, i)


@pytest.mark.parametrize("peer, fn", [("opencv_", "umeyama"), ("pycolmap_", "similarity")])
def test_similarity_adapters_recover_ground_truth(peer, fn, psim):
    mod = _peer(peer)
    for i in range(len(psim)):
        _check_3d(getattr(mod, fn)(psim.src[i], psim.dst[i]).result(), psim, i, scale=True)


def test_batched_similarity_adapters(psim):
    for name in ("numpy_", "roma_"):
        mod = load(name)
        if not mod.AVAILABLE:
            continue
        pose = mod.rigid(psim.src, psim.dst, scale=True).result()
        assert np.max(harness.rotor_angle_deg(pose.rotor, psim.rotor)) < ROT_TOL_DEG
        np.testing.assert_allclose(pose.translation, psim.translation, atol=1e-8)
        np.testing.assert_allclose(pose.scale, psim.scale, rtol=1e-8)


def test_rotation_adapters(p3d):
    # rotation only: dst - t = R src (no centring)
    dst = p3d.dst - p3d.translation[:, None, :]
    for name in ("scipy_", "numpy_", "roma_"):
        mod = load(name)
        if not mod.AVAILABLE:
            continue
        if name == "scipy_":
            pose = loop([mod.rotation(s, d) for s, d in zip(p3d.src, dst)]).result()
        else:
            pose = mod.rotation(p3d.src, dst).result()
        assert np.max(harness.rotor_angle_deg(pose.rotor, p3d.rotor)) < ROT_TOL_DEG, name


@pytest.mark.parametrize("peer", ["opencv_", "pycolmap_"])
def test_robust_rigid_adapters(peer):
    mod = _peer(peer)
    prob = make_3d3d(2, 200, outlier_ratio=0.3, seed=9)
    for i in range(2):
        if peer == "opencv_":
            pose = mod.affine_ransac(prob.src[i], prob.dst[i], threshold=1e-3,
                                     confidence=0.999).result()
        else:
            pose = mod.rigid_robust(prob.src[i], prob.dst[i], threshold=1e-3, confidence=0.999,
                                    max_iterations=2000, min_iterations=50, seed=1).result()
        assert harness.rotor_angle_deg(pose.rotor, prob.rotor[i]) < 1e-5
        np.testing.assert_allclose(pose.translation, prob.translation[i], atol=1e-6)
        assert np.array_equal(pose.inliers, prob.inlier_mask[i])


def test_gavision_adapter_rigid(p3d, backend):
    mod = load("gavision_")
    try:
        pose = mod.rigid(p3d.src, p3d.dst, backend=backend.name).result()
    except ImportError as exc:
        pytest.skip(f"gavision.registration not importable: {exc}")
    assert np.max(harness.rotor_angle_deg(pose.rotor, p3d.rotor)) < ROT_TOL_DEG
    np.testing.assert_allclose(pose.translation, p3d.translation, atol=1e-8)
    assert pose.rotor.shape == (len(p3d), 4) and np.all(pose.success)


# ---------------------------------------------------------------- PnP adapters
def _check_pnp(pose, prob, i, tol_deg=ROT_TOL_DEG, t_rel=1e-6):
    assert harness.rotor_angle_deg(pose.rotor, prob.rotor[i]) < tol_deg
    np.testing.assert_allclose(pose.translation, prob.translation[i],
                               atol=t_rel * np.linalg.norm(prob.translation[i]) + 1e-9)


@pytest.mark.parametrize("method", ["SQPNP", "EPNP", "ITERATIVE"])
def test_opencv_pnp_adapter(method, ppnp):
    mod = _peer("opencv_")
    for i in range(len(ppnp)):
        _check_pnp(mod.pnp(ppnp.points2d[i], ppnp.points3d[i], ppnp.K, ppnp.dist,
                           method=method).result(), ppnp, i)


@pytest.mark.parametrize("peer, kw", [
    ("opencv_", {"method": "classic"}), ("opencv_", {"method": "magsac"}),
    ("pycolmap_", {"min_iterations": 100}), ("poselib_", {"min_iterations": 100}),
])
def test_pnp_ransac_adapters(peer, kw):
    mod = _peer(peer)
    prob = make_absolute_pose(2, 100, outlier_ratio=0.25, seed=6)
    fn = mod.pnp_ransac if peer == "opencv_" else mod.absolute_pose
    for i in range(2):
        pose = fn(prob.points2d[i], prob.points3d[i], prob.K, prob.dist, threshold=2.0,
                  confidence=0.999, max_iterations=2000, seed=1, **kw).result()
        _check_pnp(pose, prob, i, tol_deg=1e-3, t_rel=1e-4)  # MAGSAC's sigma-LO is a weighted fit
        assert pose.success
        assert np.array_equal(pose.inliers, prob.inlier_mask[i])


def test_gavision_adapter_pnp(ppnp, backend):
    mod = load("gavision_")
    try:
        pose = mod.pnp(ppnp.points2d, ppnp.points3d, ppnp.K, ppnp.dist,
                       backend=backend.name).result()
    except ImportError as exc:
        pytest.skip(f"gavision.absolute_pose not importable: {exc}")
    assert np.max(harness.rotor_angle_deg(pose.rotor, ppnp.rotor)) < 1e-5
    np.testing.assert_allclose(pose.translation, ppnp.translation, rtol=1e-6, atol=1e-6)


def test_kornia_dlt_adapter(ppnp):
    mod = _peer("kornia_")
    pose = mod.pnp_dlt(ppnp.points2d, ppnp.points3d, ppnp.K).result()
    assert np.max(harness.rotor_angle_deg(pose.rotor, ppnp.rotor)) < 1e-5
    np.testing.assert_allclose(pose.translation, ppnp.translation, rtol=1e-6, atol=1e-6)


def test_scipy_and_roma_slerp_agree():
    sp, rm = _peer("scipy_"), load("roma_")
    from scipy.spatial.transform import Rotation

    r0, r1 = Rotation.random(50, random_state=2), Rotation.random(50, random_state=3)
    t = np.full(50, 0.3)
    ref = sp.from_rotation(sp.slerp_pairs(r0, r1, t))
    # endpoint and midpoint-angle properties of the scipy formula
    assert np.max(harness.rotor_angle_deg(sp.from_rotation(sp.slerp_pairs(r0, r1, np.ones(50))),
                                          sp.from_rotation(r1))) < 1e-9
    if rm.AVAILABLE:
        import torch

        q = rm.slerp_pairs(torch.from_numpy(r0.as_quat()), torch.from_numpy(r1.as_quat()), 0.3)
        assert np.max(harness.rotor_angle_deg(cv.rotor_from_xyzw(q.numpy()), ref)) < 1e-6


# ---------------------------------------------------------------- harness
def test_timer_structure():
    calls = []
    t = harness.time_call(lambda: calls.append(1), budget_s=0.01, min_repeats=3, max_repeats=7)
    assert 3 <= t.repeats <= 7 and t.number >= 1
    assert t.min <= t.q1 <= t.median <= t.q3 <= t.max
    assert len(calls) == 1 + t.repeats * t.number  # one warm-up call, then repeats x number
    d = t.to_dict()
    assert set(d) == {"median", "q1", "q3", "min", "max", "repeats", "number"}


def test_timer_with_fake_clock():
    # a deterministic clock: every call to the clock advances 1 ms, so per-call times are exact
    ticks = iter(range(10**6))

    def clock():
        return next(ticks) * 1e-3

    t = harness.time_call(lambda: None, budget_s=0.01, min_repeats=4, max_repeats=4,
                          min_sample_s=0, clock=clock)
    assert t.repeats == 4 and t.number == 1
    assert t.median == pytest.approx(1e-3) and t.iqr == pytest.approx(0.0)
    with pytest.raises(ValueError, match="min_repeats"):
        harness.time_call(lambda: None, min_repeats=0)


def test_timer_first_call_and_slow_calls():
    calls = []
    # first_s given: no extra warm-up call is made
    t = harness.time_call(lambda: calls.append(1), budget_s=0.01, min_repeats=3,
                          max_repeats=3, first_s=1e-3)
    assert len(calls) == t.repeats * t.number and t.repeats == 3
    # a call far slower than the budget is measured once, by the first call itself
    t = harness.time_call(lambda: calls.append(1) or 1 / 0, budget_s=0.01, min_repeats=3,
                          first_s=5.0)
    assert (t.repeats, t.median, t.iqr) == (1, 5.0, 0.0)


def test_set_threads_and_machine_record():
    rec = harness.set_threads(1)
    assert rec["requested"] == 1 and rec["env"]["OMP_NUM_THREADS"] == "1"
    if rec["torch"] is not None:
        assert rec["torch"] == 1
    info = harness.machine_info()
    assert info["logical_cores"] >= 1 and info["cpu_model"]
    v = harness.library_versions(["numpy", "no_such_lib_xyz"])
    assert v["numpy"] == np.__version__ and v["no_such_lib_xyz"] is None


def test_error_metrics():
    r = np.array([[1.0, 0, 0, 0], [0.0, 1, 0, 0]])
    assert harness.rotor_angle_deg(r[0], -r[0]) == pytest.approx(0.0)
    assert harness.rotor_angle_deg(r[0], r[1]) == pytest.approx(180.0)
    s = harness.summarize_errors(np.array([0.1, 5.0]), np.array([0.0, 1.0]), 10.0,
                                 reported=np.array([True, True]))
    assert s["success_rate"] == 0.5 and s["false_success_rate"] == 0.5


# ---------------------------------------------------------------- CLI and reports
def test_cli_bench_core_tiny_writes_outputs_and_compares(tmp_path, capsys):
    from gavision.cli import main

    out1 = tmp_path / "a"
    assert main(["bench", "--only", "core", "--tiny", "--out", str(out1), "--no-progress"]) == 0
    printed = capsys.readouterr().out
    assert "== core ==" in printed and "speed-up" in printed
    res = json.loads((out1 / "results.json").read_text())
    assert res["config"]["mode"] == "tiny" and res["config"]["suites"] == ["core"]
    assert res["threads"]["requested"] == 1 and res["machine"]["logical_cores"] >= 1
    assert res["versions"]["numpy"] == np.__version__
    recs = res["records"]
    gv = [r for r in recs if r["library"] == "gavision" and r["case"] == "apply"]
    assert len(gv) == 1 and gv[0]["reference"] and gv[0]["time_s"]["median"] > 0
    # every op agrees with scipy to rounding
    for r in recs:
        if r["library"] == "gavision" and "max_diff_vs_scipy" in r["accuracy"]:
            assert r["accuracy"]["max_diff_vs_scipy"] < 1e-9, r["case"]
    peers = [r for r in recs if r["library"] == "scipy" and r["case"] == "apply"]
    assert peers and peers[0]["speedup"] == pytest.approx(
        peers[0]["per_problem_s"] / gv[0]["per_problem_s"])
    md = (out1 / "report.md").read_text()
    assert "## core" in md and "| apply |" in md
    pngs = sorted(p.name for p in out1.glob("*.png"))
    assert pngs == ["core_speedup.png"] and (out1 / pngs[0]).read_bytes()[:4] == b"\x89PNG"

    out2 = tmp_path / "b"
    assert main(["bench", "--only", "core", "--tiny", "--out", str(out2), "--no-progress",
                 "--quiet", "--no-plots", "--compare", str(out1 / "results.json")]) == 0
    printed = capsys.readouterr().out
    assert "comparison against" in printed and "new/old" in printed
    assert "Rotor.apply" in printed


def test_cli_rejects_unknown_suite(tmp_path):
    from gavision.cli import main

    with pytest.raises(SystemExit, match="unknown suite"):
        main(["bench", "--only", "core,nope", "--tiny", "--out", str(tmp_path)])


def test_python_m_benchmarks_help():
    import subprocess
    import sys

    p = subprocess.run([sys.executable, "-m", "benchmarks", "--help"], capture_output=True,
                       text=True, timeout=60, check=False)
    assert p.returncode == 0 and "--full" in p.stdout and "--tiny" not in p.stdout


def test_report_speedups_and_compare():
    from benchmarks import report

    def rec(lib, t, ref=False, case="c"):
        return {"suite": "s", "case": case, "library": lib, "method": "m", "params": {},
                "reference": ref, "note": "", "time_s": None, "problems_per_call": 1,
                "per_problem_s": t, "accuracy": {"rot_err_deg_median": t}}

    recs = report.with_speedups([rec("gavision", 2.0, True), rec("peer", 6.0),
                                 rec("peer", 1.0, case="other")])
    assert recs[1]["speedup"] == pytest.approx(3.0) and recs[2]["speedup"] is None
    assert "3.00×" in report.headline(recs)[0]
    old = {"created": "x", "config": {"mode": "tiny"}, "records": recs}
    new = {"records": report.with_speedups([rec("gavision", 1.0, True), rec("peer", 6.0)])}
    text = report.compare(old, new)
    assert "0.50×" in text and "1.00×" in text
    assert report.fmt_time(1.5e-6) == "1.5 µs" and report.fmt_time(None) == "-"


def test_progress_fallback_without_tqdm(monkeypatch, capsys):
    import sys

    monkeypatch.setitem(sys.modules, "tqdm", None)  # import tqdm -> ImportError
    bar = harness.Progress(2, desc="bench")
    assert bar._bar is None
    bar.label("core")
    bar.update("core")
    bar.write("skip: x: y")
    bar.close()
    err = capsys.readouterr().err
    assert "bench [" in err and "1/2" in err and "skip: x: y" in err


def test_context_skip_is_printed_once(capsys):
    ctx = harness.Context(harness.Config.for_mode("tiny"))
    ctx.skip("pycolmap", "not installed")
    ctx.skip("pycolmap", "not installed")
    assert ctx.skipped == ["skip: pycolmap: not installed"]
    assert capsys.readouterr().err.count("skip: pycolmap") == 1
    assert harness.guarded(ctx, "broken peer", lambda: 1 / 0) is None
    assert "broken peer: ZeroDivisionError" in ctx.skipped[-1]


def test_all_suites_tiny_run_without_skips(tmp_path):
    """Integration: every suite runs end to end at tiny sizes; every case has gavision's
    reference row; every peer that is installed produced a row (no skip lines other than
    the informational kornia one); accuracies are finite."""
    from benchmarks import runner

    args = runner.add_arguments(__import__("argparse").ArgumentParser()).parse_args(
        ["--only", "rotation,rigid,pnp,ransac,batch", "--tiny", "--out", str(tmp_path),
         "--no-progress", "--quiet", "--no-plots"])
    res = runner.run(args)
    assert [s for s in res["skipped"] if "kornia has no Kabsch" not in s] == []
    recs = res["records"]
    assert {r["suite"] for r in recs} == {"rotation", "rigid", "pnp", "ransac", "batch"}
    cases = {(r["suite"], r["case"]) for r in recs}
    refs = {(r["suite"], r["case"]) for r in recs if r["reference"]}
    assert cases == refs
    for r in recs:
        for k, v in r["accuracy"].items():
            assert v is None or np.isfinite(v), (r["case"], r["library"], k)
    libs = {r["library"] for r in recs}
    for name in ("scipy_", "opencv_", "pycolmap_", "poselib_", "roma_", "kornia_"):
        mod = load(name)
        assert (mod.LIBRARY in libs) == mod.AVAILABLE, name
    # noise-free-ish RANSAC at 0 and 50 % outliers: gavision finds every pose
    for r in recs:
        if r["suite"] == "ransac" and r["library"] == "gavision":
            assert r["accuracy"]["success_rate"] == 1.0, r["case"]


def test_set_malloc_policy_applies_and_rejects_unknown():
    """The allocator policy of the benchmark process: applied (glibc) or reported as not
    applied; an unknown policy raises naming the choices. Results are unaffected."""
    from benchmarks import harness

    with pytest.raises(ValueError, match="fresh"):
        harness.set_malloc_policy("hot")
    for policy in ("fresh", "warm"):
        rec = harness.set_malloc_policy(policy)
        assert rec["policy"] in (policy, None)
        x = np.ones((300_000, 3))  # a block above the fresh threshold: still a working array
        assert float(x.sum()) == 900_000.0
