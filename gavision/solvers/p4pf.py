"""Minimal absolute pose with an unknown focal length (P4Pf), vectorised over a batch.

Problem. Given four pixels x_k (principal point subtracted, square pixels) and four world
points X_k, find every (R, t, f), cam_from_world, with

    x_k ~= f (x_c / z_c, y_c / z_c),    (x_c, y_c, z_c) = R X_k R~ + t,    k = 0..3.

Formulation (Larsson, Kukelova, Oskarsson & Astrom, "Making minimal solvers for absolute
pose estimation compact and robust", ICCV 2017, section 4; the problem is Bujnak,
Kukelova & Pajdla, "A general solution to the P4P problem for camera with unknown focal
length", CVPR 2008). Write the projection P = [p1; p2; p3] ~ diag(fx, fy, 1) [R | t]
(rows, 3 x 4) with the aspect left free, and X~ = (X, 1). After scaling the pixels by
f0 = mean |x_k|:

* y_k p1 . X~_k - x_k p2 . X~_k = 0 (the third row of x~ x P X~ = 0) is linear in
  (p1, p2): its 4 x 8 system has a four-dimensional null space, (p1, p2) = N c with N an
  orthonormal basis (the last four columns of the complete Householder QR of its
  transpose) and c = (c1, c2, c3, 1) (an affine chart of P^3);
* for each point one of x_k p3 . X~_k = p1 . X~_k or y_k p3 . X~_k = p2 . X~_k (the one of
  larger |x_k| or |y_k|) is linear in p3 given c: A p3 = B c, so p3 = G c, G = A^-1 B
  (A is singular when the points are coplanar, planar scenes need the homography, and
  when a pixel is exactly the principal point, x_k = y_k = 0: such samples are invalid);
* the rows of the left 3 x 3 block of diag(fx, fy, 1) R are orthogonal:
  p1 . p2 = p1 . p3 = p2 . p3 = 0, three quadrics in (c1, c2, c3).

Three quadrics in three unknowns (the E3Q3 idea of Kukelova, Heller & Pajdla, CVPR 2016,
with this module's own elimination): hide one unknown z (the one whose remaining 3 x 3
block of [x^2, xy, y^2] coefficients is best conditioned) and eliminate the three
quadratic monomials: x^2 = A1 x + B1 y + C1, xy = A2 x + B2 y + C2, y^2 = A3 x + B3 y + C3
(A, B linear and C quadratic in z). The syzygies x (xy) - y (x^2), x (y^2) - y (xy) and
y (x (xy) - y (x^2)), each reduced by the same rules, are three linear forms in (x, y, 1)
whose 3 x 3 polynomial matrix M(z) has det M(z) = the resultant, an octic in z (Bézout:
at most eight solutions). Its real roots (companion-matrix eigenvalues here; Sturm
bisection in the C++ twin ``cpp/include/gavision/p4pf.h``), (x, y, 1) the null vector of
M(z), two Newton steps on the three quadrics; then P from c, the sign that makes
det P[:, :3] > 0, P / |p3|, fx = |p1|, fy = |p2| (times f0), R = rows (p1 / fx, p2 / fy,
p3), t = the last column likewise, and f = (fx + fy) / 2; a candidate whose rows of R have
a cosine above 1e-6 (a root the polish did not reach) is dropped. On exact data the true solution
has fx = fy; :func:`p4pf_best` keeps the candidate of least aspect error
max(|fx / fy - 1|, |fy / fx - 1|) below 1 with the four points in front (the filter of
PoseLib's ``p4pf``).

This is gavision's own implementation (no code taken from PoseLib); the per-point choice
of equation, the scaling by f0 and the aspect filter are the choices PoseLib's ``p4pf.cc``
(BSD-3, Viktor Larsson) also makes.

Everything is written against the array API (numpy, torch) and vectorised over leading
batch dimensions.
"""

from __future__ import annotations

from typing import Any

from .._backend import namespace

Array = Any

