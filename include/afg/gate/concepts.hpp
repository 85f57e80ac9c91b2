// afg/gate/concepts.hpp — what a policy must provide to plug into GateRule (C++20 concepts; the same checks as
// static_asserts under C++17). Every policy declares the State it keeps per stream and sizes it from the GateShape
// (derive from Stateless when it keeps nothing); GateRule stores the States in the stream's GateState and hands each
// policy its own, next to the shared, read-only part (shape, bypass_frame).
//
// \code
//   // frame gate α (UnitAlpha, FixedAlpha, NoveltyGate, FusionGate, AnyFrameGate, ...)
//   struct F { using scalar = T; using State = ...;
//     const char* spec_name() const;                                        // the spec word it prints as
//     RuleNeeds needs() const;
//     State make_state(const GateShape&) const;                         // throws ShapeError on a missing size
//     void check(const GateState<T>&, const State&, const FrameSignals<T>&) const;   // throws; writes nothing
//     T    alpha(const GateState<T>&, const State&, const FrameSignals<T>&) const;   // non-bypass frames only
//     void commit(const GateState<T>&, State&, const FrameSignals<T>&) const;        // every frame, after the update
//     void print(std::string&) const;                                    // canonical spec text
//     // optional: void print_with(std::string&, const std::string* weight, double context_tau) const;
//     //   its text as a fusion member (NoveltyGate: τ relative to the fusion's default, w= among its parameters)
//     // optional: void print_rule(std::string&) const;  its text as a whole rule with β = attention-mean
//     //   (NoveltyGate: afg-img:...); without it the rule reads as print()'s text (fixed:0.3, or(img,pose))
//   };
//   // token gate β (UnitBeta, AttentionMeanGate, TtsaGate)
//   struct B { using scalar = T; using State = ...; static constexpr bool applies_attention;
//     const char* spec_name() const; RuleNeeds needs() const; State make_state(const GateShape&) const;
//     void begin_frame(State&) const;                                    // clears what a frame accumulates
//     void observe(const GateState<T>&, State&, Index l, Index h, MatrixView<const T> q, MatrixView<const T> k) const;
//     void observe_logits(const GateState<T>&, State&, Index l, Index h, MatrixView<const T> logits) const;
//     void check(const GateState<T>&, const State&, MatrixView<const T> S_hat, const FrameSignals<T>&) const;
//     void compute(const GateState<T>&, State&, MatrixView<const T> S_hat, const FrameSignals<T>&, T* out) const;
//     void commit(const GateState<T>&, State&, MatrixView<const T> S_hat, const FrameSignals<T>&) const;
//     void print(std::string&) const;
//     // optional: const char* rule_name() const;  the rule it forms with α ≡ 1 (cut3r, ttt3r, ttsa3r)
//   };
//   // token mask applied at every frame (NoMask, BottomKMask)
//   struct M { using scalar = T; using State = ...; static constexpr bool is_identity;
//     const char* spec_name() const; RuleNeeds needs() const; State make_state(const GateShape&) const;
//     void check(const GateState<T>&, const State&, const FrameSignals<T>&) const;
//     void apply(const GateState<T>&, State&, MatrixView<const T> S_hat, const FrameSignals<T>&, T* G) const;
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

template <class P>
using state_of_t = typename P::State;
template <class P>
using scalar_of_t = typename P::scalar;

/// What every policy has: scalar, State, spec_name(), needs(), make_state(GateShape), print(std::string&).
template <class P, class = void>
struct is_policy : std::false_type {};
template <class P>
struct is_policy<P, std::void_t<scalar_of_t<P>, state_of_t<P>, decltype(std::declval<const P&>().spec_name()),
                                decltype(std::declval<const P&>().needs()),
                                decltype(std::declval<const P&>().print(std::declval<std::string&>()))>>
    : std::is_convertible<decltype(std::declval<const P&>().make_state(std::declval<const GateShape&>())),
                          state_of_t<P>> {};

