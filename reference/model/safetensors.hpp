// safetensors files: a memory-mapped, validating reader and a small writer.
//
// Layout (https://github.com/huggingface/safetensors): u64 little-endian header length n, n bytes of JSON
//   { "name": {"dtype": "F32", "shape": [d0, d1, ...], "data_offsets": [begin, end]}, ..., "__metadata__": {str: str} }
// then the data buffer; offsets are relative to byte 8 + n. Invariants checked on open, each failure a FormatError naming the
// file, the tensor and the byte offset: n fits in the file; JSON parses; every dtype is known; every shape is non-negative;
// end - begin == prod(shape) * itemsize (no overflow); [begin, end) lies inside the data buffer; no two tensors overlap.
// F32 tensors are views into the mapping (no copy); F16 / BF16 are widened to F32 once (kept alive by the file object).
#pragma once

#include <cstddef>
#include <cstdint>
#include <map>
#include <memory>
#include <string>
#include <vector>

namespace afg::ref {

enum class DType { F64, F32, F16, BF16, I64, I32, I16, I8, U8, BOOL };

const char* dtype_name(DType t);
std::size_t dtype_size(DType t);
/// "[2, 3, 4]": a tensor's shape in messages.
std::string shape_string(const std::vector<std::int64_t>& shape);

// A read-only float tensor: data points into a mapping or into storage owned by the SafeTensors object.
struct FloatTensor {
  const float* data = nullptr;
  std::vector<std::int64_t> shape;
  std::int64_t numel() const;
};

struct TensorInfo {
  std::string name;
  DType dtype = DType::F32;
  std::vector<std::int64_t> shape;
  std::size_t begin = 0;  // absolute byte offset in the file
  std::size_t end = 0;    // absolute byte offset one past the last byte
  std::int64_t numel() const;
};

class SafeTensors {
 public:
  // Maps `path` read-only and validates the header (throws FormatError).
  static SafeTensors open(const std::string& path);
  // Validates an in-memory image of a file (tests, generated files); `label` stands for the file name in errors.
  static SafeTensors from_bytes(std::vector<std::uint8_t> bytes, const std::string& label = "<memory>");

  const std::string& path() const { return path_; }
  bool contains(const std::string& name) const;
  const TensorInfo& info(const std::string& name) const;       // throws FormatError if absent
  const std::vector<std::string>& names() const { return order_; }  // file order
  const std::map<std::string, std::string>& metadata() const { return metadata_; }

  // F32 view (zero-copy when the data are F32 and 4-byte aligned), F16/BF16/F64 widened once. Throws for integer dtypes.
  FloatTensor f32(const std::string& name) const;
  // Integer tensor (I64 / I32 / I16 / I8 / U8) as int64.
  std::vector<std::int64_t> i64(const std::string& name) const;
  // Raw bytes of a tensor (inside the mapping).
  const std::uint8_t* bytes(const TensorInfo& t) const;
  // Whether p lies in the file's read-only mapping (not a widened copy, not an in-memory image).
  bool maps(const void* p) const;

 private:
  struct Storage;
  void parse();
  std::shared_ptr<Storage> storage_;
  std::string path_;
  std::map<std::string, TensorInfo> tensors_;
  std::vector<std::string> order_;
  std::map<std::string, std::string> metadata_;
};

// Writes tensors in insertion order; the header is padded with spaces to a multiple of 8 bytes.
class SafeTensorsWriter {
 public:
  void add_f32(const std::string& name, std::vector<std::int64_t> shape, const float* data);
  void add_i64(const std::string& name, std::vector<std::int64_t> shape, const std::int64_t* data);
  void add_raw(const std::string& name, DType dtype, std::vector<std::int64_t> shape, const void* data, std::size_t bytes);
  void set_metadata(const std::string& key, const std::string& value) { metadata_[key] = value; }
  std::vector<std::uint8_t> to_bytes() const;
  void write(const std::string& path) const;  // throws FormatError on I/O failure
  std::size_t size() const { return entries_.size(); }

 private:
  struct Entry {
    std::string name;
    DType dtype;
    std::vector<std::int64_t> shape;
    std::vector<std::uint8_t> data;
  };
  std::vector<Entry> entries_;
  std::map<std::string, std::string> metadata_;
};

}  // namespace afg::ref
