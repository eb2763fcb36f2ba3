// Bindings of the PnP RANSAC loop (ransac_pnp.h) and of the counter-based sampler
// (sampler.h): shapes and dtypes only; one call per batch returns every result field.
#include <nanobind/stl/optional.h>
#include <nanobind/stl/tuple.h>
#include <nanobind/stl/vector.h>

#include <atomic>
#include <optional>
#include <type_traits>
#include <vector>
#include <string>

#include "gavision/bind.h"
#include "gavision/bind_pnp.h"
#include "gavision/parallel.h"
#include "gavision/ransac_pnp.h"
#include "gavision/sampler.h"

namespace {

using gv::In;
using Arr = In<double>;
using OptArr = std::optional<Arr>;
using IArr = In<std::int64_t>;
using gv::bind_pnp::camera;
using gv::bind_pnp::check_loss;

void require(bool ok, const std::string& msg) {
  if (!ok) throw nb::value_error(msg.c_str());
}

constexpr std::int64_t kMinProblemsPerThread = 2;  // a RANSAC problem is long enough alone
constexpr std::int64_t kReleaseGil = 256;          // problems x points


// The PnP RANSAC settings: the loop's options (ransac::make_options, then the sampler) and
// the estimator's, in RansacSettings' member order.
gv::pnp::RansacSettings pnp_settings(gv::ransac::Options o, bool prosac, bool refine, int loss, double loss_scale,
                                     int lo_lm_iterations, int refine_iterations, bool f32) {
  o.prosac = prosac;
  return gv::pnp::RansacSettings{o, lo_lm_iterations, refine, loss, loss_scale, refine_iterations, f32};
}

// A new numpy array of shape batch + tail owning `data` (allocated with new[]).
template <class T>
gv::Out<T> shaped(T* data, const std::vector<std::size_t>& batch, std::initializer_list<std::size_t> tail) {
  std::vector<std::size_t> sh(batch);
  sh.insert(sh.end(), tail.begin(), tail.end());
  nb::capsule owner(data, [](void* p) noexcept { delete[] static_cast<T*>(p); });
  return gv::Out<T>(data, sh.size(), sh.data(), owner);
}

// pnp_ransac_call: robust_estimate_absolute_pose, the whole call per problem (input pass
// with finiteness flags, power-of-two rescaling, RANSAC + LO, the final robust refinement,
// distinct support, rmse, weights) on arrays of one floating dtype T. Returns (rotor,
// translation, rmse, status, success, num_iterations, weights, inliers, num_inliers,
// score, chance_rate, num_local_optimization_steps, refined), each of shape batch + tail,
// and the OR of the input flags (1 points2d, 2 points3d, 4 quality hold NaN / infinity).
template <class T>
void bind_ransac_call(nb::module_& m) {
  using A = In<T>;
  using OptA = std::optional<A>;
  constexpr bool f32 = std::is_same<T, float>::value;
  m.def(
      "pnp_ransac_call",
      [](A u, A X, OptA w, OptA quality, Arr cam, double threshold, double confidence,
         std::int64_t min_iterations, std::int64_t max_iterations, std::uint64_t seed, bool msac,
         bool local_optimization, int lo_iterations, bool prosac, std::int64_t min_inliers,
         double significance, std::int64_t hypotheses_per_round, std::int64_t max_round_elements,
         bool refine, int loss, double loss_scale, int lo_lm_iterations, int refine_iterations,
         double scale_lo, double scale_hi, std::uint64_t problem_offset, std::vector<std::int64_t> batch,
         int num_threads) {
        gv::check_shape(u, "points2d", {-1, -1, 2}, "(B, N, 2)");
        const std::size_t B = u.shape(0), N = u.shape(1);
        const std::int64_t nB = std::int64_t(B), nN = std::int64_t(N);
        gv::check_shape(X, "points3d", {nB, nN, 3}, "(B, N, 3)");
        gv::check_shape(w, "weights", {nB, nN}, "(B, N)");
        gv::check_shape(quality, "quality", {nB, nN}, "(B, N)");
        require(!prosac || quality.has_value(), "sampler: 'prosac' needs quality scores");
        const gv::pnp::CameraModel c = camera(cam, f32);
        check_loss(loss);
        require(N >= 3, "points2d: need N >= 3");
        std::vector<std::size_t> bs;
        std::size_t prod = 1;
        for (std::int64_t d : batch) {
          require(d >= 0, "batch: negative dimension");
          bs.push_back(static_cast<std::size_t>(d));
          prod *= static_cast<std::size_t>(d);
        }
        require(prod == B, "batch: shape does not match the number of problems");
        const gv::pnp::RansacSettings S = pnp_settings(
            gv::ransac::make_options(threshold, confidence, min_iterations, max_iterations, seed, problem_offset, msac,
                                     local_optimization, lo_iterations, min_inliers, significance,
                                     hypotheses_per_round, max_round_elements),
            prosac, refine, loss, loss_scale, lo_lm_iterations, refine_iterations, f32);
        T *rot = new T[B * 4], *tr = new T[B * 3], *rmse = new T[B], *score = new T[B], *chance = new T[B];
        T* wout = new T[B * N];
        bool *succ = new bool[B], *inl = new bool[B * N], *refined = new bool[B];
        std::int64_t *status = new std::int64_t[B], *its = new std::int64_t[B], *ninl = new std::int64_t[B];
        std::int64_t* nlo = new std::int64_t[B];
        std::atomic<int> flags{0};
        const T *pu = u.data(), *pX = X.data(), *pw = w ? w->data() : nullptr, *pq = quality ? quality->data() : nullptr;
        auto body = [&](std::int64_t b0, std::int64_t b1) {
          gv::pnp::PnPRansac R(c, S);
          gv::pnp::PnPScratch scr;
          std::vector<double> qd(N), wd(N);
          int fl = 0;
          for (std::int64_t b = b0; b < b1; ++b) {
            double mag = 0.0;
            int f = gv::pnp::load_problem<T>(pu + 2 * N * b, pX + 3 * N * b, pw ? pw + N * b : nullptr,
                                             static_cast<std::int64_t>(N), scr, mag);
            if (pq) {
              double aq = 0.0;
              for (std::size_t i = 0; i < N; ++i) {
                qd[i] = static_cast<double>(pq[N * b + i]);
                aq += qd[i] * 0.0;
              }
              if (aq != 0.0) f |= 4;
            }
            fl |= f;
            gv::pnp::RansacOut o;
            uint8_t* ib = reinterpret_cast<uint8_t*>(inl + N * b);
            bool ref = false;
            if (f) {
              o.status = gv::NON_FINITE;
              o.rmse = INFINITY;
              for (std::size_t i = 0; i < N; ++i) { wd[i] = 0.0; ib[i] = 0; }
            } else {
              const double k = gv::pnp::pose_scale(mag, scale_lo, scale_hi);
              if (k != 1.0)
                for (auto& v : scr.Xin) v /= k;
              o = R.run(scr.uin.data(), nullptr, scr.Xin.data(), pw ? scr.win.data() : nullptr, pq ? qd.data() : nullptr,
                        static_cast<std::int64_t>(N), b, ib, wd.data());
              o.model.t = k * o.model.t;
              ref = o.refined;
            }
            rot[4 * b] = T(o.model.rot.w); rot[4 * b + 1] = T(o.model.rot.b1);
            rot[4 * b + 2] = T(o.model.rot.b2); rot[4 * b + 3] = T(o.model.rot.b3);
            tr[3 * b] = T(o.model.t.x); tr[3 * b + 1] = T(o.model.t.y); tr[3 * b + 2] = T(o.model.t.z);
            rmse[b] = T(o.rmse); succ[b] = o.success; status[b] = o.status; its[b] = o.num_iterations;
            ninl[b] = o.num_inliers; score[b] = T(o.score); chance[b] = T(o.chance_rate); nlo[b] = o.num_lo;
            refined[b] = ref;
            for (std::size_t i = 0; i < N; ++i) wout[N * b + i] = T(wd[i]);
          }
          flags.fetch_or(fl);
        };
        const std::int64_t work = static_cast<std::int64_t>(B * N);
        if (work >= kReleaseGil) {
          nb::gil_scoped_release release;
          gv::parallel_for(static_cast<std::int64_t>(B), num_threads, kMinProblemsPerThread, body);
        } else {
          body(0, static_cast<std::int64_t>(B));
        }
        nb::tuple out = nb::make_tuple(
            shaped(rot, bs, {4}), shaped(tr, bs, {3}), shaped(rmse, bs, {}), shaped(status, bs, {}),
            shaped(succ, bs, {}), shaped(its, bs, {}), shaped(wout, bs, {N}), shaped(inl, bs, {N}),
            shaped(ninl, bs, {}), shaped(score, bs, {}), shaped(chance, bs, {}), shaped(nlo, bs, {}),
            shaped(refined, bs, {}));
        return nb::make_tuple(out, flags.load());
      },
      nb::arg("points2d"), nb::arg("points3d"), nb::arg("weights").none(), nb::arg("quality").none(),
      nb::arg("camera"), nb::arg("threshold"), nb::arg("confidence"), nb::arg("min_iterations"),
      nb::arg("max_iterations"), nb::arg("seed"), nb::arg("msac"), nb::arg("local_optimization"),
      nb::arg("local_optimization_iterations"), nb::arg("prosac"), nb::arg("min_inliers"), nb::arg("significance"),
      nb::arg("hypotheses_per_round"), nb::arg("max_round_elements"), nb::arg("refine"), nb::arg("loss"),
      nb::arg("loss_scale"), nb::arg("lo_lm_iterations"), nb::arg("refine_iterations"), nb::arg("scale_lo"),
      nb::arg("scale_hi"), nb::arg("problem_offset"), nb::arg("batch"), nb::arg("num_threads") = 0,
      "robust_estimate_absolute_pose per row, the whole call: ((rotor, translation, rmse, status, success, "
      "num_iterations, weights, inliers, num_inliers, score, chance_rate, num_local_optimization_steps, "
      "refined), input flags).");
}

// pnp_ransac1: one C-contiguous float64 (N, 2) / (N, 3) problem of pnp_ransac_call
// (unweighted, uniform sampler, problem index 0) written into caller-allocated outputs (no
// array is created here), as pnp_estimate1 does. out (10 + N) float64: rotor (4),
// translation (3), rmse, score, chance_rate, weights (N); iout (4) int64: status,
// num_iterations, num_inliers, num_local_optimization_steps; bout (2 + N) bool: success,
// refined, inliers (N). Returns the input flags (1 points2d, 2 points3d hold NaN /
// infinity), or None when the arguments do not have that structure (nothing is converted).
nb::object ransac_one(nb::handle u_, nb::handle X_, const Arr& cam, double threshold, double confidence,
                      std::int64_t min_iterations, std::int64_t max_iterations, std::uint64_t seed, bool msac,
                      bool local_optimization, int lo_iterations, std::int64_t min_inliers, double significance,
                      std::int64_t hypotheses_per_round, std::int64_t max_round_elements, bool refine, int loss,
                      double loss_scale, int lo_lm_iterations, int refine_iterations, double scale_lo,
                      double scale_hi, std::uint64_t problem_offset, nb::handle out_, nb::handle iout_,
                      nb::handle bout_) {
  using F = nb::ndarray<const double, nb::c_contig, nb::device::cpu>;
  using O = nb::ndarray<double, nb::c_contig, nb::device::cpu, nb::ndim<1>>;
  using I = nb::ndarray<std::int64_t, nb::c_contig, nb::device::cpu, nb::ndim<1>>;
  using Bo = nb::ndarray<bool, nb::c_contig, nb::device::cpu, nb::ndim<1>>;
  F u, X;
  O out;
  I iout;
  Bo bout;
  if (!gv::try_cast_all(u_, u, X_, X, out_, out, iout_, iout, bout_, bout)) return nb::none();
  const std::int64_t n = u.ndim() == 2 ? std::int64_t(u.shape(0)) : -1;
  if (n < 3 || !gv::has_shape(u, {n, 2}) || !gv::has_shape(X, {n, 3})) return nb::none();
  if (std::int64_t(out.shape(0)) != 10 + n || iout.shape(0) != 4 || std::int64_t(bout.shape(0)) != 2 + n)
    return nb::none();
  const gv::pnp::CameraModel c = camera(cam, false);
  check_loss(loss);
  const gv::pnp::RansacSettings S = pnp_settings(
      gv::ransac::make_options(threshold, confidence, min_iterations, max_iterations, seed, problem_offset, msac,
                               local_optimization, lo_iterations, min_inliers, significance, hypotheses_per_round,
                               max_round_elements),
      false, refine, loss, loss_scale, lo_lm_iterations, refine_iterations, false);
  const std::size_t N = static_cast<std::size_t>(n);
  double* po = out.data();
  std::int64_t* pi = iout.data();
  bool* pb = bout.data();
  double* wd = po + 10;  // the kernel writes the final weights in place
  uint8_t* ib = reinterpret_cast<uint8_t*>(pb + 2);
  thread_local gv::pnp::PnPScratch scr;  // reused across calls (no allocation per call)
  double mag = 0.0;
  const int f = gv::pnp::load_problem<double>(u.data(), X.data(), nullptr, n, scr, mag);
  for (std::size_t i = 0; i < N; ++i) { wd[i] = 0.0; ib[i] = 0; }  // as the zeroed buffers of pnp_ransac_call
  gv::pnp::RansacOut o;
  bool ref = false;
  if (f) {  // as pnp_ransac_call: the caller raises
    o.status = gv::NON_FINITE;
    o.rmse = INFINITY;
  } else {
    auto solve = [&] {
      gv::pnp::PnPRansac R(c, S);
      const double k = gv::pnp::pose_scale(mag, scale_lo, scale_hi);
      if (k != 1.0)
        for (auto& v : scr.Xin) v /= k;
      o = R.run(scr.uin.data(), nullptr, scr.Xin.data(), nullptr, nullptr, n, 0, ib, wd);
      o.model.t = k * o.model.t;
      ref = o.refined;
    };
    if (n >= kReleaseGil) {
      nb::gil_scoped_release release;
      solve();
    } else {
      solve();
    }
  }
  po[0] = o.model.rot.w; po[1] = o.model.rot.b1; po[2] = o.model.rot.b2; po[3] = o.model.rot.b3;
  po[4] = o.model.t.x; po[5] = o.model.t.y; po[6] = o.model.t.z;
  po[7] = o.rmse; po[8] = o.score; po[9] = o.chance_rate;
  pi[0] = o.status; pi[1] = o.num_iterations; pi[2] = o.num_inliers; pi[3] = o.num_lo;
  pb[0] = o.success; pb[1] = ref;
  return nb::int_(f);
}

}  // namespace

