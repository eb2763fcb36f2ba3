// Generalized absolute pose of a multi-camera rig: the Estimator of the one RANSAC template
// (ransac.h) and the whole public call of gavision.generalized.
// estimate_generalized_absolute_pose for one problem (the C++ twin of its numpy path).
//
// Camera j: intrinsics (camera_model.h) and cam_from_rig (R_j, t_j); point i, seen by
// camera c(i) at pixel u_i, is the world point X_i; the unknown is rig_from_world (R, t):
//
//     u_i ~= pi_{c(i)}( R_{c(i)} (R X_i R~ + t) R_{c(i)}~ + t_{c(i)} ).
//
// Residual r_i: the pixel reprojection error in point i's own camera (infinite behind it).
// Minimal solver: gP3P (gp3p.h) on the rays o_i = -R_j~ t_j R_j, d_i = R_j~ y_i R_j (y_i the
// unit bearing of u_i). LO / final refit: Levenberg-Marquardt (l2) on the inliers, 10 / 100
// iterations. LM over (d theta, d t), R <- exp(d theta) R (a left rotation by the rotation
// vector d theta), t <- t + d t: each step solves (H + lambda diag(max(diag H, 1e-12)))
// delta = -g with the IRLS-weighted H = J^T W J, g = J^T W r (per residual component, the
// weights rho'(r^2) of gavision.losses); accepted when the weighted cost does not grow
// (lambda / 10, else lambda x 10, from 1e-4), stopped on a relative decrease below 1e-12, a
// step below 1e-12 (1 + max |state|) or lambda above 1e8 on a rejected step (the numpy
// reference's _lm). With x_r = R X R~, d x_rig / d theta = -[x_r]x, so a row's theta part is
// x_r x g with g = R_j^T (d pixel / d x_cam). Covariance: sigma^2 (J^T J)^-1 over the
// inliers at the reported pose, sigma^2 = sum r^2 / (2 n - 6); zeros where 2 n <= 6, J^T J
// is not finite or its condition number reaches 1e14.
#pragma once
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <vector>

#include "gavision/camera_model.h"
#include "gavision/common.h"
#include "gavision/gp3p.h"
#include "gavision/linalg.h"
#include "gavision/pnp_lm.h"
#include "gavision/pnp_math.h"
#include "gavision/ransac.h"

