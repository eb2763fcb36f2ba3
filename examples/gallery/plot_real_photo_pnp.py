"""
Camera pose from a real photo: PnP + RANSAC with the inliers drawn
==================================================================

A textured box photographed alone (``box.png``) and in a cluttered scene
(``box_in_scene.png``), two of OpenCV's sample photos shipped in ``examples/data`` with
their licence. SIFT matches between the two (after Lowe's ratio test) pair a pixel of
the scene with a point of the box's front face, taken as the plane z = 0 in units of the
box image's pixels. No calibration exists for this photo, so the camera is nominal
(focal length = image width, centred principal point).

:func:`gavision.estimate_absolute_pose` with ``ransac=`` then solves for cam_from_world,
``x_cam = R X R~ + t``, with the P3P of Ding et al. inside MSAC with local optimisation
and a final Levenberg-Marquardt refinement; its ``inliers`` mask is what is drawn.
"""

# %%
# Matches
# -------
from pathlib import Path

import cv2
import matplotlib.pyplot as plt
import numpy as np

import gavision as gv

try:
    HERE = Path(__file__).resolve().parent
except NameError:  # sphinx-gallery runs the script in its own folder, without __file__
    HERE = Path.cwd()
DATA = HERE.parent / "data"
obj = cv2.imread(str(DATA / "box.png"), cv2.IMREAD_GRAYSCALE)
scene = cv2.imread(str(DATA / "box_in_scene.png"), cv2.IMREAD_GRAYSCALE)
sift = cv2.SIFT_create()
k1, d1 = sift.detectAndCompute(obj, None)
k2, d2 = sift.detectAndCompute(scene, None)
pairs = cv2.BFMatcher(cv2.NORM_L2).knnMatch(d1, d2, k=2)
good = [m for m, n in pairs if m.distance < 0.75 * n.distance]  # Lowe's ratio test
X = np.array([[*k1[m.queryIdx].pt, 0.0] for m in good])  # the box face: z = 0
u = np.array([k2[m.trainIdx].pt for m in good])
h, w = scene.shape
K = np.array([[w, 0.0, (w - 1) / 2], [0.0, w, (h - 1) / 2], [0.0, 0.0, 1.0]])
print(f"{len(good)} matches after the ratio test")

# %%
# Pose by RANSAC
# --------------
# A 3 px threshold on the reprojection error, seeded: the same call gives the same
# inliers on every run and every backend.
est = gv.estimate_absolute_pose(u, X, K, ransac=gv.RansacOptions(threshold=3.0, seed=0))
inl = np.asarray(est.inliers)
print(f"success {bool(est.success)}, status {gv.Status(int(est.status)).name}, "
      f"{int(est.num_inliers)}/{len(good)} inliers, "
      f"reprojection rmse {float(est.reprojection_rmse):.2f} px")
print("rotation vector (OpenCV's rvec):", np.round(est.rotor.as_rotvec(), 4))
print("translation:", np.round(est.translation, 1))

# %%
# The matches, inliers in green and outliers in red, and the box outline reprojected
# with the estimated pose (the outline is the face's four corners, not a detection).
camera = gv.Camera.from_matrix(K)
pose = gv.Pose(est.rotor, est.translation)
oh, ow = obj.shape
corners = np.array([[0, 0, 0], [ow, 0, 0], [ow, oh, 0], [0, oh, 0], [0, 0, 0]], float)
outline = np.asarray(camera.project(pose.apply(corners)))
reproj = np.asarray(camera.project(pose.apply(X)))

fig, axes = plt.subplots(1, 2, figsize=(11, 4.6), gridspec_kw={"width_ratios": [ow / oh, w / h]})
axes[0].imshow(obj, cmap="gray")
axes[0].set_title("box.png (the model: plane z = 0)")
axes[1].imshow(scene, cmap="gray")
axes[1].plot(u[~inl, 0], u[~inl, 1], "r.", ms=4, label=f"outliers ({(~inl).sum()})")
axes[1].plot(u[inl, 0], u[inl, 1], "g.", ms=6, label=f"inliers ({inl.sum()})")
axes[1].plot(outline[:, 0], outline[:, 1], "y-", lw=2, label="box face, reprojected")
axes[1].set_title("box_in_scene.png: PnP RANSAC")
axes[1].legend(loc="lower left", fontsize=8)
for ax in axes:
    ax.set_axis_off()
fig.tight_layout()

# %%
# Reprojection errors
# -------------------
# Inliers sit within the threshold by construction; the outliers (wrong matches) are
# spread over hundreds of pixels.
err = np.linalg.norm(reproj - u, axis=1)
fig, ax = plt.subplots(figsize=(6, 3.2))
bins = np.logspace(-2, 3, 40)
ax.hist(err[inl], bins=bins, color="g", alpha=0.7, label="inliers")
ax.hist(err[~inl], bins=bins, color="r", alpha=0.7, label="outliers")
ax.axvline(3.0, color="k", ls="--", label="threshold 3 px")
ax.set_xscale("log")
ax.set_xlabel("reprojection error (px)")
ax.set_ylabel("matches")
ax.legend()
fig.tight_layout()
plt.show()
