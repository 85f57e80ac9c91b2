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

# The top of the ladder: the reference CUT3R streamed frame by frame (03), and a rule of your own in the runner (04).
if(TARGET afg::runner)
  add_executable(afg_example_03_stream_folder 03_stream_folder.cpp)
  target_link_libraries(afg_example_03_stream_folder PRIVATE afg::reference afg::eval afg_project_flags)
  # 04 carries the `afg run` subcommand itself (the afg tool's command library), so that --rule sees its rule
  add_executable(afg_example_04_custom_rule 04_custom_rule.cpp)
  target_link_libraries(afg_example_04_custom_rule PRIVATE afg_cli_commands afg_project_flags)
  if(AFG_BUILD_TESTS)
    add_test(NAME afg_example_03_stream_folder COMMAND afg_example_03_stream_folder)
    set_tests_properties(afg_example_03_stream_folder PROPERTIES PASS_REGULAR_EXPRESSION "rule afg-pose on .*\n.*\n *19 ")
    add_test(NAME afg_example_04_custom_rule COMMAND afg_example_04_custom_rule ${CMAKE_CURRENT_BINARY_DIR}/out_04)
    set_tests_properties(afg_example_04_custom_rule PROPERTIES PASS_REGULAR_EXPRESSION "rule cosine-pose, 24 frames")
    add_test(NAME afg_example_04_custom_rule_cli
             COMMAND afg_example_04_custom_rule run --random tiny --input synthetic:room,frames=6,size=64x48 --size 64
                     --rule cosine-pose:c=0.05 --no-depth --no-ply --quiet --out ${CMAKE_CURRENT_BINARY_DIR}/out_04_cli)
    # the registered gate as a fusion member and under alpha-only: (a spec the parser refused would exit 2)
    add_test(NAME afg_example_04_custom_rule_cli_fusion
             COMMAND afg_example_04_custom_rule run --random tiny --input synthetic:room,frames=4,size=64x48 --size 64
                     --rule "alpha-only:or(pose,and(img:tau=0.5,cosine-pose:c=0.05))" --no-depth --no-ply --quiet
                     --out ${CMAKE_CURRENT_BINARY_DIR}/out_04_fusion)
    add_test(NAME afg_example_04_custom_rule_cli_bad
             COMMAND afg_example_04_custom_rule run --random tiny --input synthetic:room,frames=2 --rule cosine-pose:c=0
                     --out ${CMAKE_CURRENT_BINARY_DIR}/out_04_bad)
    set_tests_properties(afg_example_04_custom_rule_cli_bad PROPERTIES PASS_REGULAR_EXPRESSION "expected c in \\[1e-06, 2\\], got 0")
  endif()
endif()
