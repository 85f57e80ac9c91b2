# Tests of reference/cli through its library (afg_cli_commands): `afg eval` parsed and run in-process.
if(NOT TARGET afg::runner)
  return()
endif()
add_executable(cli_eval_command_test eval_command_test.cpp)
target_link_libraries(cli_eval_command_test PRIVATE afg_cli_commands afg::eval afg_doctest_main)
target_compile_definitions(cli_eval_command_test PRIVATE AFG_TEST_DATA_DIR="${AFG_TEST_DATA_DIR}")
add_test(NAME cli_eval_command_test COMMAND cli_eval_command_test)

# `afg view` (reference/cli/run_view.hpp): the page's data and errors in-process; the page itself in headless
# Chromium on a real run of models/cut3r-small (skips, exit 77, without chromium, chromedriver or libjs-three).
add_executable(cli_run_view_test run_view_test.cpp)
target_link_libraries(cli_run_view_test PRIVATE afg_cli_commands afg::eval afg_doctest_main)
add_test(NAME cli_run_view_test COMMAND cli_run_view_test)
find_package(Python3 COMPONENTS Interpreter)
if(TARGET afg_cli AND Python3_Interpreter_FOUND)
  add_test(NAME cli_view_page_chromium
           COMMAND ${Python3_EXECUTABLE} -B ${CMAKE_CURRENT_SOURCE_DIR}/view_page_test.py $<TARGET_FILE:afg_cli>
                   ${PROJECT_SOURCE_DIR}/models/cut3r-small ${CMAKE_CURRENT_BINARY_DIR}/view_page_test)
  set_tests_properties(cli_view_page_chromium PROPERTIES SKIP_RETURN_CODE 77 TIMEOUT 300)
endif()
