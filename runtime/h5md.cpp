// H5MD 1.1 trajectory writer and reader on the HDF5 C API (serial HDF5 1.10).
//
// Design
//  * Every hid_t lives in a move-only Handle that knows its close function, so no
//    path (including exceptions half-way through creating the layout) leaks an id.
//  * Every HDF5 call goes through check(), which throws std::runtime_error naming the
//    file, the object and the operation, plus the innermost message of the HDF5 error
//    stack. HDF5's own stack printing is switched off for the duration of each public
//    call (QuietErrors) and restored afterwards.
//  * A time-dependent H5MD element is a Series: a group with extensible, chunked
//    datasets step [frames], time [frames] and value [frames, ...]. Particle values
//    use one frame per chunk; step/time and observables use chunks of 1024 samples.
//  * Durability: HDF5 1.10 has no SWMR here, so after each append the whole file is
//    flushed (H5Fflush, global scope). The file is created with the default (earliest)
//    format, whose superblock records no "open for writing" flag, so a file whose
//    writer died after a flush opens normally and holds every flushed frame. A crash
//    *during* an append may leave the elements with different lengths; the reader
//    therefore only reports frames that every element holds completely.
//    HDF5 file locking is left at its default: while a writer process has the file
//    open, other processes cannot open it.
//  * Full disk: HDF5 cannot undo a flush that fails half-way (in-place metadata is
//    rewritten while new blocks cannot be written), which leaves a file that no longer
//    opens. So before each append the writer reserves file space beyond the allocated
//    end (posix_fallocate of a bound on what the append can allocate): HDF5 then only
//    writes into space that already exists. When the reservation fails (ENOSPC, or
//    EFBIG under a file size limit), the append throws before HDF5 has touched
//    anything, and the file stays as it was after the last flush, every frame readable.
//    The unused reservation is cut off when the file is closed.
#include "h5md.hpp"

#include <fcntl.h>
#include <hdf5.h>
#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <array>
#include <cerrno>
#include <cstdio>
#include <cstring>
#include <iostream>
#include <map>
#include <stdexcept>
#include <utility>

namespace dempack {
namespace {

class Handle {
 public:
  using Closer = herr_t (*)(hid_t);

  Handle() = default;
  Handle(hid_t id, Closer closer) : id_(id), closer_(closer) {}
  Handle(Handle&& other) noexcept
      : id_(std::exchange(other.id_, H5I_INVALID_HID)), closer_(other.closer_) {}
  Handle& operator=(Handle&& other) noexcept {
    if (this != &other) {
      reset();
      id_ = std::exchange(other.id_, H5I_INVALID_HID);
      closer_ = other.closer_;
    }
    return *this;
  }
  Handle(const Handle&) = delete;
  Handle& operator=(const Handle&) = delete;
  ~Handle() { reset(); }

  hid_t get() const { return id_; }
  explicit operator bool() const { return id_ >= 0; }

  void reset() noexcept {
    if (id_ >= 0) closer_(id_);
    id_ = H5I_INVALID_HID;
  }
  // Closes now and reports the status (used for the file, where closing writes data).
  herr_t close() noexcept {
    herr_t status = id_ >= 0 ? closer_(id_) : 0;
    id_ = H5I_INVALID_HID;
    return status;
  }

 private:
  hid_t id_ = H5I_INVALID_HID;
  Closer closer_ = nullptr;
};

class QuietErrors {
 public:
  QuietErrors() {
    H5Eget_auto2(H5E_DEFAULT, &func_, &data_);
    H5Eset_auto2(H5E_DEFAULT, nullptr, nullptr);
  }
  ~QuietErrors() { H5Eset_auto2(H5E_DEFAULT, func_, data_); }
  QuietErrors(const QuietErrors&) = delete;
  QuietErrors& operator=(const QuietErrors&) = delete;

