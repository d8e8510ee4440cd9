// `dempack analyze RUN_DIR`: the analyses of SPEC 9 computed after a run, from its
// trajectory: radial distribution functions of the final packing (paper and
// conventional normalisation), spectral RDFs and the class histogram (polydisperse),
// z per radius class, and dE_k/dt of the stored kinetic-energy series.
// Writes RUN_DIR/analysis.json (scalars, small tables) and RUN_DIR/analysis.h5 (arrays):
//   /frame                       attrs index, step, time
//   /rdf/{r, count, g, g_paper}  ring centres (m), counts, both normalisations
//   /classes/{lo, hi, count, z, counted}        polydisperse only (radius classes, m)
//   /spectral/class_<k>/{r, count, g, g_paper}  polydisperse only
//   /series/dEk_dt/{time, value}                from /observables/kinetic_energy
// Both files are written to a temporary name and renamed, so a reader never sees half.
#pragma once

#include <cstddef>
#include <string>
#include <vector>

namespace dempack {

struct AnalyzeOptions {
  std::string run_dir;
  long long frame = -1;   // frame for the final-packing analyses; negative counts from the end
  double time_s = -1;     // >= 0: the frame nearest this time instead (overrides `frame`)
  double margin_m = 0;    // inner-box margin; 0 = the run's (summary.json inner_margin_m)
  double rdf_dr_m = 0;    // ring width; 0 = SPEC 9 default (0.1 um monosized, 1 um polydisperse)
  std::size_t rdf_rings = 0;  // number of rings; 0 = 210 monosized, 21 polydisperse
  double class_width_m = 0;   // radius-class width for the spectra; 0 = 1 um
  bool quiet = false;         // no summary line on stderr
};

// Returns a CLI exit code (0 ok, 1 error) and prints the files it wrote on stdout.
int analyze_run(const AnalyzeOptions& opt);

// Finds scripts/<script> ($DEMPACK_SCRIPTS, else scripts/ above the executable or in the
// source tree it was built from, else ./scripts) and runs it with python3
// ($DEMPACK_PYTHON, else /usr/bin/python3, else python3 on PATH) and the arguments, without
// a shell. The child gets DEMPACK_EXE (this executable) in its environment. Returns the
// script's exit code, or 1 with a message when the script or python3 cannot be found.
int run_plot_script(const std::string& script, const std::vector<std::string>& args);

// Where run_plot_script would look for `script`: the path found, or "" (for tests/diagnostics).
std::string find_script(const std::string& script);

}  // namespace dempack
