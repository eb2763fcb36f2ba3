// Motors of projective GA Cl(3,0,1) (e0^2 = 0): even elements stored as
// (s, b23, b31, b12, b01, b02, b03, p). With eps = e0123 the motor is the dual quaternion
// M = R + eps E, R = (s, b23, b31, b12) and E = (p, -b01, -b02, -b03) in rotor coordinates
// (gavision/motor.py states the basis, the embeddings of points / lines / planes and the
// signs). A unit motor maps points by the sandwich, x -> R x R~ + t with t = 2 <E R~>_2.
//
// Every function mirrors the component kernel of the same name in gavision/motor.py (same
// formulas), so the native and the reference paths agree to rounding; the parity tests
// (tests/test_motor_native.py) pin them to 1e-12.
#pragma once
#include <cmath>
#include <cstdint>

#include "gavision/linalg.h"
#include "gavision/rotor.h"

// No `#pragma GCC optimize("fp-contract=off")` here: GCC does not inline a function whose
// optimize attributes differ from its caller's, so under it every motor op in a batch loop of
// cpp/bind/motor.cpp was an out-of-line call (and, while rotor.h kept its own pragma, every
// rotor op inside one). cpp/bind/motor.cpp is compiled with -ffp-contract=off and
// GV_FP_CONTRACT_OFF instead (CMakeLists.txt), as cpp/bind/rotor.cpp is.

