// safetensors reader and writer: round trips, the PyTorch fixture, F16/BF16 decoding, and every
// validation failure, truncation and header corruption throwing tsfm::Error (never crashing).
#include <doctest/doctest.h>
#include <unistd.h>

#include <cmath>
#include <cstdint>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <limits>
#include <map>
#include <random>
#include <string>
#include <tsfm/io/safetensors.hpp>
#include <vector>

// Its own namespace: the tests of a layer compile as one translation unit.
namespace test_safetensors {

namespace fs = std::filesystem;
using tsfm::Shape;
using tsfm::Tensor;
using namespace tsfm::io;

namespace {

fs::path fixture_dir() {
#ifdef TSFM_FIXTURE_DIR
  return TSFM_FIXTURE_DIR;
#else
  return fs::path(__FILE__).parent_path().parent_path() / "data" / "fixtures";
#endif
}

// A fresh directory under the system temp dir, removed with everything in it.
struct TempDir {
  fs::path path;
  TempDir() {
    static int counter = 0;
    path = fs::temp_directory_path() /
           ("tsfm_st_" + std::to_string(::getpid()) + "_" + std::to_string(counter++));
    fs::create_directories(path);
  }
  ~TempDir() {
    std::error_code ec;
    fs::remove_all(path, ec);
  }
  std::string file(const std::string& name) const { return (path / name).string(); }
};

// Length prefix + header + data, as a file would hold them.
std::vector<std::uint8_t> make_file(const std::string& header, std::size_t data_bytes = 0) {
  std::vector<std::uint8_t> b(8 + header.size() + data_bytes, 0);
  const std::uint64_t n = header.size();
  std::memcpy(b.data(), &n, 8);
  std::memcpy(b.data() + 8, header.data(), header.size());
  return b;
}

template <class U>
std::vector<std::uint8_t> make_file(const std::string& header, const std::vector<U>& data) {
  std::vector<std::uint8_t> b = make_file(header, data.size() * sizeof(U));
  std::memcpy(b.data() + 8 + header.size(), data.data(), data.size() * sizeof(U));
  return b;
}

std::string entry(const std::string& name, const std::string& dtype, const std::string& shape,
                  const std::string& offsets) {
  return "\"" + name + "\":{\"dtype\":\"" + dtype + "\",\"shape\":" + shape +
         ",\"data_offsets\":" + offsets + "}";
}

// Parsing `bytes` throws a tsfm::Error that starts with the file name and contains `needle`.
void check_parse_error(const std::vector<std::uint8_t>& bytes, const std::string& needle) {
  CAPTURE(needle);
  try {
    SafeTensors::parse(bytes, "bad.safetensors");
    FAIL("parsed without error");
  } catch (const tsfm::Error& e) {
    const std::string msg = e.what();
    CAPTURE(msg);
    CHECK(msg.rfind("bad.safetensors: ", 0) == 0);
    CHECK(msg.find(needle) != std::string::npos);
  }
}

// A small valid file: F32 (2, 3), I64 (4), F64 (5), with metadata.
std::vector<std::uint8_t> small_file(const TempDir& dir) {
  Tensor<float> a(Shape{2, 3}, {1, -2, 3.5f, 0, 1e-30f, -7});
  Tensor<double> c(Shape{5}, {0.1, 0.2, 0.3, 0.4, 0.5});
  const std::string path = dir.file("small.safetensors");
  write_safetensors(
      path, {WriteEntry::of("a", a), WriteEntry::int64s("b", {1, 2, 3, 4}), WriteEntry::of("c", c)},
      {{"k", "v"}});
  std::ifstream in(path, std::ios::binary);
  return {std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>()};
}

}  // namespace

TEST_CASE("safetensors: round trip F32, F64 and I64 with metadata") {
  TempDir dir;
  Tensor<float> f(Shape{2, 3, 1, 2});
  for (tsfm::Index i = 0; i < f.numel(); ++i) f[i] = 0.25f * static_cast<float>(i) - 1.f;
  f[3] = std::numeric_limits<float>::denorm_min();
  Tensor<double> d(Shape{3}, {1.0 / 3, -1e300, 4.9e-324});
  const std::vector<std::int64_t> ints = {0, -1, std::numeric_limits<std::int64_t>::max(),
                                          std::numeric_limits<std::int64_t>::min()};
  const std::string path = dir.file("rt.safetensors");
  write_safetensors(path,
                    {WriteEntry::of("z_float", f), WriteEntry::of("double", d),
                     WriteEntry::int64s("ints", ints), WriteEntry::int64s("empty", {})},
                    {{"op", "round trip"}, {"seed", "7"}});

  // Nothing but the file is left in the directory.
  std::vector<std::string> names;
  for (const auto& p : fs::directory_iterator(dir.path)) names.push_back(p.path().filename());
  CHECK(names == std::vector<std::string>{"rt.safetensors"});
  // The header is padded so the data buffer starts 8-byte aligned.
  CHECK(fs::file_size(path) % 8 == 0);

  const SafeTensors st = SafeTensors::read(path);
  CHECK(st.keys() == std::vector<std::string>{"z_float", "double", "ints", "empty"});
  CHECK(st.has("ints"));
  CHECK_FALSE(st.has("nope"));
  CHECK(st.metadata() == std::map<std::string, std::string>{{"op", "round trip"}, {"seed", "7"}});
  CHECK(st.info("z_float").dtype == DType::F32);
  CHECK(st.info("z_float").shape == std::vector<std::int64_t>{2, 3, 1, 2});
  CHECK(st.info("double").dtype == DType::F64);
  CHECK(st.info("ints").dtype == DType::I64);

  const Tensor<float> f2 = st.tensor<float>("z_float");
  REQUIRE(f2.shape() == f.shape());
  for (tsfm::Index i = 0; i < f.numel(); ++i) CHECK(f2[i] == f[i]);
  const Tensor<double> f3 = st.tensor<double>("z_float");
  for (tsfm::Index i = 0; i < f.numel(); ++i) CHECK(f3[i] == static_cast<double>(f[i]));
  const Tensor<double> d2 = st.tensor<double>("double");
  REQUIRE(d2.shape() == d.shape());
  for (tsfm::Index i = 0; i < d.numel(); ++i) CHECK(d2[i] == d[i]);
  CHECK(st.int64s("ints") == ints);
  CHECK(st.int64s("empty").empty());
}

TEST_CASE("safetensors: writing a map of tensors, and writer errors") {
  TempDir dir;
  std::map<std::string, Tensor<float>> m;
  m.emplace("w", Tensor<float>(Shape{2, 2}, {1, 2, 3, 4}));
  m.emplace("b", Tensor<float>(Shape{1}, 5.f));
  write_safetensors(dir.file("m.safetensors"), m);
  const SafeTensors st = SafeTensors::read(dir.file("m.safetensors"));
  CHECK(st.keys() == std::vector<std::string>{"b", "w"});
  CHECK(st.metadata().empty());
  CHECK(st.tensor<float>("w")[3] == 4);

  const std::string missing = dir.file("no_such_dir/out.safetensors");
  CHECK_THROWS_WITH_AS(write_safetensors(missing, m), doctest::Contains(missing.c_str()),
                       tsfm::Error);
  CHECK_FALSE(fs::exists(dir.path / "no_such_dir"));
  CHECK_THROWS_WITH_AS(
      write_safetensors(dir.file("dup.safetensors"),
                        {WriteEntry::int64s("x", {1}), WriteEntry::int64s("x", {2})}),
      doctest::Contains("reserved or repeated"), tsfm::Error);
  WriteEntry bad = WriteEntry::int64s("x", {1, 2});
  bad.shape = {3};
  CHECK_THROWS_WITH_AS(write_safetensors(dir.file("bad.safetensors"), {bad}),
                       doctest::Contains("has 16 bytes, its shape and dtype need 24"), tsfm::Error);
  CHECK_FALSE(fs::exists(dir.path / "bad.safetensors"));
  const std::string nofile = dir.file("absent.safetensors");
  CHECK_THROWS_WITH_AS(SafeTensors::read(nofile),
                       doctest::Contains((nofile + ": cannot open").c_str()), tsfm::Error);
}

TEST_CASE("safetensors: the conv_k3s1p1 fixture") {
  const SafeTensors st = SafeTensors::read((fixture_dir() / "conv_k3s1p1.safetensors").string());
  CHECK(st.keys() == std::vector<std::string>{"x", "weight", "bias", "out", "w_out", "d_x",
                                              "d_weight", "d_bias"});
  CHECK(st.metadata().at("op") == "conv2d stride 1 padding 1 (zeros)");
  CHECK(st.info("x").dtype == DType::F64);
  const Tensor<double> x = st.tensor<double>("x");
  REQUIRE(x.shape() == Shape{2, 3, 11, 11});
  // Values read with Python's struct module.
  CHECK(x[0] == 0.8293815980592487);
  CHECK(x[1] == -1.1605522525536471);
  CHECK(x.at(1, 2, 5, 7) == -1.4496600797513173);
  CHECK(x[x.numel() - 1] == 0.6329758595008339);
  CHECK(st.tensor<float>("x")[0] == static_cast<float>(0.8293815980592487));
  CHECK(st.tensor<double>("bias").shape() == Shape{5});
}

// Decodes `bits` as one rank-1 tensor of `dtype` and compares with `want` (NaN matches NaN).
void check_decoding(const char* dtype, const std::vector<std::pair<std::uint16_t, float>>& table) {
  std::vector<std::uint16_t> bits;
  for (const auto& row : table) bits.push_back(row.first);
  const std::string n = std::to_string(bits.size());
  const auto st = SafeTensors::parse(
      make_file(
          "{" + entry("h", dtype, "[" + n + "]", "[0," + std::to_string(2 * bits.size()) + "]") +
              "}",
          bits),
      dtype);
  const Tensor<float> f = st.tensor<float>("h");
  const Tensor<double> d = st.tensor<double>("h");
  for (std::size_t i = 0; i < table.size(); ++i) {
    const float want = table[i].second;
    CAPTURE(dtype);
    CAPTURE(table[i].first);
    const auto k = static_cast<tsfm::Index>(i);
    if (std::isnan(want)) {
      CHECK(std::isnan(f[k]));
      CHECK(std::isnan(d[k]));
    } else {
      CHECK(f[k] == want);
      CHECK(std::signbit(f[k]) == std::signbit(want));
      CHECK(d[k] == static_cast<double>(want));
    }
  }
}

TEST_CASE("safetensors: F16 and BF16 decoding") {
  const float inf = std::numeric_limits<float>::infinity();
  const float nan = std::numeric_limits<float>::quiet_NaN();
  check_decoding("F16", {{0x3C00, 1.f},
                         {0xC000, -2.f},
                         {0x7BFF, 65504.f},
                         {0x0001, std::ldexp(1.f, -24)},  // smallest subnormal
                         {0x03FF, std::ldexp(1023.f, -24)},
                         {0x0400, std::ldexp(1.f, -14)},  // smallest normal
                         {0x3555, 0.333251953125f},
                         {0x8000, -0.f},
                         {0x7C00, inf},
                         {0xFC00, -inf},
                         {0x7E00, nan}});
  check_decoding("BF16", {{0x3F80, 1.f},
                          {0xC000, -2.f},
                          {0x477F, 65280.f},
                          {0x7F7F, std::ldexp(255.f, 120)},  // largest finite
                          {0x0001, std::ldexp(1.f, -133)},   // smallest subnormal
                          {0x8000, -0.f},
                          {0x7F80, inf},
                          {0xFF80, -inf},
                          {0x7FC0, nan}});
}

TEST_CASE("safetensors: ranks, empty tensors and dtype mismatches") {
  const std::vector<double> data = {2.5, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16, 17};
  const std::string header = "{" + entry("scalar", "F64", "[]", "[0,8]") + "," +
                             entry("r5", "F64", "[1,1,1,2,2]", "[8,40]") + "," +
                             entry("empty", "F64", "[3,0]", "[40,40]") + "," +
                             entry("ints", "I64", "[2,2]", "[40,72]") + "," +
                             entry("f", "F32", "[2]", "[72,80]") + "}";
  const auto st = SafeTensors::parse(make_file(header, data), "ranks.safetensors");
  const Tensor<double> s = st.tensor<double>("scalar");
  CHECK(s.shape() == Shape{1});
  CHECK(s[0] == 2.5);
  CHECK(st.tensor<double>("empty").shape() == Shape{3, 0});
  CHECK(st.int64s("ints").size() == 4);
  CHECK_THROWS_WITH_AS(st.tensor<double>("r5"),
                       "ranks.safetensors: tensor 'r5' has rank 5, expected 0 to 4", tsfm::Error);
  CHECK_THROWS_WITH_AS(st.tensor<float>("ints"),
                       doctest::Contains("'ints' is I64, expected a floating"), tsfm::Error);
  CHECK_THROWS_WITH_AS(st.int64s("f"), doctest::Contains("'f' is F32, expected I64"), tsfm::Error);
  CHECK_THROWS_WITH_AS(st.tensor<float>("nope"),
                       doctest::Contains("ranks.safetensors: no tensor 'nope' (5 available: "
                                         "scalar, r5, empty, ints, f)"),
                       tsfm::Error);
}

TEST_CASE("safetensors: each malformed input is rejected with a clear message") {
  const std::string ok = entry("a", "F32", "[2]", "[0,8]");
  struct Case {
    const char* what;
    std::vector<std::uint8_t> bytes;
    const char* needle;
  };
  std::vector<std::uint8_t> huge = make_file("{}"), beyond = make_file("{}");
  const std::uint64_t huge_n = 200'000'000, beyond_n = 1000;
  std::memcpy(huge.data(), &huge_n, 8);
  std::memcpy(beyond.data(), &beyond_n, 8);
  const std::vector<Case> cases = {
      {"shorter than 8 bytes", {1, 0, 0, 0, 0}, "file is 5 bytes, expected at least 8"},
      {"header beyond the file", beyond, "header length 1000 but only 2 bytes follow"},
      {"header over 100 MB", huge, "exceeds the limit"},
      {"not JSON", make_file("{\"a\":"), "header is not valid JSON"},
      {"invalid UTF-8", make_file("{\"\xff\":1}"), "header is not valid JSON"},
      {"not an object", make_file("[1,2]"), "header must be a JSON object, found array"},
      {"entry not an object", make_file("{\"a\":3}"),
       "tensor 'a': expected an object, found number"},
      {"missing dtype", make_file("{\"a\":{\"shape\":[2],\"data_offsets\":[0,8]}}", 8),
       "tensor 'a': missing \"dtype\""},
      {"missing shape", make_file("{\"a\":{\"dtype\":\"F32\",\"data_offsets\":[0,8]}}", 8),
       "missing \"shape\""},
      {"missing data_offsets", make_file("{\"a\":{\"dtype\":\"F32\",\"shape\":[2]}}", 8),
       "missing \"data_offsets\""},
      {"dtype not a string",
       make_file("{\"a\":{\"dtype\":4,\"shape\":[2],\"data_offsets\":[0,8]}}", 8),
       "\"dtype\" must be a string, found number"},
      {"unknown dtype", make_file("{" + entry("a", "U8", "[2]", "[0,2]") + "}", 2),
       "unknown dtype 'U8'"},
      {"shape not an array", make_file("{" + entry("a", "F32", "2", "[0,8]") + "}", 8),
       "\"shape\" must be an array, found number"},
      {"negative dim", make_file("{" + entry("a", "F32", "[2,-3]", "[0,8]") + "}", 8),
       "shape[1] must be a non-negative integer, found integer -3"},
      {"fractional dim", make_file("{" + entry("a", "F32", "[2.5]", "[0,8]") + "}", 8),
       "shape[0] must be a non-negative integer, found number 2.5"},
      {"string dim", make_file("{" + entry("a", "F32", "[\"2\"]", "[0,8]") + "}", 8),
       "shape[0] must be a non-negative integer, found string"},
      {"shape product overflow",
       make_file("{" + entry("a", "F32", "[4294967296,4294967296]", "[0,8]") + "}", 8),
       "shape product overflows"},
      {"dim beyond u64 range",
       make_file("{" + entry("a", "F32", "[18446744073709551615]", "[0,8]") + "}", 8),
       "shape product overflows"},
      {"offsets not an array", make_file("{" + entry("a", "F32", "[2]", "\"0-8\"") + "}", 8),
       "\"data_offsets\" must be an array [begin, end], found string"},
      {"offsets of wrong length", make_file("{" + entry("a", "F32", "[2]", "[0,8,9]") + "}", 8),
       "\"data_offsets\" must be an array [begin, end]"},
      {"negative offset", make_file("{" + entry("a", "F32", "[2]", "[-8,0]") + "}", 8),
       "data_offsets must be non-negative integers"},
      {"fractional offset", make_file("{" + entry("a", "F32", "[2]", "[0,8.0]") + "}", 8),
       "data_offsets must be non-negative integers"},
      {"begin > end", make_file("{" + entry("a", "F32", "[0]", "[8,4]") + "}", 8),
       "data_offsets begin 8 > end 4"},
      {"end beyond data", make_file("{" + entry("a", "F32", "[2]", "[0,8]") + "}", 7),
       "data_offsets end 8 beyond the data buffer of 7 bytes"},
      {"size mismatch", make_file("{" + entry("a", "F32", "[3]", "[0,8]") + "}", 8),
       "holds 8 bytes, shape needs 3 x 4 = 12"},
      {"overlap", make_file("{" + ok + "," + entry("b", "F32", "[2]", "[4,12]") + "}", 12),
       "tensors 'a' [0, 8) and 'b' [4, 12) overlap"},
      {"metadata not an object", make_file("{" + ok + ",\"__metadata__\":[\"x\"]}", 8),
       "__metadata__ must be an object, found array"},
      {"metadata value not a string",
       make_file("{" + ok + ",\"__metadata__\":{\"k\":\"v\",\"n\":1}}", 8),
       "__metadata__['n'] must be a string, found number"},
  };
  for (const Case& c : cases) {
    CAPTURE(c.what);
    check_parse_error(c.bytes, c.needle);
  }
  // Touching but not overlapping ranges, and empty tensors inside others, are fine.
  CHECK_NOTHROW(SafeTensors::parse(make_file("{" + ok + "," + entry("b", "F32", "[2]", "[8,16]") +
                                                 "," + entry("e", "F32", "[0]", "[4,4]") + "}",
                                             16),
                                   "ok"));
}

TEST_CASE("safetensors: every truncation of a valid file throws") {
  TempDir dir;
  const std::vector<std::uint8_t> full = small_file(dir);
  REQUIRE_NOTHROW(SafeTensors::parse(full, "full"));
  for (std::size_t len = 0; len < full.size(); ++len) {
    CAPTURE(len);
    CHECK_THROWS_AS(
        SafeTensors::parse(std::vector<std::uint8_t>(full.begin(), full.begin() + len), "cut"),
        tsfm::Error);
  }
}

TEST_CASE("safetensors: corrupted header bytes throw tsfm::Error or parse") {
  TempDir dir;
  const std::vector<std::uint8_t> full = small_file(dir);
  std::uint64_t n = 0;
  std::memcpy(&n, full.data(), 8);
  std::mt19937 gen(1234);
  std::uniform_int_distribution<std::size_t> pos(0, 8 + static_cast<std::size_t>(n) - 1);
  std::uniform_int_distribution<int> byte(0, 255), count(1, 3);
  int parsed = 0, rejected = 0;
  for (int trial = 0; trial < 3000; ++trial) {
    std::vector<std::uint8_t> b = full;
    for (int k = count(gen); k > 0; --k) b[pos(gen)] = static_cast<std::uint8_t>(byte(gen));
    try {
      const SafeTensors st = SafeTensors::parse(std::move(b), "flipped");
      for (const std::string& key : st.keys()) {
        try {
          if (st.info(key).dtype == DType::I64)
            st.int64s(key);
          else
            st.tensor<double>(key);
        } catch (const tsfm::Error&) {}
      }
      ++parsed;
    } catch (const tsfm::Error&) { ++rejected; }
  }
  CHECK(parsed + rejected == 3000);
  CHECK(parsed > 0);
  CHECK(rejected > 0);
}

}  // namespace test_safetensors
