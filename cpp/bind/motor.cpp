// Bindings of the motor kernels (gavision/motor.h), batched over a leading axis of
// C-contiguous float32 / float64 rows (computed in double, written in the input dtype).
// A leading extent of 1 broadcasts against the batch. The Python layer flattens batch
// axes and validates values (finite, unit motors).
#include <nanobind/stl/optional.h>
#include <nanobind/stl/vector.h>

#include <cmath>
#include <cstdint>
#include <optional>
#include <string>
#include <vector>

#include "gavision/bind.h"
#include "gavision/motor.h"
#include "gavision/motor_estimate.h"
#include "gavision/motor_ransac.h"
#include "gavision/parallel.h"
#include "gavision/point_to_plane.h"
#include "gavision/rigid_arrays.h"

namespace {
using gv::arr::Any;
using gv::arr::DType;
using gv::arr::View;
using gv::In;
namespace mo = gv::motor;

constexpr std::int64_t kReleaseGil = 1 << 13;
constexpr std::int64_t kPerThread = 1 << 15;

// The 12 entries (src, dst, weights of points, lines, planes, point_to_plane) of
// motor_estimate / motor_ransac, each None or (B | 1, N_kind, dim) / (B | 1, N_kind):
// checked once, then viewed per problem as motor_estimate.h's Sets.
struct MotorSets {
  using Arrays = std::vector<std::optional<In<double>>>;
  const Arrays& arrays;
  std::size_t B;
  std::size_t n[4] = {0, 0, 0, 0};

  MotorSets(const Arrays& a_in, std::size_t batch) : arrays(a_in), B(batch) {
    namespace me = gv::motor_est;
    if (arrays.size() != 12) throw nb::value_error("arrays: expected 12 entries");
    for (int k = 0; k < 4; ++k) {
      const auto& a = arrays[3 * k];
      const auto& b = arrays[3 * k + 1];
      const auto& w = arrays[3 * k + 2];
      if (!a) continue;
      if (!b || a->ndim() != 3 || b->ndim() != 3 || a->shape(2) != std::size_t(me::kDimA[k]) ||
          b->shape(2) != std::size_t(me::kDimB[k]) || a->shape(1) != b->shape(1))
        throw nb::value_error("arrays: inconsistent shapes");
      n[k] = a->shape(1);
      for (const auto* x : {&*a, &*b})
        if (x->shape(0) != 1 && x->shape(0) != B) throw nb::value_error("arrays: leading extent");
      if (w && (w->ndim() != 2 || w->shape(1) != n[k] || (w->shape(0) != 1 && w->shape(0) != B)))
        throw nb::value_error("arrays: weights shape");
    }
  }

  // the (B, N_kind) output weights and inlier masks of every kind
  void alloc_outputs(std::vector<nb::object>& wo, std::vector<nb::object>& io, double* wp[4], bool* ip[4]) const {
    for (int k = 0; k < 4; ++k) {
      auto wa = gv::arr::alloc<double>({B, n[k]});
      auto ia = gv::arr::alloc<bool>({B, n[k]});
      wp[k] = wa.data(), ip[k] = ia.data();
      wo.push_back(nb::cast(wa)), io.push_back(nb::cast(ia));
    }
  }

  // problem b's Sets; sq: scratch of n[0] + ... + n[3] doubles
  void problem(std::size_t b, double* const wp[4], bool* const ip[4], double* sq,
               gv::motor_est::Set sets[4]) const {
    namespace me = gv::motor_est;
    std::size_t off = 0;
    for (int k = 0; k < 4; ++k) {
      me::Set& st = sets[k];
      st.n = std::int64_t(n[k]);
      if (n[k]) {
        const auto& a = *arrays[3 * k];
        const auto& d = *arrays[3 * k + 1];
        st.a = a.data() + (a.shape(0) == 1 ? 0 : b * n[k] * me::kDimA[k]);
        st.b = d.data() + (d.shape(0) == 1 ? 0 : b * n[k] * me::kDimB[k]);
        if (arrays[3 * k + 2]) {
          const auto& w = *arrays[3 * k + 2];
          st.w = w.data() + (w.shape(0) == 1 ? 0 : b * n[k]);
        }
      }
      st.w_out = wp[k] + b * n[k];
      st.inl_out = ip[k] + b * n[k];
      st.sq = sq + off;
      off += n[k];
    }
  }
};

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

