"""gv.colmap's generalized absolute-pose front end honours pycolmap's
AbsolutePoseRefinementOptions (max_num_iterations, loss_function_scale, refinement off with
max_num_iterations = 0; refine_focal_length / refine_extra_params refused), against
pycolmap's estimate_and_refine_generalized_absolute_pose on the same data."""

from __future__ import annotations

import numpy as np
import pytest

import gavision as gv
from gavision.errors import OptionError
from gavision.kernels.rotvec import rotvec_to_matrix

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


def _cauchy_cost(rig, u, idx, X, mask, pose, c):
    """sum_i c^2 log(1 + |e_i|^2 / c^2) over the masked points (Ceres' CauchyLoss(c) on each
    point's two-row residual block, times 2)."""
    Rj, tj = rig._matrices()
    xr = X[mask] @ pose[0].T + pose[1]
    xc = np.einsum("nij,nj->ni", Rj[idx[mask]], xr) + tj[idx[mask]]
    e = xc[:, :2] / xc[:, 2:] * 600 + [320, 240] - u[mask]
    return float(np.sum(c * c * np.log1p((e * e).sum(-1) / (c * c))))


@pytest.mark.parametrize("scale,tol", [(0.3, 1e-4), (1.0, 1e-4), (1e6, 1e-6)])
def test_refinement_loss_scale_matches_pycolmap(scale, tol):
    """The refined pose is the Cauchy(scale) optimum over the RANSAC inliers, as pycolmap's
    (both searches find the same inliers here: the outliers are far off). The loss acts on
    each point's squared pixel error, as Ceres' on COLMAP's two-row residual block: the poses
    agree to 8e-8 at l2 and to 4e-5 in t at Cauchy scales, where Ceres stops on its
    function tolerance (1e-6, not an option of pycolmap) and gavision's per-point Cauchy cost
    is the lower one. (The loss on each pixel component was 4e-3 off in t at scale 1 px.)"""
    rig, u, idx, X, R, t, cams, cfr, opts = _setup()
    ro = pycolmap.AbsolutePoseRefinementOptions()
    ro.loss_function_scale = scale
    ro.gradient_tolerance = 1e-12  # pycolmap to convergence (gavision ignores the key)
    ref = pycolmap.estimate_and_refine_generalized_absolute_pose(u, X, idx.tolist(), cfr, cams, opts, ro)
    mine = gv.colmap.estimate_and_refine_generalized_absolute_pose(u, X, idx, cfr, cams, opts,
                                                                   {"loss_function_scale": scale})
    assert np.array_equal(mine["inlier_mask"], ref["inlier_mask"])
    assert _close(_pose(mine), _pose(ref), tol), (_pose(mine), _pose(ref))
    if scale < 1e3:
        m = mine["inlier_mask"]
        c_mine, c_ref = (_cauchy_cost(rig, u, idx, X, m, _pose(d), scale) for d in (mine, ref))
        assert c_mine <= c_ref * (1 + 1e-12)
    assert np.abs(_pose(mine)[1] - t).max() < 0.02
    # the option is honoured: another scale gives another optimum
    other = gv.colmap.estimate_and_refine_generalized_absolute_pose(
        u, X, idx, cfr, cams, opts, {"loss_function_scale": 0.05 if scale > 0.1 else 1e6})
    assert not _close(_pose(other), _pose(mine), 1e-6)


def _per_component_cauchy(rig, u, idx, X, mask, scale, R0, t0):
    """The Cauchy(scale) fit with the loss on each pixel component (scipy's least_squares
    robustifies each residual): the semantics that differ from pycolmap's."""
    from scipy.optimize import least_squares

    Rj, tj = rig._matrices()
    u, idx, X = u[mask], idx[mask], X[mask]

    def res(p):
        xr = X @ (rotvec_to_matrix(p[:3]) @ R0).T + (t0 + p[3:])
        xc = np.einsum("nij,nj->ni", Rj[idx], xr) + tj[idx]
        return (xc[:, :2] / xc[:, 2:] * 600 + [320, 240] - u).ravel()

    p = least_squares(res, np.zeros(6), loss="cauchy", f_scale=scale, xtol=1e-15, ftol=1e-15, gtol=1e-15).x
    return rotvec_to_matrix(p[:3]) @ R0, t0 + p[3:]


