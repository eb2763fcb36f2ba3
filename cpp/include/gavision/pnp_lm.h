// Levenberg-Marquardt refinement of a cam_from_world pose on the pixel reprojection error,
// the rotor updated on its manifold: the algorithm of gavision/absolute_pose.py (_lm).
//
//   minimise  sum_i w_i rho(|pi(R X_i R~ + t) - u_i|^2)   over (R, t)
//
// Each step solves (H + lambda diag H + 1e-12 max diag H) delta = -g with the IRLS-weighted
// Gauss-Newton H = J^T W J, g = J^T W r; delta = (omega, dt), R <- exp(-I omega / 2) R,
// t <- t + dt. With x_r = R X R~, d x_cam / d omega = -[x_r]x, so a Jacobian row's omega
// part is x_r x (d r / d x_cam). lambda follows Nielsen's update ("Damping parameter in
// Marquardt's method", IMM-REP-1999-05): shrunk by max(1/3, 1 - (2 rho - 1)^3) on success,
// grown by nu (doubling) on failure. Stopping rules as the reference: predicted decrease
// below 1e-4 dec_tol of the cost, relative decrease below dec_tol, step below tol, or the
// quadratic-regime extrapolation pred^3 / pred_prev^2 below 1e-6 dec_tol of the cost.
// Each trial is evaluated in one pass over the points that gives its cost, J^T W r and
// J^T W J together (an accepted step costs one pass; the normal equations at the returned
// pose come out with it, LMOutcome::H, for the covariance). No allocation.
// Robust losses (gavision/losses.py): l2, huber, cauchy on the squared residual.
#pragma once
#include <algorithm>
#include <cmath>
#include <cstdint>

#include "gavision/camera_model.h"
#include "gavision/common.h"
#include "gavision/linalg.h"
#include "gavision/pnp_math.h"

