// Point-to-plane rigid refinement (the inner step of point-to-plane ICP), the whole of
// gavision.refine_rigid(..., dst_normals=...) on one problem: input checks, the
// point-to-point start, Gauss-Newton / IRLS to convergence, the information matrix, the
// conditioning and the statuses (gavision/motor_estimation.py, refine_point_to_plane with
// _solve / _gauss_newton / _finish, is the array-API reference; tests/test_motor_native.py
// ties the two to tolerance).
//
// Cost: sum_i w_i rho((n_i . (R x_i R~ + t) - d_i)^2), n_i = unit normal at q_i, d_i = n_i . q_i,
// rho the robust loss (l2, huber, cauchy; IRLS weights rho'(r^2)). Steps R <- exp(omega) R,
// t <- t + tau solve (H + 1e-12 tr(H) I) (omega, tau) = -g with
//   H = sum_i w_i J_i J_i^T, g = sum_i w_i J_i r_i, J_i = (y_i x n_i, n_i), y_i = R (x_i - c),
// in frames centred on the weighted src mean c (dst shifted by R c + t), so neither the
// Jacobians nor H see the offsets of the data. One pass over the points per iteration
// gives the residuals, the IRLS weights at the current iterate, H and g (upper triangle in
// vector lanes over a structure-of-arrays copy); the pass after the last step gives the
// result's H, squared residuals and weights. Stops when |omega| + |tau| / L <= tol
// (L: RMS anchor radius, as the reference).
#pragma once
#include <cmath>
#include <cstdint>
#include <vector>

#include "gavision/common.h"
#include "gavision/linalg.h"
#include "gavision/motor.h"
#include "gavision/rigid.h"
#include "gavision/rotor.h"

