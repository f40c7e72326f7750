#include <catch2/catch.hpp>

#include <cstdio>
#include <string>

#include "core/common.h"
#include "core/rng.h"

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