namespace gv {
namespace rig {

using pnp::CameraModel;
using pnp::M3;
using pnp::Rot4;
using pnp::V3;

struct Model {
  Rot4 rot{1, 0, 0, 0};
  V3 t{0, 0, 0};
};

// Eigen-decomposition of a symmetric n x n matrix (n <= 8) by cyclic Jacobi rotations:
// A = V diag(lam) V^T, V's columns the eigenvectors (row-major, V[n * r + c]).
inline void sym_eig(const double* Ain, int n, double* lam, double* V) {
  double A[64];
  for (int i = 0; i < n * n; ++i) A[i] = Ain[i];
  la::jacobi_eig(A, n, V, 50, 1e-32);
  for (int i = 0; i < n; ++i) lam[i] = A[n * i + i];
}

// sigma^2 H^-1 (n x n) with sigma^2 = ss / (2 k - n); zeros where undefined
// (generalized._covariance: 2 k <= n, H not finite, cond(H) >= 1e14).
inline void covariance(const double* H, int n, double ss, std::int64_t k, double* cov) {
  for (int i = 0; i < n * n; ++i) cov[i] = 0.0;
  const double dof = 2.0 * double(k) - n;
  if (!(dof > 0)) return;
  for (int i = 0; i < n * n; ++i)
    if (!std::isfinite(H[i])) return;
  double lam[8], V[64];
  sym_eig(H, n, lam, V);
  double lmax = 0.0, lmin = INFINITY;
  for (int i = 0; i < n; ++i) {
    lmax = std::max(lmax, std::fabs(lam[i]));
    lmin = std::min(lmin, std::fabs(lam[i]));
  }
  if (!(lmin > 0) || !(lmax / lmin < 1e14)) return;
  const double s2 = ss / dof;
  for (int r = 0; r < n; ++r)
    for (int c = 0; c < n; ++c) {
      double acc = 0.0;
      for (int e = 0; e < n; ++e) acc += V[n * r + e] * V[n * c + e] / lam[e];
      cov[n * r + c] = acc * s2;
    }
}

// The mean m (3) of n points X (n, 3) (0 for n = 0) and their centred scatter C (3 x 3)
// = sum (X_i - m)(X_i - m)^T.
inline void centred_scatter(const double* X, std::int64_t n, double* m, double* C) {
  for (int k = 0; k < 3; ++k) m[k] = 0.0;
  for (std::int64_t i = 0; i < n; ++i)
    for (int k = 0; k < 3; ++k) m[k] += X[3 * i + k];
  for (int k = 0; k < 3; ++k) m[k] /= double(std::max<std::int64_t>(n, 1));
  for (int k = 0; k < 9; ++k) C[k] = 0.0;
  for (std::int64_t i = 0; i < n; ++i) {
    const double p[3] = {X[3 * i] - m[0], X[3 * i + 1] - m[1], X[3 * i + 2] - m[2]};
    for (int a = 0; a < 3; ++a)
      for (int b = 0; b < 3; ++b) C[3 * a + b] += p[a] * p[b];
  }
}

// generalized._collinear: the centred points' second singular value below 1e-10 of the
// first (also fewer than two distinct points). The spread off the principal axis is
// computed from the points themselves (not from the eigenvalues of the scatter, which
// would lose it below 1e-8 relative).
inline bool collinear(const double* X, std::int64_t n) {
  if (n < 2) return true;
  double m[3], C[9];
  centred_scatter(X, n, m, C);
  double lam[3], V[9];
  sym_eig(C, 3, lam, V);
  int k0 = 0;
  for (int k = 1; k < 3; ++k)
    if (lam[k] > lam[k0]) k0 = k;
  if (!(lam[k0] > 0) || !std::isfinite(lam[k0])) return true;
  const double e[3] = {V[k0], V[3 + k0], V[6 + k0]};
  double P[9] = {0};
  for (std::int64_t i = 0; i < n; ++i) {
    double p[3] = {X[3 * i] - m[0], X[3 * i + 1] - m[1], X[3 * i + 2] - m[2]};
    const double a = p[0] * e[0] + p[1] * e[1] + p[2] * e[2];
    for (int c = 0; c < 3; ++c) p[c] -= a * e[c];
    for (int a2 = 0; a2 < 3; ++a2)
      for (int b = 0; b < 3; ++b) P[3 * a2 + b] += p[a2] * p[b];
  }
  double lp[3];
  pnp::sym3_eigvals(P, lp);
  const double s0 = std::sqrt(lam[k0]), s1 = std::sqrt(std::max(lp[2], 0.0));
  return !(s1 > 1e-10 * std::max(s0, 1e-300));
}

// One residual component e (weight wc, Jacobian row of P entries) into the packed upper
// triangle h (P (P + 1) / 2 entries) of J^T W J and into g = J^T W r.
template <int P>
inline void accumulate(const double* row, double wc, double e, double* h, double* g) {
  int k = 0;
  for (int p = 0; p < P; ++p) {
    g[p] += row[p] * wc * e;
    for (int q = p; q < P; ++q) h[k++] += wc * row[p] * row[q];
  }
}

// The packed upper triangle h and gg as the full symmetric H (P x P) and g (P).
template <int P>
inline void unpack(const double* h, const double* gg, double* H, double* g) {
  int k = 0;
  for (int p = 0; p < P; ++p)
    for (int q = p; q < P; ++q) {
      H[P * p + q] = h[k];
      H[P * q + p] = h[k];
      ++k;
    }
  for (int p = 0; p < P; ++p) g[p] = gg[p];
}

// The LM of the header comment on (R, t) and, with P = 7, a focal length f (the seventh
// parameter d log f: f <- f exp(d log f)); with P = 6, f is carried unchanged.
// eval(R, t, f, H, g) returns the weighted cost and writes the normal equations (P x P, P).
// (R, t, f) updated in place; false when the result is not finite.
template <int P, class Eval>
inline bool lm_pose(M3& R, V3& t, double& f, int iters, const Eval& eval) {
  static_assert(P == 6 || P == 7, "lm_pose: (d theta, d t) or (d theta, d t, d log f)");
  double H[P * P], g[P];
  double cost = eval(R, t, f, H, g);
  double lam = 1e-4;
  for (int it = 0; it < iters; ++it) {
    double A[P * P], delta[P];
    bool fin = true;
    for (int e = 0; e < P * P; ++e) A[e] = H[e];
    for (int p = 0; p < P; ++p) A[(P + 1) * p] += lam * std::max(H[(P + 1) * p], 1e-12);
    for (int e = 0; e < P * P; ++e) fin = fin && std::isfinite(A[e]);
    if (fin) {
      la::normal_solve<P>(A, g, delta);
      for (int p = 0; p < P; ++p) delta[p] = -delta[p];
    } else {
      for (int p = 0; p < P; ++p) delta[p] = 0.0;
    }
    const M3 Rn = pnp::mul(pnp::matrix_from_rotvec(delta[0], delta[1], delta[2]), R);
    const V3 tn{t.x + delta[3], t.y + delta[4], t.z + delta[5]};
    const double fn = P > 6 ? f * std::exp(delta[P - 1]) : f;
    double H2[P * P], g2[P];
    const double c2 = eval(Rn, tn, fn, H2, g2);
    const bool better = std::isfinite(c2) && c2 <= cost;
    const double rel = (cost - c2) / std::max(cost, 1e-300);
    if (better) {
      R = Rn;
      t = tn;
      f = fn;
      for (int e = 0; e < P * P; ++e) H[e] = H2[e];
      for (int p = 0; p < P; ++p) g[p] = g2[p];
      cost = c2;
    }
    double dmax = 0.0, smax = 0.0;
    for (int p = 0; p < P; ++p) dmax = std::max(dmax, std::fabs(delta[p]));
    for (int e = 0; e < 9; ++e) smax = std::max(smax, std::fabs(R.m[e]));
    smax = std::max({smax, std::fabs(t.x), std::fabs(t.y), std::fabs(t.z)});
    if (P > 6) smax = std::max(smax, std::fabs(f));
    const bool small = dmax < 1e-12 * (1.0 + smax);
    const bool conv = (better && rel < 1e-12) || small || (!better && lam > 1e8);
    lam = better ? std::max(lam / 10.0, 1e-12) : lam * 10.0;
    if (conv) break;
  }
  bool fin = std::isfinite(t.x) && std::isfinite(t.y) && std::isfinite(t.z) && (P == 6 || std::isfinite(f));
  for (int e = 0; e < 9; ++e) fin = fin && std::isfinite(R.m[e]);
  return fin;
}

// ransac.h's score over n squared residuals r2(i): MSAC sum min(r2, tau2), returned early
// (a value >= bound) at a multiple of 64 points once it reaches bound; else the RANSAC
// outlier count (NaN when a residual is NaN). *count: the points with r2 <= tau2.
template <class R2>
inline double score_r2(std::int64_t n, const R2& r2_of, double tau2, bool msac, double bound,
                       std::int64_t* count) {
  constexpr std::int64_t kCheck = 64;
  double cost = 0.0;
  std::int64_t cnt = 0;
  bool nan = false;
  for (std::int64_t i = 0; i < n; ++i) {
    const double r2 = r2_of(i);
    const bool inl = r2 <= tau2;
    cnt += inl;
    if (msac) {
      cost += std::min(r2, tau2);
    } else {
      cost += inl ? 0.0 : 1.0;
      nan |= std::isnan(r2);
    }
    if (msac && ((i + 1) % kCheck) == 0 && !(cost < bound)) return cost;
  }
  *count = cnt;
  return nan ? NAN : cost;
}

// Squared residuals (n) in place -> pixel errors, inf where not finite.
inline void r2_to_errors(std::int64_t n, double* e) {
  for (std::int64_t i = 0; i < n; ++i) {
    const double r = std::sqrt(e[i]);
    e[i] = std::isfinite(r) ? r : INFINITY;
  }
}

// The RANSAC report's fields of a Result (num_iterations, num_lo, score, chance_rate,
// refined, ran); returns the status it implies (OK on success).
template <class Result>
inline std::int32_t take_report(const ransac::Report& rep, Result& out) {
  out.ran = true;
  out.num_iterations = rep.num_iterations;
  out.num_lo = rep.num_lo;
  out.score = rep.score;
  out.chance_rate = rep.chance_rate;
  out.refined = rep.refined;
  return rep.success ? std::int32_t(OK) : rep.status;
}

// The final refit's acceptance (the reference's rule): with RANSAC it is kept when it has at
// least as many points within tau (e: its pixel errors) as w has positive weights, and w
// becomes those points; without RANSAC (e unused) it is always kept.
inline bool accept_refit(bool use_ransac, std::int64_t n, const double* e, double tau, double* w) {
  if (!use_ransac) return true;
  std::int64_t c_new = 0, c_old = 0;
  for (std::int64_t i = 0; i < n; ++i) {
    c_new += e[i] <= tau;
    c_old += w[i] > 0;
  }
  if (c_new < c_old) return false;
  for (std::int64_t i = 0; i < n; ++i) w[i] = e[i] <= tau ? 1.0 : 0.0;
  return true;
}

// The reported inliers at the final model: weight w > 0 and a finite pixel error e. Writes
// inliers_out, weights_out and wi (1 on an inlier, else 0).
struct InlierSummary {
  std::int64_t k = 0, behind = 0, weighted = 0;  // inliers, weighted points behind / all
  double rmse = INFINITY;
};
inline InlierSummary summarise(std::int64_t n, const double* w, const double* e, std::uint8_t* inliers_out,
                               double* weights_out, double* wi) {
  InlierSummary s;
  double ss = 0.0;
  for (std::int64_t i = 0; i < n; ++i) {
    const bool fin = std::isfinite(e[i]);
    const bool in = w[i] > 0 && fin;
    inliers_out[i] = in;
    wi[i] = in ? 1.0 : 0.0;
    weights_out[i] = in ? w[i] : 0.0;
    s.k += in;
    s.weighted += w[i] > 0;
    s.behind += (!fin) && w[i] > 0;
    if (in) ss += e[i] * e[i];
  }
  s.rmse = s.k ? std::sqrt(ss / double(s.k)) : INFINITY;
  if (!std::isfinite(s.rmse)) s.rmse = INFINITY;
  return s;
}

// weights_out (n) and inliers_out (n) to 0 (what a problem that does not run reports).
inline void clear_outputs(std::int64_t n, double* weights_out, std::uint8_t* inliers_out) {
  for (std::int64_t i = 0; i < n; ++i) {
    weights_out[i] = 0.0;
    inliers_out[i] = 0;
  }
}

// The rotor with w >= 0 (the reported sign).
inline Rot4 positive_w(Rot4 r) { return r.w < 0 ? Rot4{-r.w, -r.b1, -r.b2, -r.b3} : r; }

// The result of an estimate call for one problem (also focal_ransac.h's, which adds f, and
// generalized_relative.h's).
struct Result {
  Rot4 rot{1, 0, 0, 0};
  V3 t{0, 0, 0};
  double rmse = INFINITY;
  std::int32_t status = OK;
  std::int64_t num_iterations = 0, num_inliers = 0, num_lo = 0;
  double score = INFINITY, chance_rate = 1.0;
  bool refined = false, ran = false;  // ran: RANSAC ran (the report exists)
  double cov[36] = {0};
};

// The tail of rig::estimate and focal::estimate after the search (status so far, model m0,
// weights w (N) from RANSAC or all ones): the final LM from m0 with the call's loss, kept
// where accept_refit allows (D.lm returns false for an unusable fit); the inliers, weights
// and rmse at m0 (summarise; e (N) scratch); fewer than `need` inliers: TOO_FEW_INLIERS
// (RANSAC) or DEGENERATE; then extra(m0, summary) (the estimator's own status rule, OK to
// pass) and NON_FINITE for a non-finite model; on OK, hessian(R, m0, wi, H, g, &ssq) (the
// L2 normal equations over the P parameters at the inliers' weights wi) gives
// cov = sigma^2 H^-1 (P x P, rig::covariance) and out.rot / out.t. Returns the status (also
// in out.status).
template <int P, class Data, class Model, class Settings, class Res, class Extra, class Hessian>
inline std::int32_t finish(const Data& D, const Settings& S, std::int64_t n, std::int64_t need, std::int32_t status,
                           Model& m0, double* w, double* e, std::uint8_t* inliers_out, double* weights_out, Res& out,
                           double* cov, const Extra& extra, const Hessian& hessian) {
  if (S.refine && status == OK && S.max_iterations > 0) {
    Model mf;
    if (D.lm(m0, w, S.loss, S.loss_scale, S.max_iterations, mf)) {
      if (S.use_ransac) D.errors(mf, e);
      if (accept_refit(S.use_ransac, n, e, S.ransac.threshold, w)) m0 = mf;
    }
  }
  D.errors(m0, e);
  std::vector<double> wi(static_cast<std::size_t>(n));
  const InlierSummary sum = summarise(n, w, e, inliers_out, weights_out, wi.data());
  const std::int64_t k = sum.k;
  if (status == OK && k < need) status = S.use_ransac ? TOO_FEW_INLIERS : DEGENERATE;
  if (status == OK) status = extra(m0, sum);
  out.rmse = sum.rmse;
  out.num_inliers = k;
  const M3 R = pnp::rotor_to_matrix(m0.rot);
  bool fin = std::isfinite(m0.t.x) && std::isfinite(m0.t.y) && std::isfinite(m0.t.z);
  for (int q = 0; q < 9; ++q) fin = fin && std::isfinite(R.m[q]);
  if (status == OK && !fin) status = NON_FINITE;
  out.status = status;
  if (status == OK) {
    double H[P * P], g[P], ssq = 0.0;
    hessian(R, m0, wi.data(), H, g, &ssq);
    covariance(H, P, ssq, k, cov);
    out.rot = positive_w(m0.rot);
    out.t = m0.t;
  }
  return status;
}

// The options of an estimate call (also focal_ransac.h's): RANSAC, then the final refit.
struct EstimateSettings {
  bool use_ransac = true;
  ransac::Options ransac;
  bool refine = true;
  int loss = pnp::L2;
  double loss_scale = 1.0;
  int max_iterations = 100;
};

struct Settings : EstimateSettings {
  int lo_lm_iterations = 10, final_lm_iterations = 100;
};

// The rig Estimator (ransac.h's concept). Residuals squared, in pixels^2.
class RigEstimator {
 public:
  using Model = rig::Model;
  static constexpr int kSampleSize = 3;
  static constexpr int kMaxModels = gp3p::kMaxSolutions;