  m.def(
      "motor_refine_point_to_plane",
      [](const In<double>& src, const In<double>& dst, const In<double>& normals,
         const std::optional<In<double>>& weights, const std::optional<In<double>>& r0,
         const std::optional<In<double>>& t0, int loss, double scale, int max_iterations, double tol,
         double degenerate_tol) {
        // every array: a leading extent B or 1 (shared by every problem)
        auto lead = [](const In<double>& a, const char* name, std::size_t nd, std::size_t k1, std::size_t k2) {
          if (a.ndim() != nd || a.shape(1) != k1 || (nd == 3 && a.shape(2) != k2))
            throw nb::value_error((std::string(name) + ": unexpected shape").c_str());
          return std::size_t(a.shape(0));
        };
        if (src.ndim() != 3 || src.shape(2) != 3) throw nb::value_error("src: expected (B, N, 3)");
        const std::size_t N = src.shape(1);
        std::vector<std::size_t> counts = {lead(src, "src", 3, N, 3), lead(dst, "dst", 3, N, 3),
                                           lead(normals, "normals", 3, N, 3)};
        if (weights) counts.push_back(lead(*weights, "weights", 2, N, 0));
        if (r0.has_value() != t0.has_value()) throw nb::value_error("r0, t0: give both or neither");
        if (r0) counts.push_back(lead(*r0, "r0", 2, 4, 0)), counts.push_back(lead(*t0, "t0", 2, 3, 0));
        std::size_t B = 1;
        for (std::size_t c : counts)
          if (c != 1) {
            if (B != 1 && c != B) throw nb::value_error("leading extents differ");
            B = c;
          }
        for (std::size_t c : counts)
          if (c == 0) B = 0;
        auto at = [&](const In<double>& a, std::size_t b, std::size_t row) {
          return a.data() + (a.shape(0) == 1 ? 0 : b * row);
        };
        // few outputs (each array costs a Python allocation): F (B, 11) = rotor, t, rmse,
        // conditioning, scale 1, noise ratio 0; I (B, 3) = status, iterations, inliers
        auto F = gv::arr::alloc<double>({B, 11});
        auto I = gv::arr::alloc<std::int64_t>({B, 3});
        auto wo = gv::arr::alloc<double>({B, N});
        auto inl = gv::arr::alloc<bool>({B, N});
        thread_local std::vector<double> sq;
        sq.resize(N);
        int flags = 0;
        {
          nb::gil_scoped_release release;
          thread_local gv::p2pl::Work wk;  // scratch kept between calls (no allocation per call)
          thread_local std::vector<double> dq;
          for (std::size_t b = 0; b < B && !flags; ++b) {
            const gv::p2pl::Result res = gv::p2pl::refine(
                std::int64_t(N), at(src, b, 3 * N), at(dst, b, 3 * N), at(normals, b, 3 * N),
                weights ? at(*weights, b, N) : static_cast<const double*>(nullptr),
                r0 ? at(*r0, b, 4) : nullptr, t0 ? at(*t0, b, 3) : nullptr, loss, scale, max_iterations,
                tol, degenerate_tol, sq.data(), wo.data() + N * b, inl.data() + N * b, wk, dq);
            flags |= res.flags;
            double* f = F.data() + 11 * b;
            for (int k = 0; k < 4; ++k) f[k] = res.r[k];
            for (int k = 0; k < 3; ++k) f[4 + k] = res.t[k];
            f[7] = res.rmse, f[8] = res.cond, f[9] = 1.0, f[10] = 0.0;
            std::int64_t* o = I.data() + 3 * b;
            o[0] = res.status, o[1] = res.iters, o[2] = res.num_inliers;
          }
        }
        return nb::make_tuple(F, I, wo, inl, flags);
      },
      nb::arg("src"), nb::arg("dst"), nb::arg("normals"), nb::arg("weights").none(), nb::arg("r0").none(),
      nb::arg("t0").none(), nb::arg("loss"), nb::arg("scale"), nb::arg("max_iterations"), nb::arg("tol"),
      nb::arg("degenerate_tol"),
      "The whole point-to-plane refinement (gavision/point_to_plane.h): (F (B, 11) = rotor, t, rmse, "
      "conditioning, 1, 0; I (B, 3) = status, iterations, num_inliers; weights (B, N); inliers (B, N); "
      "input flags).");

