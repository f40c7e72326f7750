# render/: figures as draw lists, and the backends that turn them into pixels (GL 3.3 core
# through OSMesa), vector SVG, and PNG/video files (OpenCV). core/ stays free of all of this.
find_package(OpenCV 4 REQUIRED COMPONENTS core imgproc imgcodecs videoio)
find_package(PkgConfig REQUIRED)
pkg_check_modules(OSMESA REQUIRED IMPORTED_TARGET osmesa)

file(GLOB DICE_RENDER_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*.cpp)
add_library(dice_render STATIC ${DICE_RENDER_SOURCES})
target_include_directories(dice_render PUBLIC ${PROJECT_SOURCE_DIR})
target_include_directories(dice_render SYSTEM PRIVATE ${OpenCV_INCLUDE_DIRS})
target_link_libraries(dice_render PUBLIC dice_core PRIVATE PkgConfig::OSMESA ${OpenCV_LIBS})

# The font is assembled into the library (.incbin), so figures need no path at run time.
set(DICE_FONT_FILE ${PROJECT_SOURCE_DIR}/assets/fonts/DejaVuSans.ttf)
set_source_files_properties(font_data.cpp PROPERTIES
  COMPILE_DEFINITIONS DICE_FONT_FILE="${DICE_FONT_FILE}"
  OBJECT_DEPENDS ${DICE_FONT_FILE})
