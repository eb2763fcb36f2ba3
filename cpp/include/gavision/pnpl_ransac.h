// PnPL: camera pose (cam_from_world, x_cam = R X R~ + t) from 2D-3D point and 2D-3D line
// correspondences, one problem per call of PnPLRansac::run: the PnPL Estimator of the one
// RANSAC template (ransac.h), the native twin of gavision/pnpl.py.
//
// Data. Index i < N: a point, pixel u_i, unit bearing b_i = unproject(u_i), world X_i.
// Index N + j: a line, observed image line h_j (homogeneous pixel line through the two
// observed pixels, scaled so h_j0^2 + h_j1^2 = 1), the unit normal l_j = b_j1 x b_j2 /
// |b_j1 x b_j2| of its back-projected plane through the camera centre, world points P_j,
// Q_j on the 3D line (d_j = (Q_j - P_j) / |Q_j - P_j|).
//
// Residuals (squared pixels, the threshold's units; the definitions of pnpl.py):
//   point  r_i^2 = |pi(R X_i R~ + t) - u_i|^2                 (inf behind the camera)
//   line   r_j^2 = (d(P_j)^2 + d(Q_j)^2) / 2,  d(Y) = h_j . (pi(R Y R~ + t), 1)
//          (the mean squared distance of the projected endpoints from the image line; inf
//          when an endpoint is behind the camera).
// MSAC over both kinds with the weights w (points) and w_l (lines).
//
// Minimal samples: three data drawn uniformly from points and lines together (sampler.h),
//   3 points          P3P (p3p.h, Ding et al. 2023; up to 4 poses)
//   2 points + 1 line P2P1L, 1 point + 2 lines P1P2L, 3 lines P3L (up to 8 poses each)
// The three mixed solvers share one reduction: every correspondence is a set of point-on-
// plane constraints a . (R Y + t) = 0 (a point: the planes of its ray; a line: both
// endpoints on its plane l), linear in t, and eliminating t (and the depths) leaves three
// equations LINEAR in the entries of R,
//     tr(G_k^T R) = 0,   k = 1, 2, 3,   the first of rank one: a1 . R c1 = 0,
//   P2P1L (X1 moved to the origin, t = lambda1 b1, v = X2 - X1, n = b1 x b2, p = P - X1):
//     n . R v = 0,   l . R d = 0,   l . R p - (l . b1) m . R v = 0,  m = (b2 x n) / ((b2 x n) . b1)
//     (R v = lambda2 b2 - lambda1 b1 lies in the plane of the two rays; then lambda1 = -m . R v
//     and the line point P on its plane);
//   P1P2L (t = lambda b - R X):
//     l1 . R d1 = 0,  l2 . R d2 = 0,  (l2 . b) l1 . R (P1 - X) - (l1 . b) l2 . R (P2 - X) = 0;
//   P3L:  l_k . R d_k = 0 (k = 1, 2, 3), then t from l_k . t = -l_k . R P_k (3 x 3).
// This is the form of the minimal point/line problems of Kukelova, Heller, Bujnak, Fitzgibbon
// & Pajdla ("Efficient solution to the epipolar geometry ...", and the E3Q3 of "Efficient
// intersection of three quadrics and applications in computer vision", CVPR 2016, which PoseLib
// uses for p2p1ll / p1p2ll / p3ll; up to 8 solutions). Here it is solved by a one-variable
// elimination instead of E3Q3: every R with R c1 orthogonal to a1 is
//     R = Rot_a1(alpha) Rot_e1(beta) R0,    R0 c1 = e1, e1 a unit vector orthogonal to a1,
// so the two other equations read  p_k1(s) cos(beta) + p_k2(s) sin(beta) + p_k0(s) = 0
// (k = 2, 3; p quadratic in s = tan(alpha / 2) after multiplying by 1 + s^2), whence, by
// Cramer's rule and cos^2 + sin^2 = 1, the octic
//     (p22 p30 - p20 p32)^2 + (p20 p31 - p21 p30)^2 - (p21 p32 - p22 p31)^2 = 0
// (the 8 = 2^3 Bezout count of the E3Q3 form). Its real roots (gp3p::real_roots, Sturm +
// Newton) give alpha, Cramer gives beta, two Newton steps on the 2 x 2 system polish both;
// the translation and the depths then follow linearly and a candidate is kept only with
// positive depths (its points, or the sampled line's midpoint for P3L).
//
// LO and the final step: Levenberg-Marquardt (PnPLLM below) on the rotor manifold over the
// inliers (R <- exp(-I omega / 2) R, t <- t + dt, the update of pnp_lm.h), minimising
//     sum_i w_i |pi(x_i) - u_i|^2 + sum_j w_lj sum_{k=1,2} e_jk^2,
// with the observed pixels given (Settings::observed_line_cost, what pnpl.py passes)
//     e_jk = g_j . (o_jk, 1) / |(g_j0, g_j1)|,  g_j = (pi(P_j), 1) x (pi(Q_j), 1):
// the distance of observed pixel o_jk from the projected 3D line (the maximum-likelihood
// cost for pixel noise on the observations, as PoseLib's line refinement); otherwise
//     e_jk = d(P_j), d(Q_j)  (the projected endpoints from the observed line: the MSAC
// residual, and the cost of pnpl.py's reference refinement). Analytic Jacobian through
// CameraModel::project.
#pragma once
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <limits>
#include <vector>

