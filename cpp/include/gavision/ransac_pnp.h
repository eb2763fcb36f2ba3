// P3P-RANSAC/MSAC with local optimisation for one absolute-pose problem: the absolute-pose
// Estimator of the one RANSAC template (ransac.h), with the samples of sampler.h
// (identical to the reference's).
//
// Residual r_i: the pixel reprojection error of X_i under (R, t) through the camera
// (infinite behind the camera). Minimal solver: P3P (p3p.h, Ding et al. 2023, up to 4
// candidates). LO: Levenberg-Marquardt (pnp_lm.h, l2) on the inliers (ransac.h states the
// loop, the stopping rule and the chance test). Final step (PnPRansac::final_step, the rule
// of gavision.robust.estimators._final_refinement): LM with the robust loss (Cauchy 1 px by
// default) on the inliers of a successful search, kept where its robust cost over all points
// is not larger; then distinct support (fewer than 4 distinct inlier points: DEGENERATE),
// the rmse over the inliers (over every valid point without inliers) and the weights.
#pragma once
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <numeric>
#include <vector>

#include "gavision/camera_model.h"
#include "gavision/common.h"
#include "gavision/p3p.h"
#include "gavision/pnp_estimate.h"
#include "gavision/pnp_lm.h"
#include "gavision/pnp_math.h"
#include "gavision/ransac.h"
#include "gavision/sampler.h"
#include "gavision/simd.h"

namespace gv {
namespace pnp {

// The loop's options (ransac.h) and the absolute-pose estimator's own (the bindings build
// the loop's part with ransac::make_options; final_refine is replaced by `refine`, the final
// step of PnPRansac::run).
struct RansacSettings : ransac::Options {
  int lo_lm_iterations = 10;
  bool refine = true;
  int loss = CAUCHY;
  double loss_scale = 1.0;
  int refine_iterations = 100;
  bool f32 = false;
};

struct Model {
  Rot4 rot{1, 0, 0, 0};
  V3 t{0, 0, 0};
};

struct RansacOut {
  Model model;       // the public result: identity / zero on failure, scalar part >= 0
  double rmse = 0.0;
  bool success = false;
  int32_t status = TOO_FEW_INLIERS;
  std::int64_t num_iterations = 0, num_inliers = 0, num_lo = 0;
  double score = INFINITY, chance_rate = 1.0;
  bool refined = false;  // the returned model is the final refinement
};

// The search of a pose RANSAC (PnP here, PnPL in pnpl_ransac.h): ransac::run on one problem,
// r2 (N) its model's squared residuals, and the report's fields in a RansacOut (the caller
// finishes it: final step, public model, rmse).
template <class E>
RansacOut run_search(const E& est, const ransac::Options& o, std::int64_t problem, Model& model, uint8_t* inl,
                     const double* quality, std::vector<double>& r2, ransac::Report& rep) {
  r2.resize(std::size_t(est.size()));
  rep = ransac::run(est, o, problem, model, inl, quality, r2.data());
  RansacOut out;
  ransac::copy_report(rep, out);
  return out;
}

// The absolute-pose Estimator (ransac.h's concept) over one problem's de-interleaved data.
class PnPEstimator {
 public:
  using Model = pnp::Model;
  static constexpr int kSampleSize = 3;
  static constexpr int kMaxModels = 4;

  PnPEstimator(const CameraModel& cam, const RansacSettings& S) : cam_(cam), S_(S) {}

