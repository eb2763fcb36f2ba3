// Rotation, rigid motion and similarity from 3D-3D correspondences (tgt_from_src):
//
//     b_i ~ s R a_i R~ + t,   minimise sum_i w_i |b_i - (s R a_i R~ + t)|^2.
//
// * Moments: one pass over the points shifted by the first point (so offsets cancel before
//   the products), centred afterwards; when that centring still loses more than a factor
//   64 (sum w |a - p|^2 > 64 sum w |a - abar|^2) the problem is re-read shifted by its
//   means (the two-pass shifted-data algorithm, Chan, Golub and LeVeque 1983). Partial
//   moments about one common pivot are plain sums, so blocks merge exactly.
// * Rotor: QCP on Horn's K (qcp.h; Horn 1987, Theobald 2005). Rigid: t = bbar - s R abar.
//   Similarity: Umeyama's s = lambda_1 / sum w |a - abar|^2 (Umeyama 1991).
// * Reciprocal frame (exact, three pairs): psi_X = X + b_k X a^k, X in {1, e23, e31, e12},
//   i.e. Shepperd's method on M = B A^-1 (rotor.h); three-point rigid: frames
//   (p2 - p1, p3 - p1, (p2 - p1) x (p3 - p1)) on both sides.
// * refine_rigid: IRLS with the weights w_i rho'(r_i^2) of gavision.losses.
//
// * estimate(): the whole public estimate_rotation / estimate_rigid on one problem --
//   input checks, power-of-two rescaling, moments, QCP, reflection check (from K's
//   smallest root, qcp.h), rmse, statuses -- in one pass over the points in the common
//   case (a second only for out-of-range magnitudes, a far first point, or noise-free
//   data whose rmse the moments cannot resolve).
//
// Accumulation is in double for float and double input (four / two vector lanes, see
// pass_block). Status codes follow gavision.Status; a NaN anywhere gives NON_FINITE with
// finite outputs.
#pragma once
#include <cmath>
#include <cstdint>

#include "gavision/common.h"
#include "gavision/linalg.h"
#include "gavision/qcp.h"
#include "gavision/rotor.h"

