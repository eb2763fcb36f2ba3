// Binding of the generalized relative pose kernel (generalized_relative.h): shapes and dtypes
// only. One call per problem returns every result field of
// estimate_generalized_relative_pose (the Python front end has checked the inputs).
#include <nanobind/stl/tuple.h>

#include <cstdint>
#include <string>
#include <vector>

#include "gavision/bind.h"
#include "gavision/bind_rig.h"
#include "gavision/generalized_relative.h"

namespace {

using gv::In;

void require(bool ok, const std::string& msg) {
  if (!ok) throw nb::value_error(msg.c_str());
}

void check_rig(const In<double>& params, const In<double>& rot, const In<double>& t, const char* name) {
  require(params.ndim() == 2 && params.shape(1) == 13, std::string(name) + ": params expected (C, 13)");
  const std::size_t C = params.shape(0);
  require(rot.ndim() == 2 && rot.shape(0) == C && rot.shape(1) == 4, std::string(name) + ": rotors expected (C, 4)");
  require(t.ndim() == 2 && t.shape(0) == C && t.shape(1) == 3, std::string(name) + ": translations expected (C, 3)");
}

}  // namespace

GV_BIND(generalized_relative) {
  m.def(
      "genrel_estimate",
      [](In<double> x1, In<std::int64_t> ci1, In<double> x2, In<std::int64_t> ci2, In<double> params1,
         In<double> rot1, In<double> t1, In<double> params2, In<double> rot2, In<double> t2, double threshold,
         double confidence, std::int64_t min_iterations, std::int64_t max_iterations, std::uint64_t seed,
         std::uint64_t problem_offset, bool msac, bool lo, int lo_iterations, std::int64_t min_inliers,
         double significance, std::int64_t hypotheses_per_round, std::int64_t max_round_elements, bool refine,
         int loss, double loss_scale, int iterations, double central_tol, double max_condition,
         double max_scale_std, double lo_widen, int final_rounds, int multistart_samples, int multistart_top) {
        require(x1.ndim() == 2 && x1.shape(1) == 2, "points2d_1: expected (N, 2)");
        const std::size_t N = x1.shape(0);
        require(x2.ndim() == 2 && x2.shape(0) == N && x2.shape(1) == 2, "points2d_2: expected (N, 2)");
        require(ci1.ndim() == 1 && ci1.shape(0) == N, "camera_index_1: expected (N,)");
        require(ci2.ndim() == 1 && ci2.shape(0) == N, "camera_index_2: expected (N,)");
        check_rig(params1, rot1, t1, "rig");
        check_rig(params2, rot2, t2, "rig2");
        const std::int64_t C1 = std::int64_t(params1.shape(0)), C2 = std::int64_t(params2.shape(0));
        for (std::size_t i = 0; i < N; ++i) {
          require(ci1.data()[i] >= 0 && ci1.data()[i] < C1, "camera_index_1: out of range");
          require(ci2.data()[i] >= 0 && ci2.data()[i] < C2, "camera_index_2: out of range");
        }
        gv::genrel::Settings S;
        S.ransac = gv::ransac::make_options(threshold, confidence, min_iterations, max_iterations, seed,
                                            problem_offset, msac, lo, lo_iterations, min_inliers, significance,
                                            hypotheses_per_round, max_round_elements);
        S.refine = refine;
        S.loss = loss;
        S.loss_scale = loss_scale;
        S.max_iterations = iterations;
        S.tune.central_tol = central_tol;
        S.tune.max_condition = max_condition;
        S.tune.max_scale_std = max_scale_std;
        S.tune.lo_widen = lo_widen;
        S.tune.final_rounds = final_rounds;
        S.tune.multistart_samples = multistart_samples;
        S.tune.multistart_top = multistart_top;
        const auto o = gv::bind_rig::run_estimate<gv::genrel::Result>(N, 0, [&](double* weights, std::uint8_t* in8) {
          gv::genrel::RigData r1, r2;
          r1.load(params1.data(), rot1.data(), t1.data(), C1);
          r2.load(params2.data(), rot2.data(), t2.data(), C2);
          return gv::genrel::estimate(x1.data(), ci1.data(), x2.data(), ci2.data(), std::int64_t(N), r1, r2, S,
                                      weights, in8);
        });
        const auto& r = o.r;
        return nb::make_tuple(o.rot, o.t, r.rmse, int(r.status), r.num_iterations, o.weights, o.inliers,
                              r.num_inliers, o.cov, r.score, r.chance_rate, r.num_lo, r.refined, r.ran);
      },
      nb::arg("points2d_1"), nb::arg("camera_index_1"), nb::arg("points2d_2"), nb::arg("camera_index_2"),
      nb::arg("params1"), nb::arg("rig_rot1"), nb::arg("rig_t1"), nb::arg("params2"), nb::arg("rig_rot2"),
      nb::arg("rig_t2"), nb::arg("threshold"), nb::arg("confidence"), nb::arg("min_iterations"),
      nb::arg("max_iterations"), nb::arg("seed"), nb::arg("problem_offset"), nb::arg("msac"),
      nb::arg("local_optimization"), nb::arg("lo_iterations"), nb::arg("min_inliers"), nb::arg("significance"),
      nb::arg("hypotheses_per_round"), nb::arg("max_round_elements"), nb::arg("refine"), nb::arg("loss"),
      nb::arg("loss_scale"), nb::arg("max_iterations_lm"), nb::arg("central_tol"), nb::arg("max_condition"),
      nb::arg("max_scale_std"), nb::arg("lo_widen"), nb::arg("final_rounds"), nb::arg("multistart_samples"),
      nb::arg("multistart_top"),
      "estimate_generalized_relative_pose for one problem (generalized_relative.h): (rotor (4,), "
      "translation (3,), rmse, status, num_iterations, weights (N,), inliers (N,), num_inliers, "
      "covariance (6, 6), score, chance_rate, num_lo, refined, ran).");
}
