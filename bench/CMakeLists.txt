# Google Benchmark programs. Not part of `all` (scripts/test does not build them): build them
# with the `bench` target or scripts/bench.
find_package(benchmark REQUIRED)
add_custom_target(bench)
foreach(b conv warp nets step gemm peak)
  add_executable(bench_${b} EXCLUDE_FROM_ALL bench_${b}.cpp)
  target_link_libraries(bench_${b} PRIVATE tsfm::tsfm tsfm_compiled benchmark::benchmark)
  add_dependencies(bench bench_${b})
endforeach()

# Data parallel over MPI: run it under mpirun (bench_allreduce.cpp says how).
if(TSFM_MPI)
  add_executable(bench_allreduce EXCLUDE_FROM_ALL bench_allreduce.cpp)
  target_link_libraries(bench_allreduce PRIVATE tsfm_compiled tsfm::mpi benchmark::benchmark)
  add_dependencies(bench bench_allreduce)
endif()

# bench_gemm against the BLAS libraries, where they are installed (libopenblas-openmp-dev,
# libblis-openmp-dev): development aids for choosing the GEMM, never linked into the project.
find_library(TSFM_OPENBLAS_OPENMP openblas PATHS /usr/lib/x86_64-linux-gnu/openblas-openmp
             NO_DEFAULT_PATH)
find_library(TSFM_BLIS_OPENMP blis PATHS /usr/lib/x86_64-linux-gnu/blis-openmp NO_DEFAULT_PATH)
foreach(blas openblas blis)
  string(TOUPPER ${blas} upper)
  set(lib ${TSFM_${upper}_OPENMP})
  if(lib)
    add_executable(bench_gemm_${blas} EXCLUDE_FROM_ALL bench_gemm.cpp)
    target_compile_definitions(bench_gemm_${blas} PRIVATE TSFM_BENCH_BLAS="${blas}")
    target_link_libraries(bench_gemm_${blas} PRIVATE tsfm::tsfm benchmark::benchmark ${lib})
    add_dependencies(bench bench_gemm_${blas})
  endif()
endforeach()
