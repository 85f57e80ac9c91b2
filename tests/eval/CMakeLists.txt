# Tests of reference/eval (afg::eval); one binary per header they mirror (tests/eval/x_test.cpp <-> reference/eval/x.hpp).
set(_eval_tests
  trajectory_test
  depth_metrics_test
  depth_io_test
  image_test
  ply_test
  svg_plot_test
  synthetic_test
  frame_source_test
  cli_eval_test)

foreach(t ${_eval_tests})
  if(NOT EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/${t}.cpp)
    continue()
  endif()
  add_executable(eval_${t} ${t}.cpp)
  target_link_libraries(eval_${t} PRIVATE afg::eval afg_doctest_main)
  target_compile_definitions(eval_${t} PRIVATE AFG_TEST_DATA_DIR="${AFG_TEST_DATA_DIR}")
  add_test(NAME eval_${t} COMMAND eval_${t})
endforeach()
