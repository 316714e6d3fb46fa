add_executable(tsfm-gradcheck gradcheck_demo.cpp)
target_link_libraries(tsfm-gradcheck PRIVATE tsfm::tsfm tsfm_compiled)

find_package(CLI11 REQUIRED)
add_executable(tsfm-synth tsfm_synth.cpp)
target_link_libraries(tsfm-synth PRIVATE tsfm::tsfm tsfm_compiled CLI11::CLI11)

foreach(tool train eval infer prepare plot)
  add_executable(tsfm-${tool} tsfm_${tool}.cpp)
  target_link_libraries(tsfm-${tool} PRIVATE tsfm::tsfm tsfm_compiled CLI11::CLI11)
endforeach()
if(TSFM_MPI)
  target_link_libraries(tsfm-train PRIVATE tsfm::mpi)
endif()

# The tools scripts/demo and the tests run, as one target: building it compiles them side by side (the
# Makefile generator builds the targets named on one command line one after another).
add_custom_target(tsfm-tools)
add_dependencies(tsfm-tools tsfm-synth tsfm-train tsfm-eval tsfm-infer tsfm-prepare tsfm-plot)
