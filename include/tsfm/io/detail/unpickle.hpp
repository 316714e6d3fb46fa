// A restricted unpickler for the one kind of pickle tsfm reads: what `np.save(path, d)` writes for a
// dict `d` of numeric NumPy arrays (MS2's calib.npy). Python's pickle is a program for a stack
// machine that may call any importable function; this one runs only the opcodes such a file uses
// (protocols 2 to 5), and of callables only the five NumPy (and one codec) functions that rebuild
// arrays, each emulated here, so nothing is ever imported or executed:
//   numpy.core.multiarray._reconstruct(ndarray, (0,), b'b')  an empty array, filled by BUILD
//   numpy.dtype('f8', False, True)                            a dtype, its byte order set by BUILD
//   numpy.core.multiarray.scalar(dtype, bytes)                a NumPy scalar
//   numpy.core.numeric._frombuffer(bytes, dtype, shape, order) protocol 5's in-band arrays
//   _codecs.encode(str, 'latin1')                             protocol 2's bytes
// (numpy._core.* for NumPy 2). Any other global, opcode or shape of data is refused, naming the
// file and the byte offset. Objects live in an arena addressed by index, so a hostile pickle that
// puts a list inside itself leaks nothing and loops nowhere; the arena, the stack and the memo are
// capped (kMaxObjects), far above the few hundred objects of a calibration dict.
#pragma once
#include <cstdint>
#include <cstring>
#include <map>
#include <string>
#include <utility>
#include <vector>

#include "../../core/error.hpp"

namespace tsfm::io {

// A numeric array read from a pickle, as double, in C order.
struct PickledArray {
  std::vector<std::int64_t> shape;  // empty for a scalar
  std::vector<double> values;       // numel values
};
using PickledDict = std::map<std::string, PickledArray>;

namespace detail {

// "3, 1" for the shape (3, 1).
inline std::string dims_text(const std::vector<std::int64_t>& s) {
  std::string out;
  for (std::size_t k = 0; k < s.size(); ++k) out += (k ? ", " : "") + std::to_string(s[k]);
  return out;
}

class Unpickler {
 public:
  static constexpr std::size_t kMaxObjects = std::size_t(1) << 16;

  // `data`: the pickle, which starts at byte `offset` of the file `name` (for the messages).
  Unpickler(const std::uint8_t* data, std::size_t size, const std::string& name,
            std::size_t offset = 0)
      : p_(data), n_(size), name_(name), offset_(offset) {}

  // Runs the pickle to its STOP and returns the dict it holds: either a 0-d object ndarray
  // holding a dict (np.save's form) or a bare dict.
  PickledDict run() {
    execute();
    std::uint32_t top = stack_.back();
    if (obj(top).kind == Kind::Array) {
      const Obj& a = obj(top);
      check_at(a.built, "the pickled array was never given its contents (no BUILD)");
      check_at(a.object_data,
               "the pickle holds a numeric array, expected an object array "
               "holding a dict (what np.save of a dict writes)");
      check_at(a.shape.empty() && a.items.size() == 1, "the pickled object array holds ",
               a.items.size(), " objects, expected one dict (shape ())");
      top = a.items[0];
    }
    check_at(obj(top).kind == Kind::Dict, "the pickle holds a ", kind_name(obj(top).kind),
             ", expected a dict of arrays");
    PickledDict out;
    for (const auto& [k, v] : obj(top).entries) {
      check_at(obj(k).kind == Kind::Str, "a dict key is a ", kind_name(obj(k).kind),
               ", expected a string");
      const std::string& key = obj(k).text;
      check_at(!out.count(key), "the dict key '", key, "' appears twice");
      out.emplace(key, to_array(v, key));
    }
    return out;
  }

 private:
  enum class Kind { None, Bool, Int, Float, Str, Bytes, Tuple, List, Dict, Global, Dtype, Array };
  enum class Fn { None, Reconstruct, Ndarray, Dtype, Scalar, FromBuffer, Encode };