__all__ = ["p4pf", "p4pf_best", "three_quadrics", "MAX_SOLUTIONS"]

MAX_SOLUTIONS = 8

# monomials of three unknowns (index 3 = the constant 1), in the order
# [x^2, xy, xz, y^2, yz, z^2, x, y, z, 1]
_MONOMIALS = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2), (0, 3), (1, 3), (2, 3), (3, 3))
# cyclic relabellings (x, y, z) = (c[s0], c[s1], c[s2]): the hidden unknown is c[s2]
_PERMS = ((0, 1, 2), (1, 2, 0), (2, 0, 1))


def _perm_index(s: tuple[int, int, int]) -> list[int]:
    """Index of each relabelled monomial in the original order."""
    full = s + (3,)
    out = []
    for a, b in _MONOMIALS:
        i, j = sorted((full[a], full[b]))
        out.append(_MONOMIALS.index((i, j)))
    return out


_PERM_INDEX = [_perm_index(s) for s in _PERMS]


def _pmul(xp: Any, p: list, q: list) -> list:
    """Product of polynomials given as lists of (...) arrays, lowest degree first."""
    out = [None] * (len(p) + len(q) - 1)
    for i, a in enumerate(p):
        for j, b in enumerate(q):
            out[i + j] = a * b if out[i + j] is None else out[i + j] + a * b
    return out


def _padd(*ps: list, signs: tuple | None = None) -> list:
    n = max(len(p) for p in ps)
    signs = signs if signs is not None else (1.0,) * len(ps)
    out: list = [None] * n
    for p, s in zip(ps, signs):
        for k, a in enumerate(p):
            term = a if s > 0 else -a
            out[k] = term if out[k] is None else out[k] + term
    return out


def _pval(p: list, z: Array) -> Array:
    v = p[-1]
    for a in reversed(p[:-1]):
        v = v * z + a
    return v


def _quadric_values(xp: Any, C: Array, v: Array) -> tuple[Array, Array]:
    """The three quadrics (..., 3) and their Jacobian (..., 3, 3) at v (..., 3)."""
    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    one = xp.ones_like(x)
    zero = xp.zeros_like(x)
    mons = xp.stack([x * x, x * y, x * z, y * y, y * z, z * z, x, y, z, one], -1)
    dx = xp.stack([2 * x, y, z, zero, zero, zero, one, zero, zero, zero], -1)
    dy = xp.stack([zero, x, zero, 2 * y, z, zero, zero, one, zero, zero], -1)
    dz = xp.stack([zero, zero, x, zero, y, 2 * z, zero, zero, one, zero], -1)
    F = xp.sum(C * mons[..., None, :], axis=-1)
    J = xp.stack([xp.sum(C * d[..., None, :], axis=-1) for d in (dx, dy, dz)], -1)
    return F, J