namespace gv {
namespace rigid {

enum Mode : int { ROTATION = 0, RIGID = 1, SIMILARITY = 2 };
constexpr double kCancel = 64.0;
constexpr double kEps32 = 1.1920928955078125e-07;

struct Moments {
  double h[9];
  double ma[3], mb[3];
  double wsum, ga, gb;
};

// ---------------------------------------------------------------------------------------
// One pass over the points. Points are read kLanes at a time, de-interleaved into one
// vector per coordinate (converted to double, shifted by the pivot, optionally multiplied
// by an exact power of two), and accumulated into kLanes independent partial sums per
// moment held in vector registers (GCC vector extensions: ymm with AVX, xmm otherwise),
// so the loop is vectorised without -ffast-math (nothing is reassociated: the lanes are
// separate sums, added in a fixed order at the end). Blocks of kBlock points are summed
// separately and added (every block's partial moments are about the same pivot, so the
// merge is exact); the summation error grows with the block count, not with N. The same
// pass records what the input checks need: max |x| of src and dst (the power-of-two
// rescaling), and for weights the minimum, the maximum, the count of positive ones and a
// NaN probe (sum w * 0).
#if defined(__AVX__)
constexpr int kLanes = 4;
#else
constexpr int kLanes = 2;
#endif
typedef double vd __attribute__((vector_size(8 * kLanes)));
constexpr std::int64_t kBlock = 4096;

struct Scan {
  double amax = 0.0, bmax = 0.0;  // max |a|, max |b| of the raw input (NaN ignored)
  double wmin = 0.0, wmax = 0.0;  // of the weights (0, 0 without weights)
  double wprobe = 0.0;            // sum w * 0: NaN iff some weight is NaN or infinite
  std::int64_t nnz = 0;           // weights > 0 (n without weights)
};

inline vd splat(double x) {
  vd v;
  for (int l = 0; l < kLanes; ++l) v[l] = x;
  return v;
}
template <class T>
inline vd strided(const T* p, int stride) {
  vd v;
  for (int l = 0; l < kLanes; ++l) v[l] = double(p[stride * l]);
  return v;
}
inline double lane_sum(vd v) {
  if (kLanes == 4) return (v[0] + v[1]) + (v[2 % kLanes] + v[3 % kLanes]);
  return v[0] + v[1];
}
inline vd vabs(vd x) { return x < 0 ? -x : x; }
inline vd vmax(vd x, vd m) { return x > m ? x : m; }
inline double lane_max(vd v) {
  double m = v[0];
  for (int l = 1; l < kLanes; ++l) m = v[l] > m ? v[l] : m;
  return m;
}

// ONES: no weights and sa = sw = 1 (the common case: w_i = 1, and the products fold away).
template <class T, class W, bool SCAN, bool ONES>
inline void pass_block(const T* a, const T* b, const W* w, std::int64_t m, const double* pa,
                       const double* pb, double sa_in, double sw_in, double* out, Scan* scan,
                       bool* positive) {
  const vd sa = splat(ONES ? 1.0 : sa_in), sw = splat(ONES ? 1.0 : sw_in);
  const vd pa0 = splat(pa[0]), pa1 = splat(pa[1]), pa2 = splat(pa[2]);
  const vd pb0 = splat(pb[0]), pb1 = splat(pb[1]), pb2 = splat(pb[2]);
  const vd zero = splat(0.0), one = splat(1.0);
  vd acc[18];
  for (int k = 0; k < 18; ++k) acc[k] = zero;
  vd am = zero, bm = zero, wn = zero, wx = zero, wp = zero, nz = zero;
  // the tail (fewer than kLanes points) is padded with points that add nothing: the
  // pivots (unweighted, unit scaling: shifted, they are exactly zero) or weight zero
  T ta[3 * kLanes], tb[3 * kLanes];
  W tw[kLanes];
  for (std::int64_t i = 0; i < m; i += kLanes) {
    const T* p = a + 3 * i;
    const T* q = b + 3 * i;
    const W* r = w ? w + i : nullptr;
    if (m - i < kLanes) {
      const int rem = int(m - i);
      for (int l = 0; l < kLanes; ++l)
        for (int c = 0; c < 3; ++c) {
          ta[3 * l + c] = l < rem ? p[3 * l + c] : (ONES ? T(pa[c]) : T(0));
          tb[3 * l + c] = l < rem ? q[3 * l + c] : (ONES ? T(pb[c]) : T(0));
        }
      for (int l = 0; l < kLanes; ++l) tw[l] = l < rem ? (w ? r[l] : W(1)) : W(0);
      p = ta, q = tb, r = tw;
    }
    vd x0 = strided(p, 3), x1 = strided(p + 1, 3), x2 = strided(p + 2, 3);
    vd y0 = strided(q, 3), y1 = strided(q + 1, 3), y2 = strided(q + 2, 3);
    vd ww = one;
    if (!ONES) ww = r ? strided(r, 1) : one;
    if (SCAN) {
      am = vmax(vmax(vmax(vabs(x0), vabs(x1)), vabs(x2)), am);
      bm = vmax(vmax(vmax(vabs(y0), vabs(y1)), vabs(y2)), bm);
      if (!ONES && w) {
        wn = ww < wn ? ww : wn;
        wx = ww > wx ? ww : wx;
        wp += ww * 0.0;
        nz += ww > 0 ? one : zero;
        if (positive) {
          const int rem = m - i < kLanes ? int(m - i) : kLanes;
          for (int l = 0; l < rem; ++l) positive[i + l] = ww[l] > 0;
        }
      }
    }
    const vd a0 = x0 * sa - pa0, a1 = x1 * sa - pa1, a2 = x2 * sa - pa2;
    const vd b0 = y0 * sa - pb0, b1 = y1 * sa - pb1, b2 = y2 * sa - pb2;
    const vd wi = ONES ? one : ww * sw;
    const vd wa0 = wi * a0, wa1 = wi * a1, wa2 = wi * a2;
    acc[0] += wa0 * b0, acc[1] += wa0 * b1, acc[2] += wa0 * b2;
    acc[3] += wa1 * b0, acc[4] += wa1 * b1, acc[5] += wa1 * b2;
    acc[6] += wa2 * b0, acc[7] += wa2 * b1, acc[8] += wa2 * b2;
    acc[9] += wa0, acc[10] += wa1, acc[11] += wa2;
    acc[12] += wi * b0, acc[13] += wi * b1, acc[14] += wi * b2;
    acc[15] += (wa0 * a0 + wa1 * a1) + wa2 * a2;
    acc[16] += wi * ((b0 * b0 + b1 * b1) + b2 * b2);
    if (!ONES) acc[17] += wi;
  }
  for (int k = 0; k < 18; ++k) out[k] = lane_sum(acc[k]);
  if (ONES) out[17] = double(m);
  if (SCAN) {
    const double amx = lane_max(am), bmx = lane_max(bm);
    scan->amax = amx > scan->amax ? amx : scan->amax;
    scan->bmax = bmx > scan->bmax ? bmx : scan->bmax;
    for (int l = 0; l < kLanes; ++l) {
      scan->wmin = wn[l] < scan->wmin ? wn[l] : scan->wmin;
      scan->wmax = wx[l] > scan->wmax ? wx[l] : scan->wmax;
      scan->wprobe += wp[l];
      scan->nnz += std::int64_t(nz[l]);
    }
  }
}

template <class T, class W>
inline void pass_any(const T* a, const T* b, const W* w, std::int64_t m, const double* pa, const double* pb,
                     double sa, double sw, double* out, Scan* scan, bool* positive) {
  const bool ones = !w && sa == 1.0 && sw == 1.0;
  if (scan) {
    if (ones) pass_block<T, W, true, true>(a, b, w, m, pa, pb, sa, sw, out, scan, positive);
    else pass_block<T, W, true, false>(a, b, w, m, pa, pb, sa, sw, out, scan, positive);
  } else {
    if (ones) pass_block<T, W, false, true>(a, b, w, m, pa, pb, sa, sw, out, scan, positive);
    else pass_block<T, W, false, false>(a, b, w, m, pa, pb, sa, sw, out, scan, positive);
  }
}

// Raw moments of (sa a - pa), (sa b - pb) with weights sw w: out[0..8] H = sum w a b^T,
// [9..11] sum w a, [12..14] sum w b, [15] sum w |a|^2, [16] sum w |b|^2, [17] sum w.
// scan (optional) collects the input checks; positive (optional, n) gets w > 0.
template <class T, class W>
inline void raw_moments(const T* a, const T* b, const W* w, std::int64_t n, const double* pa,
                        const double* pb, double* out, double sa = 1.0, double sw = 1.0,
                        Scan* scan = nullptr, bool* positive = nullptr) {
  if (scan) *scan = Scan{};
  if (n <= kBlock) {
    pass_any(a, b, w, n, pa, pb, sa, sw, out, scan, positive);
  } else {
    for (int k = 0; k < 18; ++k) out[k] = 0.0;
    double part[18];
    for (std::int64_t lo = 0; lo < n; lo += kBlock) {
      const std::int64_t m = n - lo < kBlock ? n - lo : kBlock;
      const W* wl = w ? w + lo : static_cast<const W*>(nullptr);
      pass_any(a + 3 * lo, b + 3 * lo, wl, m, pa, pb, sa, sw, part, scan, positive ? positive + lo : nullptr);
      for (int k = 0; k < 18; ++k) out[k] += part[k];
    }
  }
  if (scan && !w) scan->nnz = n;
}

// Centre raw moments about pivots pa, pb: H - s_a s_b^T / W, G - |s|^2 / W, means.
inline void centre(const double* raw, const double* pa, const double* pb, Moments& m) {
  const double W = raw[17];
  const double inv = W > 0 ? 1.0 / W : 0.0;
  double da[3], db[3];
  for (int i = 0; i < 3; ++i) da[i] = raw[9 + i] * inv, db[i] = raw[12 + i] * inv;
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j) m.h[3 * i + j] = raw[3 * i + j] - da[i] * raw[12 + j];
  m.ga = raw[15] - (da[0] * raw[9] + da[1] * raw[10] + da[2] * raw[11]);
  m.gb = raw[16] - (db[0] * raw[12] + db[1] * raw[13] + db[2] * raw[14]);
  for (int i = 0; i < 3; ++i) {
    m.ma[i] = W > 0 ? pa[i] + da[i] : 0.0;
    m.mb[i] = W > 0 ? pb[i] + db[i] : 0.0;
  }
  m.wsum = W;
}

// Weighted moments of (sa a, sa b) with weights sw w (w may be null: all ones).
// center = false: raw moments about 0. scan / positive: as raw_moments (first pass only).
template <class T, class W>
inline Moments moments(const T* a, const T* b, const W* w, std::int64_t n, bool center,
                       double sa = 1.0, double sw = 1.0, Scan* scan = nullptr,
                       bool* positive = nullptr) {
  Moments m;
  double raw[18];
  const double zero[3] = {0, 0, 0};
  if (!center || n == 0) {
    raw_moments(a, b, w, n, zero, zero, raw, sa, sw, scan, positive);
    for (int k = 0; k < 9; ++k) m.h[k] = raw[k];
    for (int k = 0; k < 3; ++k) m.ma[k] = m.mb[k] = 0.0;
    m.ga = raw[15], m.gb = raw[16], m.wsum = raw[17];
    return m;
  }
  double pa[3] = {double(a[0]) * sa, double(a[1]) * sa, double(a[2]) * sa};
  double pb[3] = {double(b[0]) * sa, double(b[1]) * sa, double(b[2]) * sa};
  raw_moments(a, b, w, n, pa, pb, raw, sa, sw, scan, positive);
  centre(raw, pa, pb, m);
  if (raw[15] > kCancel * m.ga || raw[16] > kCancel * m.gb) {
    // the first point is far from the mean: re-read shifted by the (accurate) means
    double qa[3] = {m.ma[0], m.ma[1], m.ma[2]}, qb[3] = {m.mb[0], m.mb[1], m.mb[2]};
    raw_moments(a, b, w, n, qa, qb, raw, sa, sw);
    centre(raw, qa, qb, m);
  }
  if (m.ga < 0) m.ga = 0.0;
  if (m.gb < 0) m.gb = 0.0;
  return m;
}

struct Fit {
  double q[4];
  double t[3];
  double s;
  double rmse;
  double cond;
  double lambda;
  std::int32_t status;
  std::int64_t nnz;
};

// sum w |(b - mb) - s R (a - ma)|^2 of (sa a, sa b) with weights sw w (centred, so
// offsets cancel before the rotation); the same lane layout as pass_block.
template <class T, class W>
inline double weighted_sq_sum(const T* a, const T* b, const W* w, std::int64_t n, const double* q,
                              double s, const double* ma, const double* mb, double sa = 1.0,
                              double sw = 1.0) {
  double r[9];
  rotor::to_matrix(q, r, true);
  for (double& x : r) x *= s;
  vd rv[9];
  for (int k = 0; k < 9; ++k) rv[k] = splat(r[k]);
  const vd va = splat(sa), vw = splat(sw), ma0 = splat(ma[0]), ma1 = splat(ma[1]), ma2 = splat(ma[2]);
  const vd mb0 = splat(mb[0]), mb1 = splat(mb[1]), mb2 = splat(mb[2]);
  vd tot = splat(0.0);
  T ta[3 * kLanes], tb[3 * kLanes];
  W tw[kLanes];
  for (std::int64_t i = 0; i < n; i += kLanes) {
    const T* p = a + 3 * i;
    const T* qq = b + 3 * i;
    const W* pw = w ? w + i : nullptr;
    if (n - i < kLanes) {  // tail: padded with weight-zero points
      const int rem = int(n - i);
      for (int l = 0; l < kLanes; ++l)
        for (int c = 0; c < 3; ++c) ta[3 * l + c] = l < rem ? p[3 * l + c] : T(0), tb[3 * l + c] = l < rem ? qq[3 * l + c] : T(0);
      for (int l = 0; l < kLanes; ++l) tw[l] = l < rem ? (w ? pw[l] : W(1)) : W(0);
      p = ta, qq = tb, pw = tw;
    }
    const vd ww = pw ? strided(pw, 1) : splat(1.0);
    const vd a0 = strided(p, 3) * va - ma0, a1 = strided(p + 1, 3) * va - ma1, a2 = strided(p + 2, 3) * va - ma2;
    const vd e0 = (strided(qq, 3) * va - mb0) - (a0 * rv[0] + a1 * rv[1] + a2 * rv[2]);
    const vd e1 = (strided(qq + 1, 3) * va - mb1) - (a0 * rv[3] + a1 * rv[4] + a2 * rv[5]);
    const vd e2 = (strided(qq + 2, 3) * va - mb2) - (a0 * rv[6] + a1 * rv[7] + a2 * rv[8]);
    tot += (ww * vw) * ((e0 * e0 + e1 * e1) + e2 * e2);
  }
  return lane_sum(tot);
}

template <class W>
inline std::int64_t count_positive(const W* w, std::int64_t n) {
  if (!w) return n;
  std::int64_t c = 0;
  for (std::int64_t i = 0; i < n; ++i) c += w[i] > 0;
  return c;
}

inline bool finite_moments(const Moments& m) {
  double acc = m.ga * 0.0 + m.gb * 0.0 + m.wsum * 0.0;
  for (int k = 0; k < 9; ++k) acc += m.h[k] * 0.0;
  for (int k = 0; k < 3; ++k) acc += m.ma[k] * 0.0 + m.mb[k] * 0.0;
  return acc == 0.0;
}

inline void fill_failed(Fit& f) {
  f.q[0] = 1.0, f.q[1] = f.q[2] = f.q[3] = 0.0;
  f.t[0] = f.t[1] = f.t[2] = 0.0;
  f.s = 1.0, f.rmse = 0.0, f.cond = 0.0, f.lambda = 0.0;
  f.status = NON_FINITE;
}

// Post-solve reflection check of gavision.registration._reflection, from the QCP
// quantities (no SVD, no pass over the points). With H's singular values s1 >= s2 >= s3
// and det H < 0, the best rotation attains lambda_p = s1 + s2 - s3 (QCP's lambda_1) and the
// best reflection lambda_r = s1 + s2 + s3 = -lambda_4, minus the smallest root of K's
// characteristic polynomial (Umeyama 1991, section III): Newton on p(-mu) from the same
// upper bound. Flagged where the reflection's residual is below a quarter of the
// rotation's and the difference exceeds 1e3 eps (G_a + G_b).
inline bool reflection(const double* h, double ga, double gb, double lam_p, bool similarity, double eps) {
  double mx = 0.0;
  for (int k = 0; k < 9; ++k) mx = std::fabs(h[k]) > mx ? std::fabs(h[k]) : mx;
  if (!(mx > 0)) return false;
  const double norm = std::sqrt(ga) * std::sqrt(gb);
  if (!(norm > 0)) return false;
  double g[9];
  const double inv = 1.0 / mx;
  for (int k = 0; k < 9; ++k) g[k] = h[k] * inv;
  const double det = g[0] * (g[4] * g[8] - g[5] * g[7]) - g[1] * (g[3] * g[8] - g[5] * g[6]) +
                     g[2] * (g[3] * g[7] - g[4] * g[6]);
  if (!(det < 0)) return false;
  const double lam_r = qcp::smallest_root_magnitude(h, ga, gb);
  double res_p, res_r;
  if (similarity) {
    const double gs = ga > 0 ? ga : 1.0;
    res_p = gb - lam_p * lam_p / gs, res_r = gb - lam_r * lam_r / gs;
  } else {
    res_p = ga + gb - 2.0 * lam_p, res_r = ga + gb - 2.0 * lam_r;
  }
  return (res_r < 0.25 * res_p) && (res_p - res_r > 1e3 * eps * (ga + gb));
}

// Solve from moments m of (sa a, sa b) / (sw w) (the closed-form weighted fit,
// gavision.registration._fit + _status; with check_reflection also _reflection).
template <class T, class W>
inline Fit solve_moments(const Moments& m, const T* a, const T* b, const W* w, std::int64_t n, int mode,
                         bool f32, bool want_rmse, std::int64_t nnz, bool check_reflection,
                         double sa = 1.0, double sw = 1.0) {
  Fit f;
  const bool center = mode != ROTATION;
  f.nnz = nnz;
  const double deg_tol = qcp::degenerate_tolerance(f32);
  if (!finite_moments(m)) {
    fill_failed(f);
    return f;
  }
  qcp::Result r = qcp::solve(m.h, m.ga, m.gb, deg_tol);
  for (int k = 0; k < 4; ++k) f.q[k] = r.q[k];
  f.lambda = r.lambda;
  f.cond = r.cond;
  const double s = mode == SIMILARITY ? (m.ga > 0 ? r.lambda / m.ga : 1.0) : 1.0;
  f.s = s;
  if (center) {
    double rm[3];
    rotor::apply(f.q, m.ma, rm);
    for (int k = 0; k < 3; ++k) f.t[k] = m.mb[k] - s * rm[k];
  } else {
    f.t[0] = f.t[1] = f.t[2] = 0.0;
  }
  const double e = f32 ? kEps32 : qcp::kEps64;
  f.rmse = 0.0;
  if (want_rmse) {
    const double scl = m.gb + s * s * m.ga;
    const double res = m.gb - 2.0 * s * r.lambda + s * s * m.ga;
    if (res >= 1e8 * e * scl) {
      f.rmse = m.wsum > 0 ? std::sqrt(res / m.wsum) : 0.0;
    } else {
      const double zero[3] = {0, 0, 0};
      const double total =
          weighted_sq_sum(a, b, w, n, f.q, s, center ? m.ma : zero, center ? m.mb : zero, sa, sw);
      f.rmse = m.wsum > 0 ? std::sqrt(total / m.wsum) : 0.0;
    }
  }
  double chk = f.s * 0.0 + f.rmse * 0.0 + f.lambda * 0.0;
  for (int k = 0; k < 4; ++k) chk += f.q[k] * 0.0;
  for (int k = 0; k < 3; ++k) chk += f.t[k] * 0.0;
  const std::int64_t need = center ? 3 : 2;
  if (!(chk == 0.0))
    f.status = NON_FINITE;
  else if (f.nnz < need)
    f.status = INSUFFICIENT_WEIGHT;
  else if (f.cond < deg_tol)
    f.status = DEGENERATE;
  else if (check_reflection && reflection(m.h, m.ga, m.gb, r.lambda, mode == SIMILARITY, e))
    f.status = REFLECTION;
  else
    f.status = OK;
  return f;
}

// The closed-form weighted fit on already checked data (RANSAC refits, IRLS steps).
template <class T, class W>
inline Fit fit(const T* a, const T* b, const W* w, std::int64_t n, int mode, bool f32,
               bool want_rmse = true) {
  const Moments m = moments(a, b, w, n, mode != ROTATION);
  return solve_moments(m, a, b, w, n, mode, f32, want_rmse, count_positive(w, n), false);
}

// Everything the public estimate_rotation / estimate_rigid does with the data, in one
// pass in the common case: the fit, the input checks (finiteness, negative weights), the
// exact power-of-two rescaling of points whose max |x| leaves [1e-100, 1e100] ([1e-12,
// 1e12] with f32; gavision.validation.scale_factors) and of weights whose maximum does
// (normalise_weights) -- a second pass only then --, the reflection check and the statuses.
// kw: the weights' divisor (1 unless rescaled); bad_weights: a weight is negative, NaN or
// infinite (the caller raises). positive (optional, n): w > 0.
struct Estimate {
  Fit fit;
  double kw = 1.0;
  bool bad_weights = false;
};

inline double pow2_near(double m) { return std::ldexp(1.0, int(std::nearbyint(std::log2(m)))); }

template <class T, class W>
inline void covariance(const T* a, const W* w, std::int64_t n, int mode, const Moments& m, const Fit& f,
                       double sa, double sw, double* cov);

// cov (optional, d x d): covariance() of the fit (one more pass over src).
template <class T, class W>
inline Estimate estimate(const T* a, const T* b, const W* w, std::int64_t n, int mode, bool f32,
                         bool* positive = nullptr, double* cov = nullptr) {
  Estimate out;
  const bool center = mode != ROTATION;
  Scan sc;
  Moments m = moments(a, b, w, n, center, 1.0, 1.0, &sc, positive);
  if (w && (sc.wmin < 0 || !(sc.wprobe == 0.0))) {
    out.bad_weights = true;
    fill_failed(out.fit);
    if (cov)
      for (int k = 0, d = mode == ROTATION ? 3 : (mode == RIGID ? 6 : 7); k < d * d; ++k) cov[k] = 0.0;
    return out;
  }
  const double lo = f32 ? 1e-12 : 1e-100, hi = f32 ? 1e12 : 1e100;
  const double mx = sc.amax > sc.bmax ? sc.amax : sc.bmax;
  double k = 1.0;
  if (std::isfinite(mx) && (mx > hi || (mx < lo && mx > 0))) k = pow2_near(mx);
  if (w && (sc.wmax > hi || (sc.wmax < lo && sc.wmax > 0))) out.kw = pow2_near(sc.wmax);
  const double sa = 1.0 / k, sw = 1.0 / out.kw;
  if (k != 1.0 || out.kw != 1.0) m = moments(a, b, w, n, center, sa, sw);
  out.fit = solve_moments(m, a, b, w, n, mode, f32, true, sc.nnz, true, sa, sw);
  if (cov) covariance(a, w, n, mode, m, out.fit, sa, sw, cov);
  if (k != 1.0 && out.fit.status != NON_FINITE) {
    for (double& x : out.fit.t) x *= k;
    out.fit.rmse *= k;
  }
  return out;
}

// ---------------------------------------------------------------------------------------
// Covariance of a fit over the tangent coordinates (dtheta, dt[, dsigma]): R <- exp(dtheta) R
// (dtheta in radians, dst frame, the convention of generalized.absolute_pose_covariance),
// t <- t + dt (units of dst), s <- s exp(dsigma) (similarity: the log-scale last). With
// p_i = s R a_i R~ and J_i = d(s R a_i R~ + t)/d(dtheta, dt, dsigma) = [-[p_i]x, I, p_i],
//
//     C = sigma^2 (sum_i w_i J_i^T J_i)^-1,   sigma^2 = sum_i w_i r_i^2 / (3 nnz - d),
//
// d = 3 (rotation: dtheta only, p_i = R a_i R~), 6 (rigid), 7 (similarity). J^T W J is
// closed form in W = sum w, g = sum w p = s R (W abar) and P = sum w p p^T
// = s^2 R (S + W abar abar^T) R^T (S = sum w (a - abar)(a - abar)^T; uncentred for a
// rotation): blocks tr(P) I - P (theta theta), [g]x (theta t), W I (t t), tr(P)
// (sigma sigma), g^T (sigma t), 0 (sigma theta). S takes one more pass over src (only when
// the caller asks for the covariance). Zeros unless the fit's status is OK, 3 nnz > d
// and J^T W J is positive definite to 1e-12 relative. Inputs: the moments m and fit f of
// (sa a, sa b) / (sw w) (before the translation is scaled back by k = 1 / sa); the output is
// in the caller's units.
template <class T, class W>
inline void covariance(const T* a, const W* w, std::int64_t n, int mode, const Moments& m, const Fit& f,
                       double sa, double sw, double* cov) {
  const int d = mode == ROTATION ? 3 : (mode == RIGID ? 6 : 7);
  for (int k = 0; k < d * d; ++k) cov[k] = 0.0;
  const double dof = 3.0 * double(f.nnz) - d;
  if (f.status != OK || !(dof > 0) || !(m.wsum > 0)) return;
  const bool center = mode != ROTATION;
  const double c0[3] = {center ? m.ma[0] : 0.0, center ? m.ma[1] : 0.0, center ? m.ma[2] : 0.0};
  double S[6] = {0, 0, 0, 0, 0, 0};  // xx, yy, zz, xy, xz, yz
  for (std::int64_t i = 0; i < n; ++i) {
    const double wi = w ? double(w[i]) * sw : 1.0;
    const double x = double(a[3 * i]) * sa - c0[0], y = double(a[3 * i + 1]) * sa - c0[1],
                 z = double(a[3 * i + 2]) * sa - c0[2];
    const double wx = wi * x, wy = wi * y;
    S[0] += wx * x, S[1] += wy * y, S[2] += wi * z * z, S[3] += wx * y, S[4] += wx * z, S[5] += wy * z;
  }
  const double Wt = m.wsum;
  double raw[9] = {S[0], S[3], S[4], S[3], S[1], S[5], S[4], S[5], S[2]};
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j) raw[3 * i + j] += Wt * c0[i] * c0[j];
  double r[9];
  rotor::to_matrix(f.q, r, true);
  const double s = f.s;
  double RS[9], P[9];
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j) RS[3 * i + j] = r[3 * i] * raw[j] + r[3 * i + 1] * raw[3 + j] + r[3 * i + 2] * raw[6 + j];
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j)
      P[3 * i + j] = s * s * (RS[3 * i] * r[3 * j] + RS[3 * i + 1] * r[3 * j + 1] + RS[3 * i + 2] * r[3 * j + 2]);
  double g[3];
  for (int i = 0; i < 3; ++i) g[i] = s * Wt * (r[3 * i] * c0[0] + r[3 * i + 1] * c0[1] + r[3 * i + 2] * c0[2]);
  const double trP = P[0] + P[4] + P[8];
  double A[49] = {};
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j) A[d * i + j] = (i == j ? trP : 0.0) - P[3 * i + j];
  if (center) {
    const double gx[9] = {0, -g[2], g[1], g[2], 0, -g[0], -g[1], g[0], 0};  // [g]x
    for (int i = 0; i < 3; ++i)
      for (int j = 0; j < 3; ++j) A[d * i + 3 + j] = gx[3 * i + j], A[d * (3 + j) + i] = gx[3 * i + j];
    for (int i = 0; i < 3; ++i) A[d * (3 + i) + 3 + i] = Wt;
  }
  if (mode == SIMILARITY) {
    A[48] = trP;
    for (int i = 0; i < 3; ++i) A[d * 6 + 3 + i] = A[d * (3 + i) + 6] = g[i];
  }
  double inv[49];
  bool ok;
  if (d == 3)
    ok = la::cholesky_inverse<3>(A, inv, 1e-12);
  else if (d == 6)
    ok = la::cholesky_inverse<6>(A, inv, 1e-12);
  else
    ok = la::cholesky_inverse<7>(A, inv, 1e-12);
  if (!ok) return;
  const double sigma2 = f.rmse * f.rmse * Wt / dof;
  const double k = 1.0 / sa;  // translation entries back to the caller's units
  for (int i = 0; i < d; ++i)
    for (int j = 0; j < d; ++j) {
      const double ui = (i >= 3 && i < 6) ? k : 1.0, uj = (j >= 3 && j < 6) ? k : 1.0;
      cov[d * i + j] = sigma2 * inv[d * i + j] * ui * uj;
    }
}

