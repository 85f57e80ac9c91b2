# Tests of the header-only gate library; one binary per header they mirror (tests/afg/X/y_test.cpp <-> include/afg/X/y.hpp).
set(_afg_tests
  gate/oracle_test
  config_test
  tensor/view_test
  gate/unit_fixed_test
  gate/novelty_test
  gate/fusion_test
  gate/attention_mean_test
  gate/bottom_k_test
  gate/ttsa_test
  gate/rule_test
  gate/spec_test
  gate/any_rule_test
  gate/registry_test
  gate/golden_test
  update/cpu_test
  diagnostics/run_stats_test)

foreach(t ${_afg_tests})
  string(REPLACE "/" "_" name "afg_${t}")
  add_executable(${name} ${t}.cpp)
  target_link_libraries(${name} PRIVATE afg::afg afg_doctest_main)
  if(OpenMP_CXX_FOUND)
    target_link_libraries(${name} PRIVATE OpenMP::OpenMP_CXX)
  endif()
  add_test(NAME ${name} COMMAND ${name})
endforeach()

# Every template instantiated for float and double: a compile check (an object library, not a test that asserts nothing).
add_library(afg_gate_instantiation OBJECT gate/instantiation_test.cpp)
target_link_libraries(afg_gate_instantiation PRIVATE afg::afg)

if(TARGET afg::eigen)
  add_executable(afg_tensor_eigen_test tensor/eigen_test.cpp)
  target_link_libraries(afg_tensor_eigen_test PRIVATE afg::eigen afg_doctest_main)
  add_test(NAME afg_tensor_eigen_test COMMAND afg_tensor_eigen_test)
endif()
if(TARGET afg_tensor_eigen_test AND CMAKE_CXX_COMPILER_ID STREQUAL "GNU")
  target_compile_options(afg_tensor_eigen_test PRIVATE -Wno-maybe-uninitialized -Wno-uninitialized)
endif()

# The CUDA executor (AFG_ENABLE_CUDA): compared with the CPU executor; skipped (exit 77) without a device.
if(AFG_ENABLE_CUDA)
  add_executable(afg_update_cuda_test update/cuda_test.cu)
  target_link_libraries(afg_update_cuda_test PRIVATE afg::afg CUDA::cudart_static)
  add_test(NAME afg_update_cuda_test COMMAND afg_update_cuda_test)
  set_tests_properties(afg_update_cuda_test PROPERTIES SKIP_RETURN_CODE 77 LABELS cuda)
  # The device gate reductions (afg/gate/cuda.cuh) against the CPU gate code.
  add_executable(afg_gate_cuda_test gate/cuda_test.cu)
  target_link_libraries(afg_gate_cuda_test PRIVATE afg::afg CUDA::cudart_static)
  add_test(NAME afg_gate_cuda_test COMMAND afg_gate_cuda_test)
  set_tests_properties(afg_gate_cuda_test PROPERTIES SKIP_RETURN_CODE 77 LABELS cuda)
endif()
