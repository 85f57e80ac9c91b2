// afg/tensor/view.hpp — non-owning, trivially copyable, row-major strided views tagged with a memory space.
//
//   MatrixView<T, Space>:  element (i, j) lives at data[i * row_stride + j],  0 <= i < rows, 0 <= j < cols,
//                          invariant: rows, cols >= 0, row_stride >= cols (rows > 1), data != nullptr unless empty.
//   VectorView<T, Space>:  element i lives at data[i * stride],  0 <= i < size, stride >= 1.
//
// T may be const-qualified (a read-only view); a view of T converts to a view of const T in the same space.
// Host and Device are distinct types: a host view never converts to a device view or back, so a host pointer
// cannot reach a kernel. Scalars: float and double (any arithmetic type compiles).
#pragma once

#include <type_traits>

#include "afg/config.hpp"

namespace afg {

/// Memory-space tags.
struct Host {
  static constexpr const char* name = "host";
};
struct Device {
  static constexpr const char* name = "device";
};

template <class T, class Space = Host>
class MatrixView {
 public:
  using value_type = std::remove_cv_t<T>;
  using element_type = T;
  using space = Space;

  constexpr MatrixView() noexcept = default;
  AFG_HOST_DEVICE constexpr MatrixView(T* data, Index rows, Index cols, Index row_stride) noexcept
      : data_(data), rows_(rows), cols_(cols), row_stride_(row_stride) {}
  AFG_HOST_DEVICE constexpr MatrixView(T* data, Index rows, Index cols) noexcept
      : MatrixView(data, rows, cols, cols) {}

  /// Read-only view of the same memory (same space only).
  template <class U, class = std::enable_if_t<std::is_same_v<const U, T> && !std::is_const_v<U>>>
  AFG_HOST_DEVICE constexpr MatrixView(const MatrixView<U, Space>& other) noexcept
      : MatrixView(other.data(), other.rows(), other.cols(), other.row_stride()) {}

  AFG_HOST_DEVICE constexpr T* data() const noexcept { return data_; }
  AFG_HOST_DEVICE constexpr Index rows() const noexcept { return rows_; }
  AFG_HOST_DEVICE constexpr Index cols() const noexcept { return cols_; }
  AFG_HOST_DEVICE constexpr Index row_stride() const noexcept { return row_stride_; }
  AFG_HOST_DEVICE constexpr Index size() const noexcept { return rows_ * cols_; }
  AFG_HOST_DEVICE constexpr bool empty() const noexcept { return rows_ == 0 || cols_ == 0 || data_ == nullptr; }
  AFG_HOST_DEVICE constexpr bool contiguous() const noexcept { return row_stride_ == cols_ || rows_ <= 1; }

  AFG_HOST_DEVICE constexpr T* row(Index i) const noexcept { return data_ + i * row_stride_; }
  AFG_HOST_DEVICE constexpr T& operator()(Index i, Index j) const noexcept { return data_[i * row_stride_ + j]; }

  /// Rows [first, first + count).
  AFG_HOST_DEVICE constexpr MatrixView middle_rows(Index first, Index count) const noexcept {
    return MatrixView(data_ + first * row_stride_, count, cols_, row_stride_);
  }
  /// Columns [first, first + count) (e.g. one head of a fused [N x H*dh] projection).
  AFG_HOST_DEVICE constexpr MatrixView middle_cols(Index first, Index count) const noexcept {
    return MatrixView(data_ + first, rows_, count, row_stride_);
  }

 private:
  T* data_ = nullptr;
  Index rows_ = 0;
  Index cols_ = 0;
  Index row_stride_ = 0;
};

template <class T, class Space = Host>
class VectorView {
 public:
  using value_type = std::remove_cv_t<T>;
  using element_type = T;
  using space = Space;

  constexpr VectorView() noexcept = default;
  AFG_HOST_DEVICE constexpr VectorView(T* data, Index size, Index stride = 1) noexcept
      : data_(data), size_(size), stride_(stride) {}

