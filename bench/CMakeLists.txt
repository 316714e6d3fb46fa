# Google Benchmark programs. Not part of `all` (scripts/test does not build them): build them
# with the `bench` target or scripts/bench.
find_package(benchmark REQUIRED)
add_custom_target(bench)
foreach(b conv warp nets step)
  add_executable(bench_${b} EXCLUDE_FROM_ALL bench_${b}.cpp)
  target_link_libraries(bench_${b} PRIVATE tsfm::tsfm tsfm_compiled benchmark::benchmark)
  add_dependencies(bench bench_${b})
endforeach()
