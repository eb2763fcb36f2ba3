// Generalized relative pose of a camera rig between two positions: the Estimator of the one
// RANSAC template (ransac.h) and the whole call of gavision.generalized_relative.
// estimate_generalized_relative_pose for one problem (the C++ twin of its numpy path, which
// stays the reference; the two agree to tolerance, tests/test_generalized_relative_native.py).
//
// Match k: pixel of camera i at position 1, pixel of camera j at position 2; u1 = A_i~ x1,
// u2 = A_j~ x2 the rig-frame ray directions (x the z = 1 normalised points), c_i, c_j the
// camera centres in the rig frames. Unknown rig2_from_rig1 (R, t). With b = R c_i + t - c_j
// the rays meet iff e = u2 . (b x R u1) = 0; the residual is the pixel Sampson error
//     r = s e / sqrt(|P l1|^2 + |P l2|^2),  l2 = A_j (b x R u1),  l1 = A_i R~ (u2 x b),
// P the first two rows, s the mean focal of the two cameras. Scoring evaluates it as the
// Sampson error of the camera pair's E_c = [t_c]x R_c (R_c = A_j R A_i~, t_c = A_j b) on the
// z = 1 points: e = x2^T E_c x1, l2 = E_c x1, |P l1| = |P E_c^T x2| (the same r). Minimal sample (own sampler,
// draw_sample: the counter-based camera-pair sampler of the numpy _PairSampler, stream 25):
// five matches of one camera pair -> essential5.h's five-point solver on the rig-frame
// directions (roots unpolished) gives R and t5 (unit), t = a + gamma t5, a = c_j - R c_i; the sixth match of
// another pair fixes gamma = w . (c_j' - R c_i' - a) / (w . t5), w = u2' x R u1' (kept when
// gamma > 0). LO (local_refit, 10 steps) / final_refit (25 steps): PoseLib's, the matches
// within sqrt(GENREL_LO_WIDEN) tau of the start, truncated at tau, re-selected before each
// single LM step. After RANSAC: LO from the GENREL_MULTISTART_TOP best raw hypotheses among
// the candidates of RANSAC's samples (recorded while it runs, at most its first
// GENREL_MULTISTART_SAMPLES samples, each with the lower bound its RANSAC score gave, so
// that only candidates that can still rank are rescored; kept when it lowers the MSAC cost), the final
// refine (25 steps), then up to GENREL_FINAL_ROUNDS LM runs (generalized_ransac.h lm_pose,
// loss and iterations of the call) re-selecting the inliers at tau until they are stable.
// Covariance sigma^2 (J^T J)^-1 over the inliers, sigma^2 = sum r^2 / (k - 6); the scale is
// declared unobservable (DEGENERATE) for a central rig, a singular or ill-conditioned
// J^T J (condition of D H D, D = diag(1, 1, 1, L, L, L), L = |t| + the inliers' centre
// spread, above GENREL_MAX_CONDITION) or a translation deviation above
// GENREL_MAX_SCALE_STD L. The constants are passed in from gavision/kernels/tuning.py.
#pragma once
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <iterator>
#include <numeric>
#include <vector>

#include "gavision/camera_model.h"
#include "gavision/common.h"
#include "gavision/essential5.h"
#include "gavision/generalized_ransac.h"
#include "gavision/pnp_math.h"
#include "gavision/ransac.h"
#include "gavision/sampler.h"

namespace gv {
namespace genrel {

using pnp::CameraModel;
using pnp::M3;
using pnp::Rot4;
using pnp::V3;

struct Model {
  M3 R = pnp::identity3();
  V3 t{0, 0, 0};
};

// The thresholds of gavision/kernels/tuning.py (GENREL_*).
struct Tuning {
  double central_tol = 1e-9, max_condition = 1e12, max_scale_std = 0.5, lo_widen = 5.0;
  int final_rounds = 5, multistart_samples = 200, multistart_top = 8;
};

struct Settings {
  ransac::Options ransac;
  bool refine = true;
  int loss = pnp::L2;
  double loss_scale = 1.0;
  int max_iterations = 100;
  Tuning tune;
};

constexpr int kSample = 6;
constexpr std::uint64_t kStream = 25;  // the pair sampler's hash stream

// One rig: per camera the intrinsics, cam_from_rig rotation A and centre c = -A~ a.
struct RigData {
  std::vector<CameraModel> cams;
  std::vector<M3> A;
  std::vector<V3> c;
  std::vector<double> focal;  // 0.5 (fx + fy)
  void load(const double* params, const double* rot, const double* trans, std::int64_t C) {
    cams.resize(C);
    A.resize(C);
    c.resize(C);
    focal.resize(C);
    for (std::int64_t j = 0; j < C; ++j) {
      cams[j] = CameraModel::from_params(params + 13 * j, false);
      A[j] = pnp::rotor_to_matrix(pnp::normalize(Rot4{rot[4 * j], rot[4 * j + 1], rot[4 * j + 2], rot[4 * j + 3]}));
      c[j] = -pnp::mul_t(A[j], V3{trans[3 * j], trans[3 * j + 1], trans[3 * j + 2]});
      focal[j] = 0.5 * (cams[j].fx + cams[j].fy);
    }
  }
};

class Estimator {
 public:
  using Model = genrel::Model;
  static constexpr int kSampleSize = kSample;
  static constexpr int kMaxModels = essential5::MAX_SOLUTIONS;

