# Tests of reference/eval (afg::eval); one binary per header they mirror (tests/eval/x_test.cpp <-> reference/eval/x.hpp).
set(_eval_tests
  trajectory_test
  depth_metrics_test
  depth_io_test
  image_test
  ply_test
  svg_plot_test
  synthetic_test
  frame_source_test)

foreach(t ${_eval_tests})
  if(NOT EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/${t}.cpp)
    continue()
  endif()
  add_executable(eval_${t} ${t}.cpp)
  target_link_libraries(eval_${t} PRIVATE afg::eval afg_doctest_main)
  target_compile_definitions(eval_${t} PRIVATE AFG_TEST_DATA_DIR="${AFG_TEST_DATA_DIR}")
  add_test(NAME eval_${t} COMMAND eval_${t})
endforeach()

# End-to-end: `afg run` / `afg probe` / `afg eval` through the executable (needs the reference model and the CLI).
if(TARGET afg_cli)
  add_executable(eval_run_probe_test run_probe_test.cpp)
  target_link_libraries(eval_run_probe_test PRIVATE afg::eval afg_doctest_main)
  target_compile_definitions(eval_run_probe_test PRIVATE AFG_CLI_PATH="$<TARGET_FILE:afg_cli>"
                                                      AFG_TEST_DATA_DIR="${AFG_TEST_DATA_DIR}")
  add_dependencies(eval_run_probe_test afg_cli)
  add_test(NAME eval_run_probe_test COMMAND eval_run_probe_test "-tce=SIGINT*")
  add_test(NAME eval_run_probe_sigint COMMAND eval_run_probe_test "-tc=SIGINT*")  # exits 77 without bash
  set_tests_properties(eval_run_probe_sigint PROPERTIES SKIP_RETURN_CODE 77)
endif()
