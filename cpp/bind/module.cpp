// The extension module: runs every registered binding family, plus build introspection
// and the process-wide thread setting.
#include <algorithm>
#include <cstring>
#include <string>

#include "gavision/bind.h"
#include "gavision/parallel.h"

namespace gv {
std::vector<std::pair<const char*, BindFn>>& bind_registry() {
  static std::vector<std::pair<const char*, BindFn>> r;
  return r;
}
int& default_num_threads() {
  static int n = 1;
  return n;
}
}  // namespace gv

#ifndef GV_MODULE_NAME
#error "GV_MODULE_NAME must be defined by the build"
#endif
#define GV_STR2(x) #x
#define GV_STR(x) GV_STR2(x)

NB_MODULE(GV_MODULE_NAME, m) {
  namespace nb = nanobind;
  m.doc() = "gavision's compiled CPU kernels (internal; use the gavision API)";
  m.attr("build_name") = GV_STR(GV_MODULE_NAME);
#if defined(__AVX2__) && defined(__FMA__)
  m.attr("uses_avx2_fma") = true;
#else
  m.attr("uses_avx2_fma") = false;
#endif
  m.def("cpu_supports_avx2_fma", []() {
#if defined(__x86_64__) && (defined(__GNUC__) || defined(__clang__))
    __builtin_cpu_init();
    return bool(__builtin_cpu_supports("avx2") && __builtin_cpu_supports("fma") &&
                __builtin_cpu_supports("bmi2"));
#else
    return false;
#endif
  });
  m.def("set_num_threads", [](int n) {
    if (n < 1) throw nb::value_error("num_threads must be >= 1");
    gv::default_num_threads() = n;
  });
  m.def("get_num_threads", []() { return gv::default_num_threads(); });
  auto& reg = gv::bind_registry();
  std::sort(reg.begin(), reg.end(),
            [](const auto& a, const auto& b) { return std::strcmp(a.first, b.first) < 0; });
  for (auto& [name, fn] : reg) fn(m);
}
