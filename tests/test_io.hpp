// File and shell helpers shared by the tests that drive files and the `dempack` binary.
#pragma once

#include <filesystem>
#include <fstream>
#include <sstream>
#include <string>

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

}  // namespace dempack::testio
