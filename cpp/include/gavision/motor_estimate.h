// Motor from any mix of points, lines, planes and point-to-plane pairs, one problem: the
// native path of gavision.estimate_motor (without ransac=); gavision/motor_estimation.py is
// the array-API reference (_centre, _closed_form, _solve, _gauss_newton, _finish) and
// states the algebra. tests/test_motor_estimate_native.py ties the two to tolerance.
//
// 1. Centre src and dst on the weighted means of their anchors (points; feet of the
//    perpendiculars from the origin to lines and planes; point-to-plane points / feet).
// 2. Closed form (linearised psi generalised to the motor): Y' M - M Y = 0 is linear in
//    (R, E); each correspondence gives rows [[P, 0], [Q, D]]; with
//    S_RR = sum w (P^T P + Q^T Q), S_RE = sum w Q^T D, S_EE = sum w D^T D,
//    E = -S_EE^-1 S_RE^T R and R is the eigenvector of the smallest eigenvalue of the Schur
//    complement S_RR - S_RE S_EE^-1 S_RE^T (point-to-plane pairs only enter step 3).
// 3. Gauss-Newton / IRLS on the geometric cost sum_k w_k rho(|r_k|^2) (residuals of the
//    reference's docstring), R <- exp(omega) R, t <- t + tau, in frames where the current
//    motion maps the src centre onto the dst centre; one pass over every correspondence per
//    iteration gives residuals, IRLS weights, H and g.
// 4. The information matrix at the solution, its Jacobi-scaled conditioning, statuses.
#pragma once
#include <cmath>
#include <cstdint>

#include "gavision/common.h"
#include "gavision/linalg.h"
#include "gavision/point_to_plane.h"
#include "gavision/rotor.h"