  // Rays of every match; pair ids for the sampler. Returns false when the sampler has no
  // usable pair (a single pair, or no pair with five matches).
  bool load(const double* x1, const std::int64_t* ci1, const double* x2, const std::int64_t* ci2, std::int64_t n,
            const RigData& r1, const RigData& r2, double tau, double lo_widen) {
    n_ = n;
    tau2_ = tau * tau;
    widen_ = lo_widen;
    u1_.resize(n); u2_.resize(n); d1_.resize(n); d2_.resize(n); c1_.resize(n); c2_.resize(n);
    A1_.resize(n); A2_.resize(n); s_.resize(n); valid_.resize(n); x1n_.resize(n); x2n_.resize(n); pix_.resize(n);
    std::vector<std::int64_t> pair(n);
    const std::int64_t C2 = std::int64_t(r2.cams.size());
    for (std::int64_t i = 0; i < n; ++i) {
      const std::int64_t a = ci1[i], b = ci2[i];
      V3 u[2], xs[2];
      bool fin = true;
      for (int v = 0; v < 2; ++v) {
        const RigData& R = v ? r2 : r1;
        const std::int64_t cam = v ? b : a;
        const double* px = (v ? x2 : x1) + 2 * i;
        double y[3];
        R.cams[cam].unproject(px[0], px[1], y);
        const double z = y[2];
        const V3 x = z > 0 ? V3{y[0] / z, y[1] / z, 1.0} : V3{NAN, NAN, NAN};
        xs[v] = x;
        u[v] = pnp::mul_t(R.A[cam], x);
        fin = fin && std::isfinite(u[v].x) && std::isfinite(u[v].y) && std::isfinite(u[v].z);
      }
      valid_[i] = fin;
      x1n_[i] = fin ? xs[0] : V3{0, 0, 0};
      x2n_[i] = fin ? xs[1] : V3{0, 0, 0};
      u1_[i] = fin ? u[0] : V3{0, 0, 0};
      u2_[i] = fin ? u[1] : V3{0, 0, 0};
      const double n1 = std::sqrt(pnp::dot(u1_[i], u1_[i])), n2 = std::sqrt(pnp::dot(u2_[i], u2_[i]));
      d1_[i] = pnp::div(u1_[i], n1);
      d2_[i] = pnp::div(u2_[i], n2);
      c1_[i] = r1.c[a];
      c2_[i] = r2.c[b];
      A1_[i] = r1.A[a];
      A2_[i] = r2.A[b];
      s_[i] = 0.5 * (r1.focal[a] + r2.focal[b]);
      pair[i] = a * C2 + b;
    }
    // the camera pairs present (for the per-pair essential matrices of score)
    pairs_.clear();
    {
      std::vector<std::int64_t> slot(std::size_t(std::int64_t(r1.cams.size()) * C2), -1);
      for (std::int64_t i = 0; i < n; ++i) {
        std::int64_t& q = slot[std::size_t(pair[i])];
        if (q < 0) {
          q = std::int64_t(pairs_.size());
          pairs_.push_back(PairGeom{r1.A[ci1[i]], r1.c[ci1[i]], r2.A[ci2[i]], r2.c[ci2[i]]});
        }
        pix_[i] = std::int32_t(q);
      }
      E_.resize(pairs_.size());
    }
    // _PairSampler: the matches ordered by pair (stable), the pairs' starts and counts, the
    // cumulative weights (count where count >= 5 and another pair has a match, else 0)
    order_.resize(n);
    std::iota(order_.begin(), order_.end(), std::int64_t(0));
    std::stable_sort(order_.begin(), order_.end(), [&](std::int64_t p, std::int64_t q) { return pair[p] < pair[q]; });
    start_.clear(); count_.clear(); cum_.clear();
    double acc = 0.0;
    for (std::int64_t k = 0; k < n;) {
      std::int64_t e = k;
      while (e < n && pair[order_[e]] == pair[order_[k]]) ++e;
      const std::int64_t cnt = e - k;
      start_.push_back(k);
      count_.push_back(cnt);
      acc += (cnt >= 5 && n - cnt >= 1) ? double(cnt) : 0.0;
      cum_.push_back(acc);
      k = e;
    }
    n_invalid_ = 0;
    for (std::int64_t i = 0; i < n; ++i) n_invalid_ += !valid_[i];
    return !cum_.empty() && cum_.back() > 0;
  }

