// P3P-RANSAC/MSAC with local optimisation for one absolute-pose problem: the loop of
// gavision/robust/core.py (_ransac) specialised to robust/estimators.py
// AbsolutePoseEstimator, with the samples of sampler.h (identical to the reference's).
//
// Per round (the first holds hypotheses_per_round hypotheses, each later one 4 times more,
// never more than the stopping rule can still need): sample -> P3P (p3p.h, up to 4
// candidates) -> score every valid candidate, MSAC sum_i w_i min(r_i^2, tau^2) (Torr &
// Zisserman 2000) or inlier counting, r_i the pixel reprojection error (infinite behind
// the camera). The running best improves strictly; the problem stops at the first
// hypothesis k (1-based) with k >= max(min_iterations, min(k_req, max_iterations)),
//     k_req = ceil(3 log(1 - confidence) / log(1 - prod_{i<3} (I - i) / (N - i)))
// (exact hypergeometric rule, Schoenberger, Larsson & Pollefeys 2025; factor 3 as COLMAP /
// PoseLib). LO (Chum, Matas, Kittler 2003) once a round on the new best: refits (LM, l2, on
// the inliers) while the cost drops, iterated while it drops by more than 1e-9 relative;
// the stopping rule is then re-applied with the LO support. Final step: LM with the
// robust loss (Cauchy 1 px) on the inliers, kept only if it keeps at least as many
// inliers; success needs min_inliers and a support significant against chance: p0 the
// model's inlier rate on re-paired data, P[Bin(N - 3, p0) >= I - 3] <= significance / K
// by the Chernoff bound exp(-n KL(k/n || p0)), K the hypotheses tried.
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
#include "gavision/sampler.h"

namespace gv {
namespace pnp {

struct RansacSettings {
  double threshold = 12.0;
  double confidence = 0.9999;
  std::int64_t min_iterations = 100, max_iterations = 10000;
  std::uint64_t seed = 0;
  bool msac = true;
  bool local_optimization = true;
  int lo_iterations = 10;
  bool prosac = false;
  std::int64_t min_inliers = 6;
  double significance = 0.01;
  std::int64_t hypotheses_per_round = 100, max_round_elements = 1 << 22;
  // estimator
  int lo_lm_iterations = 10;
  bool refine = true;
  int loss = CAUCHY;
  double loss_scale = 1.0;
  int refine_iterations = 100;
  bool f32 = false;
  std::uint64_t problem_offset = 0;  // added to the problem index the sampler hashes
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
};

using sampler::chernoff_log_tail;
using sampler::required_iterations;

class PnPRansac {
 public:
  PnPRansac(const CameraModel& cam, const RansacSettings& S) : cam_(cam), S_(S) {}

