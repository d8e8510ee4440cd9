#include "runtime/study.hpp"

#include <iostream>

namespace dempack {
int run_study(const StudyOptions&) {
  std::cerr << "dempack study: not available in this build yet\n";
  return 1;
}
}  // namespace dempack
