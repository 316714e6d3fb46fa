# Installs tsfm into a scratch prefix, then configures, builds and runs the consumer against it.
file(REMOVE_RECURSE ${WORK})
foreach(step
    "${CMAKE_COMMAND};-S;${SRC};-B;${WORK}/tsfm-build;-G;${GENERATOR};-DTSFM_BUILD_TESTS=OFF;-DTSFM_BUILD_BENCH=OFF;-DTSFM_BUILD_EXAMPLES=OFF"
    "${CMAKE_COMMAND};--install;${WORK}/tsfm-build;--prefix;${WORK}/prefix"
    "${CMAKE_COMMAND};-S;${SRC}/tests/consumer;-B;${WORK}/build;-G;${GENERATOR};-DCMAKE_PREFIX_PATH=${WORK}/prefix"
    "${CMAKE_COMMAND};--build;${WORK}/build"
    "${WORK}/build/consumer")
  execute_process(COMMAND ${step} RESULT_VARIABLE rc)
  if(NOT rc EQUAL 0)
    message(FATAL_ERROR "consumer step failed (${rc}): ${step}")
  endif()
endforeach()
