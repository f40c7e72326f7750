#include <catch2/catch.hpp>
#include <cmath>
#include <string>

#include "core/base/common.h"
#include "core/base/peak.h"

TEST_CASE("FMA peak measurement returns a positive finite rate") {
  const double gflops = dice::measure_fma_peak_gflops(1, 0.05);
  INFO(dice::fma_peak_kernel_name() << ": " << gflops << " GFLOP/s");
  REQUIRE(std::isfinite(gflops));
  REQUIRE(gflops > 0);
}

TEST_CASE("FMA peak measurement rejects meaningless arguments") {
  REQUIRE_THROWS_AS(dice::measure_fma_peak_gflops(0), dice::Error);
  REQUIRE_THROWS_AS(dice::measure_fma_peak_gflops(1, 0.0), dice::Error);
  REQUIRE_THROWS_AS(dice::measure_fma_peak_gflops(1, -1.0), dice::Error);
}

TEST_CASE("CPU model name is never empty") {
  const std::string name = dice::cpu_model_name();
  REQUIRE(!name.empty());
  REQUIRE(name.find('\n') == std::string::npos);
}
