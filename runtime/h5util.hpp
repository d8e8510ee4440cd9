// Small HDF5 helpers shared by the writers of analysis.h5 and ensemble.h5 (the
// trajectory writer, runtime/h5md.cpp, has its own extensible-dataset machinery):
// RAII ids, a guard that silences HDF5's own error printing, and a writer of 1-D
// datasets addressed by path (intermediate groups are created), every failure throwing
// std::runtime_error that names the file and the object.
#pragma once

#include <hdf5.h>

#include <algorithm>
#include <cstdint>
#include <cstring>
#include <stdexcept>
#include <string>
#include <utility>
#include <vector>

namespace dempack::h5 {

class H5Id {
 public:
  using Closer = herr_t (*)(hid_t);
  H5Id(hid_t id, Closer closer) : id_(id), closer_(closer) {}
  H5Id(const H5Id&) = delete;
  H5Id& operator=(const H5Id&) = delete;
  ~H5Id() {
    if (id_ >= 0) closer_(id_);
  }
  hid_t get() const { return id_; }
  herr_t close() {
    const herr_t status = id_ >= 0 ? closer_(id_) : 0;
    id_ = H5I_INVALID_HID;
    return status;
  }

 private:
  hid_t id_;
  Closer closer_;
};

class H5Quiet {  // HDF5 prints its error stack itself unless told not to
 public:
  H5Quiet() {
    H5Eget_auto2(H5E_DEFAULT, &func_, &data_);
    H5Eset_auto2(H5E_DEFAULT, nullptr, nullptr);
  }
  ~H5Quiet() { H5Eset_auto2(H5E_DEFAULT, func_, data_); }
  H5Quiet(const H5Quiet&) = delete;
  H5Quiet& operator=(const H5Quiet&) = delete;

 private:
  H5E_auto2_t func_ = nullptr;
  void* data_ = nullptr;
};

class H5Out {
 public:
  explicit H5Out(std::string path)
      : path_(std::move(path)),
        file_(H5Fcreate(path_.c_str(), H5F_ACC_TRUNC, H5P_DEFAULT, H5P_DEFAULT), H5Fclose),
        links_(H5Pcreate(H5P_LINK_CREATE), H5Pclose) {
    if (file_.get() < 0) fail("cannot create the file");
    if (links_.get() < 0 || H5Pset_create_intermediate_group(links_.get(), 1) < 0)
      fail("cannot set up group creation");
  }

  void doubles(const std::string& name, const std::vector<double>& v, const char* unit) {
    write(name, v.data(), v.size(), H5T_IEEE_F64LE, H5T_NATIVE_DOUBLE, unit);
  }
  void int64s(const std::string& name, const std::vector<std::int64_t>& v) {
    write(name, v.data(), v.size(), H5T_STD_I64LE, H5T_NATIVE_INT64, nullptr);
  }
  void counts(const std::string& name, const std::vector<std::size_t>& v) {
    std::vector<unsigned long long> u(v.begin(), v.end());
    write(name, u.data(), u.size(), H5T_STD_U64LE, H5T_NATIVE_ULLONG, nullptr);
  }
  void attribute(const std::string& object, const std::string& name, double value) {
    H5Id obj(H5Oopen(file_.get(), object.c_str(), H5P_DEFAULT), H5Oclose);
    if (obj.get() < 0) fail("cannot open '" + object + "'");
    H5Id space(H5Screate(H5S_SCALAR), H5Sclose);
    H5Id attr(H5Acreate2(obj.get(), name.c_str(), H5T_IEEE_F64LE, space.get(), H5P_DEFAULT,
                         H5P_DEFAULT),
              H5Aclose);
    if (attr.get() < 0 || H5Awrite(attr.get(), H5T_NATIVE_DOUBLE, &value) < 0)
      fail("cannot write attribute '" + name + "' of '" + object + "'");
  }
  void string_attribute(const std::string& object, const std::string& name, const std::string& value) {
    H5Id obj(H5Oopen(file_.get(), object.c_str(), H5P_DEFAULT), H5Oclose);
    if (obj.get() < 0) fail("cannot open '" + object + "'");
    H5Id type(H5Tcopy(H5T_C_S1), H5Tclose);
    H5Tset_size(type.get(), std::max<std::size_t>(1, value.size() + 1));
    H5Id space(H5Screate(H5S_SCALAR), H5Sclose);
    H5Id attr(H5Acreate2(obj.get(), name.c_str(), type.get(), space.get(), H5P_DEFAULT, H5P_DEFAULT), H5Aclose);
    std::vector<char> buf(value.begin(), value.end());
    buf.push_back('\0');
    if (attr.get() < 0 || H5Awrite(attr.get(), type.get(), buf.data()) < 0)
      fail("cannot write attribute '" + name + "' of '" + object + "'");
  }
  void group(const std::string& name) {
    H5Id g(H5Gcreate2(file_.get(), name.c_str(), links_.get(), H5P_DEFAULT, H5P_DEFAULT), H5Gclose);
    if (g.get() < 0) fail("cannot create group '" + name + "'");
  }
  void close() {
    if (file_.close() < 0) fail("cannot close (write) the file");
  }

 private:
  [[noreturn]] void fail(const std::string& what) const {
    throw std::runtime_error("HDF5 file '" + path_ + "': " + what);
  }
  void write(const std::string& name, const void* data, std::size_t n, hid_t file_type,
             hid_t memory_type, const char* unit) {
    const hsize_t dims[1] = {static_cast<hsize_t>(n)};
    H5Id space(H5Screate_simple(1, dims, nullptr), H5Sclose);
    H5Id set(H5Dcreate2(file_.get(), name.c_str(), file_type, space.get(), links_.get(),
                        H5P_DEFAULT, H5P_DEFAULT),
             H5Dclose);
    if (set.get() < 0) fail("cannot create dataset '" + name + "'");
    if (n > 0 && H5Dwrite(set.get(), memory_type, H5S_ALL, H5S_ALL, H5P_DEFAULT, data) < 0)
      fail("cannot write dataset '" + name + "'");
    if (unit) {
      H5Id type(H5Tcopy(H5T_C_S1), H5Tclose);
      H5Tset_size(type.get(), std::max<std::size_t>(1, std::strlen(unit)));
      H5Id aspace(H5Screate(H5S_SCALAR), H5Sclose);
      H5Id attr(H5Acreate2(set.get(), "unit", type.get(), aspace.get(), H5P_DEFAULT, H5P_DEFAULT),
                H5Aclose);
      if (attr.get() < 0 || H5Awrite(attr.get(), type.get(), unit) < 0)
        fail("cannot write the unit of '" + name + "'");
    }
  }

  std::string path_;
  H5Id file_;
  H5Id links_;
};

}  // namespace dempack::h5
