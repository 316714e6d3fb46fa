// .npy files that hold a pickled dict of arrays: what `np.save(path, {'K': array, ...})` writes,
// and what `np.load(path, allow_pickle=True).item()` reads back. MS2's calib.npy is one. The file is
// an NPY header with dtype '|O' (Python objects) and shape (), then a pickle of that 0-d object
// array. The reader runs the pickle through the restricted unpickler of detail/unpickle.hpp, which
// rebuilds only numeric arrays and never imports or calls anything. The writer writes the bytes
// NumPy 1.24 writes with pickle protocol 3 for a dict of float64 arrays, byte for byte
// (tests/test_pickle.cpp compares them with files NumPy wrote).
#pragma once
#include <cstdint>
#include <cstring>
#include <string>
#include <utility>
#include <vector>

#include "../core/error.hpp"
#include "detail/file.hpp"
#include "detail/unpickle.hpp"
#include "npy.hpp"

namespace tsfm::io {

// The largest pickled .npy read (docs/reliability.md): a calibration dict is a few kB.
inline constexpr std::uint64_t kMaxNpyDictFile = std::uint64_t(1) << 20;

// The dict in a pickled .npy file held in memory (`name` for the messages).
inline PickledDict decode_npy_dict(const std::vector<std::uint8_t>& bytes,
                                   const std::string& name) {
  const NpyHeader h = parse_npy_header(bytes, name, NpyDtypes::kPickledObject);
  return unpickle_array_dict(bytes.data() + h.data_offset, bytes.size() - h.data_offset, name,
                             h.data_offset);
}

inline PickledDict read_npy_dict(const std::string& path) {
  return decode_npy_dict(detail::read_file(path, kMaxNpyDictFile, "pickled NPY file"), path);
}

namespace detail {

// Pickle protocol 3 as CPython's pickler writes it: every object it creates is memoised (BINPUT),
// and an object seen before is fetched from the memo (BINGET).
class PickleWriter {
 public:
  std::vector<std::uint8_t> out;

  void op(char c) { out.push_back(static_cast<std::uint8_t>(c)); }
  void u8(unsigned v) { out.push_back(static_cast<std::uint8_t>(v)); }
  void u32(std::uint32_t v) {
    for (int b = 0; b < 4; ++b) u8((v >> (8 * b)) & 0xff);
  }
  std::uint32_t put() {  // memoises the object just written; returns its memo index
    const std::uint32_t k = memo_++;
    if (k < 256) {
      op('q');
      u8(k);
    } else {
      op('r');
      u32(k);
    }
    return k;
  }
  void get(std::uint32_t k) {
    if (k < 256) {
      op('h');
      u8(k);
    } else {
      op('j');
      u32(k);
    }
  }
  void integer(std::int64_t v) {
    check(v >= -(std::int64_t(1) << 31) && v < (std::int64_t(1) << 31), "pickle writer: integer ",
          v, " does not fit 32 bits");
    if (v >= 0 && v < 256) {
      op('K');
      u8(static_cast<unsigned>(v));
    } else if (v >= 0 && v < 65536) {
      op('M');
      u8(static_cast<unsigned>(v) & 0xff);
      u8(static_cast<unsigned>(v) >> 8);
    } else {
      op('J');
      u32(static_cast<std::uint32_t>(static_cast<std::int32_t>(v)));
    }
  }
  std::uint32_t unicode(const std::string& s) {
    op('X');
    u32(static_cast<std::uint32_t>(s.size()));
    out.insert(out.end(), s.begin(), s.end());
    return put();
  }
  std::uint32_t bytes(const std::uint8_t* p, std::size_t n) {
    if (n < 256) {
      op('C');
      u8(static_cast<unsigned>(n));
    } else {
      op('B');
      u32(static_cast<std::uint32_t>(n));
    }
    out.insert(out.end(), p, p + n);
    return put();
  }
  std::uint32_t global(const char* module, const char* name) {
    op('c');
    for (const char* s : {module, name}) {
      out.insert(out.end(), s, s + std::strlen(s));
      op('\n');
    }
    return put();
  }

 private:
  std::uint32_t memo_ = 0;
};

// NumPy's pickle of a dict {key: float64 array} inside a 0-d object array (np.save's form).
class NumpyDictPickler {
 public:
  std::vector<std::uint8_t> pickle(const std::vector<std::pair<std::string, PickledArray>>& dict) {
    w_.op('\x80');
    w_.u8(3);
    reconstruct_empty();
    w_.op('(');
    w_.integer(1);
    w_.op(')');  // shape ()
    dtype("O8", '|', 63);
    w_.op('\x89');  // not Fortran order
    w_.op(']');
    w_.put();
    w_.op('}');
    w_.put();
    if (dict.size() > 1) w_.op('(');
    for (const auto& [key, a] : dict) {
      w_.unicode(key);
      array(a, key);
    }
    if (dict.size() > 1) w_.op('u');
    if (dict.size() == 1) w_.op('s');
    w_.op('a');  // the dict into the list
    w_.op('t');
    w_.put();
    w_.op('b');
    w_.op('.');
    return std::move(w_.out);
  }