  // u (N,2) pixels, y (N,3) bearings or null (then unprojected here), X (N,3), w (N) or null
  void load(const double* u, const double* y, const double* X, const double* w, std::int64_t n) {
    n_ = n;
    proj_ok_ = false;
    X0_.resize(n); X1_.resize(n); X2_.resize(n); u0_.resize(n); u1_.resize(n); w_.resize(n); vp_.resize(n);
    cu0_.resize(n); cu1_.resize(n); pu0_.resize(n); pu1_.resize(n);
    has_w_ = w != nullptr;
    for (std::int64_t i = 0; i < n; ++i) {
      X0_[i] = X[3 * i]; X1_[i] = X[3 * i + 1]; X2_[i] = X[3 * i + 2];
      u0_[i] = u[2 * i]; u1_[i] = u[2 * i + 1];
      w_[i] = w ? w[i] : 1.0;
      vp_[i] = w_[i] > 0;
      cu0_[i] = cam_.distorted ? -u0_[i] : cam_.cx - u0_[i];
      cu1_[i] = cam_.distorted ? -u1_[i] : cam_.cy - u1_[i];
    }
    // without bearings: a point is unprojected when a sample first draws it (solve)
    if (!y) {
      ybuf_.resize(3 * n);
      ydone_.assign(n, 0);
    }
    y_ = y;
    X_ = X;
    u_ = u;
  }

  std::int64_t size() const { return n_; }
  bool valid(std::int64_t i) const { return vp_[i] != 0; }
  double weight(std::int64_t i) const { return vp_[i] ? w_[i] : 0.0; }

  int solve(const std::int64_t* idx, Model* out) const {
    double yy[9], XX[9];
    for (int k = 0; k < 3; ++k) {
      const std::int64_t i = idx[k];
      const double* yi;
      if (y_) {
        yi = y_ + 3 * i;
      } else {
        if (!ydone_[i]) {
          cam_.unproject(u_[2 * i], u_[2 * i + 1], &ybuf_[3 * i]);
          ydone_[i] = 1;
        }
        yi = &ybuf_[3 * i];
      }
      for (int c = 0; c < 3; ++c) {
        yy[3 * k + c] = yi[c];
        XX[3 * k + c] = X_[3 * i + c];
      }
    }
    P3PResult pr;
    p3p_solve<true>(yy, XX, false, false, S_.f32, pr);
    int k = 0;
    for (int c = 0; c < 4; ++c)
      if (pr.valid[c]) out[k++] = Model{pr.rot[c], pr.tr[c]};
    return k;
  }

  double score(const Model& m, double tau2, bool msac, double bound, std::int64_t* count) const {
    std::int64_t cnt = 0;
    const double c = (cam_.distorted || !msac) ? score_full(m, tau2, msac, cnt, nullptr, nullptr, nullptr)
                                               : score_bounded(m, tau2, cnt, bound);
    *count = cnt;
    return c;
  }

  void residuals(const Model& m, double* r2) const {
    std::int64_t cnt;
    score_full(m, INFINITY, true, cnt, r2, nullptr, nullptr);
  }

  // The chance test calls this ~5000 / N times with one model: the projections of the
  // points do not depend on the pairing, so they are computed once per model (the same
  // arithmetic as score_full, only the pixel compared with changes).
  void residuals_paired(const Model& m, const std::int64_t* partner, double* r2) const {
    const bool same = proj_ok_ && m.rot.w == proj_m_.rot.w && m.rot.b1 == proj_m_.rot.b1 &&
                      m.rot.b2 == proj_m_.rot.b2 && m.rot.b3 == proj_m_.rot.b3 && m.t.x == proj_m_.t.x &&
                      m.t.y == proj_m_.t.y && m.t.z == proj_m_.t.z;
    const bool pin = !cam_.distorted;
    if (!same) {
      pa0_.resize(n_);
      pa1_.resize(n_);
      pfront_.resize(n_);
      const M3 M = rotor_to_matrix(m.rot);
      const double* R = M.m;
      for (std::int64_t i = 0; i < n_; ++i) {
        const double X = X0_[i], Y = X1_[i], Z = X2_[i];
        const double xc = R[0] * X + R[1] * Y + R[2] * Z + m.t.x;
        const double yc = R[3] * X + R[4] * Y + R[5] * Z + m.t.y;
        const double zc = R[6] * X + R[7] * Y + R[8] * Z + m.t.z;
        const bool front = zc > 0;
        pfront_[i] = front;
        if (pin) {
          const double iz = 1.0 / (front ? zc : 1.0);
          pa0_[i] = (cam_.fx * iz) * xc;
          pa1_[i] = (cam_.fy * iz) * yc;
        } else if (front) {
          cam_.project(xc, yc, zc, pa0_[i], pa1_[i], nullptr);
        } else {
          pa0_[i] = pa1_[i] = 0.0;
        }
      }
      proj_m_ = m;
      proj_ok_ = true;
    }
    for (std::int64_t i = 0; i < n_; ++i) {
      const std::int64_t p = partner[i];
      double du, dv;
      if (pin) {
        du = pa0_[i] + (cam_.cx - u0_[p]);
        dv = pa1_[i] + (cam_.cy - u1_[p]);
      } else {
        du = pa0_[i] - u0_[p];
        dv = pa1_[i] - u1_[p];
      }
      r2[i] = pfront_[i] ? du * du + dv * dv : INFINITY;
    }
  }