  // u (N,2), cam (N) in [0, C), X (N,3); per camera: params (C,13), cam_from_rig rotor (C,4)
  // and translation (C,3).
  void load(const double* u, const std::int64_t* cam, const double* X, std::int64_t n, const double* params,
            const double* rig_rot, const double* rig_t, std::int64_t C) {
    n_ = n;
    cams_.resize(C);
    Rc_.resize(C);
    tc_.resize(C);
    Mc_.resize(C);
    tcc_.resize(C);
    pinhole_ = true;
    for (std::int64_t j = 0; j < C; ++j) {
      cams_[j] = CameraModel::from_params(params + 13 * j, false);
      Rc_[j] = pnp::rotor_to_matrix(pnp::normalize(Rot4{rig_rot[4 * j], rig_rot[4 * j + 1], rig_rot[4 * j + 2], rig_rot[4 * j + 3]}));
      tc_[j] = V3{rig_t[3 * j], rig_t[3 * j + 1], rig_t[3 * j + 2]};
    }
    X0_.resize(n); X1_.resize(n); X2_.resize(n); u0_.resize(n); u1_.resize(n); c_.resize(n);
    o_.resize(n); d_.resize(n);
    for (std::int64_t i = 0; i < n; ++i) {
      X0_[i] = X[3 * i]; X1_[i] = X[3 * i + 1]; X2_[i] = X[3 * i + 2];
      u0_[i] = u[2 * i]; u1_[i] = u[2 * i + 1];
      const std::int64_t j = cam[i];
      c_[i] = std::int32_t(j);
      if (cams_[j].distorted) pinhole_ = false;
      double y[3];
      cams_[j].unproject(u0_[i], u1_[i], y);
      const V3 yv{y[0], y[1], y[2]};
      d_[i] = pnp::mul_t(Rc_[j], yv);
      const double nd = std::sqrt(pnp::dot(d_[i], d_[i]));
      d_[i] = pnp::div(d_[i], nd);
      o_[i] = -pnp::mul_t(Rc_[j], tc_[j]);
    }
  }

