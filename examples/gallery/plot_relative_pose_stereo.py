"""
Relative pose of a calibrated stereo pair (chessboard photos)
=============================================================

OpenCV's stereo sample (``left*.jpg`` / ``right*.jpg`` in ``examples/data``, with their
licence): a fixed stereo rig photographing a 9 x 6 chessboard (25 mm squares) in 13
positions. The reference is OpenCV's full stereo calibration over all 13 pairs
(``cv2.stereoCalibrate``: intrinsics, distortion and the rig's ``R, T``, which maps
left-camera coordinates into the right camera's).

:func:`gavision.estimate_relative_pose` sees only **one** pair's corners and the two
cameras, and returns cam2_from_cam1, ``x2 = R x1 R~ + t`` with ``|t| = 1`` (the
baseline length is not observable from two views). It runs the five-point solver in a
seeded RANSAC, chooses among the solutions by cheirality, and refines the Sampson error
on the rotor x unit-sphere manifold.
"""

# %%
# Corners and the reference calibration
# -------------------------------------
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
PATTERN, SQUARE_MM = (9, 6), 25.0
board = np.zeros((PATTERN[0] * PATTERN[1], 3), np.float32)
board[:, :2] = np.mgrid[0 : PATTERN[0], 0 : PATTERN[1]].T.reshape(-1, 2) * SQUARE_MM
crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 30, 1e-3)


def corners(path):
    gray = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    ok, c = cv2.findChessboardCorners(gray, PATTERN)
    if not ok:
        return gray, None
    return gray, cv2.cornerSubPix(gray, c, (11, 11), (-1, -1), crit).reshape(-1, 2)


lefts, rights, names = [], [], []
for left in sorted(DATA.glob("left*.jpg")):
    right = DATA / left.name.replace("left", "right")
    (gl, cl), (gr, cr) = corners(left), corners(right)
    if cl is not None and cr is not None:
        lefts.append(cl)
        rights.append(cr)
        names.append(left.stem[4:])
size = gl.shape[::-1]
obj = [board] * len(names)
_, K1, d1, _, _ = cv2.calibrateCamera(obj, lefts, size, None, None)
_, K2, d2, _, _ = cv2.calibrateCamera(obj, rights, size, None, None)
rms, K1, d1, K2, d2, R_ref, T_ref, _, _ = cv2.stereoCalibrate(
    obj, lefts, rights, K1, d1, K2, d2, size, flags=cv2.CALIB_FIX_INTRINSIC)
print(f"{len(names)} pairs; stereo calibration rms {rms:.2f} px, "
      f"baseline {np.linalg.norm(T_ref):.1f} mm")

# %%
# One pair, gavision against the reference
# ----------------------------------------
# The cameras carry OpenCV's distortion model, so the raw corner pixels go in as they are.
cam1 = gv.Camera.from_matrix(K1, d1.ravel(), width=size[0], height=size[1])
cam2 = gv.Camera.from_matrix(K2, d2.ravel(), width=size[0], height=size[1])
t_ref = T_ref.ravel() / np.linalg.norm(T_ref)
R_ref_rotor = gv.Rotor.from_matrix(R_ref)
rows = []
for name, cl, cr in zip(names, lefts, rights):
    est = gv.estimate_relative_pose(cl.astype(float), cr.astype(float), cam1, cam2,
                                    ransac=gv.RansacOptions(threshold=1.0, seed=0))
    rot_err = np.degrees(float((R_ref_rotor.inv() * est.rotor).magnitude()))
    t_err = np.degrees(np.arccos(np.clip(np.dot(np.asarray(est.translation), t_ref), -1, 1)))
    status = gv.Status(int(est.status)).name
    rows.append((name, bool(est.success), int(est.num_inliers), rot_err, t_err))
    print(f"pair {name}: {status:>14}, {int(est.num_inliers)}/54 inliers, "
          f"rotation error {rot_err:.2f} deg, baseline direction error {t_err:.2f} deg")

# %%
# Epipolar lines of the first pair
# --------------------------------
# Both photos undistorted with the calibration, so that the estimated essential matrix
# E = [t]x R gives straight epipolar lines F = K2^-T E K1^-1: every corner of the left
# photo has its line in the right photo, and the right corner lies on it.
est = gv.estimate_relative_pose(lefts[0].astype(float), rights[0].astype(float), cam1, cam2,
                                ransac=gv.RansacOptions(threshold=1.0, seed=0))
E = np.asarray(est.essential_matrix)
F = np.linalg.inv(K2).T @ E @ np.linalg.inv(K1)
img_l = cv2.undistort(cv2.imread(str(DATA / f"left{names[0]}.jpg"), 0), K1, d1)
img_r = cv2.undistort(cv2.imread(str(DATA / f"right{names[0]}.jpg"), 0), K2, d2)
ul = cv2.undistortPoints(lefts[0].reshape(-1, 1, 2), K1, d1, P=K1).reshape(-1, 2)
ur = cv2.undistortPoints(rights[0].reshape(-1, 1, 2), K2, d2, P=K2).reshape(-1, 2)
lines = np.c_[ul, np.ones(len(ul))] @ F.T  # a x + b y + c = 0 in the right photo
dist = np.abs(np.sum(lines * np.c_[ur, np.ones(len(ur))], axis=1)) / np.hypot(
    lines[:, 0], lines[:, 1])
print(f"distance of the right corners to their epipolar lines: median {np.median(dist):.2f} "
      f"px, max {dist.max():.2f} px")

fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
axes[0].imshow(img_l, cmap="gray")
axes[0].plot(ul[::6, 0], ul[::6, 1], "o", mfc="none", mec="y", ms=6)
axes[0].set_title(f"left{names[0]} (undistorted): every 6th corner")
axes[1].imshow(img_r, cmap="gray")
xs = np.array([0, size[0] - 1], float)
for a, b, c in lines[::6]:
    axes[1].plot(xs, -(a * xs + c) / b, "-", lw=0.8, color="c")
axes[1].plot(ur[::6, 0], ur[::6, 1], "o", mfc="none", mec="y", ms=6)
axes[1].set_xlim(0, size[0] - 1)
axes[1].set_ylim(size[1] - 1, 0)
axes[1].set_title("right: epipolar lines of those corners under E")
for ax in axes:
    ax.set_axis_off()
fig.tight_layout()

# %%
# Errors over all pairs: each pair alone (one planar board, 54 corners) recovers the
# rig's rotation and baseline direction that the full calibration found from all 13.
# A pair whose status is not OK is drawn hatched: the estimator flags it rather than
# reporting it as a success.
fig, ax = plt.subplots(figsize=(7, 3.2))
idx = np.arange(len(rows))
hatch = ["" if r[1] else "//" for r in rows]
ax.bar(idx - 0.2, [r[3] for r in rows], 0.4, label="rotation error (deg)", hatch=hatch)
ax.bar(idx + 0.2, [r[4] for r in rows], 0.4, label="baseline direction error (deg)",
       hatch=hatch)
ax.set_xticks(idx, [r[0] for r in rows])
ax.set_xlabel("pair")
ax.legend()
fig.tight_layout()
plt.show()
