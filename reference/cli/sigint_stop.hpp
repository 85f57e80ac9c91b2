// SigintStop: while one is alive, SIGINT sets a flag instead of ending the process, and token() is that flag for the
// runner (runner::RunConfig::stop: no frame starts once it is set). The previous handler comes back when it goes out
// of scope. The CLI owns the signal; the runner library only reads the flag.
#pragma once

#include <atomic>
#include <csignal>

namespace afg::cli {

class SigintStop {
 public:
  SigintStop() {
    flag_.store(false);
    previous_ = std::signal(SIGINT, &SigintStop::on_sigint);
  }
  ~SigintStop() { std::signal(SIGINT, previous_); }
  SigintStop(const SigintStop&) = delete;
  SigintStop& operator=(const SigintStop&) = delete;

  const std::atomic<bool>* token() const noexcept { return &flag_; }

 private:
  static_assert(std::atomic<bool>::is_always_lock_free, "a signal handler may only touch lock-free atomics");
  static void on_sigint(int) { flag_.store(true); }
  static inline std::atomic<bool> flag_{false};  // the one a handler can reach: signals are process-wide
  void (*previous_)(int) = SIG_DFL;
};

}  // namespace afg::cli
