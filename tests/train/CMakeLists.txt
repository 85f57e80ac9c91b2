# Tests of the PyTorch port and its training script (train/): Debian's python3-torch, python3-numpy, python3-pytest.
# run_pytest.py exits 77 (skipped, with the reason) where torch is not importable or any test skipped itself.
option(AFG_TEST_TORCH "Register the PyTorch port's tests (Python only: one build of a CI run is enough)" ON)
if(NOT AFG_TEST_TORCH)
  return()
endif()
set(AFG_TORCH_PYTHON /usr/bin/python3 CACHE FILEPATH "Python that imports torch, numpy and pytest (train/ tests)")
if(NOT EXISTS ${AFG_TORCH_PYTHON})
  message(STATUS "afg: ${AFG_TORCH_PYTHON} not found; the PyTorch port's tests are not registered")
  return()
endif()

foreach(part torch_parity raymap_parity checkpoint_roundtrip train_losses render_scenes families train_resume window_turns graft
             stated_turns trajectory_targets length_profile
             afg_agreement
             trained_model state_dependence)
  add_test(NAME train.${part}
           COMMAND ${AFG_TORCH_PYTHON} -B ${CMAKE_CURRENT_SOURCE_DIR}/run_pytest.py test_${part}.py
           WORKING_DIRECTORY ${CMAKE_CURRENT_SOURCE_DIR})
  set_tests_properties(train.${part} PROPERTIES SKIP_RETURN_CODE 77 TIMEOUT 600 LABELS train
                       ENVIRONMENT "PYTHONDONTWRITEBYTECODE=1;OMP_NUM_THREADS=1")
endforeach()
# The renderer's files, the training script and the shipped model's checks need the renderer binary.
if(TARGET afg_render_scenes)
  set_property(TEST train.render_scenes train.families train.train_resume train.window_turns train.stated_turns train.trajectory_targets train.length_profile
               train.trained_model train.state_dependence APPEND PROPERTY
               ENVIRONMENT "AFG_RENDER_SCENES=$<TARGET_FILE:afg_render_scenes>")
else()
  set_tests_properties(train.render_scenes train.families train.train_resume train.window_turns train.stated_turns train.trajectory_targets train.length_profile
               train.trained_model train.state_dependence PROPERTIES
                       DISABLED TRUE)
endif()
# Agreement of the two ports on a model of the training script's layout, and the shipped model's runs, need the afg tool.
if(TARGET afg_cli)
  set_property(TEST train.afg_agreement train.stated_turns train.length_profile train.trained_model train.state_dependence APPEND PROPERTY ENVIRONMENT "AFG_CLI=$<TARGET_FILE:afg_cli>")
else()
  set_tests_properties(train.afg_agreement train.stated_turns train.length_profile train.trained_model train.state_dependence PROPERTIES DISABLED TRUE)
endif()
