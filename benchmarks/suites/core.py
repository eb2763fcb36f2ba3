"""Core rotor operations vs scipy Rotation (and roma for slerp) on B rotations at once.

Goal (issue 2): beat scipy's throughput on every op, and by >= 2x on apply and composition.
Accuracy: the largest difference from scipy's output (degrees for rotations, absolute for
matrices, vectors and rotation vectors).

Output pages: the runner fixes the allocator policy for every library (``--alloc``, default
``warm``: freed outputs' pages serve the next call; ``harness.set_malloc_policy``). With
glibc's defaults a 10^6-op output (72 MB for matrices) landed in warm heap pages or in a
fresh mapping depending on what ran before, and scipy's ``as_matrix`` (a Cython array
without huge-page advice) costs ~8x on fresh pages: 6 ms here against 57 ms back to back.
``benchmarks/interleaved.py`` times both policies.
"""

from __future__ import annotations

from typing import Any, Callable

import numpy as np

from ..harness import Context, rotor_angle_deg
from ..peers import Call, Pose
from ..peers._convert import rotor_from_xyzw
from . import measure, peer, seed_for

NAME = "core"


def _np(x: Any) -> np.ndarray:
    return x.detach().cpu().numpy() if hasattr(x, "detach") else np.asarray(x)


def _comps(r: Any) -> np.ndarray:
    return _np(r.components if hasattr(r, "components") else r)


def _rot_diff(a: np.ndarray, b: np.ndarray) -> dict:
    return {"max_diff_vs_scipy": float(np.max(rotor_angle_deg(a, b))), "unit": "deg"}


def _abs_diff(a: np.ndarray, b: np.ndarray) -> dict:
    return {"max_diff_vs_scipy": float(np.max(np.abs(np.asarray(a) - np.asarray(b)))),
            "unit": "abs"}


def _quat_diff(a: np.ndarray, b: np.ndarray) -> dict:
    d = np.minimum(np.abs(a - b).max(-1), np.abs(a + b).max(-1))
    return {"max_diff_vs_scipy": float(d.max()), "unit": "abs (up to sign)"}


