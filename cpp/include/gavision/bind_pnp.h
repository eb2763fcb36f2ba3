// The option and camera parsing shared by the PnP bindings (bind/pnp.cpp, bind/pnp_front.cpp,
// bind/ransac.cpp), and the one-problem call shape of pnp_estimate1 / pnp_refine1 (solve,
// then the pose and the covariance written into the caller's float64 block). Bindings only:
// the numerics are pnp_estimate.h's.
#pragma once
#include <nanobind/stl/tuple.h>

#include <cmath>
#include <cstdint>

#include "gavision/bind.h"
#include "gavision/pnp_estimate.h"

namespace gv {
namespace bind_pnp {

// A camera parameter block (camera.param_block): 1-D, 13 or 26 numbers, else ValueError.
inline pnp::CameraModel camera(const In<double>& cam, bool f32) {
  using CM = pnp::CameraModel;
  const int size = cam.ndim() == 1 ? static_cast<int>(cam.shape(0)) : -1;
  if (size != CM::kBasic && size != CM::kFull) throw nb::value_error("camera: expected 13 or 26 parameters");
  return CM::from_params(cam.data(), f32, size);
}

// The loss code of optim.native_pose.LOSS_CODES, else ValueError.
inline void check_loss(int loss) {
  if (loss < 0 || loss > 2) throw nb::value_error("loss: expected 0 (l2), 1 (huber) or 2 (cauchy)");
}

// LM settings from the binding's arguments (tolerance NaN: the dtype's default); the loss
// code is checked apart (check_loss), where each binding's order of checks puts it.
inline pnp::LMSettings lm_settings(bool f32, int loss, double scale, int max_iterations, double tolerance) {
  pnp::LMSettings s = pnp::LMSettings::defaults(f32);
  s.loss = loss;
  s.scale = scale;
  s.max_iterations = max_iterations;
  if (std::isfinite(tolerance)) s.tol = tolerance;
  return s;
}

// Call settings of a refinement (no wider search: retry_px / retry_points keep their defaults).
inline pnp::CallSettings scale_settings(double scale_lo, double scale_hi) {
  pnp::CallSettings cs;
  cs.scale_lo = scale_lo;
  cs.scale_hi = scale_hi;
  return cs;
}

// The caller-allocated outputs of a one-problem call: a float64 block and a bool mask.
using Block = nb::ndarray<double, nb::c_contig, nb::device::cpu, nb::ndim<1>>;
using Mask = nb::ndarray<bool, nb::c_contig, nb::device::cpu, nb::ndim<1>>;

constexpr std::int64_t kReleaseGilOne = 4096;  // points: below, the GIL round trip costs more

// rotor (4), translation (3), rmse into po[0..8)
inline void put_pose(double* po, const pnp::PoseOut& o) {
  po[0] = o.rot.w; po[1] = o.rot.b1; po[2] = o.rot.b2; po[3] = o.rot.b3;
  po[4] = o.t.x; po[5] = o.t.y; po[6] = o.t.z; po[7] = o.rmse;
}

// One problem of n points: solve() (returning the PoseOut; it writes the weights at po + 8
// and the inlier mask itself), with the GIL released from kReleaseGilOne points, then the
// pose and, with cov, the row-major 6 x 6 covariance at po + 8 + n. Returns (status,
// num_iterations, num_inliers, input flags f) as pnp_estimate1 / pnp_refine1 do.
template <class Solve>
nb::tuple solve_into(Solve&& solve, std::int64_t n, double* po, bool cov, const int& f) {
  pnp::PoseOut o;
  if (n >= kReleaseGilOne) {
    nb::gil_scoped_release release;
    o = solve();
  } else {
    o = solve();
  }
  put_pose(po, o);
  if (cov)
    for (int k = 0; k < 36; ++k) po[8 + n + k] = o.cov[k];
  return nb::make_tuple(int(o.status), o.iterations, o.num_inliers, f);
}

}  // namespace bind_pnp
}  // namespace gv
