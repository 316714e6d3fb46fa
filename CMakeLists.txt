cmake_minimum_required(VERSION 3.18)
project(tsfm VERSION 0.1.0 DESCRIPTION "Self-supervised depth and ego-motion from thermal video"
        LANGUAGES CXX)

if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "Build type" FORCE)
endif()

set(TSFM_TOP_LEVEL OFF)
if(CMAKE_SOURCE_DIR STREQUAL PROJECT_SOURCE_DIR)
  set(TSFM_TOP_LEVEL ON)
endif()

option(TSFM_NATIVE "Compile for this machine's CPU (-march=native)" ON)
option(TSFM_BUILD_TESTS "Build the tests" ${TSFM_TOP_LEVEL})
option(TSFM_BUILD_BENCH "Build the benchmarks" ${TSFM_TOP_LEVEL})
option(TSFM_BUILD_EXAMPLES "Build the example programs" ${TSFM_TOP_LEVEL})
option(TSFM_FUZZ "Build the libFuzzer harnesses of tests/fuzz (clang; scripts/fuzz)" OFF)
option(TSFM_SANITIZE "Build everything under AddressSanitizer and UBSan (scripts/test --sanitize)"
       OFF)
if(TSFM_SANITIZE)
  add_compile_options(-fsanitize=address,undefined -fno-sanitize-recover=all
                      -fno-omit-frame-pointer -g1)
  add_link_options(-fsanitize=address,undefined)
endif()

include(GNUInstallDirs)
list(APPEND CMAKE_MODULE_PATH ${PROJECT_SOURCE_DIR}/cmake)
include(tsfmDependencies)  # Eigen3, OpenMP, nlohmann_json, stb

add_library(tsfm INTERFACE)
add_library(tsfm::tsfm ALIAS tsfm)
target_compile_features(tsfm INTERFACE cxx_std_17)
target_include_directories(tsfm INTERFACE
  $<BUILD_INTERFACE:${PROJECT_SOURCE_DIR}/include>
  $<INSTALL_INTERFACE:${CMAKE_INSTALL_INCLUDEDIR}>)
target_link_libraries(tsfm INTERFACE Eigen3::Eigen OpenMP::OpenMP_CXX nlohmann_json::nlohmann_json
                      tsfm::stb)
if(TSFM_NATIVE)
  target_compile_options(tsfm INTERFACE -march=native)
endif()

# ---- optional: data-parallel training over MPI (tsfm/train/mpi.hpp, tsfm-train under mpirun) ----
find_package(MPI COMPONENTS CXX QUIET)
option(TSFM_MPI "Data-parallel training over MPI (found: ${MPI_CXX_FOUND})" ${MPI_CXX_FOUND})
if(TSFM_MPI)
  if(NOT MPI_CXX_FOUND)
    message(FATAL_ERROR "TSFM_MPI is ON but no MPI was found: apt-get install libopenmpi-dev "
                        "openmpi-bin, or configure with -DTSFM_MPI=OFF")
  endif()
  add_library(tsfm_mpi INTERFACE)
  add_library(tsfm::mpi ALIAS tsfm_mpi)
  target_link_libraries(tsfm_mpi INTERFACE tsfm::tsfm MPI::MPI_CXX)
  target_compile_definitions(tsfm_mpi INTERFACE TSFM_HAVE_MPI)
  message(STATUS "tsfm: MPI ${MPI_CXX_VERSION} (${MPIEXEC_EXECUTABLE}): data-parallel training on")
else()
  message(STATUS "tsfm: no MPI: tsfm-train runs as one process")
endif()

# ---- install: headers and a package config for find_package(tsfm CONFIG) ----
include(CMakePackageConfigHelpers)
install(DIRECTORY include/tsfm DESTINATION ${CMAKE_INSTALL_INCLUDEDIR})
install(TARGETS tsfm EXPORT tsfmTargets)
install(EXPORT tsfmTargets NAMESPACE tsfm:: DESTINATION ${CMAKE_INSTALL_LIBDIR}/cmake/tsfm)
configure_package_config_file(cmake/tsfmConfig.cmake.in
  ${PROJECT_BINARY_DIR}/tsfmConfig.cmake INSTALL_DESTINATION ${CMAKE_INSTALL_LIBDIR}/cmake/tsfm)
write_basic_package_version_file(${PROJECT_BINARY_DIR}/tsfmConfigVersion.cmake
  COMPATIBILITY SameMinorVersion ARCH_INDEPENDENT)
install(FILES ${PROJECT_BINARY_DIR}/tsfmConfig.cmake ${PROJECT_BINARY_DIR}/tsfmConfigVersion.cmake
        cmake/tsfmDependencies.cmake DESTINATION ${CMAKE_INSTALL_LIBDIR}/cmake/tsfm)

# ---- the compiled helper of the project's own tools, tests and benchmarks ----
# Users include the headers and need none of this. The project's targets link tsfm_compiled,
# which defines TSFM_COMPILED: the headers then declare the heavy float and double kernels
# `extern template` and see stb's declarations only, and src/ compiles each of them once.
if(TSFM_BUILD_TESTS OR TSFM_BUILD_EXAMPLES OR TSFM_BUILD_BENCH)
  add_library(tsfm_compiled STATIC src/stb.cpp src/kernels_conv.cpp src/kernels_warp.cpp
              src/kernels_loss.cpp)
  target_link_libraries(tsfm_compiled PUBLIC tsfm::tsfm)
  target_compile_definitions(tsfm_compiled PUBLIC TSFM_COMPILED)
  target_compile_options(tsfm_compiled PRIVATE -Wno-maybe-uninitialized)
endif()

if(TSFM_BUILD_TESTS)
  enable_testing()
  add_subdirectory(tests)
endif()
if(TSFM_BUILD_BENCH)
  add_subdirectory(bench)
endif()
if(TSFM_BUILD_EXAMPLES)
  add_subdirectory(examples)
endif()
if(TSFM_FUZZ)
  add_subdirectory(tests/fuzz)
endif()
