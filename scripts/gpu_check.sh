#!/usr/bin/env bash
# GPU check of the torch path (forward, backward, gradcheck, float32 vs float64, timing),
# prepared to run in well under 3 minutes on one GPU. From the repository root:
#   bash scripts/gpu_check.sh                 CUDA if present; else a skip message, exit 0
#   GPU_CHECK_DEVICE=cpu bash scripts/gpu_check.sh   the same checks on the CPU (dry run)
#   GPU_CHECK_TESTS=1 bash scripts/gpu_check.sh      also the autograd test files on the
#                                                    device (GAVISION_TEST_DEVICE; longer)
# Per estimator (rotation, rigid, similarity, refine_rigid, absolute pose, refine pose,
# relative pose, homography) on the device: the forward and backward run and give finite
# results on the device; torch.autograd.gradcheck passes in float64 (small problems);
# float32 gradients agree with float64 ones (<= 1e-3 of the norm); the results' device and
# dtype are the inputs'. Then one table: 1000 x 100 forward, forward with grad enabled,
# forward + backward (ms, torch.cuda.synchronize() around each call), on the device and
# on the CPU (one thread), float32 and float64, with roma / kornia forward + backward where
# installed. Exit status: 0 when every check passed (or no CUDA: skipped), 1 otherwise.
set -uo pipefail
cd "$(dirname "$0")/.."
LIMIT="${GPU_CHECK_TIMEOUT:-170}"
export PYTHONPATH="$PWD:$PWD/tests${PYTHONPATH:+:$PYTHONPATH}"
DEV="${GPU_CHECK_DEVICE:-cuda}"
if [ "$DEV" = cuda ]; then
  python - <<'PY' || { echo "gpu_check: SKIPPED (no CUDA device: torch.cuda.is_available() is False, or no torch)"; exit 0; }
import sys
import torch
sys.exit(0 if torch.cuda.is_available() else 1)
PY
fi
status=0
GPU_CHECK_DEVICE="$DEV" timeout "$LIMIT" python - <<'PY' || status=1
import os
import time

import numpy as np
import torch

import gavision as gv
from data_synth import make_3d3d, make_absolute_pose

dev = os.environ["GPU_CHECK_DEVICE"]
torch.set_num_threads(1)
print(f"gpu_check: torch {torch.__version__} on "
      f"{torch.cuda.get_device_name() if dev == 'cuda' else 'cpu (dry run)'}")
failures = []


def two_views(b, n, noise, seed):
    rng = np.random.default_rng(seed)
    X1 = rng.uniform(-1, 1, (b, n, 3)) + [0.0, 0.0, 6.0]
    R = gv.Rotor.from_rotvec(rng.normal(0, 0.2, (b, 1, 3)))
    t = rng.normal(0, 1, (b, 1, 3))
    t /= np.linalg.norm(t, axis=-1, keepdims=True)
    X2 = np.asarray(R.apply(X1)) + t
    K = np.array([[500.0, 0, 320], [0, 510, 240], [0, 0, 1]])
    px = lambda X: (X[..., :2] / X[..., 2:]) @ K[:2, :2].T + K[:2, 2] + noise * rng.standard_normal(X.shape[:-1] + (2,))  # noqa: E731
    return px(X1), px(X2), K


def plane(b, n, seed):
    rng = np.random.default_rng(seed)
    p1 = rng.uniform(0, 640, (b, n, 2))
    H = np.array([[1.1, 0.05, 10.0], [-0.03, 0.95, 5.0], [1e-4, -2e-4, 1.0]])
    q = np.concatenate([p1, np.ones_like(p1[..., :1])], -1) @ H.T
    return p1, q[..., :2] / q[..., 2:] + 0.3 * rng.standard_normal(p1.shape)


def problems(b, n, seed=0, noise=0.5):
    """name -> (numpy inputs, fn(*tensors) -> tuple of differentiable outputs). ``noise``:
    pixels (0 for gradcheck: the LM's stopping tolerance would make the finite
    differences, not the gradients, noisy)."""
    p = make_3d3d(b, n, noise=0.01, seed=seed)
    ps = make_3d3d(b, n, noise=0.01, seed=seed, scale_range=(0.5, 2.0))
    q = make_absolute_pose(b, n, pixel_noise=noise, seed=seed)
    init = (q.rotor, q.translation)
    u1, u2, K = two_views(b, max(n, 8), noise, seed)
    h1, h2 = plane(b, max(n, 8), seed)
    return {
        "rotation": ((p.src, p.dst), lambda a, b_: (lambda e: (e.rotor.components, e.rmse))(
            gv.estimate_rotation(a, b_))),
        "rigid": ((p.src, p.dst), lambda a, b_: (lambda e: (e.rotor.components, e.translation, e.rmse))(
            gv.estimate_rigid(a, b_))),
        "similarity": ((ps.src, ps.dst), lambda a, b_: (lambda e: (e.rotor.components, e.translation, e.scale))(
            gv.estimate_rigid(a, b_, scale=True))),
        "refine_rigid": ((p.src, p.dst), lambda a, b_: (lambda e: (e.rotor.components, e.translation))(
            gv.refine_rigid(a, b_, loss="l2", max_iterations=30))),
        "absolute_pose": ((q.points2d, q.points3d), lambda a, b_: (lambda e: (e.rotor.components, e.translation))(
            gv.estimate_absolute_pose(a, b_, q.K))),
        "refine_pose": ((q.points2d, q.points3d), lambda a, b_: (lambda e: (e.rotor.components, e.translation))(
            gv.refine_absolute_pose(a, b_, q.K, tuple(torch.as_tensor(x, dtype=a.dtype, device=a.device) for x in init)))),
        "relative_pose": ((u1, u2), lambda a, b_: (lambda e: (e.rotor.components, e.translation))(
            gv.estimate_relative_pose(a, b_, K))),
        "homography": ((h1, h2), lambda a, b_: (lambda e: (e.matrix, e.cost))(
            gv.estimate_homography(a, b_))),
    }


