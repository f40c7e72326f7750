#include <catch2/catch.hpp>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <initializer_list>
#include <string>

#include "core/base/common.h"
#include "core/base/rng.h"
#include "core/io/safetensors.h"

namespace {

const char* const kSource = "weights/test.safetensors";

std::string length_prefix(uint64_t n) {
  std::string out;
  for (int i = 0; i < 8; ++i) out.push_back(static_cast<char>((n >> (8 * i)) & 0xFF));
  return out;
}

// A file from a hand-written header and raw data bytes, as another writer might produce it.
std::string make_file(const std::string& header, const std::string& data = "") {
  return length_prefix(header.size()) + header + data;
}

std::string f32_bytes(std::initializer_list<float> values) {
  std::string out;
  for (float v : values) {
    uint32_t bits;
    std::memcpy(&bits, &v, 4);
    for (int i = 0; i < 4; ++i) out.push_back(static_cast<char>((bits >> (8 * i)) & 0xFF));
  }
  return out;
}

std::string u16_bytes(std::initializer_list<uint16_t> values) {
  std::string out;
  for (uint16_t v : values) {
    out.push_back(static_cast<char>(v & 0xFF));
    out.push_back(static_cast<char>(v >> 8));
  }
  return out;
}

// Requires that parsing fails with one line that names the file and contains every fragment.
void require_error(const std::string& bytes, std::initializer_list<const char*> fragments) {
  try {
    dice::parse_safetensors(bytes, kSource);
    FAIL("expected dice::Error");
  } catch (const dice::Error& e) {
    const std::string message = e.what();
    INFO(message);
    REQUIRE(message.find(kSource) != std::string::npos);
    REQUIRE(message.find('\n') == std::string::npos);
    for (const char* fragment : fragments) REQUIRE(message.find(fragment) != std::string::npos);
  }
}

dice::TensorFile sample_file() {
  dice::TensorFile file;
  file.metadata["dice_config"] = R"({"d_model": 128, "heads": 4})";
  file.metadata["format"] = "pt";
  file.tensors["encoder.weight"] = {{2, 3}, {1.5f, -2.0f, 0.25f, 3e-8f, -1e30f, 7.0f}};
  file.tensors["a_scalar"] = {{}, {42.5f}};
  file.tensors["empty"] = {{0, 4}, {}};
  file.tensors["bias"] = {{5}, {0.0f, -0.0f, 1.0f, 2.0f, 1e-40f}};
  return file;
}

void require_same(const dice::TensorFile& a, const dice::TensorFile& b) {
  REQUIRE(a.metadata == b.metadata);
  REQUIRE(a.tensors.size() == b.tensors.size());
  for (const auto& [name, tensor] : a.tensors) {
    const auto it = b.tensors.find(name);
    REQUIRE(it != b.tensors.end());
    REQUIRE(it->second.shape == tensor.shape);
    REQUIRE(it->second.data.size() == tensor.data.size());
    for (size_t i = 0; i < tensor.data.size(); ++i)
      REQUIRE(std::memcmp(&it->second.data[i], &tensor.data[i], 4) == 0);  // bit-exact, -0 too
  }
}

}  // namespace

TEST_CASE("safetensors round trip keeps names, shapes, values and metadata") {
  const dice::TensorFile file = sample_file();
  const std::string bytes = dice::serialize_safetensors(file);
  require_same(file, dice::parse_safetensors(bytes, kSource));

  uint64_t header_length = 0;
  for (int i = 7; i >= 0; --i) header_length = header_length << 8 | uint8_t(bytes[i]);
  REQUIRE(header_length % 8 == 0);
  const std::string header = bytes.substr(8, header_length);
  // Sorted by name, and data laid out in that order from offset 0.
  REQUIRE(header.find("\"a_scalar\"") < header.find("\"bias\""));
  REQUIRE(header.find("\"bias\"") < header.find("\"empty\""));
  REQUIRE(header.find("\"empty\"") < header.find("\"encoder.weight\""));
  REQUIRE(header.find(R"("a_scalar":{"data_offsets":[0,4],"dtype":"F32","shape":[]})") !=
          std::string::npos);
  REQUIRE(bytes.size() == 8 + header_length + 4 * (1 + 5 + 0 + 6));

  const std::string path = "test_safetensors_roundtrip.safetensors";
  dice::write_safetensors(file, path);
  require_same(file, dice::read_safetensors(path));
  std::remove(path.c_str());
}