  bool local_refit(const double* wl, Model& m) const {
    return lm_fit(m, wl, L2, 1.0, S_.lo_lm_iterations, m);
  }

  bool final_refit(const double* wl, Model& m) const {
    if (!S_.refine) return false;
    return lm_fit(m, wl, S_.loss, S_.loss_scale, S_.refine_iterations, m);
  }

  // pixel reprojection error of datum i under m (0 where not finite), for the rmse
  double pixel_error(const M3& M, const V3& t, std::int64_t i) const {
    const V3 Xi{X0_[i], X1_[i], X2_[i]};
    V3 xc = mul(M, Xi) + t;
    if (!std::isfinite(xc.x)) xc.x = 1.0;
    if (!std::isfinite(xc.y)) xc.y = 1.0;
    if (!std::isfinite(xc.z)) xc.z = 1.0;
    double pu, pv;
    cam_.project(xc.x, xc.y, xc.z, pu, pv, nullptr);
    const double du = pu - u0_[i], dv = pv - u1_[i];
    const double r = std::sqrt(du * du + dv * dv);
    return std::isfinite(r) ? r : 0.0;
  }

 private:
  const CameraModel& cam_;
  const RansacSettings& S_;
  std::int64_t n_ = 0;
  const double *y_ = nullptr, *X_ = nullptr, *u_ = nullptr;
  bool has_w_ = false;
  std::vector<double> X0_, X1_, X2_, u0_, u1_, w_, cu0_, cu1_;
  mutable std::vector<double> ybuf_;  // bearings unprojected on first use (y_ null)
  mutable std::vector<uint8_t> ydone_;
  mutable std::vector<double> pu0_, pu1_, pa0_, pa1_;  // pa: residuals_paired's projections
  mutable std::vector<uint8_t> pfront_;
  mutable Model proj_m_;
  mutable bool proj_ok_ = false;
  std::vector<uint8_t> vp_;

