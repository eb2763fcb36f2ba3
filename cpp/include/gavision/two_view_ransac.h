// Two-view estimators for the RANSAC template: relative pose (essential matrix) and
// homography. Each estimator holds one problem's data and offers the pieces a RANSAC loop
// needs: minimal solve -> up to K models, squared residuals, LO refit on the inliers,
// final refinement, sample degeneracy. The numerics are those of gavision/two_view.py
// (RelativePoseEstimator, HomographyEstimator, _lm_relpose, _lm_homography).
//
// Relative pose. Data: normalised homogeneous points x1, x2 (z = 1), cam2_from_cam1
// X2 = R X1 + t, |t| = 1. Residual: the Sampson error of x2^T E x1 = 0, E = [t]x R,
//     r = x2^T E x1 / sqrt((E x1)_1^2 + (E x1)_2^2 + (E^T x2)_1^2 + (E^T x2)_2^2),
// times `scale` (the focal length: pixels). Minimal solver: five-point (essential5.h) with
// the cheirality-selected decomposition. Refinement: Levenberg-Marquardt on
// sum w_i rho(r_i^2) over 5 dof, R <- exp([w]x) R (rotor manifold; the rotation of the
// rotor exp(-I w / 2)), t <- normalise(t + b1 d1 + b2 d2) (b1, b2 a basis of t's tangent
// plane); LO = a few least-squares steps on the inliers (relpose_ransac: PoseLib's
// truncated-loss LO on the points within sqrt(5) tau, then a multistart LO over the lowest
// raw candidates, RelPoseSearch), final = Cauchy loss.
//
// Homography. Data: pixels p1, p2, x2 ~ H x1. Residual: the transfer error
// |p2 - pi(H p1)|^2 (as OpenCV). Minimal solver: four-point normalised DLT (homography.h),
// samples with three collinear points rejected. LO: the weighted DLT on the inliers.
// Final: LM on the symmetric transfer error |p2 - pi(H p1)|^2 + |p1 - pi(H^-1 p2)|^2 (or
// the forward one |p2 - pi(H p1)|^2 alone, refine_error="forward") in
// Hartley-normalised coordinates (9 parameters with a gauge term h h^T tr(J^T J) holding
// |H| = 1; residual weights 1 / s^2 turn the normalised errors back into pixels).
//
// Fundamental matrix. Data: pixels p1, p2, x2^T F x1 = 0 (x = (p, 1)). Residual: the
// Sampson error r^2 = (x2^T F x1)^2 / ((F x1)_1^2 + (F x1)_2^2 + (F^T x2)_1^2 + (F^T x2)_2^2)
// (pixels^2; infinite where the denominator vanishes). Minimal solver: seven-point
// (fundamental.h, up to 3 candidates). LO and final refinement (two_view.py
// FundamentalEstimator.refit): three rounds of the normalised eight-point fit with the
// weights w_i / d2_i (d2_i the Sampson denominator at the current F, scaled to max 1), the
// iteratively reweighted least squares that minimises the Sampson error on the inliers
// (Hartley & Zisserman 2004, sec. 11.4.3).
#pragma once
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <utility>
#include <vector>

#include "gavision/common.h"
#include "gavision/essential5.h"
#include "gavision/fundamental.h"
#include "gavision/homography.h"
#include "gavision/linalg.h"
#include "gavision/pnp_lm.h"
#include "gavision/ransac.h"
#include "gavision/triangulate.h"
#include "gavision/two_view_common.h"

namespace gv {
namespace two_view {

using la::Mat3;
using la::Vec3;
using pnp::loss_cost;
using pnp::loss_weight;

// R exp: I + a K + b K^2 with K = [w]x (series below |w| = 1e-4), as two_view._rodrigues
inline Mat3 rodrigues(const double* w) {
  double th2 = w[0] * w[0] + w[1] * w[1] + w[2] * w[2];
  double th = std::sqrt(th2);
  double a, b;
  if (th < 1e-4) {
    a = 1.0 - th2 / 6.0;
    b = 0.5 - th2 / 24.0;
  } else {
    a = std::sin(th) / th;
    b = (1.0 - std::cos(th)) / th2;
  }
  Mat3 K = tv::skew({w[0], w[1], w[2]});
  Mat3 K2 = la::matmul(K, K);
  Mat3 out = Mat3::identity();
  for (int i = 0; i < 9; ++i) out.a[i] += a * K.a[i] + b * K2.a[i];
  return out;
}

constexpr int kLanes = 8;

// MSAC cost sum w min(r2, tau2) (or the weighted outlier count) of one block and its inlier
// count, in four lanes so that GCC vectorises it without -ffast-math.
inline double accumulate(const double* r2, const double* w, std::int64_t len, double tau2, bool msac,
                         std::int64_t* count) {
  double acc[4] = {0, 0, 0, 0};
  std::int64_t kc[4] = {0, 0, 0, 0};
  std::int64_t k = 0;
  for (; k + 4 <= len; k += 4)
    for (int l = 0; l < 4; ++l) {
      const double r = r2[k + l], wl = w[k + l];
      const std::int64_t inl = (r <= tau2) & (wl > 0);
      kc[l] += inl;
      acc[l] += msac ? wl * (r < tau2 ? r : tau2) : (inl ? 0.0 : wl);
    }
  double c = (acc[0] + acc[1]) + (acc[2] + acc[3]);
  std::int64_t cnt = (kc[0] + kc[1]) + (kc[2] + kc[3]);
  for (; k < len; ++k) {
    const double r = r2[k], wl = w[k];
    const std::int64_t inl = (r <= tau2) & (wl > 0);
    cnt += inl;
    c += msac ? wl * (r < tau2 ? r : tau2) : (inl ? 0.0 : wl);
  }
  *count = cnt;
  return c;
}

// The bounded MSAC score of a 3 x 3 two-view model M (E, H or F) over blocks of 128 points:
// est.block_sq(M, i0, len, r2) gives a block's squared residuals, accumulate its cost and
// inlier count; it returns as soon as the cost reaches bound (count then left unset, as
// ransac.h's Estimator concept allows).
template <class Est>
inline double block_score(const Est& est, const Mat3& M, const double* wt, std::int64_t n, double tau2,
                          bool msac, double bound, std::int64_t* count) {
  double cost = 0.0;
  std::int64_t cnt = 0;
  constexpr std::int64_t L = 128;
  double r2[L];
  for (std::int64_t i0 = 0; i0 < n; i0 += L) {
    const std::int64_t len = std::min<std::int64_t>(L, n - i0);
    est.block_sq(M, i0, len, r2);
    std::int64_t k2 = 0;
    cost += accumulate(r2, wt + i0, len, tau2, msac, &k2);
    cnt += k2;
    if (cost >= bound) return cost;
  }
  *count = cnt;
  return cost;
}

// ------------------------------------------------------------------ relative pose
struct RelPose {
  Mat3 R = Mat3::identity();
  Vec3 t = {0, 0, 0};
};

struct Sampson {
  // r and, with g, dr / dE (9, row-major)
  static inline double eval(const Mat3& E, Vec3 x1, Vec3 x2, double* g) {
    Vec3 ex1 = la::matvec(E, x1);
    Vec3 etx2 = {E.a[0] * x2.x + E.a[3] * x2.y + E.a[6] * x2.z, E.a[1] * x2.x + E.a[4] * x2.y + E.a[7] * x2.z,
                 E.a[2] * x2.x + E.a[5] * x2.y + E.a[8] * x2.z};
    double c = la::dot(x2, ex1);
    double d2 = ex1.x * ex1.x + ex1.y * ex1.y + etx2.x * etx2.x + etx2.y * etx2.y;
    if (g) d2 = d2 > 1e-300 ? d2 : 1e-300;
    double s = std::sqrt(d2);
    double r = d2 > 0 ? c / s : INFINITY;
    if (!g) return r;
    double k = c / (s * d2);
    double X2[3] = {x2.x, x2.y, x2.z}, X1[3] = {x1.x, x1.y, x1.z};
    double A[3] = {ex1.x, ex1.y, 0.0}, Bv[3] = {etx2.x, etx2.y, 0.0};
    for (int i = 0; i < 3; ++i)
      for (int j = 0; j < 3; ++j) g[3 * i + j] = X2[i] * X1[j] / s - k * (A[i] * X1[j] + X2[i] * Bv[j]);
    return r;
  }
};

inline Mat3 essential(const RelPose& m) { return la::matmul(tv::skew(m.t), m.R); }

class RelativePoseEstimator {
 public:
  static constexpr int sample_size = 5;
  static constexpr int max_models = essential5::MAX_SOLUTIONS;
  using Model = RelPose;

  // x1, x2: (n, 3) normalised homogeneous points (z = 1); scale: residual units per
  // normalised unit (the focal length for pixel thresholds).
  static constexpr int kSampleSize = sample_size;
  static constexpr int kMaxModels = max_models;

