// Checks that a screenshot is a real picture: the expected size and not one flat colour.
// Used by the dice-view smoke test (a shell script cannot look inside a PNG portably).
#include <cstdio>
#include <cstdlib>
#include <exception>

#include "render/image_io.h"

int main(int argc, char** argv) {
  if (argc != 4) {
    std::fprintf(stderr, "usage: dice_png_check FILE WIDTH HEIGHT\n");
    return 2;
  }
  try {
    const dice::render::Image image = dice::render::read_png(argv[1]);
    const int want_w = std::atoi(argv[2]), want_h = std::atoi(argv[3]);
    if (image.width != want_w || image.height != want_h) {
      std::fprintf(stderr, "%s: %d×%d, expected %d×%d\n", argv[1], image.width, image.height,
                   want_w, want_h);
      return 1;
    }
    // Luma variance over all pixels: a blank or single-colour frame has (near) none.
    double sum = 0, sum2 = 0;
    const size_t n = static_cast<size_t>(image.width) * image.height;
    for (size_t i = 0; i < n; ++i) {
      const uint8_t* p = &image.rgba[i * 4];
      const double y = 0.2126 * p[0] + 0.7152 * p[1] + 0.0722 * p[2];
      sum += y;
      sum2 += y * y;
    }
    const double mean = sum / n, variance = sum2 / n - mean * mean;
    std::printf("%s: %d×%d, mean luma %.1f, variance %.1f\n", argv[1], image.width, image.height,
                mean, variance);
    if (variance < 100) {
      std::fprintf(stderr, "%s looks blank (luma variance %.1f < 100)\n", argv[1], variance);
      return 1;
    }
    return 0;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "%s\n", e.what());
    return 1;
  }
}
