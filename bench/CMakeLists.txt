# Google Benchmark binaries; each reports ratios against a baseline measured in the same run.
find_package(benchmark REQUIRED)
foreach(part gate model)
  if(EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/${part}/CMakeLists.txt)
    add_subdirectory(${part})
  endif()
endforeach()