  RelativePoseEstimator(const double* x1, const double* x2, std::int64_t n, double scale,
                        const double* w = nullptr, int lo_iterations = 4)
      : x1_(x1), x2_(x2), w_(w), n_(n), scale_(scale), lo_iterations_(lo_iterations) {
    // de-interleaved copies for the scoring loops (they vectorise without -ffast-math)
    for (auto* v : {&ax_, &ay_, &az_, &bx_, &by_, &bz_, &wt_}) v->resize(std::size_t(n));
    for (std::int64_t i = 0; i < n; ++i) {
      ax_[i] = x1[3 * i], ay_[i] = x1[3 * i + 1], az_[i] = x1[3 * i + 2];
      bx_[i] = x2[3 * i], by_[i] = x2[3 * i + 1], bz_[i] = x2[3 * i + 2];
      wt_[i] = w ? (w[i] > 0 ? w[i] : 0.0) : 1.0;
    }
  }

  // squared Sampson errors (units of scale) of points [i0, i0 + len), point 2 of datum i
  // taken from partner[i] when partner is given
  void block_sq(const Mat3& E, std::int64_t i0, std::int64_t len, double* out,
                const std::int64_t* partner = nullptr) const {
    const double e00 = E.a[0], e01 = E.a[1], e02 = E.a[2], e10 = E.a[3], e11 = E.a[4], e12 = E.a[5];
    const double e20 = E.a[6], e21 = E.a[7], e22 = E.a[8], s2 = scale_ * scale_;
    const double *X = ax_.data() + i0, *Y = ay_.data() + i0, *Z = az_.data() + i0;
    const double *U = bx_.data() + i0, *V = by_.data() + i0, *Z2 = bz_.data() + i0;
    std::vector<double> pu, pv, pz;
    if (partner) {  // gather the re-paired targets once (keeps the loop below branch-free)
      pu.resize(std::size_t(len)), pv.resize(std::size_t(len)), pz.resize(std::size_t(len));
      for (std::int64_t k = 0; k < len; ++k) {
        const std::int64_t j = partner[i0 + k];
        pu[k] = bx_[j], pv[k] = by_[j], pz[k] = bz_[j];
      }
      U = pu.data(), V = pv.data(), Z2 = pz.data();
    }
    auto one = [&](std::int64_t k) {
      const double u = U[k], v = V[k], z2 = Z2[k];
      const double x = X[k], y = Y[k], z = Z[k];
      const double ex0 = e00 * x + e01 * y + e02 * z, ex1 = e10 * x + e11 * y + e12 * z;
      const double ex2 = e20 * x + e21 * y + e22 * z;
      const double ey0 = e00 * u + e10 * v + e20 * z2, ey1 = e01 * u + e11 * v + e21 * z2;
      const double c = u * ex0 + v * ex1 + z2 * ex2;
      const double d2 = ex0 * ex0 + ex1 * ex1 + ey0 * ey0 + ey1 * ey1;
      const double q = c * c / (d2 > 0 ? d2 : 1.0) * s2;
      out[k] = d2 > 0 ? q : INFINITY;
    };
    std::int64_t k0 = 0;
    for (; k0 + kLanes <= len; k0 += kLanes)  // fixed-length lanes: GCC vectorises them
      for (int l = 0; l < kLanes; ++l) one(k0 + l);
    for (; k0 < len; ++k0) one(k0);
  }

  // ---- the Estimator concept of ransac.h (residuals squared, in units of scale)
  bool valid(std::int64_t i) const { return !w_ || w_[i] > 0; }
  double weight(std::int64_t i) const { return w_ ? w_[i] : 1.0; }
  int solve(const std::int64_t* idx, Model* out) const { return minimal(idx, out); }
  double score(const Model& m, double tau2, bool msac, double bound, std::int64_t* count) const {
    if (top_k_ <= 0 || !msac) return block_score(*this, essential(m), wt_.data(), n_, tau2, msac, bound, count);
    // recording for multistart: scored exactly up to the k-th lowest recorded cost
    const double kb = top_.size() < std::size_t(top_k_) ? INFINITY : top_.back().first;
    const double c = block_score(*this, essential(m), wt_.data(), n_, tau2, msac, std::fmax(bound, kb), count);
    if (c < kb) {
      auto pos = std::upper_bound(top_.begin(), top_.end(), c,
                                  [](double v, const std::pair<double, Model>& e) { return v < e.first; });
      top_.insert(pos, std::make_pair(c, m));
      if (top_.size() > std::size_t(top_k_)) top_.pop_back();
    }
    return c;
  }

  // Multistart LO (ransac.h has_multistart), on after set_multistart(k, rounds): score()
  // records the k candidates of lowest raw MSAC cost among every minimal sample's; after the
  // search each is refit as ransac.h's LO does (local_refit on its inliers, at most `rounds`
  // times while the cost drops) and the lowest refit replaces the search's model when its
  // cost is lower. The search LOs only raw-cost records, and at high outlier rates a noisy
  // all-inlier sample's candidate is rarely one: measured on benchmarks/relpose_diag.py
  // (75 % outliers), the candidates that refit into the true basin ranked 2nd-7th by raw
  // cost while the record went to a nearby local minimum.
  void set_multistart(int k, int rounds) {
    top_k_ = k;
    ms_rounds_ = rounds;
    top_.clear();
    top_.reserve(std::size_t(std::max(k, 0) + 1));
  }
  int multistart(Model& best, double& cost, double tau2, bool msac) const {
    int refits = 0;
    std::vector<double> r2(static_cast<std::size_t>(n_)), rn(static_cast<std::size_t>(n_)),
        w(static_cast<std::size_t>(n_));
    for (const auto& entry : top_) {
      Model m = entry.second;
      residuals(m, r2.data());
      std::int64_t cnt = 0;
      double c = ransac::detail::score_residuals(*this, r2.data(), tau2, msac, &cnt);
      for (int it = 0; it < ms_rounds_; ++it) {
        for (std::int64_t i = 0; i < n_; ++i) w[std::size_t(i)] = (r2[std::size_t(i)] <= tau2 && valid(i)) ? weight(i) : 0.0;
        Model lm = m;
        const bool ok = local_refit(w.data(), lm);
        ++refits;
        if (!ok) break;
        residuals(lm, rn.data());
        const double c2 = ransac::detail::score_residuals(*this, rn.data(), tau2, msac, &cnt);
        if (!(std::isfinite(c2) && c2 < c)) break;
        const double prev = c;
        m = lm;
        r2.swap(rn);
        c = c2;
        if (!(c2 < prev * (1.0 - 1e-9))) break;
      }
      if (c < cost) {
        cost = c;
        best = m;
      }
    }
    top_.clear();
    return refits;
  }
  // m, or the decomposition of its E with the most inliers (r2 <= tau2) in front of both
  // cameras where fewer than half of them are: E and -E, hence all four decompositions,
  // have the same Sampson cost, and a refit keeps the decomposition its candidate was
  // chosen with on its own five points (seen: a multistart winner with t reversed, which
  // the cheirality test then reported BEHIND_CAMERA).
  Model front_most(const Model& m, const double* r2, double tau2) const {
    std::int64_t front = 0, cnt = 0;
    for (std::int64_t i = 0; i < n_; ++i)
      if (r2[i] <= tau2 && valid(i)) {
        ++cnt;
        front += triangulate::in_front(m.R, m.t, p1(i), p2(i));
      }
    if (2 * front >= cnt) return m;
    Mat3 Rs[4];
    Vec3 ts[4];
    if (!triangulate::decompose_essential(essential(m), Rs, ts)) return m;
    std::int64_t most = front;
    Model out = m;
    for (int k = 0; k < 4; ++k) {
      std::int64_t f = 0;
      for (std::int64_t i = 0; i < n_; ++i)
        if (r2[i] <= tau2 && valid(i)) f += triangulate::in_front(Rs[k], ts[k], p1(i), p2(i));
      if (f > most) {
        most = f;
        out.R = Rs[k];
        out.t = ts[k];
      }
    }
    return out;
  }
  void residuals(const Model& m, double* r2) const { block_sq(essential(m), 0, n_, r2); }
  void residuals_paired(const Model& m, const std::int64_t* partner, double* r2) const {
    block_sq(essential(m), 0, n_, r2, partner);
  }
  // LO: a few least-squares LM steps on the inliers (as two_view.RelativePoseEstimator.refit),
  // or, after set_truncated_lo, PoseLib's LO (truncated_fit)
  bool local_refit(const double* w, Model& m) const {
    Model c = m;
    if (lo_widen_ > 0) {
      truncated_fit(c, w, lo_tau_, lo_widen_, lo_steps_);
    } else {
      lm(c, w, pnp::L2, scale_, lo_iterations_);
    }
    if (!all_finite(c.R.a, 9)) return false;
    m = c;
    return true;
  }

