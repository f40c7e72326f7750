// An RGBA8 image in memory (row 0 at the top), and the comparisons golden tests need.
#pragma once

#include <cstddef>
#include <cstdint>
#include <vector>

namespace dice::render {

struct Image {
  int width = 0, height = 0;
  std::vector<uint8_t> rgba;  // width × height × 4, straight alpha
  uint8_t* pixel(int x, int y) { return &rgba[(static_cast<size_t>(y) * width + x) * 4]; }
  const uint8_t* pixel(int x, int y) const {
    return &rgba[(static_cast<size_t>(y) * width + x) * 4];
  }
};

struct ImageDiff {
  bool same_size = false;
  int max_channel_difference = 0;
  long pixels_over_tolerance = 0;
  Image visual;  // black where equal, red where over tolerance, grey in between
};
ImageDiff compare_images(const Image& a, const Image& b, int tolerance);

}  // namespace dice::render