  std::int64_t size() const { return n_; }
  bool valid(std::int64_t i) const { return valid_[i]; }
  double weight(std::int64_t i) const { return valid_[i] ? 1.0 : 0.0; }
  const std::vector<V3>& c1() const { return c1_; }
  const std::vector<V3>& c2() const { return c2_; }

  // _PairSampler.draw for one (problem, hypothesis)
  void draw_sample(std::uint64_t seed, std::uint64_t problem, std::int64_t t, std::int64_t* idx) const {
    current_t_ = t;
    double u[7];
    for (int k = 0; k < 7; ++k) u[k] = sampler::uniform(seed, kStream, problem, std::uint64_t(t), std::uint64_t(k));
    const double target = u[0] * cum_.back();
    std::int64_t g = std::upper_bound(cum_.begin(), cum_.end(), target) - cum_.begin();
    g = std::min<std::int64_t>(g, std::int64_t(cum_.size()) - 1);
    const std::int64_t st = start_[g], cnt = count_[g];
    std::int64_t five[5];
    sampler::draw_distinct(u + 1, cnt, 5, five);
    for (int k = 0; k < 5; ++k) idx[k] = order_[five[k] + st];
    const std::int64_t r = std::int64_t(std::floor(u[6] * double(n_ - cnt)));
    idx[5] = order_[r < st ? r : r + cnt];
  }

  int solve(const std::int64_t* idx, Model* out) const {
    double a1[15], a2[15];
    for (int k = 0; k < 5; ++k) {
      const V3 p = d1_[idx[k]], q = d2_[idx[k]];
      a1[3 * k] = p.x; a1[3 * k + 1] = p.y; a1[3 * k + 2] = p.z;
      a2[3 * k] = q.x; a2[3 * k + 1] = q.y; a2[3 * k + 2] = q.z;
    }
    la::Mat3 Rs[essential5::MAX_SOLUTIONS];
    la::Vec3 ts[essential5::MAX_SOLUTIONS];
    // no Gauss-Newton polish of the roots (polish_steps 0): every hypothesis RANSAC keeps is
    // refitted (LO, multistart, final LM), and the polish was a sixth of the call's time
    // (callgrind, 50 % outliers) with the same samples, inliers and iterations
    const int k = essential5::relative_poses(a1, a2, Rs, ts, 0);
    const std::int64_t i0 = idx[0], i5 = idx[5];
    int m = 0;
    for (int c = 0; c < k; ++c) {
      M3 R;
      for (int e = 0; e < 9; ++e) R.m[e] = Rs[c].a[e];
      const V3 t5{ts[c].x, ts[c].y, ts[c].z};
      const V3 a = c2_[i0] - pnp::mul(R, c1_[i0]);
      const V3 w = pnp::cross(d2_[i5], pnp::mul(R, d1_[i5]));
      const double num = pnp::dot(w, c2_[i5] - pnp::mul(R, c1_[i5]) - a);
      const double den = pnp::dot(w, t5);
      const double gamma = num / den;
      if (!(std::isfinite(gamma) && gamma > 0 && std::fabs(den) > 1e-12 * std::sqrt(pnp::dot(w, w)))) continue;
      out[m++] = Model{R, a + gamma * t5};
      if (record_ && current_t_ < record_limit_) seen_.push_back(Seen{out[m - 1], current_t_});
    }
    return m;
  }

  // score's value for the next recorded candidate not yet scored, when m is that candidate
  // (ransac.h scores a sample's candidates in order, right after solve)
  void note_score(const Model& m, double value) const {
    if (!record_ || scored_ >= seen_.size()) return;
    Seen& q = seen_[scored_];
    if (std::equal(std::begin(m.R.m), std::end(m.R.m), std::begin(q.m.R.m)) && m.t.x == q.m.t.x &&
        m.t.y == q.m.t.y && m.t.z == q.m.t.z) {
      q.lower = value;
      ++scored_;
    }
  }

  // The candidates of every minimal sample solved while recording is on, with the index
  // of their hypothesis (the multistart of estimate: no second solve of the samples).
  // lower: a lower bound on the candidate's cost over the valid matches (score's value;
  // -inf until scored), so that the multistart rescores only candidates that can rank.
  struct Seen {
    Model m;
    std::int64_t t;
    double lower = -INFINITY;
  };
  void set_recording(bool on, std::int64_t limit = 0) const {
    record_ = on;
    if (on) {
      seen_.clear();
      scored_ = 0;
      record_limit_ = limit;
    }
  }
  const std::vector<Seen>& seen() const { return seen_; }
  std::int64_t num_invalid() const { return n_invalid_; }