  // u (N,2), y (N,3) bearings, X (N,3), w (N) or null, quality (N) or null; b: the
  // problem's flat index (sampler input). inl_out (N), weights_out (N).
  RansacOut run(const double* u, const double* y, const double* X, const double* w,
                const double* quality, std::int64_t n, std::int64_t b, uint8_t* inl_out,
                double* weights_out) {
    n_ = n;
    load(u, X, w);
    if (!y) {  // bearings by the camera's unprojection
      ybuf_.resize(3 * n);
      for (std::int64_t i = 0; i < n; ++i) cam_.unproject(u[2 * i], u[2 * i + 1], &ybuf_[3 * i]);
      y = ybuf_.data();
    }
    y_ = y;
    u_ = u;
    X_ = X;
    const int s = 3;
    const double tau2 = S_.threshold * S_.threshold;
    tau2_ = tau2;
    // valid points first (stable), or by decreasing quality (PROSAC)
    std::vector<std::int64_t> order(n);
    std::iota(order.begin(), order.end(), 0);
    std::int64_t nv = 0;
    for (std::int64_t i = 0; i < n; ++i) nv += vp_[i];
    std::vector<std::int64_t> table;
    if (S_.prosac) {
      std::stable_sort(order.begin(), order.end(), [&](std::int64_t a, std::int64_t c) {
        const double ka = vp_[a] ? -quality[a] : INFINITY, kc = vp_[c] ? -quality[c] : INFINITY;
        return ka < kc;
      });
      if (n >= s) table = sampler::prosac_table(nv, n, s, S_.max_iterations);
    } else if (nv < n) {
      std::stable_sort(order.begin(), order.end(),
                       [&](std::int64_t a, std::int64_t c) { return vp_[a] > vp_[c]; });
    }
    const std::int64_t mn = S_.min_iterations, mx = S_.max_iterations;
    bool done = nv < s;
    std::int64_t n_iter = 0, n_lo = 0, best_count = 0;
    double best_cost = INFINITY;
    bool have_model = false;
    Model best;
    std::int64_t limit_now = mx;
    const std::int64_t per_hyp = std::max<std::int64_t>(1, 4 * n);
    const std::int64_t hyp_cap = std::max<std::int64_t>(1, S_.max_round_elements / per_hyp);
    const std::int64_t hyp = std::max<std::int64_t>(1, std::min(S_.hypotheses_per_round, hyp_cap));
    std::int64_t h_round = hyp;
    std::vector<double> r2(n);
    while (!done) {
      const std::int64_t h_mem = std::max(hyp, S_.max_round_elements / per_hyp);
      const std::int64_t h_now = std::max<std::int64_t>(1, std::min({h_round, hyp_cap, h_mem}));
      h_round *= 4;
      const std::int64_t t0 = n_iter;
      const std::int64_t h = std::max<std::int64_t>(1, std::min(h_now, std::max(limit_now, mn) - t0));
      double run_best = best_cost;
      std::int64_t rec_cnt = best_count;
      bool improved_any = false;
      Model rec_model;
      double rec_cost = INFINITY;
      std::int64_t rec_k = 0, rec_j = -1, jstop = h - 1;
      bool any_stop = false;
      for (std::int64_t j = 0; j < h; ++j) {
        const std::int64_t tt = t0 + j;
        std::int64_t idx[3];
        sampler::sample(S_.seed, b + std::int64_t(S_.problem_offset), tt, order.data(), nv, s, table.empty() ? nullptr : table.data(),
                        static_cast<std::int64_t>(table.size()), idx);
        double yy[9], XX[9];
        for (int k = 0; k < 3; ++k)
          for (int c = 0; c < 3; ++c) {
            yy[3 * k + c] = y[3 * idx[k] + c];
            XX[3 * k + c] = X[3 * idx[k] + c];
          }
        P3PResult pr;
        p3p_solve(yy, XX, false, false, S_.f32, pr);
        if (!have_model && j == 0) {  // the reference's placeholder: hypothesis 0, slot 0
          best = Model{pr.rot[0], pr.tr[0]};
          have_model = true;
        }
        double hc = INFINITY;
        std::int64_t hk = 0;
        int kb = -1;
        for (int c = 0; c < 4; ++c) {
          if (!pr.valid[c]) continue;
          std::int64_t cnt;
          // a candidate can only matter if it beats both the running best and this
          // hypothesis' earlier candidates: the partial sums of non-negative terms may
          // stop as soon as they reach that bound (exact, no approximation)
          const double bound = std::min(run_best, hc);
          double cost = score_bounded(Model{pr.rot[c], pr.tr[c]}, cnt, bound);
          if (!std::isfinite(cost)) cost = INFINITY;
          if (cost < hc) { hc = cost; hk = cnt; kb = c; }  // first minimum, as argmin
        }
        if (kb >= 0 && hc < run_best) {
          run_best = hc;
          rec_cnt = hk;
          improved_any = true;
          rec_model = Model{pr.rot[kb], pr.tr[kb]};
          rec_cost = hc;
          rec_k = hk;
          rec_j = j;
        }
        const double req = required_iterations(static_cast<double>(rec_cnt), static_cast<double>(nv), s,
                                               S_.confidence);
        const double limit = std::max(static_cast<double>(mn), std::min(req, static_cast<double>(mx)));
        if (static_cast<double>(tt + 1) >= limit) {
          any_stop = true;
          jstop = j;
          break;
        }
      }
      n_iter = t0 + jstop + 1;
      done = any_stop;
      if (!improved_any) continue;
      Model nm = rec_model;
      double ncost = rec_cost;
      std::int64_t ncnt = rec_k;
      if (S_.local_optimization) {
        score(nm, ncnt, r2.data());
        local_opt(nm, ncost, ncnt, r2, n_lo);
      }
      best_cost = ncost;
      best_count = ncnt;
      best = nm;
      const double lim = std::min(required_iterations(static_cast<double>(ncnt), static_cast<double>(nv), s,
                                                      S_.confidence),
                                  static_cast<double>(mx));
      limit_now = static_cast<std::int64_t>(lim);
      if (S_.local_optimization) {
        const std::int64_t lim_lo = std::max(mn, static_cast<std::int64_t>(lim));
        if (!done && n_iter >= lim_lo) {
          n_iter = std::max(lim_lo, t0 + rec_j + 1);
          done = true;
        }
      }
    }

    RansacOut out;
    const bool found = std::isfinite(best_cost);
    std::int64_t final_cnt = 0;
    double final_cost = INFINITY, chance = 1.0;
    Model model = best;
    if (have_model) {
      final_cost = score(model, final_cnt, r2.data());
      if (S_.refine) {
        std::vector<double> wl(n);
        for (std::int64_t i = 0; i < n; ++i) wl[i] = (r2[i] <= tau2 && vp_[i]) ? w_[i] : 0.0;
        Model nm = lm_fit(model, wl.data(), S_.loss, S_.loss_scale, S_.refine_iterations);
        std::vector<double> rr(n);
        std::int64_t k2;
        const double c2 = score(nm, k2, rr.data());
        const bool fin = std::isfinite(nm.rot.w) && std::isfinite(nm.rot.b1) && std::isfinite(nm.rot.b2) &&
                         std::isfinite(nm.rot.b3) && std::isfinite(nm.t.x) && std::isfinite(nm.t.y) &&
                         std::isfinite(nm.t.z);
        if (fin && std::isfinite(c2) && k2 >= final_cnt && found) {
          model = nm;
          r2.swap(rr);
          final_cost = c2;
          final_cnt = k2;
        }
      }
      for (std::int64_t i = 0; i < n; ++i) inl_out[i] = r2[i] <= tau2 && vp_[i];
      if (S_.significance > 0) chance = chance_rate(model, b, nv);
    } else {
      for (std::int64_t i = 0; i < n; ++i) inl_out[i] = 0;
    }
    double tried = std::max<double>(static_cast<double>(n_iter * 4 + n_lo), 1.0);
    double distinct = 1.0;
    for (int i = 0; i < s; ++i) distinct = distinct * static_cast<double>(std::max<std::int64_t>(nv - i, 0)) / (i + 1);
    tried = std::min(tried, std::max(distinct * 4 + static_cast<double>(n_lo), 1.0));
    bool significant = true;
    if (S_.significance > 0) {
      double rmax2 = 0.0;
      for (std::int64_t i = 0; i < n; ++i)
        if (inl_out[i]) rmax2 = std::max(rmax2, r2[i]);
      const double lt = chernoff_log_tail(static_cast<double>(final_cnt - s), static_cast<double>(nv - s),
                                          sampler::tight_chance(chance, rmax2, tau2));
      significant = lt >= std::log(tried / S_.significance);
    }
    out.success = found && nv >= s && final_cnt >= S_.min_inliers && significant;
    out.status = out.success ? OK : (nv < s ? INSUFFICIENT_WEIGHT : TOO_FEW_INLIERS);
    out.num_iterations = n_iter;
    out.num_lo = n_lo;
    out.num_inliers = final_cnt;
    out.score = final_cost;
    out.chance_rate = chance;
    // robust_estimate_absolute_pose's result construction
    Model pub = out.success ? model : Model{};
    if (pub.rot.w < 0) pub.rot = Rot4{-pub.rot.w, -pub.rot.b1, -pub.rot.b2, -pub.rot.b3};
    out.model = pub;
    const M3 M = rotor_to_matrix(pub.rot);
    double ss = 0.0;
    for (std::int64_t i = 0; i < n; ++i) {
      const V3 Xi{X0_[i], X1_[i], X2_[i]};
      V3 xc = mul(M, Xi) + pub.t;
      if (!std::isfinite(xc.x)) xc.x = 1.0;
      if (!std::isfinite(xc.y)) xc.y = 1.0;
      if (!std::isfinite(xc.z)) xc.z = 1.0;
      double pu, pv;
      cam_.project(xc.x, xc.y, xc.z, pu, pv, nullptr);
      const double du = pu - u[2 * i], dv = pv - u[2 * i + 1];
      double r = std::sqrt(du * du + dv * dv);
      if (!std::isfinite(r)) r = 0.0;
      if (inl_out[i]) ss += r * r;
      weights_out[i] = inl_out[i] ? w_[i] : 0.0;
    }
    const double rm = std::sqrt(ss / (final_cnt > 0 ? static_cast<double>(final_cnt) : 1.0));
    out.rmse = out.success ? rm : (final_cnt > 0 ? rm : INFINITY);
    return out;
  }

