#include "analysis/analyze.hpp"

#include <iostream>

namespace dempack {
int analyze_run(const AnalyzeOptions&) {
  std::cerr << "dempack analyze: not available in this build yet\n";
  return 1;
}
int run_plot_script(const std::string&, const std::vector<std::string>&) {
  std::cerr << "dempack plot: not available in this build yet\n";
  return 1;
}
}  // namespace dempack