  std::int64_t size() const { return n_; }
  bool valid(std::int64_t) const { return true; }
  double weight(std::int64_t) const { return 1.0; }

  int solve(const std::int64_t* idx, Model* out) const {
    V3 o[3], d[3], X[3];
    for (int k = 0; k < 3; ++k) {
      const std::int64_t i = idx[k];
      o[k] = o_[i];
      d[k] = d_[i];
      X[k] = V3{X0_[i], X1_[i], X2_[i]};
    }
    Rot4 rots[gp3p::kMaxSolutions];
    V3 ts[gp3p::kMaxSolutions];
    const int k = gp3p::solve(o, d, X, rots, ts);
    for (int c = 0; c < k; ++c) out[c] = Model{rots[c], ts[c]};
    return k;
  }

  double score(const Model& m, double tau2, bool msac, double bound, std::int64_t* count) const {
    compose(m);
    return score_r2(n_, [&](std::int64_t i) { return point_r2(i, i); }, tau2, msac, bound, count);
  }

  void residuals(const Model& m, double* r2) const {
    compose(m);
    for (std::int64_t i = 0; i < n_; ++i) r2[i] = point_r2(i, i);
  }

  // datum i with the world point of datum partner[i] (gavision's break_correspondences:
  // the world points are re-paired, each pixel stays in its camera)
  void residuals_paired(const Model& m, const std::int64_t* partner, double* r2) const {
    compose(m);
    for (std::int64_t i = 0; i < n_; ++i) r2[i] = point_r2(i, partner[i]);
  }

