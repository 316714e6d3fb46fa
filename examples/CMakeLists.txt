add_executable(tsfm-gradcheck gradcheck_demo.cpp)
target_link_libraries(tsfm-gradcheck PRIVATE tsfm::tsfm)
