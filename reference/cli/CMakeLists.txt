# The `afg` command-line tool: main.cpp + one file per subcommand (each exposes add_<name>_command(CLI::App&)).
find_package(CLI11 CONFIG REQUIRED)
# The subcommands other programs reuse (examples/04 carries `afg run` with a rule of its own), compiled once.
add_library(afg_cli_commands STATIC model_options.cpp)
target_include_directories(afg_cli_commands PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/..)
target_link_libraries(afg_cli_commands PUBLIC afg::reference CLI11::CLI11 PRIVATE afg_project_flags)
add_executable(afg_cli
  main.cpp
  trace_command.cpp
  info_command.cpp
)
set_target_properties(afg_cli PROPERTIES OUTPUT_NAME afg)
target_link_libraries(afg_cli PRIVATE afg_cli_commands afg_project_flags)
if(TARGET afg::runner)
  target_sources(afg_cli_commands PRIVATE run_command.cpp eval_command.cpp  # afg run, afg eval
                                          run_view.cpp view_page.cpp view_command.cpp)  # afg view
  target_link_libraries(afg_cli_commands PUBLIC afg::runner)
  target_compile_definitions(afg_cli PRIVATE AFG_CLI_HAS_EVAL=1)
  target_sources(afg_cli PRIVATE probe_command.cpp query_command.cpp)  # afg probe, afg query
endif()