  bool local_refit(const double* w, Model& m) const {
    return lm(m, w, pnp::L2, 1.0, lo_iterations_, m);
  }
  bool final_refit(const double* w, Model& m) const {
    return lm(m, w, pnp::L2, 1.0, final_iterations_, m);
  }

  void set_iterations(int lo, int fin) {
    lo_iterations_ = lo;
    final_iterations_ = fin;
  }

  // Weighted IRLS cost, normal equations (H 6x6, g) and, if wanted, the plain sum of
  // squares over the front points, at (R, t): the numpy reference's residual_jacobian +
  // cost_of in one pass. Points behind their camera contribute nothing.
  double evaluate(const M3& R, const V3& t, const double* w, int loss, double scale, double* H, double* g,
                  double* ss_out = nullptr) const {
    double h[21] = {0}, gg[6] = {0};
    double cost = 0.0, ss = 0.0;
    for (std::int64_t i = 0; i < n_; ++i) {
      const double wi = w[i];
      if (!(wi > 0)) continue;
      const int j = c_[i];
      const V3 Xi{X0_[i], X1_[i], X2_[i]};
      const V3 xr = pnp::mul(R, Xi);
      const V3 xrig = xr + t;
      const V3 xc = pnp::mul(Rc_[j], xrig) + tc_[j];
      if (!(xc.z > 0)) continue;
      double pu, pv, Jp[6];
      cams_[j].project(xc.x, xc.y, xc.z, pu, pv, Jp);
      const double e[2] = {pu - u0_[i], pv - u1_[i]};
      // the loss acts on the point's squared pixel error |e|^2 (one weight for both rows),
      // as Ceres' loss on COLMAP's / PoseLib's two-row residual block
      const double sq = e[0] * e[0] + e[1] * e[1];
      const double wc = wi * pnp::loss_weight(sq, loss, scale);
      cost += wi * pnp::loss_cost(sq, loss, scale);  // sum w rho(|e|^2): what LM accepts on
      ss += sq;
      for (int a = 0; a < 2; ++a) {
        const V3 ga = pnp::mul_t(Rc_[j], V3{Jp[3 * a], Jp[3 * a + 1], Jp[3 * a + 2]});
        const V3 gt = pnp::cross(xr, ga);
        const double row[6] = {gt.x, gt.y, gt.z, ga.x, ga.y, ga.z};
        accumulate<6>(row, wc, e[a], h, gg);
      }
    }
    unpack<6>(h, gg, H, g);
    if (ss_out) *ss_out = ss;
    return cost;
  }

