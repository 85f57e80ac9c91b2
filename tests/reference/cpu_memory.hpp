// The CPU backend's memory is host memory (model/backend.hpp): the tests of its ops run them on plain host arrays.
#pragma once

#include "model/backend.hpp"

namespace afg::ref {

template <class T>
BackendPtr<T> cpu_mem(T* p) {
  return host_as_backend(cpu_backend(), p);
}

}  // namespace afg::ref
