# Tests of tools/convert_checkpoint.py (python3 standard library only; no torch, no numpy).
find_package(Python3 COMPONENTS Interpreter)
if(NOT Python3_Interpreter_FOUND)
  message(STATUS "afg: python3 not found; the checkpoint converter tests are not registered")
  return()
endif()

foreach(part golden errors units)
  add_test(NAME tools.convert_checkpoint.${part}
           COMMAND ${Python3_EXECUTABLE} -B -m unittest -v test_convert_${part}
           WORKING_DIRECTORY ${CMAKE_CURRENT_SOURCE_DIR})
  set_tests_properties(tools.convert_checkpoint.${part} PROPERTIES
                       TIMEOUT 300 ENVIRONMENT "PYTHONDONTWRITEBYTECODE=1")
endforeach()
