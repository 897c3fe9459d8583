// Fused CPU kernel of the 3DGC neighbour max (fsnet.ops.support_max).
//
// For row i (a point of one object), neighbours j = 0..k-1 and support-major columns sc = s*C + c:
//   theta_ijs = <d_ij, kernel[:, sc]>
//   graph conv:   out[i, c] = centre[i, c] + sum_s max_j ReLU(theta) * feats[nbr_ij, sc]
//   surface conv: out[i, c] = sum_s ReLU(max_j theta)
// (centre optional: adding the graph conv's centre term here saves the caller a pass over the output.)
// The running max over a row's neighbours is kept in registers, up to 64 columns at a time, instead of
// materialising the (rows, k, S*C) tensor. Work is split into (object, column block) tasks, run in parallel
// on ATen's intra-op pool (torch.set_num_threads applies). Training saves the arg-max neighbour (uint8) per
// (row, sc), so the backward pass touches S*C values per row instead of k*S*C.

#include "gcn3d_kernels.h"
#include "simd.h"

#include <ATen/Parallel.h>

#include <algorithm>
#include <cstdint>
#include <utility>
#include <vector>

namespace {

// Vectors per register block: 3 of support directions and 1 (2 in training) accumulator each, which must fit
// the 32 zmm registers of AVX-512 (16 ymm with AVX2: 2 each).
#ifdef __AVX512F__
constexpr int kWideVectors = 4;
#else
constexpr int kWideVectors = 1;
#endif


// Running max over the k neighbours of row i for NV * 16 columns starting at q0, in registers (acc; the
// arg-max neighbour in arg): the support directions are loaded once per block, not once per neighbour.
// Ties keep the first neighbour.
template <int NV, bool kFeats, bool kArgmax>
__attribute__((always_inline)) inline void block_max(const float* d, const int64_t* nb, int64_t k,
                                                     const float* kernel, const float* feats, int64_t sc,
                                                     int64_t q0, vf (&acc)[NV], vf (&arg)[NV]) {
  vf w0[NV], w1[NV], w2[NV];
  for (int v = 0; v < NV; ++v) {
    w0[v] = loadu(kernel + q0 + v * kLanes);
    w1[v] = loadu(kernel + sc + q0 + v * kLanes);
    w2[v] = loadu(kernel + 2 * sc + q0 + v * kLanes);
  }
  const vf zero = splat(0.0f);
  // theta of neighbour j for the block's vector v (ReLU'd and times the gathered feature for graph convs)
  auto value = [&](int64_t j, const vf& b0, const vf& b1, const vf& b2, int v) {
    vf t = b0 * w0[v] + b1 * w1[v] + b2 * w2[v];
    if (kFeats) t = (t > zero ? t : zero) * loadu(feats + nb[j] * sc + q0 + v * kLanes);
    return t;
  };
  {  // neighbour 0 initialises the accumulators (outside the loop, so they stay in registers)
    const vf b0 = splat(d[0]), b1 = splat(d[1]), b2 = splat(d[2]);
    for (int v = 0; v < NV; ++v) {
      acc[v] = value(0, b0, b1, b2, v);
      if (kArgmax) arg[v] = zero;
    }
  }
  for (int64_t j = 1; j < k; ++j) {
    const vf b0 = splat(d[3 * j]), b1 = splat(d[3 * j + 1]), b2 = splat(d[3 * j + 2]);
    const vf jv = splat(static_cast<float>(j));
    for (int v = 0; v < NV; ++v) {
      const vf t = value(j, b0, b1, b2, v);
      const auto greater = t > acc[v];
      acc[v] = greater ? t : acc[v];
      if (kArgmax) arg[v] = greater ? jv : arg[v];
    }
  }
}

constexpr int64_t kPrefetchRows = 2;

struct Problem {
  const float* dirs;     // (R, k, 3)
  const float* kernel;   // (3, S*C)
  const float* feats;    // (R, S*C) or nullptr (surface conv)
  const float* centre;   // (R, C) added to the output, or nullptr
  const int64_t* nbr;    // (R, k) global rows
  float* out;            // (R, C)
  uint8_t* argmax;       // (R, S*C) or nullptr
  int64_t k, s, c;
};

// out[rows, c0 : c0 + NV*16] = sum_s max_j ..., support after support (in support order). A task reads one
// column block of its object's feature rows per support (1028 x 64 floats, 256 KiB at paper widths). The
// graph convolutions stay bound by these gathers (about 35 GB/s on the 2-core machine), the surface
// convolution, which has none, by arithmetic.
template <int NV, bool kFeats, bool kArgmax>
void column_block(const Problem& p, int64_t row_begin, int64_t row_end, int64_t c0) {
  const int64_t sc = p.s * p.c;
  const vf zero = splat(0.0f);
  for (int64_t si = 0; si < p.s; ++si) {
    const int64_t q0 = si * p.c + c0;
    for (int64_t i = row_begin; i < row_end; ++i) {
      if (kFeats && i + kPrefetchRows < row_end) {
        // The gathered rows miss L1 (the block's rows do not fit it): ask for a later row's in advance.
        const int64_t* next = p.nbr + (i + kPrefetchRows) * p.k;
        for (int64_t j = 0; j < p.k; ++j)
          for (int v = 0; v < NV; ++v) __builtin_prefetch(p.feats + next[j] * sc + q0 + v * kLanes);
      }
      vf acc[NV], arg[NV];
      block_max<NV, kFeats, kArgmax>(p.dirs + i * p.k * 3, p.nbr + i * p.k, p.k, p.kernel, p.feats, sc, q0, acc,
                                     arg);
      float* o = p.out + i * p.c + c0;
      const float* first = p.centre != nullptr ? p.centre + i * p.c + c0 : nullptr;  // what support 0 adds to
      for (int v = 0; v < NV; ++v) {
        const vf x = kFeats ? acc[v] : (acc[v] > zero ? acc[v] : zero);  // surface conv: ReLU after the max
        if (si > 0) storeu(o + v * kLanes, loadu(o + v * kLanes) + x);
        else storeu(o + v * kLanes, first != nullptr ? loadu(first + v * kLanes) + x : x);
      }
      if (kArgmax) {
        float which[NV * kLanes];
        for (int v = 0; v < NV; ++v) storeu(which + v * kLanes, arg[v]);
        uint8_t* m = p.argmax + i * sc + q0;
        for (int64_t l = 0; l < NV * kLanes; ++l) m[l] = static_cast<uint8_t>(which[l]);
      }
    }
  }
}

// The same for the last C % 16 columns, one at a time.
template <bool kFeats, bool kArgmax>
void column_tail(const Problem& p, int64_t row_begin, int64_t row_end, int64_t c0) {
  const int64_t sc = p.s * p.c;
  for (int64_t si = 0; si < p.s; ++si) {
    for (int64_t i = row_begin; i < row_end; ++i) {
      const float* d = p.dirs + i * p.k * 3;
      for (int64_t q = si * p.c + c0; q < (si + 1) * p.c; ++q) {
        float best = 0.0f;
        int64_t which = 0;
        for (int64_t j = 0; j < p.k; ++j) {
          float t = d[3 * j] * p.kernel[q] + d[3 * j + 1] * p.kernel[sc + q] + d[3 * j + 2] * p.kernel[2 * sc + q];
          if (kFeats) t = std::max(t, 0.0f) * p.feats[p.nbr[i * p.k + j] * sc + q];
          if (j == 0 || t > best) best = t, which = j;
        }
        const float x = kFeats ? best : std::max(best, 0.0f);
        const int64_t at = i * p.c + q - si * p.c;
        float& o = p.out[at];
        o = si > 0 ? o + x : (p.centre != nullptr ? p.centre[at] + x : x);
        if (kArgmax) p.argmax[i * sc + q] = static_cast<uint8_t>(which);
      }
    }
  }
}

// Column blocks of [0, C): 64 wide, then 16 wide, then the rest (width 0 stands for the scalar tail).
std::vector<std::pair<int64_t, int>> column_blocks(int64_t c) {
  std::vector<std::pair<int64_t, int>> blocks;
  int64_t c0 = 0;
  for (; c0 + kWideVectors * kLanes <= c; c0 += kWideVectors * kLanes) blocks.emplace_back(c0, kWideVectors);
  for (; c0 + kLanes <= c; c0 += kLanes) blocks.emplace_back(c0, 1);
  if (c0 < c) blocks.emplace_back(c0, 0);
  return blocks;
}

template <bool kFeats, bool kArgmax>
void run_task(const Problem& p, int64_t row_begin, int64_t row_end, std::pair<int64_t, int> block) {
  if (block.second == kWideVectors) column_block<kWideVectors, kFeats, kArgmax>(p, row_begin, row_end, block.first);
  else if (block.second == 1) column_block<1, kFeats, kArgmax>(p, row_begin, row_end, block.first);
  else column_tail<kFeats, kArgmax>(p, row_begin, row_end, block.first);
}

void check_inputs(const torch::Tensor& dirs, const torch::Tensor& kernel, const torch::Tensor& feats,
                  const torch::Tensor& nbr, int64_t s) {
  TORCH_CHECK(dirs.dim() == 3 && dirs.size(2) == 3, "support_max: dirs must be (R, k, 3)");
  TORCH_CHECK(kernel.dim() == 2 && kernel.size(0) == 3 && kernel.size(1) % s == 0,
              "support_max: kernel must be (3, S*C)");
  TORCH_CHECK(nbr.dim() == 2 && nbr.size(0) == dirs.size(0) && nbr.size(1) == dirs.size(1),
              "support_max: neighbors must be (R, k)");
  TORCH_CHECK(dirs.size(1) <= 255, "support_max: at most 255 neighbours");
  TORCH_CHECK(dirs.scalar_type() == torch::kFloat && kernel.scalar_type() == torch::kFloat,
              "support_max: float32 inputs expected");
  TORCH_CHECK(nbr.scalar_type() == torch::kLong, "support_max: int64 neighbours expected");
  TORCH_CHECK(dirs.is_contiguous() && kernel.is_contiguous() && nbr.is_contiguous(),
              "support_max: contiguous inputs expected");
  if (feats.numel() > 0) {
    TORCH_CHECK(feats.dim() == 2 && feats.size(1) == kernel.size(1) && feats.is_contiguous() &&
                    feats.scalar_type() == torch::kFloat,
                "support_max: feats must be contiguous float32 (rows, S*C)");
  }
}

}  // namespace