#include "gavision/camera_model.h"
#include "gavision/common.h"
#include "gavision/gp3p.h"
#include "gavision/linalg.h"
#include "gavision/p3p.h"
#include "gavision/pnp_math.h"
#include "gavision/ransac.h"
#include "gavision/ransac_pnp.h"

namespace gv {
namespace pnpl {

using pnp::CameraModel;
using pnp::M3;
using pnp::Rot4;
using pnp::V3;

constexpr int kMaxSolutions = 8;

inline V3 unit(V3 a) {
  const double n = std::sqrt(pnp::dot(a, a));
  return n > 0 ? pnp::div(a, n) : a;
}
inline M3 outer(V3 a, V3 b) {
  return {{a.x * b.x, a.x * b.y, a.x * b.z, a.y * b.x, a.y * b.y, a.y * b.z, a.z * b.x, a.z * b.y, a.z * b.z}};
}
inline M3 axpy(double s, const M3& A, const M3& B) {  // s A + B
  M3 r;
  for (int k = 0; k < 9; ++k) r.m[k] = s * A.m[k] + B.m[k];
  return r;
}
inline double frob(const M3& A, const M3& B) {
  double s = 0.0;
  for (int k = 0; k < 9; ++k) s += A.m[k] * B.m[k];
  return s;
}
// Rot_n(theta) = n n^T + cos(theta) (I - n n^T) + sin(theta) [n]x  (n unit)
inline M3 axis_angle(V3 n, double c, double s) {
  return {{c + (1 - c) * n.x * n.x, (1 - c) * n.x * n.y - s * n.z, (1 - c) * n.x * n.z + s * n.y,
           (1 - c) * n.y * n.x + s * n.z, c + (1 - c) * n.y * n.y, (1 - c) * n.y * n.z - s * n.x,
           (1 - c) * n.z * n.x - s * n.y, (1 - c) * n.z * n.y + s * n.x, c + (1 - c) * n.z * n.z}};
}
inline V3 any_orthogonal(V3 a) {
  const V3 e = std::fabs(a.x) < 0.6 ? V3{1, 0, 0} : (std::fabs(a.y) < 0.6 ? V3{0, 1, 0} : V3{0, 0, 1});
  return unit(pnp::cross(a, e));
}

// All rotations R with a1 . R c1 = 0, <G2, R> = 0, <G3, R> = 0 (a1, c1 unit; see the header
// comment): writes up to 8 to out, returns their number.
inline int rotations_from_linear(V3 a1, V3 c1, M3 G2, M3 G3, M3* out) {
  // normalise the equations (conditioning of the octic)
  const double n2 = std::sqrt(frob(G2, G2)), n3 = std::sqrt(frob(G3, G3));
  if (!(n2 > 0) || !(n3 > 0)) return 0;
  for (int k = 0; k < 9; ++k) { G2.m[k] /= n2; G3.m[k] /= n3; }
  const V3 e1 = any_orthogonal(a1);
  // R0: the rotation taking c1 to e1 (about c1 x e1; a half turn about an orthogonal axis
  // when c1 = -e1)
  const V3 ax = pnp::cross(c1, e1);
  const double sn = std::sqrt(pnp::dot(ax, ax)), cs = pnp::dot(c1, e1);
  const M3 R0 = sn > 1e-12 ? axis_angle(pnp::div(ax, sn), cs, sn)
                           : (cs > 0 ? pnp::identity3() : axis_angle(any_orthogonal(c1), -1.0, 0.0));
  const M3 I = pnp::identity3();
  const M3 A[3] = {outer(a1, a1), axpy(-1.0, outer(a1, a1), I), axis_angle(a1, 0.0, 1.0) /* [a1]x + a a^T */};
  M3 A2 = A[2];
  for (int k = 0; k < 9; ++k) A2.m[k] -= A[0].m[k];  // [a1]x
  const M3 B0 = outer(e1, e1), B1 = axpy(-1.0, outer(e1, e1), I);
  M3 B2 = axis_angle(e1, 0.0, 1.0);
  for (int k = 0; k < 9; ++k) B2.m[k] -= B0.m[k];  // [e1]x
  const M3 Am[3] = {A[0], A[1], A2}, Bm[3] = {B0, B1, B2};
  double C[2][3][3];  // C[k][i][j] = <G_k, A_i B_j R0>
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j) {
      const M3 P = pnp::mul(pnp::mul(Am[i], Bm[j]), R0);
      C[0][i][j] = frob(G2, P);
      C[1][i][j] = frob(G3, P);
    }
  // p_kj(s) (lowest first) = C0 (1 + s^2) + C1 (1 - s^2) + 2 s C2
  double p[2][3][3];
  for (int k = 0; k < 2; ++k)
    for (int j = 0; j < 3; ++j) {
      p[k][j][0] = C[k][0][j] + C[k][1][j];
      p[k][j][1] = 2.0 * C[k][2][j];
      p[k][j][2] = C[k][0][j] - C[k][1][j];
    }
  auto mul2 = [](const double* a, const double* b, double* r) {  // quadratics -> quartic
    for (int k = 0; k < 5; ++k) r[k] = 0.0;
    for (int i = 0; i < 3; ++i)
      for (int j = 0; j < 3; ++j) r[i + j] += a[i] * b[j];
  };
  auto det2 = [&](const double* a, const double* b, const double* c, const double* d, double* r) {
    double x[5], y[5];  // a d - b c
    mul2(a, d, x);
    mul2(b, c, y);
    for (int k = 0; k < 5; ++k) r[k] = x[k] - y[k];
  };
  const double *a = p[0][1], *b = p[0][2], *c = p[0][0], *d = p[1][1], *e = p[1][2], *f = p[1][0];
  double Nc[5], Ns[5], D[5];
  det2(b, c, e, f, Nc);  // b f - c e
  det2(c, a, f, d, Ns);  // c d - a f
  det2(a, b, d, e, D);   // a e - b d
  double poly[9] = {0};
  for (int i = 0; i < 5; ++i)
    for (int j = 0; j < 5; ++j) poly[i + j] += Nc[i] * Nc[j] + Ns[i] * Ns[j] - D[i] * D[j];
  double pmax = 0.0;
  for (double v : poly) pmax = std::max(pmax, std::fabs(v));
  if (!(pmax > 0) || !std::isfinite(pmax)) return 0;
  int deg = 8;
  while (deg > 0 && std::fabs(poly[deg]) <= 1e-14 * pmax) --deg;
  if (deg == 0) return 0;
  double roots[8];
  const int nr = gp3p::real_roots(poly, deg, roots, false);
  int k = 0;
  for (int r = 0; r < nr && k < kMaxSolutions; ++r) {
    const double s = roots[r];
    double ca = (1 - s * s) / (1 + s * s), sa = 2 * s / (1 + s * s);
    const double Dv = gp3p::horner(D, 4, s);
    if (!(std::fabs(Dv) > 1e-300)) continue;
    double cb = gp3p::horner(Nc, 4, s) / Dv, sb = gp3p::horner(Ns, 4, s) / Dv;
    double hb = std::hypot(cb, sb);
    if (!(hb > 0) || !std::isfinite(hb)) continue;
    cb /= hb; sb /= hb;
    // Newton on f_k(alpha, beta) = sum_ij av_i C[k][i][j] bv_j = 0 (k = 2, 3)
    double al = std::atan2(sa, ca), be = std::atan2(sb, cb);
    for (int it = 0; it < 3; ++it) {
      const double av[3] = {1, std::cos(al), std::sin(al)}, da[3] = {0, -std::sin(al), std::cos(al)};
      const double bv[3] = {1, std::cos(be), std::sin(be)}, db[3] = {0, -std::sin(be), std::cos(be)};
      double F[2], J[2][2];
      for (int q = 0; q < 2; ++q) {
        double f0 = 0, fa = 0, fb = 0;
        for (int i = 0; i < 3; ++i)
          for (int j = 0; j < 3; ++j) {
            f0 += av[i] * C[q][i][j] * bv[j];
            fa += da[i] * C[q][i][j] * bv[j];
            fb += av[i] * C[q][i][j] * db[j];
          }
        F[q] = f0; J[q][0] = fa; J[q][1] = fb;
      }
      const double dj = J[0][0] * J[1][1] - J[0][1] * J[1][0];
      if (!(std::fabs(dj) > 1e-300)) break;
      const double dal = (F[0] * J[1][1] - F[1] * J[0][1]) / dj, dbe = (J[0][0] * F[1] - J[1][0] * F[0]) / dj;
      if (!(std::fabs(dal) < 0.1 && std::fabs(dbe) < 0.1)) break;  // not a local correction
      al -= dal;
      be -= dbe;
    }
    const M3 R = pnp::mul(pnp::mul(axis_angle(a1, std::cos(al), std::sin(al)), axis_angle(e1, std::cos(be), std::sin(be))), R0);
    bool fin = true;
    for (double v : R.m) fin = fin && std::isfinite(v);
    if (fin) out[k++] = R;
  }
  return k;
}

using Model = pnp::Model;

// A line datum: plane normal l (unit, camera frame), endpoints P, Q (world), image line h.
struct LineDatum {
  V3 l, P, Q, d;
  double h0, h1, h2;
  double o[4] = {0, 0, 0, 0};  // the two observed pixels (u1, v1, u2, v2)
};

inline Model make_model(const M3& R, V3 t) {
  Rot4 q = pnp::normalize(pnp::matrix_to_rotor(R));
  if (q.w < 0) q = Rot4{-q.w, -q.b1, -q.b2, -q.b3};
  return Model{q, t};
}

// P2P1L: bearings b1, b2, world X1, X2; one line. Up to 8 models with positive depths.
inline int solve_p2p1l(V3 b1, V3 b2, V3 X1, V3 X2, const LineDatum& L, Model* out) {
  const V3 v = X2 - X1;
  const V3 n = unit(pnp::cross(b1, b2));
  const V3 p = L.P - X1;
  const V3 bn2 = pnp::cross(b2, n), bn1 = pnp::cross(b1, n);
  const double den1 = pnp::dot(bn2, b1), den2 = pnp::dot(bn1, b2);
  if (!(std::fabs(den1) > 1e-12) || !(std::fabs(den2) > 1e-12) || !(pnp::dot(v, v) > 0)) return 0;
  const V3 m = pnp::div(bn2, den1);
  const M3 G2 = outer(L.l, L.d);
  const M3 G3 = axpy(-pnp::dot(L.l, b1), outer(m, v), outer(L.l, p));
  M3 Rs[kMaxSolutions];
  const int nr = rotations_from_linear(n, unit(v), G2, G3, Rs);
  int k = 0;
  for (int r = 0; r < nr; ++r) {
    const V3 Rv = pnp::mul(Rs[r], v);
    const double l1 = -pnp::dot(bn2, Rv) / den1, l2 = pnp::dot(bn1, Rv) / den2;
    if (!(l1 > 0 && l2 > 0)) continue;
    out[k++] = make_model(Rs[r], l1 * b1 - pnp::mul(Rs[r], X1));
  }
  return k;
}

// P1P2L: bearing b, world X; two lines.
inline int solve_p1p2l(V3 b, V3 X, const LineDatum& A, const LineDatum& B, Model* out) {
  const double ab = pnp::dot(A.l, b), bb = pnp::dot(B.l, b);
  const M3 G2 = outer(B.l, B.d);
  M3 G3s;
  for (int q = 0; q < 9; ++q) G3s.m[q] = bb * outer(A.l, A.P - X).m[q] - ab * outer(B.l, B.P - X).m[q];
  const double den = ab * ab + bb * bb;
  if (!(den > 1e-24)) return 0;
  M3 Rs[kMaxSolutions];
  const int nr = rotations_from_linear(A.l, A.d, G2, G3s, Rs);
  int k = 0;
  for (int r = 0; r < nr; ++r) {
    const double ea = pnp::dot(A.l, pnp::mul(Rs[r], A.P - X)), eb = pnp::dot(B.l, pnp::mul(Rs[r], B.P - X));
    const double lam = -(ab * ea + bb * eb) / den;
    if (!(lam > 0)) continue;
    out[k++] = make_model(Rs[r], lam * b - pnp::mul(Rs[r], X));
  }
  return k;
}

// P3L: three lines; t from the 3 x 3 system l_k . t = -l_k . R P_k; kept with every
// sampled line's midpoint in front of the camera.
inline int solve_p3l(const LineDatum* L, Model* out) {
  const M3 G2 = outer(L[1].l, L[1].d), G3 = outer(L[2].l, L[2].d);
  const M3 Lm{{L[0].l.x, L[0].l.y, L[0].l.z, L[1].l.x, L[1].l.y, L[1].l.z, L[2].l.x, L[2].l.y, L[2].l.z}};
  const double* a = Lm.m;
  const double det = a[0] * (a[4] * a[8] - a[5] * a[7]) - a[1] * (a[3] * a[8] - a[5] * a[6]) +
                     a[2] * (a[3] * a[7] - a[4] * a[6]);
  if (!(std::fabs(det) > 1e-10)) return 0;  // the three planes share a line: t undetermined
  M3 Rs[kMaxSolutions];
  const int nr = rotations_from_linear(L[0].l, L[0].d, G2, G3, Rs);
  int k = 0;
  for (int r = 0; r < nr; ++r) {
    double rhs[3];
    for (int q = 0; q < 3; ++q) rhs[q] = -pnp::dot(L[q].l, pnp::mul(Rs[r], L[q].P));
    // Cramer
    auto col = [&](int c) {
      double m[9];
      for (int q = 0; q < 9; ++q) m[q] = a[q];
      for (int q = 0; q < 3; ++q) m[3 * q + c] = rhs[q];
      return (m[0] * (m[4] * m[8] - m[5] * m[7]) - m[1] * (m[3] * m[8] - m[5] * m[6]) +
              m[2] * (m[3] * m[7] - m[4] * m[6])) / det;
    };
    const V3 t{col(0), col(1), col(2)};
    bool front = true;
    for (int q = 0; q < 3; ++q) front = front && (pnp::mul(Rs[r], 0.5 * (L[q].P + L[q].Q)) + t).z > 0;
    if (front) out[k++] = make_model(Rs[r], t);
  }
  return k;
}

// The loop's options (ransac.h; the binding builds them with ransac::make_options) and the
// PnPL estimator's own.
struct Settings : ransac::Options {
  int lo_lm_iterations = 10, refine_iterations = 50;
  bool robust = true;  // false: every datum of positive weight is an inlier (ransac=None)
  // LM line cost: false, the projected endpoints' distances from the observed image line
  // (the MSAC residual); true, the observed pixels' distances from the projected line
  bool observed_line_cost = false;
};

// Levenberg-Marquardt over points and lines (see the header comment).
class PnPLLM {
 public:
  PnPLLM(const CameraModel& cam, bool observed_cost = false) : cam_(cam), observed_cost_(observed_cost) {}

