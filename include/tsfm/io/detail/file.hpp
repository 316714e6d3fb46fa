// Whole-file reads and atomic whole-file writes (to path + ".tmp.<pid>.<n>", then renamed onto
// path, so a reader never sees half a file). Every failure is a tsfm::Error naming the file.
#pragma once
#include <unistd.h>

#include <atomic>
#include <cerrno>
#include <cstdint>
#include <cstdio>
#include <cstring>
#include <fstream>
#include <string>
#include <vector>

#include "../../core/error.hpp"

namespace tsfm::io::detail {

inline std::vector<std::uint8_t> read_file(const std::string& path) {
  std::ifstream in(path, std::ios::binary | std::ios::ate);
  check(in.is_open(), path, ": cannot open for reading (", std::strerror(errno), ")");
  const std::streamoff size = in.tellg();
  check(size >= 0, path, ": cannot read its size");
  std::vector<std::uint8_t> bytes(static_cast<std::size_t>(size));
  in.seekg(0);
  if (size > 0) in.read(reinterpret_cast<char*>(bytes.data()), size);
  check(in.good(), path, ": read failed");
  return bytes;
}

// write(std::ostream&) writes the whole content; it lands at path only if everything succeeded.
template <class Write>
void write_file_atomic_with(const std::string& path, Write&& write) {
  static std::atomic<unsigned> counter{0};
  const std::string tmp =
      path + ".tmp." + std::to_string(::getpid()) + "." + std::to_string(counter++);
  bool ok;
  {
    std::ofstream out(tmp, std::ios::binary | std::ios::trunc);
    check(out.is_open(), path, ": cannot open temporary file '", tmp, "' for writing (",
          std::strerror(errno), ")");
    write(out);
    out.flush();
    ok = out.good();
    out.close();
    ok = ok && !out.fail();
  }
  if (!ok || std::rename(tmp.c_str(), path.c_str()) != 0) {
    std::remove(tmp.c_str());
    throw Error(tsfm::detail::cat(path, ": ",
                                  ok ? "cannot rename temporary file onto it" : "write failed"));
  }
}

inline void write_file_atomic(const std::string& path, const void* data, std::size_t size) {
  write_file_atomic_with(path, [&](std::ostream& out) {
    out.write(static_cast<const char*>(data), static_cast<std::streamsize>(size));
  });
}

inline void write_file_atomic(const std::string& path, const std::string& text) {
  write_file_atomic(path, text.data(), text.size());
}

}  // namespace tsfm::io::detail
