// Minimal generalized absolute pose (gP3P): three rays of a multi-camera rig, three world
// points; the C++ twin of gavision/solvers/gp3p.py (same equations, same elimination).
//
// Ray k: origin o_k (rig frame), unit direction d_k. The pose rig_from_world (R, t) puts
// the world point X_k on its ray at a positive depth:
//
//     R X_k R~ + t = o_k + lambda_k d_k,    lambda_k > 0,   k = 1, 2, 3.
//
// Distances are invariant, so the depths solve three quadrics (Nistér & Stewénius, "A
// minimal solution to the generalised 3-point pose problem", J. Math. Imaging Vis. 27,
// 2007, reduce the same system to an octic):
//
//     |o_i + lambda_i d_i - o_j - lambda_j d_j|^2 = |X_i - X_j|^2,   (i, j) in {12, 13, 23}.
//
// Elimination: (1,2) - (1,3) gives lambda_1 L = -Q (L linear, Q quadratic in lambda_2,
// lambda_3); substituted into (1,2) it gives F(lambda_2, lambda_3) = 0 of degree 4; the
// (2,3) equation G = 0 is quadratic and monic in lambda_2. Their resultant in lambda_2 is
// R(lambda_3) = F(r1) F(r2) over the roots r1, r2 of G: with F mod G = alpha lambda_2 + beta,
//     R = alpha^2 G0 - alpha beta G1 + beta^2    (G = lambda_2^2 + G1 lambda_2 + G0),
// a polynomial of degree <= 8 (Bézout), formed here by exact polynomial arithmetic in
// x = lambda_3 / rho (rho a depth scale of the sample). The numpy reference evaluates the
// same polynomial as the 6 x 6 Sylvester determinant at 16 points of |x| = 1 and recovers
// it by the DFT. Real roots x > 0 (positive depth): Sturm-sequence bisection (geometric on
// wide brackets) + safeguarded Newton (the reference takes the eigenvalues of the companion
// matrix, and also keeps nearly real complex pairs, |Im| <= 1e-3 |root|; both then polish
// by Newton, so they agree except on such near-double roots). Each root gives lambda_2
// (the root of G that zeroes F), lambda_1 = -Q / L, three Newton steps on the three
// quadrics, and the pose by the three-point rigid solver on the frames (p2 - p1, p3 - p1,
// cross). Up to 8 candidates; a central rig (all origins equal) is the ordinary P3P and is
// handled by the same equations.
#pragma once
#include <algorithm>
#include <cmath>
#include <cstdint>

#include "gavision/pnp_math.h"

