// The CPU backend's memory is host memory (model/backend.hpp): the tests of its ops run them on plain host arrays.
#pragma once

#include "model/backend.hpp"

namespace afg::ref {

template <class T>
BackendPtr<T> cpu_mem(T* p) {
  return host_as_backend(cpu_backend(), p);
}
/// Host arrays as the ops' tensors: a token matrix [rows, cols] (row stride ld), channel maps [c, h, w].
template <class T>
BackendMatrix<T> cpu_matrix(T* p, int rows, int cols, int ld) {
  return BackendMatrix<T>(cpu_mem(p), rows, cols, ld);
}
template <class T>
BackendMatrix<T> cpu_matrix(T* p, int rows, int cols) {
  return BackendMatrix<T>(cpu_mem(p), rows, cols);
}
template <class T>
BackendMaps<T> cpu_maps(T* p, int channels, int height, int width) {
  return BackendMaps<T>(cpu_mem(p), channels, height, width);
}

}  // namespace afg::ref
