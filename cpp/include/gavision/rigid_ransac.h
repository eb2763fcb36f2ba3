// RANSAC / MSAC with local optimisation for 3D-3D rotation, rigid and similarity models:
// the Estimator of the one native loop (ransac.h) for the built-in RotationEstimator /
// RigidEstimator of gavision.robust.estimators, and the batch driver with their adapters'
// result fields (robust_estimate_rotation / robust_estimate_rigid).
//
// Equations. Residual r_i = |b_i - (s R a_i R~ + t)| (units of b); minimal solvers:
// rotation from two pairs by the reciprocal frame of (a_1, a_2, a_1 x a_2) (rigid.h,
// from_frames), rigid from three pairs (from_three_points), similarity the same after
// scaling src by sqrt(G_b / G_a) of the sample; LO and the final refinement are weighted
// least-squares refits on the inliers (rigid::fit: QCP, Umeyama's scale). Rotation has no
// final refinement (the Python RotationEstimator has none).
//
// Every problem runs on its own (ransac::run), so a problem's result does not depend on
// the batch it came in (nor on problem_offset chunkings beyond the sampler's problem
// index). The Python reference sizes its rounds by the number of unfinished problems of
// the batch; results agree with it to tolerance (the same inlier sets on well-posed
// problems, models to ~1e-9 after the common LO / final refits), not bit for bit.
// Not ported: the PROSAC sampler (the Python layer keeps the reference path for it).
#pragma once
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <limits>
#include <vector>

#include "gavision/common.h"
#include "gavision/ransac.h"
#include "gavision/rigid.h"
#include "gavision/rotor.h"

namespace gv {
namespace rigid_ransac {

// The loop's options (ransac.h; the binding builds them with ransac::make_options) and the
// estimator's own. min_inliers < 0: sample_size + 1 (tuning.MIN_INLIERS_BEYOND_SAMPLE).
struct Options : ransac::Options {
  int mode = rigid::RIGID;  // ROTATION, RIGID or SIMILARITY
  bool f32 = false;         // float32 tolerances in the refits
  int sample_size() const { return mode == rigid::ROTATION ? 2 : 3; }
};

struct Model {
  double q[4] = {1, 0, 0, 0};
  double t[3] = {0, 0, 0};
  double s = 1.0;
};

inline bool finite_model(const Model& m) {
  double acc = m.s * 0.0;
  for (double x : m.q) acc += x * 0.0;
  for (double x : m.t) acc += x * 0.0;
  return acc == 0.0;
}

// s R (rows of r) for the residual loops.
inline void scaled_matrix(const Model& m, double* r) {
  rotor::to_matrix(m.q, r, true);
  for (int k = 0; k < 9; ++k) r[k] *= m.s;
}

// The ransac.h Estimator of one problem: a, b (n, 3), w (n) or null.
template <class T, class W, int MODE>
struct Estimator {
  using Model = rigid_ransac::Model;
  static constexpr int kSampleSize = MODE == rigid::ROTATION ? 2 : 3;
  static constexpr int kMaxModels = 1;

  const T* a;
  const T* b;
  const W* w;
  std::int64_t n;
  bool f32;

  std::int64_t size() const { return n; }
  bool valid(std::int64_t i) const { return w ? w[i] > 0 : true; }
  double weight(std::int64_t i) const { return w ? double(w[i]) : 1.0; }

