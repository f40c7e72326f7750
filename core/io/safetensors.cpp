#include "core/io/safetensors.h"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <limits>
#include <nlohmann/json.hpp>
#include <set>

#include "core/base/common.h"
#include "core/io/json_strict.h"

namespace dice {

namespace {

using nlohmann::json;

// The reference implementation refuses headers above 100 MB; a larger length is a corrupt or
// hostile file, and accepting it would let one bad integer allocate gigabytes.
constexpr uint64_t kMaxHeaderBytes = 100'000'000;

using TensorEntry = TensorLayout;

// Explicit little-endian assembly so the reader is correct on any host byte order and never
// performs an unaligned load.
uint64_t load_u64_le(const unsigned char* p) {
  uint64_t v = 0;
  for (int i = 7; i >= 0; --i) v = (v << 8) | p[i];
  return v;
}

uint32_t load_u32_le(const unsigned char* p) {
  return uint32_t(p[0]) | uint32_t(p[1]) << 8 | uint32_t(p[2]) << 16 | uint32_t(p[3]) << 24;
}

uint16_t load_u16_le(const unsigned char* p) { return uint16_t(p[0] | p[1] << 8); }

void store_u64_le(std::string& out, uint64_t v) {
  for (int i = 0; i < 8; ++i) out.push_back(static_cast<char>((v >> (8 * i)) & 0xFF));
}

void store_u32_le(char* p, uint32_t v) {
  for (int i = 0; i < 4; ++i) p[i] = static_cast<char>((v >> (8 * i)) & 0xFF);
}

float float_from_bits(uint32_t bits) {
  float f;
  std::memcpy(&f, &bits, sizeof f);
  return f;
}

uint32_t bits_from_float(float f) {
  uint32_t bits;
  std::memcpy(&bits, &f, sizeof bits);
  return bits;
}

// IEEE binary16 → binary32, exact for every input (each half value is representable as float).
float half_to_float(uint16_t h) {
  const uint32_t sign = uint32_t(h & 0x8000u) << 16;
  const uint32_t exponent = (h >> 10) & 0x1Fu;
  uint32_t mantissa = h & 0x3FFu;
  if (exponent == 0x1F) return float_from_bits(sign | 0x7F800000u | (mantissa << 13));
  if (exponent != 0) return float_from_bits(sign | ((exponent + 112) << 23) | (mantissa << 13));
  if (mantissa == 0) return float_from_bits(sign);
  // Subnormal half: shift the mantissa up until its leading one reaches the implicit bit; every
  // shift lowers the float exponent by one from that of the smallest normal half (2^-14).
  int32_t float_exponent = 113;
  while ((mantissa & 0x400u) == 0) {
    mantissa <<= 1;
    --float_exponent;
  }
  mantissa &= 0x3FFu;
  return float_from_bits(sign | (uint32_t(float_exponent) << 23) | (mantissa << 13));
}

float bf16_to_float(uint16_t b) { return float_from_bits(uint32_t(b) << 16); }

constexpr uint64_t kMaxSafetensorsBytes = uint64_t(4) << 30;

}  // namespace

// SHA-256 over the metadata (but the hash itself) in key order, the tensor table in name order
// and the data buffer; each string NUL-terminated so no two layouts hash the same bytes.
std::string content_hash(const std::map<std::string, std::string>& metadata,
                         const std::vector<TensorDescription>& table, std::string_view data) {
  Sha256 hash;
  const auto add = [&hash](const std::string& text) { hash.update(text.c_str(), text.size() + 1); };
  add("dice-content-hash-v1");
  for (const auto& entry : metadata) {
    if (entry.first == kContentHashKey) continue;
    add(entry.first);
    add(entry.second);
  }
  add("tensors");
  for (const TensorDescription& t : table) {
    add(t.name);
    add(t.dtype);
    std::string dims;
    for (int64_t d : t.shape) dims += std::to_string(d) + ",";
    add(dims);
  }
  add("data");
  hash.update(data.data(), data.size());
  return hash.hex_digest();
}

namespace {

class HeaderReader {
 public:
  HeaderReader(const std::string& source, uint64_t buffer_bytes)
      : source_(source), buffer_bytes_(buffer_bytes) {}

