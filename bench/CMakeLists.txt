# Benchmark programs: speed is measured here and by `dice bench`, never asserted in tests.
add_executable(bench_denoiser bench_denoiser.cpp)
target_link_libraries(bench_denoiser PRIVATE dice_core)
add_executable(bench_shared_lines bench_shared_lines.cpp)
target_link_libraries(bench_shared_lines PRIVATE dice_core)
add_executable(bench_readers bench_readers.cpp)
target_link_libraries(bench_readers PRIVATE dice_core)
add_executable(bench_predictions bench_predictions.cpp)
target_link_libraries(bench_predictions PRIVATE dice_core)
