# Hardening tests: fuzz-corpus replay and fuzz regressions, concurrency, failure behaviour, the session's memory
# bound, soak.
# The fuzz targets themselves live in fuzz/ (a separate clang/libFuzzer configuration, scripts/fuzz); every input
# they found is kept under tests/hardening/data/<target>/ and replayed here by the normal build.
set(_hardening_tests fuzz_replay_test)
if(TARGET afg::reference)
  list(APPEND _hardening_tests concurrency_test failure_test session_memory_test)
endif()
foreach(t ${_hardening_tests})
  if(NOT EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/${t}.cpp)
    continue()
  endif()
  add_executable(hardening_${t} ${t}.cpp)
  target_link_libraries(hardening_${t} PRIVATE afg_doctest_main afg_project_flags)
  if(TARGET afg::reference)
    target_link_libraries(hardening_${t} PRIVATE afg::reference)
  endif()
  if(TARGET afg::eval AND t STREQUAL "fuzz_replay_test")  # the others need the model only (keeps build-tsan small)
    target_link_libraries(hardening_${t} PRIVATE afg::eval)
    target_compile_definitions(hardening_${t} PRIVATE AFG_HARDENING_HAS_EVAL=1)
  endif()
  target_compile_definitions(hardening_${t} PRIVATE AFG_TEST_DATA_DIR="${AFG_TEST_DATA_DIR}"
                             AFG_HARDENING_DATA_DIR="${CMAKE_CURRENT_SOURCE_DIR}/data"
                             AFG_FUZZ_CORPUS_DIR="${PROJECT_SOURCE_DIR}/fuzz/corpus")
  add_test(NAME hardening.${t} COMMAND hardening_${t})
  set_tests_properties(hardening.${t} PROPERTIES SKIP_RETURN_CODE 77)  # a test that cannot measure here says so
endforeach()

# The `afg` binary on malformed model folders, inputs files, sequences and unwritable outputs.
if(TARGET afg_cli AND EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/cli_failures.sh)
  add_test(NAME hardening.cli_failures
           COMMAND bash ${CMAKE_CURRENT_SOURCE_DIR}/cli_failures.sh $<TARGET_FILE:afg_cli> ${AFG_TEST_DATA_DIR})
  set_tests_properties(hardening.cli_failures PROPERTIES TIMEOUT 300 SKIP_RETURN_CODE 77)
endif()

# `afg run` under a full disk (file-size limit) and a CI-sized soak (2,000 synthetic frames, tiny random model, memory
# held flat), when the runner is part of the build.
if(TARGET afg_cli AND EXISTS ${PROJECT_SOURCE_DIR}/reference/cli/run_command.cpp)
  add_test(NAME hardening.disk_full COMMAND bash ${CMAKE_CURRENT_SOURCE_DIR}/disk_full.sh $<TARGET_FILE:afg_cli>)
  set_tests_properties(hardening.disk_full PROPERTIES TIMEOUT 120)
  add_test(NAME hardening.soak_2000
           COMMAND bash ${CMAKE_CURRENT_SOURCE_DIR}/soak.sh $<TARGET_FILE:afg_cli> 2000
                   ${CMAKE_CURRENT_BINARY_DIR}/soak_2000 --no-depth --no-ply)
  set_tests_properties(hardening.soak_2000 PROPERTIES TIMEOUT 300 SKIP_RETURN_CODE 77)
endif()
