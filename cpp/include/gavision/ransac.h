// The one RANSAC / MSAC loop of the native core, a template over the Estimator (minimal
// solver, scoring, refits), in the shape of COLMAP's RANSAC<Estimator, SupportMeasurer,
// Sampler> and PoseLib's ransac<Solver>. Every built-in robust estimator (rotation, rigid,
// similarity, absolute pose, relative pose, homography) is an Estimator plugged into run().
//
// One problem:
//   sample (sampler.h: counter-based, the same samples as gavision.robust) -> minimal
//   solve (up to E::kMaxModels candidates) -> score each, MSAC  C(M) = sum_i w_i min(r_i^2,
//   tau^2) (Torr & Zisserman 2000) or the weighted outlier count, r_i the estimator's
//   residual -> keep the strictly better running best -> stop at the first hypothesis k
//   (1-based) with k >= max(min_iterations, min(k_req, max_iterations)),
//       k_req = ceil(3 log(1 - confidence) / log(1 - prod_{i<s} (I - i) / (N - i)))
//   (the exact hypergeometric rule, Schoenberger, Larsson & Pollefeys 2025; factor 3 as
//   COLMAP / PoseLib).
// Hypotheses come in rounds (the first hypotheses_per_round, each later round 4 times
// larger, never more than the stopping rule can still need, nor max_round_elements
// residuals): LO (Chum, Matas & Kittler 2003) runs once a round on the round's new best,
// refitting on the inliers (E::local_refit) while the cost drops by more than 1e-9
// relative, at most lo_iterations times; the stopping rule is then re-applied with the LO
// support. Final step: E::final_refit on the inliers, kept only if it keeps at least as
// many inliers. Success needs min_inliers and a support significant against chance: p0
// the model's inlier rate on re-paired data (datum i scored against the target of another
// datum) at the inliers' own scale, p0' = p0 min(1, r_max / tau),
// P[Bin(N - s, p0') >= I - s] <= significance / K by the Chernoff bound
// exp(-n KL(k/n || p0)), K the hypotheses tried (candidates, capped by the distinct
// samples, plus the LO refits).
//
// Estimator concept (E, one problem, all residuals squared, in the units of the threshold):
//   using Model = ...;                       default-constructible, copyable
//   static constexpr int kSampleSize;        s
//   static constexpr int kMaxModels;         candidates a minimal sample can give
//   std::int64_t size() const;               N
//   bool valid(std::int64_t i) const;        datum i may be sampled / counted (weight > 0)
//   double weight(std::int64_t i) const;     w_i (1 without weights; 0 where invalid)
//   int solve(const std::int64_t* sample, Model* out) const;
//       the minimal solver: writes the valid candidates to out[0..k), returns k
//   double score(const Model&, double tau2, bool msac, double bound, std::int64_t* count) const;
//       C(M) as above and the inlier count (r_i^2 <= tau2 and valid); may stop early and
//       return any value >= bound once the partial sum reaches bound (count is then unused);
//       NaN residuals make the cost NaN (never an improvement)
//   void residuals(const Model&, double* r2) const;                  r_i^2 (inf where undefined)
//   void residuals_paired(const Model&, const std::int64_t* partner, double* r2) const;
//       r_i^2 of datum i against the target of datum partner[i] (the chance test)
//   bool local_refit(const double* w, Model& m) const;    LO: refit from m on weights w
//   bool final_refit(const double* w, Model& m) const;    final refinement (false: none)
//   optional: void draw_sample(uint64 seed, uint64 problem, int64 t, int64* idx) const;
//       the estimator's own sampler (replaces sampler::sample; PROSAC does not apply)
//   optional: int multistart(Model& best, double& cost, double tau2, bool msac) const;
//       after the search (with local_optimization), refits of candidates the estimator
//       recorded while scoring; replaces best / cost by a refit of lower cost, returns the
//       refits run (added to the LO count of the chance test)
// Both refits return false when they produce nothing usable (the model is then ignored).
#pragma once
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <limits>
#include <numeric>
#include <type_traits>
#include <utility>
#include <vector>

#include "gavision/common.h"
#include "gavision/sampler.h"

