file(GLOB DICE_CLI_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/dice/*.cpp)
add_executable(dice ${DICE_CLI_SOURCES})
target_link_libraries(dice PRIVATE dice_core dice_render)
target_include_directories(dice PRIVATE ${PROJECT_SOURCE_DIR})

# dice-view: the interactive inspector (GLFW + Dear ImGui 1.86). Debian's libimgui.a carries the
# GLFW and OpenGL3 backends; its pkg-config file adds -lstb. The viewer uses GLFW only: OSMesa
# stays with the headless `dice render` (one process must not mix the two).
find_package(PkgConfig REQUIRED)
find_package(Threads REQUIRED)
pkg_check_modules(IMGUI REQUIRED IMPORTED_TARGET imgui)
pkg_check_modules(GLFW REQUIRED IMPORTED_TARGET glfw3)
file(GLOB DICE_VIEW_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/view/*.cpp)
add_executable(dice-view ${DICE_VIEW_SOURCES})
target_link_libraries(dice-view PRIVATE dice_core dice_render PkgConfig::IMGUI PkgConfig::GLFW
                      Threads::Threads)
target_include_directories(dice-view PRIVATE ${PROJECT_SOURCE_DIR})
target_compile_definitions(dice-view PRIVATE DICE_ASSETS_DIR="${PROJECT_SOURCE_DIR}/assets")
