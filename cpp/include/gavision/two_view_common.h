// Small dense helpers shared by the two-view solvers (essential5.h, fundamental.h,
// homography.h, triangulate.h, two_view_ransac.h): null spaces by Gauss-Jordan elimination
// with full pivoting, symmetric eigen-decomposition by cyclic Jacobi rotations (n <= 9),
// Hartley normalisation and the skew matrix. Header-only, allocation-free, row-major.
//
// Null space. For A (R x C), R < C, Gauss-Jordan elimination with full pivoting brings A to
// [I | B] up to a column permutation P; the C - R columns of P [-B; I] span ker A, which
// modified Gram-Schmidt then orthonormalises (the five-point and seven-point solvers only
// need a basis; orthonormal keeps their polynomial coefficients well scaled).
#pragma once
#include <cmath>
#include <cstddef>

#include "gavision/common.h"
#include "gavision/linalg.h"

namespace gv {
namespace tv {

using la::Mat3;
using la::Vec3;

inline Mat3 skew(Vec3 t) { return {{0.0, -t.z, t.y, t.z, 0.0, -t.x, -t.y, t.x, 0.0}}; }

inline Vec3 normalised(Vec3 v) {
  double n = la::norm(v);
  return n > 0 ? (1.0 / n) * v : v;
}

inline double frob(const Mat3& m) {
  double s = 0.0;
  for (double x : m.a) s += x * x;
  return std::sqrt(s);
}

inline void scale_unit(Mat3& m) {
  double n = frob(m);
  if (n > 0)
    for (double& x : m.a) x /= n;
}

// Orthonormal basis (K = C - P rows of length C) of ker A, A (R x C) row-major (destroyed),
// for A of rank P (P = R: full row rank; P < R: the R - P dependent rows are left out by
// the pivoting). Returns the number of pivots found (numerically) zero: the basis is exact
// only when it is 0.
template <int R, int C, int P = R>
inline int null_space(double* A, double* basis) {
  static_assert(P <= R && P < C, "null_space: P pivot steps on R x C");
  constexpr int K = C - P;
  int colperm[C];
  for (int j = 0; j < C; ++j) colperm[j] = j;
  double amax = 0.0;
  for (int i = 0; i < R * C; ++i) amax = std::fmax(amax, std::fabs(A[i]));
  const double tol = 1e-13 * (amax > 0 ? amax : 1.0);
  int deficient = 0;
  for (int k = 0; k < P; ++k) {
    int pi = k, pj = k;
    double best = -1.0;
    for (int i = k; i < R; ++i)
      for (int j = k; j < C; ++j) {
        double v = std::fabs(A[i * C + j]);
        if (v > best) { best = v; pi = i; pj = j; }
      }
    if (pi != k)
      for (int j = 0; j < C; ++j) { double t = A[k * C + j]; A[k * C + j] = A[pi * C + j]; A[pi * C + j] = t; }
    if (pj != k) {
      for (int i = 0; i < R; ++i) { double t = A[i * C + k]; A[i * C + k] = A[i * C + pj]; A[i * C + pj] = t; }
      int t = colperm[k]; colperm[k] = colperm[pj]; colperm[pj] = t;
    }
    double p = A[k * C + k];
    if (!(std::fabs(p) > tol)) { ++deficient; p = tol; A[k * C + k] = p; }
    double inv = 1.0 / p;
    for (int j = k; j < C; ++j) A[k * C + j] *= inv;
    for (int i = 0; i < R; ++i) {
      if (i == k) continue;
      double f = A[i * C + k];
      if (f == 0.0) continue;
      for (int j = k; j < C; ++j) A[i * C + j] -= f * A[k * C + j];
    }
  }
  // basis vector q: free column R + q set to 1, pivot variables -B
  for (int q = 0; q < K; ++q) {
    double v[C];
    for (int j = 0; j < C; ++j) v[j] = 0.0;
    for (int i = 0; i < P; ++i) v[colperm[i]] = -A[i * C + P + q];
    v[colperm[P + q]] = 1.0;
    for (int j = 0; j < C; ++j) basis[q * C + j] = v[j];
  }
  for (int q = 0; q < K; ++q) {  // modified Gram-Schmidt
    double* b = basis + q * C;
    for (int p = 0; p < q; ++p) {
      const double* a = basis + p * C;
      double d = 0.0;
      for (int j = 0; j < C; ++j) d += a[j] * b[j];
      for (int j = 0; j < C; ++j) b[j] -= d * a[j];
    }
    double n = 0.0;
    for (int j = 0; j < C; ++j) n += b[j] * b[j];
    n = std::sqrt(n);
    if (n > 0)
      for (int j = 0; j < C; ++j) b[j] /= n;
  }
  return deficient;
}

// Symmetric N x N eigen-decomposition by cyclic Jacobi (ascending eigenvalues; vecs row k
// is the eigenvector of vals[k], numpy's eigh column k). Only `A`'s values are read.
template <int N>
inline void eigh(const double* A, double* vals, double* vecs) {
  double a[N][N], v[N][N];
  for (int i = 0; i < N; ++i)
    for (int j = 0; j < N; ++j) {
      a[i][j] = 0.5 * (A[N * i + j] + A[N * j + i]);
      v[i][j] = i == j ? 1.0 : 0.0;
    }
  for (int sweep = 0; sweep < 60; ++sweep) {
    double off = 0.0, diag = 0.0;
    for (int i = 0; i < N; ++i) {
      diag += a[i][i] * a[i][i];
      for (int j = i + 1; j < N; ++j) off += a[i][j] * a[i][j];
    }
    if (off == 0.0 || off <= 1e-40 * diag) break;
    for (int p = 0; p < N - 1; ++p)
      for (int q = p + 1; q < N; ++q) {
        double apq = a[p][q];
        if (apq == 0.0) continue;
        double theta = (a[q][q] - a[p][p]) / (2.0 * apq);
        double t = (theta >= 0 ? 1.0 : -1.0) / (std::fabs(theta) + std::sqrt(theta * theta + 1.0));
        double c = 1.0 / std::sqrt(t * t + 1.0), s = t * c;
        for (int k = 0; k < N; ++k) {
          double akp = a[k][p], akq = a[k][q];
          a[k][p] = c * akp - s * akq;
          a[k][q] = s * akp + c * akq;
        }
        for (int k = 0; k < N; ++k) {
          double apk = a[p][k], aqk = a[q][k];
          a[p][k] = c * apk - s * aqk;
          a[q][k] = s * apk + c * aqk;
        }
        for (int k = 0; k < N; ++k) {
          double vkp = v[k][p], vkq = v[k][q];
          v[k][p] = c * vkp - s * vkq;
          v[k][q] = s * vkp + c * vkq;
        }
      }
  }
  int order[N];
  for (int i = 0; i < N; ++i) order[i] = i;
  for (int i = 1; i < N; ++i)
    for (int j = i; j > 0 && a[order[j]][order[j]] < a[order[j - 1]][order[j - 1]]; --j) {
      int t = order[j]; order[j] = order[j - 1]; order[j - 1] = t;
    }
  for (int k = 0; k < N; ++k) {
    vals[k] = a[order[k]][order[k]];
    for (int i = 0; i < N; ++i) vecs[k * N + i] = v[i][order[k]];
  }
}

// Smallest eigenvector of a symmetric N x N matrix.
template <int N>
inline void smallest_eigenvector(const double* A, double* out) {
  double vals[N], vecs[N * N];
  eigh<N>(A, vals, vecs);
  for (int i = 0; i < N; ++i) out[i] = vecs[i];
}

// Hartley normalisation of 2D points p (n, 2) with optional weights w (n) (null = ones):
// T = [[s, 0, -s cx], [0, s, -s cy], [0, 0, 1]], c the weighted centroid, s = sqrt 2 / mean
// distance to c (as gavision.solvers.fundamental.hartley_normalisation).
struct Similarity2 {
  double s = 1.0, cx = 0.0, cy = 0.0;  // x' = s (x - c)
  Mat3 matrix() const { return {{s, 0.0, -s * cx, 0.0, s, -s * cy, 0.0, 0.0, 1.0}}; }
  Mat3 inverse() const { return {{1.0 / s, 0.0, cx, 0.0, 1.0 / s, cy, 0.0, 0.0, 1.0}}; }
};

template <class T>
inline Similarity2 hartley(const T* p, const double* w, std::ptrdiff_t n, std::ptrdiff_t stride = 2) {
  double sw = 0.0, cx = 0.0, cy = 0.0;
  for (std::ptrdiff_t i = 0; i < n; ++i) {
    double wi = w ? w[i] : 1.0;
    sw += wi;
    cx += wi * double(p[stride * i]);
    cy += wi * double(p[stride * i + 1]);
  }
  sw = std::fmax(sw, 1e-300);
  cx /= sw;
  cy /= sw;
  double d = 0.0;
  for (std::ptrdiff_t i = 0; i < n; ++i) {
    double wi = w ? w[i] : 1.0;
    double dx = double(p[stride * i]) - cx, dy = double(p[stride * i + 1]) - cy;
    d += wi * std::sqrt(dx * dx + dy * dy);
  }
  d /= sw;
  Similarity2 out;
  out.s = std::sqrt(2.0) / (d > 0 ? d : 1.0);
  out.cx = cx;
  out.cy = cy;
  return out;
}

// ---------------------------------------------------------------------------------------
// Real roots of a polynomial c[0] + c[1] x + ... + c[D] x^D (D <= 10): Sturm's theorem
// (the number of sign changes of the Sturm sequence p, p', -rem(., .), ... drops by the
// number of distinct real roots across an interval) isolates each root by bisection of
// Cauchy's bound [-B, B], B = 1 + max |c_i / c_D|; safeguarded Newton then converges inside
// each isolating interval. In the generic case every remainder drops the degree by one, so
// s_{k-1} = (a_k x + b_k) s_k - c_k s_{k+1} (c_k > 0) and the whole sequence is evaluated
// from three numbers a level, bottom up (O(D) a point); otherwise the sequence is kept as
// full polynomials. A cluster of roots closer than rounding comes out once. Returns the
// number of roots written to `roots` (ascending).
inline double poly_eval(const double* c, int d, double x) {
  double v = c[d];
  for (int i = d - 1; i >= 0; --i) v = v * x + c[i];
  return v;
}

// Safeguarded Newton in [lo, hi] (p(lo) has the sign of flo, p(hi) the other): a Newton
// step is taken only when it stays inside the bracket and shrinks faster than bisection
// (Numerical Recipes' rtsafe rule); otherwise the bracket is halved.
inline double bracket_root(const double* c, const double* dc, int d, double lo, double hi, double flo,
                           double tol, double x0) {
  double x = x0, dxold = 2.0 * (hi - lo), dx = dxold;
  for (int it = 0; it < 200; ++it) {
    double f = c[d], fa = std::fabs(c[d]), ax = std::fabs(x);  // p(x) and its rounding scale
    for (int i = d - 1; i >= 0; --i) {
      f = f * x + c[i];
      fa = fa * ax + std::fabs(c[i]);
    }
    double df = poly_eval(dc, d - 1, x);
    if (std::fabs(f) <= 4e-16 * d * fa) return x;  // p(x) is zero to rounding
    if ((f < 0) == (flo < 0)) lo = x; else hi = x;
    double xn;
    double newton = df != 0.0 ? x - f / df : lo;
    if (df == 0.0 || !(newton > lo && newton < hi) || std::fabs(2.0 * f) > std::fabs(dxold * df)) {
      dxold = dx;
      dx = 0.5 * (hi - lo);
      xn = lo + dx;
    } else {
      dxold = dx;
      dx = f / df;
      xn = newton;
    }
    if (std::fabs(xn - x) <= tol * (1.0 + std::fabs(x)) || hi - lo <= tol * (1.0 + std::fabs(x))) return xn;
    x = xn;
  }
  return x;
}

inline int real_roots(const double* coef, int D, double* roots) {
  constexpr int MD = 10;
  while (D > 0 && coef[D] == 0.0) --D;
  if (D <= 0 || D > MD) return 0;
  double S[MD + 1][MD + 1];  // the Sturm sequence, s_0 = p / |c_D|, s_1 = p' / (D |c_D|)
  int deg[MD + 1];
  double bound = 0.0;
  for (int i = 0; i <= D; ++i) S[0][i] = coef[i] / std::fabs(coef[D]);
  for (int i = 0; i < D; ++i) bound = std::fmax(bound, std::fabs(S[0][i]));
  bound = (1.0 + bound) * (1.0 + 1e-12);
  if (!std::isfinite(bound)) return 0;
  deg[0] = D;
  for (int i = 0; i < D; ++i) S[1][i] = S[0][i + 1] * double(i + 1) / double(D);
  deg[1] = D - 1;
  // s_{k+1} = -rem(s_{k-1}, s_k), scaled to a unit leading coefficient (positive scaling
  // keeps the sign changes); the quotient a x + b is kept while the degree drops by one
  double qa[MD + 1], qb[MD + 1], qc[MD + 1];
  bool generic = D >= 2;
  int m = 2;
  for (; m <= D; ++m) {
    double r[MD + 1];
    const int da = deg[m - 2], db = deg[m - 1];
    for (int i = 0; i <= da; ++i) r[i] = S[m - 2][i];
    const double* q = S[m - 1];
    double quo[MD + 1];
    for (int k = da - db; k >= 0; --k) {  // r <- r - (r_top / q_top) x^k q
      const double f = r[k + db] / q[db];
      quo[k] = f;
      for (int i = 0; i <= db; ++i) r[k + i] -= f * q[i];
      r[k + db] = 0.0;
    }
    int dr = db - 1;
    double mx = 0.0;
    for (int i = 0; i <= dr; ++i) mx = std::fmax(mx, std::fabs(r[i]));
    double sc = 0.0;
    for (int i = 0; i <= db; ++i) sc = std::fmax(sc, std::fabs(q[i]));
    while (dr > 0 && std::fabs(r[dr]) <= 1e-14 * sc) --dr;
    if (!(mx > 1e-14 * sc)) { generic = false; break; }  // a common factor (multiple root)
    const double lead = std::fabs(r[dr]) > 0 ? std::fabs(r[dr]) : mx;
    for (int i = 0; i <= dr; ++i) S[m][i] = -r[i] / lead;
    deg[m] = dr;
    if (da - db != 1 || dr != db - 1) generic = false;
    qa[m - 1] = quo[1];
    qb[m - 1] = quo[0];
    qc[m - 1] = lead;
    if (dr == 0) { ++m; break; }
  }
  const int ns = m;
  if (ns != D + 1) generic = false;
  auto changes = [&](double x) {
    double v[MD + 1];
    if (generic) {
      v[D] = S[D][0];
      v[D - 1] = S[D - 1][0] + x * S[D - 1][1];
      for (int k = D - 1; k >= 1; --k) v[k - 1] = (qa[k] * x + qb[k]) * v[k] - qc[k] * v[k + 1];
    } else {
      for (int k = 0; k < ns; ++k) v[k] = poly_eval(S[k], deg[k], x);
    }
    int c = 0;
    double prev = 0.0;
    for (int k = 0; k < ns; ++k) {
      if (v[k] == 0.0) continue;
      if (prev != 0.0 && ((v[k] < 0) != (prev < 0))) ++c;
      prev = v[k];
    }
    return c;
  };
  double dc[MD + 1];
  for (int i = 0; i < D; ++i) dc[i] = S[0][i + 1] * double(i + 1);
  struct Iv { double lo, hi; int clo, chi, depth; };
  Iv stack[64];
  int top = 0, nr = 0;
  stack[top++] = {-bound, bound, changes(-bound), changes(bound), 0};
  while (top > 0 && nr < MD) {
    Iv iv = stack[--top];
    const int cnt = iv.clo - iv.chi;
    if (cnt <= 0) continue;
    if (cnt == 1) {
      const double flo = poly_eval(S[0], D, iv.lo), fhi = poly_eval(S[0], D, iv.hi);
      if (flo == 0.0) { roots[nr++] = iv.lo; continue; }
      if ((flo < 0) != (fhi < 0)) {
        const double x0 = 0.5 * (iv.lo + iv.hi);
        roots[nr++] = bracket_root(S[0], dc, D, iv.lo, iv.hi, flo, 1e-15, x0);
        continue;
      }
    }
    const double mid = 0.5 * (iv.lo + iv.hi);
    if (iv.depth >= 80 || !(mid > iv.lo && mid < iv.hi)) {  // a cluster narrower than rounding
      roots[nr++] = mid;
      continue;
    }
    const int cm = changes(mid);
    if (top + 2 > 64) continue;
    stack[top++] = {mid, iv.hi, cm, iv.chi, iv.depth + 1};
    stack[top++] = {iv.lo, mid, iv.clo, cm, iv.depth + 1};
  }
  // ascending order
  for (int i = 1; i < nr; ++i)
    for (int j = i; j > 0 && roots[j] < roots[j - 1]; --j) { double t = roots[j]; roots[j] = roots[j - 1]; roots[j - 1] = t; }
  return nr;
}

}  // namespace tv
}  // namespace gv
