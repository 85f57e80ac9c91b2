# afg::reference -- the port of CUT3R (config, safetensors weights, backends, network, heads, streaming session).
find_package(nlohmann_json 3 REQUIRED)
find_package(Eigen3 3.3 REQUIRED NO_MODULE)
find_package(OpenMP REQUIRED COMPONENTS CXX)

add_library(afg_reference STATIC
  safetensors.cpp
  config.cpp
  weights.cpp
  random_weights.cpp
  backend.cpp
  cpu_backend.cpp
  cpu_gemm.cpp
  cpu_conv.cpp
  cpu_bf16.cpp
  op_profiler.cpp
  network.cpp
  dpt_head.cpp
  session.cpp
  residency.cpp
  camera.cpp
  trace.cpp
)
add_library(afg::reference ALIAS afg_reference)
target_include_directories(afg_reference PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/..)
target_link_libraries(afg_reference
  PUBLIC afg::afg Eigen3::Eigen nlohmann_json::nlohmann_json OpenMP::OpenMP_CXX
  PRIVATE afg_project_flags)
# The CPU backend's GEMM library (model/cpu_gemm.hpp; its definitions on cpu_gemm.cpp alone). Every library found is
# compiled in and linked (PRIVATE), so that
# afg_bench_model compares them in one binary and the tests check each; AFG_CPU_GEMM picks the one the backend runs
# (auto: the first found of the order below, chosen by bench/model's BM_Sgemm; else Eigen, which needs nothing more).
set(AFG_CPU_GEMM auto CACHE STRING "CPU backend GEMM: auto, onednn, openblas, blis or eigen")
set_property(CACHE AFG_CPU_GEMM PROPERTY STRINGS auto onednn openblas blis eigen)
option(AFG_CPU_GEMM_LIBRARIES "Look for oneDNN, OpenBLAS and BLIS (OFF: the CPU backend uses Eigen only)" ON)
set(_afg_gemm_found "")
if(AFG_CPU_GEMM_LIBRARIES)
  # oneDNN: its CMake package (Debian libdnnl-dev), dnnl_sgemm from oneapi/dnnl/dnnl.h
  find_package(dnnl CONFIG QUIET)
  if(TARGET DNNL::dnnl)
    target_link_libraries(afg_reference PRIVATE DNNL::dnnl)
    list(APPEND _afg_gemm_found onednn)
    # and its convolution primitive (model/cpu_conv.hpp)
    set_property(SOURCE cpu_conv.cpp APPEND PROPERTY COMPILE_DEFINITIONS AFG_CONV_HAS_ONEDNN=1)
    # and its bf16 matmul (model/cpu_bf16.hpp: --device cpu-bf16)
    set_property(SOURCE cpu_bf16.cpp APPEND PROPERTY COMPILE_DEFINITIONS AFG_BF16_HAS_ONEDNN=1)
  endif()
  # OpenBLAS: pkg-config's openblas (the exact variant's library and cblas.h, not the generic libblas alternative)
  find_package(PkgConfig QUIET)
  if(PkgConfig_FOUND)
    pkg_check_modules(AFG_OPENBLAS QUIET IMPORTED_TARGET openblas)
  endif()
  if(TARGET PkgConfig::AFG_OPENBLAS)
    target_link_libraries(afg_reference PRIVATE PkgConfig::AFG_OPENBLAS)
    list(APPEND _afg_gemm_found openblas)
  endif()
  # BLIS: blis.h and libblis of the same variant (Debian: blis-openmp, blis-pthread); its header by full path, so that
  # its cblas.h never stands in for OpenBLAS's
  foreach(_variant blis-openmp blis-pthread blis)
    find_path(AFG_BLIS_INCLUDE_DIR blis.h PATH_SUFFIXES ${_variant})
    if(AFG_BLIS_INCLUDE_DIR)
      get_filename_component(_blis_dir_name ${AFG_BLIS_INCLUDE_DIR} NAME)
      find_library(AFG_BLIS_LIBRARY NAMES blis PATH_SUFFIXES ${_blis_dir_name})
      break()
    endif()
  endforeach()
  if(AFG_BLIS_INCLUDE_DIR AND AFG_BLIS_LIBRARY)
    target_link_libraries(afg_reference PRIVATE ${AFG_BLIS_LIBRARY})
    set_property(SOURCE cpu_gemm.cpp APPEND PROPERTY COMPILE_DEFINITIONS AFG_GEMM_BLIS_HEADER="${AFG_BLIS_INCLUDE_DIR}/blis.h")
    list(APPEND _afg_gemm_found blis)
  endif()
