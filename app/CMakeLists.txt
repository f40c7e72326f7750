file(GLOB DICE_CLI_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/dice/*.cpp)
add_executable(dice ${DICE_CLI_SOURCES})
target_link_libraries(dice PRIVATE dice_core dice_render)
target_include_directories(dice PRIVATE ${PROJECT_SOURCE_DIR})
