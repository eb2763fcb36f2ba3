// Bindings of the two-view solvers (essential5.h, fundamental.h, homography.h,
// triangulate.h): shapes and dtypes only. Every function takes (B, ...) C-contiguous
// float32 / float64 arrays (a leading extent of 1 broadcasts against B; one dtype per call;
// float32 is read as float32 and computed in float64) and returns float64 numpy arrays.
#include <nanobind/stl/optional.h>
#include <nanobind/stl/tuple.h>
#include <nanobind/stl/vector.h>

#include <optional>
#include <string>
#include <vector>

#include "gavision/bind.h"
#include "gavision/essential5.h"
#include "gavision/fundamental.h"
#include "gavision/homography.h"
#include "gavision/parallel.h"
#include "gavision/relpose_finish.h"
#include "gavision/rigid_arrays.h"
#include "gavision/triangulate.h"
#include "gavision/two_view_fit.h"
#include "gavision/two_view_ransac.h"

namespace {

using gv::arr::Any;
using gv::arr::DType;
using gv::arr::View;
using gv::la::Mat3;
using gv::la::Vec3;

template <class T>
const T* at(const View& v, std::int64_t b, std::int64_t block) {
  return v.data<T>() + (v.count == 1 ? 0 : b * block);
}

// weights as double (float32 weights converted once)
struct Weights {
  std::vector<double> buf;
  const double* p = nullptr;
  std::int64_t count = 0;
  Weights(const View& w, std::int64_t total) {
    if (!w.present) return;
    count = w.count;
    if (w.dt == DType::F64) {
      p = w.data<double>();
    } else {
      buf.resize(std::size_t(total));
      for (std::int64_t i = 0; i < total; ++i) buf[std::size_t(i)] = double(w.data<float>()[i]);
      p = buf.data();
    }
  }
  const double* row(std::int64_t b, std::int64_t n) const {
    if (!p) return nullptr;
    return p + (count == 1 ? 0 : b * n);
  }
};

void put(double* o, const Mat3& m) {
  for (int i = 0; i < 9; ++i) o[i] = m.a[i];
}
void put(double* o, Vec3 v) { o[0] = v.x, o[1] = v.y, o[2] = v.z; }

// One problem's output of the (B, N, 2) pixel-pair RANSAC bindings (homography, fundamental).
struct PairOut {
  Mat3 M;
  gv::ransac::Report report;
  double cost;
};

// The shared body of those bindings: shape checks of p1 / p2 / weights, the outputs and the
// batch loop (GIL released); solve(p1_b, p2_b, w_b, N, b, inliers_b) runs problem b. Returns
// (M, have_model, status, inliers, num_iterations, num_lo, score, chance_rate, cost,
// num_inliers, bad): the caller makes no pass over the points. bad (B,) int64: 1 when p1,
// 2 when p2 of the problem holds NaN / infinity (the problem is not run; the Python layer
// raises NonFiniteError naming the argument).
template <class Solve>
nb::tuple pair_ransac(gv::In<double> p1, gv::In<double> p2, const std::optional<gv::In<double>>& w, int num_threads,
                      Solve solve) {
  if (p1.ndim() != 3 || p1.shape(2) != 2) throw nb::value_error("p1: expected (B, N, 2)");
  const std::size_t B = p1.shape(0), N = p1.shape(1);
  if (p2.ndim() != 3 || p2.shape(0) != B || p2.shape(1) != N || p2.shape(2) != 2)
    throw nb::value_error("p2: expected (B, N, 2) like p1");
  if (w && (w->ndim() != 2 || w->shape(0) != B || w->shape(1) != N)) throw nb::value_error("weights: expected (B, N)");
  auto M = gv::arr::alloc<double>({B, 3, 3});
  auto st = gv::arr::alloc<std::int64_t>({B});
  auto have = gv::arr::alloc<bool>({B});
  auto inl = gv::arr::alloc<bool>({B, N});
  auto its = gv::arr::alloc<std::int64_t>({B});
  auto nlo = gv::arr::alloc<std::int64_t>({B});
  auto score = gv::arr::alloc<double>({B});
  auto chance = gv::arr::alloc<double>({B});
  auto cost = gv::arr::alloc<double>({B});
  auto ninl = gv::arr::alloc<std::int64_t>({B});
  auto bad = gv::arr::alloc<std::int64_t>({B});
  const double *a = p1.data(), *c = p2.data(), *pw = w ? w->data() : nullptr;
  auto body = [&](std::int64_t b0, std::int64_t b1) {
    for (std::int64_t b = b0; b < b1; ++b) {
      auto* im = reinterpret_cast<std::uint8_t*>(inl.data() + N * b);
      bad.data()[b] = gv::relpose::input_flags(a + 2 * N * b, c + 2 * N * b, std::int64_t(2 * N));
      if (bad.data()[b]) {
        for (std::size_t i = 0; i < N; ++i) im[i] = 0;
        put(M.data() + 9 * b, Mat3::identity());
        st.data()[b] = gv::NON_FINITE;
        have.data()[b] = false;
        its.data()[b] = nlo.data()[b] = ninl.data()[b] = 0;
        score.data()[b] = chance.data()[b] = cost.data()[b] = 0.0;
        continue;
      }
      const PairOut r = solve(a + 2 * N * b, c + 2 * N * b, pw ? pw + N * b : nullptr, std::int64_t(N), b, im);
      put(M.data() + 9 * b, r.M);
      st.data()[b] = r.report.status;
      have.data()[b] = r.report.have_model;
      its.data()[b] = r.report.num_iterations;
      nlo.data()[b] = r.report.num_lo;
      score.data()[b] = r.report.score;
      chance.data()[b] = r.report.chance_rate;
      cost.data()[b] = r.cost;
      std::int64_t k = 0;
      for (std::size_t i = 0; i < N; ++i) k += im[i] != 0;
      ninl.data()[b] = k;
    }
  };
  {
    nb::gil_scoped_release release;
    gv::parallel_for(std::int64_t(B), num_threads, 2, body);
  }
  return nb::make_tuple(M, have, st, inl, its, nlo, score, chance, cost, ninl, bad);
}

template <class T>
nb::tuple five_point(const View& a, const View& b, std::int64_t B, bool poses, int polish) {
  using gv::essential5::MAX_SOLUTIONS;
  const std::size_t SB = std::size_t(B), K = MAX_SOLUTIONS;
  auto M = gv::arr::alloc<double>({SB, K, 3, 3});
  auto tt = gv::arr::alloc<double>({SB, K, 3});
  auto ok = gv::arr::alloc<bool>({SB, K});
  for (std::int64_t i = 0; i < B; ++i) {
    Mat3 Ms[MAX_SOLUTIONS];
    Vec3 ts[MAX_SOLUTIONS];
    int n = poses ? gv::essential5::relative_poses(at<T>(a, i, 15), at<T>(b, i, 15), Ms, ts, polish)
                  : gv::essential5::solve(at<T>(a, i, 15), at<T>(b, i, 15), Ms, polish);
    for (int k = 0; k < MAX_SOLUTIONS; ++k) {
      double* m = M.data() + (i * K + k) * 9;
      double* t = tt.data() + (i * K + k) * 3;
      bool v = k < n;
      ok.data()[i * K + k] = v;
      if (v) {
        put(m, Ms[k]);
        put(t, poses ? ts[k] : Vec3{0, 0, 0});
      } else {
        for (int j = 0; j < 9; ++j) m[j] = 0.0;
        for (int j = 0; j < 3; ++j) t[j] = 0.0;
      }
    }
  }
  if (poses) return nb::make_tuple(M, tt, ok);
  return nb::make_tuple(M, ok);
}

// kind 0: fundamental eight-point, 1: essential eight-point, 2: homography DLT
template <class T>
nb::tuple linear_fit(const View& a, const View& b, const View& w, std::int64_t B, std::int64_t n, int kind) {
  const std::size_t SB = std::size_t(B);
  Weights W(w, w.present ? w.count * n : 0);
  auto M = gv::arr::alloc<double>({SB, 3, 3});
  auto ok = gv::arr::alloc<bool>({SB});
  for (std::int64_t i = 0; i < B; ++i) {
    Mat3 X;
    const T *p = at<T>(a, i, 2 * n), *q = at<T>(b, i, 2 * n);
    const double* wi = W.row(i, n);
    bool good = kind == 0   ? gv::fundamental::eight_point(p, q, wi, n, X)
                : kind == 1 ? gv::fundamental::essential_eight_point(p, q, wi, n, X)
                            : gv::homography::dlt(p, q, wi, n, X);
    if (!good) X = Mat3{{0, 0, 0, 0, 0, 0, 0, 0, 0}};
    put(M.data() + 9 * i, X);
    ok.data()[i] = good;
  }
  return nb::make_tuple(M, ok);
}

template <class T>
nb::tuple seven_point(const View& a, const View& b, std::int64_t B) {
  const std::size_t SB = std::size_t(B);
  auto M = gv::arr::alloc<double>({SB, 3, 3, 3});
  auto ok = gv::arr::alloc<bool>({SB, 3});
  for (std::int64_t i = 0; i < B; ++i) {
    Mat3 Fs[3];
    int n = gv::fundamental::seven_point(at<T>(a, i, 14), at<T>(b, i, 14), Fs);
    for (int k = 0; k < 3; ++k) {
      ok.data()[3 * i + k] = k < n;
      put(M.data() + 27 * i + 9 * k, k < n ? Fs[k] : Mat3{{0, 0, 0, 0, 0, 0, 0, 0, 0}});
    }
  }
  return nb::make_tuple(M, ok);
}

template <class T>
Vec3 vec(const T* p) {
  return {double(p[0]), double(p[1]), double(p[2])};
}

template <class T>
Mat3 mat(const T* p) {
  Mat3 m;
  for (int i = 0; i < 9; ++i) m.a[i] = double(p[i]);
  return m;
}

template <class T>
gv::Out<double> triangulate_batch(const View& R, const View& t, const View& a, const View& b, std::int64_t B,
                                  std::int64_t n, int method) {
  auto X = gv::arr::alloc<double>({std::size_t(B), std::size_t(n), 3});
  for (std::int64_t i = 0; i < B; ++i) {
    Mat3 Rm = mat(at<T>(R, i, 9));
    Vec3 tv = vec(at<T>(t, i, 3));
    const T *p = at<T>(a, i, 3 * n), *q = at<T>(b, i, 3 * n);
    for (std::int64_t k = 0; k < n; ++k) {
      Vec3 x = gv::triangulate::triangulate(method, Rm, tv, vec(p + 3 * k), vec(q + 3 * k));
      if (!(std::isfinite(x.x) && std::isfinite(x.y) && std::isfinite(x.z))) x = {0, 0, 0};
      put(X.data() + 3 * (i * n + k), x);
    }
  }
  return X;
}

template <class T>
nb::tuple pose_batch(const View& E, const View& a, const View& b, std::int64_t B, std::int64_t n) {
  const std::size_t SB = std::size_t(B), SN = std::size_t(n);
  auto R = gv::arr::alloc<double>({SB, 3, 3});
  auto t = gv::arr::alloc<double>({SB, 3});
  auto nf = gv::arr::alloc<std::int64_t>({SB});
  auto d = gv::arr::alloc<double>({SB, SN, 2});
  std::vector<Vec3> x1(SN), x2(SN);
  for (std::int64_t i = 0; i < B; ++i) {
    const T *p = at<T>(a, i, 3 * n), *q = at<T>(b, i, 3 * n);
    for (std::int64_t k = 0; k < n; ++k) x1[k] = vec(p + 3 * k), x2[k] = vec(q + 3 * k);
    Mat3 Rm;
    Vec3 tv;
    int c = gv::triangulate::pose_from_essential(mat(at<T>(E, i, 9)), x1.data(), x2.data(), int(n), Rm, tv);
    put(R.data() + 9 * i, Rm);
    put(t.data() + 3 * i, tv);
    nf.data()[i] = c < 0 ? 0 : c;
    for (std::int64_t k = 0; k < n; ++k) {
      double l1 = 0, l2 = 0;
      if (c >= 0) gv::triangulate::ray_depths(Rm, tv, x1[k], x2[k], l1, l2);
      d.data()[2 * (i * n + k)] = l1;
      d.data()[2 * (i * n + k) + 1] = l2;
    }
  }
  return nb::make_tuple(R, t, nf, d);
}

nb::tuple lm_relpose_batch(const double* R0, const double* t0, const double* x1, const double* x2,
                           const double* w, std::int64_t B, std::int64_t n, int loss, double scale, int iters) {
  auto R = gv::arr::alloc<double>({std::size_t(B), 3, 3});
  auto t = gv::arr::alloc<double>({std::size_t(B), 3});
  auto used = gv::arr::alloc<std::int64_t>({std::size_t(B)});
  for (std::int64_t b = 0; b < B; ++b) {
    gv::two_view::RelativePoseEstimator est(x1 + 3 * n * b, x2 + 3 * n * b, n, 1.0);
    gv::two_view::RelPose m;
    m.R = mat(R0 + 9 * b);
    m.t = vec(t0 + 3 * b);
    used.data()[b] = est.lm(m, w ? w + n * b : nullptr, loss, scale, iters);
    put(R.data() + 9 * b, m.R);
    put(t.data() + 3 * b, m.t);
  }
  return nb::make_tuple(R, t, used);
}

gv::ransac::Options ransac_options(double threshold, double confidence, std::int64_t min_iterations,
                                   std::int64_t max_iterations, std::uint64_t seed, std::uint64_t problem_offset,
                                   bool msac, bool local_optimization, int lo_rounds, std::int64_t min_inliers,
                                   double significance, std::int64_t hypotheses_per_round,
                                   std::int64_t max_round_elements) {
  gv::ransac::Options o = gv::ransac::make_options(threshold, confidence, min_iterations, max_iterations, seed,
                                                   problem_offset, msac, local_optimization, lo_rounds, min_inliers,
                                                   significance, hypotheses_per_round, max_round_elements);
  o.final_refine = false;
  return o;
}

std::int64_t pair_n(const Any& a, const Any& b, const char* what) {
  if (a.ndim() != 3 || b.ndim() != 3 || a.shape(1) != b.shape(1))
    throw nb::value_error((std::string(what) + ": points1, points2 must be (B, N, d) with one N").c_str());
  return std::int64_t(a.shape(1));
}

// The RansacOptions fields after the threshold (confidence, min_iterations, max_iterations,
// seed, problem_offset, msac, local_optimization, lo_rounds, min_inliers, significance,
// hypotheses_per_round, max_round_elements) of an internal RANSAC run of the relative-pose
// finish (two_view._ROTATION_FIELDS / _PLANE_FIELDS; seed and problem offset replaced by the
// call's).
gv::ransac::Options finish_ransac(const std::vector<double>& f, const char* what) {
  if (f.size() != 12) throw nb::value_error((std::string(what) + ": expected 12 RansacOptions fields").c_str());
  return gv::ransac::make_options(1.0, f[0], std::int64_t(f[1]), std::int64_t(f[2]), std::uint64_t(f[3]),
                                  std::uint64_t(f[4]), f[5] != 0, f[6] != 0, int(f[7]), std::int64_t(f[8]), f[9],
                                  std::int64_t(f[10]), std::int64_t(f[11]));
}

gv::rigid_ransac::Options rotation_options(const gv::ransac::Options& r) {
  gv::rigid_ransac::Options o;
  o.mode = gv::rigid::ROTATION;
  o.confidence = r.confidence, o.min_iterations = r.min_iterations, o.max_iterations = r.max_iterations;
  o.seed = r.seed, o.problem_offset = r.problem_offset, o.msac = r.msac;
  o.local_optimization = r.local_optimization, o.lo_iterations = r.lo_iterations;
  o.min_inliers = r.min_inliers, o.significance = r.significance;
  o.hypotheses_per_round = r.hypotheses_per_round, o.max_round_elements = r.max_round_elements;
  return o;
}

// One camera's parameter block (camera.param_block: 13 or 26 numbers) or null.
std::optional<gv::pnp::CameraModel> camera_of(const std::optional<gv::In<double>>& c, const char* what) {
  if (!c) return std::nullopt;
  if (c->ndim() != 1 || (c->shape(0) != gv::pnp::CameraModel::kBasic && c->shape(0) != gv::pnp::CameraModel::kFull))
    throw nb::value_error((std::string(what) + ": expected a parameter block of 13 or 26 numbers").c_str());
  return gv::pnp::CameraModel::from_params(c->data(), false, int(c->shape(0)));
}

// The input mode and the (B or 1, N, d) point arrays of the relative-pose bindings
// checked (d = 3 for bearings, else 2); returns the batch extent B.
std::size_t relpose_batch(const gv::In<double>& p1, const gv::In<double>& p2, int mode) {
  namespace rp = gv::relpose;
  if (mode < rp::PIXELS || mode > rp::BEARINGS) throw nb::value_error("mode: expected 0, 1 or 2");
  const std::size_t d = mode == rp::BEARINGS ? 3 : 2;
  if (p1.ndim() != 3 || p1.shape(2) != d) throw nb::value_error("p1: expected (B or 1, N, d)");
  if (p2.ndim() != 3 || p2.shape(1) != p1.shape(1) || p2.shape(2) != d)
    throw nb::value_error("p2: expected (B or 1, N, d) like p1");
  const std::size_t B1 = p1.shape(0), B2 = p2.shape(0);
  if (B1 != B2 && B1 != 1 && B2 != 1) throw nb::value_error("p1, p2: batch extents differ");
  return std::max(B1, B2);
}

}  // namespace

