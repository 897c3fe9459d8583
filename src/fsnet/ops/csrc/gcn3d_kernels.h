// Declarations of the fused CPU kernels of the 3DGC network (loaded by fsnet.ops.native).
#pragma once

#include <torch/extension.h>

#include <vector>

std::vector<torch::Tensor> support_max_forward(torch::Tensor dirs, torch::Tensor kernel, torch::Tensor feats,
                                               torch::Tensor centre, torch::Tensor nbr, int64_t s,
                                               bool save_argmax, int64_t rows_per_object);

std::vector<torch::Tensor> support_max_backward(torch::Tensor grad_out, torch::Tensor dirs, torch::Tensor kernel,
                                                torch::Tensor feats, torch::Tensor nbr, torch::Tensor argmax,
                                                int64_t s, int64_t rows_per_object, bool need_kernel,
                                                bool need_feats);

torch::Tensor knn_forward(torch::Tensor points, int64_t k);

torch::Tensor nearest_forward(torch::Tensor query, torch::Tensor reference);

void gather_sum_(torch::Tensor out, torch::Tensor table, torch::Tensor index, bool relu);

torch::Tensor randperm_prefix(int64_t m, int64_t n, c10::optional<at::Generator> generator, bool advance);
