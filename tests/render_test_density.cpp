// Kernel density contours (render/density): the highest-density regions of a known
// distribution have the radius theory gives, and separate modes give separate contours.
#include <catch2/catch.hpp>

#include <cmath>
#include <cstdint>

#include "render/density.h"

using dice::render::Point;

namespace {
// A fixed normal sample (Box–Muller over a 64-bit LCG): the same on every machine.
std::vector<Point> normal_cloud(int n, double sigma, Point centre, uint64_t seed) {
  std::vector<Point> out;
  auto uniform = [&] {
    seed = seed * 6364136223846793005ull + 1442695040888963407ull;
    return ((seed >> 11) + 0.5) / 9007199254740992.0;
  };
  for (int k = 0; k < n; ++k) {
    const double r = std::sqrt(-2 * std::log(uniform())), a = 2 * M_PI * uniform();
    out.push_back({centre.x + sigma * r * std::cos(a), centre.y + sigma * r * std::sin(a)});
  }
  return out;
}
}  // namespace

TEST_CASE("the 50 % and 90 % density contours of a Gaussian cloud have the theoretical radii") {
  const double sigma = 1.0, h = 0.2;
  const auto points = normal_cloud(4000, sigma, {3, -2}, 7);
  const dice::render::DensityMap map = dice::render::density_contours(points, {0.5, 0.9}, h, 120);
  REQUIRE(map.levels.size() == 2);
  CHECK(map.bandwidth == h);
  // The KDE of N(0, σ²I) is about N(0, (σ² + h²)I); the HDR of mass q has radius
  // σ_e · sqrt(−2 ln(1 − q)).
  const double sigma_e = std::sqrt(sigma * sigma + h * h);
  for (const auto& level : map.levels) {
    REQUIRE(level.lines.size() == 1);  // one closed contour round one mode
    const auto& line = level.lines[0];
    REQUIRE(line.size() > 20);
    CHECK(std::hypot(line.front().x - line.back().x, line.front().y - line.back().y) < 1e-9);
    double mean_r = 0;
    for (const Point& p : line) mean_r += std::hypot(p.x - 3, p.y + 2);
    mean_r /= line.size();
    const double expected = sigma_e * std::sqrt(-2 * std::log(1 - level.mass));
    CHECK(mean_r == Approx(expected).epsilon(0.06));
  }
}

TEST_CASE("two separated modes give two contours, degenerate input gives none") {
  auto points = normal_cloud(500, 0.3, {0, 0}, 1);
  const auto other = normal_cloud(500, 0.3, {6, 0}, 2);
  points.insert(points.end(), other.begin(), other.end());
  points.push_back({NAN, 1});  // skipped, not propagated
  const auto map = dice::render::density_contours(points, {0.5});
  REQUIRE(map.levels.size() == 1);
  CHECK(map.levels[0].lines.size() == 2);
  CHECK(map.bandwidth > 0.05);
  CHECK(dice::render::density_contours({{1, 1}}, {0.5}).levels.empty());
  CHECK(dice::render::density_contours({}, {0.5}).levels.empty());
  // Scott's rule: σ n^(−1/6), with a floor for a collapsed set.
  CHECK(dice::render::scott_bandwidth({{0, 0}, {0, 0}, {0, 0}}) == 0.05);
}
