# One fuzz target per reader (README.md here). Every build makes a replay tool per target that
# runs the seed corpus and the regression inputs once (a CTest each); with -DDICE_FUZZ=ON
# (clang) the same sources also link against libFuzzer as fuzz_<reader>, which
# scripts/fuzz.sh runs for a time budget.
set(DICE_FUZZ_READERS scene eth_ucy safetensors trace view_state checkpoint)
foreach(reader IN LISTS DICE_FUZZ_READERS)
  set(sources ${CMAKE_CURRENT_SOURCE_DIR}/fuzz_${reader}.cpp)
  if(reader STREQUAL "view_state")
    # The view state is plain data (no GL, no ImGui): its reader compiles on its own.
    list(APPEND sources ${PROJECT_SOURCE_DIR}/app/view/view_state.cpp
                        ${PROJECT_SOURCE_DIR}/app/view/view_logic.cpp)
  endif()
  add_executable(fuzz_${reader}_replay ${sources} ${CMAKE_CURRENT_SOURCE_DIR}/replay_main.cpp)
  target_link_libraries(fuzz_${reader}_replay PRIVATE dice_core)
  add_test(NAME fuzz_${reader}_replay
           COMMAND fuzz_${reader}_replay ${CMAKE_CURRENT_SOURCE_DIR}/corpus/${reader}
                   ${CMAKE_CURRENT_SOURCE_DIR}/regressions/${reader})
  if(DICE_FUZZ)
    add_executable(fuzz_${reader} ${sources})
    target_link_libraries(fuzz_${reader} PRIVATE dice_core)
    target_link_options(fuzz_${reader} PRIVATE -fsanitize=fuzzer)
  endif()
endforeach()