// Returns (out (R, C), argmax (R, S*C) uint8 or an empty tensor when save_argmax is false). Tasks are
// (object, column block) pairs, run in parallel: each object's neighbours are rows of that object.
std::vector<torch::Tensor> support_max_forward(torch::Tensor dirs, torch::Tensor kernel, torch::Tensor feats,
                                               torch::Tensor centre, torch::Tensor nbr, int64_t s,
                                               bool save_argmax, int64_t rows_per_object) {
  check_inputs(dirs, kernel, feats, nbr, s);
  const int64_t r = dirs.size(0), k = dirs.size(1), sc = kernel.size(1), c = sc / s;
  TORCH_CHECK(rows_per_object >= 1 && r % rows_per_object == 0, "support_max: rows must be whole objects");
  const bool has_feats = feats.numel() > 0;
  if (centre.numel() > 0) {
    TORCH_CHECK(centre.dim() == 2 && centre.size(0) == r && centre.size(1) == c && centre.is_contiguous() &&
                    centre.scalar_type() == torch::kFloat,
                "support_max: centre must be contiguous float32 (R, C)");
  }
  auto out = torch::empty({r, c}, dirs.options());
  auto argmax = torch::empty({save_argmax ? r : 0, sc}, dirs.options().dtype(torch::kByte));
  const Problem p{dirs.data_ptr<float>(),
                  kernel.data_ptr<float>(),
                  has_feats ? feats.data_ptr<float>() : nullptr,
                  centre.numel() > 0 ? centre.data_ptr<float>() : nullptr,
                  nbr.data_ptr<int64_t>(),
                  out.data_ptr<float>(),
                  save_argmax ? argmax.data_ptr<uint8_t>() : nullptr, k, s, c};
  const auto blocks = column_blocks(c);
  const int64_t per_object = static_cast<int64_t>(blocks.size());
  at::parallel_for(0, r / rows_per_object * per_object, 1, [&](int64_t begin, int64_t end) {
    for (int64_t task = begin; task < end; ++task) {
      const int64_t row0 = task / per_object * rows_per_object, row1 = row0 + rows_per_object;
      const auto block = blocks[task % per_object];
      if (has_feats && save_argmax) run_task<true, true>(p, row0, row1, block);
      else if (has_feats) run_task<true, false>(p, row0, row1, block);
      else if (save_argmax) run_task<false, true>(p, row0, row1, block);
      else run_task<false, false>(p, row0, row1, block);
    }
  });
  return {out, argmax};
}

