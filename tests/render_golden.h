// Golden-image checks for the GL backend, shared by the gallery and the layout tests: one OSMesa
// context for the whole test binary, and a per-pixel comparison with a committed reference.
// DICE_UPDATE_GOLDEN=1 rewrites the reference instead of comparing.
#pragma once

#include <catch2/catch.hpp>
#include <cstdlib>
#include <memory>
#include <string>

#include "core/base/common.h"
#include "render/gl_context.h"
#include "render/image.h"
#include "render/image_io.h"

inline dice::render::GlContext& shared_context() {
  static std::unique_ptr<dice::render::GlContext> context = dice::render::create_osmesa_context();
  return *context;
}

inline bool updating_golden() {
  const char* update = std::getenv("DICE_UPDATE_GOLDEN");
  return update && std::string(update) == "1";
}

// Compares `image` with tests/golden/NAME.png. Mesa/LLVM versions rasterise edges a little
// differently: a pixel fails when a channel differs by more than 24, and the check fails when
// more than 0.2 % of the pixels do, so a shifted or missing primitive always shows. On failure
// NAME.actual.png and NAME.diff.png (red = over the tolerance) go to the working directory.
inline void check_golden(const dice::render::Image& image, const std::string& name) {
  using namespace dice::render;
  const std::string golden = std::string(DICE_GOLDEN_DIR) + "/" + name + ".png";
  if (updating_golden()) {
    write_png(image, golden);
    WARN("golden image rewritten: " << golden);
    return;
  }
  Image reference;
  try {
    reference = read_png(golden);
  } catch (const dice::Error& e) {
    FAIL(e.what() << " (run with DICE_UPDATE_GOLDEN=1 to create it)");
  }
  const ImageDiff diff = compare_images(image, reference, 24);
  REQUIRE(diff.same_size);
  const long allowed = image.width * image.height / 500;  // 0.2 % of the pixels
  if (diff.pixels_over_tolerance > allowed) {
    write_png(image, name + ".actual.png");
    write_png(diff.visual, name + ".diff.png");
  }
  INFO(name << ": " << diff.pixels_over_tolerance << " pixels over tolerance (allowed " << allowed
            << "), max channel difference " << diff.max_channel_difference << "; see " << name
            << ".diff.png");
  CHECK(diff.pixels_over_tolerance <= allowed);
}
