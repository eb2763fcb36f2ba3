// Bindings of the rig kernels (gp3p.h, generalized_ransac.h): shapes and dtypes only. One
// call per problem returns every result field of estimate_generalized_absolute_pose.
#include <nanobind/stl/tuple.h>

#include <cstdint>
#include <string>
#include <vector>

#include "gavision/bind.h"
#include "gavision/bind_rig.h"
#include "gavision/focal_ransac.h"
#include "gavision/generalized_ransac.h"

namespace {

using gv::In;
using gv::bind_rig::run_estimate;

void require(bool ok, const std::string& msg) {
  if (!ok) throw nb::value_error(msg.c_str());
}

// The checks and options both estimate calls share: points2d (N, 2) and points3d (N, 3),
// their structural flags (1: points2d, 2: points3d not finite; the caller raises), and the
// Settings (rig:: or focal::) from the RANSAC and refinement arguments.
std::size_t check_points(const In<double>& u, const In<double>& X) {
  require(u.ndim() == 2 && u.shape(1) == 2, "points2d: expected (N, 2)");
  const std::size_t N = u.shape(0);
  require(X.ndim() == 2 && X.shape(0) == N && X.shape(1) == 3, "points3d: expected (N, 3)");
  return N;
}

int finite_flags(const In<double>& u, const In<double>& X, std::size_t N) {
  int flags = 0;
  if (!gv::all_finite(u.data(), std::ptrdiff_t(2 * N))) flags |= 1;
  if (!gv::all_finite(X.data(), std::ptrdiff_t(3 * N))) flags |= 2;
  return flags;
}

template <class Settings>
Settings estimate_settings(bool use_ransac, double threshold, double confidence, std::int64_t min_iterations,
                           std::int64_t max_iterations, std::uint64_t seed, std::uint64_t problem_offset, bool msac,
                           bool lo, int lo_iterations, std::int64_t min_inliers, double significance,
                           std::int64_t hypotheses_per_round, std::int64_t max_round_elements, bool refine, int loss,
                           double loss_scale, int iterations) {
  Settings S;
  S.use_ransac = use_ransac;
  S.ransac = gv::ransac::make_options(threshold, confidence, min_iterations, max_iterations, seed, problem_offset,
                                      msac, lo, lo_iterations, min_inliers, significance, hypotheses_per_round,
                                      max_round_elements);
  S.refine = refine;
  S.loss = loss;
  S.loss_scale = loss_scale;
  S.max_iterations = iterations;
  return S;
}

}  // namespace

