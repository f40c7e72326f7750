#include "render/density.h"

#include <algorithm>
#include <cmath>
#include <functional>
#include <unordered_map>

namespace dice::render {

double scott_bandwidth(const std::vector<Point>& points, double floor) {
  double n = 0, mx = 0, my = 0;
  for (const Point& p : points)
    if (std::isfinite(p.x) && std::isfinite(p.y)) n += 1, mx += p.x, my += p.y;
  if (n < 2) return floor;
  mx /= n;
  my /= n;
  double vx = 0, vy = 0;
  for (const Point& p : points)
    if (std::isfinite(p.x) && std::isfinite(p.y))
      vx += (p.x - mx) * (p.x - mx), vy += (p.y - my) * (p.y - my);
  const double sigma = 0.5 * (std::sqrt(vx / (n - 1)) + std::sqrt(vy / (n - 1)));
  return std::max(floor, sigma * std::pow(n, -1.0 / 6.0));
}

namespace {

struct Grid {
  int nx = 0, ny = 0;  // cells; nodes are (nx + 1) × (ny + 1)
  double x0 = 0, y0 = 0, step = 1;
  std::vector<double> value;  // node (i, j) at j * (nx + 1) + i
  double at(int i, int j) const { return value[static_cast<size_t>(j) * (nx + 1) + i]; }
  Point node(int i, int j) const { return {x0 + i * step, y0 + j * step}; }
};

// Marching squares at `level`, segments joined into polylines through shared edge crossings.
std::vector<std::vector<Point>> contour(const Grid& g, double level) {
  const int stride = g.nx + 1;
  auto h_edge = [&](int i, int j) { return 2 * (j * stride + i); };      // (i,j)–(i+1,j)
  auto v_edge = [&](int i, int j) { return 2 * (j * stride + i) + 1; };  // (i,j)–(i,j+1)
  std::unordered_map<int, Point> crossing;
  auto cross = [&](int edge, int i0, int j0, int i1, int j1) {
    if (crossing.count(edge)) return;
    const double a = g.at(i0, j0), b = g.at(i1, j1);
    const double t = b != a ? std::clamp((level - a) / (b - a), 0.0, 1.0) : 0.5;
    const Point p = g.node(i0, j0), q = g.node(i1, j1);
    crossing[edge] = {p.x + t * (q.x - p.x), p.y + t * (q.y - p.y)};
  };
  std::vector<std::pair<int, int>> segments;
  for (int j = 0; j < g.ny; ++j) {
    for (int i = 0; i < g.nx; ++i) {
      const double a = g.at(i, j), b = g.at(i + 1, j), c = g.at(i + 1, j + 1), d = g.at(i, j + 1);
      const int code = (a >= level) | (b >= level) << 1 | (c >= level) << 2 | (d >= level) << 3;
      if (code == 0 || code == 15) continue;
      const int B = h_edge(i, j), T = h_edge(i, j + 1), L = v_edge(i, j), R = v_edge(i + 1, j);
      cross(B, i, j, i + 1, j);
      cross(T, i, j + 1, i + 1, j + 1);
      cross(L, i, j, i, j + 1);
      cross(R, i + 1, j, i + 1, j + 1);
      const bool centre = 0.25 * (a + b + c + d) >= level;
      auto add = [&](int e0, int e1) { segments.push_back({e0, e1}); };
      switch (code) {
        case 1: case 14: add(L, B); break;
        case 2: case 13: add(B, R); break;
        case 3: case 12: add(L, R); break;
        case 4: case 11: add(R, T); break;
        case 6: case 9: add(B, T); break;
        case 7: case 8: add(L, T); break;
        case 5:  // a and c above: the centre decides which pair of corners is cut off
          if (centre) add(B, R), add(T, L); else add(L, B), add(R, T);
          break;
        case 10:  // b and d above
          if (centre) add(L, B), add(R, T); else add(B, R), add(T, L);
          break;
        default: break;
      }
    }
  }
  // Each crossing is shared by at most two segments: walk the chains.
  std::unordered_map<int, std::vector<int>> by_edge;
  for (int s = 0; s < static_cast<int>(segments.size()); ++s) {
    by_edge[segments[s].first].push_back(s);
    by_edge[segments[s].second].push_back(s);
  }
  std::vector<char> used(segments.size(), 0);
  std::vector<std::vector<Point>> lines;
  for (int s0 = 0; s0 < static_cast<int>(segments.size()); ++s0) {
    if (used[s0]) continue;
    used[s0] = 1;
    std::vector<int> chain = {segments[s0].first, segments[s0].second};
    // Extend forward from the last edge, then backward from the first.
    for (int direction = 0; direction < 2; ++direction) {
      for (;;) {
        const int end = chain.back();
        int next = -1;
        for (int s : by_edge[end])
          if (!used[s]) next = s;
        if (next < 0) break;
        used[next] = 1;
        chain.push_back(segments[next].first == end ? segments[next].second : segments[next].first);
      }
      std::reverse(chain.begin(), chain.end());
    }
    std::vector<Point> line;
    line.reserve(chain.size());
    for (int e : chain) line.push_back(crossing[e]);
    lines.push_back(std::move(line));
  }
  return lines;
}

}  // namespace

DensityMap density_contours(const std::vector<Point>& points, const std::vector<double>& masses,
                            double bandwidth, int cells) {
  DensityMap out;
  std::vector<Point> finite;
  for (const Point& p : points)
    if (std::isfinite(p.x) && std::isfinite(p.y)) finite.push_back(p);
  if (finite.size() < 2 || cells < 4) return out;
  const double h = bandwidth > 0 ? bandwidth : scott_bandwidth(finite);
  out.bandwidth = h;
  double lo_x = finite[0].x, hi_x = lo_x, lo_y = finite[0].y, hi_y = lo_y;
  for (const Point& p : finite) {
    lo_x = std::min(lo_x, p.x), hi_x = std::max(hi_x, p.x);
    lo_y = std::min(lo_y, p.y), hi_y = std::max(hi_y, p.y);
  }
  lo_x -= 3 * h, lo_y -= 3 * h, hi_x += 3 * h, hi_y += 3 * h;
  Grid g;
  g.step = std::max(hi_x - lo_x, hi_y - lo_y) / cells;
  g.nx = std::max(2, static_cast<int>(std::ceil((hi_x - lo_x) / g.step)));
  g.ny = std::max(2, static_cast<int>(std::ceil((hi_y - lo_y) / g.step)));
  g.x0 = lo_x;
  g.y0 = lo_y;
  g.value.assign(static_cast<size_t>(g.nx + 1) * (g.ny + 1), 0.0);
  // Each point adds its kernel to the nodes within 4 bandwidths (beyond, e^(−8) of the peak).
  const double norm = 1.0 / (2 * M_PI * h * h * finite.size());
  const int reach = static_cast<int>(std::ceil(4 * h / g.step));
  for (const Point& p : finite) {
    const int ci = static_cast<int>(std::lround((p.x - g.x0) / g.step));
    const int cj = static_cast<int>(std::lround((p.y - g.y0) / g.step));
    for (int j = std::max(0, cj - reach); j <= std::min(g.ny, cj + reach); ++j) {
      const double dy = g.y0 + j * g.step - p.y;
      for (int i = std::max(0, ci - reach); i <= std::min(g.nx, ci + reach); ++i) {
        const double dx = g.x0 + i * g.step - p.x;
        g.value[static_cast<size_t>(j) * (g.nx + 1) + i] +=
            norm * std::exp(-(dx * dx + dy * dy) / (2 * h * h));
      }
    }
  }
  // The highest-density region holding mass q: the densest nodes whose summed density (× cell
  // area) reaches q of the total.
  std::vector<double> sorted = g.value;
  std::sort(sorted.begin(), sorted.end(), std::greater<double>());
  double total = 0;
  for (double v : sorted) total += v;
  if (!(total > 0)) return out;
  for (double q : masses) {
    if (!(q > 0 && q < 1)) continue;
    double sum = 0;
    double level = sorted.front();
    for (double v : sorted) {
      sum += v;
      level = v;
      if (sum >= q * total) break;
    }
    DensityLevel L;
    L.mass = q;
    L.density = level;
    L.lines = contour(g, level);
    out.levels.push_back(std::move(L));
  }
  return out;
}

}  // namespace dice::render
