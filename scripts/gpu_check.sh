#!/usr/bin/env bash
# GPU check for the torch backend, for a session that is lent a device machine:
#   run it there from the repository root (it installs the project first).
# 1. every backend-parametrised test with torch tensors on CUDA;
# 2. a short batched timing of the estimators on CUDA against the CPU.
set -euo pipefail
python -m pip install -q -e ".[dev]" || python -m pip install -q -e . pytest hypothesis scipy
python -c "import torch; assert torch.cuda.is_available(); print(torch.cuda.get_device_name())"
GAVISION_TEST_DEVICE=cuda python -m pytest -q -x tests -k "torch" -p no:cacheprovider
python - <<'PY'
import time, torch, gavision as gv
from data_synth import make_3d3d, make_absolute_pose
p = make_3d3d(10000, 100, noise=0.01, seed=0)
q = make_absolute_pose(1000, 100, pixel_noise=1.0, seed=0)
for dev in ("cpu", "cuda"):
    src, dst = (torch.as_tensor(x, device=dev) for x in (p.src, p.dst))
    u, X = (torch.as_tensor(x, device=dev) for x in (q.points2d, q.points3d))
    for name, f in (("rigid 1e4x100", lambda: gv.estimate_rigid(src, dst)),
                    ("pnp 1e3x100", lambda: gv.estimate_absolute_pose(u, X, q.K))):
        f(); torch.cuda.synchronize()
        t0 = time.perf_counter(); r = f(); torch.cuda.synchronize()
        print(f"{dev:5s} {name:14s} {1e3 * (time.perf_counter() - t0):8.2f} ms "
              f"success {float(r.success.float().mean()):.3f}")
PY
