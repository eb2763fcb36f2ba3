// Binding of the minimal unknown-focal solver (p4pf.h): shapes and dtypes only.
#include <nanobind/stl/tuple.h>

#include <cstdint>

#include "gavision/bind.h"
#include "gavision/p4pf.h"

namespace {
using gv::In;
}  // namespace

GV_BIND(p4pf) {
  m.def(
      "p4pf_solve",
      [](In<double> x, In<double> X, bool best) {
        gv::check_shape(x, "points2d", {-1, 4, 2}, "(B, 4, 2)");
        const std::size_t B = x.shape(0);
        gv::check_shape(X, "points3d", {std::int64_t(B), 4, 3}, "(B, 4, 3)");
        const std::size_t S = best ? 1 : gv::p4pf::kMaxSolutions;
        const std::size_t sR[4] = {B, S, 3, 3}, st[3] = {B, S, 3}, sf[2] = {B, S};
        auto R = gv::alloc_array<double>(4, sR);
        auto t = gv::alloc_array<double>(3, st);
        auto f = gv::alloc_array<double>(2, sf);
        auto asp = gv::alloc_array<double>(2, sf);
        auto ok = gv::alloc_array<bool>(2, sf);
        {
          nb::gil_scoped_release release;
          for (std::size_t b = 0; b < B; ++b) {
            const double* xp[4];
            const double* Xp[4];
            for (int k = 0; k < 4; ++k) {
              xp[k] = x.data() + 8 * b + 2 * k;
              Xp[k] = X.data() + 12 * b + 3 * k;
            }
            gv::p4pf::Solution sol[gv::p4pf::kMaxSolutions];
            int n = 0;
            if (best) {
              n = gv::p4pf::best(xp, Xp, sol[0]) ? 1 : 0;
            } else {
              n = gv::p4pf::solve(xp, Xp, sol);
            }
            for (std::size_t c = 0; c < S; ++c) {
              const bool v = int(c) < n;
              double* pR = R.data() + (b * S + c) * 9;
              double* pt = t.data() + (b * S + c) * 3;
              for (int k = 0; k < 9; ++k) pR[k] = v ? sol[c].R.m[k] : (k % 4 == 0 ? 1.0 : 0.0);
              pt[0] = v ? sol[c].t.x : 0.0;
              pt[1] = v ? sol[c].t.y : 0.0;
              pt[2] = v ? sol[c].t.z : 0.0;
              f.data()[b * S + c] = v ? sol[c].f : 0.0;
              asp.data()[b * S + c] = v ? sol[c].aspect : INFINITY;
              ok.data()[b * S + c] = v;
            }
          }
        }
        return nb::make_tuple(R, t, f, asp, ok);
      },
      nb::arg("points2d"), nb::arg("points3d"), nb::arg("best"),
      "P4Pf on B problems (p4pf.h): points2d (B, 4, 2) pixels minus the principal point, "
      "points3d (B, 4, 3); (R (B, S, 3, 3), t (B, S, 3), f (B, S), aspect (B, S), valid (B, S)), "
      "S = 8 (every real solution, in root order) or 1 (best: least aspect error below 1, "
      "points in front).");
}