namespace gv {
namespace ransac {

struct Options {
  double threshold = 1.0;  // tau, in the residual's units
  double confidence = 0.9999;
  std::int64_t min_iterations = 100, max_iterations = 10000;
  std::uint64_t seed = 0;
  std::uint64_t problem_offset = 0;  // added to the problem index the sampler hashes
  bool msac = true;                  // MSAC cost; false: weighted outlier count
  bool local_optimization = true;
  int lo_iterations = 10;
  bool prosac = false;               // PROSAC order by decreasing quality (needs quality)
  std::int64_t min_inliers = -1;     // < 0: sample size + 1
  double significance = 0.01;        // <= 0: no test against chance
  bool final_refine = true;
  std::int64_t hypotheses_per_round = 100;
  std::int64_t max_round_elements = std::int64_t(1) << 22;
  // PoseLib's LO trigger (opt-in): one hypothesis a round, LO on every candidate whose raw
  // cost beats the best raw cost so far (not the best LO'd cost), the LO'd model kept only
  // when it beats the best LO'd cost
  bool lo_each_record = false;
};

// Options from the fields of the Python layer's RansacOptions, in the order every binding
// receives them (gavision.two_view._native_ransac_args and its siblings)
inline Options make_options(double threshold, double confidence, std::int64_t min_iterations,
                            std::int64_t max_iterations, std::uint64_t seed, std::uint64_t problem_offset, bool msac,
                            bool local_optimization, int lo_iterations, std::int64_t min_inliers, double significance,
                            std::int64_t hypotheses_per_round, std::int64_t max_round_elements) {
  Options o;
  o.threshold = threshold;
  o.confidence = confidence;
  o.min_iterations = min_iterations;
  o.max_iterations = max_iterations;
  o.seed = seed;
  o.problem_offset = problem_offset;
  o.msac = msac;
  o.local_optimization = local_optimization;
  o.lo_iterations = lo_iterations;
  o.min_inliers = min_inliers;
  o.significance = significance;
  o.hypotheses_per_round = hypotheses_per_round;
  o.max_round_elements = max_round_elements;
  return o;
}

struct Report {
  bool success = false;
  std::int32_t status = TOO_FEW_INLIERS;
  bool have_model = false;  // some minimal sample gave a candidate
  bool found = false;       // some candidate had a finite cost
  bool refined = false;     // the final refit replaced the search's model
  std::int64_t num_iterations = 0, num_lo = 0, num_inliers = 0, num_valid = 0;
  double score = std::numeric_limits<double>::infinity();
  double chance_rate = 1.0;
};

// The report's fields into an estimator's result (the PnP, PnPL and rigid outputs name them so).
template <class Out>
void copy_report(const Report& rep, Out& out) {
  out.success = rep.success;
  out.status = rep.status;
  out.num_iterations = rep.num_iterations;
  out.num_lo = rep.num_lo;
  out.num_inliers = rep.num_inliers;
  out.score = rep.score;
  out.chance_rate = rep.chance_rate;
  out.refined = rep.refined;
}

namespace detail {

// MSAC cost / inlier count from squared residuals (the scorer shared by LO and the final step).
template <class E>
double score_residuals(const E& est, const double* r2, double tau2, bool msac, std::int64_t* count) {
  const std::int64_t n = est.size();
  double cost = 0.0;
  std::int64_t cnt = 0;
  bool nan = false;
  for (std::int64_t i = 0; i < n; ++i) {
    const bool vp = est.valid(i);
    const bool inl = r2[i] <= tau2 && vp;
    cnt += inl;
    if (msac) {
      const double c = std::isnan(r2[i]) ? r2[i] : (r2[i] < tau2 ? r2[i] : tau2);
      if (vp) cost += c * est.weight(i);
    } else {
      nan |= std::isnan(r2[i]);
      if (!inl) cost += est.weight(i);
    }
  }
  *count = cnt;
  return nan ? std::numeric_limits<double>::quiet_NaN() : cost;
}

// An Estimator may draw its own minimal samples (a structured sampler, e.g. the camera-pair
// sampler of generalized_relative.h): void draw_sample(seed, problem, hypothesis, idx) const.
template <class E, class = void>
struct has_draw_sample : std::false_type {};
template <class E>
struct has_draw_sample<E, std::void_t<decltype(std::declval<const E&>().draw_sample(
                              std::uint64_t(), std::uint64_t(), std::int64_t(), static_cast<std::int64_t*>(nullptr)))>>
    : std::true_type {};

// An Estimator may refit, after the search, candidates it recorded while scoring (a
// multistart LO): int multistart(Model& best, double& cost, double tau2, bool msac) const
// replaces best and cost when one of its refits has a lower cost, and returns the number of
// refits it ran (counted as LO hypotheses by the chance test).
template <class E, class = void>
struct has_multistart : std::false_type {};
template <class E>
struct has_multistart<E, std::void_t<decltype(std::declval<const E&>().multistart(
                             std::declval<typename E::Model&>(), std::declval<double&>(), double(), bool()))>>
    : std::true_type {};

inline double distinct_samples(std::int64_t nv, int s) {
  double d = 1.0;
  for (int i = 0; i < s; ++i) d = d * double(std::max<std::int64_t>(nv - i, 0)) / double(i + 1);
  return d;
}

}  // namespace detail

// Run RANSAC on one problem. `problem` is the problem's index (hashed with problem_offset
// by the sampler); quality (N) orders the data for PROSAC (null otherwise). On return
// `model` holds the search's (refined) model whenever report.have_model, inliers (N) its
// inlier mask, and r2 (N, optional) its squared residuals. The caller canonicalises and
// maps a failure to its public failure value.
template <class E>
Report run(const E& est, const Options& o, std::int64_t problem, typename E::Model& model,
           std::uint8_t* inliers, const double* quality = nullptr, double* r2_out = nullptr) {
  using Model = typename E::Model;
  constexpr int s = E::kSampleSize;
  constexpr int K = E::kMaxModels;
  static_assert(s > 0 && s <= 16, "sample size 1..16");
  const std::int64_t n = est.size();
  const double tau2 = o.threshold * o.threshold;
  const std::uint64_t pid = std::uint64_t(problem) + o.problem_offset;
  Report rep;

  // valid data first (stable), or by decreasing quality (PROSAC)
  std::vector<std::int64_t> order(std::size_t(std::max<std::int64_t>(n, 0)));
  std::iota(order.begin(), order.end(), std::int64_t(0));
  std::int64_t nv = 0;
  for (std::int64_t i = 0; i < n; ++i) nv += est.valid(i);
  rep.num_valid = nv;
  std::vector<std::int64_t> table;
  if (o.prosac && quality) {
    std::stable_sort(order.begin(), order.end(), [&](std::int64_t a, std::int64_t c) {
      const double ka = est.valid(a) ? -quality[a] : INFINITY, kc = est.valid(c) ? -quality[c] : INFINITY;
      return ka < kc;
    });
    if (n >= s) table = sampler::prosac_table(nv, n, s, o.max_iterations);
  } else if (nv < n) {
    std::stable_sort(order.begin(), order.end(),
                     [&](std::int64_t a, std::int64_t c) { return est.valid(a) > est.valid(c); });
  }

  const std::int64_t mn = o.min_iterations, mx = o.max_iterations;
  const std::int64_t per_hyp = std::max<std::int64_t>(1, std::int64_t(K) * n);
  const std::int64_t hyp_cap = std::max<std::int64_t>(1, o.max_round_elements / per_hyp);
  const std::int64_t hyp = std::max<std::int64_t>(1, std::min(o.hypotheses_per_round, hyp_cap));
  const std::int64_t h_mem = std::max(hyp, o.max_round_elements / per_hyp);
  std::int64_t h_round = hyp, limit_now = mx, n_iter = 0, n_lo = 0, best_count = 0;
  double best_cost = INFINITY, best_raw_cost = INFINITY;
  bool done = nv < s;
  std::int64_t req_for = -1;  // the support that req was computed for
  double req = INFINITY;
  Model best{};
  Model cand[K > 0 ? K : 1];
  std::vector<double> r2(std::size_t(std::max<std::int64_t>(n, 0))), rn(r2.size()), wl(r2.size());
  auto inlier_weights = [&](const double* r) {
    for (std::int64_t i = 0; i < n; ++i) wl[std::size_t(i)] = (r[i] <= tau2 && est.valid(i)) ? est.weight(i) : 0.0;
  };

  while (!done) {
    const std::int64_t h_now =
        o.lo_each_record ? 1 : std::max<std::int64_t>(1, std::min({h_round, hyp_cap, h_mem}));
    h_round = std::min<std::int64_t>(4 * h_round, std::int64_t(1) << 40);
    const std::int64_t t0 = n_iter;
    const std::int64_t h = std::max<std::int64_t>(1, std::min(h_now, std::max(limit_now, mn) - t0));
    double run_best = o.lo_each_record ? best_raw_cost : best_cost;
    std::int64_t rec_cnt = best_count, rec_j = -1, jstop = h - 1;
    double rec_cost = INFINITY;
    Model rec_model{};
    bool any_stop = false;
    for (std::int64_t j = 0; j < h; ++j) {
      const std::int64_t t = t0 + j;
      std::int64_t idx[16];
      if constexpr (detail::has_draw_sample<E>::value) {
        est.draw_sample(o.seed, pid, t, idx);
      } else {
        sampler::sample(o.seed, std::int64_t(pid), t, order.data(), nv, s, table.empty() ? nullptr : table.data(),
                        std::int64_t(table.size()), idx);
      }
      const int k = est.solve(idx, cand);
      if (k > 0 && !rep.have_model) {  // a placeholder until some candidate scores
        best = cand[0];
        rep.have_model = true;
      }
      double hc = INFINITY;
      std::int64_t hk = 0;
      int kb = -1;
      for (int c = 0; c < k; ++c) {
        std::int64_t cnt = 0;
        double cost = est.score(cand[c], tau2, o.msac, std::min(run_best, hc), &cnt);
        if (!std::isfinite(cost)) cost = INFINITY;
        if (cost < hc) { hc = cost; hk = cnt; kb = c; }  // the first minimum
      }
      if (kb >= 0 && hc < run_best) {
        run_best = hc;
        rec_cnt = hk;
        rec_model = cand[kb];
        rec_cost = hc;
        rec_j = j;
      }
      const std::int64_t req_cnt = o.lo_each_record ? std::max(rec_cnt, best_count) : rec_cnt;
      if (req_cnt != req_for) {  // the rule changes only with the support (no log per hypothesis)
        req = sampler::required_iterations(double(req_cnt), double(nv), s, o.confidence);
        req_for = req_cnt;
      }
      const double limit = std::max(double(mn), std::min(req, double(mx)));
      if (double(t + 1) >= limit) {
        any_stop = true;
        jstop = j;
        break;
      }
    }
    n_iter = t0 + jstop + 1;
    done = any_stop;
    if (rec_j < 0) continue;
    if (o.lo_each_record) best_raw_cost = rec_cost;
    Model nm = rec_model;
    double ncost = rec_cost;
    std::int64_t ncnt = rec_cnt;
    if (o.local_optimization) {
      est.residuals(nm, r2.data());
      for (int it = 0; it < o.lo_iterations; ++it) {
        inlier_weights(r2.data());
        Model lm = nm;
        const bool ok = est.local_refit(wl.data(), lm);
        ++n_lo;
        if (!ok) break;
        est.residuals(lm, rn.data());
        std::int64_t c2 = 0;
        const double e2 = detail::score_residuals(est, rn.data(), tau2, o.msac, &c2);
        if (!(std::isfinite(e2) && e2 < ncost)) break;
        const double prev = ncost;
        nm = lm;
        r2.swap(rn);
        ncost = e2;
        ncnt = c2;
        if (!(e2 < prev * (1.0 - 1e-9))) break;
      }
    }
    if (!o.lo_each_record || ncost < best_cost) {
      best_cost = ncost;
      best_count = ncnt;
      best = nm;
    }
    rep.have_model = true;
    const double lim =
        std::min(sampler::required_iterations(double(best_count), double(nv), s, o.confidence), double(mx));
    limit_now = std::int64_t(lim);
    if (o.local_optimization) {
      const std::int64_t lim_lo = std::max(mn, std::int64_t(lim));
      if (!done && n_iter >= lim_lo) {
        n_iter = std::max(lim_lo, t0 + rec_j + 1);
        done = true;
      }
    }
  }

  if constexpr (detail::has_multistart<E>::value) {
    if (o.local_optimization && std::isfinite(best_cost)) n_lo += est.multistart(best, best_cost, tau2, o.msac);
  }
  rep.found = std::isfinite(best_cost);
  std::int64_t final_cnt = 0;
  double final_cost = INFINITY;
  if (rep.have_model) {
    est.residuals(best, r2.data());
    final_cost = detail::score_residuals(est, r2.data(), tau2, o.msac, &final_cnt);
    if (o.final_refine && rep.found) {
      inlier_weights(r2.data());
      Model fm = best;
      if (est.final_refit(wl.data(), fm)) {
        est.residuals(fm, rn.data());
        std::int64_t c2 = 0;
        const double e2 = detail::score_residuals(est, rn.data(), tau2, o.msac, &c2);
        if (std::isfinite(e2) && c2 >= final_cnt) {
          best = fm;
          r2.swap(rn);
          final_cost = e2;
          final_cnt = c2;
          rep.refined = true;
        }
      }
    }
    for (std::int64_t i = 0; i < n; ++i) inliers[i] = r2[std::size_t(i)] <= tau2 && est.valid(i);
  } else {
    for (std::int64_t i = 0; i < n; ++i) {
      inliers[i] = 0;
      r2[std::size_t(i)] = INFINITY;
    }
  }
  if (r2_out) std::copy(r2.begin(), r2.end(), r2_out);

  // chance inlier rate of the model on re-paired data
  double chance = 1.0;
  if (o.significance > 0 && rep.have_model) {
    const std::int64_t n_shuf = std::min<std::int64_t>(
        256, std::max<std::int64_t>(2, std::int64_t(std::ceil(5000.0 / double(std::max<std::int64_t>(n, 1))))));
    std::vector<double> key(r2.size());
    std::vector<std::int64_t> pos(r2.size()), partner(r2.size());
    for (std::int64_t i = 0; i < n; ++i) key[std::size_t(i)] = est.valid(i) ? sampler::uniform(o.seed, 1, pid, 0, std::uint64_t(i)) : 2.0;
    std::iota(pos.begin(), pos.end(), std::int64_t(0));
    std::stable_sort(pos.begin(), pos.end(), [&](std::int64_t a, std::int64_t c) { return key[std::size_t(a)] < key[std::size_t(c)]; });
    const std::int64_t m1 = std::max<std::int64_t>(nv - 1, 1), nvm = std::max<std::int64_t>(nv, 1);
    std::int64_t hits = 0;
    for (std::int64_t j = 0; j < n_shuf; ++j) {
      const double us = sampler::uniform(o.seed, 2, pid, 0, std::uint64_t(j));
      const std::int64_t shift = 1 + std::min<std::int64_t>(std::int64_t(std::floor(us * double(m1))), m1 - 1);
      for (std::int64_t i = 0; i < n; ++i) {
        const std::int64_t nxt = i < nv ? (i + shift) % nvm : i;
        partner[std::size_t(pos[std::size_t(i)])] = pos[std::size_t(nxt)];
      }
      est.residuals_paired(best, partner.data(), rn.data());
      for (std::int64_t i = 0; i < n; ++i) hits += rn[std::size_t(i)] <= tau2 && est.valid(i);
    }
    chance = (double(hits) + 1.0) / (double(n_shuf) * double(nvm) + 1.0);
  }
  double tried = std::max<double>(double(n_iter * K + n_lo), 1.0);
  tried = std::min(tried, std::max(detail::distinct_samples(nv, s) * K + double(n_lo), 1.0));
  bool significant = true;
  if (o.significance > 0) {
    // the chance rate at the inliers' own scale (robust.stopping.tight_chance)
    double rmax2 = 0.0;
    for (std::int64_t i = 0; i < n; ++i)
      if (inliers[i]) rmax2 = std::max(rmax2, r2[std::size_t(i)]);
    const double lt = sampler::chernoff_log_tail(double(final_cnt - s), double(nv - s),
                                                 sampler::tight_chance(chance, rmax2, tau2));
    significant = lt >= std::log(tried / o.significance);
  }
  const std::int64_t min_inl = o.min_inliers >= 0 ? o.min_inliers : s + 1;  // tuning.MIN_INLIERS_BEYOND_SAMPLE
  rep.success = rep.found && nv >= s && final_cnt >= min_inl && significant;
  rep.status = rep.success ? OK : (nv < s ? INSUFFICIENT_WEIGHT : TOO_FEW_INLIERS);
  rep.num_iterations = n_iter;
  rep.num_lo = n_lo;
  rep.num_inliers = final_cnt;
  rep.score = final_cost;
  rep.chance_rate = chance;
  model = best;
  return rep;
}

}  // namespace ransac
}  // namespace gv