  m.def(
      "motor_refine_point_to_plane1",
      [](nb::handle src_h, nb::handle dst_h, nb::handle nrm_h, nb::handle w_h, nb::handle init_h, int loss,
         double scale, int max_iterations, double tol, double degenerate_tol,
         nb::ndarray<double, nb::c_contig, nb::device::cpu, nb::shape<11>> out) -> nb::object {
        // One problem: src, dst, normals (N, 3) float64, weights (N) or None,
        // init None, a motor (8) or rotor + translation (7). Anything else: None (the general
        // path converts or raises). out (11) = rotor, t, rmse, conditioning, 1, 0.
        // (N, 3) rows of any strides (column slices of an (N, 6) array are common): rows that
        // are not packed are copied once into scratch here
        using A2 = nb::ndarray<const double, nb::shape<-1, 3>, nb::device::cpu>;
        using A1 = nb::ndarray<const double, nb::ndim<1>, nb::device::cpu>;
        A2 src, dst, nrm;
        if (!nb::try_cast(src_h, src, false) || !nb::try_cast(dst_h, dst, false) || !nb::try_cast(nrm_h, nrm, false))
          return nb::none();
        const std::size_t N = src.shape(0);
        if (dst.shape(0) != N || nrm.shape(0) != N) return nb::none();
        thread_local std::vector<double> packed[4];
        auto rows = [&](const A2& a, std::vector<double>& buf) -> const double* {
          if (N == 0 || (a.stride(0) == 3 && a.stride(1) == 1)) return a.data();
          buf.resize(3 * N);
          const double* p = a.data();
          const std::int64_t s0 = a.stride(0), s1 = a.stride(1);
          for (std::size_t i = 0; i < N; ++i)
            for (int c = 0; c < 3; ++c) buf[3 * i + c] = p[std::int64_t(i) * s0 + c * s1];
          return buf.data();
        };
        const double* xs = rows(src, packed[0]);
        const double* qs = rows(dst, packed[1]);
        const double* ns = rows(nrm, packed[2]);
        A1 w, init;
        const double* wp = nullptr;
        if (!w_h.is_none()) {
          if (!nb::try_cast(w_h, w, false) || w.shape(0) != N) return nb::none();
          wp = w.data();
          if (N && w.stride(0) != 1) {
            packed[3].resize(N);
            for (std::size_t i = 0; i < N; ++i) packed[3][i] = wp[std::int64_t(i) * w.stride(0)];
            wp = packed[3].data();
          }
        }
        double r0[4], t0[3];
        bool have_init = false;
        if (!init_h.is_none()) {
          if (!nb::try_cast(init_h, init, false) || (init.shape(0) != 8 && init.shape(0) != 7) || init.stride(0) != 1)
            return nb::none();
          const double* c = init.data();
          for (int k = 0; k < 4; ++k) r0[k] = c[k];
          if (init.shape(0) == 8)
            mo::translation(c, t0);
          else
            for (int k = 0; k < 3; ++k) t0[k] = c[4 + k];
          have_init = true;
        }
        auto wo = gv::arr::alloc<double>({N});
        auto inl = gv::arr::alloc<bool>({N});
        thread_local std::vector<double> sq;
        sq.resize(N);
        gv::p2pl::Result res;
        {
          nb::gil_scoped_release release;
          thread_local gv::p2pl::Work wk;
          thread_local std::vector<double> dq;
          res = gv::p2pl::refine(std::int64_t(N), xs, qs, ns, wp, have_init ? r0 : nullptr,
                                 have_init ? t0 : nullptr, loss, scale, max_iterations, tol, degenerate_tol,
                                 sq.data(), wo.data(), inl.data(), wk, dq);
        }
        double* f = out.data();
        for (int k = 0; k < 4; ++k) f[k] = res.r[k];
        for (int k = 0; k < 3; ++k) f[4 + k] = res.t[k];
        f[7] = res.rmse, f[8] = res.cond, f[9] = 1.0, f[10] = 0.0;
        return nb::make_tuple(res.status, res.iters, res.num_inliers, res.flags, wo, inl);
      },
      nb::arg("src"), nb::arg("dst"), nb::arg("normals"), nb::arg("weights").none(), nb::arg("init").none(),
      nb::arg("loss"), nb::arg("scale"), nb::arg("max_iterations"), nb::arg("tol"), nb::arg("degenerate_tol"),
      nb::arg("out"),
      "motor_refine_point_to_plane for one (N, 3) float64 problem, fields in out (11): (status, iterations, "
      "num_inliers, input flags, weights (N), inliers (N)), or None for other structures.");