  // PoseLib's LO (relative_pose.cc RelativePoseEstimator::refine_model): from m, the points
  // within sqrt(widen) tau of m (the support), then LM on the truncated loss
  //     sum_{i in support} w_i min(r_i^2, tau^2)
  // (tau in the residual's units): each step a Gauss-Newton step on the support's points
  // within tau of the current model (the truncated loss's IRLS weights, re-selected after
  // every accepted step), accepted when the truncated cost drops. w: the caller's weights
  // (only their support, w_i > 0 or the datum's own weight, is used: the support is
  // re-selected here). Returns the number of LM iterations run.
  int truncated_fit(Model& m, const double*, double tau, double widen, int iterations) const {
    const double c = tau / scale_, c2 = c * c, wide2 = widen * c2;
    std::vector<double> sup(static_cast<std::size_t>(n_)), wi(static_cast<std::size_t>(n_));
    auto residuals_n = [&](const Model& mm, double* r2n) {  // normalised units
      const Mat3 E = essential(mm);
      for (std::int64_t i = 0; i < n_; ++i) {
        const double r = Sampson::eval(E, p1(i), p2(i), nullptr);
        r2n[i] = std::isfinite(r) ? r * r : INFINITY;
      }
    };
    std::vector<double> r2n(static_cast<std::size_t>(n_));
    residuals_n(m, r2n.data());
    std::int64_t ns = 0;
    for (std::int64_t i = 0; i < n_; ++i) {
      sup[std::size_t(i)] = (valid(i) && r2n[std::size_t(i)] <= wide2) ? weight(i) : 0.0;
      ns += sup[std::size_t(i)] > 0;
    }
    if (ns <= sample_size) return 0;
    auto tcost = [&](const double* r2) {
      double s = 0.0;
      for (std::int64_t i = 0; i < n_; ++i)
        if (sup[std::size_t(i)] > 0) s += sup[std::size_t(i)] * std::fmin(r2[i], c2);
      return s;
    };
    Model cur = m;
    double cost = tcost(r2n.data());
    double lam = 1e-4;
    std::vector<double> rt(static_cast<std::size_t>(n_));
    int used = 0;
    for (int it = 0; it < iterations; ++it) {
      ++used;
      for (std::int64_t i = 0; i < n_; ++i)
        wi[std::size_t(i)] = r2n[std::size_t(i)] <= c2 ? sup[std::size_t(i)] : 0.0;
      Model nm;
      double sn;
      if (!damped_step(cur, wi.data(), pnp::L2, c, lam, nm, sn)) break;
      residuals_n(nm, rt.data());
      const double cn = tcost(rt.data());
      const bool acc = std::isfinite(cn) && cn < cost;
      const double rel = acc ? (cost - cn) / std::fmax(cost, 1e-300) : 0.0;
      if (acc) {
        cur = nm;
        cost = cn;
        r2n.swap(rt);
        lam = std::fmax(lam * 0.1, 1e-10);
      } else {
        lam = std::fmin(lam * 10.0, 1e10);
      }
      if ((acc && rel < 1e-12) || sn < 1e-12 || lam >= 1e10 || cost <= 1e-30) break;
    }
    m = cur;
    return used;
  }

  // LO as PoseLib's (truncated_fit with tau, widen, `iterations` LM iterations a refit);
  // widen <= 0 restores the least-squares LO
  void set_truncated_lo(double tau, double widen, int iterations) {
    lo_tau_ = tau;
    lo_widen_ = widen;
    lo_steps_ = iterations;
  }
  // the final robust refinement runs after the search (refine_on_inliers)
  bool final_refit(const double*, Model&) const { return false; }

  std::int64_t size() const { return n_; }
  Vec3 p1(std::int64_t i) const { return {x1_[3 * i], x1_[3 * i + 1], x1_[3 * i + 2]}; }
  Vec3 p2(std::int64_t i) const { return {x2_[3 * i], x2_[3 * i + 1], x2_[3 * i + 2]}; }

  int minimal(const std::int64_t* idx, Model* out) const {
    double a[15], b[15];
    for (int k = 0; k < 5; ++k)
      for (int d = 0; d < 3; ++d) {
        a[3 * k + d] = x1_[3 * idx[k] + d];
        b[3 * k + d] = x2_[3 * idx[k] + d];
      }
    Mat3 Rs[max_models];
    Vec3 ts[max_models];
    int n = essential5::relative_poses(a, b, Rs, ts, 0);
    for (int i = 0; i < n; ++i) out[i] = {Rs[i], ts[i]};
    return n;
  }

  // squared residuals (units of scale) for every point
  void sq_residuals(const Model& m, double* r2) const {
    Mat3 E = essential(m);
    const double s2 = scale_ * scale_;
    for (std::int64_t i = 0; i < n_; ++i) {
      double r = Sampson::eval(E, p1(i), p2(i), nullptr);
      r2[i] = std::isfinite(r) ? r * r * s2 : INFINITY;
    }
  }

  double sq_residual(const Model& m, std::int64_t i) const {
    double r = Sampson::eval(essential(m), p1(i), p2(i), nullptr);
    return std::isfinite(r) ? r * r * scale_ * scale_ : INFINITY;
  }

  // Levenberg-Marquardt on sum w_i rho(r_i^2) (normalised units; loss_scale in the
  // residual's units). Returns the number of iterations run.
  int lm(Model& m, const double* w, int loss, double loss_scale, int iterations) const {
    const double c = loss_scale / scale_;
    double lam = 1e-4;
    Model cur = m;
    double cost = cost_of(cur, w, loss, c);
    if (!std::isfinite(cost)) return 0;
    int used = 0;
    for (int it = 0; it < iterations; ++it) {
      ++used;
      Model nm;
      double sn;
      if (!damped_step(cur, w, loss, c, lam, nm, sn)) break;
      double cn = cost_of(nm, w, loss, c);
      bool acc = std::isfinite(cn) && cn < cost;
      double rel = acc ? (cost - cn) / std::fmax(cost, 1e-300) : 0.0;
      if (acc) {
        cur = nm;
        cost = cn;
        lam = std::fmax(lam * 0.1, 1e-10);
      } else {
        lam = std::fmin(lam * 10.0, 1e10);
      }
      if ((acc && rel < 1e-12) || sn < 1e-12 || lam >= 1e10 || cost <= 1e-30) break;
    }
    m = cur;
    return used;
  }

  // One damped Gauss-Newton step of the Sampson LM from cur (weights w, loss at scale c in
  // normalised units, damping lam on the diagonal): the trial model nm (rotor step composed
  // on the left, t moved in its tangent plane and renormalised) and the step's norm sn;
  // false when the damped normal equations cannot be solved.
  bool damped_step(const Model& cur, const double* w, int loss, double c, double lam, Model& nm,
                   double& sn) const {
    double H[25] = {}, g[5] = {};
    Vec3 b1, b2;
    normal_equations(cur, w, loss, c, H, g, b1, b2);
    double dmax = 0.0;
    for (int i = 0; i < 5; ++i) dmax = std::fmax(dmax, H[6 * i]);
    double Hd[25];
    for (int i = 0; i < 25; ++i) Hd[i] = H[i];
    for (int i = 0; i < 5; ++i) Hd[6 * i] += lam * std::fmax(H[6 * i], 1e-12 * (1.0 + dmax));
    double mg[5] = {-g[0], -g[1], -g[2], -g[3], -g[4]}, step[5];
    if (!la::cholesky_solve<5>(Hd, mg, step) || !all_finite(step, 5)) return false;
    nm.R = la::matmul(rodrigues(step), cur.R);
    nm.t = tv::normalised(cur.t + step[3] * b1 + step[4] * b2);
    sn = std::sqrt(step[0] * step[0] + step[1] * step[1] + step[2] * step[2] + step[3] * step[3] +
                   step[4] * step[4]);
    return true;
  }

  // cost sum w rho(r^2) in normalised units (c: loss scale in normalised units)
  double cost_of(const Model& m, const double* w, int loss, double c) const {
    Mat3 E = essential(m);
    double s = 0.0;
    for (std::int64_t i = 0; i < n_; ++i) {
      double wi = w ? w[i] : 1.0;
      if (wi == 0.0) continue;
      double r = Sampson::eval(E, p1(i), p2(i), nullptr);
      if (!std::isfinite(r)) r = 1e150;
      s += wi * loss_cost(r * r, loss, c);
    }
    return s;
  }