  // cost, and with H / g the Gauss-Newton normal equations (omega, t)
  template <class Data>
  double eval(const Data& D, const M3& R, V3 t, const double* wp, const double* wl, double* H, double* g) const {
    double cost = 0.0;
    if (H) for (int k = 0; k < 36; ++k) H[k] = 0.0;
    if (g) for (int k = 0; k < 6; ++k) g[k] = 0.0;
    auto add2 = [&](double w, double r, V3 jw, V3 gr) {
      cost += w * r * r;
      if (!H) return;
      const double J[6] = {jw.x, jw.y, jw.z, gr.x, gr.y, gr.z};
      for (int a = 0; a < 6; ++a) {
        g[a] += w * J[a] * r;
        for (int b = 0; b <= a; ++b) H[6 * a + b] += w * J[a] * J[b];
      }
    };
    auto add = [&](double w, double r, V3 xr, V3 gr) { add2(w, r, pnp::cross(xr, gr), gr); };
    double Jp[6];
    for (std::int64_t i = 0; i < D.n; ++i) {
      if (!(wp[i] > 0)) continue;
      const V3 xr = pnp::mul(R, D.X[i]), xc = xr + t;
      double pu, pv;
      cam_.project(xc.x, xc.y, xc.z, pu, pv, H ? Jp : nullptr);
      add(wp[i], pu - D.u[2 * i], xr, V3{Jp[0], Jp[1], Jp[2]});
      add(wp[i], pv - D.u[2 * i + 1], xr, V3{Jp[3], Jp[4], Jp[5]});
    }
    for (std::int64_t j = 0; j < D.m; ++j) {
      if (!(wl[j] > 0)) continue;
      const LineDatum& L = D.L[j];
      if (observed_cost_) {
        // the observed pixels o_k against the projected line h = (p1, 1) x (p2, 1):
        // r_k = h . (o_k, 1) / |h_{0,1}|, dr / dh = ((o_k, 1) - r_k (h0, h1, 0) / s) / s
        const V3 xa = pnp::mul(R, L.P), xb = pnp::mul(R, L.Q), ca = xa + t, cb = xb + t;
        double Ja[6], Jb[6], x1, y1, x2, y2;
        cam_.project(ca.x, ca.y, ca.z, x1, y1, H ? Ja : nullptr);
        cam_.project(cb.x, cb.y, cb.z, x2, y2, H ? Jb : nullptr);
        const double h[3] = {y1 - y2, x2 - x1, x1 * y2 - y1 * x2};
        const double sn = std::hypot(h[0], h[1]);
        if (!(sn > 0)) continue;
        for (int k = 0; k < 2; ++k) {
          const double ou = L.o[2 * k], ov = L.o[2 * k + 1];
          const double r = (h[0] * ou + h[1] * ov + h[2]) / sn;
          if (!H) { cost += wl[j] * r * r; continue; }
          const double dh[3] = {(ou - r * h[0] / sn) / sn, (ov - r * h[1] / sn) / sn, 1.0 / sn};
          // dh / d(x1, y1, x2, y2): (0, -1, y2), (1, 0, -x2), (0, 1, -y1), (-1, 0, x1)
          const double g1x = -dh[1] + dh[2] * y2, g1y = dh[0] - dh[2] * x2;
          const double g2x = dh[1] - dh[2] * y1, g2y = -dh[0] + dh[2] * x1;
          const V3 ga{g1x * Ja[0] + g1y * Ja[3], g1x * Ja[1] + g1y * Ja[4], g1x * Ja[2] + g1y * Ja[5]};
          const V3 gb{g2x * Jb[0] + g2y * Jb[3], g2x * Jb[1] + g2y * Jb[4], g2x * Jb[2] + g2y * Jb[5]};
          add2(wl[j], r, pnp::cross(xa, ga) + pnp::cross(xb, gb), ga + gb);
        }
        continue;
      }
      for (int e = 0; e < 2; ++e) {
        const V3 xr = pnp::mul(R, e ? L.Q : L.P), xc = xr + t;
        double pu, pv;
        cam_.project(xc.x, xc.y, xc.z, pu, pv, H ? Jp : nullptr);
        const double r = L.h0 * pu + L.h1 * pv + L.h2;
        add(wl[j], r, xr, V3{L.h0 * Jp[0] + L.h1 * Jp[3], L.h0 * Jp[1] + L.h1 * Jp[4], L.h0 * Jp[2] + L.h1 * Jp[5]});
      }
    }
    if (H)
      for (int a = 0; a < 6; ++a)
        for (int b = a + 1; b < 6; ++b) H[6 * a + b] = H[6 * b + a];
    return cost;
  }

