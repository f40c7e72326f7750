// safetensors: 8-byte little-endian header length, a JSON header, raw little-endian data.
// We write F32; we read F32, F16 and BF16 (converted to float). `__metadata__` holds strings;
// the model config is stored there as JSON text under the key "dice_config".
#pragma once

#include <cstdint>
#include <map>
#include <string>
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

}  // namespace dice
