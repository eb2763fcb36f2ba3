// Multi-start least squares for PnP under strong lens distortion (gavision/cv.py
// _multi_start, whose Python is the reference): the 14-coefficient model has several
// Levenberg-Marquardt basins, so LM is restarted from
//   * the P3P candidates (p3p.h, exact solver) of the given triplets, on the bearings of
//     the triplets' pixels (CameraModel::unproject_checked), ranked by the reprojection
//     RMSE over all points, sqrt(mean_i |pi(R X_i + t) - u_i|^2) (a candidate that puts any
//     point at z <= 0 ranks last, as infinitely far), the best `keep` of them kept (all of
//     them when there are at most `keep`; ties in the order found);
//   * the planar mirror of the first answer (R0, t0): with c_w the centroid of the world
//     points, n_w the normal of their best-fit plane (smallest eigenvector of the scatter
//     matrix), c = R0 c_w + t0, v = c / |c| and n = R0 n_w, the rotation Q about c taking n
//     to n' = 2 (n . v) v - n gives R' = Q R0, t' = c - R' c_w (the start itself when
//     |n x n'| < 1e-12);
// LM (pnp_lm.h lm_refine, refine_absolute_pose's settings and statuses) runs from each start,
// screened: `screen_iterations` iterations from every start, then, for the rest of the
// iteration cap, from the screened poses of the unconverged starts whose rmse is within the
// factor `margin` of the lowest screened rmse (over the starts that are OK or unconverged);
// the lowest RMSE of the successful ones replaces the first answer only where it is below
// the first answer's RMSE (a least-squares optimum is never replaced by a worse one).
// Everything runs on the world divided by the power of two k of refine_pose_call (pixels do
// not change under X -> X / k, t -> t / k); translations come back in world units.
#pragma once
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <numeric>
#include <vector>

#include "gavision/camera_model.h"
#include "gavision/linalg.h"
#include "gavision/p3p.h"
#include "gavision/pnp_estimate.h"
#include "gavision/pnp_lm.h"
#include "gavision/pnp_math.h"

