# afg::runner — frames in, output files out: the streaming runner behind `afg run` / `afg probe` (output sinks,
# constant memory) and the probe's analytics, a library of its own so that examples and tests can drive it.
if(NOT TARGET afg::reference OR NOT TARGET afg::eval)
  return()
endif()
add_library(afg_runner STATIC stream_runner.cpp probe.cpp)
add_library(afg::runner ALIAS afg_runner)
target_include_directories(afg_runner PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/..)
target_link_libraries(afg_runner PUBLIC afg::reference afg::eval PRIVATE afg_project_flags)