  struct Obj {
    Kind kind = Kind::None;
    std::int64_t i = 0;                // Int, Bool
    double f = 0;                      // Float
    std::string text;                  // Str (UTF-8), Bytes; Global "module.name"
    std::vector<std::uint32_t> items;  // Tuple, List; an object array's data
    std::vector<std::pair<std::uint32_t, std::uint32_t>> entries;  // Dict
    Fn fn = Fn::None;                                              // Global
    // Dtype: kind 'f', 'i', 'u', 'b' or 'O', size in bytes, byte order '<', '>', '|' or '='.
    char dkind = 0, order = '=';
    int itemsize = 0;
    bool dtype_built = false;
    // Array: its shape, dtype (an object index), data (Bytes in text, or items), state.
    std::vector<std::int64_t> shape;
    std::uint32_t dtype = 0;
    bool fortran = false, built = false, object_data = false;
  };

  static const char* kind_name(Kind k) {
    switch (k) {
      case Kind::None: return "None";
      case Kind::Bool: return "bool";
      case Kind::Int: return "int";
      case Kind::Float: return "float";
      case Kind::Str: return "str";
      case Kind::Bytes: return "bytes";
      case Kind::Tuple: return "tuple";
      case Kind::List: return "list";
      case Kind::Dict: return "dict";
      case Kind::Global: return "global";
      case Kind::Dtype: return "dtype";
      case Kind::Array: return "ndarray";
    }
    return "?";
  }

  template <class... Args>
  [[noreturn]] void fail(const Args&... args) const {
    throw Error(
        tsfm::detail::cat(name_, ": pickle (at byte ", offset_ + op_at_, "): ", args...,
                          "; only a dict of numeric arrays, as np.save writes it, is read"));
  }
  template <class... Args>
  void check_at(bool cond, const Args&... args) const {
    if (!cond) fail(args...);
  }

  // --- reading the stream ---
  std::uint64_t uint_le(int bytes) {
    check_at(n_ - i_ >= std::size_t(bytes), "truncated: the opcode needs ", bytes,
             " more bytes, the data ends");
    std::uint64_t v = 0;
    for (int b = 0; b < bytes; ++b) v |= std::uint64_t(p_[i_ + b]) << (8 * b);
    i_ += bytes;
    return v;
  }
  std::string take(std::uint64_t len) {
    check_at(len <= n_ - i_, "truncated: a string of ", len, " bytes, ", n_ - i_, " are left");
    std::string s(reinterpret_cast<const char*>(p_ + i_), static_cast<std::size_t>(len));
    i_ += static_cast<std::size_t>(len);
    return s;
  }
  std::string line() {  // GLOBAL's newline-ended names
    std::size_t e = i_;
    while (e < n_ && p_[e] != '\n') ++e;
    check_at(e < n_, "truncated: a name without its newline");
    check_at(e - i_ <= 256, "a global's name is longer than 256 bytes");
    std::string s(reinterpret_cast<const char*>(p_ + i_), e - i_);
    i_ = e + 1;
    return s;
  }