namespace gv {
namespace gp3p {

using pnp::M3;
using pnp::Rot4;
using pnp::V3;

constexpr int kMaxSolutions = 8;

// A complex number with plain arithmetic (std::complex's operator* goes through the
// Annex G NaN/inf recovery, __muldc3, ten times slower without -ffast-math).
struct Cx {
  double re = 0.0, im = 0.0;
  Cx() = default;
  constexpr Cx(double r, double i = 0.0) : re(r), im(i) {}
};
inline Cx operator+(Cx a, Cx b) { return {a.re + b.re, a.im + b.im}; }
inline Cx operator-(Cx a, Cx b) { return {a.re - b.re, a.im - b.im}; }
inline Cx operator-(Cx a) { return {-a.re, -a.im}; }
inline Cx operator*(Cx a, Cx b) { return {a.re * b.re - a.im * b.im, a.re * b.im + a.im * b.re}; }
inline Cx& operator+=(Cx& a, Cx b) { a.re += b.re; a.im += b.im; return a; }
inline Cx& operator-=(Cx& a, Cx b) { a.re -= b.re; a.im -= b.im; return a; }
inline double norm2(Cx a) { return a.re * a.re + a.im * a.im; }
inline Cx inverse(Cx a) {
  const double n = norm2(a);
  return {a.re / n, -a.im / n};
}

// li^2 + lj^2 + a li lj + b li + c lj + e  (unit directions)
struct Quadric {
  double a, b, c, e;
};

inline Quadric pair_coeffs(const V3* o, const V3* d, double D2, int i, int j) {
  const V3 dij = o[i] - o[j];
  return {-2.0 * pnp::dot(d[i], d[j]), 2.0 * pnp::dot(d[i], dij), -2.0 * pnp::dot(d[j], dij),
          pnp::dot(dij, dij) - D2};
}

// Product of polynomials (coefficients highest first).
template <class T>
inline void pmul(const T* p, int n, const T* q, int m, T* out) {
  for (int k = 0; k < n + m - 1; ++k) out[k] = T(0);
  for (int i = 0; i < n; ++i)
    for (int j = 0; j < m; ++j) out[i + j] += p[i] * q[j];
}

// F (degree 4) and G (degree 2) in lambda_2 at a given lambda_3, with L and Q.
template <class T>
inline void polys(const Quadric& q12, const Quadric& q13, const Quadric& q23, T l3, T F[5], T G[3], T L[2],
                  T Q[3]) {
  L[0] = T(q12.a);
  L[1] = T(q12.b) - T(q13.a) * l3 - T(q13.b);
  Q[0] = T(1.0);
  Q[1] = T(q12.c);
  Q[2] = T(q12.e) - l3 * l3 - T(q13.c) * l3 - T(q13.e);
  const T A[2] = {T(q12.a), T(q12.b)};
  const T Bp[3] = {T(1.0), T(q12.c), T(q12.e)};
  T QQ[5], QL[4], QLA[5], LL[3], LLB[5];
  pmul(Q, 3, Q, 3, QQ);
  pmul(Q, 3, L, 2, QL);
  pmul(QL, 4, A, 2, QLA);
  pmul(L, 2, L, 2, LL);
  pmul(LL, 3, Bp, 3, LLB);
  for (int k = 0; k < 5; ++k) F[k] = QQ[k] - QLA[k] + LLB[k];
  G[0] = T(1.0);
  G[1] = T(q23.a) * l3 + T(q23.b);
  G[2] = l3 * l3 + T(q23.c) * l3 + T(q23.e);
}

// A polynomial of degree <= 8 in one variable, coefficients lowest first (products are
// truncated at degree 8: the resultant's terms never exceed it).
struct XPoly {
  double c[9] = {0, 0, 0, 0, 0, 0, 0, 0, 0};
  static XPoly constant(double v) { XPoly p; p.c[0] = v; return p; }
  static XPoly monomial(double v, int k) { XPoly p; p.c[k] = v; return p; }
};
inline XPoly operator+(const XPoly& a, const XPoly& b) { XPoly r; for (int k = 0; k < 9; ++k) r.c[k] = a.c[k] + b.c[k]; return r; }
inline XPoly operator-(const XPoly& a, const XPoly& b) { XPoly r; for (int k = 0; k < 9; ++k) r.c[k] = a.c[k] - b.c[k]; return r; }
inline XPoly operator*(double s, const XPoly& a) { XPoly r; for (int k = 0; k < 9; ++k) r.c[k] = s * a.c[k]; return r; }
inline XPoly operator*(const XPoly& a, const XPoly& b) {
  int da = 8, db = 8;
  while (da > 0 && a.c[da] == 0.0) --da;
  while (db > 0 && b.c[db] == 0.0) --db;
  XPoly r;
  for (int i = 0; i <= da; ++i)
    for (int j = 0; j <= db && i + j <= 8; ++j) r.c[i + j] += a.c[i] * b.c[j];
  return r;
}

// Determinant of a complex 6 x 6 matrix (row-major), partial pivoting.
inline Cx det6(Cx A[36]) {
  Cx det(1.0, 0.0);
  for (int c = 0; c < 6; ++c) {
    int p = c;
    double best = norm2(A[6 * c + c]);
    for (int r = c + 1; r < 6; ++r) {
      const double v = norm2(A[6 * r + c]);
      if (v > best) { best = v; p = r; }
    }
    if (!(best > 0.0)) return {0.0, 0.0};
    if (p != c) {
      for (int k = c; k < 6; ++k) std::swap(A[6 * c + k], A[6 * p + k]);
      det = -det;
    }
    const Cx piv = A[6 * c + c];
    det = det * piv;
    const Cx ip = inverse(piv);
    for (int r = c + 1; r < 6; ++r) {
      const Cx f = A[6 * r + c] * ip;
      for (int k = c + 1; k < 6; ++k) A[6 * r + k] -= f * A[6 * c + k];
    }
  }
  return det;
}

// Horner on coefficients lowest first (degree n).
inline double horner(const double* c, int n, double x) {
  double v = c[n];
  for (int k = n - 1; k >= 0; --k) v = v * x + c[k];
  return v;
}

// Real roots of c[0] + c[1] x + ... + c[n] x^n (c[n] != 0, n <= 8) by Sturm-sequence
// bisection and safeguarded Newton; returns their number (distinct roots, ascending);
// `positive`: only the roots in (0, bound].
inline int real_roots(const double* c, int n, double* roots, bool positive = false) {
  if (n <= 0) return 0;
  // Sturm chain, coefficients lowest first; seq[k] of degree deg[k]
  double seq[10][9];
  int deg[10];
  int len = 0;
  for (int k = 0; k <= n; ++k) seq[0][k] = c[k];
  deg[0] = n;
  for (int k = 1; k <= n; ++k) seq[1][k - 1] = k * c[k];
  deg[1] = n - 1;
  len = 2;
  while (deg[len - 1] > 0 && len < 10) {
    // r = rem(seq[len-2], seq[len-1]); next = -r
    double r[9];
    const int da = deg[len - 2], db = deg[len - 1];
    for (int k = 0; k <= da; ++k) r[k] = seq[len - 2][k];
    double scale = 0.0;
    for (int k = 0; k <= da; ++k) scale = std::max(scale, std::fabs(r[k]));
    const double* b = seq[len - 1];
    for (int k = da; k >= db; --k) {
      const double f = r[k] / b[db];
      for (int j = 0; j <= db; ++j) r[k - db + j] -= f * b[j];
      r[k] = 0.0;
    }
    int dr = db - 1;
    double rmax = 0.0;
    for (int k = 0; k <= dr; ++k) rmax = std::max(rmax, std::fabs(r[k]));
    if (!(rmax > 1e-13 * scale)) break;  // a common factor (multiple root): stop the chain
    while (dr > 0 && std::fabs(r[dr]) <= 1e-13 * rmax) --dr;
    for (int k = 0; k <= dr; ++k) seq[len][k] = -r[k];
    deg[len] = dr;
    ++len;
  }
  auto changes = [&](double x) {
    int cnt = 0;
    double prev = 0.0;
    for (int k = 0; k < len; ++k) {
      const double v = horner(seq[k], deg[k], x);
      if (v == 0.0) continue;
      if (prev != 0.0 && ((v < 0) != (prev < 0))) ++cnt;
      prev = v;
    }
    return cnt;
  };
  // Fujiwara's bound on |root|: 2 max_k |c_{n-k} / c_n|^(1/k) (the constant term halved)
  double bound = 0.0;
  for (int k = 1; k <= n; ++k) {
    const double q = std::fabs(c[n - k] / c[n]) * (k == n ? 0.5 : 1.0);
    bound = std::max(bound, std::pow(q, 1.0 / k));
  }
  bound = 2.0 * bound * (1.0 + 1e-12) + 1e-300;
  if (!std::isfinite(bound)) return 0;
  const double lo = positive ? 0.0 : -bound;
  struct Iv {
    double a, b;
    int va, vb;
  };
  Iv stack[64];
  int sp = 0, found = 0;
  stack[sp++] = {lo, bound, changes(lo), changes(bound)};
  while (sp > 0 && found < n) {
    const Iv iv = stack[--sp];
    const int cnt = iv.va - iv.vb;
    if (cnt <= 0) continue;
    const double w = iv.b - iv.a;
    if (cnt == 1) {
      double a = iv.a, b = iv.b, fa = horner(c, n, a), fb = horner(c, n, b);
      double x;
      if (fb == 0.0) {
        x = b;
      } else if ((fa < 0) == (fb < 0)) {
        x = 0.5 * (a + b);  // the root is a double root met at an end (rounding): keep the middle
        for (int it = 0; it < 200 && b - a > 1e-15 * (std::fabs(a) + std::fabs(b)); ++it) {
          const double m = 0.5 * (a + b);
          const int vm = changes(m);
          if (iv.va - vm >= 1) b = m; else a = m;
          x = 0.5 * (a + b);
        }
      } else {
        // shrink a wide positive bracket geometrically first (Newton from far away gains
        // only a factor (1 - 1/n) a step on a degree-n polynomial)
        while (a >= 0 && b > 8.0 * a && b > 1e-300) {
          const double m = a > 0 ? std::sqrt(a * b) : 0.125 * b;
          const double fm = horner(c, n, m);
          if (fm == 0.0) { a = b = m; break; }
          if ((fm < 0) == (fa < 0)) { a = m; fa = fm; } else { b = m; }
        }
        x = 0.5 * (a + b);
        for (int it = 0; it < 100 && a < b; ++it) {
          const double fx = horner(c, n, x);
          if (fx == 0.0) break;
          if ((fx < 0) == (fa < 0)) { a = x; fa = fx; } else { b = x; }
          double dfx = n * c[n];
          for (int k = n - 1; k >= 1; --k) dfx = dfx * x + k * c[k];
          double xn = dfx != 0.0 ? x - fx / dfx : 0.5 * (a + b);
          if (!(xn > a && xn < b)) xn = 0.5 * (a + b);
          if (std::fabs(xn - x) <= 1e-15 * std::max(1.0, std::fabs(x)) || b - a <= 1e-15 * std::max(1.0, std::fabs(x))) {
            x = xn;
            break;
          }
          x = xn;
        }
      }
      roots[found++] = x;
      continue;
    }
    if (w <= 1e-13 * std::max(1e-300, std::fabs(iv.b)) || sp >= 62) {
      roots[found++] = 0.5 * (iv.a + iv.b);  // a cluster of roots: one representative
      continue;
    }
    const double m = (iv.a >= 0 && iv.b > 8.0 * iv.a) ? (iv.a > 0 ? std::sqrt(iv.a * iv.b) : 0.125 * iv.b)
                                                       : 0.5 * (iv.a + iv.b);
    const int vm = changes(m);
    // push the right half first so the roots come out ascending
    stack[sp++] = {m, iv.b, vm, iv.vb};
    stack[sp++] = {iv.a, m, iv.va, vm};
  }
  return found;
}

// Rigid three-point solver on the frames (p2 - p1, p3 - p1, cross) of both triangles:
// dst_k = R src_k + t; false for (near-)collinear triangles (sin(angle) <= 1e3 eps).
inline bool rigid_three(const V3* src, const V3* dst, Rot4& rot, V3& t) {
  const V3 a1 = src[1] - src[0], a2 = src[2] - src[0], a3 = pnp::cross(a1, a2);
  const V3 b1 = dst[1] - dst[0], b2 = dst[2] - dst[0], b3 = pnp::cross(b1, b2);
  const double eps = 1e3 * 2.220446049250313e-16;
  const double na = std::sqrt(pnp::dot(a1, a1) * pnp::dot(a2, a2)), nb = std::sqrt(pnp::dot(b1, b1) * pnp::dot(b2, b2));
  if (!(std::sqrt(pnp::dot(a3, a3)) > eps * na) || !(std::sqrt(pnp::dot(b3, b3)) > eps * nb)) return false;
  // R = B A^-1 with A, B the frames as columns: A^-1 rows are the reciprocal frame
  const V3 r1 = pnp::cross(a2, a3), r2 = pnp::cross(a3, a1), r3 = pnp::cross(a1, a2);
  const double det = pnp::dot(a1, r1);
  if (!(std::fabs(det) > 0) || !std::isfinite(det)) return false;
  const V3 i1 = pnp::div(r1, det), i2 = pnp::div(r2, det), i3 = pnp::div(r3, det);
  const double B[3][3] = {{b1.x, b1.y, b1.z}, {b2.x, b2.y, b2.z}, {b3.x, b3.y, b3.z}};
  const double I[3][3] = {{i1.x, i1.y, i1.z}, {i2.x, i2.y, i2.z}, {i3.x, i3.y, i3.z}};
  M3 M;
  for (int r = 0; r < 3; ++r)
    for (int col = 0; col < 3; ++col) M.m[3 * r + col] = B[0][r] * I[0][col] + B[1][r] * I[1][col] + B[2][r] * I[2][col];
  rot = pnp::matrix_to_rotor(M);
  const M3 Rm = pnp::rotor_to_matrix(rot);
  const V3 ca = (1.0 / 3.0) * (src[0] + src[1] + src[2]);
  const V3 cb = (1.0 / 3.0) * (dst[0] + dst[1] + dst[2]);
  t = cb - pnp::mul(Rm, ca);
  return std::isfinite(rot.w) && std::isfinite(rot.b1) && std::isfinite(rot.b2) && std::isfinite(rot.b3) &&
         std::isfinite(t.x) && std::isfinite(t.y) && std::isfinite(t.z);
}

// All rig_from_world poses that put X_k on the ray (o_k, d_k) (d_k unit); returns how many
// (<= 8) were written to rots / ts (scalar part >= 0, distinct).
inline int solve(const V3* o, const V3* d, const V3* X, Rot4* rots, V3* ts) {
  // normalise: the triangle's size, the first point / origin at 0
  const V3 Xc[3] = {V3{0, 0, 0}, X[1] - X[0], X[2] - X[0]};
  const double s2 = pnp::dot(Xc[1], Xc[1]) + pnp::dot(Xc[2], Xc[2]);
  const double s = std::sqrt(std::max(s2, 1e-300));
  const V3 Xn[3] = {Xc[0], pnp::div(Xc[1], s), pnp::div(Xc[2], s)};
  const V3 on[3] = {V3{0, 0, 0}, pnp::div(o[1] - o[0], s), pnp::div(o[2] - o[0], s)};
  auto D2 = [&](int i, int j) {
    const V3 e = Xn[i] - Xn[j];
    return pnp::dot(e, e);
  };
  const Quadric q12 = pair_coeffs(on, d, D2(0, 1), 0, 1);
  const Quadric q13 = pair_coeffs(on, d, D2(0, 2), 0, 2);
  const Quadric q23 = pair_coeffs(on, d, D2(1, 2), 1, 2);
  auto chord = [&](int i, int j) {
    const V3 e = d[i] - d[j];
    return std::sqrt(D2(i, j)) / std::max(std::sqrt(pnp::dot(e, e)), 1e-12);
  };
  double ch[3] = {chord(0, 1), chord(0, 2), chord(1, 2)};
  std::sort(ch, ch + 3);
  double rho = ch[1];
  if (!(std::isfinite(rho) && rho > 0)) rho = 1.0;

  // resultant at lambda_3 = rho w^k, k = 0..8 (the others are the conjugates)
  // the resultant in closed form, as a polynomial in x = lambda_3 / rho (coefficients lowest
  // first): F mod G = alpha l2 + beta (G is monic in l2), Res = alpha^2 G0 - alpha beta G1 + beta^2
  using P = XPoly;
  const P x = P::monomial(rho, 1);  // lambda_3
  const P L0 = P::constant(q12.b - q13.b) - q13.a * x, L1 = P::constant(q12.a);
  const P Q0 = P::constant(q12.e - q13.e) - q13.c * x - x * x, Q1 = P::constant(q12.c), Q2 = P::constant(1.0);
  const P A0 = P::constant(q12.b), A1 = P::constant(q12.a);
  const P B0 = P::constant(q12.e), B1 = P::constant(q12.c), B2 = P::constant(1.0);
  const P G0 = x * x + q23.c * x + P::constant(q23.e), G1 = q23.a * x + P::constant(q23.b);
  // F = Q^2 - Q L A + L^2 Bp, coefficients of l2^0..l2^4
  const P QL0 = Q0 * L0, QL1 = Q0 * L1 + Q1 * L0, QL2 = Q1 * L1 + Q2 * L0, QL3 = Q2 * L1;
  const P LL0 = L0 * L0, LL1 = 2.0 * (L0 * L1), LL2 = L1 * L1;
  P F[5];
  F[0] = Q0 * Q0 - QL0 * A0 + LL0 * B0;
  F[1] = 2.0 * (Q0 * Q1) - (QL0 * A1 + QL1 * A0) + (LL0 * B1 + LL1 * B0);
  F[2] = (2.0 * (Q0 * Q2) + Q1 * Q1) - (QL1 * A1 + QL2 * A0) + (LL0 * B2 + LL1 * B1 + LL2 * B0);
  F[3] = 2.0 * (Q1 * Q2) - (QL2 * A1 + QL3 * A0) + (LL1 * B2 + LL2 * B1);
  F[4] = Q2 * Q2 - QL3 * A1 + LL2 * B2;
  for (int j = 4; j >= 2; --j) {
    F[j - 1] = F[j - 1] - F[j] * G1;
    F[j - 2] = F[j - 2] - F[j] * G0;
  }
  const P res = F[1] * F[1] * G0 - F[1] * F[0] * G1 + F[0] * F[0];
  double cf[9];
  double cmax = 0.0;
  for (int m = 0; m <= 8; ++m) {
    cf[m] = res.c[m];
    cmax = std::max(cmax, std::fabs(cf[m]));
  }
  if (!(cmax > 0) || !std::isfinite(cmax)) return 0;
  for (int m = 0; m <= 8; ++m) cf[m] /= cmax;
  int deg = 8;
  while (deg > 0 && std::fabs(cf[deg]) < 1e-13) --deg;
  double xr[8];
  const int nr = real_roots(cf, deg, xr, true);  // lambda_3 = rho x > 0

  int count = 0;
  const Quadric qs[3] = {q12, q13, q23};
  const int pi[3] = {0, 0, 1}, pj[3] = {1, 2, 2};
  for (int r = 0; r < nr; ++r) {
    const double l3 = xr[r] * rho;
    double F[5], G[3], L[2], Q[3];
    polys(q12, q13, q23, l3, F, G, L, Q);
    const double disc = G[1] * G[1] - 4.0 * G[2];
    const double sq = std::sqrt(std::max(disc, 0.0));
    const double cand[2] = {(-G[1] + sq) / 2.0, (-G[1] - sq) / 2.0};
    double Fv[2];
    for (int k = 0; k < 2; ++k) {
      const double x = cand[k];
      Fv[k] = std::fabs((((F[0] * x + F[1]) * x + F[2]) * x + F[3]) * x + F[4]);
    }
    const double l2 = Fv[1] < Fv[0] ? cand[1] : cand[0];
    const double Lv = L[0] * l2 + L[1];
    const double Qv = Q[0] * l2 * l2 + Q[1] * l2 + Q[2];
    double lam[3] = {-Qv / (std::fabs(Lv) > 1e-300 ? Lv : 1e-300), l2, l3};
    auto residual = [&](double* res, double* J) {
      for (int p = 0; p < 3; ++p) {
        const Quadric& q = qs[p];
        const double li = lam[pi[p]], lj = lam[pj[p]];
        res[p] = li * li + lj * lj + q.a * li * lj + q.b * li + q.c * lj + q.e;
        if (J) {
          for (int k = 0; k < 3; ++k) J[3 * p + k] = 0.0;
          J[3 * p + pi[p]] = 2 * li + q.a * lj + q.b;
          J[3 * p + pj[p]] = 2 * lj + q.a * li + q.c;
        }
      }
    };
    for (int it = 0; it < 3; ++it) {
      double res[3], J[9];
      residual(res, J);
      const double det = J[0] * (J[4] * J[8] - J[5] * J[7]) - J[1] * (J[3] * J[8] - J[5] * J[6]) +
                         J[2] * (J[3] * J[7] - J[4] * J[6]);
      if (!(std::fabs(det) > 1e-14)) continue;
      // Cramer
      double step[3];
      for (int k = 0; k < 3; ++k) {
        double Jk[9];
        for (int e = 0; e < 9; ++e) Jk[e] = J[e];
        for (int row = 0; row < 3; ++row) Jk[3 * row + k] = res[row];
        step[k] = (Jk[0] * (Jk[4] * Jk[8] - Jk[5] * Jk[7]) - Jk[1] * (Jk[3] * Jk[8] - Jk[5] * Jk[6]) +
                   Jk[2] * (Jk[3] * Jk[7] - Jk[4] * Jk[6])) / det;
      }
      if (std::isfinite(step[0]) && std::isfinite(step[1]) && std::isfinite(step[2]))
        for (int k = 0; k < 3; ++k) lam[k] -= step[k];
    }
    double res[3];
    residual(res, nullptr);
    const double rmax = std::max({std::fabs(res[0]), std::fabs(res[1]), std::fabs(res[2])});
    if (!(rmax <= 1e-7)) continue;
    if (!(lam[0] > 0 && lam[1] > 0 && lam[2] > 0)) continue;
    if (!(std::isfinite(lam[0]) && std::isfinite(lam[1]) && std::isfinite(lam[2]))) continue;
    const V3 P[3] = {on[0] + lam[0] * d[0], on[1] + lam[1] * d[1], on[2] + lam[2] * d[2]};
    Rot4 rot;
    V3 tt;
    if (!rigid_three(Xn, P, rot, tt)) continue;
    // undo the normalisation: t = s t_ + o0 - R X0
    const M3 Rm = pnp::rotor_to_matrix(rot);
    const V3 t = s * tt + o[0] - pnp::mul(Rm, X[0]);
    if (!(std::isfinite(t.x) && std::isfinite(t.y) && std::isfinite(t.z))) continue;
    if (rot.w < 0) rot = Rot4{-rot.w, -rot.b1, -rot.b2, -rot.b3};
    bool dup = false;
    for (int m = 0; m < count && !dup; ++m) {
      const Rot4& q = rots[m];
      const double dm = std::max({std::fabs(rot.w - q.w), std::fabs(rot.b1 - q.b1), std::fabs(rot.b2 - q.b2),
                                  std::fabs(rot.b3 - q.b3)});
      const double dp = std::max({std::fabs(rot.w + q.w), std::fabs(rot.b1 + q.b1), std::fabs(rot.b2 + q.b2),
                                  std::fabs(rot.b3 + q.b3)});
      const V3 e = t - ts[m];
      const double tm = std::max({std::fabs(ts[m].x), std::fabs(ts[m].y), std::fabs(ts[m].z)});
      dup = std::min(dm, dp) < 1e-9 && std::max({std::fabs(e.x), std::fabs(e.y), std::fabs(e.z)}) < 1e-9 * (1 + tm);
    }
    if (dup) continue;
    rots[count] = rot;
    ts[count] = t;
    ++count;
  }
  return count;
}

}  // namespace gp3p
}  // namespace gv