  // H += sum w rho'(r^2) J J^T, g += sum w rho'(r^2) r J (J = d r / d (w, b) in the LM's
  // tangent coordinates, b1, b2 the basis of t's tangent plane; H, g zeroed by the caller):
  // the LM's normal equations, and the Jacobian of the pose covariance (relpose_finish.h)
  void normal_equations(const Model& m, const double* w, int loss, double c, double* H, double* g, Vec3& b1,
                        Vec3& b2) const {
    Vec3 t = m.t;
    Vec3 ax = std::fabs(t.x) < 0.9 ? Vec3{1, 0, 0} : Vec3{0, 1, 0};
    b1 = tv::normalised(la::cross(ax, t));
    b2 = la::cross(t, b1);
    Mat3 tx = tv::skew(t);
    Mat3 D[5];
    const Vec3 e[3] = {{1, 0, 0}, {0, 1, 0}, {0, 0, 1}};
    for (int j = 0; j < 3; ++j) D[j] = la::matmul(la::matmul(tx, tv::skew(e[j])), m.R);
    D[3] = la::matmul(tv::skew(b1), m.R);
    D[4] = la::matmul(tv::skew(b2), m.R);
    Mat3 E = la::matmul(tx, m.R);
    for (std::int64_t i = 0; i < n_; ++i) {
      double wi = w ? w[i] : 1.0;
      if (wi == 0.0) continue;
      double gr[9];
      double r = Sampson::eval(E, p1(i), p2(i), gr);
      double wr = wi * loss_weight(r * r, loss, c);
      double J[5];
      for (int p = 0; p < 5; ++p) {
        double acc = 0.0;
        for (int q = 0; q < 9; ++q) acc += gr[q] * D[p].a[q];
        J[p] = acc;
      }
      for (int p = 0; p < 5; ++p) {
        g[p] += wr * J[p] * r;
        for (int q = 0; q <= p; ++q) H[5 * p + q] += wr * J[p] * J[q];
      }
    }
    for (int p = 0; p < 5; ++p)
      for (int q = p + 1; q < 5; ++q) H[5 * p + q] = H[5 * q + p];
  }

 private:
  const double *x1_, *x2_, *w_;
  std::int64_t n_;
  double scale_;
  int lo_iterations_;
  double lo_tau_ = 0.0, lo_widen_ = 0.0;
  int lo_steps_ = 0, top_k_ = 0, ms_rounds_ = 0;
  mutable std::vector<std::pair<double, Model>> top_;  // multistart record (cost, model), ascending
  std::vector<double> ax_, ay_, az_, bx_, by_, bz_, wt_;
};

// ------------------------------------------------------------------ homography
inline bool transfer_both(const Mat3& H, const Mat3& Hi, double x, double y, double u, double v, double* r) {
  double fx = H.a[0] * x + H.a[1] * y + H.a[2], fy = H.a[3] * x + H.a[4] * y + H.a[5],
         fz = H.a[6] * x + H.a[7] * y + H.a[8];
  double bx = Hi.a[0] * u + Hi.a[1] * v + Hi.a[2], by = Hi.a[3] * u + Hi.a[4] * v + Hi.a[5],
         bz = Hi.a[6] * u + Hi.a[7] * v + Hi.a[8];
  if (std::fabs(fz) <= 1e-300) fz = 1e-300;
  if (std::fabs(bz) <= 1e-300) bz = 1e-300;
  r[0] = fx / fz - u;
  r[1] = fy / fz - v;
  r[2] = bx / bz - x;
  r[3] = by / bz - y;
  return true;
}

class HomographyEstimator {
 public:
  static constexpr int sample_size = 4;
  static constexpr int max_models = 1;
  using Model = Mat3;

  static constexpr int kSampleSize = sample_size;
  static constexpr int kMaxModels = max_models;

  HomographyEstimator(const double* p1, const double* p2, std::int64_t n, const double* w = nullptr)
      : p1_(p1), p2_(p2), w_(w), n_(n) {
    for (auto* v : {&ax_, &ay_, &bx_, &by_, &wt_}) v->resize(std::size_t(n));
    for (std::int64_t i = 0; i < n; ++i) {
      ax_[i] = p1[2 * i], ay_[i] = p1[2 * i + 1], bx_[i] = p2[2 * i], by_[i] = p2[2 * i + 1];
      wt_[i] = w ? (w[i] > 0 ? w[i] : 0.0) : 1.0;
    }
  }

  void block_sq(const Mat3& H, std::int64_t i0, std::int64_t len, double* out,
                const std::int64_t* partner = nullptr) const {
    const double h00 = H.a[0], h01 = H.a[1], h02 = H.a[2], h10 = H.a[3], h11 = H.a[4], h12 = H.a[5];
    const double h20 = H.a[6], h21 = H.a[7], h22 = H.a[8];
    const double *X = ax_.data() + i0, *Y = ay_.data() + i0;
    const double *U = bx_.data() + i0, *V = by_.data() + i0;
    std::vector<double> pu, pv;
    if (partner) {
      pu.resize(std::size_t(len)), pv.resize(std::size_t(len));
      for (std::int64_t k = 0; k < len; ++k) pu[k] = bx_[partner[i0 + k]], pv[k] = by_[partner[i0 + k]];
      U = pu.data(), V = pv.data();
    }
    auto one = [&](std::int64_t k) {
      const double x = X[k], y = Y[k];
      const double qx = h00 * x + h01 * y + h02, qy = h10 * x + h11 * y + h12, qz = h20 * x + h21 * y + h22;
      const double zi = 1.0 / (qz != 0.0 ? qz : 1.0);
      const double du = qx * zi - U[k], dv = qy * zi - V[k];
      const double q = du * du + dv * dv;
      out[k] = qz != 0.0 ? q : INFINITY;
    };
    std::int64_t k0 = 0;
    for (; k0 + kLanes <= len; k0 += kLanes)
      for (int l = 0; l < kLanes; ++l) one(k0 + l);
    for (; k0 < len; ++k0) one(k0);
  }
  std::int64_t size() const { return n_; }

  // ---- the Estimator concept of ransac.h (squared transfer errors, pixels^2)
  bool valid(std::int64_t i) const { return !w_ || w_[i] > 0; }
  double weight(std::int64_t i) const { return w_ ? w_[i] : 1.0; }
  int solve(const std::int64_t* idx, Model* out) const { return minimal(idx, out); }
  double score(const Model& H, double tau2, bool msac, double bound, std::int64_t* count) const {
    return block_score(*this, H, wt_.data(), n_, tau2, msac, bound, count);
  }
  void residuals(const Model& H, double* r2) const { block_sq(H, 0, n_, r2); }
  void residuals_paired(const Model& H, const std::int64_t* partner, double* r2) const {
    block_sq(H, 0, n_, r2, partner);
  }
  bool local_refit(const double* w, Model& H) const { return refit(H, w); }
  bool final_refit(const double*, Model&) const { return false; }

  bool degenerate(const std::int64_t* idx) const {
    double a[8], b[8];
    gather(idx, a, b);
    return !homography::not_collinear(a) || !homography::not_collinear(b);
  }

  int minimal(const std::int64_t* idx, Model* out) const {
    double a[8], b[8];
    gather(idx, a, b);
    if (!homography::not_collinear(a) || !homography::not_collinear(b)) return 0;
    Mat3 H;
    if (!homography::dlt(a, b, nullptr, 4, H)) return 0;
    out[0] = H;
    return 1;
  }

  void sq_residuals(const Model& H, double* r2) const {
    for (std::int64_t i = 0; i < n_; ++i)
      r2[i] = homography::transfer_sq(H, p1_[2 * i], p1_[2 * i + 1], p2_[2 * i], p2_[2 * i + 1]);
  }
  double sq_residual(const Model& H, std::int64_t i) const {
    return homography::transfer_sq(H, p1_[2 * i], p1_[2 * i + 1], p2_[2 * i], p2_[2 * i + 1]);
  }

  // LO: weighted DLT on the points of positive weight
  bool refit(Model& H, const double* w) const {
    std::int64_t cnt = 0;
    for (std::int64_t i = 0; i < n_; ++i) cnt += w[i] > 0;
    if (cnt < 4) return false;
    Mat3 Hn;
    if (!homography::dlt(p1_, p2_, w, n_, Hn)) return false;
    H = Hn;
    return true;
  }

