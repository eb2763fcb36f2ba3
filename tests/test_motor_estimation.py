"""estimate_motor and the point-to-plane step: exactness, the GA reference of the closed
form, a scipy least_squares oracle of the stated cost, degeneracy, RANSAC, torch."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import gavision as gv
from gavision import Line, Motor, Plane, RansacOptions, Rotor, Status
from gavision import ga_reference as G
from gavision import motor_estimation as ME
from gavision.errors import DTypeError, NotUnitError, OptionError, ShapeError

BUNNY = Path(__file__).resolve().parents[1] / "benchmarks" / "data" / "bunny" / "bunny_points_normals.txt"


def _motor(rng, shape=(), scale=3.0):
    return Motor.from_rotor_translation(Rotor.from_quat(rng.normal(size=shape + (4,))),
                                        scale * rng.normal(size=shape + (3,)))


def _scene(rng, M, n_pts=5, n_lines=4, n_planes=4, shape=()):
    Mb = M[..., None] if shape else M
    x = rng.normal(size=shape + (n_pts, 3))
    L = Line.from_points(rng.normal(size=shape + (n_lines, 3)), rng.normal(size=shape + (n_lines, 3)))
    P = Plane.from_normal_offset(rng.normal(size=shape + (n_planes, 3)), rng.normal(size=shape + (n_planes,)))
    return (x, Mb.apply(x)), (L.components, Mb.apply(L).components), (P.components, Mb.apply(P).components)


def _err(est, M):
    t = np.abs(gv._backend.to_numpy(est.translation) - M.translation).max()
    r = gv._backend.to_numpy(est.rotor.components)
    want = M.rotor.components
    sign = np.where(np.sum(r * want, -1, keepdims=True) < 0, -1.0, 1.0)
    return max(t, np.abs(r * sign - want).max()), None


@pytest.mark.parametrize("kinds", [("points",), ("lines",), ("planes",), ("points", "lines", "planes"),
                                   ("lines", "planes"), ("points", "planes")])
def test_exact_on_noise_free_data(backend, rng, kinds):
    M = _motor(rng, (3,))
    pts, lns, pls = _scene(rng, M, shape=(3,))
    given = {"points": pts, "lines": lns, "planes": pls}
    kw = {k: tuple(backend.asarray(a) for a in given[k]) for k in kinds}
    est = gv.estimate_motor(**kw)
    assert np.all(backend.to_numpy(est.success))
    assert _err(est, M)[0] <= 1e-12
    np.testing.assert_allclose(backend.to_numpy(est.motor[:, None].apply(backend.asarray(pts[0]))),
                               pts[1], atol=1e-12)


def test_minimal_mixed_sets_and_huge_offsets(rng):
    M = _motor(rng, (), scale=1e6)
    pts, lns, pls = _scene(rng, M, n_pts=1, n_lines=1, n_planes=1)
    est = gv.estimate_motor(points=pts, lines=lns, planes=pls)
    assert bool(est.success) and _err(est, M)[0] <= 1e-9 * 1e6 * 1e-3
    # two skew lines alone determine the motion
    est = gv.estimate_motor(lines=(lns[0][:1].repeat(1, 0), lns[1][:1]))  # one line: degenerate
    assert not bool(est.success) and int(est.status) == Status.DEGENERATE
    _, lns2, _ = _scene(rng, M, n_lines=2)
    est = gv.estimate_motor(lines=lns2)
    assert bool(est.success)
    # offsets: points around 1e6 with unit spread
    # (rounding of coordinates near 1e6 limits the rotation to ~1e-10 rad, so t to ~1e-4)
    x = 1e6 + rng.normal(size=(10, 3))
    est = gv.estimate_motor(points=(x, M.apply(x)))
    assert bool(est.success)
    assert np.abs(est.motor.apply(x) - M.apply(x)).max() <= 1e-8
    assert est.rotor.approx_equal(M.rotor, atol=1e-9)


def test_float32(rng):
    torch = pytest.importorskip("torch")
    M = _motor(rng)
    pts, lns, pls = _scene(rng, M)
    f = lambda a: torch.as_tensor(a, dtype=torch.float32)
    est = gv.estimate_motor(points=(f(pts[0]), f(pts[1])), planes=(f(pls[0]), f(pls[1])))
    assert est.translation.dtype == torch.float32 and bool(est.success)
    assert _err(est, M)[0] < 1e-5


def test_closed_form_blocks_equal_the_ga_reference(rng):
    """sum_k |A_k m|^2 from the fast blocks equals it from the full PGA product table
    (Y' M - M Y) for arbitrary (non-unit) m: the same quadratic form."""
    M = _motor(rng)
    pts, lns, pls = _scene(rng, M)
    noisy = lambda a: a + 0.1 * rng.normal(size=a.shape)
    data = {"points": (pts[0], noisy(pts[1])), "lines": (lns[0], Line(noisy(lns[1])).components),
            "planes": (pls[0], Plane(noisy(pls[1])).components)}
    kind = {"points": "point", "lines": "line", "planes": "plane"}
    for k, (a, b) in data.items():
        A = G.pga_constraint_matrix(kind[k], a, b)  # (n, 16, 8)
        p, q, d = ME._blocks(np, k, a, b)
        for _ in range(3):
            m = rng.normal(size=8)
            r, e = m[:4], np.r_[m[7], -m[4:7]]
            fast = np.sum((q @ r + d @ e) ** 2) + (np.sum((p @ r) ** 2) if p is not None else 0.0)
            ref = np.sum((A @ m) ** 2)
            np.testing.assert_allclose(fast, ref, rtol=1e-12)


def _stacked_residuals(R, t, pts, lns, pls, ptp, w):
    """The cost stated in gavision.motor_estimation, written out independently."""
    anchors = [(pts[0], w["points"]), (np.cross(lns[0][:, :3], lns[0][:, 3:]), w["lines"]),
               (pls[0][:, :3] * pls[0][:, 3:], w["planes"]), (ptp[0], w["point_to_plane"])]
    c = sum((a * ww[:, None]).sum(0) for a, ww in anchors) / sum(ww.sum() for _, ww in anchors)
    d, n = lns[0][:, :3], pls[0][:, :3]
    p0 = np.cross(d, lns[0][:, 3:])  # the line's point closest to the origin
    p_line = p0 + np.sum((c - p0) * d, -1, keepdims=True) * d  # foot of the perpendicular from c
    p_plane = c - (np.sum(c * n, -1) - pls[0][:, 3])[:, None] * n
    out = [(np.sqrt(w["points"])[:, None] * (R.apply(pts[0]) + t - pts[1])).ravel()]
    x = R.apply(p_line) + t
    r = np.c_[R.apply(d) - lns[1][:, :3], np.cross(x, lns[1][:, :3]) - lns[1][:, 3:]]
    out.append((np.sqrt(w["lines"])[:, None] * r).ravel())
    x = R.apply(p_plane) + t
    r = np.c_[R.apply(n) - pls[1][:, :3], np.sum(pls[1][:, :3] * x, -1) - pls[1][:, 3]]
    out.append((np.sqrt(w["planes"])[:, None] * r).ravel())
    r = np.sum(ptp[1][:, :3] * (R.apply(ptp[0]) + t), -1) - ptp[1][:, 3]
    out.append(np.sqrt(w["point_to_plane"]) * r)
    return np.concatenate(out)


def test_least_squares_optimum_matches_scipy_oracle(rng):
    from scipy.optimize import least_squares
    from scipy.spatial.transform import Rotation

    M = _motor(rng)
    pts, lns, pls = _scene(rng, M, n_pts=12, n_lines=6, n_planes=5)
    pts = (pts[0], pts[1] + 0.02 * rng.normal(size=pts[1].shape))
    lns = (lns[0], Line(lns[1] + 0.02 * rng.normal(size=lns[1].shape)).components)
    pls = (pls[0], Plane(pls[1] + 0.02 * rng.normal(size=pls[1].shape)).components)
    xp = rng.normal(size=(7, 3))
    ptp = (xp, Plane.from_point_normal(M.apply(xp) + 0.01 * rng.normal(size=(7, 3)), rng.normal(size=(7, 3))).components)
    w = {"points": rng.uniform(0.5, 2, 12), "lines": rng.uniform(0.5, 2, 6),
         "planes": rng.uniform(0.5, 2, 5), "point_to_plane": rng.uniform(0.5, 2, 7)}
    est = gv.estimate_motor(points=pts, lines=lns, planes=pls, point_to_plane=ptp, weights=w)
    assert bool(est.success)

    def f(z):
        return _stacked_residuals(Rotor.from_rotvec(z[:3]), z[3:], pts, lns, pls, ptp, w)

    z0 = np.r_[M.rotor.as_rotvec(), M.translation]
    sol = least_squares(f, z0, xtol=1e-15, ftol=1e-15, gtol=1e-15, method="lm")
    np.testing.assert_allclose(est.rotor.as_rotvec(), sol.x[:3], atol=1e-9)
    np.testing.assert_allclose(est.translation, sol.x[3:], atol=1e-9)
    np.testing.assert_allclose(est.cost, np.sum(sol.fun**2), rtol=1e-9)
    assert Rotation.from_rotvec(sol.x[:3]) is not None


def test_lines_and_planes_help_noisy_points(rng):
    wins = 0
    for k in range(20):
        M = _motor(rng)
        pts, lns, pls = _scene(rng, M, n_pts=6, n_lines=3, n_planes=3)
        noisy = (pts[0], pts[1] + 0.01 * rng.normal(size=pts[1].shape))
        only = gv.estimate_motor(points=noisy)
        mixed = gv.estimate_motor(points=noisy, lines=lns, planes=pls)
        wins += _err(mixed, M)[0] <= _err(only, M)[0]
    assert wins == 20


@pytest.mark.parametrize("case", ["parallel_lines", "one_plane", "two_planes", "coplanar_normals",
                                  "two_points", "collinear_points", "one_line_one_plane_parallel"])
def test_degenerate_configurations(rng, case):
    M = _motor(rng)
    d = np.array([0.3, -0.2, 0.9])
    if case == "parallel_lines":
        L = Line.from_point_direction(rng.normal(size=(4, 3)), np.broadcast_to(d, (4, 3)))
        kw = {"lines": (L, M.apply(L))}
    elif case in ("one_plane", "two_planes", "coplanar_normals"):
        n = {"one_plane": rng.normal(size=(1, 3)), "two_planes": rng.normal(size=(2, 3)),
             "coplanar_normals": np.cross(d, rng.normal(size=(5, 3)))}[case]
        P = Plane.from_normal_offset(n, rng.normal(size=len(n)))
        kw = {"planes": (P, M.apply(P))}
    elif case == "two_points":
        x = rng.normal(size=(2, 3))
        kw = {"points": (x, M.apply(x))}
    elif case == "collinear_points":
        x = rng.normal(size=3) + np.linspace(0, 1, 6)[:, None] * d
        kw = {"points": (x, M.apply(x))}
    else:  # a line and a plane containing its direction: sliding along the line
        L = Line.from_point_direction(rng.normal(size=(1, 3)), d[None])
        P = Plane.from_normal_offset(np.cross(d, [1.0, 0, 0])[None], [0.5])
        kw = {"lines": (L, M.apply(L)), "planes": (P, M.apply(P))}
    est = gv.estimate_motor(**kw)
    assert not bool(est.success)
    assert int(est.status) == Status.DEGENERATE
    assert np.all(np.isfinite(est.translation)) and np.all(np.isfinite(est.rotor.components))


def test_batch_with_a_degenerate_member(rng):
    M = _motor(rng, (3,))
    pts, _, _ = _scene(rng, M, n_pts=4, shape=(3,))
    x, y = pts[0].copy(), pts[1].copy()
    x[1, 2:] = x[1, :2]  # problem 1: only two distinct points
    y[1, 2:] = y[1, :2]
    est = gv.estimate_motor(points=(x, y))
    np.testing.assert_array_equal(est.success, [True, False, True])
    assert est.status[1] == Status.DEGENERATE


def test_robust_irls_and_ransac(rng):
    M = _motor(rng)
    x = 2.0 * rng.normal(size=(80, 3))
    y = M.apply(x) + 0.002 * rng.normal(size=(80, 3))
    y[:25] += rng.normal(size=(25, 3)) * 3.0
    _, lns, pls = _scene(rng, M, n_lines=10, n_planes=6)
    bad = lns[1].copy()
    bad[:3, 3:] += rng.normal(size=(3, 3))
    lns = (lns[0], Line(bad).components)
    plain = gv.estimate_motor(points=(x, y), lines=lns, planes=pls)
    robust = gv.estimate_motor(points=(x, y), lines=lns, planes=pls, loss="cauchy", loss_scale=0.01)
    assert _err(robust, M)[0] < 0.1 * _err(plain, M)[0]
    opts = RansacOptions(threshold=0.02, seed=3)
    r1 = gv.estimate_motor(points=(x, y), lines=lns, planes=pls, ransac=opts)
    r2 = gv.estimate_motor(points=(x, y), lines=lns, planes=pls, ransac=opts)
    assert bool(r1.success) and _err(r1, M)[0] < 5e-3
    np.testing.assert_array_equal(r1.inliers.points, r2.inliers.points)  # seeded
    assert not np.any(r1.inliers.points[:25] & (np.linalg.norm(y[:25] - M.apply(x[:25]), axis=-1) > 0.1))
    assert np.all(r1.inliers.lines[3:]) and not np.any(r1.inliers.lines[:3])
    assert r1.ransac_report is not None and int(r1.ransac_report.num_iterations) >= opts.min_iterations
    # pure noise: no motion explains it
    noise = gv.estimate_motor(points=(x, rng.normal(size=x.shape) * 5),
                              ransac=RansacOptions(threshold=0.01, max_iterations=300))
    assert not bool(noise.success) and int(noise.status) == Status.TOO_FEW_INLIERS
    with pytest.raises(OptionError, match="threshold"):
        gv.estimate_motor(points=(x, y), ransac=RansacOptions())


def test_errors(rng):
    x = rng.normal(size=(4, 3))
    with pytest.raises(ShapeError, match="points"):
        gv.estimate_motor(points=(x, x[:3]))
    with pytest.raises(ShapeError, match="at least one"):
        gv.estimate_motor()
    with pytest.raises(OptionError, match="unknown keys"):
        gv.estimate_motor(points=(x, x), weights={"pts": np.ones(4)})
    with pytest.raises(ShapeError, match="weights"):
        gv.estimate_motor(points=(x, x), weights={"points": np.ones(3)})
    with pytest.raises(OptionError, match="weights"):
        gv.estimate_motor(points=(x, x), weights={"points": -np.ones(4)})
    with pytest.raises(NotUnitError):
        gv.estimate_motor(lines=(np.zeros((2, 6)), np.ones((2, 6))))
    with pytest.raises(NotUnitError):
        gv.estimate_motor(planes=(np.ones((3, 4)), np.zeros((3, 4))))
    with pytest.raises(ShapeError, match="lines"):
        gv.estimate_motor(lines=(np.ones((2, 5)), np.ones((2, 5))))
    with pytest.raises(DTypeError, match="ransac"):
        gv.estimate_motor(points=(x, x), ransac={"threshold": 1.0})
    with pytest.raises(DTypeError, match="lines"):
        gv.estimate_motor(lines=(Plane.from_normal_offset(x, 1.0), x))
    with pytest.raises(ShapeError, match="broadcast"):
        gv.estimate_motor(points=(np.ones((2, 4, 3)), np.ones((3, 4, 3))))


def test_torch_gradients_match_finite_differences(rng):
    torch = pytest.importorskip("torch")
    M = _motor(rng)
    pts, lns, pls = _scene(rng, M)
    y = torch.tensor(pts[1] + 0.01 * rng.normal(size=pts[1].shape), requires_grad=True)
    pl = torch.tensor(pls[1])

    def f(yy):
        est = gv.estimate_motor(points=(torch.tensor(pts[0]), yy), planes=(torch.tensor(pls[0]), pl))
        return torch.cat([est.translation, est.rotor.components])

    assert torch.autograd.gradcheck(f, (y,), eps=1e-6, atol=1e-6)


# --------------------------------------------------------------------- point to plane
def _bunny_problem(rng, n=600):
    data = np.loadtxt(BUNNY)
    idx = rng.choice(len(data), n, replace=False)
    dst, nrm = data[idx, :3], data[idx, 3:]
    M = Motor.from_rotor_translation(Rotor.from_rotvec([0.05, -0.08, 0.03]), [0.01, -0.005, 0.008])
    # src: the inverse motion of dst, perturbed along the tangent planes (point-to-plane
    # does not see tangential offsets) and a little along the normals (noise)
    tang = rng.normal(size=dst.shape) * 0.002
    tang -= np.sum(tang * nrm, -1, keepdims=True) * nrm
    src = M.inv().apply(dst + tang + 1e-4 * rng.normal(size=(n, 1)) * nrm)
    return src, dst, nrm, M


def test_point_to_plane_on_the_bunny_matches_scipy_oracle(rng):
    from scipy.optimize import least_squares

    src, dst, nrm, M = _bunny_problem(rng)
    est = gv.refine_rigid(src, dst, loss="l2", dst_normals=nrm)
    assert bool(est.success)

    def f(z):
        R = Rotor.from_rotvec(z[:3])
        return np.sum(nrm * (R.apply(src) + z[3:] - dst), -1)

    sol = least_squares(f, np.zeros(6), xtol=1e-15, ftol=1e-15, gtol=1e-15, method="lm")
    np.testing.assert_allclose(est.rotor.as_rotvec(), sol.x[:3], atol=1e-9)
    np.testing.assert_allclose(est.translation, sol.x[3:], atol=1e-9)
    np.testing.assert_allclose(est.rmse, np.sqrt(np.mean(sol.fun**2)), rtol=1e-7)
    assert est.rotor.approx_equal(M.rotor, atol=2e-3)
    # the direct function and the hook agree; torch too
    direct = gv.refine_point_to_plane(src, dst, nrm)
    np.testing.assert_allclose(direct.translation, est.translation, atol=1e-13)


def _open3d():
    """open3d, skipping without it; open3d-cpu 0.20 imports its plotly viewer (which needs
    ``dash``) at start: without dash that viewer alone gets a stub module first."""
    import importlib.util
    import sys
    import types

    class _Stub(types.ModuleType):
        def __getattr__(self, key):
            if key.startswith("__"):
                raise AttributeError(key)
            return type(key, (), {})

    if importlib.util.find_spec("open3d") is not None and importlib.util.find_spec("dash") is None:
        for name in ("dash", "dash.html", "dash.dcc"):
            sys.modules.setdefault(name, _Stub(name))
    return pytest.importorskip("open3d")


def test_point_to_plane_matches_open3d(rng):
    o3d = _open3d()
    src, dst, nrm, _ = _bunny_problem(rng)
    est = gv.refine_rigid(src, dst, loss="l2", dst_normals=nrm)
    b = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(dst))
    b.normals = o3d.utility.Vector3dVector(nrm)
    corr = o3d.utility.Vector2iVector(np.c_[np.arange(len(src)), np.arange(len(src))])
    T = np.eye(4)
    step = o3d.pipelines.registration.TransformationEstimationPointToPlane()
    for _ in range(30):  # Open3D takes one linearised step per call: iterate to its fixed point
        a2 = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(Motor.from_matrix(T).apply(src)))
        T = step.compute_transformation(a2, b, corr) @ T
    np.testing.assert_allclose(est.pose.as_matrix(), T, atol=1e-9)


