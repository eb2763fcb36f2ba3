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
// Each trial is evaluated by its cost (one pass); an accepted trial that does not end the
// iteration gets its normal equations in a second pass (the first trial both at once).
// Robust losses (gavision/losses.py): l2, huber, cauchy on the squared residual.
#pragma once
#include <algorithm>
#include <cmath>
#include <cstdint>

#include "gavision/camera_model.h"
#include "gavision/common.h"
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

// Cost and, with H/g non-null, the normal equations (H full 6x6 row-major) at (M, t).
// The pinhole path runs over blocks of kLanes points with one accumulator per lane (the
// lane loops vectorise without -ffast-math); the distorted path is per point.
constexpr int kLanes = 8;

inline double lm_evaluate_pinhole(const CameraModel& cam, const PnPView& P, const M3& M, V3 t, int loss,
                                  double scale, double* H, double* g) {
  const double* m = M.m;
  const std::int64_t n = P.n;
  const double fx = cam.fx, fy = cam.fy;
  double cacc[kLanes] = {0};
  if (!H) {
    std::int64_t i0 = 0;
    for (; i0 < n; i0 += kLanes) {
      const int L = static_cast<int>(std::min<std::int64_t>(kLanes, n - i0));
      double sq[kLanes], w[kLanes];
      if (L == kLanes) {
        for (int l = 0; l < kLanes; ++l) {
          const std::int64_t i = i0 + l;
          const double X = P.X0[i], Y = P.X1[i], Z = P.X2[i];
          const double xc = m[0] * X + m[1] * Y + m[2] * Z + t.x;
          const double yc = m[3] * X + m[4] * Y + m[5] * Z + t.y;
          const double zc = m[6] * X + m[7] * Y + m[8] * Z + t.z;
          const double iz = 1.0 / (zc != 0 ? zc : 1.0);
          const double ru = (xc * iz) * fx + P.cu0[i];
          const double rv = (yc * iz) * fy + P.cu1[i];
          sq[l] = ru * ru + rv * rv;
          w[l] = P.w[i];
        }
      } else {
        for (int l = 0; l < kLanes; ++l) {
          sq[l] = 0.0;
          w[l] = 0.0;
        }
        for (int l = 0; l < L; ++l) {
          const std::int64_t i = i0 + l;
          const double X = P.X0[i], Y = P.X1[i], Z = P.X2[i];
          const double xc = m[0] * X + m[1] * Y + m[2] * Z + t.x;
          const double yc = m[3] * X + m[4] * Y + m[5] * Z + t.y;
          const double zc = m[6] * X + m[7] * Y + m[8] * Z + t.z;
          const double iz = 1.0 / (zc != 0 ? zc : 1.0);
          const double ru = (xc * iz) * fx + P.cu0[i];
          const double rv = (yc * iz) * fy + P.cu1[i];
          sq[l] = ru * ru + rv * rv;
          w[l] = P.w[i];
        }
      }
      if (loss == L2) {
        for (int l = 0; l < kLanes; ++l) cacc[l] += w[l] * sq[l];
      } else {
        for (int l = 0; l < L; ++l) cacc[l] += w[l] * loss_cost(sq[l], loss, scale);
      }
    }
    double c = 0.0;
    for (int l = 0; l < kLanes; ++l) c += cacc[l];
    return c;
  }
  double hacc[27][kLanes];
  for (int k = 0; k < 27; ++k)
    for (int l = 0; l < kLanes; ++l) hacc[k][l] = 0.0;
  for (std::int64_t i0 = 0; i0 < n; i0 += kLanes) {
    const int L = static_cast<int>(std::min<std::int64_t>(kLanes, n - i0));
    double ju[6][kLanes], jv[6][kLanes], ru[kLanes], rv[kLanes], ww[kLanes], sq[kLanes], w[kLanes];
    double Xb[3][kLanes], cb[2][kLanes];
    for (int l = 0; l < kLanes; ++l) {
      const bool in = l < L;
      const std::int64_t i = in ? i0 + l : i0;
      Xb[0][l] = P.X0[i]; Xb[1][l] = P.X1[i]; Xb[2][l] = P.X2[i];
      cb[0][l] = P.cu0[i]; cb[1][l] = P.cu1[i];
      w[l] = in ? P.w[i] : 0.0;
    }
    for (int l = 0; l < kLanes; ++l) {
      const double X = Xb[0][l], Y = Xb[1][l], Z = Xb[2][l];
      const double x = m[0] * X + m[1] * Y + m[2] * Z;
      const double y = m[3] * X + m[4] * Y + m[5] * Z;
      const double zr = m[6] * X + m[7] * Y + m[8] * Z;
      const double xc = x + t.x, yc = y + t.y, zc = zr + t.z;
      const double iz = 1.0 / (zc != 0 ? zc : 1.0);
      const double pfu = (xc * iz) * fx, pfv = (yc * iz) * fy;
      ru[l] = pfu + cb[0][l];
      rv[l] = pfv + cb[1][l];
      const double fa = fx * iz, fb = fy * iz;
      const double p = -(pfu * iz), q = -(pfv * iz);
      ju[0][l] = p * y;            jv[0][l] = q * y - fb * zr;
      ju[1][l] = fa * zr - p * x;  jv[1][l] = -q * x;
      ju[2][l] = -fa * y;          jv[2][l] = fb * x;
      ju[3][l] = fa;               jv[3][l] = 0.0;
      ju[4][l] = 0.0;              jv[4][l] = fb;
      ju[5][l] = p;                jv[5][l] = q;
      sq[l] = ru[l] * ru[l] + rv[l] * rv[l];
    }
    if (loss == L2) {
      for (int l = 0; l < kLanes; ++l) {
        cacc[l] += w[l] * sq[l];
        ww[l] = w[l];
      }
    } else {
      for (int l = 0; l < kLanes; ++l) {
        cacc[l] += l < L ? w[l] * loss_cost(sq[l], loss, scale) : 0.0;
        ww[l] = l < L ? w[l] * loss_weight(sq[l], loss, scale) : 0.0;
      }
    }
    int k = 0;
    for (int a = 0; a < 6; ++a) {
      for (int b = a; b < 6; ++b) {
        for (int l = 0; l < kLanes; ++l)
          hacc[k][l] += ww[l] * (ju[a][l] * ju[b][l] + jv[a][l] * jv[b][l]);
        ++k;
      }
    }
    for (int a = 0; a < 6; ++a)
      for (int l = 0; l < kLanes; ++l) hacc[21 + a][l] += ww[l] * (ju[a][l] * ru[l] + jv[a][l] * rv[l]);
  }
  double h[27];
  for (int k = 0; k < 27; ++k) {
    double s = 0.0;
    for (int l = 0; l < kLanes; ++l) s += hacc[k][l];
    h[k] = s;
  }
  int k = 0;
  for (int a = 0; a < 6; ++a)
    for (int b = a; b < 6; ++b) {
      H[6 * a + b] = h[k];
      H[6 * b + a] = h[k];
      ++k;
    }
  for (int a = 0; a < 6; ++a) g[a] = h[21 + a];
  double c = 0.0;
  for (int l = 0; l < kLanes; ++l) c += cacc[l];
  return c;
}

