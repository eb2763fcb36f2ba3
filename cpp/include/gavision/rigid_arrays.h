// Binding plumbing shared by cpp/bind/rigid.cpp and cpp/bind/rotor.cpp: shape / dtype
// checks of C-contiguous float32 / float64 arrays viewed as (count, ...) blocks, where a
// count of 1 broadcasts against the batch. Checks only; no numerics here.
#pragma once
#include <cstdint>
#include <initializer_list>
#include <optional>
#include <string>
#include <vector>

#include "gavision/bind.h"

namespace gv {
namespace arr {

using Any = nb::ndarray<nb::ro, nb::c_contig, nb::device::cpu>;

enum class DType { F64, F32 };

struct View {
  const void* p = nullptr;
  DType dt = DType::F64;
  std::int64_t count = 0;  // leading (batch) extent
  bool present = false;
  int nlead = -1;          // view_rows: the batch shape's rank (-1: a plain (count, ...) view)
  std::size_t lead[16] = {};
  template <class T>
  const T* data() const { return static_cast<const T*>(p); }
};

inline DType dtype_of(const Any& x, const char* name) {
  if (x.dtype() == nb::dtype<double>()) return DType::F64;
  if (x.dtype() == nb::dtype<float>()) return DType::F32;
  throw nb::type_error((std::string(name) + ": expected a float32 or float64 array").c_str());
}

// x must have shape (count, tail...) exactly.
inline View view(const Any& x, const char* name, std::initializer_list<std::int64_t> tail) {
  View v;
  const std::size_t nd = 1 + tail.size();
  if (x.ndim() != nd)
    throw nb::value_error((std::string(name) + ": expected " + std::to_string(nd) + " dimensions, got " +
                           std::to_string(x.ndim())).c_str());
  std::size_t k = 1;
  for (std::int64_t t : tail) {
    if (t >= 0 && std::int64_t(x.shape(k)) != t)
      throw nb::value_error((std::string(name) + ": axis " + std::to_string(k) + " must have length " +
                             std::to_string(t) + ", got " + std::to_string(x.shape(k))).c_str());
    ++k;
  }
  v.p = x.data();
  v.dt = dtype_of(x, name);
  v.count = std::int64_t(x.shape(0));
  v.present = true;
  return v;
}

// x of shape (..., tail...) with any number (0 to 16) of batch axes, viewed as (count,
// tail...) rows, count = prod(batch); the batch shape is kept for the outputs (out_shape).
inline View view_rows(const Any& x, const char* name, std::initializer_list<std::int64_t> tail) {
  View v;
  const std::size_t nt = tail.size();
  if (x.ndim() < nt || x.ndim() > nt + 16)
    throw nb::value_error((std::string(name) + ": expected at least " + std::to_string(nt) + " dimensions").c_str());
  const std::size_t nl = x.ndim() - nt;
  std::size_t k = nl;
  for (std::int64_t t : tail) {
    if (t >= 0 && std::int64_t(x.shape(k)) != t)
      throw nb::value_error((std::string(name) + ": axis " + std::to_string(k) + " must have length " +
                             std::to_string(t) + ", got " + std::to_string(x.shape(k))).c_str());
    ++k;
  }
  std::int64_t count = 1;
  for (std::size_t i = 0; i < nl; ++i) v.lead[i] = x.shape(i), count *= std::int64_t(x.shape(i));
  v.nlead = int(nl);
  v.p = x.data();
  v.dt = dtype_of(x, name);
  v.count = count;
  v.present = true;
  return v;
}

// Output shape: the batch shape of the view with count B (a view_rows view; else (B,)),
// then tail.
inline std::vector<std::size_t> out_shape(std::initializer_list<const View*> vs, std::int64_t B,
                                          std::initializer_list<std::size_t> tail) {
  std::vector<std::size_t> sh;
  const View* src = nullptr;
  for (const View* v : vs)
    if (v->present && v->count == B && (!src || v->nlead > src->nlead)) src = v;
  if (src && src->nlead >= 0)
    sh.assign(src->lead, src->lead + src->nlead);
  else
    sh.push_back(std::size_t(B));
  sh.insert(sh.end(), tail.begin(), tail.end());
  return sh;
}

template <class T>
inline Out<T> alloc_shape(const std::vector<std::size_t>& shape) {
  return alloc_array<T>(shape.size(), shape.data());
}

inline View view_opt(const std::optional<Any>& x, const char* name, std::initializer_list<std::int64_t> tail) {
  if (!x.has_value()) return View{};
  return view(*x, name, tail);
}

// Common batch size of views whose counts are 1 or B; throws otherwise.
inline std::int64_t batch_of(std::initializer_list<const View*> vs) {
  std::int64_t b = 1;
  for (const View* v : vs)
    if (v->present && v->count != 1) {
      if (b != 1 && v->count != b) throw nb::value_error("batch sizes do not broadcast");
      b = v->count;
    }
  for (const View* v : vs)
    if (v->present && v->count == 0) return 0;
  return b;
}

inline void same_dtype(std::initializer_list<const View*> vs) {
  const View* first = nullptr;
  for (const View* v : vs) {
    if (!v->present) continue;
    if (!first) first = v;
    else if (v->dt != first->dt) throw nb::type_error("inputs must share one dtype (float32 or float64)");
  }
}

// Correspondences (B|1, N, 3) twice and optional weights (B|1, N) of one dtype: the
// checks every batched 3D-3D binding starts with.
struct Pairs {
  View a, b, w;
  std::int64_t n = 0, B = 0;
};
inline Pairs pairs(const Any& src, const Any& dst, const std::optional<Any>& weights) {
  Pairs p;
  p.a = view(src, "src", {-1, 3}), p.b = view(dst, "dst", {-1, 3});
  p.n = std::int64_t(src.shape(1));
  if (std::int64_t(dst.shape(1)) != p.n) throw nb::value_error("dst: N differs from src");
  p.w = view_opt(weights, "weights", {p.n});
  same_dtype({&p.a, &p.b, &p.w});
  p.B = batch_of({&p.a, &p.b, &p.w});
  return p;
}

template <class T>
inline Out<T> alloc(std::initializer_list<std::size_t> shape) {
  return alloc_array<T>(shape.size(), shape.begin());
}

// Threads only pay above ~2^16 points per thread on this kind of machine.
inline std::int64_t min_problems_per_thread(std::int64_t points_per_problem) {
  const std::int64_t per = points_per_problem > 0 ? points_per_problem : 1;
  const std::int64_t k = (std::int64_t(1) << 16) / per;
  return k > 1 ? k : 1;
}

}  // namespace arr
}  // namespace gv
