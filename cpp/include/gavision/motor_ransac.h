// RANSAC / MSAC with LO for motors from mixed points, lines and planes (or point-to-plane
// pairs): the Estimator of the one native loop (ransac.h) for estimate_motor(ransac=...),
// and the final step of the entry point. gavision/motor_estimation.py (_ransac, with
// gavision.robust.ransac and robust.estimators.MotorEstimator) is the reference and states
// the algebra; tests/test_motor_ransac_native.py ties the two to tolerance.
//
// Pool and samples. The pool is the points, lines and planes, one segment a kind in that
// order (samples of 3, the closed form of motor_estimate.h on each: exact on exact data);
// when those are fewer than 3 and point-to-plane pairs are given, the pool is the pairs
// (samples of 6, the closed form, i.e. the identity, then Gauss-Newton: pairs have no
// linear form). Kinds outside the pool are not scored in the search.
// Residuals: r_k of the geometric cost (motor_estimate.h, motor_est::residual) at the
// model, squared, in frames centred on the weighted means of the anchors of every kind
// (where lines and planes take their anchors); one threshold on |r_k| for every kind.
// LO: the least-squares refinement (motor_est::estimate from the model, loss l2) on the
// inliers. Chance test: datum i against the dst row of datum partner[i] read in i's
// layout (rows zero-padded to 6 numbers, as the reference packs them).
// Final step (run_one): the search's inliers (other kinds: |r_k| <= tau at its motor)
// start the refinement with the caller's loss; final inliers have |r_k| <= tau at the
// refined motor and a positive refinement weight; statuses NON_FINITE > INSUFFICIENT_WEIGHT
// > TOO_FEW_INLIERS (the search failed, or fewer than min_inliers) > DEGENERATE >
// NO_CONVERGENCE.
#pragma once
#include <cmath>
#include <cstdint>
#include <vector>

#include "gavision/common.h"
#include "gavision/motor_estimate.h"
#include "gavision/ransac.h"
#include "gavision/rotor.h"

namespace gv {
namespace motor_ransac {

namespace me = motor_est;

struct Model {
  double r[4] = {1, 0, 0, 0};
  double t[3] = {0, 0, 0};
};

struct Refine {
  int loss = 0;
  double scale = 1.0;
  int max_iterations = 30;
  double tol = 1e-12, ridge = 1e-13, degenerate_tol = 1e-6;
};

// squared residual of correspondence (a, b) of `kind` at the motor (R matrix, t)
inline double sq_residual(int kind, const double* a, const double* b, const double* R, const double* t) {
  double res[6];
  const int m = me::residual(kind, a, b, R, t, res, nullptr);
  double s = 0.0;
  for (int k = 0; k < m; ++k) s += res[k] * res[k];
  return s;
}

// The ransac.h Estimator of one problem: sets (4, the data's frame, prior weights) and the
// pool (kinds[0..nk) in segments).
template <int S>
struct Estimator {
  using Model = motor_ransac::Model;
  static constexpr int kSampleSize = S;
  static constexpr int kMaxModels = 1;

  const me::Set* sets;
  int kinds[4];
  int nk;
  std::int64_t lo[5];
  Refine rf;
  mutable std::vector<double> w_out, sq, wseg;
  mutable std::vector<std::uint8_t> inl_out;

  Estimator(const me::Set* s, const int* pool, int npool, const Refine& r) : sets(s), nk(npool), rf(r) {
    lo[0] = 0;
    for (int j = 0; j < nk; ++j) kinds[j] = pool[j], lo[j + 1] = lo[j] + sets[pool[j]].n;
    const std::size_t n = std::size_t(lo[nk] > 0 ? lo[nk] : 1);
    w_out.resize(n), sq.resize(n), inl_out.resize(n), wseg.resize(n);
  }

  std::int64_t size() const { return lo[nk]; }
  int seg(std::int64_t i) const {
    int j = 0;
    while (i >= lo[j + 1]) ++j;
    return j;
  }
  double weight(std::int64_t i) const {
    const int j = seg(i);
    return me::wt(sets[kinds[j]], i - lo[j]);
  }
  bool valid(std::int64_t i) const { return weight(i) > 0; }
  const double* src(int j, std::int64_t i) const { return sets[kinds[j]].a + me::kDimA[kinds[j]] * (i - lo[j]); }
  const double* dst(int j, std::int64_t i) const { return sets[kinds[j]].b + me::kDimB[kinds[j]] * (i - lo[j]); }

