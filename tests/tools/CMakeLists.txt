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

# End to end with the afg tool: convert a golden checkpoint, `afg info` it, `afg trace` it, compare with the golden trace.
if(TARGET afg_cli)
  foreach(case "linear|golden_linear.pth|golden_linear|cut3r"
               "linear_legacy|golden_linear_legacy.pth|golden_linear|ttt3r"
               "dpt|golden_dpt.pth|golden_dpt|ttt3r")
    string(REPLACE "|" ";" case "${case}")
    list(GET case 0 name)
    list(GET case 1 checkpoint)
    list(GET case 2 golden)
    list(GET case 3 rule)
    add_test(NAME tools.convert_then_trace.${name}
             COMMAND ${Python3_EXECUTABLE} -B ${CMAKE_CURRENT_SOURCE_DIR}/e2e_convert_trace.py
                     --afg $<TARGET_FILE:afg_cli> --checkpoint ${AFG_TEST_DATA_DIR}/checkpoints/${checkpoint}
                     --golden ${AFG_TEST_DATA_DIR}/${golden} --rule ${rule})
    set_tests_properties(tools.convert_then_trace.${name} PROPERTIES TIMEOUT 600)
  endforeach()
endif()