 private:
  H5E_auto2_t func_ = nullptr;
  void* data_ = nullptr;
};

std::string innermost_hdf5_error() {
  std::string message;
  H5Ewalk2(
      H5E_DEFAULT, H5E_WALK_UPWARD,
      [](unsigned n, const H5E_error2_t* err, void* out) -> herr_t {
        if (n == 0 && err->desc) *static_cast<std::string*>(out) = err->desc;
        return 0;
      },
      &message);
  return message;
}

[[noreturn]] void fail(const std::string& file, const std::string& what) {
  std::string message = "HDF5 file '" + file + "': " + what;
  if (std::string detail = innermost_hdf5_error(); !detail.empty()) message += " (" + detail + ")";
  throw std::runtime_error(message);
}

template <class Status>
Status check(Status status, const std::string& file, const std::string& what) {
  if (status < 0) fail(file, what);
  return status;
}

Handle checked(hid_t id, Handle::Closer closer, const std::string& file, const std::string& what) {
  return Handle(check(id, file, what), closer);
}

template <class T>
struct Types;
template <>
struct Types<double> {
  static hid_t file() { return H5T_IEEE_F64LE; }
  static hid_t memory() { return H5T_NATIVE_DOUBLE; }
};
template <>
struct Types<std::int64_t> {
  static hid_t file() { return H5T_STD_I64LE; }
  static hid_t memory() { return H5T_NATIVE_INT64; }
};
template <>
struct Types<int> {
  static hid_t file() { return H5T_STD_I32LE; }
  static hid_t memory() { return H5T_NATIVE_INT; }
};

// ---- writing helpers --------------------------------------------------------

Handle create_group(hid_t parent, const std::string& name, const std::string& file) {
  return checked(H5Gcreate2(parent, name.c_str(), H5P_DEFAULT, H5P_DEFAULT, H5P_DEFAULT),
                 H5Gclose, file, "cannot create group '" + name + "'");
}

void delete_attribute_if_present(hid_t object, const std::string& name, const std::string& file) {
  if (check(H5Aexists(object, name.c_str()), file, "cannot query attribute '" + name + "'") > 0)
    check(H5Adelete(object, name.c_str()), file, "cannot replace attribute '" + name + "'");
}

void write_attribute(hid_t object, const std::string& name, hid_t type, hid_t space,
                     const void* data, hid_t memory_type, const std::string& file) {
  delete_attribute_if_present(object, name, file);
  Handle attr = checked(H5Acreate2(object, name.c_str(), type, space, H5P_DEFAULT, H5P_DEFAULT),
                        H5Aclose, file, "cannot create attribute '" + name + "'");
  check(H5Awrite(attr.get(), memory_type, data), file, "cannot write attribute '" + name + "'");
}

template <class T>
void write_numeric_attribute(hid_t object, const std::string& name, const T* values,
                             std::size_t count, bool scalar, const std::string& file) {
  const hsize_t dims[1] = {count};
  Handle space = checked(scalar ? H5Screate(H5S_SCALAR) : H5Screate_simple(1, dims, nullptr),
                         H5Sclose, file, "cannot create dataspace for attribute '" + name + "'");
  write_attribute(object, name, Types<T>::file(), space.get(), values, Types<T>::memory(), file);
}

// Fixed-length, NUL-terminated strings of one common width (H5MD metadata).
void write_fixed_strings(hid_t object, const std::string& name,
                         const std::vector<std::string>& values, bool scalar,
                         const std::string& file) {
  std::size_t width = 1;
  for (const auto& v : values) width = std::max(width, v.size() + 1);
  std::vector<char> buffer(width * values.size(), '\0');
  for (std::size_t i = 0; i < values.size(); ++i)
    std::copy(values[i].begin(), values[i].end(), buffer.begin() + i * width);

  const std::string what = "cannot write string attribute '" + name + "'";
  Handle type = checked(H5Tcopy(H5T_C_S1), H5Tclose, file, what);
  check(H5Tset_size(type.get(), width), file, what);
  check(H5Tset_strpad(type.get(), H5T_STR_NULLTERM), file, what);
  const hsize_t dims[1] = {values.size()};
  Handle space = checked(scalar ? H5Screate(H5S_SCALAR) : H5Screate_simple(1, dims, nullptr),
                         H5Sclose, file, what);
  write_attribute(object, name, type.get(), space.get(), buffer.data(), type.get(), file);
}

void write_fixed_string(hid_t object, const std::string& name, const std::string& value,
                        const std::string& file) {
  write_fixed_strings(object, name, {value}, true, file);
}

// Variable-length UTF-8 string (parameters: arbitrary length, read as str by h5py).
void write_variable_string(hid_t object, const std::string& name, const std::string& value,
                           const std::string& file) {
  const std::string what = "cannot write string attribute '" + name + "'";
  Handle type = checked(H5Tcopy(H5T_C_S1), H5Tclose, file, what);
  check(H5Tset_size(type.get(), H5T_VARIABLE), file, what);
  check(H5Tset_cset(type.get(), H5T_CSET_UTF8), file, what);
  Handle space = checked(H5Screate(H5S_SCALAR), H5Sclose, file, what);
  const char* text = value.c_str();
  write_attribute(object, name, type.get(), space.get(), &text, type.get(), file);
}

constexpr hsize_t kSamplesPerChunk = 1024;
constexpr hsize_t kMaxParticlesPerChunk = hsize_t{1} << 20;

// Bounds on the file space one append can allocate (see "Full disk" above): the raw data
// of a frame (64 bytes per particle: position, velocity, angle, spin, radius, id), twice,
// plus new step/time chunks (8 KiB each, 12 of them when the frame count crosses a chunk)
// and B-tree nodes and object-header blocks; an observable sample can create a series
// (three 8 KiB chunks and their headers).
constexpr std::uint64_t kMetadataReserve = std::uint64_t{1} << 20;
std::uint64_t frame_reserve(std::size_t n) { return 2 * 64 * std::uint64_t{n} + kMetadataReserve; }
constexpr std::uint64_t kObservableReserve = std::uint64_t{256} << 10;

std::string byte_size(std::uint64_t b) {
  char buf[32];
  if (b >= (std::uint64_t{1} << 20)) std::snprintf(buf, sizeof buf, "%.1f MiB", static_cast<double>(b) / (1 << 20));
  else std::snprintf(buf, sizeof buf, "%.0f KiB", static_cast<double>(b) / (1 << 10));
  return buf;
}

// Dataset of shape [0, row...] growing along the first axis.
Handle create_extensible(hid_t parent, const std::string& name, hid_t type,
                         const std::vector<hsize_t>& row, hsize_t chunk_rows,
                         const std::string& file) {
  const std::string what = "cannot create dataset '" + name + "'";
  std::vector<hsize_t> dims{0}, maxdims{H5S_UNLIMITED}, chunk{chunk_rows};
  for (hsize_t extent : row) {
    dims.push_back(extent);
    maxdims.push_back(extent == 0 ? H5S_UNLIMITED : extent);  // chunks cannot be empty
    chunk.push_back(std::clamp<hsize_t>(extent, 1, kMaxParticlesPerChunk));
  }
  const int rank = static_cast<int>(dims.size());
  Handle space = checked(H5Screate_simple(rank, dims.data(), maxdims.data()), H5Sclose, file, what);
  Handle props = checked(H5Pcreate(H5P_DATASET_CREATE), H5Pclose, file, what);
  check(H5Pset_chunk(props.get(), rank, chunk.data()), file, what);
  return checked(H5Dcreate2(parent, name.c_str(), type, space.get(), H5P_DEFAULT, props.get(),
                            H5P_DEFAULT),
                 H5Dclose, file, what);
}

// Grows `dataset` to index + 1 rows and writes row `index` from `data`.
void write_row(hid_t dataset, hsize_t index, const std::vector<hsize_t>& row, hid_t memory_type,
               const void* data, const std::string& file, const std::string& name) {
  const std::string what = "cannot append to dataset '" + name + "'";
  std::vector<hsize_t> dims{index + 1}, start{index}, count{1};
  for (hsize_t extent : row) {
    dims.push_back(extent);
    start.push_back(0);
    count.push_back(extent);
  }
  check(H5Dset_extent(dataset, dims.data()), file, what);
  if (std::find(row.begin(), row.end(), hsize_t{0}) != row.end()) return;  // nothing to write

  const int rank = static_cast<int>(dims.size());
  Handle file_space = checked(H5Dget_space(dataset), H5Sclose, file, what);
  check(H5Sselect_hyperslab(file_space.get(), H5S_SELECT_SET, start.data(), nullptr, count.data(),
                            nullptr),
        file, what);
  Handle memory_space = checked(H5Screate_simple(rank, count.data(), nullptr), H5Sclose, file, what);
  check(H5Dwrite(dataset, memory_type, memory_space.get(), file_space.get(), H5P_DEFAULT, data),
        file, what);
}

// One H5MD time-dependent element: group with step, time and value.
struct Series {
  std::string path;  // for messages, e.g. "/particles/all/position"
  std::vector<hsize_t> row;
  hsize_t length = 0;
  Handle group, step, time, value;

