// Non-minimal absolute pose for N >= 3 (gavision/absolute_pose.py estimate_absolute_pose
// with method "p3p", and gavision/solvers/pnp.py p3p_hypotheses), one problem at a time.
//
// Initialisation: the relaxed P3P solver (p3p.h) on every triplet (N <= 6) or on two
// spread triplets (a large triangle of the world points and one of the bearings, found
// among up to 32 evenly spread points), every candidate scored on up to 16 evenly spread
// points by the weighted angular cost
//     sum_i w_i sin^2 angle(y_i, R X_i R~ + t)     (behind the camera: 1 + cos^2),
// also for the mirrored points -X (pixels cannot tell a point from its mirror through the
// camera centre: a much better fit of -X means the scene is behind the camera). Problems
// whose spread triplets gave no candidate are re-solved with every triplet of 8 spread
// points. Then Levenberg-Marquardt (pnp_lm.h). N = 3: the exact P3P, ambiguity reported.
#pragma once
#include <algorithm>
#include <array>
#include <cmath>
#include <cstdint>
#include <vector>

#include "gavision/camera_model.h"
#include "gavision/common.h"
#include "gavision/p3p.h"
#include "gavision/pnp_lm.h"
#include "gavision/pnp_math.h"

namespace gv {
namespace pnp {

// Evenly spread indices (at most m of n) as solvers/pnp.py _subsample, into `out` (its
// capacity reused across problems); empty = all. The indices are non-decreasing in k, so
// removing repeats keeps them sorted.
inline void subsample(std::int64_t n, std::int64_t m, std::vector<std::int64_t>& out) {
  out.clear();
  if (n <= m) return;
  for (std::int64_t k = 0; k < m; ++k) {
    // Python round() of the correctly rounded quotient: ties to even (nearbyint)
    const double q = static_cast<double>(k * (n - 1)) / static_cast<double>(m - 1);
    const auto i = static_cast<std::int64_t>(std::nearbyint(q));
    if (out.empty() || out.back() != i) out.push_back(i);
  }
}
inline std::vector<std::int64_t> subsample(std::int64_t n, std::int64_t m) {
  std::vector<std::int64_t> out;
  subsample(n, m, out);
  return out;
}

// Index buffers of the hypothesis search, reused across the problems of a thread.
struct SearchScratch {
  std::vector<std::int64_t> sub, s16;
  std::vector<std::array<std::int64_t, 3>> trip;
  std::vector<uint8_t> usable;
};
inline SearchScratch& search_scratch() {
  thread_local SearchScratch s;
  return s;
}

// Problem data, points interleaved as given (y may be null until unprojected).
struct PnPData {
  const double* u;  // (N, 2)
  const double* X;  // (N, 3)
  const double* w;  // (N)
  const double* y;  // (N, 3) unit bearings
  std::int64_t n;
};

// The scoring points (at most kScore, evenly spread), component-major and zero-padded to
// kScore (padding has weight 0), with their centroid.
constexpr int kScore = 16;
struct Scoring {
  int n = 0;
  double y0[kScore] = {0}, y1[kScore] = {0}, y2[kScore] = {0};
  double X0[kScore] = {0}, X1[kScore] = {0}, X2[kScore] = {0}, w[kScore] = {0};
  V3 c{0, 0, 0};  // mean of X over the n points
  void add(const double* y, const double* X, double wi) {
    y0[n] = y[0]; y1[n] = y[1]; y2[n] = y[2];
    X0[n] = X[0]; X1[n] = X[1]; X2[n] = X[2];
    w[n] = wi;
    ++n;
  }
  void finish() {
    V3 s{0, 0, 0};
    for (int i = 0; i < n; ++i) s = s + V3{X0[i], X1[i], X2[i]};
    c = div(s, static_cast<double>(n));
  }
};

// sum_i w_i (1 - cos|cos| angle(y_i, R (sign X_i) R~ + t)) over the scoring points, in
// kLanes-wide lanes (the points' terms are independent; the lane sums are added last).
inline double angular_cost(Rot4 rot, V3 t, const Scoring& S, double sign, double tiny) {
  const M3 M = rotor_to_matrix(rot);
  const V3 c = sign * S.c;
  const V3 tp = t + mul(M, c);
  const V3 mt = mul_t(M, tp);
  const double tt = dot(tp, tp);
  const double* m = M.m;
  double acc[kLanes] = {0};
  for (int i0 = 0; i0 < kScore; i0 += kLanes) {
    for (int l = 0; l < kLanes; ++l) {
      const int i = i0 + l;
      const double a = sign * S.X0[i] - c.x, b = sign * S.X1[i] - c.y, d = sign * S.X2[i] - c.z;
      const double mx = m[0] * a + m[1] * b + m[2] * d;
      const double my = m[3] * a + m[4] * b + m[5] * d;
      const double mz = m[6] * a + m[7] * b + m[8] * d;
      const double along = (S.y0[i] * mx + S.y1[i] * my + S.y2[i] * mz) + (tp.x * S.y0[i] + tp.y * S.y1[i] + tp.z * S.y2[i]);
      const double n2 = (2.0 * (mt.x * a + mt.y * b + mt.z * d) + tt) + (a * a + b * b + d * d);
      const double err = 1.0 - along * std::fabs(along) / std::max(n2, tiny);
      acc[l] += err * S.w[i];
    }
  }
  return (acc[0] + acc[1]) + (acc[2] + acc[3]);
}

struct Hypothesis {
  Rot4 rot{1, 0, 0, 0};
  V3 t{0, 0, 0};
  bool valid = false;
  double cost = 0.0;
};

// Best candidate of relaxed P3P over triplets; sign -1 scores (and, without the mirror
// trick, solves) the mirrored points. With `both`, out[0] is X and out[1] is -X from one
// solve per triplet.
inline void best_candidate(const std::vector<std::array<std::int64_t, 3>>& trip,
                           const std::vector<uint8_t>& usable, const PnPData& D, const Scoring& S,
                           bool both, double solve_sign, bool f32, Hypothesis out[2]) {
  const double tiny = f32 ? 1e-20 : 1e-30;
  double best[2] = {INFINITY, INFINITY};
  bool any = false;
  bool first_set = false;
  for (std::size_t T = 0; T < trip.size(); ++T) {
    double yy[9], XX[9];
    for (int k = 0; k < 3; ++k) {
      const std::int64_t i = trip[T][k];
      for (int c = 0; c < 3; ++c) {
        yy[3 * k + c] = D.y[3 * i + c];
        XX[3 * k + c] = solve_sign * D.X[3 * i + c];
      }
    }
    P3PResult r;
    p3p_solve(yy, XX, true, both, f32, r);
    for (int s = 0; s < 4; ++s) {
      const bool val = r.valid[s] && (usable.empty() || usable[T]);
      if (!first_set) {  // argmin over all-inf picks the first candidate
        out[0].rot = r.rot[s]; out[0].t = r.tr[s];
        if (both) { out[1].rot = r.rot_m[s]; out[1].t = r.tr_m[s]; }
        first_set = true;
      }
      if (!val) continue;
      any = true;
      for (int m = 0; m < (both ? 2 : 1); ++m) {
        const Rot4 ro = m == 0 ? r.rot[s] : r.rot_m[s];
        const V3 tr = m == 0 ? r.tr[s] : r.tr_m[s];
        double c = angular_cost(ro, tr, S, m == 0 ? solve_sign : -1.0, tiny);
        if (!std::isfinite(c)) continue;
        if (c < best[m]) {
          best[m] = c;
          out[m].rot = ro;
          out[m].t = tr;
        }
      }
    }
  }
  for (int m = 0; m < (both ? 2 : 1); ++m) {
    out[m].valid = any;
    out[m].cost = any ? best[m] : 0.0;
  }
}

// p3p_hypotheses(..., mirror=True) for one problem: out[0] for X, out[1] for -X.
inline void p3p_hypotheses(const PnPData& D, bool f32, Hypothesis out[2]) {
  const std::int64_t n = D.n;
  SearchScratch& ss = search_scratch();
  std::vector<std::array<std::int64_t, 3>>& trip = ss.trip;
  std::vector<uint8_t>& usable = ss.usable;
  trip.clear();
  usable.clear();
  if (n <= 6) {
    for (std::int64_t a = 0; a < n; ++a)
      for (std::int64_t b = a + 1; b < n; ++b)
        for (std::int64_t c = b + 1; c < n; ++c) {
          trip.push_back({a, b, c});
          usable.push_back(D.w[a] > 0 && D.w[b] > 0 && D.w[c] > 0);
        }
  } else {
    std::vector<std::int64_t>& sub = ss.sub;
    subsample(n, 32, sub);
    if (!sub.empty()) {
      int cnt = 0;
      for (auto i : sub) cnt += D.w[i] > 0;
      if (cnt < 3) sub.clear();
    }
    if (sub.empty())
      for (std::int64_t i = 0; i < n; ++i) sub.push_back(i);
    for (int which = 0; which < 2; ++which) {
      const double* P = which == 0 ? D.X : D.y;
      auto pt = [&](std::int64_t j) {
        const std::int64_t i = sub[j];
        return V3{P[3 * i], P[3 * i + 1], P[3 * i + 2]};
      };
      const std::int64_t m = static_cast<std::int64_t>(sub.size());
      double ws = 0.0;
      V3 c{0, 0, 0};
      for (std::int64_t j = 0; j < m; ++j) {
        const double a = D.w[sub[j]] > 0 ? 1.0 : 0.0;
        c = c + a * pt(j);
        ws += a;
      }
      c = div(c, std::max(ws, 1.0));
      auto argmax = [&](auto score) {
        std::int64_t best = 0;
        double bv = -INFINITY;
        for (std::int64_t j = 0; j < m; ++j) {
          const double s = D.w[sub[j]] > 0 ? score(j) : -1.0;
          if (s > bv) { bv = s; best = j; }
        }
        return best;
      };
      auto sq3 = [](V3 d) { return d.x * d.x + d.y * d.y + d.z * d.z; };
      const std::int64_t i0 = argmax([&](std::int64_t j) { return sq3(pt(j) - c); });
      const V3 p0 = pt(i0);
      const std::int64_t i1 = argmax([&](std::int64_t j) { return sq3(pt(j) - p0); });
      const V3 e = pt(i1) - p0;
      const std::int64_t i2 = argmax([&](std::int64_t j) { return sq3(cross(pt(j) - p0, e)); });
      trip.push_back({sub[i0], sub[i1], sub[i2]});
    }
  }
  Scoring S;
  {
    std::vector<std::int64_t>& s16 = ss.s16;
    subsample(n, kScore, s16);
    if (s16.empty())
      for (std::int64_t i = 0; i < n; ++i) s16.push_back(i);
    for (auto i : s16) S.add(D.y + 3 * i, D.X + 3 * i, D.w[i]);
    S.finish();
  }
  best_candidate(trip, usable, D, S, true, 1.0, f32, out);
  if (n > 6 && !(out[0].valid && out[1].valid)) {
    std::vector<std::int64_t> pts = subsample(n, 8);
    if (pts.empty())
      for (std::int64_t i = 0; i < n; ++i) pts.push_back(i);
    std::vector<std::array<std::int64_t, 3>> t8;
    std::vector<uint8_t> u8;
    const std::size_t m = pts.size();
    for (std::size_t a = 0; a < m; ++a)
      for (std::size_t b = a + 1; b < m; ++b)
        for (std::size_t c = b + 1; c < m; ++c) {
          t8.push_back({pts[a], pts[b], pts[c]});
          u8.push_back(D.w[pts[a]] > 0 && D.w[pts[b]] > 0 && D.w[pts[c]] > 0);
        }
    for (int sgn = 0; sgn < 2; ++sgn) {
      if (out[sgn].valid) continue;
      Hypothesis h[2];
      best_candidate(t8, u8, D, S, false, sgn == 0 ? 1.0 : -1.0, f32, h);
      out[sgn] = h[0];
    }
  }
}

// absolute_pose._collinear: weighted covariance of rank <= 1. Two passes over the
// component-major view (the weighted centroid, then the six distinct entries of
// sum_i w_i d_i d_i^T) in kLanes-wide lanes (both loops vectorise).
inline bool collinear(const PnPView& V, bool f32) {
  const std::int64_t n = V.n;
  const double *X0 = V.X0, *X1 = V.X1, *X2 = V.X2, *W = V.w;
  double s[4][kLanes] = {};  // w, w x, w y, w z
  auto first = [&](std::int64_t i, int l) {
    const double w = W[i];
    s[0][l] += w;
    s[1][l] += w * X0[i];
    s[2][l] += w * X1[i];
    s[3][l] += w * X2[i];
  };
  std::int64_t i0 = 0;
  for (; i0 + kLanes <= n; i0 += kLanes)
    for (int l = 0; l < kLanes; ++l) first(i0 + l, l);
  for (std::int64_t i = i0; i < n; ++i) first(i, 0);
  double t[4];
  for (int k = 0; k < 4; ++k) t[k] = (s[k][0] + s[k][1]) + (s[k][2] + s[k][3]);
  const double ws = t[0] > 0 ? t[0] : 1.0;
  const double cx = t[1] / ws, cy = t[2] / ws, cz = t[3] / ws;
  double q[6][kLanes] = {};  // xx, xy, xz, yy, yz, zz
  auto second = [&](std::int64_t i, int l) {
    const double w = W[i];
    const double dx = X0[i] - cx, dy = X1[i] - cy, dz = X2[i] - cz;
    const double wx = w * dx, wy = w * dy, wz = w * dz;
    q[0][l] += wx * dx; q[1][l] += wx * dy; q[2][l] += wx * dz;
    q[3][l] += wy * dy; q[4][l] += wy * dz; q[5][l] += wz * dz;
  };
  for (i0 = 0; i0 + kLanes <= n; i0 += kLanes)
    for (int l = 0; l < kLanes; ++l) second(i0 + l, l);
  for (std::int64_t i = i0; i < n; ++i) second(i, 0);
  double e[6];
  for (int k = 0; k < 6; ++k) e[k] = (q[k][0] + q[k][1]) + (q[k][2] + q[k][3]);
  const double C[9] = {e[0], e[1], e[2], e[1], e[3], e[4], e[2], e[4], e[5]};
  double lam[3];
  sym3_eigvals(C, lam);
  const double tol = f32 ? 1e-6 : 1e-12;
  return lam[1] <= tol * std::fabs(lam[2]);
}

// Scratch of one problem in component-major layout (reused across problems of a thread).
struct PnPScratch {
  std::vector<double> X0, X1, X2, cu0, cu1, w, y;
  std::vector<double> uin, Xin, win, wtmp;  // the problem's inputs in double (load_problem)
  std::vector<uint8_t> itmp;
  PnPView view(const CameraModel& cam, const double* u, const double* X, const double* w_in,
               std::int64_t n) {
    X0.resize(n); X1.resize(n); X2.resize(n); cu0.resize(n); cu1.resize(n); w.resize(n);
    double *x0 = X0.data(), *x1 = X1.data(), *x2 = X2.data(), *c0 = cu0.data(), *c1 = cu1.data();
    for (std::int64_t i = 0; i < n; ++i) {
      x0[i] = X[3 * i]; x1[i] = X[3 * i + 1]; x2[i] = X[3 * i + 2];
    }
    // the residual's constant term: (cx, cy) - u for a pinhole (0 - u is exactly -u)
    const double ox = cam.distorted ? 0.0 : cam.cx, oy = cam.distorted ? 0.0 : cam.cy;
    for (std::int64_t i = 0; i < n; ++i) {
      c0[i] = ox - u[2 * i]; c1[i] = oy - u[2 * i + 1];
    }
    if (w_in)
      std::copy(w_in, w_in + n, w.begin());
    else
      std::fill(w.begin(), w.end(), 1.0);
    return PnPView{X0.data(), X1.data(), X2.data(), cu0.data(), cu1.data(), w.data(), n};
  }
  // the view the last call of view() built
  PnPView last() const {
    return PnPView{X0.data(), X1.data(), X2.data(), cu0.data(), cu1.data(), w.data(),
                   static_cast<std::int64_t>(X0.size())};
  }
};

struct PoseOut {
  Rot4 rot{1, 0, 0, 0};
  V3 t{0, 0, 0};
  double rmse = 0.0;
  int32_t status = OK;
  std::int64_t iterations = 0;
  std::int64_t num_inliers = 0;
  double cov[36] = {0};  // pose_covariance, when asked for (zeros otherwise)
};

// Covariance (6x6, row-major) of the pose (rot, t) fitted to the view V, over (d theta, d t)
// with the rotation perturbed on the left, R <- exp(d theta) R (d theta a rotation vector,
// radians), and the translation in the view's world units: the formula of
// gavision.generalized.absolute_pose_covariance,
//     sigma^2 (J^T W J)^-1,   sigma^2 = sum_i W_i |r_i|^2 / (2 n - 6),
// J the pixel residuals' Jacobian, W_i = w_i rho'(|r_i|^2) the final IRLS weights of `loss`
// and n the number of points with W_i > 0. Zeros where undefined (2 n <= 6, J^T W J not
// positive definite or with a condition number of 1e14 or more).
inline void pose_covariance(const CameraModel& cam, const PnPView& V, Rot4 rot, V3 t, int loss, double scale,
                            double cov[36]) {
  for (int k = 0; k < 36; ++k) cov[k] = 0.0;
  const M3 M = rotor_to_matrix(rot);
  double H[36], g[6];
  lm_evaluate(cam, V, M, t, loss, scale, H, g);
  double ss = 0.0;
  std::int64_t cnt = 0;
  for (std::int64_t i = 0; i < V.n; ++i) {
    const V3 xc = mul(M, V3{V.X0[i], V.X1[i], V.X2[i]}) + t;
    double pu, pv;
    if (!cam.distorted) {
      const double iz = 1.0 / (xc.z + static_cast<double>(xc.z == 0));
      pu = (xc.x * iz) * cam.fx;
      pv = (xc.y * iz) * cam.fy;
    } else {
      cam.project(xc.x, xc.y, xc.z, pu, pv, nullptr);
    }
    const double ru = pu + V.cu0[i], rv = pv + V.cu1[i];
    const double sq = ru * ru + rv * rv;
    const double wf = V.w[i] * loss_weight(std::isfinite(sq) ? sq : 0.0, loss, scale);
    if (std::isfinite(sq)) ss += wf * sq;
    cnt += wf > 0;
  }
  const double dof = 2.0 * static_cast<double>(cnt) - 6.0;
  double inv[36];
  if (!(dof > 0) || !std::isfinite(ss) || !sym6_inverse(H, 1e14, inv)) return;
  const double s2 = ss / dof;
  for (int k = 0; k < 36; ++k) cov[k] = inv[k] * s2;
}

// The covariance of a pose solved in world units X / k, in the caller's units (t = k t').
inline void unscale_covariance(double cov[36], double k) {
  if (k == 1.0) return;
  for (int a = 0; a < 6; ++a)
    for (int b = 0; b < 6; ++b) cov[6 * a + b] *= (a >= 3 ? k : 1.0) * (b >= 3 ? k : 1.0);
}

// estimate_absolute_pose(method="p3p", refine) for one problem. y: bearings (N, 3) or null
// (then unprojected here). weights_out / inl_out: (N).
inline PoseOut estimate_pose(const CameraModel& cam, const double* u, const double* X, const double* w,
                             const double* y_in, std::int64_t n, bool refine, const LMSettings& lms,
                             bool f32, PnPScratch& scr, double* weights_out, uint8_t* inl_out) {
  PoseOut out;
  const PnPView V = scr.view(cam, u, X, w, n);
  const double* y = y_in;
  if (!y) {
    // bearings of the points p3p_hypotheses reads: all of them up to 32 points, else the
    // spread subsets of 32 (triplet search), 16 (scoring) and 8 (fallback triplets)
    scr.y.resize(3 * n);
    auto fill = [&](std::int64_t i) { cam.unproject(u[2 * i], u[2 * i + 1], &scr.y[3 * i]); };
    bool all = n <= 32;
    if (!all) {
      std::vector<std::int64_t>& idx = search_scratch().sub;
      subsample(n, 32, idx);
      int cnt = 0;
      for (auto i : idx) cnt += V.w[i] > 0;
      all = cnt < 3;  // p3p_hypotheses then searches all points
      if (!all) {
        for (auto i : idx) fill(i);
        for (std::int64_t m : {16, 8}) {
          subsample(n, m, idx);
          for (auto i : idx) fill(i);
        }
      }
    }
    if (all)
      for (std::int64_t i = 0; i < n; ++i) fill(i);
    y = scr.y.data();
  }
  PnPData D{u, X, V.w, y, n};
  std::int64_t n_active = 0;
  for (std::int64_t i = 0; i < n; ++i) n_active += V.w[i] > 0;
  const bool col = collinear(V, f32);
  int loss = lms.loss;
  double scale = lms.scale;
  if (n == 3) {
    P3PResult ex, rl;
    p3p_solve(y, X, false, false, f32, ex);
    int nval = 0;
    for (int s = 0; s < 4; ++s) nval += ex.valid[s];
    bool anyv[4];
    const P3PResult& src = nval == 0 ? (p3p_solve(y, X, true, false, f32, rl), rl) : ex;
    for (int s = 0; s < 4; ++s) anyv[s] = ex.valid[s] || (nval == 0 && rl.valid[s]);
    int best = 0;
    double bs = -INFINITY;
    bool any = false;
    for (int s = 0; s < 4; ++s) {
      const double sc = anyv[s] ? std::fabs(src.rot[s].w) : -1.0;
      any = any || anyv[s];
      if (sc > bs) { bs = sc; best = s; }
    }
    out.rot = src.rot[best];
    out.t = src.tr[best];
    int32_t st = nval == 1 ? OK : DEGENERATE;
    if (!any) st = BEHIND_CAMERA;
    if (col) st = DEGENERATE;
    if (n_active < 3) st = INSUFFICIENT_WEIGHT;
    out.status = pnp_finish(cam, V, out.rot, out.t, out.rmse, st, L2, 1.0, weights_out, inl_out,
                            out.num_inliers);
    return out;
  }
  Hypothesis h[2];
  p3p_hypotheses(D, f32, h);
  double wsum = 0.0;
  for (std::int64_t i = 0; i < n; ++i) wsum += V.w[i];
  const double floor = (f32 ? 1e-5 : 1e-10) * wsum;
  const bool mirrored = h[1].valid && (!h[0].valid || (h[1].cost < 0.25 * h[0].cost && h[0].cost > floor));
  int32_t st = (h[0].valid && !mirrored) ? OK : BEHIND_CAMERA;
  if (col) st = DEGENERATE;
  if (n_active < 4) st = INSUFFICIENT_WEIGHT;
  out.rot = h[0].rot;
  out.t = h[0].t;
  if (refine) {
    const bool ok = st == OK;
    M3 R = rotor_to_matrix(out.rot);
    LMOutcome o = lm_refine(cam, V, R, out.t, ok, lms);
    out.rot = matrix_to_rotor(R);
    out.iterations = o.iterations;
    if (ok && !o.converged) st = NO_CONVERGENCE;
  } else {
    loss = L2;
    scale = 1.0;
  }
  out.status = pnp_finish(cam, V, out.rot, out.t, out.rmse, st, loss, scale, weights_out, inl_out,
                          out.num_inliers);
  return out;
}

// refine_absolute_pose for one problem from (rot, t).
inline PoseOut refine_pose(const CameraModel& cam, const double* u, const double* X, const double* w,
                           std::int64_t n, Rot4 rot0, V3 t0, const LMSettings& lms, PnPScratch& scr,
                           double* weights_out, uint8_t* inl_out) {
  PoseOut out;
  const PnPView V = scr.view(cam, u, X, w, n);
  std::int64_t n_active = 0;
  for (std::int64_t i = 0; i < n; ++i) n_active += V.w[i] > 0;
  const bool enough = n_active >= 3;
  M3 R = rotor_to_matrix(normalize(rot0));
  V3 t = t0;
  LMOutcome o = lm_refine(cam, V, R, t, enough, lms);
  out.rot = matrix_to_rotor(R);
  out.t = t;
  out.iterations = o.iterations;
  int32_t st = o.converged ? OK : NO_CONVERGENCE;
  if (!enough) st = INSUFFICIENT_WEIGHT;
  out.status = pnp_finish(cam, V, out.rot, out.t, out.rmse, st, lms.loss, lms.scale, weights_out,
                          inl_out, out.num_inliers);
  return out;
}


// ---- the whole public call per problem: input pass, scale, solve, post-solve checks ----

// Flags of the input pass (the Python layer raises NonFiniteError naming the argument).
// (4: the RANSAC binding's quality; 8 / 16: a weight is NaN / inf, negative)
enum InputFlag : int { BAD_POINTS2D = 1, BAD_POINTS3D = 2, BAD_WEIGHTS = 8, NEGATIVE_WEIGHTS = 16 };

// The one pass over a problem's inputs: copies them into double scratch (uin (N, 2),
// Xin (N, 3), win (N), ones without weights), flags NaN / infinity, and returns max |X|.
template <class T>
inline int load_problem(const T* u, const T* X, const T* w, std::int64_t n, PnPScratch& s, double& mag) {
  s.uin.resize(2 * n);
  s.Xin.resize(3 * n);
  s.win.resize(n);
  // NaN / infinity found as v * 0 != 0, the magnitude as a max, in kLanes lanes (the
  // loops vectorise; the max does not depend on the order)
  double au[kLanes] = {}, ax[kLanes] = {}, mx[kLanes] = {};
  double* pu = s.uin.data();
  double* pX = s.Xin.data();
  const std::int64_t nu = 2 * n, nx = 3 * n;
  std::int64_t i = 0;
  for (; i + kLanes <= nu; i += kLanes)
    for (int l = 0; l < kLanes; ++l) {
      const double v = static_cast<double>(u[i + l]);
      pu[i + l] = v;
      au[l] += v * 0.0;
    }
  for (; i < nu; ++i) {
    const double v = static_cast<double>(u[i]);
    pu[i] = v;
    au[0] += v * 0.0;
  }
  for (i = 0; i + kLanes <= nx; i += kLanes)
    for (int l = 0; l < kLanes; ++l) {
      const double v = static_cast<double>(X[i + l]);
      pX[i + l] = v;
      ax[l] += v * 0.0;
      const double a = std::fabs(v);
      mx[l] = a > mx[l] ? a : mx[l];
    }
  for (; i < nx; ++i) {
    const double v = static_cast<double>(X[i]);
    pX[i] = v;
    ax[0] += v * 0.0;
    mx[0] = std::max(mx[0], std::fabs(v));
  }
  int wf = 0;  // the weights' check (validation.check_weights): finite and >= 0
  if (w) {
    for (std::int64_t j = 0; j < n; ++j) s.win[j] = static_cast<double>(w[j]);
    const int f = weight_flags(w, n);
    wf = (f & 1 ? BAD_WEIGHTS : 0) | (f & 2 ? NEGATIVE_WEIGHTS : 0);
  } else {
    std::fill(s.win.begin(), s.win.end(), 1.0);
  }
  const double m = std::max(std::max(mx[0], mx[1]), std::max(mx[2], mx[3]));
  const double au_s = (au[0] + au[1]) + (au[2] + au[3]), ax_s = (ax[0] + ax[1]) + (ax[2] + ax[3]);
  mag = m;
  return (au_s == 0.0 ? 0 : BAD_POINTS2D) | (ax_s == 0.0 ? 0 : BAD_POINTS3D) | wf;
}

// validation.scale_factors for one problem: the power of two k with X / k inside
// [lo, hi] in magnitude (1 when it already is, or when all X are 0). Exact division.
inline double pose_scale(double mag, double lo, double hi) {
  if (!(mag > hi) && !(mag < lo && mag > 0.0)) return 1.0;
  return std::ldexp(1.0, static_cast<int>(std::nearbyint(std::log2(mag))));
}

// validation.distinct_points: distinct world points among those of positive weight, up to 4.
inline int distinct_points(const double* X, const double* w, std::int64_t n) {
  const double* rep[4];
  int cnt = 0;
  for (std::int64_t i = 0; i < n && cnt < 4; ++i) {
    if (!(w[i] > 0)) continue;
    const double* p = X + 3 * i;
    bool fresh = true;
    for (int r = 0; r < cnt && fresh; ++r)
      fresh = !(p[0] == rep[r][0] && p[1] == rep[r][1] && p[2] == rep[r][2]);
    if (fresh) rep[cnt++] = p;
  }
  return cnt;
}

// absolute_pose._wider_search for one refined problem: P3P on every triplet of up to
// `points` spread points, the candidate of least weighted squared pixel error (each
// point's term clamped to `big`, non-finite ones counted as `big`) refined by LM; the new
// pose replaces `out` where it succeeds with less than half the rmse.
inline void wider_search(const CameraModel& cam, const double* u, const double* X, const double* w,
                         std::int64_t n, const LMSettings& lms, bool f32, std::int64_t points,
                         PnPScratch& scr, PoseOut& out, double* weights_out, uint8_t* inl_out) {
  std::vector<std::int64_t> pts = subsample(n, points);
  if (pts.empty())
    for (std::int64_t i = 0; i < n; ++i) pts.push_back(i);
  const std::size_t m = pts.size();
  std::vector<double> yb(3 * m);
  for (std::size_t j = 0; j < m; ++j) cam.unproject(u[2 * pts[j]], u[2 * pts[j] + 1], &yb[3 * j]);
  const PnPView V = scr.view(cam, u, X, w, n);
  const double big = f32 ? 1e30 : 1e300;
  auto pixel_cost = [&](Rot4 rot, V3 t) {
    const M3 M = rotor_to_matrix(rot);
    double c = 0.0;
    for (std::int64_t i = 0; i < n; ++i) {
      const V3 xc = mul(M, V3{X[3 * i], X[3 * i + 1], X[3 * i + 2]}) + t;
      double pu, pv;
      cam.project(xc.x, xc.y, xc.z, pu, pv, nullptr);
      const double du = pu - u[2 * i], dv = pv - u[2 * i + 1];
      double sq = du * du + dv * dv;
      sq = std::isfinite(sq) ? std::min(sq, big) : big;
      c += sq * w[i];
    }
    return c;
  };
  double best = INFINITY;
  bool have = false, ok0 = false;
  Rot4 R0 = out.rot;
  V3 t0 = out.t;
  for (std::size_t a = 0; a < m; ++a)
    for (std::size_t b = a + 1; b < m; ++b)
      for (std::size_t c = b + 1; c < m; ++c) {
        const std::size_t tri[3] = {a, b, c};
        double yy[9], XX[9];
        bool usable = true;
        for (int k = 0; k < 3; ++k) {
          const std::int64_t i = pts[tri[k]];
          usable = usable && w[i] > 0;
          for (int d = 0; d < 3; ++d) {
            yy[3 * k + d] = yb[3 * tri[k] + d];
            XX[3 * k + d] = X[3 * i + d];
          }
        }
        P3PResult r;
        p3p_solve(yy, XX, true, false, f32, r);
        for (int s = 0; s < 4; ++s) {
          Rot4 ro = r.rot[s];
          V3 tr = r.tr[s];
          if (!(std::isfinite(ro.w) && std::isfinite(ro.b1) && std::isfinite(ro.b2) && std::isfinite(ro.b3) &&
                std::isfinite(tr.x) && std::isfinite(tr.y) && std::isfinite(tr.z))) {
            ro = identity_rotor();
            tr = V3{0, 0, 0};
          }
          const bool val = r.valid[s] && usable;
          const double cost = val ? pixel_cost(ro, tr) : INFINITY;
          ok0 = ok0 || val;
          if (!have || cost < best) {  // argmin: the first of the least costs
            best = cost;
            R0 = ro;
            t0 = tr;
            have = true;
          }
        }
      }
  if (!ok0) {
    R0 = out.rot;
    t0 = out.t;
  }
  M3 R = rotor_to_matrix(normalize(R0));
  V3 t = t0;
  const LMOutcome o = lm_refine(cam, V, R, t, ok0, lms);
  Rot4 rot1 = matrix_to_rotor(R);
  double rmse1 = 0.0;
  std::int64_t ninl1 = 0;
  scr.wtmp.resize(n);
  scr.itmp.resize(n);
  const int32_t st1 = pnp_finish(cam, V, rot1, t, rmse1, o.converged ? OK : NO_CONVERGENCE, lms.loss,
                                 lms.scale, scr.wtmp.data(), scr.itmp.data(), ninl1);
  if (st1 == OK && rmse1 < 0.5 * out.rmse) {
    out.rot = rot1;
    out.t = t;
    out.rmse = rmse1;
    out.status = st1;
    out.iterations = o.iterations;
    out.num_inliers = ninl1;
    for (std::int64_t i = 0; i < n; ++i) {
      weights_out[i] = scr.wtmp[i];
      inl_out[i] = scr.itmp[i];
    }
  }
}

// Options of the public calls that are not LM settings.
struct CallSettings {
  double scale_lo = 1e-6, scale_hi = 1e6;  // tuning.POSE_SCALE_BOUNDS
  double retry_px = 8.0;                   // absolute_pose._RETRY_PX
  std::int64_t retry_points = 8;           // absolute_pose._RETRY_POINTS
};

// estimate_absolute_pose (method "p3p", no RANSAC) for one problem, the whole call: input
// pass, power-of-two rescaling, P3P + LM, fewer than 4 distinct points -> DEGENERATE, the
// wider search above `retry_px`, translation scaled back. `flags` gets the input flags
// (then nothing is solved).
template <class T>
inline PoseOut estimate_pose_call(const CameraModel& cam, const T* u, const T* X, const T* w, std::int64_t n,
                                  bool refine, const LMSettings& lms, const CallSettings& cs, bool f32,
                                  PnPScratch& scr, double* weights_out, uint8_t* inl_out, int& flags,
                                  bool want_cov = false) {
  double mag = 0.0;
  flags = load_problem(u, X, w, n, scr, mag);
  if (flags) {
    PoseOut bad;
    bad.status = NON_FINITE;
    bad.rmse = INFINITY;
    for (std::int64_t i = 0; i < n; ++i) { weights_out[i] = 0.0; inl_out[i] = 0; }
    return bad;
  }
  const double k = pose_scale(mag, cs.scale_lo, cs.scale_hi);
  if (k != 1.0)
    for (auto& v : scr.Xin) v /= k;
  const double *pu = scr.uin.data(), *pX = scr.Xin.data(), *pw = scr.win.data();
  PoseOut out = estimate_pose(cam, pu, pX, pw, nullptr, n, refine, lms, f32, scr, weights_out, inl_out);
  if (n > 3) {
    if (out.status == OK && distinct_points(pX, pw, n) < 4) out.status = DEGENERATE;
    if (refine && out.status == OK && out.rmse > cs.retry_px)
      wider_search(cam, pu, pX, pw, n, lms, f32, cs.retry_points, scr, out, weights_out, inl_out);
    if (want_cov && out.status == OK) {
      scr.view(cam, pu, pX, pw, n);  // (wider_search may have rebuilt it; same data)
      pose_covariance(cam, scr.last(), out.rot, out.t, refine ? lms.loss : L2, refine ? lms.scale : 1.0, out.cov);
      unscale_covariance(out.cov, k);
    }
  }
  out.t = k * out.t;
  return out;
}

// refine_absolute_pose for one problem, the whole call: input pass, rescaling (X / k,
// t0 / k), LM, collinear or fewer than 4 distinct points -> DEGENERATE (outranking all but
// INSUFFICIENT_WEIGHT and NON_FINITE), translation scaled back.
template <class T>
inline PoseOut refine_pose_call(const CameraModel& cam, const T* u, const T* X, const T* w, std::int64_t n,
                                Rot4 rot0, V3 t0, const LMSettings& lms, const CallSettings& cs, bool f32,
                                PnPScratch& scr, double* weights_out, uint8_t* inl_out, int& flags,
                                bool want_cov = false) {
  double mag = 0.0;
  flags = load_problem(u, X, w, n, scr, mag);
  if (flags) {
    PoseOut bad;
    bad.status = NON_FINITE;
    bad.rmse = INFINITY;
    for (std::int64_t i = 0; i < n; ++i) { weights_out[i] = 0.0; inl_out[i] = 0; }
    return bad;
  }
  const double k = pose_scale(mag, cs.scale_lo, cs.scale_hi);
  if (k != 1.0) {
    for (auto& v : scr.Xin) v /= k;
    t0 = V3{t0.x / k, t0.y / k, t0.z / k};
  }
  const double *pu = scr.uin.data(), *pX = scr.Xin.data(), *pw = scr.win.data();
  PoseOut out = refine_pose(cam, pu, pX, pw, n, rot0, t0, lms, scr, weights_out, inl_out);
  if (out.status != INSUFFICIENT_WEIGHT && out.status != NON_FINITE) {
    if (collinear(scr.last(), f32) || distinct_points(pX, pw, n) < 4) out.status = DEGENERATE;
  }
  if (want_cov && out.status == OK) {
    pose_covariance(cam, scr.last(), out.rot, out.t, lms.loss, lms.scale, out.cov);
    unscale_covariance(out.cov, k);
  }
  out.t = k * out.t;
  return out;
}

}  // namespace pnp
}  // namespace gv
