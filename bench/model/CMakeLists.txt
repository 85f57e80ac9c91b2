# CUT3R-512 step benchmark of the reference CPU port (random weights, 512x384, fp32) + the backend's GEMM rate.
add_executable(afg_bench_model bench_model.cpp)
target_link_libraries(afg_bench_model PRIVATE afg::reference benchmark::benchmark afg_project_flags)
