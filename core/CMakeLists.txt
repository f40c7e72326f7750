# core/ is the inference and training library shared by the CLI and the viewer.
# It must never link a graphics, window or GUI library: the check below fails the
# configure step if someone adds one.
file(GLOB_RECURSE DICE_CORE_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*.cpp)
add_library(dice_core STATIC ${DICE_CORE_SOURCES})
target_include_directories(dice_core PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(dice_core PUBLIC Eigen3::Eigen nlohmann_json::nlohmann_json OpenMP::OpenMP_CXX)
# Our threads are explicit (sample tiles, batch slices); Eigen must not start OpenMP teams of
# its own inside them or in single-threaded calls.
target_compile_definitions(dice_core PUBLIC EIGEN_NO_DEBUG EIGEN_DONT_PARALLELIZE DICE_SOURCE_DIR="${PROJECT_SOURCE_DIR}")

get_target_property(_dice_core_libs dice_core LINK_LIBRARIES)
foreach(_lib IN LISTS _dice_core_libs)
  if(_lib MATCHES "(GL|glfw|imgui|OSMesa|opencv)")
    message(FATAL_ERROR "core/ must not link graphics libraries (found ${_lib})")
  endif()
endforeach()

set_source_files_properties(${CMAKE_CURRENT_SOURCE_DIR}/base/version.cpp PROPERTIES
                            COMPILE_DEFINITIONS DICE_VERSION="${PROJECT_VERSION}")
