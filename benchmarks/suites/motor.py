"""Motors (issue 24): motor ops on B motions vs 4 x 4 matrices in numpy and scipy's
``RigidTransform``; accuracy of ``estimate_motor`` on mixed correspondences; the
point-to-plane step on the Stanford bunny vs a scipy ``least_squares`` oracle of the same
cost, Open3D's ``TransformationEstimationPointToPlane`` (open3d-cpu; its plotly viewer's
``dash`` dependency is stubbed when missing) and a C++ re-implementation of Open3D's step
(``open3d_point_to_plane_equivalent.cpp``, compiled here: a lower bound of its per-step
cost where open3d does not import); PnPL vs PoseLib.

Accuracy columns: ``max_diff_vs_4x4`` (the same map through 4 x 4 matrices, absolute) for
the ops; ``max_error`` (rotor components up to sign and translation, absolute) for the
estimators; ``diff_vs_oracle`` for the point-to-plane step.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from ..harness import Context
from ..peers import Call, Pose
from . import measure, seed_for

NAME = "motor"
BUNNY = Path(__file__).resolve().parents[1] / "data" / "bunny" / "bunny_points_normals.txt"


def _raw(out: Any) -> Pose:
    return Pose(rotor=None, extra={"raw": out})


def _m44(m: Any) -> np.ndarray:
    return np.asarray(m.as_matrix() if hasattr(m, "as_matrix") else m)


def run(ctx: Context) -> None:
    from scipy.spatial.transform import RigidTransform

    from gavision import Line, Motor, Plane, Rotor, estimate_motor

    B = ctx.config.pick(tiny=2000, quick=200_000, full=1_000_000)
    rng = np.random.default_rng(seed_for(ctx, NAME))
    M1 = Motor.from_rotor_translation(Rotor.from_quat(rng.normal(size=(B, 4))), rng.normal(size=(B, 3)))
    M2 = Motor.from_rotor_translation(Rotor.from_quat(rng.normal(size=(B, 4))), rng.normal(size=(B, 3)))
    T1, T2 = M1.as_matrix(), M2.as_matrix()
    S1, S2 = RigidTransform.from_matrix(T1), RigidTransform.from_matrix(T2)
    x = rng.normal(size=(B, 3))
    biv = 0.5 * rng.normal(size=(B, 6))
    ec = -2.0 * biv  # scipy's exp coordinates of the same motions (tests pin this)
    params = {"B": B}
    want = {"compose": T1 @ T2, "apply": S1.apply(x), "exp": RigidTransform.from_exp_coords(ec).as_matrix(),
            "inv": np.linalg.inv(T1)}

    def acc(op: str, conv: Any) -> Any:
        if op == "log":  # compare exp(log(M)) with M
            return lambda pose: {"max_diff_vs_4x4": float(np.abs(Motor.exp(pose.extra["raw"]).as_matrix() - T1).max()),
                                 "unit": "abs"}
        return lambda pose: {"max_diff_vs_4x4": float(np.abs(conv(pose.extra["raw"]) - want[op]).max()),
                             "unit": "abs"}

    ops = {
        "compose": ((lambda: M1 * M2), (lambda: T1 @ T2), (lambda: S1 * S2), _m44),
        "apply": ((lambda: M1.apply(x)),
                  (lambda: np.matmul(T1[:, :3, :3], x[:, :, None])[:, :, 0] + T1[:, :3, 3]),
                  (lambda: S1.apply(x)), np.asarray),
        "exp": ((lambda: Motor.exp(biv)), None, (lambda: RigidTransform.from_exp_coords(ec)), _m44),
        "log": ((lambda: M1.log()), None, (lambda: S1.as_exp_coords()), None),
        "inv": ((lambda: M1.inv()), (lambda: np.linalg.inv(T1)), (lambda: S1.inv()), _m44),
    }
    for op, (g, n, s, conv) in ops.items():
        measure(ctx, suite=NAME, case=f"motor {op}", library="gavision", method=f"Motor.{op}",
                build=lambda g=g: Call(g, _raw), params=params, problems_per_call=B,
                reference=True, accuracy=acc(op, conv))
        if n is not None:
            measure(ctx, suite=NAME, case=f"motor {op}", library="numpy 4x4", method=f"4x4 {op}",
                    build=lambda n=n: Call(n, _raw), params=params, problems_per_call=B)
        measure(ctx, suite=NAME, case=f"motor {op}", library="scipy", method=f"RigidTransform {op}",
                build=lambda s=s: Call(s, _raw), params=params, problems_per_call=B)

    _mixed(ctx, rng, Motor, Rotor, Line, Plane, estimate_motor)
    _bunny(ctx, rng)
    _pnpl(ctx, rng)


def _errs(est: Any, M: Any) -> np.ndarray:
    """Per problem: max |rotor - truth| (up to sign) and |t - truth| (absolute)."""
    r, w = np.asarray(est.rotor.components), M.rotor.components
    s = np.where(np.sum(r * w, -1, keepdims=True) < 0, -1.0, 1.0)
    return np.maximum(np.abs(r * s - w).max(-1), np.abs(np.asarray(est.translation) - M.translation).max(-1))


def _mixed(ctx: Context, rng: Any, Motor: Any, Rotor: Any, Line: Any, Plane: Any, estimate_motor: Any) -> None:
    P = ctx.config.pick(tiny=20, quick=200, full=1000)
    M = Motor.from_rotor_translation(Rotor.from_quat(rng.normal(size=(P, 4))), 3 * rng.normal(size=(P, 3)))
    Mb = M[:, None]
    x = rng.normal(size=(P, 10, 3))
    L = Line.from_points(rng.normal(size=(P, 5, 3)), rng.normal(size=(P, 5, 3)))
    Pl = Plane.from_normal_offset(rng.normal(size=(P, 4, 3)), rng.normal(size=(P, 4)))
    exact = {"points": (x, Mb.apply(x)), "lines": (L, Mb.apply(L)), "planes": (Pl, Mb.apply(Pl))}
    noisy_pts = (x, Mb.apply(x) + 0.01 * rng.normal(size=x.shape))
    params = {"problems": P, "N_points": 10, "N_lines": 5, "N_planes": 4}

    def accuracy(pose: Any) -> dict:
        est = pose.extra["raw"]
        e = _errs(est, M)
        return {"max_error": float(e.max()), "median_error": float(np.median(e)),
                "success_rate": float(np.mean(est.success))}

    cases = {
        "mixed noise-free (points+lines+planes)": dict(exact),
        "points 1% noise + exact lines/planes": {**exact, "points": noisy_pts},
        "points 1% noise only": {"points": noisy_pts},
    }
    from gavision.kernels import dispatch

    def reference_path(kw: dict) -> Any:  # the array-API reference (what torch runs)
        dispatch.set_native_enabled(False)
        try:
            return estimate_motor(**kw)
        finally:
            dispatch.set_native_enabled(True)

    for case, kw in cases.items():
        measure(ctx, suite=NAME, case=case, library="gavision", method="estimate_motor",
                build=lambda kw=kw: Call(lambda: estimate_motor(**kw), _raw),
                params=params, problems_per_call=P, reference=True, accuracy=accuracy)
        measure(ctx, suite=NAME, case=case, library="gavision (reference path)",
                method="estimate_motor, native off", build=lambda kw=kw: Call(lambda: reference_path(kw), _raw),
                params=params, problems_per_call=P, accuracy=accuracy)
    # RANSAC over mixed minimal samples: 50 % of every kind replaced by random correspondences
    from gavision import RansacOptions

    Pr = ctx.config.pick(tiny=4, quick=20, full=50)
    xr = rng.normal(size=(Pr, 40, 3))
    yr = Mb[:Pr].apply(xr) + 1e-3 * rng.normal(size=xr.shape)
    yr[:, :20] = 3.0 * rng.normal(size=(Pr, 20, 3))
    Lr = Line.from_points(rng.normal(size=(Pr, 10, 3)), rng.normal(size=(Pr, 10, 3)))
    Lr2 = Mb[:Pr].apply(Lr).components.copy()
    Lr2[:, :5] = Line.from_points(rng.normal(size=(Pr, 5, 3)), rng.normal(size=(Pr, 5, 3))).components
    Pr1 = Plane.from_normal_offset(rng.normal(size=(Pr, 8, 3)), rng.normal(size=(Pr, 8)))
    Pr2 = Mb[:Pr].apply(Pr1).components.copy()
    Pr2[:, :4] = Plane.from_normal_offset(rng.normal(size=(Pr, 4, 3)), rng.normal(size=(Pr, 4))).components
    rkw = {"points": (xr, yr), "lines": (Lr, Lr2), "planes": (Pr1, Pr2),
           "ransac": RansacOptions(threshold=0.01, seed=seed_for(ctx, NAME))}
    Msub = Motor._unit(M.components[:Pr])

    def r_accuracy(pose: Any) -> dict:
        est = pose.extra["raw"]
        e = _errs(est, Msub)
        return {"max_error": float(e.max()), "median_error": float(np.median(e)),
                "success_rate": float(np.mean(est.success))}

    rparams = {"problems": Pr, "N_points": 40, "N_lines": 10, "N_planes": 8, "outliers": 0.5}
    rcase = "RANSAC mixed, 50% outliers"
    measure(ctx, suite=NAME, case=rcase, library="gavision", method="estimate_motor(ransac=)",
            build=lambda: Call(lambda: estimate_motor(**rkw), _raw), params=rparams, problems_per_call=Pr,
            reference=True, accuracy=r_accuracy)
    measure(ctx, suite=NAME, case=rcase, library="gavision (reference path)",
            method="estimate_motor(ransac=), native off", build=lambda: Call(lambda: reference_path(rkw), _raw),
            params=rparams, problems_per_call=Pr, accuracy=r_accuracy)


def _bunny(ctx: Context, rng: Any) -> None:
    from scipy.optimize import least_squares

    from gavision import Motor, Rotor, refine_rigid

    data = np.loadtxt(BUNNY)
    dst, nrm = data[:, :3], data[:, 3:]
    M = Motor.from_rotor_translation(Rotor.from_rotvec([0.05, -0.08, 0.03]), [0.01, -0.005, 0.008])
    tang = rng.normal(size=dst.shape) * 0.002
    tang -= np.sum(tang * nrm, -1, keepdims=True) * nrm
    src = M.inv().apply(dst + tang + 1e-4 * rng.normal(size=(len(dst), 1)) * nrm)

    def f(z: np.ndarray) -> np.ndarray:
        return np.sum(nrm * (Rotor.from_rotvec(z[:3]).apply(src) + z[3:] - dst), -1)

    oracle = least_squares(f, np.zeros(6), xtol=1e-15, ftol=1e-15, gtol=1e-15, method="lm").x
    T_or = np.eye(4)
    T_or[:3, :3] = Rotor.from_rotvec(oracle[:3]).as_matrix()
    T_or[:3, 3] = oracle[3:]
    params = {"N": len(dst)}

    def acc(pose: Any) -> dict:
        return {"diff_vs_oracle": float(np.abs(pose.extra["T"] - T_or).max()), "unit": "abs (4x4)"}

    def gv_call() -> Call:
        run = lambda: refine_rigid(src, dst, loss="l2", dst_normals=nrm)
        return Call(run, lambda est: Pose(rotor=None, extra={"T": est.pose.as_matrix()}))

    measure(ctx, suite=NAME, case="point-to-plane bunny (to convergence)", library="gavision",
            method="refine_rigid(dst_normals=)", build=gv_call, params=params, reference=True, accuracy=acc)
    measure(ctx, suite=NAME, case="point-to-plane bunny (to convergence)", library="scipy",
            method="least_squares(lm) oracle",
            build=lambda: Call(lambda: least_squares(f, np.zeros(6), method="lm", xtol=1e-15, ftol=1e-15, gtol=1e-15),
                               lambda sol: Pose(rotor=None, extra={"T": T_or})),
            params=params, accuracy=acc)
    ident = Motor.identity()
    step = lambda: refine_rigid(src, dst, loss="l2", dst_normals=nrm, max_iterations=1, init=ident)
    measure(ctx, suite=NAME, case="point-to-plane bunny (one step)", library="gavision",
            method="refine_rigid(dst_normals=, max_iterations=1)",
            build=lambda: Call(step, _raw), params=params, reference=True)
    # ten Gauss-Newton steps on fixed correspondences (tolerance below reach: all ten run)
    ten = lambda: refine_rigid(src, dst, loss="l2", dst_normals=nrm, max_iterations=10, tolerance=1e-300,
                               init=ident)
    measure(ctx, suite=NAME, case="point-to-plane bunny (10 steps)", library="gavision",
            method="refine_rigid(dst_normals=, max_iterations=10)",
            build=lambda: Call(ten, lambda est: Pose(rotor=None, extra={"T": est.pose.as_matrix()})),
            params=params, reference=True, accuracy=acc)
    lib = _open3d_equivalent(ctx)
    if lib is not None:
        import ctypes

        ptr = lambda a: a.ctypes.data_as(ctypes.c_void_p)
        s_, d_, n_ = (np.ascontiguousarray(a) for a in (src, dst, nrm))
        T = np.zeros((4, 4))

        def o3d_steps(k: int) -> Call:
            run = lambda: lib.o3d_like_steps(ptr(s_), ptr(d_), ptr(n_), ctypes.c_int64(len(s_)), k, ptr(T))
            return Call(run, lambda _: Pose(rotor=None, extra={"T": T.copy()}))

        method = "C++ equivalent of TransformationEstimationPointToPlane (+ source.Transform)"
        measure(ctx, suite=NAME, case="point-to-plane bunny (one step)", library="open3d-equivalent",
                method=method, build=lambda: o3d_steps(1), params=params,
                note="Open3D's step re-implemented in C++ (open3d does not install here)")
        measure(ctx, suite=NAME, case="point-to-plane bunny (10 steps)", library="open3d-equivalent",
                method=method, build=lambda: o3d_steps(10), params=params, accuracy=acc,
                note="Open3D's step re-implemented in C++ (open3d does not install here)")
    o3d = _import_open3d(ctx)
    if o3d is None:
        return
    o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
    a = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(src))
    b = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(dst))
    b.normals = o3d.utility.Vector3dVector(nrm)
    corr = o3d.utility.Vector2iVector(np.c_[np.arange(len(src)), np.arange(len(src))])
    est = o3d.pipelines.registration.TransformationEstimationPointToPlane()
    measure(ctx, suite=NAME, case="point-to-plane bunny (one step)", library="open3d",
            method="TransformationEstimationPointToPlane.compute_transformation",
            build=lambda: Call(lambda: est.compute_transformation(a, b, corr), _raw), params=params)

    def o3d_ten() -> Any:
        moved = o3d.geometry.PointCloud(a)
        T = np.eye(4)
        for _ in range(10):  # Open3D's ICP loop on fixed correspondences
            U = est.compute_transformation(moved, b, corr)
            moved.transform(U)
            T = U @ T
        return T

    measure(ctx, suite=NAME, case="point-to-plane bunny (10 steps)", library="open3d",
            method="10 x (compute_transformation + PointCloud.transform)",
            build=lambda: Call(o3d_ten, lambda T: Pose(rotor=None, extra={"T": T})), params=params, accuracy=acc)


def _import_open3d(ctx: Context) -> Any:
    """open3d, or None (a skip line). open3d-cpu 0.20 imports its plotly viewer at start,
    which needs ``dash``; without dash the viewer alone gets a stub module first (the
    registration code does not use it; a failed import cannot be retried, the compiled
    module stays registered)."""
    import importlib.util
    import sys
    import types

    class _Stub(types.ModuleType):
        def __getattr__(self, key: str) -> Any:
            if key.startswith("__"):
                raise AttributeError(key)
            return type(key, (), {})

    try:
        if importlib.util.find_spec("open3d") is not None and importlib.util.find_spec("dash") is None:
            for name in ("dash", "dash.html", "dash.dcc"):
                sys.modules.setdefault(name, _Stub(name))
        import open3d
        return open3d
    except Exception as exc:  # noqa: BLE001 (import failures of a peer are a skip)
        ctx.skip("open3d point-to-plane", f"import open3d failed ({type(exc).__name__}: {exc})")
        return None


def _open3d_equivalent(ctx: Context) -> Any:
    """The C++ stand-in for Open3D's point-to-plane step (open3d_point_to_plane_equivalent.cpp),
    compiled -O3 into a temporary directory, or None (skip line) without a compiler."""
    import ctypes
    import shutil
    import subprocess
    import tempfile

    source = Path(__file__).with_name("open3d_point_to_plane_equivalent.cpp")
    cxx = shutil.which("c++") or shutil.which("g++") or shutil.which("clang++")
    if cxx is None or not source.exists():
        ctx.skip("open3d-equivalent point-to-plane", "no C++ compiler or source")
        return None
    out = Path(tempfile.mkdtemp(prefix="gv_o3d_")) / "o3d_equiv.so"
    try:
        subprocess.run([cxx, "-O3", "-std=c++17", "-shared", "-fPIC", str(source), "-o", str(out)],
                       check=True, capture_output=True, timeout=120)
    except (subprocess.SubprocessError, OSError) as exc:
        ctx.skip("open3d-equivalent point-to-plane", f"compile failed ({exc})")
        return None
    lib = ctypes.CDLL(str(out))
    lib.o3d_like_steps.restype = None
    return lib


def _pnpl(ctx: Context, rng: Any) -> None:
    """N = 100 points + 20 lines, 1 px noise, 30 % outliers: gavision vs PoseLib's PnPL."""
    from gavision import Camera, RansacOptions, Rotor, estimate_absolute_pose

    cam = Camera(fx=800.0, fy=800.0, cx=320.0, cy=240.0)
    P = ctx.config.pick(tiny=2, quick=10, full=50)
    probs = []
    for _ in range(P):
        R = Rotor.from_rotvec(rng.normal(size=3) * 0.5)
        t = np.r_[rng.normal(size=2) * 0.5, 6.0]
        X, L = rng.uniform(-2, 2, (100, 3)), rng.uniform(-2, 2, (20, 2, 3))
        u = np.asarray(cam.project(R.apply(X) + t)) + rng.normal(size=(100, 2))
        pe = np.asarray(cam.project(R.apply(L) + t))
        s = rng.uniform(-0.3, 0.3, (20, 2, 1))
        ul = pe + s * (pe[:, 1:] - pe[:, :1]) * np.array([1, -1])[None, :, None] + rng.normal(size=(20, 2, 2))
        u[:30] = rng.uniform([0, 0], [640, 480], (30, 2))
        ul[:6] = rng.uniform([0, 0], [640, 480], (6, 2, 2))
        probs.append((R, t, u, X, ul, L))
    gt_r = np.stack([p[0].components for p in probs])
    gt_t = np.stack([p[1] for p in probs])
    params = {"problems": P, "N": 100, "M_lines": 20, "noise_px": 1.0, "outliers": 0.3}

    def gv_run() -> list:
        return [estimate_absolute_pose(u, X, cam, lines2d=ul, lines3d=L, ransac=RansacOptions(threshold=4.0, seed=k))
                for k, (_, _, u, X, ul, L) in enumerate(probs)]

    def gv_conv(ests: list) -> Pose:
        return Pose(rotor=np.stack([e.rotor.components for e in ests]),
                    translation=np.stack([e.translation for e in ests]),
                    success=np.array([bool(e.success) for e in ests]))

    measure(ctx, suite=NAME, case="PnPL N=100 + 20 lines, 1 px, 30 % outliers", library="gavision",
            method="estimate_absolute_pose(lines2d=, lines3d=, ransac=)", build=lambda: Call(gv_run, gv_conv),
            params=params, problems_per_call=P, reference=True, gt_rotor=gt_r, gt_translation=gt_t)
    try:
        import poselib
    except ImportError as exc:
        ctx.skip("poselib pnpl", str(exc))
        return
    cd = {"model": "PINHOLE", "width": 640, "height": 480, "params": [800.0, 800.0, 320.0, 240.0]}

    def pl_run() -> list:
        return [poselib.estimate_absolute_pose_pnpl(u, X, ul[:, 0], ul[:, 1], L[:, 0], L[:, 1], cd,
                                                    {"max_reproj_error": 4.0}, {})[0]
                for (_, _, u, X, ul, L) in probs]

    def pl_conv(poses: list) -> Pose:
        q = np.stack([np.asarray(p.q) for p in poses])
        return Pose(rotor=np.c_[q[:, :1], -q[:, 1:]], translation=np.stack([np.asarray(p.t) for p in poses]))

    measure(ctx, suite=NAME, case="PnPL N=100 + 20 lines, 1 px, 30 % outliers", library="poselib",
            method="estimate_absolute_pose_pnpl", build=lambda: Call(pl_run, pl_conv),
            params=params, problems_per_call=P, gt_rotor=gt_r, gt_translation=gt_t)
