// PNG (8- and 16-bit, thermal and RGB) and NPY reading and writing, and every way a file can be
// bad: missing, truncated, corrupted, of the wrong kind.
#include <doctest/doctest.h>
#include <unistd.h>

#include <cstdio>
#include <filesystem>
#include <fstream>
#include <string>
#include <tsfm/io/image.hpp>
#include <tsfm/io/npy.hpp>
#include <vector>

// Its own namespace: the tests of a layer compile as one translation unit.
namespace test_image_npy {

using namespace tsfm;
namespace fs = std::filesystem;

namespace {
std::string scratch(const std::string& name) {
  static const fs::path dir =
      fs::temp_directory_path() / ("tsfm_test_image_npy_" + std::to_string(::getpid()));
  static const struct Cleanup {
    ~Cleanup() { fs::remove_all(dir); }
  } cleanup;
  fs::create_directories(dir);
  return (dir / name).string();
}
std::vector<std::uint8_t> slurp(const std::string& p) { return io::detail::read_file(p); }
void spit(const std::string& p, const std::vector<std::uint8_t>& b) {
  std::ofstream(p, std::ios::binary)
      .write(reinterpret_cast<const char*>(b.data()), static_cast<std::streamsize>(b.size()));
}
void spit(const std::string& p, const std::string& s) {
  spit(p, std::vector<std::uint8_t>(s.begin(), s.end()));
}
// A numpy-style .npy: preamble, header dict padded to 64 bytes, data.
std::vector<std::uint8_t> npy_bytes(const std::string& dict, const std::vector<std::uint8_t>& data,
                                    int major = 1) {
  const std::size_t pre = major == 1 ? 10 : 12;
  std::string h = dict;
  h.resize((pre + h.size() + 1 + 63) / 64 * 64 - pre - 1, ' ');
  h += '\n';
  std::vector<std::uint8_t> b = {0x93, 'N', 'U', 'M', 'P', 'Y', std::uint8_t(major), 0};
  for (std::size_t i = 0; i < pre - 8; ++i) b.push_back(std::uint8_t(h.size() >> (8 * i)));
  b.insert(b.end(), h.begin(), h.end());
  b.insert(b.end(), data.begin(), data.end());
  return b;
}
std::vector<std::uint8_t> floats(std::initializer_list<float> v) {
  std::vector<std::uint8_t> b(v.size() * 4);
  std::memcpy(b.data(), v.begin(), b.size());
  return b;
}
}  // namespace

TEST_CASE("png: 16-bit thermal and 8-bit RGB round trips, exactly") {
  io::Image16 t{37, 23, 1, {}};
  for (int i = 0; i < 37 * 23; ++i)
    t.data.push_back(std::uint16_t((i * 7919) % 16384 + (i % 3) * 20000));
  const std::string tp = scratch("t16.png");
  io::write_png(tp, t);
  const io::PngInfo info = io::png_info(tp);
  CHECK(info.width == 37);
  CHECK(info.height == 23);
  CHECK(info.bit_depth == 16);
  CHECK(info.channels == 1);
  const io::ThermalImage back = io::read_thermal_png(tp);
  CHECK(back.width == 37);
  CHECK(back.height == 23);
  CHECK(back.bit_depth == 16);
  CHECK(back.data == t.data);

  io::Image8 c{19, 11, 3, {}};
  for (int i = 0; i < 19 * 11 * 3; ++i) c.data.push_back(std::uint8_t((i * 131) & 0xff));
  const std::string cp = scratch("rgb.png");
  io::write_png(cp, c);
  const io::Image8 cb = io::read_rgb_png(cp);
  CHECK(cb.channels == 3);
  CHECK(cb.data == c.data);

  io::Image16 c16{4, 3, 3, std::vector<std::uint16_t>(36, 0xABCD)};
  io::write_png(scratch("rgb16.png"), c16);
  CHECK(io::png_info(scratch("rgb16.png")).color_type == 2);
  CHECK(io::read_rgb_png(scratch("rgb16.png")).data[0] == 0xAB);  // reduced to 8 bits

  io::Image8 grey{5, 2, 1, {0, 10, 20, 30, 40, 50, 60, 70, 80, 255}};
  io::write_png(scratch("grey.png"), grey);
  const io::Image8 g3 = io::read_rgb_png(scratch("grey.png"));
  CHECK(g3.data[3 * 9] == 255);
  CHECK(g3.data[3 * 9 + 2] == 255);
  CHECK(!fs::exists(scratch("grey.png") + ".tmp"));
}

TEST_CASE("png: 8-bit thermal is refused unless allowed") {
  io::Image8 grey{3, 2, 1, {0, 1, 2, 3, 4, 250}};
  const std::string p = scratch("t8.png");
  io::write_png(p, grey);
  CHECK_THROWS_WITH(io::read_thermal_png(p),
                    doctest::Contains("t8.png: thermal PNG is 8-bit, expected 16-bit raw counts"));
  const io::ThermalImage t = io::read_thermal_png(p, true);
  CHECK(t.bit_depth == 8);
  CHECK(t.data == std::vector<std::uint16_t>{0, 1, 2, 3, 4, 250});
  io::write_png(scratch("t_rgb.png"), io::Image8{2, 2, 3, std::vector<std::uint8_t>(12, 9)});
  CHECK_THROWS_WITH(
      io::read_thermal_png(scratch("t_rgb.png")),
      doctest::Contains("t_rgb.png: thermal PNG must be one-channel greyscale, found RGB"));
}

TEST_CASE("png: missing, truncated, corrupted and non-PNG files name the file and the problem") {
  io::Image16 t{64, 48, 1, std::vector<std::uint16_t>(64 * 48)};
  for (std::size_t i = 0; i < t.data.size(); ++i) t.data[i] = std::uint16_t(i * 37);
  const std::string good = scratch("good.png");
  io::write_png(good, t);
  const std::vector<std::uint8_t> bytes = slurp(good);

  CHECK_THROWS_WITH(io::read_thermal_png(scratch("nope.png")),
                    doctest::Contains("nope.png: cannot open for reading"));
  CHECK_THROWS_WITH(io::png_info(scratch("nope.png")), doctest::Contains("nope.png: cannot open"));
  spit(scratch("half.png"),
       std::vector<std::uint8_t>(bytes.begin(), bytes.begin() + bytes.size() / 2));
  CHECK_THROWS_WITH(io::read_thermal_png(scratch("half.png")),
                    doctest::Contains("half.png: truncated PNG: chunk 'IDAT'"));
  spit(scratch("noend.png"), std::vector<std::uint8_t>(bytes.begin(), bytes.end() - 12));
  CHECK_THROWS_WITH(io::read_thermal_png(scratch("noend.png")),
                    doctest::Contains("noend.png: truncated PNG"));
  spit(scratch("short.png"), std::vector<std::uint8_t>(bytes.begin(), bytes.begin() + 20));
  CHECK_THROWS_WITH(
      io::read_rgb_png(scratch("short.png")),
      doctest::Contains("short.png: truncated PNG: 20 bytes, the IHDR chunk needs 33"));
  CHECK_THROWS_WITH(io::png_info(scratch("short.png")),
                    doctest::Contains("short.png: truncated PNG"));
  std::vector<std::uint8_t> bad = bytes;
  bad[bad.size() / 2] ^= 0x55;
  spit(scratch("crc.png"), bad);
  CHECK_THROWS_WITH(io::read_thermal_png(scratch("crc.png")),
                    doctest::Contains("crc.png: corrupted PNG: CRC mismatch in chunk 'IDAT'"));
  spit(scratch("text.png"), std::string("hello, I am not a picture of anything at all"));
  CHECK_THROWS_WITH(io::read_thermal_png(scratch("text.png")),
                    doctest::Contains("text.png: not a PNG file (bad signature)"));
  spit(scratch("empty.png"), std::string());
  CHECK_THROWS_WITH(io::read_rgb_png(scratch("empty.png")),
                    doctest::Contains("empty.png: not a PNG"));
  CHECK_THROWS_WITH(io::write_png(scratch("w.png"), io::Image8{2, 2, 3, {1, 2}}),
                    doctest::Contains("w.png: image data holds 2 samples"));
}

TEST_CASE("npy: float32 and float64 round trips, shapes of rank 0 to 4") {
  Tensor<float> d({3, 5});
  for (Index i = 0; i < d.numel(); ++i) d[i] = 0.5f * float(i) - 3;
  const std::string p = scratch("d.npy");
  io::write_npy(p, d);
  const auto b = slurp(p);
  CHECK(b.size() == 128 + 15 * 4);  // header padded to a multiple of 64 bytes
  CHECK(std::string(b.begin() + 10, b.begin() + 128)
            .find("{'descr': '<f4', 'fortran_order': False, "
                  "'shape': (3, 5), }") == 0);
  const Tensor<float> back = io::read_npy<float>(p);
  CHECK(back.shape() == d.shape());
  for (Index i = 0; i < d.numel(); ++i) CHECK(back[i] == d[i]);

  Tensor<double> e({2, 1, 2, 3});
  for (Index i = 0; i < e.numel(); ++i) e[i] = 1.0 / (1.0 + double(i));
  io::write_npy(scratch("e.npy"), e);
  const Tensor<double> eb = io::read_npy<double>(scratch("e.npy"));
  CHECK(eb.shape() == e.shape());
  for (Index i = 0; i < e.numel(); ++i) CHECK(eb[i] == e[i]);
  CHECK(io::read_npy<float>(scratch("e.npy"))[1] == 0.5f);

  const float v[4] = {1, 2, 3, 4};
  io::write_npy(scratch("v.npy"), v, {4});
  CHECK(io::read_npy<float>(scratch("v.npy")).shape() == Shape{4});
  io::write_npy(scratch("s.npy"), v, {});
  CHECK(io::read_npy<float>(scratch("s.npy")).shape() == Shape{1});

  // What numpy itself writes: version 1.0 and 2.0, double quotes tolerated, one-element shape.
  spit(scratch("np1.npy"),
       npy_bytes("{'descr': '<f4', 'fortran_order': False, 'shape': (2,), }", floats({1.5f, -2})));
  CHECK(io::read_npy<float>(scratch("np1.npy"))[1] == -2.0f);
  spit(scratch("np2.npy"),
       npy_bytes("{\"shape\": (1, 2), \"fortran_order\": False, \"descr\": \"<f4\"}",
                 floats({7, 8}), 2));
  CHECK(io::read_npy<float>(scratch("np2.npy")).shape() == Shape{1, 2});
}

TEST_CASE("npy: malformed, truncated and unsupported files are refused with a clear message") {
  const auto bad = [](const std::string& name, const std::vector<std::uint8_t>& bytes,
                      const std::string& msg) {
    CAPTURE(name);
    spit(scratch(name), bytes);
    std::string what;
    try {
      io::read_npy<float>(scratch(name));
    } catch (const Error& e) { what = e.what(); }
    CHECK_MESSAGE(what.find(scratch(name) + ": ") == 0, what);
    CHECK_MESSAGE(what.find(msg) != std::string::npos, what);
  };
  const auto ok = floats({1, 2, 3, 4, 5, 6});
  const std::string dict23 = "{'descr': '<f4', 'fortran_order': False, 'shape': (2, 3), }";
  const auto good = npy_bytes(dict23, ok);
  bad("trunc_data.npy", std::vector<std::uint8_t>(good.begin(), good.end() - 5),
      "truncated npy: shape needs 6 x 4 = 24 bytes of data, found 19");
  bad("trunc_header.npy", std::vector<std::uint8_t>(good.begin(), good.begin() + 40),
      "truncated npy: the header claims 118 bytes, the file has 30");
  bad("trunc_pre.npy", std::vector<std::uint8_t>(good.begin(), good.begin() + 7),
      "not an .npy file (shorter than the 10-byte preamble)");
  auto extra = good;
  extra.push_back(0);
  bad("extra.npy", extra, "npy file has 1 bytes after the 24 bytes of data");
  bad("magic.npy", std::vector<std::uint8_t>(64, 'x'), "not an .npy file (bad magic)");
  auto v9 = good;
  v9[6] = 9;
  bad("version.npy", v9, "npy version 9.0 is not supported");
  bad("big.npy", npy_bytes("{'descr': '>f4', 'fortran_order': False, 'shape': (2, 3), }", ok),
      "dtype '>f4' is not supported");
  bad("int.npy", npy_bytes("{'descr': '<i4', 'fortran_order': False, 'shape': (2, 3), }", ok),
      "dtype '<i4' is not supported");
  bad("fortran.npy", npy_bytes("{'descr': '<f4', 'fortran_order': True, 'shape': (2, 3), }", ok),
      "fortran_order is True");
  bad("nokey.npy", npy_bytes("{'descr': '<f4', 'shape': (2, 3), }", ok),
      "missing key 'fortran_order'");
  bad("extrakey.npy",
      npy_bytes("{'descr': '<f4', 'fortran_order': False, 'shape': (2, 3), 'x': 1}", ok),
      "unexpected key 'x'");
  bad("twice.npy",
      npy_bytes("{'descr': '<f4', 'descr': '<f4', 'fortran_order': False, 'shape': (6,)}", ok),
      "'descr' given twice");
  bad("neg.npy", npy_bytes("{'descr': '<f4', 'fortran_order': False, 'shape': (2, -3), }", ok),
      "shape entries must be non-negative integers");
  bad("nocomma.npy", npy_bytes("{'descr': '<f4', 'fortran_order': False, 'shape': (6), }", ok),
      "a one-element shape needs a trailing comma");
  bad("rank5.npy",
      npy_bytes("{'descr': '<f4', 'fortran_order': False, 'shape': (1, 1, 2, 1, 3), }", ok),
      "npy array has rank 5, expected 0 to 4");
  bad("huge.npy",
      npy_bytes("{'descr': '<f4', 'fortran_order': False, 'shape': (4611686018427387904, 8), }",
                ok),
      "truncated npy: shape product exceeds");
  bad("overflow.npy",
      npy_bytes("{'descr': '<f4', 'fortran_order': False, 'shape': (99999999999999999999,), }", ok),
      "shape entry overflows");
  bad("unterminated.npy", npy_bytes("{'descr': '<f4", ok), "unterminated string");
  bad("tail.npy", npy_bytes(dict23 + " junk", ok), "unexpected text after the dict");
  auto ctrl = good;
  ctrl[20] = 0x01;
  bad("ctrl.npy", ctrl, "npy header holds a non-printable character");
  auto nonl = good;
  nonl[127] = ' ';
  bad("nonl.npy", nonl, "npy header must end with a newline");
  CHECK_THROWS_WITH(io::read_npy<float>(scratch("absent.npy")),
                    doctest::Contains("absent.npy: cannot open for reading"));
}

}  // namespace test_image_npy
