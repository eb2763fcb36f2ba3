// RANSAC / MSAC with local optimisation for 3D-3D rotation, rigid and similarity models:
// the whole loop of gavision.robust.core._ransac (sample -> minimal solve -> score ->
// stopping rule -> LO -> final refit -> chance-support test) for the built-in
// RotationEstimator / RigidEstimator, batched over problems.
//
// Equations. Residual r_i = |b_i - (s R a_i R~ + t)| (units of b); MSAC cost
// sum_i w_i min(r_i^2, tau^2) (Torr & Zisserman 2000) or the weighted outlier count;
// exact stopping rule k_req = ceil(3 log(1 - confidence) / log(1 - P)) with the
// hypergeometric P = prod_{i<s} (I - i) / (N - i) (Schoenberger, Larsson & Pollefeys 2025);
// LO by iterated weighted least-squares refits on the inliers (Chum et al. 2003); success
// needs the Chernoff bound of the support under the chance inlier rate (measured on
// re-paired data) below significance / K.
//
// Faithful port. The samples come from the same counter-based generator (SplitMix64 of
// (seed, stream, problem, hypothesis, draw), _uniform / _draw_distinct), the hypotheses are
// processed in the same rounds (first hypotheses_per_round, then 4x larger, bounded by
// the stopping rule, max_round_elements and the number of active problems, exactly as the
// Python loop sizes them), the stopping rule is applied hypothesis by hypothesis, LO runs
// once a round on the round's new best, so the same seed gives the same samples, the same
// best hypotheses and the same inlier sets as the numpy path. Residuals and sums are
// evaluated directly (not by the GEMM feature form), so costs agree to rounding only: a
// hypothesis whose cost ties another's to ~1e-16 relative may be ranked differently (then
// both are equally good; the LO refit on the same inliers makes the models agree).
// Not ported: the PROSAC sampler (the Python layer keeps the reference path for it).
#pragma once
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <limits>
#include <vector>

#include "gavision/common.h"
#include "gavision/rigid.h"
#include "gavision/rotor.h"
#include "gavision/sampler.h"

namespace gv {
namespace rigid_ransac {

// ------------------------------------------------------------------ counter-based sampler
// the one port of gavision.robust.sampling (SplitMix64 uniforms, distinct ranks)
using sampler::draw_distinct;
using sampler::uniform;

using sampler::chernoff_log_tail;
using sampler::required_iterations;

// ------------------------------------------------------------------ options and model
struct Options {
  int mode = rigid::RIGID;  // ROTATION, RIGID or SIMILARITY
  double threshold = 1.0;
  double confidence = 0.9999;
  std::int64_t min_iterations = 100, max_iterations = 10000;
  std::uint64_t seed = 0;
  bool msac = true;
  bool local_optimization = true;
  int lo_iterations = 10;
  std::int64_t min_inliers = -1;  // < 0: sample_size + 1 (tuning.MIN_INLIERS_BEYOND_SAMPLE)
  double significance = 0.01;
  std::int64_t hypotheses_per_round = 100;
  std::int64_t max_round_elements = std::int64_t(1) << 22;
  bool f32 = false;  // float32 tolerances in the refits
  std::uint64_t problem_offset = 0;  // added to the problem index the sampler hashes
  int sample_size() const { return mode == rigid::ROTATION ? 2 : 3; }
};

struct Model {
  double q[4] = {1, 0, 0, 0};
  double t[3] = {0, 0, 0};
  double s = 1.0;
};

struct Eval {
  double cost;
  std::int64_t count;
};

// One problem's data (a, b (n, 3), w (n) or null) and its evaluation helpers.
template <class T, class W>
struct Problem {
  const T* a;
  const T* b;
  const W* w;
  std::int64_t n;
  const Options* o;
  double tau2;
  std::vector<std::int64_t> order;  // valid points (w > 0), ascending
  std::int64_t nv;
  std::vector<double> r2;   // scratch: residuals of one model
  std::vector<double> wl;   // scratch: inlier weights

  double weight(std::int64_t i) const { return w ? double(w[i]) : 1.0; }
  bool valid_pt(std::int64_t i) const { return w ? w[i] > 0 : true; }

