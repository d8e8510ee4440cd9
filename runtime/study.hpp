// `dempack study paper`: SPEC 10 end to end -- ensembles of every scene, analyses,
// figures and report.md.
#pragma once

#include <string>

namespace dempack {

struct StudyOptions {
  std::string name;
  bool quick = false;
  std::string out_dir;
  int jobs = 0;
  bool yes = false;
  std::string dempack_binary;
};

int run_study(const StudyOptions& opt);

}  // namespace dempack
