"""
Homography between two real photos: graf1 -> graf3 with the warped overlay
==========================================================================

The "graffiti" pair of the Oxford affine-covariant-regions data (as shipped in OpenCV's
sample data, ``benchmarks/data/graf`` with its licence): a planar wall seen from two
viewpoints about 40 degrees apart, with the ground-truth homography ``H1to3p.xml``.

:func:`gavision.estimate_homography` solves ``x3 ~ H x1`` from SIFT matches, with a seeded
RANSAC (normalised four-point DLT inside MSAC with local optimisation) and a final
refinement of the symmetric transfer error on the inliers. The figure warps graf1 into
graf3's view with the estimate and blends the two: where H is right, the painting lines
up.
"""

# %%
# SIFT matches on a downscaled pair
# ---------------------------------
from pathlib import Path

import cv2
import matplotlib.pyplot as plt
import numpy as np

import gavision as gv

try:
    HERE = Path(__file__).resolve().parent
except NameError:  # sphinx-gallery runs the script in its own folder, without __file__
    HERE = Path.cwd()
DATA = HERE.parents[1] / "benchmarks" / "data" / "graf"
scale = 0.5  # half resolution keeps SIFT fast; H is rescaled below
img1 = cv2.imread(str(DATA / "graf1.png"), cv2.IMREAD_GRAYSCALE)
img3 = cv2.imread(str(DATA / "graf3.png"), cv2.IMREAD_GRAYSCALE)
small1 = cv2.resize(img1, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
small3 = cv2.resize(img3, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
sift = cv2.SIFT_create(nfeatures=2000)
k1, d1 = sift.detectAndCompute(small1, None)
k3, d3 = sift.detectAndCompute(small3, None)
pairs = cv2.BFMatcher(cv2.NORM_L2).knnMatch(d1, d3, k=2)
good = [m for m, n in pairs if m.distance < 0.8 * n.distance]
x1 = np.array([k1[m.queryIdx].pt for m in good]) / scale  # full-resolution pixels
x3 = np.array([k3[m.trainIdx].pt for m in good]) / scale
print(f"{len(good)} matches after the ratio test")

# %%
# Homography by RANSAC, against the ground truth
# ----------------------------------------------
est = gv.estimate_homography(x1, x3, ransac=gv.RansacOptions(threshold=3.0, seed=0))
H = np.asarray(est.matrix) / float(est.matrix[2, 2])
fs = cv2.FileStorage(str(DATA / "H1to3p.xml"), cv2.FILE_STORAGE_READ)
H_true = fs.getNode("H13").mat()
fs.release()


def transfer(Hm, pts):
    q = np.c_[pts, np.ones(len(pts))] @ Hm.T
    return q[:, :2] / q[:, 2:]


h, w = img1.shape
grid = np.stack(np.meshgrid(np.linspace(0, w - 1, 20), np.linspace(0, h - 1, 16)), -1)
grid = grid.reshape(-1, 2)
gt_err = np.linalg.norm(transfer(H, grid) - transfer(H_true, grid), axis=1)
inl = np.asarray(est.inliers)
print(f"success {bool(est.success)}, {int(est.num_inliers)}/{len(good)} inliers")
print(f"transfer error against H1to3p over the image: median {np.median(gt_err):.2f} px, "
      f"max {gt_err.max():.2f} px")

# %%
# The warped overlay: graf1 warped by H into graf3's frame (magenta) over graf3 (green).
# Grey where they agree: over the whole wall. The coloured fringes at the bottom are the
# parts of graf1 that are not on the wall's plane, which no homography can map.
warped = cv2.warpPerspective(img1, H, (img3.shape[1], img3.shape[0]))
mask = cv2.warpPerspective(np.ones_like(img1), H, (img3.shape[1], img3.shape[0])) > 0
overlay = np.dstack([warped, img3, warped]).astype(float) / 255
overlay[~mask] = np.dstack([img3, img3, img3])[~mask] / 255 * 0.5

fig, axes = plt.subplots(1, 3, figsize=(13, 3.9))
axes[0].imshow(img1, cmap="gray")
axes[0].plot(x1[inl, 0], x1[inl, 1], "g.", ms=2)
axes[0].plot(x1[~inl, 0], x1[~inl, 1], "r.", ms=2)
axes[0].set_title("graf1: inliers green, outliers red")
axes[1].imshow(img3, cmap="gray")
axes[1].plot(x3[inl, 0], x3[inl, 1], "g.", ms=2)
axes[1].plot(x3[~inl, 0], x3[~inl, 1], "r.", ms=2)
frame = transfer(H, np.array([[0, 0], [w, 0], [w, h], [0, h], [0, 0]], float))
axes[1].plot(frame[:, 0], frame[:, 1], "y-", lw=1.5)
axes[1].set_xlim(0, img3.shape[1] - 1)
axes[1].set_ylim(img3.shape[0] - 1, 0)
axes[1].set_title("graf3 with graf1's frame under H")
axes[2].imshow(overlay)
axes[2].set_title("warp(graf1, H) (magenta) over graf3 (green)")
for ax in axes:
    ax.set_axis_off()
fig.tight_layout()

# %%
# Where the estimate and the ground truth differ, over graf1's image grid.
fig, ax = plt.subplots(figsize=(5.5, 3.8))
sc = ax.scatter(grid[:, 0], grid[:, 1], c=gt_err, cmap="viridis", s=18)
ax.invert_yaxis()
ax.set_aspect("equal")
ax.set_title("|H x - H_true x| over graf1 (px)")
fig.colorbar(sc, ax=ax)
fig.tight_layout()
plt.show()