// Gradients w.r.t. kernel (3, S*C) and feats (R, S*C; empty without feats); the centre's is grad_out (taken by
// the caller). Only the arg-max neighbour of each (row, sc) gets gradient, and only where its ReLU is active (a
// zero maximum carries none). Neighbour rows lie in the row's own object, so objects are processed in parallel
// without write conflicts; kernel gradients are summed per thread.
std::vector<torch::Tensor> support_max_backward(torch::Tensor grad_out, torch::Tensor dirs, torch::Tensor kernel,
                                                torch::Tensor feats, torch::Tensor nbr, torch::Tensor argmax,
                                                int64_t s, int64_t rows_per_object, bool need_kernel,
                                                bool need_feats) {
  check_inputs(dirs, kernel, feats, nbr, s);
  grad_out = grad_out.contiguous();
  const int64_t r = dirs.size(0), k = dirs.size(1), sc = kernel.size(1), c = sc / s;
  const bool has_feats = feats.numel() > 0;
  TORCH_CHECK(argmax.size(0) == r && argmax.size(1) == sc, "support_max backward: argmax must be (R, S*C)");
  TORCH_CHECK(r % rows_per_object == 0, "support_max backward: rows must be whole objects");
  const int64_t objects = r / rows_per_object;
  const int threads = at::get_num_threads();
  auto grad_kernel_parts = torch::zeros({need_kernel ? threads : 0, 3, sc}, kernel.options());
  auto grad_feats = torch::zeros({(has_feats && need_feats) ? r : 0, sc}, kernel.options());
  const float* gp = grad_out.data_ptr<float>();
  const float* dp = dirs.data_ptr<float>();
  const float* kp = kernel.data_ptr<float>();
  const float* fp = has_feats ? feats.data_ptr<float>() : nullptr;
  const int64_t* np = nbr.data_ptr<int64_t>();
  const uint8_t* ap = argmax.data_ptr<uint8_t>();
  float* gkp = need_kernel ? grad_kernel_parts.data_ptr<float>() : nullptr;
  float* gfp = (has_feats && need_feats) ? grad_feats.data_ptr<float>() : nullptr;
  at::parallel_for(0, objects, 1, [&](int64_t begin, int64_t end) {
    float* gk = need_kernel ? gkp + at::get_thread_num() * 3 * sc : nullptr;
    for (int64_t i = begin * rows_per_object; i < end * rows_per_object; ++i) {
      const float* d = dp + i * k * 3;
      const uint8_t* m = ap + i * sc;
      const float* g = gp + i * c;
      for (int64_t si = 0; si < s; ++si) {
        for (int64_t ci = 0; ci < c; ++ci) {
          const int64_t q = si * c + ci;
          const int64_t j = m[q];
          const float* dj = d + 3 * j;
          const float t = dj[0] * kp[q] + dj[1] * kp[sc + q] + dj[2] * kp[2 * sc + q];
          if (!(t > 0.0f)) continue;
          float gt = g[ci];  // d out / d theta
          if (has_feats) {
            const int64_t row = np[i * k + j];
            gt *= fp[row * sc + q];
            if (gfp) gfp[row * sc + q] += g[ci] * t;
          }
          if (gk) {
            gk[q] += gt * dj[0];
            gk[sc + q] += gt * dj[1];
            gk[2 * sc + q] += gt * dj[2];
          }
        }
      }
    }
  });
  auto grad_kernel = need_kernel ? grad_kernel_parts.sum(0) : torch::Tensor();
  return {grad_kernel, grad_feats};
}
