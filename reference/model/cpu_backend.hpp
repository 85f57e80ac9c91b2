// The CPU backend's choices (model/cpu_backend.cpp): how it convolves (model/cpu_conv.hpp) and in which precision.
// model/backend.hpp declares the default instances, cpu_backend() and cpu_bf16_backend().
#pragma once

#include "model/backend.hpp"
#include "model/cpu_conv.hpp"

namespace afg::ref {

// The CPU backend with convolutions by the given method (ModelError where the build lacks it).
const Backend& cpu_backend(ConvMethod conv);
// The CPU backend's precision: fp32; bf16 (weights bound as bf16, every Linear, Conv and ConvTranspose and
// attention's two products Q·Kᵀ and P·V bf16 x bf16 with fp32 sums, everything else fp32); bf16_fp32_attention (bf16
// but attention's products fp32: a measured alternative, docs/performance.md). ModelError with cpu_bf16_missing()'s
// line (model/cpu_bf16.hpp) where a bf16 precision cannot run on this CPU or build.
enum class CpuPrecision { fp32, bf16, bf16_fp32_attention };
const char* to_string(CpuPrecision p);
const Backend& cpu_backend(ConvMethod conv, CpuPrecision precision);
// cpu_bf16_backend() (model/backend.hpp) is cpu_backend(default_conv_method(), CpuPrecision::bf16).

}  // namespace afg::ref
