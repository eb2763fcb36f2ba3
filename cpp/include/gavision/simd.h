// Four-double vectors (GCC / Clang vector extensions) for scoring loops whose selects GCC's
// if-conversion does not vectorise: one 256-bit AVX register with -march=x86-64-v3, two SSE2
// registers on the x86-64 baseline. Lane-wise IEEE arithmetic (no fast-math): a lane computes
// what the scalar expression computes, FMA contraction aside as in scalar code. `m ? a : b`
// with a mask m (a comparison of vectors: -1 true, 0 false) selects lane-wise. No function
// takes or returns a vector by value (the ABI differs between the two builds, and GCC warns).
#pragma once
#include <cstdint>
#include <cstring>

namespace gv {
namespace simd {

typedef double v4d __attribute__((vector_size(32)));
typedef std::int64_t v4m __attribute__((vector_size(32)));  // lane masks

inline void load(v4d& v, const double* p) { std::memcpy(&v, p, sizeof v); }

}  // namespace simd
}  // namespace gv