namespace gv {
namespace motor_est {

enum Kind : int { POINTS = 0, LINES = 1, PLANES = 2, P2PL = 3 };
constexpr int kDimA[4] = {3, 6, 4, 3}, kDimB[4] = {3, 6, 4, 4}, kRes[4] = {3, 6, 4, 1};

struct Set {
  std::int64_t n = 0;
  const double* a = nullptr;  // (n, dimA) src
  const double* b = nullptr;  // (n, dimB) dst
  const double* w = nullptr;  // (n) prior weights or null (ones)
  double* w_out = nullptr;    // (n) final weights
  bool* inl_out = nullptr;    // (n)
  double* sq = nullptr;       // (n) scratch: squared residuals
};

struct Result {
  double r[4], t[3];
  double cost = 0, rmse = 0, cond = 0;
  std::int64_t iters = 0, num_inliers = 0;
  std::int32_t status = OK;
  bool conv = false;
};

inline double wt(const Set& s, std::int64_t i) { return s.w ? s.w[i] : 1.0; }
inline void cross(const double* a, const double* b, double* o) {
  o[0] = a[1] * b[2] - a[2] * b[1], o[1] = a[2] * b[0] - a[0] * b[2], o[2] = a[0] * b[1] - a[1] * b[0];
}
inline double dot3(const double* a, const double* b) { return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]; }

// anchors of correspondence i (src, dst)
inline void anchors(int kind, const double* a, const double* b, double* pa, double* pb) {
  switch (kind) {
    case POINTS:
      for (int k = 0; k < 3; ++k) pa[k] = a[k], pb[k] = b[k];
      break;
    case LINES:
      cross(a, a + 3, pa), cross(b, b + 3, pb);
      break;
    case PLANES:
      for (int k = 0; k < 3; ++k) pa[k] = a[k] * a[3], pb[k] = b[k] * b[3];
      break;
    default:
      for (int k = 0; k < 3; ++k) pa[k] = a[k], pb[k] = b[k] * b[3];
  }
}

// the correspondence shifted to frames centred on ca (src) and cb (dst)
inline void shift(int kind, const double* a, const double* b, const double* ca, const double* cb, double* a2,
                  double* b2) {
  switch (kind) {
    case POINTS:
      for (int k = 0; k < 3; ++k) a2[k] = a[k] - ca[k], b2[k] = b[k] - cb[k];
      break;
    case LINES: {
      double x[3], y[3];
      cross(ca, a, x), cross(cb, b, y);
      for (int k = 0; k < 3; ++k) a2[k] = a[k], a2[3 + k] = a[3 + k] - x[k], b2[k] = b[k], b2[3 + k] = b[3 + k] - y[k];
      break;
    }
    case PLANES:
      for (int k = 0; k < 3; ++k) a2[k] = a[k], b2[k] = b[k];
      a2[3] = a[3] - dot3(a, ca), b2[3] = b[3] - dot3(b, cb);
      break;
    default:
      for (int k = 0; k < 3; ++k) a2[k] = a[k] - ca[k], b2[k] = b[k];
      b2[3] = b[3] - dot3(b, cb);
  }
}

// psi -> b psi - psi a as a 4 x 4 (row-major): [[b - a, -[a + b]x], [0, (b - a)^T]]
inline void seed(const double* a, const double* b, double* m) {
  const double d[3] = {b[0] - a[0], b[1] - a[1], b[2] - a[2]}, s[3] = {a[0] + b[0], a[1] + b[1], a[2] + b[2]};
  const double sk[9] = {0, -s[2], s[1], s[2], 0, -s[0], -s[1], s[0], 0};
  for (int i = 0; i < 3; ++i) {
    m[4 * i] = d[i];
    for (int j = 0; j < 3; ++j) m[4 * i + 1 + j] = -sk[3 * i + j];
  }
  m[12] = 0, m[13] = d[0], m[14] = d[1], m[15] = d[2];
}

// (P, Q, D) of one centred correspondence; returns whether P exists
inline bool blocks(int kind, const double* a, const double* b, double* P, double* Q, double* D) {
  for (int k = 0; k < 16; ++k) D[k] = 0.0;
  if (kind == POINTS) {
    seed(a, b, Q);
    D[1] = D[6] = D[11] = -2.0;  // D[0:3, 1:4] = -2 I
    D[12] = 2.0;                 // D[3, 0] = 2
    return false;
  }
  if (kind == LINES) {
    seed(a, b, P);
    seed(a + 3, b + 3, Q);
    for (int k = 0; k < 16; ++k) D[k] = -P[k];
    return true;
  }
  seed(a, b, P);  // planes
  const double dd = b[3] - a[3];
  for (int k = 0; k < 16; ++k) Q[k] = (k % 5 == 0) ? dd : 0.0;
  const double s[3] = {a[0] + b[0], a[1] + b[1], a[2] + b[2]};
  const double v[3] = {b[0] - a[0], b[1] - a[1], b[2] - a[2]};
  const double sk[9] = {0, -v[2], v[1], v[2], 0, -v[0], -v[1], v[0], 0};
  D[0] = 0, D[1] = -s[0], D[2] = -s[1], D[3] = -s[2];
  for (int i = 0; i < 3; ++i) {
    D[4 * (i + 1)] = s[i];
    for (int j = 0; j < 3; ++j) D[4 * (i + 1) + 1 + j] = -sk[3 * i + j];
  }
  return true;
}

// x = A^-1 B (4 x 4, Gaussian elimination with partial pivoting, as LAPACK's gesv)
inline bool solve4(const double* A, const double* B, double* X) {
  double a[4][8];
  for (int i = 0; i < 4; ++i)
    for (int j = 0; j < 4; ++j) a[i][j] = A[4 * i + j], a[i][4 + j] = B[4 * i + j];
  for (int c = 0; c < 4; ++c) {
    int p = c;
    for (int i = c + 1; i < 4; ++i)
      if (std::fabs(a[i][c]) > std::fabs(a[p][c])) p = i;
    if (a[p][c] == 0.0) return false;
    if (p != c)
      for (int j = 0; j < 8; ++j) std::swap(a[p][j], a[c][j]);
    for (int i = c + 1; i < 4; ++i) {
      const double f = a[i][c] / a[c][c];
      for (int j = c; j < 8; ++j) a[i][j] -= f * a[c][j];
    }
  }
  for (int j = 0; j < 4; ++j)
    for (int i = 3; i >= 0; --i) {
      double s = a[i][4 + j];
      for (int k = i + 1; k < 4; ++k) s -= a[i][k] * X[4 * k + j];
      X[4 * i + j] = s / a[i][i];
    }
  return true;
}

// The closed form on centred sets (scratch: centred copies made on the fly).
inline bool closed_form(const Set* sets, const double* ca, const double* cb, double ridge_tol, double* r,
                        double* t) {
  double srr[16] = {0}, ser[16] = {0}, see[16] = {0};
  bool any = false;
  for (int kind = 0; kind < 3; ++kind) {
    const Set& s = sets[kind];
    for (std::int64_t i = 0; i < s.n; ++i) {
      double a2[6] = {0}, b2[6] = {0}, P[16], Q[16], D[16];
      shift(kind, s.a + kDimA[kind] * i, s.b + kDimB[kind] * i, ca, cb, a2, b2);
      const bool hp = blocks(kind, a2, b2, P, Q, D);
      const double w = wt(s, i);
      for (int x = 0; x < 4; ++x)
        for (int y = 0; y < 4; ++y) {
          double rr = 0, re = 0, ee = 0;
          for (int k = 0; k < 4; ++k) {
            rr += Q[4 * k + x] * Q[4 * k + y] + (hp ? P[4 * k + x] * P[4 * k + y] : 0.0);
            re += Q[4 * k + x] * D[4 * k + y];
            ee += D[4 * k + x] * D[4 * k + y];
          }
          srr[4 * x + y] += w * rr, ser[4 * x + y] += w * re, see[4 * x + y] += w * ee;
        }
      any = true;
    }
  }
  if (!any) {
    r[0] = 1, r[1] = r[2] = r[3] = 0, t[0] = t[1] = t[2] = 0;
    return true;
  }
  const double tr = see[0] + see[5] + see[10] + see[15];
  double A[16], sT[16], X[16], red[16];
  for (int k = 0; k < 16; ++k) A[k] = see[k] + ((k % 5 == 0) ? ridge_tol * tr + 1e-300 : 0.0);
  for (int i = 0; i < 4; ++i)
    for (int j = 0; j < 4; ++j) sT[4 * i + j] = ser[4 * j + i];
  if (!solve4(A, sT, X)) return false;
  for (int i = 0; i < 4; ++i)
    for (int j = 0; j < 4; ++j) {
      double s = 0;
      for (int k = 0; k < 4; ++k) s += ser[4 * i + k] * X[4 * k + j];
      red[4 * i + j] = srr[4 * i + j] - s;
    }
  double sym[16];
  for (int i = 0; i < 4; ++i)
    for (int j = 0; j < 4; ++j) sym[4 * i + j] = 0.5 * (red[4 * i + j] + red[4 * j + i]);
  double vals[4], vecs[4][4];
  la::eigh4(sym, vals, vecs);
  double rr[4], e[4];
  for (int k = 0; k < 4; ++k) rr[k] = vecs[0][k];
  for (int i = 0; i < 4; ++i) {
    double s = 0;
    for (int k = 0; k < 4; ++k) s += X[4 * i + k] * rr[k];
    e[i] = -s;
  }
  const double nr = std::sqrt(rr[0] * rr[0] + rr[1] * rr[1] + rr[2] * rr[2] + rr[3] * rr[3]);
  for (int k = 0; k < 4; ++k) rr[k] /= nr, e[k] /= nr;
  const double de = e[0] * rr[0] + e[1] * rr[1] + e[2] * rr[2] + e[3] * rr[3];
  for (int k = 0; k < 4; ++k) e[k] -= de * rr[k];
  const double rc[4] = {rr[0], -rr[1], -rr[2], -rr[3]};
  double u[4];
  rotor::mul(e, rc, u);
  const double sg = rr[0] < 0 ? -1.0 : 1.0;
  for (int k = 0; k < 4; ++k) r[k] = sg * rr[k];
  for (int k = 0; k < 3; ++k) t[k] = 2.0 * u[k + 1];
  return true;
}

inline double robust(int loss, double sq, double scale) {
  if (loss == p2pl::CAUCHY) return 1.0 / (1.0 + sq / (scale * scale));
  if (loss == p2pl::HUBER) {
    const double r = std::sqrt(sq);
    return r <= scale ? 1.0 : scale / (r > 0 ? r : 1.0);
  }
  return 1.0;
}

// residual (up to 6) and Jacobian rows (6 each; J null: residual only) of one centred
// correspondence at (R, t)
inline int residual(int kind, const double* a, const double* b, const double* R, const double* t, double* res,
                    double* J) {
  auto rot = [&](const double* x, double* y) {
    for (int i = 0; i < 3; ++i) y[i] = R[3 * i] * x[0] + R[3 * i + 1] * x[1] + R[3 * i + 2] * x[2];
  };
  auto skew_rows = [](const double* v, double s, double* rows, int stride, int col) {  // s [v]x into rows
    const double sk[9] = {0, -v[2], v[1], v[2], 0, -v[0], -v[1], v[0], 0};
    for (int i = 0; i < 3; ++i)
      for (int j = 0; j < 3; ++j) rows[stride * i + col + j] = s * sk[3 * i + j];
  };
  if (J)
    for (int k = 0; k < 36; ++k) J[k] = 0.0;
  if (kind == POINTS) {
    double y[3];
    rot(a, y);
    for (int k = 0; k < 3; ++k) res[k] = y[k] + t[k] - b[k];
    if (!J) return 3;
    skew_rows(y, -1.0, J, 6, 0);
    J[3] = J[10] = J[17] = 1.0;
    return 3;
  }
  if (kind == LINES) {
    double d[3], p[3], y[3], yt[3], c[3];
    rot(a, d);
    cross(a, a + 3, p);
    rot(p, y);
    for (int k = 0; k < 3; ++k) yt[k] = y[k] + t[k];
    cross(yt, b, c);
    for (int k = 0; k < 3; ++k) res[k] = d[k] - b[k], res[3 + k] = c[k] - b[3 + k];
    if (!J) return 6;
    skew_rows(d, -1.0, J, 6, 0);
    // low = [[d2]x [y]x, -[d2]x]
    const double* d2 = b;
    const double s2[9] = {0, -d2[2], d2[1], d2[2], 0, -d2[0], -d2[1], d2[0], 0};
    const double sy[9] = {0, -y[2], y[1], y[2], 0, -y[0], -y[1], y[0], 0};
    for (int i = 0; i < 3; ++i)
      for (int j = 0; j < 3; ++j) {
        double v = 0;
        for (int k = 0; k < 3; ++k) v += s2[3 * i + k] * sy[3 * k + j];
        J[6 * (3 + i) + j] = v;
        J[6 * (3 + i) + 3 + j] = -s2[3 * i + j];
      }
    return 6;
  }
  if (kind == PLANES) {
    double n[3], q[3], y[3], yt[3], c[3];
    rot(a, n);
    for (int k = 0; k < 3; ++k) q[k] = a[k] * a[3];
    rot(q, y);
    for (int k = 0; k < 3; ++k) yt[k] = y[k] + t[k], res[k] = n[k] - b[k];
    res[3] = dot3(b, yt) - b[3];
    if (!J) return 4;
    skew_rows(n, -1.0, J, 6, 0);
    cross(y, b, c);
    for (int k = 0; k < 3; ++k) J[18 + k] = c[k], J[21 + k] = b[k];
    return 4;
  }
  double y[3], yt[3], c[3];
  rot(a, y);
  for (int k = 0; k < 3; ++k) yt[k] = y[k] + t[k];
  res[0] = dot3(b, yt) - b[3];
  if (!J) return 1;
  cross(y, b, c);
  for (int k = 0; k < 3; ++k) J[k] = c[k], J[3 + k] = b[k];
  return 1;
}

// one pass over every correspondence: H (36), g (6) with IRLS weights at (R, tc) in the
// frames centred on ca / c2; with final, also the squared residuals and the weights
inline void normal_equations(const Set* sets, const double* ca, const double* c2, const double* R,
                             const double* tc, int loss, double scale, double* H, double* g, bool final) {
  for (int k = 0; k < 36; ++k) H[k] = 0;
  for (int k = 0; k < 6; ++k) g[k] = 0;
  for (int kind = 0; kind < 4; ++kind) {
    const Set& s = sets[kind];
    for (std::int64_t i = 0; i < s.n; ++i) {
      double a2[6] = {0}, b2[6] = {0}, res[6], J[36];
      shift(kind, s.a + kDimA[kind] * i, s.b + kDimB[kind] * i, ca, c2, a2, b2);
      const int m = residual(kind, a2, b2, R, tc, res, J);
      double sq = 0;
      for (int k = 0; k < m; ++k) sq += res[k] * res[k];
      const double w = wt(s, i) * robust(loss, sq, scale);
      if (final) s.sq[i] = sq, s.w_out[i] = w;
      for (int row = 0; row < m; ++row) {
        const double* j = J + 6 * row;
        for (int x = 0; x < 6; ++x) {
          const double wj = w * j[x];
          g[x] += wj * res[row];
          for (int y = 0; y <= x; ++y) H[6 * x + y] += wj * j[y];
        }
      }
    }
  }
  for (int x = 0; x < 6; ++x)
    for (int y = x + 1; y < 6; ++y) H[6 * x + y] = H[6 * y + x];
}

// r_init / t_init (both or neither): start the refinement there instead of at the closed
// form (the reference's _solve(..., init=)).
inline Result estimate(const Set* sets, int loss, double scale, int max_it, double tol, double ridge_tol,
                       double degenerate_tol, const double* r_init = nullptr, const double* t_init = nullptr) {
  Result res;
  // 1. centres and the RMS anchor radius
  double sa[3] = {0, 0, 0}, sb[3] = {0, 0, 0}, sw = 0;
  for (int kind = 0; kind < 4; ++kind) {
    const Set& s = sets[kind];
    for (std::int64_t i = 0; i < s.n; ++i) {
      double pa[3], pb[3];
      anchors(kind, s.a + kDimA[kind] * i, s.b + kDimB[kind] * i, pa, pb);
      const double w = wt(s, i);
      for (int k = 0; k < 3; ++k) sa[k] += w * pa[k], sb[k] += w * pb[k];
      sw += w;
    }
  }
  if (!(sw > 0)) sw = 1.0;
  double ca[3], cb[3];
  for (int k = 0; k < 3; ++k) ca[k] = sa[k] / sw, cb[k] = sb[k] / sw;
  double rad = 0;
  for (int kind = 0; kind < 4; ++kind) {
    const Set& s = sets[kind];
    for (std::int64_t i = 0; i < s.n; ++i) {
      double a2[6] = {0}, b2[6] = {0}, pa[3], pb[3];
      shift(kind, s.a + kDimA[kind] * i, s.b + kDimB[kind] * i, ca, cb, a2, b2);
      anchors(kind, a2, b2, pa, pb);
      rad += wt(s, i) * (dot3(pa, pa) + dot3(pb, pb));
    }
  }
  double length = std::sqrt(rad / (2.0 * sw));
  if (!(length > 0)) length = 1.0;
  // 2. closed form in the centred frames, back to the original ones
  double r[4], t[3], rc[3];
  if (r_init) {
    for (int k = 0; k < 4; ++k) r[k] = r_init[k];
    for (int k = 0; k < 3; ++k) t[k] = t_init[k];
  } else {
    if (!closed_form(sets, ca, cb, ridge_tol, r, t)) r[0] = 1, r[1] = r[2] = r[3] = 0, t[0] = t[1] = t[2] = 0;
    rotor::apply(r, ca, rc);
    for (int k = 0; k < 3; ++k) t[k] = t[k] + cb[k] - rc[k];
  }
  // 3. Gauss-Newton in the frames centred on ca and c2 = R ca + t
  double c2[3], tc[3] = {0, 0, 0}, R[9], H[36], g[6];
  rotor::apply(r, ca, rc);
  for (int k = 0; k < 3; ++k) c2[k] = rc[k] + t[k];
  rotor::to_matrix(r, R, true);
  normal_equations(sets, ca, c2, R, tc, loss, scale, H, g, false);
  for (int it = 0; it < max_it; ++it) {
    double size;
    res.iters += 1;
    if (!motor::gn_step(H, g, r, tc, length, &size)) break;
    res.conv = size <= tol;
    rotor::to_matrix(r, R, true);
    if (res.conv || it + 1 == max_it) break;
    normal_equations(sets, ca, c2, R, tc, loss, scale, H, g, false);
  }
  // 4. back to the original frames; H, residuals and weights where t_c = 0
  motor::uncentre(r, ca, c2, tc, t, rc);
  for (int k = 0; k < 3; ++k) c2[k] = rc[k] + t[k], tc[k] = 0.0;
  normal_equations(sets, ca, c2, R, tc, loss, scale, H, g, true);
  if (r[0] < 0)
    for (int k = 0; k < 4; ++k) r[k] = -r[k];
  double cost = 0, ws = 0;
  const double cut = 9.0 * scale * scale;
  std::int64_t ninl = 0;
  for (int kind = 0; kind < 4; ++kind) {
    const Set& s = sets[kind];
    for (std::int64_t i = 0; i < s.n; ++i) {
      cost += s.w_out[i] * s.sq[i];
      ws += s.w_out[i];
      const bool in = wt(s, i) > 0 && (loss == p2pl::L2 ? s.w_out[i] > 0 : s.sq[i] <= cut);
      s.inl_out[i] = in;
      ninl += in;
    }
  }
  res.cost = cost;
  res.num_inliers = ninl;
  res.rmse = std::sqrt(cost / (ws > 0 ? ws : 1.0));
  res.cond = p2pl::conditioning(H);
  res.status = p2pl::finish(cost, res.cond, degenerate_tol, res.conv, r, t, res.r, res.t);
  return res;
}

}  // namespace motor_est
}  // namespace gv