 private:
  const CameraModel& cam_;
  const RansacSettings& S_;
  std::int64_t n_ = 0;
  double tau2_ = 0.0;
  const double *u_ = nullptr, *y_ = nullptr, *X_ = nullptr;
  bool has_w_ = false;
  std::vector<double> X0_, X1_, X2_, u0_, u1_, w_;
  std::vector<uint8_t> vp_;
  std::vector<double> ybuf_;
  PnPScratch scratch_;

  void load(const double* u, const double* X, const double* w) {
    const std::int64_t n = n_;
    X0_.resize(n); X1_.resize(n); X2_.resize(n); u0_.resize(n); u1_.resize(n); w_.resize(n); vp_.resize(n);
    has_w_ = w != nullptr;
    for (std::int64_t i = 0; i < n; ++i) {
      X0_[i] = X[3 * i]; X1_[i] = X[3 * i + 1]; X2_[i] = X[3 * i + 2];
      u0_[i] = u[2 * i]; u1_[i] = u[2 * i + 1];
      w_[i] = w ? w[i] : 1.0;
      vp_[i] = w_[i] > 0;
    }
    cu0_.clear();
    cu1_.clear();
  }

  // Squared reprojection errors of one model (AbsolutePoseEstimator.squared_residuals,
  // direct form), its cost and inlier count; r2_out optional. uu: pixels to compare with
  // (the data's, or re-paired ones for the chance test).
  double score(const Model& m, std::int64_t& count, double* r2_out, const double* uu0 = nullptr,
               const double* uu1 = nullptr, bool count_only = false) const {
    const M3 M = rotor_to_matrix(m.rot);
    const double* R = M.m;
    const double tx = m.t.x, ty = m.t.y, tz = m.t.z;
    const double tau2 = tau2_;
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
      if (count_only) continue;
      if (S_.msac) {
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

  // The score of `score` (same terms, summed in lanes of blocks of 8 points), stopping
  // early with a value >= bound once the partial sum reaches bound; count is valid only
  // when the returned cost is < bound.
  double score_bounded(const Model& m, std::int64_t& count, double bound) const {
    if (cam_.distorted || !S_.msac) {
      double c = score(m, count, nullptr);
      return c;
    }
    const M3 M = rotor_to_matrix(m.rot);
    const double* R = M.m;
    const double tx = m.t.x, ty = m.t.y, tz = m.t.z;
    const double tau2 = tau2_;
    const std::int64_t n = n_;
    const double fx = cam_.fx, fy = cam_.fy, cx = cam_.cx, cy = cam_.cy;
    constexpr int L = 8;
    constexpr std::int64_t kCheck = 64;  // points between bound checks
    double acc[L] = {0};
    std::int64_t cnt = 0;
    std::int64_t i0 = 0;
    const double* W = w_.data();
    const uint8_t* V = vp_.data();
    for (; i0 + L <= n; i0 += L) {
      for (int l = 0; l < L; ++l) {
        const std::int64_t i = i0 + l;
        const double X = X0_[i], Y = X1_[i], Z = X2_[i];
        const double xc = R[0] * X + R[1] * Y + R[2] * Z + tx;
        const double yc = R[3] * X + R[4] * Y + R[5] * Z + ty;
        const double zc = R[6] * X + R[7] * Y + R[8] * Z + tz;
        const bool front = zc > 0;
        const double iz = 1.0 / (front ? zc : 1.0);
        const double du = (fx * iz) * xc + (cx - u0_[i]);
        const double dv = (fy * iz) * yc + (cy - u1_[i]);
        const double r2 = front ? du * du + dv * dv : INFINITY;
        const double c = std::min(r2, tau2);
        acc[l] += has_w_ ? c * W[i] : (V[i] ? c : 0.0);
        cnt += (r2 <= tau2) & (V[i] != 0);
      }
      if (((i0 + L) % kCheck) == 0) {
        double s = 0.0;
        for (int l = 0; l < L; ++l) s += acc[l];
        if (!(s < bound)) return s;  // NaN too: never an improvement
      }
    }
    for (std::int64_t i = i0; i < n; ++i) {
      const double X = X0_[i], Y = X1_[i], Z = X2_[i];
      const double xc = R[0] * X + R[1] * Y + R[2] * Z + tx;
      const double yc = R[3] * X + R[4] * Y + R[5] * Z + ty;
      const double zc = R[6] * X + R[7] * Y + R[8] * Z + tz;
      const bool front = zc > 0;
      const double iz = 1.0 / (front ? zc : 1.0);
      const double du = (fx * iz) * xc + (cx - u0_[i]);
      const double dv = (fy * iz) * yc + (cy - u1_[i]);
      const double r2 = front ? du * du + dv * dv : INFINITY;
      const double c = std::min(r2, tau2);
      acc[i - i0] += has_w_ ? c * W[i] : (V[i] ? c : 0.0);
      cnt += (r2 <= tau2) & (V[i] != 0);
    }
    double s = 0.0;
    for (int l = 0; l < L; ++l) s += acc[l];
    count = cnt;
    return s;
  }

  // refine_absolute_pose(u, X, camera, model, weights=wl, loss, max_iterations) and the
  // model that _finish returns (NON_FINITE -> identity, scalar part >= 0).
  Model lm_fit(const Model& m0, const double* wl, int loss, double scale, int iters) {
    const PnPView V{X0_.data(), X1_.data(), X2_.data(), cu0(), cu1(), wl, n_};
    std::int64_t na = 0;
    for (std::int64_t i = 0; i < n_; ++i) na += wl[i] > 0;
    LMSettings L = LMSettings::defaults(S_.f32);
    L.loss = loss;
    L.scale = scale;
    L.max_iterations = iters;
    M3 R = rotor_to_matrix(normalize(m0.rot));
    V3 t = m0.t;
    lm_refine(cam_, V, R, t, na >= 3, L);
    Model out{matrix_to_rotor(R), t};
    // the reference's finish: rmse over the points of positive weight must be finite
    const M3 Mo = rotor_to_matrix(out.rot);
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
    const bool fin = std::isfinite(out.rot.w) && std::isfinite(out.rot.b1) && std::isfinite(out.rot.b2) &&
                     std::isfinite(out.rot.b3) && std::isfinite(t.x) && std::isfinite(t.y) &&
                     std::isfinite(t.z) && std::isfinite(ss);
    if (!fin) return Model{};
    if (out.rot.w < 0) out.rot = Rot4{-out.rot.w, -out.rot.b1, -out.rot.b2, -out.rot.b3};
    return out;
  }

  std::vector<double> cu0_, cu1_;
  const double* cu0() {
    if (cu0_.size() != static_cast<std::size_t>(n_)) {
      cu0_.resize(n_); cu1_.resize(n_);
      for (std::int64_t i = 0; i < n_; ++i) {
        cu0_[i] = cam_.distorted ? -u0_[i] : cam_.cx - u0_[i];
        cu1_[i] = cam_.distorted ? -u1_[i] : cam_.cy - u1_[i];
      }
    }
    return cu0_.data();
  }
  const double* cu1() { cu0(); return cu1_.data(); }

  void local_opt(Model& model, double& cost, std::int64_t& cnt, std::vector<double>& r,
                 std::int64_t& n_lo) {
    std::vector<double> wl(n_), rn(n_);
    for (int it = 0; it < S_.lo_iterations; ++it) {
      for (std::int64_t i = 0; i < n_; ++i) wl[i] = (r[i] <= tau2_ && vp_[i]) ? w_[i] : 0.0;
      const Model nm = lm_fit(model, wl.data(), L2, 1.0, S_.lo_lm_iterations);
      std::int64_t k;
      const double c = score(nm, k, rn.data());
      const bool better = std::isfinite(c) && c < cost;
      ++n_lo;
      if (!better) break;
      const double prev_cost = cost;
      model = nm;
      r.swap(rn);
      cost = c;
      cnt = k;
      if (!(c < prev_cost * (1.0 - 1e-9))) break;
    }
  }

  double chance_rate(const Model& model, std::int64_t b, std::int64_t nv) {
    const std::int64_t n = n_;
    const std::int64_t n_shuf = std::min<std::int64_t>(
        256, std::max<std::int64_t>(2, static_cast<std::int64_t>(std::ceil(5000.0 / std::max<std::int64_t>(n, 1)))));
    std::vector<double> key(n);
    for (std::int64_t i = 0; i < n; ++i)
      key[i] = vp_[i] ? sampler::uniform(S_.seed, 1, b + std::int64_t(S_.problem_offset), 0, i) : 2.0;
    std::vector<std::int64_t> pos(n);
    std::iota(pos.begin(), pos.end(), 0);
    std::stable_sort(pos.begin(), pos.end(), [&](std::int64_t a, std::int64_t c) { return key[a] < key[c]; });
    const std::int64_t m1 = std::max<std::int64_t>(nv - 1, 1);
    const std::int64_t nvm = std::max<std::int64_t>(nv, 1);
    std::vector<double> pu0(n), pu1(n);
    std::int64_t hits = 0;
    for (std::int64_t j = 0; j < n_shuf; ++j) {
      const double us = sampler::uniform(S_.seed, 2, b + std::int64_t(S_.problem_offset), 0, j);
      const std::int64_t shift =
          1 + std::min(static_cast<std::int64_t>(std::floor(us * static_cast<double>(m1))), m1 - 1);
      for (std::int64_t i = 0; i < n; ++i) {
        const std::int64_t nxt = i < nv ? (i + shift) % nvm : i;
        const std::int64_t partner = pos[nxt];
        pu0[pos[i]] = u0_[partner];
        pu1[pos[i]] = u1_[partner];
      }
      std::int64_t k;
      score(model, k, nullptr, pu0.data(), pu1.data(), true);
      hits += k;
    }
    return (static_cast<double>(hits) + 1.0) / (static_cast<double>(n_shuf) * static_cast<double>(nvm) + 1.0);
  }
};

}  // namespace pnp
}  // namespace gv
