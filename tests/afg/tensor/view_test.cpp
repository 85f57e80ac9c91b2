// Tests of afg/tensor/view.hpp: layout, const and space rules, checked factories.
#include <doctest/doctest.h>

#include <afg/tensor/view.hpp>
#include <type_traits>
#include <vector>

using afg::Device;
using afg::Host;
using afg::MatrixView;
using afg::VectorView;

static_assert(std::is_trivially_copyable_v<MatrixView<double, Device>>);
static_assert(std::is_trivially_copyable_v<VectorView<float, Host>>);
static_assert(std::is_convertible_v<MatrixView<float, Host>, MatrixView<const float, Host>>);
static_assert(std::is_convertible_v<VectorView<double, Device>, VectorView<const double, Device>>);
static_assert(!std::is_convertible_v<MatrixView<float, Host>, MatrixView<float, Device>>);
static_assert(!std::is_convertible_v<MatrixView<float, Device>, MatrixView<const float, Host>>);
static_assert(!std::is_constructible_v<MatrixView<float, Device>, MatrixView<float, Host>>);
static_assert(!std::is_constructible_v<VectorView<float, Host>, VectorView<float, Device>>);
static_assert(!std::is_convertible_v<VectorView<const float>, VectorView<float>>);
static_assert(!std::is_convertible_v<MatrixView<float>, MatrixView<double>>);

TEST_CASE("a row-major strided matrix view addresses data[i * row_stride + j]") {
  std::vector<float> buf(3 * 5);
  for (std::size_t i = 0; i < buf.size(); ++i) buf[i] = float(i);
  const auto m = afg::host_matrix(buf.data(), 3, 4, 5);
  CHECK(m.rows() == 3);
  CHECK(m.cols() == 4);
  CHECK(m.row_stride() == 5);
  CHECK(m(2, 3) == 13.0f);
  CHECK(!m.contiguous());
  CHECK(m.middle_rows(1, 2)(0, 0) == 5.0f);
  CHECK(m.middle_cols(2, 2)(1, 1) == 8.0f);
  const MatrixView<const float> c = m;
  CHECK(c(1, 2) == 7.0f);
  m(0, 0) = 42;
  CHECK(c(0, 0) == 42.0f);
  const auto r = afg::row_of(m, 2);
  CHECK(r.size() == 4);
  CHECK(r[1] == 11.0f);
}

TEST_CASE("a vector view may be strided (a column of a row-major matrix)") {
  std::vector<double> buf{0, 1, 2, 3, 4, 5};
  const auto col = afg::host_vector(buf.data() + 1, 3, 2);
  CHECK(col[0] == 1.0);
  CHECK(col[2] == 5.0);
  CHECK(!col.empty());
  CHECK(VectorView<float>().empty());
}

TEST_CASE("the checked factories reject bad extents, strides and null pointers") {
  std::vector<float> buf(12);
  CHECK_THROWS_AS(afg::host_matrix(buf.data(), -1, 3), afg::ShapeError);
  CHECK_THROWS_AS(afg::host_matrix(buf.data(), 3, 4, 3), afg::ShapeError);
  CHECK_THROWS_AS(afg::host_matrix<float>(nullptr, 3, 4), afg::ShapeError);
  CHECK_THROWS_AS(afg::host_vector(buf.data(), 3, 0), afg::ShapeError);
  CHECK_THROWS_AS(afg::device_vector<float>(nullptr, 3), afg::ShapeError);
  CHECK_NOTHROW(afg::host_matrix<float>(nullptr, 0, 4));
  CHECK(afg::device_matrix(buf.data(), 3, 4).rows() == 3);
  try {
    afg::host_matrix(buf.data(), 3, 4, 2);
    FAIL("no throw");
  } catch (const afg::ShapeError& e) {
    CHECK(std::string(e.what()).find("expected row_stride >= cols = 4, got row_stride = 2") != std::string::npos);
  }
}