  // LM over the points of positive weight on the symmetric transfer error
  // sum w (|p2 - pi(H p1)|^2 + |p1 - pi(H^-1 p2)|^2), or with symmetric = false on the
  // forward transfer error sum w |p2 - pi(H p1)|^2 (OpenCV's findHomography refinement).
  int lm(Model& H, const double* w, int iterations, bool symmetric = true) const {
    tv::Similarity2 T1 = tv::hartley(p1_, w, n_), T2 = tv::hartley(p2_, w, n_);
    Mat3 T1i = T1.inverse();
    Mat3 Hn = la::matmul(la::matmul(T2.matrix(), H), T1i);
    tv::scale_unit(Hn);
    if (!(std::fabs(la::det(Hn)) > 1e-12)) return 0;
    const double wf = 1.0 / (T2.s * T2.s), wb = symmetric ? 1.0 / (T1.s * T1.s) : 0.0;
    auto cost_of = [&](const Mat3& M) -> double {
      Mat3 Mi = Mat3::identity();
      if (symmetric && !la::inverse(M, Mi)) return INFINITY;
      double s = 0.0;
      for (std::int64_t i = 0; i < n_; ++i) {
        double wi = w ? w[i] : 1.0;
        if (wi == 0.0) continue;
        double r[4];
        transfer_both(M, Mi, T1.s * (p1_[2 * i] - T1.cx), T1.s * (p1_[2 * i + 1] - T1.cy),
                      T2.s * (p2_[2 * i] - T2.cx), T2.s * (p2_[2 * i + 1] - T2.cy), r);
        s += wi * (wf * (r[0] * r[0] + r[1] * r[1]) + wb * (r[2] * r[2] + r[3] * r[3]));
      }
      return s;
    };
    double cost = cost_of(Hn);
    double lam = 1e-4;
    int used = 0;
    for (int it = 0; it < iterations && std::isfinite(cost); ++it) {
      ++used;
      double Hm[81] = {}, g[9] = {};
      Mat3 Hi = Mat3::identity();
      if (symmetric && !la::inverse(Hn, Hi)) break;
      for (std::int64_t i = 0; i < n_; ++i) {
        double wi = w ? w[i] : 1.0;
        if (wi == 0.0) continue;
        double x = T1.s * (p1_[2 * i] - T1.cx), y = T1.s * (p1_[2 * i + 1] - T1.cy);
        double u = T2.s * (p2_[2 * i] - T2.cx), v = T2.s * (p2_[2 * i + 1] - T2.cy);
        double q1[3] = {x, y, 1.0}, q2[3] = {u, v, 1.0};
        double f[3], b[3];
        for (int k = 0; k < 3; ++k) {
          f[k] = Hn.a[3 * k] * q1[0] + Hn.a[3 * k + 1] * q1[1] + Hn.a[3 * k + 2];
          b[k] = Hi.a[3 * k] * q2[0] + Hi.a[3 * k + 1] * q2[1] + Hi.a[3 * k + 2];
        }
        double fz = std::fabs(f[2]) > 1e-300 ? f[2] : 1e-300, bz = std::fabs(b[2]) > 1e-300 ? b[2] : 1e-300;
        double pf[2] = {f[0] / fz, f[1] / fz}, pb[2] = {b[0] / bz, b[1] / bz};
        double r[4] = {pf[0] - u, pf[1] - v, pb[0] - x, pb[1] - y};
        double J[4][9] = {};
        for (int a = 0; a < 2; ++a)
          for (int j = 0; j < 3; ++j) {
            J[a][3 * a + j] = q1[j] / fz;
            J[a][6 + j] = -pf[a] * q1[j] / fz;
          }
        // backward: d b_k / d H_ij = -Hi[k, i] b_j
        for (int i2 = 0; i2 < 3; ++i2)
          for (int j = 0; j < 3; ++j) {
            double db0 = -Hi.a[i2] * b[j], db1 = -Hi.a[3 + i2] * b[j], db2 = -Hi.a[6 + i2] * b[j];
            J[2][3 * i2 + j] = (db0 - pb[0] * db2) / bz;
            J[3][3 * i2 + j] = (db1 - pb[1] * db2) / bz;
          }
        const double rw[4] = {wi * wf, wi * wf, wi * wb, wi * wb};
        for (int a = 0; a < (symmetric ? 4 : 2); ++a)
          for (int p = 0; p < 9; ++p) {
            g[p] += rw[a] * J[a][p] * r[a];
            for (int q = 0; q <= p; ++q) Hm[9 * p + q] += rw[a] * J[a][p] * J[a][q];
          }
      }
      for (int p = 0; p < 9; ++p)
        for (int q = p + 1; q < 9; ++q) Hm[9 * p + q] = Hm[9 * q + p];
      double tr = 0.0;
      for (int p = 0; p < 9; ++p) tr += Hm[10 * p];
      for (int p = 0; p < 9; ++p)
        for (int q = 0; q < 9; ++q) Hm[9 * p + q] += Hn.a[p] * Hn.a[q] * tr;
      double Hd[81];
      for (int i = 0; i < 81; ++i) Hd[i] = Hm[i];
      for (int p = 0; p < 9; ++p) Hd[10 * p] += lam * std::fmax(Hm[10 * p], 1e-12);
      double mg[9], step[9];
      for (int p = 0; p < 9; ++p) mg[p] = -g[p];
      if (!la::cholesky_solve<9>(Hd, mg, step) || !all_finite(step, 9)) break;
      Mat3 Hnew;
      for (int p = 0; p < 9; ++p) Hnew.a[p] = Hn.a[p] + step[p];
      tv::scale_unit(Hnew);
      bool good = std::fabs(la::det(Hnew)) > 1e-12;
      double cn = good ? cost_of(Hnew) : INFINITY;
      bool acc = good && std::isfinite(cn) && cn < cost;
      double rel = acc ? (cost - cn) / std::fmax(cost, 1e-300) : 0.0;
      if (acc) {
        Hn = Hnew;
        cost = cn;
        lam = std::fmax(lam * 0.1, 1e-12);
      } else {
        lam = std::fmin(lam * 10.0, 1e10);
      }
      if ((acc && rel < 1e-12) || lam >= 1e10 || cost <= 1e-30) break;
    }
    Mat3 out = la::matmul(la::matmul(T2.inverse(), Hn), T1.matrix());
    tv::scale_unit(out);
    if (all_finite(out.a, 9)) H = out;
    return used;
  }

 private:
  void gather(const std::int64_t* idx, double* a, double* b) const {
    for (int k = 0; k < 4; ++k) {
      a[2 * k] = p1_[2 * idx[k]];
      a[2 * k + 1] = p1_[2 * idx[k] + 1];
      b[2 * k] = p2_[2 * idx[k]];
      b[2 * k + 1] = p2_[2 * idx[k] + 1];
    }
  }
  const double *p1_, *p2_, *w_;
  std::int64_t n_;
  std::vector<double> ax_, ay_, bx_, by_, wt_;
};

// ------------------------------------------------------------------ fundamental matrix
class FundamentalEstimator {
 public:
  using Model = Mat3;
  static constexpr int kSampleSize = 7;
  static constexpr int kMaxModels = 3;

  // p1, p2: (n, 2) pixels; w (n) or null; refine: the final refit runs (else none).
  FundamentalEstimator(const double* p1, const double* p2, std::int64_t n, const double* w = nullptr,
                       bool refine = true)
      : p1_(p1), p2_(p2), w_(w), n_(n), refine_(refine) {
    for (auto* v : {&ax_, &ay_, &bx_, &by_, &wt_}) v->resize(std::size_t(n));
    for (std::int64_t i = 0; i < n; ++i) {
      ax_[i] = p1[2 * i], ay_[i] = p1[2 * i + 1], bx_[i] = p2[2 * i], by_[i] = p2[2 * i + 1];
      wt_[i] = w ? (w[i] > 0 ? w[i] : 0.0) : 1.0;
    }
  }

  // squared Sampson errors of points [i0, i0 + len) (target of datum i from partner[i]);
  // with d2 also the Sampson denominators
  void block_sq(const Mat3& F, std::int64_t i0, std::int64_t len, double* out, const std::int64_t* partner = nullptr,
                double* den = nullptr) const {
    const double f00 = F.a[0], f01 = F.a[1], f02 = F.a[2], f10 = F.a[3], f11 = F.a[4], f12 = F.a[5];
    const double f20 = F.a[6], f21 = F.a[7], f22 = F.a[8];
    const double *X = ax_.data() + i0, *Y = ay_.data() + i0;
    const double *U = bx_.data() + i0, *V = by_.data() + i0;
    std::vector<double> pu, pv;
    if (partner) {
      pu.resize(std::size_t(len)), pv.resize(std::size_t(len));
      for (std::int64_t k = 0; k < len; ++k) pu[k] = bx_[partner[i0 + k]], pv[k] = by_[partner[i0 + k]];
      U = pu.data(), V = pv.data();
    }
    auto one = [&](std::int64_t k) {
      const double x = X[k], y = Y[k], u = U[k], v = V[k];
      const double ex0 = f00 * x + f01 * y + f02, ex1 = f10 * x + f11 * y + f12, ex2 = f20 * x + f21 * y + f22;
      const double ey0 = f00 * u + f10 * v + f20, ey1 = f01 * u + f11 * v + f21;
      const double c = u * ex0 + v * ex1 + ex2;
      const double d2 = ex0 * ex0 + ex1 * ex1 + ey0 * ey0 + ey1 * ey1;
      const double q = c * c / (d2 > 0 ? d2 : 1.0);
      out[k] = d2 > 0 ? q : INFINITY;
      if (den) den[k] = d2;
    };
    std::int64_t k0 = 0;
    if (den) {
      for (; k0 < len; ++k0) one(k0);
      return;
    }
    for (; k0 + kLanes <= len; k0 += kLanes)
      for (int l = 0; l < kLanes; ++l) one(k0 + l);
    for (; k0 < len; ++k0) one(k0);
  }

