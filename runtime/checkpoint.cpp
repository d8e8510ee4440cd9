#include "runtime/checkpoint.hpp"

#include <fcntl.h>
#include <unistd.h>

#include <bit>
#include <cerrno>
#include <cstring>
#include <fstream>
#include <sstream>

#include "dempack_build_info.hpp"
#include "runtime/fnv.hpp"

namespace dempack {

namespace fs = std::filesystem;

namespace {

std::uint64_t fnv1a(const char* data, std::size_t size) {
  std::uint64_t h = 0xcbf29ce484222325ull;
  for (std::size_t i = 0; i < size; ++i) {
    h ^= static_cast<unsigned char>(data[i]);
    h *= 0x100000001b3ull;
  }
  return h;
}

class Writer {
 public:
  template <class T>
  void pod(const T& v) {
    char b[sizeof(T)];
    std::memcpy(b, &v, sizeof(T));
    out.append(b, sizeof(T));
  }
  void u8(bool v) { pod(static_cast<std::uint8_t>(v ? 1 : 0)); }
  void str(const std::string& s) {
    pod(static_cast<std::uint64_t>(s.size()));
    out.append(s);
  }
  void doubles(const std::vector<double>& v) {
    if (!v.empty()) out.append(reinterpret_cast<const char*>(v.data()), v.size() * sizeof(double));
  }
  std::string out;
};

class Reader {
 public:
  Reader(const std::string& b, std::size_t end, std::string origin) : bytes(b), end_(end), origin_(std::move(origin)) {}
  template <class T>
  T pod() {
    need(sizeof(T));
    T v;
    std::memcpy(&v, bytes.data() + pos, sizeof(T));
    pos += sizeof(T);
    return v;
  }
  bool u8() {
    const auto v = pod<std::uint8_t>();
    if (v > 1) bad("flag byte out of range");
    return v == 1;
  }
  std::string str() {
    const auto size = pod<std::uint64_t>();
    need(size);
    std::string s(bytes.data() + pos, static_cast<std::size_t>(size));
    pos += static_cast<std::size_t>(size);
    return s;
  }
  std::vector<double> doubles(std::uint64_t count) {
    if (count > (end_ - pos) / sizeof(double)) bad("array longer than the file");
    std::vector<double> v(static_cast<std::size_t>(count));
    if (count) std::memcpy(v.data(), bytes.data() + pos, v.size() * sizeof(double));
    pos += v.size() * sizeof(double);
    return v;
  }
  [[noreturn]] void bad(const std::string& why) const {
    throw CheckpointError(origin_ + ": malformed checkpoint (" + why + " at byte " + std::to_string(pos) + ")");
  }
  void need(std::uint64_t size) const {
    if (size > end_ - pos) bad("field runs past the end of the payload");
  }
  std::size_t pos = 0;