GV_BIND(ransac) {
  bind_ransac_call<double>(m);
  bind_ransac_call<float>(m);
  m.def("pnp_ransac1", &ransac_one, nb::arg("points2d"), nb::arg("points3d"), nb::arg("camera"), nb::arg("threshold"),
        nb::arg("confidence"), nb::arg("min_iterations"), nb::arg("max_iterations"), nb::arg("seed"), nb::arg("msac"),
        nb::arg("local_optimization"), nb::arg("local_optimization_iterations"), nb::arg("min_inliers"),
        nb::arg("significance"), nb::arg("hypotheses_per_round"), nb::arg("max_round_elements"), nb::arg("refine"),
        nb::arg("loss"), nb::arg("loss_scale"), nb::arg("lo_lm_iterations"), nb::arg("refine_iterations"),
        nb::arg("scale_lo"), nb::arg("scale_hi"), nb::arg("problem_offset"), nb::arg("out"), nb::arg("iout"),
        nb::arg("bout"),
        "One C-contiguous float64 (N, 2) / (N, 3) unweighted problem of pnp_ransac_call (uniform sampler) "
        "written into out (float64, 10 + N): [rotor (4), translation (3), rmse, score, chance_rate, weights "
        "(N)], iout (int64, 4): [status, num_iterations, num_inliers, num_local_optimization_steps] and bout "
        "(bool, 2 + N): [success, refined, inliers (N)]; returns the input flags, or None when the arguments "
        "do not have that structure (nothing is converted).");
  m.def(
      "ransac_sample_indices",
      [](std::uint64_t seed, IArr problems, IArr hypotheses, IArr order, IArr num_valid, int s,
         std::optional<IArr> prosac) {
        require(s >= 0 && s <= 16, "sample_size: expected 0..16");
        gv::check_shape(problems, "problems", {-1}, "(A,)");
        const std::size_t A = problems.shape(0);
        gv::check_shape(hypotheses, "hypotheses", {std::int64_t(A), -1}, "(A, H)");
        gv::check_shape(order, "order", {std::int64_t(A), -1}, "(A, N)");
        gv::check_shape(num_valid, "num_valid", {std::int64_t(A)}, "(A,)");
        const std::size_t H = hypotheses.shape(1), N = order.shape(1);
        std::size_t L = 0;
        if (prosac) {
          gv::check_shape(*prosac, "prosac", {std::int64_t(A), -1}, "(A, L)");
          L = prosac->shape(1);
        }
        for (std::size_t a = 0; a < A; ++a)
          require(num_valid.data()[a] >= s && num_valid.data()[a] <= static_cast<std::int64_t>(N),
                  "num_valid: expected sample_size <= num_valid <= N");
        std::int64_t* out = new std::int64_t[A * H * static_cast<std::size_t>(s) + 1];
        for (std::size_t a = 0; a < A; ++a)
          for (std::size_t h = 0; h < H; ++h)
            gv::sampler::sample(seed, problems.data()[a], hypotheses.data()[a * H + h], order.data() + a * N,
                                num_valid.data()[a], s, prosac ? prosac->data() + a * L : nullptr,
                                static_cast<std::int64_t>(L), out + (a * H + h) * s);
        return gv::make_array(out, {A, H, static_cast<std::size_t>(s)});
      },
      nb::arg("seed"), nb::arg("problems"), nb::arg("hypotheses"), nb::arg("order"), nb::arg("num_valid"),
      nb::arg("sample_size"), nb::arg("prosac").none(),
      "robust.core.sample_indices, natively: (A, H, s) int64.");

  m.def(
      "ransac_uniform",
      [](std::uint64_t seed, std::uint64_t stream, std::uint64_t b, std::uint64_t t, std::int64_t k) {
        double* out = new double[static_cast<std::size_t>(k) + 1];
        for (std::int64_t i = 0; i < k; ++i) out[i] = gv::sampler::uniform(seed, stream, b, t, i);
        return gv::make_array(out, {static_cast<std::size_t>(k)});
      },
      nb::arg("seed"), nb::arg("stream"), nb::arg("problem"), nb::arg("hypothesis"), nb::arg("count"));

  m.def(
      "pnp_ransac",
      [](Arr u, OptArr y, Arr X, OptArr w, OptArr quality, Arr cam, double threshold, double confidence,
         std::int64_t min_iterations, std::int64_t max_iterations, std::uint64_t seed, bool msac,
         bool local_optimization, int lo_iterations, bool prosac, std::int64_t min_inliers,
         double significance, std::int64_t hypotheses_per_round, std::int64_t max_round_elements,
         bool refine, int loss, double loss_scale, int lo_lm_iterations, int refine_iterations, bool f32,
         int num_threads, std::uint64_t problem_offset) {
        gv::check_shape(u, "points2d", {-1, -1, 2}, "(B, N, 2)");
        const std::size_t B = u.shape(0), N = u.shape(1);
        const std::int64_t nB = std::int64_t(B), nN = std::int64_t(N);
        gv::check_shape(y, "bearings", {nB, nN, 3}, "(B, N, 3)");
        gv::check_shape(X, "points3d", {nB, nN, 3}, "(B, N, 3)");
        gv::check_shape(w, "weights", {nB, nN}, "(B, N)");
        gv::check_shape(quality, "quality", {nB, nN}, "(B, N)");
        require(!prosac || quality.has_value(), "sampler: 'prosac' needs quality scores");
        const gv::pnp::CameraModel c = camera(cam, f32);
        check_loss(loss);
        const gv::pnp::RansacSettings S = pnp_settings(
            gv::ransac::make_options(threshold, confidence, min_iterations, max_iterations, seed, problem_offset, msac,
                                     local_optimization, lo_iterations, min_inliers, significance,
                                     hypotheses_per_round, max_round_elements),
            prosac, refine, loss, loss_scale, lo_lm_iterations, refine_iterations, f32);
        double *rot = new double[B * 4], *tr = new double[B * 3], *rmse = new double[B];
        double *score = new double[B], *chance = new double[B], *wout = new double[B * N];
        bool *succ = new bool[B], *inl = new bool[B * N];
        std::int64_t* status = new std::int64_t[B];
        std::int64_t *its = new std::int64_t[B], *ninl = new std::int64_t[B], *nlo = new std::int64_t[B];
        const double *pu = u.data(), *py = y ? y->data() : nullptr, *pX = X.data();
        const double *pw = w ? w->data() : nullptr, *pq = quality ? quality->data() : nullptr;
        auto body = [&](std::int64_t b0, std::int64_t b1) {
          gv::pnp::PnPRansac R(c, S);
          for (std::int64_t b = b0; b < b1; ++b) {
            const gv::pnp::RansacOut o =
                R.run(pu + 2 * N * b, py ? py + 3 * N * b : nullptr, pX + 3 * N * b, pw ? pw + N * b : nullptr,
                      pq ? pq + N * b : nullptr, static_cast<std::int64_t>(N), b,
                      reinterpret_cast<uint8_t*>(inl + N * b), wout + N * b);
            rot[4 * b] = o.model.rot.w; rot[4 * b + 1] = o.model.rot.b1;
            rot[4 * b + 2] = o.model.rot.b2; rot[4 * b + 3] = o.model.rot.b3;
            tr[3 * b] = o.model.t.x; tr[3 * b + 1] = o.model.t.y; tr[3 * b + 2] = o.model.t.z;
            rmse[b] = o.rmse; succ[b] = o.success; status[b] = o.status; its[b] = o.num_iterations;
            ninl[b] = o.num_inliers; score[b] = o.score; chance[b] = o.chance_rate; nlo[b] = o.num_lo;
          }
        };
        const std::int64_t work = static_cast<std::int64_t>(B * N);
        if (work >= kReleaseGil) {
          nb::gil_scoped_release release;
          gv::parallel_for(static_cast<std::int64_t>(B), num_threads, kMinProblemsPerThread, body);
        } else {
          body(0, static_cast<std::int64_t>(B));
        }
        return nb::make_tuple(gv::make_array(rot, {B, 4}), gv::make_array(tr, {B, 3}), gv::make_array(rmse, {B}),
                              gv::make_array(succ, {B}), gv::make_array(status, {B}), gv::make_array(its, {B}),
                              gv::make_array(wout, {B, N}), gv::make_array(inl, {B, N}), gv::make_array(ninl, {B}),
                              gv::make_array(score, {B}), gv::make_array(chance, {B}), gv::make_array(nlo, {B}));
      },
      nb::arg("points2d"), nb::arg("bearings").none(), nb::arg("points3d"), nb::arg("weights").none(),
      nb::arg("quality").none(), nb::arg("camera"), nb::arg("threshold"), nb::arg("confidence"),
      nb::arg("min_iterations"), nb::arg("max_iterations"), nb::arg("seed"), nb::arg("msac"),
      nb::arg("local_optimization"), nb::arg("local_optimization_iterations"), nb::arg("prosac"),
      nb::arg("min_inliers"), nb::arg("significance"), nb::arg("hypotheses_per_round"),
      nb::arg("max_round_elements"), nb::arg("refine"), nb::arg("loss"), nb::arg("loss_scale"),
      nb::arg("lo_lm_iterations"), nb::arg("refine_iterations"), nb::arg("f32"), nb::arg("num_threads") = 0,
      nb::arg("problem_offset") = 0,
      "P3P-RANSAC/MSAC + LO per row: (rotor, translation, rmse, success, status, num_iterations, "
      "weights, inliers, num_inliers, score, chance_rate, num_local_optimization_steps).");
}