  // Levenberg-Marquardt from m0 on weights w; false when the result is not finite.
  bool lm(const Model& m0, const double* w, int loss, double scale, int iters, Model& out) const {
    M3 R = pnp::rotor_to_matrix(pnp::normalize(m0.rot));
    V3 t = m0.t;
    double f = 1.0;
    const auto eval = [&](const M3& Rk, const V3& tk, double, double* H, double* g) {
      return evaluate(Rk, tk, w, loss, scale, H, g);
    };
    if (!lm_pose<6>(R, t, f, iters, eval)) return false;
    out = Model{pnp::matrix_to_rotor(R), t};
    return true;
  }

  // pixel error (inf behind the camera or not finite) of every point under m
  void errors(const Model& m, double* e) const {
    residuals(m, e);
    r2_to_errors(n_, e);
  }

  bool pinhole() const { return pinhole_; }

 private:
  std::int64_t n_ = 0;
  std::vector<CameraModel> cams_;
  std::vector<M3> Rc_;
  std::vector<V3> tc_;
  mutable std::vector<M3> Mc_;  // R_j R and R_j t + t_j of the model being scored
  mutable std::vector<V3> tcc_;
  std::vector<double> X0_, X1_, X2_, u0_, u1_;
  std::vector<std::int32_t> c_;
  std::vector<V3> o_, d_;
  bool pinhole_ = true;
  int lo_iterations_ = 10, final_iterations_ = 100;

