// Bindings of the PnP kernels (p3p.h, pnp_lm.h, pnp_estimate.h): shapes and dtypes only.
// Every input is C-contiguous with a leading batch axis B. pnp_estimate / pnp_refine take
// float32 or float64 as given (float32: the float32 tolerances, numerics in double) and
// return their fields in that dtype and in the batch shape; every call returns all of its
// result fields at once.
#include <nanobind/stl/optional.h>
#include <nanobind/stl/tuple.h>
#include <nanobind/stl/vector.h>

#include <cmath>
#include <atomic>
#include <optional>
#include <type_traits>
#include <vector>
#include <string>

#include "gavision/bind.h"
#include "gavision/bind_pnp.h"
#include "gavision/parallel.h"
#include "gavision/pnp_estimate.h"

namespace {

using gv::In;
using Arr = In<double>;
using OptArr = std::optional<Arr>;
using gv::bind_pnp::camera;
using gv::bind_pnp::check_loss;
using gv::bind_pnp::lm_settings;

void require(bool ok, const std::string& msg) {
  if (!ok) throw nb::value_error(msg.c_str());
}

template <class A>
void check_shape(const A& a, const char* name, std::size_t ndim, std::initializer_list<long> dims) {
  require(a.ndim() == ndim, std::string(name) + ": wrong number of dimensions");
  std::size_t k = 0;
  for (long d : dims) {
    if (d >= 0) require(a.shape(k) == static_cast<std::size_t>(d), std::string(name) + ": wrong shape");
    ++k;
  }
}

// Items per thread below which a batch stays on the calling thread, and the work size
// (problems x points) above which the GIL is released.
constexpr std::int64_t kMinProblemsPerThread = 16;
constexpr std::int64_t kReleaseGil = 2048;

template <class F>
void run_batch(std::int64_t B, std::int64_t work, int num_threads, F&& f) {
  if (work >= kReleaseGil) {
    nb::gil_scoped_release release;
    gv::parallel_for(B, num_threads, kMinProblemsPerThread, f);
  } else {
    gv::parallel_for(B, 1, kMinProblemsPerThread, f);
  }
}

// A new numpy array of shape batch + tail owning `data` (from gv::alloc_buffer).
template <class T>
gv::Out<T> shaped(T* data, const std::vector<std::size_t>& batch, std::initializer_list<std::size_t> tail) {
  std::vector<std::size_t> sh(batch);
  sh.insert(sh.end(), tail.begin(), tail.end());
  nb::capsule owner(data, [](void* p) noexcept { std::free(p); });
  return gv::Out<T>(data, sh.size(), sh.data(), owner);
}

std::vector<std::size_t> batch_shape(const std::vector<std::int64_t>& batch, std::size_t B) {
  std::vector<std::size_t> out;
  std::size_t prod = 1;
  for (std::int64_t d : batch) {
    require(d >= 0, "batch: negative dimension");
    out.push_back(static_cast<std::size_t>(d));
    prod *= static_cast<std::size_t>(d);
  }
  require(prod == B, "batch: shape does not match the number of problems");
  return out;
}

// The result fields of a batch; floating fields in the input's dtype T.
template <class T>
struct PoseArrays {
  std::size_t B, N;
  T *rot, *t, *rmse, *weights;
  std::int64_t* status;
  std::int64_t *its, *ninl;
  bool* inl;
  T* cov;  // (B, 6, 6) when the covariance was asked for, else null
  PoseArrays(std::size_t B_, std::size_t N_, bool want_cov = false) : B(B_), N(N_) {
    // malloc'd as numpy allocates (gv::alloc_buffer): no fresh zero-filled pages per call
    rot = gv::alloc_buffer<T>(B * 4); t = gv::alloc_buffer<T>(B * 3); rmse = gv::alloc_buffer<T>(B);
    weights = gv::alloc_buffer<T>(B * N); status = gv::alloc_buffer<std::int64_t>(B);
    its = gv::alloc_buffer<std::int64_t>(B); ninl = gv::alloc_buffer<std::int64_t>(B);
    inl = gv::alloc_buffer<bool>(B * N);
    cov = want_cov ? gv::alloc_buffer<T>(B * 36) : nullptr;
  }
  // weights_d: the problem's final weights in double (written by the kernel)
  void put(std::size_t b, const gv::pnp::PoseOut& o, const double* weights_d) {
    rot[4 * b] = T(o.rot.w); rot[4 * b + 1] = T(o.rot.b1); rot[4 * b + 2] = T(o.rot.b2); rot[4 * b + 3] = T(o.rot.b3);
    t[3 * b] = T(o.t.x); t[3 * b + 1] = T(o.t.y); t[3 * b + 2] = T(o.t.z);
    rmse[b] = T(o.rmse); status[b] = o.status; its[b] = o.iterations; ninl[b] = o.num_inliers;
    if (weights_d != nullptr)
      for (std::size_t i = 0; i < N; ++i) weights[N * b + i] = T(weights_d[i]);
    if (cov)
      for (int k = 0; k < 36; ++k) cov[36 * b + k] = T(o.cov[k]);
  }
  // (rotor, translation, rmse, status, success, num_iterations, weights, inliers,
  // num_inliers, covariance or None), each of shape batch + its tail (prod(batch) == B).
  nb::tuple release(const std::vector<std::size_t>& batch) {
    bool* ok = gv::alloc_buffer<bool>(B);
    for (std::size_t b = 0; b < B; ++b) ok[b] = status[b] == 0;
    nb::object c = cov ? nb::cast(shaped(cov, batch, {6, 6})) : nb::object(nb::none());
    return nb::make_tuple(shaped(rot, batch, {4}), shaped(t, batch, {3}), shaped(rmse, batch, {}),
                          shaped(status, batch, {}), shaped(ok, batch, {}), shaped(its, batch, {}),
                          shaped(weights, batch, {N}), shaped(inl, batch, {N}), shaped(ninl, batch, {}), c);
  }
};

template <class A>
void check_common(const A& u, const A& X, const std::optional<A>& w, std::size_t& B, std::size_t& N) {
  require(u.ndim() == 3 && u.shape(2) == 2, "points2d: expected (B, N, 2)");
  B = u.shape(0);
  N = u.shape(1);
  check_shape(X, "points3d", 3, {static_cast<long>(B), static_cast<long>(N), 3});
  if (w) check_shape(*w, "weights", 2, {static_cast<long>(B), static_cast<long>(N)});
}

// pnp_estimate / pnp_refine: the whole public call per problem (pnp_estimate.h
// estimate_pose_call / refine_pose_call) on arrays of one floating dtype T (float32 inputs
// use the float32 tolerances; the numerics run in double). Returns the result fields
// (floating ones in T) and the OR of the input flags over the batch (1: points2d, 2:
// points3d hold NaN / infinity; then the call's results are meaningless).
template <class T>
void bind_calls(nb::module_& m) {
  using A = In<T>;
  using OptA = std::optional<A>;
  constexpr bool f32 = std::is_same<T, float>::value;
  m.def(
      "pnp_estimate",
      [](A u, A X, OptA w, Arr cam, bool refine, int loss, double scale, int max_iterations, double scale_lo,
         double scale_hi, double retry_px, std::int64_t retry_points, std::optional<std::vector<std::int64_t>> batch,
         int num_threads, bool covariance) {
        std::size_t B, N;
        check_common(u, X, w, B, N);
        const std::vector<std::size_t> bs = batch ? batch_shape(*batch, B) : std::vector<std::size_t>{B};
        require(N >= 3, "points2d: need N >= 3");
        check_loss(loss);
        require(retry_points >= 3, "retry_points: need >= 3");
        const gv::pnp::CameraModel c = camera(cam, f32);
        const gv::pnp::LMSettings lms = lm_settings(f32, loss, scale, max_iterations, NAN);
        const gv::pnp::CallSettings cs{scale_lo, scale_hi, retry_px, retry_points};
        PoseArrays<T> out(B, N, covariance);
        std::atomic<int> flags{0};
        const T *pu = u.data(), *pX = X.data(), *pw = w ? w->data() : nullptr;
        auto body = [&](std::int64_t b0, std::int64_t b1) {
          thread_local gv::pnp::PnPScratch scr;  // reused across calls (no allocation per call)
          thread_local std::vector<double> wd;
          wd.resize(N);
          int fl = 0;
          for (std::int64_t b = b0; b < b1; ++b) {
            int f = 0;
            const gv::pnp::PoseOut o = gv::pnp::estimate_pose_call<T>(
                c, pu + 2 * N * b, pX + 3 * N * b, pw ? pw + N * b : nullptr, static_cast<std::int64_t>(N), refine,
                lms, cs, f32, scr, wd.data(), reinterpret_cast<uint8_t*>(out.inl + N * b), f, covariance);
            fl |= f;
            out.put(b, o, wd.data());
          }
          flags.fetch_or(fl);
        };
        run_batch(static_cast<std::int64_t>(B), static_cast<std::int64_t>(B * N), num_threads, body);
        return nb::make_tuple(out.release(bs), flags.load());
      },
      nb::arg("points2d"), nb::arg("points3d"), nb::arg("weights").none(), nb::arg("camera"), nb::arg("refine"),
      nb::arg("loss"), nb::arg("loss_scale"), nb::arg("max_iterations"), nb::arg("scale_lo"), nb::arg("scale_hi"),
      nb::arg("retry_px"), nb::arg("retry_points"), nb::arg("batch").none() = nb::none(), nb::arg("num_threads") = 0,
      nb::arg("covariance") = false,
      "estimate_absolute_pose (method p3p, no RANSAC) per row: ((rotor, translation, rmse, status, "
      "success, num_iterations, weights, inliers, num_inliers, covariance (6, 6) or None), each of "
      "shape batch + tail (default (B,)), input flags).");

  m.def(
      "pnp_refine",
      [](A u, A X, OptA w, A rot, A t, Arr cam, int loss, double scale, int max_iterations, double tolerance,
         double scale_lo, double scale_hi, std::optional<std::vector<std::int64_t>> batch, int num_threads,
         bool covariance) {
        std::size_t B, N;
        check_common(u, X, w, B, N);
        const std::vector<std::size_t> bs = batch ? batch_shape(*batch, B) : std::vector<std::size_t>{B};
        check_shape(rot, "rotor", 2, {static_cast<long>(B), 4});
        check_shape(t, "translation", 2, {static_cast<long>(B), 3});
        check_loss(loss);
        const gv::pnp::CameraModel c = camera(cam, f32);
        const gv::pnp::LMSettings lms = lm_settings(f32, loss, scale, max_iterations, tolerance);
        const gv::pnp::CallSettings cs = gv::bind_pnp::scale_settings(scale_lo, scale_hi);
        PoseArrays<T> out(B, N, covariance);
        std::atomic<int> flags{0};
        const T *pu = u.data(), *pX = X.data(), *pw = w ? w->data() : nullptr, *pr = rot.data(), *pt = t.data();
        auto body = [&](std::int64_t b0, std::int64_t b1) {
          thread_local gv::pnp::PnPScratch scr;  // reused across calls (no allocation per call)
          thread_local std::vector<double> wd;
          wd.resize(N);
          int fl = 0;
          for (std::int64_t b = b0; b < b1; ++b) {
            const gv::pnp::Rot4 r0{double(pr[4 * b]), double(pr[4 * b + 1]), double(pr[4 * b + 2]), double(pr[4 * b + 3])};
            const gv::pnp::V3 t0{double(pt[3 * b]), double(pt[3 * b + 1]), double(pt[3 * b + 2])};
            int f = 0;
            const gv::pnp::PoseOut o = gv::pnp::refine_pose_call<T>(
                c, pu + 2 * N * b, pX + 3 * N * b, pw ? pw + N * b : nullptr, static_cast<std::int64_t>(N), r0, t0,
                lms, cs, f32, scr, wd.data(), reinterpret_cast<uint8_t*>(out.inl + N * b), f, covariance);
            fl |= f;
            out.put(b, o, wd.data());
          }
          flags.fetch_or(fl);
        };
        run_batch(static_cast<std::int64_t>(B), static_cast<std::int64_t>(B * N), num_threads, body);
        return nb::make_tuple(out.release(bs), flags.load());
      },
      nb::arg("points2d"), nb::arg("points3d"), nb::arg("weights").none(), nb::arg("rotor"), nb::arg("translation"),
      nb::arg("camera"), nb::arg("loss"), nb::arg("loss_scale"), nb::arg("max_iterations"), nb::arg("tolerance"),
      nb::arg("scale_lo"), nb::arg("scale_hi"), nb::arg("batch").none() = nb::none(), nb::arg("num_threads") = 0,
      nb::arg("covariance") = false,
      "refine_absolute_pose per row: ((rotor, translation, rmse, status, success, num_iterations, "
      "weights, inliers, num_inliers, covariance (6, 6) or None), each of shape batch + tail "
      "(default (B,)), input flags).");
}

// One (N, 2) / (N, 3) problem of estimate_pose_call into caller-allocated outputs (no
// array is created here: exporting ten new numpy arrays cost more than the N = 100 solve).
// out (8 + N [+ 36]) float64: rotor (4), translation (3), rmse, the final weights (N), then
// the row-major 6 x 6 covariance when asked for; inl (N) bool. The numerics use float64's
// tolerances (the reference promotes numpy float32 to float64).
template <class T>
nb::tuple estimate_into(const T* pu, const T* pX, const T* pw, std::int64_t n, const gv::pnp::CameraModel& c,
                        bool refine, const gv::pnp::LMSettings& lms, const gv::pnp::CallSettings& cs, double* po,
                        bool* pin, bool cov) {
  thread_local gv::pnp::PnPScratch scr;
  int f = 0;
  return gv::bind_pnp::solve_into(
      [&] {
        return gv::pnp::estimate_pose_call<T>(c, pu, pX, pw, n, refine, lms, cs, false, scr, po + 8,
                                              reinterpret_cast<uint8_t*>(pin), f, cov);
      },
      n, po, cov, f);
}

}  // namespace

