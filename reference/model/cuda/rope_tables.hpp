// reference/model/cuda/rope_tables.hpp — a CUDA backend's RoPE tables, keyed by content: the frequencies
// inv_j = 1 / base^(j/q), j < q, and one host position array [n, 2]. A sequence uses a few position arrays (the
// encoder's patches, the decoder's tokens), the same every frame: each is uploaded once, and a rope2d call costs a host
// compare of its positions instead of two host-to-device copies. At most kTables are kept, the least recently used
// evicted (after the stream is idle: queued kernels may still read it). Nothing is keyed by an address.
#pragma once

#include <cuda_runtime.h>

#include <cstddef>
#include <cstdint>
#include <vector>

namespace afg::ref {

class CudaRopeTables {
 public:
  struct Table {
    std::vector<std::int64_t> pos;  // the host positions it holds, [n, 2]
    float base = 0;
    int q = 0;
    float* inv = nullptr;  // device [max(q, 1)]
    long long* P = nullptr;  // device [n, 2]
  };
  static constexpr std::size_t kTables = 8;

  explicit CudaRopeTables(cudaStream_t stream) : stream_(stream) {}
  ~CudaRopeTables();
  CudaRopeTables(const CudaRopeTables&) = delete;
  CudaRopeTables& operator=(const CudaRopeTables&) = delete;

  /// The table of positions pos [n, 2] (host), base and q: the kept one with this content, else a new one.
  const Table& get(const std::int64_t* pos, int n, float base, int q);
  /// Device bytes held.
  std::size_t bytes() const { return bytes_; }

 private:
  void free_table(Table& t);
  cudaStream_t stream_;
  std::vector<Table> tables_;  // the most recently used last
  std::size_t bytes_ = 0;
};

}  // namespace afg::ref