TEST_CASE("safetensors file without metadata or tensors round trips") {
  const dice::TensorFile empty;
  const std::string bytes = dice::serialize_safetensors(empty);
  // {"__metadata__":{"dice_sha256":"<64 hex digits>"}} padded to 8 bytes
  REQUIRE(bytes.size() == 8 + 104);
  const dice::TensorFile back = dice::parse_safetensors(bytes, kSource);
  REQUIRE(back.tensors.empty());
  REQUIRE(back.metadata.empty());  // the hash is checked and removed
  REQUIRE(back.content_hash_verified);
}

TEST_CASE("safetensors reads F16 bit patterns exactly, including subnormals") {
  const std::string data =
      u16_bytes({0x3C00, 0xC000, 0x7BFF, 0x0001, 0x03FF, 0x0400, 0x8000, 0x3555, 0x8001, 0x0000});
  const std::string bytes =
      make_file(R"({"h":{"dtype":"F16","shape":[2,5],"data_offsets":[0,20]}})", data);
  const dice::TensorFile file = dice::parse_safetensors(bytes, kSource);
  const auto& v = file.tensors.at("h").data;
  REQUIRE(v.size() == 10);
  REQUIRE(v[0] == 1.0f);
  REQUIRE(v[1] == -2.0f);
  REQUIRE(v[2] == 65504.0f);
  REQUIRE(v[3] == std::ldexp(1.0f, -24));            // smallest subnormal
  REQUIRE(v[4] == 1023.0f * std::ldexp(1.0f, -24));  // largest subnormal
  REQUIRE(v[5] == std::ldexp(1.0f, -14));            // smallest normal
  REQUIRE(v[6] == 0.0f);
  REQUIRE(std::signbit(v[6]));
  REQUIRE(v[7] == 0.333251953125f);
  REQUIRE(v[8] == -std::ldexp(1.0f, -24));
  REQUIRE(v[9] == 0.0f);
  REQUIRE(!std::signbit(v[9]));
}

TEST_CASE("safetensors reads BF16 bit patterns exactly") {
  const std::string data = u16_bytes({0x3F80, 0xC040, 0x4049, 0x0001, 0x8000});
  const std::string bytes =
      make_file(R"({"b":{"dtype":"BF16","shape":[5],"data_offsets":[0,10]}})", data);
  const dice::TensorFile file = dice::parse_safetensors(bytes, kSource);
  const auto& v = file.tensors.at("b").data;
  REQUIRE(v[0] == 1.0f);
  REQUIRE(v[1] == -3.0f);
  REQUIRE(v[2] == 3.140625f);
  uint32_t bits;
  std::memcpy(&bits, &v[3], 4);
  REQUIRE(bits == 0x00010000u);  // a float subnormal
  REQUIRE(std::signbit(v[4]));
}

TEST_CASE("safetensors accepts a header padded with spaces and mixed dtypes") {
  std::string header = R"({"a":{"dtype":"F16","shape":[1],"data_offsets":[0,2]},)"
                       R"("b":{"dtype":"F32","shape":[1],"data_offsets":[2,6]}})";
  header += "       ";
  const std::string bytes = make_file(header, u16_bytes({0x4000}) + f32_bytes({-5.5f}));
  const auto file = dice::parse_safetensors(bytes, kSource);
  REQUIRE(file.tensors.at("a").data[0] == 2.0f);
  REQUIRE(file.tensors.at("b").data[0] == -5.5f);
}