def _octic(xp: Any, C: Array) -> tuple[Any, list]:
    """The resultant det M(z) (9 coefficients, lowest first) and M(z) (3 x 3 lists of
    polynomials) of three quadrics C (..., 3, 10) with z hidden."""
    Q = xp.stack([C[..., 0], C[..., 1], C[..., 3]], -1)  # (..., 3 eq, [x^2, xy, y^2])
    rhs = xp.stack([C[..., k] for k in (6, 2, 7, 4, 9, 8, 5)], -1)  # (..., 3, 7)
    K = -xp.linalg.solve(Q, rhs)  # rows: x^2, xy, y^2 in terms of x, y, 1
    A = [[K[..., r, 0], K[..., r, 1]] for r in range(3)]
    B = [[K[..., r, 2], K[..., r, 3]] for r in range(3)]
    Cc = [[K[..., r, 4], K[..., r, 5], K[..., r, 6]] for r in range(3)]
    A1, A2, A3 = A
    B1, B2, B3 = B
    C1, C2, C3 = Cc
    m = lambda p, q: _pmul(xp, p, q)  # noqa: E731
    # x (xy) - y (x^2)
    s1 = [_padd(m(B2, A2), C2, m(B1, A3), signs=(1, 1, -1)),
          _padd(m(A2, B1), m(B2, B2), m(A1, B2), m(B1, B3), C1, signs=(1, 1, -1, -1, -1)),
          _padd(m(A2, C1), m(B2, C2), m(A1, C2), m(B1, C3), signs=(1, 1, -1, -1))]
    # x (y^2) - y (xy)
    s2 = [_padd(m(A3, A1), m(B3, A2), C3, m(A2, A2), m(B2, A3), signs=(1, 1, 1, -1, -1)),
          _padd(m(A3, B1), m(A2, B2), C2, signs=(1, -1, -1)),
          _padd(m(A3, C1), m(B3, C2), m(A2, C2), m(B2, C3), signs=(1, 1, -1, -1))]
    # y s1, reduced: s1x (xy) + s1y (y^2) + s10 y
    s3 = [_padd(m(s1[0], A2), m(s1[1], A3)),
          _padd(m(s1[0], B2), m(s1[1], B3), s1[2]),
          _padd(m(s1[0], C2), m(s1[1], C3))]
    M = [s1, s2, s3]
    det = None
    for (i, j, k), sg in (((0, 1, 2), 1), ((1, 2, 0), 1), ((2, 0, 1), 1),
                          ((0, 2, 1), -1), ((2, 1, 0), -1), ((1, 0, 2), -1)):
        term = m(m(M[0][i], M[1][j]), M[2][k])
        det = term if det is None else _padd(det, term, signs=(1, sg))
    return det, M


