// PNG images. Reading decodes with stb_image after checking the file's chunk structure (signature,
// IHDR first, every chunk inside the file with a correct CRC, IEND present), so that a truncated
// or corrupted file fails with a message naming it rather than decoding to garbage. Thermal frames
// are 16-bit one-channel PNGs of raw counts; an 8-bit thermal PNG (radiometry lost) is refused
// unless explicitly allowed. Writing builds 8- or 16-bit PNGs (filter chosen per row by the
// minimum-sum-of-absolute-differences rule, or fixed) compressed with stb_image_write's zlib (or
// stored uncompressed), atomically.
// stb is compiled static into each translation unit: see detail/stb.hpp. Pixels are interleaved
// (H, W, C), rows top to bottom.
#pragma once
#include <array>
#include <cerrno>
#include <cstdint>
#include <cstdlib>
#include <cstring>
#include <fstream>
#include <string>
#include <vector>

#include "../core/error.hpp"
#include "detail/file.hpp"
#include "detail/stb.hpp"

namespace tsfm::io {

struct Image8 {
  int width = 0, height = 0, channels = 0;
  std::vector<std::uint8_t> data;  // (H, W, C)
};

struct Image16 {
  int width = 0, height = 0, channels = 0;
  std::vector<std::uint16_t> data;  // (H, W, C)
};

// A one-channel thermal frame of raw counts. bit_depth is 16, or 8 for an 8-bit file read with
// allow_8bit (its values are then 0-255 and carry no radiometry).
struct ThermalImage {
  int width = 0, height = 0, bit_depth = 16;
  std::vector<std::uint16_t> data;  // (H, W)
};

// How write_png compresses: level 0 stores the data uncompressed (fastest; for noisy images the
// zlib gain is small), 1-9 is stb_image_write's zlib effort (below 5 counts as 5); filter -1
// chooses each row's filter by the minimum sum of absolute differences, 0-4 uses that filter
// (0 none, 1 sub, 2 up, 3 average, 4 Paeth) for every row.
struct PngOptions {
  int level = 8;
  int filter = -1;
};

// What a PNG's IHDR says.
struct PngInfo {
  int width = 0, height = 0, bit_depth = 0, color_type = 0, channels = 0;
};

// Limits no real frame reaches, checked before anything is decoded (docs/reliability.md): the
// file's size, each side and the pixel count (an 8K frame has 33 million pixels).
inline constexpr std::uint64_t kMaxPngFile = std::uint64_t(1) << 30;
inline constexpr std::uint64_t kMaxPngPixels = std::uint64_t(1) << 26;

namespace detail {
inline constexpr std::uint8_t kPngSignature[8] = {0x89, 'P', 'N', 'G', '\r', '\n', 0x1a, '\n'};
inline constexpr std::size_t kMaxSide = 1 << 16;

inline std::uint32_t be32(const std::uint8_t* p) {
  return (std::uint32_t(p[0]) << 24) | (std::uint32_t(p[1]) << 16) | (std::uint32_t(p[2]) << 8) |
         std::uint32_t(p[3]);
}
inline void put_be32(std::vector<std::uint8_t>& out, std::uint32_t v) {
  for (int s = 24; s >= 0; s -= 8) out.push_back(static_cast<std::uint8_t>(v >> s));
}

inline std::uint32_t crc32(const std::uint8_t* p, std::size_t n, std::uint32_t crc = 0) {
  static const auto table = [] {
    std::array<std::uint32_t, 256> t{};
    for (std::uint32_t i = 0; i < 256; ++i) {
      std::uint32_t c = i;
      for (int k = 0; k < 8; ++k) c = (c & 1) ? 0xEDB88320u ^ (c >> 1) : c >> 1;
      t[i] = c;
    }
    return t;
  }();
  crc = ~crc;
  for (std::size_t i = 0; i < n; ++i) crc = table[(crc ^ p[i]) & 0xffu] ^ (crc >> 8);
  return ~crc;
}

inline int png_channels(int color_type) {
  switch (color_type) {
    case 0: return 1;  // grey
    case 2: return 3;  // RGB
    case 3: return 3;  // palette
    case 4: return 2;  // grey + alpha
    case 6: return 4;  // RGBA
  }
  return 0;
}

inline const char* png_color_name(int color_type) {
  switch (color_type) {
    case 0: return "greyscale";
    case 2: return "RGB";
    case 3: return "palette";
    case 4: return "greyscale+alpha";
    case 6: return "RGBA";
  }
  return "unknown";
}

// Checks the signature and the IHDR chunk at the start of a PNG (at least 33 bytes).
inline PngInfo parse_ihdr(const std::uint8_t* b, std::size_t n, const std::string& path) {
  check(n >= 8 && std::memcmp(b, kPngSignature, 8) == 0, path, ": not a PNG file (",
        n < 8 ? "shorter than the 8-byte signature" : "bad signature", ")");
  check(n >= 33, path, ": truncated PNG: ", n, " bytes, the IHDR chunk needs 33");
  check(be32(b + 8) == 13 && std::memcmp(b + 12, "IHDR", 4) == 0, path,
        ": malformed PNG: the first chunk must be a 13-byte IHDR");
  PngInfo info;
  const std::uint32_t w = be32(b + 16), h = be32(b + 20);
  check(w > 0 && h > 0 && w <= kMaxSide && h <= kMaxSide, path, ": PNG size ", w, " x ", h,
        " is out of range (1 to ", kMaxSide, " per side)");
  check(std::uint64_t(w) * h <= kMaxPngPixels, path, ": PNG size ", w, " x ", h, " is ",
        std::uint64_t(w) * h, " pixels, more than the limit of ", kMaxPngPixels,
        " (docs/reliability.md)");
  info.width = static_cast<int>(w);
  info.height = static_cast<int>(h);
  info.bit_depth = b[24];
  info.color_type = b[25];
  info.channels = png_channels(info.color_type);
  check(info.channels > 0, path, ": malformed PNG: unknown colour type ", info.color_type);
  return info;
}

// Walks every chunk: each must lie inside the file with a matching CRC, and IEND must come.
inline PngInfo check_png(const std::vector<std::uint8_t>& bytes, const std::string& path) {
  const PngInfo info = parse_ihdr(bytes.data(), bytes.size(), path);
  std::size_t pos = 8;
  bool idat = false;
  while (true) {
    check(pos + 8 <= bytes.size(), path, ": truncated PNG: ", bytes.size(),
          " bytes, ends before the IEND chunk");
    const std::uint32_t len = be32(&bytes[pos]);
    char type[5] = {0, 0, 0, 0, 0};
    std::memcpy(type, &bytes[pos + 4], 4);
    check(len <= 0x7fffffffu, path, ": malformed PNG: chunk '", type, "' at byte ", pos, " claims ",
          len, " bytes");
    check(pos + 12 + std::size_t(len) <= bytes.size(), path, ": truncated PNG: chunk '", type,
          "' at byte ", pos, " needs ", 12 + std::size_t(len), " bytes, the file has ",
          bytes.size() - pos, " left");
    const std::uint32_t crc = crc32(&bytes[pos + 4], 4 + std::size_t(len));
    check(crc == be32(&bytes[pos + 8 + len]), path, ": corrupted PNG: CRC mismatch in chunk '",
          type, "' at byte ", pos);
    idat = idat || std::memcmp(type, "IDAT", 4) == 0;
    pos += 12 + std::size_t(len);
    if (std::memcmp(type, "IEND", 4) == 0) break;
  }
  check(idat, path, ": malformed PNG: no IDAT chunk");
  return info;
}

// The PNG with its empty IDAT chunks left out (legal, but stb_image then passes a null pointer to
// memcpy, which is undefined behaviour); `bytes` itself when it has none. check_png has walked
// the chunks before.
inline const std::vector<std::uint8_t>& without_empty_idat(const std::vector<std::uint8_t>& bytes,
                                                           std::vector<std::uint8_t>& copy) {
  bool any = false;
  for (std::size_t pos = 8; pos + 12 <= bytes.size();) {
    const std::uint32_t len = be32(&bytes[pos]);
    any = any || (len == 0 && std::memcmp(&bytes[pos + 4], "IDAT", 4) == 0);
    if (std::memcmp(&bytes[pos + 4], "IEND", 4) == 0) break;
    pos += 12 + std::size_t(len);
  }
  if (!any) return bytes;
  copy.assign(bytes.begin(), bytes.begin() + 8);
  for (std::size_t pos = 8; pos + 12 <= bytes.size();) {
    const std::size_t n = 12 + std::size_t(be32(&bytes[pos]));
    if (n > 12 || std::memcmp(&bytes[pos + 4], "IDAT", 4) != 0)
      copy.insert(copy.end(), bytes.begin() + std::ptrdiff_t(pos),
                  bytes.begin() + std::ptrdiff_t(pos + n));
    if (std::memcmp(&bytes[pos + 4], "IEND", 4) == 0) break;
    pos += n;
  }
  return copy;
}

// Frees what stb allocated when it goes out of scope (also when a check throws).
struct StbFree {
  void* p;
  ~StbFree() { stbi_image_free(p); }
};

inline std::string stb_reason() {
  const char* r = stbi_failure_reason();
  return r ? r : "unknown";
}

// PNG row filter f (0 none, 1 sub, 2 up, 3 average, 4 Paeth) of `row` given the previous row
// `prev` (zeros for the first), n bytes of bpp bytes a pixel; one loop per filter.
inline void filter_row(int f, const std::uint8_t* row, const std::uint8_t* prev, std::size_t n,
                       std::size_t bpp, std::uint8_t* out) {
  const std::size_t m = std::min(bpp, n);
  switch (f) {
    case 0: std::memcpy(out, row, n); break;
    case 1:
      std::memcpy(out, row, m);
      for (std::size_t i = bpp; i < n; ++i)
        out[i] = static_cast<std::uint8_t>(row[i] - row[i - bpp]);
      break;
    case 2:
      for (std::size_t i = 0; i < n; ++i) out[i] = static_cast<std::uint8_t>(row[i] - prev[i]);
      break;
    case 3:
      for (std::size_t i = 0; i < m; ++i)
        out[i] = static_cast<std::uint8_t>(row[i] - (prev[i] >> 1));
      for (std::size_t i = bpp; i < n; ++i)
        out[i] = static_cast<std::uint8_t>(row[i] - ((row[i - bpp] + prev[i]) >> 1));
      break;
    default:
      for (std::size_t i = 0; i < m; ++i) out[i] = static_cast<std::uint8_t>(row[i] - prev[i]);
      for (std::size_t i = bpp; i < n; ++i) {
        const int a = row[i - bpp], b = prev[i], c = prev[i - bpp];
        const int p = a + b - c, pa = std::abs(p - a), pb = std::abs(p - b), pc = std::abs(p - c);
        out[i] =
            static_cast<std::uint8_t>(row[i] - ((pa <= pb && pa <= pc) ? a : (pb <= pc ? b : c)));
      }
      break;
  }
}

// A zlib stream of stored (uncompressed) deflate blocks.
inline std::vector<std::uint8_t> zlib_stored(const std::uint8_t* p, std::size_t n) {
  std::vector<std::uint8_t> z = {0x78, 0x01};
  std::uint32_t a = 1, b = 0;  // Adler-32, reduced every 5552 bytes (the most that cannot overflow)
  for (std::size_t i = 0; i < n;) {
    const std::size_t end = std::min(n, i + 5552);
    for (; i < end; ++i) {
      a += p[i];
      b += a;
    }
    a %= 65521u;
    b %= 65521u;
  }
  std::size_t pos = 0;
  do {
    const std::size_t len = std::min<std::size_t>(65535, n - pos);
    z.push_back(pos + len == n ? 1 : 0);
    z.push_back(static_cast<std::uint8_t>(len & 0xff));
    z.push_back(static_cast<std::uint8_t>(len >> 8));
    z.push_back(static_cast<std::uint8_t>(~len & 0xff));
    z.push_back(static_cast<std::uint8_t>((~len >> 8) & 0xff));
    z.insert(z.end(), p + pos, p + pos + len);
    pos += len;
  } while (pos < n);
  put_be32(z, (b << 16) | a);
  return z;
}

// Encodes big-endian sample bytes (H rows of W·C·(depth/8) bytes) as a PNG.
inline std::vector<std::uint8_t> encode_png(const std::uint8_t* px, int w, int h, int channels,
                                            int depth, const PngOptions& opt) {
  check(opt.filter >= -1 && opt.filter <= 4,
        "write_png: filter must be -1 (per row) or 0 to 4, got ", opt.filter);
  const std::size_t bpp = static_cast<std::size_t>(channels * depth / 8);
  const std::size_t stride = bpp * static_cast<std::size_t>(w);
  std::vector<std::uint8_t> filtered((stride + 1) * static_cast<std::size_t>(h));
  std::vector<std::uint8_t> zeros(stride, 0), trial(opt.filter < 0 ? stride * 5 : 0);
  for (int y = 0; y < h; ++y) {
    const std::uint8_t* row = px + stride * static_cast<std::size_t>(y);
    const std::uint8_t* prev = y ? row - stride : zeros.data();
    std::uint8_t* dst = &filtered[(stride + 1) * static_cast<std::size_t>(y)];
    if (opt.filter >= 0) {
      dst[0] = static_cast<std::uint8_t>(opt.filter);
      filter_row(opt.filter, row, prev, stride, bpp, dst + 1);
      continue;
    }
    int best = 0;
    long best_sum = -1;
    for (int f = 0; f < 5; ++f) {
      std::uint8_t* t = &trial[stride * static_cast<std::size_t>(f)];
      filter_row(f, row, prev, stride, bpp, t);
      long sum = 0;
      for (std::size_t i = 0; i < stride; ++i)
        sum += t[i] < 128 ? t[i] : 256 - t[i];  // |signed byte|
      if (best_sum < 0 || sum < best_sum) best = f, best_sum = sum;
    }
    dst[0] = static_cast<std::uint8_t>(best);
    std::memcpy(dst + 1, &trial[stride * static_cast<std::size_t>(best)], stride);
  }
  std::vector<std::uint8_t> idat;
  if (opt.level <= 0) {
    idat = zlib_stored(filtered.data(), filtered.size());
  } else {
    int zlen = 0;
    unsigned char* z =
        stbi_zlib_compress(filtered.data(), static_cast<int>(filtered.size()), &zlen, opt.level);
    check(z != nullptr, "encode_png: zlib compression failed");
    idat.assign(z, z + zlen);
    STBIW_FREE(z);
  }
  std::vector<std::uint8_t> out(kPngSignature, kPngSignature + 8);
  const auto chunk = [&](const char* type, const std::uint8_t* data, std::size_t n) {
    put_be32(out, static_cast<std::uint32_t>(n));
    const std::size_t start = out.size();
    out.insert(out.end(), type, type + 4);
    if (n) out.insert(out.end(), data, data + n);
    put_be32(out, crc32(&out[start], n + 4));
  };
  std::vector<std::uint8_t> ihdr;
  put_be32(ihdr, static_cast<std::uint32_t>(w));
  put_be32(ihdr, static_cast<std::uint32_t>(h));
  const int color = channels == 1 ? 0 : channels == 2 ? 4 : channels == 3 ? 2 : 6;
  ihdr.insert(ihdr.end(),
              {static_cast<std::uint8_t>(depth), static_cast<std::uint8_t>(color), 0, 0, 0});
  chunk("IHDR", ihdr.data(), ihdr.size());
  chunk("IDAT", idat.data(), idat.size());
  chunk("IEND", nullptr, 0);
  return out;
}

template <class Img>
void check_image(const Img& img, const std::string& path) {
  check(img.width > 0 && img.height > 0 && img.channels >= 1 && img.channels <= 4, path,
        ": cannot write an image of ", img.width, " x ", img.height, " x ", img.channels,
        " (expected positive sizes and 1 to 4 channels)");
  check(img.data.size() == std::size_t(img.width) * img.height * img.channels, path,
        ": image data holds ", img.data.size(), " samples, ", img.width, " x ", img.height, " x ",
        img.channels, " expected");
}
}  // namespace detail

// The IHDR of a PNG file, reading only its first 33 bytes.
inline PngInfo png_info(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  check(in.is_open(), path, ": cannot open for reading (", std::strerror(errno), ")");
  std::uint8_t b[33];
  in.read(reinterpret_cast<char*>(b), 33);
  return detail::parse_ihdr(b, static_cast<std::size_t>(in.gcount()), path);
}

// A one-channel thermal PNG held in memory (`name` for the messages). 16-bit is expected; 8-bit
// is refused unless allow_8bit.
inline ThermalImage decode_thermal_png(const std::vector<std::uint8_t>& file,
                                       const std::string& name, bool allow_8bit = false) {
  const PngInfo info = detail::check_png(file, name);
  std::vector<std::uint8_t> copy;
  const std::vector<std::uint8_t>& bytes = detail::without_empty_idat(file, copy);
  check(info.color_type == 0, name, ": thermal PNG must be one-channel greyscale, found ",
        detail::png_color_name(info.color_type), " (colour type ", info.color_type, ")");
  check(info.bit_depth == 16 || allow_8bit, name, ": thermal PNG is ", info.bit_depth,
        "-bit, expected 16-bit raw counts (an 8-bit thermal image has lost its radiometry; allow "
        "8-bit thermal explicitly to read it anyway)");
  ThermalImage img;
  img.width = info.width;
  img.height = info.height;
  img.bit_depth = info.bit_depth == 16 ? 16 : 8;
  const std::size_t n = std::size_t(info.width) * info.height;
  int w = 0, h = 0, c = 0;
  const auto same_size = [&] {
    check(w == info.width && h == info.height, name, ": decoded ", w, " x ", h, ", its IHDR says ",
          info.width, " x ", info.height);
  };
  if (info.bit_depth == 16) {
    stbi_us* p =
        stbi_load_16_from_memory(bytes.data(), static_cast<int>(bytes.size()), &w, &h, &c, 1);
    check(p != nullptr, name, ": cannot decode PNG (stb_image: ", detail::stb_reason(), ")");
    detail::StbFree guard{p};
    same_size();
    img.data.assign(p, p + n);
  } else {
    stbi_uc* p = stbi_load_from_memory(bytes.data(), static_cast<int>(bytes.size()), &w, &h, &c, 1);
    check(p != nullptr, name, ": cannot decode PNG (stb_image: ", detail::stb_reason(), ")");
    detail::StbFree guard{p};
    same_size();
    img.data.assign(p, p + n);
  }
  return img;
}

inline ThermalImage read_thermal_png(const std::string& path, bool allow_8bit = false) {
  return decode_thermal_png(detail::read_file(path, kMaxPngFile, "PNG file"), path, allow_8bit);
}

// An 8-bit colour PNG held in memory, as three channels (greyscale is replicated, alpha dropped,
// 16-bit reduced).
inline Image8 decode_rgb_png(const std::vector<std::uint8_t>& file, const std::string& name) {
  const PngInfo info = detail::check_png(file, name);
  std::vector<std::uint8_t> copy;
  const std::vector<std::uint8_t>& bytes = detail::without_empty_idat(file, copy);
  int w = 0, h = 0, c = 0;
  stbi_uc* p = stbi_load_from_memory(bytes.data(), static_cast<int>(bytes.size()), &w, &h, &c, 3);
  check(p != nullptr, name, ": cannot decode PNG (stb_image: ", detail::stb_reason(), ")");
  detail::StbFree guard{p};
  check(w == info.width && h == info.height, name, ": decoded ", w, " x ", h, ", its IHDR says ",
        info.width, " x ", info.height);
  Image8 img{info.width, info.height, 3, {}};
  img.data.assign(p, p + std::size_t(w) * h * 3);
  return img;
}

inline Image8 read_rgb_png(const std::string& path) {
  return decode_rgb_png(detail::read_file(path, kMaxPngFile, "PNG file"), path);
}

inline void write_png(const std::string& path, const Image8& img, const PngOptions& opt = {}) {
  detail::check_image(img, path);
  const auto png = detail::encode_png(img.data.data(), img.width, img.height, img.channels, 8, opt);
  detail::write_file_atomic(path, png.data(), png.size());
}

inline void write_png(const std::string& path, const Image16& img, const PngOptions& opt = {}) {
  detail::check_image(img, path);
  std::vector<std::uint8_t> be(img.data.size() * 2);
  for (std::size_t i = 0; i < img.data.size(); ++i) {
    be[2 * i] = static_cast<std::uint8_t>(img.data[i] >> 8);
    be[2 * i + 1] = static_cast<std::uint8_t>(img.data[i] & 0xff);
  }
  const auto png = detail::encode_png(be.data(), img.width, img.height, img.channels, 16, opt);
  detail::write_file_atomic(path, png.data(), png.size());
}

}  // namespace tsfm::io
