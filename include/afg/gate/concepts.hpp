// afg/gate/concepts.hpp — what a policy must provide to plug into GateRule (C++20 concepts; the same checks as
// static_asserts under C++17).
//
// \code
//   // frame gate α (UnitAlpha, FixedAlpha, NoveltyGate, FusionGate, AnyFrameGate, ...)
//   struct F { using scalar = T;
//     RuleNeeds needs() const;
//     void check(const GateState<T>&, const FrameSignals<T>&) const;     // throws; writes nothing
//     T    alpha(const GateState<T>&, const FrameSignals<T>&) const;     // non-bypass frames only
//     void commit(GateState<T>&, const FrameSignals<T>&) const;          // every frame, after the update
//     void print(std::string&) const; };                                 // canonical spec text
//   // token gate β (UnitBeta, AttentionMeanGate, TtsaGate)
//   struct B { using scalar = T; static constexpr bool applies_attention;
//     RuleNeeds needs() const;
//     void observe(GateState<T>&, Index l, Index h, MatrixView<const T> q, MatrixView<const T> k) const;
//     void observe_logits(GateState<T>&, Index l, Index h, MatrixView<const T> logits) const;
//     void check(const GateState<T>&, MatrixView<const T> S_hat, const FrameSignals<T>&) const;
//     void compute(GateState<T>&, MatrixView<const T> S_hat, const FrameSignals<T>&, T* out) const;  // [N]
//     void commit(GateState<T>&, MatrixView<const T> S_hat, const FrameSignals<T>&) const;
//     void print(std::string&) const; };
//   // token mask applied at every frame (NoMask, BottomKMask)
//   struct M { using scalar = T; static constexpr bool is_identity;
//     RuleNeeds needs() const; void check(const GateState<T>&, const FrameSignals<T>&) const;
//     void apply(GateState<T>&, MatrixView<const T> S_hat, const FrameSignals<T>&, T* G) const;
//     void print(std::string&) const; };
// \endcode
#pragma once

#include <string>
#include <type_traits>
#include <utility>

#include "afg/gate/state.hpp"

#if AFG_HAS_CONCEPTS
#include <concepts>
#endif

namespace afg {
namespace detail {

template <class G, class = void>
struct is_frame_gate : std::false_type {};
template <class G>
struct is_frame_gate<
    G, std::void_t<typename G::scalar,
                   decltype(std::declval<const G&>().needs()),
                   decltype(std::declval<const G&>().check(std::declval<const GateState<typename G::scalar>&>(),
                                                           std::declval<const FrameSignals<typename G::scalar>&>())),
                   decltype(std::declval<const G&>().commit(std::declval<GateState<typename G::scalar>&>(),
                                                            std::declval<const FrameSignals<typename G::scalar>&>())),
                   decltype(std::declval<const G&>().print(std::declval<std::string&>()))>>
    : std::is_convertible<decltype(std::declval<const G&>().alpha(
                              std::declval<const GateState<typename G::scalar>&>(),
                              std::declval<const FrameSignals<typename G::scalar>&>())),
                          typename G::scalar> {};

template <class B, class = void>
struct is_token_gate : std::false_type {};
template <class B>
struct is_token_gate<
    B, std::void_t<typename B::scalar, decltype(B::applies_attention), decltype(std::declval<const B&>().needs()),
                   decltype(std::declval<const B&>().observe(
                       std::declval<GateState<typename B::scalar>&>(), Index(), Index(),
                       std::declval<MatrixView<const typename B::scalar>>(),
                       std::declval<MatrixView<const typename B::scalar>>())),
                   decltype(std::declval<const B&>().compute(
                       std::declval<GateState<typename B::scalar>&>(),
                       std::declval<MatrixView<const typename B::scalar>>(),
                       std::declval<const FrameSignals<typename B::scalar>&>(),
                       std::declval<typename B::scalar*>())),
                   decltype(std::declval<const B&>().commit(
                       std::declval<GateState<typename B::scalar>&>(),
                       std::declval<MatrixView<const typename B::scalar>>(),
                       std::declval<const FrameSignals<typename B::scalar>&>()))>> : std::true_type {};

template <class M, class = void>
struct is_token_mask : std::false_type {};
template <class M>
struct is_token_mask<
    M, std::void_t<typename M::scalar, decltype(M::is_identity),
                   decltype(std::declval<const M&>().apply(std::declval<GateState<typename M::scalar>&>(),
                                                           std::declval<MatrixView<const typename M::scalar>>(),
                                                           std::declval<const FrameSignals<typename M::scalar>&>(),
                                                           std::declval<typename M::scalar*>()))>>
    : std::true_type {};

}  // namespace detail

template <class G>
inline constexpr bool is_frame_gate_v = detail::is_frame_gate<G>::value;
template <class B>
inline constexpr bool is_token_gate_v = detail::is_token_gate<B>::value;
template <class M>
inline constexpr bool is_token_mask_v = detail::is_token_mask<M>::value;

#if AFG_HAS_CONCEPTS
template <class G>
concept FrameGate = is_frame_gate_v<G>;
template <class B>
concept TokenGate = is_token_gate_v<B>;
template <class M>
concept TokenMask = is_token_mask_v<M>;
#endif

}  // namespace afg
