// Ensemble statistics shared by `dempack ensemble` and `dempack study`: the mean and the
// standard error of the mean of the finite values of a sample.
#pragma once

#include <cmath>
#include <cstdint>
#include <limits>
#include <vector>

namespace dempack::analysis {

struct Stat {
  double mean = std::numeric_limits<double>::quiet_NaN();
  double sem = std::numeric_limits<double>::quiet_NaN();
  std::int64_t n = 0;  // finite values used
};

// Sample standard deviation with n - 1, over sqrt(n); 0 for a single value; NaN for none.
// Values are summed in the given order, so the result is reproducible.
inline Stat stat_of(const std::vector<double>& values) {
  Stat s;
  double sum = 0;
  for (double v : values)
    if (std::isfinite(v)) {
      sum += v;
      ++s.n;
    }
  if (s.n == 0) return s;
  s.mean = sum / static_cast<double>(s.n);
  if (s.n == 1) {
    s.sem = 0;
    return s;
  }
  double ss = 0;
  for (double v : values)
    if (std::isfinite(v)) ss += (v - s.mean) * (v - s.mean);
  s.sem = std::sqrt(ss / static_cast<double>(s.n - 1)) / std::sqrt(static_cast<double>(s.n));
  return s;
}

}  // namespace dempack::analysis
