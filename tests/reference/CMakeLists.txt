# Tests of the reference CUT3R port (afg::reference): loader, layers, parity with the golden traces, streaming session.
set(_afg_ref_tests test_safetensors test_ops test_backend_ops test_layers test_parity test_session test_backend_memory
    test_op_profiler test_cpu_gemm test_query test_backend_forms)
foreach(t ${_afg_ref_tests})
  add_executable(afg_ref_${t} ${t}.cpp)
  target_link_libraries(afg_ref_${t} PRIVATE afg::reference afg_doctest_main afg_project_flags)
  target_compile_definitions(afg_ref_${t} PRIVATE AFG_TEST_DATA_DIR="${AFG_TEST_DATA_DIR}")
  set(_args "")
  if(t STREQUAL "test_backend_memory")
    set(_args "-tce=*CUT3R-512*")  # its slow case is an entry of its own (below)
  endif()
  add_test(NAME reference.${t} COMMAND afg_ref_${t} ${_args})
endforeach()
# The slow case of test_backend_memory (CUT3R-512 transfers, minutes): run with AFG_SLOW_TESTS=1, else skipped (77).
add_test(NAME reference.test_backend_memory_cut3r512
         COMMAND sh -c "if [ -z \"$AFG_SLOW_TESTS\" ]; then echo 'slow (minutes): set AFG_SLOW_TESTS=1 to run; skipped'; exit 77; fi; exec \"$0\" -tc='*CUT3R-512*'"
                 $<TARGET_FILE:afg_ref_test_backend_memory>)
set_tests_properties(reference.test_backend_memory_cut3r512 PROPERTIES SKIP_RETURN_CODE 77)

# The bf16 CPU mode (exit 77, a SKIP, on a CPU without AVX512_BF16), and its refusal where oneDNN is capped at AVX2.
add_executable(afg_ref_test_bf16 test_bf16.cpp)
target_link_libraries(afg_ref_test_bf16 PRIVATE afg::reference doctest::doctest afg_project_flags)
target_compile_definitions(afg_ref_test_bf16 PRIVATE AFG_TEST_DATA_DIR="${AFG_TEST_DATA_DIR}")
add_test(NAME reference.test_bf16 COMMAND afg_ref_test_bf16)
add_test(NAME reference.test_bf16_refusal COMMAND afg_ref_test_bf16)
set_tests_properties(reference.test_bf16 PROPERTIES SKIP_RETURN_CODE 77)
set_tests_properties(reference.test_bf16_refusal PROPERTIES ENVIRONMENT "ONEDNN_MAX_CPU_ISA=AVX2;AFG_EXPECT_NO_BF16=1")

# The command-line tool end to end (needs the afg executable of reference/cli).
if(TARGET afg_cli)
  add_executable(afg_ref_test_cli test_cli.cpp)
  target_link_libraries(afg_ref_test_cli PRIVATE afg::reference afg_doctest_main afg_project_flags)
  target_compile_definitions(afg_ref_test_cli PRIVATE AFG_TEST_DATA_DIR="${AFG_TEST_DATA_DIR}")
  add_dependencies(afg_ref_test_cli afg_cli)
  add_test(NAME reference.test_cli COMMAND afg_ref_test_cli WORKING_DIRECTORY ${CMAKE_CURRENT_BINARY_DIR})
  set_tests_properties(reference.test_cli PROPERTIES ENVIRONMENT "AFG_CLI=$<TARGET_FILE:afg_cli>")
endif()

# The CUDA backend against the CPU backend, op by op and on the golden models (AFG_ENABLE_CUDA; exit 77 without a device).
if(AFG_ENABLE_CUDA)
  add_executable(afg_ref_test_cuda_backend test_cuda_backend.cpp)
  target_link_libraries(afg_ref_test_cuda_backend PRIVATE afg::reference doctest::doctest afg_project_flags)
  target_compile_definitions(afg_ref_test_cuda_backend PRIVATE AFG_TEST_DATA_DIR="${AFG_TEST_DATA_DIR}")
  add_test(NAME reference.test_cuda_backend COMMAND afg_ref_test_cuda_backend)
  set_tests_properties(reference.test_cuda_backend PROPERTIES SKIP_RETURN_CODE 77 LABELS cuda)
endif()
