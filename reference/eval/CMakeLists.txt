# afg::eval — the model-independent half of the runner: trajectory/depth metrics, data formats (TUM, KITTI, PNG/JPEG,
# 16-bit depth PNG, .npy, PLY), CUT3R preprocessing, SVG plots, synthetic scenes and frame sources.
find_package(Eigen3 3.3 REQUIRED NO_MODULE)
find_package(nlohmann_json 3 REQUIRED)
find_path(AFG_STB_INCLUDE_DIR stb/stb_image.h REQUIRED)

add_library(afg_eval STATIC
  trajectory.cpp
  depth_metrics.cpp
  image.cpp
  depth_io.cpp
  ply.cpp
  svg_plot.cpp
  synthetic.cpp
  frame_source.cpp
  camera.cpp
  stb_impl.cpp)
add_library(afg::eval ALIAS afg_eval)
target_include_directories(afg_eval PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/..)
target_include_directories(afg_eval SYSTEM PRIVATE ${AFG_STB_INCLUDE_DIR})
target_link_libraries(afg_eval PUBLIC afg::afg Eigen3::Eigen nlohmann_json::nlohmann_json PRIVATE afg_project_flags)
target_compile_features(afg_eval PUBLIC cxx_std_17)
# stb is third-party C: compile its single implementation unit without the project's warnings.
set_source_files_properties(stb_impl.cpp PROPERTIES COMPILE_OPTIONS "-w")

# tools/render_scenes.cpp: synthetic sequences (frames, depth, camera-to-world poses) as safetensors files for train/.
if(TARGET afg_reference)
  add_executable(afg_render_scenes ${PROJECT_SOURCE_DIR}/tools/render_scenes.cpp)
  target_link_libraries(afg_render_scenes PRIVATE afg::eval afg::reference afg_project_flags)
endif()