  // MSAC cost sum min(r^2, tau^2) over every match (invalid ones count tau^2), through
  // the per-pair essential matrices; returns early (a value >= bound) once it reaches bound
  double msac(const Model& m, double tau2, double bound = INFINITY) const {
    compose(m);
    double c = 0.0;
    for (std::int64_t i = 0; i < n_; ++i) {
      c += valid_[i] ? std::min(fast_r2(i), tau2) : tau2;
      if ((i & 31) == 31 && !(c < bound)) return c;
    }
    return c;
  }

  // squared pixel Sampson error of view 1 of match i against view 2 of match p (inf where
  // not finite)
  double r2_pair(const M3& R, const V3& t, std::int64_t i, std::int64_t p) const {
    const double r = residual(R, t, i, p, nullptr);
    const double q = r * r;
    return std::isfinite(q) ? q : INFINITY;
  }

  // ransac.h's score over the valid matches (the invalid ones weigh 0, as in its LO scorer),
  // through the essential matrix of each camera pair (compose; the same r as residual)
  // A candidate of the sample being recorded (set_recording) keeps the returned value: its
  // exact cost, or the partial sum (a lower bound) where the scan stopped at bound.
  double score(const Model& m, double tau2, bool msac, double bound, std::int64_t* count) const {
    constexpr std::int64_t kCheck = 16;
    compose(m);
    double cost = 0.0;
    std::int64_t cnt = 0;
    bool stopped = false;
    for (std::int64_t i = 0; i < n_; ++i) {
      if (!valid_[i]) continue;
      const double r2 = fast_r2(i);
      const bool inl = r2 <= tau2;
      cnt += inl;
      cost += msac ? std::min(r2, tau2) : (inl ? 0.0 : 1.0);
      if (msac && ((i + 1) % kCheck) == 0 && !(cost < bound)) {
        stopped = true;
        break;
      }
    }
    note_score(m, msac ? cost : -INFINITY);
    if (stopped) return cost;
    *count = cnt;
    return cost;
  }
  void residuals(const Model& m, double* r2) const {
    compose(m);
    for (std::int64_t i = 0; i < n_; ++i) r2[i] = valid_[i] ? fast_r2(i) : INFINITY;
  }
  void residuals_paired(const Model& m, const std::int64_t* partner, double* r2) const {
    for (std::int64_t i = 0; i < n_; ++i) r2[i] = r2_pair(m.R, m.t, i, partner[i]);
  }

  bool local_refit(const double*, Model& m) const { return truncated_fit(m, 10); }
  bool final_refit(const double*, Model& m) const { return truncated_fit(m, 25); }

  // PoseLib's LO (numpy _GenRelEstimator._fit): the matches within sqrt(widen) tau of m,
  // then `iterations` times the inliers at tau among them and one LM step on them.
  bool truncated_fit(Model& m, int iterations) const {
    std::vector<std::uint8_t> near(n_);
    std::vector<double> w(n_);
    std::vector<double> r2(n_);
    residuals(m, r2.data());
    for (std::int64_t i = 0; i < n_; ++i) near[i] = r2[i] <= widen_ * tau2_;
    M3 R = m.R;
    V3 t = m.t;
    for (int it = 0; it < iterations; ++it) {
      std::int64_t k = 0;
      if (it > 0) residuals(Model{R, t}, r2.data());  // the first: those of m, above
      for (std::int64_t i = 0; i < n_; ++i) {
        const bool in = near[i] && r2[i] <= tau2_;
        w[i] = in ? 1.0 : 0.0;
        k += in;
      }
      if (k < kSample) break;
      // a rejected step leaves the state, hence the next weights, unchanged: every later
      // step would be the same no-op
      if (!one_step(R, t, w.data())) break;
    }
    bool fin = std::isfinite(t.x) && std::isfinite(t.y) && std::isfinite(t.z);
    for (double v : R.m) fin = fin && std::isfinite(v);
    if (!fin) return false;
    m = Model{R, t};
    return true;
  }

  // One iteration of lm(R, t, w, L2, 1, 1) (generalized_ransac.h lm_pose from lambda 1e-4),
  // the trial scored without its Jacobian: true when the step is taken.
  bool one_step(M3& R, V3& t, const double* w) const {
    double H[36], g[6], A[36], delta[6];
    const double cost = evaluate(R, t, w, pnp::L2, 1.0, H, g);
    bool fin = true;
    for (int e = 0; e < 36; ++e) A[e] = H[e];
    for (int p = 0; p < 6; ++p) A[7 * p] += 1e-4 * std::max(H[7 * p], 1e-12);
    for (int e = 0; e < 36; ++e) fin = fin && std::isfinite(A[e]);
    if (!fin) return false;
    la::normal_solve<6>(A, g, delta);
    const M3 Rn = pnp::mul(pnp::matrix_from_rotvec(-delta[0], -delta[1], -delta[2]), R);
    const V3 tn{t.x - delta[3], t.y - delta[4], t.z - delta[5]};
    compose(Model{Rn, tn});
    double c2 = 0.0;
    for (std::int64_t i = 0; i < n_; ++i) {
      if (!(w[i] > 0)) continue;
      const double q = fast_r2(i);
      if (std::isfinite(q)) c2 += w[i] * q;  // non-finite rows contribute nothing (evaluate)
    }
    if (!(std::isfinite(c2) && c2 <= cost)) return false;
    R = Rn;
    t = tn;
    return true;
  }

