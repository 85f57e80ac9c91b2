#include "model/safetensors.hpp"

#include <fcntl.h>
#include <sys/mman.h>
#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <cstring>
#include <fstream>
#include <limits>
#include <mutex>
#include <nlohmann/json.hpp>
#include <sstream>

#include "model/error.hpp"
#include "model/fp16.hpp"

namespace afg::ref {

namespace {

struct DTypeEntry {
  DType type;
  const char* name;
  std::size_t size;
};
constexpr DTypeEntry kDTypes[] = {{DType::F64, "F64", 8}, {DType::F32, "F32", 4}, {DType::F16, "F16", 2},
                                  {DType::BF16, "BF16", 2}, {DType::I64, "I64", 8}, {DType::I32, "I32", 4},
                                  {DType::I16, "I16", 2},  {DType::I8, "I8", 1},   {DType::U8, "U8", 1},
                                  {DType::BOOL, "BOOL", 1}};

}  // namespace

std::string shape_string(const std::vector<std::int64_t>& s) {
  std::ostringstream os;
  os << '[';
  for (std::size_t i = 0; i < s.size(); ++i) os << (i ? ", " : "") << s[i];
  os << ']';
  return os.str();
}

const char* dtype_name(DType t) {
  for (const auto& e : kDTypes)
    if (e.type == t) return e.name;
  return "?";
}

std::size_t dtype_size(DType t) {
  for (const auto& e : kDTypes)
    if (e.type == t) return e.size;
  return 0;
}

std::int64_t FloatTensor::numel() const {
  std::int64_t n = 1;
  for (auto d : shape) n *= d;
  return n;
}

std::int64_t TensorInfo::numel() const {
  std::int64_t n = 1;
  for (auto d : shape) n *= d;
  return n;
}

// The bytes of the file (a read-only mapping or an owned buffer) and the widened copies of non-F32 tensors.
struct SafeTensors::Storage {
  const std::uint8_t* data = nullptr;
  std::size_t size = 0;
  void* map = nullptr;
  std::vector<std::uint8_t> owned;
  std::mutex mutex;
  std::map<std::string, std::vector<float>> widened;
  ~Storage() {
    if (map != nullptr) munmap(map, size);
  }
};

SafeTensors SafeTensors::open(const std::string& path) {
  SafeTensors st;
  st.path_ = path;
  st.storage_ = std::make_shared<Storage>();
  const int fd = ::open(path.c_str(), O_RDONLY | O_CLOEXEC);
  if (fd < 0) throw FormatError(path + ": cannot open (" + std::strerror(errno) + ")");
  struct stat sb {};
  if (fstat(fd, &sb) != 0) {
    const int err = errno;
    ::close(fd);
    throw FormatError(path + ": cannot stat (" + std::strerror(err) + ")");
  }
  const auto size = static_cast<std::size_t>(sb.st_size);
  if (size < 8) {
    ::close(fd);
    throw FormatError(path + ": file of " + std::to_string(size) +
                      " bytes is too short for a safetensors header (expected at least 8 bytes)");
  }
  void* m = mmap(nullptr, size, PROT_READ, MAP_PRIVATE, fd, 0);
  ::close(fd);
  if (m == MAP_FAILED) throw FormatError(path + ": mmap failed (" + std::strerror(errno) + ")");
  st.storage_->map = m;
  st.storage_->data = static_cast<const std::uint8_t*>(m);
  st.storage_->size = size;
  st.parse();
  return st;
}

bool SafeTensors::maps(const void* p) const {
  const auto* b = static_cast<const std::uint8_t*>(p);
  return storage_->map != nullptr && b >= storage_->data && b < storage_->data + storage_->size;
}

SafeTensors SafeTensors::from_bytes(std::vector<std::uint8_t> bytes, const std::string& label) {
  SafeTensors st;
  st.path_ = label;
  st.storage_ = std::make_shared<Storage>();
  st.storage_->owned = std::move(bytes);
  st.storage_->data = st.storage_->owned.data();
  st.storage_->size = st.storage_->owned.size();
  if (st.storage_->size < 8)
    throw FormatError(label + ": " + std::to_string(st.storage_->size) +
                      " bytes is too short for a safetensors header (expected at least 8 bytes)");
  st.parse();
  return st;
}

void SafeTensors::parse() {
  const std::uint8_t* d = storage_->data;
  const std::size_t size = storage_->size;
  std::uint64_t n = 0;
  for (int i = 7; i >= 0; --i) n = (n << 8) | d[i];
  if (n > size - 8)
    throw FormatError(path_ + ": header length " + std::to_string(n) + " at byte offset 0 exceeds the " +
                      std::to_string(size - 8) + " bytes after the length field (header longer than the file)");
  nlohmann::ordered_json header;
  try {
    header = nlohmann::ordered_json::parse(d + 8, d + 8 + n);
  } catch (const std::exception& e) {
    throw FormatError(path_ + ": header (byte offset 8, " + std::to_string(n) + " bytes) is not valid JSON: " + e.what());
  }
  if (!header.is_object()) throw FormatError(path_ + ": header at byte offset 8 is not a JSON object");
  const std::size_t data_begin = 8 + static_cast<std::size_t>(n);
  const std::size_t data_size = size - data_begin;
  for (auto it = header.begin(); it != header.end(); ++it) {
    const std::string& name = it.key();
    const auto& v = it.value();
    if (name == "__metadata__") {
      if (!v.is_object()) throw FormatError(path_ + ": __metadata__ is not an object");
      for (auto m = v.begin(); m != v.end(); ++m)
        metadata_[m.key()] = m.value().is_string() ? m.value().get<std::string>() : m.value().dump();
      continue;
    }
    const std::string where = path_ + ": tensor '" + name + "'";
    if (!v.is_object() || !v.contains("dtype") || !v.contains("shape") || !v.contains("data_offsets"))
      throw FormatError(where + ": expected an object with dtype, shape and data_offsets, got " + v.dump());
    TensorInfo t;
    t.name = name;
    if (!v["dtype"].is_string()) throw FormatError(where + ": dtype is not a string");
    const std::string dt = v["dtype"].get<std::string>();
    bool known = false;
    for (const auto& e : kDTypes)
      if (dt == e.name) {
        t.dtype = e.type;
        known = true;
      }
    if (!known) throw FormatError(where + ": unsupported dtype '" + dt + "'");
    if (!v["shape"].is_array()) throw FormatError(where + ": shape is not an array");
    std::uint64_t numel = 1;
    constexpr std::uint64_t kMax = std::numeric_limits<std::uint64_t>::max() / 16;
    for (const auto& s : v["shape"]) {
      if (!s.is_number_integer() || s.get<std::int64_t>() < 0)
        throw FormatError(where + ": shape " + v["shape"].dump() + " has a non-integer or negative dimension");
      const auto dim = static_cast<std::uint64_t>(s.get<std::int64_t>());
      if (dim != 0 && numel > kMax / dim) throw FormatError(where + ": shape " + v["shape"].dump() + " overflows");
      numel *= dim;
      t.shape.push_back(s.get<std::int64_t>());
    }
    const auto& off = v["data_offsets"];
    if (!off.is_array() || off.size() != 2 || !off[0].is_number_unsigned() || !off[1].is_number_unsigned())
      throw FormatError(where + ": data_offsets " + off.dump() + " is not a pair of non-negative integers");
    const auto b = off[0].get<std::uint64_t>();
    const auto e = off[1].get<std::uint64_t>();
    if (b > e) throw FormatError(where + ": data_offsets [" + std::to_string(b) + ", " + std::to_string(e) + "] are reversed");
    if (e > data_size)
      throw FormatError(where + ": data ends at byte offset " + std::to_string(data_begin + e) + " past the end of the file (" +
                        std::to_string(size) + " bytes)");
    const std::uint64_t expect = numel * dtype_size(t.dtype);
    if (e - b != expect)
      throw FormatError(where + ": " + dt + " " + shape_string(t.shape) + " needs " + std::to_string(expect) +
                        " bytes, data_offsets give " + std::to_string(e - b) + " (at byte offset " +
                        std::to_string(data_begin + b) + ")");
    t.begin = data_begin + static_cast<std::size_t>(b);
    t.end = data_begin + static_cast<std::size_t>(e);
    if (tensors_.count(name)) throw FormatError(where + ": listed twice");
    order_.push_back(name);
    tensors_.emplace(name, std::move(t));
  }
  // Overlap check: sort by begin, each non-empty range must start at or after the previous end.
  std::vector<const TensorInfo*> sorted;
  for (const auto& kv : tensors_)
    if (kv.second.end > kv.second.begin) sorted.push_back(&kv.second);
  std::sort(sorted.begin(), sorted.end(), [](const TensorInfo* a, const TensorInfo* b) { return a->begin < b->begin; });
  for (std::size_t i = 1; i < sorted.size(); ++i)
    if (sorted[i]->begin < sorted[i - 1]->end)
      throw FormatError(path_ + ": tensor '" + sorted[i]->name + "' (byte offset " + std::to_string(sorted[i]->begin) +
                        ") overlaps tensor '" + sorted[i - 1]->name + "' (bytes " + std::to_string(sorted[i - 1]->begin) +
                        ".." + std::to_string(sorted[i - 1]->end) + ")");
}

bool SafeTensors::contains(const std::string& name) const { return tensors_.count(name) != 0; }

const TensorInfo& SafeTensors::info(const std::string& name) const {
  auto it = tensors_.find(name);
  if (it == tensors_.end()) throw FormatError(path_ + ": tensor '" + name + "' is missing");
  return it->second;
}

const std::uint8_t* SafeTensors::bytes(const TensorInfo& t) const { return storage_->data + t.begin; }

FloatTensor SafeTensors::f32(const std::string& name) const {
  const TensorInfo& t = info(name);
  FloatTensor out;
  out.shape = t.shape;
  const std::uint8_t* p = bytes(t);
  if (t.dtype == DType::F32 && reinterpret_cast<std::uintptr_t>(p) % alignof(float) == 0) {
    out.data = reinterpret_cast<const float*>(p);
    return out;
  }
  if (t.dtype != DType::F32 && t.dtype != DType::F16 && t.dtype != DType::BF16 && t.dtype != DType::F64)
    throw FormatError(path_ + ": tensor '" + name + "' (byte offset " + std::to_string(t.begin) + ") has dtype " +
                      dtype_name(t.dtype) + ", expected F32 (or F16/BF16, widened)");
  std::lock_guard<std::mutex> lock(storage_->mutex);
  auto& buf = storage_->widened[name];
  if (buf.empty() && t.numel() > 0) {
    const auto n = static_cast<std::size_t>(t.numel());
    buf.resize(n);
    for (std::size_t i = 0; i < n; ++i) {
      switch (t.dtype) {
        case DType::F32: std::memcpy(&buf[i], p + 4 * i, 4); break;
        case DType::F64: {
          double v;
          std::memcpy(&v, p + 8 * i, 8);
          buf[i] = static_cast<float>(v);
          break;
        }
        default: {
          std::uint16_t h;
          std::memcpy(&h, p + 2 * i, 2);
          buf[i] = t.dtype == DType::F16 ? half_bits_to_float(h) : bf16_bits_to_float(h);
        }
      }
    }
  }
  out.data = buf.data();
  return out;
}

std::vector<std::int64_t> SafeTensors::i64(const std::string& name) const {
  const TensorInfo& t = info(name);
  const auto n = static_cast<std::size_t>(t.numel());
  std::vector<std::int64_t> out(n);
  const std::uint8_t* p = bytes(t);
  for (std::size_t i = 0; i < n; ++i) {
    switch (t.dtype) {
      case DType::I64: std::memcpy(&out[i], p + 8 * i, 8); break;
      case DType::I32: {
        std::int32_t v;
        std::memcpy(&v, p + 4 * i, 4);
        out[i] = v;
        break;
      }
      case DType::I16: {
        std::int16_t v;
        std::memcpy(&v, p + 2 * i, 2);
        out[i] = v;
        break;
      }
      case DType::I8: out[i] = static_cast<std::int8_t>(p[i]); break;
      case DType::U8: out[i] = p[i]; break;
      default:
        throw FormatError(path_ + ": tensor '" + name + "' (byte offset " + std::to_string(t.begin) + ") has dtype " +
                          dtype_name(t.dtype) + ", expected an integer dtype (I64)");
    }
  }
  return out;
}

void SafeTensorsWriter::add_raw(const std::string& name, DType dtype, std::vector<std::int64_t> shape, const void* data,
                                std::size_t bytes) {
  std::int64_t n = 1;
  for (auto d : shape) n *= d;
  if (static_cast<std::size_t>(n) * dtype_size(dtype) != bytes)
    throw FormatError("safetensors writer: tensor '" + name + "' " + shape_string(shape) + " needs " +
                      std::to_string(static_cast<std::size_t>(n) * dtype_size(dtype)) + " bytes, got " +
                      std::to_string(bytes));
  for (const auto& e : entries_)
    if (e.name == name) throw FormatError("safetensors writer: tensor '" + name + "' added twice");
  Entry e{name, dtype, std::move(shape), {}};
  e.data.resize(bytes);
  if (bytes) std::memcpy(e.data.data(), data, bytes);
  entries_.push_back(std::move(e));
}

void SafeTensorsWriter::add_f32(const std::string& name, std::vector<std::int64_t> shape, const float* data) {
  std::int64_t n = 1;
  for (auto d : shape) n *= d;
  add_raw(name, DType::F32, std::move(shape), data, static_cast<std::size_t>(n) * 4);
}

void SafeTensorsWriter::add_i64(const std::string& name, std::vector<std::int64_t> shape, const std::int64_t* data) {
  std::int64_t n = 1;
  for (auto d : shape) n *= d;
  add_raw(name, DType::I64, std::move(shape), data, static_cast<std::size_t>(n) * 8);
}

std::vector<std::uint8_t> SafeTensorsWriter::to_bytes() const {
  nlohmann::ordered_json h = nlohmann::ordered_json::object();
  if (!metadata_.empty()) {
    nlohmann::ordered_json m = nlohmann::ordered_json::object();
    for (const auto& kv : metadata_) m[kv.first] = kv.second;
    h["__metadata__"] = m;
  }
  std::size_t off = 0;
  for (const auto& e : entries_) {
    nlohmann::ordered_json t;
    t["dtype"] = dtype_name(e.dtype);
    t["shape"] = e.shape;
    t["data_offsets"] = {off, off + e.data.size()};
    off += e.data.size();
    h[e.name] = t;
  }
  std::string text = h.dump();
  while (text.size() % 8 != 0) text.push_back(' ');
  std::vector<std::uint8_t> out(8 + text.size() + off);
  std::uint64_t n = text.size();
  for (int i = 0; i < 8; ++i) out[i] = static_cast<std::uint8_t>((n >> (8 * i)) & 0xffu);
  std::memcpy(out.data() + 8, text.data(), text.size());
  std::size_t pos = 8 + text.size();
  for (const auto& e : entries_) {
    if (!e.data.empty()) std::memcpy(out.data() + pos, e.data.data(), e.data.size());
    pos += e.data.size();
  }
  return out;
}

void SafeTensorsWriter::write(const std::string& path) const {
  const auto bytes = to_bytes();
  std::ofstream f(path, std::ios::binary | std::ios::trunc);
  if (!f) throw FormatError(path + ": cannot open for writing");
  f.write(reinterpret_cast<const char*>(bytes.data()), static_cast<std::streamsize>(bytes.size()));
  if (!f) throw FormatError(path + ": write failed");
}

}  // namespace afg::ref