  // Squared reprojection errors of one model, its MSAC cost (or outlier count) and inlier
  // count; r2_out optional; uu0 / uu1: the pixels to compare with (the data's by default).
  double score_full(const Model& m, double tau2, bool msac, std::int64_t& count, double* r2_out,
                    const double* uu0, const double* uu1) const {
    const M3 M = rotor_to_matrix(m.rot);
    const double* R = M.m;
    const double tx = m.t.x, ty = m.t.y, tz = m.t.z;
    const double* U0 = uu0 ? uu0 : u0_.data();
    const double* U1 = uu1 ? uu1 : u1_.data();
    const std::int64_t n = n_;
    double cost = 0.0;
    std::int64_t cnt = 0;
    bool any_nan = false;
    const bool pin = !cam_.distorted;
    for (std::int64_t i = 0; i < n; ++i) {
      const double X = X0_[i], Y = X1_[i], Z = X2_[i];
      const double xc = R[0] * X + R[1] * Y + R[2] * Z + tx;
      const double yc = R[3] * X + R[4] * Y + R[5] * Z + ty;
      const double zc = R[6] * X + R[7] * Y + R[8] * Z + tz;
      const bool front = zc > 0;
      double r2;
      if (pin) {
        const double iz = 1.0 / (front ? zc : 1.0);
        const double du = (cam_.fx * iz) * xc + (cam_.cx - U0[i]);
        const double dv = (cam_.fy * iz) * yc + (cam_.cy - U1[i]);
        r2 = front ? du * du + dv * dv : INFINITY;
      } else if (front) {
        double pu, pv;
        cam_.project(xc, yc, zc, pu, pv, nullptr);
        const double du = pu - U0[i], dv = pv - U1[i];
        r2 = du * du + dv * dv;
      } else {
        r2 = INFINITY;
      }
      if (r2_out) r2_out[i] = r2;
      const bool inl = r2 <= tau2 && vp_[i];
      cnt += inl;
      if (msac) {
        const double c = std::min(r2, tau2);  // NaN propagates, as np.minimum
        cost += has_w_ ? c * w_[i] : (vp_[i] ? c : 0.0);
      } else {
        const double o = inl ? 0.0 : 1.0;
        cost += has_w_ ? o * w_[i] : (vp_[i] ? o : 0.0);
        any_nan = any_nan || std::isnan(r2);
      }
    }
    count = cnt;
    if (any_nan) cost = NAN;
    return cost;
  }

  // The MSAC score of a pinhole camera: the terms of score_full, summed in 8 lane
  // accumulators (two 4-double vectors, so the loop is 4 points an AVX2 instruction
  // whatever GCC's if-conversion decides), stopping early with a value >= bound once the
  // partial sum reaches bound (checked every kScoreCheck points). The caller reads the
  // inlier count only for a cost below bound, so it is counted then, in a second pass (a new
  // best is rare).
  double score_bounded(const Model& m, double tau2, std::int64_t& count, double bound) const {
    const PinholeScore C = pinhole_score(m);
    const std::int64_t n = n_;
    const double *X = X0_.data(), *Y = X1_.data(), *Z = X2_.data(), *c0 = cu0_.data(), *c1 = cu1_.data(),
                 *W = w_.data();
    simd::v4d a0 = {0.0, 0.0, 0.0, 0.0}, a1 = a0;
    std::int64_t i0 = 0;
    for (; i0 + kScoreCheck <= n; i0 += kScoreCheck) {
      for (std::int64_t j = i0; j < i0 + kScoreCheck; j += 8) {
        msac4(C, X + j, Y + j, Z + j, c0 + j, c1 + j, W + j, tau2, a0);
        msac4(C, X + j + 4, Y + j + 4, Z + j + 4, c0 + j + 4, c1 + j + 4, W + j + 4, tau2, a1);
      }
      const double s = lane_sum(a0, a1);
      if (!(s < bound)) return s;  // NaN too: never an improvement
    }
    for (; i0 + 8 <= n; i0 += 8) {  // the blocks after the last check (all of them for N < 64)
      msac4(C, X + i0, Y + i0, Z + i0, c0 + i0, c1 + i0, W + i0, tau2, a0);
      msac4(C, X + i0 + 4, Y + i0 + 4, Z + i0 + 4, c0 + i0 + 4, c1 + i0 + 4, W + i0 + 4, tau2, a1);
    }
    double acc[8];
    for (int l = 0; l < 4; ++l) { acc[l] = a0[l]; acc[4 + l] = a1[l]; }
    for (std::int64_t i = i0; i < n; ++i)
      acc[(i - i0) % 8] += clamp_tau(pinhole_r2(C, X[i], Y[i], Z[i], c0[i], c1[i]), tau2) * W[i];
    double s = 0.0;
    for (int l = 0; l < 8; ++l) s += acc[l];
    if (s < bound) {
      std::int64_t cnt = 0;
      for (std::int64_t i = 0; i < n; ++i)
        cnt += (pinhole_r2(C, X[i], Y[i], Z[i], c0[i], c1[i]) <= tau2) & (vp_[i] != 0);
      count = cnt;
    }
    return s;
  }