  void residuals_of(const Model& m, const std::int64_t* partner, double* r2) const {
    double R[9];
    rotor::to_matrix(m.r, R, true);
    for (int j = 0; j < nk; ++j) {
      const int kind = kinds[j];
      for (std::int64_t i = lo[j]; i < lo[j + 1]; ++i) {
        if (!partner) {
          r2[i] = sq_residual(kind, src(j, i), dst(j, i), R, m.t);
          continue;
        }
        const std::int64_t p = partner[i];
        const int jp = seg(p);
        double b6[6] = {0, 0, 0, 0, 0, 0};
        const double* bp = dst(jp, p);
        for (int k = 0; k < me::kDimB[kinds[jp]]; ++k) b6[k] = bp[k];
        r2[i] = sq_residual(kind, src(j, i), b6, R, m.t);
      }
    }
  }
  void residuals(const Model& m, double* r2) const { residuals_of(m, nullptr, r2); }
  void residuals_paired(const Model& m, const std::int64_t* partner, double* r2) const {
    residuals_of(m, partner, r2);
  }

  double score(const Model& m, double tau2, bool msac, double bound, std::int64_t* count) const {
    double R[9];
    rotor::to_matrix(m.r, R, true);
    double cost = 0.0;
    std::int64_t cnt = 0;
    bool nan = false;
    for (int j = 0; j < nk && !(cost >= bound); ++j) {
      const me::Set& st = sets[kinds[j]];
      for (std::int64_t i = lo[j]; i < lo[j + 1]; ++i) {
        const double d = sq_residual(kinds[j], src(j, i), dst(j, i), R, m.t);
        const double w = me::wt(st, i - lo[j]);
        const bool vp = w > 0;
        cnt += (d <= tau2) && vp;
        if (msac) {
          const double c = std::isnan(d) ? d : (d < tau2 ? d : tau2);
          if (vp) cost += c * w;
        } else {
          nan |= std::isnan(d);
          if (!(d <= tau2 && vp)) cost += w;
        }
      }
    }
    *count = cnt;
    return nan ? std::numeric_limits<double>::quiet_NaN() : cost;
  }

  // the minimal solver on the members of a sample (weight 1, grouped by kind)
  int solve(const std::int64_t* idx, Model* out) const {
    double a[S * 6], b[S * 6], one[S];
    me::Set ss[4];
    for (int k = 0; k < S; ++k) one[k] = 1.0;
    int pos = 0;  // offset into a / b (numbers)
    for (int j = 0; j < nk; ++j) {
      const int kind = kinds[j], da = me::kDimA[kind], db = me::kDimB[kind];
      me::Set& st = ss[kind];
      st.a = a + pos, st.b = b + pos, st.w = one;
      for (int k = 0; k < S; ++k) {
        if (idx[k] < lo[j] || idx[k] >= lo[j + 1]) continue;
        const double* sa = src(j, idx[k]);
        const double* sb = dst(j, idx[k]);
        for (int c = 0; c < da; ++c) a[pos + da * st.n + c] = sa[c];
        for (int c = 0; c < db; ++c) b[pos + db * st.n + c] = sb[c];
        st.n += 1;
      }
      pos += 6 * int(st.n);
    }
    Model& m = *out;
    if (kinds[0] == me::P2PL) {  // pairs have no linear form: the identity, then Gauss-Newton
      double wo[S], sqs[S];
      bool io[S];
      ss[me::P2PL].w_out = wo, ss[me::P2PL].inl_out = io, ss[me::P2PL].sq = sqs;
      const me::Result res = me::estimate(ss, p2pl::L2, 1.0, rf.max_iterations, rf.tol, rf.ridge, rf.degenerate_tol);
      if (res.status == NON_FINITE) return 0;
      for (int k = 0; k < 4; ++k) m.r[k] = res.r[k];
      for (int k = 0; k < 3; ++k) m.t[k] = res.t[k];
      return 1;
    }
    return closed_form(ss, m) ? 1 : 0;
  }

