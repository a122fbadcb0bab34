// The cost of the one collective data-parallel PPO adds: an in-place MPI_Allreduce (mean) of the
// flat gradient buffer per minibatch. Run under mpirun:
//   mpirun -np 2 build/bench/dist/bench_allreduce [--sizes 81610,165877] [--reps 200]
// Prints one JSON object: per size, the median and p90 time per allreduce in microseconds and the
// algorithm bandwidth (bytes of the buffer / time).
#include <algorithm>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <string>
#include <vector>

#include "train/dist/comm.h"

using namespace matgat;

namespace {

std::vector<size_t> parse_sizes(const char* s) {
  std::vector<size_t> out;
  for (const char* p = s; *p;) {
    out.push_back(std::strtoull(p, nullptr, 10));
    p = std::strchr(p, ',');
    if (!p) break;
    ++p;
  }
  return out;
}

}  // namespace

int main(int argc, char** argv) {
  // Gradient sizes: MAT on 3m (MAT obs, 81,610 trained parameters, mat-facts.md §4), MAT on
  // 27m_vs_30m (165,877), and 1M / 4M floats for larger models.
  std::vector<size_t> sizes = {81610, 165877, 1u << 20, 4u << 20};
  int reps = 200;
  for (int i = 1; i + 1 < argc; i += 2) {
    if (!std::strcmp(argv[i], "--sizes")) sizes = parse_sizes(argv[i + 1]);
    else if (!std::strcmp(argv[i], "--reps")) reps = std::atoi(argv[i + 1]);
  }
  Communicator& c = Communicator::world();
  std::string json = "{\"ranks\": " + std::to_string(c.size()) + ", \"results\": [";
  for (size_t si = 0; si < sizes.size(); ++si) {
    std::vector<float> g(sizes[si], 1.0f);
    for (int w = 0; w < 10; ++w) c.allreduce_mean(g.data(), g.size());  // warm-up
    std::vector<double> us(static_cast<size_t>(reps));
    for (int r = 0; r < reps; ++r) {
      c.barrier();
      const auto t0 = std::chrono::steady_clock::now();
      c.allreduce_mean(g.data(), g.size());
      us[static_cast<size_t>(r)] = std::chrono::duration<double, std::micro>(std::chrono::steady_clock::now() - t0).count();
    }
    std::sort(us.begin(), us.end());
    const double med = us[us.size() / 2], p90 = us[us.size() * 9 / 10];
    char buf[256];
    std::snprintf(buf, sizeof buf, "%s{\"floats\": %zu, \"median_us\": %.1f, \"p90_us\": %.1f, \"algbw_gbs\": %.2f}",
                  si ? ", " : "", sizes[si], med, p90, sizes[si] * 4.0 / med * 1e-3);
    json += buf;
  }
  json += "]}";
  if (c.is_root()) std::printf("%s\n", json.c_str());
  return 0;
}