  void residuals(const Model& m, double* out, const std::int64_t* perm = nullptr) const {
    double r[9];
    rotor::to_matrix(m.q, r, true);
    for (double& x : r) x *= m.s;
    for (std::int64_t i = 0; i < n; ++i) {
      const std::int64_t j = perm ? perm[i] : i;
      const double x = double(a[3 * i]), y = double(a[3 * i + 1]), z = double(a[3 * i + 2]);
      const double p0 = (r[0] * x + r[1] * y + r[2] * z) + m.t[0];
      const double p1 = (r[3] * x + r[4] * y + r[5] * z) + m.t[1];
      const double p2 = (r[6] * x + r[7] * y + r[8] * z) + m.t[2];
      const double e0 = double(b[3 * j]) - p0, e1 = double(b[3 * j + 1]) - p1, e2 = double(b[3 * j + 2]) - p2;
      out[i] = e0 * e0 + e1 * e1 + e2 * e2;
    }
  }

  // residuals and score of one model in one pass (the hypothesis loop's hot spot)
  Eval score_model(const Model& m) const {
    double r[9];
    rotor::to_matrix(m.q, r, true);
    for (double& x : r) x *= m.s;
    double cost = 0.0;
    std::int64_t cnt = 0;
    bool nan = false;
    const double t0 = m.t[0], t1 = m.t[1], t2 = m.t[2], tau = tau2;
    for (std::int64_t i = 0; i < n; ++i) {
      const double x = double(a[3 * i]), y = double(a[3 * i + 1]), z = double(a[3 * i + 2]);
      const double e0 = double(b[3 * i]) - ((r[0] * x + r[1] * y + r[2] * z) + t0);
      const double e1 = double(b[3 * i + 1]) - ((r[3] * x + r[4] * y + r[5] * z) + t1);
      const double e2 = double(b[3 * i + 2]) - ((r[6] * x + r[7] * y + r[8] * z) + t2);
      const double d = e0 * e0 + e1 * e1 + e2 * e2;
      const bool vp = w ? w[i] > 0 : true;
      cnt += (d <= tau) & vp;
      if (o->msac) {
        const double c = std::min(d, tau);  // NaN stays NaN
        cost += w ? c * double(w[i]) : c;
      } else {
        nan |= d != d;
        cost += (d <= tau && vp) ? 0.0 : (w ? double(w[i]) : 1.0);
      }
    }
    if (nan) cost = std::numeric_limits<double>::quiet_NaN();
    return {cost, cnt};
  }

  Eval score(const double* r) const {
    double cost = 0.0;
    std::int64_t cnt = 0;
    bool nan = false;
    for (std::int64_t i = 0; i < n; ++i) {
      const bool vp = valid_pt(i);
      const bool inl = r[i] <= tau2 && vp;
      cnt += inl;
      if (o->msac) {
        const double c = std::isnan(r[i]) ? r[i] : (r[i] < tau2 ? r[i] : tau2);
        if (w) cost += c * weight(i);
        else if (vp) cost += c;
      } else {
        nan |= std::isnan(r[i]);
        if (!inl) cost += weight(i);
      }
    }
    if (nan) cost = std::numeric_limits<double>::quiet_NaN();
    return {cost, cnt};
  }

