// Bindings of the 3D-3D kernels (gavision/rigid.h): batched over a leading axis, every
// result field of one call returned at once. Shapes / dtypes are checked here; the Python
// layer has validated values (weights >= 0) and broadcast the batch to (B, ...) or (1, ...).
// float32 points are read as float32 and accumulated in double; `tol32` selects float32's
// tolerances (degeneracy threshold, rmse rule) for callers whose reference path computes in
// float32 (torch float32), while numpy float32 (promoted to float64 by the reference) keeps
// float64's.
#include <nanobind/stl/optional.h>

#include <atomic>
#include <cstdint>
#include <optional>

#include "gavision/bind.h"
#include "gavision/parallel.h"
#include "gavision/rigid.h"
#include "gavision/rigid_arrays.h"
#include "gavision/rigid_ransac.h"

namespace {
using gv::arr::Any;
using gv::arr::DType;
using gv::arr::View;
namespace rg = gv::rigid;

constexpr std::int64_t kReleaseGil = 1 << 14;  // points: below, the GIL round trip costs more

template <class T>
const T* row(const View& v, std::int64_t i, std::int64_t stride) {
  if (!v.present) return nullptr;
  return v.data<T>() + (v.count == 1 ? 0 : i * stride);
}

template <class T>
nb::tuple fit_batch(const View& a, const View& b, const View& w, std::int64_t B, std::int64_t n, int mode,
                    bool f32, int num_threads) {
  auto q = gv::arr::alloc<double>({std::size_t(B), 4});
  auto t = gv::arr::alloc<double>({std::size_t(B), 3});
  auto s = gv::arr::alloc<double>({std::size_t(B)});
  auto rmse = gv::arr::alloc<double>({std::size_t(B)});
  auto cond = gv::arr::alloc<double>({std::size_t(B)});
  auto st = gv::arr::alloc<std::int32_t>({std::size_t(B)});
  auto nnz = gv::arr::alloc<std::int64_t>({std::size_t(B)});
  double *pq = q.data(), *pt = t.data(), *ps = s.data(), *pr = rmse.data(), *pc = cond.data();
  std::int32_t* pst = st.data();
  std::int64_t* pn = nnz.data();
  auto body = [&](std::int64_t lo, std::int64_t hi) {
    for (std::int64_t i = lo; i < hi; ++i) {
      const rg::Fit f = rg::fit(row<T>(a, i, 3 * n), row<T>(b, i, 3 * n), row<T>(w, i, n), n, mode, f32);
      for (int k = 0; k < 4; ++k) pq[4 * i + k] = f.q[k];
      for (int k = 0; k < 3; ++k) pt[3 * i + k] = f.t[k];
      ps[i] = f.s, pr[i] = f.rmse, pc[i] = f.cond, pst[i] = f.status, pn[i] = f.nnz;
    }
  };
  if (B * n >= kReleaseGil) {
    nb::gil_scoped_release release;
    gv::parallel_for(B, num_threads, gv::arr::min_problems_per_thread(n), body);
  } else {
    body(0, B);
  }
  return nb::make_tuple(q, t, s, rmse, cond, st, nnz);
}

template <class T>
nb::tuple fit_one(const View& a, const View& b, const View& w, std::int64_t n, int mode, bool f32) {
  rg::Fit f;
  if (n >= kReleaseGil) {
    nb::gil_scoped_release release;
    f = rg::fit(a.data<T>(), b.data<T>(), w.present ? w.data<T>() : nullptr, n, mode, f32);
  } else {
    f = rg::fit(a.data<T>(), b.data<T>(), w.present ? w.data<T>() : nullptr, n, mode, f32);
  }
  auto q = gv::arr::alloc<double>({4});
  auto t = gv::arr::alloc<double>({3});
  for (int k = 0; k < 4; ++k) q.data()[k] = f.q[k];
  for (int k = 0; k < 3; ++k) t.data()[k] = f.t[k];
  return nb::make_tuple(q, t, f.s, f.rmse, f.cond, int(f.status), f.nnz);
}

// Flags of a whole estimate_batch call, so the caller tests one int, not B statuses.
constexpr int kBadWeights = 1, kNonFinite = 2, kRescaledWeights = 4;

// The public estimate (rigid::estimate) of (B, N, 3) problems: every result field.
template <class T>
nb::tuple estimate_batch(const View& a, const View& b, const View& w, std::int64_t B, std::int64_t n, int mode,
                         bool f32, int num_threads, bool with_cov) {
  const std::size_t d = mode == 0 ? 3 : (mode == 1 ? 6 : 7);
  nb::object cov_out = nb::none();
  double* pcov = nullptr;
  if (with_cov) {
    auto x = gv::arr::alloc<double>({std::size_t(B), d, d});
    pcov = x.data();
    cov_out = nb::cast(x);
  }
  auto q = gv::arr::alloc<double>({std::size_t(B), 4});
  auto t = gv::arr::alloc<double>({std::size_t(B), 3});
  auto s = gv::arr::alloc<double>({std::size_t(B)});
  auto rmse = gv::arr::alloc<double>({std::size_t(B)});
  auto cond = gv::arr::alloc<double>({std::size_t(B)});
  auto st = gv::arr::alloc<std::int64_t>({std::size_t(B)});
  auto nnz = gv::arr::alloc<std::int64_t>({std::size_t(B)});
  auto kw = gv::arr::alloc<double>({std::size_t(B)});
  // w > 0 per point, only with weights of their own per problem (else the caller shares one)
  const bool per_problem = w.present && w.count == B;
  nb::object inl = nb::none();
  bool* pin = nullptr;
  if (w.present) {
    auto x = gv::arr::alloc<bool>({std::size_t(per_problem ? B : 1), std::size_t(n)});
    pin = x.data();
    inl = nb::cast(x);
  }
  double *pq = q.data(), *pt = t.data(), *ps = s.data(), *pr = rmse.data(), *pc = cond.data(), *pk = kw.data();
  std::int64_t *pst = st.data(), *pn = nnz.data();
  std::atomic<int> flags{0};
  auto body = [&](std::int64_t lo, std::int64_t hi) {
    for (std::int64_t i = lo; i < hi; ++i) {
      bool* pos = pin && (per_problem || i == 0) ? pin + (per_problem ? i * n : 0) : nullptr;
      const rg::Estimate e = rg::estimate(row<T>(a, i, 3 * n), row<T>(b, i, 3 * n), row<T>(w, i, n), n, mode, f32, pos,
                                          pcov ? pcov + std::size_t(i) * d * d : nullptr);
      const rg::Fit& f = e.fit;
      for (int k = 0; k < 4; ++k) pq[4 * i + k] = f.q[k];
      for (int k = 0; k < 3; ++k) pt[3 * i + k] = f.t[k];
      ps[i] = f.s, pr[i] = f.rmse, pc[i] = f.cond, pst[i] = f.status, pn[i] = f.nnz, pk[i] = e.kw;
      const int fl = (e.bad_weights ? kBadWeights : 0) | (f.status == gv::NON_FINITE ? kNonFinite : 0) |
                     (e.kw != 1.0 ? kRescaledWeights : 0);
      if (fl) flags.fetch_or(fl, std::memory_order_relaxed);
    }
  };
  if (B * n >= kReleaseGil) {
    nb::gil_scoped_release release;
    gv::parallel_for(B, num_threads, gv::arr::min_problems_per_thread(n), body);
  } else {
    body(0, B);
  }
  return nb::make_tuple(q, t, s, rmse, cond, st, nnz, inl, kw, flags.load(), cov_out);
}

// One problem of rigid::estimate into caller-allocated outputs (no array is created here:
// exporting a new numpy array costs about as much as the whole N = 10 fit).
// out (10 + d*d,): q[4], t[3], s, rmse, cond, then the row-major d x d covariance
// (d = 3 / 6 / 7 for rotation / rigid / similarity) when out is long enough for it.
template <class T>
nb::tuple estimate_into(const T* pa, const T* pb, const T* pw, std::int64_t n, int mode, bool f32, double* po,
                        bool with_cov) {
  nb::object inl = nb::none();
  bool* pin = nullptr;
  if (pw) {  // allocated here, not by the caller, so Python allocates nothing of size N
    auto x = gv::arr::alloc<bool>({std::size_t(n)});
    pin = x.data();
    inl = nb::cast(x);
  }
  rg::Estimate e;
  if (n >= kReleaseGil) {
    nb::gil_scoped_release release;
    e = rg::estimate(pa, pb, pw, n, mode, f32, pin, with_cov ? po + 10 : nullptr);
  } else {
    e = rg::estimate(pa, pb, pw, n, mode, f32, pin, with_cov ? po + 10 : nullptr);
  }
  const rg::Fit& f = e.fit;
  for (int k = 0; k < 4; ++k) po[k] = f.q[k];
  for (int k = 0; k < 3; ++k) po[4 + k] = f.t[k];
  po[7] = f.s, po[8] = f.rmse, po[9] = f.cond;
  return nb::make_tuple(int(f.status), f.nnz, inl, e.kw, e.bad_weights);
}

void check_mode(int mode) {
  if (mode < 0 || mode > 2) throw nb::value_error("mode: expected 0 (rotation), 1 (rigid) or 2 (similarity)");
}

template <class T>
nb::tuple refine_batch(const View& a, const View& b, const View& w, const View& iq, const View& it,
                       const View& is, std::int64_t B, std::int64_t n, bool scale, int loss, double c,
                       int max_iter, double tol, bool f32, int num_threads) {
  auto q = gv::arr::alloc<double>({std::size_t(B), 4});
  auto t = gv::arr::alloc<double>({std::size_t(B), 3});
  auto s = gv::arr::alloc<double>({std::size_t(B)});
  auto rmse = gv::arr::alloc<double>({std::size_t(B)});
  auto cond = gv::arr::alloc<double>({std::size_t(B)});
  auto st = gv::arr::alloc<std::int32_t>({std::size_t(B)});
  auto iters = gv::arr::alloc<std::int64_t>({std::size_t(B)});
  auto ninl = gv::arr::alloc<std::int64_t>({std::size_t(B)});
  auto wout = gv::arr::alloc<double>({std::size_t(B), std::size_t(n)});
  auto inl = gv::arr::alloc<bool>({std::size_t(B), std::size_t(n)});
  double *pq = q.data(), *pt = t.data(), *ps = s.data(), *pr = rmse.data(), *pc = cond.data(), *pw = wout.data();
  std::int32_t* pst = st.data();
  std::int64_t *pit = iters.data(), *pni = ninl.data();
  bool* pin = inl.data();
  std::atomic<bool> nonfinite{false};
  auto body = [&](std::int64_t lo, std::int64_t hi) {
    double* sq = new double[n > 0 ? n : 1];
    for (std::int64_t i = lo; i < hi; ++i) {
      const double* q0 = iq.present ? row<double>(iq, i, 4) : nullptr;
      const double* t0 = it.present ? row<double>(it, i, 3) : nullptr;
      const double s0 = is.present ? *row<double>(is, i, 1) : 1.0;
      if (w.present && gv::weight_flags(row<T>(w, i, n), n)) {  // the caller raises naming ``weights``
        pst[i] = gv::NON_FINITE;
        nonfinite.store(true, std::memory_order_relaxed);
        continue;
      }
      const rg::Refined r = rg::refine(row<T>(a, i, 3 * n), row<T>(b, i, 3 * n), row<T>(w, i, n), n, scale, f32,
                                       q0, t0, s0, loss, c, max_iter, tol, pw + i * n, pin + i * n, sq);
      for (int k = 0; k < 4; ++k) pq[4 * i + k] = r.fit.q[k];
      for (int k = 0; k < 3; ++k) pt[3 * i + k] = r.fit.t[k];
      ps[i] = r.fit.s, pr[i] = r.fit.rmse, pc[i] = r.fit.cond, pst[i] = r.fit.status;
      pit[i] = r.iterations, pni[i] = r.num_inliers;
      if (r.nonfinite_weights) nonfinite.store(true, std::memory_order_relaxed);
    }
    delete[] sq;
  };
  if (B * n >= kReleaseGil / 8) {
    nb::gil_scoped_release release;
    gv::parallel_for(B, num_threads, gv::arr::min_problems_per_thread(n * 8), body);
  } else {
    body(0, B);
  }
  return nb::make_tuple(q, t, s, rmse, cond, st, iters, wout, inl, ninl, nonfinite.load());
}

template <class T>
nb::object sq_residuals_batch(const View& a, const View& b, const View& q, const View& t, const View& s,
                              std::int64_t B, std::int64_t n, int num_threads) {
  auto out = gv::arr::alloc<double>({std::size_t(B), std::size_t(n)});
  double* po = out.data();
  auto body = [&](std::int64_t lo, std::int64_t hi) {
    for (std::int64_t i = lo; i < hi; ++i)
      rg::sq_residuals(row<T>(a, i, 3 * n), row<T>(b, i, 3 * n), n, row<double>(q, i, 4), row<double>(t, i, 3),
                       s.present ? *row<double>(s, i, 1) : 1.0, po + i * n);
  };
  if (B * n >= kReleaseGil) {
    nb::gil_scoped_release release;
    gv::parallel_for(B, num_threads, gv::arr::min_problems_per_thread(n), body);
  } else {
    body(0, B);
  }
  return nb::cast(out);
}

template <class T>
nb::tuple ransac_batch(const View& a, const View& b, const View& w, std::int64_t B, std::int64_t n,
                       const gv::rigid_ransac::Options& o, int num_threads) {
  namespace rr = gv::rigid_ransac;
  std::vector<rr::Output> outs(std::size_t(B > 0 ? B : 1));
  auto inl = gv::arr::alloc<bool>({std::size_t(B), std::size_t(n)});
  struct Acc {
    const View *va, *vb, *vw;
    std::int64_t n;
    const T* a(std::int64_t i) const { return row<T>(*va, i, 3 * n); }
    const T* b(std::int64_t i) const { return row<T>(*vb, i, 3 * n); }
    const T* w(std::int64_t i) const { return row<T>(*vw, i, n); }
  } acc{&a, &b, &w, n};
  const std::int64_t min_per = gv::arr::min_problems_per_thread(n * 64);
  auto par = [&](std::int64_t count, auto&& fn) {
    gv::parallel_for(count, num_threads, min_per, fn);
  };
  {
    nb::gil_scoped_release release;
    rr::run_batch<T, T>(B, n, o, acc, par, outs.data(), inl.data());
  }
  auto q = gv::arr::alloc<double>({std::size_t(B), 4});
  auto t = gv::arr::alloc<double>({std::size_t(B), 3});
  auto s = gv::arr::alloc<double>({std::size_t(B)});
  auto rmse = gv::arr::alloc<double>({std::size_t(B)});
  auto cond = gv::arr::alloc<double>({std::size_t(B)});
  auto st = gv::arr::alloc<std::int32_t>({std::size_t(B)});
  auto ok = gv::arr::alloc<bool>({std::size_t(B)});
  auto ninl = gv::arr::alloc<std::int64_t>({std::size_t(B)});
  auto nit = gv::arr::alloc<std::int64_t>({std::size_t(B)});
  auto score = gv::arr::alloc<double>({std::size_t(B)});
  auto chance = gv::arr::alloc<double>({std::size_t(B)});
  auto nlo = gv::arr::alloc<std::int64_t>({std::size_t(B)});
  auto refined = gv::arr::alloc<bool>({std::size_t(B)});
  // the result's weights (the input weight, or 1, on the inliers), the input finiteness
  // (the caller raises NonFiniteError for a flagged problem) and, with no model at all,
  // the score of "every point an outlier" (as robust.core reports it): no numpy pass
  auto wf = gv::arr::alloc<T>({std::size_t(B), std::size_t(n)});
  auto bad = gv::arr::alloc<bool>({std::size_t(B)});
  const double worst_per = o.msac ? o.threshold * o.threshold : 1.0;
  for (std::int64_t i = 0; i < B; ++i) {
    const T *ai = acc.a(i), *bi = acc.b(i), *wi = w.present ? acc.w(i) : nullptr;
    const bool* li = inl.data() + n * i;
    T* wo = wf.data() + n * i;
    bool fin = true;
    double wsum = 0.0;
    for (std::int64_t j = 0; j < 3 * n; ++j) fin &= std::isfinite(ai[j]) && std::isfinite(bi[j]);
    if (wi) fin &= gv::weight_flags(wi, n) == 0;  // the weights' check too
    for (std::int64_t j = 0; j < n; ++j) {
      const T wj = wi ? wi[j] : T(1);
      wsum += double(wj);
      wo[j] = li[j] ? wj : T(0);
    }
    bad.data()[i] = !fin;
    rr::Output& r = outs[std::size_t(i)];
    if (!std::isfinite(r.score)) r.score = wsum * worst_per;
    for (int k = 0; k < 4; ++k) q.data()[4 * i + k] = r.model.q[k];
    for (int k = 0; k < 3; ++k) t.data()[3 * i + k] = r.model.t[k];
    s.data()[i] = r.model.s, rmse.data()[i] = r.rmse, cond.data()[i] = r.conditioning;
    st.data()[i] = r.status, ok.data()[i] = r.success, ninl.data()[i] = r.num_inliers;
    nit.data()[i] = r.num_iterations, score.data()[i] = r.score, chance.data()[i] = r.chance_rate;
    nlo.data()[i] = r.num_lo, refined.data()[i] = r.refined;
  }
  return nb::make_tuple(q, t, s, rmse, cond, st, ok, ninl, nit, score, chance, inl, nlo, refined, wf, bad);
}

}  // namespace

