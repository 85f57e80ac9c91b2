# Tests mirror the headers: tests/afg/** for include/afg/**, tests/reference/** for reference/**.
find_package(doctest REQUIRED)

# doctest's main, compiled once and shared by every test binary.
add_library(afg_doctest_main STATIC doctest_main.cpp)
target_link_libraries(afg_doctest_main PUBLIC doctest::doctest afg_project_flags)

# Where the tests find their data (copied from the golden traces; the project tests itself without ../shared).
set(AFG_TEST_DATA_DIR ${CMAKE_CURRENT_SOURCE_DIR}/data)

# The reference and eval tests need those libraries (AFG_BUILD_REFERENCE=ON builds them).
set(_afg_test_needs_reference reference eval runner cli)
foreach(part afg reference eval runner cli tools train consumer hardening bench docs)
  if(part IN_LIST _afg_test_needs_reference AND NOT TARGET afg_reference)
    continue()
  endif()
  if(EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/${part}/CMakeLists.txt)
    add_subdirectory(${part})
  endif()
endforeach()
