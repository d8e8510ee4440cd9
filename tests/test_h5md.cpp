// Tests for the H5MD trajectory writer/reader (runtime/h5md.hpp): exact round trips,
// the H5MD layout and attributes as seen through the raw HDF5 C API, error reporting,
// and readability of files whose writer never closed them.
#include "runtime/h5md.hpp"

#include <gtest/gtest.h>
#include <hdf5.h>
#include <sys/wait.h>
#include <unistd.h>

#include <bit>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <filesystem>
#include <limits>
#include <stdexcept>
#include <string>
#include <vector>

namespace dempack {
namespace {

constexpr std::size_t kN = 5;
constexpr double kWidth = 0.25, kHeight = 0.125;

// Values need not be physical; they exercise signed zero, subnormals, extremes and
// non-representable decimals, and large ids exercise the full int64 range.
struct Particles {
  std::int64_t step = 0;
  double time = 0;
  std::vector<double> x, y, vx, vy, theta, omega, radius;
  std::vector<std::int64_t> id;

  FrameView view() const {
    return {step, time, x.data(), y.data(), vx.data(), vy.data(),
            theta.data(), omega.data(), radius.data(), id.data()};
  }
};

Particles make_particles(int frame) {
  Particles p;
  p.step = 1000 * frame + 7;
  p.time = 0.1 * frame + 1.0 / 3.0;
  for (std::size_t i = 0; i < kN; ++i) {
    const double k = static_cast<double>(i) + 10.0 * frame;
    p.x.push_back(0.1 * k + 1e-17);
    p.y.push_back(std::sqrt(k + 2.0));
    p.vx.push_back(-k / 7.0);
    p.vy.push_back(std::nextafter(k, 1e9));
    p.theta.push_back(std::remainder(k * 2.718281828459045, 6.283185307179586));
    p.omega.push_back(std::exp(-k));
    p.radius.push_back(1e-3 * (1.0 + k / 3.0));
    p.id.push_back(static_cast<std::int64_t>(i) + frame * (std::int64_t{1} << 40));
  }
  p.x[0] = -0.0;
  p.y[1] = std::numeric_limits<double>::denorm_min();
  p.vx[2] = std::numeric_limits<double>::max();
  p.vy[3] = -std::numeric_limits<double>::min();
  p.id[4] = std::numeric_limits<std::int64_t>::min() + frame;
  return p;
}

void expect_bits_equal(const std::vector<double>& got, const std::vector<double>& want,
                       const char* what) {
  ASSERT_EQ(got.size(), want.size()) << what;
  for (std::size_t i = 0; i < want.size(); ++i)
    EXPECT_EQ(std::bit_cast<std::uint64_t>(got[i]), std::bit_cast<std::uint64_t>(want[i]))
        << what << "[" << i << "] = " << got[i] << ", expected " << want[i];
}

void expect_frame_equal(const Frame& got, const Particles& want) {
  EXPECT_EQ(got.step, want.step);
  EXPECT_EQ(std::bit_cast<std::uint64_t>(got.time), std::bit_cast<std::uint64_t>(want.time));
  expect_bits_equal(got.x, want.x, "x");
  expect_bits_equal(got.y, want.y, "y");
  expect_bits_equal(got.vx, want.vx, "vx");
  expect_bits_equal(got.vy, want.vy, "vy");
  expect_bits_equal(got.theta, want.theta, "theta");
  expect_bits_equal(got.omega, want.omega, "omega");
  expect_bits_equal(got.radius, want.radius, "radius");
  EXPECT_EQ(got.id, want.id);
}

// Minimal RAII for the raw-API checks below.
class Id {
 public:
  Id(hid_t id, herr_t (*closer)(hid_t)) : id_(id), closer_(closer) {
    if (id_ < 0) throw std::runtime_error("HDF5 call failed in test");
  }
  ~Id() { closer_(id_); }
  Id(const Id&) = delete;
  Id& operator=(const Id&) = delete;
  operator hid_t() const { return id_; }