namespace gv {
namespace p2pl {

using rigid::kLanes;
using rigid::lane_sum;
using rigid::splat;
using rigid::vd;

enum Loss : int { L2 = 0, HUBER = 1, CAUCHY = 2 };
// input flags (the caller raises the reference's typed error for the first that is set)
enum Flag : int { SRC_NONFINITE = 1, DST_NONFINITE = 2, NORMALS_NONFINITE = 4, ZERO_NORMAL = 8,
                  WEIGHTS_NONFINITE = 16, WEIGHTS_NEGATIVE = 32 };

struct Result {
  double r[4], t[3];
  double rmse = 0, cond = 0;
  std::int64_t iters = 0, num_inliers = 0;
  std::int32_t status = OK;
  bool conv = false;
  int flags = 0;
};

// Eigenvalues (ascending) of a symmetric N x N matrix by cyclic Jacobi rotations.
template <int N>
inline void eigvalsh(const double* A, double* vals) {
  double a[N * N], V[N * N];
  for (int i = 0; i < N; ++i)
    for (int j = 0; j < N; ++j) a[N * i + j] = 0.5 * (A[N * i + j] + A[N * j + i]);
  la::jacobi_eig(a, N, V, 60, 1e-36);
  for (int i = 0; i < N; ++i) vals[i] = a[N * i + i];
  for (int i = 1; i < N; ++i)
    for (int j = i; j > 0 && vals[j] < vals[j - 1]; --j) {
      const double x = vals[j];
      vals[j] = vals[j - 1];
      vals[j - 1] = x;
    }
}

// lambda_min / lambda_max of the Jacobi-scaled H in [0, 1] (0 when a diagonal entry is not
// positive): gavision.motor_estimation._conditioning.
inline double conditioning(const double* h) {
  double s[6], hs[36], ev[6];
  for (int k = 0; k < 6; ++k) {
    if (!(h[7 * k] > 0)) return 0.0;
    s[k] = 1.0 / std::sqrt(h[7 * k]);
  }
  for (int a = 0; a < 6; ++a)
    for (int b = 0; b < 6; ++b) hs[6 * a + b] = h[6 * a + b] * s[a] * s[b];
  eigvalsh<6>(hs, ev);
  const double c = ev[0] / (ev[5] > 0 ? ev[5] : 1.0);
  return c < 0 ? 0.0 : (c > 1 ? 1.0 : c);
}

// The per-problem working copy: centred src (3), unit normals (3), offsets d_i - n_i . c2,
// The status of a finished fit (the reference's order): NON_FINITE where the cost, r or t
// is not finite (r, t then the identity), DEGENERATE where cond < degenerate_tol,
// NO_CONVERGENCE, else OK; r (4) and t (3) copied to r_out, t_out.
inline std::int32_t finish(double cost, double cond, double degenerate_tol, bool conv, double* r, double* t,
                           double* r_out, double* t_out) {
  double chk = cost * 0.0;
  for (int k = 0; k < 4; ++k) chk += r[k] * 0.0;
  for (int k = 0; k < 3; ++k) chk += t[k] * 0.0;
  std::int32_t status = OK;
  if (!(chk == 0.0)) {
    status = NON_FINITE;
    r[0] = 1.0, r[1] = r[2] = r[3] = 0.0;
    t[0] = t[1] = t[2] = 0.0;
  } else if (cond < degenerate_tol) {
    status = DEGENERATE;
  } else if (!conv) {
    status = NO_CONVERGENCE;
  }
  for (int k = 0; k < 4; ++k) r_out[k] = r[k];
  for (int k = 0; k < 3; ++k) t_out[k] = t[k];
  return status;
}

// prior weights, as structure of arrays padded to a multiple of kLanes with weight 0.
struct Work {
  std::vector<double> buf;
  std::int64_t n = 0, np = 0;
  double* x[3];
  double* nr[3];
  double* d;
  double* w;
  void resize(std::int64_t m) {
    n = m;
    np = (m + kLanes - 1) / kLanes * kLanes;
    if (np == 0) np = kLanes;
    if (buf.size() < std::size_t(8 * np)) buf.resize(std::size_t(8 * np));  // every entry is written
    for (int k = 0; k < 3; ++k) x[k] = buf.data() + k * np, nr[k] = buf.data() + (3 + k) * np;
    d = buf.data() + 6 * np;
    w = buf.data() + 7 * np;
  }
};

struct Sums {
  double h[21], g[6];  // upper triangle of H row by row, g
};

inline int tri(int a, int b) { return a * 6 - a * (a - 1) / 2 + (b - a); }  // a <= b

// Centring done by the first pass (pass 2 of the data): src centred on ca in place, offsets of the dst
// frame centred on c2 from dq; rad accumulates sum w (|x - ca|^2 + (d_i - n_i . cb)^2).
struct Centring {
  const double* dq;
  const double *ca, *cb, *c2;
  double rad = 0.0;
};

// One pass at (R (row-major 3 x 3), tc): H, g with IRLS weights at this iterate; with
// sq_out / w_out also the squared residuals and the weights (first n entries). With
// CENTRE it first centres each block in place (the first pass: one read of the data less).
template <int LOSS, bool CENTRE = false>
inline void pass(Work& wk, const double* R, const double* tc, double scale, Sums& s,
                 double* sq_out, double* w_out, Centring* cen = nullptr) {
  vd acc[27];
  for (auto& v : acc) v = splat(0.0);
  vd rad_acc = splat(0.0);
  vd rm[9];
  for (int k = 0; k < 9; ++k) rm[k] = splat(R[k]);
  const vd t0 = splat(tc[0]), t1 = splat(tc[1]), t2 = splat(tc[2]);
  const vd c2 = splat(scale * scale), cs = splat(scale), one = splat(1.0);
  for (std::int64_t i = 0; i < wk.np; i += kLanes) {
    vd x0, x1, x2, n0, n1, n2, dd, ww;
    __builtin_memcpy(&x0, wk.x[0] + i, sizeof(vd));
    __builtin_memcpy(&x1, wk.x[1] + i, sizeof(vd));
    __builtin_memcpy(&x2, wk.x[2] + i, sizeof(vd));
    __builtin_memcpy(&n0, wk.nr[0] + i, sizeof(vd));
    __builtin_memcpy(&n1, wk.nr[1] + i, sizeof(vd));
    __builtin_memcpy(&n2, wk.nr[2] + i, sizeof(vd));
    __builtin_memcpy(&dd, wk.d + i, sizeof(vd));
    __builtin_memcpy(&ww, wk.w + i, sizeof(vd));
    if constexpr (CENTRE) {
      x0 = x0 - splat(cen->ca[0]), x1 = x1 - splat(cen->ca[1]), x2 = x2 - splat(cen->ca[2]);
      vd di;
      __builtin_memcpy(&di, cen->dq + i, sizeof(vd));
      const vd dc = di - (n0 * splat(cen->cb[0]) + n1 * splat(cen->cb[1]) + n2 * splat(cen->cb[2]));
      dd = di - (n0 * splat(cen->c2[0]) + n1 * splat(cen->c2[1]) + n2 * splat(cen->c2[2]));
      __builtin_memcpy(wk.x[0] + i, &x0, sizeof(vd));
      __builtin_memcpy(wk.x[1] + i, &x1, sizeof(vd));
      __builtin_memcpy(wk.x[2] + i, &x2, sizeof(vd));
      __builtin_memcpy(wk.d + i, &dd, sizeof(vd));
      rad_acc += ww * (x0 * x0 + x1 * x1 + x2 * x2 + dc * dc);
    }
    const vd y0 = x0 * rm[0] + x1 * rm[1] + x2 * rm[2];
    const vd y1 = x0 * rm[3] + x1 * rm[4] + x2 * rm[5];
    const vd y2 = x0 * rm[6] + x1 * rm[7] + x2 * rm[8];
    const vd res = (n0 * (y0 + t0) + n1 * (y1 + t1) + n2 * (y2 + t2)) - dd;
    const vd sq = res * res;
    if constexpr (LOSS == CAUCHY) {
      ww = ww * (one / (one + sq / c2));
    } else if constexpr (LOSS == HUBER) {
      vd rr;
      for (int l = 0; l < kLanes; ++l) rr[l] = std::sqrt(sq[l]);
      for (int l = 0; l < kLanes; ++l) ww[l] = rr[l] <= cs[l] ? ww[l] : ww[l] * (cs[l] / (rr[l] > 0 ? rr[l] : 1.0));
    }
    const vd J[6] = {y1 * n2 - y2 * n1, y2 * n0 - y0 * n2, y0 * n1 - y1 * n0, n0, n1, n2};
    int k = 0;
    for (int a = 0; a < 6; ++a) {
      const vd wa = ww * J[a];
      for (int b = a; b < 6; ++b) acc[k++] += wa * J[b];
      acc[21 + a] += wa * res;
    }
    if (sq_out) {
      for (int l = 0; l < kLanes && i + l < wk.n; ++l) sq_out[i + l] = sq[l], w_out[i + l] = ww[l];
    }
  }
  for (int k = 0; k < 21; ++k) s.h[k] = lane_sum(acc[k]);
  for (int k = 0; k < 6; ++k) s.g[k] = lane_sum(acc[21 + k]);
  if constexpr (CENTRE) cen->rad = lane_sum(rad_acc);
}

inline void full(const Sums& s, double* H) {
  for (int a = 0; a < 6; ++a)
    for (int b = a; b < 6; ++b) H[6 * a + b] = H[6 * b + a] = s.h[tri(a, b)];
}

inline vd load(const double* p) {
  vd v;
  __builtin_memcpy(&v, p, sizeof(vd));
  return v;
}
inline void store(double* p, vd v) { __builtin_memcpy(p, &v, sizeof(vd)); }

// Pass 1: checks (flags), unit normals n_i = m_i / |m_i|, offsets d_i = m_i . q_i / |m_i|,
// the prior weights and the raw src into wk (structure of arrays, in vector lanes), and the
// weighted sums of the anchors. Returns false when a flag is set.
template <class T>
inline bool prepare(std::int64_t n, const T* x, const T* q, const T* nr, const T* w, Work& wk,
                    double* sa, double* sb, double& sw, int& flags, std::vector<double>& dq) {
  wk.resize(n);
  if (dq.size() < std::size_t(wk.np)) dq.resize(std::size_t(wk.np));
  const vd zero = splat(0.0), one = splat(1.0);
  vd pa = zero, pb = zero, pm = zero, pw = zero, mn = splat(1.0), wmin = zero;
  vd s = zero, a0s = zero, a1s = zero, a2s = zero, b0s = zero, b1s = zero, b2s = zero;
  T tx[3 * kLanes], tq[3 * kLanes], tn[3 * kLanes], tw[kLanes];
  for (std::int64_t i = 0; i < wk.np; i += kLanes) {
    const T *px = x + 3 * i, *pq = q + 3 * i, *pn = nr + 3 * i, *pwt = w ? w + i : nullptr;
    if (n - i < kLanes) {  // tail: padded with weight-zero points on a unit normal
      const std::int64_t rem = n - i;
      for (int l = 0; l < kLanes; ++l) {
        for (int c = 0; c < 3; ++c) {
          tx[3 * l + c] = l < rem ? px[3 * l + c] : T(0);
          tq[3 * l + c] = l < rem ? pq[3 * l + c] : T(0);
          tn[3 * l + c] = l < rem ? pn[3 * l + c] : T(c == 0);
        }
        tw[l] = l < rem ? (w ? pwt[l] : T(1)) : T(0);
      }
      px = tx, pq = tq, pn = tn, pwt = tw;
    }
    const vd a0 = rigid::strided(px, 3), a1 = rigid::strided(px + 1, 3), a2 = rigid::strided(px + 2, 3);
    const vd b0 = rigid::strided(pq, 3), b1 = rigid::strided(pq + 1, 3), b2 = rigid::strided(pq + 2, 3);
    const vd m0 = rigid::strided(pn, 3), m1 = rigid::strided(pn + 1, 3), m2 = rigid::strided(pn + 2, 3);
    const vd wv = pwt ? rigid::strided(pwt, 1) : one;
    pa += a0 * 0.0 + a1 * 0.0 + a2 * 0.0;  // NaN iff a coordinate is NaN or infinite
    pb += b0 * 0.0 + b1 * 0.0 + b2 * 0.0;
    pm += m0 * 0.0 + m1 * 0.0 + m2 * 0.0;
    pw += wv * 0.0;
    wmin = wv < wmin ? wv : wmin;
    const vd ln2 = m0 * m0 + m1 * m1 + m2 * m2;
    mn = ln2 < mn ? ln2 : mn;
    vd ln;
    for (int l = 0; l < kLanes; ++l) ln[l] = std::sqrt(ln2[l]);
    const vd inv = one / ln;
    const vd u0 = m0 * inv, u1 = m1 * inv, u2 = m2 * inv;
    const vd di = (m0 * b0 + m1 * b1 + m2 * b2) * inv;
    store(wk.x[0] + i, a0), store(wk.x[1] + i, a1), store(wk.x[2] + i, a2);
    store(wk.nr[0] + i, u0), store(wk.nr[1] + i, u1), store(wk.nr[2] + i, u2);
    store(dq.data() + i, di);
    store(wk.w + i, wv);
    s += wv;
    a0s += wv * a0, a1s += wv * a1, a2s += wv * a2;
    const vd wd = wv * di;
    b0s += wd * u0, b1s += wd * u1, b2s += wd * u2;
  }
  int fl = 0;
  if (!(lane_sum(pa) == 0.0)) fl |= SRC_NONFINITE;
  if (!(lane_sum(pb) == 0.0)) fl |= DST_NONFINITE;
  if (!(lane_sum(pm) == 0.0)) fl |= NORMALS_NONFINITE;
  if (!fl && !(rigid::lane_max(-mn) < 0.0)) fl |= ZERO_NORMAL;  // min |m|^2 > 0
  if (!(lane_sum(pw) == 0.0)) fl |= WEIGHTS_NONFINITE;
  else if (rigid::lane_max(-wmin) > 0.0) fl |= WEIGHTS_NEGATIVE;
  flags = fl;
  if (fl) return false;
  sw = lane_sum(s);
  sa[0] = lane_sum(a0s), sa[1] = lane_sum(a1s), sa[2] = lane_sum(a2s);
  sb[0] = lane_sum(b0s), sb[1] = lane_sum(b1s), sb[2] = lane_sum(b2s);
  return true;
}

// The whole refinement of one problem. init (r0, t0) or null (then the weighted
// point-to-point closed form of rigid.h starts it). sq_out, w_out, inl_out: (n).
template <class T>
inline Result refine(std::int64_t n, const T* x, const T* q, const T* nr, const T* w,
                     const double* r0, const double* t0, int loss, double scale, int max_it,
                     double tol, double degenerate_tol, double* sq_out, double* w_out,
                     bool* inl_out, Work& wk, std::vector<double>& dq) {
  Result res;
  double ca[3], cb[3], sw;
  if (!prepare(n, x, q, nr, w, wk, ca, cb, sw, res.flags, dq)) return res;
  if (!(sw > 0)) sw = 1.0;
  for (int k = 0; k < 3; ++k) ca[k] /= sw, cb[k] /= sw;
  double r[4], t[3];
  if (r0) {
    for (int k = 0; k < 4; ++k) r[k] = r0[k];
    for (int k = 0; k < 3; ++k) t[k] = t0[k];
  } else {
    const rigid::Fit f = rigid::fit(x, q, w, n, rigid::RIGID, false, false);
    for (int k = 0; k < 4; ++k) r[k] = f.q[k];
    for (int k = 0; k < 3; ++k) t[k] = f.t[k];
  }
  // dst frame centred on c2 = R c + t (where the start takes c): offsets d_i - n_i . c2, tc = 0
  double rc[3], c2[3], tc[3] = {0, 0, 0};
  rotor::apply(r, ca, rc);
  for (int k = 0; k < 3; ++k) c2[k] = rc[k] + t[k];
  auto run = [&](const double* R, double* sq, double* wo, Sums& s, Centring* cen) {
    if (cen) {  // the first pass also centres the data
      if (loss == CAUCHY)
        pass<CAUCHY, true>(wk, R, tc, scale, s, sq, wo, cen);
      else if (loss == HUBER)
        pass<HUBER, true>(wk, R, tc, scale, s, sq, wo, cen);
      else
        pass<L2, true>(wk, R, tc, scale, s, sq, wo, cen);
    } else if (loss == CAUCHY) {
      pass<CAUCHY>(wk, R, tc, scale, s, sq, wo);
    } else if (loss == HUBER) {
      pass<HUBER>(wk, R, tc, scale, s, sq, wo);
    } else {
      pass<L2>(wk, R, tc, scale, s, sq, wo);
    }
  };
  double R[9], H[36];
  Sums s;
  rotor::to_matrix(r, R, true);
  bool last = max_it <= 0;
  Centring cen{dq.data(), ca, cb, c2};
  run(R, last ? sq_out : nullptr, last ? w_out : nullptr, s, &cen);
  double length = std::sqrt(cen.rad / (2.0 * sw));
  if (!(length > 0)) length = 1.0;
  for (int it = 0; it < max_it; ++it) {
    full(s, H);
    res.iters += 1;
    double size;
    const bool solved = motor::gn_step(H, s.g, r, tc, length, &size);
    if (solved) res.conv = size <= tol;
    last = !solved || res.conv || it + 1 == max_it;
    rotor::to_matrix(r, R, true);
    run(R, last ? sq_out : nullptr, last ? w_out : nullptr, s, nullptr);
    if (last) break;
  }
  full(s, H);
  motor::uncentre(r, ca, c2, tc, t, rc);
  if (r[0] < 0)
    for (int k = 0; k < 4; ++k) r[k] = -r[k];
  double cost = 0, ws = 0;
  const double cut = loss == L2 ? -1.0 : 9.0 * scale * scale;
  std::int64_t ninl = 0;
  for (std::int64_t i = 0; i < n; ++i) {
    cost += w_out[i] * sq_out[i];
    ws += w_out[i];
    const bool in = wk.w[i] > 0 && (loss == L2 ? w_out[i] > 0 : sq_out[i] <= cut);
    inl_out[i] = in;
    ninl += in;
  }
  res.num_inliers = ninl;
  res.rmse = std::sqrt(cost / (ws > 0 ? ws : 1.0));
  res.cond = conditioning(H);
  res.status = finish(cost, res.cond, degenerate_tol, res.conv, r, t, res.r, res.t);
  return res;
}

}  // namespace p2pl
}  // namespace gv