 private:
  // _reconstruct(ndarray, (0,), b'b'), the empty array BUILD fills.
  void reconstruct_empty() {
    if (!have_globals_) {
      reconstruct_ = w_.global("numpy.core.multiarray", "_reconstruct");
      ndarray_ = w_.global("numpy", "ndarray");
    } else {
      w_.get(reconstruct_);
      w_.get(ndarray_);
    }
    w_.integer(0);
    w_.op('\x85');
    w_.put();
    if (!have_globals_) {
      const std::uint8_t b = 'b';
      b_ = w_.bytes(&b, 1);
    } else {
      w_.get(b_);
    }
    have_globals_ = true;
    w_.op('\x87');
    w_.put();
    w_.op('R');
    w_.put();
  }

  // dtype(spec, False, True) with its state; a dtype seen before comes from the memo.
  void dtype(const std::string& spec, char order, int flags) {
    for (const auto& [s, k] : dtypes_)
      if (s == spec) return w_.get(k);
    if (dtype_global_ == kNone)
      dtype_global_ = w_.global("numpy", "dtype");
    else
      w_.get(dtype_global_);
    w_.unicode(spec);
    w_.op('\x89');
    w_.op('\x88');
    w_.op('\x87');
    w_.put();
    w_.op('R');
    dtypes_.emplace_back(spec, w_.put());
    w_.op('(');
    w_.integer(3);
    std::uint32_t& memo = order == '<' ? little_ : pipe_;
    if (memo == kNone)
      memo = w_.unicode(std::string(1, order));
    else
      w_.get(memo);
    w_.op('N');
    w_.op('N');
    w_.op('N');
    w_.integer(-1);
    w_.integer(-1);
    w_.integer(flags);
    w_.op('t');
    w_.put();
    w_.op('b');
  }

  void array(const PickledArray& a, const std::string& key) {
    std::size_t numel = 1;
    for (auto d : a.shape) {
      check(d >= 0, "write_npy_dict: '", key, "' has a negative dimension");
      numel *= static_cast<std::size_t>(d);
    }
    check(numel == a.values.size(), "write_npy_dict: '", key, "' has ", a.values.size(),
          " values for ", numel, " elements");
    reconstruct_empty();
    w_.op('(');
    w_.integer(1);
    if (a.shape.empty()) {
      w_.op(')');
    } else {
      if (a.shape.size() > 3) w_.op('(');
      for (auto d : a.shape) w_.integer(d);
      w_.op(a.shape.size() > 3 ? 't' : static_cast<char>(0x84 + a.shape.size()));
      w_.put();
    }
    dtype("f8", '<', 0);
    w_.op('\x89');
    std::vector<std::uint8_t> data(numel * 8);
    if (numel) std::memcpy(data.data(), a.values.data(), numel * 8);
    w_.bytes(data.data(), data.size());
    w_.op('t');
    w_.put();
    w_.op('b');
  }

  static constexpr std::uint32_t kNone = 0xffffffffu;
  PickleWriter w_;
  bool have_globals_ = false;
  std::uint32_t reconstruct_ = kNone, ndarray_ = kNone, b_ = kNone, dtype_global_ = kNone;
  std::uint32_t little_ = kNone, pipe_ = kNone;
  std::vector<std::pair<std::string, std::uint32_t>> dtypes_;
};

}  // namespace detail

// Writes `dict` (float64 arrays, in the order given) as np.save writes a dict, atomically.
inline void write_npy_dict(const std::string& path,
                           const std::vector<std::pair<std::string, PickledArray>>& dict) {
  std::string header = "{'descr': '|O', 'fortran_order': False, 'shape': (), }";
  const std::size_t total = (10 + header.size() + 1 + 63) / 64 * 64;
  header.resize(total - 10 - 1, ' ');
  header += '\n';
  std::vector<std::uint8_t> out(10);
  std::memcpy(out.data(), "\x93NUMPY\x01\x00", 8);
  out[8] = static_cast<std::uint8_t>(header.size() & 0xff);
  out[9] = static_cast<std::uint8_t>(header.size() >> 8);
  out.insert(out.end(), header.begin(), header.end());
  const std::vector<std::uint8_t> p = detail::NumpyDictPickler().pickle(dict);
  out.insert(out.end(), p.begin(), p.end());
  detail::write_file_atomic(path, out.data(), out.size());
}

}  // namespace tsfm::io
