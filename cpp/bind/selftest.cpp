// A trivial kernel that exercises the binding path and the thread pool (used by tests).
#include "gavision/bind.h"
#include "gavision/parallel.h"

GV_BIND(selftest) {
  m.def(
      "_selftest_sum_rows",
      [](gv::In<double, nb::ndim<2>> x, int num_threads) {
        const std::size_t n = x.shape(0), k = x.shape(1);
        double* out = new double[n];
        const double* p = x.data();
        {
          nb::gil_scoped_release release;
          gv::parallel_for(static_cast<std::int64_t>(n), num_threads, 1024,
                           [&](std::int64_t b, std::int64_t e) {
                             for (std::int64_t i = b; i < e; ++i) {
                               double s = 0;
                               for (std::size_t j = 0; j < k; ++j) s += p[i * k + j];
                               out[i] = s;
                             }
                           });
        }
        return gv::make_array(out, {n});
      },
      nb::arg("x"), nb::arg("num_threads") = 0);
}
