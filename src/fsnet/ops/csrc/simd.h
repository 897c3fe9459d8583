// 16-float vectors of the CPU kernels: GCC/Clang vector extensions, which compile to one zmm register with
// AVX-512, two ymm with AVX2 and four xmm otherwise.
#pragma once

#include <cstdint>

typedef float vf __attribute__((vector_size(64)));
constexpr int64_t kLanes = 16;

typedef float vf_unaligned __attribute__((vector_size(64), aligned(4)));  // for loads and stores anywhere
inline vf loadu(const float* p) { return *reinterpret_cast<const vf_unaligned*>(p); }
inline void storeu(float* p, vf v) { *reinterpret_cast<vf_unaligned*>(p) = v; }
inline vf splat(float x) {  // one broadcast (0 + x would add: it is not x for x = -0)
  return vf{x, x, x, x, x, x, x, x, x, x, x, x, x, x, x, x};
}