  // --- the object arena, the stack, the marks, the memo ---
  Obj& obj(std::uint32_t id) { return arena_[id]; }
  const Obj& obj(std::uint32_t id) const { return arena_[id]; }
  std::uint32_t make(Obj o) {
    check_at(arena_.size() < kMaxObjects, "more than ", kMaxObjects, " objects");
    arena_.push_back(std::move(o));
    return static_cast<std::uint32_t>(arena_.size() - 1);
  }
  void push(std::uint32_t id) {
    check_at(stack_.size() < kMaxObjects, "the stack holds more than ", kMaxObjects, " objects");
    stack_.push_back(id);
  }
  std::uint32_t pop() {
    check_at(stack_.size() > floor(), "the stack is empty");
    const std::uint32_t id = stack_.back();
    stack_.pop_back();
    return id;
  }
  std::uint32_t top() const {
    check_at(stack_.size() > floor(), "the stack is empty");
    return stack_.back();
  }
  std::size_t floor() const { return marks_.empty() ? 0 : marks_.back(); }
  std::vector<std::uint32_t> pop_mark() {  // the objects above the last MARK
    check_at(!marks_.empty(), "no MARK to pop to");
    const std::size_t m = marks_.back();
    marks_.pop_back();
    std::vector<std::uint32_t> items(stack_.begin() + static_cast<std::ptrdiff_t>(m), stack_.end());
    stack_.resize(m);
    return items;
  }
  void memo_put(std::uint64_t key) {
    const std::uint32_t id = top();
    check_at(key < kMaxObjects, "memo index ", key, " is above ", kMaxObjects);
    if (memo_.size() <= key) memo_.resize(static_cast<std::size_t>(key) + 1, kNone);
    memo_[static_cast<std::size_t>(key)] = id;
  }
  void memo_get(std::uint64_t key) {
    check_at(key < memo_.size() && memo_[static_cast<std::size_t>(key)] != kNone, "memo index ",
             key, " was never stored");
    push(memo_[static_cast<std::size_t>(key)]);
  }
  static constexpr std::uint32_t kNone = 0xffffffffu;

  static Obj of(Kind k) {
    Obj o;
    o.kind = k;
    return o;
  }
  std::uint32_t make_str(Kind k, std::string s) {
    Obj o;
    o.kind = k;
    o.text = std::move(s);
    return make(std::move(o));
  }
  std::uint32_t make_int(Kind k, std::int64_t v) {
    Obj o;
    o.kind = k;
    o.i = v;
    return make(std::move(o));
  }

