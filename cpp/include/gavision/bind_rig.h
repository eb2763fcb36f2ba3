// The outputs the rig estimate bindings share (cpp/bind/generalized.cpp: rig_estimate,
// focal_estimate; cpp/bind/generalized_relative.cpp: genrel_estimate): one call's Result
// (generalized_ransac.h rig::Result or a type derived from it) and its new arrays, rotor
// (4,), translation (3,), weights (N,), inliers (N,) and covariance (6, 6).
#pragma once
#include <cstdint>
#include <vector>

#include "gavision/bind.h"

namespace gv {
namespace bind_rig {

template <class Result>
struct Outputs {
  Result r;
  Out<double> rot, t, weights, cov;
  Out<bool> inliers;
};

// run(weights, inliers) fills weights (N) and inliers (N) and returns the Result, with the GIL
// released; with structural flags it does not run (zero weights, no inliers, a default Result).
template <class Result, class Run>
Outputs<Result> run_estimate(std::size_t N, int flags, const Run& run) {
  double* weights = new double[N > 0 ? N : 1];
  bool* inl = new bool[N > 0 ? N : 1];
  Result r;
  if (flags) {
    for (std::size_t i = 0; i < N; ++i) {
      weights[i] = 0.0;
      inl[i] = false;
    }
  } else {
    nb::gil_scoped_release release;
    std::vector<std::uint8_t> in8(N > 0 ? N : 1);
    r = run(weights, in8.data());
    for (std::size_t i = 0; i < N; ++i) inl[i] = in8[i] != 0;
  }
  double* cov = new double[36];
  double* rot = new double[4];
  double* t = new double[3];
  for (int k = 0; k < 36; ++k) cov[k] = r.cov[k];
  rot[0] = r.rot.w; rot[1] = r.rot.b1; rot[2] = r.rot.b2; rot[3] = r.rot.b3;
  t[0] = r.t.x; t[1] = r.t.y; t[2] = r.t.z;
  return Outputs<Result>{r, make_array(rot, {4}), make_array(t, {3}), make_array(weights, {N}),
                         make_array(cov, {6, 6}), make_array(inl, {N})};
}

}  // namespace bind_rig
}  // namespace gv
