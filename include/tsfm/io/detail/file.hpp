// Whole-file reads with a size limit, and atomic whole-file writes: to path + ".tmp.<pid>.<n>",
// flushed to the disk (fsync), then renamed onto path, so a reader (or a run resumed after a
// kill or a power cut) never sees half a file, and a failed write (a full disk) leaves the old
// file as it was and no temporary behind. Every failure is a tsfm::Error naming the file and the
// system's reason.
//
// Fault injection, for the tests of a full disk: write_faults().budget, when set (>= 0), is the
// number of bytes every atomic write together may still write; the write that goes past it fails
// as a full disk does (ENOSPC).
#pragma once
#include <fcntl.h>
#include <sys/file.h>
#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <cerrno>
#include <cstdint>
#include <cstdio>
#include <cstring>
#include <string>
#include <vector>

#include "../../core/error.hpp"

namespace tsfm::io::detail {

struct WriteFaults {
  std::atomic<std::int64_t> budget{-1};  // bytes left to write; -1: no limit
};
inline WriteFaults& write_faults() {
  static WriteFaults f;
  return f;
}

inline std::string errno_text(int e) { return e ? std::strerror(e) : "unknown error"; }

// The file's bytes, refusing a file above max_bytes (what: what the file is, for the message)
// before reading any of it.
inline std::vector<std::uint8_t> read_file(const std::string& path,
                                           std::uint64_t max_bytes = std::uint64_t(1) << 32,
                                           const char* what = "file") {
  const int fd = ::open(path.c_str(), O_RDONLY | O_CLOEXEC);
  check(fd >= 0, path, ": cannot open for reading (", errno_text(errno), ")");
  struct FdCloser {
    int fd;
    ~FdCloser() { ::close(fd); }
  } closer{fd};
  struct stat sb {};
  if (::fstat(fd, &sb) != 0) {
    const int e = errno;
    throw Error(tsfm::detail::cat(path, ": cannot read its size (", errno_text(e), ")"));
  }
  check(!S_ISDIR(sb.st_mode), path, ": is a folder, expected a ", what);
  const bool regular = S_ISREG(sb.st_mode);
  check(!regular || std::uint64_t(sb.st_size) <= max_bytes, path, ": is ", sb.st_size,
        " bytes, more than the ", max_bytes, " bytes a ", what,
        " may have (the limits: docs/reliability.md)");
  std::vector<std::uint8_t> bytes(regular ? static_cast<std::size_t>(sb.st_size) : 0);
  std::size_t got = 0;
  while (true) {  // to the end: a file may not be regular (a pipe) or may have grown
    if (got == bytes.size() && got >= max_bytes) {  // full: only the end may follow
      std::uint8_t probe;
      const ssize_t n = ::read(fd, &probe, 1);
      if (n < 0 && errno == EINTR) continue;
      check(n == 0, path, ": more than the ", max_bytes, " bytes a ", what,
            " may have (the limits: docs/reliability.md)");
      break;
    }
    if (got == bytes.size())
      bytes.resize(std::min<std::uint64_t>(max_bytes, std::max<std::size_t>(4096, got * 2)));
    const ssize_t n = ::read(fd, bytes.data() + got, bytes.size() - got);
    if (n < 0 && errno == EINTR) continue;
    if (n < 0) {
      const int e = errno;
      throw Error(tsfm::detail::cat(path, ": read failed (", errno_text(e), ")"));
    }
    if (n == 0) break;
    got += static_cast<std::size_t>(n);
  }
  bytes.resize(got);
  return bytes;
}

// The file as text (read_file's limit and message).
inline std::string read_text(const std::string& path, std::uint64_t max_bytes, const char* what) {
  const std::vector<std::uint8_t> b = read_file(path, max_bytes, what);
  return std::string(b.begin(), b.end());
}

// One atomic write: the bytes go to a temporary beside `path`; commit() makes them path's. If
// anything fails, or commit() is never reached, the temporary is removed and path is untouched.
class AtomicFile {
 public:
  explicit AtomicFile(std::string path) : path_(std::move(path)) {
    static std::atomic<unsigned> counter{0};
    tmp_ = path_ + ".tmp." + std::to_string(::getpid()) + "." + std::to_string(counter++);
    fd_ = ::open(tmp_.c_str(), O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0644);
    check(fd_ >= 0, path_, ": cannot create the temporary file '", tmp_, "' to write it (",
          errno_text(errno), ")");
  }
  AtomicFile(const AtomicFile&) = delete;
  AtomicFile& operator=(const AtomicFile&) = delete;
  ~AtomicFile() {
    if (fd_ >= 0) ::close(fd_);
    if (!committed_) ::unlink(tmp_.c_str());
  }

  void write(const void* data, std::size_t n) {
    const auto* p = static_cast<const std::uint8_t*>(data);
    while (n > 0) {
      std::size_t chunk = std::min<std::size_t>(n, std::size_t(1) << 26);
      std::int64_t left = write_faults().budget.load();
      if (left >= 0 && std::uint64_t(left) < chunk) chunk = static_cast<std::size_t>(left);
      ssize_t w = -1;
      if (chunk == 0) {
        errno = ENOSPC;  // the injected full disk
      } else {
        w = ::write(fd_, p, chunk);
        if (w < 0 && errno == EINTR) continue;
      }
      if (w <= 0) fail("write failed", w == 0 ? ENOSPC : errno);
      if (left >= 0) write_faults().budget -= w;
      p += w;
      n -= static_cast<std::size_t>(w);
    }
  }