  // the pose and intrinsics of the pinhole scoring loop
  struct PinholeScore {
    double r[9], tx, ty, tz, fx, fy;
  };
  static constexpr std::int64_t kScoreCheck = 64;  // points between bound checks (a multiple of 8)

  PinholeScore pinhole_score(const Model& m) const {
    const M3 M = rotor_to_matrix(m.rot);
    PinholeScore C;
    for (int k = 0; k < 9; ++k) C.r[k] = M.m[k];
    C.tx = m.t.x; C.ty = m.t.y; C.tz = m.t.z;
    C.fx = cam_.fx; C.fy = cam_.fy;
    return C;
  }

  // r^2 = |pi(R X + t) - u|^2 of one point, c0 = cx - u, c1 = cy - v (inf behind the camera),
  // the arithmetic of score_full
  static double pinhole_r2(const PinholeScore& C, double X, double Y, double Z, double c0, double c1) {
    const double xc = C.r[0] * X + C.r[1] * Y + C.r[2] * Z + C.tx;
    const double yc = C.r[3] * X + C.r[4] * Y + C.r[5] * Z + C.ty;
    const double zc = C.r[6] * X + C.r[7] * Y + C.r[8] * Z + C.tz;
    const bool front = zc > 0;
    const double iz = 1.0 / (front ? zc : 1.0);
    const double du = (C.fx * iz) * xc + c0;
    const double dv = (C.fy * iz) * yc + c1;
    return front ? du * du + dv * dv : INFINITY;
  }

  // std::min(r2, tau2): a NaN r2 propagates
  static double clamp_tau(double r2, double tau2) { return tau2 < r2 ? tau2 : r2; }

  // acc += min(r^2, tau^2) w for 4 consecutive points: pinhole_r2 and clamp_tau lane-wise
  static void msac4(const PinholeScore& C, const double* X, const double* Y, const double* Z, const double* c0,
                    const double* c1, const double* W, double tau2, simd::v4d& acc) {
    using simd::v4d;
    v4d x, y, z, u0, u1, w;
    simd::load(x, X); simd::load(y, Y); simd::load(z, Z);
    simd::load(u0, c0); simd::load(u1, c1); simd::load(w, W);
    const v4d one = {1.0, 1.0, 1.0, 1.0}, inf = {INFINITY, INFINITY, INFINITY, INFINITY};
    const v4d t2 = {tau2, tau2, tau2, tau2};
    const v4d xc = C.r[0] * x + C.r[1] * y + C.r[2] * z + C.tx;
    const v4d yc = C.r[3] * x + C.r[4] * y + C.r[5] * z + C.ty;
    const v4d zc = C.r[6] * x + C.r[7] * y + C.r[8] * z + C.tz;
    const simd::v4m front = zc > 0.0;
    const v4d iz = one / (front ? zc : one);
    const v4d du = (C.fx * iz) * xc + u0;
    const v4d dv = (C.fy * iz) * yc + u1;
    const v4d r2 = front ? du * du + dv * dv : inf;
    acc += (t2 < r2 ? t2 : r2) * w;
  }

  static double lane_sum(const simd::v4d& a0, const simd::v4d& a1) {
    double s = 0.0;
    for (int l = 0; l < 4; ++l) s += a0[l];
    for (int l = 0; l < 4; ++l) s += a1[l];
    return s;
  }

