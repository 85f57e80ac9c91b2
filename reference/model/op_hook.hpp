// Watching the backend ops: an OpHook installed on a thread (ScopedOpHook) is told of every public backend op that
// thread calls, on any backend, once the op's arguments are checked (model/backend.hpp):
//
//   op_begin(op)          before the backend runs it
//   op_end(op, flops)     after it returned (an op that throws ends nothing: the exception goes on as it came)
//
//   flops: linear 2·n·in·out · conv2d 2·out·in·kh·kw·ho·wo · conv_transpose2d 2·in·out·kh·kw·h·w ·
//          attention 4·nq·nk·C · attention_mean (2n + m)·C; every other op 0
//
//   stage_begin(stage) / stage_end(stage)   a stage of the forward begins / ends (Stage below; Session::forward:
//                                            encoder, pose_retriever, decoder, heads, gate); the ops between belong to it
//
// Only the outermost op is reported: an op that a backend implements through other public ops counts once. The public
// ops are the only place that reports (model/backend.cpp), so a new op is seen by every hook with no change to one.
// The profiler and the stage timer (model/op_profiler.hpp) are hooks. Without a hook an op pays a thread-local load
// and a branch.
#pragma once

#include <exception>
#include <type_traits>

namespace afg::ref {

class OpHook {
 public:
  virtual ~OpHook() = default;
  virtual void op_begin(const char* op) = 0;
  virtual void op_end(const char* op, double flops) = 0;
  virtual void stage_begin(const char* /*stage*/) {}
  virtual void stage_end(const char* /*stage*/) {}
};

namespace detail {
struct ThreadOpHook {
  OpHook* hook = nullptr;
  bool in_op = false;  // an op of this thread is running: the ops it calls are its own
};
inline thread_local ThreadOpHook thread_op_hook;
}  // namespace detail

/// Installs `hook` on the calling thread for this object's lifetime (the one installed before comes back after).
class ScopedOpHook {
 public:
  explicit ScopedOpHook(OpHook& hook) : previous_(detail::thread_op_hook.hook) { detail::thread_op_hook.hook = &hook; }
  ~ScopedOpHook() { detail::thread_op_hook.hook = previous_; }
  ScopedOpHook(const ScopedOpHook&) = delete;
  ScopedOpHook& operator=(const ScopedOpHook&) = delete;

 private:
  OpHook* previous_;
};

/// A stage of the forward for this object's lifetime, told to the hook installed on the thread when it began (none: a
/// no-op). A stage left by an exception does not end.
class Stage {
 public:
  explicit Stage(const char* name) : hook_(detail::thread_op_hook.hook), name_(name) {
    if (hook_ != nullptr) hook_->stage_begin(name_);
  }
  ~Stage() {
    if (hook_ != nullptr && std::uncaught_exceptions() == exceptions_) hook_->stage_end(name_);
  }
  Stage(const Stage&) = delete;
  Stage& operator=(const Stage&) = delete;

 private:
  OpHook* hook_;
  const char* name_;
  int exceptions_ = std::uncaught_exceptions();
};

namespace detail {
/// run() as the op `op` of `flops` arithmetic, reported to the thread's hook when one is installed and no op is
/// running already.
template <class Run>
decltype(auto) observed_op(const char* op, double flops, Run&& run) {
  ThreadOpHook& t = thread_op_hook;
  if (t.hook == nullptr || t.in_op) return run();
  struct InOp {
    bool& flag;
    explicit InOp(bool& f) : flag(f) { flag = true; }
    ~InOp() { flag = false; }
  } in_op(t.in_op);
  OpHook& hook = *t.hook;
  hook.op_begin(op);
  if constexpr (std::is_void_v<decltype(run())>) {
    run();
    hook.op_end(op, flops);
  } else {
    decltype(auto) result = run();
    hook.op_end(op, flops);
    return result;
  }
}
}  // namespace detail

}  // namespace afg::ref
