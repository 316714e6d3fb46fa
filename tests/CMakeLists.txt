find_package(doctest REQUIRED)
include(doctest)

# The tests, one binary a layer; `ctest -L <layer>` runs one layer.
set(TSFM_TEST_LAYERS core_ops geometry nn_loss data_io train_eval)
set(core_ops_tests test_tensor.cpp test_tape.cpp test_elementwise.cpp test_layers.cpp test_conv.cpp
    test_sampler.cpp test_ssim.cpp test_profile.cpp test_alloc_plan.cpp)
set(geometry_tests test_pose.cpp test_derotate.cpp test_inverse_warp.cpp test_flow_reversal.cpp
    test_forward_warp.cpp)
set(nn_loss_tests test_basic_block.cpp test_fused.cpp test_nets.cpp test_weights.cpp test_loss.cpp
    test_photometric.cpp test_fold_bn.cpp)
set(data_io_tests test_safetensors.cpp test_image_npy.cpp test_thermal.cpp test_dataset.cpp
    test_synth.cpp test_limits.cpp test_pickle.cpp test_prepare.cpp test_camera.cpp
    test_loss_image.cpp)
set(train_eval_tests test_adam_checkpoint.cpp test_train.cpp test_eval.cpp test_infer.cpp
    test_faults.cpp test_plot.cpp)

# Each layer's files compile as few translation units (CMake's unity build), so the headers are
# parsed and the templates instantiated once a batch, not once a file. -DTSFM_UNITY_TESTS=OFF
# compiles them one by one, which rebuilds less after an edit of one test file.
option(TSFM_UNITY_TESTS "Compile each test layer's files together" ON)
set(core_ops_batch 4)
set(geometry_batch 4)
set(nn_loss_batch 3)
set(data_io_batch 3)
set(train_eval_batch 2)

# doctest's main, compiled once for every test binary.
# Under the sanitizers (scripts/test --sanitize) every process runs several times slower: the
# timeouts of the long tests stretch with it.
set(TSFM_TIMEOUT_SCALE 1)
if(TSFM_SANITIZE)
  set(TSFM_TIMEOUT_SCALE 4)
endif()
math(EXPR TSFM_TIMEOUT_600 "600 * ${TSFM_TIMEOUT_SCALE}")
math(EXPR TSFM_TIMEOUT_1200 "1200 * ${TSFM_TIMEOUT_SCALE}")

add_library(tsfm_test_main OBJECT test_main.cpp)
target_link_libraries(tsfm_test_main PRIVATE doctest::doctest)

# Where the tests find the shipped sample and the PyTorch fixtures.
function(tsfm_test_data target)
  target_compile_definitions(${target} PRIVATE TSFM_DATA_DIR="${PROJECT_SOURCE_DIR}/data"
                             TSFM_FIXTURE_DIR="${PROJECT_SOURCE_DIR}/data/fixtures")
endfunction()

# Threads: ctest runs two tests at a time on a 2-core machine, so each test process runs one
# OpenMP thread unless it sets its own count (the tests of thread-count independence do):
# oversubscribed OpenMP barriers would make the heavy tests several times slower.
foreach(layer IN LISTS TSFM_TEST_LAYERS)
  set(target tsfm_test_${layer})
  add_executable(${target} ${${layer}_tests} $<TARGET_OBJECTS:tsfm_test_main>)
  target_link_libraries(${target} PRIVATE tsfm_compiled doctest::doctest)
  # GCC 12 reports false maybe-uninitialized warnings inside Eigen's AVX-512 intrinsics.
  target_compile_options(${target} PRIVATE -Wall -Wextra -Wno-maybe-uninitialized)
  tsfm_test_data(${target})
  set_target_properties(${target} PROPERTIES UNITY_BUILD ${TSFM_UNITY_TESTS}
                        UNITY_BUILD_BATCH_SIZE ${${layer}_batch})
  doctest_discover_tests(${target} PROPERTIES LABELS ${layer} ENVIRONMENT OMP_NUM_THREADS=1)
endforeach()

