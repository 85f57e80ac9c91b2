// afg/tensor/eigen.hpp — the Eigen adapter, the only place where afg meets Eigen.
//
//   as_matrix(x) -> MatrixView<T, Host>   for a dense Eigen expression with direct access and inner stride 1:
//                   Matrix, Map, Ref, Block of a row-major matrix; any compile-time vector (row or column).
//   as_vector(x) -> VectorView<T, Host>   for a compile-time vector (any inner stride) or a 1-row/1-col matrix.
// The view is const when x is const or read-only (Map<const ...>, Ref<const ...>). No copy is ever made.
// A column-major matrix with more than one column at compile time is rejected by a static_assert: afg views are
// row-major; use Eigen::Matrix<T, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor> (or map the transpose).
#pragma once

#include <Eigen/Core>
#include <type_traits>

#include "afg/tensor/view.hpp"

namespace afg {
namespace detail {
template <class X>
using EigenPlain = std::remove_cv_t<std::remove_reference_t<X>>;

template <class X>
constexpr bool is_eigen_dense_v = std::is_base_of_v<Eigen::DenseBase<EigenPlain<X>>, EigenPlain<X>>;

template <class X>
constexpr bool is_eigen_vector_v = EigenPlain<X>::IsVectorAtCompileTime;

template <class X>
using EigenDataPtr = decltype(std::declval<X&>().data());
}  // namespace detail

/// A row-major host matrix view of an Eigen dense object (see the header comment for what is accepted).
template <class X>
auto as_matrix(X&& x) {
  using E = detail::EigenPlain<X>;
  static_assert(detail::is_eigen_dense_v<X>, "afg::as_matrix: expected an Eigen dense object");
  static_assert(bool(E::Flags & Eigen::DirectAccessBit),
                "afg::as_matrix: expected an Eigen object with direct memory access (Matrix, Map, Ref, Block), "
                "not an expression");
  static_assert(bool(E::IsRowMajor) || E::ColsAtCompileTime == 1 || E::RowsAtCompileTime == 1,
                "afg::as_matrix: afg views are row-major; a column-major Eigen matrix can only be viewed when it is "
                "a vector at compile time. Use Eigen::Matrix<T, Rows, Cols, Eigen::RowMajor>");
  using P = detail::EigenDataPtr<X>;
  using T = std::remove_pointer_t<P>;
  T* data = x.data();
  if constexpr (E::IsRowMajor) {
    detail::require_shape(x.innerStride() == 1, "as_matrix", "inner stride 1", detail::cat(x.innerStride()));
    return host_matrix(data, Index(x.rows()), Index(x.cols()), Index(x.outerStride()));
  } else if constexpr (E::ColsAtCompileTime == 1) {
    // a column vector: N rows of one element, rows innerStride() apart
    return host_matrix(data, Index(x.rows()), Index(1), Index(x.innerStride()));
  } else {
    // a column-major 1-row matrix: one row of cols elements; they must be contiguous
    detail::require_shape(x.rows() <= 1 && (x.cols() <= 1 || x.outerStride() == 1), "as_matrix",
                          "a contiguous row", detail::cat("outer stride ", x.outerStride()));
    return host_matrix(data, Index(x.rows()), Index(x.cols()), Index(x.cols()));
  }
}

/// A host vector view of an Eigen vector (compile-time vector, or a matrix with one row or one column at run time).
template <class X>
auto as_vector(X&& x) {
  using E = detail::EigenPlain<X>;
  static_assert(detail::is_eigen_dense_v<X>, "afg::as_vector: expected an Eigen dense object");
  static_assert(bool(E::Flags & Eigen::DirectAccessBit),
                "afg::as_vector: expected an Eigen object with direct memory access (Matrix, Map, Ref, Block)");
  using T = std::remove_pointer_t<detail::EigenDataPtr<X>>;
  T* data = x.data();
  if constexpr (E::IsVectorAtCompileTime) {
    return host_vector(data, Index(x.size()), Index(x.innerStride()));
  } else {
    detail::require_shape(x.rows() == 1 || x.cols() == 1, "as_vector", "a matrix with one row or one column",
                          detail::cat(x.rows(), " x ", x.cols()));
    // a run-time vector: consecutive elements are innerStride() apart along the inner dimension, outerStride() along
    // the outer one
    const bool along_inner = E::IsRowMajor ? x.rows() == 1 : x.cols() == 1;
    const Index stride = along_inner ? Index(x.innerStride()) : Index(x.outerStride());
    return host_vector(data, Index(x.size()), x.size() <= 1 ? Index(1) : stride);
  }
}

}  // namespace afg