TEST_CASE("safetensors rejects a broken container") {
  require_error("", {"shorter than the 8-byte"});
  require_error(std::string("\x05\0\0", 3), {"shorter than the 8-byte"});
  require_error(length_prefix(100) + "{}", {"header length 100", "past the end"});
  require_error(length_prefix(uint64_t(1) << 63) + "{}", {"absurdly large"});
  require_error(length_prefix(~uint64_t(0)) + "{}", {"absurdly large"});
  require_error(make_file("{\"a\":"), {"header: invalid JSON"});
  require_error(make_file(""), {"header: invalid JSON"});
  require_error(make_file("[1, 2]  "), {"must be a JSON object"});
  require_error(make_file(R"({"a":{"dtype":"F32","shape":[1],"data_offsets":[0,4]},)"
                          R"("a":{"dtype":"F32","shape":[1],"data_offsets":[4,8]}})",
                          f32_bytes({1.0f, 2.0f})),
                {"key \"a\" appears twice"});
  require_error(make_file("{}", "x"), {"trailing bytes", "cover the data buffer exactly"});
}

TEST_CASE("safetensors rejects malformed tensor entries, naming the tensor and field") {
  const std::string four = f32_bytes({1.0f});
  require_error(make_file(R"({"w":[1]})", four), {"'w'", "must be an object"});
  require_error(make_file(R"({"w":{"shape":[1],"data_offsets":[0,4]}})", four), {"'w'", "dtype"});
  require_error(make_file(R"({"w":{"dtype":"F32","data_offsets":[0,4]}})", four), {"'w'", "shape"});
  require_error(make_file(R"({"w":{"dtype":"F32","shape":[1]}})", four), {"'w'", "data_offsets"});
  require_error(make_file(R"({"w":{"dtype":32,"shape":[1],"data_offsets":[0,4]}})", four),
                {"'w'", "\"dtype\" must be a string"});
  require_error(make_file(R"({"w":{"dtype":"F32","shape":"1","data_offsets":[0,4]}})", four),
                {"'w'", "\"shape\" must be an array"});
  require_error(make_file(R"({"w":{"dtype":"F32","shape":[1.5],"data_offsets":[0,4]}})", four),
                {"'w'", "\"shape\"[0] must be an integer"});
  require_error(make_file(R"({"w":{"dtype":"F32","shape":[1],"data_offsets":[0]}})", four),
                {"'w'", "data_offsets"});
  require_error(make_file(R"({"w":{"dtype":"F32","shape":[1],"data_offsets":[0,"4"]}})", four),
                {"'w'", "data_offsets"});
  require_error(make_file(R"({"w":{"dtype":"F32","shape":[1],"data_offsets":[-4,4]}})", four),
                {"'w'", "negative"});
  require_error(make_file(R"({"w":{"dtype":"F64","shape":[1],"data_offsets":[0,8]}})", four + four),
                {"'w'", "F64", "not supported"});
  require_error(make_file(R"({"w":{"dtype":"Q7","shape":[1],"data_offsets":[0,4]}})", four),
                {"'w'", "Q7"});
  require_error(make_file(R"({"w":{"dtype":"F32","shape":[-1],"data_offsets":[0,4]}})", four),
                {"'w'", "negative"});
  require_error(make_file(R"({"w":{"dtype":"F32","shape":[1],"data_offsets":[4,0]}})", four),
                {"'w'", "begin 4 is after end 0"});
  require_error(make_file(R"({"w":{"dtype":"F32","shape":[2],"data_offsets":[0,8]}})", four),
                {"'w'", "past the data buffer"});
  require_error(make_file(R"({"w":{"dtype":"F32","shape":[2],"data_offsets":[0,4]}})", four),
                {"'w'", "byte size 4 does not match"});
  require_error(make_file(R"({"w":{"dtype":"F16","shape":[1],"data_offsets":[0,4]}})", four),
                {"'w'", "byte size 4 does not match"});
  // A shape whose element count overflows 64 bits must not wrap around to a plausible size.
  require_error(make_file(R"({"w":{"dtype":"F32","shape":[4294967296,4294967296,1],)"
                          R"("data_offsets":[0,4]}})",
                          four),
                {"'w'", "more values than any file can hold"});
}