def test_point_to_plane_hook_options_and_degeneracy(rng, backend):
    x = rng.normal(size=(30, 3))
    M = _motor(rng, scale=0.1)
    y = M.apply(x)
    n = np.broadcast_to([0.0, 0.0, 1.0], (30, 3))  # one plane: 3 dof undetermined
    est = gv.refine_rigid(backend.asarray(x), backend.asarray(y), dst_normals=backend.asarray(n))
    assert not bool(backend.to_numpy(est.success)) and int(backend.to_numpy(est.status)) == Status.DEGENERATE
    nrm = rng.normal(size=(30, 3))
    est = gv.refine_rigid(backend.asarray(x), backend.asarray(y), dst_normals=backend.asarray(nrm),
                          init=gv.Pose.identity())
    assert bool(backend.to_numpy(est.success))
    np.testing.assert_allclose(backend.to_numpy(est.translation), M.translation, atol=1e-10)
    with pytest.raises(OptionError, match="scale"):
        gv.refine_rigid(x, y, dst_normals=nrm, scale=True)
    with pytest.raises(NotUnitError, match="dst_normals"):
        gv.refine_rigid(x, y, dst_normals=np.zeros((30, 3)))
    with pytest.raises(ShapeError, match="dst_normals"):
        gv.refine_rigid(x, y, dst_normals=nrm[:5])


