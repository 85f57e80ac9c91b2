# The reference CUT3R port: each part owns its folder and CMakeLists.txt.
#   model/  afg::reference  (config, safetensors weights, CPU backend, encoder, decoder, pose retriever, heads, session)
#   eval/   afg::eval       (trajectory and depth metrics, data formats, images, PLY, synthetic scenes)
#   cli/    the `afg` command-line tool
foreach(part model eval cli)
  if(EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/${part}/CMakeLists.txt)
    add_subdirectory(${part})
  endif()
endforeach()
