// safetensors reading and writing. A file is an 8-byte little-endian u64 header length N, N bytes
// of JSON, then the data buffer. The JSON maps each tensor name to {"dtype", "shape",
// "data_offsets": [begin, end]} (offsets into the data buffer), plus an optional "__metadata__"
// object of strings. The reader checks everything before touching data and never reads out of
// bounds; every failure is a tsfm::Error whose message starts with the file name. Data is
// little-endian and so must the host be.
#pragma once

#include <algorithm>
#include <cstdint>
#include <cstdio>
#include <cstring>
#include <fstream>
#include <limits>
#include <map>
#include <nlohmann/json.hpp>
#include <string>
#include <type_traits>
#include <utility>
#include <vector>

#include "../core/error.hpp"
#include "../core/tensor.hpp"
#include "detail/file.hpp"
#include "detail/hash.hpp"
#include "detail/json_depth.hpp"

#if defined(__BYTE_ORDER__)
static_assert(__BYTE_ORDER__ == __ORDER_LITTLE_ENDIAN__, "safetensors: host must be little-endian");
#endif

namespace tsfm::io {

enum class DType { F64, F32, F16, BF16, I64 };

inline const char* dtype_name(DType t) {
  switch (t) {
    case DType::F64: return "F64";
    case DType::F32: return "F32";
    case DType::F16: return "F16";
    case DType::BF16: return "BF16";
    case DType::I64: return "I64";
  }
  return "?";
}

inline std::size_t dtype_size(DType t) {
  switch (t) {
    case DType::F64:
    case DType::I64: return 8;
    case DType::F32: return 4;
    case DType::F16:
    case DType::BF16: return 2;
  }
  return 0;
}

struct TensorInfo {
  DType dtype;
  std::vector<std::int64_t> shape;  // as in the file; may be rank 0 or above 4
  std::size_t begin, end;           // byte range in the data buffer
};

namespace detail {
using json = nlohmann::json;

// IEEE binary16 bits to float, exactly (subnormals, inf and NaN included).
inline float half_to_float(std::uint16_t h) {
  const std::uint32_t sign = static_cast<std::uint32_t>(h & 0x8000u) << 16;
  const std::uint32_t exp = (h >> 10) & 0x1fu, man = h & 0x3ffu;
  std::uint32_t bits = sign;
  if (exp == 0x1f) {
    bits |= 0x7f800000u | (man << 13);
  } else if (exp != 0) {
    bits |= ((exp + 112) << 23) | (man << 13);  // rebias 15 -> 127
  } else if (man != 0) {                        // man * 2^-24: normalise the mantissa
    std::uint32_t m = man, e = 113;
    for (; !(m & 0x400u); m <<= 1) --e;
    bits |= (e << 23) | ((m & 0x3ffu) << 13);
  }
  float f;
  std::memcpy(&f, &bits, 4);
  return f;
}

// bfloat16 is the top half of a float32.
inline float bf16_to_float(std::uint16_t h) {
  const std::uint32_t bits = static_cast<std::uint32_t>(h) << 16;
  float f;
  std::memcpy(&f, &bits, 4);
  return f;
}

template <class V>
V load(const std::uint8_t* p) {
  V v;
  std::memcpy(&v, p, sizeof(V));
  return v;
}

// One element of a floating-point dtype; F32, F16 and BF16 are exact in double.
inline double load_float(DType t, const std::uint8_t* p) {
  switch (t) {
    case DType::F64: return load<double>(p);
    case DType::F32: return load<float>(p);
    case DType::F16: return half_to_float(load<std::uint16_t>(p));
    case DType::BF16: return bf16_to_float(load<std::uint16_t>(p));
    case DType::I64: break;
  }
  return 0;
}

inline bool parse_dtype(const std::string& s, DType& out) {
  for (DType t : {DType::F64, DType::F32, DType::F16, DType::BF16, DType::I64})
    if (s == dtype_name(t)) return out = t, true;
  return false;
}

// A JSON value as a non-negative integer, or false.
inline bool as_u64(const json& j, std::uint64_t& out) {
  if (j.is_number_unsigned()) return out = j.get<std::uint64_t>(), true;
  if (j.is_number_integer() && j.get<std::int64_t>() >= 0)
    return out = static_cast<std::uint64_t>(j.get<std::int64_t>()), true;
  return false;
}

inline std::string describe(const json& j) {
  if (j.is_number_unsigned()) return tsfm::detail::cat("integer ", j.get<std::uint64_t>());
  if (j.is_number_integer()) return tsfm::detail::cat("integer ", j.get<std::int64_t>());
  if (j.is_number_float()) return tsfm::detail::cat("number ", j.get<double>());
  return j.type_name();
}

inline TensorInfo parse_info(const std::string& file, const std::string& name, const json& v,
                             std::size_t data_size) {
  const std::string at = file + ": tensor '" + name + "': ";
  check(v.is_object(), at, "expected an object, found ", v.type_name());
  const auto dt = v.find("dtype"), sh = v.find("shape"), off = v.find("data_offsets");
  check(dt != v.end(), at, "missing \"dtype\"");
  check(sh != v.end(), at, "missing \"shape\"");
  check(off != v.end(), at, "missing \"data_offsets\"");
  check(dt->is_string(), at, "\"dtype\" must be a string, found ", dt->type_name());
  TensorInfo info{};
  check(parse_dtype(dt->get<std::string>(), info.dtype), at, "unknown dtype '",
        dt->get<std::string>(), "' (supported: F64, F32, F16, BF16, I64)");
  check(sh->is_array(), at, "\"shape\" must be an array, found ", sh->type_name());
  const std::uint64_t max_numel = std::numeric_limits<std::int64_t>::max() / 8;
  std::uint64_t numel = 1;
  for (std::size_t i = 0; i < sh->size(); ++i) {
    const json& d = (*sh)[i];
    std::uint64_t n = 0;
    check(as_u64(d, n), at, "shape[", i, "] must be a non-negative integer, found ", describe(d));
    check(n <= max_numel && (n == 0 || numel <= max_numel / n), at, "shape product overflows");
    numel *= n;
    info.shape.push_back(static_cast<std::int64_t>(n));
  }
  check(off->is_array() && off->size() == 2, at,
        "\"data_offsets\" must be an array [begin, end], found ", describe(*off));
  std::uint64_t b = 0, e = 0;
  check(as_u64((*off)[0], b) && as_u64((*off)[1], e), at,
        "data_offsets must be non-negative integers");
  check(b <= e, at, "data_offsets begin ", b, " > end ", e);
  check(e <= data_size, at, "data_offsets end ", e, " beyond the data buffer of ", data_size,
        " bytes");
  const std::uint64_t want = numel * dtype_size(info.dtype);
  check(e - b == want, at, "byte range [", b, ", ", e, ") holds ", e - b, " bytes, shape needs ",
        numel, " x ", dtype_size(info.dtype), " = ", want);
  info.begin = static_cast<std::size_t>(b);
  info.end = static_cast<std::size_t>(e);
  return info;
}
}  // namespace detail

class SafeTensors {
 public:
  // Reads the whole file into memory (at most kMaxFile bytes), then parses it.
  static SafeTensors read(const std::string& path) {
    return parse(detail::read_file(path, kMaxFile, "safetensors file"), path);
  }

