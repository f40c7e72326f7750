# Benchmark programs: speed is measured here and by `dice bench`, never asserted in tests.
add_executable(bench_denoiser bench_denoiser.cpp)
target_link_libraries(bench_denoiser PRIVATE dice_core)