  void compose(const Model& m) const {
    const M3 R = pnp::rotor_to_matrix(m.rot);
    for (std::size_t j = 0; j < Rc_.size(); ++j) {
      Mc_[j] = pnp::mul(Rc_[j], R);
      tcc_[j] = pnp::mul(Rc_[j], m.t) + tc_[j];
    }
  }

  // squared pixel error of pixel i against world point p (composed model), inf behind
  double point_r2(std::int64_t i, std::int64_t p) const {
    const int j = c_[i];
    const double* M = Mc_[j].m;
    const V3& tt = tcc_[j];
    const double X = X0_[p], Y = X1_[p], Z = X2_[p];
    const double xc = M[0] * X + M[1] * Y + M[2] * Z + tt.x;
    const double yc = M[3] * X + M[4] * Y + M[5] * Z + tt.y;
    const double zc = M[6] * X + M[7] * Y + M[8] * Z + tt.z;
    if (!(zc > 0)) return INFINITY;
    const CameraModel& cam = cams_[j];
    double du, dv;
    if (pinhole_) {
      const double iz = 1.0 / zc;
      du = (cam.fx * iz) * xc + (cam.cx - u0_[i]);
      dv = (cam.fy * iz) * yc + (cam.cy - u1_[i]);
    } else {
      double pu, pv;
      cam.project(xc, yc, zc, pu, pv, nullptr);
      du = pu - u0_[i];
      dv = pv - u1_[i];
    }
    const double r2 = du * du + dv * dv;
    return std::isfinite(r2) ? r2 : INFINITY;
  }
};

// estimate_generalized_absolute_pose for one problem (after the Python structural checks).
// weights_out (N), inliers_out (N).
inline Result estimate(const double* u, const std::int64_t* cam, const double* X, std::int64_t n, const double* params,
                       const double* rig_rot, const double* rig_t, std::int64_t C, const Settings& S,
                       double* weights_out, std::uint8_t* inliers_out) {
  Result out;
  clear_outputs(n, weights_out, inliers_out);
  if (n < 3 || collinear(X, n)) {
    out.status = n < 4 ? INSUFFICIENT_WEIGHT : DEGENERATE;
    out.rmse = INFINITY;
    return out;
  }
  RigEstimator est;
  est.load(u, cam, X, n, params, rig_rot, rig_t, C);
  est.set_iterations(S.lo_lm_iterations, S.final_lm_iterations);
  std::vector<double> w(n, 1.0), e(n);
  Model m0;
  std::int32_t status = OK;
  if (S.use_ransac) {
    std::vector<std::uint8_t> inl(n);
    const ransac::Report rep = ransac::run(est, S.ransac, 0, m0, inl.data());
    status = take_report(rep, out);
    if (!rep.have_model) m0 = Model{};
    for (std::int64_t i = 0; i < n; ++i) w[i] = inl[i] ? 1.0 : 0.0;
  } else {
    // the gP3P candidate of spread triplets with the lowest squared-pixel cost on all points
    const std::int64_t k = std::min<std::int64_t>(n, 12);
    std::vector<std::int64_t> pick;
    const double step = k > 1 ? double(n - 1) / double(k - 1) : 0.0;
    for (std::int64_t i = 0; i < k; ++i) {
      const double y = i == k - 1 && k > 1 ? double(n - 1) : double(i) * step;
      pick.push_back(std::int64_t(std::nearbyint(y)));
    }
    std::sort(pick.begin(), pick.end());
    pick.erase(std::unique(pick.begin(), pick.end()), pick.end());
    const std::int64_t np = std::int64_t(pick.size());
    double best = INFINITY;
    bool any = false;
    Model cand[gp3p::kMaxSolutions];
    for (std::int64_t a = 0; a < np; ++a)
      for (std::int64_t b = a + 1; b < np; ++b)
        for (std::int64_t c = b + 1; c < np; ++c) {
          const std::int64_t idx[3] = {pick[a], pick[b], pick[c]};
          const int kk = est.solve(idx, cand);
          for (int q = 0; q < kk; ++q) {
            est.errors(cand[q], e.data());
            double cost = 0.0;
            for (std::int64_t i = 0; i < n; ++i) {
              const double ei = std::min(e[i], 1e6);
              cost += ei * ei;
            }
            if (std::isfinite(cost) && cost < best) {
              best = cost;
              m0 = cand[q];
              any = true;
            }
          }
        }
    if (!any) {
      out.status = DEGENERATE;
      return out;
    }
  }
  // the final LM and the result at m0: inliers, statuses, rmse, covariance
  finish<6>(
      est, S, n, 4, status, m0, w.data(), e.data(), inliers_out, weights_out, out, out.cov,
      [](const Model&, const InlierSummary& sum) { return sum.behind * 2 > sum.weighted ? BEHIND_CAMERA : OK; },
      [&](const M3& R, const Model& m, const double* wi, double* H, double* g, double* ssq) {
        est.evaluate(R, m.t, wi, pnp::L2, 1.0, H, g, ssq);
      });
  return out;
}

}  // namespace rig
}  // namespace gv