  static SafeTensors parse(std::vector<std::uint8_t> bytes, const std::string& name_for_errors) {
    const std::string& f = name_for_errors;
    SafeTensors st;
    st.name_ = f;
    check(bytes.size() >= 8, f, ": file is ", bytes.size(),
          " bytes, expected at least 8 (header length)");
    const auto n = detail::load<std::uint64_t>(bytes.data());
    check(n <= kMaxHeader, f, ": header length ", n, " exceeds the limit of ", kMaxHeader);
    check(n <= bytes.size() - 8, f, ": header length ", n, " but only ", bytes.size() - 8,
          " bytes follow the length prefix");
    st.data_begin_ = 8 + static_cast<std::size_t>(n);
    const std::size_t data_size = bytes.size() - st.data_begin_;
    check(detail::json_depth_ok(reinterpret_cast<const char*>(bytes.data()) + 8, n), f,
          ": header nests deeper than ", detail::kMaxJsonDepth, " levels");
    detail::json h;
    try {
      h = detail::json::parse(bytes.begin() + 8,
                              bytes.begin() + 8 + static_cast<std::ptrdiff_t>(n));
    } catch (const nlohmann::json::exception& e) {
      throw Error(tsfm::detail::cat(f, ": header is not valid JSON (", e.what(), ")"));
    }
    check(h.is_object(), f, ": header must be a JSON object, found ", h.type_name());
    for (const auto& [key, v] : h.items()) {
      if (key == "__metadata__") {
        check(v.is_object(), f, ": __metadata__ must be an object, found ", v.type_name());
        for (const auto& [mk, mv] : v.items()) {
          check(mv.is_string(), f, ": __metadata__['", mk, "'] must be a string, found ",
                mv.type_name());
          st.metadata_[mk] = mv.get<std::string>();
        }
      } else {
        st.infos_.emplace(key, detail::parse_info(f, key, v, data_size));
      }
    }
    for (const auto& kv : st.infos_) st.order_.push_back(kv.first);
    std::stable_sort(st.order_.begin(), st.order_.end(), [&](const auto& a, const auto& b) {
      return st.infos_.at(a).begin < st.infos_.at(b).begin;
    });
    const std::string* prev = nullptr;  // the previous non-empty range
    for (const auto& k : st.order_) {
      const TensorInfo& t = st.infos_.at(k);
      if (t.begin == t.end) continue;
      if (prev) {
        const TensorInfo& p = st.infos_.at(*prev);
        check(p.end <= t.begin, f, ": tensors '", *prev, "' [", p.begin, ", ", p.end, ") and '", k,
              "' [", t.begin, ", ", t.end, ") overlap");
      }
      prev = &k;
    }
    const auto hash = st.metadata_.find(kHashKey);
    if (hash != st.metadata_.end()) {
      h["__metadata__"].erase(kHashKey);
      if (h["__metadata__"].empty()) h.erase("__metadata__");
      const std::string want = content_hash(h.dump(), bytes.data() + st.data_begin_, data_size);
      check(hash->second == want, f, ": corrupted: its content hash is ", want, ", the header's ",
            kHashKey, " says ", hash->second, " (a torn write or damaged storage)");
      st.metadata_.erase(hash);
      st.hash_checked_ = true;
    }
    st.bytes_ = std::move(bytes);
    return st;
  }

