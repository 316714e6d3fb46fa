// The restricted reader of pickled .npy dicts (MS2's calib.npy), against files NumPy 1.24 wrote
// (data/fixtures/pickle, scripts/dev/make_pickle_fixtures.py), and hostile pickles.
#include <doctest/doctest.h>

#include <cmath>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <string>
#include <vector>

#include "test_util.hpp"
#include "tsfm/io/npy.hpp"
#include "tsfm/io/npy_dict.hpp"

// Its own namespace: the tests of a layer compile as one translation unit.
namespace test_pickle {

using namespace tsfm;

namespace {
const std::string kDir = std::string(TSFM_FIXTURE_DIR) + "/pickle/";

std::vector<std::uint8_t> file_bytes(const std::string& path) {
  std::ifstream f(path, std::ios::binary);
  REQUIRE(f.good());
  return {std::istreambuf_iterator<char>(f), {}};
}

// The rotation the fixture script writes: `deg` about the y axis.
double rot(int r, int c, double deg) {
  const double a = deg * M_PI / 180, ca = std::cos(a), sa = std::sin(a);
  const double m[3][3] = {{ca, 0, sa}, {0, 1, 0}, {-sa, 0, ca}};
  return m[r][c];
}

// A pickle (protocol 3) of `body` after the NPY header of a 0-d object array.
std::vector<std::uint8_t> npy_with_pickle(const std::string& body) {
  std::vector<std::uint8_t> b = file_bytes(kDir + "calib_p3.npy");
  b.resize(128);
  b.insert(b.end(), body.begin(), body.end());
  return b;
}

std::string error_of(const std::vector<std::uint8_t>& bytes) {
  try {
    (void)io::decode_npy_dict(bytes, "calib.npy");
  } catch (const Error& e) { return e.what(); }
  return "";
}

// The keys of the fixture, in the order the script inserted them.
const char* kCalibKeys[] = {"K_rgbL",    "K_rgbR",    "K_nirL",    "K_nirR",   "K_thrL", "K_thrR",
                            "R_rgbR",    "T_rgbR",    "R_nirR",    "T_nirR",   "R_thrR", "T_thrR",
                            "R_nir2thr", "T_nir2thr", "R_nir2rgb", "T_nir2rgb"};
}  // namespace

TEST_CASE("npy dict: MS2-style calibration as NumPy wrote it, in pickle protocols 2 to 5") {
  for (int p = 2; p <= 5; ++p) {
    CAPTURE(p);
    const io::PickledDict d = io::read_npy_dict(kDir + "calib_p" + std::to_string(p) + ".npy");
    REQUIRE(d.size() == 16);
    for (const char* k : kCalibKeys) CHECK(d.count(k) == 1);
    const io::PickledArray& K = d.at("K_thrL");
    CHECK(K.shape == std::vector<std::int64_t>{3, 3});
    const std::vector<double> want_K = {410.25, 0, 319.5, 0, 410.25, 127.5, 0, 0, 1};
    CHECK(K.values == want_K);
    const io::PickledArray& T = d.at("T_nir2thr");
    CHECK(T.shape == std::vector<std::int64_t>{3, 1});
    CHECK(T.values == std::vector<double>{120.0, -35.5, 10.25});
    const io::PickledArray& R = d.at("R_nir2rgb");
    for (int r = 0; r < 3; ++r)
      for (int c = 0; c < 3; ++c)
        CHECK(R.values[r * 3 + c] == doctest::Approx(rot(r, c, -2.0)).epsilon(1e-15));
  }
}

TEST_CASE("npy dict: element types, Fortran order, NumPy scalars and Python floats") {
  for (const char* f : {"kinds.npy", "kinds_p5.npy"}) {
    CAPTURE(f);
    const io::PickledDict d = io::read_npy_dict(kDir + f);
    REQUIRE(d.size() == 7);
    CHECK(d.at("f32").values == std::vector<double>{1.5, -2.25, 3.0, 4.125});
    CHECK(d.at("i16").values == std::vector<double>{-3, 7, -32768});
    CHECK(d.at("u8").values == std::vector<double>{0, 255, 17});
    CHECK(d.at("bool").values == std::vector<double>{1, 0, 1});
    // np.asfortranarray(np.arange(6).reshape(2, 3)): read back in C order.
    CHECK(d.at("fortran").shape == std::vector<std::int64_t>{2, 3});
    CHECK(d.at("fortran").values == std::vector<double>{0, 1, 2, 3, 4, 5});
    CHECK(d.at("scalar").shape.empty());
    CHECK(d.at("scalar").values == std::vector<double>{2.5});
    CHECK(d.at("pyfloat").values == std::vector<double>{-0.125});
  }
}

TEST_CASE("npy dict: the writer writes NumPy's bytes") {
  const std::vector<std::uint8_t> numpy_bytes = file_bytes(kDir + "calib_p3.npy");
  const io::PickledDict d = io::decode_npy_dict(numpy_bytes, "calib_p3.npy");
  std::vector<std::pair<std::string, io::PickledArray>> ordered;
  for (const char* k : kCalibKeys) ordered.emplace_back(k, d.at(k));
  const auto dir = test::fresh_dir("npy_dict_write");
  const std::string path = dir + "/calib.npy";
  io::write_npy_dict(path, ordered);
  CHECK(file_bytes(path) == numpy_bytes);

  SUBCASE("one key, a rank-4 array, a scalar, a long array") {
    std::vector<std::pair<std::string, io::PickledArray>> one = {
        {"x", {{2, 1, 1, 2}, {1, 2, 3, 4}}}};
    io::write_npy_dict(path, one);
    const io::PickledDict back = io::read_npy_dict(path);
    CHECK(back.at("x").shape == std::vector<std::int64_t>{2, 1, 1, 2});
    CHECK(back.at("x").values == std::vector<double>{1, 2, 3, 4});
    io::PickledArray big{{300}, std::vector<double>(300)};
    for (int i = 0; i < 300; ++i) big.values[i] = i * 0.5;
    io::write_npy_dict(path, {{"s", {{}, {7.0}}}, {"big", big}});
    const io::PickledDict b2 = io::read_npy_dict(path);
    CHECK(b2.at("s").values == std::vector<double>{7.0});
    CHECK(b2.at("big").values == big.values);
  }
}

TEST_CASE("npy dict: hostile pickles are refused, naming the file, and nothing runs") {
  SUBCASE("a pickle that would call os.system") {
    const std::string e = error_of(file_bytes(kDir + "hostile_os_system.npy"));
    CHECK(e.find("calib.npy: pickle (at byte ") == 0);
    CHECK(e.find("the global 'posix.system' is not allowed") != std::string::npos);
  }
  SUBCASE("big-endian data") {
    CHECK(error_of(file_bytes(kDir + "hostile_big_endian.npy")).find("big-endian") !=
          std::string::npos);
  }
  SUBCASE("every truncation of a good file") {
    const std::vector<std::uint8_t> good = file_bytes(kDir + "calib_p3.npy");
    for (std::size_t n = 0; n < good.size(); ++n) {
      CAPTURE(n);
      const std::vector<std::uint8_t> cut(good.begin(), good.begin() + static_cast<long>(n));
      const std::string e = error_of(cut);
      CHECK(e.find("calib.npy: ") == 0);
    }
  }
  SUBCASE("every single-byte change of a good file reads or is refused cleanly") {
    const std::vector<std::uint8_t> good = file_bytes(kDir + "calib_p4.npy");
    int refused = 0;
    for (std::size_t i = 128; i < good.size(); ++i) {
      std::vector<std::uint8_t> b = good;
      b[i] ^= 0x5a;
      const std::string e = error_of(b);
      if (!e.empty()) {
        CHECK(e.find("calib.npy: ") == 0);
        ++refused;
      }
    }
    CHECK(refused > 100);
  }
  struct Case {
    const char* what;
    std::string body;
    const char* message;
  };
  const std::string big(70000, 'N');
  const Case cases[] = {
      {"a list inside itself",
       std::string("\x80\x03]q\x00h\x00"
                   "a.",
                   9),
       "expected a dict"},
      {"an opcode outside the subset (INST)", "\x80\x03iposix\nsystem\n.", "opcode 0x69"},
      {"protocol 0",
       std::string("\x80\x00"
                   "N.",
                   4),
       "pickle protocol 0"},
      {"a memo index never stored", std::string("\x80\x03h\x07.", 5), "memo index 7"},
      {"an empty stack",
       "\x80\x03"
       "a.",
       "the stack is empty"},
      {"70,000 objects", "\x80\x03" + big + ".", "more than 65536 objects"},
      {"bytes after STOP", "\x80\x03}.N", "1 bytes follow STOP"},
      {"two objects at STOP", "\x80\x03}}.", "holds 2 objects at STOP"},
      {"a key that is not a string", "\x80\x03}K\x01K\x02s.", "a dict key is a int"},
      {"a duplicate key",
       std::string("\x80\x03}(X\x01\x00\x00\x00"
                   "aK\x01X\x01\x00\x00\x00"
                   "aK\x02u.",
                   22),
       "'a' appears twice"},
      {"a value that is a list",
       std::string("\x80\x03}X\x01\x00\x00\x00"
                   "a]s.",
                   12),
       "expected a numeric array"},
      {"REDUCE of a non-global", "\x80\x03N)R.", "REDUCE calls a None"},
      {"a mark left open", "\x80\x03(}.", "a MARK is left open"},
      {"no STOP", "\x80\x03}", "the data ends before STOP"},
  };
  for (const Case& c : cases) {
    const std::string what = c.what, e = error_of(npy_with_pickle(c.body));
    CAPTURE(what);
    CAPTURE(e);
    CHECK(e.find("calib.npy: pickle (at byte ") == 0);
    CHECK(e.find(c.message) != std::string::npos);
  }
}

TEST_CASE("npy dict: the NPY header must be a pickled object array, and only that") {
  const auto dir = test::fresh_dir("npy_dict_header");
  const std::string numeric = dir + "/depth.npy";
  io::write_npy<float>(numeric, Tensor<float>::zeros(Shape{2, 2}));
  CHECK_THROWS_WITH(io::read_npy_dict(numeric),
                    doctest::Contains("dtype '<f4' is not a pickled object ('|O')"));
  CHECK_THROWS_WITH(io::read_npy<float>(kDir + "calib_p3.npy"),
                    doctest::Contains("dtype '|O' (pickled Python objects) is not read here"));
  std::vector<std::uint8_t> shaped = file_bytes(kDir + "calib_p3.npy");
  const std::string h(shaped.begin() + 10, shaped.begin() + 128);
  const auto at = h.find("()");
  REQUIRE(at != std::string::npos);
  shaped[10 + at] = '(';
  shaped[10 + at + 1] = '2';
  shaped[10 + at + 2] = ',';
  shaped[10 + at + 3] = ')';
  CHECK(error_of(shaped).find("shape must be ()") != std::string::npos);
}

}  // namespace test_pickle