  m.def(
      "motor_prepare",
      [](const std::vector<std::optional<In<double>>>& arrays) {
        // The value checks and the normalisation of estimate_motor's inputs (the Python
        // reference: motor_estimation._parse, primitives.Line / Plane) in one pass each:
        // arrays: 12 entries (src, dst, weights of points, lines, planes, point_to_plane),
        // each None or C-contiguous rows (M, dim) / weights (M,). Returns (out, flags):
        // out[j] the normalised copy of a line / plane entry (lines: d / |d|, m / |d| made
        // orthogonal to d; planes: (n, d) / |n|), None elsewhere; flags[j]: 1 a NaN / inf,
        // 2 a zero direction / normal, 4 a negative weight.
        if (arrays.size() != 12) throw nb::value_error("arrays: expected 12 entries");
        static const int kDim[12] = {3, 3, 0, 6, 6, 0, 4, 4, 0, 3, 4, 0};  // 0: weights
        std::vector<nb::object> out(12, nb::none());
        std::vector<std::int64_t> flags(12, 0);
        for (int j = 0; j < 12; ++j) {
          if (!arrays[std::size_t(j)]) continue;
          const In<double>& x = *arrays[std::size_t(j)];
          const int dim = kDim[j];
          if (dim == 0 ? x.ndim() != 1 : (x.ndim() != 2 || x.shape(1) != std::size_t(dim)))
            throw nb::value_error("arrays: expected (M, dim) rows / (M,) weights");
          const std::size_t M = x.shape(0);
          const double* p = x.data();
          std::int64_t f = 0;
          if (dim == 0) {
            const int wf = gv::weight_flags(p, std::int64_t(M));
            flags[std::size_t(j)] = (wf & 1 ? 1 : 0) | (wf & 2 ? 4 : 0);
            continue;
          }
          double probe = 0.0;  // NaN iff an entry is NaN / inf
          for (std::size_t i = 0; i < M * std::size_t(dim); ++i) probe += p[i] * 0.0;
          if (!(probe == 0.0)) {
            flags[std::size_t(j)] = 1;
            continue;
          }
          if (dim == 3) continue;  // points: nothing to normalise
          auto o = gv::arr::alloc<double>({M, std::size_t(dim)});
          double* q = o.data();
          for (std::size_t i = 0; i < M; ++i) {
            const double* c = p + dim * i;
            double* r = q + dim * i;
            const double nn = std::sqrt(c[0] * c[0] + c[1] * c[1] + c[2] * c[2]);
            if (!(nn > 0)) {
              f |= 2;
              for (int k = 0; k < dim; ++k) r[k] = 0.0;
              continue;
            }
            for (int k = 0; k < dim; ++k) r[k] = c[k] / nn;
            if (dim == 6) {  // the Plücker condition: m orthogonal to the unit d
              const double md = r[3] * r[0] + r[4] * r[1] + r[5] * r[2];
              for (int k = 0; k < 3; ++k) r[3 + k] -= md * r[k];
            }
          }
          flags[std::size_t(j)] = f;
          out[std::size_t(j)] = nb::cast(o);
        }
        return nb::make_tuple(out, flags);
      },
      nb::arg("arrays"),
      "estimate_motor's input pass: finiteness, weights >= 0, zero directions / normals, and the "
      "normalised lines / planes: (out (12 entries, None where unchanged), flags (12,): 1 NaN / inf, "
      "2 zero direction / normal, 4 negative weight).");