  // The metadata key of the content hash that write_safetensors adds: a 64-bit hash (io/detail/
  // hash.hpp) of the header's JSON without this key, then the data buffer, in hexadecimal. A file
  // that has it is checked on reading; one without it (written by PyTorch) is read unchecked.
  static constexpr const char* kHashKey = "tsfm.hash64";
  static std::string content_hash(const std::string& header, const std::uint8_t* data,
                                  std::size_t n) {
    detail::Hash64 hs;
    hs.update(header.data(), header.size());
    hs.update(data, n);
    return hs.hex();
  }

  bool has(const std::string& name) const { return infos_.count(name) != 0; }
  // Tensor names in data order (by begin offset; ties by name).
  const std::vector<std::string>& keys() const { return order_; }
  // The header's metadata, without the content hash (checked on parsing, see hash_checked()).
  const std::map<std::string, std::string>& metadata() const { return metadata_; }
  // Whether the file had a content hash, which then matched (files PyTorch writes have none).
  bool hash_checked() const { return hash_checked_; }

  const TensorInfo& info(const std::string& name) const {
    const auto it = infos_.find(name);
    if (it != infos_.end()) return it->second;
    std::string avail;
    for (std::size_t i = 0; i < order_.size() && i < 6; ++i) avail += (i ? ", " : "") + order_[i];
    if (order_.size() > 6) avail += ", ...";
    throw Error(tsfm::detail::cat(name_, ": no tensor '", name, "' (", order_.size(),
                                  " available: ", avail, ")"));
  }

  // A floating-point tensor (F64, F32, F16 or BF16) converted to T. Rank 0 becomes shape (1).
  template <class T>
  Tensor<T> tensor(const std::string& name) const {
    static_assert(std::is_floating_point_v<T>, "SafeTensors::tensor: T must be float or double");
    const TensorInfo& ti = info(name);
    check(ti.dtype != DType::I64, name_, ": tensor '", name,
          "' is I64, expected a floating-point dtype (use int64s)");
    check(ti.shape.size() <= Shape::kMaxRank, name_, ": tensor '", name, "' has rank ",
          ti.shape.size(), ", expected 0 to 4");
    const Shape s = ti.shape.empty() ? Shape{1} : Shape::of(ti.shape.begin(), ti.shape.end());
    Tensor<T> t(s);
    const std::uint8_t* p = bytes_.data() + data_begin_ + ti.begin;
    const std::size_t es = dtype_size(ti.dtype);
    for (Index i = 0; i < t.numel(); ++i, p += es)
      t[i] = static_cast<T>(detail::load_float(ti.dtype, p));
    return t;
  }

  // An I64 tensor of any shape, flattened.
  std::vector<std::int64_t> int64s(const std::string& name) const {
    const TensorInfo& ti = info(name);
    check(ti.dtype == DType::I64, name_, ": tensor '", name, "' is ", dtype_name(ti.dtype),
          ", expected I64");
    std::vector<std::int64_t> v((ti.end - ti.begin) / 8);
    if (!v.empty()) std::memcpy(v.data(), bytes_.data() + data_begin_ + ti.begin, v.size() * 8);
    return v;
  }

