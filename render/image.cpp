#include "render/image.h"

#include <algorithm>
#include <cstdlib>

namespace dice::render {

ImageDiff compare_images(const Image& a, const Image& b, int tolerance) {
  ImageDiff d;
  d.same_size = a.width == b.width && a.height == b.height &&
                a.rgba.size() == b.rgba.size();
  if (!d.same_size) return d;
  d.visual.width = a.width;
  d.visual.height = a.height;
  d.visual.rgba.assign(a.rgba.size(), 0);
  for (int y = 0; y < a.height; ++y) {
    for (int x = 0; x < a.width; ++x) {
      const uint8_t *p = a.pixel(x, y), *q = b.pixel(x, y);
      int worst = 0;
      for (int c = 0; c < 4; ++c) worst = std::max(worst, std::abs(int(p[c]) - int(q[c])));
      d.max_channel_difference = std::max(d.max_channel_difference, worst);
      uint8_t* v = d.visual.pixel(x, y);
      v[3] = 255;
      if (worst > tolerance) {
        ++d.pixels_over_tolerance;
        v[0] = 255;
      } else if (worst > 0) {
        v[0] = v[1] = v[2] = static_cast<uint8_t>(64 + 128 * worst / std::max(tolerance, 1));
      }
    }
  }
  return d;
}

}  // namespace dice::render
