# The `afg` command-line tool: main.cpp + one file per subcommand (each exposes add_<name>_command(CLI::App&)).
find_package(CLI11 CONFIG REQUIRED)
add_executable(afg_cli
  main.cpp
  model_options.cpp
  trace_command.cpp
  info_command.cpp
)
set_target_properties(afg_cli PROPERTIES OUTPUT_NAME afg)
target_include_directories(afg_cli PRIVATE ${CMAKE_CURRENT_SOURCE_DIR}/..)
target_link_libraries(afg_cli PRIVATE afg::reference CLI11::CLI11 afg_project_flags)
if(TARGET afg::eval)
  target_link_libraries(afg_cli PRIVATE afg::eval)
  target_compile_definitions(afg_cli PRIVATE AFG_CLI_HAS_EVAL=1)
  target_sources(afg_cli PRIVATE run_command.cpp probe_command.cpp stream_runner.cpp)  # afg run / afg probe (eval helper)
endif()
