// Counter-based RANSAC sampling, bit-identical to gavision/robust/core.py.
//
// A uniform double in [0, 1) is a hash of (seed, stream, problem b, hypothesis t, draw k):
//   h = mix(seed + G); h = mix(h + stream G); h = mix(h ^ (b + G)); h = mix(h ^ (t + G));
//   h = mix(h ^ (k + G)); u = (h >> 11) 2^-53,
// with mix the SplitMix64 finaliser (Steele, Lea, Flood, "Fast splittable pseudorandom
// number generators", OOPSLA 2014) and G = 0x9E3779B97F4A7C15 (all arithmetic mod 2^64).
// A sample is s distinct ranks among the valid points: draw j takes the r-th unselected
// index, r = floor(u_j (pop - j)), by stepping r past the earlier picks in ascending order.
// PROSAC (Chum & Matas, CVPR 2005, eq. 3-5): T_m = T_N C(m, s) / C(N, s),
// T'_{m+1} = T'_m + ceil(T_{m+1} - T_m); hypothesis t (1-based) draws from the first
// n(t) = min{m : T'_m >= t} points, always including point n(t) - 1.
#pragma once
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <limits>
#include <vector>

namespace gv {
namespace sampler {

constexpr std::uint64_t GOLDEN = 0x9E3779B97F4A7C15ull;
constexpr std::uint64_t M1 = 0xBF58476D1CE4E5B9ull;
constexpr std::uint64_t M2 = 0x94D049BB133111EBull;

inline std::uint64_t mix(std::uint64_t z) {
  z = (z ^ (z >> 30)) * M1;
  z = (z ^ (z >> 27)) * M2;
  return z ^ (z >> 31);
}

inline double uniform(std::uint64_t seed, std::uint64_t stream, std::uint64_t b, std::uint64_t t,
                      std::uint64_t k) {
  std::uint64_t h = mix(seed + GOLDEN);
  h = mix(h + stream * GOLDEN);
  h = mix(h ^ (b + GOLDEN));
  h = mix(h ^ (t + GOLDEN));
  h = mix(h ^ (k + GOLDEN));
  return static_cast<double>(h >> 11) * (1.0 / 9007199254740992.0);
}

// k distinct ranks in [0, pop) from uniforms u[0..k) (core._draw_distinct).
inline void draw_distinct(const double* u, std::int64_t pop, int k, std::int64_t* out) {
  std::int64_t sorted[16];
  for (int j = 0; j < k; ++j) {
    std::int64_t r = static_cast<std::int64_t>(std::floor(u[j] * static_cast<double>(pop - j)));
    r = std::min(r, pop - j - 1);
    for (int c = 0; c < j; ++c) r += (r >= sorted[c]);
    out[j] = r;
    // insert into the ascending list of picks
    int p = j;
    while (p > 0 && sorted[p - 1] > r) { sorted[p] = sorted[p - 1]; --p; }
    sorted[p] = r;
  }
}

// robust.stopping.required_iterations: hypotheses needed by the exact (hypergeometric)
// stopping rule times mult (float; inf if no all-inlier sample exists).
inline double required_iterations(double inl, double n, int s, double confidence, double mult = 3.0) {
  double p = 1.0;
  for (int j = 0; j < s; ++j) {
    double f = n - j > 0 ? (inl - j) / (n - j) : 0.0;
    f = f < 0.0 ? 0.0 : (f > 1.0 ? 1.0 : f);
    p = p * f;
  }
  const double den = std::log1p(-std::min(p, 1.0));
  double k = std::ceil(mult * std::log1p(-confidence) / (den < 0 ? den : -1.0));
  if (p >= 1.0) k = 1.0;
  if (p <= 0.0 || (!(den < 0) && p < 1.0)) return std::numeric_limits<double>::infinity();
  return k;
}

// robust.stopping: log of the Chernoff bound on the chance of k or more inliers of n at rate p.
inline double chernoff_log_tail(double k, double n, double p) {
  double q = k / std::max(n, 1.0);
  q = q < 0.0 ? 0.0 : (q > 1.0 ? 1.0 : q);
  double pc = p < 1e-300 ? 1e-300 : (p > 1.0 - 1e-16 ? 1.0 - 1e-16 : p);
  const double t1 = q > 0 ? q * std::log(q / pc) : 0.0;
  const double t2 = q < 1 ? (1 - q) * std::log((1 - q) / (1 - pc)) : 0.0;
  return (q > p && n > 0) ? n * (t1 + t2) : 0.0;
}

// robust.stopping.tight_chance: the chance rate at the inliers' own scale, p0 min(1, r_max / tau)
// (squared residuals in, as the loops hold them).
inline double tight_chance(double chance, double max_inlier_r2, double tau2) {
  const double q = tau2 > 0 ? max_inlier_r2 / tau2 : 1.0;
  return chance * std::sqrt(q < 0.0 ? 0.0 : (q > 1.0 ? 1.0 : q));
}

// PROSAC schedule T'_m, m = s..n, for one problem with nv valid points (core._prosac_table).
inline std::vector<std::int64_t> prosac_table(std::int64_t nv, std::int64_t n, int s, std::int64_t t_n) {
  const std::int64_t len = n - s + 1;
  std::vector<double> tm(len);
  const double nvf = static_cast<double>(nv);
  for (std::int64_t j = 0; j < len; ++j) {
    const double m = static_cast<double>(s + j);
    double logt = std::log(static_cast<double>(t_n));
    for (int i = 0; i < s; ++i)
      logt = logt + std::log(std::max(m - i, 1e-300)) - std::log(std::max(nvf - i, 1e-300));
    tm[j] = std::exp(std::min(logt, 700.0));
  }
  std::vector<std::int64_t> out(len);
  double acc = 1.0;
  for (std::int64_t j = 0; j < len; ++j) {
    if (j > 0) acc += std::max(std::ceil(tm[j] - tm[j - 1]), 1.0);
    double tp = std::min(acc, 1125899906842624.0);  // 2^50
    if (!(static_cast<double>(s + j) <= nvf)) tp = 4503599627370496.0;  // 2^52
    out[j] = static_cast<std::int64_t>(tp);
  }
  return out;
}

// Indices of hypothesis t's sample for problem b (core.sample_indices for one row):
// order (N) valid points first, nv valid points, table the PROSAC schedule or null.
inline void sample(std::uint64_t seed, std::int64_t b, std::int64_t t, const std::int64_t* order,
                   std::int64_t nv, int s, const std::int64_t* table, std::int64_t table_len,
                   std::int64_t* out) {
  double u[16];
  for (int k = 0; k < s; ++k) u[k] = uniform(seed, 0, static_cast<std::uint64_t>(b), static_cast<std::uint64_t>(t), k);
  std::int64_t ranks[16];
  draw_distinct(u, nv, s, ranks);
  if (table && s > 0) {
    const std::int64_t t1 = t + 1;
    // searchsorted(left): entries < t1
    const std::int64_t cnt = std::lower_bound(table, table + table_len, t1) - table;
    const std::int64_t m = s + cnt;
    if (m <= nv) {
      const std::int64_t ms = std::max<std::int64_t>(m, s);
      draw_distinct(u, ms - 1, s - 1, ranks);
      ranks[s - 1] = ms - 1;
    }
  }
  for (int k = 0; k < s; ++k) out[k] = order[ranks[k]];
}

}  // namespace sampler
}  // namespace gv
