#!/usr/bin/env bash
# GPU check of the torch backend and the differentiable estimators (gavision.autograd).
# Run from the repository root on a machine with CUDA (nothing is installed; torch, numpy,
# scipy, pytest and hypothesis must be importable):
#   bash scripts/gpu_check.sh            (GPU_CHECK_TIMEOUT=seconds, default 420)
# 1. the torch tests (gavision.autograd, and every backend-parametrised test's torch case)
#    with GAVISION_TEST_DEVICE=cuda;
# 2. a timing table: batched rigid and PnP, forward and forward+backward, CPU vs CUDA.
# Exits 2 at once, with a message, when torch has no CUDA device.
set -uo pipefail
LIMIT="${GPU_CHECK_TIMEOUT:-420}"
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
status=0
GAVISION_TEST_DEVICE=cuda timeout "$((LIMIT * 2 / 3))" python -m pytest -q -x -p no:cacheprovider \
    tests/test_autograd.py || status=$?
GAVISION_TEST_DEVICE=cuda timeout "$((LIMIT / 6))" python -m pytest -q -p no:cacheprovider \
    tests/test_registration.py tests/test_absolute_pose.py -k torch || status=$?
timeout "$((LIMIT / 6))" python - <<'PY' || status=$?
import time
import torch
from gavision import autograd as ga
from data_synth import make_3d3d, make_absolute_pose

p = make_3d3d(1000, 100, noise=0.01, seed=0)
q = make_absolute_pose(1000, 100, pixel_noise=1.0, seed=0)


def timed(fn, dev, reps=3):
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


print(f"{'device':6s} {'dtype':8s} {'case':22s} {'forward ms':>11s} {'fwd+bwd ms':>11s}")
for dev in ("cpu", "cuda"):
    for dt in (torch.float64, torch.float32):
        src, dst = (torch.as_tensor(x, dtype=dt, device=dev) for x in (p.src, p.dst))
        u, X = (torch.as_tensor(x, dtype=dt, device=dev) for x in (q.points2d, q.points3d))

        def rigid(grad):
            a = src.detach().requires_grad_(grad)
            e = ga.estimate_rigid(a, dst)
            if grad:
                (e.rotor.components.sum() + e.translation.sum()).backward()

        def pnp(grad):
            uu = u.detach().requires_grad_(grad)
            e = ga.estimate_absolute_pose(uu, X, q.K)
            if grad:
                (e.rotor.components.sum() + e.translation.sum()).backward()

        for name, f in (("rigid 1000x100", rigid), ("pnp 1000x100", pnp)):
            fw, fb = timed(lambda: f(False), dev), timed(lambda: f(True), dev)
            print(f"{dev:6s} {str(dt)[6:]:8s} {name:22s} {fw:11.2f} {fb:11.2f}")
PY
exit $status