@pytest.mark.parametrize("scale", [0.5, 1.0])
def test_cauchy_per_point_matches_pycolmap_with_near_outliers(scale):
    """Outliers to the loss that RANSAC keeps (a 40 px threshold: every point is an inlier
    of both searches), 40 of 200 points off by 2-6 px in one pixel component: there the
    loss on each point's squared error (Ceres / pycolmap) and the loss on each component
    give poses more than 1e-3 apart; gavision's agrees with pycolmap's to
    1e-4 (Ceres' early stop), with a per-point Cauchy cost no higher than pycolmap's."""
    rig, u, idx, X, R, t, cams, cfr, opts = _setup(seed=5, outliers=0.0)
    opts.max_error = 40.0  # every point is a RANSAC inlier for both: the same refinement set
    rng = np.random.default_rng(3)
    near = np.arange(40, 80)
    u = u.copy()
    u[near, rng.integers(0, 2, len(near))] += rng.choice([-1, 1], len(near)) * rng.uniform(2.0, 6.0, len(near))
    ro = pycolmap.AbsolutePoseRefinementOptions()
    ro.loss_function_scale = scale
    ro.gradient_tolerance = 1e-12
    ro.max_num_iterations = 200
    ref = pycolmap.estimate_and_refine_generalized_absolute_pose(u, X, idx.tolist(), cfr, cams, opts, ro)
    mine = gv.colmap.estimate_and_refine_generalized_absolute_pose(
        u, X, idx, cfr, cams, opts, {"loss_function_scale": scale, "max_num_iterations": 200})
    assert np.array_equal(mine["inlier_mask"], ref["inlier_mask"])
    assert mine["inlier_mask"].all()
    assert _close(_pose(mine), _pose(ref), 1e-4), (_pose(mine), _pose(ref))
    m = mine["inlier_mask"]
    c_mine, c_ref = (_cauchy_cost(rig, u, idx, X, m, _pose(d), scale) for d in (mine, ref))
    assert c_mine <= c_ref * (1 + 1e-12)
    # the problem tells the two semantics apart
    comp = _per_component_cauchy(rig, u, idx, X, m, scale, *_pose(mine))
    assert not _close(comp, _pose(ref), 1e-3)
    assert _cauchy_cost(rig, u, idx, X, m, comp, scale) > c_ref


def test_reference_lm_block_loss():
    """generalized._lm with block=2 gives both rows of a point the weight of the point's
    squared norm, rho'(s) = 1 / (1 + s / c^2), s = r_2k^2 + r_2k+1^2; block=1 weighs each
    row by its own square; at l2 the two are one fit; with Cauchy each converges to a
    stationary point of its own robust cost (steps accepted on sum rho, not on the IRLS
    surrogate sum rho'(s) s, which stalled the block=2 fit at its start)."""
    from gavision.generalized import _lm

    rng = np.random.default_rng(0)
    A = rng.normal(size=(1, 40, 2))
    y = rng.normal(size=(1, 40)) + np.where(np.arange(40) % 5 == 0, 6.0, 0.0)

    def rj(state):
        return (A[0] @ state[0][0] - y[0])[None], A

    def upd(state, d):
        return (state[0] + d,)

    start = (np.array([[0.3, -0.2]]),)
    (xl1,), *_ = _lm(rj, upd, start, np.ones((1, 40)), "l2", 1.0, 100, 2, block=1)
    (xl2,), *_ = _lm(rj, upd, start, np.ones((1, 40)), "l2", 1.0, 100, 2, block=2)
    assert np.allclose(xl1, xl2, atol=1e-12)
    for block in (1, 2):
        (x,), r, _, w, _, _ = _lm(rj, upd, start, np.ones((1, 40)), "cauchy", 0.5, 0, 2, block=block)
        s = r[0] ** 2 if block == 1 else np.repeat((r[0] ** 2).reshape(-1, 2).sum(-1), 2)
        assert np.allclose(w[0], 1.0 / (1.0 + s / 0.25), rtol=1e-14)
    assert not np.allclose(1.0 / (1.0 + r[0] ** 2 / 0.25), w[0], rtol=1e-3)
    # to convergence each is a stationary point of its own robust cost sum rho(s),
    # rho(s) = c^2 log(1 + s / c^2), and the lower of the two on it
    x = {}
    for block in (1, 2):
        (xb,), r, _, _, conv, _ = _lm(rj, upd, start, np.ones((1, 40)), "cauchy", 0.5, 200, 2, block=block)
        assert conv[0]
        s = r[0] ** 2 if block == 1 else np.repeat((r[0] ** 2).reshape(-1, 2).sum(-1), 2)
        assert np.abs(A[0].T @ (r[0] / (1.0 + s / 0.25))).max() < 1e-4  # ~1 at the start
        x[block] = xb[0]

    def rho_cost(xv, block):
        rr = A[0] @ xv - y[0]
        return float(np.sum(0.25 * np.log1p((rr * rr).reshape(-1, block).sum(-1) / 0.25)))

    assert np.abs(x[1] - x[2]).max() > 1e-3
    assert rho_cost(x[2], 2) < rho_cost(x[1], 2) and rho_cost(x[1], 1) < rho_cost(x[2], 1)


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