  void create(hid_t parent, const std::string& parent_path, const std::string& name,
              std::vector<hsize_t> row_shape, hid_t value_type, const char* unit,
              hsize_t value_chunk_rows, const std::string& file) {
    path = parent_path + "/" + name;
    row = std::move(row_shape);
    group = create_group(parent, name, file);
    step = create_extensible(group.get(), "step", Types<std::int64_t>::file(), {}, kSamplesPerChunk,
                             file);
    time = create_extensible(group.get(), "time", Types<double>::file(), {}, kSamplesPerChunk, file);
    write_fixed_string(time.get(), "unit", "s", file);
    value = create_extensible(group.get(), "value", value_type, row, value_chunk_rows, file);
    if (unit) write_fixed_string(value.get(), "unit", unit, file);
  }

  void append(std::int64_t step_value, double time_value, hid_t memory_type, const void* data,
              const std::string& file) {
    write_row(step.get(), length, {}, Types<std::int64_t>::memory(), &step_value, file,
              path + "/step");
    write_row(time.get(), length, {}, Types<double>::memory(), &time_value, file, path + "/time");
    write_row(value.get(), length, row, memory_type, data, file, path + "/value");
    ++length;
  }

  // Opens an existing element and cuts it back to `keep` rows.
  void open_truncated(hid_t parent, const std::string& parent_path, const std::string& name,
                      std::vector<hsize_t> row_shape, hsize_t keep, const std::string& file) {
    path = parent_path + "/" + name;
    row = std::move(row_shape);
    group = checked(H5Gopen2(parent, name.c_str(), H5P_DEFAULT), H5Gclose, file,
                    "cannot open group '" + path + "'");
    auto open = [&](const char* leaf, const std::vector<hsize_t>& r) {
      const std::string what = path + "/" + leaf;
      Handle d = checked(H5Dopen2(group.get(), leaf, H5P_DEFAULT), H5Dclose, file,
                         "cannot open dataset '" + what + "'");
      Handle space = checked(H5Dget_space(d.get()), H5Sclose, file, "cannot read the shape of '" + what + "'");
      const int rank = check(H5Sget_simple_extent_ndims(space.get()), file, "cannot read the shape of '" + what + "'");
      std::vector<hsize_t> dims(static_cast<std::size_t>(rank));
      check(H5Sget_simple_extent_dims(space.get(), dims.data(), nullptr), file, "cannot read the shape of '" + what + "'");
      if (dims.size() != r.size() + 1 || !std::equal(r.begin(), r.end(), dims.begin() + 1))
        fail(file, "'" + what + "' does not have the layout this run writes");
      if (dims[0] < keep)
        fail(file, "'" + what + "' holds " + std::to_string(dims[0]) + " rows, the checkpoint expects at least " +
                       std::to_string(keep));
      dims[0] = keep;
      check(H5Dset_extent(d.get(), dims.data()), file, "cannot truncate '" + what + "'");
      return d;
    };
    step = open("step", {});
    time = open("time", {});
    value = open("value", row);
    length = keep;
  }
};

// ---- reading helpers --------------------------------------------------------

Handle open_file_readonly(const std::string& file) {
  return checked(H5Fopen(file.c_str(), H5F_ACC_RDONLY, H5P_DEFAULT), H5Fclose, file,
                 "cannot open for reading");
}

bool link_exists(hid_t parent, const std::string& name, const std::string& file) {
  return check(H5Lexists(parent, name.c_str(), H5P_DEFAULT), file,
               "cannot look up '" + name + "'") > 0;
}

Handle open_dataset(hid_t parent, const std::string& name, const std::string& file) {
  return checked(H5Dopen2(parent, name.c_str(), H5P_DEFAULT), H5Dclose, file,
                 "cannot open dataset '" + name + "'");
}

std::vector<hsize_t> dataset_dims(hid_t dataset, const std::string& file, const std::string& name) {
  const std::string what = "cannot read the shape of '" + name + "'";
  Handle space = checked(H5Dget_space(dataset), H5Sclose, file, what);
  const int rank = check(H5Sget_simple_extent_ndims(space.get()), file, what);
  std::vector<hsize_t> dims(static_cast<std::size_t>(rank));
  check(H5Sget_simple_extent_dims(space.get(), dims.data(), nullptr), file, what);
  return dims;
}

hsize_t leading_extent(hid_t dataset, const std::string& file, const std::string& name) {
  const std::vector<hsize_t> dims = dataset_dims(dataset, file, name);
  if (dims.empty()) fail(file, "'" + name + "' is a scalar, expected a series");
  return dims[0];
}

// Reads `rows` rows starting at `first` (every row is the full trailing shape).
template <class T>
std::vector<T> read_rows(hid_t dataset, hsize_t first, hsize_t rows, const std::string& file,
                         const std::string& name) {
  const std::string what = "cannot read dataset '" + name + "'";
  std::vector<hsize_t> dims = dataset_dims(dataset, file, name);
  if (dims.empty() || first + rows > dims[0]) fail(file, what + ": rows out of range");
  std::vector<hsize_t> start(dims.size(), 0), count = dims;
  start[0] = first;
  count[0] = rows;
  hsize_t total = 1;
  for (hsize_t c : count) total *= c;
  std::vector<T> out(total);
  if (total == 0) return out;

  Handle file_space = checked(H5Dget_space(dataset), H5Sclose, file, what);
  check(H5Sselect_hyperslab(file_space.get(), H5S_SELECT_SET, start.data(), nullptr, count.data(),
                            nullptr),
        file, what);
  Handle memory_space = checked(H5Screate_simple(static_cast<int>(count.size()), count.data(), nullptr),
                                H5Sclose, file, what);
  check(H5Dread(dataset, Types<T>::memory(), memory_space.get(), file_space.get(), H5P_DEFAULT,
                out.data()),
        file, what);
  return out;
}

constexpr std::array kElements = {"position", "velocity",         "angle",
                                  "angular_velocity", "radius", "id"};

// Opened trajectory: the particle elements and the number of complete frames.
struct Trajectory {
  std::string file_path;
  Handle file;
  std::map<std::string, Handle, std::less<>> values, steps, times;
  std::size_t n_particles = 0, n_frames = 0;

