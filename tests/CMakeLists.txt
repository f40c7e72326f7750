file(GLOB DICE_TEST_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/test_*.cpp)
# The viewer's state reader is plain data (no GL, no ImGui), so its tests run here too.
add_executable(dice_tests ${DICE_TEST_SOURCES} ${PROJECT_SOURCE_DIR}/app/view/view_state.cpp
                          ${PROJECT_SOURCE_DIR}/app/view/view_logic.cpp
                          ${PROJECT_SOURCE_DIR}/render/colour_scale.cpp)
target_link_libraries(dice_tests PRIVATE dice_core Catch2::Catch2WithMain)
target_compile_definitions(dice_tests PRIVATE
  DICE_TEST_DATA_DIR="${PROJECT_SOURCE_DIR}/../shared/data/eth_ucy"
  DICE_CLI_PATH="$<TARGET_FILE:dice>")
add_dependencies(dice_tests dice)
# -w NoTests: a test that runs no test case fails. catch_discover_tests splits a name at ';' (a
# CMake list), and the halves, matching no test case, used to pass without running anything.
catch_discover_tests(dice_tests EXTRA_ARGS -w NoTests)

# The renderer's tests: their own binary, so they build and run on draw lists and images alone.
file(GLOB DICE_RENDER_TEST_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/render_test_*.cpp)
add_executable(dice_render_tests ${DICE_RENDER_TEST_SOURCES})
# OpenCV checks our viridis against its table and reads our videos back.
find_package(OpenCV 4 REQUIRED COMPONENTS core imgproc videoio)
target_link_libraries(dice_render_tests PRIVATE dice_render opencv_core opencv_imgproc
                      opencv_videoio Catch2::Catch2WithMain)
target_compile_definitions(dice_render_tests PRIVATE
  DICE_GOLDEN_DIR="${PROJECT_SOURCE_DIR}/tests/golden"
  DICE_SCREENSHOT_DIR="${PROJECT_SOURCE_DIR}/screenshots")
catch_discover_tests(dice_render_tests EXTRA_ARGS -w NoTests)

# dice-view under Xvfb: scripted steps, panels and screenshots (skipped without xvfb-run).
add_executable(dice_png_check ${CMAKE_CURRENT_SOURCE_DIR}/png_check.cpp)
target_link_libraries(dice_png_check PRIVATE dice_render)
add_test(NAME dice_view_smoke
         COMMAND sh ${CMAKE_CURRENT_SOURCE_DIR}/view_smoke.sh $<TARGET_FILE:dice-view>
                 $<TARGET_FILE:dice_png_check> ${PROJECT_SOURCE_DIR}
                 ${CMAKE_CURRENT_BINARY_DIR}/view_smoke $<TARGET_FILE:dice>)
set_tests_properties(dice_view_smoke PROPERTIES SKIP_RETURN_CODE 77 TIMEOUT 300)
# dice-view under real X input (xdotool): open, click, keys, typing, scorer row, failure finder,
# a trace and a prediction set (which dice makes) without a model.
add_test(NAME dice_view_input
         COMMAND sh ${CMAKE_CURRENT_SOURCE_DIR}/view_input.sh $<TARGET_FILE:dice-view>
                 $<TARGET_FILE:dice_png_check> ${PROJECT_SOURCE_DIR}
                 ${CMAKE_CURRENT_BINARY_DIR}/view_input $<TARGET_FILE:dice>)
# Not beside the smoke test: two viewers on two cores make each slower than its own timeouts.
set_tests_properties(dice_view_input PROPERTIES SKIP_RETURN_CODE 77 TIMEOUT 600 RUN_SERIAL ON)

# One release everywhere: dice, dice-view and the Python package (docs/history.md, numbering).
add_test(NAME version_agrees
         COMMAND sh ${CMAKE_CURRENT_SOURCE_DIR}/version_test.sh ${PROJECT_VERSION}
                 $<TARGET_FILE:dice> $<TARGET_FILE:dice-view> ${PROJECT_SOURCE_DIR})

# docs/trace.schema.json against the traces dice writes and the hand-written examples (skipped,
# 77, without python3-jsonschema).
add_test(NAME trace_schema
         COMMAND /usr/bin/python3 ${CMAKE_CURRENT_SOURCE_DIR}/trace_schema.py $<TARGET_FILE:dice>
                 ${PROJECT_SOURCE_DIR} ${CMAKE_CURRENT_BINARY_DIR}/trace_schema)
set_tests_properties(trace_schema PROPERTIES SKIP_RETURN_CODE 77 TIMEOUT 300)

# The readers' fuzz targets: replayed on their corpus in every build, fuzzed with -DDICE_FUZZ=ON.
add_subdirectory(fuzz)

# The PyTorch bridge (python/, docs/pytorch.md "Tests"): pytest on one file of python/tests/ each
# (parity with dice predict traces, weights round trips, torchrun training, the install, the
# docs' example, ...), its temporary files under python_NAME/ here. Each is skipped (77) where
# /usr/bin/python3 cannot import torch, numpy and pytest, or where every test in it was skipped.
foreach(check parity roundtrip readers torchrun data_eth hardening recorder install docs_example
              predictions flow_example)
  add_test(NAME python_${check}
           COMMAND sh ${CMAKE_CURRENT_SOURCE_DIR}/python_test.sh
                   ${PROJECT_SOURCE_DIR}/python/tests/test_${check}.py $<TARGET_FILE:dice>
                   ${CMAKE_CURRENT_BINARY_DIR}/python_${check})
  set_tests_properties(python_${check} PROPERTIES SKIP_RETURN_CODE 77 TIMEOUT 300)
endforeach()
