#include "runtime/files.hpp"

#include <fcntl.h>
#include <unistd.h>

#include <cerrno>
#include <cstring>
#include <fstream>
#include <sstream>
#include <stdexcept>

namespace dempack {

namespace fs = std::filesystem;

std::string read_text_file(const fs::path& p) {
  std::ifstream f(p, std::ios::binary);
  if (!f) throw std::runtime_error("cannot read " + p.string());
  std::stringstream ss;
  ss << f.rdbuf();
  return ss.str();
}

std::optional<nlohmann::json> read_json_file(const fs::path& p) {
  std::error_code ec;
  if (!fs::is_regular_file(p, ec)) return std::nullopt;
  try {
    return nlohmann::json::parse(read_text_file(p));
  } catch (const std::exception&) {
    return std::nullopt;
  }
}

namespace {

// Creates (truncates) `path` and writes `data` to it; "" or the reason it failed, with
// the path (a full disk gives ENOSPC, a file size limit EFBIG).
std::string write_whole_file(const fs::path& path, const std::string& data) {
  const int fd = ::open(path.c_str(), O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0644);
  if (fd < 0) return "cannot create " + path.string() + ": " + std::strerror(errno);
  for (std::size_t done = 0; done < data.size();) {
    const ssize_t w = ::write(fd, data.data() + done, data.size() - done);
    if (w < 0 && errno == EINTR) continue;
    if (w <= 0) {
      const std::string why = w < 0 ? std::strerror(errno) : "nothing written";
      ::close(fd);
      return "cannot write " + path.string() + ": " + why;
    }
    done += static_cast<std::size_t>(w);
  }
  if (::close(fd) != 0) return "cannot write " + path.string() + ": " + std::strerror(errno);
  return {};
}

}  // namespace

std::string write_probe(const fs::path& dir) {
  const fs::path probe = dir / (".dempack-write-test-" + std::to_string(::getpid()));
  const std::string why = write_whole_file(probe, std::string(4096, '\0'));
  std::error_code ec;
  fs::remove(probe, ec);
  return why;
}

void write_text_atomically(const fs::path& path, const std::string& text) {
  const fs::path tmp = path.string() + ".tmp-" + std::to_string(::getpid());
  std::error_code ec;
  if (const std::string why = write_whole_file(tmp, text); !why.empty()) {
    fs::remove(tmp, ec);  // a partial file must not stay behind (nor take space)
    throw std::runtime_error(why + " (" + path.string() + " was not written)");
  }
  fs::rename(tmp, path, ec);
  if (ec) {
    fs::remove(tmp, ec);
    throw std::runtime_error("cannot rename " + tmp.string() + " to " + path.string() + ": " + ec.message());
  }
}

}  // namespace dempack
