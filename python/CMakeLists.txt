# The Python extension `afg` (pybind11): the gate rules on numpy arrays and torch tensors without copies, and the
# reference CUT3R port (model, session) on numpy images. docs/python.md describes the API and the install.
#   cmake --install <build> --component python --prefix ~/.local      (or the prefix of a virtual environment)
# On by default where the reference is built, Python 3 development files and pybind11 are found, and the build is not
# sanitized (an ASan/TSan extension cannot be loaded into an uninstrumented interpreter).
set(_afg_python_default OFF)
if(TARGET afg_reference AND TARGET afg_eval AND NOT CMAKE_CXX_FLAGS MATCHES "-fsanitize")
  # The interpreter: Python3_EXECUTABLE when given, else the first python3 (PATH, then /usr/bin) that imports numpy,
  # which the module's outputs and the tests need (a PATH shim such as pyenv's may not see the system's packages).
  if(NOT Python3_EXECUTABLE)
    find_program(_afg_path_python3 NAMES python3 NO_CACHE)
    foreach(_py ${_afg_path_python3} /usr/bin/python3)
      if(EXISTS ${_py})
        execute_process(COMMAND ${_py} -c "import numpy" RESULT_VARIABLE _afg_np OUTPUT_QUIET ERROR_QUIET)
        if(_afg_np EQUAL 0)
          set(Python3_EXECUTABLE ${_py} CACHE FILEPATH "The Python of the afg extension")
          break()
        endif()
      endif()
    endforeach()
  endif()
  find_package(Python3 3.8 COMPONENTS Interpreter Development.Module QUIET)
  find_package(pybind11 2.6 CONFIG QUIET)
  if(Python3_FOUND AND pybind11_FOUND)
    set(_afg_python_default ON)
  endif()
endif()
option(AFG_BUILD_PYTHON "Build the Python extension afg (needs Python 3 development files, pybind11, the reference)"
       ${_afg_python_default})
if(NOT AFG_BUILD_PYTHON)
  return()
endif()
find_package(Python3 3.8 COMPONENTS Interpreter Development.Module QUIET)
find_package(pybind11 2.6 CONFIG QUIET)
if(NOT (Python3_FOUND AND pybind11_FOUND))
  message(FATAL_ERROR "AFG_BUILD_PYTHON: Python 3 development files and pybind11 are required (scripts/install-deps --test)")
endif()
if(NOT (TARGET afg_reference AND TARGET afg_eval))
  message(FATAL_ERROR "AFG_BUILD_PYTHON needs the reference port (AFG_BUILD_REFERENCE=ON)")
endif()

# The extension is a shared object: the static reference libraries it links are compiled position-independent.
set_target_properties(afg_reference afg_eval PROPERTIES POSITION_INDEPENDENT_CODE ON)

pybind11_add_module(afg_python MODULE NO_EXTRAS src/module.cpp src/array.cpp src/gates.cpp src/model.cpp)
set_target_properties(afg_python PROPERTIES OUTPUT_NAME afg)
target_link_libraries(afg_python PRIVATE afg::afg afg::reference afg::eval afg_project_flags)
target_compile_definitions(afg_python PRIVATE AFG_VERSION="${PROJECT_VERSION}")
# CUDA tensors (S and Ŝ of Rule.update on a device) through the library's CUDA executor, where the build has CUDA.
if(AFG_ENABLE_CUDA)
  target_sources(afg_python PRIVATE src/cuda_update.cu)
  target_compile_definitions(afg_python PRIVATE AFG_PYTHON_HAS_CUDA=1)
  target_link_libraries(afg_python PRIVATE CUDA::cudart_static)
else()
  target_compile_definitions(afg_python PRIVATE AFG_PYTHON_HAS_CUDA=0)
endif()

# The companion `_afg_torch` (src/torch_bridge.hpp): torch tensors read from torch's C++ objects instead of a DLPack
# capsule per call. Built where libtorch's headers and libtorch_python are found (Debian libtorch-dev); without it
# torch tensors take the DLPack path (same results, a few microseconds more per tensor).
find_path(AFG_TORCH_INCLUDE_DIR torch/csrc/autograd/python_variable.h PATHS /usr/include)
find_library(AFG_TORCH_PYTHON_LIBRARY torch_python)
find_library(AFG_C10_LIBRARY c10)
if(AFG_TORCH_INCLUDE_DIR AND AFG_TORCH_PYTHON_LIBRARY AND AFG_C10_LIBRARY)
  set(_afg_torch_found ON)
else()
  set(_afg_torch_found OFF)
endif()
option(AFG_BUILD_TORCH_BRIDGE "Build _afg_torch, the torch tensor reader of the Python extension (libtorch-dev)"
       ${_afg_torch_found})