def tensors(xs, dtype, grad=True):
    return [torch.tensor(np.asarray(x, np.float32), dtype=dtype, device=dev, requires_grad=grad)
            for x in xs]


def check(name, cond, detail=""):
    print(f"  {'ok  ' if cond else 'FAIL'} {name} {detail}")
    if not cond:
        failures.append(name)


t0 = time.time()
print("\nchecks (device %s)" % dev)
small = problems(2, 10, seed=1, noise=0.0)
for name, (xs, fn) in problems(3, 30, seed=2).items():
    try:
        grads = {}
        for dt in (torch.float32, torch.float64):
            ins = tensors(xs, dt)
            outs = fn(*ins)
            okdev = all(o.device.type == dev and o.dtype == dt for o in outs)
            sum(o.sum() for o in outs).backward()
            fin = all(torch.isfinite(o).all() for o in outs) and all(
                torch.isfinite(x.grad).all() for x in ins)
            check(f"{name} {str(dt)[6:]} forward+backward", okdev and bool(fin),
                  "(device/dtype, finite)")
            grads[dt] = [x.grad for x in ins]
        rel = max(float((g32.double() - g64).norm() / g64.norm().clamp(min=1e-300))
                  for g32, g64 in zip(grads[torch.float32], grads[torch.float64]))
        check(f"{name} float32 vs float64 gradients", rel <= 1e-3, f"(rel {rel:.1e})")
        sx, sfn = small[name]
        ins = [torch.tensor(np.asarray(x), dtype=torch.float64, device=dev,
                            requires_grad=True) for x in sx]
        eps = 1e-4 if name in ("absolute_pose", "refine_pose", "relative_pose", "homography") else 1e-6
        ok = torch.autograd.gradcheck(sfn, tuple(ins), eps=eps, atol=1e-5, rtol=1e-3,
                                      raise_exception=False)
        check(f"{name} gradcheck float64", bool(ok))
    except Exception as exc:  # a crash is a failure of this estimator, not of the script
        check(f"{name} raised {type(exc).__name__}: {exc}", False)
print(f"checks: {time.time() - t0:.0f} s")

try:
    import roma
except ImportError:
    roma = None
try:
    from kornia.geometry import solve_pnp_dlt
except ImportError:
    solve_pnp_dlt = None


def timed(fn, d, reps=5):
    fn()
    best = float("inf")
    for _ in range(reps):
        if d == "cuda":
            torch.cuda.synchronize()
        t = time.perf_counter()
        fn()
        if d == "cuda":
            torch.cuda.synchronize()
        best = min(best, time.perf_counter() - t)
    return 1e3 * best


B, N = 1000, 100
p = make_3d3d(B, N, noise=0.01, seed=0)
q = make_absolute_pose(B, N, pixel_noise=1.0, seed=0)
print(f"\n{'device':6s} {'dtype':8s} {'case':16s} {'fwd ms':>9s} {'fwd(grad)':>10s} "
      f"{'fwd+bwd':>9s} {'peer':>7s} {'peer f+b':>9s}")
for d in dict.fromkeys((dev, "cpu")):
    for dt in (torch.float64, torch.float32):
        src, dst = (torch.as_tensor(x, dtype=dt, device=d) for x in (p.src, p.dst))
        u, X = (torch.as_tensor(x, dtype=dt, device=d) for x in (q.points2d, q.points3d))
        Kt = torch.as_tensor(q.K, dtype=dt, device=d).expand(B, 3, 3)

        def rigid(grad, back):
            e = gv.estimate_rigid(src.detach().requires_grad_(grad), dst)
            if back:
                (e.rotor.components.sum() + e.translation.sum()).backward()

        def pnp(grad, back):
            e = gv.estimate_absolute_pose(u.detach().requires_grad_(grad), X, q.K)
            if back:
                (e.rotor.components.sum() + e.translation.sum()).backward()

        def roma_fb():
            r, t = roma.rigid_points_registration(src.detach().requires_grad_(True), dst)
            (r.sum() + t.sum()).backward()

        def kornia_fb():
            solve_pnp_dlt(X, u.detach().requires_grad_(True), Kt).sum().backward()

        for name, f, peer, pf in (("rigid", rigid, "roma", roma and roma_fb),
                                  ("pnp", pnp, "kornia", solve_pnp_dlt and kornia_fb)):
            try:
                fw, fg, fb = (timed(lambda: f(g, bk), d) for g, bk in
                              ((False, False), (True, False), (True, True)))
                pt = f"{timed(pf, d):9.2f}" if pf else f"{'-':>9s}"
                print(f"{d:6s} {str(dt)[6:]:8s} {name + f' {B}x{N}':16s} {fw:9.2f} {fg:10.2f} "
                      f"{fb:9.2f} {peer:>7s} {pt}")
            except Exception as exc:
                check(f"timing {d} {name} raised {type(exc).__name__}: {exc}", False)
print(f"\ngpu_check: {'FAILED: ' + ', '.join(failures) if failures else 'all checks passed'}"
      f" ({time.time() - t0:.0f} s)")
raise SystemExit(1 if failures else 0)
PY
if [ "${GPU_CHECK_TESTS:-0}" = 1 ]; then
  GAVISION_TEST_DEVICE="$DEV" timeout 600 python -m pytest -q -x -p no:cacheprovider \
      tests/test_autograd.py tests/test_autograd_scale.py tests/test_autograd_two_view.py || status=1
fi
exit $status