  void execute() {
    bool stopped = false;
    while (!stopped) {
      op_at_ = i_;
      check_at(i_ < n_, "truncated: the data ends before STOP");
      const std::uint8_t op = p_[i_++];
      switch (op) {
        case 0x80: {  // PROTO
          const auto v = uint_le(1);
          check_at(v >= 2 && v <= 5, "pickle protocol ", v, " is not supported (expected 2 to 5)");
          break;
        }
        case 0x95: uint_le(8); break;  // FRAME: a length hint; the opcodes follow in line
        case '.': stopped = true; break;
        case '(':
          check_at(marks_.size() < kMaxObjects, "more than ", kMaxObjects, " open MARKs");
          marks_.push_back(stack_.size());
          break;
        case '0': pop(); break;       // POP
        case '1': pop_mark(); break;  // POP_MARK
        case 'N': push(make(of(Kind::None))); break;
        case 0x88: push(make_int(Kind::Bool, 1)); break;
        case 0x89: push(make_int(Kind::Bool, 0)); break;
        case 'K': push(make_int(Kind::Int, static_cast<std::int64_t>(uint_le(1)))); break;
        case 'M': push(make_int(Kind::Int, static_cast<std::int64_t>(uint_le(2)))); break;
        case 'J': {
          const auto v = static_cast<std::uint32_t>(uint_le(4));
          push(make_int(Kind::Int, static_cast<std::int32_t>(v)));
          break;
        }
        case 0x8a: {  // LONG1: a little-endian two's-complement integer of n bytes
          const auto len = uint_le(1);
          check_at(len <= 8, "an integer of ", len, " bytes (at most 8 are read)");
          std::uint64_t v = len ? uint_le(static_cast<int>(len)) : 0;
          if (len && len < 8 && (v >> (8 * len - 1)) & 1) v |= ~std::uint64_t(0) << (8 * len);
          push(make_int(Kind::Int, static_cast<std::int64_t>(v)));
          break;
        }
        case 'G': {  // BINFLOAT: big-endian IEEE double
          check_at(n_ - i_ >= 8, "truncated: BINFLOAT needs 8 bytes");
          std::uint64_t bits = 0;
          for (int b = 0; b < 8; ++b) bits = (bits << 8) | p_[i_ + b];
          i_ += 8;
          Obj o;
          o.kind = Kind::Float;
          std::memcpy(&o.f, &bits, 8);
          push(make(std::move(o)));
          break;
        }
        case 0x8c: push(make_str(Kind::Str, take(uint_le(1)))); break;    // SHORT_BINUNICODE
        case 'X': push(make_str(Kind::Str, take(uint_le(4)))); break;     // BINUNICODE
        case 0x8d: push(make_str(Kind::Str, take(uint_le(8)))); break;    // BINUNICODE8
        case 'C': push(make_str(Kind::Bytes, take(uint_le(1)))); break;   // SHORT_BINBYTES
        case 'B': push(make_str(Kind::Bytes, take(uint_le(4)))); break;   // BINBYTES
        case 0x8e: push(make_str(Kind::Bytes, take(uint_le(8)))); break;  // BINBYTES8
        case 0x96: push(make_str(Kind::Bytes, take(uint_le(8)))); break;  // BYTEARRAY8
        case 'U': push(make_str(Kind::Bytes, take(uint_le(1)))); break;   // SHORT_BINSTRING
        case 'T': push(make_str(Kind::Bytes, take(uint_le(4)))); break;   // BINSTRING
        case ')': push(make(of(Kind::Tuple))); break;
        case 0x85:
        case 0x86:
        case 0x87: {  // TUPLE1, TUPLE2, TUPLE3
          Obj t;
          t.kind = Kind::Tuple;
          t.items.resize(op - 0x84u);
          for (std::size_t k = t.items.size(); k-- > 0;) t.items[k] = pop();
          push(make(std::move(t)));
          break;
        }
        case 't': {
          Obj t;
          t.kind = Kind::Tuple;
          t.items = pop_mark();
          push(make(std::move(t)));
          break;
        }
        case ']': push(make(of(Kind::List))); break;
        case 'l': {
          Obj t;
          t.kind = Kind::List;
          t.items = pop_mark();
          push(make(std::move(t)));
          break;
        }
        case 'a': {  // APPEND
          const std::uint32_t v = pop();
          append(top(), {v});
          break;
        }
        case 'e': {  // APPENDS
          const auto items = pop_mark();
          append(top(), items);
          break;
        }
        case '}': push(make(of(Kind::Dict))); break;
        case 'd': {
          const auto items = pop_mark();
          const std::uint32_t d = make(of(Kind::Dict));
          set_items(d, items);
          push(d);
          break;
        }
        case 's': {  // SETITEM
          const std::uint32_t v = pop(), k = pop();
          set_items(top(), {k, v});
          break;
        }
        case 'u': {  // SETITEMS
          const auto items = pop_mark();
          set_items(top(), items);
          break;
        }
        case 'q': memo_put(uint_le(1)); break;     // BINPUT
        case 'r': memo_put(uint_le(4)); break;     // LONG_BINPUT
        case 0x94: memo_put(memo_.size()); break;  // MEMOIZE
        case 'h': memo_get(uint_le(1)); break;     // BINGET
        case 'j': memo_get(uint_le(4)); break;     // LONG_BINGET
        case 'c': {                                // GLOBAL
          std::string module = line();
          std::string qual = line();
          push(global(module, qual));
          break;
        }
        case 0x93: {  // STACK_GLOBAL
          const std::uint32_t q = pop(), m = pop();
          check_at(obj(m).kind == Kind::Str && obj(q).kind == Kind::Str,
                   "STACK_GLOBAL needs two strings");
          std::string module = obj(m).text, qual = obj(q).text;
          push(global(module, qual));
          break;
        }
        case 'R': {  // REDUCE
          const std::uint32_t args = pop(), fn = pop();
          push(reduce(fn, args));
          break;
        }
        case 'b': {  // BUILD
          const std::uint32_t state = pop();
          build(top(), state);
          break;
        }
        default: fail("opcode 0x", hex(op), " is not allowed");
      }
    }
    check_at(marks_.empty(), "a MARK is left open at STOP");
    check_at(stack_.size() == 1, "the stack holds ", stack_.size(),
             " objects at STOP, expected one");
    check_at(i_ == n_, n_ - i_, " bytes follow STOP");
  }