 private:
  const std::string& bytes;
  std::size_t end_;
  std::string origin_;
};

std::string errno_text() { return std::strerror(errno); }

void write_file_synced(const fs::path& path, const std::string& data) {
  const int fd = ::open(path.c_str(), O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0644);
  if (fd < 0) throw CheckpointError("cannot create " + path.string() + ": " + errno_text());
  std::size_t done = 0;
  while (done < data.size()) {
    const ssize_t w = ::write(fd, data.data() + done, data.size() - done);
    if (w < 0) {
      if (errno == EINTR) continue;
      const std::string why = errno_text();
      ::close(fd);
      throw CheckpointError("cannot write " + path.string() + ": " + why);
    }
    done += static_cast<std::size_t>(w);
  }
  if (::fsync(fd) != 0) {
    const std::string why = errno_text();
    ::close(fd);
    throw CheckpointError("cannot fsync " + path.string() + ": " + why);
  }
  if (::close(fd) != 0) throw CheckpointError("cannot close " + path.string() + ": " + errno_text());
}

void fsync_dir(const fs::path& dir) {
  const int fd = ::open(dir.c_str(), O_RDONLY | O_DIRECTORY | O_CLOEXEC);
  if (fd < 0) return;  // best effort: the renames are done
  ::fsync(fd);
  ::close(fd);
}

Checkpoint load_one(const fs::path& path) {
  std::error_code ec;
  if (!fs::exists(path, ec)) throw CheckpointError(path.string() + ": not found");
  std::ifstream f(path, std::ios::binary);
  if (!f) throw CheckpointError(path.string() + ": cannot open");
  std::stringstream ss;
  ss << f.rdbuf();
  return decode_checkpoint(ss.str(), path.string());
}

}  // namespace

std::uint64_t scene_fingerprint(const SceneConfig& sc) {
  Fnv f;
  f.add_str(sc.name);
  for (double v : {sc.width, sc.height, sc.radius_min, sc.radius_max, sc.areal_density, sc.kn, sc.kt, sc.gamma_n,
                   sc.restitution, sc.gamma_t, sc.mu_s, sc.mu_d, sc.epsilon_min, sc.cutoff_factor, sc.gravity, sc.gamma_b,
                   sc.dt, sc.duration, sc.settle_fraction, sc.settle_max_time, sc.settle_check_interval,
                   sc.max_overlap_fraction, sc.trajectory_interval, sc.observables_interval, sc.skin, sc.inner_margin})
    f.add(v);
  for (bool b : {sc.walls.left, sc.walls.right, sc.walls.bottom, sc.walls.top, sc.shifted_force, sc.effects.gravity,
                 sc.effects.normal_damping, sc.effects.friction, sc.effects.rotation, sc.effects.attraction,
                 sc.effects.background_friction})
    f.add(static_cast<std::uint8_t>(b));
  f.add(static_cast<std::int64_t>(sc.count));
  f.add(sc.seed);
  f.add(static_cast<std::int32_t>(sc.damping_input));
  f.add(static_cast<std::int32_t>(sc.stop));
  f.add(static_cast<std::int32_t>(sc.sort_every));
  f.add(static_cast<std::uint64_t>(sc.explicit_particles.size()));
  for (const auto& p : sc.explicit_particles)
    for (double v : {p.x, p.y, p.r, p.vx, p.vy, p.theta, p.omega}) f.add(v);
  return f.h;
}

std::string encode_checkpoint(const Checkpoint& c) {
  Writer w;
  w.out.append(kCheckpointMagic, sizeof kCheckpointMagic);
  w.pod(kCheckpointFormat);
  w.pod(std::uint64_t{0});  // total size, patched below
  const auto& m = c.meta;
  w.str(m.version);
  w.str(m.build);
  w.str(m.scene_file);
  w.str(m.scene_abs);
  w.pod(static_cast<std::uint32_t>(m.overrides.size()));
  for (const auto& o : m.overrides) w.str(o);
  w.str(m.scene_text);
  w.pod(m.scene_fingerprint);
  w.pod(m.seed);
  const EngineState& e = c.engine;
  const std::uint64_t n = e.x.size();
  w.pod(n);
  w.pod(e.steps);
  const DriverState& d = c.driver;
  w.pod(d.peak_kinetic);
  w.pod(d.peak_time);
  w.pod(d.frames);
  w.pod(d.samples);
  w.u8(d.write_trajectory);
  w.u8(d.force);
  w.u8(d.deterministic);
  w.pod(d.checkpoint_every);
  for (const auto* v : {&e.x, &e.y, &e.vx, &e.vy, &e.theta, &e.omega, &e.r, &e.x_ref, &e.y_ref, &e.wall_delta[0],
                        &e.wall_delta[1], &e.wall_delta[2], &e.wall_delta[3]}) {
    if (v->size() != n) throw CheckpointError("encode_checkpoint: state arrays of different lengths");
    w.doubles(*v);
  }
  w.pod(static_cast<std::uint64_t>(e.history.size()));
  for (const auto& h : e.history) {
    w.pod(h.a);
    w.pod(h.b);
    w.pod(h.delta);
  }
  w.u8(e.need_rebuild);
  w.u8(e.force_resort);
  w.pod(e.list_builds);
  w.pod(e.builds_since_sort);
  w.pod(e.peak_overlap);
  w.pod(static_cast<std::int64_t>(e.placement_attempts));
  const std::uint64_t total = w.out.size() + sizeof(std::uint64_t);
  std::memcpy(w.out.data() + sizeof kCheckpointMagic + sizeof(std::uint32_t), &total, sizeof total);
  w.pod(fnv1a(w.out.data(), w.out.size()));
  return w.out;
}

Checkpoint decode_checkpoint(const std::string& bytes, const std::string& origin) {
  static_assert(std::endian::native == std::endian::little, "checkpoints are little-endian");
  constexpr std::size_t head = sizeof kCheckpointMagic + sizeof(std::uint32_t) + sizeof(std::uint64_t);
  if (bytes.size() < sizeof kCheckpointMagic || std::memcmp(bytes.data(), kCheckpointMagic, sizeof kCheckpointMagic) != 0)
    throw CheckpointError(origin + ": not a dempack checkpoint (bad magic)");
  if (bytes.size() < head + sizeof(std::uint64_t))
    throw CheckpointError(origin + ": truncated checkpoint (" + std::to_string(bytes.size()) + " bytes)");
  std::uint32_t format;
  std::memcpy(&format, bytes.data() + sizeof kCheckpointMagic, sizeof format);
  if (format != kCheckpointFormat)
    throw CheckpointError(origin + ": checkpoint format version " + std::to_string(format) +
                          " is not supported by this dempack (reads version " + std::to_string(kCheckpointFormat) + ")");
  std::uint64_t total;
  std::memcpy(&total, bytes.data() + sizeof kCheckpointMagic + sizeof format, sizeof total);
  if (total != bytes.size())
    throw CheckpointError(origin + ": truncated or extended checkpoint (header says " + std::to_string(total) +
                          " bytes, the file has " + std::to_string(bytes.size()) + ")");
  const std::size_t end = bytes.size() - sizeof(std::uint64_t);
  std::uint64_t stored;
  std::memcpy(&stored, bytes.data() + end, sizeof stored);
  if (fnv1a(bytes.data(), end) != stored)
    throw CheckpointError(origin + ": checksum mismatch (the checkpoint is corrupt)");

  Reader r(bytes, end, origin);
  r.pos = head;
  Checkpoint c;
  auto& m = c.meta;
  m.version = r.str();
  m.build = r.str();
  m.scene_file = r.str();
  m.scene_abs = r.str();
  const auto n_over = r.pod<std::uint32_t>();
  for (std::uint32_t k = 0; k < n_over; ++k) m.overrides.push_back(r.str());
  m.scene_text = r.str();
  m.scene_fingerprint = r.pod<std::uint64_t>();
  m.seed = r.pod<std::uint64_t>();
  const auto n = r.pod<std::uint64_t>();
  EngineState& e = c.engine;
  e.steps = r.pod<std::int64_t>();
  DriverState& d = c.driver;
  d.peak_kinetic = r.pod<double>();
  d.peak_time = r.pod<double>();
  d.frames = r.pod<std::uint64_t>();
  d.samples = r.pod<std::uint64_t>();
  d.write_trajectory = r.u8();
  d.force = r.u8();
  d.deterministic = r.u8();
  d.checkpoint_every = r.pod<double>();
  for (auto* v : {&e.x, &e.y, &e.vx, &e.vy, &e.theta, &e.omega, &e.r, &e.x_ref, &e.y_ref, &e.wall_delta[0],
                  &e.wall_delta[1], &e.wall_delta[2], &e.wall_delta[3]})
    *v = r.doubles(n);
  const auto hist = r.pod<std::uint64_t>();
  if (hist > (end - r.pos) / 24) r.bad("pair history longer than the file");
  e.history.resize(static_cast<std::size_t>(hist));
  for (auto& h : e.history) {
    h.a = r.pod<std::int64_t>();
    h.b = r.pod<std::int64_t>();
    h.delta = r.pod<double>();
    if (h.a < 0 || h.b <= h.a || static_cast<std::uint64_t>(h.b) >= n) r.bad("pair history names an invalid pair");
  }
  e.need_rebuild = r.u8();
  e.force_resort = r.u8();
  e.list_builds = r.pod<std::uint64_t>();
  e.builds_since_sort = r.pod<std::uint64_t>();
  e.peak_overlap = r.pod<double>();
  e.placement_attempts = static_cast<long long>(r.pod<std::int64_t>());
  if (r.pos != end) r.bad("unexpected bytes after the payload");
  return c;
}

void write_checkpoint(const fs::path& dir, const Checkpoint& c) {
  const std::string data = encode_checkpoint(c);
  const fs::path tmp = dir / "checkpoint.tmp", cur = dir / "checkpoint.bin", prev = dir / "checkpoint.prev.bin";
  std::error_code ec;
  try {
    write_file_synced(tmp, data);
  } catch (const CheckpointError& e) {
    // A full disk or a file size limit: drop the partial file (it would only take space);
    // checkpoint.bin and checkpoint.prev.bin have not been touched.
    fs::remove(tmp, ec);
    throw CheckpointError(std::string(e.what()) + " (checkpoint.bin and checkpoint.prev.bin, if any, are unchanged)");
  }
  if (fs::exists(cur, ec)) {
    fs::rename(cur, prev, ec);
    if (ec) throw CheckpointError("cannot keep the previous checkpoint as " + prev.string() + ": " + ec.message());
  }
  fs::rename(tmp, cur, ec);
  if (ec) throw CheckpointError("cannot rename " + tmp.string() + " to " + cur.string() + ": " + ec.message());
  fsync_dir(dir);
}

LoadedCheckpoint load_checkpoint(const fs::path& dir) {
  LoadedCheckpoint out;
  for (const char* name : {"checkpoint.bin", "checkpoint.prev.bin"}) {
    const fs::path p = dir / name;
    try {
      out.checkpoint = load_one(p);
      out.path = p.string();
      return out;
    } catch (const CheckpointError& e) {
      out.refused.push_back(e.what());
    }
  }
  std::string msg = "no valid checkpoint in " + dir.string() + ":";
  for (const auto& r : out.refused) msg += "\n  " + r;
  throw CheckpointError(msg);
}

std::string build_mismatch(const CheckpointMeta& meta) {
  if (meta.version == DEMPACK_VERSION && meta.build == DEMPACK_BUILD_FLAGS) return {};
  return "the checkpoint was written by dempack " + meta.version + " (" + meta.build + "), this is dempack " +
         DEMPACK_VERSION + " (" + DEMPACK_BUILD_FLAGS + "); results would not be bit-identical, so it is refused. "
         "Resume with the build that wrote it";
}

}  // namespace dempack
