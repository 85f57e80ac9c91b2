# afg — Adaptive Frame Gating for streaming 3D reconstruction.
#   S_t = S_{t-1} + α_t · β_t ⊙ (Ŝ_t − S_{t-1})
# Header-only gate library (afg::afg), its Eigen adapter (afg::eigen), and, when built top-level,
# the reference CUT3R port, examples, tests and benchmarks.
cmake_minimum_required(VERSION 3.25)
project(afg VERSION 0.1.0 DESCRIPTION "Adaptive Frame Gating for recurrent 3D reconstruction" LANGUAGES CXX)

include(CheckLanguage)
include(GNUInstallDirs)
include(CMakePackageConfigHelpers)

# AFG_ENABLE_CUDA defaults on when nvcc is found; the (slow) probe is skipped when the caller decided already.
set(_afg_cuda_default OFF)
if(NOT DEFINED AFG_ENABLE_CUDA)
  check_language(CUDA)
  if(CMAKE_CUDA_COMPILER)
    set(_afg_cuda_default ON)
  endif()
endif()

option(AFG_BUILD_TESTS     "Build the afg tests"                      ${PROJECT_IS_TOP_LEVEL})
option(AFG_BUILD_EXAMPLES  "Build the afg examples"                   ${PROJECT_IS_TOP_LEVEL})
option(AFG_BUILD_BENCH     "Build the Google Benchmark binaries"      ${PROJECT_IS_TOP_LEVEL})
option(AFG_BUILD_REFERENCE "Build the reference CUT3R port and CLI"   ${PROJECT_IS_TOP_LEVEL})
option(AFG_ENABLE_CUDA     "Build the CUDA executors and backend"     ${_afg_cuda_default})
option(AFG_NATIVE          "Compile project binaries with -march=native" ${PROJECT_IS_TOP_LEVEL})
option(AFG_INSTALL         "Generate the install target"              ${PROJECT_IS_TOP_LEVEL})
option(AFG_WERROR          "Treat warnings in the project's binaries as errors" OFF)

if(PROJECT_IS_TOP_LEVEL)
  if(NOT CMAKE_CXX_STANDARD)
    set(CMAKE_CXX_STANDARD 20)
  endif()
  set(CMAKE_CXX_STANDARD_REQUIRED ON)
  set(CMAKE_CXX_EXTENSIONS OFF)
  if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
    set(CMAKE_BUILD_TYPE Release CACHE STRING "Build type" FORCE)
  endif()
  set(CMAKE_EXPORT_COMPILE_COMMANDS ON)
endif()

if(AFG_ENABLE_CUDA)
  # sm_80 (A100) and sm_90 (H100) unless the caller chose; set before enable_language(), which would otherwise
  # fill in the compiler's own default (75 for nvcc 13)
  if(NOT DEFINED CMAKE_CUDA_ARCHITECTURES AND NOT DEFINED ENV{CUDAARCHS})
    set(CMAKE_CUDA_ARCHITECTURES 80 90)
  endif()
  enable_language(CUDA)
  if(NOT CMAKE_CUDA_STANDARD)
    set(CMAKE_CUDA_STANDARD 17)  # CMake 3.25 knows no CUDA20 dialect for nvcc 13
  endif()
  set(CMAKE_CUDA_STANDARD_REQUIRED ON)
  find_package(CUDAToolkit REQUIRED)
endif()

# ---- the header-only library ------------------------------------------------------------------------------------
add_library(afg INTERFACE)
add_library(afg::afg ALIAS afg)
target_include_directories(afg INTERFACE
  $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>
  $<INSTALL_INTERFACE:${CMAKE_INSTALL_INCLUDEDIR}>)
target_compile_features(afg INTERFACE cxx_std_17)

# The Eigen adapter: the only place where the core meets Eigen (include/afg/tensor/eigen.hpp).
find_package(Eigen3 3.3 QUIET NO_MODULE)
if(TARGET Eigen3::Eigen)
  add_library(afg_eigen INTERFACE)
  add_library(afg::eigen ALIAS afg_eigen)
  set_target_properties(afg_eigen PROPERTIES EXPORT_NAME eigen)
  target_link_libraries(afg_eigen INTERFACE afg Eigen3::Eigen)
endif()

find_package(OpenMP QUIET COMPONENTS CXX)

# Flags for the project's own binaries (never propagated to consumers of afg::afg).
add_library(afg_project_flags INTERFACE)
target_compile_options(afg_project_flags INTERFACE
  $<$<COMPILE_LANGUAGE:CXX>:-Wall -Wextra -Wpedantic>
  $<$<AND:$<COMPILE_LANGUAGE:CXX>,$<BOOL:${AFG_WERROR}>>:-Werror>
  $<$<AND:$<COMPILE_LANGUAGE:CXX>,$<BOOL:${AFG_NATIVE}>>:-march=native>)

# ---- install + export so that find_package(afg) works -----------------------------------------------------------
if(AFG_INSTALL)
  install(DIRECTORY include/afg DESTINATION ${CMAKE_INSTALL_INCLUDEDIR})
  set(_afg_targets afg)
  if(TARGET afg_eigen)
    list(APPEND _afg_targets afg_eigen)
  endif()
  install(TARGETS ${_afg_targets} EXPORT afgTargets)
  install(EXPORT afgTargets NAMESPACE afg:: DESTINATION ${CMAKE_INSTALL_LIBDIR}/cmake/afg)
  configure_package_config_file(cmake/afgConfig.cmake.in ${CMAKE_CURRENT_BINARY_DIR}/afgConfig.cmake
    INSTALL_DESTINATION ${CMAKE_INSTALL_LIBDIR}/cmake/afg)
  write_basic_package_version_file(${CMAKE_CURRENT_BINARY_DIR}/afgConfigVersion.cmake COMPATIBILITY SameMajorVersion
    ARCH_INDEPENDENT)
  install(FILES ${CMAKE_CURRENT_BINARY_DIR}/afgConfig.cmake ${CMAKE_CURRENT_BINARY_DIR}/afgConfigVersion.cmake
    DESTINATION ${CMAKE_INSTALL_LIBDIR}/cmake/afg)
  # pkg-config for builds without CMake (header-only, so in share/pkgconfig; relocatable through ${pcfiledir})
  if(IS_ABSOLUTE "${CMAKE_INSTALL_INCLUDEDIR}")
    set(AFG_PC_INCLUDEDIR "${CMAKE_INSTALL_INCLUDEDIR}")
  else()
    set(AFG_PC_INCLUDEDIR "\${prefix}/${CMAKE_INSTALL_INCLUDEDIR}")
  endif()
  configure_file(cmake/afg.pc.in ${CMAKE_CURRENT_BINARY_DIR}/afg.pc @ONLY)
  install(FILES ${CMAKE_CURRENT_BINARY_DIR}/afg.pc DESTINATION ${CMAKE_INSTALL_DATADIR}/pkgconfig)
endif()

# ---- the rest of the project: each part owns its CMakeLists.txt ------------------------------------------------
if(AFG_BUILD_REFERENCE AND EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/reference/CMakeLists.txt)
  add_subdirectory(reference)
endif()
if(AFG_BUILD_EXAMPLES AND EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/examples/CMakeLists.txt)
  add_subdirectory(examples)
endif()
if(AFG_BUILD_BENCH AND EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/bench/CMakeLists.txt)
  add_subdirectory(bench)
endif()
if(AFG_BUILD_TESTS)
  enable_testing()
  add_subdirectory(tests)
endif()
add_subdirectory(python)