  // ---- the Estimator concept of ransac.h (squared Sampson errors, pixels^2)
  std::int64_t size() const { return n_; }
  bool valid(std::int64_t i) const { return !w_ || w_[i] > 0; }
  double weight(std::int64_t i) const { return w_ ? w_[i] : 1.0; }
  int solve(const std::int64_t* idx, Model* out) const {
    double a[14], b[14];
    for (int k = 0; k < 7; ++k) {
      a[2 * k] = p1_[2 * idx[k]], a[2 * k + 1] = p1_[2 * idx[k] + 1];
      b[2 * k] = p2_[2 * idx[k]], b[2 * k + 1] = p2_[2 * idx[k] + 1];
    }
    return fundamental::seven_point(a, b, out);
  }
  double score(const Model& F, double tau2, bool msac, double bound, std::int64_t* count) const {
    return block_score(*this, F, wt_.data(), n_, tau2, msac, bound, count);
  }
  void residuals(const Model& F, double* r2) const { block_sq(F, 0, n_, r2); }
  void residuals_paired(const Model& F, const std::int64_t* partner, double* r2) const {
    block_sq(F, 0, n_, r2, partner);
  }
  bool local_refit(const double* w, Model& F) const { return refit(w, F); }
  bool final_refit(const double* w, Model& F) const { return refine_ && refit(w, F); }

  // three rounds of the eight-point fit weighted by w_i / d2_i (scaled to max 1); a round
  // whose fit is not finite keeps the previous F (as FundamentalEstimator.refit)
  bool refit(const double* w, Model& F) const {
    const std::size_t nn = static_cast<std::size_t>(n_);
    std::vector<double> r2(nn), d2(nn), wk(nn);
    Mat3 cur = F;
    for (int round = 0; round < 3; ++round) {
      block_sq(cur, 0, n_, r2.data(), nullptr, d2.data());
      double mx = 0.0;
      for (std::int64_t i = 0; i < n_; ++i) {
        const double v = d2[std::size_t(i)] > 0 ? w[i] / d2[std::size_t(i)] : 0.0;
        wk[std::size_t(i)] = v;
        mx = std::fmax(mx, v);
      }
      mx = std::fmax(mx, 1e-300);
      for (auto& v : wk) v /= mx;
      Mat3 Fn;
      if (fundamental::eight_point(p1_, p2_, wk.data(), n_, Fn)) cur = Fn;
    }
    if (!all_finite(cur.a, 9)) return false;
    F = cur;
    return true;
  }