  // Weighted IRLS cost and normal equations (H 6 x 6, g) at (R, t); the plain sum of
  // squares over the weighted matches in *ss (optional). Non-finite rows contribute nothing.
  double evaluate(const M3& R, const V3& t, const double* w, int loss, double scale, double* H, double* g,
                  double* ss = nullptr) const {
    double h[21] = {0}, gg[6] = {0};
    double cost = 0.0, sq_all = 0.0;
    for (std::int64_t i = 0; i < n_; ++i) {
      if (!(w[i] > 0)) continue;
      double J[6];
      const double r = residual(R, t, i, i, J);
      bool fin = std::isfinite(r);
      for (double v : J) fin = fin && std::isfinite(v);
      if (!fin) continue;
      const double sq = r * r;
      const double wc = w[i] * pnp::loss_weight(sq, loss, scale);
      cost += w[i] * pnp::loss_cost(sq, loss, scale);  // sum w rho(r^2): what LM accepts on
      sq_all += w[i] * sq;
      rig::accumulate<6>(J, wc, r, h, gg);
    }
    rig::unpack<6>(h, gg, H, g);
    if (ss) *ss = sq_all;
    return cost;
  }

  // generalized_ransac.h's LM (numpy _lm) from (R, t); false when the result is not finite
  bool lm(M3& R, V3& t, const double* w, int loss, double scale, int iters) const {
    double f = 1.0;
    const auto eval = [&](const M3& Rk, const V3& tk, double, double* H, double* g) {
      return evaluate(Rk, tk, w, loss, scale, H, g);
    };
    return rig::lm_pose<6>(R, t, f, iters, eval);
  }

 private:
  std::int64_t n_ = 0;
  double tau2_ = 1.0, widen_ = 5.0;
  std::vector<V3> u1_, u2_, d1_, d2_, c1_, c2_;
  std::vector<M3> A1_, A2_;
  std::vector<double> s_;
  std::vector<std::uint8_t> valid_;
  std::vector<std::int64_t> order_, start_, count_;
  std::vector<double> cum_;
  mutable std::int64_t current_t_ = -1;
  mutable bool record_ = false;
  mutable std::int64_t record_limit_ = 0;  // hypotheses t >= it are not recorded
  mutable std::vector<Seen> seen_;
  mutable std::size_t scored_ = 0;   // seen_[0, scored_) carry score's value
  std::int64_t n_invalid_ = 0;
  struct PairGeom {
    M3 A1;
    V3 c1;
    M3 A2;
    V3 c2;
  };
  std::vector<V3> x1n_, x2n_;        // z = 1 normalised points (0 where invalid)
  std::vector<std::int32_t> pix_;    // the match's index into pairs_
  std::vector<PairGeom> pairs_;
  mutable std::vector<M3> E_;        // per pair: E_c = [t_c]x R_c of the composed model

  // E_c = [t_c]x R_c per camera pair, R_c = A_j R A_i~, t_c = A_j (R c_i + t - c_j): then
  // e = x2^T E_c x1, l2 = E_c x1 and |P l1| = |P (E_c^T x2)| (the rows of residual)
  void compose(const Model& m) const {
    for (std::size_t q = 0; q < pairs_.size(); ++q) {
      const PairGeom& g = pairs_[q];
      M3 Rc = pnp::mul(g.A2, pnp::mul(m.R, M3{{g.A1.m[0], g.A1.m[3], g.A1.m[6], g.A1.m[1], g.A1.m[4], g.A1.m[7],
                                               g.A1.m[2], g.A1.m[5], g.A1.m[8]}}));
      const V3 tc = pnp::mul(g.A2, pnp::mul(m.R, g.c1) + m.t - g.c2);
      M3& E = E_[q];
      for (int c = 0; c < 3; ++c) {
        const V3 col{Rc.m[c], Rc.m[3 + c], Rc.m[6 + c]};
        const V3 ec = pnp::cross(tc, col);
        E.m[c] = ec.x;
        E.m[3 + c] = ec.y;
        E.m[6 + c] = ec.z;
      }
    }
  }

