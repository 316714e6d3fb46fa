# Finds what tsfm's headers need; shared by the build and the installed package config.
find_package(Eigen3 3.3 REQUIRED NO_MODULE)
find_package(OpenMP REQUIRED COMPONENTS CXX)
find_package(nlohmann_json 3.2 REQUIRED)
if(NOT TARGET tsfm::stb)
  find_path(TSFM_STB_INCLUDE_DIR stb_image.h PATH_SUFFIXES stb
            DOC "Directory holding stb_image.h (Debian: libstb-dev)")
  if(NOT TSFM_STB_INCLUDE_DIR)
    message(FATAL_ERROR "tsfm: stb_image.h not found; install libstb-dev or set TSFM_STB_INCLUDE_DIR")
  endif()
  add_library(tsfm::stb INTERFACE IMPORTED)
  set_target_properties(tsfm::stb PROPERTIES INTERFACE_INCLUDE_DIRECTORIES "${TSFM_STB_INCLUDE_DIR}")
endif()
