"""Learning per-correspondence weights through the differentiable rigid fit.

A small MLP looks at each 3D-3D correspondence and outputs a weight w_i in (0, 1); the
weighted least-squares rigid fit (Horn / Kabsch, :func:`gavision.autograd.estimate_rigid`)

    (R, t) = argmin sum_i w_i |dst_i - (R src_i R~ + t)|^2

is a layer of the network, and the training loss is the pose error against the ground
truth,

    L = |R - R_gt|_F^2 + |t - t_gt|^2      (rotation matrices of the rotors),

back-propagated through the fit by the analytic derivative of Horn's top eigenvector
(gavision.autograd's backward; the forward is the ordinary estimator). The data are
:func:`data_synth.make_3d3d` problems with 40 % gross outliers, on which the unweighted fit
fails. Each correspondence's features are rigid-invariant: the median and the mean, over
the other correspondences j, of | |src_i - src_j| - |dst_i - dst_j| | (an inlier keeps its
distances to the other inliers, an outlier does not), scaled by the problem's median
distance. No ransac and no robust loss: the network learns to down-weight the outliers.

Run:  python examples/train_weights.py --steps 300 --out train_weights.png
(a few hundred steps take well under a minute on a CPU). Prints the loss every 50 steps
and the held-out median rotation error with uniform and with learned weights.
"""

from __future__ import annotations

import argparse
from typing import Any

import numpy as np
import torch

from data_synth import make_3d3d
from gavision import autograd as ga
from gavision.optim.implicit import rotor_to_matrix


def features(src: torch.Tensor, dst: torch.Tensor) -> torch.Tensor:
    """(P, N, 2) rigid-invariant features of each correspondence (see the module docstring)."""
    da = torch.cdist(src, src)
    db = torch.cdist(dst, dst)
    scale = da.flatten(1).median(dim=1).values.clamp_min(1e-12)[:, None, None]
    dev = (da - db).abs() / scale
    return torch.stack([dev.median(dim=-1).values, dev.mean(dim=-1)], dim=-1)


class WeightNet(torch.nn.Module):
    """Per-correspondence MLP: features (..., 2) -> weight (...) in (0, 1)."""

    def __init__(self, hidden: int = 16):
        super().__init__()
        self.net = torch.nn.Sequential(
            torch.nn.Linear(2, hidden), torch.nn.Tanh(),
            torch.nn.Linear(hidden, hidden), torch.nn.Tanh(),
            torch.nn.Linear(hidden, 1),
        )

    def forward(self, f: torch.Tensor) -> torch.Tensor:
        return torch.sigmoid(self.net(f)[..., 0])


def pose_loss(est: Any, rotor: torch.Tensor, translation: torch.Tensor) -> torch.Tensor:
    dr = rotor_to_matrix(est.rotor.components) - rotor_to_matrix(rotor)
    dt = est.translation - translation
    return (dr * dr).sum((-1, -2)).mean() + (dt * dt).sum(-1).mean()


def rotation_errors(est: Any, rotor: torch.Tensor) -> np.ndarray:
    """Angles (rad) between estimated and true rotors."""
    d = (est.rotor.components.detach() * rotor).sum(-1).abs().clamp(max=1.0)
    return (2.0 * torch.arccos(d)).cpu().numpy()


def _problems(num: int, seed: int, num_points: int) -> tuple[torch.Tensor, ...]:
    p = make_3d3d(num, num_points, noise=0.01, outlier_ratio=0.4, seed=seed)
    src, dst = torch.as_tensor(p.src), torch.as_tensor(p.dst)
    return src, dst, features(src, dst), torch.as_tensor(p.rotor), torch.as_tensor(p.translation)


def main(steps: int = 300, batch: int = 64, num_points: int = 40, lr: float = 1e-2,
         out: str | None = "train_weights.png", seed: int = 0, verbose: bool = True) -> dict:
    """Train; returns ``{"loss": [...], "uniform_error": rad, "learned_error": rad}`` (median
    held-out rotation errors)."""
    torch.manual_seed(seed)
    net = WeightNet().double()
    opt = torch.optim.Adam(net.parameters(), lr=lr)
    history = []
    for step in range(steps):
        src, dst, f, rotor, trans = _problems(batch, seed + 1 + step, num_points)
        w = net(f)
        est = ga.estimate_rigid(src, dst, w)
        loss = pose_loss(est, rotor, trans)
        opt.zero_grad()
        loss.backward()
        opt.step()
        history.append(float(loss.detach()))
        if verbose and (step % 50 == 0 or step == steps - 1):
            print(f"step {step:4d}  loss {history[-1]:.4f}")
    src, dst, f, rotor, trans = _problems(256, 10**6 + seed, num_points)
    with torch.no_grad():
        uniform = ga.estimate_rigid(src, dst)
        learned = ga.estimate_rigid(src, dst, net(f))
    res = {
        "loss": history,
        "uniform_error": float(np.median(rotation_errors(uniform, rotor))),
        "learned_error": float(np.median(rotation_errors(learned, rotor))),
    }
    if verbose:
        print(f"held-out median rotation error: uniform weights {np.degrees(res['uniform_error']):.2f} deg, "
              f"learned weights {np.degrees(res['learned_error']):.2f} deg")
    if out:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(6, 4))
        ax.semilogy(history)
        ax.set_xlabel("step")
        ax.set_ylabel("pose loss |R - R_gt|^2 + |t - t_gt|^2")
        ax.set_title("learned correspondence weights, rigid fit, 40% outliers")
        fig.tight_layout()
        fig.savefig(out, dpi=100)
        plt.close(fig)
    return res


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--out", default="train_weights.png")
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    main(steps=a.steps, batch=a.batch, out=a.out, seed=a.seed)