@pytest.mark.parametrize("angle", [0.0, 1e-12, 1e-6, np.pi / 2, np.pi - 1e-9, np.pi])
def test_exact_at_hard_angles(rng, angle):
    ax = rng.normal(size=3)
    R = Rotor.from_rotvec(angle * ax / np.linalg.norm(ax))
    M = Motor.from_rotor_translation(R, rng.normal(size=3))
    pts, lns, pls = _scene(rng, M, n_pts=3, n_lines=2, n_planes=3)
    for kw in ({"points": pts}, {"lines": lns}, {"planes": pls}, {"points": pts, "lines": lns, "planes": pls}):
        est = gv.estimate_motor(**kw)
        assert bool(est.success), kw.keys()
        assert _err(est, M)[0] <= 1e-12


def test_ransac_samples_are_counter_based(rng):
    """Problem k of a batch is problem 0 with problem_offset k (samples hash seed, problem
    and hypothesis), and zero-weight correspondences are never sampled."""
    M = _motor(rng, (3,))
    pts, lns, pls = _scene(rng, M, n_pts=12, shape=(3,))
    x, y = pts[0], pts[1].copy()
    y[:, :3] += 5.0
    w = np.ones((3, 12))
    w[:, 3] = 0.0
    opts = RansacOptions(threshold=0.01, seed=11)
    batch = gv.estimate_motor(points=(x, y), lines=lns, weights={"points": w}, ransac=opts)
    for k in range(3):
        one = gv.estimate_motor(points=(x[k], y[k]), lines=(lns[0][k], lns[1][k]), weights={"points": w[k]},
                                ransac=RansacOptions(threshold=0.01, seed=11, problem_offset=k))
        np.testing.assert_allclose(batch.translation[k], one.translation, atol=1e-12)
        np.testing.assert_array_equal(batch.inliers.points[k], one.inliers.points)
    assert np.all(batch.success) and not np.any(batch.inliers.points[:, :4])