  static std::string hex(unsigned v) {
    const char* d = "0123456789abcdef";
    return {d[(v >> 4) & 15], d[v & 15]};
  }

  void append(std::uint32_t list, const std::vector<std::uint32_t>& items) {
    check_at(obj(list).kind == Kind::List, "APPEND to a ", kind_name(obj(list).kind),
             ", expected a list");
    check_at(obj(list).items.size() + items.size() <= kMaxObjects, "a list of more than ",
             kMaxObjects, " items");
    for (auto v : items) obj(list).items.push_back(v);
  }
  void set_items(std::uint32_t dict, const std::vector<std::uint32_t>& items) {
    check_at(obj(dict).kind == Kind::Dict, "SETITEM on a ", kind_name(obj(dict).kind),
             ", expected a dict");
    check_at(items.size() % 2 == 0, "SETITEMS with an odd number of objects");
    check_at(obj(dict).entries.size() + items.size() / 2 <= kMaxObjects, "a dict of more than ",
             kMaxObjects, " items");
    for (std::size_t k = 0; k < items.size(); k += 2)
      obj(dict).entries.emplace_back(items[k], items[k + 1]);
  }

  std::uint32_t global(const std::string& module, const std::string& qual) {
    const bool core = module == "numpy.core.multiarray" || module == "numpy._core.multiarray";
    const bool numeric = module == "numpy.core.numeric" || module == "numpy._core.numeric";
    Fn fn = Fn::None;
    if (core && qual == "_reconstruct") fn = Fn::Reconstruct;
    if (core && qual == "scalar") fn = Fn::Scalar;
    if (numeric && qual == "_frombuffer") fn = Fn::FromBuffer;
    if (module == "numpy" && qual == "ndarray") fn = Fn::Ndarray;
    if (module == "numpy" && qual == "dtype") fn = Fn::Dtype;
    if (module == "_codecs" && qual == "encode") fn = Fn::Encode;
    check_at(fn != Fn::None, "the global '", module, ".", qual,
             "' is not allowed (nothing is imported or run)");
    Obj o;
    o.kind = Kind::Global;
    o.fn = fn;
    o.text = module + "." + qual;
    return make(std::move(o));
  }

  const Obj& arg(const Obj& args, std::size_t k, Kind want, const char* fn) const {
    const Obj& a = obj(args.items[k]);
    check_at(a.kind == want, fn, "'s argument ", k + 1, " is a ", kind_name(a.kind),
             ", expected a ", kind_name(want));
    return a;
  }

