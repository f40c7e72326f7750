# One fuzz target per reader (README.md here). Every build makes a replay tool per target that
# runs the seed corpus and the regression inputs once (a CTest each); with -DDICE_FUZZ=ON
# (clang) the same sources also link against libFuzzer as fuzz_<reader>, which
# scripts/fuzz.sh runs for a time budget.
set(DICE_FUZZ_READERS scene eth_ucy safetensors trace open_trace view_state checkpoint eval_shard prediction_set)
# Large inputs that a parser linear in its input reads in well under a second and a quadratic
# one (nlohmann's callback parser: 60 s at 1.5 MB) does not read in minutes: 4 MB of empty
# objects in one array, generated here rather than committed. The replay gives each input
# 10 s, 50× what the linear reader needs under the sanitizers.
set(DICE_LARGE_INPUTS ${CMAKE_CURRENT_BINARY_DIR}/large)
string(REPEAT "{}," 1400000 _dice_empty_objects)
file(WRITE ${DICE_LARGE_INPUTS}/empty_objects_4mb.json "{\"x\":[${_dice_empty_objects}{}]}")
string(REPEAT "[" 2000000 _dice_open)
file(WRITE ${DICE_LARGE_INPUTS}/open_brackets_2mb.json "{\"x\":${_dice_open}")
foreach(reader IN LISTS DICE_FUZZ_READERS)
  set(sources ${CMAKE_CURRENT_SOURCE_DIR}/fuzz_${reader}.cpp)
  if(reader STREQUAL "view_state")
    # The view state is plain data (no GL, no ImGui): its reader compiles on its own.
    list(APPEND sources ${PROJECT_SOURCE_DIR}/app/view/view_state.cpp
                        ${PROJECT_SOURCE_DIR}/app/view/view_logic.cpp
                        ${PROJECT_SOURCE_DIR}/render/colour_scale.cpp)
  endif()
  add_executable(fuzz_${reader}_replay ${sources} ${CMAKE_CURRENT_SOURCE_DIR}/replay_main.cpp)
  target_link_libraries(fuzz_${reader}_replay PRIVATE dice_core)
  set(large "")
  if(NOT reader STREQUAL "eth_ucy" AND NOT reader STREQUAL "safetensors" AND
     NOT reader STREQUAL "prediction_set")
    set(large ${DICE_LARGE_INPUTS})  # the JSON readers
  endif()
  add_test(NAME fuzz_${reader}_replay
           COMMAND fuzz_${reader}_replay --time-limit 10 ${CMAKE_CURRENT_SOURCE_DIR}/corpus/${reader}
                   ${CMAKE_CURRENT_SOURCE_DIR}/regressions/${reader} ${large})
  if(DICE_FUZZ)
    add_executable(fuzz_${reader} ${sources})
    target_link_libraries(fuzz_${reader} PRIVATE dice_core)
    target_link_options(fuzz_${reader} PRIVATE -fsanitize=fuzzer)
  endif()
endforeach()