# The parsers of untrusted files (truncated, corrupted, the fuzzers' seeds and past findings)
# again under AddressSanitizer and UBSan, unoptimised: it compiles in a third of the time of -O1,
# and these tests run in seconds either way. (scripts/test --sanitize builds every test so.)
add_executable(tsfm_io_asan test_safetensors.cpp test_image_npy.cpp test_dataset.cpp
               test_limits.cpp test_pickle.cpp test_fuzz_inputs.cpp $<TARGET_OBJECTS:tsfm_test_main>)
target_link_libraries(tsfm_io_asan PRIVATE tsfm::tsfm doctest::doctest)
target_compile_options(tsfm_io_asan PRIVATE -O0 -g -fno-omit-frame-pointer
                       -fsanitize=address,undefined -fno-sanitize-recover=all -Wno-maybe-uninitialized)
target_link_options(tsfm_io_asan PRIVATE -fsanitize=address,undefined)
tsfm_test_data(tsfm_io_asan)
set_target_properties(tsfm_io_asan PROPERTIES UNITY_BUILD ${TSFM_UNITY_TESTS} UNITY_BUILD_BATCH_SIZE 4)
doctest_discover_tests(tsfm_io_asan TEST_PREFIX "asan: " PROPERTIES LABELS asan
                       ENVIRONMENT OMP_NUM_THREADS=1)

# Data-parallel training over MPI, two ranks on loopback (OpenMPI refuses root without the two
# variables; CI runs as root). Each rank one thread, as the other tests. The "isolated" launcher
# starts them on this machine without OpenMPI 4.1's default one, which fails where no ssh is
# installed, even for local ranks.
if(TSFM_MPI)
  add_executable(tsfm_test_mpi test_mpi.cpp)
  target_link_libraries(tsfm_test_mpi PRIVATE tsfm_compiled tsfm::mpi doctest::doctest)
  target_compile_options(tsfm_test_mpi PRIVATE -Wall -Wextra -Wno-maybe-uninitialized)
  tsfm_test_data(tsfm_test_mpi)
  set(TSFM_MPIRUN ${MPIEXEC_EXECUTABLE} ${MPIEXEC_NUMPROC_FLAG} 2 --oversubscribe)
  set(TSFM_MPI_ENV OMP_NUM_THREADS=1 OMPI_ALLOW_RUN_AS_ROOT=1 OMPI_ALLOW_RUN_AS_ROOT_CONFIRM=1
      OMPI_MCA_rmaps_base_oversubscribe=1 OMPI_MCA_plm=isolated)
  # Under the sanitizers the MPI tests run without LeakSanitizer (AddressSanitizer and UBSan stay
  # on): OpenMPI 4.1 unloads its components (mca_*.so) in MPI_Finalize, so what they keep is
  # reported from unknown modules that no suppression can name, and it has no setting that keeps
  # them loaded. Leaks of the project's own code are checked by every other test.
  if(TSFM_SANITIZE)
    list(APPEND TSFM_MPI_ENV
         ASAN_OPTIONS=abort_on_error=1:detect_leaks=0:strict_string_checks=1)
  endif()
  add_test(NAME mpi_data_parallel COMMAND ${TSFM_MPIRUN} $<TARGET_FILE:tsfm_test_mpi>)
  set_tests_properties(mpi_data_parallel PROPERTIES LABELS mpi PROCESSORS 2 TIMEOUT ${TSFM_TIMEOUT_600}
                       ENVIRONMENT "${TSFM_MPI_ENV}")
  if(TSFM_BUILD_EXAMPLES)
    string(REPLACE ";" " " mpirun_line "${TSFM_MPIRUN}")
    add_test(NAME mpi_killed_rank
      COMMAND bash ${CMAKE_CURRENT_SOURCE_DIR}/mpi_kill.sh "${mpirun_line}" $<TARGET_FILE:tsfm-train>
              ${PROJECT_SOURCE_DIR}/data/sample ${CMAKE_CURRENT_BINARY_DIR}/mpi_kill)
    set_tests_properties(mpi_killed_rank PROPERTIES LABELS mpi PROCESSORS 2 TIMEOUT ${TSFM_TIMEOUT_600}
                         ENVIRONMENT "${TSFM_MPI_ENV}")
  endif()
endif()

