// Binding registry: each cpp/bind/*.cpp registers its functions with GV_BIND(name) { ... },
// so adding a kernel family never edits module.cpp. Bindings check shapes and dtypes only;
// numerics live in the headers under cpp/include/gavision/.
#pragma once
#include <nanobind/nanobind.h>
#include <nanobind/ndarray.h>
#include <utility>
#include <vector>

namespace nb = nanobind;

namespace gv {
using BindFn = void (*)(nb::module_&);
std::vector<std::pair<const char*, BindFn>>& bind_registry();
struct BindRegistrar {
  BindRegistrar(const char* name, BindFn fn) { bind_registry().emplace_back(name, fn); }
};

// C-contiguous CPU arrays (the Python layer makes inputs contiguous before the call).
template <class T, class... Shape>
using In = nb::ndarray<const T, nb::c_contig, nb::device::cpu, Shape...>;
template <class T, class... Shape>
using Out = nb::ndarray<nb::numpy, T, nb::c_contig, Shape...>;

// A new numpy array of the given shape owning `data` (allocated with new[]).
template <class T>
Out<T> make_array(T* data, std::initializer_list<std::size_t> shape) {
  nb::capsule owner(data, [](void* p) noexcept { delete[] static_cast<T*>(p); });
  return Out<T>(data, shape, owner);
}

}  // namespace gv

#define GV_BIND(name)                                                         \
  static void gv_bind_##name(::nanobind::module_&);                             \
  static ::gv::BindRegistrar gv_registrar_##name(#name, &gv_bind_##name);     \
  static void gv_bind_##name(::nanobind::module_& m)