GV_BIND(two_view) {
  m.def(
      "tv_essential5",
      [](const Any& x1, const Any& x2, bool poses, int polish) {
        View a = gv::arr::view(x1, "x1", {5, 3}), b = gv::arr::view(x2, "x2", {5, 3});
        gv::arr::same_dtype({&a, &b});
        const std::int64_t B = gv::arr::batch_of({&a, &b});
        if (a.dt == DType::F32) return five_point<float>(a, b, B, poses, polish);
        return five_point<double>(a, b, B, poses, polish);
      },
      nb::arg("x1"), nb::arg("x2"), nb::arg("poses") = false, nb::arg("polish") = 1,
      "Five-point solver on (B, 5, 3) rays: (E (B, 10, 3, 3), valid (B, 10)), or with poses=True "
      "(R (B, 10, 3, 3), t (B, 10, 3), valid): solutions first, invalid slots zero.");
  m.def(
      "tv_linear_fit",
      [](const Any& p1, const Any& p2, std::optional<Any> weights, int kind) {
        if (kind < 0 || kind > 2) throw nb::value_error("kind: expected 0 (F 8pt), 1 (E 8pt) or 2 (H DLT)");
        const std::int64_t n = pair_n(p1, p2, "tv_linear_fit");
        View a = gv::arr::view(p1, "p1", {n, 2}), b = gv::arr::view(p2, "p2", {n, 2});
        View w = gv::arr::view_opt(weights, "weights", {n});
        gv::arr::same_dtype({&a, &b});
        const std::int64_t B = gv::arr::batch_of({&a, &b, &w});
        if (n < (kind == 2 ? 4 : 8)) throw nb::value_error("p1: too few points");
        if (a.dt == DType::F32) return linear_fit<float>(a, b, w, B, n, kind);
        return linear_fit<double>(a, b, w, B, n, kind);
      },
      nb::arg("p1"), nb::arg("p2"), nb::arg("weights").none(), nb::arg("kind"),
      "Normalised eight-point F (kind 0), eight-point E on normalised points (1) or DLT "
      "homography (2) of (B, N, 2) points: (matrix (B, 3, 3) unit norm, ok (B,)).");
  m.def(
      "tv_fundamental7",
      [](const Any& p1, const Any& p2) {
        View a = gv::arr::view(p1, "p1", {7, 2}), b = gv::arr::view(p2, "p2", {7, 2});
        gv::arr::same_dtype({&a, &b});
        const std::int64_t B = gv::arr::batch_of({&a, &b});
        if (a.dt == DType::F32) return seven_point<float>(a, b, B);
        return seven_point<double>(a, b, B);
      },
      nb::arg("p1"), nb::arg("p2"), "Seven-point F of (B, 7, 2): (F (B, 3, 3, 3), valid (B, 3)).");
  m.def(
      "tv_triangulate",
      [](const Any& R, const Any& t, const Any& x1, const Any& x2, int method) {
        if (method < 0 || method > 2) throw nb::value_error("method: expected 0 (optimal), 1 (midpoint), 2 (linear)");
        const std::int64_t n = pair_n(x1, x2, "tv_triangulate");
        View r = gv::arr::view(R, "R", {3, 3}), tv = gv::arr::view(t, "t", {3});
        View a = gv::arr::view(x1, "x1", {n, 3}), b = gv::arr::view(x2, "x2", {n, 3});
        gv::arr::same_dtype({&r, &tv, &a, &b});
        const std::int64_t B = gv::arr::batch_of({&r, &tv, &a, &b});
        if (a.dt == DType::F32) return triangulate_batch<float>(r, tv, a, b, B, n, method);
        return triangulate_batch<double>(r, tv, a, b, B, n, method);
      },
      nb::arg("R"), nb::arg("t"), nb::arg("x1"), nb::arg("x2"), nb::arg("method"),
      "Two-view triangulation of (B, N, 3) rays: points (B, N, 3) in camera 1.");
  m.def(
      "tv_pose_from_essential",
      [](const Any& E, const Any& x1, const Any& x2) {
        const std::int64_t n = pair_n(x1, x2, "tv_pose_from_essential");
        View e = gv::arr::view(E, "E", {3, 3});
        View a = gv::arr::view(x1, "x1", {n, 3}), b = gv::arr::view(x2, "x2", {n, 3});
        gv::arr::same_dtype({&e, &a, &b});
        const std::int64_t B = gv::arr::batch_of({&e, &a, &b});
        if (a.dt == DType::F32) return pose_batch<float>(e, a, b, B, n);
        return pose_batch<double>(e, a, b, B, n);
      },
      nb::arg("E"), nb::arg("x1"), nb::arg("x2"),
      "Cheirality-selected decomposition of E (B, 3, 3): (R, t unit, num_in_front, depths (B, N, 2)).");
  m.def(
      "tv_lm_relpose",
      [](gv::In<double> R, gv::In<double> t, gv::In<double> x1, gv::In<double> x2, std::optional<gv::In<double>> w,
         int loss, double loss_scale, int iterations) {
        if (x1.ndim() != 3 || x1.shape(2) != 3) throw nb::value_error("x1: expected (B, N, 3)");
        const std::size_t B = x1.shape(0), N = x1.shape(1);
        if (x2.ndim() != 3 || x2.shape(0) != B || x2.shape(1) != N || x2.shape(2) != 3)
          throw nb::value_error("x2: expected (B, N, 3) like x1");
        if (R.ndim() != 3 || R.shape(0) != B || R.shape(1) != 3 || R.shape(2) != 3) throw nb::value_error("R: expected (B, 3, 3)");
        if (t.ndim() != 2 || t.shape(0) != B || t.shape(1) != 3) throw nb::value_error("t: expected (B, 3)");
        if (w && (w->ndim() != 2 || w->shape(0) != B || w->shape(1) != N)) throw nb::value_error("w: expected (B, N)");
        if (loss < 0 || loss > 2) throw nb::value_error("loss: expected 0, 1 or 2");
        return lm_relpose_batch(R.data(), t.data(), x1.data(), x2.data(), w ? w->data() : nullptr,
                                std::int64_t(B), std::int64_t(N), loss, loss_scale, iterations);
      },
      nb::arg("R"), nb::arg("t"), nb::arg("x1"), nb::arg("x2"), nb::arg("weights").none(), nb::arg("loss"),
      nb::arg("loss_scale"), nb::arg("iterations"),
      "Sampson LM on rotor x unit sphere (normalised units): (R (B, 3, 3), t (B, 3), iterations (B,)).");
  m.def(
      "tv_lm_homography",
      [](gv::In<double> H, gv::In<double> p1, gv::In<double> p2, gv::In<double> w, int iterations, bool symmetric) {
        if (p1.ndim() != 3 || p1.shape(2) != 2) throw nb::value_error("p1: expected (B, N, 2)");
        const std::size_t B = p1.shape(0), N = p1.shape(1);
        if (p2.ndim() != 3 || p2.shape(0) != B || p2.shape(1) != N || p2.shape(2) != 2)
          throw nb::value_error("p2: expected (B, N, 2) like p1");
        if (H.ndim() != 3 || H.shape(0) != B || H.shape(1) != 3 || H.shape(2) != 3) throw nb::value_error("H: expected (B, 3, 3)");
        if (w.ndim() != 2 || w.shape(0) != B || w.shape(1) != N) throw nb::value_error("w: expected (B, N)");
        auto out = gv::arr::alloc<double>({B, 3, 3});
        for (std::size_t b = 0; b < B; ++b) {
          gv::two_view::HomographyEstimator est(p1.data() + 2 * N * b, p2.data() + 2 * N * b, std::int64_t(N));
          Mat3 M = mat(H.data() + 9 * b);
          est.lm(M, w.data() + N * b, iterations, symmetric);
          put(out.data() + 9 * b, M);
        }
        return out;
      },
      nb::arg("H"), nb::arg("p1"), nb::arg("p2"), nb::arg("weights"), nb::arg("iterations"),
      nb::arg("symmetric") = true,
      "LM on the symmetric (or, symmetric=False, the forward) transfer error: H (B, 3, 3) unit norm.");
  m.def(
      "tv_relpose_ransac",
      [](gv::In<double> x1, gv::In<double> x2, std::optional<gv::In<double>> w, double focal, double threshold,
         double confidence, std::int64_t min_iterations, std::int64_t max_iterations, std::uint64_t seed,
         std::uint64_t problem_offset, bool msac, bool local_optimization, int lo_rounds, std::int64_t min_inliers,
         double significance, std::int64_t hypotheses_per_round, std::int64_t max_round_elements, bool refine,
         double support_factor, int lo_lm_iterations, int num_threads) {
        if (x1.ndim() != 3 || x1.shape(2) != 3) throw nb::value_error("x1: expected (B, N, 3)");
        const std::size_t B = x1.shape(0), N = x1.shape(1);
        if (x2.ndim() != 3 || x2.shape(0) != B || x2.shape(1) != N || x2.shape(2) != 3)
          throw nb::value_error("x2: expected (B, N, 3) like x1");
        if (w && (w->ndim() != 2 || w->shape(0) != B || w->shape(1) != N)) throw nb::value_error("weights: expected (B, N)");
        if (!(threshold > 0) || !(focal > 0)) throw nb::value_error("threshold, focal: expected > 0");
        const gv::ransac::Options o = ransac_options(threshold, confidence, min_iterations, max_iterations, seed,
                                                     problem_offset, msac, local_optimization, lo_rounds, min_inliers,
                                                     significance, hypotheses_per_round, max_round_elements);
        auto R = gv::arr::alloc<double>({B, 3, 3});
        auto t = gv::arr::alloc<double>({B, 3});
        auto have = gv::arr::alloc<bool>({B});
        auto st = gv::arr::alloc<std::int64_t>({B});
        auto inl = gv::arr::alloc<bool>({B, N});
        auto its = gv::arr::alloc<std::int64_t>({B});
        auto nlo = gv::arr::alloc<std::int64_t>({B});
        auto score = gv::arr::alloc<double>({B});
        auto chance = gv::arr::alloc<double>({B});
        const double *p1 = x1.data(), *p2 = x2.data(), *pw = w ? w->data() : nullptr;
        auto body = [&](std::int64_t b0, std::int64_t b1) {
          for (std::int64_t b = b0; b < b1; ++b) {
            auto* im = reinterpret_cast<std::uint8_t*>(inl.data() + N * b);
            gv::two_view::RelPoseOut r = gv::two_view::relpose_ransac(
                p1 + 3 * N * b, p2 + 3 * N * b, pw ? pw + N * b : nullptr, std::int64_t(N), focal, o, b, refine,
                support_factor, lo_lm_iterations, im);
            put(R.data() + 9 * b, r.model.R);
            put(t.data() + 3 * b, r.model.t);
            have.data()[b] = r.have;
            st.data()[b] = r.report.status;
            its.data()[b] = r.report.num_iterations;
            nlo.data()[b] = r.report.num_lo;
            score.data()[b] = r.report.score;
            chance.data()[b] = r.report.chance_rate;
          }
        };
        {
          nb::gil_scoped_release release;
          gv::parallel_for(std::int64_t(B), num_threads, 2, body);
        }
        return nb::make_tuple(R, t, have, st, inl, its, nlo, score, chance);
      },
      nb::arg("x1"), nb::arg("x2"), nb::arg("weights").none(), nb::arg("focal"), nb::arg("threshold"),
      nb::arg("confidence"), nb::arg("min_iterations"), nb::arg("max_iterations"), nb::arg("seed"),
      nb::arg("problem_offset"), nb::arg("msac"), nb::arg("local_optimization"), nb::arg("lo_rounds"),
      nb::arg("min_inliers"), nb::arg("significance"), nb::arg("hypotheses_per_round"),
      nb::arg("max_round_elements"), nb::arg("refine"), nb::arg("support_factor"), nb::arg("lo_lm_iterations"),
      nb::arg("num_threads") = 0,
      "Five-point RANSAC/MSAC + LO (ransac.h) and the final Sampson LM per problem on (B, N, 3) "
      "normalised points: (R, t, have_model, status, inliers, num_iterations, num_lo, score, chance_rate).");
  m.def(
      "tv_homography_ransac",
      [](gv::In<double> p1, gv::In<double> p2, std::optional<gv::In<double>> w, double threshold, double confidence,
         std::int64_t min_iterations, std::int64_t max_iterations, std::uint64_t seed, std::uint64_t problem_offset,
         bool msac, bool local_optimization, int lo_rounds, std::int64_t min_inliers, double significance,
         std::int64_t hypotheses_per_round, std::int64_t max_round_elements, bool refine, int num_threads,
         bool symmetric) {
        if (!(threshold > 0)) throw nb::value_error("threshold: expected > 0");
        const gv::ransac::Options o = ransac_options(threshold, confidence, min_iterations, max_iterations, seed,
                                                     problem_offset, msac, local_optimization, lo_rounds, min_inliers,
                                                     significance, hypotheses_per_round, max_round_elements);
        return pair_ransac(p1, p2, w, num_threads,
                           [&](const double* a, const double* c, const double* pw, std::int64_t n, std::int64_t b,
                               std::uint8_t* im) {
                             gv::two_view::HomographyOut r = gv::two_view::homography_ransac(a, c, pw, n, o, b, refine, im, symmetric);
                             return PairOut{r.H, r.report, r.cost};
                           });
      },
      nb::arg("p1"), nb::arg("p2"), nb::arg("weights").none(), nb::arg("threshold"), nb::arg("confidence"),
      nb::arg("min_iterations"), nb::arg("max_iterations"), nb::arg("seed"), nb::arg("problem_offset"),
      nb::arg("msac"), nb::arg("local_optimization"), nb::arg("lo_rounds"), nb::arg("min_inliers"),
      nb::arg("significance"), nb::arg("hypotheses_per_round"), nb::arg("max_round_elements"), nb::arg("refine"),
      nb::arg("num_threads") = 0, nb::arg("symmetric") = true,
      "Four-point RANSAC/MSAC + LO (weighted DLT) and the symmetric- (or forward-) transfer LM per problem on (B, N, 2) "
      "pixels: (H, have_model, status, inliers, num_iterations, num_lo, score, chance_rate, cost, num_inliers); "
      "cost: the RMS transfer error of the refined objective over the inliers (pixels).");
  m.def(
      "tv_homography_fit",
      [](gv::In<double> p1, gv::In<double> p2, bool refine, bool symmetric, double collinear_tol, int num_threads) {
        return pair_ransac(p1, p2, std::nullopt, num_threads,
                           [&](const double* a, const double* c, const double*, std::int64_t n, std::int64_t,
                               std::uint8_t* im) {
                             gv::two_view::HomographyOut r = gv::two_view::homography_fit(a, c, n, refine, symmetric, collinear_tol, im);
                             return PairOut{r.H, r.report, r.cost};
                           });
      },
      nb::arg("p1"), nb::arg("p2"), nb::arg("refine"), nb::arg("symmetric"), nb::arg("collinear_tol"),
      nb::arg("num_threads") = 0,
      "estimate_homography(ransac=None) per problem on (B, N, 2) pixels (two_view_fit.h): the input check, the "
      "normalised DLT of every point, the LM on the symmetric (or forward) transfer error, the cost; outputs as "
      "tv_homography_ransac (every point an inlier, no iterations).");
  m.def(
      "tv_fundamental_fit",
      [](gv::In<double> p1, gv::In<double> p2, bool refine, bool plane, const std::vector<double>& plane_fields,
         const std::vector<double>& gric_fields, const std::vector<double>& constants, double plane_ratio,
         double plane_h_factor, std::int64_t plane_min_hypotheses, std::int64_t plane_max_hypotheses,
         std::int64_t plane_min_parallax, int plane_lo_iterations, double plane_scale_factor,
         double plane_scale_floor, int num_threads) {
        if (p1.ndim() == 3 && p1.shape(1) < 8) throw nb::value_error("p1: the eight-point fit needs N >= 8");
        if (constants.size() != 5) throw nb::value_error("constants: expected 5 numbers");
        gv::two_view::FundamentalFitOptions fo;
        fo.refine = refine, fo.plane = plane;
        fo.pc.ratio = plane_ratio, fo.pc.h_factor = plane_h_factor, fo.pc.min_hyp = plane_min_hypotheses;
        fo.pc.max_hyp = plane_max_hypotheses, fo.pc.min_parallax = plane_min_parallax;
        fo.pc.lo_iterations = plane_lo_iterations, fo.pc.scale_factor = plane_scale_factor;
        fo.pc.scale_floor = plane_scale_floor;
        fo.plane_opts = finish_ransac(plane_fields, "plane_fields");
        fo.gric_opts = finish_ransac(gric_fields, "gric_fields");
        fo.default_tau = constants[0], fo.all_inlier_sigmas = constants[1], fo.gric_h_sigmas = constants[2];
        fo.gric_lambda3 = constants[3], fo.gric_margin = constants[4], fo.scale_floor = plane_scale_floor;
        return pair_ransac(p1, p2, std::nullopt, num_threads,
                           [&](const double* a, const double* c, const double*, std::int64_t n, std::int64_t b,
                               std::uint8_t* im) {
                             gv::two_view::FundamentalOut r = gv::two_view::fundamental_fit(a, c, n, fo, b, im);
                             return PairOut{r.F, r.report, r.cost};
                           });
      },
      nb::arg("p1"), nb::arg("p2"), nb::arg("refine"), nb::arg("plane"), nb::arg("plane_fields"),
      nb::arg("gric_fields"), nb::arg("constants"), nb::arg("plane_ratio"), nb::arg("plane_h_factor"),
      nb::arg("plane_min_hypotheses"), nb::arg("plane_max_hypotheses"), nb::arg("plane_min_parallax"),
      nb::arg("plane_lo_iterations"), nb::arg("plane_scale_factor"), nb::arg("plane_scale_floor"),
      nb::arg("num_threads") = 0,
      "estimate_fundamental(ransac=None), N >= 8, per problem on (B, N, 2) pixels (two_view_fit.h fundamental_fit): "
      "the input check, eight-point, refit, the plane check with its GRIC decision, the cost; outputs as "
      "tv_fundamental_ransac. constants: default threshold, all-inlier sigmas, GRIC H sigmas, lambda3, margin.");
  m.def(
      "tv_fundamental_ransac",
      [](gv::In<double> p1, gv::In<double> p2, std::optional<gv::In<double>> w, double threshold, double confidence,
         std::int64_t min_iterations, std::int64_t max_iterations, std::uint64_t seed, std::uint64_t problem_offset,
         bool msac, bool local_optimization, int lo_rounds, std::int64_t min_inliers, double significance,
         std::int64_t hypotheses_per_round, std::int64_t max_round_elements, bool refine, int num_threads,
         double plane_ratio, double plane_h_factor, std::int64_t plane_min_hypotheses,
         std::int64_t plane_max_hypotheses, std::int64_t plane_min_parallax, int plane_lo_iterations,
         double plane_scale_factor, double plane_scale_floor) {
        if (!(threshold > 0)) throw nb::value_error("threshold: expected > 0");
        gv::two_view::PlaneCheck pc;
        pc.ratio = plane_ratio, pc.h_factor = plane_h_factor, pc.min_hyp = plane_min_hypotheses;
        pc.max_hyp = plane_max_hypotheses, pc.min_parallax = plane_min_parallax;
        pc.lo_iterations = plane_lo_iterations, pc.scale_factor = plane_scale_factor;
        pc.scale_floor = plane_scale_floor;
        const gv::two_view::PlaneCheck* pcp = plane_ratio > 0 ? &pc : nullptr;
        gv::ransac::Options o = ransac_options(threshold, confidence, min_iterations, max_iterations, seed,
                                               problem_offset, msac, local_optimization, lo_rounds, min_inliers,
                                               significance, hypotheses_per_round, max_round_elements);
        o.final_refine = refine;  // the final refit runs inside ransac::run (as the Python core)
        return pair_ransac(p1, p2, w, num_threads,
                           [&](const double* a, const double* c, const double* pw, std::int64_t n, std::int64_t b,
                               std::uint8_t* im) {
                             gv::two_view::FundamentalOut r = gv::two_view::fundamental_ransac(a, c, pw, n, o, b, refine, im, pcp);
                             return PairOut{r.F, r.report, r.cost};
                           });
      },
      nb::arg("p1"), nb::arg("p2"), nb::arg("weights").none(), nb::arg("threshold"), nb::arg("confidence"),
      nb::arg("min_iterations"), nb::arg("max_iterations"), nb::arg("seed"), nb::arg("problem_offset"),
      nb::arg("msac"), nb::arg("local_optimization"), nb::arg("lo_rounds"), nb::arg("min_inliers"),
      nb::arg("significance"), nb::arg("hypotheses_per_round"), nb::arg("max_round_elements"), nb::arg("refine"),
      nb::arg("num_threads") = 0, nb::arg("plane_ratio") = 0.0, nb::arg("plane_h_factor") = 2.0,
      nb::arg("plane_min_hypotheses") = 20, nb::arg("plane_max_hypotheses") = 500, nb::arg("plane_min_parallax") = 8,
      nb::arg("plane_lo_iterations") = 10, nb::arg("plane_scale_factor") = 8.0, nb::arg("plane_scale_floor") = 1e-6,
      "Seven-point RANSAC/MSAC + LO (Sampson-reweighted eight-point), the final refit and, with "
      "plane_ratio > 0, the plane check (DEGENSAC plane and parallax, two_view_ransac.h plane_check) per problem on "
      "(B, N, 2) pixels: (F, have_model, status, inliers, num_iterations, num_lo, score, chance_rate, cost, "
      "num_inliers).");

  m.def(
      "tv_relpose_estimate",
      [](gv::In<double> p1, gv::In<double> p2, int mode, std::optional<gv::In<double>> cam1,
         std::optional<gv::In<double>> cam2, double focal, double threshold, double confidence,
         std::int64_t min_iterations, std::int64_t max_iterations, std::uint64_t seed, std::uint64_t problem_offset,
         bool msac, bool local_optimization, int lo_rounds, std::int64_t min_inliers, double significance,
         std::int64_t hypotheses_per_round, std::int64_t max_round_elements, bool refine, double support_factor,
         int lo_lm_iterations, const std::vector<double>& finish, const std::vector<double>& rotation_fields,
         const std::vector<double>& homography_fields, std::optional<gv::In<std::int64_t>> subsets, int num_threads) {
        namespace rp = gv::relpose;
        const std::size_t d = mode == rp::BEARINGS ? 3 : 2;
        const std::size_t B = relpose_batch(p1, p2, mode), B1 = p1.shape(0), B2 = p2.shape(0), N = p1.shape(1);
        const auto c1 = camera_of(cam1, "cam1"), c2 = camera_of(cam2, "cam2");
        if (mode == rp::PIXELS && (!c1 || !c2)) throw nb::value_error("cam1, cam2: required for pixels");
        if (!(threshold > 0) || !(focal > 0)) throw nb::value_error("threshold, focal: expected > 0");
        if (finish.size() != 5) throw nb::value_error("finish: expected 5 constants");
        // subsets (S, 5): no RANSAC (every valid point an inlier; relpose::initial_pose)
        if (subsets && (subsets->ndim() != 2 || subsets->shape(1) != 5 || subsets->shape(0) < 1))
          throw nb::value_error("subsets: expected (S, 5) point indices");
        if (subsets)
          for (std::size_t k = 0; k < 5 * subsets->shape(0); ++k)
            if (subsets->data()[k] < 0 || std::size_t(subsets->data()[k]) >= p1.shape(1))
              throw nb::value_error("subsets: index out of range");
        const std::int64_t* subs = subsets ? subsets->data() : nullptr;
        const int nsub = subsets ? int(subsets->shape(0)) : 0;
        rp::FinishOptions fo;
        fo.pure_ratio = finish[0], fo.planar_ratio = finish[1], fo.scale_factor = finish[2];
        fo.scale_floor = finish[3], fo.max_condition = finish[4];
        fo.rotation = rotation_options(finish_ransac(rotation_fields, "rotation_fields"));
        fo.homography = finish_ransac(homography_fields, "homography_fields");
        // the degeneracy tests' RANSAC runs draw from the call's seed and problem offset
        fo.rotation.seed = fo.homography.seed = seed;
        fo.rotation.problem_offset = fo.homography.problem_offset = problem_offset;
        const gv::ransac::Options o = ransac_options(threshold, confidence, min_iterations, max_iterations, seed,
                                                     problem_offset, msac, local_optimization, lo_rounds, min_inliers,
                                                     significance, hypotheses_per_round, max_round_elements);
        auto rot = gv::arr::alloc<double>({B, 4});
        auto t = gv::arr::alloc<double>({B, 3});
        auto E = gv::arr::alloc<double>({B, 3, 3});
        auto ok = gv::arr::alloc<bool>({B});
        auto st = gv::arr::alloc<std::int64_t>({B});
        auto inl = gv::arr::alloc<bool>({B, N});
        auto ninl = gv::arr::alloc<std::int64_t>({B});
        auto its = gv::arr::alloc<std::int64_t>({B});
        auto X = gv::arr::alloc<double>({B, N, 3});
        auto dep = gv::arr::alloc<double>({B, N, 2});
        auto cost = gv::arr::alloc<double>({B});
        auto cov = gv::arr::alloc<double>({B, 6, 6});
        auto bad = gv::arr::alloc<std::int64_t>({B});
        const double *a = p1.data(), *c = p2.data();
        const gv::pnp::CameraModel* k1 = c1 ? &*c1 : nullptr;
        const gv::pnp::CameraModel* k2 = c2 ? &*c2 : nullptr;
        auto body = [&](std::int64_t b0, std::int64_t b1) {
          std::vector<double> x1(3 * N), x2(3 * N), valid(N);
          for (std::int64_t b = b0; b < b1; ++b) {
            const double* q1 = a + (B1 == 1 ? 0 : b * std::int64_t(d * N));
            const double* q2 = c + (B2 == 1 ? 0 : b * std::int64_t(d * N));
            bad.data()[b] = rp::input_flags(q1, q2, std::int64_t(d * N));
            auto* im = reinterpret_cast<std::uint8_t*>(inl.data() + N * b);
            double* xb = X.data() + 3 * N * b;
            double* db = dep.data() + 2 * N * b;
            if (bad.data()[b]) {  // not run: the Python layer raises NonFiniteError
              for (std::size_t i = 0; i < N; ++i) im[i] = 0;
              for (std::size_t i = 0; i < 3 * N; ++i) xb[i] = 0.0;
              for (std::size_t i = 0; i < 2 * N; ++i) db[i] = 0.0;
              rp::Result r;
              r.status = gv::NON_FINITE;
              put(E.data() + 9 * b, r.E);
              put(t.data() + 3 * b, r.t);
              for (int k = 0; k < 4; ++k) rot.data()[4 * b + k] = r.rotor[k];
              for (int k = 0; k < 36; ++k) cov.data()[36 * b + k] = 0.0;
              ok.data()[b] = false, st.data()[b] = gv::NON_FINITE, ninl.data()[b] = its.data()[b] = 0;
              cost.data()[b] = 0.0;
              continue;
            }
            const bool all_valid =
                rp::load_points(mode, q1, q2, std::int64_t(N), k1, k2, x1.data(), x2.data(), valid.data());
            const double* wv = all_valid ? nullptr : valid.data();
            const rp::Data dd{x1.data(), x2.data(), wv, std::int64_t(N)};
            gv::two_view::RelPoseOut s;
            if (subs) {
              for (std::size_t i = 0; i < N; ++i) im[i] = valid[i] > 0;
              s.report.status = rp::initial_pose(dd, subs, nsub, refine, s.model.R, s.model.t, s.have);
              s.report.num_iterations = 0;
            } else {
              s = gv::two_view::relpose_ransac(x1.data(), x2.data(), wv, std::int64_t(N), focal, o, b, refine,
                                               support_factor, lo_lm_iterations, im);
            }
            const rp::Result r = rp::finish(dd, s.model.R, s.model.t, s.have, s.report.status, im, threshold / focal,
                                            focal, fo, b, xb, db);
            for (int k = 0; k < 4; ++k) rot.data()[4 * b + k] = r.rotor[k];
            put(t.data() + 3 * b, r.t);
            put(E.data() + 9 * b, r.E);
            for (int k = 0; k < 36; ++k) cov.data()[36 * b + k] = r.cov[k];
            ok.data()[b] = r.status == gv::OK;
            st.data()[b] = r.status;
            ninl.data()[b] = r.num_inliers;
            its.data()[b] = s.report.num_iterations;
            cost.data()[b] = r.cost;
          }
        };
        {
          nb::gil_scoped_release release;
          gv::parallel_for(std::int64_t(B), num_threads, 2, body);
        }
        return nb::make_tuple(rot, t, E, ok, st, inl, ninl, its, X, dep, cost, cov, bad);
      },
      nb::arg("p1"), nb::arg("p2"), nb::arg("mode"), nb::arg("cam1").none(), nb::arg("cam2").none(),
      nb::arg("focal"), nb::arg("threshold"), nb::arg("confidence"), nb::arg("min_iterations"),
      nb::arg("max_iterations"), nb::arg("seed"), nb::arg("problem_offset"), nb::arg("msac"),
      nb::arg("local_optimization"), nb::arg("lo_rounds"), nb::arg("min_inliers"), nb::arg("significance"),
      nb::arg("hypotheses_per_round"), nb::arg("max_round_elements"), nb::arg("refine"), nb::arg("support_factor"),
      nb::arg("lo_lm_iterations"), nb::arg("finish"), nb::arg("rotation_fields"), nb::arg("homography_fields"),
      nb::arg("subsets").none() = nb::none(), nb::arg("num_threads") = 0,
      "The whole relative-pose call per problem (relpose_finish.h): the input pass (NaN / infinity flagged in "
      "bad: 1 p1, 2 p2; unprojection: mode 0 pixels through cam1 / cam2 parameter blocks, 1 normalised (N, 2), "
      "2 bearings (N, 3)), five-point RANSAC + LO and the final Sampson LM (or, with subsets (S, 5), the "
      "all-inlier five-point / eight-point start and least-squares LM), the degeneracy tests, cheirality, "
      "cost, triangulation, covariance: (rotor (B, 4), t, E, success, status, inliers, num_inliers, "
      "num_iterations, points3d (B, N, 3), depths (B, N, 2), cost, covariance (B, 6, 6), bad).");
  m.def(
      "tv_relpose_refine",
      [](gv::In<double> p1, gv::In<double> p2, int mode, std::optional<gv::In<double>> cam1,
         std::optional<gv::In<double>> cam2, gv::In<double> rotor, gv::In<double> t, int loss, double loss_scale,
         int iterations, int num_threads) {
        namespace rp = gv::relpose;
        const std::size_t d = mode == rp::BEARINGS ? 3 : 2;
        const std::size_t B = relpose_batch(p1, p2, mode), B1 = p1.shape(0), B2 = p2.shape(0), N = p1.shape(1);
        if (rotor.ndim() != 2 || rotor.shape(1) != 4 || (rotor.shape(0) != B && rotor.shape(0) != 1))
          throw nb::value_error("rotor: expected (B or 1, 4)");
        if (t.ndim() != 2 || t.shape(1) != 3 || (t.shape(0) != B && t.shape(0) != 1))
          throw nb::value_error("t: expected (B or 1, 3)");
        const auto c1 = camera_of(cam1, "cam1"), c2 = camera_of(cam2, "cam2");
        if (mode == rp::PIXELS && (!c1 || !c2)) throw nb::value_error("cam1, cam2: required for pixels");
        if (loss < 0 || loss > 2) throw nb::value_error("loss: expected 0, 1 or 2");
        if (!(loss_scale > 0)) throw nb::value_error("loss_scale: expected > 0");
        auto rot = gv::arr::alloc<double>({B, 4});
        auto tout = gv::arr::alloc<double>({B, 3});
        auto bad = gv::arr::alloc<std::int64_t>({B});
        const double *a = p1.data(), *c = p2.data(), *q = rotor.data(), *tv = t.data();
        const bool q_one = rotor.shape(0) == 1, t_one = t.shape(0) == 1;
        const gv::pnp::CameraModel* k1 = c1 ? &*c1 : nullptr;
        const gv::pnp::CameraModel* k2 = c2 ? &*c2 : nullptr;
        auto body = [&](std::int64_t b0, std::int64_t b1) {
          std::vector<double> x1(3 * N), x2(3 * N), valid(N);
          for (std::int64_t b = b0; b < b1; ++b) {
            const double* q1 = a + (B1 == 1 ? 0 : b * std::int64_t(d * N));
            const double* q2 = c + (B2 == 1 ? 0 : b * std::int64_t(d * N));
            const double* qb = q + (q_one ? 0 : 4 * b);
            const double* tb = tv + (t_one ? 0 : 3 * b);
            double* qo = rot.data() + 4 * b;
            double* to = tout.data() + 3 * b;
            bad.data()[b] = rp::input_flags(q1, q2, std::int64_t(d * N));
            if (bad.data()[b]) {  // not run: the Python layer raises NonFiniteError
              qo[0] = 1.0, qo[1] = qo[2] = qo[3] = 0.0, to[0] = to[1] = to[2] = 0.0;
              continue;
            }
            const bool all_valid =
                rp::load_points(mode, q1, q2, std::int64_t(N), k1, k2, x1.data(), x2.data(), valid.data());
            const rp::Data dd{x1.data(), x2.data(), all_valid ? nullptr : valid.data(), std::int64_t(N)};
            rp::refine(dd, qb, tb, loss, loss_scale, iterations, qo, to);
          }
        };
        {
          nb::gil_scoped_release release;
          gv::parallel_for(std::int64_t(B), num_threads, 2, body);
        }
        return nb::make_tuple(rot, tout, bad);
      },
      nb::arg("p1"), nb::arg("p2"), nb::arg("mode"), nb::arg("cam1").none(), nb::arg("cam2").none(),
      nb::arg("rotor"), nb::arg("t"), nb::arg("loss"), nb::arg("loss_scale"), nb::arg("iterations"),
      nb::arg("num_threads") = 0,
      "refine_relative_pose per problem (relpose_finish.h refine): the input pass (NaN / infinity flagged in bad: "
      "1 p1, 2 p2; unprojection as tv_relpose_estimate: mode 0 pixels through cam1 / cam2 parameter blocks, "
      "1 normalised (N, 2), 2 bearings (N, 3)), the init (rotor (B or 1, 4), t (B or 1, 3)) and the Sampson LM "
      "(loss 0 l2, 1 huber, 2 cauchy at loss_scale normalised units): (rotor (B, 4), unit t (B, 3), bad (B,)).");

  m.def(
      "tv_triangulate_points",
      [](gv::In<double> p1, gv::In<double> p2, int mode, std::optional<gv::In<double>> cam1,
         std::optional<gv::In<double>> cam2, gv::In<double> R, gv::In<double> t, int method, int num_threads) {
        // two_view.triangulate_points in one call: the input pass (finiteness), the
        // unprojection (two_view._normalised: mode 0 pixels through cam1 / cam2, 1
        // normalised (N, 2), 2 bearings divided by z (z <= 1e-12 |p|: the zero ray), 3 rays
        // as given), the triangulation (triangulate.h; a non-finite point becomes 0), the
        // depths in both cameras, in_front and the parallax angle at the point between the
        // rays from the two centres (camera 2's centre in camera 1: -R^T t).
        if (method < 0 || method > 2) throw nb::value_error("method: expected 0 (optimal), 1 (midpoint), 2 (linear)");
        if (mode < 0 || mode > 3) throw nb::value_error("mode: expected 0, 1, 2 or 3");
        const std::size_t d = mode >= 2 ? 3 : 2;
        if (p1.ndim() != 3 || p1.shape(2) != d) throw nb::value_error("p1: expected (B or 1, N, d)");
        if (p2.ndim() != 3 || p2.shape(1) != p1.shape(1) || p2.shape(2) != d)
          throw nb::value_error("p2: expected (B or 1, N, d) like p1");
        if (R.ndim() != 3 || R.shape(1) != 3 || R.shape(2) != 3) throw nb::value_error("R: expected (B or 1, 3, 3)");
        if (t.ndim() != 2 || t.shape(1) != 3) throw nb::value_error("t: expected (B or 1, 3)");
        std::size_t B = 1;
        for (std::size_t e : {p1.shape(0), p2.shape(0), R.shape(0), t.shape(0)}) {
          if (e != 1 && B != 1 && e != B) throw nb::value_error("p1, p2, R, t: batch extents differ");
          if (e != 1) B = e;
        }
        const auto c1 = camera_of(cam1, "cam1"), c2 = camera_of(cam2, "cam2");
        if (mode == 0 && (!c1 || !c2)) throw nb::value_error("cam1, cam2: required for pixels");
        const std::size_t N = p1.shape(1);
        auto X = gv::arr::alloc<double>({B, N, 3});
        auto depth = gv::arr::alloc<double>({B, N, 2});
        auto front = gv::arr::alloc<bool>({B, N});
        auto par = gv::arr::alloc<double>({B, N});
        auto bad = gv::arr::alloc<std::int64_t>({B});
        auto row = [](const gv::In<double>& a, std::size_t b, std::size_t block) {
          return a.data() + (a.shape(0) == 1 ? 0 : b * block);
        };
        auto ray = [&](const double* q, const gv::pnp::CameraModel* cam) -> Vec3 {
          if (mode == 0) {
            const double xd = (q[0] - cam->cx) / cam->fx, yd = (q[1] - cam->cy) / cam->fy;
            double a = xd, c = yd;
            if (cam->distorted) cam->undistort(xd, yd, a, c);
            return {a, c, 1.0};
          }
          if (mode == 1) return {q[0], q[1], 1.0};
          if (mode == 3) return {q[0], q[1], q[2]};
          const double z = q[2];
          if (!(z > 1e-12 * std::sqrt(q[0] * q[0] + q[1] * q[1] + z * z))) return {0.0, 0.0, 0.0};
          return {q[0] / z, q[1] / z, 1.0};
        };
        auto body = [&](std::int64_t b0, std::int64_t b1) {
          for (std::int64_t bi = b0; bi < b1; ++bi) {
            const std::size_t b = std::size_t(bi);
            const double *q1 = row(p1, b, N * d), *q2 = row(p2, b, N * d);
            bad.data()[b] = gv::relpose::input_flags(q1, q2, std::int64_t(N * d));
            const Mat3 Rm = mat(row(R, b, 9));
            const Vec3 tv = vec(row(t, b, 3));
            // camera 2's centre in camera 1: -R^T t
            const Vec3 c{-(Rm.a[0] * tv.x + Rm.a[3] * tv.y + Rm.a[6] * tv.z),
                         -(Rm.a[1] * tv.x + Rm.a[4] * tv.y + Rm.a[7] * tv.z),
                         -(Rm.a[2] * tv.x + Rm.a[5] * tv.y + Rm.a[8] * tv.z)};
            for (std::size_t i = 0; i < N; ++i) {
              const std::size_t k = b * N + i;
              Vec3 x{0.0, 0.0, 0.0};
              if (!bad.data()[b]) {
                x = gv::triangulate::triangulate(method, Rm, tv, ray(q1 + d * i, c1 ? &*c1 : nullptr),
                                                 ray(q2 + d * i, c2 ? &*c2 : nullptr));
                if (!(std::isfinite(x.x) && std::isfinite(x.y) && std::isfinite(x.z))) x = {0.0, 0.0, 0.0};
              }
              put(X.data() + 3 * k, x);
              const double z2 = Rm.a[6] * x.x + Rm.a[7] * x.y + Rm.a[8] * x.z + tv.z;
              depth.data()[2 * k] = x.z, depth.data()[2 * k + 1] = z2;
              front.data()[k] = x.z > 0 && z2 > 0;
              const Vec3 e{x.x - c.x, x.y - c.y, x.z - c.z};
              const double n1 = std::sqrt(x.x * x.x + x.y * x.y + x.z * x.z), n2 = std::sqrt(e.x * e.x + e.y * e.y + e.z * e.z);
              const double ca = (x.x * e.x + x.y * e.y + x.z * e.z) / std::max(n1 * n2, 1e-300);
              par.data()[k] = std::acos(std::min(1.0, std::max(-1.0, ca)));
            }
          }
        };
        if (B * N >= 4096) {
          nb::gil_scoped_release release;
          gv::parallel_for(std::int64_t(B), num_threads, 1, body);
        } else {
          body(0, std::int64_t(B));
        }
        return nb::make_tuple(X, depth, front, par, bad);
      },
      nb::arg("p1"), nb::arg("p2"), nb::arg("mode"), nb::arg("cam1").none(), nb::arg("cam2").none(), nb::arg("R"),
      nb::arg("t"), nb::arg("method"), nb::arg("num_threads") = 0,
      "two_view.triangulate_points per problem (leading extents 1 broadcast): (points3d (B, N, 3), depths (B, N, 2), "
      "in_front (B, N), parallax (B, N), bad (B,): 1 p1, 2 p2 hold a NaN / inf).");
}
