// The oneDNN plans of the CPU backend (a primitive and its layouts per shape: cpu_conv.cpp, cpu_bf16.cpp), each made
// once under a mutex; bounded: beyond max keys the table starts over (plans in use stay alive through their shared_ptr).
#pragma once

#include <cstddef>
#include <map>
#include <memory>
#include <mutex>

namespace afg::ref {

template <class Key, class Plan>
class PlanCache {
 public:
  explicit PlanCache(std::size_t max) : max_(max) {}
  template <class Make>  // Make: () -> std::shared_ptr<const Plan>
  std::shared_ptr<const Plan> get(const Key& key, const Make& make) {
    std::lock_guard<std::mutex> lock(mutex_);
    auto it = plans_.find(key);
    if (it != plans_.end()) return it->second;
    if (plans_.size() >= max_) plans_.clear();
    return plans_.emplace(key, make()).first->second;
  }

 private:
  std::size_t max_;
  std::mutex mutex_;
  std::map<Key, std::shared_ptr<const Plan>> plans_;
};

}  // namespace afg::ref
