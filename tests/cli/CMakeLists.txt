# Tests of reference/cli through its library (afg_cli_commands): `afg eval` parsed and run in-process.
if(NOT TARGET afg::runner)
  return()
endif()
add_executable(cli_eval_command_test eval_command_test.cpp)
target_link_libraries(cli_eval_command_test PRIVATE afg_cli_commands afg::eval afg_doctest_main)
target_compile_definitions(cli_eval_command_test PRIVATE AFG_TEST_DATA_DIR="${AFG_TEST_DATA_DIR}")
add_test(NAME cli_eval_command_test COMMAND cli_eval_command_test)
