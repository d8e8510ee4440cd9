#include "runtime/ensemble.hpp"

#include <iostream>

namespace dempack {
std::vector<std::uint64_t> parse_seed_list(const std::string&) { return {}; }
void parse_shard(const std::string&, int& k, int& n) { k = 0; n = 1; }
int run_ensemble(const EnsembleOptions&) {
  std::cerr << "dempack ensemble: not available in this build yet\n";
  return 1;
}
int merge_ensembles(const std::vector<std::string>&, const std::string&) { return run_ensemble({}); }
int aggregate_ensemble(const std::string&) { return 1; }
}  // namespace dempack
