# Consumer tests: a tiny program built against afg installed to a temporary prefix (find_package) and via
# add_subdirectory. Each configures a fresh CMake project, so they take a few seconds.
# pkgconfig: the same program compiled with `pkg-config --cflags afg` against the installed afg.pc, without CMake.
foreach(mode package subdirectory pkgconfig)
  add_test(NAME afg_consumer_${mode}
           COMMAND ${CMAKE_COMMAND} -DMODE=${mode} -DSOURCE_DIR=${PROJECT_SOURCE_DIR}
                   -DWORK=${CMAKE_CURRENT_BINARY_DIR}/${mode} "-DGENERATOR=${CMAKE_GENERATOR}"
                   -DCXX=${CMAKE_CXX_COMPILER} -DEXPECTED_VERSION=${PROJECT_VERSION}
                   -P ${CMAKE_CURRENT_SOURCE_DIR}/consumer.cmake)
  set_tests_properties(afg_consumer_${mode} PROPERTIES PASS_REGULAR_EXPRESSION "consumer: ok"
                       SKIP_REGULAR_EXPRESSION "consumer: skip" TIMEOUT 300)
endforeach()
