// Binding of the PnPL RANSAC (pnpl_ransac.h) and its mixed minimal solvers: shapes and
// dtypes only. Every input is C-contiguous float64 with a leading batch axis B; one call
// runs every problem.
#include <nanobind/stl/optional.h>
#include <nanobind/stl/tuple.h>

#include <cstdint>
#include <optional>
#include <string>
#include <vector>

#include "gavision/bind.h"
#include "gavision/parallel.h"
#include "gavision/pnpl_ransac.h"

namespace {

using gv::In;
using Arr = In<double>;

void require(bool ok, const std::string& msg) {
  if (!ok) throw nb::value_error(msg.c_str());
}

gv::pnp::CameraModel pnpl_camera(const Arr& cam) {
  using CM = gv::pnp::CameraModel;
  const int size = cam.ndim() == 1 ? static_cast<int>(cam.shape(0)) : -1;
  require(size == CM::kBasic || size == CM::kFull, "camera: expected 13 or 26 parameters");
  return CM::from_params(cam.data(), false, size);
}

gv::pnpl::V3 v3(const double* p) { return {p[0], p[1], p[2]}; }

}  // namespace

GV_BIND(pnpl) {
  m.def(
      "pnpl_ransac",
      [](Arr u, Arr b, Arr X, Arr wp, Arr lh, Arr ln, Arr L3, Arr wl, Arr cam, bool robust, double threshold,
         double confidence, std::int64_t min_iterations, std::int64_t max_iterations, std::uint64_t seed,
         std::uint64_t problem_offset, bool msac, bool local_optimization, int lo_iterations,
         std::int64_t min_inliers, double significance, std::int64_t hypotheses_per_round,
         std::int64_t max_round_elements, int refine_iterations, std::optional<Arr> lines2d, int num_threads) {
        gv::check_shape(u, "points2d", {-1, -1, 2}, "(B, N, 2)");
        const std::int64_t B = std::int64_t(u.shape(0)), N = std::int64_t(u.shape(1));
        gv::check_shape(b, "bearings", {B, N, 3}, "(B, N, 3)");
        gv::check_shape(X, "points3d", {B, N, 3}, "(B, N, 3)");
        gv::check_shape(wp, "weights", {B, N}, "(B, N)");
        gv::check_shape(lh, "image_lines", {B, -1, 3}, "(B, M, 3)");
        const std::int64_t M = std::int64_t(lh.shape(1));
        gv::check_shape(ln, "line_normals", {B, M, 3}, "(B, M, 3)");
        gv::check_shape(L3, "lines3d", {B, M, 2, 3}, "(B, M, 2, 3)");
        gv::check_shape(wl, "line_weights", {B, M}, "(B, M)");
        gv::check_shape(lines2d, "lines2d", {B, M, 2, 2}, "(B, M, 2, 2)");
        require(threshold > 0, "threshold: expected > 0");
        require(min_iterations >= 0 && max_iterations >= 1, "max_iterations: expected >= 1");
        const gv::pnp::CameraModel c = pnpl_camera(cam);
        gv::pnpl::Settings S;
        static_cast<gv::ransac::Options&>(S) = gv::ransac::make_options(
            threshold, confidence, min_iterations, max_iterations, seed, problem_offset, msac, local_optimization,
            lo_iterations, min_inliers, significance, hypotheses_per_round, max_round_elements);
        S.refine_iterations = refine_iterations;
        S.robust = robust;
        S.observed_line_cost = lines2d.has_value();
        const double* pl2 = lines2d ? lines2d->data() : nullptr;
        const std::size_t sB[1] = {std::size_t(B)}, sR[2] = {std::size_t(B), 4}, sT[2] = {std::size_t(B), 3},
                          sI[2] = {std::size_t(B), std::size_t(N + M)};
        auto rot = gv::alloc_array<double>(2, sR);
        auto tr = gv::alloc_array<double>(2, sT);
        auto rmse = gv::alloc_array<double>(1, sB);
        auto score = gv::alloc_array<double>(1, sB);
        auto chance = gv::alloc_array<double>(1, sB);
        auto status = gv::alloc_array<std::int32_t>(1, sB);
        auto hyps = gv::alloc_array<std::int64_t>(1, sB);
        auto nlo = gv::alloc_array<std::int64_t>(1, sB);
        auto iters = gv::alloc_array<std::int64_t>(1, sB);
        auto refined = gv::alloc_array<bool>(1, sB);
        auto inl = gv::alloc_array<std::uint8_t>(2, sI);
        const double *pu = u.data(), *pb = b.data(), *pX = X.data(), *pw = wp.data(), *plh = lh.data(),
                     *pln = ln.data(), *pL = L3.data(), *pwl = wl.data();
        double *o_rot = rot.data(), *o_t = tr.data(), *o_rmse = rmse.data(), *o_score = score.data(),
               *o_ch = chance.data();
        std::int32_t* o_st = status.data();
        std::int64_t *o_h = hyps.data(), *o_lo = nlo.data(), *o_it = iters.data();
        bool* o_ref = refined.data();
        std::uint8_t* o_inl = inl.data();
        auto body = [&](std::int64_t b0, std::int64_t b1) {
          gv::pnpl::PnPLRansac R(c, S);
          for (std::int64_t k = b0; k < b1; ++k) {
            const gv::pnpl::Out o = R.run(pu + 2 * N * k, pb + 3 * N * k, pX + 3 * N * k, pw + N * k, N,
                                          plh + 3 * M * k, pln + 3 * M * k, pL + 6 * M * k, pwl + M * k, M, k,
                                          o_inl + (N + M) * k, pl2 ? pl2 + 4 * M * k : nullptr);
            o_rot[4 * k] = o.model.rot.w; o_rot[4 * k + 1] = o.model.rot.b1;
            o_rot[4 * k + 2] = o.model.rot.b2; o_rot[4 * k + 3] = o.model.rot.b3;
            o_t[3 * k] = o.model.t.x; o_t[3 * k + 1] = o.model.t.y; o_t[3 * k + 2] = o.model.t.z;
            o_rmse[k] = o.rmse; o_score[k] = o.score; o_ch[k] = o.chance_rate; o_st[k] = o.status;
            o_h[k] = o.num_iterations; o_lo[k] = o.num_lo; o_it[k] = o.lm_iterations; o_ref[k] = o.refined;
          }
        };
        if (B * (N + M) >= 2048) {
          nb::gil_scoped_release release;
          gv::parallel_for(B, num_threads, 1, body);
        } else {
          body(0, B);
        }
        return nb::make_tuple(rot, tr, rmse, status, inl, hyps, nlo, iters, score, chance, refined);
      },
      nb::arg("points2d"), nb::arg("bearings"), nb::arg("points3d"), nb::arg("weights"), nb::arg("image_lines"),
      nb::arg("line_normals"), nb::arg("lines3d"), nb::arg("line_weights"), nb::arg("camera"), nb::arg("robust"),
      nb::arg("threshold"), nb::arg("confidence"), nb::arg("min_iterations"), nb::arg("max_iterations"),
      nb::arg("seed"), nb::arg("problem_offset"), nb::arg("msac"), nb::arg("local_optimization"),
      nb::arg("lo_iterations"), nb::arg("min_inliers"), nb::arg("significance"), nb::arg("hypotheses_per_round"),
      nb::arg("max_round_elements"), nb::arg("refine_iterations"), nb::arg("lines2d").none() = nb::none(),
      nb::arg("num_threads") = 0,
      "PnPL RANSAC per problem (pnpl_ransac.h): (rotor (B,4), translation (B,3), rmse, status, inliers "
      "(B, N+M) points then lines, hypotheses, lo steps, lm iterations, score, chance_rate, refined).");

  // The mixed minimal solvers on one sample each (for the parity tests): kind 1 = P2P1L
  // (points rows 0-1, line row 0), 2 = P1P2L (point row 0, lines rows 0-1), 3 = P3L.
  m.def(
      "pnpl_minimal",
      [](int kind, Arr b, Arr X, Arr ln, Arr L3) {
        require(kind >= 1 && kind <= 3, "kind: expected 1 (P2P1L), 2 (P1P2L) or 3 (P3L)");
        const int np = 3 - kind, nl = kind;
        gv::check_shape(b, "bearings", {np, 3}, "(P, 3)");
        gv::check_shape(X, "points3d", {np, 3}, "(P, 3)");
        gv::check_shape(ln, "line_normals", {nl, 3}, "(L, 3)");
        gv::check_shape(L3, "lines3d", {nl, 2, 3}, "(L, 2, 3)");
        gv::pnpl::LineDatum Ls[3];
        for (int j = 0; j < nl; ++j) {
          Ls[j].l = gv::pnpl::unit(v3(ln.data() + 3 * j));
          Ls[j].P = v3(L3.data() + 6 * j);
          Ls[j].Q = v3(L3.data() + 6 * j + 3);
          Ls[j].d = gv::pnpl::unit(Ls[j].Q - Ls[j].P);
          Ls[j].h0 = Ls[j].h1 = Ls[j].h2 = 0.0;
        }
        gv::pnpl::Model out[gv::pnpl::kMaxSolutions];
        int k = 0;
        if (kind == 1) k = gv::pnpl::solve_p2p1l(v3(b.data()), v3(b.data() + 3), v3(X.data()), v3(X.data() + 3), Ls[0], out);
        if (kind == 2) k = gv::pnpl::solve_p1p2l(v3(b.data()), v3(X.data()), Ls[0], Ls[1], out);
        if (kind == 3) k = gv::pnpl::solve_p3l(Ls, out);
        const std::size_t sR[2] = {std::size_t(k), 4}, sT[2] = {std::size_t(k), 3};
        auto rot = gv::alloc_array<double>(2, sR);
        auto tr = gv::alloc_array<double>(2, sT);
        for (int i = 0; i < k; ++i) {
          rot.data()[4 * i] = out[i].rot.w; rot.data()[4 * i + 1] = out[i].rot.b1;
          rot.data()[4 * i + 2] = out[i].rot.b2; rot.data()[4 * i + 3] = out[i].rot.b3;
          tr.data()[3 * i] = out[i].t.x; tr.data()[3 * i + 1] = out[i].t.y; tr.data()[3 * i + 2] = out[i].t.z;
        }
        return nb::make_tuple(rot, tr);
      },
      nb::arg("kind"), nb::arg("bearings"), nb::arg("points3d"), nb::arg("line_normals"), nb::arg("lines3d"),
      "The PnPL mixed minimal solvers on one sample: (rotors (K, 4), translations (K, 3)).");
}