GV_BIND(pnp) {
  m.def(
      "pnp_estimate1",
      [](nb::handle u_, nb::handle X_, nb::handle w_, const Arr& cam, bool refine, int loss, double scale,
         int max_iterations, double scale_lo, double scale_hi, double retry_px, std::int64_t retry_points,
         nb::handle out_, nb::handle inl_, bool covariance) -> nb::object {
        // Structure this path does not take gives None (the caller's general path then
        // converts or raises its typed error); options are checked as pnp_estimate does.
        using F = nb::ndarray<nb::ro, nb::c_contig, nb::device::cpu>;
        using O = gv::bind_pnp::Block;
        using B = gv::bind_pnp::Mask;
        F u, X, w;
        O out;
        B inl;
        if (!gv::try_cast_all(u_, u, X_, X, out_, out, inl_, inl)) return nb::none();
        const std::int64_t n = u.ndim() == 2 ? std::int64_t(u.shape(0)) : -1;
        if (n < 3 || !gv::has_shape(u, {n, 2}) || !gv::has_shape(X, {n, 3})) return nb::none();
        const bool f64 = u.dtype() == nb::dtype<double>();
        if (!(f64 || u.dtype() == nb::dtype<float>()) || X.dtype() != u.dtype()) return nb::none();
        const bool has_w = !w_.is_none();
        if (has_w && (!nb::try_cast(w_, w, false) || !gv::has_shape(w, {n}) || w.dtype() != u.dtype()))
          return nb::none();
        if (std::int64_t(out.shape(0)) != 8 + n + (covariance ? 36 : 0) || std::int64_t(inl.shape(0)) != n)
          return nb::none();
        check_loss(loss);
        require(retry_points >= 3, "retry_points: need >= 3");
        const gv::pnp::CameraModel c = camera(cam, false);
        const gv::pnp::LMSettings lms = lm_settings(false, loss, scale, max_iterations, NAN);
        const gv::pnp::CallSettings cs{scale_lo, scale_hi, retry_px, retry_points};
        if (f64)
          return estimate_into<double>(static_cast<const double*>(u.data()), static_cast<const double*>(X.data()),
                                       has_w ? static_cast<const double*>(w.data()) : nullptr, n, c, refine, lms,
                                       cs, out.data(), inl.data(), covariance);
        return estimate_into<float>(static_cast<const float*>(u.data()), static_cast<const float*>(X.data()),
                                    has_w ? static_cast<const float*>(w.data()) : nullptr, n, c, refine, lms, cs,
                                    out.data(), inl.data(), covariance);
      },
      nb::arg("points2d"), nb::arg("points3d"), nb::arg("weights").none(), nb::arg("camera"), nb::arg("refine"),
      nb::arg("loss"), nb::arg("loss_scale"), nb::arg("max_iterations"), nb::arg("scale_lo"), nb::arg("scale_hi"),
      nb::arg("retry_px"), nb::arg("retry_points"), nb::arg("out"), nb::arg("inliers"),
      nb::arg("covariance") = false,
      "One C-contiguous (N, 2) / (N, 3) problem of pnp_estimate (float64 tolerances), written into "
      "out (float64, 8 + N [+ 36]): [rotor (4), translation (3), rmse, weights (N), covariance (36) "
      "when asked for] and inliers (bool, N); returns (status, num_iterations, num_inliers, input "
      "flags), or None when the arguments do not have that structure (nothing is converted).");

  m.def(
      "p3p",
      [](Arr y, Arr X, bool relaxed, bool mirror, bool f32) {
        require(y.ndim() == 3 && y.shape(1) == 3 && y.shape(2) == 3, "bearings: expected (B, 3, 3)");
        const std::size_t B = y.shape(0);
        check_shape(X, "points3d", 3, {static_cast<long>(B), 3, 3});
        double *rot = new double[B * 16], *tr = new double[B * 12];
        double *rotm = new double[mirror ? B * 16 : 1], *trm = new double[mirror ? B * 12 : 1];
        bool* valid = new bool[B * 4];
        const double *py = y.data(), *pX = X.data();
        auto body = [&](std::int64_t b0, std::int64_t b1) {
          for (std::int64_t b = b0; b < b1; ++b) {
            gv::pnp::P3PResult r;
            gv::pnp::p3p_solve(py + 9 * b, pX + 9 * b, relaxed, mirror, f32, r);
            for (int s = 0; s < 4; ++s) {
              double* q = rot + 16 * b + 4 * s;
              q[0] = r.rot[s].w; q[1] = r.rot[s].b1; q[2] = r.rot[s].b2; q[3] = r.rot[s].b3;
              double* t = tr + 12 * b + 3 * s;
              t[0] = r.tr[s].x; t[1] = r.tr[s].y; t[2] = r.tr[s].z;
              valid[4 * b + s] = r.valid[s];
              if (mirror) {
                double* qm = rotm + 16 * b + 4 * s;
                qm[0] = r.rot_m[s].w; qm[1] = r.rot_m[s].b1; qm[2] = r.rot_m[s].b2; qm[3] = r.rot_m[s].b3;
                double* tm = trm + 12 * b + 3 * s;
                tm[0] = r.tr_m[s].x; tm[1] = r.tr_m[s].y; tm[2] = r.tr_m[s].z;
              }
            }
          }
        };
        run_batch(static_cast<std::int64_t>(B), static_cast<std::int64_t>(B) * 16, 0, body);
        std::size_t Bm = mirror ? B : 0;
        return nb::make_tuple(gv::make_array(rot, {B, 4, 4}), gv::make_array(tr, {B, 4, 3}),
                              gv::make_array(valid, {B, 4}), gv::make_array(rotm, {Bm, 4, 4}),
                              gv::make_array(trm, {Bm, 4, 3}));
      },
      nb::arg("bearings"), nb::arg("points3d"), nb::arg("relaxed") = false, nb::arg("mirror") = false,
      nb::arg("f32") = false,
      "P3P (Ding et al. 2023) per row: (rotors (B,4,4), translations (B,4,3), valid (B,4), "
      "mirror rotors (B or 0,4,4), mirror translations (B or 0,4,3)).");

  bind_calls<double>(m);
  bind_calls<float>(m);

  m.def(
      "pnp_reprojection_residuals",
      [](Arr u, Arr X, Arr rot, Arr t, Arr cam, bool f32) {
        std::size_t B, N;
        check_common<Arr>(u, X, std::nullopt, B, N);
        check_shape(rot, "rotor", 2, {static_cast<long>(B), 4});
        check_shape(t, "translation", 2, {static_cast<long>(B), 3});
        const gv::pnp::CameraModel c = camera(cam, f32);
        double* r = new double[B * N * 2];
        double* z = new double[B * N];
        const double *pu = u.data(), *pX = X.data(), *pr = rot.data(), *pt = t.data();
        auto body = [&](std::int64_t b0, std::int64_t b1) {
          for (std::int64_t b = b0; b < b1; ++b) {
            const gv::pnp::M3 M = gv::pnp::rotor_to_matrix({pr[4 * b], pr[4 * b + 1], pr[4 * b + 2], pr[4 * b + 3]});
            for (std::size_t i = 0; i < N; ++i) {
              const double* Xi = pX + 3 * (N * b + i);
              const gv::pnp::V3 xc = gv::pnp::mul(M, gv::pnp::V3{Xi[0], Xi[1], Xi[2]}) + gv::pnp::V3{pt[3 * b], pt[3 * b + 1], pt[3 * b + 2]};
              double pu_, pv_;
              c.project(xc.x, xc.y, xc.z, pu_, pv_, nullptr);
              r[2 * (N * b + i)] = pu_ - pu[2 * (N * b + i)];
              r[2 * (N * b + i) + 1] = pv_ - pu[2 * (N * b + i) + 1];
              z[N * b + i] = xc.z;
            }
          }
        };
        run_batch(static_cast<std::int64_t>(B), static_cast<std::int64_t>(B * N), 0, body);
        return nb::make_tuple(gv::make_array(r, {B, N, 2}), gv::make_array(z, {B, N}));
      },
      nb::arg("points2d"), nb::arg("points3d"), nb::arg("rotor"), nb::arg("translation"), nb::arg("camera"),
      nb::arg("f32") = false,
      "Reprojection residuals pi(R X R~ + t) - u (B, N, 2) and camera depths (B, N).");
}
