# Consumer tests: a tiny program built against afg installed to a temporary prefix (find_package) and via
# add_subdirectory. Each configures a fresh CMake project, so they take a few seconds.
foreach(mode package subdirectory)
  add_test(NAME afg_consumer_${mode}
           COMMAND ${CMAKE_COMMAND} -DMODE=${mode} -DSOURCE_DIR=${PROJECT_SOURCE_DIR}
                   -DWORK=${CMAKE_CURRENT_BINARY_DIR}/${mode} "-DGENERATOR=${CMAKE_GENERATOR}"
                   -P ${CMAKE_CURRENT_SOURCE_DIR}/consumer.cmake)
  set_tests_properties(afg_consumer_${mode} PROPERTIES PASS_REGULAR_EXPRESSION "consumer: ok" TIMEOUT 300)
endforeach()