  // the reference's _hypotheses: centre on the anchors' mean, closed form, uncentre
  bool closed_form(const me::Set* ss, Model& m) const {
    double sa[3] = {0, 0, 0}, sb[3] = {0, 0, 0}, sw = 0;
    for (int kind = 0; kind < 3; ++kind)
      for (std::int64_t i = 0; i < ss[kind].n; ++i) {
        double pa[3], pb[3];
        me::anchors(kind, ss[kind].a + me::kDimA[kind] * i, ss[kind].b + me::kDimB[kind] * i, pa, pb);
        for (int k = 0; k < 3; ++k) sa[k] += pa[k], sb[k] += pb[k];
        sw += 1.0;
      }
    if (!(sw > 0)) sw = 1.0;
    double ca[3], cb[3], rc[3];
    for (int k = 0; k < 3; ++k) ca[k] = sa[k] / sw, cb[k] = sb[k] / sw;
    if (!me::closed_form(ss, ca, cb, rf.ridge, m.r, m.t)) return false;
    rotor::apply(m.r, ca, rc);
    for (int k = 0; k < 3; ++k) m.t[k] = m.t[k] + cb[k] - rc[k];
    double chk = 0.0;
    for (double x : m.r) chk += x * 0.0;
    for (double x : m.t) chk += x * 0.0;
    return chk == 0.0;
  }

