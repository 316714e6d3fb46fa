// A fast 64-bit non-cryptographic hash of a byte stream, for the integrity check of the files the
// project writes (a torn or bit-flipped checkpoint is refused): four 64-bit lanes of
// multiply-rotate rounds over 32-byte blocks, the tail folded in, then a final avalanche. It
// detects accidental corruption, not tampering. Streaming: update() any number of times, then
// digest(); the result depends on the bytes only, not on how they were split.
#pragma once
#include <cstddef>
#include <cstdint>
#include <cstdio>
#include <cstring>
#include <string>

namespace tsfm::io::detail {

class Hash64 {
 public:
  void update(const void* data, std::size_t n) {
    if (n == 0) return;  // data may then be null, which memcpy must not see
    const auto* p = static_cast<const std::uint8_t*>(data);
    total_ += n;
    if (fill_ > 0) {
      const std::size_t take = n < 32 - fill_ ? n : 32 - fill_;
      std::memcpy(buf_ + fill_, p, take);
      fill_ += take, p += take, n -= take;
      if (fill_ < 32) return;
      block(buf_);
      fill_ = 0;
    }
    for (; n >= 32; p += 32, n -= 32) block(p);
    std::memcpy(buf_, p, n);
    fill_ = n;
  }

  std::uint64_t digest() const {
    std::uint64_t h = rotl(lane_[0], 1) + rotl(lane_[1], 7) + rotl(lane_[2], 12) +
                      rotl(lane_[3], 18) + total_ * kP3;
    std::size_t i = 0;
    for (; i + 8 <= fill_; i += 8) h = rotl(h ^ round(0, load(buf_ + i)), 27) * kP1 + kP2;
    for (; i < fill_; ++i) h = rotl(h ^ (buf_[i] * kP3), 11) * kP1;
    h ^= h >> 33;
    h *= kP2;
    h ^= h >> 29;
    h *= kP3;
    h ^= h >> 32;
    return h;
  }

  // digest() as 16 lower-case hexadecimal digits.
  std::string hex() const {
    char b[17];
    std::snprintf(b, sizeof b, "%016llx", static_cast<unsigned long long>(digest()));
    return b;
  }

 private:
  static constexpr std::uint64_t kP1 = 0x9E3779B185EBCA87ull, kP2 = 0xC2B2AE3D27D4EB4Full,
                                 kP3 = 0x165667B19E3779F9ull;
  static std::uint64_t rotl(std::uint64_t x, int r) { return (x << r) | (x >> (64 - r)); }
  static std::uint64_t load(const std::uint8_t* p) {
    std::uint64_t v;
    std::memcpy(&v, p, 8);
    return v;
  }
  static std::uint64_t round(std::uint64_t acc, std::uint64_t w) {
    return rotl(acc + w * kP2, 31) * kP1;
  }
  void block(const std::uint8_t* p) {
    for (int k = 0; k < 4; ++k) lane_[k] = round(lane_[k], load(p + 8 * k));
  }

  std::uint64_t lane_[4] = {kP1 + kP2, kP2, 0, 0 - kP1};
  std::uint8_t buf_[32] = {};
  std::size_t fill_ = 0;
  std::uint64_t total_ = 0;
};

}  // namespace tsfm::io::detail