// ---------------------------------------------------------------------------------------
// reciprocal frame
struct FrameSolve {
  double q[4];
  bool valid, reflection;
  double det_a, size_a;
};

// Frames as rows a_k, b_k (3x3 row-major); exact rotor with b_k = R a_k R~.
inline FrameSolve from_frames(const double* a, const double* b, double eps) {
  using la::Vec3;
  auto frame_det = [](const double* f, Vec3 num[3], double& det, double& size) {
    Vec3 a1{f[0], f[1], f[2]}, a2{f[3], f[4], f[5]}, a3{f[6], f[7], f[8]};
    num[0] = la::cross(a2, a3), num[1] = la::cross(a3, a1), num[2] = la::cross(a1, a2);
    det = a1.x * num[0].x + a1.y * num[0].y + a1.z * num[0].z;
    size = la::norm(a1) * la::norm(a2) * la::norm(a3);
  };
  FrameSolve r;
  const double tol = 1e3 * eps;
  Vec3 na[3], nb[3];
  double det_b, size_b;
  frame_det(a, na, r.det_a, r.size_a);
  frame_det(b, nb, det_b, size_b);
  const bool ok_a = std::fabs(r.det_a) > tol * r.size_a;
  const bool ok_b = std::fabs(det_b) > tol * size_b;
  r.reflection = ok_a && ok_b && ((r.det_a > 0) != (det_b > 0));
  r.valid = ok_a && ok_b && !r.reflection;
  double m[9];
  if (ok_a) {
    const double d = r.det_a;
    double rc[3][3];
    for (int k = 0; k < 3; ++k) rc[k][0] = na[k].x / d, rc[k][1] = na[k].y / d, rc[k][2] = na[k].z / d;
    for (int i = 0; i < 3; ++i)
      for (int j = 0; j < 3; ++j)
        m[3 * i + j] = b[i] * rc[0][j] + b[3 + i] * rc[1][j] + b[6 + i] * rc[2][j];
  } else {
    for (int k = 0; k < 9; ++k) m[k] = (k % 4 == 0) ? 1.0 : 0.0;  // the identity
  }
  rotor::shepperd(m, r.q);
  return r;
}

