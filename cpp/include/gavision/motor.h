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

#include "gavision/rotor.h"

#if defined(__GNUC__) && !defined(__clang__)
#pragma GCC push_options
#pragma GCC optimize("fp-contract=off")
#endif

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

}  // namespace motor
}  // namespace gv

#if defined(__GNUC__) && !defined(__clang__)
#pragma GCC pop_options
#endif