  // least-squares refinement of the pool on weights w (n) from m
  bool local_refit(const double* w, Model& m) const {
    me::Set ss[4];
    for (int j = 0; j < nk; ++j) {
      me::Set& st = ss[kinds[j]];
      st = sets[kinds[j]];
      st.w = w + lo[j];
      st.w_out = w_out.data() + lo[j];
      st.inl_out = reinterpret_cast<bool*>(inl_out.data()) + lo[j];
      st.sq = sq.data() + lo[j];
    }
    const me::Result res =
        me::estimate(ss, p2pl::L2, 1.0, rf.max_iterations, rf.tol, rf.ridge, rf.degenerate_tol, m.r, m.t);
    for (int k = 0; k < 4; ++k) m.r[k] = res.r[k];
    for (int k = 0; k < 3; ++k) m.t[k] = res.t[k];
    return true;
  }
  bool final_refit(const double*, Model&) const { return false; }  // run_one's final step
};

struct Output {
  double r[4] = {1, 0, 0, 0}, t[3] = {0, 0, 0};
  double cost = 0, rmse = 0, cond = 0, score = 0, chance_rate = 1;
  std::int64_t iters = 0, num_inliers = 0, num_iterations = 0, num_lo = 0;
  std::int32_t status = TOO_FEW_INLIERS;
};

// One problem: sets (4, prior weights, w_out / inl_out / sq outputs of n_kind each).
template <int S>
Output run_size(me::Set* sets, const int* pool, int npool, const ransac::Options& o, const Refine& rf,
                std::int64_t problem) {
  // the search in frames centred on the weighted means of the anchors (the reference's _centre)
  double sa[3] = {0, 0, 0}, sb[3] = {0, 0, 0}, sw = 0, ca[3], cb[3];
  std::int64_t tot = 0;
  for (int kind = 0; kind < 4; ++kind) {
    const me::Set& st = sets[kind];
    tot += st.n;
    for (std::int64_t i = 0; i < st.n; ++i) {
      double pa[3], pb[3];
      me::anchors(kind, st.a + me::kDimA[kind] * i, st.b + me::kDimB[kind] * i, pa, pb);
      const double w = me::wt(st, i);
      for (int k = 0; k < 3; ++k) sa[k] += w * pa[k], sb[k] += w * pb[k];
      sw += w;
    }
  }
  if (!(sw > 0)) sw = 1.0;
  for (int k = 0; k < 3; ++k) ca[k] = sa[k] / sw, cb[k] = sb[k] / sw;
  std::vector<double> shifted(std::size_t(12 * (tot > 0 ? tot : 1)));
  me::Set cs[4];
  std::int64_t off = 0;
  for (int kind = 0; kind < 4; ++kind) {
    const me::Set& st = sets[kind];
    cs[kind] = st;
    double* pa = shifted.data() + 12 * off;
    double* pb = pa + 6 * st.n;
    for (std::int64_t i = 0; i < st.n; ++i) {
      double a2[6] = {0}, b2[6] = {0};
      me::shift(kind, st.a + me::kDimA[kind] * i, st.b + me::kDimB[kind] * i, ca, cb, a2, b2);
      for (int k = 0; k < me::kDimA[kind]; ++k) pa[me::kDimA[kind] * i + k] = a2[k];
      for (int k = 0; k < me::kDimB[kind]; ++k) pb[me::kDimB[kind] * i + k] = b2[k];
    }
    cs[kind].a = pa, cs[kind].b = pb;
    off += st.n;
  }
  const Estimator<S> est(cs, pool, npool, rf);
  const std::int64_t n = est.size();
  std::vector<std::uint8_t> inl(std::size_t(n > 0 ? n : 1));
  Model model;
  ransac::Options ro = o;
  ro.final_refine = false;
  const ransac::Report rep = ransac::run(est, ro, problem, model, inl.data());
  if (!rep.have_model) model = Model{};
  const double tau2 = o.threshold * o.threshold;
  // inlier weights of every kind at the search's motor (centred frames), then the motor in
  // the data's frames
  std::vector<double> wi(std::size_t(tot > 0 ? tot : 1));
  double R[9];
  rotor::to_matrix(model.r, R, true);
  me::Set fs[4];
  off = 0;
  for (int kind = 0; kind < 4; ++kind) {
    const me::Set& st = cs[kind];
    int j = -1;
    for (int q = 0; q < npool; ++q)
      if (pool[q] == kind) j = q;
    for (std::int64_t i = 0; i < st.n; ++i) {
      const bool in = j >= 0 ? bool(inl[std::size_t(est.lo[j] + i)])
                             : sq_residual(kind, st.a + me::kDimA[kind] * i, st.b + me::kDimB[kind] * i, R,
                                           model.t) <= tau2;
      wi[std::size_t(off + i)] = in ? me::wt(st, i) : 0.0;
    }
    fs[kind] = sets[kind];
    fs[kind].w = wi.data() + off;
    off += st.n;
  }
  double rc[3];
  rotor::apply(model.r, ca, rc);
  for (int k = 0; k < 3; ++k) model.t[k] = model.t[k] + cb[k] - rc[k];
  const me::Result res =
      me::estimate(fs, rf.loss, rf.scale, rf.max_iterations, rf.tol, rf.ridge, rf.degenerate_tol, model.r, model.t);
  Output out;
  double cost = 0.0, ws = 0.0;
  std::int64_t num = 0;
  for (int kind = 0; kind < 4; ++kind) {
    const me::Set& st = sets[kind];
    for (std::int64_t i = 0; i < st.n; ++i) {
      const double wf = (st.sq[i] <= tau2 && st.w_out[i] > 0) ? me::wt(st, i) : 0.0;
      st.w_out[i] = wf;
      st.inl_out[i] = wf > 0;
      num += wf > 0;
      cost += wf * st.sq[i];
      ws += wf;
    }
  }
  const std::int64_t min_inl = o.min_inliers >= 0 ? o.min_inliers : S + 1;
  out.cost = cost;
  out.rmse = std::sqrt(cost / (ws > 0 ? ws : 1.0));
  out.cond = res.cond;
  out.iters = res.iters;
  out.num_inliers = num;
  double chk = cost * 0.0;
  for (double x : res.r) chk += x * 0.0;
  for (double x : res.t) chk += x * 0.0;
  if (!(chk == 0.0)) {
    out.status = NON_FINITE;  // res already holds the identity
  } else if (rep.status == INSUFFICIENT_WEIGHT) {
    out.status = INSUFFICIENT_WEIGHT;
  } else if (!rep.success || num < min_inl) {
    out.status = TOO_FEW_INLIERS;
  } else if (res.cond < rf.degenerate_tol) {
    out.status = DEGENERATE;
  } else if (!res.conv) {
    out.status = NO_CONVERGENCE;
  } else {
    out.status = OK;
  }
  for (int k = 0; k < 4; ++k) out.r[k] = res.r[k];
  for (int k = 0; k < 3; ++k) out.t[k] = res.t[k];
  // no model at all: the score of "every datum an outlier" (robust.core's rule)
  double wsum = 0.0;
  for (std::int64_t i = 0; i < n; ++i) wsum += est.weight(i);
  out.score = std::isfinite(rep.score) ? rep.score : wsum * (o.msac ? tau2 : 1.0);
  out.chance_rate = rep.chance_rate;
  out.num_iterations = rep.num_iterations;
  out.num_lo = rep.num_lo;
  return out;
}

// pool: the kinds sampled; sample size 6 when it is the point-to-plane pairs, else 3
inline Output run_one(me::Set* sets, const int* pool, int npool, const ransac::Options& o, const Refine& rf,
                      std::int64_t problem) {
  if (npool == 1 && pool[0] == me::P2PL) return run_size<6>(sets, pool, npool, o, rf, problem);
  return run_size<3>(sets, pool, npool, o, rf, problem);
}

}  // namespace motor_ransac
}  // namespace gv
