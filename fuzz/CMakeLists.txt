# libFuzzer targets for every parser that reads outside data. A separate CMake project so the normal build never
# pays for it:
#   cmake -S fuzz -B build-fuzz -DCMAKE_CXX_COMPILER=clang++-14 && cmake --build build-fuzz -j2
#   build-fuzz/fuzz_spec fuzz/corpus/spec -max_total_time=60        (scripts/fuzz runs them all)
# Each target is built with -fsanitize=fuzzer,address,undefined and compiles the reference sources it needs itself.
cmake_minimum_required(VERSION 3.25)
project(afg_fuzz LANGUAGES CXX)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE RelWithDebInfo)
endif()
if(NOT CMAKE_CXX_COMPILER_ID STREQUAL "Clang")
  message(FATAL_ERROR "fuzz/ needs clang (libFuzzer): -DCMAKE_CXX_COMPILER=clang++-14")
endif()

set(AFG_ROOT ${CMAKE_CURRENT_SOURCE_DIR}/..)
find_package(nlohmann_json 3 REQUIRED)
find_package(Eigen3 3.3 REQUIRED NO_MODULE)
find_path(AFG_STB_INCLUDE_DIR stb/stb_image.h REQUIRED)

set(AFG_FUZZ_FLAGS -fsanitize=fuzzer,address,undefined -fno-sanitize-recover=undefined -fno-omit-frame-pointer)

# Libraries of reference sources, instrumented for coverage (fuzzer-no-link) and the sanitizers.
function(afg_fuzz_library name)
  add_library(${name} STATIC ${ARGN})
  target_include_directories(${name} PUBLIC ${AFG_ROOT}/reference ${AFG_ROOT}/include)
  target_include_directories(${name} SYSTEM PRIVATE ${AFG_STB_INCLUDE_DIR})
  target_link_libraries(${name} PUBLIC nlohmann_json::nlohmann_json Eigen3::Eigen)
  target_compile_options(${name} PRIVATE -fsanitize=fuzzer-no-link,address,undefined -fno-sanitize-recover=undefined
                                         -fno-omit-frame-pointer)
endfunction()
afg_fuzz_library(afg_fuzz_model ${AFG_ROOT}/reference/model/safetensors.cpp ${AFG_ROOT}/reference/model/config.cpp)
afg_fuzz_library(afg_fuzz_eval ${AFG_ROOT}/reference/eval/image.cpp ${AFG_ROOT}/reference/eval/stb_impl.cpp
                 ${AFG_ROOT}/reference/eval/trajectory.cpp ${AFG_ROOT}/reference/eval/ply.cpp
                 ${AFG_ROOT}/reference/eval/depth_io.cpp ${AFG_ROOT}/reference/eval/depth_metrics.cpp
                 ${AFG_ROOT}/reference/eval/synthetic.cpp)
set_source_files_properties(${AFG_ROOT}/reference/eval/stb_impl.cpp PROPERTIES COMPILE_OPTIONS "-w")

function(afg_fuzz_target name lib)
  add_executable(${name} targets/${name}.cpp)
  target_link_libraries(${name} PRIVATE ${lib})
  target_include_directories(${name} PRIVATE ${AFG_ROOT}/reference ${AFG_ROOT}/include)
  target_compile_options(${name} PRIVATE ${AFG_FUZZ_FLAGS})
  target_link_options(${name} PRIVATE ${AFG_FUZZ_FLAGS})
endfunction()
afg_fuzz_target(fuzz_safetensors afg_fuzz_model)
afg_fuzz_target(fuzz_config afg_fuzz_model)
afg_fuzz_target(fuzz_image afg_fuzz_eval)
afg_fuzz_target(fuzz_trajectory afg_fuzz_eval)
afg_fuzz_target(fuzz_ply afg_fuzz_eval)
afg_fuzz_target(fuzz_depth afg_fuzz_eval)
afg_fuzz_target(fuzz_synthetic afg_fuzz_eval)
# The rule-spec parser is header-only.
add_executable(fuzz_spec targets/fuzz_spec.cpp)
target_include_directories(fuzz_spec PRIVATE ${AFG_ROOT}/include)
target_compile_options(fuzz_spec PRIVATE ${AFG_FUZZ_FLAGS})
target_link_options(fuzz_spec PRIVATE ${AFG_FUZZ_FLAGS})
