# The README's minimal consumer: a project of its own that finds the installed tsfm.
cmake_minimum_required(VERSION 3.18)
project(tsfm_consumer LANGUAGES CXX)
find_package(tsfm CONFIG REQUIRED)
add_executable(consumer main.cpp)
target_link_libraries(consumer PRIVATE tsfm::tsfm)