  // Flushes the bytes to the disk, renames the temporary onto path and flushes the folder. With
  // `previous`, the file that was at path (if any) is kept there first: the generation before.
  // It is hard-linked there, so that path names a whole file at every moment, also to a process
  // killed between the steps; where the file system has no hard links, it is renamed there.
  void commit(const std::string& previous = "") {
    if (::fsync(fd_) != 0 && errno != EINVAL) fail("flushing to the disk failed", errno);
    const int rc = ::close(fd_);
    fd_ = -1;
    if (rc != 0) fail("closing failed", errno);
    if (!previous.empty()) keep_previous(previous);
    if (std::rename(tmp_.c_str(), path_.c_str()) != 0)
      fail("cannot rename the temporary file onto it", errno);
    committed_ = true;
    const std::size_t slash = path_.find_last_of('/');
    const std::string dir = slash == std::string::npos ? "." : path_.substr(0, slash + 1);
    const int dfd = ::open(dir.c_str(), O_RDONLY | O_DIRECTORY | O_CLOEXEC);
    if (dfd >= 0) {  // the rename itself on the disk; best effort (not every file system can)
      ::fsync(dfd);
      ::close(dfd);
    }
  }

 private:
  void keep_previous(const std::string& previous) {
    struct stat sb {};
    if (::stat(path_.c_str(), &sb) != 0) return;  // no file yet: nothing to keep
    if (::unlink(previous.c_str()) != 0 && errno != ENOENT)
      fail(("cannot replace the previous generation '" + previous + "'").c_str(), errno);
    if (::link(path_.c_str(), previous.c_str()) == 0) return;
    if (std::rename(path_.c_str(), previous.c_str()) != 0)
      fail(("cannot keep the previous generation as '" + previous + "'").c_str(), errno);
  }

  [[noreturn]] void fail(const char* what, int e) {
    throw Error(
        tsfm::detail::cat(path_, ": ", what, " (", errno_text(e), "); the file is ", "unchanged"));
  }
  std::string path_, tmp_;
  int fd_ = -1;
  bool committed_ = false;
};

// write(AtomicFile&) writes the whole content; it lands at path only if everything succeeded
// (with `previous`: the file it replaces is kept there).
template <class Write>
void write_file_atomic_with(const std::string& path, Write&& write,
                            const std::string& previous = "") {
  AtomicFile f(path);
  write(f);
  f.commit(previous);
}

inline void write_file_atomic(const std::string& path, const void* data, std::size_t size) {
  write_file_atomic_with(path, [&](AtomicFile& f) { f.write(data, size); });
}

inline void write_file_atomic(const std::string& path, const std::string& text) {
  write_file_atomic(path, text.data(), text.size());
}

// An exclusive lock on a lock file (flock, created if missing) that holds the owner's pid. The
// system releases it when the object is destroyed or the process ends, also by kill -9, so a
// stale lock file never blocks. lock() returns false, with the holder's pid text, when another
// open file (another process, or another LockFile in this one) holds it.
class LockFile {
 public:
  LockFile() = default;
  LockFile(const LockFile&) = delete;
  LockFile& operator=(const LockFile&) = delete;
  ~LockFile() { release(); }

  bool lock(const std::string& path, std::string& holder) {
    release();
    const int fd = ::open(path.c_str(), O_RDWR | O_CREAT | O_CLOEXEC, 0644);
    check(fd >= 0, path, ": cannot create the lock file (", errno_text(errno), ")");
    if (::flock(fd, LOCK_EX | LOCK_NB) != 0) {
      const int e = errno;
      char b[32] = {};
      const ssize_t n = ::pread(fd, b, sizeof b - 1, 0);
      ::close(fd);
      check(e == EWOULDBLOCK, path, ": cannot lock (", errno_text(e), ")");
      holder.assign(b, n > 0 ? static_cast<std::size_t>(n) : 0);
      while (!holder.empty() && (holder.back() == '\n' || holder.back() == ' ')) holder.pop_back();
      if (holder.empty()) holder = "unknown";
      return false;
    }
    const std::string pid = std::to_string(::getpid()) + "\n";
    const bool ok = ::ftruncate(fd, 0) == 0 &&
                    ::pwrite(fd, pid.data(), pid.size(), 0) == static_cast<ssize_t>(pid.size());
    if (!ok) {
      const int e = errno;
      ::close(fd);
      throw Error(tsfm::detail::cat(path, ": cannot write the lock file (", errno_text(e), ")"));
    }
    fd_ = fd;
    return true;
  }
  void release() {
    if (fd_ >= 0) ::close(fd_);  // closing the last descriptor drops the flock
    fd_ = -1;
  }

 private:
  int fd_ = -1;
};

}  // namespace tsfm::io::detail
