# The reference CUT3R port: each part owns its folder and CMakeLists.txt.
#   model/  afg::reference  (config, safetensors weights, CPU backend, encoder, decoder, pose retriever, heads, session)
#   eval/   afg::eval       (trajectory and depth metrics, data formats, images, PLY, synthetic scenes)
#   runner/ afg::runner     (frames in, output files out: the streaming runner and the probe's analytics)
#   cli/    the `afg` command-line tool
foreach(part model eval runner cli)
  if(EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/${part}/CMakeLists.txt)
    add_subdirectory(${part})
  endif()
endforeach()