  template <class U, class = std::enable_if_t<std::is_same_v<const U, T> && !std::is_const_v<U>>>
  AFG_HOST_DEVICE constexpr VectorView(const VectorView<U, Space>& other) noexcept
      : VectorView(other.data(), other.size(), other.stride()) {}

  AFG_HOST_DEVICE constexpr T* data() const noexcept { return data_; }
  AFG_HOST_DEVICE constexpr Index size() const noexcept { return size_; }
  AFG_HOST_DEVICE constexpr Index stride() const noexcept { return stride_; }
  AFG_HOST_DEVICE constexpr bool empty() const noexcept { return size_ == 0 || data_ == nullptr; }
  AFG_HOST_DEVICE constexpr T& operator[](Index i) const noexcept { return data_[i * stride_]; }
  AFG_HOST_DEVICE constexpr T& operator()(Index i) const noexcept { return data_[i * stride_]; }

 private:
  T* data_ = nullptr;
  Index size_ = 0;
  Index stride_ = 1;
};

static_assert(std::is_trivially_copyable_v<MatrixView<float>>, "views must be trivially copyable");
static_assert(std::is_trivially_copyable_v<VectorView<const double, Device>>, "views must be trivially copyable");
static_assert(!std::is_convertible_v<MatrixView<float, Host>, MatrixView<float, Device>>,
              "a host view must not convert to a device view");
static_assert(!std::is_convertible_v<MatrixView<const float>, MatrixView<float>>, "const must not be dropped");

namespace detail {
template <class Space, class T>
MatrixView<T, Space> checked_matrix(T* data, Index rows, Index cols, Index row_stride) {
  require_shape(rows >= 0 && cols >= 0, "matrix view", "non-negative extents",
                cat(rows, " x ", cols));
  require_shape(rows <= 1 || row_stride >= cols, "matrix view", cat("row_stride >= cols = ", cols),
                cat("row_stride = ", row_stride));
  require_shape(data != nullptr || rows * cols == 0, "matrix view", "a non-null pointer for a non-empty view",
                "nullptr");
  return MatrixView<T, Space>(data, rows, cols, row_stride);
}
template <class Space, class T>
VectorView<T, Space> checked_vector(T* data, Index size, Index stride) {
  require_shape(size >= 0, "vector view", "a non-negative size", cat(size));
  require_shape(stride >= 1, "vector view", "stride >= 1", cat(stride));
  require_shape(data != nullptr || size == 0, "vector view", "a non-null pointer for a non-empty view", "nullptr");
  return VectorView<T, Space>(data, size, stride);
}
}  // namespace detail

/// Host matrix view over a raw row-major buffer (checked; throws ShapeError).
template <class T>
MatrixView<T, Host> host_matrix(T* data, Index rows, Index cols, Index row_stride) {
  return detail::checked_matrix<Host>(data, rows, cols, row_stride);
}
template <class T>
MatrixView<T, Host> host_matrix(T* data, Index rows, Index cols) {
  return detail::checked_matrix<Host>(data, rows, cols, cols);
}
/// Host vector view over a raw buffer.
template <class T>
VectorView<T, Host> host_vector(T* data, Index size, Index stride = 1) {
  return detail::checked_vector<Host>(data, size, stride);
}
/// Device views: the pointer must be device memory (e.g. from cudaMalloc); afg never dereferences it on the host.
template <class T>
MatrixView<T, Device> device_matrix(T* data, Index rows, Index cols, Index row_stride) {
  return detail::checked_matrix<Device>(data, rows, cols, row_stride);
}
template <class T>
MatrixView<T, Device> device_matrix(T* data, Index rows, Index cols) {
  return detail::checked_matrix<Device>(data, rows, cols, cols);
}
template <class T>
VectorView<T, Device> device_vector(T* data, Index size, Index stride = 1) {
  return detail::checked_vector<Device>(data, size, stride);
}

/// Row i of a matrix view as a vector view.
template <class T, class Space>
AFG_HOST_DEVICE constexpr VectorView<T, Space> row_of(const MatrixView<T, Space>& m, Index i) noexcept {
  return VectorView<T, Space>(m.row(i), m.cols(), 1);
}

}  // namespace afg