  // refine_absolute_pose(u, X, camera, m0, weights=wl, loss, max_iterations); false when the
  // refined model or its rmse over the points of positive weight is not finite.
  bool lm_fit(const Model& m0, const double* wl, int loss, double scale, int iters, Model& out) const {
    const PnPView V{X0_.data(), X1_.data(), X2_.data(), cu0_.data(), cu1_.data(), wl, n_};
    std::int64_t na = 0;
    for (std::int64_t i = 0; i < n_; ++i) na += wl[i] > 0;
    LMSettings L = LMSettings::defaults(S_.f32);
    L.loss = loss;
    L.scale = scale;
    L.max_iterations = iters;
    M3 R = rotor_to_matrix(normalize(m0.rot));
    V3 t = m0.t;
    lm_refine(cam_, V, R, t, na >= 3, L);
    Model res{matrix_to_rotor(R), t};
    const M3 Mo = rotor_to_matrix(res.rot);
    const double* Rm = Mo.m;
    double ss = 0.0;
    for (std::int64_t i = 0; i < n_; ++i) {
      if (!(wl[i] > 0)) continue;
      const double X = X0_[i], Y = X1_[i], Z = X2_[i];
      const double xc = Rm[0] * X + Rm[1] * Y + Rm[2] * Z + t.x;
      const double yc = Rm[3] * X + Rm[4] * Y + Rm[5] * Z + t.y;
      const double zc = Rm[6] * X + Rm[7] * Y + Rm[8] * Z + t.z;
      double ru, rv;
      if (!cam_.distorted) {
        const double iz = 1.0 / (zc != 0 ? zc : 1.0);
        ru = (xc * iz) * cam_.fx + cu0_[i];
        rv = (yc * iz) * cam_.fy + cu1_[i];
      } else {
        double pu, pv;
        cam_.project(xc, yc, zc, pu, pv, nullptr);
        ru = pu + cu0_[i];
        rv = pv + cu1_[i];
      }
      ss += ru * ru + rv * rv;
    }
    const bool fin = std::isfinite(res.rot.w) && std::isfinite(res.rot.b1) && std::isfinite(res.rot.b2) &&
                     std::isfinite(res.rot.b3) && std::isfinite(t.x) && std::isfinite(t.y) &&
                     std::isfinite(t.z) && std::isfinite(ss);
    if (!fin) return false;
    if (res.rot.w < 0) res.rot = Rot4{-res.rot.w, -res.rot.b1, -res.rot.b2, -res.rot.b3};
    out = res;
    return true;
  }
};

// One problem through ransac::run, and robust_estimate_absolute_pose's result fields.
class PnPRansac {
 public:
  PnPRansac(const CameraModel& cam, const RansacSettings& S) : S_(S), cam_(cam), est_(cam, S) {}

  // u (N,2), y (N,3) bearings or null, X (N,3), w (N) or null, quality (N) or null; b: the
  // problem's flat index (sampler input). inl_out (N), weights_out (N).
  RansacOut run(const double* u, const double* y, const double* X, const double* w,
                const double* quality, std::int64_t n, std::int64_t b, uint8_t* inl_out,
                double* weights_out) {
    est_.load(u, y, X, w, n);
    ransac::Options o = S_;
    o.final_refine = false;  // the final step below (estimators._final_refinement's rule)
    Model model;
    ransac::Report rep;
    RansacOut out = run_search(est_, o, b, model, inl_out, quality, r2_, rep);
    const double tau2 = S_.threshold * S_.threshold;
    if (S_.refine && rep.success) final_step(u, X, w, n, tau2, model, inl_out, out);
    // distinct support: three distinct correspondences repeated any number of times are
    // fitted exactly by up to four poses (the P3P ambiguity), whatever the inlier count
    if (out.success) {
      wl_.resize(n);
      for (std::int64_t i = 0; i < n; ++i) wl_[i] = inl_out[i] ? (w ? w[i] : 1.0) : 0.0;
      if (distinct_points(X, wl_.data(), n) < 4) {
        out.success = false;
        out.status = DEGENERATE;
      }
    }
    Model pub = out.success ? model : Model{};
    if (pub.rot.w < 0) pub.rot = Rot4{-pub.rot.w, -pub.rot.b1, -pub.rot.b2, -pub.rot.b3};
    out.model = pub;
    // rmse over the inliers at the public pose; without inliers over every valid point
    const M3 M = rotor_to_matrix(pub.rot);
    double ss = 0.0, sa = 0.0, na = 0.0;
    for (std::int64_t i = 0; i < n; ++i) {
      const double wi = w ? w[i] : 1.0;
      if (inl_out[i] || wi > 0) {
        const double r = est_.pixel_error(M, pub.t, i);
        if (inl_out[i]) ss += r * r;
        if (wi > 0) { sa += r * r; na += 1.0; }
      }
      weights_out[i] = inl_out[i] ? wi : 0.0;
    }
    const std::int64_t k = out.num_inliers;
    out.rmse = k > 0 ? std::sqrt(ss / static_cast<double>(k)) : std::sqrt(sa / (na > 0 ? na : 1.0));
    return out;
  }

