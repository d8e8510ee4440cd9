// Trajectory output in HDF5 following the H5MD 1.1 conventions.
//
// Layout written (all datasets chunked and extensible along the frame axis):
//   /h5md                      attrs version = [1, 1]; groups author (name), creator (name, version)
//   /particles/all/box         attrs dimension = 2, boundary = ["none", "none"];
//                              dataset edges [W, H] (m, attribute unit = "m")
//   /particles/all/<element>/{step,time,value}   for element in
//       position [frames, N, 2] m, velocity [frames, N, 2] m s-1,
//       angle [frames, N] rad, angular_velocity [frames, N] rad s-1,
//       radius [frames, N] m, id [frames, N] (int64, no unit)
//     step: int64 [frames], time: double [frames] (unit "s"); value has attribute "unit".
//   /observables/<name>/{step,time,value}  scalar time series, value [samples] with unit
//   /parameters                attrs: scene name, seed, dt, and the scene TOML text
// Every particle array is given in id order (row k = particle with id k).
// After each append the file is flushed, so completed frames stay readable if the
// process dies later.
#pragma once

#include <cstdint>
#include <memory>
#include <string>
#include <vector>

namespace dempack {

struct FrameView {  // borrowed arrays, all length N, in id order
  std::int64_t step = 0;
  double time = 0;
  const double* x = nullptr;
  const double* y = nullptr;
  const double* vx = nullptr;
  const double* vy = nullptr;
  const double* theta = nullptr;
  const double* omega = nullptr;
  const double* radius = nullptr;
  const std::int64_t* id = nullptr;
};

class H5mdWriter {
 public:
  // Creates (truncates) `path`. Throws std::runtime_error naming the path on failure.
  H5mdWriter(const std::string& path, std::size_t n_particles, double width, double height,
             const std::string& creator_version);
  // Reopens an existing trajectory written by this class for appending (resume after
  // a checkpoint): checks the layout (N particles), and cuts every particle element
  // back to `frames` frames and every observable to `samples` samples, dropping
  // anything written after the checkpoint. Throws std::runtime_error if the file holds
  // fewer frames or samples than that, or a different layout.
  static std::unique_ptr<H5mdWriter> reopen(const std::string& path, std::size_t n_particles, std::size_t frames,
                                            std::size_t samples);
  ~H5mdWriter();
  H5mdWriter(const H5mdWriter&) = delete;
  H5mdWriter& operator=(const H5mdWriter&) = delete;

  // String attributes on /parameters (scene name, TOML text, ...) and numeric ones.
  void set_parameter(const std::string& key, const std::string& value);
  void set_parameter(const std::string& key, double value);

  void append_frame(const FrameView& frame);
  // Appends one sample to /observables/<name> (created on first use with `unit`).
  void append_observable(const std::string& name, const std::string& unit, std::int64_t step,
                         double time, double value);
  std::size_t frames_written() const;
  void flush();
  void close();  // idempotent; the destructor calls it

 private:
  H5mdWriter();
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

// Reader used by tests and `dempack analyze`: loads one frame (index < 0 counts from the end).
struct Frame {
  std::int64_t step = 0;
  double time = 0;
  std::vector<double> x, y, vx, vy, theta, omega, radius;
  std::vector<std::int64_t> id;
};
struct TrajectoryInfo {
  std::size_t n_particles = 0, n_frames = 0;
  double width = 0, height = 0;
  std::vector<double> times;
};
TrajectoryInfo read_trajectory_info(const std::string& path);
Frame read_frame(const std::string& path, long long index);
// Reads an observable series; returns false if it does not exist.
bool read_observable(const std::string& path, const std::string& name, std::vector<double>& time,
                     std::vector<double>& value);

}  // namespace dempack