 private:
  // Limits no file of this project's networks reaches (docs/reliability.md).
  static constexpr std::uint64_t kMaxFile = std::uint64_t(1) << 33;
  static constexpr std::uint64_t kMaxHeader = 100'000'000;
  std::string name_;
  std::vector<std::uint8_t> bytes_;  // the whole file
  std::size_t data_begin_ = 0;       // where the data buffer starts in bytes_
  std::map<std::string, TensorInfo> infos_;
  std::vector<std::string> order_;
  std::map<std::string, std::string> metadata_;
  bool hash_checked_ = false;
};

// One tensor to write: raw little-endian bytes with their dtype and shape.
struct WriteEntry {
  std::string name;
  DType dtype;
  std::vector<std::int64_t> shape;
  std::vector<std::uint8_t> bytes;

  // Tensor<float> is written as F32, Tensor<double> as F64.
  template <class T>
  static WriteEntry of(const std::string& name, const Tensor<T>& t) {
    static_assert(std::is_same_v<T, float> || std::is_same_v<T, double>,
                  "WriteEntry::of: Tensor<float> or Tensor<double>");
    WriteEntry e{name, std::is_same_v<T, float> ? DType::F32 : DType::F64, {}, {}};
    for (int i = 0; i < t.rank(); ++i) e.shape.push_back(t.dim(i));
    e.bytes.resize(static_cast<std::size_t>(t.numel()) * sizeof(T));
    if (!e.bytes.empty()) std::memcpy(e.bytes.data(), t.data(), e.bytes.size());
    return e;
  }
  // A rank-1 I64 tensor.
  static WriteEntry int64s(const std::string& name, const std::vector<std::int64_t>& v) {
    WriteEntry e{name, DType::I64, {static_cast<std::int64_t>(v.size())}, {}};
    e.bytes.resize(v.size() * 8);
    if (!v.empty()) std::memcpy(e.bytes.data(), v.data(), e.bytes.size());
    return e;
  }
};

// Writes the entries in the given order, atomically: to a temporary, then renamed (with
// `previous`: the file it replaces is kept there, the generation before). The header gets the
// content hash (SafeTensors::kHashKey) that the reader checks.
inline void write_safetensors(const std::string& path, const std::vector<WriteEntry>& entries,
                              const std::map<std::string, std::string>& metadata = {},
                              const std::string& previous = "") {
  detail::json h = detail::json::object();
  std::uint64_t offset = 0;
  for (const WriteEntry& e : entries) {
    check(e.name != "__metadata__" && !h.contains(e.name), path, ": tensor name '", e.name,
          "' is reserved or repeated");
    std::uint64_t numel = 1;
    for (std::int64_t d : e.shape) numel *= static_cast<std::uint64_t>(d);
    check(e.bytes.size() == numel * dtype_size(e.dtype), path, ": tensor '", e.name, "' has ",
          e.bytes.size(), " bytes, its shape and dtype need ", numel * dtype_size(e.dtype));
    h[e.name] = {{"dtype", dtype_name(e.dtype)},
                 {"shape", e.shape},
                 {"data_offsets", {offset, offset + e.bytes.size()}}};
    offset += e.bytes.size();
  }
  check(metadata.count(SafeTensors::kHashKey) == 0, path, ": metadata key '", SafeTensors::kHashKey,
        "' is reserved (the content hash)");
  if (!metadata.empty()) h["__metadata__"] = metadata;
  std::string header;
  try {
    // The content hash covers this header (without the hash) and the data, as the reader sees it.
    detail::Hash64 hs;
    const std::string bare = h.dump();
    hs.update(bare.data(), bare.size());
    for (const WriteEntry& e : entries) hs.update(e.bytes.data(), e.bytes.size());
    h["__metadata__"][SafeTensors::kHashKey] = hs.hex();
    header = h.dump();
  } catch (const nlohmann::json::exception& ex) {
    throw Error(tsfm::detail::cat(path, ": cannot encode header (", ex.what(), ")"));
  }
  header.resize((header.size() + 7) / 8 * 8, ' ');  // keeps the data buffer 8-byte aligned

  detail::write_file_atomic_with(
      path,
      [&](detail::AtomicFile& out) {
        const std::uint64_t n = header.size();
        out.write(&n, 8);
        out.write(header.data(), header.size());
        for (const WriteEntry& e : entries) out.write(e.bytes.data(), e.bytes.size());
      },
      previous);
}

// Every tensor of the map, in name order, as F32 (float) or F64 (double).
template <class T>
void write_safetensors(const std::string& path, const std::map<std::string, Tensor<T>>& tensors,
                       const std::map<std::string, std::string>& metadata = {}) {
  std::vector<WriteEntry> entries;
  for (const auto& [name, t] : tensors) entries.push_back(WriteEntry::of(name, t));
  write_safetensors(path, entries, metadata);
}

}  // namespace tsfm::io