def run(ctx: Context) -> None:
    sp = peer(ctx, "scipy_", "(core suite reference)")
    import gavision
    from gavision import Rotor

    B = ctx.config.pick(tiny=2000, quick=100_000, full=1_000_000)
    rng = np.random.default_rng(seed_for(ctx, NAME))
    q = rng.normal(size=(B, 4))
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    q2 = rng.normal(size=(B, 4))
    q2 /= np.linalg.norm(q2, axis=-1, keepdims=True)
    v = rng.normal(size=(B, 3))
    angles = rng.uniform(-np.pi, np.pi, size=(B, 3)) * np.array([1.0, 0.49, 1.0])
    t_slerp = 0.37
    params = {"B": B}

    backends: list[tuple[str, Callable[[np.ndarray], Any]]] = [("numpy", lambda a: a)]
    try:
        import torch

        backends.append(("torch", lambda a: torch.from_numpy(np.ascontiguousarray(a))))
    except ImportError:
        ctx.skip("gavision (torch) core ops", "torch not installed")

    if sp is not None:
        S = sp.Rotation
        r1s, r2s = S.from_quat(q), S.from_quat(q2)
        mat, rvec = r1s.as_matrix(), r1s.as_rotvec()
        ref = {
            "from_quat": sp.from_rotation(r1s),
            "as_quat": r1s.as_quat(),
            "from_matrix": sp.from_rotation(r1s),
            "as_matrix": mat,
            "from_rotvec": sp.from_rotation(r1s),
            "as_rotvec": rvec,
            "from_euler": sp.from_rotation(S.from_euler("xyz", angles)),
            "apply": r1s.apply(v),
            "compose": sp.from_rotation(r2s * r1s),
            "inv": sp.from_rotation(r1s.inv()),
            "slerp": sp.from_rotation(sp.slerp_pairs(r1s, r2s, np.full(B, t_slerp))),
        }
        scipy_ops: dict[str, Callable[[], Any]] = {
            "from_quat": lambda: S.from_quat(q),
            "as_quat": r1s.as_quat,
            "from_matrix": lambda: S.from_matrix(mat),
            "as_matrix": r1s.as_matrix,
            "from_rotvec": lambda: S.from_rotvec(rvec),
            "as_rotvec": r1s.as_rotvec,
            "from_euler": lambda: S.from_euler("xyz", angles),
            "apply": lambda: r1s.apply(v),
            "compose": lambda: r2s * r1s,
            "inv": r1s.inv,
            "slerp": lambda: sp.slerp_pairs(r1s, r2s, np.full(B, t_slerp)),
        }
    else:
        mat = np.stack([np.eye(3)] * B)
        rvec = np.zeros((B, 3))
        ref, scipy_ops = {}, {}

    # rotor components of the same rotations (rotor = (w, -x, -y, -z) of scipy's xyzw quat)
    c1 = rotor_from_xyzw(q)
    c2 = rotor_from_xyzw(q2)
    compare = {
        "from_quat": lambda out: _rot_diff(_comps(out), ref["from_quat"]),
        "as_quat": lambda out: _quat_diff(_np(out), ref["as_quat"]),
        "from_matrix": lambda out: _rot_diff(_comps(out), ref["from_matrix"]),
        "as_matrix": lambda out: _abs_diff(_np(out), ref["as_matrix"]),
        "from_rotvec": lambda out: _rot_diff(_comps(out), ref["from_rotvec"]),
        "as_rotvec": lambda out: _abs_diff(_np(out), ref["as_rotvec"]),
        "from_euler": lambda out: _rot_diff(_comps(out), ref["from_euler"]),
        "apply": lambda out: _abs_diff(_np(out), ref["apply"]),
        "compose": lambda out: _rot_diff(_comps(out), ref["compose"]),
        "inv": lambda out: _rot_diff(_comps(out), ref["inv"]),
        "slerp": lambda out: _rot_diff(_comps(out), ref["slerp"]),
    }

    for bname, conv in backends:
        lib = "gavision" if bname == "numpy" else "gavision (torch)"
        xq = conv(np.concatenate([q[:, 3:], q[:, :3]], axis=1))  # wxyz
        R1, R2 = Rotor(conv(c1)), Rotor(conv(c2))
        xm, xr, xv, xa = conv(mat), conv(rvec), conv(v), conv(angles)

        def slerp_op(R1=R1, R2=R2):
            from gavision.interpolate import slerp

            return slerp(R1, R2, t_slerp)

        gv_ops: dict[str, Callable[[], Any]] = {
            "from_quat": lambda xq=xq: Rotor.from_quat(xq, scalar_first=True),
            "as_quat": lambda R1=R1: R1.as_quat(),
            "from_matrix": lambda xm=xm: Rotor.from_matrix(xm),
            "as_matrix": R1.as_matrix,
            "from_rotvec": lambda xr=xr: Rotor.from_rotvec(xr),
            "as_rotvec": lambda R1=R1: R1.as_rotvec(),
            "from_euler": lambda xa=xa: Rotor.from_euler("xyz", xa),
            "apply": lambda R1=R1, xv=xv: R1.apply(xv),
            "compose": lambda R1=R1, R2=R2: R2 * R1,
            "inv": R1.inv,
            "slerp": slerp_op,
        }
        for op, fn in gv_ops.items():
            acc = None
            if op in ref:
                acc = (lambda cmp: (lambda pose: cmp(pose.extra["raw"])))(compare[op])
            measure(ctx, suite=NAME, case=op, library=lib, method=f"Rotor.{op}",
                    build=lambda fn=fn: Call(fn, lambda out: Pose(rotor=None, extra={"raw": out})),
                    params={**params, "backend": bname}, problems_per_call=B,
                    reference=(bname == "numpy"), accuracy=acc)

    for op, fn in scipy_ops.items():
        note = ("scipy has no element-wise slerp of B pairs; 'Rotation.slerp' is the "
                "vectorised r0 * from_rotvec(t * (r0.inv() * r1).as_rotvec())."
                if op == "slerp" else "")
        measure(ctx, suite=NAME, case=op, library="scipy", method=f"Rotation.{op}",
                build=lambda fn=fn: Call(fn, lambda out: Pose(rotor=None)),
                params=params, problems_per_call=B, note=note)

    _keyframes(ctx, sp, Rotor, B, rng)

    rm = peer(ctx, "roma_", "slerp")
    if rm is not None:
        import torch

        tq1, tq2 = torch.from_numpy(q), torch.from_numpy(q2)

        def roma_acc(pose: Pose) -> dict:
            return _rot_diff(rotor_from_xyzw(_np(pose.extra["raw"])), ref["slerp"]) if ref else {}

        measure(ctx, suite=NAME, case="slerp", library="roma", method="unitquat_slerp",
                build=lambda: Call(lambda: rm.slerp_pairs(tq1, tq2, t_slerp),
                                   lambda out: Pose(rotor=None, extra={"raw": out})),
                params=params, problems_per_call=B, accuracy=roma_acc)
    del gavision


def _keyframes(ctx: Context, sp: Any, Rotor: Any, B: int, rng: np.random.Generator) -> None:
    """Piecewise slerp through K = 100 key rotations evaluated at B sorted times:
    ``gavision.interpolate.Slerp`` vs ``scipy.spatial.transform.Slerp`` (same semantics)."""
    K = 100
    times = np.linspace(0.0, 1.0, K)
    kq = rng.normal(size=(K, 4))
    kq /= np.linalg.norm(kq, axis=-1, keepdims=True)
    tq = np.sort(rng.uniform(0.0, 1.0, B))
    params = {"B": B, "keyframes": K}
    ref = None
    if sp is not None:
        s_obj = sp.Slerp(times, sp.Rotation.from_quat(kq))
        ref = sp.from_rotation(s_obj(tq))
        measure(ctx, suite=NAME, case="Slerp keyframes", library="scipy",
                method="Slerp(times, rotations)(t)",
                build=lambda: Call(lambda: s_obj(tq), lambda out: Pose(rotor=None)),
                params=params, problems_per_call=B)

    def build() -> Call:
        from gavision.interpolate import Slerp

        g_obj = Slerp(times, Rotor(rotor_from_xyzw(kq)))
        return Call(lambda: g_obj(tq), lambda out: Pose(rotor=None, extra={"raw": out}))

    measure(ctx, suite=NAME, case="Slerp keyframes", library="gavision",
            method="interpolate.Slerp(times, rotors)(t)", build=build, params=params,
            problems_per_call=B, reference=True,
            accuracy=None if ref is None else
            (lambda pose: _rot_diff(_comps(pose.extra["raw"]), ref)))
