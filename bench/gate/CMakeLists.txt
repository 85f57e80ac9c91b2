# Google Benchmark of the gate library's hot paths: the state update (vs an in-place stream and a triad on the same
# working set, in the same binary), the β gate (mean-key vs logits form), the α gate.
add_executable(afg_bench_gate gate_bench.cpp)
target_link_libraries(afg_bench_gate PRIVATE afg::eigen benchmark::benchmark afg_project_flags)
if(OpenMP_CXX_FOUND)
  target_link_libraries(afg_bench_gate PRIVATE OpenMP::OpenMP_CXX)
endif()
if(CMAKE_CXX_COMPILER_ID STREQUAL "GNU")
  target_compile_options(afg_bench_gate PRIVATE -Wno-maybe-uninitialized -Wno-uninitialized)
endif()
# The device paths (AFG_ENABLE_CUDA): the update step against the device's copy bandwidth, the β layer form, α.
if(AFG_ENABLE_CUDA)
  add_executable(afg_bench_gate_cuda gate_bench_cuda.cu)
  target_link_libraries(afg_bench_gate_cuda PRIVATE afg::afg benchmark::benchmark CUDA::cudart_static)
endif()
