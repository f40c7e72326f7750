// safetensors: 8-byte little-endian header length, a JSON header, raw little-endian data.
// Weights: we write F32; we read F32, F16 and BF16 (converted to float). `__metadata__` holds
// strings; the model config is stored there as JSON text under the key "dice_config". The
// layout parser below also knows I32, I64 and U8, for prediction sets (docs/predictions.md).
#pragma once

#include <cstdint>
#include <map>
#include <string>
#include <string_view>
#include <vector>

namespace dice {

struct Tensor {
  std::vector<int64_t> shape;
  std::vector<float> data;  // row-major, product(shape) values
  int64_t numel() const;
};

// The metadata key of the content hash (SHA-256 hex) the writer adds to every file; the reader
// verifies it, refuses a mismatch and removes the key from `metadata`.
constexpr const char* kContentHashKey = "dice_sha256";

struct TensorFile {
  std::map<std::string, std::string> metadata;
  std::map<std::string, Tensor> tensors;  // sorted by name
  bool content_hash_verified = false;     // read: the file carried a hash and it matched
};

// Strict: rejects a short file, a header length past the end, bad JSON, unknown dtype, shape
// and byte-size mismatch, offsets out of range or overlapping, NaN/Inf values. Errors name the
// file and the tensor. read_safetensors also posts a notice() for a file without a content hash
// (one written by an older dice or another tool): it loads, unverified.
TensorFile read_safetensors(const std::string& path);
TensorFile parse_safetensors(const std::string& bytes, const std::string& source_name);
std::string serialize_safetensors(const TensorFile& file);
void write_safetensors(const TensorFile& file, const std::string& path);  // atomic

enum class DType { F32, F16, BF16, I32, I64, U8 };
const char* dtype_name(DType dtype);  // as the header spells it: "F32", …, "U8"
size_t dtype_bytes(DType dtype);
bool is_float_dtype(DType dtype);
// One little-endian element at p (any alignment): a float dtype widened exactly to float, an
// integer dtype to int64. Each throws for the other kind.
float load_float(DType dtype, const unsigned char* p);
int64_t load_integer(DType dtype, const unsigned char* p);

struct TensorLayout {
  std::string name;
  DType dtype = DType::F32;
  std::vector<int64_t> shape;
  uint64_t begin = 0, end = 0;  // byte offsets in the data buffer
  uint64_t numel() const;
};

// The header of a safetensors file, checked as strictly as read_safetensors checks it (lengths,
// JSON, dtypes, shapes against byte sizes, offsets tiling the data buffer exactly), without
// reading or converting any tensor data: what a reader of a mapped file needs first.
struct SafetensorsLayout {
  std::map<std::string, std::string> metadata;  // the content hash key included
  std::vector<TensorLayout> tensors;            // sorted by name
  uint64_t data_start = 0, buffer_bytes = 0;    // the data buffer: [data_start, +buffer_bytes)
  const TensorLayout* find(const std::string& name) const;
};
SafetensorsLayout parse_safetensors_layout(const unsigned char* bytes, uint64_t size,
                                           const std::string& source_name);
// The content hash of docs/limits.md over this layout's metadata (without kContentHashKey),
// its tensor table and `data`, the data buffer.
std::string safetensors_content_hash(const SafetensorsLayout& layout, std::string_view data);

struct TensorDescription {
  std::string name;
  std::string dtype;
  std::vector<int64_t> shape;
};
std::string content_hash(const std::map<std::string, std::string>& metadata,
                         const std::vector<TensorDescription>& table, std::string_view data);

}  // namespace dice
