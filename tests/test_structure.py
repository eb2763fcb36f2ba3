"""The restructured layers: one dispatch point, one validation, result types, the RANSAC report."""

from __future__ import annotations

import numpy as np
import pytest

import gavision as gv
from gavision import _native
from gavision.errors import NonFiniteError, OptionError, ShapeError
from gavision.kernels import dispatch
from gavision.kernels.rigid import rigid_residuals, rigid_transform
from gavision.results import RansacReport
from gavision.robust import RansacOptions
from gavision.status import Status
from gavision.validation import correspondences, status_codes


def test_native_for_picks_native_only_for_numpy_and_plain_cpu_tensors():
    nat = _native.get()
    a = np.zeros((4, 3))
    assert dispatch.native_for(a, a, None) is nat
    assert dispatch.native_for(a.astype(np.float32)) is nat
    assert dispatch.native_for(a, a.astype(np.float32)) is None  # mixed dtypes
    assert dispatch.native_for(a.astype(np.int64)) is None
    assert dispatch.native_for([1.0, 2.0]) is None  # not converted yet
    torch = pytest.importorskip("torch")
    t = torch.zeros(4, 3, dtype=torch.float64)
    assert dispatch.native_for(t, a) is nat
    assert dispatch.native_for(t.requires_grad_()) is None  # autograd -> reference
    assert dispatch.native_for(torch.zeros(2, dtype=torch.float16)) is None
    dispatch.set_native_enabled(False)
    try:
        assert dispatch.native_for(a) is None and not dispatch.native_enabled()
    finally:
        dispatch.set_native_enabled(True)


def test_correspondences_checks_and_broadcasts():
    a = np.ones((2, 5, 3))
    b = np.ones((5, 3))
    x, y, w, extra, batch = correspondences(a, b, weights=np.ones(5), per_point={"quality": None})
    assert batch == (2,) and x.shape == y.shape == (2, 5, 3) and w.shape == (2, 5) and extra == {}
    _, _, w, _, _ = correspondences(a, b, default_weights=True)
    assert w.shape == (2, 5) and np.all(w == 1)
    with pytest.raises(ShapeError, match="numbers of points differ"):
        correspondences(a, np.ones((4, 3)))
    with pytest.raises(ShapeError, match="at least 6"):
        correspondences(a, b, min_points=6, what="test")
    with pytest.raises(NonFiniteError, match="dst"):
        correspondences(a, np.full((5, 3), np.nan))
    with pytest.raises(OptionError, match="weights: expected non-negative"):
        correspondences(a, b, weights=-np.ones(5))
    with pytest.raises(NonFiniteError, match="quality"):
        correspondences(a, b, per_point={"quality": np.full(5, np.inf)})
    with pytest.raises(ShapeError, match="broadcast"):
        correspondences(a, np.ones((3, 5, 3)))


def test_status_codes_priority():
    xp = np
    st = status_codes(xp, [
        (np.array([True, False, False, False]), Status.NON_FINITE),
        (np.array([True, True, False, False]), Status.DEGENERATE),
        (np.array([False, False, True, False]), Status.INSUFFICIENT_WEIGHT),
    ])
    assert st.dtype == np.int64
    assert st.tolist() == [Status.NON_FINITE, Status.DEGENERATE, Status.INSUFFICIENT_WEIGHT, Status.OK]
    assert status_codes(xp, [(False, Status.NON_FINITE), (True, Status.DEGENERATE)]) == Status.DEGENERATE
    assert status_codes(xp, [(False, Status.NON_FINITE)]) == Status.OK


def test_rigid_kernel_matches_the_estimate_apply():
    rng = np.random.default_rng(0)
    src = rng.normal(size=(20, 3))
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    dst = 2.0 * gv.Rotor(q).apply(src) + [1.0, 2.0, 3.0]
    est = gv.estimate_rigid(src, dst, scale=True)
    comps = est.rotor.components
    np.testing.assert_allclose(rigid_transform(comps, est.translation, est.scale, src), dst, atol=1e-12)
    np.testing.assert_allclose(est.apply(src), dst, atol=1e-12)
    assert rigid_residuals(comps, est.translation, est.scale, src, dst).max() < 1e-12


def test_ransac_report_on_every_robust_estimate_and_none_otherwise():
    rng = np.random.default_rng(1)
    src = rng.normal(size=(60, 3))
    dst = src + 1.0
    dst[:20] = rng.normal(size=(20, 3)) * 3
    plain = gv.estimate_rigid(src, dst)
    assert plain.ransac_report is None and gv.estimate_rotation(src, dst).ransac_report is None
    for est in (gv.estimate_rigid(src, dst, ransac=RansacOptions(threshold=0.05)),
                gv.estimate_rotation(src - src.mean(0), dst - dst.mean(0),
                                     ransac=RansacOptions(threshold=10.0))):
        rep = est.ransac_report
        assert isinstance(rep, RansacReport)
        assert int(rep.num_iterations) == int(est.num_iterations) >= 100
        assert int(rep.num_local_optimization_steps) >= 1
        assert np.isfinite(rep.score) and 0 < float(rep.chance_rate) <= 1
    rigid = gv.estimate_rigid(src, dst, ransac=RansacOptions(threshold=0.05))
    assert bool(rigid.success) and int(rigid.num_inliers) == 40


def test_old_import_paths_still_work():
    from gavision.absolute_pose import AbsolutePoseEstimate
    from gavision.kernels import rotor
    from gavision.registration import RigidEstimate, RotationEstimate
    from gavision.robust import RansacResult
    from gavision.robust.core import required_iterations, sample_indices
    from gavision.solvers.rigid import rotor_from_covariance, weighted_moments

    assert callable(rotor.rotor_apply) and callable(rotor._ew)  # the private _kernels alias is gone
    assert RigidEstimate is gv.RigidEstimate and RotationEstimate is gv.RotationEstimate
    assert AbsolutePoseEstimate is gv.AbsolutePoseEstimate and RansacResult.__module__ == "gavision.results"
    assert callable(required_iterations) and callable(sample_indices)
    assert callable(rotor_from_covariance) and callable(weighted_moments)