  // Refines (R, t) in place; returns the iterations taken (accepted or not).
  template <class Data>
  int refine(const Data& D, M3& R, V3& t, const double* wp, const double* wl, int max_iter) const {
    double H[36], g[6];
    double cost = eval(D, R, t, wp, wl, H, g);
    if (!std::isfinite(cost)) return 0;
    double lambda = 1e-4;
    int it = 0;
    for (; it < max_iter; ++it) {
      double A[36], rhs[6], dx[6];
      double dmax = 0.0;
      for (int a = 0; a < 6; ++a) dmax = std::max(dmax, H[7 * a]);
      if (!(dmax > 0)) break;
      for (int k = 0; k < 36; ++k) A[k] = H[k];
      for (int a = 0; a < 6; ++a) {
        A[7 * a] += lambda * H[7 * a] + 1e-12 * dmax;
        rhs[a] = -g[a];
      }
      la::normal_solve<6>(A, rhs, dx);  // Cholesky, else (not positive definite) LU
      bool fin = true;
      for (double v : dx) fin = fin && std::isfinite(v);
      if (!fin) break;
      const M3 Rn = pnp::mul(pnp::matrix_from_rotvec(dx[0], dx[1], dx[2]), R);
      const V3 tn = t + V3{dx[3], dx[4], dx[5]};
      double Hn[36], gn[6];
      const double cn = eval(D, Rn, tn, wp, wl, Hn, gn);
      const double step = std::sqrt(dx[0] * dx[0] + dx[1] * dx[1] + dx[2] * dx[2]) +
                          std::sqrt(dx[3] * dx[3] + dx[4] * dx[4] + dx[5] * dx[5]) /
                              (1.0 + std::sqrt(pnp::dot(t, t)));
      if (std::isfinite(cn) && cn <= cost) {
        const double dec = cost - cn;
        R = Rn;
        t = tn;
        for (int k = 0; k < 36; ++k) H[k] = Hn[k];
        for (int k = 0; k < 6; ++k) g[k] = gn[k];
        cost = cn;
        lambda = std::max(lambda / 4.0, 1e-12);
        if (dec <= 1e-14 * cost || step < 1e-14) { ++it; break; }
      } else {
        lambda *= 8.0;
        if (lambda > 1e12 || step < 1e-15) { ++it; break; }
      }
    }
    // re-orthonormalise through the rotor
    const Rot4 q = pnp::normalize(pnp::matrix_to_rotor(R));
    R = pnp::rotor_to_matrix(q);
    return it;
  }