 private:
  const double *p1_, *p2_, *w_;
  std::int64_t n_;
  bool refine_;
  std::vector<double> ax_, ay_, bx_, by_, wt_;
};

// One fundamental-matrix problem: ransac::run with the seven-point estimator (LO and, with
// refine, the final refit = the Sampson-reweighted eight-point). cost: the RMS Sampson
// error of the inliers (pixels).
struct FundamentalOut {
  Mat3 F = Mat3{{0, 0, 0, 0, 0, 0, 0, 0, 0}};
  ransac::Report report;
  double cost = 0.0;
};

// Constants of the plane check (gavision/kernels/tuning.py, FUNDAMENTAL_PLANE_*).
struct PlaneCheck {
  double ratio = 5.0 / 7.0;      // plane share of the F inliers that triggers the check
  double h_factor = 2.0;         // homography transfer threshold / F threshold
  std::int64_t min_hyp = 20, max_hyp = 500;  // parallax hypotheses (exact stopping rule between)
  std::int64_t min_parallax = 8;             // off-plane inliers that confirm an epipole
  int lo_iterations = 10;                    // least-squares epipole refits on a new best
  double scale_factor = 8.0, scale_floor = 1e-6;  // the data's own scale (pixels)
};

// MSAC cost sum w min(r^2, tau^2) of F over all points (inf when NaN); r2 filled.
inline double fundamental_msac(const FundamentalEstimator& est, const Mat3& F, double tau2, double* r2) {
  est.residuals(F, r2);
  double c = 0.0;
  for (std::int64_t i = 0; i < est.size(); ++i)
    if (est.valid(i)) c += est.weight(i) * std::fmin(r2[i], tau2);
  return std::isnan(c) ? INFINITY : c;
}

// The plane check after the seven-point search (Chum, Werner & Matas, "Two-view geometry
// estimation unaffected by a dominant plane", CVPR 2005, DEGENSAC): when one homography
// H (four-point RANSAC among the F inliers, transfer threshold at the data's own scale,
// at most h_factor tau) holds at
// least `ratio` of the F inliers, most seven-point samples held 5 of 7 points on H and
// their F is arbitrary off the plane. F is then recovered by plane and parallax: F =
// [e']x H with the epipole e' = l_i x l_j, l = (H x) x x' the line through the
// transferred point and its match, from two points off the plane (sampler.h samples
// among the points H does not explain, the exact stopping rule on their support), MSAC
// on the Sampson error over all points, each new best refined by LO (the epipole by
// reweighted least squares: the distance of x' to the line through pi(H x) and e', over
// the off-plane inliers, while the cost drops), then the
// Sampson-reweighted eight-point refit (kept when it keeps at least as many inliers);
// the larger support of this F and the search's wins (the MSAC cost on ties). Without min_parallax off-plane
// inliers confirming it the scene is a plane and F undefined: DEGENERATE.
// Returns true when the check ran (dominant plane); F, inl, r2 updated; status set.
inline bool plane_check(const double* p1, const double* p2, const double* w, std::int64_t n,
                        const FundamentalEstimator& est, const ransac::Options& o, std::int64_t problem,
                        const PlaneCheck& pc, Mat3& F, std::uint8_t* inl, double* r2, std::int32_t& status) {
  const std::size_t nn = static_cast<std::size_t>(n);
  std::vector<double> wf(nn);
  std::int64_t nin = 0;
  for (std::int64_t i = 0; i < n; ++i) wf[std::size_t(i)] = inl[i] ? 1.0 : 0.0, nin += inl[i] != 0;
  if (nin < 8) return false;
  // the homography threshold at the data's own scale (as two_view._data_scale): factor x
  // 1.4826 x the median Sampson error of F over its inliers, rounded down to a power of
  // two, within [floor, h_factor tau]; exact data is measured at its own scale, where the
  // depth relief shows
  const double tau2 = o.threshold * o.threshold;
  fundamental_msac(est, F, tau2, r2);
  std::vector<double> rs;
  for (std::int64_t i = 0; i < n; ++i)
    if (inl[i]) rs.push_back(std::sqrt(r2[i]));
  const std::size_t h = rs.size() / 2;
  std::nth_element(rs.begin(), rs.begin() + std::ptrdiff_t(h), rs.end());
  double med = rs[h];
  if (rs.size() % 2 == 0) med = 0.5 * (*std::max_element(rs.begin(), rs.begin() + std::ptrdiff_t(h)) + med);
  double hs = pc.scale_factor * 1.4826 * (std::isfinite(med) ? med : INFINITY);
  hs = std::fmin(std::fmax(hs, pc.scale_floor), pc.h_factor * o.threshold);
  hs = std::exp2(std::floor(std::log2(hs)));
  HomographyEstimator hest(p1, p2, n, wf.data());
  ransac::Options oh = o;
  oh.threshold = hs;
  oh.min_iterations = 50, oh.max_iterations = 100, oh.significance = 0.0, oh.min_inliers = 4;
  oh.final_refine = false, oh.prosac = false;
  Mat3 H = Mat3::identity();
  std::vector<std::uint8_t> hinl(nn);
  const ransac::Report hr = ransac::run(hest, oh, problem, H, hinl.data());
  if (hr.status != OK || !all_finite(H.a, 9)) return false;
  std::int64_t nh = 0;
  for (std::int64_t i = 0; i < n; ++i) nh += inl[i] && hinl[std::size_t(i)];
  if (double(nh) < pc.ratio * double(nin)) return false;
  // plane and parallax: candidates are the valid points H does not explain
  std::vector<std::int64_t> order;
  std::vector<std::uint8_t> off(nn);
  for (std::int64_t i = 0; i < n; ++i) {
    off[std::size_t(i)] = est.valid(i) && !hinl[std::size_t(i)];
    if (off[std::size_t(i)]) order.push_back(i);
  }
  const std::int64_t M = std::int64_t(order.size());
  // q_i = pi(H x_i) and the lines l_i = q_i x x'_i (0 where H x_i is at infinity)
  std::vector<Vec3> lines(nn), qs(nn);
  for (std::int64_t i = 0; i < n; ++i) {
    Vec3 q = la::matvec(H, Vec3{p1[2 * i], p1[2 * i + 1], 1.0});
    q = q.z != 0.0 ? Vec3{q.x / q.z, q.y / q.z, 1.0} : Vec3{0, 0, 0};
    qs[std::size_t(i)] = q;
    lines[std::size_t(i)] = la::cross(q, Vec3{p2[2 * i], p2[2 * i + 1], 1.0});
  }
  Mat3 best = F;
  double best_cost = fundamental_msac(est, F, tau2, r2);
  const double search_cost = best_cost;
  bool have_pp = false;
  Mat3 Fpp = F;
  double pp_cost = INFINITY;
  std::int64_t pp_support = 0;
  std::vector<double> rt(nn), lo_r(nn);
  for (std::int64_t t = 0; M >= 2 && t < pc.max_hyp; ++t) {
    std::int64_t idx[2];
    sampler::sample(o.seed, problem + std::int64_t(o.problem_offset), t, order.data(), M, 2, nullptr, 0, idx);
    const Vec3 e = la::cross(lines[std::size_t(idx[0])], lines[std::size_t(idx[1])]);
    const double en = la::norm(e);
    if (en > 0 && std::isfinite(en)) {
      Vec3 u = {e.x / en, e.y / en, e.z / en};
      Mat3 S = {{0, -u.z, u.y, u.z, 0, -u.x, -u.y, u.x, 0}};
      Mat3 Fc = la::matmul(S, H);
      tv::scale_unit(Fc);
      double c = all_finite(Fc.a, 9) ? fundamental_msac(est, Fc, tau2, rt.data()) : INFINITY;
      if (c < pp_cost) {
        // LO: the epipole by reweighted least squares over the off-plane inliers,
        // minimising the distance of x'_i to the line through q_i and e', i.e.
        // (l_i . e')^2 / |e'_xy - q_i e'_z|^2 (weights from the current e'), F = [e']x H,
        // while the cost drops
        for (int it = 0; it < pc.lo_iterations; ++it) {
          double A[9] = {};
          std::int64_t k = 0;
          for (std::int64_t i = 0; i < n; ++i) {
            if (!(off[std::size_t(i)] && rt[std::size_t(i)] <= tau2)) continue;
            const Vec3 l = lines[std::size_t(i)], q = qs[std::size_t(i)];
            const double dx = u.x - q.x * u.z, dy = u.y - q.y * u.z, d2 = dx * dx + dy * dy;
            if (q.z == 0.0 || !(d2 > 0) || !std::isfinite(d2)) continue;
            const double v[3] = {l.x, l.y, l.z};
            for (int a = 0; a < 3; ++a)
              for (int b2 = 0; b2 < 3; ++b2) A[3 * a + b2] += v[a] * v[b2] / d2;
            ++k;
          }
          if (k < 2) break;
          double ev[3];
          tv::smallest_eigenvector<3>(A, ev);
          Mat3 Sl = {{0, -ev[2], ev[1], ev[2], 0, -ev[0], -ev[1], ev[0], 0}};
          Mat3 Fl = la::matmul(Sl, H);
          tv::scale_unit(Fl);
          if (!all_finite(Fl.a, 9)) break;
          const double cl = fundamental_msac(est, Fl, tau2, lo_r.data());
          if (!(cl < c)) break;
          c = cl, Fc = Fl, u = Vec3{ev[0], ev[1], ev[2]};
          std::swap(rt, lo_r);
        }
        pp_cost = c, Fpp = Fc, have_pp = true;
        pp_support = 0;
        for (std::int64_t i = 0; i < n; ++i) pp_support += off[std::size_t(i)] && rt[std::size_t(i)] <= tau2;
      }
    }
    const double need = have_pp ? sampler::required_iterations(double(pp_support), double(M), 2, o.confidence)
                                : INFINITY;
    const double k = double(t + 1);
    if (k >= std::fmax(double(pc.min_hyp), std::fmin(need, double(pc.max_hyp)))) break;
  }
  if (have_pp) {
    auto support_of = [&](const Mat3& M, double* cost) {
      const double c = fundamental_msac(est, M, tau2, rt.data());
      if (cost) *cost = c;
      std::int64_t k = 0;
      for (std::int64_t i = 0; i < n; ++i) k += est.valid(i) && rt[std::size_t(i)] <= tau2;
      return k;
    };
    // the Sampson-reweighted eight-point refit on its inliers, kept when it keeps at least
    // as many inliers (as ransac.h's final refit)
    std::int64_t kp = support_of(Fpp, nullptr);
    for (std::int64_t i = 0; i < n; ++i) wf[std::size_t(i)] = est.valid(i) && rt[std::size_t(i)] <= tau2 ? 1.0 : 0.0;
    Mat3 Fr = Fpp;
    if (est.refit(wf.data(), Fr)) {
      double cr = 0.0;
      const std::int64_t kr = support_of(Fr, &cr);
      if (kr >= kp) Fpp = Fr, pp_cost = cr, kp = kr;
    }
    // the larger support wins (the MSAC cost on ties): on a noisy plane the arbitrary F of
    // a degenerate sample overfits the plane's noise and can cost less than the true F
    const std::int64_t ks = support_of(F, nullptr);
    if (kp > ks || (kp == ks && pp_cost < search_cost)) best = Fpp, best_cost = pp_cost;
  }
  F = best;
  fundamental_msac(est, F, tau2, r2);
  std::int64_t support = 0;
  for (std::int64_t i = 0; i < n; ++i) {
    inl[i] = est.valid(i) && r2[i] <= tau2;
    support += inl[i] && off[std::size_t(i)];
  }
  if (support < pc.min_parallax) status = DEGENERATE;
  return true;
}

inline FundamentalOut fundamental_ransac(const double* p1, const double* p2, const double* w, std::int64_t n,
                                         const ransac::Options& o, std::int64_t problem, bool refine,
                                         std::uint8_t* inl, const PlaneCheck* plane = nullptr) {
  FundamentalEstimator est(p1, p2, n, w, refine);
  FundamentalOut out;
  Mat3 F = Mat3{{0, 0, 0, 0, 0, 0, 0, 0, 0}};
  std::vector<double> r2(static_cast<std::size_t>(std::max<std::int64_t>(n, 0)));
  out.report = ransac::run(est, o, problem, F, inl, nullptr, r2.data());
  if (!out.report.have_model) F = Mat3{{0, 0, 0, 0, 0, 0, 0, 0, 0}};
  if (plane && out.report.status == OK && out.report.have_model)
    plane_check(p1, p2, w, n, est, o, problem, *plane, F, inl, r2.data(), out.report.status);
  double s = 0.0;
  std::int64_t k = 0;
  for (std::int64_t i = 0; i < n; ++i)
    if (inl[i]) s += r2[std::size_t(i)], ++k;
  out.cost = std::sqrt(s / double(std::max<std::int64_t>(k, 1)));
  out.F = F;
  return out;
}

// ------------------------------------------------------------------ robust drivers
// One relative-pose problem: ransac::run with the five-point estimator, then the final
// refinement of two_view._refine_on_inliers: Cauchy LM (scale tau) on the points within
// support_factor x tau of the model, twice (100 then 50 iterations), the support
// re-evaluated in between, each kept only with >= 5 inliers at tau.
struct RelPoseOut {
  RelPose model;
  bool have = false;
  ransac::Report report;
};

// The relative-pose search's LO (gavision/kernels/tuning.py RELPOSE_LO_WIDEN,
// RELPOSE_LO_STEPS, RELPOSE_MULTISTART_TOP hold the same defaults): PoseLib's LO
// (RelativePoseEstimator::truncated_fit: support within sqrt(lo_widen) tau, lo_steps LM
// iterations on the truncated loss; lo_widen <= 0: the least-squares LO) and the multistart
// over the multistart_top lowest raw MSAC candidates (0: none).
struct RelPoseSearch {
  double lo_widen = 5.0;
  int lo_steps = 25;
  int multistart_top = 8;
};

inline RelPoseOut relpose_ransac(const double* x1, const double* x2, const double* w, std::int64_t n,
                                 double focal, const ransac::Options& o, std::int64_t problem, bool refine,
                                 double support_factor, int lo_iterations, std::uint8_t* inl,
                                 const RelPoseSearch& rs = RelPoseSearch{}) {
  RelativePoseEstimator est(x1, x2, n, focal, w, lo_iterations);
  RelPoseOut out;
  RelPose m;
  m.t = {0, 0, 0};
  // PoseLib's LO trigger (ransac.h lo_each_record): LO on every candidate whose raw MSAC
  // cost beats the best raw cost so far. Measured (benchmarks/relpose_diag.py, 30 problems,
  // N = 200, 50 % outliers): median rotation error 0.149 -> 0.121 deg (PoseLib 0.147,
  // oracle 0.111), time 0.82x PoseLib's in the same run; 75 % outliers unchanged.
  ransac::Options ol = o;
  ol.lo_each_record = true;
  // PoseLib's LO and the multistart over the lowest raw candidates (RelPoseSearch). Measured
  // (benchmarks/relpose_diag.py, 30 problems, N = 200, one run): 75 % outliers median
  // rotation error 0.377 -> 0.299 deg, mean 1.82 -> 0.63 (PoseLib 0.239 / 0.351); on a second
  // problem set (seed 777) 0.297 -> 0.197 (PoseLib 0.242); 50 % 0.121 -> 0.123 and
  // 0.180 -> 0.154 (PoseLib 0.147 / 0.175); 0 / 25 % outliers and 2 px noise unchanged.
  if (rs.lo_widen > 0) est.set_truncated_lo(o.threshold, rs.lo_widen, rs.lo_steps);
  if (rs.multistart_top > 0) est.set_multistart(rs.multistart_top, o.lo_iterations);
  out.report = ransac::run(est, ol, problem, m, inl);
  if (!out.report.have_model) {
    m = RelPose{};
    m.t = {0, 0, 0};
  } else {
    // the decomposition of E that puts most inliers in front (LO and multistart refits
    // keep a candidate's decomposition, chosen on its own five points)
    std::vector<double> r2(static_cast<std::size_t>(n));
    est.residuals(m, r2.data());
    m = est.front_most(m, r2.data(), o.threshold * o.threshold);
  }
  out.have = out.report.have_model && all_finite(m.R.a, 9) && std::isfinite(m.t.x + m.t.y + m.t.z) &&
             la::norm(m.t) > 0.5;
  if (refine && out.have) {
    const double tau = o.threshold;
    std::vector<double> sup(static_cast<std::size_t>(n));
    std::int64_t ninl = 0;
    for (std::int64_t i = 0; i < n; ++i) ninl += inl[i];
    auto support = [&](const RelPose& mm) {
      for (std::int64_t i = 0; i < n; ++i)
        sup[std::size_t(i)] = (est.valid(i) && std::sqrt(est.sq_residual(mm, i)) <= support_factor * tau) ? 1.0 : 0.0;
    };
    support(m);
    const int iters[2] = {100, 50};
    for (int pass = 0; pass < 2 && ninl >= 5; ++pass) {
      RelPose c = m;
      est.lm(c, sup.data(), pnp::CAUCHY, tau, iters[pass]);
      if (!all_finite(c.R.a, 9)) continue;
      std::int64_t cnt = 0;
      for (std::int64_t i = 0; i < n; ++i) cnt += est.valid(i) && std::sqrt(est.sq_residual(c, i)) <= tau;
      if (cnt < 5) continue;
      m = c;
      ninl = cnt;
      for (std::int64_t i = 0; i < n; ++i) inl[i] = est.valid(i) && std::sqrt(est.sq_residual(c, i)) <= tau;
      support(m);
    }
    // A second start of the final loss (two_view._refine_on_inliers): least squares on the
    // support, then the Cauchy LM, kept when its Cauchy cost over the same support is
    // lower by more than RELPOSE_FINAL_RESTART_MARGIN relative (another basin of the final
    // objective, never the same minimum reached twice). Along a flat valley (forward motion at 2 px noise) the
    // search's model can sit in a local minimum of the Cauchy cost that least squares
    // leaves: benchmark quick set, 2 px, problem 4: Cauchy cost 41.44 -> 40.86, rotation
    // error 0.99 -> 0.29 deg, translation direction 5.1 -> 1.3 deg; on 420 problems of
    // benchmarks/relpose_diag.py's regimes (0.5 - 2 px, 0 - 75 % outliers, small
    // baseline) the Python emulation never found it lower; natively it changed 75 %
    // outlier problems too (relpose_diag.py --P 90 --seed 777: median 0.2455 -> 0.2391 deg).
    if (ninl >= 5) {
      RelPose c = m;
      est.lm(c, sup.data(), pnp::L2, tau, 100);
      est.lm(c, sup.data(), pnp::CAUCHY, tau, 100);
      const double cs = tau / focal;
      const double restart_margin = 1e-06;  // kernels/tuning.py RELPOSE_FINAL_RESTART_MARGIN
      std::int64_t cnt = 0;
      for (std::int64_t i = 0; i < n; ++i) cnt += est.valid(i) && std::sqrt(est.sq_residual(c, i)) <= tau;
      if (all_finite(c.R.a, 9) && std::isfinite(c.t.x + c.t.y + c.t.z) && cnt >= 5 &&
          est.cost_of(c, sup.data(), pnp::CAUCHY, cs) < (1.0 - restart_margin) * est.cost_of(m, sup.data(), pnp::CAUCHY, cs)) {
        m = c;
        for (std::int64_t i = 0; i < n; ++i) inl[i] = est.valid(i) && std::sqrt(est.sq_residual(c, i)) <= tau;
      }
    }
  }
  out.model = m;
  return out;
}

// RMS transfer error of H over the points with inl[i] != 0 (pixels), as
// two_view.estimate_homography: symmetric sqrt(sum (ef + eb) / (2 n)), forward
// sqrt(sum ef / n); inf when not finite, 0 without inliers.
inline double homography_cost(const Mat3& H, const double* p1, const double* p2, std::int64_t n,
                              const std::uint8_t* inl, bool symmetric) {
  Mat3 Hi = Mat3::identity();
  if (symmetric && !la::inverse(H, Hi)) return INFINITY;
  double s = 0.0;
  std::int64_t k = 0;
  for (std::int64_t i = 0; i < n; ++i) {
    if (!inl[i]) continue;
    double r[4];
    transfer_both(H, Hi, p1[2 * i], p1[2 * i + 1], p2[2 * i], p2[2 * i + 1], r);
    s += r[0] * r[0] + r[1] * r[1] + (symmetric ? r[2] * r[2] + r[3] * r[3] : 0.0);
    ++k;
  }
  const double c = std::sqrt(s / double(std::max<std::int64_t>((symmetric ? 2 : 1) * k, 1)));
  return std::isfinite(c) ? c : INFINITY;
}

// One homography problem: ransac::run with the four-point estimator (LO = weighted DLT),
// then LM over the inliers on the symmetric (symmetric = true) or the forward transfer
// error, twice (50 then 20 iterations), the inliers re-evaluated at tau in between, each
// kept only with >= 4 inliers.
struct HomographyOut {
  Mat3 H = Mat3::identity();
  ransac::Report report;
  // RMS transfer error over the inliers (pixels): sqrt(sum (ef + eb) / 2 n) for the
  // symmetric objective, sqrt(sum ef / n) for the forward one
  double cost = 0.0;
};

// The final refinement of a homography RANSAC (two_view._refine_homography): LM on the
// symmetric (or forward) transfer error over the inliers inl (n), twice (50 then 20
// iterations), the inliers re-evaluated at tau (forward transfer error) in between; a pass
// is kept only when it starts and ends with >= 4 inliers and a finite H.
inline void homography_polish(const HomographyEstimator& est, std::int64_t n, double tau, bool symmetric, Mat3& H,
                              std::uint8_t* inl) {
  const double tau2 = tau * tau;
  std::vector<double> wl(static_cast<std::size_t>(n));
  const int iters[2] = {50, 20};
  for (int pass = 0; pass < 2; ++pass) {
    std::int64_t ninl = 0;
    for (std::int64_t i = 0; i < n; ++i) {
      wl[std::size_t(i)] = inl[i] ? 1.0 : 0.0;
      ninl += inl[i] != 0;
    }
    if (ninl < 4 || !all_finite(H.a, 9)) continue;
    Mat3 Hn = H;
    est.lm(Hn, wl.data(), iters[pass], symmetric);
    if (!all_finite(Hn.a, 9)) continue;
    std::int64_t cnt = 0;
    for (std::int64_t i = 0; i < n; ++i) cnt += est.sq_residual(Hn, i) <= tau2;
    if (cnt < 4) continue;
    H = Hn;
    for (std::int64_t i = 0; i < n; ++i) inl[i] = est.sq_residual(Hn, i) <= tau2;
  }
}

inline HomographyOut homography_ransac(const double* p1, const double* p2, const double* w, std::int64_t n,
                                       const ransac::Options& o, std::int64_t problem, bool refine,
                                       std::uint8_t* inl, bool symmetric = true) {
  HomographyEstimator est(p1, p2, n, w);
  HomographyOut out;
  Mat3 H = Mat3::identity();
  out.report = ransac::run(est, o, problem, H, inl);
  if (!out.report.have_model) H = Mat3::identity();
  if (refine) homography_polish(est, n, o.threshold, symmetric, H, inl);
  out.H = H;
  out.cost = homography_cost(H, p1, p2, n, inl, symmetric);
  return out;
}

}  // namespace two_view
}  // namespace gv
