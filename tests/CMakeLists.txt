file(GLOB DICE_TEST_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/test_*.cpp)
add_executable(dice_tests ${DICE_TEST_SOURCES})
target_link_libraries(dice_tests PRIVATE dice_core Catch2::Catch2WithMain)
target_compile_definitions(dice_tests PRIVATE
  DICE_TEST_DATA_DIR="${PROJECT_SOURCE_DIR}/../shared/data/eth_ucy"
  DICE_CLI_PATH="$<TARGET_FILE:dice>")
add_dependencies(dice_tests dice)
catch_discover_tests(dice_tests)
