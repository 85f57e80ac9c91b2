# The examples: a ladder from ten lines on a raw buffer to a small recurrent model on Eigen.
# Each is also a smoke test (runs with no arguments, must exit 0).
add_executable(afg_example_01_raw_buffer 01_raw_buffer.cpp)
target_link_libraries(afg_example_01_raw_buffer PRIVATE afg::afg afg_project_flags)

if(TARGET afg::eigen)
  add_executable(afg_example_02_eigen_recurrent 02_eigen_recurrent.cpp)
  target_link_libraries(afg_example_02_eigen_recurrent PRIVATE afg::eigen afg_project_flags)
endif()

if(AFG_BUILD_TESTS)
  enable_testing()
  add_test(NAME afg_example_01_raw_buffer COMMAND afg_example_01_raw_buffer)
  set_tests_properties(afg_example_01_raw_buffer PROPERTIES PASS_REGULAR_EXPRESSION "frame 3  alpha 0\\.2689")
  if(TARGET afg_example_02_eigen_recurrent)
    add_test(NAME afg_example_02_eigen_recurrent COMMAND afg_example_02_eigen_recurrent)
    set_tests_properties(afg_example_02_eigen_recurrent PROPERTIES PASS_REGULAR_EXPRESSION "memory horizon")
  endif()
endif()
# GCC 12 reports false -Wmaybe-uninitialized positives inside Eigen's AVX-512 kernels.
if(TARGET afg_example_02_eigen_recurrent AND CMAKE_CXX_COMPILER_ID STREQUAL "GNU")
  target_compile_options(afg_example_02_eigen_recurrent PRIVATE -Wno-maybe-uninitialized -Wno-uninitialized)
endif()
