// Sum of gathered table rows added to a matrix in place, optionally followed by ReLU
// (fsnet.ops.gather_sum_ in fsnet.models.components.gcn3d.PointFeatures.project, the heads' first layers
// at inference):
//   out[r, :] = act(out[r, :] + sum_g table[index[r, g], :])   (act: ReLU or the identity)
// In torch ops that is embedding_bag (a new (R, C) tensor), an add and a ReLU: three passes over the
// (R, C) output, which at the heads' widths (32000 x 1024 at batch 32) cost as much as a third of the layer's
// matmul. Here each row is read and written once, while it is in L1. Rows run in parallel on ATen's pool.

#include "gcn3d_kernels.h"
#include "simd.h"

#include <ATen/Parallel.h>

#include <algorithm>
#include <cstdint>

void gather_sum_(torch::Tensor out, torch::Tensor table, torch::Tensor index, bool relu) {
  TORCH_CHECK(out.dim() == 2 && table.dim() == 2 && out.size(1) == table.size(1),
              "gather_sum_: out (R, C) and table (T, C) expected");
  TORCH_CHECK(index.dim() == 2 && index.size(0) == out.size(0), "gather_sum_: index (R, G) expected");
  TORCH_CHECK(out.scalar_type() == torch::kFloat && table.scalar_type() == torch::kFloat,
              "gather_sum_: float32 out and table expected");
  TORCH_CHECK(index.scalar_type() == torch::kLong, "gather_sum_: int64 index expected");
  TORCH_CHECK(out.is_contiguous() && table.is_contiguous() && index.is_contiguous(),
              "gather_sum_: contiguous tensors expected");
  const int64_t rows = out.size(0), c = out.size(1), g = index.size(1), t = table.size(0);
  float* op = out.data_ptr<float>();
  const float* tp = table.data_ptr<float>();
  const int64_t* ip = index.data_ptr<int64_t>();
  if (g > 0 && rows > 0) {  // the indices are checked once, before any row is written
    const auto [lo, hi] = std::minmax_element(ip, ip + rows * g);
    TORCH_CHECK(*lo >= 0 && *hi < t, "gather_sum_: index out of range [0, ", t, ")");
  }
  at::parallel_for(0, rows, 16, [&](int64_t begin, int64_t end) {
    const vf zero = splat(0.0f);
    for (int64_t r = begin; r < end; ++r) {
      float* o = op + r * c;
      const int64_t* rows_of = ip + r * g;
      int64_t q = 0;
      for (; q + kLanes <= c; q += kLanes) {  // 16 columns at a time, every gathered row added in registers
        vf acc = loadu(o + q);
        for (int64_t j = 0; j < g; ++j) acc += loadu(tp + rows_of[j] * c + q);
        storeu(o + q, relu ? (acc > zero ? acc : zero) : acc);
      }
      for (; q < c; ++q) {
        float acc = o[q];
        for (int64_t j = 0; j < g; ++j) acc += tp[rows_of[j] * c + q];
        o[q] = relu ? std::max(acc, 0.0f) : acc;
      }
    }
  });
}
