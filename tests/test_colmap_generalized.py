"""gv.colmap's generalized absolute-pose front end honours pycolmap's
AbsolutePoseRefinementOptions (max_num_iterations, loss_function_scale, refinement off with
max_num_iterations = 0; refine_focal_length / refine_extra_params refused), against
pycolmap's estimate_and_refine_generalized_absolute_pose on the same data."""

from __future__ import annotations

import numpy as np
import pytest

import gavision as gv
from gavision.errors import OptionError

from test_generalized import _rig, _scene

pycolmap = pytest.importorskip("pycolmap")


def _setup(seed=21, outliers=0.2):
    rng = np.random.default_rng(seed)
    rig = _rig(rng)
    u, idx, X, R, t = _scene(rng, rig, 200, noise=1.0, outliers=outliers)
    Rj, tj = rig._matrices()
    cams = [pycolmap.Camera(model="PINHOLE", width=640, height=480, params=[600, 600, 320, 240]) for _ in range(4)]
    cfr = [pycolmap.Rigid3d(pycolmap.Rotation3d(Rj[j]), tj[j]) for j in range(4)]
    opts = pycolmap.RANSACOptions()
    opts.max_error = 4.0
    opts.random_seed = 0  # pycolmap's default -1 draws a fresh seed every call
    return rig, u, idx, X, R, t, cams, cfr, opts


def _pose(d):
    p = d["rig_from_world"]
    return np.asarray(p.rotation.matrix()), np.asarray(p.translation)


def _close(a, b, tol):
    return np.abs(a[0] - b[0]).max() < tol and np.abs(a[1] - b[1]).max() < tol


@pytest.mark.parametrize("scale,tol", [(0.3, 1e-2), (1.0, 5e-3), (1e6, 1e-6)])
def test_refinement_loss_scale_matches_pycolmap(scale, tol):
    """The refined pose is the Cauchy(scale) optimum over the RANSAC inliers, as pycolmap's
    (both searches find the same inliers here: the outliers are far off). At l2 (scale
    1e6) the two agree to 3e-8; at Cauchy scales to ~4e-3 in t (of 5e-3 error to the truth):
    gavision's LM applies the loss to each pixel component, Ceres (COLMAP) to the squared
    pixel error of each point (one residual block) -- a known departure, bounded here."""
    rig, u, idx, X, R, t, cams, cfr, opts = _setup()
    ro = pycolmap.AbsolutePoseRefinementOptions()
    ro.loss_function_scale = scale
    ro.gradient_tolerance = 1e-12  # pycolmap to convergence (gavision ignores the key)
    ref = pycolmap.estimate_and_refine_generalized_absolute_pose(u, X, idx.tolist(), cfr, cams, opts, ro)
    mine = gv.colmap.estimate_and_refine_generalized_absolute_pose(u, X, idx, cfr, cams, opts,
                                                                   {"loss_function_scale": scale})
    assert np.array_equal(mine["inlier_mask"], ref["inlier_mask"])
    assert _close(_pose(mine), _pose(ref), tol), (_pose(mine), _pose(ref))
    assert np.abs(_pose(mine)[1] - t).max() < 0.02
    # the option is honoured: another scale gives another optimum
    other = gv.colmap.estimate_and_refine_generalized_absolute_pose(
        u, X, idx, cfr, cams, opts, {"loss_function_scale": 0.05 if scale > 0.1 else 1e6})
    assert not _close(_pose(other), _pose(mine), 1e-6)


def test_refinement_iterations_and_off():
    rig, u, idx, X, R, t, cams, cfr, opts = _setup(22)
    unrefined = gv.colmap.estimate_generalized_absolute_pose(u, X, idx, cfr, cams, opts)
    off = gv.colmap.estimate_and_refine_generalized_absolute_pose(u, X, idx, cfr, cams, opts,
                                                                  {"max_num_iterations": 0})
    assert _close(_pose(off), _pose(unrefined), 1e-12)
    assert np.array_equal(off["inlier_mask"], unrefined["inlier_mask"])
    ro = pycolmap.AbsolutePoseRefinementOptions()
    ro.max_num_iterations = 0
    ref_off = pycolmap.estimate_and_refine_generalized_absolute_pose(u, X, idx.tolist(), cfr, cams, opts, ro)
    ref_un = pycolmap.estimate_generalized_absolute_pose(u, X, idx.tolist(), cfr, cams, opts)
    assert _close(_pose(ref_off), _pose(ref_un), 1e-9)  # pycolmap's meaning of 0 iterations
    one = gv.colmap.estimate_and_refine_generalized_absolute_pose(u, X, idx, cfr, cams, opts,
                                                                  {"max_num_iterations": 1})
    full = gv.colmap.estimate_and_refine_generalized_absolute_pose(u, X, idx, cfr, cams, opts)
    direct = gv.estimate_generalized_absolute_pose(u, idx, X, rig, ransac=gv.colmap._ransac_options(opts, "o", 12.0),
                                                   loss="cauchy", loss_scale=1.0, max_iterations=1)
    assert _close(_pose(one), (np.asarray(direct.rotor.as_matrix()), np.asarray(direct.translation)), 1e-12)
    assert not _close(_pose(one), _pose(full), 1e-9)
    for d in (unrefined, off, one, full):  # all near the truth
        Rm, tm = _pose(d)
        assert np.abs(Rm - R).max() < 0.01 and np.abs(tm - t).max() < 0.05


def test_refinement_options_refused():
    rig, u, idx, X, R, t, cams, cfr, opts = _setup(23)
    f = gv.colmap.estimate_and_refine_generalized_absolute_pose
    for bad in ({"refine_focal_length": True}, {"refine_extra_params": True}, {"max_num_iterations": -1},
                {"loss_function_scale": 0.0}, {"max_num_iteration": 5}):
        with pytest.raises(OptionError):
            f(u, X, idx, cfr, cams, opts, bad)