def three_quadrics(coeffs: Array) -> tuple[Array, Array]:
    """All real solutions of three quadrics in three unknowns.

    Solves sum_m C[e, m] mon_m(c1, c2, c3) = 0, e = 0, 1, 2, over the monomials
    [c1^2, c1 c2, c1 c3, c2^2, c2 c3, c3^2, c1, c2, c3, 1] by the octic resultant of the
    module docstring (hidden unknown chosen per problem by conditioning).

    Args:
        coeffs: (..., 3, 10) coefficients.

    Returns:
        ``(solutions (..., 8, 3), valid (..., 8))``; invalid slots are finite.

    Examples:
        >>> import numpy as np
        >>> from gavision.solvers.p4pf import three_quadrics
        >>> rng = np.random.default_rng(0)
        >>> C = rng.normal(size=(3, 10))
        >>> s, ok = three_quadrics(C)
        >>> x, y, z = s[ok].T
        >>> mons = np.stack([x*x, x*y, x*z, y*y, y*z, z*z, x, y, z, np.ones_like(x)])
        >>> bool(np.abs(C @ mons).max() < 1e-9), int(ok.sum()) % 2 == 0
        (True, True)
    """
    xp = namespace(coeffs)
    # each equation scaled to unit norm (the same equations, better balanced blocks)
    cn = xp.linalg.vector_norm(coeffs, axis=-1)[..., None]
    C0 = coeffs / xp.where(cn > 0, cn, 1.0)
    # relabel: pick the hidden unknown whose [x^2, xy, y^2] block is best conditioned
    Cs = [xp.stack([C0[..., i] for i in idx], -1) for idx in _PERM_INDEX]
    scores = []
    for Cp in Cs:
        Q = xp.stack([Cp[..., 0], Cp[..., 1], Cp[..., 3]], -1)
        nrm = xp.sum(Q * Q, axis=(-2, -1))
        scores.append(xp.abs(xp.linalg.det(Q)) / xp.where(nrm > 0, nrm, 1.0) ** 1.5)
    scores = xp.stack(scores, -1)
    k = xp.argmax(scores, axis=-1)
    sel = [(k == q) for q in range(3)]
    C = xp.where(sel[0][..., None, None], Cs[0], xp.where(sel[1][..., None, None], Cs[1], xp.where(sel[2][..., None, None], Cs[2], 0.0)))
    det, M = _octic(xp, C)
    coef = xp.stack(det, -1)  # (..., 9) lowest first
    scale = xp.max(xp.abs(coef), axis=-1, keepdims=True)
    coef = coef / xp.where(scale > 0, scale, 1.0)
    lead = coef[..., 8:9]
    lead_ok = xp.abs(lead[..., 0]) > 1e-14
    lead = xp.where(xp.abs(lead) > 1e-14, lead, 1.0)
    # companion matrix of the monic octic (last column -c_k / c_8)
    shp = coef.shape[:-1]
    comp = xp.zeros(shp + (8, 8), dtype=coef.dtype)
    comp = comp + xp.reshape(xp.eye(8, k=-1, dtype=coef.dtype), (1,) * len(shp) + (8, 8))
    last = -coef[..., :8] / lead
    comp = xp.concat([comp[..., :, :7], last[..., :, None]], axis=-1)
    roots = xp.linalg.eigvals(comp)  # (..., 8) complex
    re, im = xp.real(roots), xp.imag(roots)
    real = (xp.abs(im) <= 1e-3 * xp.maximum(xp.abs(re), 1.0)) & lead_ok[..., None] & xp.isfinite(re)
    z = xp.where(real, re, 0.0)
    # (x, y, 1): the null vector of M(z), the largest cross product of two rows
    Mz = [[_pval([a[..., None] for a in M[i][j]], z) for j in range(3)] for i in range(3)]
    rows = [xp.stack(Mz[i], -1) for i in range(3)]
    crosses = [xp.linalg.cross(rows[a], rows[b]) for a, b in ((0, 1), (0, 2), (1, 2))]
    w = xp.stack([xp.abs(cr[..., 2]) for cr in crosses], -1)
    kb = xp.argmax(w, axis=-1)
    v = xp.where((kb == 0)[..., None], crosses[0], xp.where((kb == 1)[..., None], crosses[1], crosses[2]))
    den = xp.where(v[..., 2] != 0, v[..., 2], 1.0)
    sol = xp.stack([v[..., 0] / den, v[..., 1] / den, z], -1)
    # two Newton steps on the three quadrics
    Cb = C[..., None, :, :]
    for _ in range(2):
        F, J = _quadric_values(xp, Cb, sol)
        jok = (xp.abs(xp.linalg.det(J)) > 1e-300)[..., None]
        Jsafe = xp.where(jok[..., None], J, xp.eye(3, dtype=J.dtype))
        step = xp.linalg.solve(Jsafe, F[..., None])[..., 0]
        step = xp.where(jok & xp.all(xp.isfinite(step), axis=-1, keepdims=True), step, 0.0)
        sol = sol - step
    F, _ = _quadric_values(xp, Cb, sol)
    cscale = xp.max(xp.abs(C), axis=(-2, -1))[..., None]
    mag = 1.0 + xp.sum(sol * sol, axis=-1)
    ok = real & xp.all(xp.isfinite(sol), axis=-1) & (v[..., 2] != 0)
    ok = ok & (xp.max(xp.abs(F), axis=-1) <= 1e-6 * cscale * mag)
    sol = xp.where(ok[..., None], sol, 0.0)
    # undo the relabelling: c[s_a] = sol[a]
    out = []
    for i in range(3):
        comp_i = 0.0
        for q, s in enumerate(_PERMS):
            a = s.index(i)
            comp_i = comp_i + xp.where(sel[q][..., None], sol[..., a], 0.0)
        out.append(comp_i)
    return xp.stack(out, -1), ok


def _householder_null(xp: Any, Mt: Array) -> Array:
    """Orthonormal basis (..., 8, 4) of the null space of Mt (..., 4, 8): the last four
    columns of the complete QR of Mt^T."""
    Q, _ = xp.linalg.qr(xp.matrix_transpose(Mt), mode="complete")
    return Q[..., :, 4:]


