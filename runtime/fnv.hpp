// FNV-1a 64-bit hash over the bytes of values: the engine's state hash and the
// checkpoint's scene fingerprint (both are compared across runs, so the byte order of
// `add` is part of their definition).
#pragma once

#include <cstdint>
#include <cstring>
#include <string>

namespace dempack {

struct Fnv {
  std::uint64_t h = 0xcbf29ce484222325ull;
  template <class T>
  void add(const T& v) {
    unsigned char b[sizeof(T)];
    std::memcpy(b, &v, sizeof(T));
    for (unsigned char c : b) {
      h ^= c;
      h *= 0x100000001b3ull;
    }
  }
  // Length, then the characters: "ab" + "c" and "a" + "bc" hash differently.
  void add_str(const std::string& s) {
    add(static_cast<std::uint64_t>(s.size()));
    for (char c : s) add(c);
  }
};

}  // namespace dempack