// Minimal rigid solver from three pairs (rows of src3, dst3). Returns validity.
inline bool from_three_points(const double* p, const double* q, double eps, double* rot, double* t) {
  auto frame = [](const double* x, double* f) {
    const double d1[3] = {x[3] - x[0], x[4] - x[1], x[5] - x[2]};
    const double d2[3] = {x[6] - x[0], x[7] - x[1], x[8] - x[2]};
    f[0] = d1[0], f[1] = d1[1], f[2] = d1[2];
    f[3] = d2[0], f[4] = d2[1], f[5] = d2[2];
    f[6] = d1[1] * d2[2] - d1[2] * d2[1];
    f[7] = d1[2] * d2[0] - d1[0] * d2[2];
    f[8] = d1[0] * d2[1] - d1[1] * d2[0];
  };
  double fa[9], fb[9];
  frame(p, fa);
  frame(q, fb);
  FrameSolve r = from_frames(fa, fb, eps);
  for (int k = 0; k < 4; ++k) rot[k] = r.q[k];
  double ca[3], cb[3], rc[3];
  for (int k = 0; k < 3; ++k) ca[k] = ((p[k] + p[3 + k]) + p[6 + k]) / 3.0, cb[k] = ((q[k] + q[3 + k]) + q[6 + k]) / 3.0;
  rotor::apply(rot, ca, rc);
  for (int k = 0; k < 3; ++k) t[k] = cb[k] - rc[k];
  return r.valid;
}