  // Minimal solver on sample idx: returns validity.
  bool solve(const std::int64_t* idx, Model& m) const {
    if (o->mode == rigid::ROTATION) {
      double fa[9], fb[9];
      for (int k = 0; k < 2; ++k)
        for (int c = 0; c < 3; ++c) fa[3 * k + c] = double(a[3 * idx[k] + c]), fb[3 * k + c] = double(b[3 * idx[k] + c]);
      auto crossrow = [](double* f) {
        f[6] = f[1] * f[5] - f[2] * f[4];
        f[7] = f[2] * f[3] - f[0] * f[5];
        f[8] = f[0] * f[4] - f[1] * f[3];
      };
      crossrow(fa);
      crossrow(fb);
      rigid::FrameSolve r = rigid::from_frames(fa, fb, qcp::kEps64);
      for (int k = 0; k < 4; ++k) m.q[k] = r.q[k];
      m.t[0] = m.t[1] = m.t[2] = 0.0;
      m.s = 1.0;
      return r.valid;
    }
    double p[9], q[9];
    for (int k = 0; k < 3; ++k)
      for (int c = 0; c < 3; ++c) p[3 * k + c] = double(a[3 * idx[k] + c]), q[3 * k + c] = double(b[3 * idx[k] + c]);
    double kscale = 1.0;
    bool ok = true;
    if (o->mode == rigid::SIMILARITY) {
      double gs = 0.0, gd = 0.0;
      // sum over points of |p_k - mean|^2, summed per point first (as the reference)
      double cs[3], cd[3];
      for (int c = 0; c < 3; ++c) cs[c] = ((p[c] + p[3 + c]) + p[6 + c]) / 3.0, cd[c] = ((q[c] + q[3 + c]) + q[6 + c]) / 3.0;
      for (int k = 0; k < 3; ++k) {
        double ps = 0.0, pd = 0.0;
        for (int c = 0; c < 3; ++c) {
          const double x = p[3 * k + c] - cs[c], y = q[3 * k + c] - cd[c];
          ps += x * x, pd += y * y;
        }
        gs += ps, gd += pd;
      }
      ok = gs > 0 && gd > 0;
      kscale = ok ? std::sqrt(gd / gs) : 1.0;
      for (double& x : p) x *= kscale;
    }
    const bool valid = rigid::from_three_points(p, q, qcp::kEps64, m.q, m.t);
    m.s = kscale;
    return valid && ok;
  }

  // Weighted least-squares refit on weights wt (n).
  Model refit(const double* wt, double* cond = nullptr) const {
    const rigid::Fit f = rigid::fit(a, b, wt, n, o->mode, o->f32, false);
    Model m;
    for (int k = 0; k < 4; ++k) m.q[k] = f.q[k];
    for (int k = 0; k < 3; ++k) m.t[k] = f.t[k];
    m.s = f.s;
    if (cond) *cond = f.cond;
    return m;
  }

