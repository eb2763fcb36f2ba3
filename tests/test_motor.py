"""Motor, Line, Plane: conventions pinned against clifford.pga, the GA reference's product
table, scipy RigidTransform (incl. dual quaternions), pycolmap Rigid3d and Pose."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

import gavision as gv
from gavision import Line, Motor, Plane, Pose, Rotor
from gavision import ga_reference as G
from gavision.errors import DTypeError, NonFiniteError, NotUnitError, OptionError, ShapeError


def _motors(rng, shape, scale=3.0):
    R = Rotor.from_quat(rng.normal(size=shape + (4,)))
    return Motor.from_rotor_translation(R, scale * rng.normal(size=shape + (3,)))


def _same_motor(a, b, atol=1e-12):
    a, b = np.asarray(gv._backend.to_numpy(a)), np.asarray(gv._backend.to_numpy(b))
    sign = np.where(np.sum(a * b, axis=-1, keepdims=True) < 0, -1.0, 1.0)
    np.testing.assert_allclose(a * sign, b, atol=atol)


# ------------------------------------------------------------------ clifford ties
def test_product_table_matches_clifford(rng):
    from clifford import pga

    assert list(pga.layout.names) == list(G.PGA_BLADES)
    for _ in range(5):
        a, b = rng.normal(size=16), rng.normal(size=16)
        A, B = pga.layout.MultiVector(a), pga.layout.MultiVector(b)
        np.testing.assert_allclose(G.pga_gp(a, b), (A * B).value, atol=1e-13)
        np.testing.assert_allclose(G.pga_reverse(a), (~A).value, atol=0)


def test_embeddings_in_clifford_terms(rng):
    """The docstring's formulas, spelled with clifford's blades."""
    from clifford import pga

    e0, e1, e2, e3 = pga.e0, pga.e1, pga.e2, pga.e3
    x = rng.normal(size=3)
    X = e1 * e2 * e3 + x[0] * e0 * e3 * e2 + x[1] * e0 * e1 * e3 + x[2] * e0 * e2 * e1
    np.testing.assert_allclose(G.pga_point(x), X.value, atol=1e-15)
    n, d = rng.normal(size=3), 0.7
    p = n[0] * e1 + n[1] * e2 + n[2] * e3 - d * e0
    np.testing.assert_allclose(G.pga_plane(np.r_[n, d]), p.value, atol=1e-15)
    # incidence: the point lies on the plane iff the join p ^ X vanishes
    on = x - (n @ x - d) / (n @ n) * n
    Xon = e1 * e2 * e3 + on[0] * e0 * e3 * e2 + on[1] * e0 * e1 * e3 + on[2] * e0 * e2 * e1
    assert abs((p ^ Xon).value).max() < 1e-12
    # translator T = 1 - e0 t / 2 moves points by +t under the sandwich
    t = rng.normal(size=3)
    T = 1 - 0.5 * (t[0] * e0 * e1 + t[1] * e0 * e2 + t[2] * e0 * e3)
    Y = T * X * ~T
    m = Motor.from_translation(t)
    np.testing.assert_allclose(G.pga_motor(m.components), T.value, atol=1e-15)
    np.testing.assert_allclose(Y.value, G.pga_point(x + t), atol=1e-13)
    # the rotor part: gavision's rotor, (s, b23, b31, b12) -> s + b23 e23 + b31 e31 + b12 e12
    R = Rotor.from_rotvec(rng.normal(size=3))
    s, b23, b31, b12 = R.components
    Rc = s + b23 * e2 * e3 + b31 * e3 * e1 + b12 * e1 * e2
    np.testing.assert_allclose((Rc * X * ~Rc).value, G.pga_point(R.apply(x)), atol=1e-13)


def test_clifford_sandwich_of_a_motor(rng):
    from clifford import pga

    M = _motors(rng, ())
    Mc = pga.layout.MultiVector(G.pga_motor(M.components))
    x = rng.normal(size=3)
    Y = Mc * pga.layout.MultiVector(G.pga_point(x)) * ~Mc
    np.testing.assert_allclose(Y.value, G.pga_point(M.apply(x)), atol=1e-12)
    L = Line.from_points(rng.normal(size=3), rng.normal(size=3))
    Lc = Mc * pga.layout.MultiVector(G.pga_line(L.components)) * ~Mc
    np.testing.assert_allclose(Lc.value, G.pga_line(M.apply(L).components), atol=1e-12)
    P = Plane.from_normal_offset(rng.normal(size=3), 0.3)
    Pc = Mc * pga.layout.MultiVector(G.pga_plane(P.components)) * ~Mc
    np.testing.assert_allclose(Pc.value, G.pga_plane(M.apply(P).components), atol=1e-12)
    # M M~ = 1 for a unit motor (both conditions)
    np.testing.assert_allclose((Mc * ~Mc).value, np.eye(16)[0], atol=1e-13)


# --------------------------------------------------------- fast path vs the GA reference
@pytest.mark.parametrize("shape", [(), (7,), (2, 3)])
def test_fast_path_equals_reference(backend, rng, shape):
    M1, M2 = _motors(rng, shape), _motors(rng, shape)
    c1, c2 = backend.asarray(M1.components), backend.asarray(M2.components)
    m1, m2 = Motor(c1), Motor(c2)
    x = rng.normal(size=shape + (3,))
    np.testing.assert_allclose(backend.to_numpy(m1.apply(backend.asarray(x))),
                               G.pga_apply_point(M1.components, x), atol=1e-12)
    np.testing.assert_allclose(backend.to_numpy((m1 * m2).components),
                               G.pga_motor_product(M1.components, M2.components), atol=1e-12)
    L = Line.from_points(rng.normal(size=shape + (3,)), rng.normal(size=shape + (3,)))
    np.testing.assert_allclose(backend.to_numpy(m1.apply(Line(backend.asarray(L.components))).components),
                               G.pga_apply_line(M1.components, L.components), atol=1e-12)
    P = Plane.from_normal_offset(rng.normal(size=shape + (3,)), rng.normal(size=shape))
    np.testing.assert_allclose(backend.to_numpy(m1.apply(Plane(backend.asarray(P.components))).components),
                               G.pga_apply_plane(M1.components, P.components), atol=1e-12)
    b = rng.normal(size=shape + (6,))
    np.testing.assert_allclose(backend.to_numpy(Motor.exp(backend.asarray(b)).components),
                               G.pga_exp(b), atol=1e-12)


@pytest.mark.parametrize("size", [0.0, 1e-9, 1e-4, 1e-3 * (1 - 1e-9), 1e-3, 0.5, np.pi / 2 - 1e-9, np.pi / 2])
def test_exp_log_round_trip_across_angles(rng, size):
    u = rng.normal(size=(20, 3))
    u = size * u / np.linalg.norm(u, axis=-1, keepdims=True)
    b = np.concatenate([u, rng.normal(size=(20, 3))], axis=-1)
    M = Motor.exp(b)
    np.testing.assert_allclose(M.components, G.pga_exp(b), atol=1e-12)
    back = M.log()
    _same_motor(Motor.exp(back).components, M.components, atol=1e-12)
    if size < np.pi / 2 - 1e-6:  # the principal log is unique below half-turn angle pi/2
        np.testing.assert_allclose(back, b, atol=1e-11)


@given(st.integers(0, 2**32 - 1))
def test_group_axioms(seed):
    rng = np.random.default_rng(seed)
    a, b, c = _motors(rng, (4,)), _motors(rng, (4,)), _motors(rng, (4,))
    x = rng.normal(size=(4, 3))
    _same_motor(((a * b) * c).components, (a * (b * c)).components)
    np.testing.assert_allclose((a * b).apply(x), a.apply(b.apply(x)), atol=1e-12)
    _same_motor((a * a.inv()).components, Motor.identity(4).components)
    np.testing.assert_allclose(a.inv().apply(a.apply(x)), x, atol=1e-12)
    _same_motor(Motor.exp(a.log()).components, a.components)


def test_screw_and_sclerp(rng):
    # rotation by theta about the line through p along d, plus pitch*theta along d
    p, d = rng.normal(size=3), rng.normal(size=3)
    L = Line.from_point_direction(p, d)
    theta, pitch = 1.1, 0.3
    M = Motor.from_screw(L, theta, pitch)
    dn = d / np.linalg.norm(d)
    R = Rotor.from_rotvec(theta * dn)
    x = rng.normal(size=(5, 3))
    want = R.apply(x - p) + p + pitch * theta * dn
    np.testing.assert_allclose(M.apply(x), want, atol=1e-12)
    # the axis is invariant; sclerp halfway is the half screw
    np.testing.assert_allclose(M.apply(L).components, L.components, atol=1e-12)
    half = gv.sclerp(Motor.identity(), M, 0.5)
    _same_motor(half.components, Motor.from_screw(L, theta / 2, pitch).components)
    ends = gv.sclerp(M, _motors(rng, ()), np.array([0.0]))
    _same_motor(ends.components[0], M.components)


def test_scipy_rigid_transform_and_dual_quat(rng):
    from scipy.spatial.transform import RigidTransform

    M = _motors(rng, (6,))
    rt = RigidTransform.from_matrix(M.as_matrix())
    for sf in (False, True):
        _same_motor(M.as_dual_quat(scalar_first=sf), rt.as_dual_quat(scalar_first=sf))
        _same_motor(Motor.from_dual_quat(rt.as_dual_quat(scalar_first=sf), scalar_first=sf).components,
                    M.components)
    np.testing.assert_allclose(M.as_rigid_transform().as_matrix(), rt.as_matrix(), atol=1e-12)
    np.testing.assert_allclose(Motor.from_rigid_transform(rt).as_matrix(), M.as_matrix(), atol=1e-12)
    x = rng.normal(size=(6, 3))
    np.testing.assert_allclose(M.apply(x), rt.apply(x), atol=1e-12)
    # composition order agrees with scipy's (a * b applies b first)
    M2 = _motors(rng, (6,))
    rt2 = RigidTransform.from_matrix(M2.as_matrix())
    np.testing.assert_allclose((M * M2).as_matrix(), (rt * rt2).as_matrix(), atol=1e-12)
    # screw (exp) coordinates: scipy's (rotvec, translation part) -> the same motion
    ec = rng.normal(size=(4, 6))
    want = RigidTransform.from_exp_coords(ec).as_matrix()
    # scipy: exp of the twist (omega, v); ours: B = -(1/2) (omega, v) in (e23.., e01..)
    np.testing.assert_allclose(Motor.exp(-0.5 * ec).as_matrix(), want, atol=1e-12)


def test_pose_matrix_pycolmap_round_trips(rng):
    pycolmap = pytest.importorskip("pycolmap")
    M = _motors(rng, (5,))
    _same_motor(Motor.from_matrix(M.as_matrix()).components, M.components)
    _same_motor(Motor.from_pose(M.as_pose()).components, M.components)
    P = Pose(M.rotor, M.translation)
    np.testing.assert_allclose(Motor.from_pose(P).as_matrix(), P.as_matrix(), atol=1e-12)
    one = M[2]
    rig = one.to_pycolmap()
    assert isinstance(rig, pycolmap.Rigid3d)
    x = rng.normal(size=3)
    np.testing.assert_allclose(rig * x, one.apply(x), atol=1e-12)
    _same_motor(Motor.from_pycolmap(rig).components, one.components)


def test_normalised_at_construction(rng):
    M = _motors(rng, (3,))
    raw = M.components * 2.5
    raw[..., 7] += 0.3 * raw[..., 0]  # E += 0.3 R: breaks <E R~>_0 = 0
    raw[..., 4:7] -= 0.3 * raw[..., 1:4]
    N = Motor(raw)
    c = N.components
    np.testing.assert_allclose(np.sum(c[:, :4] ** 2, -1), 1.0, atol=1e-15)
    e = np.c_[c[:, 7], -c[:, 4:7]]
    np.testing.assert_allclose(np.sum(e * c[:, :4], -1), 0.0, atol=1e-15)
    _same_motor(c, M.components)  # scale and the E-along-R part removed: the same motion
    # a unit motor passes unchanged (exact values survive)
    assert np.array_equal(Motor(M.components).components, M.components)
    with pytest.raises(NotUnitError, match="components"):
        Motor(np.r_[np.zeros(4), 1.0, 0, 0, 0])
    with pytest.raises(ShapeError, match="components"):
        Motor(np.ones(7))
    with pytest.raises(NonFiniteError, match="components"):
        Motor(np.r_[np.nan, np.zeros(7)])


def test_lie_bracket_is_the_motor_commutator(rng):
    from gavision import motor as M

    a, b = rng.normal(size=(20, 6)), rng.normal(size=(20, 6))
    x, y = (np.concatenate([np.zeros((20, 1)), v, np.zeros((20, 1))], -1) for v in (a, b))
    want = (M._run(M._k_motor_mul, (x, y), 8) - M._run(M._k_motor_mul, (y, x), 8))[:, 1:7]
    np.testing.assert_allclose(M._ad(a, b), want, atol=1e-13)
    # the body velocity M~ dM/dt of M = exp(a + t w) is J(a) w (central differences)
    w, h = rng.normal(size=(20, 6)), 1e-6
    dm = (Motor.exp(a + h * w).components - Motor.exp(a - h * w).components) / (2 * h)
    m0 = Motor.exp(a).components * np.array([1, -1, -1, -1, -1, -1, -1, 1.0])  # reverse
    np.testing.assert_allclose(M._run(M._k_motor_mul, (m0, dm), 8)[:, 1:7], M._jac_apply(a, w), atol=1e-8)
    # the acceleration term against differences of J along a line
    jd = (M._jac_apply(a + h * w, w) - M._jac_apply(a - h * w, w)) / (2 * h)
    np.testing.assert_allclose(M._jac_dot(a, w), jd, atol=1e-8)


def _second_differences(sp, tk, h=1e-4):
    T = np.asarray(sp(np.array([tk - 2 * h, tk - h, tk, tk + h, tk + 2 * h])).as_matrix())
    d1 = ((T[2] - T[1]) / h, (T[3] - T[2]) / h)
    d2 = ((T[2] - 2 * T[1] + T[0]) / h**2, (T[4] - 2 * T[3] + T[2]) / h**2)
    return d1, d2


@pytest.mark.parametrize("uniform", [False, True])
def test_motor_spline_is_c2_and_interpolates(rng, uniform):
    times = np.arange(5.0) if uniform else np.array([0.0, 1.0, 2.5, 3.0, 4.0])
    keys = _motors(rng, (5,), scale=1.0)
    sp = gv.MotorSpline(times, keys)
    _same_motor(sp(times).components, keys.components, atol=1e-10)
    for k in (1, 2, 3):
        # the whole 4 x 4 (rotation and translation) has continuous first and second
        # differences across a key (one-sided stencils: O(h) apart)
        (l1, r1), (l2, r2) = _second_differences(sp, times[k])
        np.testing.assert_allclose(l1, r1, atol=1e-2 * (1 + np.abs(l1).max()))
        np.testing.assert_allclose(l2, r2, atol=3e-3 * (1 + np.abs(l2).max()))
        # and the analytic body velocity / acceleration agree from both sides
        e = 1e-10
        for order in (1, 2):
            lo, hi = sp(np.array([times[k] - e]), order), sp(np.array([times[k] + e]), order)
            np.testing.assert_allclose(lo, hi, atol=1e-6 * (1 + np.abs(lo).max()))
    np.testing.assert_allclose(sp(times[[0, -1]], 2), 0.0, atol=1e-9)  # natural ends
    # the analytic velocity is the derivative of the curve
    t, h = 1.7, 1e-6
    m = sp(np.array([t - h, t, t + h]))
    from gavision import motor as M

    rev = m.components[1] * np.array([1, -1, -1, -1, -1, -1, -1, 1.0])
    om = M._run(M._k_motor_mul, (rev, (m.components[2] - m.components[0]) / (2 * h)), 8)[1:7]
    np.testing.assert_allclose(sp(np.array([t]), 1)[0], om, atol=1e-7)


def test_motor_spline_is_sclerp_on_one_screw(rng):
    m0, m1 = _motors(rng, (), scale=2.0), _motors(rng, (), scale=2.0)
    keys = Motor(np.stack([m0.components, m1.components]))
    tau = np.linspace(0.0, 1.0, 11)
    sp = gv.MotorSpline([1.0, 4.0], keys)
    np.testing.assert_allclose(sp(1.0 + 3.0 * tau).as_matrix(), gv.sclerp(m0, m1, tau).as_matrix(), atol=1e-12)
    # uniform keys on one screw (M0 exp(k B)): the spline is that screw motion
    B = 0.4 * rng.normal(size=6)
    chain = Motor(np.stack([(m0 * Motor.exp(k * B)).components for k in range(5)]))
    sp = gv.MotorSpline(np.arange(5.0) * 0.5, chain)
    s = np.linspace(0.0, 2.0, 17)
    want = Motor(np.stack([(m0 * Motor.exp(2.0 * si * B)).components for si in s]))
    np.testing.assert_allclose(sp(s).as_matrix(), want.as_matrix(), atol=1e-10)


def test_motor_spline_batch_torch_and_errors(rng, backend):
    keys = _motors(rng, (3, 4), scale=1.0)
    sp = gv.MotorSpline(backend.asarray(np.array([0.0, 1.0, 2.0, 4.0])),
                        Motor(backend.asarray(keys.components)))
    out = sp(backend.asarray(np.array([[0.5, 1.5], [2.0, 3.0]])))
    assert out.shape == (3, 2, 2)
    one = gv.MotorSpline(np.array([0.0, 1.0, 2.0, 4.0]), keys[1])
    _same_motor(out.components[1], one(np.array([[0.5, 1.5], [2.0, 3.0]])).components, atol=1e-10)
    with pytest.raises(OptionError, match="within"):
        one(np.array([5.0]))
    with pytest.raises(ShapeError, match="increasing"):
        gv.MotorSpline(np.array([0.0, 2.0, 1.0, 3.0]), keys[0])
    with pytest.raises(ShapeError, match="motors"):
        gv.MotorSpline(np.array([0.0, 1.0, 2.0]), keys[0])
    with pytest.raises(DTypeError):
        gv.MotorSpline(np.array([0.0, 1.0]), keys[0, :2].components)


# ------------------------------------------------------------------------- primitives
def test_line_and_plane(backend, rng):
    a, b = rng.normal(size=(4, 3)), rng.normal(size=(4, 3))
    L = Line.from_points(backend.asarray(a), backend.asarray(b))
    d = (b - a) / np.linalg.norm(b - a, axis=-1, keepdims=True)
    np.testing.assert_allclose(backend.to_numpy(L.direction), d, atol=1e-15)
    np.testing.assert_allclose(backend.to_numpy(L.moment), np.cross(a, d), atol=1e-15)
    x = rng.normal(size=(4, 3))
    want = np.linalg.norm(np.cross(x - a, d), axis=-1)
    np.testing.assert_allclose(backend.to_numpy(L.distance_to_point(backend.asarray(x))), want, atol=1e-14)
    # line-line distance vs brute force over the closest points
    L2 = Line.from_points(backend.asarray(x), backend.asarray(x + rng.normal(size=(4, 3))))
    s = np.linspace(-50, 50, 200001)
    for k in range(2):
        p2 = backend.to_numpy(L2.point)[k] + s[:, None] * backend.to_numpy(L2.direction)[k]
        brute = np.min(np.linalg.norm(np.cross(p2 - a[k], d[k]), axis=-1))
        assert abs(float(backend.to_numpy(L.distance(L2))[k]) - brute) < 1e-5
    # parallel lines
    Lp = Line.from_point_direction(backend.asarray(a + [0, 0, 0]), backend.asarray(d))
    Lq = Line.from_point_direction(backend.asarray(a + np.cross(d, [1.0, 0, 0])), backend.asarray(-d))
    np.testing.assert_allclose(backend.to_numpy(Lp.distance(Lq)),
                               np.linalg.norm(np.cross(d, [1.0, 0, 0]), axis=-1), atol=1e-12)
    n, off = rng.normal(size=(4, 3)), rng.normal(size=4)
    P = Plane.from_normal_offset(backend.asarray(n), backend.asarray(off))
    ln = np.linalg.norm(n, axis=-1)
    np.testing.assert_allclose(backend.to_numpy(P.signed_distance(backend.asarray(x))),
                               (np.sum(n * x, -1) - off) / ln, atol=1e-14)
    P3 = Plane.from_points(a, b, x)
    for q in (a, b, x):
        np.testing.assert_allclose(P3.signed_distance(q), 0.0, atol=1e-13)


def test_primitive_errors():
    with pytest.raises(NotUnitError, match="a, b"):
        Line.from_points([[0.0, 1, 2]], [[0.0, 1, 2]])
    with pytest.raises(NotUnitError, match="direction"):
        Line.from_point_direction([0.0, 1, 2], [0.0, 0, 0])
    with pytest.raises(NotUnitError, match="normal"):
        Plane.from_normal_offset([0.0, 0, 0], 1.0)
    with pytest.raises(ShapeError, match="a"):
        Line.from_points(np.zeros((3, 3)), np.ones((4, 3)))
    with pytest.raises(ShapeError, match="offset"):
        Plane.from_normal_offset(np.ones((3, 3)), np.ones(4))
    with pytest.raises(NonFiniteError, match="b"):
        Line.from_points([0.0, 0, 0], [np.inf, 0, 0])
    with pytest.raises(NotUnitError, match="collinear"):
        Plane.from_points([0.0, 0, 0], [1.0, 0, 0], [2.0, 0, 0])


@pytest.mark.parametrize("name", ["motor", "primitives", "motor_estimation", "pnpl"])
def test_docstring_examples_run(name):
    import doctest
    import importlib

    mod = importlib.import_module(f"gavision.{name}")
    res = doctest.testmod(mod, optionflags=doctest.NORMALIZE_WHITESPACE)
    assert res.attempted > 0 and res.failed == 0
