// Bindings of the rotor kernels (gavision/rotor.h), batched over a leading axis of
// C-contiguous float32 / float64 rows (computed in double, written in the input dtype).
// A leading extent of 1 broadcasts against the batch. The Python layer flattens batch
// axes and validates values (finite, unit where required). Compiled with
// -ffp-contract=off -fno-trapping-math and GV_FP_CONTRACT_OFF (CMakeLists.txt): the rotor
// ops inline into the element loops (rotor.h) and their selects if-convert, so the loops
// vectorise; IEEE results are unchanged (only exception flags may differ).
#include <nanobind/stl/optional.h>
#include <nanobind/stl/vector.h>

#include <atomic>
#include <cstdint>
#include <cstdlib>
#include <new>
#include <type_traits>
#include <vector>

#include "gavision/bind.h"
#include "gavision/parallel.h"
#include "gavision/rigid_arrays.h"
#include "gavision/rotor.h"

namespace {
using gv::arr::Any;
using gv::arr::DType;
using gv::arr::View;
namespace ro = gv::rotor;

constexpr std::int64_t kReleaseGil = 1 << 13;
constexpr std::int64_t kPerThread = 1 << 15;

// Output arrays of the rotor ops. gv::alloc_array (bind.h) allocates as numpy does: malloc,
// then transparent-huge-page advice for the page-aligned interior. A block that glibc maps
// fresh (above its mmap threshold) then faults 4 KiB at a time over the partial 2 MiB pages
// at both ends of a mapping that is not 2 MiB-aligned: up to 1024 faults, depending on
// where the kernel places the mapping (measured: 659 faults for a 10^6-quaternion output,
// 32 MB, where numpy's copy of the same size got 148 in the same run). From kHugeMinBytes
// on, such a fresh mapping is replaced by a block that is 2 MiB-aligned and a whole number
// of 2 MiB pages, all advised: bytes / 2 MiB faults (18 for that output, 40 for 10^6
// matrices, 72 MB, where numpy got 716 and scipy's as_matrix 17579). A block glibc serves
// from its heap (warm pages, reused call after call, cache-hot at small sizes) is kept as
// it is: a padded one there would land elsewhere (measured 1.5x slower at 10^5 matrices).
constexpr std::size_t kHugeMinBytes = std::size_t(1) << 22;
constexpr std::size_t kHugePage = std::size_t(1) << 21;

template <class T>
gv::Out<T> alloc_out(const std::vector<std::size_t>& shape) {
  std::size_t n = 1;
  for (std::size_t d : shape) n *= d;
  const std::size_t bytes = n * sizeof(T);
  if (bytes < kHugeMinBytes) return gv::arr::alloc_shape<T>(shape);
  void* p = std::malloc(bytes);
  if (!p) throw std::bad_alloc();
#if defined(__GLIBC__) && defined(__linux__) && defined(MADV_HUGEPAGE)
  // glibc returns a fresh mapping's block 2 * sizeof(size_t) past a page start (a heap block
  // lands there only by chance, and is then merely replaced by a padded one)
  if (reinterpret_cast<std::uintptr_t>(p) % 4096 == 2 * sizeof(std::size_t)) {
    std::free(p);
    const std::size_t padded = (bytes + kHugePage - 1) / kHugePage * kHugePage;
    p = nullptr;
    if (posix_memalign(&p, kHugePage, padded) != 0) throw std::bad_alloc();
    madvise(p, padded, MADV_HUGEPAGE);
  } else {
    const std::size_t off = (4096 - reinterpret_cast<std::uintptr_t>(p) % 4096) % 4096;
    madvise(static_cast<char*>(p) + off, (bytes - off) / 4096 * 4096, MADV_HUGEPAGE);
  }
#elif defined(__linux__) && defined(MADV_HUGEPAGE)
  const std::size_t off = (4096 - reinterpret_cast<std::uintptr_t>(p) % 4096) % 4096;
  madvise(static_cast<char*>(p) + off, (bytes - off) / 4096 * 4096, MADV_HUGEPAGE);
#endif
  nb::capsule owner(p, [](void* q) noexcept { std::free(q); });
  return gv::Out<T>(p, shape.size(), shape.data(), owner);
}

// Row i of a (count, K) view: the stride is 0 for a broadcast (count 1) operand, so the
// element loop has no branch.
template <class T, int K>
inline void load(const T* p, std::int64_t stride, std::int64_t i, double* out) {
  p += i * stride;
  for (int k = 0; k < K; ++k) out[k] = double(p[k]);
}

template <class F>
void run(std::int64_t B, int num_threads, F&& body) {
  if (B >= kReleaseGil) {
    nb::gil_scoped_release release;
    gv::parallel_for(B, num_threads, kPerThread, body);
  } else {
    body(std::int64_t(0), B);
  }
}

// out (B, KO) of T from in1 (B|1, K1) [, in2 (B|1, K2)] by f(double* x1, double* x2, double* out)
template <int K1, int K2, int KO, class F>
nb::object map2(const View& x1, const View& x2, int num_threads, F f) {
  gv::arr::same_dtype({&x1, &x2});
  const std::int64_t B = gv::arr::batch_of({&x1, &x2});
  auto go = [&](auto tag) -> nb::object {
    using T = decltype(tag);
    auto out = alloc_out<T>(gv::arr::out_shape({&x1, &x2}, B, {std::size_t(KO)}));
    T* po = out.data();
    run(B, num_threads, [&](std::int64_t lo, std::int64_t hi) {
      const T* p1 = x1.data<T>();
      const T* p2 = x2.present ? x2.data<T>() : nullptr;
      const std::int64_t s1 = x1.count == 1 ? 0 : K1, s2 = x2.count == 1 ? 0 : K2;
      // strides as constants where nothing broadcasts (the common case), so the element
      // loop vectorises; a broadcast operand keeps its runtime stride 0
      auto loop = [&](auto full) {
        constexpr bool kFull = decltype(full)::value;
        const std::int64_t t1 = kFull ? K1 : s1, t2 = kFull ? K2 : s2;
        for (std::int64_t i = lo; i < hi; ++i) {
          double a[K1 < 3 ? 3 : K1] = {0}, b[K2 > 0 ? K2 : 1], o[KO];
          load<T, K1>(p1, t1, i, a);
          if (K2 > 0) load<T, K2>(p2, t2, i, b);
          f(a, b, o);
          for (int k = 0; k < KO; ++k) po[i * KO + k] = T(o[k]);
        }
      };
      if (s1 == K1 && (K2 == 0 || s2 == K2))
        loop(std::true_type());
      else
        loop(std::false_type());
    });
    return nb::cast(out);
  };
  if (x1.dt == DType::F32) return go(float());
  return go(double());
}

template <int K1, int KO, class F>
nb::object map1(const View& x1, int num_threads, F f) {
  View none;
  return map2<K1, 0, KO>(x1, none, num_threads, [&](const double* a, const double*, double* o) { f(a, o); });
}

// out (B, KO) of T and a (B,) double side output.
template <int K1, int KO, class F>
nb::tuple map1_aux(const View& x1, int num_threads, F f) {
  const std::int64_t B = x1.count;
  auto go = [&](auto tag) -> nb::tuple {
    using T = decltype(tag);
    auto out = alloc_out<T>(gv::arr::out_shape({&x1}, B, {std::size_t(KO)}));
    auto aux = alloc_out<double>(gv::arr::out_shape({&x1}, B, {}));
    T* po = out.data();
    double* pa = aux.data();
    run(B, num_threads, [&](std::int64_t lo, std::int64_t hi) {
      double a[K1], o[KO];
      const T* p1 = x1.data<T>();
      constexpr std::int64_t s1 = K1;  // count == B: one operand never broadcasts
      for (std::int64_t i = lo; i < hi; ++i) {
        load<T, K1>(p1, s1, i, a);
        pa[i] = f(a, o);
        for (int k = 0; k < KO; ++k) po[i * KO + k] = T(o[k]);
      }
    });
    return nb::make_tuple(out, aux);
  };
  if (x1.dt == DType::F32) return go(float());
  return go(double());
}

// exp(I scale v) over rows by ro::exp_rows (vectorised sincos), split across threads;
// (out, count of rows whose angle is not finite).
nb::tuple exp_call(const Any& vin, double scale, int num_threads) {
  const View v = gv::arr::view_rows(vin, "bivector", {3});
  const std::int64_t B = v.count;
  auto go = [&](auto tag) -> nb::tuple {
    using T = decltype(tag);
    auto out = alloc_out<T>(gv::arr::out_shape({&v}, B, {4}));
    T* po = out.data();
    const T* pi = v.data<T>();
    std::atomic<std::int64_t> bad{0};
    run(B, num_threads, [&](std::int64_t lo, std::int64_t hi) {
      bad += ro::exp_rows(pi + 3 * lo, po + 4 * lo, hi - lo, scale);
    });
    return nb::make_tuple(out, std::int64_t(bad.load()));
  };
  if (v.dt == DType::F32) return go(float());
  return go(double());
}

std::vector<int> check_axes(const std::vector<int>& axes, std::size_t lo, std::size_t hi) {
  if (axes.size() < lo || axes.size() > hi) throw nb::value_error("axes: bad length");
  for (int a : axes)
    if (a < 0 || a > 2) throw nb::value_error("axes: entries must be 0, 1 or 2");
  return axes;
}

}  // namespace

