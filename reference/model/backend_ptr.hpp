// BackendPtr<T>: an address in a backend's memory (Backend::allocate, BackendBuffer), typed so that host memory
// cannot pass for it. Host memory on the CPU backend, device memory on the CUDA one: the type says "the backend's",
// and only the backend itself turns it into a raw address (get(), inside its ops).
//
//   p + i            the element i places on (within the same allocation), as for a T*
//   BackendPtr<T> -> BackendPtr<const T>   (never back)
//   BackendPtr<T>::adopt(raw)              a backend's own allocation (Backend::allocate implementations only)
//   host_as_backend(be, raw)               host memory as backend memory on a host-memory backend, and
//   backend_as_host(be, p)                 back (model/backend.hpp; both refused on a device backend: upload /
//                                          download instead)
//
// There is no conversion from T* and none to it, so passing a host vector's data() to an op, or reading backend
// memory on the host without download / host_view, does not compile.
#pragma once

#include <cstddef>
#include <type_traits>

namespace afg::ref {

template <class T>
class BackendPtr {
 public:
  using element_type = T;

  constexpr BackendPtr() noexcept = default;
  constexpr BackendPtr(std::nullptr_t) noexcept {}  // NOLINT(google-explicit-constructor): "no memory"

  /// A read-only pointer to the same backend memory.
  template <class U, class = std::enable_if_t<std::is_same_v<const U, T> && !std::is_const_v<U>>>
  constexpr BackendPtr(BackendPtr<U> other) noexcept : p_(other.get()) {}  // NOLINT(google-explicit-constructor)

  /// The backend's own allocation (what Backend::allocate returns); nothing else should mint a BackendPtr.
  static constexpr BackendPtr adopt(T* raw) noexcept { return BackendPtr(raw); }

  /// The raw address, for the backend's implementation of an op (and the library's views it builds from it).
  constexpr T* get() const noexcept { return p_; }
  constexpr explicit operator bool() const noexcept { return p_ != nullptr; }

  template <class I, class = std::enable_if_t<std::is_integral_v<I>>>
  constexpr BackendPtr operator+(I offset) const noexcept {
    return BackendPtr(p_ + offset);
  }
  template <class I, class = std::enable_if_t<std::is_integral_v<I>>>
  constexpr BackendPtr& operator+=(I offset) noexcept {
    p_ += offset;
    return *this;
  }

  friend constexpr bool operator==(BackendPtr a, BackendPtr b) noexcept { return a.p_ == b.p_; }
  friend constexpr bool operator!=(BackendPtr a, BackendPtr b) noexcept { return a.p_ != b.p_; }

 private:
  constexpr explicit BackendPtr(T* raw) noexcept : p_(raw) {}
  T* p_ = nullptr;
};

}  // namespace afg::ref