GV_BIND(generalized) {
  m.def(
      "gp3p_solve",
      [](In<double> o, In<double> d, In<double> X) {
        require(o.ndim() == 3 && o.shape(1) == 3 && o.shape(2) == 3, "origins: expected (B, 3, 3)");
        const std::size_t B = o.shape(0);
        require(d.ndim() == 3 && d.shape(0) == B && d.shape(1) == 3 && d.shape(2) == 3, "directions: expected (B, 3, 3)");
        require(X.ndim() == 3 && X.shape(0) == B && X.shape(1) == 3 && X.shape(2) == 3, "points3d: expected (B, 3, 3)");
        constexpr int S = gv::gp3p::kMaxSolutions;
        double* rot = new double[B * S * 4];
        double* t = new double[B * S * 3];
        bool* ok = new bool[B * S];
        {
          nb::gil_scoped_release release;
          for (std::size_t b = 0; b < B; ++b) {
            gv::pnp::V3 ov[3], dv[3], Xv[3];
            for (int k = 0; k < 3; ++k) {
              const double* po = o.data() + 9 * b + 3 * k;
              const double* pd = d.data() + 9 * b + 3 * k;
              const double* px = X.data() + 9 * b + 3 * k;
              ov[k] = {po[0], po[1], po[2]};
              const double nd = std::sqrt(pd[0] * pd[0] + pd[1] * pd[1] + pd[2] * pd[2]);
              dv[k] = {pd[0] / nd, pd[1] / nd, pd[2] / nd};
              Xv[k] = {px[0], px[1], px[2]};
            }
            gv::pnp::Rot4 rs[S];
            gv::pnp::V3 ts[S];
            const int k = gv::gp3p::solve(ov, dv, Xv, rs, ts);
            for (int c = 0; c < S; ++c) {
              const bool v = c < k;
              const gv::pnp::Rot4 r = v ? rs[c] : gv::pnp::Rot4{1, 0, 0, 0};
              const gv::pnp::V3 tt = v ? ts[c] : gv::pnp::V3{0, 0, 0};
              double* pr = rot + (b * S + c) * 4;
              pr[0] = r.w; pr[1] = r.b1; pr[2] = r.b2; pr[3] = r.b3;
              double* pt = t + (b * S + c) * 3;
              pt[0] = tt.x; pt[1] = tt.y; pt[2] = tt.z;
              ok[b * S + c] = v;
            }
          }
        }
        return nb::make_tuple(gv::make_array(rot, {B, std::size_t(S), 4}), gv::make_array(t, {B, std::size_t(S), 3}),
                              gv::make_array(ok, {B, std::size_t(S)}));
      },
      nb::arg("origins"), nb::arg("directions"), nb::arg("points3d"),
      "Generalized P3P on (B, 3, 3) rays (origins, directions) and world points: (rotors "
      "(B, 8, 4), translations (B, 8, 3), valid (B, 8)), rig_from_world, solutions first.");

  m.def(
      "rig_estimate",
      [](In<double> u, In<std::int64_t> cam, In<double> X, In<double> params, In<double> rig_rot, In<double> rig_t,
         bool use_ransac, double threshold, double confidence, std::int64_t min_iterations,
         std::int64_t max_iterations, std::uint64_t seed, std::uint64_t problem_offset, bool msac, bool lo,
         int lo_iterations, std::int64_t min_inliers, double significance, std::int64_t hypotheses_per_round,
         std::int64_t max_round_elements, bool refine, int loss, double loss_scale, int iterations) {
        const std::size_t N = check_points(u, X);
        require(cam.ndim() == 1 && cam.shape(0) == N, "camera_index: expected (N,)");
        require(params.ndim() == 2 && params.shape(1) == 13, "params: expected (C, 13)");
        const std::size_t C = params.shape(0);
        require(rig_rot.ndim() == 2 && rig_rot.shape(0) == C && rig_rot.shape(1) == 4, "rig_rot: expected (C, 4)");
        require(rig_t.ndim() == 2 && rig_t.shape(0) == C && rig_t.shape(1) == 3, "rig_t: expected (C, 3)");
        // structural flags (1: points2d, 2: points3d not finite, 4: a camera index out of
        // range): the caller raises; nothing else runs
        int flags = finite_flags(u, X, N);
        for (std::size_t i = 0; i < N; ++i)
          if (cam.data()[i] < 0 || std::size_t(cam.data()[i]) >= C) flags |= 4;
        const auto S = estimate_settings<gv::rig::Settings>(
            use_ransac, threshold, confidence, min_iterations, max_iterations, seed, problem_offset, msac, lo,
            lo_iterations, min_inliers, significance, hypotheses_per_round, max_round_elements, refine, loss,
            loss_scale, iterations);
        const auto o = run_estimate<gv::rig::Result>(N, flags, [&](double* weights, std::uint8_t* in8) {
          return gv::rig::estimate(u.data(), cam.data(), X.data(), std::int64_t(N), params.data(), rig_rot.data(),
                                   rig_t.data(), std::int64_t(C), S, weights, in8);
        });
        const auto& r = o.r;
        return nb::make_tuple(flags, o.rot, o.t, r.rmse, int(r.status), r.num_iterations, o.weights, o.inliers,
                              r.num_inliers, o.cov, r.score, r.chance_rate, r.num_lo, r.refined, r.ran);
      },
      nb::arg("points2d"), nb::arg("camera_index"), nb::arg("points3d"), nb::arg("params"), nb::arg("rig_rot"),
      nb::arg("rig_t"), nb::arg("use_ransac"), nb::arg("threshold"), nb::arg("confidence"),
      nb::arg("min_iterations"), nb::arg("max_iterations"), nb::arg("seed"), nb::arg("problem_offset"),
      nb::arg("msac"), nb::arg("local_optimization"), nb::arg("lo_iterations"), nb::arg("min_inliers"),
      nb::arg("significance"), nb::arg("hypotheses_per_round"), nb::arg("max_round_elements"), nb::arg("refine"),
      nb::arg("loss"), nb::arg("loss_scale"), nb::arg("max_iterations_lm"),
      "estimate_generalized_absolute_pose for one problem (generalized_ransac.h): (flags, rotor (4,), "
      "translation (3,), rmse, status, num_iterations, weights (N,), inliers (N,), "
      "num_inliers, covariance (6, 6), score, chance_rate, num_lo, refined, ran).");

  m.def(
      "focal_estimate",
      [](In<double> u, In<double> X, double cx, double cy, bool use_ransac, double threshold, double confidence,
         std::int64_t min_iterations, std::int64_t max_iterations, std::uint64_t seed, std::uint64_t problem_offset,
         bool msac, bool lo, int lo_iterations, std::int64_t min_inliers, double significance,
         std::int64_t hypotheses_per_round, std::int64_t max_round_elements, bool refine, int loss, double loss_scale,
         int iterations) {
        const std::size_t N = check_points(u, X);
        const int flags = finite_flags(u, X, N);
        const auto S = estimate_settings<gv::focal::Settings>(
            use_ransac, threshold, confidence, min_iterations, max_iterations, seed, problem_offset, msac, lo,
            lo_iterations, min_inliers, significance, hypotheses_per_round, max_round_elements, refine, loss,
            loss_scale, iterations);
        const auto o = run_estimate<gv::focal::Result>(N, flags, [&](double* weights, std::uint8_t* in8) {
          return gv::focal::estimate(u.data(), X.data(), std::int64_t(N), cx, cy, S, weights, in8);
        });
        const auto& r = o.r;
        return nb::make_tuple(flags, o.rot, o.t, r.f, r.rmse, int(r.status), r.num_iterations, o.weights, o.inliers,
                              r.num_inliers, o.cov, r.focal_variance, r.score, r.chance_rate, r.num_lo, r.refined,
                              r.ran);
      },
      nb::arg("points2d"), nb::arg("points3d"), nb::arg("cx"), nb::arg("cy"), nb::arg("use_ransac"),
      nb::arg("threshold"), nb::arg("confidence"), nb::arg("min_iterations"), nb::arg("max_iterations"),
      nb::arg("seed"), nb::arg("problem_offset"), nb::arg("msac"), nb::arg("local_optimization"),
      nb::arg("lo_iterations"), nb::arg("min_inliers"), nb::arg("significance"), nb::arg("hypotheses_per_round"),
      nb::arg("max_round_elements"), nb::arg("refine"), nb::arg("loss"), nb::arg("loss_scale"),
      nb::arg("max_iterations_lm"),
      "estimate_absolute_pose_focal for one problem (focal_ransac.h): (flags, rotor (4,), "
      "translation (3,), focal, rmse, status, num_iterations, weights (N,), inliers (N,), "
      "num_inliers, covariance (6, 6), focal_variance, score, chance_rate, num_lo, refined, ran).");
}
