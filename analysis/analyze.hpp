// `dempack analyze RUN_DIR`: the analyses of SPEC 9 computed after a run, from its
// trajectory: radial distribution functions of the final packing (paper and
// conventional normalisation), spectral RDFs and the class histogram (polydisperse),
// z per radius class, and dE_k/dt of the stored kinetic-energy series.
// Writes RUN_DIR/analysis.json (scalars, small tables) and RUN_DIR/analysis.h5 (arrays).
#pragma once

#include <string>
#include <vector>

namespace dempack {

struct AnalyzeOptions {
  std::string run_dir;
  long long frame = -1;   // frame for the final-packing analyses; negative counts from the end
  double margin_m = 0;    // inner-box margin; 0 = the run's (summary.json inner_margin_m)
};

// Returns a CLI exit code (0 ok, 1 error) and prints what it wrote.
int analyze_run(const AnalyzeOptions& opt);

// Runs scripts/<script> with python3 and the given arguments; returns its exit code.
int run_plot_script(const std::string& script, const std::vector<std::string>& args);

}  // namespace dempack
