// Binding registry: each cpp/bind/*.cpp registers its functions with GV_BIND(name) { ... },
// so adding a kernel family never edits module.cpp. Bindings check shapes and dtypes only;
// numerics live in the headers under cpp/include/gavision/.
#pragma once
#include <nanobind/nanobind.h>
#include <nanobind/ndarray.h>
#include <cstdint>
#include <cstdlib>
#include <initializer_list>
#include <optional>
#include <string>
#include <new>
#include <utility>
#include <vector>
#if defined(__linux__)
#include <sys/mman.h>
#endif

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

// Output buffers of n elements for new arrays (alloc_array), allocated as numpy's own
// allocator does: malloc (so glibc reuses a freed block of the same size instead of mapping,
// and zero-filling, fresh pages on every call) and, from 4 MiB, the page-aligned interior
// advised as transparent huge pages (with THP in "madvise" mode a plain 10^6-rotor output
// otherwise takes one page fault per 4 KiB on first write).
template <class T>
T* alloc_buffer(std::size_t n) {
  const std::size_t bytes = (n > 0 ? n : 1) * sizeof(T);
  void* p = std::malloc(bytes);
  if (!p) throw std::bad_alloc();
#if defined(__linux__) && defined(MADV_HUGEPAGE)
  if (bytes >= (std::size_t(1) << 22)) {
    const std::size_t off = (4096 - reinterpret_cast<std::uintptr_t>(p) % 4096) % 4096;
    madvise(static_cast<char*>(p) + off, (bytes - off) / 4096 * 4096, MADV_HUGEPAGE);
  }
#endif
  return static_cast<T*>(p);
}

// A new numpy array of the given shape (its buffer from alloc_buffer).
template <class T>
Out<T> alloc_array(std::size_t ndim, const std::size_t* shape) {
  std::size_t n = 1;
  for (std::size_t k = 0; k < ndim; ++k) n *= shape[k];
  T* data = alloc_buffer<T>(n);
  nb::capsule owner(data, [](void* p) noexcept { std::free(p); });
  return Out<T>(data, ndim, shape, owner);
}

// The one shape check of the bindings: x has exactly dims.size() axes, axis k of length
// dims[k] (a negative entry: any length). has_shape tests; check_shape throws ValueError
// "<name>: expected <what>" (what spells the shape, e.g. "(B, N, 3)"); an absent optional
// argument passes.
template <class A>
inline bool has_shape(const A& x, std::initializer_list<std::int64_t> dims) {
  if (x.ndim() != dims.size()) return false;
  std::size_t k = 0;
  for (std::int64_t d : dims) {
    if (d >= 0 && std::int64_t(x.shape(k)) != d) return false;
    ++k;
  }
  return true;
}
template <class A>
inline void check_shape(const A& x, const char* name, std::initializer_list<std::int64_t> dims, const char* what) {
  if (!has_shape(x, dims)) throw nb::value_error((std::string(name) + ": expected " + what).c_str());
}
template <class A>
inline void check_shape(const std::optional<A>& x, const char* name, std::initializer_list<std::int64_t> dims,
                        const char* what) {
  if (x.has_value()) check_shape(*x, name, dims, what);
}

// nb::try_cast without conversion of each handle into the array after it
// (try_cast_all(h1, a1, h2, a2, ...)): false at the first that does not cast (the
// one-problem bindings then return None and the caller's general path converts or raises).
inline bool try_cast_all() { return true; }
template <class A, class... Rest>
inline bool try_cast_all(nb::handle h, A& a, Rest&... rest) {
  return nb::try_cast(h, a, false) && try_cast_all(rest...);
}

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