TEST_CASE("safetensors requires tensors to tile the data buffer") {
  const std::string eight = f32_bytes({1.0f, 2.0f});
  require_error(make_file(R"({"a":{"dtype":"F32","shape":[2],"data_offsets":[0,8]},)"
                          R"("b":{"dtype":"F32","shape":[1],"data_offsets":[4,8]}})",
                          eight),
                {"'b'", "overlap", "cover the data buffer exactly"});
  require_error(make_file(R"({"a":{"dtype":"F32","shape":[1],"data_offsets":[4,8]}})", eight),
                {"'a'", "hole", "cover the data buffer exactly"});
  require_error(make_file(R"({"a":{"dtype":"F32","shape":[1],"data_offsets":[0,4]}})", eight),
                {"trailing bytes", "cover the data buffer exactly"});
}

TEST_CASE("safetensors rejects non-finite values, naming the tensor and index") {
  const float nan = std::nanf("");
  const float inf = INFINITY;
  require_error(make_file(R"({"w":{"dtype":"F32","shape":[3],"data_offsets":[0,12]}})",
                          f32_bytes({1.0f, 2.0f, nan})),
                {"'w'", "NaN", "flat index 2"});
  require_error(make_file(R"({"w":{"dtype":"F32","shape":[2],"data_offsets":[0,8]}})",
                          f32_bytes({-inf, 0.0f})),
                {"'w'", "infinite", "flat index 0"});
  require_error(make_file(R"({"h":{"dtype":"F16","shape":[2],"data_offsets":[0,4]}})",
                          u16_bytes({0x3C00, 0x7C00})),
                {"'h'", "infinite", "flat index 1"});
  require_error(
      make_file(R"({"h":{"dtype":"F16","shape":[1],"data_offsets":[0,2]}})", u16_bytes({0x7E00})),
      {"'h'", "NaN", "flat index 0"});
  require_error(
      make_file(R"({"b":{"dtype":"BF16","shape":[1],"data_offsets":[0,2]}})", u16_bytes({0xFF80})),
      {"'b'", "infinite"});
}

TEST_CASE("safetensors metadata must be an object of strings") {
  require_error(make_file(R"({"__metadata__":{"epochs":80}})"),
                {"__metadata__", "epochs", "string"});
  require_error(make_file(R"({"__metadata__":["x"]})"), {"__metadata__", "object"});
}

TEST_CASE("safetensors writer refuses what the reader would refuse") {
  dice::TensorFile file;
  file.tensors["w"] = {{2}, {1.0f}};
  REQUIRE_THROWS_AS(dice::serialize_safetensors(file), dice::Error);
  file.tensors["w"] = {{1}, {std::nanf("")}};
  REQUIRE_THROWS_AS(dice::serialize_safetensors(file), dice::Error);
  file.tensors.clear();
  file.tensors["__metadata__"] = {{1}, {1.0f}};
  REQUIRE_THROWS_AS(dice::serialize_safetensors(file), dice::Error);
}

TEST_CASE("safetensors parse of truncated or corrupted bytes fails cleanly") {
  const std::string bytes = dice::serialize_safetensors(sample_file());
  for (size_t n = 0; n < bytes.size(); ++n) {
    try {
      dice::parse_safetensors(bytes.substr(0, n), kSource);
      FAIL("a truncated file parsed");
    } catch (const dice::Error&) {
    }
  }
  dice::Rng rng(7);
  for (int trial = 0; trial < 2000; ++trial) {
    std::string corrupt = bytes;
    const size_t flips = 1 + rng.below(3);
    for (size_t f = 0; f < flips; ++f)
      corrupt[rng.below(corrupt.size())] = static_cast<char>(rng.below(256));
    try {
      dice::parse_safetensors(corrupt, kSource);
    } catch (const dice::Error&) {
    }  // any other exception type escapes and fails the test
  }
}