 private:
  hid_t id_;
  herr_t (*closer_)(hid_t);
};

std::vector<std::string> read_string_attribute(hid_t object, const char* path, const char* name) {
  Id attr(H5Aopen_by_name(object, path, name, H5P_DEFAULT, H5P_DEFAULT), H5Aclose);
  Id type(H5Aget_type(attr), H5Tclose);
  Id space(H5Aget_space(attr), H5Sclose);
  EXPECT_EQ(H5Tget_class(type), H5T_STRING);
  const auto count = static_cast<std::size_t>(H5Sget_simple_extent_npoints(space));
  std::vector<std::string> out;
  if (H5Tis_variable_str(type) > 0) {
    std::vector<char*> texts(count, nullptr);
    EXPECT_GE(H5Aread(attr, type, texts.data()), 0);
    for (char* text : texts) {
      out.emplace_back(text);
      H5free_memory(text);
    }
  } else {
    const std::size_t width = H5Tget_size(type);
    std::vector<char> buffer(width * count);
    EXPECT_GE(H5Aread(attr, type, buffer.data()), 0);
    for (std::size_t i = 0; i < count; ++i)
      out.emplace_back(buffer.data() + i * width, strnlen(buffer.data() + i * width, width));
  }
  return out;
}

std::string read_unit(hid_t file, const std::string& path) {
  const auto units = read_string_attribute(file, path.c_str(), "unit");
  return units.size() == 1 ? units[0] : "<not one string>";
}

template <class T>
std::vector<T> read_numeric_attribute(hid_t object, const char* path, const char* name,
                                      hid_t memory_type) {
  Id attr(H5Aopen_by_name(object, path, name, H5P_DEFAULT, H5P_DEFAULT), H5Aclose);
  Id space(H5Aget_space(attr), H5Sclose);
  std::vector<T> out(static_cast<std::size_t>(H5Sget_simple_extent_npoints(space)));
  EXPECT_GE(H5Aread(attr, memory_type, out.data()), 0);
  return out;
}

bool attribute_exists(hid_t file, const std::string& path, const char* name) {
  return H5Aexists_by_name(file, path.c_str(), name, H5P_DEFAULT) > 0;
}

class H5md : public testing::Test {
 protected:
  void SetUp() override {
    const auto* info = testing::UnitTest::GetInstance()->current_test_info();
    path_ = testing::TempDir() + "dempack_h5md_" + info->name() + "_" +
            std::to_string(getpid()) + ".h5";
    std::filesystem::remove(path_);
  }
  void TearDown() override {
    EXPECT_EQ(H5Fget_obj_count(H5F_OBJ_ALL, H5F_OBJ_ALL), 0) << "HDF5 handles leaked";
    std::filesystem::remove(path_);
  }

  void write_frames(H5mdWriter& writer, int count) {
    for (int f = 0; f < count; ++f) writer.append_frame(make_particles(f).view());
  }

