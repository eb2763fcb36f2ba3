"""examples/opencv_swap.py, run as OpenCV wrote it and with its one solver import swapped
for ``import gavision.cv as cv2``; the outputs agree within these documented tolerances:

* solvePnP per view: rotation within 1e-6 rad, translation within 1e-6 relative, and
  gavision's reprojection RMS never above OpenCV's (+1e-5 px, float32 pixels);
* solvePnPRansac on noisy matches (0.5 px noise, 12 of 54 wrong): both succeed on every
  view; inlier sets differ by at most 2 points; both poses within 2e-2 rad of the clean
  least-squares pose of that view, gavision's at most 2e-3 rad farther than OpenCV's;
* findHomography on ORB matches (box.png -> box_in_scene.png, 400 matches, ~55 right):
  the box's corners mapped by the two H within 10 px (3 % of the box); inlier counts
  within 20 %; on OpenCV's consensus set gavision's median transfer error at most 0.5 px
  above OpenCV's;
* findEssentialMat -> recoverPose (200 points, 20 % wrong): the same output types; the
  rotation within 1 deg and the translation direction within 3 deg of the truth for
  gavision (OpenCV's own error is reported alongside, not bounded: its 5-point RANSAC
  polish differs).
"""

from __future__ import annotations

import pathlib

import numpy as np
import pytest

cv2 = pytest.importorskip("cv2")

SCRIPT = pathlib.Path(__file__).resolve().parents[1] / "examples" / "opencv_swap.py"
SOLVER_LINE = "import cv2  # solver"


def _run(swap: bool) -> dict:
    src = SCRIPT.read_text()
    assert src.count(SOLVER_LINE) == 1
    if swap:
        src = src.replace(SOLVER_LINE, "import gavision.cv as cv2")
    ns: dict = {"__name__": "opencv_swap_test", "__file__": str(SCRIPT)}
    exec(compile(src, f"<opencv_swap swap={swap}>", "exec"), ns)
    assert (ns["cv2"].__name__ == "gavision.cv") is swap
    return ns["run"]()


@pytest.fixture(scope="module")
def runs():
    return _run(False), _run(True)


def _angle(r1, r2) -> float:
    R1 = cv2.Rodrigues(np.asarray(r1, float))[0] if np.size(r1) == 3 else np.asarray(r1)
    R2 = cv2.Rodrigues(np.asarray(r2, float))[0] if np.size(r2) == 3 else np.asarray(r2)
    return float(np.linalg.norm(cv2.Rodrigues(R1.T @ R2)[0]))


def test_only_the_solver_import_changes():
    src = SCRIPT.read_text()
    swapped = src.replace(SOLVER_LINE, "import gavision.cv as cv2")
    diff = [(a, b) for a, b in zip(src.splitlines(), swapped.splitlines()) if a != b]
    assert diff == [(SOLVER_LINE, "import gavision.cv as cv2")]


def test_calibration_is_opencvs_in_both(runs):
    ref, ours = runs
    np.testing.assert_allclose(ours["calibration"]["K"], ref["calibration"]["K"], rtol=1e-12)


def test_pnp_per_view(runs):
    ref, ours = runs
    assert len(ref["pnp"]) == len(ours["pnp"]) == 13
    for a, b in zip(ref["pnp"], ours["pnp"]):
        assert a["ok"] and b["ok"]
        assert b["rvec"].shape == a["rvec"].shape == (3, 1) and b["rvec"].dtype == a["rvec"].dtype
        assert _angle(a["rvec"], b["rvec"]) < 1e-6
        assert np.linalg.norm(a["tvec"] - b["tvec"]) < 1e-6 * np.linalg.norm(a["tvec"])
        assert b["rms_px"] <= a["rms_px"] + 1e-5  # float32 pixels (objp is float32)


def test_ransac_on_noisy_matches(runs):
    ref, ours = runs
    for a, b, clean in zip(ref["ransac"], ours["ransac"], ours["pnp"]):
        assert a["ok"] and b["ok"]
        assert b["inliers"].dtype == a["inliers"].dtype
        assert len(set(a["inliers"]) ^ set(b["inliers"])) <= 2
        ea, eb = _angle(a["rvec"], clean["rvec"]), _angle(b["rvec"], clean["rvec"])
        assert ea < 2e-2 and eb < 2e-2 and eb <= ea + 2e-3


def test_homography_on_orb_matches(runs):
    ref, ours = runs
    a, b = ref["homography"], ours["homography"]
    assert b["H"].shape == a["H"].shape == (3, 3) and b["H"].dtype == a["H"].dtype
    assert b["mask"].shape == a["mask"].shape and b["mask"].dtype == a["mask"].dtype
    assert abs(b["H"][2, 2] - 1.0) < 1e-12
    assert np.abs(a["box_in_scene"] - b["box_in_scene"]).max() < 10.0  # 3 % of the box
    na, nb = int(a["mask"].sum()), int(b["mask"].sum())
    assert abs(na - nb) <= 0.2 * na
    # on OpenCV's own consensus set, gavision's H transfers at most 0.5 px worse (median)
    src, dst = a["points"]
    keep = a["mask"].ravel() > 0

    def transfer(H):
        q = np.concatenate([src[keep], np.ones((keep.sum(), 1))], 1) @ H.T
        return np.median(np.linalg.norm(q[:, :2] / q[:, 2:] - dst[keep], axis=1))

    assert transfer(b["H"]) <= transfer(a["H"]) + 0.5


def test_essential_and_recover_pose(runs):
    ref, ours = runs
    a, b = ref["two_view"], ours["two_view"]
    for k in ("E", "mask", "R", "t"):
        assert b[k].shape == a[k].shape and b[k].dtype == a[k].dtype, k
    assert abs(np.linalg.norm(b["E"]) - 1.0) < 1e-9
    assert _angle(b["R"], b["R_true"]) < np.radians(1.0)
    cos = float(b["t"].ravel() @ b["t_true"])
    assert np.degrees(np.arccos(min(1.0, cos))) < 3.0
    assert b["n_front"] >= 0.8 * (200 - 40)
    # a wrong match can fall within 1 px of its epipolar line, rarely
    assert len(set(np.flatnonzero(b["mask"].ravel())) & set(b["bad"])) <= 4