  [[noreturn]] void error(const std::string& what) const { fail(source_ + ": " + what); }
  [[noreturn]] void tensor_error(const std::string& name, const std::string& what) const {
    error("tensor '" + name + "': " + what);
  }

  TensorEntry entry(const std::string& name, const json& value) const {
    if (!value.is_object()) tensor_error(name, "entry must be an object");
    TensorEntry e;
    e.name = name;
    e.dtype = dtype(name, field(name, value, "dtype"));
    e.shape = shape(name, field(name, value, "shape"));
    offsets(name, field(name, value, "data_offsets"), e);
    check_size(e);
    return e;
  }

 private:
  const json& field(const std::string& name, const json& value, const char* key) const {
    const auto it = value.find(key);
    if (it == value.end()) tensor_error(name, std::string("missing field \"") + key + "\"");
    return *it;
  }

  DType dtype(const std::string& name, const json& value) const {
    if (!value.is_string()) tensor_error(name, "\"dtype\" must be a string");
    const std::string& text = value.get_ref<const std::string&>();
    if (text == "F32") return DType::F32;
    if (text == "F16") return DType::F16;
    if (text == "BF16") return DType::BF16;
    if (text == "I32") return DType::I32;
    if (text == "I64") return DType::I64;
    if (text == "U8") return DType::U8;
    tensor_error(name, "dtype \"" + printable(text) +
                           "\" is not supported (expected F32, F16, BF16, I32, I64 or U8)");
  }

  std::vector<int64_t> shape(const std::string& name, const json& value) const {
    if (!value.is_array()) tensor_error(name, "\"shape\" must be an array of integers");
    std::vector<int64_t> dims;
    for (size_t i = 0; i < value.size(); ++i) {
      const json& dim = value[i];
      const std::string where = "\"shape\"[" + std::to_string(i) + "]";
      if (!dim.is_number_integer()) tensor_error(name, where + " must be an integer");
      if (dim.is_number_unsigned()) {
        if (dim.get<uint64_t>() > uint64_t(std::numeric_limits<int64_t>::max()))
          tensor_error(name, where + " is too large");
        dims.push_back(static_cast<int64_t>(dim.get<uint64_t>()));
      } else {
        const int64_t d = dim.get<int64_t>();
        if (d < 0) tensor_error(name, where + " is negative (" + std::to_string(d) + ")");
        dims.push_back(d);
      }
    }
    return dims;
  }

  void offsets(const std::string& name, const json& value, TensorEntry& e) const {
    if (!value.is_array() || value.size() != 2)
      tensor_error(name, "\"data_offsets\" must be an array [begin, end]");
    for (size_t i = 0; i < 2; ++i) {
      if (!value[i].is_number_integer())
        tensor_error(name, "\"data_offsets\" must hold two integers");
      if (value[i].is_number_integer() && !value[i].is_number_unsigned() &&
          value[i].get<int64_t>() < 0)
        tensor_error(name, "\"data_offsets\" must not be negative");
    }
    e.begin = value[0].get<uint64_t>();
    e.end = value[1].get<uint64_t>();
    if (e.begin > e.end)
      tensor_error(name, "\"data_offsets\" begin " + std::to_string(e.begin) + " is after end " +
                             std::to_string(e.end));
    if (e.end > buffer_bytes_)
      tensor_error(name, "\"data_offsets\" end " + std::to_string(e.end) +
                             " is past the data buffer (" + std::to_string(buffer_bytes_) +
                             " bytes)");
  }

  void check_size(const TensorEntry& e) const {
    // A shape whose element count wraps around 64 bits could otherwise match a small byte range.
    uint64_t numel = 1;
    bool overflow = false;
    bool empty = false;
    for (int64_t d : e.shape) {
      overflow = __builtin_mul_overflow(numel, uint64_t(d), &numel) || overflow;
      empty = empty || d == 0;
    }
    uint64_t expected = 0;
    overflow = __builtin_mul_overflow(numel, dtype_bytes(e.dtype), &expected) || overflow;
    if (overflow && !empty)
      tensor_error(e.name, "shape describes more values than any file can hold");
    if (empty) numel = expected = 0;
    if (e.end - e.begin != expected)
      tensor_error(e.name, "byte size " + std::to_string(e.end - e.begin) +
                               " does not match shape (" + std::to_string(numel) + " values x " +
                               std::to_string(dtype_bytes(e.dtype)) +
                               " bytes = " + std::to_string(expected) + ")");
  }

