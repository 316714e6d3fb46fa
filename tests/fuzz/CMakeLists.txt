# libFuzzer harnesses, one a loader of user files (tests/fuzz/README.md). A build of their own,
# with clang: scripts/fuzz configures it (-DTSFM_FUZZ=ON, CXX=clang++) and runs them.
if(NOT CMAKE_CXX_COMPILER_ID MATCHES "Clang")
  message(FATAL_ERROR "TSFM_FUZZ needs clang (libFuzzer is clang's): configure with "
                      "-DCMAKE_CXX_COMPILER=clang++, as scripts/fuzz does")
endif()
set(TSFM_FUZZERS png npy npy_dict safetensors weights checkpoint calib poses split run_json)
foreach(name IN LISTS TSFM_FUZZERS)
  add_executable(fuzz_${name} fuzz_${name}.cpp)
  target_link_libraries(fuzz_${name} PRIVATE tsfm::tsfm)
  target_compile_options(fuzz_${name} PRIVATE -O1 -g -fno-omit-frame-pointer
                         -fsanitize=fuzzer,address,undefined -fno-sanitize-recover=all)
  target_link_options(fuzz_${name} PRIVATE -fsanitize=fuzzer,address,undefined)
endforeach()
add_executable(fuzz_make_seeds make_seeds.cpp)
target_link_libraries(fuzz_make_seeds PRIVATE tsfm::tsfm)
