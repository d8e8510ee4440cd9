// libFuzzer target: the checkpoint loader (decode_checkpoint).
//
// Input: one mode byte, then the file's bytes. Mode bit 0 set: the size field and the
// checksum are rewritten to match the bytes before decoding, so that mutations reach the
// payload parser instead of stopping at the checksum; mode bit 0 clear: the bytes are
// decoded as they are (magic, version, size and checksum checks).
//
// CheckpointError is the expected way to refuse input; any other exception escapes and
// aborts. A checkpoint that decodes must encode back to exactly the same bytes.
#include <cstddef>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <string>

#include "runtime/checkpoint.hpp"

namespace {

std::uint64_t fnv1a(const char* p, std::size_t n) {
  std::uint64_t h = 0xcbf29ce484222325ull;
  for (std::size_t i = 0; i < n; ++i) {
    h ^= static_cast<unsigned char>(p[i]);
    h *= 0x100000001b3ull;
  }
  return h;
}

// Offsets of the fixed header (runtime/checkpoint.hpp): magic, u32 format, u64 size.
constexpr std::size_t kSizeAt = sizeof dempack::kCheckpointMagic + sizeof(std::uint32_t);
constexpr std::size_t kHeader = kSizeAt + sizeof(std::uint64_t);

void fix_size_and_checksum(std::string& b) {
  if (b.size() < kHeader + sizeof(std::uint64_t)) return;
  const std::uint64_t total = b.size();
  std::memcpy(b.data() + kSizeAt, &total, sizeof total);
  const std::size_t end = b.size() - sizeof(std::uint64_t);
  const std::uint64_t sum = fnv1a(b.data(), end);
  std::memcpy(b.data() + end, &sum, sizeof sum);
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  if (size == 0) return 0;
  std::string bytes(reinterpret_cast<const char*>(data) + 1, size - 1);
  if (data[0] & 1) fix_size_and_checksum(bytes);
  dempack::Checkpoint c;
  try {
    c = dempack::decode_checkpoint(bytes, "fuzz.bin");
  } catch (const dempack::CheckpointError&) {
    return 0;
  }
  (void)dempack::build_mismatch(c.meta);
  if (dempack::encode_checkpoint(c) != bytes) {
    std::fprintf(stderr, "fuzz_checkpoint: a decoded checkpoint does not encode back to the same bytes\n");
    std::abort();
  }
  return 0;
}