  // |b_j - (s R a_i + t)|^2, j = partner[i] (or i)
  void residuals_of(const Model& m, const std::int64_t* partner, double* out) const {
    double r[9];
    scaled_matrix(m, r);
    for (std::int64_t i = 0; i < n; ++i) {
      const std::int64_t j = partner ? partner[i] : i;
      const double x = double(a[3 * i]), y = double(a[3 * i + 1]), z = double(a[3 * i + 2]);
      const double e0 = double(b[3 * j]) - ((r[0] * x + r[1] * y + r[2] * z) + m.t[0]);
      const double e1 = double(b[3 * j + 1]) - ((r[3] * x + r[4] * y + r[5] * z) + m.t[1]);
      const double e2 = double(b[3 * j + 2]) - ((r[6] * x + r[7] * y + r[8] * z) + m.t[2]);
      out[i] = e0 * e0 + e1 * e1 + e2 * e2;
    }
  }
  void residuals(const Model& m, double* r2) const { residuals_of(m, nullptr, r2); }
  void residuals_paired(const Model& m, const std::int64_t* partner, double* r2) const {
    residuals_of(m, partner, r2);
  }

  // residuals and score of one model in one pass (the hypothesis loop's hot spot); stops
  // once the partial cost reaches bound (both costs only grow)
  double score(const Model& m, double tau2, bool msac, double bound, std::int64_t* count) const {
    double r[9];
    scaled_matrix(m, r);
    double cost = 0.0;
    std::int64_t cnt = 0;
    bool nan = false;
    const double t0 = m.t[0], t1 = m.t[1], t2 = m.t[2];
    constexpr std::int64_t kCheck = 256;
    for (std::int64_t lo = 0; lo < n; lo += kCheck) {
      const std::int64_t hi = std::min(n, lo + kCheck);
      for (std::int64_t i = lo; i < hi; ++i) {
        const double x = double(a[3 * i]), y = double(a[3 * i + 1]), z = double(a[3 * i + 2]);
        const double e0 = double(b[3 * i]) - ((r[0] * x + r[1] * y + r[2] * z) + t0);
        const double e1 = double(b[3 * i + 1]) - ((r[3] * x + r[4] * y + r[5] * z) + t1);
        const double e2 = double(b[3 * i + 2]) - ((r[6] * x + r[7] * y + r[8] * z) + t2);
        const double d = e0 * e0 + e1 * e1 + e2 * e2;
        const bool vp = w ? w[i] > 0 : true;
        cnt += (d <= tau2) & vp;
        if (msac) {
          const double c = std::min(d, tau2);  // NaN stays NaN
          cost += w ? c * double(w[i]) : c;
        } else {
          nan |= d != d;
          cost += (d <= tau2 && vp) ? 0.0 : (w ? double(w[i]) : 1.0);
        }
      }
      if (cost >= bound) break;  // cannot be strictly better any more
    }
    *count = cnt;
    return nan ? std::numeric_limits<double>::quiet_NaN() : cost;
  }

