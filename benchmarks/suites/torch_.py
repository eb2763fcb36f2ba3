"""torch CPU: the differentiable estimators (forward, forward + backward) and rotor ops.

Rows, float32 and float64, batches of B problems x N points (quick: 1000 x 100):

* rigid: :func:`gavision.autograd.estimate_rigid` against roma's
  ``rigid_points_registration`` (torch autograd through its SVD);
* PnP: :func:`gavision.autograd.estimate_absolute_pose` against kornia's batched
  ``solve_pnp_dlt`` (forward, and forward + backward through its SVD);
* rotation conversions on the same (B,) rotors: gavision ``Rotor`` (as_matrix, from_matrix,
  from_rotvec, as_rotvec) against ``kornia.geometry.conversions``, and gavision ``exp`` /
  ``log`` / rotor product against ``kornia.geometry.liegroup.So3`` exp / log / compose;
* PyTorch3D (``efficient_pnp``, ``corresponding_points_alignment``): a skip line when it is
  not installed.

"forward + backward" is the estimate followed by ``backward()`` of the sum of its rotor and
translation (one scalar loss), inputs requiring grad; "forward, inputs require grad" is the
estimate alone on such inputs (the cost of recording the backward: target <= 1.2x the plain
forward). Targets (issue 22, 1000 x 100, one thread): rigid forward + backward >= 1x roma's,
PnP forward + backward >= 1.5x kornia DLT's.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..harness import Context
from ..peers import Call, Pose
from . import make_3d3d, make_absolute_pose, measure, seed_for

NAME = "torch_"


def _np(t: Any) -> np.ndarray:
    return t.detach().cpu().numpy().astype(np.float64)


def _pose_of(est: Any) -> Pose:
    return Pose(rotor=_np(est.rotor.components), translation=_np(est.translation),
                success=_np(est.success).astype(bool))


def _rows_rigid(ctx: Context, torch: Any, B: int, N: int, dtype: Any, tag: str) -> None:
    from benchmarks.peers._convert import rotor_from_matrix
    from gavision import autograd as ga

    prob = make_3d3d(B, N, noise=0.01, seed=seed_for(ctx, NAME, "rigid", B, N))
    src = torch.as_tensor(prob.src, dtype=dtype)
    dst = torch.as_tensor(prob.dst, dtype=dtype)
    case = f"rigid {tag} B={B} N={N}"
    common = dict(suite=NAME, case=case, params={"B": B, "N": N, "dtype": tag},
                  gt_rotor=prob.rotor, gt_translation=prob.translation, problems_per_call=B,
                  success_rot_deg=None)

    def ours(grad: bool, back: bool | None = None) -> Call:
        back = grad if back is None else back

        def run():
            a = src.detach().requires_grad_(grad)
            est = ga.estimate_rigid(a, dst)
            if back:
                (est.rotor.components.sum() + est.translation.sum()).backward()
            return est
        run()  # untimed warm-up: the first backward pays torch's lazy initialisation
        return Call(run, _pose_of)

    measure(ctx, library="gavision (torch)", method="autograd.estimate_rigid forward",
            build=lambda: ours(False), reference=True, **common)
    measure(ctx, library="gavision (torch)",
            method="autograd.estimate_rigid forward, inputs require grad",
            build=lambda: ours(True, False), **common)
    measure(ctx, library="gavision (torch)", method="autograd.estimate_rigid forward+backward",
            build=lambda: ours(True), **common)
    try:
        import roma
    except ImportError as exc:
        ctx.skip("roma", f"not installed ({exc})")
        return

    def theirs(grad: bool) -> Call:
        def run():
            a = src.detach().requires_grad_(grad)
            if grad:
                r, t = roma.rigid_points_registration(a, dst)
                (r.sum() + t.sum()).backward()
            else:
                with torch.no_grad():
                    r, t = roma.rigid_points_registration(a, dst)
            return r, t
        run()  # untimed warm-up
        return Call(run, lambda o: Pose(rotor=rotor_from_matrix(_np(o[0])),
                                        translation=_np(o[1])))

    measure(ctx, library="roma", method="rigid_points_registration forward",
            build=lambda: theirs(False), **common)
    measure(ctx, library="roma", method="rigid_points_registration forward+backward",
            build=lambda: theirs(True), **common)


def _rows_pnp(ctx: Context, torch: Any, B: int, N: int, dtype: Any, tag: str) -> None:
    from benchmarks.peers._convert import rotor_from_matrix
    from gavision import autograd as ga

    prob = make_absolute_pose(B, N, pixel_noise=1.0, seed=seed_for(ctx, NAME, "pnp", B, N))
    u = torch.as_tensor(prob.points2d, dtype=dtype)
    X = torch.as_tensor(prob.points3d, dtype=dtype)
    K = prob.K
    case = f"pnp {tag} B={B} N={N}"
    common = dict(suite=NAME, case=case, params={"B": B, "N": N, "dtype": tag},
                  gt_rotor=prob.rotor, gt_translation=prob.translation,
                  trans_scale=np.linalg.norm(prob.translation, axis=-1), problems_per_call=B,
                  success_rot_deg=None)

    def ours(grad: bool, back: bool | None = None) -> Call:
        back = grad if back is None else back

        def run():
            uu = u.detach().requires_grad_(grad)
            est = ga.estimate_absolute_pose(uu, X, K)
            if back:
                (est.rotor.components.sum() + est.translation.sum()).backward()
            return est
        run()  # untimed warm-up
        return Call(run, _pose_of)

    measure(ctx, library="gavision (torch)", method="autograd.estimate_absolute_pose forward",
            build=lambda: ours(False), reference=True, **common)
    measure(ctx, library="gavision (torch)",
            method="autograd.estimate_absolute_pose forward, inputs require grad",
            build=lambda: ours(True, False), **common)
    measure(ctx, library="gavision (torch)",
            method="autograd.estimate_absolute_pose forward+backward",
            build=lambda: ours(True), **common)
    try:
        from kornia.geometry import solve_pnp_dlt
    except ImportError as exc:
        ctx.skip("kornia", f"not installed ({exc})")
        return
    Kt = torch.as_tensor(K, dtype=dtype).expand(B, 3, 3)

    def theirs(grad: bool) -> Call:
        def run():
            uu = u.detach().requires_grad_(grad)
            if grad:
                P = solve_pnp_dlt(X, uu, Kt)
                P.sum().backward()
            else:
                with torch.no_grad():
                    P = solve_pnp_dlt(X, uu, Kt)
            return P
        run()  # untimed warm-up
        return Call(run, lambda P: Pose(rotor=rotor_from_matrix(_np(P[..., :3])),
                                        translation=_np(P[..., 3])))

    measure(ctx, library="kornia", method="solve_pnp_dlt forward", build=lambda: theirs(False),
            **common)
    measure(ctx, library="kornia", method="solve_pnp_dlt forward+backward",
            build=lambda: theirs(True), **common)


def _rows_rotations(ctx: Context, torch: Any, B: int, dtype: Any, tag: str) -> None:
    import gavision as gv

    rng = np.random.default_rng(seed_for(ctx, NAME, "rot", B))
    g = rng.standard_normal((B, 4))
    comps = torch.as_tensor(g / np.linalg.norm(g, axis=-1, keepdims=True), dtype=dtype)
    comps2 = torch.roll(comps, 1, dims=0)
    R, R2 = gv.Rotor(comps), gv.Rotor(comps2)
    mats = R.as_matrix()
    rotvec = R.as_rotvec()
    biv = gv.log(R)
    # the same rotations for kornia: Hamilton wxyz = (s, -b23, -b31, -b12)
    wxyz = comps * torch.tensor([1.0, -1.0, -1.0, -1.0], dtype=dtype)
    wxyz2 = comps2 * torch.tensor([1.0, -1.0, -1.0, -1.0], dtype=dtype)
    try:
        import kornia.geometry.conversions as kc
        from kornia.geometry.liegroup import So3
        from kornia.geometry.quaternion import Quaternion
    except ImportError as exc:
        kc = None
        ctx.skip("kornia rotations", f"not installed ({exc})")
    ops = [
        ("quaternion -> matrix", lambda: R.as_matrix(),
         kc and (lambda: kc.quaternion_to_rotation_matrix(wxyz))),
        ("matrix -> quaternion", lambda: gv.Rotor.from_matrix(mats),
         kc and (lambda: kc.rotation_matrix_to_quaternion(mats))),
        ("axis-angle -> quaternion", lambda: gv.Rotor.from_rotvec(rotvec),
         kc and (lambda: kc.axis_angle_to_quaternion(rotvec))),
        ("quaternion -> axis-angle", lambda: R.as_rotvec(),
         kc and (lambda: kc.quaternion_to_axis_angle(wxyz))),
    ]
    if kc is not None:
        so3 = So3(Quaternion(wxyz))
        so3b = So3(Quaternion(wxyz2))
        ops += [
            ("exp", lambda: gv.exp(biv), lambda: So3.exp(rotvec)),
            ("log", lambda: gv.log(R), lambda: so3.log()),
            ("compose", lambda: R2 * R, lambda: so3b * so3),
        ]
    for op, ours, theirs in ops:
        def build(fn):
            def b():
                def run():
                    with torch.no_grad():
                        return fn()
                return Call(run, lambda _: None)
            return b
        # one case per operation, so the speed-up column compares the same operation
        common = dict(suite=NAME, case=f"rotations {tag} B={B}: {op}",
                      params={"B": B, "dtype": tag, "op": op}, problems_per_call=B)
        measure(ctx, library="gavision (torch)", method=f"Rotor {op}", build=build(ours),
                reference=True, **common)
        if theirs:
            measure(ctx, library="kornia", method=f"{op}", build=build(theirs), **common)


def run(ctx: Context) -> None:
    try:
        import torch
    except ImportError as exc:
        ctx.skip("torch", f"not installed ({exc})")
        return
    try:
        import pytorch3d  # noqa: F401
    except ImportError as exc:
        ctx.skip("pytorch3d efficient_pnp / corresponding_points_alignment",
                 f"not installed ({exc})")
    B, N = ctx.config.pick(tiny=(10, 20), quick=(1000, 100), full=(1000, 100))
    BR = ctx.config.pick(tiny=100, quick=100_000, full=1_000_000)
    for dtype, tag in ((torch.float64, "float64"), (torch.float32, "float32")):
        _rows_rigid(ctx, torch, B, N, dtype, tag)
        _rows_pnp(ctx, torch, B, N, dtype, tag)
        _rows_rotations(ctx, torch, BR, dtype, tag)