  // squared pixel Sampson error of a valid match i under the composed model (inf where
  // not finite)
  double fast_r2(std::int64_t i) const {
    const double* E = E_[std::size_t(pix_[i])].m;
    const V3 a = x1n_[i], b = x2n_[i];
    const double l0 = E[0] * a.x + E[1] * a.y + E[2] * a.z;
    const double l1 = E[3] * a.x + E[4] * a.y + E[5] * a.z;
    const double l2 = E[6] * a.x + E[7] * a.y + E[8] * a.z;
    const double m0 = E[0] * b.x + E[3] * b.y + E[6] * b.z;
    const double m1 = E[1] * b.x + E[4] * b.y + E[7] * b.z;
    const double e = b.x * l0 + b.y * l1 + b.z * l2;
    const double D = l0 * l0 + l1 * l1 + m0 * m0 + m1 * m1;
    const double s = s_[i];
    const double r2 = s * s * e * e / D;
    return std::isfinite(r2) ? r2 : INFINITY;
  }

  // r (and, with J, dr / d(d theta, d t)) of view 1 of match i against view 2 of match p
  // (numpy _sampson)
  double residual(const M3& R, const V3& t, std::int64_t i, std::int64_t p, double* J) const {
    const V3 u1 = u1_[i], u2 = u2_[p];
    const M3& A1 = A1_[i];
    const M3& A2 = A2_[p];
    const V3 pc = pnp::mul(R, c1_[i]);
    const V3 v = pnp::mul(R, u1);
    const V3 b = pc + t - c2_[p];
    const V3 nn = pnp::cross(b, v);
    const V3 mm = pnp::cross(u2, b);
    const V3 Rtm = pnp::mul_t(R, mm);
    const double l1[2] = {A1.m[0] * Rtm.x + A1.m[1] * Rtm.y + A1.m[2] * Rtm.z,
                          A1.m[3] * Rtm.x + A1.m[4] * Rtm.y + A1.m[5] * Rtm.z};
    const double l2[2] = {A2.m[0] * nn.x + A2.m[1] * nn.y + A2.m[2] * nn.z,
                          A2.m[3] * nn.x + A2.m[4] * nn.y + A2.m[5] * nn.z};
    const double e = pnp::dot(u2, nn);
    const double D = l1[0] * l1[0] + l1[1] * l1[1] + l2[0] * l2[0] + l2[1] * l2[1];
    const double sq = std::sqrt(D);
    const double s = s_[i];
    const double r = s * e / sq;
    if (!J) return r;
    for (int k = 0; k < 6; ++k) {
      V3 dRtm, dn;
      if (k < 3) {
        const V3 w{k == 0 ? 1.0 : 0.0, k == 1 ? 1.0 : 0.0, k == 2 ? 1.0 : 0.0};
        const V3 db = pnp::cross(w, pc);
        const V3 dv = pnp::cross(w, v);
        dRtm = pnp::mul_t(R, pnp::cross(u2, db) - pnp::cross(w, mm));
        dn = pnp::cross(db, v) + pnp::cross(b, dv);
      } else {
        const V3 db{k == 3 ? 1.0 : 0.0, k == 4 ? 1.0 : 0.0, k == 5 ? 1.0 : 0.0};
        dRtm = pnp::mul_t(R, pnp::cross(u2, db));
        dn = pnp::cross(db, v);
      }
      const double de = pnp::dot(u2, dn);
      const double dl1[2] = {A1.m[0] * dRtm.x + A1.m[1] * dRtm.y + A1.m[2] * dRtm.z,
                             A1.m[3] * dRtm.x + A1.m[4] * dRtm.y + A1.m[5] * dRtm.z};
      const double dl2[2] = {A2.m[0] * dn.x + A2.m[1] * dn.y + A2.m[2] * dn.z,
                             A2.m[3] * dn.x + A2.m[4] * dn.y + A2.m[5] * dn.z};
      const double dD = 2.0 * (l1[0] * dl1[0] + l1[1] * dl1[1] + l2[0] * dl2[0] + l2[1] * dl2[1]);
      J[k] = s * (de / sq - 0.5 * e * dD / (sq * D));
    }
    return r;
  }
};

using Result = rig::Result;  // the rig estimate's fields (generalized_ransac.h)

// max distance of the points from their mean (numpy _spread); mask null: all
inline double spread(const std::vector<V3>& c, const std::uint8_t* mask) {
  double m[3] = {0, 0, 0};
  std::int64_t k = 0;
  for (std::size_t i = 0; i < c.size(); ++i)
    if (!mask || mask[i]) {
      m[0] += c[i].x; m[1] += c[i].y; m[2] += c[i].z;
      ++k;
    }
  if (!k) return 0.0;
  for (double& v : m) v /= double(k);
  double best = 0.0;
  for (std::size_t i = 0; i < c.size(); ++i)
    if (!mask || mask[i]) {
      const double dx = c[i].x - m[0], dy = c[i].y - m[1], dz = c[i].z - m[2];
      best = std::max(best, std::sqrt(dx * dx + dy * dy + dz * dz));
    }
  return best;
}


inline std::int64_t select(const Estimator& est, const Model& m, double tau2, std::uint8_t* inl) {
  std::vector<double> r2(std::size_t(est.size()));
  est.residuals(m, r2.data());
  std::int64_t k = 0;
  for (std::int64_t i = 0; i < est.size(); ++i) {
    inl[i] = est.valid(i) && r2[std::size_t(i)] <= tau2;
    k += inl[i];
  }
  return k;
}

inline bool finite_model(const Model& m) {
  bool fin = std::isfinite(m.t.x) && std::isfinite(m.t.y) && std::isfinite(m.t.z);
  for (double v : m.R.m) fin = fin && std::isfinite(v);
  return fin;
}

// estimate_generalized_relative_pose for one problem (after the Python structural checks):
// x1, x2 (N, 2) pixels, ci1, ci2 (N) camera indices (in range), rigs as RigData.
// weights_out (N), inliers_out (N).
inline Result estimate(const double* x1, const std::int64_t* ci1, const double* x2, const std::int64_t* ci2,
                       std::int64_t n, const RigData& r1, const RigData& r2, const Settings& S, double* weights_out,
                       std::uint8_t* inliers_out) {
  Result out;
  rig::clear_outputs(n, weights_out, inliers_out);
  const double tau = S.ransac.threshold, tau2 = tau * tau;
  Model m0;  // identity
  std::vector<std::uint8_t> inl(std::size_t(std::max<std::int64_t>(n, 1)), 0);
  auto fail = [&](std::int32_t st, const Model& m, bool with_inliers) {
    out.status = st;
    out.rot = rig::positive_w(pnp::matrix_to_rotor(m.R));
    out.t = V3{0, 0, 0};
    out.rmse = INFINITY;
    std::int64_t k = 0;
    for (std::int64_t i = 0; i < n; ++i) {
      const bool in = with_inliers && inl[i];
      inliers_out[i] = in;
      weights_out[i] = in ? 1.0 : 0.0;
      k += in;
    }
    out.num_inliers = k;
    for (double& v : out.cov) v = 0.0;
    return out;
  };
  if (n < kSample) return fail(INSUFFICIENT_WEIGHT, m0, false);
  Estimator est;
  if (!est.load(x1, ci1, x2, ci2, n, r1, r2, tau, S.tune.lo_widen)) return fail(DEGENERATE, m0, false);
  {
    double cmax = 1.0;
    for (std::int64_t i = 0; i < n; ++i)
      for (const V3& c : {est.c1()[i], est.c2()[i]})
        cmax = std::max({cmax, std::fabs(c.x), std::fabs(c.y), std::fabs(c.z)});
    const double span = spread(est.c1(), nullptr) + spread(est.c2(), nullptr);
    if (span <= S.tune.central_tol * cmax) return fail(DEGENERATE, m0, false);
  }
  est.set_recording(true, S.tune.multistart_samples);
  const ransac::Report rep = ransac::run(est, S.ransac, 0, m0, inl.data());
  est.set_recording(false);
  const std::int32_t rst = rig::take_report(rep, out);
  if (!rep.have_model || !rep.success) return fail(rst != OK ? rst : TOO_FEW_INLIERS, Model{}, true);

  // LO from the best raw hypotheses among RANSAC's samples (numpy _multistart): the
  // multistart_top lowest MSAC costs among the candidates of its first
  // min(num_iterations, multistart_samples) samples (stable order), each refit (10 steps),
  // the lowest refit kept if it lowers the MSAC cost of RANSAC's model
  {
    est.set_recording(false);
    const std::int64_t h = std::min<std::int64_t>(S.tune.multistart_samples, rep.num_iterations);
    const std::size_t top = std::size_t(std::max(S.tune.multistart_top, 0));
    std::vector<std::pair<double, std::size_t>> best;  // (cost, position), sorted, at most top
    const auto& seen = est.seen();
    // msac = the valid matches' cost + tau^2 a non-finite match: a candidate whose recorded
    // lower bound already exceeds bound (with a margin far above rounding) is not rescored
    const double invalid_cost = double(est.num_invalid()) * tau2;
    for (std::size_t q = 0; q < seen.size() && top > 0; ++q) {
      if (seen[q].t >= h) continue;
      const double bound = best.size() < top ? INFINITY : best.back().first;
      if (seen[q].lower + invalid_cost > bound * (1.0 + 1e-9)) continue;
      const double c = est.msac(seen[q].m, tau2, bound);
      if (!(c < bound)) continue;
      const auto pos = std::upper_bound(best.begin(), best.end(), std::make_pair(c, q),
                                        [](const auto& a, const auto& b) { return a.first < b.first; });
      best.insert(pos, std::make_pair(c, q));
      if (best.size() > top) best.pop_back();
    }
    double bc = INFINITY;
    Model bm;
    for (const auto& [c0, q] : best) {
      Model m = seen[q].m;
      if (!est.truncated_fit(m, 10)) continue;
      const double c = est.msac(m, tau2);
      if (c < bc) {
        bc = c;
        bm = m;
      }
    }
    if (bc < est.msac(m0, tau2)) m0 = bm;
  }
  std::int64_t k = select(est, m0, tau2, inl.data());
  if (S.refine && S.max_iterations > 0) {
    Model mw = m0;
    if (est.truncated_fit(mw, 25)) {
      std::vector<std::uint8_t> iw(n);
      const std::int64_t kw = select(est, mw, tau2, iw.data());
      if (kw >= kSample) {
        m0 = mw;
        inl.swap(iw);
        k = kw;
      }
    }
    std::vector<double> w(n);
    std::vector<std::uint8_t> nw(n);
    for (int round = 0; round < S.tune.final_rounds; ++round) {
      for (std::int64_t i = 0; i < n; ++i) w[i] = inl[i] ? 1.0 : 0.0;
      Model mn = m0;
      if (!est.lm(mn.R, mn.t, w.data(), S.loss, S.loss_scale, S.max_iterations)) break;
      const std::int64_t kn = select(est, mn, tau2, nw.data());
      if (kn < kSample) break;
      const bool same = std::equal(nw.begin(), nw.end(), inl.begin());
      m0 = mn;
      inl.swap(nw);
      k = kn;
      if (same) break;
    }
  }

  // the result at m0 (numpy _result)
  if (k < kSample) return fail(TOO_FEW_INLIERS, m0, true);
  std::vector<double> w(n);
  for (std::int64_t i = 0; i < n; ++i) w[i] = inl[i] ? 1.0 : 0.0;
  double H[36], g[6], ss = 0.0;
  est.evaluate(m0.R, m0.t, w.data(), pnp::L2, 1.0, H, g, &ss);
  double cov[36];
  // sigma^2 = ss / (k - 6): rig::covariance's 2 k' - 6 with k' = k / 2
  rig::covariance(H, 6, ss * 2.0 * (double(k) - 3.0) / std::max(double(k) - 6.0, 1e-300), k, cov);
  if (k <= 6)
    for (double& v : cov) v = 0.0;
  const double rmse = std::sqrt(ss / double(k));
  const double span = spread(est.c1(), inl.data()) + spread(est.c2(), inl.data());
  const double L = std::sqrt(pnp::dot(m0.t, m0.t)) + span;
  double Hs[36];
  bool hfin = true;
  for (int a = 0; a < 6; ++a)
    for (int b = 0; b < 6; ++b) {
      Hs[6 * a + b] = H[6 * a + b] * (a < 3 ? 1.0 : L) * (b < 3 ? 1.0 : L);
      hfin = hfin && std::isfinite(Hs[6 * a + b]);
    }
  double cond = INFINITY;
  if (hfin) {
    double lam[6], V[36];
    rig::sym_eig(Hs, 6, lam, V);
    double lmax = 0.0, lmin = INFINITY;
    for (double l : lam) {
      lmax = std::max(lmax, std::fabs(l));
      lmin = std::min(lmin, std::fabs(l));
    }
    cond = lmin > 0 ? lmax / lmin : INFINITY;
  }
  double sd;
  {
    double C3[9], lam[3], V[9];
    for (int a = 0; a < 3; ++a)
      for (int b = 0; b < 3; ++b) C3[3 * a + b] = cov[6 * (a + 3) + b + 3];
    rig::sym_eig(C3, 3, lam, V);
    sd = std::sqrt(std::max(std::max({lam[0], lam[1], lam[2]}), 0.0));
  }
  const bool scale_free = span <= S.tune.central_tol * std::max(L, 1e-300) || !std::isfinite(cond) ||
                          cond > S.tune.max_condition || sd > S.tune.max_scale_std * L;
  if (scale_free) return fail(DEGENERATE, m0, true);
  if (!finite_model(m0) || !std::isfinite(rmse)) return fail(NON_FINITE, Model{}, true);
  out.status = OK;
  out.rot = rig::positive_w(pnp::matrix_to_rotor(m0.R));
  out.t = m0.t;
  out.rmse = rmse;
  out.num_inliers = k;
  for (int q = 0; q < 36; ++q) out.cov[q] = cov[q];
  for (std::int64_t i = 0; i < n; ++i) {
    inliers_out[i] = inl[i];
    weights_out[i] = inl[i] ? 1.0 : 0.0;
  }
  return out;
}

}  // namespace genrel
}  // namespace gv