  explicit Trajectory(const std::string& path) : file_path(path), file(open_file_readonly(path)) {
    std::size_t frames = SIZE_MAX;
    for (const char* element : kElements) {
      const std::string base = std::string("/particles/all/") + element;
      for (auto [name, map] : {std::pair{"/value", &values}, std::pair{"/step", &steps},
                               std::pair{"/time", &times}}) {
        Handle dataset = open_dataset(file.get(), base + name, path);
        frames = std::min<std::size_t>(frames, leading_extent(dataset.get(), path, base + name));
        map->emplace(element, std::move(dataset));
      }
    }
    n_frames = frames;
    const std::vector<hsize_t> shape =
        dataset_dims(values.at("position").get(), path, "/particles/all/position/value");
    if (shape.size() != 3 || shape[2] != 2)
      fail(path, "/particles/all/position/value is not shaped [frames, N, 2]");
    n_particles = shape[1];
  }

  template <class T>
  std::vector<T> read(const std::map<std::string, Handle, std::less<>>& datasets,
                      const std::string& element, const char* leaf, hsize_t first,
                      hsize_t rows) const {
    return read_rows<T>(datasets.at(element).get(), first, rows, file_path,
                        "/particles/all/" + element + leaf);
  }
};

}  // namespace

// ---- writer -----------------------------------------------------------------

struct H5mdWriter::Impl {
  std::string path;
  std::size_t n = 0;
  Handle file;  // declared first: closed after every object inside it
  Handle parameters, observables_group;
  Series position, velocity, angle, angular_velocity, radius, id;
  std::map<std::string, Series, std::less<>> observables;
  std::size_t frames = 0;
  std::vector<double> pairs;  // interleaved (x, y) scratch for one frame

