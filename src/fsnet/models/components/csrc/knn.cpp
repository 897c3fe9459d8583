// k nearest neighbours of every point of a batch of clouds, the point itself excluded, nearest first
// (fsnet.models.components.gcn3d.knn), and the nearest reference point of every query point
// (fsnet.models.components.gcn3d.nearest_index, for nearest upsampling). Per point: all squared distances in
// one vectorised pass (exact differences, no |a|^2 + |b|^2 - 2ab cancellation), then one scan: kNN keeps
// the k best in a sorted list, nearest the first minimum; equal distances keep the lower index first.
// Points are processed in parallel on ATen's intra-op pool.

#include "gcn3d_kernels.h"

#include <ATen/Parallel.h>

#include <limits>

namespace {

// d[j] = |cloud_j - (x, y, z)|^2 for the m points of cloud, from exact differences, vectorised.
inline void squared_distances(const float* cloud, int64_t m, float x, float y, float z, float* d) {
#pragma omp simd
  for (int64_t j = 0; j < m; ++j) {
    const float dx = cloud[3 * j] - x, dy = cloud[3 * j + 1] - y, dz = cloud[3 * j + 2] - z;
    d[j] = dx * dx + dy * dy + dz * dz;
  }
}

}  // namespace

torch::Tensor knn_forward(torch::Tensor points, int64_t k) {
  TORCH_CHECK(points.dim() == 3 && points.size(2) == 3, "knn: points must be (B, N, 3)");
  TORCH_CHECK(points.scalar_type() == torch::kFloat && points.is_contiguous(), "knn: contiguous float32 points");
  const int64_t b = points.size(0), n = points.size(1);
  TORCH_CHECK(k >= 1 && k <= n - 1, "knn: expected 1 <= k <= N - 1");
  auto out = torch::empty({b, n, k}, points.options().dtype(torch::kLong));
  const float* p = points.data_ptr<float>();
  int64_t* o = out.data_ptr<int64_t>();
  at::parallel_for(0, b * n, 16, [&](int64_t begin, int64_t end) {
    std::vector<float> dist(n), best(k);
    std::vector<int64_t> which(k);
    for (int64_t r = begin; r < end; ++r) {
      const int64_t i = r % n;
      const float* cloud = p + (r - i) * 3;
      const float x = cloud[3 * i], y = cloud[3 * i + 1], z = cloud[3 * i + 2];
      float* d = dist.data();
      squared_distances(cloud, n, x, y, z, d);
      d[i] = std::numeric_limits<float>::infinity();
      int64_t count = 0;
      for (int64_t j = 0; j < n; ++j) {
        const float dj = d[j];
        if (count == k && !(dj < best[k - 1])) continue;
        int64_t pos = count < k ? count++ : k - 1;
        while (pos > 0 && best[pos - 1] > dj) {
          best[pos] = best[pos - 1];
          which[pos] = which[pos - 1];
          --pos;
        }
        best[pos] = dj;
        which[pos] = j;
      }
      int64_t* row = o + r * k;
      for (int64_t q = 0; q < k; ++q) row[q] = which[q];
    }
  });
  return out;
}

torch::Tensor nearest_forward(torch::Tensor query, torch::Tensor reference) {
  TORCH_CHECK(query.dim() == 3 && query.size(2) == 3, "nearest: query must be (B, N, 3)");
  TORCH_CHECK(reference.dim() == 3 && reference.size(2) == 3 && reference.size(0) == query.size(0),
              "nearest: reference must be (B, M, 3) with the query's B");
  TORCH_CHECK(query.scalar_type() == torch::kFloat && reference.scalar_type() == torch::kFloat &&
                  query.is_contiguous() && reference.is_contiguous(),
              "nearest: contiguous float32 points");
  const int64_t n = query.size(1), m = reference.size(1);
  TORCH_CHECK(m >= 1, "nearest: expected at least one reference point");
  auto out = torch::empty({query.size(0), n}, query.options().dtype(torch::kLong));
  const float* q = query.data_ptr<float>();
  const float* ref = reference.data_ptr<float>();
  int64_t* o = out.data_ptr<int64_t>();
  at::parallel_for(0, query.size(0) * n, 64, [&](int64_t begin, int64_t end) {
    std::vector<float> dist(m);
    for (int64_t r = begin; r < end; ++r) {
      const float* cloud = ref + (r / n) * m * 3;
      const float x = q[3 * r], y = q[3 * r + 1], z = q[3 * r + 2];
      float* d = dist.data();
      squared_distances(cloud, m, x, y, z, d);
      int64_t which = 0;  // the first of equal minima, as torch.argmin
      for (int64_t j = 1; j < m; ++j) {
        if (d[j] < d[which]) which = j;
      }
      o[r] = which;
    }
  });
  return out;
}