 private:
  const CameraModel& cam_;
  bool observed_cost_;
};

// The PnPL Estimator (ransac.h's concept) over one problem.
class PnPLEstimator {
 public:
  using Model = pnpl::Model;
  static constexpr int kSampleSize = 3;
  static constexpr int kMaxModels = kMaxSolutions;

  struct Data {
    std::int64_t n = 0, m = 0;
    const double* u = nullptr;   // (n, 2)
    std::vector<V3> b, X;        // bearings, world points
    std::vector<LineDatum> L;
  };

  PnPLEstimator(const CameraModel& cam, const Settings& S) : cam_(cam), S_(S), lm_(cam, S.observed_line_cost) {}

  // u (n,2) pixels, b (n,3) bearings, X (n,3); lh (m,3) image lines (normalised here), ln
  // (m,3) plane normals, L3 (m,2,3) endpoints; wp (n), wl (m) weights.
  void load(const double* u, const double* b, const double* X, const double* wp, std::int64_t n,
            const double* lh, const double* ln, const double* L3, const double* wl, std::int64_t m,
            const double* l2 = nullptr) {
    D_.n = n; D_.m = m; D_.u = u;
    D_.b.resize(n); D_.X.resize(n); D_.L.resize(m);
    w_.resize(n + m);
    for (std::int64_t i = 0; i < n; ++i) {
      D_.b[i] = V3{b[3 * i], b[3 * i + 1], b[3 * i + 2]};
      D_.X[i] = V3{X[3 * i], X[3 * i + 1], X[3 * i + 2]};
      w_[i] = wp[i];
    }
    for (std::int64_t j = 0; j < m; ++j) {
      LineDatum& Ld = D_.L[j];
      const double s = std::hypot(lh[3 * j], lh[3 * j + 1]);
      const double is = s > 0 ? 1.0 / s : 0.0;
      Ld.h0 = lh[3 * j] * is; Ld.h1 = lh[3 * j + 1] * is; Ld.h2 = lh[3 * j + 2] * is;
      Ld.l = unit(V3{ln[3 * j], ln[3 * j + 1], ln[3 * j + 2]});
      Ld.P = V3{L3[6 * j], L3[6 * j + 1], L3[6 * j + 2]};
      Ld.Q = V3{L3[6 * j + 3], L3[6 * j + 4], L3[6 * j + 5]};
      Ld.d = unit(Ld.Q - Ld.P);
      if (l2)
        for (int q = 0; q < 4; ++q) Ld.o[q] = l2[4 * j + q];
      w_[n + j] = (s > 0) ? wl[j] : 0.0;
    }
  }

