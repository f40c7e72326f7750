cmake_minimum_required(VERSION 3.20)
project(dice VERSION 0.9.0 LANGUAGES CXX)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
set(CMAKE_EXPORT_COMPILE_COMMANDS ON)

if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "Build type" FORCE)
endif()

option(DICE_NATIVE "Generate code for this CPU (-march=native); turn off for portable binaries" ON)
option(DICE_SANITIZE "Build with AddressSanitizer and UndefinedBehaviorSanitizer" OFF)
option(DICE_BUILD_TESTS "Build the Catch2 test suite" ON)

add_compile_options(-Wall -Wextra -Wpedantic -Wno-unused-parameter)
if(DICE_NATIVE)
  add_compile_options(-march=native)
endif()
if(DICE_SANITIZE)
  # GCC 12 gives false -Wmaybe-uninitialized inside libstdc++ and Eigen at -O2 with sanitizers.
  add_compile_options(-fsanitize=address,undefined -fno-omit-frame-pointer -fno-sanitize-recover=undefined)
  if(CMAKE_CXX_COMPILER_ID STREQUAL "GNU")
    add_compile_options(-Wno-maybe-uninitialized)
  endif()
  add_link_options(-fsanitize=address,undefined)
endif()

option(DICE_FUZZ "Also build libFuzzer targets, one per reader (clang only; tests/fuzz)" OFF)
if(DICE_FUZZ)
  if(NOT CMAKE_CXX_COMPILER_ID MATCHES "Clang")
    message(FATAL_ERROR "DICE_FUZZ needs clang (CXX=clang++-14): libFuzzer is part of clang")
  endif()
  # Coverage instrumentation everywhere, so the fuzzer sees inside core/; only the fuzz targets
  # link libFuzzer itself (-fsanitize=fuzzer), the rest of the build stays ordinary programs.
  add_compile_options(-fsanitize=fuzzer-no-link)
endif()

find_package(Eigen3 3.3 REQUIRED NO_MODULE)
find_package(nlohmann_json 3 REQUIRED)
find_package(OpenMP REQUIRED COMPONENTS CXX)

add_subdirectory(core)
add_subdirectory(render)
add_subdirectory(app)
add_subdirectory(bench)

if(DICE_BUILD_TESTS)
  enable_testing()
  find_package(Catch2 2 REQUIRED)
  include(Catch)
  add_subdirectory(tests)
endif()
