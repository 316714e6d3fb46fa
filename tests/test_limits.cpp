// Hostile files at the door (docs/reliability.md): decompression bombs and huge headers refused
// before any large allocation, with the peak memory measured; the size limits; the content hash
// of the safetensors the project writes; atomic writes on a full disk; the run-folder lock.
#include <doctest/doctest.h>
#include <fcntl.h>
#include <sys/stat.h>
#include <unistd.h>

#include <filesystem>
#include <fstream>
#include <tsfm/data/calib.hpp>
#include <tsfm/data/layout.hpp>
#include <tsfm/io/image.hpp>
#include <tsfm/io/npy.hpp>
#include <tsfm/io/safetensors.hpp>

#include "test_util.hpp"

namespace test_limits {

using namespace tsfm;
namespace fs = std::filesystem;

namespace {
void put(const std::string& path, const std::string& bytes) {
  std::ofstream(path, std::ios::binary) << bytes;
}

// A well-formed PNG (correct CRCs) whose IHDR declares w x h 16-bit grey, with a tiny IDAT.
std::string png_declaring(std::uint32_t w, std::uint32_t h) {
  std::vector<std::uint8_t> out(io::detail::kPngSignature, io::detail::kPngSignature + 8);
  const auto chunk = [&](const char* type, std::vector<std::uint8_t> data) {
    io::detail::put_be32(out, std::uint32_t(data.size()));
    const std::size_t start = out.size();
    out.insert(out.end(), type, type + 4);
    out.insert(out.end(), data.begin(), data.end());
    io::detail::put_be32(out, io::detail::crc32(&out[start], data.size() + 4));
  };
  std::vector<std::uint8_t> ihdr;
  io::detail::put_be32(ihdr, w);
  io::detail::put_be32(ihdr, h);
  ihdr.insert(ihdr.end(), {16, 0, 0, 0, 0});
  chunk("IHDR", ihdr);
  chunk("IDAT", {0x78, 0x01, 0x03, 0x00, 0x00, 0x00, 0x00, 0x01});
  chunk("IEND", {});
  return std::string(out.begin(), out.end());
}

// What f throws (a tsfm::Error), with the growth of the peak memory while it ran.
template <class F>
std::string refusal(F&& f, double& peak_mb) {
  std::string what = "(nothing thrown)";
  peak_mb = test::peak_rss_growth_mb([&] {
    try {
      f();
    } catch (const Error& e) { what = e.what(); }
  });
  return what;
}

bool has(const std::string& s, const std::string& part) {
  return s.find(part) != std::string::npos;
}
}  // namespace

TEST_CASE("limits: bombs and huge headers are refused before any large allocation") {
  const std::string dir = test::fresh_dir("limits");
  double mb = 0;
  SUBCASE("a PNG that declares 60000 x 60000 pixels") {
    const std::string p = dir + "/bomb.png";
    put(p, png_declaring(60000, 60000));
    const std::string e = refusal([&] { io::read_thermal_png(p); }, mb);
    CHECK_MESSAGE(has(e, p + ": PNG size 60000 x 60000 is 3600000000 pixels, more than the limit"),
                  e);
    CHECK(mb < 100);
    // The same on the RGB path, and on reading only its header (the dataset's listing).
    CHECK(has(refusal([&] { io::read_rgb_png(p); }, mb), "more than the limit"));
    CHECK(has(refusal([&] { io::png_info(p); }, mb), "more than the limit"));
  }
  SUBCASE("an NPY header that declares terabytes") {
    const std::string p = dir + "/bomb.npy";
    std::vector<float> tiny(4, 1.0f);
    io::write_npy(p, tiny.data(), {2, 2});
    std::string b = test::slurp(p);
    const std::string from = "(2, 2)", to = "(1000000, 1000000, 1000000)";
    b.replace(b.find(from), from.size(), to);
    b.erase(b.find('\n') - (to.size() - from.size()), to.size() - from.size());  // keep the length
    put(p, b);
    const std::string e = refusal([&] { io::read_npy<float>(p); }, mb);
    CHECK_MESSAGE(has(e, p + ": truncated npy: shape product exceeds the 16 bytes of data"), e);
    CHECK(mb < 100);
  }
  SUBCASE("a safetensors header that declares terabytes, and a huge header length") {
    const std::string p = dir + "/bomb.safetensors";
    std::string h =
        R"({"w":{"dtype":"F32","shape":[1000000,1000000],"data_offsets":[0,4000000000000]}})";
    std::string b(8, '\0');
    const std::uint64_t n = h.size();
    std::memcpy(&b[0], &n, 8);
    put(p, b + h + std::string(16, '\0'));
    const std::string e = refusal([&] { io::SafeTensors::read(p); }, mb);
    CHECK_MESSAGE(has(e, p + ": tensor 'w': data_offsets end 4000000000000 beyond the data buffer "
                             "of 16 bytes"),
                  e);
    CHECK(mb < 100);
    const std::uint64_t huge = std::uint64_t(1) << 40;
    std::memcpy(&b[0], &huge, 8);
    put(p, b + h);
    CHECK(
        has(refusal([&] { io::SafeTensors::read(p); }, mb), "header length 1099511627776 exceeds"));
    CHECK(mb < 100);
  }
  SUBCASE("a calibration file of 1 GB of digits") {
    // The first MB is digits, the rest a hole: the limit is on the size, read before any byte.
    const std::string p = dir + "/cam_T.txt";
    put(p, std::string(1 << 20, '7'));
    REQUIRE(::truncate(p.c_str(), off_t(1) << 30) == 0);
    const std::string e = refusal([&] { data::read_intrinsics(p); }, mb);
    CHECK_MESSAGE(has(e, p + ": is 1073741824 bytes, more than the 1048576 bytes a calibration "
                             "file may have"),
                  e);
    CHECK(mb < 100);
    // A stream with no end (a character device) stops at the limit too.
    CHECK(has(refusal([&] { data::read_intrinsics("/dev/zero"); }, mb),
              "/dev/zero: more than the 1048576 bytes"));
    CHECK(mb < 100);
    // A pose file and a split file have limits of their own.
    CHECK(has(refusal([&] { data::read_poses(p); }, mb), "is 1073741824 bytes, more than the"));
    put(dir + "/train.txt", std::string((1 << 20) + 1, 'a'));
    CHECK(has(refusal([&] { data::read_split(dir, "train.txt"); }, mb),
              "bytes a split file may have"));
  }
  if (mb < 0)
    MESSAGE("this kernel cannot reset the peak memory: the memory bounds were not checked");
}

TEST_CASE("limits: one overlong or binary token in a calibration text names its line") {
  CHECK_THROWS_WITH(data::parse_intrinsics("1 0 2\n0 1 2\n0 0 " + std::string(100, '1'), "cam.txt"),
                    "cam.txt: line 3: a token of 100 characters is not a finite number");
  CHECK_THROWS_WITH(data::parse_intrinsics(std::string("1 0 2\n0 1\x01 2\n0 0 1"), "cam.txt"),
                    "cam.txt: line 2: a non-printable character is not a finite number");
  CHECK_THROWS_WITH(
      data::parse_intrinsics("1 0 2 0 1 2 0 0 1\n5 5", "cam.txt"),
      "cam.txt: expected 9 numbers (a 3 x 3 intrinsics matrix), found more by line 2");
  CHECK(data::parse_intrinsics("10 0 2\r\n0 11 3\r\n0 0 1\r\n", "cam.txt")(1, 1) == 11);
}

TEST_CASE("limits: a split file names folders under the root only") {
  CHECK(data::parse_split("a\n\n  b/c \r\n", "s.txt") == std::vector<std::string>{"a", "b/c"});
  CHECK_THROWS_WITH(data::parse_split("a\n../etc\n", "s.txt"),
                    "s.txt: line 2: '../etc' is not a folder under the root (no absolute paths, "
                    "no '..')");
  CHECK_THROWS_WITH(data::parse_split("/abs\n", "s.txt"), doctest::Contains("line 1: '/abs'"));
  CHECK_THROWS_WITH(data::parse_split("x/../../y\n", "s.txt"), doctest::Contains("no '..'"));
  CHECK_THROWS_WITH(data::parse_split(" \n\t\n", "s.txt"),
                    "s.txt: the split file lists no sequences");
}

TEST_CASE("safetensors: the content hash catches a flipped bit anywhere, a PyTorch file has none") {
  const std::string dir = test::fresh_dir("hash");
  const std::string p = dir + "/w.safetensors";
  Tensor<float> t({3, 5});
  for (Index i = 0; i < t.numel(); ++i) t[i] = float(i) * 0.5f;
  io::write_safetensors(p, {io::WriteEntry::of("w", t)}, {{"format", "pt"}});
  const std::string good = test::slurp(p);
  const io::SafeTensors st = io::SafeTensors::read(p);
  CHECK(st.hash_checked());
  CHECK(st.metadata() == std::map<std::string, std::string>{{"format", "pt"}});
  TSFM_CHECK_CLOSE(st.tensor<float>("w"), t, 0);
  // A flipped bit in the data, and in a metadata value of the header.
  for (const std::size_t at : {good.size() - 3, good.find("\"pt\"") + 1}) {
    CAPTURE(at);
    std::string bad = good;
    bad[at] = char(bad[at] ^ 0x10);
    put(p, bad);
    CHECK_THROWS_WITH(io::SafeTensors::read(p),
                      doctest::Contains((p + ": corrupted: its content hash is ").c_str()));
  }
  // Without the key (a file PyTorch wrote) nothing is checked.
  std::string bare = good;
  const std::size_t k = bare.find(",\"tsfm.hash64\"");
  REQUIRE(k != std::string::npos);
  const std::size_t end = bare.find('"', bare.find(':', k) + 2) + 1;
  bare.replace(k, end - k, std::string(end - k, ' '));
  bare[bare.size() - 1] = char(bare[bare.size() - 1] ^ 0x10);
  put(p, bare);
  CHECK_FALSE(io::SafeTensors::read(p).hash_checked());
}

TEST_CASE(
    "atomic writes: a full disk fails naming the file, leaves the old file and no temporary") {
  const std::string dir = test::fresh_dir("full_disk");
  const std::string p = dir + "/x.bin";
  io::detail::write_file_atomic(p, std::string("old contents"));
  struct Budget {
    explicit Budget(std::int64_t n) { io::detail::write_faults().budget = n; }
    ~Budget() { io::detail::write_faults().budget = -1; }
  };
  {
    const Budget full(100);
    CHECK_THROWS_WITH(
        io::detail::write_file_atomic(p, std::string(1000, 'n')),
        (p + ": write failed (No space left on device); the file is unchanged").c_str());
    // A safetensors file the same way.
    CHECK_THROWS_WITH(
        io::write_safetensors(dir + "/w.safetensors",
                              {io::WriteEntry::of("w", Tensor<float>({64}))}),
        (dir + "/w.safetensors: write failed (No space left on device); the file is unchanged")
            .c_str());
  }
  CHECK(test::slurp(p) == "old contents");
  CHECK_FALSE(fs::exists(dir + "/w.safetensors"));
  int files = 0;
  for (const auto& e : fs::directory_iterator(dir)) files += e.is_regular_file();
  CHECK(files == 1);  // no temporary left behind
  // A generation kept: the file it replaces moves to `previous`.
  io::detail::write_file_atomic_with(
      p, [](io::detail::AtomicFile& f) { f.write("new", 3); }, dir + "/x.prev.bin");
  CHECK(test::slurp(p) == "new");
  CHECK(test::slurp(dir + "/x.prev.bin") == "old contents");
}

TEST_CASE("lock file: a second holder is refused with the first's pid, and the lock goes with it") {
  const std::string dir = test::fresh_dir("lock");
  std::string holder;
  io::detail::LockFile a, b;
  REQUIRE(a.lock(dir + "/run.lock", holder));
  CHECK_FALSE(b.lock(dir + "/run.lock", holder));
  CHECK(holder == std::to_string(::getpid()));
  a.release();
  CHECK(b.lock(dir + "/run.lock", holder));
  if (::geteuid() != 0) {  // root writes through permissions; the shell test mounts read-only
    fs::permissions(dir, fs::perms::owner_read | fs::perms::owner_exec);
    io::detail::LockFile c;
    CHECK_THROWS_WITH(c.lock(dir + "/sub.lock", holder),
                      doctest::Contains("cannot create the lock file (Permission denied)"));
    fs::permissions(dir, fs::perms::owner_all);
  }
}

}  // namespace test_limits