  const std::string& source_;
  uint64_t buffer_bytes_;
};

}  // namespace

int64_t Tensor::numel() const {
  int64_t n = 1;
  for (int64_t d : shape) n *= d;
  return n;
}

SafetensorsLayout parse_safetensors_layout(const unsigned char* raw, uint64_t size,
                                           const std::string& source_name) {
  const auto fail_here = [&](const std::string& what) { fail(source_name + ": " + what); };
  if (size < 8)
    fail_here("file is " + std::to_string(size) +
              " bytes, shorter than the 8-byte safetensors header length");
  const uint64_t header_bytes = load_u64_le(raw);
  if (header_bytes > kMaxHeaderBytes)
    fail_here("header length " + std::to_string(header_bytes) + " is absurdly large (limit " +
              std::to_string(kMaxHeaderBytes) + ")");
  if (header_bytes > size - 8)
    fail_here("header length " + std::to_string(header_bytes) + " is past the end of the file (" +
              std::to_string(size - 8) + " bytes follow the length)");

  // A repeated key would silently drop a tensor (JSON keeps the last); the strict parser refuses
  // it, and nesting deep enough to overflow the stack, anywhere in the header.
  const json header = parse_json_strict(
      std::string(reinterpret_cast<const char*>(raw) + 8, header_bytes), source_name + ": header");
  if (!header.is_object()) fail_here("header must be a JSON object");

  SafetensorsLayout layout;
  layout.data_start = 8 + header_bytes;
  layout.buffer_bytes = size - layout.data_start;
  const HeaderReader reader(source_name, layout.buffer_bytes);
  SafetensorsLayout& file = layout;
  std::vector<TensorEntry>& entries = layout.tensors;
  for (auto item = header.begin(); item != header.end(); ++item) {
    if (item.key() == "__metadata__") {
      if (!item->is_object()) fail_here("\"__metadata__\" must be an object of strings");
      for (auto meta = item->begin(); meta != item->end(); ++meta) {
        if (!meta->is_string())
          fail_here("\"__metadata__\" value of \"" + printable(meta.key()) + "\" must be a string");
        file.metadata[meta.key()] = meta->get<std::string>();
      }
      continue;
    }
    entries.push_back(reader.entry(item.key(), *item));
  }

  // The reference format requires the tensors to tile the buffer: no overlap (two tensors
  // aliasing bytes), no holes and no trailing bytes (data nobody can account for).
  std::vector<const TensorEntry*> by_offset;
  for (const auto& e : entries) by_offset.push_back(&e);
  std::sort(by_offset.begin(), by_offset.end(), [](const TensorEntry* a, const TensorEntry* b) {
    return a->begin != b->begin ? a->begin < b->begin : a->end < b->end;
  });
  uint64_t covered = 0;
  for (const TensorEntry* e : by_offset) {
    if (e->begin != covered)
      reader.tensor_error(e->name, "data starts at byte " + std::to_string(e->begin) +
                                       " but the previous tensor ends at byte " +
                                       std::to_string(covered) +
                                       (e->begin < covered ? " (overlap)" : " (hole)") +
                                       "; tensors must cover the data buffer exactly");
    covered = e->end;
  }
  if (covered != layout.buffer_bytes)
    fail_here("tensors cover " + std::to_string(covered) + " of " +
              std::to_string(layout.buffer_bytes) +
              " data bytes; tensors must cover the data buffer exactly (trailing bytes)");
  std::sort(entries.begin(), entries.end(),
            [](const TensorEntry& a, const TensorEntry& b) { return a.name < b.name; });
  return layout;
}

std::string safetensors_content_hash(const SafetensorsLayout& layout, std::string_view data) {
  std::vector<TensorDescription> table;
  for (const TensorLayout& e : layout.tensors)
    table.push_back({e.name, dtype_name(e.dtype), e.shape});
  return content_hash(layout.metadata, table, data);
}

const TensorLayout* SafetensorsLayout::find(const std::string& name) const {
  for (const TensorLayout& t : tensors)
    if (t.name == name) return &t;
  return nullptr;
}

TensorFile parse_safetensors(const std::string& bytes, const std::string& source_name) {
  const auto fail_here = [&](const std::string& what) { fail(source_name + ": " + what); };
  const auto* raw = reinterpret_cast<const unsigned char*>(bytes.data());
  SafetensorsLayout layout = parse_safetensors_layout(raw, bytes.size(), source_name);
  const HeaderReader reader(source_name, layout.buffer_bytes);
  const uint64_t data_start = layout.data_start;
  // Weights are floats; integer tensors belong to other files (prediction sets).
  for (const TensorLayout& e : layout.tensors)
    if (e.dtype != DType::F32 && e.dtype != DType::F16 && e.dtype != DType::BF16)
      reader.tensor_error(e.name, std::string("dtype \"") + dtype_name(e.dtype) +
                                      "\" is not supported in a weights file (expected F32, F16 "
                                      "or BF16)");
  TensorFile file;
  file.metadata = std::move(layout.metadata);
  const std::vector<TensorEntry>& entries = layout.tensors;

  // Files dice wrote carry a hash of their contents; a bit flip anywhere in the metadata, the
  // tensor table or the data is refused here instead of being loaded (or trained on).
  if (const auto stored = file.metadata.find(kContentHashKey); stored != file.metadata.end()) {
    std::vector<TensorDescription> table;
    for (const TensorEntry& e : entries) table.push_back({e.name, dtype_name(e.dtype), e.shape});
    const std::string actual = content_hash(
        file.metadata, table, std::string_view(bytes).substr(data_start, layout.buffer_bytes));
    if (stored->second != actual)
      fail_here("content hash mismatch (" + std::string(kContentHashKey) + " " +
                printable(stored->second.substr(0, 16)) + "…, contents hash to " +
                actual.substr(0, 16) + "…): the file changed after dice wrote it (a bit flip, a "
                "truncated copy or an edit); restore it, or re-run the command that wrote it");
    file.metadata.erase(stored);
    file.content_hash_verified = true;
  }

  for (const TensorEntry& e : entries) {
    Tensor tensor;
    tensor.shape = e.shape;
    const size_t count = static_cast<size_t>((e.end - e.begin) / dtype_bytes(e.dtype));
    tensor.data.resize(count);
    const unsigned char* src = raw + data_start + e.begin;
    for (size_t i = 0; i < count; ++i) {
      float v = 0;
      switch (e.dtype) {
        case DType::F32:
          v = float_from_bits(load_u32_le(src + 4 * i));
          break;
        case DType::F16:
          v = half_to_float(load_u16_le(src + 2 * i));
          break;
        case DType::BF16:
          v = bf16_to_float(load_u16_le(src + 2 * i));
          break;
        default:
          break;
      }
      if (!std::isfinite(v))
        reader.tensor_error(e.name, std::string(std::isnan(v) ? "NaN" : "infinite") +
                                        " value at flat index " + std::to_string(i));
      tensor.data[i] = v;
    }
    file.tensors.emplace(e.name, std::move(tensor));
  }
  return file;
}

TensorFile read_safetensors(const std::string& path) {
  TensorFile file = parse_safetensors(read_file(path, kMaxSafetensorsBytes), path);
  if (!file.content_hash_verified)
    notice(path + ": has no content hash (written before dice recorded one, or by another "
                  "tool); loaded unverified");
  return file;
}

std::string serialize_safetensors(const TensorFile& file) {
  json header = json::object();
  if (!file.metadata.empty()) {
    json meta = json::object();
    for (const auto& [key, value] : file.metadata) meta[key] = value;
    header["__metadata__"] = std::move(meta);
  }
  uint64_t offset = 0;
  std::vector<TensorDescription> table;
  for (const auto& entry : file.tensors) {
    const std::string& name = entry.first;
    const Tensor& tensor = entry.second;
    // A named copy: clang 14 refuses a structured binding captured by a lambda (C++20).
    const auto fail_tensor = [&name](const std::string& what) {
      fail("serialize safetensors: tensor '" + name + "': " + what);
    };
    if (name == "__metadata__") fail_tensor("the name is reserved for metadata");
    for (int64_t d : tensor.shape)
      if (d < 0) fail_tensor("negative dimension " + std::to_string(d));
    if (tensor.numel() != static_cast<int64_t>(tensor.data.size()))
      fail_tensor("shape holds " + std::to_string(tensor.numel()) + " values but data has " +
                  std::to_string(tensor.data.size()));
    // Refuse to write what the strict reader would refuse to read back.
    for (size_t i = 0; i < tensor.data.size(); ++i)
      if (!std::isfinite(tensor.data[i]))
        fail_tensor("non-finite value at flat index " + std::to_string(i));
    const uint64_t bytes = 4 * uint64_t(tensor.data.size());
    header[name] = {
        {"dtype", "F32"}, {"shape", tensor.shape}, {"data_offsets", {offset, offset + bytes}}};
    table.push_back({name, "F32", tensor.shape});
    offset += bytes;
  }
  if (file.metadata.count(kContentHashKey))
    fail(std::string("serialize safetensors: metadata key \"") + kContentHashKey +
         "\" is reserved for the content hash the writer adds");

  // nlohmann's default object is a std::map, so the tensors are dumped sorted by name, matching
  // the data order above. Spaces pad the header so the data buffer starts 8-byte aligned.
  std::string data(offset, '\0');
  size_t cursor = 0;
  for (const auto& entry : file.tensors) {
    for (float v : entry.second.data) {
      store_u32_le(&data[cursor], bits_from_float(v));
      cursor += 4;
    }
  }
  // The hash covers what the reader will see: the other metadata, the table and the data.
  header["__metadata__"][kContentHashKey] = content_hash(file.metadata, table, data);

  std::string text = header.dump();
  text.append((8 - text.size() % 8) % 8, ' ');

  std::string out;
  out.reserve(8 + text.size() + offset);
  store_u64_le(out, text.size());
  out += text;
  out += data;
  return out;
}

void write_safetensors(const TensorFile& file, const std::string& path) {
  write_file_atomic(path, serialize_safetensors(file));
}

const char* dtype_name(DType dtype) {
  switch (dtype) {
    case DType::F32:
      return "F32";
    case DType::F16:
      return "F16";
    case DType::BF16:
      return "BF16";
    case DType::I32:
      return "I32";
    case DType::I64:
      return "I64";
    case DType::U8:
      return "U8";
  }
  return "F32";
}

size_t dtype_bytes(DType dtype) {
  switch (dtype) {
    case DType::F32:
    case DType::I32:
      return 4;
    case DType::F16:
    case DType::BF16:
      return 2;
    case DType::I64:
      return 8;
    case DType::U8:
      return 1;
  }
  return 4;
}

bool is_float_dtype(DType dtype) {
  return dtype == DType::F32 || dtype == DType::F16 || dtype == DType::BF16;
}

float load_float(DType dtype, const unsigned char* p) {
  switch (dtype) {
    case DType::F32:
      return float_from_bits(load_u32_le(p));
    case DType::F16:
      return half_to_float(load_u16_le(p));
    case DType::BF16:
      return bf16_to_float(load_u16_le(p));
    default:
      fail("load_float: not a float dtype");
  }
}

int64_t load_integer(DType dtype, const unsigned char* p) {
  switch (dtype) {
    case DType::I32:
      return static_cast<int32_t>(load_u32_le(p));
    case DType::I64:
      return static_cast<int64_t>(load_u64_le(p));
    case DType::U8:
      return p[0];
    default:
      fail("load_integer: not an integer dtype");
  }
}

uint64_t TensorLayout::numel() const {
  uint64_t n = 1;
  for (int64_t d : shape) n *= static_cast<uint64_t>(d);
  return n;
}

}  // namespace dice
