// Helpers shared by the reference-model tests: golden-set paths and a max-abs comparison with the parity tolerance
//   ok  <=>  max |a - b| <= rel * max(1, max |b|)
#pragma once

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <string>
#include <vector>

#ifndef AFG_TEST_DATA_DIR
#error "AFG_TEST_DATA_DIR must be defined"
#endif

namespace afg::test {

inline std::string golden_dir(const std::string& set) { return std::string(AFG_TEST_DATA_DIR) + "/" + set; }

struct Diff {
  double max_abs = 0;  // max |a - b|
  double max_ref = 0;  // max |b|
  double bound(double rel) const { return rel * std::max(1.0, max_ref); }
  bool ok(double rel) const { return max_abs <= bound(rel); }
};

inline Diff compare(const float* a, const float* b, std::size_t n) {
  Diff d;
  for (std::size_t i = 0; i < n; ++i) {
    const double e = std::fabs(static_cast<double>(a[i]) - static_cast<double>(b[i]));
    if (!(e <= d.max_abs)) d.max_abs = std::isnan(e) ? INFINITY : e;
    d.max_ref = std::max(d.max_ref, std::fabs(static_cast<double>(b[i])));
  }
  return d;
}

}  // namespace afg::test
