find_package(benchmark REQUIRED)
add_executable(bench_conv bench_conv.cpp)
target_link_libraries(bench_conv PRIVATE tsfm::tsfm benchmark::benchmark)
