// One-problem bindings of the PnP front ends: refine_absolute_pose's single numpy problem
// (pnp_estimate.h refine_pose_call) and gavision.cv.solvePnP's multi-start
// (pnp_multistart.h multi_start_call), each writing every float field into one
// caller-allocated float64 block and the inlier mask into a caller-allocated bool array
// (no array is created here), as pnp_estimate1 does. Arguments of another structure give
// None (nothing is converted): the caller's general path then converts or raises its typed
// error. Shapes and dtypes only; the numerics are the headers'.
#include <nanobind/stl/tuple.h>

#include <cmath>
#include <cstdint>
#include <string>

#include "gavision/bind.h"
#include "gavision/bind_pnp.h"
#include "gavision/pnp_estimate.h"
#include "gavision/pnp_multistart.h"

namespace {

using gv::bind_pnp::camera;
using gv::bind_pnp::check_loss;
using gv::bind_pnp::lm_settings;
using gv::bind_pnp::scale_settings;
using Arr = gv::In<double>;
using F = nb::ndarray<nb::ro, double, nb::c_contig, nb::device::cpu>;
using O = gv::bind_pnp::Block;
using B = gv::bind_pnp::Mask;
using I = nb::ndarray<nb::ro, std::int64_t, nb::c_contig, nb::device::cpu, nb::ndim<2>>;

void require(bool ok, const char* msg) {
  if (!ok) throw nb::value_error(msg);
}

bool finite_nonzero(const double* r, int k, bool nonzero) {
  double s = 0.0;
  for (int i = 0; i < k; ++i) {
    if (!std::isfinite(r[i])) return false;
    s += r[i] * r[i];
  }
  return !nonzero || s > 0;
}

}  // namespace