namespace gv {
namespace motor {

inline void split(const double* c, double* r, double* e) {
  r[0] = c[0], r[1] = c[1], r[2] = c[2], r[3] = c[3];
  e[0] = c[7], e[1] = -c[4], e[2] = -c[5], e[3] = -c[6];
}

inline void join(const double* r, const double* e, double* o) {
  o[0] = r[0], o[1] = r[1], o[2] = r[2], o[3] = r[3];
  o[4] = -e[1], o[5] = -e[2], o[6] = -e[3], o[7] = e[0];
}

// R / |R|, then E / |R| minus its component along R (so <E R~>_0 = E . R = 0).
inline void normalise(const double* c, double* o) {
  double r[4], e[4];
  split(c, r, e);
  const double inv = 1.0 / std::sqrt(r[0] * r[0] + r[1] * r[1] + r[2] * r[2] + r[3] * r[3]);
  for (int k = 0; k < 4; ++k) r[k] = r[k] * inv, e[k] = e[k] * inv;
  const double d = e[0] * r[0] + e[1] * r[1] + e[2] * r[2] + e[3] * r[3];
  for (int k = 0; k < 4; ++k) e[k] = e[k] - d * r[k];
  join(r, e, o);
}

// (R1 + eps E1)(R2 + eps E2) = R1 R2 + eps (R1 E2 + E1 R2), renormalised.
inline void mul(const double* a, const double* b, double* o) {
  double r1[4], e1[4], r2[4], e2[4], r[4], x[4], y[4], e[4], m[8];
  split(a, r1, e1);
  split(b, r2, e2);
  rotor::mul(r1, r2, r);
  rotor::mul(r1, e2, x);
  rotor::mul(e1, r2, y);
  for (int k = 0; k < 4; ++k) e[k] = x[k] + y[k];
  join(r, e, m);
  normalise(m, o);
}

inline void translation(const double* c, double* t) {
  double r[4], e[4], u[4];
  split(c, r, e);
  const double rr[4] = {r[0], -r[1], -r[2], -r[3]};
  rotor::mul(e, rr, u);
  t[0] = 2.0 * u[1], t[1] = 2.0 * u[2], t[2] = 2.0 * u[3];
}

// R x R~ + t.
inline void apply_point(const double* c, const double* x, double* o) {
  double t[3], y[3];
  translation(c, t);
  rotor::apply(c, x, y);
  o[0] = y[0] + t[0], o[1] = y[1] + t[1], o[2] = y[2] + t[2];
}

// exp(A + eps V), A = (0, u), V = (0, v) with u = b[0:3], v = -b[3:6]:
// exp(A) + eps [(-(u.v) sinc th), v sinc th + (u.v) g(th) u], g = (cos th - sinc th) / th^2,
// Taylor branches below th = 1e-3 as the reference.
inline void exp(const double* b, double* o) {
  const double u[3] = {b[0], b[1], b[2]};
  const double v[3] = {-b[3], -b[4], -b[5]};
  const double th2 = u[0] * u[0] + u[1] * u[1] + u[2] * u[2];
  const double th = std::sqrt(th2);
  double sc, g;
  if (th < 1e-3) {
    sc = 1.0 - th2 / 6.0 + th2 * th2 / 120.0;
    g = -1.0 / 3.0 + th2 / 30.0;
  } else {
    sc = std::sin(th) / th;
    g = (std::cos(th) - std::sin(th) / th) / (th * th);
  }
  const double uv = u[0] * v[0] + u[1] * v[1] + u[2] * v[2];
  double r[4], e[4];
  rotor::exp(u, r);
  e[0] = -uv * sc;
  for (int k = 0; k < 3; ++k) e[k + 1] = v[k] * sc + uv * g * u[k];
  join(r, e, o);
}

// Principal log (s >= 0 first): v = E_v / sinc th + f(th) (u . E_v) u - E_s sinc(th) u,
// f = (cos th - th / sin th) / th^2; returns (u, -v).
inline void log(const double* c0, double* o) {
  double c[8];
  const double f0 = c0[0] < 0 ? -1.0 : 1.0;
  for (int k = 0; k < 8; ++k) c[k] = f0 * c0[k];
  double r[4], e[4], u[3];
  split(c, r, e);
  rotor::log(r, u);
  const double th2 = u[0] * u[0] + u[1] * u[1] + u[2] * u[2];
  const double th = std::sqrt(th2);
  double sc, f;
  if (th < 1e-3) {
    sc = 1.0 - th2 / 6.0 + th2 * th2 / 120.0;
    f = -2.0 / 3.0 + th2 / 45.0;
  } else {
    sc = std::sin(th) / th;
    f = (std::cos(th) - th / std::sin(th)) / (th * th);
  }
  const double ue = u[0] * e[1] + u[1] * e[2] + u[2] * e[3];
  o[0] = u[0], o[1] = u[1], o[2] = u[2];
  for (int k = 0; k < 3; ++k) o[3 + k] = -(e[k + 1] / sc + f * ue * u[k] - e[0] * sc * u[k]);
}

// One damped Gauss-Newton step of the centred motion fits (point_to_plane below,
// motor_estimate.h, point_to_plane.h): H += (1e-12 tr H + 1e-300) I in place, (omega, tau) =
// -H^-1 g by Cholesky, then R <- exp(omega) R (the rotor exp(-omega / 2), renormalised) and
// t_c <- t_c + tau. False (nothing moved) when the damped H is not positive definite; else
// *size = |omega| + |tau| / length, the reference's step size.
inline bool gn_step(double* H, const double* g, double* r, double* tc, double length, double* size) {
  double tr = 0;
  for (int k = 0; k < 6; ++k) tr += H[7 * k];
  const double damp = 1e-12 * tr + 1e-300;
  for (int k = 0; k < 6; ++k) H[7 * k] += damp;
  double step[6], mg[6];
  for (int k = 0; k < 6; ++k) mg[k] = -g[k];
  if (!la::cholesky_solve<6>(H, mg, step)) return false;
  double dr[4], nrm[4];
  rotor::exp(step, dr, -0.5);
  rotor::mul(dr, r, nrm);
  const double inv = 1.0 / std::sqrt(nrm[0] * nrm[0] + nrm[1] * nrm[1] + nrm[2] * nrm[2] + nrm[3] * nrm[3]);
  for (int k = 0; k < 4; ++k) r[k] = nrm[k] * inv;
  for (int k = 0; k < 3; ++k) tc[k] += step[3 + k];
  *size = std::sqrt(step[0] * step[0] + step[1] * step[1] + step[2] * step[2]) +
          std::sqrt(step[3] * step[3] + step[4] * step[4] + step[5] * step[5]) / length;
  return true;
}

// Back from the frames centred on ca (src) and c2 (dst): t = t_c + c2 - R ca R~; rc = R ca R~.
inline void uncentre(const double* r, const double* ca, const double* c2, const double* tc, double* t, double* rc) {
  rotor::apply(r, ca, rc);
  for (int k = 0; k < 3; ++k) t[k] = tc[k] + c2[k] - rc[k];
}

// Point-to-plane Gauss-Newton (gavision/motor_estimation.py, _solve with only
// point-to-plane pairs and the l2 loss): minimises sum_i w_i (n_i . (R x_i R~ + t) - d_i)^2,
// d_i = n_i . q_i, over R <- exp(omega) R, t <- t + tau, in frames centred on the weighted
// src mean c (dst following the motion), stopping per problem when
// |omega| + |tau| / L <= tol (L: the reference's RMS anchor radius). Outputs r, t, the
// iterations, converged, the information matrix H (6 x 6) and the squared residuals at
// the result, both evaluated in the frame where the motion maps c onto itself.
// A step whose damped normal matrix is not positive definite is not taken (the problem is
// then degenerate; the reference's LU step differs there, both report DEGENERATE).
inline void point_to_plane(std::int64_t n, const double* x, const double* q, const double* nr,
                           const double* w, const double* r0, const double* t0, int max_it,
                           double tol, double* r, double* t, std::int64_t* iters, bool* conv,
                           double* H, double* sq) {
  double sw = 0, ca[3] = {0, 0, 0}, cb[3] = {0, 0, 0};
  for (std::int64_t i = 0; i < n; ++i) {
    const double wi = w[i], d = nr[3 * i] * q[3 * i] + nr[3 * i + 1] * q[3 * i + 1] + nr[3 * i + 2] * q[3 * i + 2];
    sw += wi;
    for (int k = 0; k < 3; ++k) ca[k] += wi * x[3 * i + k], cb[k] += wi * nr[3 * i + k] * d;
  }
  if (!(sw > 0)) sw = 1.0;
  for (int k = 0; k < 3; ++k) ca[k] /= sw, cb[k] /= sw;
  double rad = 0;
  for (std::int64_t i = 0; i < n; ++i) {
    const double* ni = nr + 3 * i;
    const double d = ni[0] * (q[3 * i] - cb[0]) + ni[1] * (q[3 * i + 1] - cb[1]) + ni[2] * (q[3 * i + 2] - cb[2]);
    const double e0 = x[3 * i] - ca[0], e1 = x[3 * i + 1] - ca[1], e2 = x[3 * i + 2] - ca[2];
    rad += w[i] * (e0 * e0 + e1 * e1 + e2 * e2 + d * d);
  }
  double length = std::sqrt(rad / (2.0 * sw));
  if (!(length > 0)) length = 1.0;
  for (int k = 0; k < 4; ++k) r[k] = r0[k];
  // dst centre: where the start motion takes c; t_c = 0 there
  double rc[3], c2[3];
  rotor::apply(r, ca, rc);
  for (int k = 0; k < 3; ++k) c2[k] = rc[k] + t0[k];
  double tc[3] = {0, 0, 0};
  auto normal_eq = [&](double* h, double* g, double* s2, const double* cbf) {
    for (int k = 0; k < 36; ++k) h[k] = 0;
    for (int k = 0; k < 6; ++k) g[k] = 0;
    for (std::int64_t i = 0; i < n; ++i) {
      const double* ni = nr + 3 * i;
      const double xc[3] = {x[3 * i] - ca[0], x[3 * i + 1] - ca[1], x[3 * i + 2] - ca[2]};
      double y[3];
      rotor::apply(r, xc, y);
      const double dc = ni[0] * (q[3 * i] - cbf[0]) + ni[1] * (q[3 * i + 1] - cbf[1]) + ni[2] * (q[3 * i + 2] - cbf[2]);
      const double res = ni[0] * (y[0] + tc[0]) + ni[1] * (y[1] + tc[1]) + ni[2] * (y[2] + tc[2]) - dc;
      const double J[6] = {y[1] * ni[2] - y[2] * ni[1], y[2] * ni[0] - y[0] * ni[2], y[0] * ni[1] - y[1] * ni[0],
                           ni[0], ni[1], ni[2]};
      const double wi = w[i];
      for (int a = 0; a < 6; ++a) {
        g[a] += wi * J[a] * res;
        for (int b = 0; b <= a; ++b) h[6 * a + b] += wi * J[a] * J[b];
      }
      if (s2) s2[i] = res * res;
    }
    for (int a = 0; a < 6; ++a)
      for (int b = a + 1; b < 6; ++b) h[6 * a + b] = h[6 * b + a];
  };
  double h[36], g[6];
  *iters = 0;
  *conv = false;
  for (int it = 0; it < max_it && !*conv; ++it) {
    normal_eq(h, g, nullptr, c2);
    double size;
    *iters += 1;
    if (!gn_step(h, g, r, tc, length, &size)) break;
    *conv = size <= tol;
  }
  // back to the original frames, then the information matrix where t_c = 0
  uncentre(r, ca, c2, tc, t, rc);
  for (int k = 0; k < 3; ++k) c2[k] = rc[k] + t[k], tc[k] = 0.0;
  normal_eq(H, g, sq, c2);
  if (r[0] < 0)
    for (int k = 0; k < 4; ++k) r[k] = -r[k];
}

}  // namespace motor
}  // namespace gv