 private:
  // estimators._final_refinement for one problem: LM with the robust loss from the
  // search's model on its inliers (weights w * inlier); the refinement replaces the model
  // where its robust cost sum_i w_i rho(r_i^2) over all points (r_i^2 clamped to a finite
  // `big`, behind the camera counts as big; for l2 over the inliers) is not larger;
  // inliers, their count and the
  // MSAC score are then those of the refined model. u, X, w: the problem's (double) data.
  void final_step(const double* u, const double* X, const double* w, std::int64_t n, double tau2,
                  Model& model, uint8_t* inl, RansacOut& out) {
    wl_.resize(n);
    for (std::int64_t i = 0; i < n; ++i) wl_[i] = inl[i] ? (w ? w[i] : 1.0) : 0.0;
    LMSettings L = LMSettings::defaults(S_.f32);
    L.loss = S_.loss;
    L.scale = S_.loss_scale;
    L.max_iterations = S_.refine_iterations;
    wtmp_.resize(n);
    itmp_.resize(n);
    const PoseOut po = refine_pose(cam_, u, X, wl_.data(), n, model.rot, model.t, L, scr_, wtmp_.data(),
                                   itmp_.data());
    const Model nm{po.rot, po.t};
    const bool fin = std::isfinite(nm.rot.w) && std::isfinite(nm.rot.b1) && std::isfinite(nm.rot.b2) &&
                     std::isfinite(nm.rot.b3) && std::isfinite(nm.t.x) && std::isfinite(nm.t.y) &&
                     std::isfinite(nm.t.z);
    if (!fin) return;
    const double big = S_.f32 ? 1e30 : 1e300;
    // l2 (OpenCV's final step) is compared on the inliers it fitted (wl_); robust losses
    // over all points
    const bool on_inliers = S_.loss == L2;
    auto cost = [&](const double* r2) {
      double c = 0.0;
      for (std::int64_t i = 0; i < n; ++i) {
        const double sq = std::isfinite(r2[i]) ? std::min(r2[i], big) : big;
        const double wi = on_inliers ? wl_[i] : (w ? w[i] : 1.0);
        c += wi * loss_cost(sq, S_.loss, S_.loss_scale);
      }
      return c;
    };
    const double c_old = cost(r2_.data());  // r2_: the search model's residuals (ransac::run)
    rn_.resize(n);
    est_.residuals(nm, rn_.data());
    const double c_new = cost(rn_.data());
    if (!(std::isfinite(c_new) && c_new <= c_old)) return;
    model = nm;
    std::int64_t cnt = 0;
    double msac = 0.0;
    for (std::int64_t i = 0; i < n; ++i) {
      const double wi = w ? w[i] : 1.0;
      const double sq = std::isfinite(rn_[i]) ? std::min(rn_[i], big) : big;
      inl[i] = sq <= tau2 && wi > 0;
      cnt += inl[i];
      msac += wi * std::min(sq, tau2);
    }
    out.num_inliers = cnt;
    out.score = msac;
    out.refined = true;
  }

  const RansacSettings& S_;
  const CameraModel& cam_;
  PnPEstimator est_;
  PnPScratch scr_;
  std::vector<double> r2_, rn_, wl_, wtmp_;
  std::vector<uint8_t> itmp_;
};

}  // namespace pnp
}  // namespace gv
