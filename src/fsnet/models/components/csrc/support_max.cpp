// Fused CPU kernel of the 3DGC neighbour max (fsnet.models.components.gcn3d.support_max).
//
// For row i (a point of one object), neighbours j = 0..k-1 and support-major columns sc = s*C + c:
//   theta_ijs = <d_ij, kernel[:, sc]>
//   graph conv:   out[i, c] = sum_s max_j ReLU(theta) * feats[nbr_ij, sc]
//   surface conv: out[i, c] = sum_s ReLU(max_j theta)
// One pass over the neighbours keeps a running max of S*C values in L1 instead of materialising the
// (rows, k, S*C) tensor; the column loop is contiguous and vectorises. Training saves the arg-max neighbour
// (uint8) per (row, sc), so the backward pass touches S*C values per row instead of k*S*C.
// Rows are processed in parallel with ATen's intra-op pool (torch.set_num_threads applies).

#include "gcn3d_kernels.h"

#include <ATen/Parallel.h>

#include <algorithm>
#include <cstdint>
#include <vector>

namespace {

template <bool kFeats, bool kArgmax>
void forward_rows(const float* dirs, const float* kernel, const float* feats, const int64_t* nbr, float* out,
                  uint8_t* argmax, int64_t begin, int64_t end, int64_t k, int64_t s, int64_t c) {
  const int64_t sc = s * c;
  const float* k0 = kernel;
  const float* k1 = kernel + sc;
  const float* k2 = kernel + 2 * sc;
  std::vector<float> best(sc), which(kArgmax ? sc : 1);
  float* a = best.data();
  float* w = which.data();
  for (int64_t i = begin; i < end; ++i) {
    const float* d = dirs + i * k * 3;
    const int64_t* nb = nbr + i * k;
    for (int64_t j = 0; j < k; ++j) {
      const float d0 = d[3 * j], d1 = d[3 * j + 1], d2 = d[3 * j + 2];
      const float* f = kFeats ? feats + nb[j] * sc : nullptr;
      const float jf = static_cast<float>(j);
      if (j == 0) {
#pragma omp simd
        for (int64_t q = 0; q < sc; ++q) {
          float t = d0 * k0[q] + d1 * k1[q] + d2 * k2[q];
          if (kFeats) t = std::max(t, 0.0f) * f[q];
          a[q] = t;
          if (kArgmax) w[q] = 0.0f;
        }
      } else {
#pragma omp simd
        for (int64_t q = 0; q < sc; ++q) {
          float t = d0 * k0[q] + d1 * k1[q] + d2 * k2[q];
          if (kFeats) t = std::max(t, 0.0f) * f[q];
          const bool greater = t > a[q];
          a[q] = greater ? t : a[q];
          if (kArgmax) w[q] = greater ? jf : w[q];
        }
      }
    }
    float* o = out + i * c;
    for (int64_t q = 0; q < c; ++q) o[q] = 0.0f;
    for (int64_t si = 0; si < s; ++si) {
      const float* as = a + si * c;
#pragma omp simd
      for (int64_t q = 0; q < c; ++q) o[q] += kFeats ? as[q] : std::max(as[q], 0.0f);
    }
    if (kArgmax) {
      uint8_t* m = argmax + i * sc;
      for (int64_t q = 0; q < sc; ++q) m[q] = static_cast<uint8_t>(w[q]);
    }
  }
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

// Returns (out (R, C), argmax (R, S*C) uint8 or an empty tensor when save_argmax is false).
std::vector<torch::Tensor> support_max_forward(torch::Tensor dirs, torch::Tensor kernel, torch::Tensor feats,
                                               torch::Tensor nbr, int64_t s, bool save_argmax) {
  check_inputs(dirs, kernel, feats, nbr, s);
  const int64_t r = dirs.size(0), k = dirs.size(1), sc = kernel.size(1), c = sc / s;
  const bool has_feats = feats.numel() > 0;
  auto out = torch::empty({r, c}, dirs.options());
  auto argmax = torch::empty({save_argmax ? r : 0, sc}, dirs.options().dtype(torch::kByte));
  const float* dp = dirs.data_ptr<float>();
  const float* kp = kernel.data_ptr<float>();
  const float* fp = has_feats ? feats.data_ptr<float>() : nullptr;
  const int64_t* np = nbr.data_ptr<int64_t>();
  float* op = out.data_ptr<float>();
  uint8_t* ap = save_argmax ? argmax.data_ptr<uint8_t>() : nullptr;
  const int64_t grain = std::max<int64_t>(1, 32768 / std::max<int64_t>(1, k * sc));
  at::parallel_for(0, r, grain, [&](int64_t begin, int64_t end) {
    if (has_feats && save_argmax) forward_rows<true, true>(dp, kp, fp, np, op, ap, begin, end, k, s, c);
    else if (has_feats) forward_rows<true, false>(dp, kp, fp, np, op, ap, begin, end, k, s, c);
    else if (save_argmax) forward_rows<false, true>(dp, kp, fp, np, op, ap, begin, end, k, s, c);
    else forward_rows<false, false>(dp, kp, fp, np, op, ap, begin, end, k, s, c);
  });
  return {out, argmax};
}

// Gradients w.r.t. kernel (3, S*C) and feats (R, S*C; empty without feats). Only the arg-max neighbour of
// each (row, sc) gets gradient, and only where its ReLU is active (a zero maximum carries none). Neighbour
// rows lie in the row's own object, so objects are processed in parallel without write conflicts;
// kernel gradients are summed per thread.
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
