// stb_image and stb_image_write for io/image.hpp.
// A header-only library cannot own the one translation unit stb's implementation normally lives
// in, so by default the implementation is included here with STB_IMAGE_STATIC /
// STB_IMAGE_WRITE_STATIC: each translation unit gets its own private (static) copy, and no symbol
// can clash at link time, with another TU or with a program's own stb. The cost is some code size
// and compile time per TU that reads images. The project's own tools, tests and benchmarks define
// TSFM_COMPILED and link tsfm_compiled (src/), which compiles the implementation once; then only
// the declarations are seen here. Only PNG is compiled in. stb's own warnings are silenced.
#pragma once

#if defined(__GNUC__)
#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Wunused-function"
#pragma GCC diagnostic ignored "-Wunused-parameter"
#pragma GCC diagnostic ignored "-Wunused-but-set-variable"
#pragma GCC diagnostic ignored "-Wsign-compare"
#pragma GCC diagnostic ignored "-Wmissing-field-initializers"
#pragma GCC diagnostic ignored "-Wimplicit-fallthrough"
#pragma GCC diagnostic ignored "-Wtype-limits"
#pragma GCC diagnostic ignored "-Wdouble-promotion"
#pragma GCC diagnostic ignored "-Wconversion"
#pragma GCC diagnostic ignored "-Wshadow"
#pragma GCC diagnostic ignored "-Wcast-qual"
#endif

#ifndef TSFM_STB_INCLUDED
#define TSFM_STB_INCLUDED
#define STBI_ONLY_PNG
#define STBI_NO_STDIO
#define STBI_WRITE_NO_STDIO
#if defined(TSFM_COMPILED) && !defined(TSFM_STB_IMPLEMENTATION)
// Declarations only: src/stb.cpp holds the one implementation.
#include <stb_image.h>
#include <stb_image_write.h>
// stb_image_write declares its zlib compressor only with the implementation.
extern "C" unsigned char* stbi_zlib_compress(unsigned char* data, int data_len, int* out_len,
                                             int quality);
#include <cstdlib>
#define STBIW_FREE(p) free(p)  // what the implementation allocates with (its default, malloc)
#else
#if !defined(TSFM_COMPILED)
#define STB_IMAGE_STATIC
#define STB_IMAGE_WRITE_STATIC
#endif
#define STB_IMAGE_IMPLEMENTATION
#include <stb_image.h>
#define STB_IMAGE_WRITE_IMPLEMENTATION
#include <stb_image_write.h>
#endif
#endif

#if defined(__GNUC__)
#pragma GCC diagnostic pop
#endif
