// Python module of the 3DGC network's CPU kernels, built by torch.utils.cpp_extension.load.
#include "gcn3d_kernels.h"

PYBIND11_MODULE(TORCH_EXTENSION_NAME, m) {
  m.def("support_max_forward", &support_max_forward, "3DGC neighbour max, forward (CPU)");
  m.def("support_max_backward", &support_max_backward, "3DGC neighbour max, backward (CPU)");
  m.def("knn", &knn_forward, "k nearest neighbours, self excluded, nearest first (CPU)");
  m.def("nearest", &nearest_forward, "index of the nearest reference point of each query point (CPU)");
  m.def("gather_sum_", &gather_sum_, "out += sum of gathered table rows, then optionally ReLU, in place (CPU)");
  m.def("randperm_prefix", &randperm_prefix, "the first n entries of torch.randperm(m, generator) (CPU)");
}
