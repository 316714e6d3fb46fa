find_package(doctest REQUIRED)
include(doctest)

add_executable(tsfm_tests
  test_main.cpp
  test_tensor.cpp
  test_tape.cpp
  test_elementwise.cpp
  test_layers.cpp
  test_conv.cpp
  test_basic_block.cpp
  test_safetensors.cpp
  test_sampler.cpp
  test_pose.cpp
  test_inverse_warp.cpp
  test_flow_reversal.cpp
  test_forward_warp.cpp
  test_ssim.cpp
  test_thermal.cpp
  test_image_npy.cpp
  test_dataset.cpp
  test_synth.cpp
  test_nets.cpp
  test_weights.cpp
  test_adam_checkpoint.cpp
  test_loss.cpp
  test_train.cpp
  test_eval.cpp
  test_infer.cpp
  test_fused.cpp)
target_link_libraries(tsfm_tests PRIVATE tsfm::tsfm doctest::doctest)
# GCC 12 reports false maybe-uninitialized warnings inside Eigen's AVX-512 intrinsics.
target_compile_options(tsfm_tests PRIVATE -Wall -Wextra -Wno-maybe-uninitialized)
target_compile_definitions(tsfm_tests PRIVATE TSFM_DATA_DIR="${PROJECT_SOURCE_DIR}/data"
                           TSFM_FIXTURE_DIR="${PROJECT_SOURCE_DIR}/data/fixtures")
doctest_discover_tests(tsfm_tests)

# The parsers of untrusted files (truncated, corrupted) again under AddressSanitizer and UBSan.
add_executable(tsfm_io_asan test_main.cpp test_safetensors.cpp test_image_npy.cpp test_dataset.cpp)
target_link_libraries(tsfm_io_asan PRIVATE tsfm::tsfm doctest::doctest)
target_compile_options(tsfm_io_asan PRIVATE -O1 -g -fno-omit-frame-pointer
                       -fsanitize=address,undefined -fno-sanitize-recover=all -Wno-maybe-uninitialized)
target_link_options(tsfm_io_asan PRIVATE -fsanitize=address,undefined)
target_compile_definitions(tsfm_io_asan PRIVATE TSFM_DATA_DIR="${PROJECT_SOURCE_DIR}/data"
                           TSFM_FIXTURE_DIR="${PROJECT_SOURCE_DIR}/data/fixtures")
doctest_discover_tests(tsfm_io_asan TEST_PREFIX "asan: ")

# A consumer project built against the installed package (find_package(tsfm CONFIG)).
add_test(NAME consumer_find_package
  COMMAND ${CMAKE_COMMAND} -DSRC=${PROJECT_SOURCE_DIR} -DWORK=${CMAKE_CURRENT_BINARY_DIR}/consumer
          -DGENERATOR=${CMAKE_GENERATOR} -P ${CMAKE_CURRENT_SOURCE_DIR}/consumer/run.cmake)

# kill -9 mid-epoch, then --resume: the same final weights and logs as an uninterrupted run.
if(TSFM_BUILD_EXAMPLES)
  add_test(NAME resume_after_kill
    COMMAND bash ${CMAKE_CURRENT_SOURCE_DIR}/resume_kill.sh $<TARGET_FILE:tsfm-train>
            ${PROJECT_SOURCE_DIR}/data/sample ${CMAKE_CURRENT_BINARY_DIR}/resume_kill)
endif()