  std::uint32_t reduce(std::uint32_t fn_id, std::uint32_t args_id) {
    const Obj& f = obj(fn_id);
    check_at(f.kind == Kind::Global, "REDUCE calls a ", kind_name(f.kind), ", not a global");
    const Obj& args = obj(args_id);
    check_at(args.kind == Kind::Tuple, "REDUCE's arguments are a ", kind_name(args.kind),
             ", expected a tuple");
    const std::size_t n = args.items.size();
    const std::string& name = f.text;
    switch (f.fn) {
      case Fn::Reconstruct: {  // (ndarray, (0,), b'b')
        check_at(n == 3, name, " takes 3 arguments, got ", n);
        check_at(arg(args, 0, Kind::Global, "_reconstruct").fn == Fn::Ndarray,
                 "_reconstruct builds a '", obj(args.items[0]).text, "', expected numpy.ndarray");
        arg(args, 1, Kind::Tuple, "_reconstruct");
        arg(args, 2, Kind::Bytes, "_reconstruct");
        Obj a;
        a.kind = Kind::Array;
        return make(std::move(a));
      }
      case Fn::Dtype: {  // ('f8', False, True)
        check_at(n >= 1 && n <= 3, name, " takes 1 to 3 arguments, got ", n);
        const std::string spec = arg(args, 0, Kind::Str, "dtype").text;
        Obj d;
        d.kind = Kind::Dtype;
        parse_dtype(spec, d);
        return make(std::move(d));
      }
      case Fn::Scalar: {  // (dtype, bytes)
        check_at(n == 2, name, " takes 2 arguments, got ", n);
        arg(args, 0, Kind::Dtype, "scalar");
        const std::uint32_t dt = args.items[0];
        const std::string& data = arg(args, 1, Kind::Bytes, "scalar").text;
        Obj a;
        a.kind = Kind::Array;
        a.dtype = dt;
        a.text = data;
        a.built = true;
        check_numeric(a, "a scalar");
        return make(std::move(a));
      }
      case Fn::FromBuffer: {  // (bytes, dtype, shape, order)
        check_at(n == 4, name, " takes 4 arguments, got ", n);
        const std::string data = arg(args, 0, Kind::Bytes, "_frombuffer").text;
        arg(args, 1, Kind::Dtype, "_frombuffer");
        const std::uint32_t dt = args.items[1];
        const Obj& shape = arg(args, 2, Kind::Tuple, "_frombuffer");
        const std::string order = arg(args, 3, Kind::Str, "_frombuffer").text;
        check_at(order == "C" || order == "F", "_frombuffer's order is '", order,
                 "', expected 'C' or 'F'");
        Obj a;
        a.kind = Kind::Array;
        a.dtype = dt;
        a.shape = shape_of(shape);
        a.fortran = order == "F";
        a.text = data;
        a.built = true;
        check_numeric(a, "_frombuffer's array");
        return make(std::move(a));
      }
      case Fn::Encode: {  // (str, 'latin1'): protocol 2's bytes
        check_at(n == 2, name, " takes 2 arguments, got ", n);
        const std::string& s = arg(args, 0, Kind::Str, "encode").text;
        const std::string& enc = arg(args, 1, Kind::Str, "encode").text;
        check_at(enc == "latin1" || enc == "latin-1", "encode with '", enc, "', expected 'latin1'");
        return make_str(Kind::Bytes, latin1(s));
      }
      case Fn::Ndarray:
      case Fn::None: break;
    }
    fail("'", name, "' cannot be called");
  }

  // UTF-8 text of code points below 256, as those bytes.
  std::string latin1(const std::string& s) const {
    std::string out;
    for (std::size_t k = 0; k < s.size(); ++k) {
      const auto c = static_cast<unsigned char>(s[k]);
      if (c < 0x80) {
        out += static_cast<char>(c);
      } else {
        check_at((c == 0xc2 || c == 0xc3) && k + 1 < s.size() &&
                     (static_cast<unsigned char>(s[k + 1]) & 0xc0) == 0x80,
                 "encode('latin1') of text with a character above U+00FF");
        out += static_cast<char>(((c & 0x03) << 6) | (static_cast<unsigned char>(s[++k]) & 0x3f));
      }
    }
    return out;
  }

  void parse_dtype(const std::string& spec, Obj& d) const {
    std::size_t k = 0;
    if (k < spec.size() && (spec[k] == '<' || spec[k] == '>' || spec[k] == '|' || spec[k] == '='))
      d.order = spec[k++];
    check_at(k < spec.size(), "dtype '", spec, "' has no type");
    d.dkind = spec[k++];
    int size = 0;
    for (; k < spec.size(); ++k) {
      check_at(spec[k] >= '0' && spec[k] <= '9' && size < 100, "dtype '", spec,
               "' is not a simple type");
      size = size * 10 + (spec[k] - '0');
    }
    d.itemsize = size;
    const bool ok = (d.dkind == 'f' && (size == 4 || size == 8)) ||
                    ((d.dkind == 'i' || d.dkind == 'u') &&
                     (size == 1 || size == 2 || size == 4 || size == 8)) ||
                    (d.dkind == 'b' && size == 1) || (d.dkind == 'O' && size == 8);
    check_at(ok, "dtype '", spec,
             "' is not supported (float32/64, integers, bool, or object for the outer array)");
  }

