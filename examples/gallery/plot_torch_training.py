r"""
Training through the rigid fit: learned correspondence weights (torch)
======================================================================

A small MLP looks at each 3D-3D correspondence and outputs a weight in (0, 1); the
weighted least-squares rigid fit

.. math::

    (R, t) = \arg\min \sum_i w_i \left|\mathrm{dst}_i - (R\, \mathrm{src}_i \tilde R + t)\right|^2

is a layer of the network (:func:`gavision.autograd.estimate_rigid`), and the loss is the
pose error against the ground truth, ``|R − R_gt|²_F + |t − t_gt|²``, back-propagated
through the fit by the analytic derivative of Horn's top eigenvector (no unrolled
solver). The data are seeded synthetic problems with 40 % gross outliers, on which the
unweighted fit fails; the features are rigid-invariant (how well each correspondence
keeps its distances to the others). No RANSAC and no robust loss: the network learns to
down-weight the outliers. The model pieces come from ``examples/train_weights.py``.
"""

# %%
import sys
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import torch

from gavision import autograd as ga
from gavision.optim.implicit import rotor_to_matrix

try:
    HERE = Path(__file__).resolve().parent
except NameError:  # sphinx-gallery runs the script in its own folder, without __file__
    HERE = Path.cwd()
sys.path.insert(0, str(HERE.parent))  # examples/
from train_weights import WeightNet, _problems, pose_loss, rotation_errors  # noqa: E402

torch.manual_seed(0)
torch.set_num_threads(1)
net = WeightNet().double()
opt = torch.optim.Adam(net.parameters(), lr=1e-2)
history = []
for step in range(150):
    src, dst, feats, rotor, trans = _problems(48, 1 + step, 40)  # a fresh seeded batch
    est = ga.estimate_rigid(src, dst, net(feats))                # differentiable fit
    loss = pose_loss(est, rotor, trans)
    opt.zero_grad()
    loss.backward()
    opt.step()
    history.append(float(loss.detach()))
print(f"loss: first step {history[0]:.3f}, last step {history[-1]:.4f}")

# %%
# Held-out problems: uniform weights against learned weights.
src, dst, feats, rotor, trans = _problems(256, 10**6, 40)
with torch.no_grad():
    w = net(feats)
    uniform = ga.estimate_rigid(src, dst)
    learned = ga.estimate_rigid(src, dst, w)
err_u = np.degrees(rotation_errors(uniform, rotor))
err_l = np.degrees(rotation_errors(learned, rotor))
print(f"held-out median rotation error: uniform {np.median(err_u):.2f} deg, "
      f"learned {np.median(err_l):.3f} deg")

# which correspondences were outliers: those the true pose does not map onto dst
R_gt = rotor_to_matrix(rotor)
resid = (dst - (src @ R_gt.transpose(-1, -2) + trans[:, None, :])).norm(dim=-1)
outlier = (resid > 0.1).numpy()

fig, axes = plt.subplots(1, 3, figsize=(13, 3.6))
axes[0].semilogy(history)
axes[0].set_xlabel("step")
axes[0].set_ylabel("pose loss")
axes[0].set_title("training loss")
bins = np.linspace(0, 1, 41)
axes[1].hist(w.numpy()[~outlier], bins=bins, alpha=0.7, label="inliers")
axes[1].hist(w.numpy()[outlier], bins=bins, alpha=0.7, label="outliers")
axes[1].set_xlabel("learned weight")
axes[1].set_title("weights on held-out problems")
axes[1].legend()
b2 = np.logspace(-3, 2.5, 40)
axes[2].hist(err_u, bins=b2, alpha=0.7, label="uniform weights")
axes[2].hist(err_l, bins=b2, alpha=0.7, label="learned weights")
axes[2].set_xscale("log")
axes[2].set_xlabel("rotation error (deg)")
axes[2].set_title("held-out rotation error")
axes[2].legend()
fig.tight_layout()
plt.show()