endif()
foreach(_lib onednn openblas blis)
  if(_lib IN_LIST _afg_gemm_found)
    string(TOUPPER ${_lib} _LIB)
    set_property(SOURCE cpu_gemm.cpp APPEND PROPERTY COMPILE_DEFINITIONS AFG_GEMM_HAS_${_LIB}=1)
  endif()
endforeach()
if(AFG_CPU_GEMM STREQUAL "auto")
  list(APPEND _afg_gemm_found eigen)
  list(GET _afg_gemm_found 0 _afg_gemm_default)
elseif(AFG_CPU_GEMM IN_LIST _afg_gemm_found OR AFG_CPU_GEMM STREQUAL "eigen")
  set(_afg_gemm_default ${AFG_CPU_GEMM})
else()
  message(FATAL_ERROR "AFG_CPU_GEMM=${AFG_CPU_GEMM}: not found (found: ${_afg_gemm_found} eigen)")
endif()
set_property(SOURCE cpu_gemm.cpp APPEND PROPERTY COMPILE_DEFINITIONS AFG_GEMM_DEFAULT=${_afg_gemm_default})
message(STATUS "afg CPU backend GEMM: ${_afg_gemm_default} (compiled in: ${_afg_gemm_found})")
# GCC 12 reports false -Wmaybe-uninitialized positives inside Eigen's AVX-512 kernels.
if(CMAKE_CXX_COMPILER_ID STREQUAL "GNU")
  target_compile_options(afg_reference PRIVATE -Wno-maybe-uninitialized)
endif()
target_compile_features(afg_reference PUBLIC cxx_std_17)
# The CPU backend splits large GEMMs over OpenMP threads itself (cpu_backend.cpp); Eigen's own heuristic would also
# parallelise tiny products. PUBLIC so that every translation unit instantiates Eigen's kernels alike.
target_compile_definitions(afg_reference PUBLIC EIGEN_DONT_PARALLELIZE)
# The CUDA backend (model/cuda_backend.hpp): built into afg::reference only with AFG_ENABLE_CUDA. With AFG_CUDA_CUBLAS its
# GEMMs use cuBLAS, loaded at run time (dlopen, not linked), else and wherever libcublas is absent a built-in fp32 kernel:
# the binaries need no CUDA library besides the static runtime, and run where only the NVIDIA driver is installed.
if(AFG_ENABLE_CUDA)
  option(AFG_CUDA_CUBLAS "CUDA backend: cuBLAS GEMMs when libcublas is found at run time (OFF: always the built-in kernel)" ON)
  target_sources(afg_reference PRIVATE cuda_backend.cpp cuda/allocations.cpp cuda/factory.cpp cuda/gemm.cu cuda/ops.cu
                                       cuda/rope_tables.cpp cuda/rounding.cu cuda/scratch.cpp cuda/weight_cache.cpp)
  target_link_libraries(afg_reference PUBLIC CUDA::cudart_static)
  target_compile_definitions(afg_reference PRIVATE AFG_REFERENCE_HAS_CUDA=1)
  if(AFG_CUDA_CUBLAS)
    target_link_libraries(afg_reference PRIVATE ${CMAKE_DL_LIBS})
    target_compile_definitions(afg_reference PRIVATE AFG_CUDA_CUBLAS=1)
  else()
    target_compile_definitions(afg_reference PRIVATE AFG_CUDA_CUBLAS=0)
  endif()
endif()