# A consumer project built against the installed package (find_package(tsfm CONFIG)).
add_test(NAME consumer_find_package
  COMMAND ${CMAKE_COMMAND} -DSRC=${PROJECT_SOURCE_DIR} -DWORK=${CMAKE_CURRENT_BINARY_DIR}/consumer
          -DGENERATOR=${CMAKE_GENERATOR} -P ${CMAKE_CURRENT_SOURCE_DIR}/consumer/run.cmake)
set_tests_properties(consumer_find_package PROPERTIES LABELS package COST 50)

# kill -9 mid-epoch, then --resume: the same final weights and logs as an uninterrupted run.
if(TSFM_BUILD_EXAMPLES)
  add_test(NAME resume_after_kill
    COMMAND bash ${CMAKE_CURRENT_SOURCE_DIR}/resume_kill.sh $<TARGET_FILE:tsfm-train>
            ${PROJECT_SOURCE_DIR}/data/sample ${CMAKE_CURRENT_BINARY_DIR}/resume_kill)
  set_tests_properties(resume_after_kill PROPERTIES LABELS train_eval PROCESSORS 2 COST 100)
  # Faults with real processes and file systems (a full tmpfs, a read-only mount where root).
  add_test(NAME faults_processes_and_disks
    COMMAND bash ${CMAKE_CURRENT_SOURCE_DIR}/faults.sh $<TARGET_FILE:tsfm-train>
            ${PROJECT_SOURCE_DIR}/data/sample ${CMAKE_CURRENT_BINARY_DIR}/faults)
  set_tests_properties(faults_processes_and_disks PROPERTIES LABELS train_eval PROCESSORS 2
                       COST 90 SKIP_RETURN_CODE 77)
  # The kill soak: SIGKILL at 3 random moments (one during a checkpoint write), resumed each
  # time, ends bit for bit as an uninterrupted run. `tests/soak/kill_resume.sh 20 ...` by hand.
  set(TSFM_SOAK_KILLS 3 CACHE STRING "Kills of the kill soak in the test suite")
  add_test(NAME kill_soak
    COMMAND bash ${CMAKE_CURRENT_SOURCE_DIR}/soak/kill_resume.sh ${TSFM_SOAK_KILLS}
            $<TARGET_FILE:tsfm-train> ${PROJECT_SOURCE_DIR}/data/sample
            ${CMAKE_CURRENT_BINARY_DIR}/kill_soak)
  set_tests_properties(kill_soak PROPERTIES LABELS train_eval PROCESSORS 2 COST 95 TIMEOUT ${TSFM_TIMEOUT_1200})
  # The real datasets' layouts: synthesised as distributed, prepared, trained on and evaluated.
  add_test(NAME datasets_prepare_train_eval
    COMMAND bash ${CMAKE_CURRENT_SOURCE_DIR}/datasets.sh $<TARGET_FILE_DIR:tsfm-train>
            ${CMAKE_CURRENT_BINARY_DIR}/datasets)
  set_tests_properties(datasets_prepare_train_eval PROPERTIES LABELS train_eval COST 80)
  # tsfm-train's command line: its defaults and --paper, as the tool parses them.
  find_package(CLI11 REQUIRED)
  add_executable(tsfm_test_train_flags test_train_flags.cpp $<TARGET_OBJECTS:tsfm_test_main>)
  target_link_libraries(tsfm_test_train_flags PRIVATE tsfm_compiled doctest::doctest CLI11::CLI11)
  target_include_directories(tsfm_test_train_flags PRIVATE ${PROJECT_SOURCE_DIR}/examples)
  target_compile_options(tsfm_test_train_flags PRIVATE -Wall -Wextra -Wno-maybe-uninitialized)
  doctest_discover_tests(tsfm_test_train_flags PROPERTIES LABELS train_eval
                         ENVIRONMENT OMP_NUM_THREADS=1)
  # docs/cli.md is the tools' --help, regenerated by scripts/cli-docs.
  add_test(NAME cli_docs_current
    COMMAND bash ${PROJECT_SOURCE_DIR}/scripts/cli-docs --check $<TARGET_FILE_DIR:tsfm-train>)
  set_tests_properties(cli_docs_current PROPERTIES LABELS docs)
endif()

# After the discovered tests: which to start first.
set_property(DIRECTORY APPEND PROPERTY TEST_INCLUDE_FILES ${CMAKE_CURRENT_SOURCE_DIR}/cost.cmake)