  m.def(
      "motor_estimate",
      [](const std::vector<std::optional<In<double>>>& arrays, std::size_t B, int loss, double scale,
         int max_iterations, double tol, double ridge_tol, double degenerate_tol) {
        // arrays: 12 entries, (src, dst, weights) of points, lines, planes, point_to_plane,
        // each None or (B | 1, N_kind, dim) / (B | 1, N_kind); the Python layer checked them
        namespace me = gv::motor_est;
        const MotorSets sets_in(arrays, B);
        const std::size_t* n = sets_in.n;
        auto F = gv::arr::alloc<double>({B, 10});
        auto I = gv::arr::alloc<std::int64_t>({B, 3});
        std::vector<nb::object> wo, io;
        double* wp[4];
        bool* ip[4];
        sets_in.alloc_outputs(wo, io, wp, ip);
        {
          nb::gil_scoped_release release;
          std::vector<double> sq(n[0] + n[1] + n[2] + n[3] + 1);
          for (std::size_t b = 0; b < B; ++b) {
            me::Set sets[4];
            sets_in.problem(b, wp, ip, sq.data(), sets);
            const me::Result res = me::estimate(sets, loss, scale, max_iterations, tol, ridge_tol, degenerate_tol);
            double* f = F.data() + 10 * b;
            for (int k = 0; k < 4; ++k) f[k] = res.r[k];
            for (int k = 0; k < 3; ++k) f[4 + k] = res.t[k];
            f[7] = res.cost, f[8] = res.rmse, f[9] = res.cond;
            std::int64_t* o = I.data() + 3 * b;
            o[0] = res.status, o[1] = res.iters, o[2] = res.num_inliers;
          }
        }
        return nb::make_tuple(F, I, wo, io);
      },
      nb::arg("arrays"), nb::arg("B"), nb::arg("loss"), nb::arg("scale"), nb::arg("max_iterations"),
      nb::arg("tol"), nb::arg("ridge_tol"), nb::arg("degenerate_tol"),
      "estimate_motor without RANSAC (gavision/motor_estimate.h): (F (B, 10) = rotor, t, cost, rmse, "
      "conditioning; I (B, 3) = status, iterations, num_inliers; weights per kind; inliers per kind).");

