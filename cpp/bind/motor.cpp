// Bindings of the motor kernels (gavision/motor.h), batched over a leading axis of
// C-contiguous float32 / float64 rows (computed in double, written in the input dtype).
// A leading extent of 1 broadcasts against the batch. The Python layer flattens batch
// axes and validates values (finite, unit motors).
#include <cstdint>
#include <string>

#include "gavision/bind.h"
#include "gavision/motor.h"
#include "gavision/parallel.h"
#include "gavision/rigid_arrays.h"

namespace {
using gv::arr::Any;
using gv::arr::DType;
using gv::arr::View;
using gv::In;
namespace mo = gv::motor;

constexpr std::int64_t kReleaseGil = 1 << 13;
constexpr std::int64_t kPerThread = 1 << 15;

template <class T, int K>
inline void load(const View& v, std::int64_t i, double* out) {
  const T* p = v.data<T>() + (v.count == 1 ? 0 : i * K);
  for (int k = 0; k < K; ++k) out[k] = double(p[k]);
}

// out (B, KO) from x1 (B|1, K1) [, x2 (B|1, K2)] by f(x1, x2, out)
template <int K1, int K2, int KO, class F>
nb::object map2(const View& x1, const View& x2, int num_threads, F f) {
  if (K2 > 0) gv::arr::same_dtype({&x1, &x2});
  const std::int64_t B = K2 > 0 ? gv::arr::batch_of({&x1, &x2}) : x1.count;
  auto go = [&](auto tag) -> nb::object {
    using T = decltype(tag);
    auto out = gv::arr::alloc<T>({std::size_t(B), std::size_t(KO)});
    T* po = out.data();
    auto body = [&](std::int64_t lo, std::int64_t hi) {
      constexpr int K2e = (K2 > 0) ? K2 : 1;
      double a[K1], b[K2e], o[KO];
      for (std::int64_t i = lo; i < hi; ++i) {
        load<T, K1>(x1, i, a);
        if constexpr (K2 > 0) load<T, K2e>(x2, i, b);
        f(a, b, o);
        for (int k = 0; k < KO; ++k) po[i * KO + k] = T(o[k]);
      }
    };
    if (B >= kReleaseGil) {
      nb::gil_scoped_release release;
      gv::parallel_for(B, num_threads, kPerThread, body);
    } else {
      body(std::int64_t(0), B);
    }
    return nb::cast(out);
  };
  if (x1.dt == DType::F32) return go(float());
  return go(double());
}
}  // namespace

GV_BIND(motor) {
  m.def(
      "motor_mul",
      [](const Any& a, const Any& b, int nt) {
        View x = gv::arr::view(a, "a", {8}), y = gv::arr::view(b, "b", {8});
        return map2<8, 8, 8>(x, y, nt, [](const double* p, const double* q, double* o) { mo::mul(p, q, o); });
      },
      nb::arg("a"), nb::arg("b"), nb::arg("num_threads") = 0, "Motor products a b, renormalised (B, 8).");
  m.def(
      "motor_apply",
      [](const Any& c, const Any& x, int nt) {
        View u = gv::arr::view(c, "motor", {8}), v = gv::arr::view(x, "points", {3});
        return map2<8, 3, 3>(u, v, nt, [](const double* p, const double* q, double* o) { mo::apply_point(p, q, o); });
      },
      nb::arg("motor"), nb::arg("points"), nb::arg("num_threads") = 0, "R x R~ + t (B, 3).");
  m.def(
      "motor_translation",
      [](const Any& c, int nt) {
        View u = gv::arr::view(c, "motor", {8}), none;
        return map2<8, 0, 3>(u, none, nt, [](const double* p, const double*, double* o) { mo::translation(p, o); });
      },
      nb::arg("motor"), nb::arg("num_threads") = 0, "t = 2 <E R~>_2 (B, 3).");
  m.def(
      "motor_exp",
      [](const Any& b, int nt) {
        View u = gv::arr::view(b, "bivector", {6}), none;
        return map2<6, 0, 8>(u, none, nt, [](const double* p, const double*, double* o) { mo::exp(p, o); });
      },
      nb::arg("bivector"), nb::arg("num_threads") = 0, "exp(B) (B, 8).");
  m.def(
      "motor_log",
      [](const Any& c, int nt) {
        View u = gv::arr::view(c, "motor", {8}), none;
        return map2<8, 0, 6>(u, none, nt, [](const double* p, const double*, double* o) { mo::log(p, o); });
      },
      nb::arg("motor"), nb::arg("num_threads") = 0, "Principal log (B, 6).");
  m.def(
      "motor_point_to_plane",
      [](const In<double>& src, const In<double>& dst, const In<double>& normals, const In<double>& weights,
         const In<double>& r0, const In<double>& t0, int max_iterations, double tol) {
        if (src.ndim() != 3 || src.shape(2) != 3) throw nb::value_error("src: expected (B, N, 3)");
        const std::size_t B = src.shape(0), N = src.shape(1);
        auto same = [&](const In<double>& a, const char* name, std::size_t k) {
          if (a.ndim() != (k ? 3u : 2u) || a.shape(0) != B || a.shape(1) != N || (k && a.shape(2) != k))
            throw nb::value_error((std::string(name) + ": shape does not match src").c_str());
        };
        same(dst, "dst", 3);
        same(normals, "normals", 3);
        same(weights, "weights", 0);
        if (r0.ndim() != 2 || r0.shape(0) != B || r0.shape(1) != 4) throw nb::value_error("r0: expected (B, 4)");
        if (t0.ndim() != 2 || t0.shape(0) != B || t0.shape(1) != 3) throw nb::value_error("t0: expected (B, 3)");
        auto r = gv::arr::alloc<double>({B, 4});
        auto t = gv::arr::alloc<double>({B, 3});
        auto it = gv::arr::alloc<std::int64_t>({B});
        auto cv = gv::arr::alloc<bool>({B});
        auto H = gv::arr::alloc<double>({B, 6, 6});
        auto sq = gv::arr::alloc<double>({B, N});
        {
          nb::gil_scoped_release release;
          for (std::size_t b = 0; b < B; ++b)
            mo::point_to_plane(std::int64_t(N), src.data() + 3 * N * b, dst.data() + 3 * N * b,
                               normals.data() + 3 * N * b, weights.data() + N * b, r0.data() + 4 * b,
                               t0.data() + 3 * b, max_iterations, tol, r.data() + 4 * b, t.data() + 3 * b,
                               it.data() + b, cv.data() + b, H.data() + 36 * b, sq.data() + N * b);
        }
        return nb::make_tuple(r, t, it, cv, H, sq);
      },
      nb::arg("src"), nb::arg("dst"), nb::arg("normals"), nb::arg("weights"), nb::arg("r0"), nb::arg("t0"),
      nb::arg("max_iterations"), nb::arg("tol"),
      "Point-to-plane Gauss-Newton: (rotor (B, 4), t (B, 3), iterations, converged, H (B, 6, 6), sq (B, N)).");
}
