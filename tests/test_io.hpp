// File and shell helpers shared by the tests that drive files and the `dempack` binary.
#pragma once

#include <sys/wait.h>

#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <sstream>
#include <string>
#include <vector>

namespace dempack::testio {

// The whole file, bytes as they are ("" if it cannot be opened).
inline std::string slurp(const std::filesystem::path& p) {
  std::ifstream f(p, std::ios::binary);
  std::stringstream ss;
  ss << f.rdbuf();
  return ss.str();
}

// Replaces the file's contents with `s`, bytes as they are.
inline void spit(const std::filesystem::path& p, const std::string& s) {
  std::ofstream f(p, std::ios::binary | std::ios::trunc);
  f << s;
}

// `s` as one single-quoted POSIX shell word.
inline std::string quote(const std::string& s) {
  std::string q = "'";
  for (char c : s) {
    if (c == '\'') q += "'\\''";
    else q += c;
  }
  return q + "'";
}

#if defined(DEMPACK_BINARY) && defined(DEMPACK_SOURCE_DIR)
struct Cli {
  int status = -1;
  std::string out, err;
};

// Runs the built `dempack` with `args` from the source folder (so scenes/ paths work),
// its stdout and stderr captured through files in `tmp`.
inline Cli run_cli(const std::vector<std::string>& args, const std::filesystem::path& tmp) {
  std::string cmd = "cd " + quote(DEMPACK_SOURCE_DIR) + " && " + quote(DEMPACK_BINARY);
  for (const auto& a : args) cmd += " " + quote(a);
  cmd += " >" + quote((tmp / "cli.out").string()) + " 2>" + quote((tmp / "cli.err").string());
  const int raw = std::system(cmd.c_str());
  Cli r;
  r.status = WIFEXITED(raw) ? WEXITSTATUS(raw) : -1;
  r.out = slurp(tmp / "cli.out");
  r.err = slurp(tmp / "cli.err");
  return r;
}
#endif

}  // namespace dempack::testio
