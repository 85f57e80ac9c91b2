#include "model/cuda/rope_tables.hpp"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <utility>

#include "model/cuda/check.hpp"

namespace afg::ref {

CudaRopeTables::~CudaRopeTables() {
  for (Table& t : tables_) free_table(t);
}

const CudaRopeTables::Table& CudaRopeTables::get(const std::int64_t* pos, int n, float base, int q) {
  const std::size_t count = std::size_t(n) * 2;
  for (std::size_t i = 0; i < tables_.size(); ++i) {
    const Table& t = tables_[i];
    if (t.base == base && t.q == q && t.pos.size() == count &&
        std::memcmp(t.pos.data(), pos, count * sizeof(std::int64_t)) == 0) {
      std::rotate(tables_.begin() + std::ptrdiff_t(i), tables_.begin() + std::ptrdiff_t(i) + 1, tables_.end());
      return tables_.back();
    }
  }
  if (tables_.size() == kTables) {  // evict the least recently used; queued kernels may still read it
    check_cuda(cudaStreamSynchronize(stream_), "synchronise before a RoPE table is replaced");
    free_table(tables_.front());
    tables_.erase(tables_.begin());
  }
  Table t;
  t.pos.assign(pos, pos + count);
  t.base = base;
  t.q = q;
  std::vector<float> inv(std::size_t(std::max(q, 1)));
  for (int j = 0; j < q; ++j) inv[j] = 1.0f / std::pow(base, static_cast<float>(j) / static_cast<float>(q));
  static_assert(sizeof(long long) == sizeof(std::int64_t), "int64 positions");
  tables_.push_back(std::move(t));
  Table& kept = tables_.back();
  try {
    check_cuda(cudaMalloc(&kept.inv, inv.size() * sizeof(float)), "cudaMalloc (RoPE frequencies)");
    bytes_ += inv.size() * sizeof(float);
    check_cuda(cudaMalloc(&kept.P, std::max<std::size_t>(count, 1) * sizeof(long long)), "cudaMalloc (RoPE positions)");
    bytes_ += count * sizeof(long long);
    // synchronous copies: the host arrays are gone when this returns (once per table, not per call)
    check_cuda(cudaMemcpy(kept.inv, inv.data(), inv.size() * sizeof(float), cudaMemcpyHostToDevice), "upload (RoPE)");
    check_cuda(cudaMemcpy(kept.P, pos, count * sizeof(long long), cudaMemcpyHostToDevice), "upload (RoPE)");
  } catch (...) {  // no half-made table is kept
    free_table(kept);
    tables_.pop_back();
    throw;
  }
  return kept;
}

void CudaRopeTables::free_table(Table& t) {
  if (t.inv) {
    cudaFree(t.inv);
    bytes_ -= std::size_t(std::max(t.q, 1)) * sizeof(float);
  }
  if (t.P) {
    cudaFree(t.P);
    bytes_ -= t.pos.size() * sizeof(long long);
  }
  t.inv = nullptr;
  t.P = nullptr;
}

}  // namespace afg::ref