  m.def(
      "motor_ransac",
      [](const std::vector<std::optional<In<double>>>& arrays, std::size_t B, bool p2p_pool, double threshold,
         double confidence, std::int64_t min_iterations, std::int64_t max_iterations, std::uint64_t seed,
         std::uint64_t problem_offset, bool msac, bool local_optimization, int lo_iterations,
         std::int64_t min_inliers, double significance, std::int64_t hypotheses_per_round,
         std::int64_t max_round_elements, int loss, double scale, int max_it, double tol, double ridge_tol,
         double degenerate_tol) {
        // arrays: as motor_estimate's (12 entries, (B | 1, N_kind, dim)); the Python layer
        // checked them. Problems run one after the other, each on its own (ransac.h).
        namespace me = gv::motor_est;
        namespace mr = gv::motor_ransac;
        const MotorSets sets_in(arrays, B);
        const std::size_t* n = sets_in.n;
        int pool[4], npool = 0;
        if (p2p_pool) {
          pool[npool++] = me::P2PL;
        } else {
          for (int k = 0; k < 3; ++k)
            if (arrays[3 * k]) pool[npool++] = k;
        }
        if (npool == 0) throw nb::value_error("arrays: empty pool");
        const gv::ransac::Options o = gv::ransac::make_options(
            threshold, confidence, min_iterations, max_iterations, seed, problem_offset, msac, local_optimization,
            lo_iterations, min_inliers, significance, hypotheses_per_round, max_round_elements);
        mr::Refine rf;
        rf.loss = loss, rf.scale = scale, rf.max_iterations = max_it, rf.tol = tol, rf.ridge = ridge_tol;
        rf.degenerate_tol = degenerate_tol;
        // F (B, 12) = rotor, t, cost, rmse, conditioning, score, chance rate;
        // I (B, 5) = status, iterations, num_inliers, RANSAC iterations, LO steps
        auto F = gv::arr::alloc<double>({B, 12});
        auto I = gv::arr::alloc<std::int64_t>({B, 5});
        std::vector<nb::object> wo, io;
        double* wp[4];
        bool* ip[4];
        sets_in.alloc_outputs(wo, io, wp, ip);
        // problems are independent (each samples by its own index): threads, when
        // gavision.set_num_threads allows them, never change the results
        auto body = [&](std::int64_t lo, std::int64_t hi) {
          std::vector<double> sq(n[0] + n[1] + n[2] + n[3] + 1);
          for (std::size_t b = std::size_t(lo); b < std::size_t(hi); ++b) {
            me::Set sets[4];
            sets_in.problem(b, wp, ip, sq.data(), sets);
            const mr::Output res = mr::run_one(sets, pool, npool, o, rf, std::int64_t(b));
            double* f = F.data() + 12 * b;
            for (int k = 0; k < 4; ++k) f[k] = res.r[k];
            for (int k = 0; k < 3; ++k) f[4 + k] = res.t[k];
            f[7] = res.cost, f[8] = res.rmse, f[9] = res.cond, f[10] = res.score, f[11] = res.chance_rate;
            std::int64_t* q = I.data() + 5 * b;
            q[0] = res.status, q[1] = res.iters, q[2] = res.num_inliers, q[3] = res.num_iterations, q[4] = res.num_lo;
          }
        };
        {
          nb::gil_scoped_release release;
          gv::parallel_for(std::int64_t(B), 0, 2, body);
        }
        return nb::make_tuple(F, I, wo, io);
      },
      nb::arg("arrays"), nb::arg("B"), nb::arg("p2p_pool"), nb::arg("threshold"), nb::arg("confidence"),
      nb::arg("min_iterations"), nb::arg("max_iterations"), nb::arg("seed"), nb::arg("problem_offset"),
      nb::arg("msac"), nb::arg("local_optimization"), nb::arg("lo_iterations"), nb::arg("min_inliers"),
      nb::arg("significance"), nb::arg("hypotheses_per_round"), nb::arg("max_round_elements"), nb::arg("loss"),
      nb::arg("scale"), nb::arg("max_it"), nb::arg("tol"), nb::arg("ridge_tol"), nb::arg("degenerate_tol"),
      "estimate_motor(ransac=) (gavision/motor_ransac.h on ransac.h): (F (B, 12) = rotor, t, cost, rmse, "
      "conditioning, score, chance rate; I (B, 5) = status, iterations, num_inliers, RANSAC iterations, LO "
      "steps; weights per kind; inliers per kind).");
}