  // minimal solver: one candidate, or none for a degenerate sample
  int solve(const std::int64_t* idx, Model* out) const {
    Model& m = *out;
    if (MODE == rigid::ROTATION) {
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
      const rigid::FrameSolve r = rigid::from_frames(fa, fb, qcp::kEps64);
      for (int k = 0; k < 4; ++k) m.q[k] = r.q[k];
      m.t[0] = m.t[1] = m.t[2] = 0.0;
      m.s = 1.0;
      return r.valid ? 1 : 0;
    }
    double p[9], q[9];
    for (int k = 0; k < 3; ++k)
      for (int c = 0; c < 3; ++c) p[3 * k + c] = double(a[3 * idx[k] + c]), q[3 * k + c] = double(b[3 * idx[k] + c]);
    double kscale = 1.0;
    bool ok = true;
    if (MODE == rigid::SIMILARITY) {
      // sum over the sample of |p_k - mean|^2, summed per point first (as the reference)
      double gs = 0.0, gd = 0.0, cs[3], cd[3];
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
    return valid && ok ? 1 : 0;
  }

  // weighted least-squares refit on weights wt (n)
  bool refit(const double* wt, Model& m, double* cond = nullptr) const {
    const rigid::Fit f = rigid::fit(a, b, wt, n, MODE, f32, false);
    for (int k = 0; k < 4; ++k) m.q[k] = f.q[k];
    for (int k = 0; k < 3; ++k) m.t[k] = f.t[k];
    m.s = f.s;
    if (cond) *cond = f.cond;
    return true;
  }
  bool local_refit(const double* wt, Model& m) const { return refit(wt, m); }
  // RigidEstimator.refine = refit; RotationEstimator has no refine
  bool final_refit(const double* wt, Model& m) const {
    if (MODE == rigid::ROTATION) return false;
    Model c = m;
    refit(wt, c);
    if (!finite_model(c)) return false;
    m = c;
    return true;
  }
};

struct Output {
  Model model;  // the adapter's model: success ? best (canonical sign) : identity
  std::int64_t num_inliers = 0, num_iterations = 0, num_lo = 0;
  std::int32_t status = TOO_FEW_INLIERS;
  bool success = false;
  bool refined = false;  // the final refit on the inliers replaced the search's model
  double score = 0.0, chance_rate = 1.0, rmse = 0.0, conditioning = 0.0;
};

inline ransac::Options loop_options(const Options& o) {
  ransac::Options r = o;
  r.prosac = false;  // not ported (the Python layer keeps the reference path for it)
  r.final_refine = true;
  return r;
}

// One problem (index `problem`): the loop, then the adapter's fields (weights = w on the
// inliers; conditioning and rmse of the weighted fit on them; identity on failure).
template <class T, class W, int MODE>
Output run_one(const T* a, const T* b, const W* w, std::int64_t n, const Options& o, std::int64_t problem,
               bool* inl) {
  const Estimator<T, W, MODE> est{a, b, w, n, o.f32};
  Model model;
  std::vector<double> r2(std::size_t(n > 0 ? n : 1));
  const ransac::Report rep =
      ransac::run(est, loop_options(o), problem, model, reinterpret_cast<std::uint8_t*>(inl), nullptr, r2.data());
  Output out;
  ransac::copy_report(rep, out);
  std::vector<double> wl(std::size_t(n > 0 ? n : 1));
  for (std::int64_t i = 0; i < n; ++i) wl[std::size_t(i)] = inl[i] ? est.weight(i) : 0.0;
  out.conditioning = rigid::fit(a, b, wl.data(), n, MODE, o.f32, false).cond;
  Model res;
  if (out.success) {
    res = model;
    if (res.q[0] < 0)
      for (double& x : res.q) x = -x;
  } else {
    est.residuals(res, r2.data());  // the identity's residuals
  }
  out.model = res;
  double sw = 0.0, swr = 0.0;
  for (std::int64_t i = 0; i < n; ++i) {
    sw += wl[std::size_t(i)];
    if (wl[std::size_t(i)] > 0) swr += wl[std::size_t(i)] * r2[std::size_t(i)];
  }
  out.rmse = std::sqrt(swr / (sw > 0 ? sw : 1.0));
  return out;
}

// The batch driver: problem i's data from the row accessors, problems run by `par`
// (serially or on threads; each problem is independent, so threads never change results).
template <class T, class W, class Rows, class Par>
void run_batch(std::int64_t B, std::int64_t n, const Options& o, Rows rows, Par par, Output* outs,
               bool* inliers) {
  par(B, [&](std::int64_t lo, std::int64_t hi) {
    for (std::int64_t i = lo; i < hi; ++i) {
      bool* inl = inliers + i * n;
      if (o.mode == rigid::ROTATION)
        outs[i] = run_one<T, W, rigid::ROTATION>(rows.a(i), rows.b(i), rows.w(i), n, o, i, inl);
      else if (o.mode == rigid::SIMILARITY)
        outs[i] = run_one<T, W, rigid::SIMILARITY>(rows.a(i), rows.b(i), rows.w(i), n, o, i, inl);
      else
        outs[i] = run_one<T, W, rigid::RIGID>(rows.a(i), rows.b(i), rows.w(i), n, o, i, inl);
    }
  });
}

}  // namespace rigid_ransac
}  // namespace gv