GV_BIND(rigid) {
  m.def(
      "rigid_fit",
      [](const Any& src, const Any& dst, std::optional<Any> weights, int mode, bool tol32, int num_threads) {
        check_mode(mode);
        const gv::arr::Pairs p = gv::arr::pairs(src, dst, weights);
        const View &a = p.a, &b = p.b, &w = p.w;
        const std::int64_t n = p.n, B = p.B;
        if (a.dt == DType::F32) return fit_batch<float>(a, b, w, B, n, mode, tol32, num_threads);
        return fit_batch<double>(a, b, w, B, n, mode, tol32, num_threads);
      },
      nb::arg("src"), nb::arg("dst"), nb::arg("weights").none(), nb::arg("mode"), nb::arg("tol32") = false,
      nb::arg("num_threads") = 0,
      "Weighted rotation (mode 0) / rigid (1) / similarity (2) fits of (B, N, 3) problems "
      "(leading extent 1 broadcasts): (rotor (B,4), t (B,3), s, rmse, conditioning, status int32, "
      "nnz int64).");
  m.def(
      "rigid_fit1",
      [](const Any& src, const Any& dst, std::optional<Any> weights, int mode, bool tol32) {
        check_mode(mode);
        if (src.ndim() != 2 || src.shape(1) != 3) throw nb::value_error("src: expected shape (N, 3)");
        const std::int64_t n = std::int64_t(src.shape(0));
        if (dst.ndim() != 2 || std::int64_t(dst.shape(0)) != n || dst.shape(1) != 3)
          throw nb::value_error("dst: expected shape (N, 3) like src");
        View a, b, w;
        a.p = src.data(), a.dt = gv::arr::dtype_of(src, "src"), a.present = true, a.count = 1;
        b.p = dst.data(), b.dt = gv::arr::dtype_of(dst, "dst"), b.present = true, b.count = 1;
        if (weights.has_value()) {
          if (weights->ndim() != 1 || std::int64_t(weights->shape(0)) != n)
            throw nb::value_error("weights: expected shape (N,)");
          w.p = weights->data(), w.dt = gv::arr::dtype_of(*weights, "weights"), w.present = true, w.count = 1;
        }
        gv::arr::same_dtype({&a, &b, &w});
        if (a.dt == DType::F32) return fit_one<float>(a, b, w, n, mode, tol32);
        return fit_one<double>(a, b, w, n, mode, tol32);
      },
      nb::arg("src"), nb::arg("dst"), nb::arg("weights").none(), nb::arg("mode"), nb::arg("tol32") = false,
      "One problem (N, 3): (rotor (4,), t (3,), s, rmse, conditioning, status, nnz) as Python scalars.");
  m.def(
      "rigid_estimate",
      [](const Any& src, const Any& dst, std::optional<Any> weights, int mode, bool tol32, int num_threads,
         bool covariance) {
        check_mode(mode);
        const gv::arr::Pairs p = gv::arr::pairs(src, dst, weights);
        const View &a = p.a, &b = p.b, &w = p.w;
        const std::int64_t n = p.n, B = p.B;
        if (a.dt == DType::F32) return estimate_batch<float>(a, b, w, B, n, mode, tol32, num_threads, covariance);
        return estimate_batch<double>(a, b, w, B, n, mode, tol32, num_threads, covariance);
      },
      nb::arg("src"), nb::arg("dst"), nb::arg("weights").none(), nb::arg("mode"), nb::arg("tol32") = false,
      nb::arg("num_threads") = 0, nb::arg("covariance") = false,
      "The public estimate_rotation (mode 0) / estimate_rigid (1, 2 with scale) of (B, N, 3) "
      "problems (leading extent 1 broadcasts), input checks, rescaling and the reflection check "
      "included: (rotor (B,4), t (B,3), s, rmse, conditioning, status int64, nnz int64, w > 0 "
      "(B or 1, N) or None, weight divisor kw (B,), flags: 1 a weight is negative / NaN / inf, "
      "2 some status is NON_FINITE, 4 some weights were rescaled), covariance (B, d, d) or None "
      "(d = 3 / 6 / 7, rigid::covariance, with covariance=True).");
  m.def(
      "rigid_estimate1",
      [](nb::handle src, nb::handle dst, nb::handle weights, int mode, nb::handle out, bool tol32) -> nb::object {
        // Structure the fast path cannot take gives None (the caller's general path then
        // converts or raises its typed error); a call that fits costs no Python-side check.
        check_mode(mode);
        using F = nb::ndarray<nb::ro, nb::c_contig, nb::device::cpu>;
        using O = nb::ndarray<double, nb::c_contig, nb::device::cpu, nb::ndim<1>>;
        F a, b, w;
        O o;
        if (!nb::try_cast(src, a, false) || !nb::try_cast(dst, b, false) || !nb::try_cast(out, o, false))
          return nb::none();
        const std::int64_t n = a.ndim() == 2 ? std::int64_t(a.shape(0)) : -1;
        if (!gv::has_shape(a, {n, 3}) || !gv::has_shape(b, {n, 3})) return nb::none();
        if (n < (mode == 0 ? 2 : 3) || o.shape(0) < 10) return nb::none();
        const bool f64 = a.dtype() == nb::dtype<double>();
        if (!(f64 || a.dtype() == nb::dtype<float>()) || b.dtype() != a.dtype()) return nb::none();
        const bool has_w = !weights.is_none();
        if (has_w && (!nb::try_cast(weights, w, false) || !gv::has_shape(w, {n}) || w.dtype() != a.dtype()))
          return nb::none();
        const std::size_t d = mode == 0 ? 3 : (mode == 1 ? 6 : 7);
        const bool with_cov = o.shape(0) >= 10 + d * d;
        if (f64)
          return estimate_into<double>(static_cast<const double*>(a.data()), static_cast<const double*>(b.data()),
                                       has_w ? static_cast<const double*>(w.data()) : nullptr, n, mode, tol32,
                                       o.data(), with_cov);
        return estimate_into<float>(static_cast<const float*>(a.data()), static_cast<const float*>(b.data()),
                                    has_w ? static_cast<const float*>(w.data()) : nullptr, n, mode, tol32, o.data(),
                                    with_cov);
      },
      nb::arg("src"), nb::arg("dst"), nb::arg("weights").none(), nb::arg("mode"), nb::arg("out"),
      nb::arg("tol32") = false,
      "One C-contiguous (N, 3) problem of rigid_estimate, written into out (float64, >= 10): "
      "[q (4), t (3), s, rmse, conditioning] (then the d x d covariance when out holds it) and "
      "returns (status, nnz, w > 0 (N,) or None, kw, bad_weights), "
      "or None when the arguments do not have that structure (nothing is converted).");
  m.def(
      "rigid_from_frames",
      [](const Any& fa, const Any& fb) {
        View a = gv::arr::view(fa, "a", {3, 3}), b = gv::arr::view(fb, "b", {3, 3});
        if (a.dt != DType::F64 || b.dt != DType::F64) throw nb::type_error("a, b: expected float64");
        const std::int64_t B = gv::arr::batch_of({&a, &b});
        auto q = gv::arr::alloc<double>({std::size_t(B), 4});
        auto valid = gv::arr::alloc<bool>({std::size_t(B)});
        auto refl = gv::arr::alloc<bool>({std::size_t(B)});
        auto cond = gv::arr::alloc<double>({std::size_t(B)});
        for (std::int64_t i = 0; i < B; ++i) {
          const rg::FrameSolve r = rg::from_frames(row<double>(a, i, 9), row<double>(b, i, 9), gv::qcp::kEps64);
          for (int k = 0; k < 4; ++k) q.data()[4 * i + k] = r.q[k];
          valid.data()[i] = r.valid, refl.data()[i] = r.reflection;
          cond.data()[i] = r.size_a > 0 ? std::fabs(r.det_a) / r.size_a : 0.0;
        }
        return nb::make_tuple(q, valid, refl, cond);
      },
      nb::arg("a"), nb::arg("b"),
      "Reciprocal-frame rotors of (B, 3, 3) frame pairs: (rotor, valid, reflection, |det| / size).");
  m.def(
      "rigid_three_points",
      [](const Any& p, const Any& q) {
        View a = gv::arr::view(p, "src3", {3, 3}), b = gv::arr::view(q, "dst3", {3, 3});
        if (a.dt != DType::F64 || b.dt != DType::F64) throw nb::type_error("src3, dst3: expected float64");
        const std::int64_t B = gv::arr::batch_of({&a, &b});
        auto r = gv::arr::alloc<double>({std::size_t(B), 4});
        auto t = gv::arr::alloc<double>({std::size_t(B), 3});
        auto valid = gv::arr::alloc<bool>({std::size_t(B)});
        for (std::int64_t i = 0; i < B; ++i)
          valid.data()[i] = rg::from_three_points(row<double>(a, i, 9), row<double>(b, i, 9), gv::qcp::kEps64,
                                                  r.data() + 4 * i, t.data() + 3 * i);
        return nb::make_tuple(r, t, valid);
      },
      nb::arg("src3"), nb::arg("dst3"), "Minimal rigid solver on (B, 3, 3) triples: (rotor, t, valid).");
  m.def(
      "rigid_refine",
      [](const Any& src, const Any& dst, std::optional<Any> weights, std::optional<Any> init_rotor,
         std::optional<Any> init_t, std::optional<Any> init_s, bool scale, int loss, double loss_scale,
         int max_iterations, double tolerance, bool tol32, int num_threads) {
        if (loss < 0 || loss > 2) throw nb::value_error("loss: expected 0 (l2), 1 (huber), 2 (cauchy)");
        const gv::arr::Pairs p = gv::arr::pairs(src, dst, weights);
        const View &a = p.a, &b = p.b, &w = p.w;
        const std::int64_t n = p.n;
        View iq = gv::arr::view_opt(init_rotor, "init_rotor", {4});
        View it = gv::arr::view_opt(init_t, "init_t", {3});
        View is = gv::arr::view_opt(init_s, "init_s", {});
        if (iq.present != it.present || iq.present != is.present)
          throw nb::value_error("init_rotor, init_t, init_s: give all three or none");
        for (const View* v : {&iq, &it, &is})
          if (v->present && v->dt != DType::F64) throw nb::type_error("init: expected float64");
        const std::int64_t B = gv::arr::batch_of({&a, &b, &w, &iq, &it, &is});
        if (a.dt == DType::F32)
          return refine_batch<float>(a, b, w, iq, it, is, B, n, scale, loss, loss_scale, max_iterations,
                                     tolerance, tol32, num_threads);
        return refine_batch<double>(a, b, w, iq, it, is, B, n, scale, loss, loss_scale, max_iterations,
                                    tolerance, tol32, num_threads);
      },
      nb::arg("src"), nb::arg("dst"), nb::arg("weights").none(), nb::arg("init_rotor").none(),
      nb::arg("init_t").none(), nb::arg("init_s").none(), nb::arg("scale"), nb::arg("loss"),
      nb::arg("loss_scale"), nb::arg("max_iterations"), nb::arg("tolerance"), nb::arg("tol32") = false,
      nb::arg("num_threads") = 0,
      "IRLS of refine_rigid on (B, N, 3) problems: (rotor, t, s, rmse, conditioning, status, "
      "iterations, weights (B,N), inliers (B,N), num_inliers, any final weight NaN / inf (the "
      "input held NaN / inf: the caller raises)).");
  m.def(
      "rigid_ransac",
      [](const Any& src, const Any& dst, std::optional<Any> weights, int mode, double threshold, double confidence,
         std::int64_t min_iterations, std::int64_t max_iterations, std::uint64_t seed, bool msac,
         bool local_optimization, int lo_iterations, std::int64_t min_inliers, double significance,
         std::int64_t hypotheses_per_round, std::int64_t max_round_elements, bool tol32, int num_threads,
         std::uint64_t problem_offset) {
        check_mode(mode);
        const gv::arr::Pairs p = gv::arr::pairs(src, dst, weights);
        const View &a = p.a, &b = p.b, &w = p.w;
        const std::int64_t n = p.n, B = p.B;
        if (!(threshold > 0)) throw nb::value_error("threshold: must be positive");
        if (min_iterations < 1 || max_iterations < min_iterations || lo_iterations < 1 ||
            hypotheses_per_round < 1 || max_round_elements < 1)
          throw nb::value_error("iteration options out of range");
        gv::rigid_ransac::Options o;
        static_cast<gv::ransac::Options&>(o) = gv::ransac::make_options(
            threshold, confidence, min_iterations, max_iterations, seed, problem_offset, msac, local_optimization,
            lo_iterations, min_inliers, significance, hypotheses_per_round, max_round_elements);
        o.mode = mode, o.f32 = tol32;
        if (a.dt == DType::F32) return ransac_batch<float>(a, b, w, B, n, o, num_threads);
        return ransac_batch<double>(a, b, w, B, n, o, num_threads);
      },
      nb::arg("src"), nb::arg("dst"), nb::arg("weights").none(), nb::arg("mode"), nb::arg("threshold"),
      nb::arg("confidence"), nb::arg("min_iterations"), nb::arg("max_iterations"), nb::arg("seed"),
      nb::arg("msac"), nb::arg("local_optimization"), nb::arg("lo_iterations"), nb::arg("min_inliers"),
      nb::arg("significance"), nb::arg("hypotheses_per_round"), nb::arg("max_round_elements"),
      nb::arg("tol32") = false, nb::arg("num_threads") = 0, nb::arg("problem_offset") = 0,
      "RANSAC/MSAC + LO for rotation (0) / rigid (1) / similarity (2) on (B, N, 3) problems, the "
      "loop of gavision.robust.core with the robust_estimate_* adapters: (rotor, t, s, rmse, "
      "conditioning, status, success, num_inliers, num_iterations, score, chance_rate, inliers, "
      "num_local_optimization_steps, refined, weights on the inliers (B, N), non-finite input (B,)).");
  m.def(
      "rigid_sq_residuals",
      [](const Any& src, const Any& dst, const Any& rotor, const Any& t, std::optional<Any> s, int num_threads) {
        const gv::arr::Pairs p = gv::arr::pairs(src, dst, std::nullopt);
        const View &a = p.a, &b = p.b;
        const std::int64_t n = p.n;
        View q = gv::arr::view(rotor, "rotor", {4}), tt = gv::arr::view(t, "t", {3});
        View ss = gv::arr::view_opt(s, "s", {});
        for (const View* v : {&q, &tt, &ss})
          if (v->present && v->dt != DType::F64) throw nb::type_error("rotor, t, s: expected float64");
        const std::int64_t B = gv::arr::batch_of({&a, &b, &q, &tt, &ss});
        if (a.dt == DType::F32) return sq_residuals_batch<float>(a, b, q, tt, ss, B, n, num_threads);
        return sq_residuals_batch<double>(a, b, q, tt, ss, B, n, num_threads);
      },
      nb::arg("src"), nb::arg("dst"), nb::arg("rotor"), nb::arg("t"), nb::arg("s").none(),
      nb::arg("num_threads") = 0, "|dst - (s R src R~ + t)|^2, (B, N).");
}
