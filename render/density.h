// Kernel density of 2-D points (the M sample endpoints, or every point of every sample) as
// contour lines of its highest-density regions: the region inside the q-contour holds a
// fraction q of the estimated probability. Shows the crowded modes that centrality and the
// scorer argue about.
#pragma once

#include <vector>

#include "render/draw_list.h"

namespace dice::render {

struct DensityLevel {
  double mass = 0;     // the fraction of probability inside this contour
  double density = 0;  // the density value on the contour (per m²)
  std::vector<std::vector<Point>> lines;  // closed or open (at the grid's edge) polylines
};

struct DensityMap {
  double bandwidth = 0;  // metres (Scott's rule unless given)
  std::vector<DensityLevel> levels;
};

// Scott's rule for a 2-D Gaussian kernel: σ · n^(−1/6), σ the mean of the two axes' standard
// deviations, at least `floor` metres.
double scott_bandwidth(const std::vector<Point>& points, double floor = 0.05);

// Gaussian KDE on a grid of about `cells` cells along the longer side of the points' box
// (padded by 3 bandwidths); contours by marching squares, joined into polylines. `bandwidth`
// ≤ 0 chooses Scott's. Non-finite points are skipped; fewer than 2 points give no levels.
DensityMap density_contours(const std::vector<Point>& points, const std::vector<double>& masses,
                            double bandwidth = 0, int cells = 96);

}  // namespace dice::render