namespace gv {
namespace pnp {

enum Loss : int { L2 = 0, HUBER = 1, CAUCHY = 2 };

inline double loss_cost(double sq, int loss, double c) {
  if (loss == L2) return sq;
  if (loss == HUBER) {
    const double r = std::sqrt(sq);
    return r <= c ? sq : 2.0 * c * r - c * c;
  }
  const double c2 = c * c;
  return c2 * std::log1p(sq / c2);
}
inline double loss_weight(double sq, int loss, double c) {
  if (loss == L2) return 1.0;
  if (loss == HUBER) {
    const double r = std::sqrt(sq);
    return r <= c ? 1.0 : c / (r > 0 ? r : 1.0);
  }
  return 1.0 / (1.0 + sq / (c * c));
}

// One problem in component-major (de-interleaved) layout: X? world points, cu? the
// constant term of the residual ((cx, cy) - u for a pinhole, -u otherwise), w weights.
struct PnPView {
  const double *X0, *X1, *X2, *cu0, *cu1, *w;
  std::int64_t n;
};

// Cost, gradient g = J^T W r and the symmetric Gauss-Newton matrix H = J^T W J (full 6x6
// row-major) at (M, t), all in one pass over the points. W holds the IRLS weights
// w_i rho'(r_i^2) at (M, t). The points run in blocks of kLanes with one accumulator per
// lane (the lane loops vectorise without -ffast-math; the final lane sum is a fixed tree,
// so a result does not depend on the batch or the thread).
constexpr int kLanes = 4;

// Accumulator slots of the pinhole kernel: 20 entries of H (H[3][4] is identically 0 for a
// pinhole: the u residual does not depend on t_y nor the v residual on t_x), g, the cost.
namespace slot {
enum : int {
  H00, H01, H02, H05, H11, H12, H15, H22, H25, H55,  // rotation x rotation, x t_z
  H03, H13, H23, H35, H33,                            // with t_x (u row only)
  H04, H14, H24, H45, H44,                            // with t_y (v row only)
  G0, G1, G2, G3, G4, G5, COST, COUNT
};
}

inline void lm_store(const double (&h)[slot::COUNT], double* H, double* g) {
  using namespace slot;
  const double v[6][6] = {
      {h[H00], h[H01], h[H02], h[H03], h[H04], h[H05]},
      {h[H01], h[H11], h[H12], h[H13], h[H14], h[H15]},
      {h[H02], h[H12], h[H22], h[H23], h[H24], h[H25]},
      {h[H03], h[H13], h[H23], h[H33], 0.0, h[H35]},
      {h[H04], h[H14], h[H24], 0.0, h[H44], h[H45]},
      {h[H05], h[H15], h[H25], h[H35], h[H45], h[H55]},
  };
  for (int a = 0; a < 6; ++a)
    for (int b = 0; b < 6; ++b) H[6 * a + b] = v[a][b];
  g[0] = h[G0]; g[1] = h[G1]; g[2] = h[G2]; g[3] = h[G3]; g[4] = h[G4]; g[5] = h[G5];
}

// Pinhole without distortion: r = (fx xc / zc + cx - u, fy yc / zc + cy - v). With
// x_r = M X, (x, y, zr) its components, a = 1 / zc, p = -fx a xc / zc, q = -fy a yc / zc:
//   J_u = (p y, fx a zr - p x, -fx a y, fx a, 0, p),  J_v = (q y - fy a zr, -q x, fy a x, 0, fy a, q).
struct PinholeBlock {
  double m[9], tx, ty, tz, fx, fy;
};

// One block of kLanes points into the lane accumulators (no control flow: the lane loops
// vectorise).
template <bool kL2>
inline void pinhole_block(const PinholeBlock& C, const double* __restrict Xb, const double* __restrict Yb,
                          const double* __restrict Zb, const double* __restrict c0, const double* __restrict c1,
                          const double* __restrict wb, int loss, double scale, double (&acc)[slot::COUNT][kLanes]) {
  using namespace slot;
  double ru[kLanes], rv[kLanes], sq[kLanes], ww[kLanes];
  double x[kLanes], y[kLanes], zr[kLanes], fa[kLanes], fb[kLanes], p[kLanes], q[kLanes];
  for (int l = 0; l < kLanes; ++l) {
    x[l] = C.m[0] * Xb[l] + C.m[1] * Yb[l] + C.m[2] * Zb[l];
    y[l] = C.m[3] * Xb[l] + C.m[4] * Yb[l] + C.m[5] * Zb[l];
    zr[l] = C.m[6] * Xb[l] + C.m[7] * Yb[l] + C.m[8] * Zb[l];
    const double zc = zr[l] + C.tz;
    // 1 / zc, and 1 where zc == 0, without control flow (zc + 0 == zc exactly)
    const double iz = 1.0 / (zc + static_cast<double>(zc == 0));
    const double pfu = ((x[l] + C.tx) * iz) * C.fx, pfv = ((y[l] + C.ty) * iz) * C.fy;
    ru[l] = pfu + c0[l];
    rv[l] = pfv + c1[l];
    fa[l] = C.fx * iz;
    fb[l] = C.fy * iz;
    p[l] = -(pfu * iz);
    q[l] = -(pfv * iz);
    sq[l] = ru[l] * ru[l] + rv[l] * rv[l];
  }
  if (kL2) {
    for (int l = 0; l < kLanes; ++l) {
      acc[COST][l] += wb[l] * sq[l];
      ww[l] = wb[l];
    }
  } else {
    for (int l = 0; l < kLanes; ++l) {
      acc[COST][l] += wb[l] * loss_cost(sq[l], loss, scale);
      ww[l] = wb[l] * loss_weight(sq[l], loss, scale);
    }
  }
  for (int l = 0; l < kLanes; ++l) {
    const double u0 = p[l] * y[l], u1 = fa[l] * zr[l] - p[l] * x[l], u2 = -fa[l] * y[l];
    const double u3 = fa[l], u5 = p[l];
    const double v0 = q[l] * y[l] - fb[l] * zr[l], v1 = -q[l] * x[l], v2 = fb[l] * x[l];
    const double v4 = fb[l], v5 = q[l];
    const double a0 = ww[l] * u0, a1 = ww[l] * u1, a2 = ww[l] * u2, a3 = ww[l] * u3, a5 = ww[l] * u5;
    const double b0 = ww[l] * v0, b1 = ww[l] * v1, b2 = ww[l] * v2, b4 = ww[l] * v4, b5 = ww[l] * v5;
    acc[H00][l] += a0 * u0 + b0 * v0;
    acc[H01][l] += a0 * u1 + b0 * v1;
    acc[H02][l] += a0 * u2 + b0 * v2;
    acc[H05][l] += a0 * u5 + b0 * v5;
    acc[H11][l] += a1 * u1 + b1 * v1;
    acc[H12][l] += a1 * u2 + b1 * v2;
    acc[H15][l] += a1 * u5 + b1 * v5;
    acc[H22][l] += a2 * u2 + b2 * v2;
    acc[H25][l] += a2 * u5 + b2 * v5;
    acc[H55][l] += a5 * u5 + b5 * v5;
    acc[H03][l] += a0 * u3;
    acc[H13][l] += a1 * u3;
    acc[H23][l] += a2 * u3;
    acc[H35][l] += a3 * u5;
    acc[H33][l] += a3 * u3;
    acc[H04][l] += b0 * v4;
    acc[H14][l] += b1 * v4;
    acc[H24][l] += b2 * v4;
    acc[H45][l] += b4 * v5;
    acc[H44][l] += b4 * v4;
    acc[G0][l] += a0 * ru[l] + b0 * rv[l];
    acc[G1][l] += a1 * ru[l] + b1 * rv[l];
    acc[G2][l] += a2 * ru[l] + b2 * rv[l];
    acc[G3][l] += a3 * ru[l];
    acc[G4][l] += b4 * rv[l];
    acc[G5][l] += a5 * ru[l] + b5 * rv[l];
  }
}

// Pinhole without distortion: r = (fx xc / zc + cx - u, fy yc / zc + cy - v). With
// x_r = M X, (x, y, zr) its components, a = 1 / zc, p = -fx a xc / zc, q = -fy a yc / zc:
//   J_u = (p y, fx a zr - p x, -fx a y, fx a, 0, p),  J_v = (q y - fy a zr, -q x, fy a x, 0, fy a, q).
template <bool kL2>
inline double lm_evaluate_pinhole(const CameraModel& cam, const PnPView& P, const M3& M, V3 t, int loss,
                                  double scale, double* H, double* g) {
  using namespace slot;
  PinholeBlock C;
  for (int k = 0; k < 9; ++k) C.m[k] = M.m[k];
  C.tx = t.x; C.ty = t.y; C.tz = t.z; C.fx = cam.fx; C.fy = cam.fy;
  const std::int64_t n = P.n;
  double acc[COUNT][kLanes];
  for (int k = 0; k < COUNT; ++k)
    for (int l = 0; l < kLanes; ++l) acc[k][l] = 0.0;
  std::int64_t i0 = 0;
  for (; i0 + kLanes <= n; i0 += kLanes)
    pinhole_block<kL2>(C, P.X0 + i0, P.X1 + i0, P.X2 + i0, P.cu0 + i0, P.cu1 + i0, P.w + i0, loss, scale, acc);
  if (i0 < n) {  // the tail: padded with the block's first point at weight 0
    double Xb[kLanes], Yb[kLanes], Zb[kLanes], c0[kLanes], c1[kLanes], wb[kLanes];
    for (int l = 0; l < kLanes; ++l) {
      const bool in = i0 + l < n;
      const std::int64_t i = in ? i0 + l : i0;
      Xb[l] = P.X0[i]; Yb[l] = P.X1[i]; Zb[l] = P.X2[i];
      c0[l] = P.cu0[i]; c1[l] = P.cu1[i]; wb[l] = in ? P.w[i] : 0.0;
    }
    pinhole_block<kL2>(C, Xb, Yb, Zb, c0, c1, wb, loss, scale, acc);
  }
  double h[COUNT];
  for (int k = 0; k < COUNT; ++k) h[k] = (acc[k][0] + acc[k][1]) + (acc[k][2] + acc[k][3]);
  lm_store(h, H, g);
  return h[COST];
}

// Any camera model: the projection and its Jacobian d pixel / d x_cam per point
// (CameraModel::project), then J = (x_r x Jc_row, Jc_row) for each residual row, in the
// same blocked, lane-accumulated layout.
template <bool kL2>
inline double lm_evaluate_camera(const CameraModel& cam, const PnPView& P, const M3& M, V3 t, int loss,
                                 double scale, double* H, double* g) {
  const double* m = M.m;
  const std::int64_t n = P.n;
  constexpr int K = 28;  // 21 of H (upper triangle), 6 of g, the cost
  double acc[K][kLanes];
  for (int k = 0; k < K; ++k)
    for (int l = 0; l < kLanes; ++l) acc[k][l] = 0.0;
  for (std::int64_t i0 = 0; i0 < n; i0 += kLanes) {
    double ju[6][kLanes], jv[6][kLanes], ru[kLanes], rv[kLanes], ww[kLanes], sq[kLanes];
    for (int l = 0; l < kLanes; ++l) {
      const bool in = i0 + l < n;
      const std::int64_t i = in ? i0 + l : i0;
      const double X = P.X0[i], Y = P.X1[i], Z = P.X2[i];
      const double x = m[0] * X + m[1] * Y + m[2] * Z;
      const double y = m[3] * X + m[4] * Y + m[5] * Z;
      const double zr = m[6] * X + m[7] * Y + m[8] * Z;
      double pu, pv, Jc[6];
      cam.project(x + t.x, y + t.y, zr + t.z, pu, pv, Jc);
      ru[l] = pu + P.cu0[i];
      rv[l] = pv + P.cu1[i];
      ju[0][l] = y * Jc[2] - zr * Jc[1]; ju[1][l] = zr * Jc[0] - x * Jc[2]; ju[2][l] = x * Jc[1] - y * Jc[0];
      jv[0][l] = y * Jc[5] - zr * Jc[4]; jv[1][l] = zr * Jc[3] - x * Jc[5]; jv[2][l] = x * Jc[4] - y * Jc[3];
      ju[3][l] = Jc[0]; ju[4][l] = Jc[1]; ju[5][l] = Jc[2];
      jv[3][l] = Jc[3]; jv[4][l] = Jc[4]; jv[5][l] = Jc[5];
      sq[l] = ru[l] * ru[l] + rv[l] * rv[l];
      const double wi = in ? P.w[i] : 0.0;
      if (kL2) {
        acc[27][l] += wi * sq[l];
        ww[l] = wi;
      } else {
        acc[27][l] += in ? wi * loss_cost(sq[l], loss, scale) : 0.0;
        ww[l] = in ? wi * loss_weight(sq[l], loss, scale) : 0.0;
      }
    }
    int k = 0;
    for (int a = 0; a < 6; ++a) {
      double wa[kLanes], wb[kLanes];
      for (int l = 0; l < kLanes; ++l) {
        wa[l] = ww[l] * ju[a][l];
        wb[l] = ww[l] * jv[a][l];
      }
      for (int b = a; b < 6; ++b, ++k)
        for (int l = 0; l < kLanes; ++l) acc[k][l] += wa[l] * ju[b][l] + wb[l] * jv[b][l];
      for (int l = 0; l < kLanes; ++l) acc[21 + a][l] += wa[l] * ru[l] + wb[l] * rv[l];
    }
  }
  double h[K];
  for (int k = 0; k < K; ++k) h[k] = (acc[k][0] + acc[k][1]) + (acc[k][2] + acc[k][3]);
  int k = 0;
  for (int a = 0; a < 6; ++a)
    for (int b = a; b < 6; ++b, ++k) {
      H[6 * a + b] = h[k];
      H[6 * b + a] = h[k];
    }
  for (int a = 0; a < 6; ++a) g[a] = h[21 + a];
  return h[27];
}

// Cost, g and H at (M, t) in one pass (the pinhole case specialised).
inline double lm_evaluate(const CameraModel& cam, const PnPView& P, const M3& M, V3 t, int loss,
                          double scale, double* H, double* g) {
  if (!cam.distorted)
    return loss == L2 ? lm_evaluate_pinhole<true>(cam, P, M, t, loss, scale, H, g)
                      : lm_evaluate_pinhole<false>(cam, P, M, t, loss, scale, H, g);
  return loss == L2 ? lm_evaluate_camera<true>(cam, P, M, t, loss, scale, H, g)
                    : lm_evaluate_camera<false>(cam, P, M, t, loss, scale, H, g);
}

struct LMSettings {
  int loss = L2;
  double scale = 1.0;
  int max_iterations = 100;
  double tol = 1e-8;      // step tolerance
  double dec_tol = 1e-10;  // relative decrease tolerance
  static LMSettings defaults(bool f32) {
    LMSettings s;
    s.tol = f32 ? 1e-5 : 1e-8;
    s.dec_tol = f32 ? 1e-6 : 1e-10;
    return s;
  }
};

struct LMOutcome {
  std::int64_t iterations = 0;
  bool converged = false;
  double H[36];  // J^T W J at the returned pose (W: the IRLS weights there)
};

// LM from (M, t) (updated in place). `active` false: nothing is done (converged stays as
// the reference reports it: true, the problem counts as done at the start).
inline LMOutcome lm_refine(const CameraModel& cam, const PnPView& P, M3& R, V3& t, bool active,
                           const LMSettings& S) {
  LMOutcome out;
  double H[36], g[6];
  double cost = lm_evaluate(cam, P, R, t, S.loss, S.scale, H, g);
  double lam = 1e-3, nu = 2.0, prev = INFINITY;
  bool done = !active || !std::isfinite(cost);
  std::int64_t its = 0;
  for (int it = 0; it < S.max_iterations && !done; ++it) {
    double dscale = H[0];
    for (int a = 1; a < 6; ++a) dscale = std::max(dscale, H[7 * a]);
    double A[36], rhs[6], delta[6];
    for (int k = 0; k < 36; ++k) A[k] = H[k];
    for (int a = 0; a < 6; ++a) {
      A[7 * a] += lam * H[7 * a] + (1e-12 * dscale + 1e-300);
      rhs[a] = g[a];
    }
    la::normal_solve<6>(A, rhs, delta);  // Cholesky, else (not positive definite) LU
    for (int a = 0; a < 6; ++a) delta[a] = std::isfinite(delta[a]) ? -delta[a] : 0.0;
    double pred = 0.0;
    for (int a = 0; a < 6; ++a) {
      double hd = 0.0;
      for (int b = 0; b < 6; ++b) hd += H[6 * a + b] * delta[b];
      pred += delta[a] * (2.0 * g[a] + hd);
    }
    pred = -pred;
    ++its;
    const bool flat = (pred <= 1e-4 * S.dec_tol * cost) && (lam < 1.0);
    if (flat || cost <= 0) {
      done = true;
      break;
    }
    const M3 Rn = mul(matrix_from_rotvec(delta[0], delta[1], delta[2]), R);
    const V3 tn{t.x + delta[3], t.y + delta[4], t.z + delta[5]};
    double Hn[36], gn[6];
    const double costn = lm_evaluate(cam, P, Rn, tn, S.loss, S.scale, Hn, gn);
    const bool better = (costn <= cost) && std::isfinite(costn);
    const double rho = (cost - costn) / (pred > 0 ? pred : 1.0);
    const double step_rot = std::sqrt(delta[0] * delta[0] + delta[1] * delta[1] + delta[2] * delta[2]);
    const double step_t = std::sqrt(delta[3] * delta[3] + delta[4] * delta[4] + delta[5] * delta[5]) /
                          (1.0 + std::sqrt(t.x * t.x + t.y * t.y + t.z * t.z));
    const bool small_step = (step_rot < S.tol) && (step_t < S.tol);
    const double rel_dec = (cost - costn) / (cost > 0 ? cost : 1.0);
    bool conv = (better && (rel_dec < S.dec_tol)) || small_step || (lam > 1e12);
    const double ratio = pred / (prev > 0 ? prev : 1.0);
    const bool quad = better && (prev < INFINITY) && (std::fabs(rho - 1.0) < 0.25) && (lam < 1e-3) &&
                      (pred * ratio * ratio <= 1e-6 * S.dec_tol * costn);
    conv = conv || quad;
    if (better) {
      for (int k = 0; k < 36; ++k) H[k] = Hn[k];
      for (int a = 0; a < 6; ++a) g[a] = gn[a];
      R = Rn;
      t = tn;
      cost = costn;
      prev = pred;
      const double rc = rho < 0 ? 0.0 : (rho > 1 ? 1.0 : rho);
      const double c3 = 2.0 * rc - 1.0;
      const double shrink = std::max(1.0 / 3.0, 1.0 - c3 * c3 * c3);
      lam = std::max(lam * shrink, 1e-15);
      nu = 2.0;
    } else {
      lam = lam * nu;
      nu = nu * 2.0;
    }
    if (conv) done = true;
  }
  out.iterations = its;
  out.converged = done;
  for (int k = 0; k < 36; ++k) out.H[k] = H[k];
  return out;
}

// The reference's _finish for one problem: cheirality, rmse over the points of positive
// input weight, final IRLS weights, finite check. Writes weights_out (N) and inl_out (N);
// returns the status (rotor, translation and rmse updated in place).
inline int32_t pnp_finish(const CameraModel& cam, const PnPView& P, Rot4& rot, V3& t, double& rmse,
                          int32_t status, int loss, double scale, double* weights_out,
                          uint8_t* inl_out, std::int64_t& num_inliers) {
  const M3 M = rotor_to_matrix(rot);
  const double* m = M.m;
  const std::int64_t n = P.n;
  // sums in kLanes lanes (squared error and count over w > 0, weight, weight behind); the
  // pinhole loop has no call and no branch, so it vectorises
  double acc[4][kLanes] = {};
  auto point = [&](std::int64_t i, int l, double ru, double rv, double zc) {
    const double sq = ru * ru + rv * rv;
    const double wi = P.w[i];
    const bool act = wi > 0;
    acc[0][l] += act ? sq : 0.0;
    acc[1][l] += act ? 1.0 : 0.0;
    acc[2][l] += wi;
    acc[3][l] += zc > 0 ? 0.0 : wi;
    weights_out[i] = sq;  // temporarily
  };
  auto camera = [&](std::int64_t i, double& ru, double& rv, double& zc) {
    const double X = P.X0[i], Y = P.X1[i], Z = P.X2[i];
    const double xc = m[0] * X + m[1] * Y + m[2] * Z + t.x;
    const double yc = m[3] * X + m[4] * Y + m[5] * Z + t.y;
    zc = m[6] * X + m[7] * Y + m[8] * Z + t.z;
    if (!cam.distorted) {
      const double iz = 1.0 / (zc + static_cast<double>(zc == 0));  // 1 where zc == 0
      ru = (xc * iz) * cam.fx + P.cu0[i];
      rv = (yc * iz) * cam.fy + P.cu1[i];
    } else {
      double pu, pv;
      cam.project(xc, yc, zc, pu, pv, nullptr);
      ru = pu + P.cu0[i];
      rv = pv + P.cu1[i];
    }
  };
  std::int64_t i0 = 0;
  if (!cam.distorted) {
    const double fx = cam.fx, fy = cam.fy;
    for (; i0 + kLanes <= n; i0 += kLanes)
      for (int l = 0; l < kLanes; ++l) {
        const std::int64_t i = i0 + l;
        const double X = P.X0[i], Y = P.X1[i], Z = P.X2[i];
        const double xc = m[0] * X + m[1] * Y + m[2] * Z + t.x;
        const double yc = m[3] * X + m[4] * Y + m[5] * Z + t.y;
        const double zc = m[6] * X + m[7] * Y + m[8] * Z + t.z;
        const double iz = 1.0 / (zc + static_cast<double>(zc == 0));
        point(i, l, (xc * iz) * fx + P.cu0[i], (yc * iz) * fy + P.cu1[i], zc);
      }
  } else {
    for (; i0 + kLanes <= n; i0 += kLanes)
      for (int l = 0; l < kLanes; ++l) {
        double ru, rv, zc;
        camera(i0 + l, ru, rv, zc);
        point(i0 + l, l, ru, rv, zc);
      }
  }
  for (std::int64_t i = i0; i < n; ++i) {
    double ru, rv, zc;
    camera(i, ru, rv, zc);
    point(i, 0, ru, rv, zc);
  }
  double h[4];
  for (int k = 0; k < 4; ++k) h[k] = (acc[k][0] + acc[k][1]) + (acc[k][2] + acc[k][3]);
  const double ssum = h[0], na = h[1], wsum = h[2], wbehind = h[3];
  rmse = std::sqrt(ssum / (na > 0 ? na : 1.0));
  if (status == OK && wbehind > 0.5 * wsum) status = BEHIND_CAMERA;
  const bool fin = std::isfinite(rot.w) && std::isfinite(rot.b1) && std::isfinite(rot.b2) &&
                   std::isfinite(rot.b3) && std::isfinite(t.x) && std::isfinite(t.y) &&
                   std::isfinite(t.z) && std::isfinite(rmse);
  if (!fin) {
    status = NON_FINITE;
    rot = identity_rotor();
    t = V3{0, 0, 0};
    rmse = INFINITY;
  }
  num_inliers = 0;
  if (loss == L2) {  // rho' = 1: the final weights are the input weights
    for (std::int64_t i = 0; i < n; ++i) {
      const double wf = P.w[i];
      weights_out[i] = wf;
      inl_out[i] = wf > 0;
      num_inliers += wf > 0;
    }
  } else {
    for (std::int64_t i = 0; i < n; ++i) {
      double sq = weights_out[i];
      if (!std::isfinite(sq)) sq = 0.0;
      const double wf = P.w[i] * loss_weight(sq, loss, scale);
      weights_out[i] = wf;
      inl_out[i] = wf > 0;
      num_inliers += wf > 0;
    }
  }
  if (rot.w < 0) rot = Rot4{-rot.w, -rot.b1, -rot.b2, -rot.b3};
  return status;
}

}  // namespace pnp
}  // namespace gv
