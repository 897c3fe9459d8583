// The first n entries of torch.randperm(m) on the CPU (fsnet.ops.randperm_prefix), for drawing a point
// sample of n from m >> n candidates. torch's CPU randperm (m below 2^32 / 20) is a Fisher-Yates shuffle that
// swaps position i with i + random() % (m - i) for i = 0 .. m - 2; position i is final after step i. So the
// first n steps give the same prefix, and the later steps only draw (their swaps cannot reach the prefix): the
// result and the generator's state afterwards equal randperm's, without the m - n swaps over a cold array.
// With advance false the later draws are skipped too (for a generator the caller discards afterwards).

#include "gcn3d_kernels.h"

#include <ATen/CPUGeneratorImpl.h>

#include <algorithm>
#include <limits>
#include <mutex>
#include <numeric>
#include <vector>

torch::Tensor randperm_prefix(int64_t m, int64_t n, c10::optional<at::Generator> generator, bool advance) {
  TORCH_CHECK(0 <= n && n <= m, "randperm_prefix: expected 0 <= n <= m, got m = ", m, ", n = ", n);
  TORCH_CHECK(m < static_cast<int64_t>(std::numeric_limits<uint32_t>::max() / 20),
              "randperm_prefix: m = ", m, " is beyond torch's 32-bit shuffle");
  auto* gen = at::get_generator_or_default<at::CPUGeneratorImpl>(generator, at::detail::getDefaultCPUGenerator());
  auto out = torch::empty({n}, torch::kInt64);
  int64_t* prefix = out.data_ptr<int64_t>();
  std::vector<int64_t> perm(static_cast<size_t>(m));
  std::iota(perm.begin(), perm.end(), int64_t{0});
  std::lock_guard<std::mutex> lock(gen->mutex_);
  const int64_t steps = advance ? m - 1 : std::min(n, m - 1);
  for (int64_t i = 0; i < steps; ++i) {
    const int64_t z = static_cast<int64_t>(gen->random()) % (m - i);
    if (i < n) {
      std::swap(perm[i], perm[i + z]);
      prefix[i] = perm[i];
    }
  }
  if (n == m && m > 0) {
    prefix[m - 1] = perm[m - 1];
  }
  return out;
}
