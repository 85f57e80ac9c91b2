// afg/afg.hpp — Adaptive Frame Gating: everything but the Eigen adapter (afg/tensor/eigen.hpp) and CUDA
// (afg/update/cuda.cuh).
//
//   S_t = S_{t-1} + G_t ⊙ (Ŝ_t − S_{t-1}),   G_t = u_t · α_t · β_t      (docs/gate-rules.md, docs/gate-api.md)
#pragma once

#include "afg/config.hpp"
#include "afg/tensor/view.hpp"
#include "afg/gate/signals.hpp"
#include "afg/gate/state.hpp"
#include "afg/gate/concepts.hpp"
#include "afg/gate/unit.hpp"
#include "afg/gate/fixed.hpp"
#include "afg/gate/novelty.hpp"
#include "afg/gate/fusion.hpp"
#include "afg/gate/attention_mean.hpp"
#include "afg/gate/bottom_k.hpp"
#include "afg/gate/ttsa.hpp"
#include "afg/gate/rule.hpp"
#include "afg/gate/any_rule.hpp"
#include "afg/gate/grammar.hpp"
#include "afg/gate/registry.hpp"
#include "afg/gate/spec.hpp"
#include "afg/update/element.hpp"
#include "afg/update/cpu.hpp"
#include "afg/update/apply.hpp"
#include "afg/diagnostics/run_stats.hpp"