  std::vector<std::int64_t> shape_of(const Obj& t) const {
    check_at(t.items.size() <= 8, "an array of rank ", t.items.size(), " (at most 8)");
    std::vector<std::int64_t> s;
    for (auto id : t.items) {
      check_at(obj(id).kind == Kind::Int && obj(id).i >= 0,
               "a shape entry is not a non-negative integer");
      s.push_back(obj(id).i);
    }
    return s;
  }

  // The element count of the shape, refusing more elements than the data could hold.
  std::uint64_t numel(const std::vector<std::int64_t>& shape, std::uint64_t limit) const {
    std::uint64_t n = 1;
    for (auto d : shape) {
      const auto u = static_cast<std::uint64_t>(d);
      check_at(u == 0 || n <= limit / u, "the array's shape has more elements than its data");
      n *= u;
    }
    return n;
  }

  void check_numeric(const Obj& a, const char* what) const {
    const Obj& dt = obj(a.dtype);
    check_at(dt.dkind != 'O', what, " of objects");
    check_at(dt.order != '>' || dt.itemsize == 1, what, " is big-endian, expected little-endian");
    const std::uint64_t n = numel(a.shape, a.text.size());
    check_at(n * std::uint64_t(dt.itemsize) == a.text.size(), what, " of shape (",
             dims_text(a.shape), ") and ", dt.itemsize, "-byte items needs ",
             n * std::uint64_t(dt.itemsize), " bytes, its data has ", a.text.size());
  }

  void build(std::uint32_t target, std::uint32_t state_id) {
    const Obj& state = obj(state_id);
    check_at(state.kind == Kind::Tuple, "BUILD's state is a ", kind_name(state.kind),
             ", expected a tuple");
    const std::vector<std::uint32_t> st = state.items;
    Obj& t = obj(target);
    if (t.kind == Kind::Dtype) {
      // (version, byte order, subarray, names, fields, elsize, alignment, flags[, metadata])
      check_at(!t.dtype_built, "a dtype is built twice");
      check_at(st.size() >= 8 && st.size() <= 9, "a dtype's state has ", st.size(),
               " items, expected 8 or 9");
      const Obj& order = obj(st[1]);
      check_at(order.kind == Kind::Str && order.text.size() == 1 &&
                   std::strchr("<>|=", order.text[0]) != nullptr,
               "a dtype's byte order is not one of < > | =");
      for (int k = 2; k <= 4; ++k)
        check_at(obj(st[k]).kind == Kind::None, "a structured or sub-array dtype");
      Obj& d = obj(target);
      d.order = order.text[0];
      d.dtype_built = true;
      return;
    }
    check_at(t.kind == Kind::Array, "BUILD on a ", kind_name(t.kind),
             ", expected an ndarray or a dtype");
    check_at(!t.built, "an array is built twice");
    // (version, shape, dtype, is_fortran, data)
    check_at(st.size() == 5, "an array's state has ", st.size(), " items, expected 5");
    check_at(obj(st[0]).kind == Kind::Int, "an array's state version is not an integer");
    check_at(obj(st[1]).kind == Kind::Tuple, "an array's shape is not a tuple");
    check_at(obj(st[2]).kind == Kind::Dtype, "an array's dtype is a ", kind_name(obj(st[2]).kind));
    check_at(obj(st[3]).kind == Kind::Bool, "an array's is_fortran is not a bool");
    std::vector<std::int64_t> shape = shape_of(obj(st[1]));
    const Obj& dt = obj(st[2]);
    const Obj& data = obj(st[4]);
    Obj& a = obj(target);
    a.shape = std::move(shape);
    a.dtype = st[2];
    a.fortran = obj(st[3]).i != 0;
    if (dt.dkind == 'O') {
      check_at(data.kind == Kind::List, "an object array's data is a ", kind_name(data.kind),
               ", expected a list");
      check_at(numel(a.shape, data.items.size()) == data.items.size(), "an object array of shape (",
               dims_text(a.shape), ") holds ", data.items.size(), " objects");
      a.object_data = true;
      a.items = data.items;
    } else {
      check_at(data.kind == Kind::Bytes, "a numeric array's data is a ", kind_name(data.kind),
               ", expected bytes");
      a.text = data.text;
      check_numeric(a, "an array");
    }
    a.built = true;
  }