  std::int64_t size() const { return D_.n + D_.m; }
  std::int64_t num_points() const { return D_.n; }
  bool valid(std::int64_t i) const { return w_[i] > 0; }
  double weight(std::int64_t i) const { return w_[i] > 0 ? w_[i] : 0.0; }
  const Data& data() const { return D_; }

  int solve(const std::int64_t* idx, Model* out) const {
    std::int64_t pts[3], lns[3];
    int np = 0, nl = 0;
    for (int k = 0; k < 3; ++k) {
      if (idx[k] < D_.n) pts[np++] = idx[k];
      else lns[nl++] = idx[k] - D_.n;
    }
    if (np == 3) {
      double yy[9], XX[9];
      for (int k = 0; k < 3; ++k) {
        const V3 b = D_.b[pts[k]], X = D_.X[pts[k]];
        yy[3 * k] = b.x; yy[3 * k + 1] = b.y; yy[3 * k + 2] = b.z;
        XX[3 * k] = X.x; XX[3 * k + 1] = X.y; XX[3 * k + 2] = X.z;
      }
      pnp::P3PResult pr;
      pnp::p3p_solve(yy, XX, false, false, false, pr);
      int k = 0;
      for (int c = 0; c < 4; ++c)
        if (pr.valid[c]) out[k++] = Model{pr.rot[c], pr.tr[c]};
      return k;
    }
    if (np == 2) return solve_p2p1l(D_.b[pts[0]], D_.b[pts[1]], D_.X[pts[0]], D_.X[pts[1]], D_.L[lns[0]], out);
    if (np == 1) return solve_p1p2l(D_.b[pts[0]], D_.X[pts[0]], D_.L[lns[0]], D_.L[lns[1]], out);
    const LineDatum Ls[3] = {D_.L[lns[0]], D_.L[lns[1]], D_.L[lns[2]]};
    return solve_p3l(Ls, out);
  }

