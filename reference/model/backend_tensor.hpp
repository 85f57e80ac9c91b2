// Tensors of a backend's memory with their shapes in the type: what every op of model/backend.hpp takes, so an op
// knows what it was given and says so when it does not fit.
//
//   BackendMatrix<T>  a token matrix [rows, cols], row-major, row stride ld: element (i, j) at data + i·ld + j
//                     (a fused projection's part is a column range of it: qkv.middle_cols(C, C) is k)
//   BackendMaps<T>    channel maps [channels, height, width], contiguous: element (c, y, x) at data + (c·h + y)·w + x;
//                     planes() is the same memory as the matrix [channels, h·w]
//
// Invariants, checked on construction (ModelError naming what was expected and what came): non-negative extents,
// ld >= cols, a non-null pointer unless empty. T may be const (read-only); a tensor of T converts to one of const T,
// never back. Memory space: BackendPtr's (model/backend_ptr.hpp), so host memory cannot pass for a tensor either;
// a backend's implementation turns one into the library's view of its own space with library_view<Space>().
#pragma once

#include <cstddef>
#include <initializer_list>
#include <string>
#include <type_traits>

#include "afg/tensor/view.hpp"
#include "model/backend_ptr.hpp"
#include "model/error.hpp"

namespace afg::ref {

namespace detail {
// "[a, b, c]" (appended piece by piece: g++ 12 warns falsely on "[" + std::to_string(...))
inline std::string bracketed(std::initializer_list<int> extents) {
  std::string out = "[";
  for (int e : extents) {
    if (out.size() > 1) out += ", ";
    out += std::to_string(e);
  }
  out += ']';
  return out;
}
[[noreturn]] inline void tensor_error(const char* what, const std::string& got) {
  throw ModelError(std::string("backend tensor: expected ") + what + ", got " + got);
}
// The checks' failure paths, out of line: a tensor that is made right costs its compares only.
[[noreturn, gnu::cold, gnu::noinline]] inline void matrix_error(int rows, int cols, int ld) {
  const std::string shape = bracketed({rows, cols});
  if (rows < 0 || cols < 0) tensor_error("non-negative extents", shape);
  if (ld < cols) tensor_error("ld >= cols", shape + " with ld " + std::to_string(ld));
  tensor_error("memory for a non-empty matrix", "a null pointer for " + shape);
}
[[noreturn, gnu::cold, gnu::noinline]] inline void maps_error(int channels, int height, int width) {
  const std::string shape = bracketed({channels, height, width});
  if (channels < 0 || height < 0 || width < 0) tensor_error("non-negative extents", shape);
  tensor_error("memory for non-empty maps", "a null pointer for " + shape);
}
[[noreturn, gnu::cold, gnu::noinline]] inline void range_error(const char* what, int first, int count, int extent) {
  std::string got = bracketed({first, first + count});
  got.back() = ')';
  tensor_error(what, got + " of " + std::to_string(extent));
}
}  // namespace detail

template <class T>
class BackendMatrix {
 public:
  BackendMatrix() = default;
  BackendMatrix(BackendPtr<T> data, int rows, int cols, int ld) : data_(data), rows_(rows), cols_(cols), ld_(ld) {
    if (rows < 0 || cols < 0 || ld < cols || (!data && rows != 0 && cols != 0))
      detail::matrix_error(rows, cols, ld);
  }
  BackendMatrix(BackendPtr<T> data, int rows, int cols) : BackendMatrix(data, rows, cols, cols) {}

  /// A read-only view of the same memory.
  template <class U, class = std::enable_if_t<std::is_same_v<const U, T> && !std::is_const_v<U>>>
  BackendMatrix(const BackendMatrix<U>& o)  // NOLINT(google-explicit-constructor)
      : data_(o.data()), rows_(o.rows()), cols_(o.cols()), ld_(o.ld()) {}

  BackendPtr<T> data() const { return data_; }
  int rows() const { return rows_; }
  int cols() const { return cols_; }
  int ld() const { return ld_; }
  bool contiguous() const { return ld_ == cols_ || rows_ <= 1; }
  std::size_t size() const { return static_cast<std::size_t>(rows_) * static_cast<std::size_t>(cols_); }
  /// Floats from the first element to one past the last (the last row is not padded to ld).
  std::size_t span() const {
    return rows_ > 0 ? static_cast<std::size_t>(rows_ - 1) * ld_ + static_cast<std::size_t>(cols_) : 0;
  }
  BackendPtr<T> row(int i) const { return data_ + static_cast<std::size_t>(i) * ld_; }
  /// "[rows, cols]", for messages.
  std::string shape() const { return detail::bracketed({rows_, cols_}); }

  /// Rows [first, first + count) and columns [first, first + count), same row stride.
  BackendMatrix middle_rows(int first, int count) const {
    if (first < 0 || count < 0 || first + count > rows_)
      detail::range_error("a row range inside the matrix", first, count, rows_);
    return BackendMatrix(row(first), count, cols_, ld_);
  }
  BackendMatrix middle_cols(int first, int count) const {
    if (first < 0 || count < 0 || first + count > cols_)
      detail::range_error("a column range inside the matrix", first, count, cols_);
    return BackendMatrix(data_ + first, rows_, count, ld_);
  }

 private:
  BackendPtr<T> data_;
  int rows_ = 0, cols_ = 0, ld_ = 0;
};

template <class T>
class BackendMaps {
 public:
  BackendMaps() = default;
  BackendMaps(BackendPtr<T> data, int channels, int height, int width) : height_(height), width_(width) {
    if (channels < 0 || height < 0 || width < 0 || (!data && channels != 0 && height != 0 && width != 0))
      detail::maps_error(channels, height, width);
    planes_ = BackendMatrix<T>(data, channels, height * width);
  }
  template <class U, class = std::enable_if_t<std::is_same_v<const U, T> && !std::is_const_v<U>>>
  BackendMaps(const BackendMaps<U>& o)  // NOLINT(google-explicit-constructor)
      : planes_(o.planes()), height_(o.height()), width_(o.width()) {}

  /// The maps as the matrix of their planes, [c, h·w] contiguous (e.g. what a transpose of tokens [h·w, c] writes).
  const BackendMatrix<T>& planes() const { return planes_; }
  BackendPtr<T> data() const { return planes_.data(); }
  int channels() const { return planes_.rows(); }
  int height() const { return height_; }
  int width() const { return width_; }
  std::size_t size() const { return planes_.size(); }
  /// "[c, h, w]", for messages.
  std::string shape() const { return detail::bracketed({channels(), height_, width_}); }

 private:
  BackendMatrix<T> planes_;
  int height_ = 0, width_ = 0;
};

/// The library's view of a matrix (afg/tensor/view.hpp), in the space the backend's memory is: Host on the CPU
/// backend, Device on the CUDA one. For a backend's implementation of an op.
template <class Space, class T>
afg::MatrixView<T, Space> library_view(const BackendMatrix<T>& m) {
  return afg::MatrixView<T, Space>(m.data().get(), m.rows(), m.cols(), m.ld());
}

}  // namespace afg::ref
