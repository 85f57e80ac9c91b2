// Explicit instantiation of every policy, combinator, rule and view kind for float and double, so that every
// member function compiles (templates are otherwise only checked where used). A compile check: built, not run.
#include <afg/afg.hpp>

#define AFG_INSTANTIATE(T)                                                                                     \
  template class afg::MatrixView<T, afg::Host>;                                                                \
  template class afg::MatrixView<const T, afg::Host>;                                                          \
  template class afg::MatrixView<T, afg::Device>;                                                              \
  template class afg::MatrixView<const T, afg::Device>;                                                        \
  template class afg::VectorView<T, afg::Host>;                                                                \
  template class afg::VectorView<const T, afg::Host>;                                                          \
  template class afg::VectorView<T, afg::Device>;                                                              \
  template class afg::VectorView<const T, afg::Device>;                                                        \
  template struct afg::FrameSignals<T>;                                                                        \
  template class afg::GateState<T>;                                                                            \
  template struct afg::UnitAlpha<T>;                                                                           \
  template struct afg::UnitBeta<T>;                                                                            \
  template class afg::FixedAlpha<T>;                                                                           \
  template class afg::NoveltyGate<T>;                                                                          \
  template struct afg::AttentionMeanGate<T>;                                                                   \
  template struct afg::TtsaGate<T>;                                                                            \
  template struct afg::NoMask<T>;                                                                              \
  template class afg::BottomKMask<T>;                                                                          \
  template class afg::AnyFrameGate<T>;                                                                         \
  template class afg::DynamicFusion<T>;                                                                        \
  template class afg::FusionGate<afg::FusionKind::max, afg::NoveltyGate<T>, afg::NoveltyGate<T>>;              \
  template class afg::FusionGate<afg::FusionKind::product, afg::NoveltyGate<T>, afg::FixedAlpha<T>,            \
                                 afg::UnitAlpha<T>>;                                                           \
  template class afg::FusionGate<afg::FusionKind::weighted, afg::NoveltyGate<T>,                               \
                                 afg::OrGate<afg::NoveltyGate<T>, afg::FixedAlpha<T>>>;                        \
  template class afg::GateRule<afg::UnitAlpha<T>, afg::UnitBeta<T>>;                                           \
  template class afg::GateRule<afg::UnitAlpha<T>, afg::AttentionMeanGate<T>>;                                  \
  template class afg::GateRule<afg::NoveltyGate<T>, afg::AttentionMeanGate<T>>;                                \
  template class afg::GateRule<afg::FixedAlpha<T>, afg::AttentionMeanGate<T>>;                                 \
  template class afg::GateRule<afg::NoveltyGate<T>, afg::UnitBeta<T>>;                                         \
  template class afg::GateRule<afg::DynamicFusion<T>, afg::AttentionMeanGate<T>>;                              \
  template class afg::GateRule<afg::AnyFrameGate<T>, afg::TtsaGate<T>, afg::BottomKMask<T>>;                   \
  template class afg::GateRule<afg::AndGate<afg::NoveltyGate<T>, afg::NoveltyGate<T>>, afg::UnitBeta<T>>;      \
  template class afg::GateRule<afg::UnitAlpha<T>, afg::TtsaGate<T>>;                                           \
  template class afg::GateRule<afg::UnitAlpha<T>, afg::UnitBeta<T>, afg::BottomKMask<T>>;                      \
  template class afg::GateRule<afg::UnitAlpha<T>, afg::AttentionMeanGate<T>, afg::BottomKMask<T>>;             \
  template class afg::AnyRule<T>;                                                                              \
  template afg::UpdateNorms afg::CpuExecutor::operator()<T>(afg::MatrixView<T>, afg::MatrixView<const T>,      \
                                                           const T*) const;                                    \
  template afg::UpdateNorms afg::apply_gated_update<T>(afg::MatrixView<T>, afg::MatrixView<const T>,           \
                                                      afg::VectorView<const T>, const afg::CpuExecutor&);      \
  template void afg::RunStatistics::add<T>(const afg::FrameReport&, afg::VectorView<const T>);

AFG_INSTANTIATE(float)
AFG_INSTANTIATE(double)

// the policy traits (concepts under C++20) accept every policy and reject what is not one
static_assert(afg::is_frame_gate_v<afg::NoveltyGate<float>>);
static_assert(afg::is_frame_gate_v<afg::DynamicFusion<double>>);
static_assert(afg::is_frame_gate_v<afg::AnyFrameGate<double>>);
static_assert(afg::is_frame_gate_v<afg::OrGate<afg::FixedAlpha<float>, afg::UnitAlpha<float>>>);
static_assert(!afg::is_frame_gate_v<afg::AttentionMeanGate<float>>);
static_assert(afg::is_token_gate_v<afg::TtsaGate<double>>);
static_assert(!afg::is_token_gate_v<afg::NoveltyGate<float>>);
static_assert(afg::is_token_mask_v<afg::BottomKMask<float>>);
static_assert(!afg::is_token_mask_v<afg::UnitBeta<float>>);
#if AFG_HAS_CONCEPTS
static_assert(afg::FrameGate<afg::FixedAlpha<float>> && afg::TokenGate<afg::UnitBeta<double>> &&
              afg::TokenMask<afg::NoMask<float>>);
#endif