def p4pf(points2d: Array, points3d: Array) -> tuple[Array, Array, Array, Array, Array]:
    """Every (R, t, f) of the minimal unknown-focal pose problem on four points.

    Args:
        points2d: (..., 4, 2) pixels with the principal point subtracted.
        points3d: (..., 4, 3) world points (not coplanar).

    Returns:
        ``(R (..., 8, 3, 3), t (..., 8, 3), f (..., 8), aspect (..., 8), valid (..., 8))``:
        cam_from_world rotation matrices, translations and focal lengths (pixels,
        (fx + fy) / 2), the aspect error max(|fx/fy - 1|, |fy/fx - 1|) of each
        candidate (0 on exact data for the true one) and which slots hold a solution.
        No cheirality test (:func:`p4pf_best` applies it).

    Examples:
        >>> import numpy as np
        >>> from gavision.solvers.p4pf import p4pf
        >>> X = np.array([[0.2, 0.1, 5], [1, 0, 6], [0, 1, 4], [1, 1, 7]])
        >>> x = 700.0 * X[:, :2] / X[:, 2:]
        >>> R, t, f, asp, ok = p4pf(x, X)
        >>> i = int(np.argmin(np.where(ok, asp, np.inf)))
        >>> round(float(f[i]), 6), bool(np.allclose(R[i], np.eye(3)))
        (700.0, True)
    """
    xp = namespace(points2d, points3d)
    x = points2d
    X = points3d
    f0 = xp.mean(xp.linalg.vector_norm(x, axis=-1), axis=-1)  # (...)
    f0s = xp.where(f0 > 0, f0, 1.0)
    xs = x / f0s[..., None, None]
    Xh = xp.concat([X, xp.ones_like(X[..., :1])], axis=-1)  # (..., 4, 4)
    u, v = xs[..., 0:1], xs[..., 1:2]
    Mt = xp.concat([v * Xh, -u * Xh], axis=-1)  # (..., 4, 8): y p1.X~ - x p2.X~ = 0
    N = _householder_null(xp, Mt)  # (..., 8, 4)
    N1, N2 = N[..., :4, :], N[..., 4:, :]
    use_x = xp.abs(u) >= xp.abs(v)  # (..., 4, 1)
    a = xp.where(use_x, u, v)
    A = a * Xh
    B = xp.where(use_x, Xh @ N1, Xh @ N2)  # (..., 4, 4)
    dA = xp.linalg.det(A)
    a_ok = xp.abs(dA) > 1e-14 * xp.prod(xp.linalg.vector_norm(A, axis=-1), axis=-1)
    Asafe = xp.where(a_ok[..., None, None], A, xp.eye(4, dtype=A.dtype))
    G = xp.linalg.solve(Asafe, B)  # p3 = G c
    P1, P2, P3 = N1[..., :3, :], N2[..., :3, :], G[..., :3, :]

    def form(U, V):
        S = xp.matrix_transpose(U) @ V
        S = 0.5 * (S + xp.matrix_transpose(S))
        return xp.stack([S[..., 0, 0], 2 * S[..., 0, 1], 2 * S[..., 0, 2], S[..., 1, 1], 2 * S[..., 1, 2],
                         S[..., 2, 2], 2 * S[..., 0, 3], 2 * S[..., 1, 3], 2 * S[..., 2, 3], S[..., 3, 3]], -1)

    coeffs = xp.stack([form(P1, P2), form(P1, P3), form(P2, P3)], -2)
    sol, ok = three_quadrics(coeffs)  # (..., 8, 3)
    c = xp.concat([sol, xp.ones_like(sol[..., :1])], axis=-1)  # (..., 8, 4)
    p1 = xp.sum(N1[..., None, :, :] * c[..., None, :], axis=-1)  # (..., 8, 4)
    p2 = xp.sum(N2[..., None, :, :] * c[..., None, :], axis=-1)
    p3 = xp.sum(G[..., None, :, :] * c[..., None, :], axis=-1)
    P = xp.stack([p1, p2, p3], -2)  # (..., 8, 3, 4)
    sgn = xp.where(xp.linalg.det(P[..., :3]) < 0, -1.0, 1.0)
    n3 = xp.linalg.vector_norm(P[..., 2, :3], axis=-1)
    P = P * (sgn / xp.where(n3 > 0, n3, 1.0))[..., None, None]
    fx = xp.linalg.vector_norm(P[..., 0, :3], axis=-1)
    fy = xp.linalg.vector_norm(P[..., 1, :3], axis=-1)
    fxs = xp.where(fx > 0, fx, 1.0)
    fys = xp.where(fy > 0, fy, 1.0)
    scale = xp.stack([1.0 / fxs, 1.0 / fys, xp.ones_like(fx)], -1)[..., None]
    Pn = P * scale
    R = Pn[..., :3]
    t = Pn[..., 3]
    # the rows of R must be orthogonal (the three quadrics): a root whose polish left them
    # visibly not is dropped
    G = R @ xp.matrix_transpose(R)
    cos = xp.stack([G[..., 0, 1], G[..., 0, 2], G[..., 1, 2]], -1)
    ortho = xp.max(xp.abs(cos), axis=-1) <= 1e-6
    ratio = fxs / fys
    aspect = xp.maximum(xp.abs(ratio - 1.0), xp.abs(1.0 / ratio - 1.0))
    f = 0.5 * (fx + fy) * f0s[..., None]
    ok = ok & a_ok[..., None] & (f0 > 0)[..., None] & (fx > 0) & (fy > 0) & (n3 > 0) & ortho
    ok = ok & xp.all(xp.isfinite(R), axis=(-2, -1)) & xp.all(xp.isfinite(t), axis=-1) & xp.isfinite(f)
    R = xp.where(ok[..., None, None], R, xp.eye(3, dtype=R.dtype))
    t = xp.where(ok[..., None], t, 0.0)
    f = xp.where(ok, f, 0.0)
    aspect = xp.where(ok, aspect, xp.inf)
    return R, t, f, aspect, ok


