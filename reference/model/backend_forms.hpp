// The forms one backend instance makes of weights (a device copy, a 16-bit copy), kept in each weight's PreparedForms
// (model/weights.hpp), so that a form lives no longer than either side:
//
//   form alive  <=>  its weight's views alive  and  its backend not closed
//
//   the weight dies first:   its PreparedForms drops the form, whose memory goes back through the backend's `release`
//                            (bytes() falls by its size);
//   the backend dies first:  close() (the destructor) releases every form still alive; each stays in its weight's
//                            PreparedForms as an empty husk that no backend asks for again: a form's key starts with
//                            its backend's serial number, never reused in the process, so a backend made later at the
//                            same address finds none of them, and the weight dying later releases nothing twice.
//
// Nothing is keyed by a weight's address alone: the key `what` names the form within one weight (a device backend:
// which array, which range, which precision), and a new weight is a new PreparedForms. bytes() is the memory of the
// forms alive. Thread-safe; `release` must not take a lock that is held around get() (a weight may die on any thread).
// tests/reference/test_backend_forms.cpp checks both orders with a host allocator.
#pragma once

#include <atomic>
#include <cstddef>
#include <cstdint>
#include <functional>
#include <memory>
#include <mutex>
#include <stdexcept>
#include <string>
#include <unordered_set>
#include <utility>

#include "model/weights.hpp"

namespace afg::ref {

class BackendForms {
 public:
  using Allocate = std::function<void*(std::size_t bytes)>;  // throws when it cannot
  using Release = std::function<void(void* memory)>;          // must not throw

  BackendForms(Allocate allocate, Release release)
      : state_(std::make_shared<State>(std::move(allocate), std::move(release))),
        prefix_("backend#" + std::to_string(next_serial()) + ":") {}
  ~BackendForms() { close(); }
  BackendForms(const BackendForms&) = delete;
  BackendForms& operator=(const BackendForms&) = delete;

  /// The memory of the form `what` of the weight whose PreparedForms is `forms`: the one this instance made before,
  /// else `bytes` newly allocated and filled by `fill(memory)` (a throwing fill leaves nothing behind).
  /// std::logic_error after close().
  template <class Fill>  // Fill: (void* memory) -> void
  void* get(PreparedForms& forms, const std::string& what, std::size_t bytes, const Fill& fill) {
    const std::shared_ptr<const void> form = forms.get(prefix_ + what, [&] {
      auto f = std::make_shared<Form>(state_, bytes);
      fill(f->memory);
      return std::static_pointer_cast<const void>(std::shared_ptr<const Form>(std::move(f)));
    });
    void* memory = static_cast<const Form*>(form.get())->memory;
    if (memory == nullptr) throw std::logic_error("backend forms: get() after close()");
    return memory;
  }

  /// Bytes of the forms alive.
  std::size_t bytes() const {
    std::lock_guard<std::mutex> lock(state_->mutex);
    return state_->bytes;
  }
  /// Forms alive.
  std::size_t count() const {
    std::lock_guard<std::mutex> lock(state_->mutex);
    return state_->live.size();
  }
  /// Releases every form alive (each becomes a husk in its weight's PreparedForms); get() refuses from then on.
  void close() noexcept {
    std::lock_guard<std::mutex> lock(state_->mutex);
    for (Form* f : state_->live) {
      state_->release(f->memory);
      f->memory = nullptr;
    }
    state_->live.clear();
    state_->bytes = 0;
    state_->open = false;
  }

 private:
  static std::uint64_t next_serial() {
    static std::atomic<std::uint64_t> serial{0};
    return ++serial;
  }
  struct Form;
  // Shared by the instance and its forms: a form released after the instance is gone still finds it.
  struct State {
    State(Allocate a, Release r) : allocate(std::move(a)), release(std::move(r)) {}
    std::mutex mutex;
    Allocate allocate;
    Release release;
    std::unordered_set<Form*> live;
    std::size_t bytes = 0;
    bool open = true;
  };
  struct Form {
    Form(std::shared_ptr<State> s, std::size_t n) : state(std::move(s)), bytes(n) {
      std::lock_guard<std::mutex> lock(state->mutex);
      if (!state->open) throw std::logic_error("backend forms: get() after close()");
      memory = state->allocate(bytes);
      state->live.insert(this);
      state->bytes += bytes;
    }
    ~Form() {
      std::lock_guard<std::mutex> lock(state->mutex);
      if (memory == nullptr) return;  // released by close()
      state->release(memory);
      state->live.erase(this);
      state->bytes -= bytes;
    }
    Form(const Form&) = delete;
    Form& operator=(const Form&) = delete;
    std::shared_ptr<State> state;
    std::size_t bytes;
    void* memory = nullptr;
  };

  std::shared_ptr<State> state_;
  std::string prefix_;
};

}  // namespace afg::ref
