# A tiny consumer of afg: found with find_package(afg) (AFG_CONSUMER_MODE=package) or added with
# add_subdirectory (AFG_CONSUMER_MODE=subdirectory, AFG_SOURCE_DIR = the repository).
cmake_minimum_required(VERSION 3.25)
project(afg_consumer LANGUAGES CXX)
set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)

if(AFG_CONSUMER_MODE STREQUAL "subdirectory")
  add_subdirectory(${AFG_SOURCE_DIR} ${CMAKE_BINARY_DIR}/afg)
  if(TARGET afg_doctest_main OR TARGET afg_example_01_raw_buffer)
    message(FATAL_ERROR "afg built its tests/examples although it is not the top-level project")
  endif()
else()
  find_package(afg 0.1 REQUIRED)
endif()

add_executable(consumer main.cpp)
if(TARGET afg::eigen)
  target_link_libraries(consumer PRIVATE afg::eigen)
  target_compile_definitions(consumer PRIVATE AFG_CONSUMER_EIGEN=1)
else()
  target_link_libraries(consumer PRIVATE afg::afg)
endif()