if(AFG_BUILD_TORCH_BRIDGE)
  if(NOT _afg_torch_found)
    message(FATAL_ERROR "AFG_BUILD_TORCH_BRIDGE: libtorch's headers and libraries were not found (Debian libtorch-dev)")
  endif()
  # The library's real file: what the module compares with the libraries loaded in the process (RTLD_NOLOAD).
  get_filename_component(_afg_torch_python_real ${AFG_TORCH_PYTHON_LIBRARY} REALPATH)
  Python3_add_library(afg_torch_bridge MODULE WITH_SOABI src/torch_bridge.cpp)
  set_target_properties(afg_torch_bridge PROPERTIES OUTPUT_NAME _afg_torch PREFIX "")
  target_include_directories(afg_torch_bridge SYSTEM PRIVATE ${AFG_TORCH_INCLUDE_DIR})
  target_link_libraries(afg_torch_bridge PRIVATE ${AFG_TORCH_PYTHON_LIBRARY} ${AFG_C10_LIBRARY})
  target_compile_definitions(afg_python PRIVATE AFG_TORCH_PYTHON_LIBRARY="${_afg_torch_python_real}")
  add_dependencies(afg_python afg_torch_bridge)
endif()

# The module files, one a line, for the build backend of `pip install .` (setup.py).
set(_afg_python_files "$<TARGET_FILE:afg_python>\n")
if(AFG_BUILD_TORCH_BRIDGE)
  string(APPEND _afg_python_files "$<TARGET_FILE:afg_torch_bridge>\n")
endif()
file(GENERATE OUTPUT ${CMAKE_CURRENT_BINARY_DIR}/afg_python_files.txt CONTENT "${_afg_python_files}")

set(AFG_PYTHON_INSTALL_DIR "lib/python${Python3_VERSION_MAJOR}.${Python3_VERSION_MINOR}/site-packages"
    CACHE STRING "Where `cmake --install --component python` puts the extension, relative to the prefix")
install(TARGETS afg_python LIBRARY DESTINATION ${AFG_PYTHON_INSTALL_DIR} COMPONENT python EXCLUDE_FROM_ALL)
if(AFG_BUILD_TORCH_BRIDGE)
  install(TARGETS afg_torch_bridge LIBRARY DESTINATION ${AFG_PYTHON_INSTALL_DIR} COMPONENT python EXCLUDE_FROM_ALL)
endif()

# ---- tests (pytest, run by ctest): tests/python ------------------------------------------------------------------
if(AFG_BUILD_TESTS)
  set(_afg_pytest_env
    PYTHONPATH=$<TARGET_FILE_DIR:afg_python>
    AFG_TEST_DATA_DIR=${PROJECT_SOURCE_DIR}/tests/data
    PYTHONDONTWRITEBYTECODE=1)
  # The same frames through the C++ library in a plain program (the bitwise expectation of test_gates.py).
  add_executable(afg_py_update_reference ${PROJECT_SOURCE_DIR}/tests/python/update_reference.cpp)
  target_link_libraries(afg_py_update_reference PRIVATE afg::afg afg_project_flags)
  if(TARGET OpenMP::OpenMP_CXX)
    target_link_libraries(afg_py_update_reference PRIVATE OpenMP::OpenMP_CXX)
  endif()
  list(APPEND _afg_pytest_env AFG_UPDATE_REFERENCE=$<TARGET_FILE:afg_py_update_reference>)
  if(TARGET afg_cli)
    list(APPEND _afg_pytest_env AFG_CLI=$<TARGET_FILE:afg_cli>)
  endif()
  if(AFG_BUILD_TORCH_BRIDGE)
    list(APPEND _afg_pytest_env AFG_EXPECT_TORCH_BRIDGE=1)
  endif()
  # One ctest entry per test file; run_pytest.py turns any skipped test into exit 77 (listing each with its reason)
  # unless one failed, and "none collected" into a failure.
  foreach(t gates errors torch_tensors session query examples)
    add_test(NAME python.${t}
      COMMAND ${Python3_EXECUTABLE} ${PROJECT_SOURCE_DIR}/tests/python/run_pytest.py
              ${PROJECT_SOURCE_DIR}/tests/python/test_${t}.py)
    set_tests_properties(python.${t} PROPERTIES ENVIRONMENT "${_afg_pytest_env}" SKIP_RETURN_CODE 77)
  endforeach()
  # `pip install --no-build-isolation .` into a fresh venv (tests/python/pip_install.py). Its CMake build folder sits
  # beside this one, at the same depth, so that ccache (CCACHE_BASEDIR) serves the objects this build compiled.
  set(_afg_pip_env "CMAKE_GENERATOR=${CMAKE_GENERATOR}" "CMAKE_ARGS=-DAFG_ENABLE_CUDA=OFF -DCMAKE_CXX_COMPILER=${CMAKE_CXX_COMPILER}")
  if(CMAKE_CXX_COMPILER_LAUNCHER)
    list(APPEND _afg_pip_env "CMAKE_CXX_COMPILER_LAUNCHER=${CMAKE_CXX_COMPILER_LAUNCHER}")
  endif()
  add_test(NAME python.pip_install
    COMMAND ${Python3_EXECUTABLE} ${PROJECT_SOURCE_DIR}/tests/python/pip_install.py ${PROJECT_SOURCE_DIR}
            ${CMAKE_CURRENT_BINARY_DIR}/pip ${CMAKE_BINARY_DIR}-pip ${PROJECT_VERSION})
  set_tests_properties(python.pip_install PROPERTIES ENVIRONMENT "${_afg_pip_env}" SKIP_RETURN_CODE 77 TIMEOUT 1800
                       LABELS pip)
endif()
