// stb_image's and stb_image_write's one implementation for the project's own targets
// (io/detail/stb.hpp sees only their declarations under TSFM_COMPILED).
#define TSFM_STB_IMPLEMENTATION
#include <tsfm/io/detail/stb.hpp>