def p4pf_best(points2d: Array, points3d: Array) -> tuple[Array, Array, Array, Array]:
    """The P4Pf candidate of least aspect error (below 1) with the four points in front.

    Args:
        points2d: (..., 4, 2) pixels with the principal point subtracted.
        points3d: (..., 4, 3) world points.

    Returns:
        ``(R (..., 3, 3), t (..., 3), f (...), valid (...))`` (PoseLib's
        ``p4pf(x, X, filter_solutions=True)``).

    Examples:
        >>> import numpy as np
        >>> from gavision.solvers.p4pf import p4pf_best
        >>> X = np.array([[0.2, 0.1, 5], [1, 0, 6], [0, 1, 4], [1, 1, 7]])
        >>> R, t, f, ok = p4pf_best(800.0 * X[:, :2] / X[:, 2:], X)
        >>> bool(ok), round(float(f), 6)
        (True, 800.0)
    """
    xp = namespace(points2d, points3d)
    R, t, f, aspect, ok = p4pf(points2d, points3d)
    depth = xp.sum(R[..., None, 2, :] * points3d[..., None, :, :], axis=-1) + t[..., 2:3]  # (..., 8, 4)
    ok = ok & xp.all(depth > 0, axis=-1) & (aspect < 1.0)
    score = xp.where(ok, aspect, xp.inf)
    k = xp.argmin(score, axis=-1)
    pick = (xp.arange(MAX_SOLUTIONS) == k[..., None])  # (..., 8)
    Rb = xp.sum(xp.where(pick[..., None, None], R, 0.0), axis=-3)
    tb = xp.sum(xp.where(pick[..., None], t, 0.0), axis=-2)
    fb = xp.sum(xp.where(pick, f, 0.0), axis=-1)
    okb = xp.any(ok, axis=-1)
    Rb = xp.where(okb[..., None, None], Rb, xp.eye(3, dtype=Rb.dtype))
    return Rb, xp.where(okb[..., None], tb, 0.0), xp.where(okb, fb, 0.0), okb
