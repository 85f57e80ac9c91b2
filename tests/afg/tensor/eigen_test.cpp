// Tests of afg/tensor/eigen.hpp: Matrix, Map, Ref, blocks and vectors viewed without copies.
#include <doctest/doctest.h>

#include <afg/afg.hpp>
#include <afg/tensor/eigen.hpp>

using RowMat = Eigen::Matrix<float, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;

TEST_CASE("a row-major Eigen matrix, its blocks, Maps and Refs view the same memory") {
  RowMat m(4, 6);
  for (int i = 0; i < 4; ++i)
    for (int j = 0; j < 6; ++j) m(i, j) = float(10 * i + j);
  auto v = afg::as_matrix(m);
  static_assert(std::is_same_v<decltype(v), afg::MatrixView<float, afg::Host>>);
  CHECK(v.data() == m.data());
  CHECK(v(3, 5) == 35.0f);
  auto b = afg::as_matrix(m.block(1, 2, 2, 3));
  CHECK(b.rows() == 2);
  CHECK(b.cols() == 3);
  CHECK(b.row_stride() == 6);
  CHECK(b(1, 2) == 24.0f);
  b(0, 0) = -1;
  CHECK(m(1, 2) == -1.0f);
  const RowMat& cm = m;
  auto c = afg::as_matrix(cm);
  static_assert(std::is_same_v<decltype(c), afg::MatrixView<const float, afg::Host>>);
  Eigen::Map<const RowMat> map(m.data(), 2, 12);
  CHECK(afg::as_matrix(map)(1, 0) == 20.0f);
  Eigen::Ref<const RowMat> ref(m.middleRows(2, 2));
  CHECK(afg::as_matrix(ref)(0, 1) == 21.0f);
  Eigen::Map<Eigen::Matrix<double, 2, 2, Eigen::RowMajor>> fixed_map(nullptr);
  (void)fixed_map;
}

TEST_CASE("vectors: column vectors, rows of row-major matrices, strided columns") {
  Eigen::VectorXd x = Eigen::VectorXd::LinSpaced(5, 0, 4);
  auto xv = afg::as_vector(x);
  CHECK(xv.size() == 5);
  CHECK(xv[4] == 4.0);
  auto xm = afg::as_matrix(x);  // a column-major vector is viewable as N x 1
  CHECK(xm.rows() == 5);
  CHECK(xm.cols() == 1);
  CHECK(xm(3, 0) == 3.0);
  RowMat m = RowMat::Zero(3, 4);
  m(2, 1) = 7;
  CHECK(afg::as_vector(m.row(2))[1] == 7.0f);
  auto col = afg::as_vector(m.col(1));
  CHECK(col.stride() == 4);
  CHECK(col[2] == 7.0f);
  Eigen::MatrixXf cm = Eigen::MatrixXf::Zero(3, 1);
  CHECK(afg::as_vector(cm).size() == 3);  // a column-major matrix with one column at run time
  Eigen::MatrixXf wide = Eigen::MatrixXf::Zero(2, 3);
  CHECK_THROWS_AS(afg::as_vector(wide), afg::ShapeError);
}

TEST_CASE("a rule runs on Eigen storage through the adapter") {
  RowMat S = RowMat::Zero(3, 2), S_hat = RowMat::Ones(3, 2);
  const auto rule = afg::make_rule<float>("cut3r");
  afg::GateShape shape;
  shape.tokens = 3;
  shape.channels = 2;
  auto st = rule.make_state(shape);
  const RowMat& cS_hat = S_hat;
  rule.update(st, afg::as_matrix(S), afg::as_matrix(cS_hat), {});
  CHECK(S == S_hat);
}