  // squared residual of datum i (see the header comment)
  double residual(const M3& R, V3 t, std::int64_t i) const { return residual_vs(R, t, i, i); }

  // datum i under (R, t) against the target of datum p (the chance test): a point against
  // a pixel or (mixed pairs) an image line, a line's endpoints against an image line or a
  // pixel
  double residual_vs(const M3& R, V3 t, std::int64_t i, std::int64_t p) const {
    const std::int64_t n = D_.n;
    if (i < n) {
      const V3 xc = pnp::mul(R, D_.X[i]) + t;
      if (!(xc.z > 0)) return INFINITY;
      double pu, pv;
      cam_.project(xc.x, xc.y, xc.z, pu, pv, nullptr);
      if (p < n) {
        const double du = pu - D_.u[2 * p], dv = pv - D_.u[2 * p + 1];
        return du * du + dv * dv;
      }
      const LineDatum& H = D_.L[p - n];
      const double d = H.h0 * pu + H.h1 * pv + H.h2;
      return d * d;
    }
    const LineDatum& L = D_.L[i - n];
    double s = 0.0;
    for (int e = 0; e < 2; ++e) {
      const V3 xc = pnp::mul(R, e ? L.Q : L.P) + t;
      if (!(xc.z > 0)) return INFINITY;
      double pu, pv;
      cam_.project(xc.x, xc.y, xc.z, pu, pv, nullptr);
      if (p >= n) {
        const LineDatum& H = D_.L[p - n];
        const double d = H.h0 * pu + H.h1 * pv + H.h2;
        s += d * d;
      } else {
        const double du = pu - D_.u[2 * p], dv = pv - D_.u[2 * p + 1];
        s += du * du + dv * dv;
      }
    }
    return 0.5 * s;
  }

  double score(const Model& mdl, double tau2, bool msac, double bound, std::int64_t* count) const {
    const M3 R = pnp::rotor_to_matrix(mdl.rot);
    const std::int64_t N = size();
    double cost = 0.0;
    std::int64_t cnt = 0;
    for (std::int64_t i = 0; i < N; ++i) {
      if (!(w_[i] > 0)) continue;
      const double r2 = residual(R, mdl.t, i);
      const bool inl = r2 <= tau2;
      cnt += inl;
      cost += w_[i] * (msac ? std::min(r2, tau2) : (inl ? 0.0 : 1.0));
      if ((i & 15) == 15 && !(cost < bound)) return cost;
    }
    *count = cnt;
    return cost;
  }

