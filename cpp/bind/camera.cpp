// Bindings of the camera model (camera_model.h): Camera.project (pixels, d pixel / d point,
// valid) and Camera.undistort / Camera.unproject (safeguarded Newton, converged) for numpy
// float64 point arrays (M, 3) / (M, 2), C-contiguous; the Python layer reshapes any batch
// shape to M rows and back. Shapes and dtypes only; the numerics are camera_model.h's.
// Each call also reports whether its input held NaN / infinity (the Python layer raises
// NonFiniteError naming the argument), found in the same pass.
#include <nanobind/stl/tuple.h>

#include <cmath>
#include <cstdint>
#include <string>
#include <type_traits>

#include "gavision/bind.h"
#include "gavision/camera_model.h"

namespace {

using Arr = gv::In<double>;
using CM = gv::pnp::CameraModel;

CM camera_of(const Arr& cam) {
  const int size = cam.ndim() == 1 ? static_cast<int>(cam.shape(0)) : -1;
  if (size != CM::kBasic && size != CM::kFull) throw nb::value_error("camera: expected 13 or 26 parameters");
  return CM::from_params(cam.data(), false, size);
}

constexpr std::int64_t kReleaseGil = 4096;  // points: below, the GIL round trip costs more

template <class F>
void run(std::int64_t m, F&& f) {
  if (m >= kReleaseGil) {
    nb::gil_scoped_release release;
    f();
  } else {
    f();
  }
}

}  // namespace

GV_BIND(camera) {
  m.def(
      "camera_project",
      [](const Arr& X, const Arr& cam, bool jacobian, bool valid) {
        gv::check_shape(X, "points_in_cam", {-1, 3}, "(M, 3)");
        const CM c = camera_of(cam);
        const std::size_t M = X.shape(0);
        double* pix = gv::alloc_buffer<double>(2 * M);
        double* J = jacobian ? gv::alloc_buffer<double>(6 * M) : nullptr;
        bool* ok = valid ? gv::alloc_buffer<bool>(M) : nullptr;
        const double* px = X.data();
        double bad = 0.0;
        run(static_cast<std::int64_t>(M), [&] {
          for (std::size_t i = 0; i < M; ++i) {
            const double x = px[3 * i], y = px[3 * i + 1], z = px[3 * i + 2];
            bad += x * 0.0 + y * 0.0 + z * 0.0;  // NaN on any NaN / infinity (not on overflow)
            c.project(x, y, z, pix[2 * i], pix[2 * i + 1], J ? J + 6 * i : nullptr);
            if (ok) ok[i] = c.project_valid(x, y, z);
          }
        });
        const std::size_t s2[2] = {M, 2}, s3[3] = {M, 2, 3}, s1[1] = {M};
        auto wrap = [](auto* p, std::size_t nd, const std::size_t* sh) {
          using T = std::remove_pointer_t<decltype(p)>;
          nb::capsule owner(p, [](void* q) noexcept { std::free(q); });
          return gv::Out<T>(p, nd, sh, owner);
        };
        nb::object Jo = J ? nb::cast(wrap(J, 3, s3)) : nb::none();
        nb::object Vo = ok ? nb::cast(wrap(ok, 1, s1)) : nb::none();
        return nb::make_tuple(wrap(pix, 2, s2), Jo, Vo, bad == 0.0 ? 0 : 1);
      },
      nb::arg("points_in_cam"), nb::arg("camera"), nb::arg("jacobian") = false, nb::arg("valid") = false,
      "Camera.project of (M, 3) camera-frame points: (pixels (M, 2), d pixel / d point (M, 2, 3) "
      "or None, valid (M,) or None, 1 if the input held NaN / infinity else 0).");

  m.def(
      "camera_unproject",
      [](const Arr& px, const Arr& cam, int max_iterations, double tol_px, bool bearings, bool converged) {
        gv::check_shape(px, "pixels", {-1, 2}, "(M, 2)");
        if (max_iterations < 0) throw nb::value_error("max_iterations: expected >= 0");
        const CM c = camera_of(cam);
        const std::size_t M = px.shape(0);
        const std::size_t k = bearings ? 3 : 2;
        double* out = gv::alloc_buffer<double>(k * M);
        bool* conv = converged ? gv::alloc_buffer<bool>(M) : nullptr;
        const double* p = px.data();
        const double tol = std::isfinite(tol_px) ? tol_px : -1.0;
        double bad = 0.0;
        run(static_cast<std::int64_t>(M), [&] {
          for (std::size_t i = 0; i < M; ++i) {
            const double u = p[2 * i], v = p[2 * i + 1];
            bad += u * 0.0 + v * 0.0;
            bool ok;
            if (bearings) {
              ok = c.unproject_checked(u, v, out + 3 * i, max_iterations, tol);
            } else {
              ok = c.undistort_checked((u - c.cx) / c.fx, (v - c.cy) / c.fy, out[2 * i], out[2 * i + 1],
                                       max_iterations, tol);
            }
            if (conv) conv[i] = ok;
          }
        });
        const std::size_t so[2] = {M, k}, s1[1] = {M};
        nb::capsule o1(out, [](void* q) noexcept { std::free(q); });
        nb::object Co = nb::none();
        if (conv) {
          nb::capsule o2(conv, [](void* q) noexcept { std::free(q); });
          Co = nb::cast(gv::Out<bool>(conv, 1, s1, o2));
        }
        return nb::make_tuple(gv::Out<double>(out, 2, so, o1), Co, bad == 0.0 ? 0 : 1);
      },
      nb::arg("pixels"), nb::arg("camera"), nb::arg("max_iterations") = 20, nb::arg("tolerance_px") = NAN,
      nb::arg("bearings") = true, nb::arg("converged") = false,
      "Camera.unproject (bearings=True: unit bearings (M, 3)) or Camera.undistort (normalised "
      "coordinates (M, 2)) of (M, 2) pixels, tolerance_px NaN for the default: (values, converged "
      "(M,) or None, 1 if the input held NaN / infinity else 0).");
}
