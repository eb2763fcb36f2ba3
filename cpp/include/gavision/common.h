// Shared plumbing of gavision's native core: status codes (mirror gavision.Status),
// and small helpers. No Python here: kernels see raw pointers and sizes only.
#pragma once
#include <cmath>
#include <cstdint>
#include <cstddef>

namespace gv {

// Must match gavision/status.py.
enum Status : int32_t {
  OK = 0,
  DEGENERATE = 1,
  REFLECTION = 2,
  INSUFFICIENT_WEIGHT = 3,
  NO_CONVERGENCE = 4,
  TOO_FEW_INLIERS = 5,
  BEHIND_CAMERA = 6,
  NON_FINITE = 7,
  PURE_ROTATION = 8,
};

inline bool all_finite(const double* x, std::ptrdiff_t n) {
  double acc = 0.0;
  for (std::ptrdiff_t i = 0; i < n; ++i) acc += x[i] * 0.0;  // NaN iff some x is NaN/inf
  return acc == 0.0;
}

// validation.check_weights' rule on n weights, one pass: bit 1 a NaN / infinity, bit 2 a
// negative weight (0: every weight finite and >= 0).
template <class T>
inline int weight_flags(const T* w, std::int64_t n) {
  double probe = 0.0;  // NaN iff a weight is NaN / infinite
  bool neg = false;
  for (std::int64_t j = 0; j < n; ++j) {
    probe += static_cast<double>(w[j]) * 0.0;
    neg |= w[j] < T(0);
  }
  return (probe == 0.0 ? 0 : 1) | (neg ? 2 : 0);
}

}  // namespace gv