  void residuals(const Model& mdl, double* r2) const {
    const M3 R = pnp::rotor_to_matrix(mdl.rot);
    for (std::int64_t i = 0; i < size(); ++i) r2[i] = residual(R, mdl.t, i);
  }
  void residuals_paired(const Model& mdl, const std::int64_t* partner, double* r2) const {
    const M3 R = pnp::rotor_to_matrix(mdl.rot);
    for (std::int64_t i = 0; i < size(); ++i) r2[i] = residual_vs(R, mdl.t, i, partner[i]);
  }

  // LM from m on weights w (points then lines); false when the result is not finite
  bool fit(const double* w, Model& mdl, int iters, int* taken = nullptr) const {
    M3 R = pnp::rotor_to_matrix(pnp::normalize(mdl.rot));
    V3 t = mdl.t;
    const int it = lm_.refine(D_, R, t, w, w + D_.n, iters);
    if (taken) *taken = it;
    bool fin = std::isfinite(t.x) && std::isfinite(t.y) && std::isfinite(t.z);
    for (double v : R.m) fin = fin && std::isfinite(v);
    if (!fin) return false;
    mdl = make_model(R, t);
    return true;
  }
  bool local_refit(const double* w, Model& mdl) const { return fit(w, mdl, S_.lo_lm_iterations); }
  bool final_refit(const double* w, Model& mdl) const { return fit(w, mdl, S_.refine_iterations, &final_iters_); }
  int final_iterations() const { return final_iters_; }

 private:
  const CameraModel& cam_;
  const Settings& S_;
  PnPLLM lm_;
  Data D_;
  std::vector<double> w_;
  mutable int final_iters_ = 0;
};

// pnp::RansacOut (the search's report, the model, rmse, status) and the final LM's iterations
struct Out : pnp::RansacOut {
  std::int64_t lm_iterations = 0;
};

// One problem: RANSAC (S.robust) or, without it, the best of the hypotheses by the
// least-squares cost followed by LM on every datum of positive weight. inl (n + m): the
// inlier mask, points then lines.
class PnPLRansac {
 public:
  PnPLRansac(const CameraModel& cam, const Settings& S) : S_(S), est_(cam, S) {}

  Out run(const double* u, const double* b, const double* X, const double* wp, std::int64_t n,
          const double* lh, const double* ln, const double* L3, const double* wl, std::int64_t m,
          std::int64_t problem, std::uint8_t* inl, const double* l2 = nullptr) {
    est_.load(u, b, X, wp, n, lh, ln, L3, wl, m, l2);
    const std::int64_t N = n + m;
    ransac::Options o = S_;
    if (!S_.robust) {  // no search: the best hypothesis by the least-squares cost, LM on every datum
      o.threshold = 1e150;
      o.msac = true;
      o.local_optimization = false;
      o.min_inliers = 0;
      o.significance = 0.0;
    }
    o.prosac = false;
    o.final_refine = true;
    Model model;
    ransac::Report rep;
    Out out;
    static_cast<pnp::RansacOut&>(out) = pnp::run_search(est_, o, problem, model, inl, nullptr, r2_, rep);
    out.lm_iterations = rep.refined ? est_.final_iterations() : 0;
    if (!S_.robust) {  // every datum of positive weight
      for (std::int64_t i = 0; i < N; ++i) inl[i] = est_.valid(i);
      out.num_inliers = 0;
      for (std::int64_t i = 0; i < N; ++i) out.num_inliers += inl[i];
    }
    const bool fin = std::isfinite(model.rot.w) && std::isfinite(model.rot.b1) && std::isfinite(model.rot.b2) &&
                     std::isfinite(model.rot.b3) && std::isfinite(model.t.x) && std::isfinite(model.t.y) &&
                     std::isfinite(model.t.z);
    if (!rep.found || !rep.have_model) {
      out.status = rep.num_valid < 3 ? INSUFFICIENT_WEIGHT : DEGENERATE;
      model = Model{};
      if (!S_.robust || rep.num_valid < 3) for (std::int64_t i = 0; i < N; ++i) inl[i] = 0;
    } else if (!fin) {
      out.status = NON_FINITE;
      model = Model{};
    } else if (S_.robust) {
      out.status = rep.status;
    } else {
      out.status = OK;
    }
    out.success = out.status == OK;
    out.model = model;
    // rmse over the inlier points at the returned pose
    const M3 R = pnp::rotor_to_matrix(model.rot);
    double ss = 0.0;
    std::int64_t k = 0;
    for (std::int64_t i = 0; i < n; ++i)
      if (inl[i]) {
        const double r2 = est_.residual(R, model.t, i);
        if (std::isfinite(r2)) { ss += r2; ++k; }
      }
    out.rmse = std::sqrt(ss / double(std::max<std::int64_t>(k, 1)));
    return out;
  }

 private:
  const Settings& S_;
  PnPLEstimator est_;
  std::vector<double> r2_;
};

}  // namespace pnpl
}  // namespace gv
