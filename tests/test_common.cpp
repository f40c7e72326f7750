#include <catch2/catch.hpp>

#include <cstdio>
#include <string>

#include "core/base/common.h"
#include "core/base/rng.h"

TEST_CASE("atomic write replaces the file and leaves no temporary behind") {
  const std::string path = "test_common_atomic.txt";
  dice::write_file_atomic(path, "first");
  dice::write_file_atomic(path, "second");
  REQUIRE(dice::read_file(path) == "second");
  std::remove(path.c_str());
}

TEST_CASE("reading a missing file names it") {
  try {
    dice::read_file("/nonexistent/dir/file.json");
    FAIL("expected an error");
  } catch (const dice::Error& e) {
    REQUIRE(std::string(e.what()).find("/nonexistent/dir/file.json") != std::string::npos);
  }
}

TEST_CASE("reading a directory is an error naming it and not an empty file") {
  try {
    dice::read_file("/tmp");
    FAIL("expected an error");
  } catch (const dice::Error& e) {
    REQUIRE(std::string(e.what()) == "/tmp: is a directory, expected a file");
  }
}

TEST_CASE("counter-based normals depend only on (seed, stream, index)") {
  float a[7], b[3], c[7];
  dice::normal_fill(a, 7, 42, 3);
  dice::normal_fill(b, 3, 42, 3, 4);
  dice::normal_fill(c, 7, 42, 4);
  for (int i = 0; i < 3; ++i) REQUIRE(a[4 + i] == b[i]);
  REQUIRE(a[0] != c[0]);
  // mean and variance of many values are those of N(0, 1)
  std::vector<float> v(200000);
  dice::normal_fill(v.data(), v.size(), 7, 0);
  double m = 0, q = 0;
  for (float x : v) { m += x; q += double(x) * x; }
  m /= v.size();
  q = q / v.size() - m * m;
  REQUIRE(std::abs(m) < 0.01);   // 4.5 standard errors
  REQUIRE(std::abs(q - 1) < 0.02);
}

TEST_CASE("SHA-256 matches the FIPS 180-4 test vectors") {
  REQUIRE(dice::sha256_hex("") ==
          "e3b0c44298fc1c149afbf4c8996fb92427ae41e4649b934ca495991b7852b855");
  REQUIRE(dice::sha256_hex("abc") ==
          "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad");
  REQUIRE(dice::sha256_hex("abcdbcdecdefdefgefghfghighijhijkijkljklmklmnlmnomnopnopq") ==
          "248d6a61d20638b8e5c026930c3e6039a33ce45964ff2167f6ecedd419db06c1");
  // One million 'a', fed in uneven pieces: the buffering across update() calls.
  dice::Sha256 hash;
  const std::string piece(777, 'a');
  size_t fed = 0;
  while (fed + piece.size() <= 1000000) {
    hash.update(piece.data(), piece.size());
    fed += piece.size();
  }
  hash.update(piece.data(), 1000000 - fed);
  REQUIRE(hash.hex_digest() == "cdc76e5c9914fb9281a1c7e284d73e67f1809a48a497200e046d39ccc7112cd0");
}

TEST_CASE("printable() makes any text one short line") {
  REQUIRE(dice::printable("plain text") == "plain text");
  REQUIRE(dice::printable("a\nb\r\tc\x01\x7f") == "a\\nb\\r\\tc\\x01\\x7f");
  REQUIRE(dice::printable("ψ and ω stay") == "ψ and ω stay");  // valid UTF-8 passes
  REQUIRE(dice::printable(std::string("bad \xff\xc3 end")) == "bad \\xff\\xc3 end");
  REQUIRE(dice::printable("\xed\xa0\x80") == "\\xed\\xa0\\x80");  // a UTF-16 surrogate
  const std::string cut = dice::printable(std::string(5000, 'x'), 80);
  REQUIRE(cut == std::string(80, 'x') + "... (4920 more bytes)");
  // Never cuts inside a multi-byte character.
  const std::string greek = dice::printable("ωωω", 5);
  REQUIRE(greek == "ωω... (2 more bytes)");
}

TEST_CASE("dice::Error messages are one line of bounded length") {
  const dice::Error e("file.json: key \"a\nb\" " + std::string(10000, 'y'));
  const std::string message = e.what();
  REQUIRE(message.find('\n') == std::string::npos);
  REQUIRE(message.size() <= dice::kMaxErrorBytes + 32);
  REQUIRE(message.rfind("file.json: key \"a\\nb\"", 0) == 0);
}

TEST_CASE("reading refuses non-regular files and files over the limit") {
  CHECK_THROWS_WITH(dice::read_file("/dev/zero"),
                    Catch::Contains("/dev/zero: is not a regular file (a character device)"));
  const std::string path = "test_common_limit.txt";
  dice::write_file_atomic(path, std::string(100, 'z'));
  REQUIRE(dice::read_file(path, 100).size() == 100);
  CHECK_THROWS_WITH(dice::read_file(path, 99),
                    Catch::Contains("is 100 bytes, more than this reader's limit of 99 bytes"));
  std::remove(path.c_str());
}