// ---------------------------------------------------------------------------------------
// IRLS (refine_rigid)
enum Loss : int { L2 = 0, HUBER = 1, CAUCHY = 2 };

inline double robust_weight(double sq, int loss, double c) {
  if (loss == L2) return 1.0;
  if (loss == HUBER) {
    const double r = std::sqrt(sq);
    return r <= c ? 1.0 : c / (r > 0 ? r : 1.0);
  }
  return 1.0 / (1.0 + sq / (c * c));
}

inline double relative_angle(const double* r1, const double* r2) {
  const double rev[4] = {r2[0], -r2[1], -r2[2], -r2[3]};
  double rel[4];
  rotor::mul(rev, r1, rel);
  return 2.0 * std::atan2(std::sqrt(rel[1] * rel[1] + rel[2] * rel[2] + rel[3] * rel[3]), std::fabs(rel[0]));
}

// |b_i - (s R a_i R~ + t)|^2 for every point.
template <class T>
inline void sq_residuals(const T* a, const T* b, std::int64_t n, const double* q, const double* t,
                         double s, double* sq) {
  for (std::int64_t i = 0; i < n; ++i) {
    const double v[3] = {double(a[3 * i]), double(a[3 * i + 1]), double(a[3 * i + 2])};
    double o[3];
    rotor::apply(q, v, o);
    const double e0 = double(b[3 * i]) - (s * o[0] + t[0]);
    const double e1 = double(b[3 * i + 1]) - (s * o[1] + t[1]);
    const double e2 = double(b[3 * i + 2]) - (s * o[2] + t[2]);
    sq[i] = e0 * e0 + e1 * e1 + e2 * e2;
  }
}

