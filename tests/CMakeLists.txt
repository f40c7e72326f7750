file(GLOB DICE_TEST_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/test_*.cpp)
add_executable(dice_tests ${DICE_TEST_SOURCES})
target_link_libraries(dice_tests PRIVATE dice_core Catch2::Catch2WithMain)
target_compile_definitions(dice_tests PRIVATE
  DICE_TEST_DATA_DIR="${PROJECT_SOURCE_DIR}/../shared/data/eth_ucy"
  DICE_CLI_PATH="$<TARGET_FILE:dice>")
add_dependencies(dice_tests dice)
catch_discover_tests(dice_tests)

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
catch_discover_tests(dice_render_tests)