  bool reserved = false;  // the file may extend beyond its allocated end (see reserve)

  hid_t open_file() const {
    if (!file) throw std::runtime_error("HDF5 file '" + path + "': writer is closed");
    return file.get();
  }
  void flush() const {
    check(H5Fflush(open_file(), H5F_SCOPE_GLOBAL), path, "cannot flush");
  }
  // Makes sure `bytes` of file space exist beyond HDF5's allocated end, so that the next
  // append never needs new space (see "Full disk" above). Throws, before anything is
  // written, when the disk is full or a file size limit is reached.
  void reserve(std::uint64_t bytes, const std::string& what) {
    const hid_t f = open_file();
    haddr_t eoa = 0;
    check(H5Fget_eoa(f, &eoa), path, "cannot query the allocated size");
    void* handle = nullptr;
    check(H5Fget_vfd_handle(f, H5P_DEFAULT, &handle), path, "cannot get the file descriptor");
    const int fd = *static_cast<const int*>(handle);
    const int rc = ::posix_fallocate(fd, static_cast<off_t>(eoa), static_cast<off_t>(bytes));
    if (rc == 0) {
      reserved = true;
      return;
    }
    if (rc == EOPNOTSUPP || rc == EINVAL) return;  // no preallocation here: write unprotected
    throw std::runtime_error("HDF5 file '" + path + "': cannot write " + what + ": reserving " + byte_size(bytes) +
                             " failed (" + std::strerror(rc) +
                             "; the disk is full or a file size limit is reached)" +
                             (frames ? ". The " + std::to_string(frames) + " frame(s) written before stay readable"
                                     : std::string()));
  }
  void close() {
    if (!file) return;
    observables.clear();
    for (Series* s : {&position, &velocity, &angle, &angular_velocity, &radius, &id}) *s = Series{};
    observables_group.reset();
    parameters.reset();
    if (file.close() < 0) fail(path, "cannot close");
    if (reserved) cut_reservation();
  }
  // Cuts the unused reservation off a closed file: the file then ends where HDF5's
  // allocated space ends, as if nothing had been reserved.
  void cut_reservation() {
    reserved = false;
    Handle f(H5Fopen(path.c_str(), H5F_ACC_RDONLY, H5P_DEFAULT), H5Fclose);
    haddr_t eoa = 0;
    if (!f || H5Fget_eoa(f.get(), &eoa) < 0) return;  // best effort: trailing space is harmless
    f.close();
    struct stat st {};
    if (::stat(path.c_str(), &st) == 0 && static_cast<haddr_t>(st.st_size) > eoa)
      (void)::truncate(path.c_str(), static_cast<off_t>(eoa));
  }
};

H5mdWriter::H5mdWriter(const std::string& path, std::size_t n_particles, double width,
                       double height, const std::string& creator_version)
    : impl_(std::make_unique<Impl>()) {
  QuietErrors quiet;
  Impl& w = *impl_;
  w.path = path;
  w.n = n_particles;
  w.file = checked(H5Fcreate(path.c_str(), H5F_ACC_TRUNC, H5P_DEFAULT, H5P_DEFAULT), H5Fclose,
                   path, "cannot create file");
  w.reserve(kMetadataReserve, "the file layout");
  const hid_t root = w.file.get();

  {
    Handle h5md = create_group(root, "h5md", path);
    const int version[2] = {1, 1};
    write_numeric_attribute(h5md.get(), "version", version, 2, false, path);
    Handle author = create_group(h5md.get(), "author", path);
    write_fixed_string(author.get(), "name", "dempack", path);
    Handle creator = create_group(h5md.get(), "creator", path);
    write_fixed_string(creator.get(), "name", "dempack", path);
    write_fixed_string(creator.get(), "version", creator_version, path);
  }

  Handle particles = create_group(root, "particles", path);
  Handle all = create_group(particles.get(), "all", path);
  {
    Handle box = create_group(all.get(), "box", path);
    const int dimension = 2;
    write_numeric_attribute(box.get(), "dimension", &dimension, 1, true, path);
    write_fixed_strings(box.get(), "boundary", {"none", "none"}, false, path);
    const hsize_t dims[1] = {2};
    const double edges[2] = {width, height};
    Handle space = checked(H5Screate_simple(1, dims, nullptr), H5Sclose, path,
                           "cannot create dataset 'edges'");
    Handle dataset = checked(H5Dcreate2(box.get(), "edges", Types<double>::file(), space.get(),
                                        H5P_DEFAULT, H5P_DEFAULT, H5P_DEFAULT),
                             H5Dclose, path, "cannot create dataset 'edges'");
    check(H5Dwrite(dataset.get(), Types<double>::memory(), H5S_ALL, H5S_ALL, H5P_DEFAULT, edges),
          path, "cannot write dataset 'edges'");
    write_fixed_string(dataset.get(), "unit", "m", path);
  }

  const hsize_t n = n_particles;
  const std::string all_path = "/particles/all";
  const hid_t f64 = Types<double>::file();
  w.position.create(all.get(), all_path, "position", {n, 2}, f64, "m", 1, path);
  w.velocity.create(all.get(), all_path, "velocity", {n, 2}, f64, "m s-1", 1, path);
  w.angle.create(all.get(), all_path, "angle", {n}, f64, "rad", 1, path);
  w.angular_velocity.create(all.get(), all_path, "angular_velocity", {n}, f64, "rad s-1", 1, path);
  w.radius.create(all.get(), all_path, "radius", {n}, f64, "m", 1, path);
  w.id.create(all.get(), all_path, "id", {n}, Types<std::int64_t>::file(), nullptr, 1, path);

  w.observables_group = create_group(root, "observables", path);
  w.parameters = create_group(root, "parameters", path);
  w.flush();
}

H5mdWriter::H5mdWriter() : impl_(std::make_unique<Impl>()) {}

std::unique_ptr<H5mdWriter> H5mdWriter::reopen(const std::string& path, std::size_t n_particles,
                                               std::size_t frames, std::size_t samples) {
  QuietErrors quiet;
  std::unique_ptr<H5mdWriter> writer(new H5mdWriter());
  Impl& w = *writer->impl_;
  w.path = path;
  w.n = n_particles;
  w.file = checked(H5Fopen(path.c_str(), H5F_ACC_RDWR, H5P_DEFAULT), H5Fclose, path,
                   "cannot open for appending");
  w.frames = frames;
  w.reserve(kMetadataReserve, "the cut-back file");
  const hid_t root = w.file.get();
  Handle all = checked(H5Gopen2(root, "/particles/all", H5P_DEFAULT), H5Gclose, path,
                       "cannot open group '/particles/all'");
  const hsize_t n = n_particles;
  const std::string all_path = "/particles/all";
  const hsize_t keep = frames;
  w.position.open_truncated(all.get(), all_path, "position", {n, 2}, keep, path);
  w.velocity.open_truncated(all.get(), all_path, "velocity", {n, 2}, keep, path);
  w.angle.open_truncated(all.get(), all_path, "angle", {n}, keep, path);
  w.angular_velocity.open_truncated(all.get(), all_path, "angular_velocity", {n}, keep, path);
  w.radius.open_truncated(all.get(), all_path, "radius", {n}, keep, path);
  w.id.open_truncated(all.get(), all_path, "id", {n}, keep, path);
  w.observables_group = checked(H5Gopen2(root, "observables", H5P_DEFAULT), H5Gclose, path,
                                "cannot open group '/observables'");
  std::vector<std::string> names;
  check(H5Literate(w.observables_group.get(), H5_INDEX_NAME, H5_ITER_INC, nullptr,
                   [](hid_t, const char* name, const H5L_info_t*, void* out) -> herr_t {
                     static_cast<std::vector<std::string>*>(out)->push_back(name);
                     return 0;
                   },
                   &names),
        path, "cannot list '/observables'");
  for (const auto& name : names) {
    Series series;
    series.open_truncated(w.observables_group.get(), "/observables", name, {}, samples, path);
    w.observables.emplace(name, std::move(series));
  }
  w.parameters = checked(H5Gopen2(root, "parameters", H5P_DEFAULT), H5Gclose, path,
                         "cannot open group '/parameters'");
  w.flush();
  return writer;
}

H5mdWriter::~H5mdWriter() {
  try {
    close();
  } catch (const std::exception& e) {
    std::cerr << "dempack: warning: " << e.what() << '\n';
  }
}

void H5mdWriter::set_parameter(const std::string& key, const std::string& value) {
  QuietErrors quiet;
  impl_->open_file();
  write_variable_string(impl_->parameters.get(), key, value, impl_->path);
}

void H5mdWriter::set_parameter(const std::string& key, double value) {
  QuietErrors quiet;
  impl_->open_file();
  write_numeric_attribute(impl_->parameters.get(), key, &value, 1, true, impl_->path);
}

void H5mdWriter::append_frame(const FrameView& frame) {
  QuietErrors quiet;
  Impl& w = *impl_;
  w.open_file();
  const std::pair<const void*, const char*> fields[] = {
      {frame.x, "x"},         {frame.y, "y"},         {frame.vx, "vx"},
      {frame.vy, "vy"},       {frame.theta, "theta"}, {frame.omega, "omega"},
      {frame.radius, "radius"}, {frame.id, "id"}};
  if (w.n > 0)
    for (auto [pointer, name] : fields)
      if (!pointer)
        throw std::invalid_argument("H5mdWriter::append_frame: FrameView::" + std::string(name) +
                                    " is null");
  w.reserve(frame_reserve(w.n), "frame " + std::to_string(w.frames) + " (step " + std::to_string(frame.step) + ")");

  const hid_t f64 = Types<double>::memory();
  auto interleave = [&w](const double* a, const double* b) {
    w.pairs.resize(2 * w.n);
    for (std::size_t i = 0; i < w.n; ++i) {
      w.pairs[2 * i] = a[i];
      w.pairs[2 * i + 1] = b[i];
    }
    return w.pairs.data();
  };
  w.position.append(frame.step, frame.time, f64, interleave(frame.x, frame.y), w.path);
  w.velocity.append(frame.step, frame.time, f64, interleave(frame.vx, frame.vy), w.path);
  w.angle.append(frame.step, frame.time, f64, frame.theta, w.path);
  w.angular_velocity.append(frame.step, frame.time, f64, frame.omega, w.path);
  w.radius.append(frame.step, frame.time, f64, frame.radius, w.path);
  w.id.append(frame.step, frame.time, Types<std::int64_t>::memory(), frame.id, w.path);
  ++w.frames;
  w.flush();
}

void H5mdWriter::append_observable(const std::string& name, const std::string& unit,
                                   std::int64_t step, double time, double value) {
  QuietErrors quiet;
  Impl& w = *impl_;
  w.open_file();
  if (name.empty() || name.find('/') != std::string::npos)
    throw std::invalid_argument("H5mdWriter::append_observable: invalid observable name '" +
                                name + "'");
  w.reserve(kObservableReserve, "observable '" + name + "' (step " + std::to_string(step) + ")");
  auto it = w.observables.find(name);
  if (it == w.observables.end()) {
    Series series;
    series.create(w.observables_group.get(), "/observables", name, {}, Types<double>::file(),
                  unit.c_str(), kSamplesPerChunk, w.path);
    it = w.observables.emplace(name, std::move(series)).first;
  }
  it->second.append(step, time, Types<double>::memory(), &value, w.path);
  w.flush();
}

std::size_t H5mdWriter::frames_written() const { return impl_->frames; }

void H5mdWriter::flush() {
  QuietErrors quiet;
  impl_->flush();
}

void H5mdWriter::close() {
  QuietErrors quiet;
  impl_->close();
}

// ---- readers ----------------------------------------------------------------

TrajectoryInfo read_trajectory_info(const std::string& path) {
  QuietErrors quiet;
  const Trajectory t(path);
  TrajectoryInfo info;
  info.n_particles = t.n_particles;
  info.n_frames = t.n_frames;
  info.times = t.read<double>(t.times, "position", "/time", 0, t.n_frames);

  Handle edges = open_dataset(t.file.get(), "/particles/all/box/edges", path);
  const std::vector<double> box = read_rows<double>(edges.get(), 0, 2, path, "/particles/all/box/edges");
  info.width = box[0];
  info.height = box[1];
  return info;
}

Frame read_frame(const std::string& path, long long index) {
  QuietErrors quiet;
  const Trajectory t(path);
  const auto frames = static_cast<long long>(t.n_frames);
  const long long resolved = index < 0 ? frames + index : index;
  if (resolved < 0 || resolved >= frames)
    throw std::runtime_error("HDF5 file '" + path + "': frame index " + std::to_string(index) +
                             " out of range (file holds " + std::to_string(frames) + " frames)");
  const auto row = static_cast<hsize_t>(resolved);

  Frame frame;
  frame.step = t.read<std::int64_t>(t.steps, "position", "/step", row, 1).at(0);
  frame.time = t.read<double>(t.times, "position", "/time", row, 1).at(0);
  auto split = [&](const char* element, std::vector<double>& a, std::vector<double>& b) {
    const std::vector<double> pairs = t.read<double>(t.values, element, "/value", row, 1);
    a.resize(t.n_particles);
    b.resize(t.n_particles);
    for (std::size_t i = 0; i < t.n_particles; ++i) {
      a[i] = pairs[2 * i];
      b[i] = pairs[2 * i + 1];
    }
  };
  split("position", frame.x, frame.y);
  split("velocity", frame.vx, frame.vy);
  frame.theta = t.read<double>(t.values, "angle", "/value", row, 1);
  frame.omega = t.read<double>(t.values, "angular_velocity", "/value", row, 1);
  frame.radius = t.read<double>(t.values, "radius", "/value", row, 1);
  frame.id = t.read<std::int64_t>(t.values, "id", "/value", row, 1);
  for (const auto* v : {&frame.theta, &frame.omega, &frame.radius})
    if (v->size() != t.n_particles) fail(path, "particle elements disagree on the particle count");
  if (frame.id.size() != t.n_particles) fail(path, "particle elements disagree on the particle count");
  return frame;
}

bool read_observable(const std::string& path, const std::string& name, std::vector<double>& time,
                     std::vector<double>& value) {
  QuietErrors quiet;
  Handle file = open_file_readonly(path);
  if (name.empty() || name.find('/') != std::string::npos) return false;
  if (!link_exists(file.get(), "observables", path)) return false;
  Handle group = checked(H5Gopen2(file.get(), "observables", H5P_DEFAULT), H5Gclose, path,
                         "cannot open group '/observables'");
  if (!link_exists(group.get(), name, path)) return false;

  const std::string base = "/observables/" + name;
  Handle time_set = open_dataset(file.get(), base + "/time", path);
  Handle value_set = open_dataset(file.get(), base + "/value", path);
  const hsize_t samples = std::min(leading_extent(time_set.get(), path, base + "/time"),
                                   leading_extent(value_set.get(), path, base + "/value"));
  time = read_rows<double>(time_set.get(), 0, samples, path, base + "/time");
  value = read_rows<double>(value_set.get(), 0, samples, path, base + "/value");
  return true;
}

}  // namespace dempack
