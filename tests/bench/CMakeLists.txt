# The benchmark scripts' helpers: bench/cpu's naming of CPUs (the results folders).
add_test(NAME bench.cpu_names COMMAND bash ${CMAKE_CURRENT_SOURCE_DIR}/cpu_names.sh ${PROJECT_SOURCE_DIR}/bench/cpu)
