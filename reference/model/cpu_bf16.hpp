// The CPU backend's bfloat16 GEMM (bf16 weights, model/weights.hpp WeightFormat::bf16):
//
//   C (= or +=) op(A) · op(B) (+ bias on every row)     op(A) [m, k], op(B) [k, n] bfloat16 bits, C [m, n] and bias [n]
//                                                         fp32; row-major with leading dimensions, transposes as sgemm
//
// every product of two bf16 values is exact in fp32 and the sums are fp32 (oneDNN's matmul primitive: brgemm with
// vdpbf16ps on AVX512_BF16, tiles on AMX). The operands are plain row-major: oneDNN's blocked weight layout measured
// no faster at the model's shapes (768 x {768, 2304, 3072, 1024} x {768, 1024, 4096}, one thread, Zen 5: plain 0.9-1.1x
// blocked), and a plain W lets a Linear use a block of its rows (LinearW::rows) and a patch-embedding Conv be a Linear.
// On OpenMP's threads (one inside a parallel region); scratchpads per thread (several sessions may run at once).
//
// A Linear's weight W [out, in] can also be kept in oneDNN's blocked layout for B = Wᵀ (BA16a64b2a: blocks of 64
// outputs, each holding every input as 16 pairs of inputs by 64 outputs), made once as the model binds its weights
// (model/weights.cpp, LinearW::w_bf16_blocked). At 2 threads the matmul primitive then skips its per-call copy of B
// into that layout: 1.10-1.24x the plain rate at CUT3R-512's shapes with the weights out of cache (Zen 5,
// bench/model BM_Gemm/bf16 against BM_Gemm/bf16_rowmajor). Only where out % 64 == 0 and in % 32 == 0, so the layout
// has no padding: rows [first, first + count) of W start at element first · in, as in row-major order.
#pragma once

#include <cstddef>
#include <cstdint>
#include <string>

#include "model/cpu_gemm.hpp"

namespace afg::ref {

/// "" where this build and this CPU run bf16 GEMMs with bf16 arithmetic (oneDNN's ISA, as capped by
/// ONEDNN_MAX_CPU_ISA, at least avx512_core_bf16); else one line naming what is missing.
std::string cpu_bf16_missing();

/// Throws std::logic_error where the build has no oneDNN.
void gemm_bf16(GemmShape s, const std::uint16_t* A, std::ptrdiff_t lda, bool a_transposed, const std::uint16_t* B,
               std::ptrdiff_t ldb, bool b_transposed, const float* bias, float* C, std::ptrdiff_t ldc, bool accumulate);

/// oneDNN's kernel for this product on this CPU, e.g. "brg:avx512_core_bf16" ("" without oneDNN).
std::string gemm_bf16_kernel(GemmShape s);

/// Whether W [out, in] can take the blocked layout (out % 64 == 0, in % 32 == 0, the build has oneDNN).
bool bf16_blockable(int out, int in);
/// W [out, in] bf16 bits, row-major, into the blocked layout (out · in elements); throws std::invalid_argument where
/// !bf16_blockable(out, in).
void bf16_block_weights(const std::uint16_t* w, int out, int in, std::uint16_t* blocked);
/// The inverse: the blocked layout back to W [out, in] row-major.
void bf16_unblock_weights(const std::uint16_t* blocked, int out, int in, std::uint16_t* w);
/// C [m, out] (=, +=) A [m, in] · Wᵀ + bias, W in the blocked layout; A bf16 bits with row stride lda.
void gemm_bf16_blocked(int m, const std::uint16_t* A, std::ptrdiff_t lda, const std::uint16_t* W_blocked, int out,
                       int in, const float* bias, float* C, std::ptrdiff_t ldc, bool accumulate);
/// oneDNN's kernel for that product at m rows (dense operands, as the product runs them), e.g. "brg:avx512_core_bf16".
std::string gemm_bf16_blocked_kernel(int m, int out, int in);

}  // namespace afg::ref
