# Tests of reference/runner (afg::runner): the streaming runner's library interface and the probe's analytics.
foreach(t stream_runner_test probe_test)
  if(NOT EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/${t}.cpp)
    continue()
  endif()
  add_executable(runner_${t} ${t}.cpp)
  target_link_libraries(runner_${t} PRIVATE afg::runner afg::eval afg_doctest_main)
  add_test(NAME runner_${t} COMMAND runner_${t})
endforeach()