  std::string path_;
};

TEST_F(H5md, FramesRoundTripBitExact) {
  {
    H5mdWriter writer(path_, kN, kWidth, kHeight, "1.2.3");
    write_frames(writer, 3);
    EXPECT_EQ(writer.frames_written(), 3u);
    writer.close();
    writer.close();  // idempotent
    EXPECT_EQ(writer.frames_written(), 3u);
  }
  const TrajectoryInfo info = read_trajectory_info(path_);
  EXPECT_EQ(info.n_particles, kN);
  EXPECT_EQ(info.n_frames, 3u);
  EXPECT_EQ(info.width, kWidth);
  EXPECT_EQ(info.height, kHeight);
  expect_bits_equal(info.times,
                    {make_particles(0).time, make_particles(1).time, make_particles(2).time},
                    "times");
  for (int f = 0; f < 3; ++f) {
    SCOPED_TRACE("frame " + std::to_string(f));
    expect_frame_equal(read_frame(path_, f), make_particles(f));
  }
}

TEST_F(H5md, NegativeIndexCountsFromTheEndAndOutOfRangeThrows) {
  {
    H5mdWriter writer(path_, kN, kWidth, kHeight, "1.2.3");
    write_frames(writer, 3);
  }
  expect_frame_equal(read_frame(path_, -1), make_particles(2));
  expect_frame_equal(read_frame(path_, -3), make_particles(0));
  EXPECT_THROW(read_frame(path_, 3), std::runtime_error);
  EXPECT_THROW(read_frame(path_, -4), std::runtime_error);
}

TEST_F(H5md, EmptyTrajectoryHasNoFrames) {
  { H5mdWriter writer(path_, kN, kWidth, kHeight, "1.2.3"); }
  const TrajectoryInfo info = read_trajectory_info(path_);
  EXPECT_EQ(info.n_particles, kN);
  EXPECT_EQ(info.n_frames, 0u);
  EXPECT_TRUE(info.times.empty());
  EXPECT_THROW(read_frame(path_, -1), std::runtime_error);
}

TEST_F(H5md, LayoutFollowsH5md) {
  {
    H5mdWriter writer(path_, kN, kWidth, kHeight, "1.2.3");
    write_frames(writer, 3);
  }
  Id file(H5Fopen(path_.c_str(), H5F_ACC_RDONLY, H5P_DEFAULT), H5Fclose);

  EXPECT_EQ(read_numeric_attribute<int>(file, "/h5md", "version", H5T_NATIVE_INT),
            (std::vector<int>{1, 1}));
  EXPECT_EQ(read_string_attribute(file, "/h5md/author", "name"),
            std::vector<std::string>{"dempack"});
  EXPECT_EQ(read_string_attribute(file, "/h5md/creator", "name"),
            std::vector<std::string>{"dempack"});
  EXPECT_EQ(read_string_attribute(file, "/h5md/creator", "version"),
            std::vector<std::string>{"1.2.3"});

  EXPECT_EQ(read_numeric_attribute<int>(file, "/particles/all/box", "dimension", H5T_NATIVE_INT),
            std::vector<int>{2});
  EXPECT_EQ(read_string_attribute(file, "/particles/all/box", "boundary"),
            (std::vector<std::string>{"none", "none"}));
  {
    Id edges(H5Dopen2(file, "/particles/all/box/edges", H5P_DEFAULT), H5Dclose);
    double values[2] = {};
    ASSERT_GE(H5Dread(edges, H5T_NATIVE_DOUBLE, H5S_ALL, H5S_ALL, H5P_DEFAULT, values), 0);
    EXPECT_EQ(values[0], kWidth);
    EXPECT_EQ(values[1], kHeight);
    EXPECT_EQ(read_unit(file, "/particles/all/box/edges"), "m");
  }

  struct Expected {
    const char* name;
    std::vector<hsize_t> dims;
    const char* unit;  // nullptr: no unit attribute
  };
  const Expected elements[] = {{"position", {3, kN, 2}, "m"},
                               {"velocity", {3, kN, 2}, "m s-1"},
                               {"angle", {3, kN}, "rad"},
                               {"angular_velocity", {3, kN}, "rad s-1"},
                               {"radius", {3, kN}, "m"},
                               {"id", {3, kN}, nullptr}};
  for (const auto& e : elements) {
    SCOPED_TRACE(e.name);
    const std::string base = std::string("/particles/all/") + e.name;
    Id value(H5Dopen2(file, (base + "/value").c_str(), H5P_DEFAULT), H5Dclose);
    Id space(H5Dget_space(value), H5Sclose);
    const int rank = H5Sget_simple_extent_ndims(space);
    ASSERT_EQ(rank, static_cast<int>(e.dims.size()));
    std::vector<hsize_t> dims(rank), maxdims(rank), chunk(rank);
    H5Sget_simple_extent_dims(space, dims.data(), maxdims.data());
    EXPECT_EQ(dims, e.dims);
    EXPECT_EQ(maxdims[0], H5S_UNLIMITED);
    Id props(H5Dget_create_plist(value), H5Pclose);
    ASSERT_EQ(H5Pget_layout(props), H5D_CHUNKED);
    ASSERT_EQ(H5Pget_chunk(props, rank, chunk.data()), rank);
    EXPECT_EQ(chunk[0], 1u);  // one frame per chunk

    Id type(H5Dget_type(value), H5Tclose);
    if (e.unit) {
      EXPECT_EQ(H5Tget_class(type), H5T_FLOAT);
      EXPECT_EQ(read_unit(file, base + "/value"), e.unit);
    } else {
      EXPECT_EQ(H5Tget_class(type), H5T_INTEGER);
      EXPECT_EQ(H5Tget_sign(type), H5T_SGN_2);
      EXPECT_FALSE(attribute_exists(file, base + "/value", "unit"));
    }
    EXPECT_EQ(H5Tget_size(type), 8u);
    EXPECT_EQ(read_unit(file, base + "/time"), "s");

    Id steps(H5Dopen2(file, (base + "/step").c_str(), H5P_DEFAULT), H5Dclose);
    std::int64_t step_values[3] = {};
    ASSERT_GE(H5Dread(steps, H5T_NATIVE_INT64, H5S_ALL, H5S_ALL, H5P_DEFAULT, step_values), 0);
    for (int f = 0; f < 3; ++f) EXPECT_EQ(step_values[f], make_particles(f).step);
  }
}

TEST_F(H5md, ObservablesRoundTrip) {
  {
    H5mdWriter writer(path_, kN, kWidth, kHeight, "1.2.3");
    for (int k = 0; k < 4; ++k) {
      writer.append_observable("kinetic_energy", "J", 10 * k, 0.5 * k, 1.0 / (k + 3));
      if (k % 2 == 0) writer.append_observable("packing_fraction", "1", 10 * k, 0.5 * k, 0.8 + k);
    }
  }
  std::vector<double> time, value;
  ASSERT_TRUE(read_observable(path_, "kinetic_energy", time, value));
  expect_bits_equal(time, {0.0, 0.5, 1.0, 1.5}, "time");
  expect_bits_equal(value, {1.0 / 3, 1.0 / 4, 1.0 / 5, 1.0 / 6}, "value");
  ASSERT_TRUE(read_observable(path_, "packing_fraction", time, value));
  expect_bits_equal(time, {0.0, 1.0}, "time");
  expect_bits_equal(value, {0.8, 2.8}, "value");

  time = value = {42.0};
  EXPECT_FALSE(read_observable(path_, "pressure", time, value));
  EXPECT_FALSE(read_observable(path_, "", time, value));

  Id file(H5Fopen(path_.c_str(), H5F_ACC_RDONLY, H5P_DEFAULT), H5Fclose);
  EXPECT_EQ(read_unit(file, "/observables/kinetic_energy/value"), "J");
  EXPECT_EQ(read_unit(file, "/observables/kinetic_energy/time"), "s");
  Id steps(H5Dopen2(file, "/observables/kinetic_energy/step", H5P_DEFAULT), H5Dclose);
  std::int64_t step_values[4] = {};
  ASSERT_GE(H5Dread(steps, H5T_NATIVE_INT64, H5S_ALL, H5S_ALL, H5P_DEFAULT, step_values), 0);
  EXPECT_EQ(step_values[3], 30);
}

TEST_F(H5md, ParametersAreAttributesAndCanBeOverwritten) {
  const std::string toml = "[scene]\nname = \"pile\"\n# comment with \"quotes\" and unicode \u00e9\n";
  {
    H5mdWriter writer(path_, kN, kWidth, kHeight, "1.2.3");
    writer.set_parameter("scene", std::string("first"));
    writer.set_parameter("scene", std::string("pile"));
    writer.set_parameter("toml", toml);
    writer.set_parameter("empty", std::string());
    writer.set_parameter("large", std::string(200000, 'x'));  // beyond the 64 KiB header limit
    writer.set_parameter("dt", 1e-6);
    writer.set_parameter("dt", 2.5e-6);
    writer.set_parameter("seed", 42.0);
    writer.set_parameter("seed", std::string("forty-two"));  // type may change on overwrite
  }
  Id file(H5Fopen(path_.c_str(), H5F_ACC_RDONLY, H5P_DEFAULT), H5Fclose);
  EXPECT_EQ(read_string_attribute(file, "/parameters", "scene"), std::vector<std::string>{"pile"});
  EXPECT_EQ(read_string_attribute(file, "/parameters", "toml"), std::vector<std::string>{toml});
  EXPECT_EQ(read_string_attribute(file, "/parameters", "empty"), std::vector<std::string>{""});
  EXPECT_EQ(read_string_attribute(file, "/parameters", "large").at(0).size(), 200000u);
  EXPECT_EQ(read_string_attribute(file, "/parameters", "seed"),
            std::vector<std::string>{"forty-two"});
  EXPECT_EQ(read_numeric_attribute<double>(file, "/parameters", "dt", H5T_NATIVE_DOUBLE),
            std::vector<double>{2.5e-6});
}

TEST_F(H5md, UnwritablePathThrowsNamingThePath) {
  const std::string bad = testing::TempDir() + "dempack_no_such_dir_" + std::to_string(getpid()) +
                          "/trajectory.h5";
  try {
    H5mdWriter writer(bad, kN, kWidth, kHeight, "1.2.3");
    FAIL() << "constructor did not throw";
  } catch (const std::runtime_error& e) {
    EXPECT_NE(std::string(e.what()).find(bad), std::string::npos) << e.what();
  }
}

TEST_F(H5md, ReadingAMissingFileThrowsNamingThePath) {
  for (auto read : {+[](const std::string& p) { read_trajectory_info(p); },
                    +[](const std::string& p) { read_frame(p, 0); },
                    +[](const std::string& p) {
                      std::vector<double> t, v;
                      read_observable(p, "x", t, v);
                    }}) {
    try {
      read(path_);
      ADD_FAILURE() << "no exception";
    } catch (const std::runtime_error& e) {
      EXPECT_NE(std::string(e.what()).find(path_), std::string::npos) << e.what();
    }
  }
}

TEST_F(H5md, ClosedWriterRejectsAppendsAndBadFramesAreRejected) {
  H5mdWriter writer(path_, kN, kWidth, kHeight, "1.2.3");
  Particles p = make_particles(0);
  FrameView view = p.view();
  view.omega = nullptr;
  EXPECT_THROW(writer.append_frame(view), std::invalid_argument);
  EXPECT_THROW(writer.append_observable("a/b", "J", 0, 0.0, 1.0), std::invalid_argument);
  writer.close();
  EXPECT_THROW(writer.append_frame(p.view()), std::runtime_error);
  EXPECT_THROW(writer.append_observable("e", "J", 0, 0.0, 1.0), std::runtime_error);
  EXPECT_THROW(writer.set_parameter("dt", 1.0), std::runtime_error);
  EXPECT_EQ(read_trajectory_info(path_).n_frames, 0u);
}

TEST_F(H5md, FramesReadableWhileWriterIsOpen) {
  H5mdWriter writer(path_, kN, kWidth, kHeight, "1.2.3");
  write_frames(writer, 2);
  EXPECT_EQ(read_trajectory_info(path_).n_frames, 2u);
  expect_frame_equal(read_frame(path_, -1), make_particles(1));
  writer.append_frame(make_particles(2).view());
  EXPECT_EQ(read_trajectory_info(path_).n_frames, 3u);
}

TEST_F(H5md, FramesReadableAfterDestructionWithoutClose) {
  {
    H5mdWriter writer(path_, kN, kWidth, kHeight, "1.2.3");
    write_frames(writer, 3);
    writer.append_observable("kinetic_energy", "J", 0, 0.0, 1.5);
  }
  EXPECT_EQ(read_trajectory_info(path_).n_frames, 3u);
  expect_frame_equal(read_frame(path_, 2), make_particles(2));
  std::vector<double> time, value;
  EXPECT_TRUE(read_observable(path_, "kinetic_energy", time, value));
}

TEST_F(H5md, FlushedFileOfAKilledWriterIsReadable) {
  const pid_t child = fork();
  ASSERT_GE(child, 0);
  if (child == 0) {
    int status = 1;
    try {
      auto* writer = new H5mdWriter(path_, kN, kWidth, kHeight, "1.2.3");  // never closed
      writer->set_parameter("scene", std::string("killed"));
      writer->append_frame(make_particles(0).view());
      writer->append_frame(make_particles(1).view());
      writer->append_observable("kinetic_energy", "J", 7, 0.25, 3.0);
      writer->flush();
      status = 0;
    } catch (...) {
    }
    _exit(status);
  }
  int status = 0;
  ASSERT_EQ(waitpid(child, &status, 0), child);
  ASSERT_TRUE(WIFEXITED(status));
  ASSERT_EQ(WEXITSTATUS(status), 0);

  const TrajectoryInfo info = read_trajectory_info(path_);
  EXPECT_EQ(info.n_particles, kN);
  ASSERT_EQ(info.n_frames, 2u);
  EXPECT_EQ(info.width, kWidth);
  expect_frame_equal(read_frame(path_, 0), make_particles(0));
  expect_frame_equal(read_frame(path_, -1), make_particles(1));
  std::vector<double> time, value;
  ASSERT_TRUE(read_observable(path_, "kinetic_energy", time, value));
  EXPECT_EQ(time, std::vector<double>{0.25});
  EXPECT_EQ(value, std::vector<double>{3.0});
}

}  // namespace
}  // namespace dempack
