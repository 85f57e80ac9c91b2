# afg::reference -- the CPU port of CUT3R (config, safetensors weights, backend, network, heads, streaming session).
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
  profiling_backend.cpp
  network.cpp
  dpt_head.cpp
  session.cpp
  trace.cpp
)
add_library(afg::reference ALIAS afg_reference)
target_include_directories(afg_reference PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/..)
target_link_libraries(afg_reference
  PUBLIC afg::afg Eigen3::Eigen nlohmann_json::nlohmann_json OpenMP::OpenMP_CXX
  PRIVATE afg_project_flags)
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
  target_sources(afg_reference PRIVATE cuda_backend.cu)
  target_link_libraries(afg_reference PUBLIC CUDA::cudart_static)
  target_compile_definitions(afg_reference PRIVATE AFG_REFERENCE_HAS_CUDA=1)
  if(AFG_CUDA_CUBLAS)
    target_link_libraries(afg_reference PRIVATE ${CMAKE_DL_LIBS})
    target_compile_definitions(afg_reference PRIVATE AFG_CUDA_CUBLAS=1)
  else()
    target_compile_definitions(afg_reference PRIVATE AFG_CUDA_CUBLAS=0)
  endif()
endif()