GV_BIND(rotor) {
  m.def(
      "rotor_mul",
      [](const Any& a, const Any& b, int nt, bool normalise) {
        return map2<4, 4, 4>(gv::arr::view_rows(a, "a", {4}), gv::arr::view_rows(b, "b", {4}), nt,
                             [normalise](const double* x, const double* y, double* o) {
                               ro::mul(x, y, o);
                               if (normalise) ro::renormalise(o);
                             });
      },
      nb::arg("a"), nb::arg("b"), nb::arg("num_threads") = 0, nb::arg("normalise") = false,
      "Even products a b, (B, 4); normalise: divided by |a b| where that is not 1 to 8 eps "
      "(Rotor composition, so long chains stay unit).");
  m.def(
      "rotor_apply",
      [](const Any& r, const Any& v, bool inverse, int nt) {
        View vr = gv::arr::view_rows(r, "rotor", {4}), vv = gv::arr::view_rows(v, "vectors", {3});
        return map2<4, 3, 3>(vr, vv, nt, [inverse](const double* x, const double* y, double* o) {
          ro::apply(x, y, o, inverse);
        });
      },
      nb::arg("rotor"), nb::arg("vectors"), nb::arg("inverse") = false, nb::arg("num_threads") = 0,
      "R v R~ (R~ v R if inverse), (B, 3).");
  m.def(
      "rotor_to_matrix",
      [](const Any& r, bool normalise, int nt) {
        return map1<4, 9>(gv::arr::view_rows(r, "rotor", {4}), nt,
                          [normalise](const double* x, double* o) { ro::to_matrix(x, o, normalise); });
      },
      nb::arg("rotor"), nb::arg("normalise") = true, nb::arg("num_threads") = 0, "Rotation matrices (B, 9).");
  m.def(
      "rotor_to_matrix_unit",
      [](const Any& r, int nt) {
        return map1<4, 9>(gv::arr::view_rows(r, "rotor", {4}), nt,
                          [](const double* x, double* o) { ro::to_matrix_unit(x, o); });
      },
      nb::arg("rotor"), nb::arg("num_threads") = 0,
      "Rotation matrices (B, 9) of unit rotors, scipy's homogeneous form (no division by |R|^2).");
  m.def(
      "rotor_from_matrix",
      [](const Any& mtx, int nt) {
        View v = gv::arr::view_rows(mtx, "matrix", {3, 3});
        const bool f32 = v.dt == DType::F32;
        return map1_aux<9, 4>(v, nt, [f32](const double* x, double* o) { return ro::from_matrix(x, o, f32); });
      },
      nb::arg("matrix"), nb::arg("num_threads") = 0,
      "Rotors of (B, 3, 3) matrices (polar projection of non-orthogonal ones): (rotor (B, 4), det (B,)).");
  m.def(
      "rotor_shepperd",
      [](const Any& mtx, int nt) {
        return map1<9, 4>(gv::arr::view_rows(mtx, "matrix", {3, 3}), nt,
                          [](const double* x, double* o) { ro::shepperd(x, o); });
      },
      nb::arg("matrix"), nb::arg("num_threads") = 0, "Shepperd's conversion of (B, 3, 3) matrices.");
  m.def(
      "rotor_from_quat",
      [](const Any& q, bool scalar_first, int nt) {
        return map1_aux<4, 4>(gv::arr::view_rows(q, "quat", {4}), nt, [scalar_first](const double* x, double* o) {
          return ro::from_quat(x, o, scalar_first);
        });
      },
      nb::arg("quat"), nb::arg("scalar_first") = false, nb::arg("num_threads") = 0,
      "Unit rotors of Hamilton quaternions: (rotor (B, 4), |q|^2 (B,)).");
  m.def(
      "rotor_as_quat",
      [](const Any& r, bool canonical, bool scalar_first, int nt) {
        const View v = gv::arr::view_rows(r, "rotor", {4});
        // the flags as constants of the element loop (a flag tested per element made this
        // permutation 4x slower than a copy)
        auto with = [&](auto canon, auto first) {
          using C = decltype(canon);
          using S = decltype(first);
          return map1<4, 4>(v, nt, [](const double* x, double* o) { ro::as_quat(x, o, C::value, S::value); });
        };
        using T_ = std::true_type;
        using F_ = std::false_type;
        if (canonical) return scalar_first ? with(T_(), T_()) : with(T_(), F_());
        return scalar_first ? with(F_(), T_()) : with(F_(), F_());
      },
      nb::arg("rotor"), nb::arg("canonical") = false, nb::arg("scalar_first") = false, nb::arg("num_threads") = 0,
      "Hamilton quaternions (B, 4).");
  m.def(
      "rotor_canonical",
      [](const Any& r, int nt) {
        return map1<4, 4>(gv::arr::view_rows(r, "rotor", {4}), nt, [](const double* x, double* o) { ro::canonical(x, o); });
      },
      nb::arg("rotor"), nb::arg("num_threads") = 0, "scipy's canonical sign (B, 4).");
  m.def(
      "rotor_inv",
      [](const Any& r, int nt) {
        return map1<4, 4>(gv::arr::view_rows(r, "rotor", {4}), nt, [](const double* x, double* o) {
          o[0] = x[0], o[1] = -x[1], o[2] = -x[2], o[3] = -x[3];
        });
      },
      nb::arg("rotor"), nb::arg("num_threads") = 0, "Reverse R~ (B, 4).");
  m.def(
      "rotor_exp",
      [](const Any& v, double scale, int nt) {
        nb::tuple r = exp_call(v, scale, nt);
        return nb::object(nb::borrow(r[0]));  // a new reference, taken while r holds it
      },
      nb::arg("bivector"), nb::arg("scale") = 1.0, nb::arg("num_threads") = 0,
      "exp(I scale v) (B, 4); from_rotvec is scale = -1/2.");
  m.def(
      "rotor_exp_checked",
      [](const Any& v, double scale, int nt) { return exp_call(v, scale, nt); },
      nb::arg("bivector"), nb::arg("scale") = 1.0, nb::arg("num_threads") = 0,
      "(exp(I scale v) (B, 4), number of rows whose angle |scale v| is not finite: NaN / inf "
      "input or overflow; their rows are NaN).");
  m.def(
      "vmath_sincos",
      [](const Any& x) {
        const View v = gv::arr::view_rows(x, "x", {});
        if (v.dt != DType::F64) throw nb::type_error("x: expected float64");
        auto s = gv::arr::alloc_shape<double>(gv::arr::out_shape({&v}, v.count, {}));
        auto c = gv::arr::alloc_shape<double>(gv::arr::out_shape({&v}, v.count, {}));
        auto ok = gv::arr::alloc_shape<bool>(gv::arr::out_shape({&v}, v.count, {}));
        const double* px = v.data<double>();
        for (std::int64_t i = 0; i < v.count; ++i) {
          gv::vmath::sincos(px[i], s.data()[i], c.data()[i]);
          ok.data()[i] = gv::vmath::sincos_in_range(px[i]);
        }
        return nb::make_tuple(s, c, ok);
      },
      nb::arg("x"),
      "gv::vmath::sincos of float64 x (any shape), for its accuracy test: (sin, cos, in_range); "
      "sin / cos are unspecified where in_range is False.");
  m.def(
      "vmath_atan2",
      [](const Any& y, const Any& x) {
        const View vy = gv::arr::view_rows(y, "y", {}), vx = gv::arr::view_rows(x, "x", {});
        if (vy.dt != DType::F64 || vx.dt != DType::F64) throw nb::type_error("y, x: expected float64");
        if (vy.count != vx.count) throw nb::value_error("y, x: expected the same size");
        auto o = gv::arr::alloc<double>({std::size_t(vy.count)});
        for (std::int64_t i = 0; i < vy.count; ++i) o.data()[i] = gv::vmath::atan2(vy.data<double>()[i], vx.data<double>()[i]);
        return o;
      },
      nb::arg("y"), nb::arg("x"), "gv::vmath::atan2 of float64 y, x (n,), for its accuracy test.");
  m.def(
      "rotor_log",
      [](const Any& r, double scale, int nt) {
        return map1<4, 3>(gv::arr::view_rows(r, "rotor", {4}), nt,
                          [scale](const double* x, double* o) { ro::log(x, o, scale); });
      },
      nb::arg("rotor"), nb::arg("scale") = 1.0, nb::arg("num_threads") = 0, "Principal log times scale (B, 3).");
  m.def(
      "rotor_as_rotvec",
      [](const Any& r, double scale, int nt) {
        return map1<4, 3>(gv::arr::view_rows(r, "rotor", {4}), nt,
                          [scale](const double* x, double* o) { ro::as_rotvec(x, o, scale); });
      },
      nb::arg("rotor"), nb::arg("scale") = -2.0, nb::arg("num_threads") = 0,
      "Rotation vectors (B, 3): scale log(canonical R), scale = -2 (radians).");
  m.def(
      "rotor_magnitude",
      [](const Any& r, int nt) {
        View v = gv::arr::view_rows(r, "rotor", {4});
        auto res = map1_aux<4, 1>(v, nt, [](const double* x, double* o) {
          o[0] = 0.0;
          return ro::magnitude(x);
        });
        return nb::object(nb::borrow(res[1]));
      },
      nb::arg("rotor"), nb::arg("num_threads") = 0, "Rotation angles in [0, pi] (B,) float64.");
  m.def(
      "rotor_from_euler",
      [](const Any& angles, std::vector<int> axes, bool intrinsic, double scale, int nt) {
        check_axes(axes, 1, 3);
        const int n = int(axes.size());
        View v = gv::arr::view_rows(angles, "angles", {n});
        int ax[3] = {axes[0], n > 1 ? axes[1] : 0, n > 2 ? axes[2] : 0};
        auto f = [=](const double* x, double* o) {
          double a3[3] = {x[0], n > 1 ? x[1] : 0.0, n > 2 ? x[2] : 0.0};
          ro::from_euler(a3, ax, n, intrinsic, scale, o);
        };
        if (n == 1) return map1<1, 4>(v, nt, f);
        if (n == 2) return map1<2, 4>(v, nt, f);
        return map1<3, 4>(v, nt, f);
      },
      nb::arg("angles"), nb::arg("axes"), nb::arg("intrinsic"), nb::arg("scale") = 1.0, nb::arg("num_threads") = 0,
      "Rotors of Euler angles (B, len(axes)), scipy's conventions.");
  m.def(
      "rotor_as_euler",
      [](const Any& r, std::vector<int> axes, bool intrinsic, double scale, int nt) {
        check_axes(axes, 3, 3);
        View v = gv::arr::view_rows(r, "rotor", {4});
        int ax[3] = {axes[0], axes[1], axes[2]};
        return map1_aux<4, 3>(v, nt, [=](const double* x, double* o) {
          return ro::as_euler(x, ax, intrinsic, scale, o) ? 1.0 : 0.0;
        });
      },
      nb::arg("rotor"), nb::arg("axes"), nb::arg("intrinsic"), nb::arg("scale") = 1.0, nb::arg("num_threads") = 0,
      "Euler angles (B, 3) and (B,) 1.0 where not at gimbal lock.");
  m.def(
      "rotor_slerp",
      [](const Any& r0, const Any& r1, const Any& t, int nt) {
        View a = gv::arr::view_rows(r0, "r0", {4}), b = gv::arr::view_rows(r1, "r1", {4}), vt = gv::arr::view_rows(t, "t", {});
        gv::arr::same_dtype({&a, &b, &vt});
        const std::int64_t B = gv::arr::batch_of({&a, &b, &vt});
        auto go = [&](auto tag) -> nb::object {
          using T = decltype(tag);
          auto out = alloc_out<T>({std::size_t(B), 4});
          T* po = out.data();
          run(B, nt, [&](std::int64_t lo, std::int64_t hi) {
            double x[4], y[4], tt[1], o[4];
            const std::int64_t sa = a.count == 1 ? 0 : 4, sb = b.count == 1 ? 0 : 4, st = vt.count == 1 ? 0 : 1;
            for (std::int64_t i = lo; i < hi; ++i) {
              load<T, 4>(a.data<T>(), sa, i, x);
              load<T, 4>(b.data<T>(), sb, i, y);
              load<T, 1>(vt.data<T>(), st, i, tt);
              ro::slerp(x, y, tt[0], o);
              for (int k = 0; k < 4; ++k) po[4 * i + k] = T(o[k]);
            }
          });
          return nb::cast(out);
        };
        if (a.dt == DType::F32) return go(float());
        return go(double());
      },
      nb::arg("r0"), nb::arg("r1"), nb::arg("t"), nb::arg("num_threads") = 0,
      "Shortest-arc slerp R0 (R~0 R1)^t, (B, 4).");
}