struct Refined {
  Fit fit;  // q, t, s, rmse, cond, status (nnz: weights > 0 at the end)
  std::int64_t iterations;
  std::int64_t num_inliers;
  bool nonfinite_weights = false;  // a final weight is NaN / inf (NaN / inf points)
};

// IRLS of gavision.registration.refine_rigid on one problem. w0: prior weights or null;
// init_q / init_t / init_s: the start, or init_q null to start from the weighted fit.
// Writes the final weights prior x rho'(r^2) to wk (n), the inliers (prior > 0 and
// r <= 3 c) to inl (n); sq: n doubles of scratch.
template <class T, class W>
inline Refined refine(const T* a, const T* b, const W* w0, std::int64_t n, bool scale, bool f32,
                      const double* init_q, const double* init_t, double init_s, int loss,
                      double c, int max_iter, double tol, double* wk, bool* inl, double* sq) {
  Refined out;
  const int mode = scale ? SIMILARITY : RIGID;
  const Moments m0 = moments(a, b, w0, n, true);
  double length = std::sqrt(m0.gb / (m0.wsum > 0 ? m0.wsum : 1.0));
  if (!(length > 0)) length = 1.0;
  double q[4], t[3], s, cond;
  if (init_q == nullptr) {
    const Fit f = fit(a, b, w0, n, mode, f32, false);
    for (int k = 0; k < 4; ++k) q[k] = f.q[k];
    for (int k = 0; k < 3; ++k) t[k] = f.t[k];
    s = f.s, cond = f.cond;
  } else {
    for (int k = 0; k < 4; ++k) q[k] = init_q[k];
    for (int k = 0; k < 3; ++k) t[k] = init_t[k];
    s = scale ? init_s : 1.0;
    cond = 1.0;
  }
  bool active = true;
  std::int64_t iters = 0;
  for (int it = 0; it < max_iter && active; ++it) {
    sq_residuals(a, b, n, q, t, s, sq);
    for (std::int64_t i = 0; i < n; ++i) wk[i] = (w0 ? double(w0[i]) : 1.0) * robust_weight(sq[i], loss, c);
    const Fit f = fit(a, b, static_cast<const double*>(wk), n, mode, f32, false);
    double step = relative_angle(f.q, q);
    const double dt0 = f.t[0] - t[0], dt1 = f.t[1] - t[1], dt2 = f.t[2] - t[2];
    step = step + std::sqrt(dt0 * dt0 + dt1 * dt1 + dt2 * dt2) / length;
    step = step + std::fabs(f.s - s) / (s != 0 ? std::fabs(s) : 1.0);
    for (int k = 0; k < 4; ++k) q[k] = f.q[k];
    for (int k = 0; k < 3; ++k) t[k] = f.t[k];
    s = f.s, cond = f.cond;
    ++iters;
    active = !(step <= tol);
  }
  sq_residuals(a, b, n, q, t, s, sq);
  const double lim = (3.0 * c) * (3.0 * c);
  double wsum = 0.0, wsq = 0.0, probe = 0.0;
  std::int64_t nnz = 0, ninl = 0;
  for (std::int64_t i = 0; i < n; ++i) {
    const double p = w0 ? double(w0[i]) : 1.0;
    wk[i] = p * robust_weight(sq[i], loss, c);
    probe += wk[i] * 0.0;  // NaN once any weight is NaN / inf
    wsum += wk[i];
    wsq += wk[i] * sq[i];
    nnz += wk[i] > 0;
    inl[i] = p > 0 && sq[i] <= lim;
    ninl += inl[i];
  }
  Fit& f = out.fit;
  for (int k = 0; k < 4; ++k) f.q[k] = q[k];
  for (int k = 0; k < 3; ++k) f.t[k] = t[k];
  f.s = s, f.cond = cond, f.lambda = 0.0, f.nnz = nnz;
  f.rmse = wsum > 0 ? std::sqrt(wsq / wsum) : 0.0;
  double chk = s * 0.0 + f.rmse * 0.0;
  for (int k = 0; k < 4; ++k) chk += q[k] * 0.0;
  for (int k = 0; k < 3; ++k) chk += t[k] * 0.0;
  if (!(chk == 0.0))
    f.status = NON_FINITE;
  else if (nnz < 3)
    f.status = INSUFFICIENT_WEIGHT;
  else if (cond < qcp::degenerate_tolerance(f32))
    f.status = DEGENERATE;
  else
    f.status = active ? NO_CONVERGENCE : OK;
  if (f.status == OK || f.status == NO_CONVERGENCE) {
    // the post-solve reflection check at the final weights (registration._refine_reflection:
    // IRLS cannot leave the rotations; REFLECTION outranks NO_CONVERGENCE), one more pass
    const Moments mf = moments(a, b, static_cast<const double*>(wk), n, true);
    const Fit g = solve_moments(mf, a, b, static_cast<const double*>(wk), n, mode, f32, false, nnz, true);
    if (g.status == REFLECTION) f.status = REFLECTION;
  }
  out.iterations = iters;
  out.num_inliers = ninl;
  out.nonfinite_weights = !(probe == 0.0);
  return out;
}

}  // namespace rigid
}  // namespace gv
