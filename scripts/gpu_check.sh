#!/usr/bin/env bash
# GPU check of the torch backend and the differentiable estimators (gavision.autograd).
# Run from the repository root on a machine with CUDA (nothing is installed; torch, numpy,
# scipy, pytest and hypothesis must be importable; roma / kornia rows are skipped when they
# are not):
#   bash scripts/gpu_check.sh            (GPU_CHECK_TIMEOUT=seconds, default 480)
# 1. the torch tests with GAVISION_TEST_DEVICE=cuda: gavision.autograd (gradcheck, the
#    float32-vs-float64 scale tests), and every backend-parametrised torch case of the
#    registration and absolute-pose tests;
# 2. one table: the torch bench rows (rigid and PnP 1000 x 100, forward, forward with
#    gradients enabled, forward + backward; roma / kornia forward + backward), float64 and
#    float32, CPU and CUDA, each CUDA time between torch.cuda.synchronize() calls.
# Exits 2 at once, with a message, when torch has no CUDA device; otherwise 0 when every
# step passed, else the last failing step's status.
set -uo pipefail
cd "$(dirname "$0")/.."
LIMIT="${GPU_CHECK_TIMEOUT:-480}"
export PYTHONPATH="$PWD:$PWD/tests${PYTHONPATH:+:$PYTHONPATH}"
python - <<'PY' || exit 2
import sys
try:
    import torch
except ImportError:
    sys.exit("gpu_check: torch is not installed")
if not torch.cuda.is_available():
    sys.exit("gpu_check: no CUDA device (torch.cuda.is_available() is False); nothing to check")
print("gpu_check: torch", torch.__version__, "on", torch.cuda.get_device_name())
PY
# the native extension serves CPU arrays only; CUDA tensors take the pure-torch path, so a
# missing build only slows the CPU rows (build it when the toolchain is there)
python -c "import sys, gavision._native as n; sys.exit(0 if n.available() else 1)" 2>/dev/null || bash scripts/build_native.sh >/dev/null 2>&1 \
    || echo "gpu_check: native extension not built (CPU rows use the pure-array path)"
status=0
GAVISION_TEST_DEVICE=cuda timeout "$((LIMIT / 2))" python -m pytest -q -x -p no:cacheprovider \
    tests/test_autograd.py tests/test_autograd_scale.py || status=$?
GAVISION_TEST_DEVICE=cuda timeout "$((LIMIT / 6))" python -m pytest -q -p no:cacheprovider \
    tests/test_registration.py tests/test_absolute_pose.py -k torch || status=$?
timeout "$((LIMIT / 3))" python - <<'PY' || status=$?
import time
import torch
from gavision import autograd as ga
from data_synth import make_3d3d, make_absolute_pose

B, N = 1000, 100
p = make_3d3d(B, N, noise=0.01, seed=0)
q = make_absolute_pose(B, N, pixel_noise=1.0, seed=0)
try:
    import roma
except ImportError:
    roma = None
try:
    from kornia.geometry import solve_pnp_dlt
except ImportError:
    solve_pnp_dlt = None


def timed(fn, dev, reps=5):
    """Best of reps wall times (ms), synchronising around each call on CUDA."""
    fn()
    best = float("inf")
    for _ in range(reps):
        if dev == "cuda":
            torch.cuda.synchronize()
        t0 = time.perf_counter()
        fn()
        if dev == "cuda":
            torch.cuda.synchronize()
        best = min(best, time.perf_counter() - t0)
    return 1e3 * best


def loss(e):
    return e.rotor.components.sum() + e.translation.sum()


print(f"\n{'device':6s} {'dtype':8s} {'case':16s} {'fwd ms':>9s} {'fwd(grad) ms':>13s} "
      f"{'fwd+bwd ms':>11s} {'peer':>7s} {'peer f+b ms':>12s}")
for dev in ("cpu", "cuda"):
    for dt in (torch.float64, torch.float32):
        src, dst = (torch.as_tensor(x, dtype=dt, device=dev) for x in (p.src, p.dst))
        u, X = (torch.as_tensor(x, dtype=dt, device=dev) for x in (q.points2d, q.points3d))
        Kt = torch.as_tensor(q.K, dtype=dt, device=dev).expand(B, 3, 3)

        def rigid(grad, back):
            e = ga.estimate_rigid(src.detach().requires_grad_(grad), dst)
            if back:
                loss(e).backward()

        def pnp(grad, back):
            e = ga.estimate_absolute_pose(u.detach().requires_grad_(grad), X, q.K)
            if back:
                loss(e).backward()

        def roma_fb():
            r, t = roma.rigid_points_registration(src.detach().requires_grad_(True), dst)
            (r.sum() + t.sum()).backward()

        def kornia_fb():
            solve_pnp_dlt(X, u.detach().requires_grad_(True), Kt).sum().backward()

        rows = (("rigid", rigid, "roma", roma and roma_fb),
                ("pnp", pnp, "kornia", solve_pnp_dlt and kornia_fb))
        for name, f, peer, pf in rows:
            fw = timed(lambda: f(False, False), dev)
            fg = timed(lambda: f(True, False), dev)
            fb = timed(lambda: f(True, True), dev)
            pt = f"{timed(pf, dev):12.2f}" if pf else f"{'-':>12s}"
            print(f"{dev:6s} {str(dt)[6:]:8s} {name + f' {B}x{N}':16s} {fw:9.2f} {fg:13.2f} "
                  f"{fb:11.2f} {peer:>7s} {pt}")
PY
exit $status