GV_BIND(pnp_front) {
  m.def(
      "pnp_refine1",
      [](nb::handle u_, nb::handle X_, nb::handle rot_, nb::handle t_, const Arr& cam, int loss, double scale,
         int max_iterations, double tolerance, double scale_lo, double scale_hi, nb::handle out_, nb::handle inl_,
         bool covariance) -> nb::object {
        F u, X, rot, t;
        O out;
        B inl;
        if (!gv::try_cast_all(u_, u, X_, X, rot_, rot, t_, t, out_, out, inl_, inl)) return nb::none();
        const std::int64_t n = u.ndim() == 2 ? std::int64_t(u.shape(0)) : -1;
        if (n < 3 || !gv::has_shape(u, {n, 2}) || !gv::has_shape(X, {n, 3}) || !gv::has_shape(rot, {4}) ||
            !gv::has_shape(t, {3}))
          return nb::none();
        if (std::int64_t(out.shape(0)) != 8 + n + (covariance ? 36 : 0) || std::int64_t(inl.shape(0)) != n)
          return nb::none();
        const double *pr = static_cast<const double*>(rot.data()), *pt = static_cast<const double*>(t.data());
        // a non-finite or zero init goes to the general path, which raises naming it
        if (!finite_nonzero(pr, 4, true) || !finite_nonzero(pt, 3, false)) return nb::none();
        const gv::pnp::CameraModel c = camera(cam, false);
        check_loss(loss);
        const gv::pnp::LMSettings lms = lm_settings(false, loss, scale, max_iterations, tolerance);
        const gv::pnp::CallSettings cs = scale_settings(scale_lo, scale_hi);
        thread_local gv::pnp::PnPScratch scr;
        int f = 0;
        double* po = out.data();
        const gv::pnp::Rot4 r0{pr[0], pr[1], pr[2], pr[3]};
        const gv::pnp::V3 t0{pt[0], pt[1], pt[2]};
        return gv::bind_pnp::solve_into(
            [&] {
              return gv::pnp::refine_pose_call<double>(c, static_cast<const double*>(u.data()),
                                                       static_cast<const double*>(X.data()), nullptr, n, r0, t0, lms,
                                                       cs, false, scr, po + 8,
                                                       reinterpret_cast<uint8_t*>(inl.data()), f, covariance);
            },
            n, po, covariance, f);
      },
      nb::arg("points2d"), nb::arg("points3d"), nb::arg("rotor"), nb::arg("translation"), nb::arg("camera"),
      nb::arg("loss"), nb::arg("loss_scale"), nb::arg("max_iterations"), nb::arg("tolerance"), nb::arg("scale_lo"),
      nb::arg("scale_hi"), nb::arg("out"), nb::arg("inliers"), nb::arg("covariance") = false,
      "One unweighted C-contiguous float64 (N, 2) / (N, 3) problem of pnp_refine from rotor (4,) and "
      "translation (3,) (tolerance NaN: the default), written into out (float64, 8 + N [+ 36]): "
      "[rotor (4), translation (3), rmse, weights (N), covariance (36) when asked for] and inliers "
      "(bool, N); returns (status, num_iterations, num_inliers, input flags), or None when the "
      "arguments do not have that structure or the init is not finite (nothing is converted).");

  m.def(
      "pnp_multi_start1",
      [](nb::handle u_, nb::handle X_, const Arr& cam, nb::handle trips_, int keep, const Arr& rot0, const Arr& t0,
         double base_rmse, int loss, double scale, int max_iterations, double tolerance, int screen_iterations,
         double margin, double scale_lo, double scale_hi, nb::handle out_, nb::handle inl_) -> nb::object {
        F u, X;
        I trips;
        O out;
        B inl;
        if (!gv::try_cast_all(u_, u, X_, X, trips_, trips, out_, out, inl_, inl)) return nb::none();
        const std::int64_t n = u.ndim() == 2 ? std::int64_t(u.shape(0)) : -1;
        if (n < 4 || !gv::has_shape(u, {n, 2}) || !gv::has_shape(X, {n, 3}) || trips.shape(1) != 3)
          return nb::none();
        if (std::int64_t(out.shape(0)) != 8 + n || std::int64_t(inl.shape(0)) != n) return nb::none();
        gv::check_shape(rot0, "rotor", {4}, "(4,)");
        gv::check_shape(t0, "translation", {3}, "(3,)");
        require(keep >= 0, "keep: expected >= 0");
        require(screen_iterations >= 1, "screen_iterations: expected >= 1");
        const std::int64_t T = std::int64_t(trips.shape(0));
        const std::int64_t* tp = trips.data();
        for (std::int64_t k = 0; k < 3 * T; ++k) require(tp[k] >= 0 && tp[k] < n, "triplets: index out of range");
        const gv::pnp::CameraModel c = camera(cam, false);
        check_loss(loss);
        const gv::pnp::LMSettings lms = lm_settings(false, loss, scale, max_iterations, tolerance);
        const gv::pnp::CallSettings cs = scale_settings(scale_lo, scale_hi);
        thread_local gv::pnp::PnPScratch scr;
        const double *pr = rot0.data(), *pt = t0.data();
        int f = 0;
        double* po = out.data();
        const gv::pnp::MultiStartOut r = gv::pnp::multi_start_call<double>(
            c, static_cast<const double*>(u.data()), static_cast<const double*>(X.data()), n, tp, T, keep,
            gv::pnp::Rot4{pr[0], pr[1], pr[2], pr[3]}, gv::pnp::V3{pt[0], pt[1], pt[2]}, base_rmse, lms,
            screen_iterations, margin, cs, scr,
            po + 8, reinterpret_cast<uint8_t*>(inl.data()), f);
        if (r.chosen) gv::bind_pnp::put_pose(po, r.pose);
        return nb::make_tuple(r.chosen, int(r.pose.status), r.pose.iterations, r.pose.num_inliers, r.starts, f);
      },
      nb::arg("points2d"), nb::arg("points3d"), nb::arg("camera"), nb::arg("triplets"), nb::arg("keep"),
      nb::arg("rotor"), nb::arg("translation"), nb::arg("base_rmse"), nb::arg("loss"), nb::arg("loss_scale"),
      nb::arg("max_iterations"), nb::arg("tolerance"), nb::arg("screen_iterations"), nb::arg("margin"),
      nb::arg("scale_lo"), nb::arg("scale_hi"), nb::arg("out"), nb::arg("inliers"),
      "gavision.cv._multi_start for one unweighted C-contiguous float64 (N, 2) / (N, 3) problem: P3P "
      "on the triplets (T, 3) int64, LM (screened: screen_iterations from every start, the rest "
      "from those within `margin` of the best) from the `keep` best candidates and the planar mirror of "
      "(rotor, translation), the lowest rmse kept where below base_rmse (inf: the first answer "
      "failed). Writes out (8 + N: rotor, translation, rmse, weights) and inliers (N) when a start "
      "is chosen; returns (chosen, status, num_iterations, num_inliers, LM starts run, input flags), "
      "or None when the arguments do not have that structure.");
}
