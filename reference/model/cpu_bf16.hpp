// The CPU backend's bfloat16 GEMM (bf16 weights, model/weights.hpp WeightFormat::bf16):
//
//   C (= or +=) op(A) · op(B) (+ bias on every row)     op(A) [m, k], op(B) [k, n] bfloat16 bits, C [m, n] and bias [n]
//                                                         fp32; row-major with leading dimensions, transposes as sgemm
//
// every product of two bf16 values is exact in fp32 and the sums are fp32 (oneDNN's matmul primitive: brgemm with
// vdpbf16ps on AVX512_BF16, tiles on AMX). On OpenMP's threads (one inside a parallel region); scratchpads per thread
// (several sessions may run at once).
//
// Operands are row-major, except a Linear's weight W [out, in] where its shape fits oneDNN's blocked layout for
// B = Wᵀ (BA16a64b2a: blocks of kBf16BlockOut outputs, each holding every input as 16 pairs of inputs by 64 outputs)
// with no padding: out % kBf16BlockOut == 0, in % kBf16BlockIn == 0. It is made once as the model binds its weights
// (model/weights.cpp, LinearW::w_bf16_blocked); without it the primitive copies B into that layout on every call.
// 1.07-1.27x the row-major rate at CUT3R-512's Linear shapes on 2 threads, 1.04x on one (Zen 5,
// bench/results/zen5/gemm-bf16.md). With no padding, rows [first, first + count) of W start at element first · in,
// as in row-major order, so a Linear can still use a block of its rows (LinearW::rows) at multiples of kBf16BlockOut.
// Other weights (convolutions, a patch embedding read as a Linear) stay row-major.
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

/// The blocked layout's blocks of outputs and of inputs (BA16a64b2a).
inline constexpr int kBf16BlockOut = 64, kBf16BlockIn = 32;
/// Whether W [out, in] can take the blocked layout (out % kBf16BlockOut == 0, in % kBf16BlockIn == 0, the build has
/// oneDNN).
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
