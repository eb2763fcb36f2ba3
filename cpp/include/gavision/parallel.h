// Opt-in batch parallelism on std::thread (never OpenMP: on a busy 2-core machine
// OpenMP pools made small batches 10-40x slower). Callers pass the number of threads;
// batches below `min_items_per_thread * 2` items always run on the calling thread.
#pragma once
#include <algorithm>
#include <cstdint>
#include <exception>
#include <thread>
#include <vector>

namespace gv {

// Process-wide default, set by gavision.set_num_threads (1 = no threads).
int& default_num_threads();

// Runs f(begin, end) over [0, n) split into contiguous chunks, one per thread.
template <class F>
void parallel_for(std::int64_t n, int num_threads, std::int64_t min_items_per_thread, F&& f) {
  if (num_threads <= 0) num_threads = default_num_threads();
  std::int64_t max_useful = min_items_per_thread > 0 ? n / min_items_per_thread : n;
  int t = static_cast<int>(std::max<std::int64_t>(1, std::min<std::int64_t>(num_threads, max_useful)));
  if (t <= 1 || n <= 1) {
    f(std::int64_t(0), n);
    return;
  }
  std::vector<std::thread> pool;
  std::vector<std::exception_ptr> errors(t);
  pool.reserve(t - 1);
  const std::int64_t chunk = (n + t - 1) / t;
  for (int k = 1; k < t; ++k) {
    std::int64_t b = k * chunk, e = std::min(n, b + chunk);
    if (b >= e) break;
    pool.emplace_back([&, k, b, e] {
      try { f(b, e); } catch (...) { errors[k] = std::current_exception(); }
    });
  }
  try { f(std::int64_t(0), std::min(n, chunk)); } catch (...) { errors[0] = std::current_exception(); }
  for (auto& th : pool) th.join();
  for (auto& ex : errors) if (ex) std::rethrow_exception(ex);
}

}  // namespace gv
