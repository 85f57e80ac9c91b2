# CUT3R-512 step benchmark of the reference CPU port (random weights, 512x384, fp32) + the backend's GEMM rate.
add_executable(afg_bench_model bench_model.cpp)
target_link_libraries(afg_bench_model PRIVATE afg::reference benchmark::benchmark afg_project_flags)
# The same benchmark on the CUDA backend (AFG_ENABLE_CUDA): built here, run by scripts/gpu-check on a GPU machine.
if(AFG_ENABLE_CUDA)
  add_executable(afg_bench_model_cuda bench_model.cpp)
  target_link_libraries(afg_bench_model_cuda PRIVATE afg::reference benchmark::benchmark afg_project_flags)
  target_compile_definitions(afg_bench_model_cuda PRIVATE AFG_BENCH_CUDA=1)
endif()
# The bf16 CPU mode's per-tensor error against fp32 (bench/model/run-bf16-accuracy writes bench/results/<cpu>/bf16_accuracy.md).
add_executable(afg_bf16_accuracy bf16_accuracy.cpp)
target_link_libraries(afg_bf16_accuracy PRIVATE afg::reference afg_project_flags)