  void inlier_weights(const double* r, double* out) const {
    for (std::int64_t i = 0; i < n; ++i) out[i] = (r[i] <= tau2 && valid_pt(i)) ? weight(i) : 0.0;
  }
};

inline bool finite_model(const Model& m) {
  double acc = m.s * 0.0;
  for (double x : m.q) acc += x * 0.0;
  for (double x : m.t) acc += x * 0.0;
  return acc == 0.0;
}

// Per-problem loop state.
struct State {
  bool done = false;
  std::int64_t n_iter = 0, best_count = 0, n_lo = 0, limit_now = 0;
  double best_cost = std::numeric_limits<double>::infinity();
  Model best;
  bool have_model = false;
};

struct Output {
  Model model;  // the adapter's model: success ? best (canonical sign) : identity
  std::int64_t num_inliers = 0, num_iterations = 0, num_lo = 0;
  std::int32_t status = TOO_FEW_INLIERS;
  bool success = false;
  bool refined = false;  // the final refit on the inliers replaced the search's model
  double score = 0.0, chance_rate = 1.0, rmse = 0.0, conditioning = 0.0;
};

// One round of hypotheses [t0, t0 + h) of one problem (with LO on the round's best).
template <class T, class W>
void run_round(Problem<T, W>& P, State& S, std::int64_t prob_id, std::int64_t h) {
  const Options& o = *P.o;
  const int s = o.sample_size();
  const std::int64_t t0 = S.n_iter;
  const double mn = double(o.min_iterations), mx = double(o.max_iterations);
  double run_best = S.best_cost;
  std::int64_t rec = -1, rec_count = S.best_count;
  Model rec_model;
  double rec_cost = 0.0;
  std::vector<double>& r2 = P.r2;
  double u[8];
  std::int64_t ranks[8], idx[8];
  std::int64_t jstop = h - 1;
  bool any_stop = false;
  Model m;
  for (std::int64_t j = 0; j < h; ++j) {
    const std::int64_t t = t0 + j;
    for (int k = 0; k < s; ++k) u[k] = uniform(o.seed, 0, std::uint64_t(prob_id) + o.problem_offset, std::uint64_t(t), std::uint64_t(k));
    draw_distinct(u, P.nv, s, ranks);
    for (int k = 0; k < s; ++k) idx[k] = P.order[ranks[k]];
    const bool valid = P.solve(idx, m);
    if (!S.have_model) {  // the first hypothesis seeds the model (a well-formed one)
      S.best = m;
      S.have_model = true;
    }
    double cost = std::numeric_limits<double>::infinity();
    std::int64_t cnt = 0;
    if (valid) {
      const Eval e = P.score_model(m);
      cnt = e.count;
      if (std::isfinite(e.cost)) cost = e.cost;
    }
    if (cost < run_best) {
      run_best = cost;
      rec = j, rec_count = cnt, rec_model = m, rec_cost = cost;
    }
    const double req = required_iterations(double(rec_count), double(P.nv), s, o.confidence);
    const double limit = std::max(mn, std::min(req, mx));
    if (double(t + 1) >= limit) {
      jstop = j;
      any_stop = true;
      break;
    }
  }
  S.n_iter = t0 + jstop + 1;
  S.done = any_stop;
  if (rec < 0) return;
  Model best = rec_model;
  double best_cost = rec_cost;
  std::int64_t best_cnt = rec_count;
  if (o.local_optimization) {
    P.residuals(best, r2.data());
    std::vector<double> r_new(P.n);
    for (int it = 0; it < o.lo_iterations; ++it) {
      P.inlier_weights(r2.data(), P.wl.data());
      const Model cand = P.refit(P.wl.data());
      P.residuals(cand, r_new.data());
      const Eval e = P.score(r_new.data());
      const bool better = std::isfinite(e.cost) && e.cost < best_cost;
      S.n_lo += 1;
      const double prev_cost = best_cost;
      if (!better) break;
      best = cand;
      r2.swap(r_new);
      best_cost = e.cost;
      best_cnt = e.count;
      if (!(e.cost < prev_cost * (1.0 - 1e-9))) break;
    }
  }
  S.best_cost = best_cost;
  S.best_count = best_cnt;
  S.best = best;
  const double lim = std::min(required_iterations(double(best_cnt), double(P.nv), s, o.confidence), mx);
  S.limit_now = std::int64_t(lim);
  if (o.local_optimization) {
    const std::int64_t lim_lo = std::int64_t(std::max(mn, lim));
    if (!S.done && S.n_iter >= lim_lo) {
      S.n_iter = std::max(lim_lo, t0 + rec + 1);
      S.done = true;
    }
  }
}

// Final step of one problem: refinement (rigid / similarity), inliers, chance rate,
// significance, and the adapter's fields. inl (n) receives the inliers.
template <class T, class W>
Output finish(Problem<T, W>& P, State& S, std::int64_t prob_id, bool* inl) {
  const Options& o = *P.o;
  const int s = o.sample_size();
  const std::int64_t n = P.n;
  Output out;
  const bool found = std::isfinite(S.best_cost);
  std::vector<double>& r = P.r2;
  Model model = S.best;
  Eval e{std::numeric_limits<double>::infinity(), 0};
  if (S.have_model) {
    P.residuals(model, r.data());
    e = P.score(r.data());
    if (o.mode != rigid::ROTATION) {  // RigidEstimator.refine = refit
      P.inlier_weights(r.data(), P.wl.data());
      const Model cand = P.refit(P.wl.data());
      std::vector<double> r2(n);
      P.residuals(cand, r2.data());
      const Eval e2 = P.score(r2.data());
      if (finite_model(cand) && std::isfinite(e2.cost) && e2.count >= e.count && found) {
        model = cand;
        r.swap(r2);
        e = e2;
        out.refined = true;
      }
    }
  } else {
    for (std::int64_t i = 0; i < n; ++i) r[i] = std::numeric_limits<double>::infinity();
  }
  for (std::int64_t i = 0; i < n; ++i) {
    inl[i] = S.have_model && r[i] <= P.tau2 && P.valid_pt(i);
  }
  const std::int64_t final_cnt = S.have_model ? e.count : 0;
  const double final_cost = S.have_model ? e.cost : std::numeric_limits<double>::infinity();
  // chance inlier rate on re-paired data
  double chance = 1.0;
  const std::int64_t nv = P.nv;
  if (o.significance > 0 && S.have_model) {
    const std::int64_t n_shuf = std::min<std::int64_t>(256, std::max<std::int64_t>(2, std::int64_t(std::ceil(5000.0 / double(std::max<std::int64_t>(n, 1))))));
    std::vector<double> key(n);
    std::vector<std::int64_t> pos(n), perm(n);
    for (std::int64_t i = 0; i < n; ++i)
      key[i] = P.valid_pt(i) ? uniform(o.seed, 1, std::uint64_t(prob_id) + o.problem_offset, 0, std::uint64_t(i)) : 2.0;
    for (std::int64_t i = 0; i < n; ++i) pos[i] = i;
    std::stable_sort(pos.begin(), pos.end(), [&](std::int64_t x, std::int64_t y) { return key[x] < key[y]; });
    const std::int64_t m1 = std::max<std::int64_t>(nv - 1, 1);
    const std::int64_t nvm = std::max<std::int64_t>(nv, 1);
    std::int64_t hits = 0;
    std::vector<double> rr(n);
    for (std::int64_t j = 0; j < n_shuf; ++j) {
      const double us = uniform(o.seed, 2, std::uint64_t(prob_id) + o.problem_offset, 0, std::uint64_t(j));
      const std::int64_t shift = 1 + std::min<std::int64_t>(std::int64_t(std::floor(us * double(m1))), m1 - 1);
      for (std::int64_t i = 0; i < n; ++i) {
        const std::int64_t nxt = i < nv ? (i + shift) % nvm : i;
        perm[pos[i]] = pos[nxt];
      }
      P.residuals(model, rr.data(), perm.data());
      for (std::int64_t i = 0; i < n; ++i) hits += rr[i] <= P.tau2 && P.valid_pt(i);
    }
    chance = (double(hits) + 1.0) / (double(n_shuf) * double(nvm) + 1.0);
  }
  double tried = std::max<double>(double(S.n_iter + S.n_lo), 1.0);
  double distinct = 1.0;
  for (int i = 0; i < s; ++i) distinct = distinct * double(std::max<std::int64_t>(nv - i, 0)) / double(i + 1);
  tried = std::min(tried, std::max(distinct + double(S.n_lo), 1.0));
  bool significant = true;
  if (o.significance > 0) {
    double rmax2 = 0.0;
    for (std::int64_t i = 0; i < n; ++i)
      if (inl[i]) rmax2 = std::max(rmax2, r[i]);
    const double lt = chernoff_log_tail(double(final_cnt - s), double(nv - s), sampler::tight_chance(chance, rmax2, P.tau2));
    significant = lt >= std::log(tried / o.significance);
  }
  const std::int64_t min_inl = o.min_inliers >= 0 ? o.min_inliers : s + 1;  // tuning.MIN_INLIERS_BEYOND_SAMPLE
  out.success = found && nv >= s && final_cnt >= min_inl && significant;
  out.status = out.success ? OK : (nv < s ? INSUFFICIENT_WEIGHT : TOO_FEW_INLIERS);
  out.num_inliers = final_cnt;
  out.num_iterations = S.n_iter;
  out.num_lo = S.n_lo;
  out.score = final_cost;
  out.chance_rate = chance;
  // adapter (robust_estimate_rotation / _rigid): weights = w on the inliers
  for (std::int64_t i = 0; i < n; ++i) P.wl[i] = inl[i] ? P.weight(i) : 0.0;
  {
    const rigid::Fit f = rigid::fit(P.a, P.b, P.wl.data(), n, o.mode, o.f32, false);
    out.conditioning = f.cond;
  }
  Model res;
  if (out.success) {
    res = model;
    if (res.q[0] < 0)
      for (double& x : res.q) x = -x;
  }
  out.model = res;
  double sw = 0.0, swr = 0.0;
  P.residuals(res, r.data());
  for (std::int64_t i = 0; i < n; ++i) {
    sw += P.wl[i];
    if (P.wl[i] > 0) swr += P.wl[i] * r[i];
  }
  out.rmse = std::sqrt(swr / (sw > 0 ? sw : 1.0));
  return out;
}

// The batch driver: rounds sized exactly as the Python loop sizes them (they depend on
// the number of unfinished problems), each problem's round run by `par` (serial or on
// threads; problems are independent within a round). Row accessors give problem i's data.
template <class T, class W, class Rows, class Par>
void run_batch(std::int64_t B, std::int64_t n, const Options& o, Rows rows, Par par, Output* outs,
               bool* inliers) {
  const int s = o.sample_size();
  const std::int64_t per_hyp = std::max<std::int64_t>(1, n);
  const std::int64_t mre = o.max_round_elements;
  const std::int64_t hyp_cap = std::max<std::int64_t>(1, mre / per_hyp);
  const std::int64_t hyp = std::max<std::int64_t>(1, std::min(o.hypotheses_per_round, hyp_cap));
  const double tau2 = o.threshold * o.threshold;
  std::vector<State> st(B);
  std::vector<std::int64_t> nv(B);
  for (std::int64_t i = 0; i < B; ++i) {
    const W* w = rows.w(i);
    std::int64_t c = n;
    if (w) {
      c = 0;
      for (std::int64_t k = 0; k < n; ++k) c += w[k] > 0;
    }
    nv[i] = c;
    st[i].done = c < s;
    st[i].limit_now = o.max_iterations;
  }
  auto make = [&](std::int64_t i) {
    Problem<T, W> P;
    P.a = rows.a(i), P.b = rows.b(i), P.w = rows.w(i), P.n = n, P.o = &o, P.tau2 = tau2;
    P.nv = nv[i];
    P.order.reserve(std::size_t(nv[i]));
    for (std::int64_t k = 0; k < n; ++k)
      if (P.valid_pt(k)) P.order.push_back(k);
    P.r2.assign(std::size_t(n), 0.0);
    P.wl.assign(std::size_t(n), 0.0);
    return P;
  };
  std::int64_t h_round = hyp;
  std::vector<std::int64_t> act, hs;
  while (true) {
    act.clear();
    for (std::int64_t i = 0; i < B; ++i)
      if (!st[i].done) act.push_back(i);
    if (act.empty()) break;
    const std::int64_t na = std::int64_t(act.size());
    const std::int64_t h_mem = std::max<std::int64_t>(hyp, mre / std::max<std::int64_t>(1, na * per_hyp));
    const std::int64_t h_now = std::max<std::int64_t>(1, std::min(std::min(h_round, hyp_cap), h_mem));
    const std::int64_t chunk = std::max<std::int64_t>(1, mre / std::max<std::int64_t>(1, h_now * per_hyp));
    h_round = std::min<std::int64_t>(4 * h_round, std::int64_t(1) << 40);
    hs.assign(std::size_t(na), 0);
    for (std::int64_t start = 0; start < na; start += chunk) {
      const std::int64_t end = std::min(na, start + chunk);
      std::int64_t need = std::numeric_limits<std::int64_t>::min();
      for (std::int64_t k = start; k < end; ++k) {
        const State& S = st[act[k]];
        need = std::max(need, std::max(S.limit_now, o.min_iterations) - S.n_iter);
      }
      const std::int64_t h = std::max<std::int64_t>(1, std::min(h_now, need));
      for (std::int64_t k = start; k < end; ++k) hs[k] = h;
    }
    par(na, [&](std::int64_t lo, std::int64_t hi) {
      for (std::int64_t k = lo; k < hi; ++k) {
        const std::int64_t i = act[k];
        Problem<T, W> P = make(i);
        run_round(P, st[i], i, hs[k]);
      }
    });
  }
  par(B, [&](std::int64_t lo, std::int64_t hi) {
    for (std::int64_t i = lo; i < hi; ++i) {
      Problem<T, W> P = make(i);
      outs[i] = finish(P, st[i], i, inliers + i * n);
    }
  });
}

}  // namespace rigid_ransac
}  // namespace gv