inline double lm_evaluate(const CameraModel& cam, const PnPView& P, const M3& M, V3 t, int loss,
                          double scale, double* H, double* g) {
  if (!cam.distorted) return lm_evaluate_pinhole(cam, P, M, t, loss, scale, H, g);
  const double* m = M.m;
  const std::int64_t n = P.n;
  double cost = 0.0;
  if (!H) {
    for (std::int64_t i = 0; i < n; ++i) {
      const double X = P.X0[i], Y = P.X1[i], Z = P.X2[i];
      const double xc = m[0] * X + m[1] * Y + m[2] * Z + t.x;
      const double yc = m[3] * X + m[4] * Y + m[5] * Z + t.y;
      const double zc = m[6] * X + m[7] * Y + m[8] * Z + t.z;
      double pu, pv;
      cam.project(xc, yc, zc, pu, pv, nullptr);
      const double ru = pu + P.cu0[i], rv = pv + P.cu1[i];
      const double sq = ru * ru + rv * rv;
      cost += P.w[i] * loss_cost(sq, loss, scale);
    }
    return cost;
  }
  double h[21] = {0}, gg[6] = {0};
  for (std::int64_t i = 0; i < n; ++i) {
    const double X = P.X0[i], Y = P.X1[i], Z = P.X2[i];
    const double x = m[0] * X + m[1] * Y + m[2] * Z;
    const double y = m[3] * X + m[4] * Y + m[5] * Z;
    const double zr = m[6] * X + m[7] * Y + m[8] * Z;
    const double xc = x + t.x, yc = y + t.y, zc = zr + t.z;
    double ju[6], jv[6], ru, rv;
    double pu, pv, Jc[6];
    cam.project(xc, yc, zc, pu, pv, Jc);
    ru = pu + P.cu0[i];
    rv = pv + P.cu1[i];
    // omega part: x_r x (row of d pixel / d x_cam)
    ju[0] = y * Jc[2] - zr * Jc[1]; ju[1] = zr * Jc[0] - x * Jc[2]; ju[2] = x * Jc[1] - y * Jc[0];
    jv[0] = y * Jc[5] - zr * Jc[4]; jv[1] = zr * Jc[3] - x * Jc[5]; jv[2] = x * Jc[4] - y * Jc[3];
    ju[3] = Jc[0]; ju[4] = Jc[1]; ju[5] = Jc[2];
    jv[3] = Jc[3]; jv[4] = Jc[4]; jv[5] = Jc[5];
    const double sq = ru * ru + rv * rv;
    const double wi = P.w[i];
    cost += wi * loss_cost(sq, loss, scale);
    const double ww = loss == L2 ? wi : wi * loss_weight(sq, loss, scale);
    int k = 0;
    for (int a = 0; a < 6; ++a) {
      const double wa = ww * ju[a], wb = ww * jv[a];
      for (int b = a; b < 6; ++b) h[k++] += wa * ju[b] + wb * jv[b];
      gg[a] += wa * ru + wb * rv;
    }
  }
  int k = 0;
  for (int a = 0; a < 6; ++a)
    for (int b = a; b < 6; ++b) {
      H[6 * a + b] = h[k];
      H[6 * b + a] = h[k];
      ++k;
    }
  for (int a = 0; a < 6; ++a) g[a] = gg[a];
  return cost;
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
    if (!cholesky_solve6(A, rhs, delta)) lu_solve6(A, rhs, delta);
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
    const bool first = it == 0;
    double Hn[36], gn[6];
    const double costn = lm_evaluate(cam, P, Rn, tn, S.loss, S.scale, first ? Hn : nullptr, gn);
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
      if (first) {
        for (int k = 0; k < 36; ++k) H[k] = Hn[k];
        for (int a = 0; a < 6; ++a) g[a] = gn[a];
      } else if (!conv) {
        lm_evaluate(cam, P, Rn, tn, S.loss, S.scale, H, g);
      }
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
  double ssum = 0.0, na = 0.0, wsum = 0.0, wbehind = 0.0;
  const std::int64_t n = P.n;
  for (std::int64_t i = 0; i < n; ++i) {
    const double X = P.X0[i], Y = P.X1[i], Z = P.X2[i];
    const double xc = m[0] * X + m[1] * Y + m[2] * Z + t.x;
    const double yc = m[3] * X + m[4] * Y + m[5] * Z + t.y;
    const double zc = m[6] * X + m[7] * Y + m[8] * Z + t.z;
    double ru, rv;
    if (!cam.distorted) {
      const double iz = 1.0 / (zc != 0 ? zc : 1.0);
      ru = (xc * iz) * cam.fx + P.cu0[i];
      rv = (yc * iz) * cam.fy + P.cu1[i];
    } else {
      double pu, pv;
      cam.project(xc, yc, zc, pu, pv, nullptr);
      ru = pu + P.cu0[i];
      rv = pv + P.cu1[i];
    }
    const double sq = ru * ru + rv * rv;
    const double wi = P.w[i];
    if (wi > 0) { ssum += sq; na += 1.0; }
    wsum += wi;
    if (!(zc > 0)) wbehind += wi;
    weights_out[i] = sq;  // temporarily
  }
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
  for (std::int64_t i = 0; i < n; ++i) {
    double sq = weights_out[i];
    if (!std::isfinite(sq)) sq = 0.0;
    const double wf = P.w[i] * loss_weight(sq, loss, scale);
    weights_out[i] = wf;
    inl_out[i] = wf > 0;
    num_inliers += wf > 0;
  }
  if (rot.w < 0) rot = Rot4{-rot.w, -rot.b1, -rot.b2, -rot.b3};
  return status;
}

}  // namespace pnp
}  // namespace gv