  PickledArray to_array(std::uint32_t id, const std::string& key) const {
    const Obj& v = obj(id);
    PickledArray out;
    if (v.kind == Kind::Float || v.kind == Kind::Int || v.kind == Kind::Bool) {
      out.values.push_back(v.kind == Kind::Float ? v.f : static_cast<double>(v.i));
      return out;
    }
    check_at(v.kind == Kind::Array, "the value of '", key, "' is a ", kind_name(v.kind),
             ", expected a numeric array");
    check_at(v.built && !v.object_data, "the value of '", key,
             "' is not a numeric array with its data");
    const Obj& dt = obj(v.dtype);
    out.shape = v.shape;
    const std::size_t n = v.text.size() / static_cast<std::size_t>(dt.itemsize);
    std::vector<double> flat(n);
    const auto* b = reinterpret_cast<const unsigned char*>(v.text.data());
    for (std::size_t k = 0; k < n; ++k) flat[k] = element(b + k * dt.itemsize, dt);
    out.values = v.fortran ? c_order(flat, v.shape) : std::move(flat);
    return out;
  }

  static double element(const unsigned char* p, const Obj& dt) {
    std::uint64_t u = 0;
    for (int b = 0; b < dt.itemsize; ++b) u |= std::uint64_t(p[b]) << (8 * b);
    if (dt.dkind == 'f') {
      if (dt.itemsize == 8) {
        double d;
        std::memcpy(&d, &u, 8);
        return d;
      }
      const auto u32 = static_cast<std::uint32_t>(u);
      float f;
      std::memcpy(&f, &u32, 4);
      return f;
    }
    if (dt.dkind == 'i' && dt.itemsize < 8 && (u >> (8 * dt.itemsize - 1)) & 1)
      u |= ~std::uint64_t(0) << (8 * dt.itemsize);
    if (dt.dkind == 'i') return static_cast<double>(static_cast<std::int64_t>(u));
    return static_cast<double>(u);
  }

  // Column-major values of `shape` in row-major order.
  static std::vector<double> c_order(const std::vector<double>& f,
                                     const std::vector<std::int64_t>& shape) {
    std::vector<double> out(f.size());
    const std::size_t r = shape.size();
    std::vector<std::int64_t> idx(r, 0);
    for (std::size_t k = 0; k < f.size(); ++k) {  // k: C-order position; idx: its index
      std::int64_t fpos = 0, stride = 1;
      for (std::size_t d = 0; d < r; ++d) {
        fpos += idx[d] * stride;
        stride *= shape[d];
      }
      out[k] = f[static_cast<std::size_t>(fpos)];
      for (std::size_t d = r; d-- > 0;) {
        if (++idx[d] < shape[d]) break;
        idx[d] = 0;
      }
    }
    return out;
  }

  const std::uint8_t* p_;
  std::size_t n_;
  const std::string& name_;
  std::size_t offset_ = 0;
  std::size_t i_ = 0, op_at_ = 0;
  std::vector<Obj> arena_;
  std::vector<std::uint32_t> stack_, memo_;
  std::vector<std::size_t> marks_;
};

}  // namespace detail

// The dict of arrays in the pickle `data`, which starts at byte `offset` of the file `name`.
inline PickledDict unpickle_array_dict(const std::uint8_t* data, std::size_t size,
                                       const std::string& name, std::size_t offset = 0) {
  return detail::Unpickler(data, size, name, offset).run();
}

}  // namespace tsfm::io
