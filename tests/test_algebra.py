"""Cl(3,0) multivectors: products against the clifford package, algebraic identities,
reflections, batch broadcasting, numpy/torch parity, errors."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gavision import DTypeError, NonFiniteError, NotInvertibleError, NotUnitError, ShapeError
from gavision.algebra import I, Multivector, allclose, e1, e2, e3, e12, e23, e31, reflect
from gavision.rotor import Rotor

try:
    import torch
except ImportError:  # pragma: no cover
    torch = None

# ours (1, e1, e2, e3, e23, e31, e12, e123) -> clifford ('', e1, e2, e3, e12, e13, e23, e123)
_TO_CLIFFORD = [(0, 1), (1, 1), (2, 1), (3, 1), (6, 1), (5, -1), (4, 1), (7, 1)]
P = np.zeros((8, 8))
for ours, (k, s) in enumerate(_TO_CLIFFORD):
    P[k, ours] = s  # clifford_values = P @ ours


@pytest.fixture(scope="module")
def cl():
    clifford = pytest.importorskip("clifford")
    layout, _ = clifford.Cl(3)
    assert list(layout.names) == ["", "e1", "e2", "e3", "e12", "e13", "e23", "e123"]
    return layout


def mv(backend, x):
    return Multivector(backend.asarray(x))


def comps(backend, m):
    return backend.to_numpy(m.components)


def random_mv(n, seed):
    return np.random.default_rng(seed).normal(size=(n, 8))


# ------------------------------------------------------------------ clifford oracle
def test_products_against_clifford(backend, cl):
    a, b = random_mv(500, 1), random_mv(500, 2)
    ca, cb = a @ P.T, b @ P.T  # clifford coefficient arrays
    A, B = mv(backend, a), mv(backend, b)
    gmt = cl.gmt.todense()
    for ours, table in [(A * B, gmt), (A ^ B, cl.omt.todense()), (A | B, cl.lcmt.todense())]:
        ref = np.einsum("ni,ikj,nj->nk", ca, table, cb) @ P  # back to ours
        np.testing.assert_allclose(comps(backend, ours), ref, atol=1e-13)
    np.testing.assert_allclose(comps(backend, A.gp(B)), comps(backend, A * B), atol=0)
    np.testing.assert_allclose(comps(backend, A.outer(B)), comps(backend, A ^ B), atol=0)
    np.testing.assert_allclose(comps(backend, A.inner(B)), comps(backend, A | B), atol=0)
    # dual = x I^-1 and inverse, checked with clifford's product table
    inv_I = np.einsum(
        "ni,ikj,nj->nk",
        np.tile(cl.pseudoScalar.value, (1, 1)),
        gmt,
        -np.tile(cl.pseudoScalar.value, (1, 1)),
    )
    np.testing.assert_allclose(inv_I[0], [1.0] + [0] * 7, atol=0)  # I (-I) = 1
    ref_dual = np.einsum("ni,ikj,j->nk", ca, gmt, -cl.pseudoScalar.value) @ P
    np.testing.assert_allclose(comps(backend, A.dual()), ref_dual, atol=1e-14)
    cinv = comps(backend, A.inverse()) @ P.T
    one = np.zeros(8)
    one[0] = 1.0
    np.testing.assert_allclose(
        np.einsum("ni,ikj,nj->nk", ca, gmt, cinv), np.tile(one, (500, 1)), atol=1e-10
    )
    np.testing.assert_allclose(
        np.einsum("ni,ikj,nj->nk", cinv, gmt, ca), np.tile(one, (500, 1)), atol=1e-10
    )
    for i in range(20):  # cheap unary operations, element by element
        x = cl.MultiVector(ca[i])
        np.testing.assert_allclose(comps(backend, (~A)[i]), P.T @ (~x).value, atol=1e-15)
        np.testing.assert_allclose(backend.to_numpy(A[i].norm()), abs(x), atol=1e-14)
        for k in range(4):
            np.testing.assert_allclose(comps(backend, A[i].grade(k)), P.T @ x(k).value, atol=0)


# ------------------------------------------------------------------ identities
def test_basis_identities(backend):
    one = Multivector.from_scalar(1.0)
    assert (e1 * e2).allclose(-(e2 * e1)) and (e1 * e2).allclose(e12)
    assert (e2 * e3).allclose(e23) and (e3 * e1).allclose(e31)
    assert ((e1 ^ e2) * (e1 ^ e2)).allclose(-one)
    assert (I * I).allclose(-one) and (e1 * e2 * e3).allclose(I)
    for b in (e1, e2, e3):
        assert (b * b).allclose(one)
    assert (I * e1).allclose(e23) and (I * e2).allclose(e31) and (I * e3).allclose(e12)
    assert (
        (e1 | e1).allclose(one) and (e1 | e2).allclose(0.0 * one) and (e1 ^ e1).allclose(0.0 * one)
    )
    x = mv(backend, random_mv(200, 3))
    It = Multivector(backend.asarray(I.components))
    assert (It * x).allclose(x * It)  # I is central


def test_vector_identities(backend):
    rng = np.random.default_rng(4)
    av, bv, cv = rng.normal(size=(3, 300, 3))
    a, b, c = (Multivector.from_vector(backend.asarray(v)) for v in (av, bv, cv))
    dot = np.sum(av * bv, -1)
    # ab = a.b + a^b, a.b = (ab + ba)/2, a^b = (ab - ba)/2
    assert (a * b).allclose((a | b) + (a ^ b))
    np.testing.assert_allclose(backend.to_numpy(((a * b + b * a) / 2).scalar), dot, atol=1e-13)
    np.testing.assert_allclose(backend.to_numpy((a | b).scalar), dot, atol=1e-13)
    assert (a ^ b).allclose((a * b - b * a) * 0.5)
    # a x b = -I (a ^ b); B = I a, a = -I B
    It = Multivector(backend.asarray(I.components))
    cross = -It * (a ^ b)
    np.testing.assert_allclose(backend.to_numpy(cross.vector), np.cross(av, bv), atol=1e-13)
    assert (
        np.abs(
            backend.to_numpy(
                cross.grade(0).components + cross.grade(2).components + cross.grade(3).components
            )
        ).max()
        < 1e-13
    )
    B = It * a
    np.testing.assert_allclose(backend.to_numpy(B.bivector), av, atol=0)
    assert (-It * B).allclose(a) and B.dual().allclose(a) and a.dual().allclose(-B)
    # vector-bivector contraction: a | B = (aB - Ba)/2; a ^ B = (aB + Ba)/2
    Bb = b ^ c
    assert (a | Bb).allclose((a * Bb - Bb * a) * 0.5) and (a ^ Bb).allclose((a * Bb + Bb * a) * 0.5)
    # a.(b^c) = (a.b) c - (a.c) b
    want = dot[:, None] * cv - np.sum(av * cv, -1)[:, None] * bv
    np.testing.assert_allclose(backend.to_numpy((a | Bb).vector), want, atol=1e-12)
    # pseudoscalar of three vectors is the determinant
    np.testing.assert_allclose(
        backend.to_numpy((a ^ b ^ c).pseudoscalar),
        np.linalg.det(np.stack([av, bv, cv], -1)),
        atol=1e-12,
    )


def test_general_identities(backend):
    x, y, z = (mv(backend, random_mv(300, s)) for s in (5, 6, 7))
    one = Multivector.from_scalar(backend.asarray(np.ones(300)))
    assert ((x * y) * z).allclose(x * (y * z), rtol=1e-9, atol=1e-12)
    assert ((x ^ y) ^ z).allclose(x ^ (y ^ z), atol=1e-12)
    assert (~(x * y)).allclose(~y * ~x, atol=1e-12)
    assert (x * x.inverse()).allclose(one, atol=1e-10) and (x.inverse() * x).allclose(
        one, atol=1e-10
    )
    assert (x / y).allclose(x * y.inverse())
    assert x.dual().dual().allclose(-x)
    np.testing.assert_allclose(
        backend.to_numpy(x.norm()) ** 2, backend.to_numpy((x * ~x).scalar), rtol=1e-12
    )
    total = x.grade(0) + x.grade(1) + x.grade(2) + x.grade(3)
    assert total.allclose(x) and np.all(backend.to_numpy(x.grade(4).components) == 0)
    assert (x.conjugate()).allclose(x.involute().reverse()) and (
        x.involute() * y.involute()
    ).allclose((x * y).involute(), atol=1e-12)
    # scalars
    assert (2.0 * x).allclose(x + x) and (x * 2).allclose(x + x) and (x / 2.0).allclose(x * 0.5)
    w = np.linspace(1, 2, 300)
    assert (x * backend.asarray(w)).allclose(
        Multivector(x.components * backend.asarray(w)[:, None])
    )
    assert (x + 1.0 - 1.0).allclose(x) and (1.0 - x).allclose(-x + 1.0) and (+x) is x


def test_inverse_not_invertible(backend):
    null = mv(
        backend, np.array([[1.0, 1, 0, 0, 0, 0, 0, 0], [2.0, 0, 0, 0, 0, 0, 0, 0]])
    )  # 1 + e1 is null
    with pytest.raises(NotInvertibleError, match=r"not invertible .* at index \(0,\)"):
        null.inverse()
    with pytest.raises(NotInvertibleError):
        mv(backend, np.zeros(8)).inverse()
    # (1 + I)(1 - I) = 2 is invertible even though x x- is not a scalar
    x = mv(backend, np.array([1.0, 0, 0, 0, 0, 0, 0, 1]))
    assert (x * x.inverse()).allclose(Multivector.from_scalar(1.0))


def test_reflect(backend):
    rng = np.random.default_rng(8)
    a, n = rng.normal(size=(2, 500, 3))
    want = a - 2 * np.sum(a * n, -1)[:, None] * n / np.sum(n * n, -1)[:, None]
    got = reflect(backend.asarray(a), backend.asarray(n))
    np.testing.assert_allclose(backend.to_numpy(got), want, atol=1e-13)
    A, Nm = Multivector.from_vector(backend.asarray(a)), Multivector.from_vector(backend.asarray(n))
    np.testing.assert_allclose(backend.to_numpy(reflect(A, Nm).vector), want, atol=1e-13)
    nu = n / np.linalg.norm(n, axis=-1, keepdims=True)
    Nu = Multivector.from_vector(backend.asarray(nu))
    assert reflect(A, Nu).allclose(-Nu * A * Nu, atol=1e-12)
    # outermorphism: reflect(a ^ b) = reflect(a) ^ reflect(b); determinant flips I
    b = Multivector.from_vector(backend.asarray(rng.normal(size=(500, 3))))
    assert reflect(A ^ b, Nm).allclose(reflect(A, Nm) ^ reflect(b, Nm), atol=1e-12)
    It = Multivector(backend.asarray(I.components))
    assert reflect(It, Nm).allclose(-It + 0.0 * A, atol=1e-12)
    with pytest.raises(NotInvertibleError, match="n: zero-length"):
        reflect(backend.asarray(a), backend.asarray(np.zeros(3)))


def test_rotor_bridge(backend):
    R = Rotor.random(
        100, rng=3, like=backend.asarray(np.zeros(1)) if backend.name == "torch" else None
    )
    v = np.random.default_rng(2).normal(size=(100, 3))
    Rm = Multivector.from_rotor(R)
    sand = Rm * Multivector.from_vector(backend.asarray(v)) * ~Rm
    np.testing.assert_allclose(
        backend.to_numpy(sand.vector), backend.to_numpy(R.apply(backend.asarray(v))), atol=1e-14
    )
    np.testing.assert_allclose(
        backend.to_numpy((Rm * 3.0).to_rotor().components),
        backend.to_numpy(R.components),
        atol=1e-15,
    )
    with pytest.raises(NotUnitError, match="odd part"):
        (Rm + Multivector.from_vector(backend.asarray(v))).to_rotor()
    # rotors from the product of two unit vectors
    m, n = Multivector.from_vector([0.0, 0, 1]), Multivector.from_vector([1.0, 0, 0])
    np.testing.assert_allclose(
        (m * n).to_rotor().components, Rotor.from_reflections([0.0, 0, 1], [1.0, 0, 0]).components
    )


# ------------------------------------------------------------------ batches / backends
shapes = st.lists(st.integers(1, 3), min_size=0, max_size=3).map(tuple)


@settings(max_examples=30, deadline=None)
@given(s1=shapes, s2=shapes, seed=st.integers(0, 2**31 - 1))
def test_broadcasting_hypothesis(s1, s2, seed):
    s2 = tuple(1 if i % 2 else d for i, d in enumerate(s2))  # make some axes broadcast
    try:
        out_shape = np.broadcast_shapes(s1, s2)
    except ValueError:
        with pytest.raises(ShapeError, match="batch shapes do not broadcast"):
            Multivector(np.zeros(s1 + (8,))) * Multivector(np.zeros(s2 + (8,)))
        return
    rng = np.random.default_rng(seed)
    a, b = rng.normal(size=s1 + (8,)), rng.normal(size=s2 + (8,))
    got = (Multivector(a) * Multivector(b)).components
    assert got.shape == out_shape + (8,)
    ab, bb = (
        np.broadcast_to(a, out_shape + (8,)).reshape(-1, 8),
        np.broadcast_to(b, out_shape + (8,)).reshape(-1, 8),
    )
    flat = (
        np.stack([(Multivector(x) * Multivector(y)).components for x, y in zip(ab, bb)])
        if len(ab)
        else np.zeros((0, 8))
    )
    np.testing.assert_allclose(got.reshape(-1, 8), flat, atol=1e-13)
    if torch is not None:
        gt = (Multivector(torch.as_tensor(a)) * Multivector(torch.as_tensor(b))).components
        np.testing.assert_allclose(gt.numpy(), got, atol=1e-14)


@pytest.mark.skipif(torch is None, reason="torch not installed")
def test_torch_parity_mixed_and_float32():
    a, b = random_mv(50, 1), random_mv(50, 2)
    for op in (
        lambda x, y: x * y,
        lambda x, y: x ^ y,
        lambda x, y: x | y,
        lambda x, y: x / y,
        lambda x, y: (~x).dual() + y.inverse(),
    ):
        n = op(Multivector(a), Multivector(b)).components
        t = op(Multivector(torch.as_tensor(a)), Multivector(torch.as_tensor(b))).components
        assert isinstance(t, torch.Tensor) and t.dtype == torch.float64
        np.testing.assert_allclose(t.numpy(), n, atol=1e-12)
        m = op(Multivector(a), Multivector(torch.as_tensor(b))).components  # mixed -> torch
        assert isinstance(m, torch.Tensor)
    t32 = Multivector(torch.as_tensor(a, dtype=torch.float32)) * Multivector(
        torch.as_tensor(b, dtype=torch.float32)
    )
    assert t32.components.dtype == torch.float32
    np.testing.assert_allclose(
        t32.components.numpy(), (Multivector(a) * Multivector(b)).components, atol=1e-4
    )
    assert isinstance((e1 * torch.tensor(2.0)).components, torch.Tensor)
    # gradient flows through products
    x = torch.as_tensor(a[:3]).requires_grad_()
    assert torch.autograd.gradcheck(
        lambda c: (Multivector(c) * Multivector(c).inverse()).components, (x,)
    )


def test_accessors_and_errors(backend):
    x = Multivector.from_components(backend.asarray(np.arange(16.0).reshape(2, 8)))
    assert x.shape == (2,) and x[1].shape == ()
    np.testing.assert_array_equal(backend.to_numpy(x.vector), [[1, 2, 3], [9, 10, 11]])
    np.testing.assert_array_equal(backend.to_numpy(x.bivector), [[4, 5, 6], [12, 13, 14]])
    np.testing.assert_array_equal(backend.to_numpy(x.scalar), [0, 8])
    np.testing.assert_array_equal(backend.to_numpy(x.pseudoscalar), [7, 15])
    assert Multivector.from_pseudoscalar(2.0).allclose(I * 2.0)
    assert Multivector.from_bivector([1.0, 2, 3]).allclose(e23 + e31 * 2 + e12 * 3)
    assert allclose(Multivector.from_vector([1.0, 2, 3]), e1 + 2 * e2 + 3 * e3)
    assert "Multivector(shape=(2,)" in repr(x)
    with pytest.raises(ShapeError, match=r"components: expected shape \(\.\.\., 8\), got \(2, 7\)"):
        Multivector.from_components(backend.asarray(np.zeros((2, 7))))
    with pytest.raises(ShapeError, match=r"v: expected shape \(\.\.\., 3\), got \(4,\)"):
        Multivector.from_vector(backend.asarray(np.zeros(4)))
    with pytest.raises(DTypeError, match="other: expected a Multivector, got str"):
        x.gp("e1")
    with pytest.raises(
        ShapeError, match=r"batch shapes do not broadcast: self \(2,\), other \(3,\)"
    ):
        x * Multivector(backend.asarray(np.zeros((3, 8))))
    with pytest.raises(DTypeError, match="k: expected an int grade"):
        x.grade(1.5)
    with pytest.raises(TypeError):
        x ^ 2.0


# ------------------------------------------------------------------ issue 11 / 12 additions
def test_new_products_against_clifford(backend, cl):
    """Right contraction, scalar product and regressive product against clifford."""
    a, b = random_mv(20, 11), random_mv(20, 12)
    ca, cb = a @ P.T, b @ P.T
    A, B = mv(backend, a), mv(backend, b)
    Pi = np.linalg.inv(P)
    for i in range(20):
        x, y = cl.MultiVector(value=ca[i]), cl.MultiVector(value=cb[i])
        np.testing.assert_allclose(comps(backend, A[i].right_contraction(B[i])),
                                   Pi @ (~((~y) << (~x))).value, atol=1e-12)
        np.testing.assert_allclose(backend.to_numpy(A[i].scalar_product(B[i])),
                                   (x * y)(0).value[0], atol=1e-12)
        np.testing.assert_allclose(comps(backend, A[i] & B[i]), Pi @ x.vee(y).value, atol=1e-12)
        np.testing.assert_allclose(comps(backend, A[i] >> B[i]), Pi @ (x * y * ~x).value,
                                   atol=1e-11)
    # the meet of the planes e23 (x = 0) and e31 (y = 0) is the z axis
    m = e23 & e31
    assert np.allclose(m.components, [0, 0, 0, 1, 0, 0, 0, 0])
    assert (Multivector(np.arange(8.0)).dual().undual()).allclose(Multivector(np.arange(8.0)))


def test_textbook_sandwich_and_rotor_interplay(backend):
    from gavision import exp, log
    from gavision.rotor import Rotor

    R = exp(-0.3 * (I * e3))  # rotation by 0.6 rad about e3
    x = R * e1 * ~R
    assert isinstance(x, Multivector)
    np.testing.assert_allclose(x.vector, [np.cos(0.6), np.sin(0.6), 0.0], atol=1e-15)
    assert (R >> e1).allclose(x) and R.apply(e1).allclose(x)
    np.testing.assert_allclose(R.apply([1.0, 0, 0]), x.vector, atol=1e-15)
    # every grade rotates: the bivector e12 (plane of rotation) is invariant, e23 turns
    assert (R >> e12).allclose(e12)
    assert (R >> e23).allclose(Multivector.from_bivector(R.apply([1.0, 0, 0])))
    assert (R >> I).allclose(I)
    # Multivector * Rotor and as_multivector / as_rotor round trips
    Rm = R.as_multivector()
    assert (e1 * R).allclose(e1 * Rm) and (R * e1).allclose(Rm * e1)
    np.testing.assert_array_equal(Rm.as_rotor().components, R.components)
    with pytest.raises(NotUnitError, match="multivector: not a unit even"):
        (Rm * 2.0).as_rotor()
    with pytest.raises(NotUnitError, match="multivector: not a unit even"):
        (Rm + e1 * 1e-3).as_rotor()
    # log returns a Multivector for Multivector input (or when asked)
    Bm = log(Rm)
    assert isinstance(Bm, Multivector) and Bm.allclose(-0.3 * (I * e3))
    assert log(R, as_multivector=True).allclose(Bm)
    np.testing.assert_allclose(log(R), [0.0, 0.0, -0.3], atol=1e-16)
    # torch rotors mix with numpy basis constants
    if backend.name == "torch":
        Rt = Rotor(backend.asarray(R.components))
        xt = Rt * e1 * ~Rt
        assert isinstance(xt.components, torch.Tensor)
        np.testing.assert_allclose(backend.to_numpy(xt.components), x.components, atol=1e-15)


def test_exp_grade_error_with_tolerance():
    from gavision import exp
    from gavision.algebra import GradeError

    R = exp(Multivector.from_bivector([0.1, 0.2, 0.3]))
    # a product's rounding leaves tiny scalar parts: accepted
    B = R * Multivector.from_bivector([0.4, -0.2, 0.1]) * ~R
    assert abs(B.scalar) < 1e-15
    exp(B)
    with pytest.raises(GradeError, match="B: expected a pure bivector"):
        exp(e12 + 1e-6)
    with pytest.raises(ShapeError):  # GradeError is a ShapeError (and a ValueError)
        exp(e1)


def test_value_semantics_ufunc_readonly_str():
    # ndarray * Multivector scales; no object arrays
    out = np.array(2.0) * e1
    assert isinstance(out, Multivector) and out.allclose(e1 * 2.0)
    out = np.float64(3.0) * e12
    assert isinstance(out, Multivector)
    batch = np.array([1.0, 2.0]) * e1
    assert isinstance(batch, Multivector) and batch.shape == (2,)
    # Rotor has no scaling: ndarray * Rotor is refused, not an object array
    with pytest.raises(TypeError):
        np.ones(3) * Rotor.identity()
    # constants are read-only
    with pytest.raises(ValueError):
        e1.components[1] = 5.0
    assert e1.components[1] == 1.0
    # == compares values, never identity
    assert e1 == Multivector.from_vector([1.0, 0, 0])
    assert not (e1 == e2)
    assert e1 != e2
    assert not (e1 == Multivector(np.stack([e1.components] * 2)))
    # blade notation
    assert str(1 + 2 * e12) == "1 + 2 e12"
    assert str(e1 - 0.5 * I) == "e1 - 0.5 I"
    assert str(-e23) == "-e23"
    assert str(Multivector(np.zeros(8))) == "0"
    assert str(Multivector(np.stack([e1.components, e2.components]))) == "['e1', 'e2']"


def test_constructors_reject_nan():
    for fn, name in ((Multivector.from_vector, "v"), (Multivector.from_bivector, "b")):
        with pytest.raises(NonFiniteError, match=f"^{name}:"):
            fn([np.nan, 0.0, 0.0])
    with pytest.raises(NonFiniteError, match="^s:"):
        Multivector.from_scalar(np.inf)
    with pytest.raises(NonFiniteError, match="^p:"):
        Multivector.from_pseudoscalar(np.nan)
    with pytest.raises(NonFiniteError, match="^rotor:"):
        Multivector.from_rotor([np.nan, 0.0, 0.0, 0.0])
    with pytest.raises(NonFiniteError, match="^a:"):
        reflect([np.nan, 0.0, 0.0], [1.0, 0, 0])
    with pytest.raises(NonFiniteError, match="^n:"):
        reflect([1.0, 0.0, 0.0], [np.inf, 0, 0])
    with pytest.raises(NonFiniteError, match="^a:"):
        reflect(Multivector(np.full(8, np.nan)), [1.0, 0, 0])


def test_algebra_does_not_import_rotor():
    import ast
    import pathlib

    import gavision.algebra as alg

    tree = ast.parse(pathlib.Path(alg.__file__).read_text())
    mods = {n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)}
    mods |= {a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
    assert not any(m and m.endswith("rotor") and m != "kernels.rotor" for m in mods), mods  # the value type, not its kernels