namespace gv {
namespace pnp {

// The planar-mirror start of (R, t) for the world points X (n rows; see the header).
inline void mirror_start(const double* X, std::int64_t n, const M3& R, V3 t, M3& R2, V3& t2) {
  V3 cw{0, 0, 0};
  for (std::int64_t i = 0; i < n; ++i) cw = cw + V3{X[3 * i], X[3 * i + 1], X[3 * i + 2]};
  cw = div(cw, static_cast<double>(n));
  double S[9] = {0};
  for (std::int64_t i = 0; i < n; ++i) {
    const double d[3] = {X[3 * i] - cw.x, X[3 * i + 1] - cw.y, X[3 * i + 2] - cw.z};
    for (int a = 0; a < 3; ++a)
      for (int b = 0; b < 3; ++b) S[3 * a + b] += d[a] * d[b];
  }
  double V[9];
  la::jacobi_eig(S, 3, V, 50, 1e-36);
  int k = 0;
  for (int a = 1; a < 3; ++a)
    if (S[4 * a] < S[4 * k]) k = a;
  const V3 nw{V[k], V[3 + k], V[6 + k]};
  const V3 c = mul(R, cw) + t;
  const double cn = std::sqrt(dot(c, c));
  const V3 v = div(c, std::max(cn, 1e-300));
  const V3 nc = mul(R, nw);
  const V3 n2 = 2.0 * dot(nc, v) * v - nc;
  const V3 axis = cross(nc, n2);
  const double s = std::sqrt(dot(axis, axis));
  if (s < 1e-12) {
    R2 = R;
    t2 = t;
    return;
  }
  const double ang = std::atan2(s, dot(nc, n2)) / s;
  R2 = mul(matrix_from_rotvec(axis.x * ang, axis.y * ang, axis.z * ang), R);
  t2 = c - mul(R2, cw);
}

// Reprojection RMSE over all points of (R, t), infinity when a point has z <= 0 or the
// error is not finite (cv._closest_starts).
inline double start_rmse(const CameraModel& cam, const double* u, const double* X, std::int64_t n, const M3& R,
                         V3 t) {
  double ss = 0.0;
  for (std::int64_t i = 0; i < n; ++i) {
    const V3 xc = mul(R, V3{X[3 * i], X[3 * i + 1], X[3 * i + 2]}) + t;
    if (!(xc.z > 0)) return INFINITY;
    double pu, pv;
    cam.project(xc.x, xc.y, xc.z, pu, pv, nullptr);
    const double du = pu - u[2 * i], dv = pv - u[2 * i + 1];
    ss += du * du + dv * dv;
  }
  const double e = std::sqrt(ss / static_cast<double>(n));
  return std::isfinite(e) ? e : INFINITY;
}

struct MultiStartOut {
  bool chosen = false;  // a start's optimum replaced the first answer
  PoseOut pose;         // that optimum (valid when chosen), translation in world units
  int starts = 0;       // LM runs made
};

// The multi-start for one problem (T triplets of row indices into the n points, `keep`
// P3P candidates kept). rot0 / t0 / base_rmse: the first answer (base_rmse infinity when it
// failed). weights_out / inl_out (n): the best start's final weights and inlier mask
// (meaningful only when it is chosen). `flags`: the input flags of load_problem (then
// nothing is done).
template <class T>
inline MultiStartOut multi_start_call(const CameraModel& cam, const T* u_in, const T* X_in, std::int64_t n,
                                      const std::int64_t* trips, std::int64_t T_, int keep, Rot4 rot0, V3 t0,
                                      double base_rmse, const LMSettings& lms, int screen_iterations,
                                      double margin, const CallSettings& cs, PnPScratch& scr,
                                      double* weights_out, uint8_t* inl_out, int& flags) {
  MultiStartOut res;
  scr.wtmp.resize(n);
  scr.itmp.resize(n);
  double mag = 0.0;
  flags = load_problem(u_in, X_in, static_cast<const T*>(nullptr), n, scr, mag);
  if (flags || n < 4) return res;
  const double k = pose_scale(mag, cs.scale_lo, cs.scale_hi);
  if (k != 1.0)
    for (auto& v : scr.Xin) v /= k;
  const double *u = scr.uin.data(), *X = scr.Xin.data(), *w = scr.win.data();
  // refine_pose_call's DEGENERATE outranks every start's LM: nothing can succeed
  if (collinear(scr.view(cam, u, X, w, n), false) || distinct_points(X, w, n) < 4) return res;
  // P3P candidates of the triplets, in order
  std::vector<double> bear(3 * n);
  std::vector<uint8_t> have(n, 0);
  std::vector<Rot4> cr;
  std::vector<V3> ct;
  for (std::int64_t j = 0; j < T_; ++j) {
    double yy[9], XX[9];
    for (int a = 0; a < 3; ++a) {
      const std::int64_t i = trips[3 * j + a];
      if (!have[i]) {
        cam.unproject_checked(u[2 * i], u[2 * i + 1], &bear[3 * i], 20, -1.0);
        have[i] = 1;
      }
      for (int d = 0; d < 3; ++d) {
        yy[3 * a + d] = bear[3 * i + d];
        XX[3 * a + d] = X[3 * i + d];
      }
    }
    P3PResult r;
    p3p_solve(yy, XX, false, false, false, r);
    for (int s = 0; s < 4; ++s)
      if (r.valid[s]) {
        cr.push_back(r.rot[s]);
        ct.push_back(r.tr[s]);
      }
  }
  std::vector<M3> sR;
  std::vector<V3> st;
  const std::size_t C = cr.size();
  if (C <= static_cast<std::size_t>(keep)) {
    for (std::size_t c = 0; c < C; ++c) {
      sR.push_back(rotor_to_matrix(cr[c]));
      st.push_back(ct[c]);
    }
  } else {
    std::vector<double> err(C);
    std::vector<M3> Rc(C);
    for (std::size_t c = 0; c < C; ++c) {
      Rc[c] = rotor_to_matrix(cr[c]);
      err[c] = start_rmse(cam, u, X, n, Rc[c], ct[c]);
    }
    std::vector<std::size_t> order(C);
    std::iota(order.begin(), order.end(), std::size_t(0));
    std::stable_sort(order.begin(), order.end(), [&](std::size_t a, std::size_t b) { return err[a] < err[b]; });
    for (int q = 0; q < keep; ++q)
      if (std::isfinite(err[order[q]])) {
        sR.push_back(Rc[order[q]]);
        st.push_back(ct[order[q]]);
      }
  }
  {
    M3 Rm;
    V3 tm;
    const V3 t0s{t0.x / k, t0.y / k, t0.z / k};
    mirror_start(X, n, rotor_to_matrix(normalize(rot0)), t0s, Rm, tm);
    sR.push_back(Rm);
    st.push_back(tm);
  }
  // LM from each start (refine_pose: the statuses of refine_absolute_pose), screened:
  // `screen` iterations from every start, then the rest of the iteration cap from the
  // unconverged starts within `margin` of the lowest screened rmse; the lowest rmse of the
  // successful ones wins
  const std::size_t S = sR.size();
  const int screen = std::min(screen_iterations, lms.max_iterations);
  LMSettings lmA = lms;
  lmA.max_iterations = screen;
  std::vector<PoseOut> po(S);
  std::vector<double> sc(S);
  double best_sc = INFINITY;
  for (std::size_t s = 0; s < S; ++s) {
    po[s] = refine_pose(cam, u, X, w, n, matrix_to_rotor(sR[s]), st[s], lmA, scr, scr.wtmp.data(), scr.itmp.data());
    ++res.starts;
    sc[s] = (po[s].status == OK || po[s].status == NO_CONVERGENCE) ? po[s].rmse : INFINITY;
    best_sc = std::min(best_sc, sc[s]);
  }
  if (lms.max_iterations > screen) {
    LMSettings lmB = lms;
    lmB.max_iterations = lms.max_iterations - screen;
    for (std::size_t s = 0; s < S; ++s) {
      if (po[s].status != NO_CONVERGENCE || !(sc[s] <= margin * best_sc)) continue;
      const std::int64_t its = po[s].iterations;
      po[s] = refine_pose(cam, u, X, w, n, po[s].rot, po[s].t, lmB, scr, scr.wtmp.data(), scr.itmp.data());
      po[s].iterations += its;
      ++res.starts;
    }
  }
  double best = INFINITY;
  std::size_t bi = 0;
  for (std::size_t s = 0; s < S; ++s) {
    const double e = po[s].status == OK ? po[s].rmse : INFINITY;
    if (e < best) {  // argmin: the first of the least
      best = e;
      bi = s;
    }
  }
  if (std::isfinite(best) && best < base_rmse) {
    res.chosen = true;
    res.pose = po[bi];
    // the winner's final weights and inlier mask: pnp_finish at its (final) pose again, as
    // its refine_pose wrote them before later starts reused the scratch
    Rot4 r = po[bi].rot;
    V3 tt = po[bi].t;
    double rm = 0.0;
    std::int64_t ni = 0;
    pnp_finish(cam, scr.view(cam, u, X, w, n), r, tt, rm, OK, lms.loss, lms.scale, weights_out, inl_out, ni);
    res.pose.t = k * res.pose.t;
  }
  return res;
}

}  // namespace pnp
}  // namespace gv
