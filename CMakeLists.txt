cmake_minimum_required(VERSION 3.20)
project(dempack VERSION 0.1.0 LANGUAGES C CXX)

# ---- options ---------------------------------------------------------------
option(DEMPACK_NATIVE "Compile for the host's vector instructions (-march=native)" ON)
option(DEMPACK_BUILD_TESTS "Build the GoogleTest suite" ON)
option(DEMPACK_BUILD_BENCH "Build the Google Benchmark suite" ON)
set(DEMPACK_ARCH "" CACHE STRING "Explicit -march value for portable builds (e.g. x86-64-v3); overrides DEMPACK_NATIVE")

if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "Build type" FORCE)
endif()

set(CMAKE_CXX_STANDARD 20)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
set(CMAKE_EXPORT_COMPILE_COMMANDS ON)

# ---- dependencies (Debian packages, see scripts/setup.sh) -------------------
find_package(Eigen3 3.3 REQUIRED NO_MODULE)
find_package(xsimd REQUIRED)
# Debian's xsimd target names the optional xtl library as a link dependency; dempack
# does not use xtl, so stand in an empty target when it is not installed.
if(NOT TARGET xtl)
  add_library(xtl INTERFACE IMPORTED)
endif()
find_package(TBB REQUIRED)
find_package(HDF5 REQUIRED COMPONENTS C)
find_package(CLI11 REQUIRED)
find_package(toml11 REQUIRED)
find_package(nlohmann_json 3 REQUIRED)

# ---- flags -----------------------------------------------------------------
# -ffp-contract=off everywhere: results must not depend on whether the compiler
# fused a multiply-add (determinism, see ARCHITECTURE.md). No -ffast-math.
set(DEMPACK_FLAGS -ffp-contract=off -fno-math-errno)
if(DEMPACK_ARCH)
  list(APPEND DEMPACK_FLAGS -march=${DEMPACK_ARCH})
elseif(DEMPACK_NATIVE)
  list(APPEND DEMPACK_FLAGS -march=native)
endif()
set(CMAKE_CXX_FLAGS_RELEASE "-O3 -DNDEBUG")

# ---- core library ----------------------------------------------------------
file(GLOB DEMPACK_CORE_SOURCES CONFIGURE_DEPENDS
     ${PROJECT_SOURCE_DIR}/kernels/*.cpp
     ${PROJECT_SOURCE_DIR}/runtime/*.cpp
     ${PROJECT_SOURCE_DIR}/analysis/*.cpp)
add_library(dempack_core STATIC ${DEMPACK_CORE_SOURCES})
# GCC 12's SLP vectorizer fuses the scalar reference's adjacent fx/fy results into
# vfmaddsub even under -ffp-contract=off, and the reference must match the SIMD kernel
# bit for bit (tests/test_contact.cpp). No other translation unit holds a fused op
# (checked with objdump when this was found).
if(CMAKE_CXX_COMPILER_ID STREQUAL "GNU")
  set_source_files_properties(${PROJECT_SOURCE_DIR}/kernels/pair_kernel.cpp PROPERTIES COMPILE_OPTIONS -fno-tree-slp-vectorize)
endif()
target_include_directories(dempack_core PUBLIC ${PROJECT_SOURCE_DIR})
target_compile_options(dempack_core PUBLIC ${DEMPACK_FLAGS} -Wall -Wextra
                       $<$<CXX_COMPILER_ID:GNU>:-Wno-maybe-uninitialized>)
string(REPLACE ";" " " DEMPACK_FLAGS_STR "${DEMPACK_FLAGS}")
set(DEMPACK_BUILD_INFO "${CMAKE_CXX_COMPILER_ID} ${CMAKE_CXX_COMPILER_VERSION} ${CMAKE_BUILD_TYPE} ${DEMPACK_FLAGS_STR}")
configure_file(${PROJECT_SOURCE_DIR}/runtime/build_info.hpp.in ${PROJECT_BINARY_DIR}/generated/dempack_build_info.hpp @ONLY)
target_include_directories(dempack_core PUBLIC ${PROJECT_BINARY_DIR}/generated)
target_include_directories(dempack_core SYSTEM PUBLIC ${HDF5_INCLUDE_DIRS})
target_link_libraries(dempack_core PUBLIC Eigen3::Eigen xsimd TBB::tbb ${HDF5_C_LIBRARIES}
                      toml11::toml11 nlohmann_json::nlohmann_json)

# ---- command line ----------------------------------------------------------
add_executable(dempack app/main.cpp)
target_link_libraries(dempack PRIVATE dempack_core CLI11::CLI11)

# ---- tests and benchmarks --------------------------------------------------
if(DEMPACK_BUILD_TESTS)
  enable_testing()
  find_package(GTest REQUIRED)
  file(GLOB DEMPACK_TEST_SOURCES CONFIGURE_DEPENDS ${PROJECT_SOURCE_DIR}/tests/*.cpp)
  add_executable(dempack_tests ${DEMPACK_TEST_SOURCES})
  target_link_libraries(dempack_tests PRIVATE dempack_core GTest::gtest GTest::gtest_main)
  target_compile_definitions(dempack_tests PRIVATE DEMPACK_SOURCE_DIR="${PROJECT_SOURCE_DIR}"
                             DEMPACK_BINARY="$<TARGET_FILE:dempack>")
  add_dependencies(dempack_tests dempack)
  include(GoogleTest)
  gtest_discover_tests(dempack_tests DISCOVERY_TIMEOUT 60 PROPERTIES TIMEOUT 600)
endif()

if(DEMPACK_BUILD_BENCH)
  find_package(benchmark REQUIRED)
  file(GLOB DEMPACK_BENCH_SOURCES CONFIGURE_DEPENDS ${PROJECT_SOURCE_DIR}/bench/*.cpp)
  if(DEMPACK_BENCH_SOURCES)
    add_executable(dempack_bench ${DEMPACK_BENCH_SOURCES})
    target_link_libraries(dempack_bench PRIVATE dempack_core benchmark::benchmark)
    target_compile_definitions(dempack_bench PRIVATE DEMPACK_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
    if(DEMPACK_BUILD_TESTS)
      # Smoke test only (small N, minimal time): benchmarks must run, speed is not asserted.
      add_test(NAME bench_smoke COMMAND dempack_bench --benchmark_min_time=0.01)
      set_tests_properties(bench_smoke PROPERTIES TIMEOUT 300
                           ENVIRONMENT "DEMPACK_BENCH_N=300;DEMPACK_BENCH_WARM_MS=1")
      # The same with pairs owned by slot, the rule from 12000 disks on: its rebuild
      # benchmark once threw on a list built under the other rule.
      add_test(NAME bench_smoke_slot_owner
               COMMAND dempack_bench --benchmark_min_time=0.01 --benchmark_filter=BM_Step/|BM_PairKernel|BM_NeighborBuild)
      set_tests_properties(bench_smoke_slot_owner PROPERTIES TIMEOUT 300
                           ENVIRONMENT "DEMPACK_BENCH_N=300;DEMPACK_BENCH_WARM_MS=1;DEMPACK_BENCH_OWNER=2")
      find_package(Python3 COMPONENTS Interpreter)
      if(Python3_Interpreter_FOUND)
        # The LAMMPS comparison's log parser and tables (it runs no engine).
        add_test(NAME compare_lammps_self_test
                 COMMAND ${Python3_EXECUTABLE} ${PROJECT_SOURCE_DIR}/bench/compare_lammps.py --self-test)
      endif()
    endif()
  endif()
endif()