template <class G, class = void>
struct is_frame_gate : std::false_type {};
template <class G>
struct is_frame_gate<
    G, std::void_t<state_of_t<G>, scalar_of_t<G>,
                   decltype(std::declval<const G&>().check(std::declval<const GateState<scalar_of_t<G>>&>(),
                                                           std::declval<const state_of_t<G>&>(),
                                                           std::declval<const FrameSignals<scalar_of_t<G>>&>())),
                   decltype(std::declval<const G&>().commit(std::declval<const GateState<scalar_of_t<G>>&>(),
                                                            std::declval<state_of_t<G>&>(),
                                                            std::declval<const FrameSignals<scalar_of_t<G>>&>()))>>
    : std::bool_constant<is_policy<G>::value &&
                         std::is_convertible_v<decltype(std::declval<const G&>().alpha(
                                                   std::declval<const GateState<scalar_of_t<G>>&>(),
                                                   std::declval<const state_of_t<G>&>(),
                                                   std::declval<const FrameSignals<scalar_of_t<G>>&>())),
                                               scalar_of_t<G>>> {};

template <class B, class = void>
struct is_token_gate : std::false_type {};
template <class B>
struct is_token_gate<
    B, std::void_t<state_of_t<B>, scalar_of_t<B>, decltype(B::applies_attention),
                   decltype(std::declval<const B&>().begin_frame(std::declval<state_of_t<B>&>())),
                   decltype(std::declval<const B&>().observe(
                       std::declval<const GateState<scalar_of_t<B>>&>(), std::declval<state_of_t<B>&>(), Index(),
                       Index(), std::declval<MatrixView<const scalar_of_t<B>>>(),
                       std::declval<MatrixView<const scalar_of_t<B>>>())),
                   decltype(std::declval<const B&>().compute(
                       std::declval<const GateState<scalar_of_t<B>>&>(), std::declval<state_of_t<B>&>(),
                       std::declval<MatrixView<const scalar_of_t<B>>>(),
                       std::declval<const FrameSignals<scalar_of_t<B>>&>(), std::declval<scalar_of_t<B>*>())),
                   decltype(std::declval<const B&>().commit(
                       std::declval<const GateState<scalar_of_t<B>>&>(), std::declval<state_of_t<B>&>(),
                       std::declval<MatrixView<const scalar_of_t<B>>>(),
                       std::declval<const FrameSignals<scalar_of_t<B>>&>()))>> : is_policy<B> {};

template <class M, class = void>
struct is_token_mask : std::false_type {};
template <class M>
struct is_token_mask<
    M, std::void_t<state_of_t<M>, scalar_of_t<M>, decltype(M::is_identity),
                   decltype(std::declval<const M&>().apply(
                       std::declval<const GateState<scalar_of_t<M>>&>(), std::declval<state_of_t<M>&>(),
                       std::declval<MatrixView<const scalar_of_t<M>>>(),
                       std::declval<const FrameSignals<scalar_of_t<M>>&>(), std::declval<scalar_of_t<M>*>()))>>
    : is_policy<M> {};

template <class G, class = void>
struct has_print_with : std::false_type {};
template <class G>
struct has_print_with<G, std::void_t<decltype(std::declval<const G&>().print_with(
                             std::declval<std::string&>(), std::declval<const std::string*>(), 0.0))>>
    : std::true_type {};
template <class G, class = void>
struct has_print_rule : std::false_type {};
template <class G>
struct has_print_rule<G, std::void_t<decltype(std::declval<const G&>().print_rule(std::declval<std::string&>()))>>
    : std::true_type {};

/// A frame gate's text as a fusion member: its print_with, else print() and `w=` as one more parameter
/// (":w=" after a bare name, ",w=" after parameters or a closing ')').
template <class G>
void print_member_text(std::string& out, const G& g, const std::string* weight, double context_tau) {
  if constexpr (has_print_with<G>::value) {
    g.print_with(out, weight, context_tau);
  } else {
    std::string s;
    g.print(s);
    out += s;
    if (weight) out += (s.find(':') != std::string::npos || (!s.empty() && s.back() == ')') ? ",w=" : ":w=") + *weight;
  }
}

/// A frame gate's text as a whole rule with the attention-mean β: its print_rule, else print().
template <class G>
void print_rule_text(std::string& out, const G& g) {
  if constexpr (has_print_rule<G>::value) g.print_rule(out);
  else g.print(out);
}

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
