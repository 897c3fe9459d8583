// k nearest neighbours of every point of a batch of clouds, the point itself excluded, nearest first
// (fsnet.ops.knn), and the nearest reference point of every query point
// (fsnet.ops.nearest_index, for nearest upsampling). Per point: all squared distances in
// one vectorised pass over the cloud's coordinates stored as x, y, z rows (exact differences, no
// |a|^2 + |b|^2 - 2ab cancellation). Then kNN keeps the k best in a sorted list, looking only at the
// distances below a bound of the k-th best found beforehand, 16 at a time; nearest takes the first minimum.
// Equal distances keep the lower index first. Points are processed in parallel on ATen's intra-op pool.

#include "gcn3d_kernels.h"

#include <ATen/Parallel.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <limits>
#include <vector>

#ifdef __AVX512F__
#include <immintrin.h>
#endif

namespace {

constexpr int64_t kBlock = 16;

// d[j] = |cloud_j - (x, y, z)|^2 for the m points of a cloud given as coordinate rows xs, ys, zs.
inline void squared_distances(const float* xs, const float* ys, const float* zs, int64_t m, float x, float y,
                              float z, float* d) {
#pragma omp simd
  for (int64_t j = 0; j < m; ++j) {
    const float dx = xs[j] - x, dy = ys[j] - y, dz = zs[j] - z;
    d[j] = dx * dx + dy * dy + dz * dz;
  }
}

// Bit l set where d[l] <= bound, l = 0..15.
inline uint32_t at_most(const float* d, float bound) {
#ifdef __AVX512F__
  return _mm512_cmp_ps_mask(_mm512_loadu_ps(d), _mm512_set1_ps(bound), _CMP_LE_OQ);
#else
  uint32_t mask = 0;
  for (int64_t l = 0; l < kBlock; ++l) mask |= static_cast<uint32_t>(d[l] <= bound) << l;
  return mask;
#endif
}

// min(d[0 .. 16 * blocks)), blocks >= 1.
inline float min_of_blocks(const float* d, int64_t blocks) {
#ifdef __AVX512F__
  __m512 m = _mm512_loadu_ps(d);
  for (int64_t b = 1; b < blocks; ++b) m = _mm512_min_ps(m, _mm512_loadu_ps(d + b * kBlock));
  return _mm512_reduce_min_ps(m);
#else
  float m = d[0];
  for (int64_t j = 1; j < blocks * kBlock; ++j) m = std::min(m, d[j]);
  return m;
#endif
}

// (B, 3, N) coordinate rows of (B, N, 3) points: contiguous loads in the distance pass.
torch::Tensor coordinate_rows(const torch::Tensor& points) { return points.transpose(1, 2).contiguous(); }

// Sorted insertion of (dist, index) into the first `count` entries of best / which (at most k kept).
inline void insert(float dist, int64_t index, int64_t k, int64_t& count, float* best, int64_t* which) {
  int64_t pos = count < k ? count++ : k - 1;
  while (pos > 0 && best[pos - 1] > dist) {
    best[pos] = best[pos - 1];
    which[pos] = which[pos - 1];
    --pos;
  }
  best[pos] = dist;
  which[pos] = index;
}

}  // namespace

torch::Tensor knn_forward(torch::Tensor points, int64_t k) {
  TORCH_CHECK(points.dim() == 3 && points.size(2) == 3, "knn: points must be (B, N, 3)");
  TORCH_CHECK(points.scalar_type() == torch::kFloat && points.is_contiguous(), "knn: contiguous float32 points");
  const int64_t b = points.size(0), n = points.size(1);
  TORCH_CHECK(k >= 1 && k <= n - 1, "knn: expected 1 <= k <= N - 1");
  auto out = torch::empty({b, n, k}, points.options().dtype(torch::kLong));
  const auto rows = coordinate_rows(points);
  const float* p = rows.data_ptr<float>();
  int64_t* o = out.data_ptr<int64_t>();
  at::parallel_for(0, b * n, 16, [&](int64_t begin, int64_t end) {
    std::vector<float> dist(n), best(k);
    std::vector<int64_t> which(k);
    for (int64_t r = begin; r < end; ++r) {
      const int64_t i = r % n;
      const float* xs = p + (r - i) * 3;  // this cloud's x row; y and z rows follow
      const float *ys = xs + n, *zs = xs + 2 * n;
      float* d = dist.data();
      squared_distances(xs, ys, zs, n, xs[i], ys[i], zs[i], d);
      d[i] = std::numeric_limits<float>::infinity();
      // An upper bound of the k-th smallest distance before the scan, without sorting: split the points
      // into k groups of whole 16-point blocks; the largest of the k group minima bounds it (k different
      // points are at most that far). The scan then inserts only the points below it instead of every
      // point that improves on the running k-th best (each a mispredicted branch).
      float bound = std::numeric_limits<float>::infinity();
      const int64_t blocks = n / kBlock;
      if (blocks >= k) {
        bound = -std::numeric_limits<float>::infinity();
        for (int64_t g = 0; g < k; ++g) {
          const int64_t first = g * blocks / k, last = (g + 1) * blocks / k;
          bound = std::max(bound, min_of_blocks(d + first * kBlock, last - first));
        }
      }
      int64_t count = 0;
      auto consider = [&](int64_t j) {
        const float dj = d[j];
        if (!(dj <= bound) || (count == k && !(dj < best[k - 1]))) return;
        insert(dj, j, k, count, best.data(), which.data());
      };
      int64_t j0 = 0;
      if (std::isinf(bound)) {
        for (; j0 < n; ++j0) consider(j0);
      } else {
        for (; j0 + kBlock <= n; j0 += kBlock) {
          for (uint32_t mask = at_most(d + j0, bound); mask; mask &= mask - 1) consider(j0 + __builtin_ctz(mask));
        }
        for (; j0 < n; ++j0) consider(j0);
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
  const auto rows = coordinate_rows(reference);
  const float* ref = rows.data_ptr<float>();
  int64_t* o = out.data_ptr<int64_t>();
  at::parallel_for(0, query.size(0) * n, 64, [&](int64_t begin, int64_t end) {
    std::vector<float> dist(m);
    for (int64_t r = begin; r < end; ++r) {
      const float* xs = ref + (r / n) * m * 3;
      float* d = dist.data();
      squared_distances(xs, xs + m, xs + 2 * m, m, q[3 * r], q[3 * r + 1], q[3 * r + 2], d);
      // The minimum first (vectorised), then the first index holding it (as torch.argmin): a running
      // arg-min would chain every comparison on the previous one.
      const int64_t blocks = m / kBlock;
      float low = blocks ? min_of_blocks(d, blocks) : d[0];
      for (int64_t j = blocks * kBlock; j < m; ++j) low = std::min(low, d[j]);
      int64_t which = 0;
      while (d[which] != low) ++which;
      o[r] = which;
    }
  });
  return out;
}
