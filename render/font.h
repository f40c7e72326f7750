// The bundled TTF (assets/fonts/DejaVuSans.ttf, compiled into the binary so a figure never
// depends on the working directory): metrics for layout, and glyph atlases for the GL backend.
#pragma once

#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include "render/draw_list.h"

namespace dice::render {

std::vector<uint32_t> decode_utf8(const std::string& text);  // invalid bytes become U+FFFD

struct GlyphQuad {
  float x0, y0, x1, y1;  // pixels, y down
  float u0, v0, u1, v1;  // atlas texture coordinates
};

// One coverage bitmap holding every glyph the figures use, rasterised at one pixel size.
struct GlyphAtlas {
  int pixel_size = 0;
  int width = 0, height = 0;
  std::vector<uint8_t> coverage;  // width × height, row 0 at the top
  struct Glyph {
    float x0, y0, x1, y1;          // offsets from the pen at the baseline, pixels
    float u0, v0, u1, v1;
    float advance;
  };
  std::vector<uint32_t> codepoints;  // sorted, parallel to glyphs
  std::vector<Glyph> glyphs;
  const Glyph* find(uint32_t codepoint) const;
};

class Font {
 public:
  static const Font& default_font();
  ~Font();

  double text_width(const std::string& utf8, double size) const;
  double ascent(double size) const;       // above the baseline, pixels
  double descent(double size) const;      // below the baseline, positive
  double cap_height(double size) const;
  // Where the baseline of `text` starts so that its box sits at `text.position` by its anchor.
  Point baseline_origin(const Text& text) const;
  // Glyph quads of `utf8` at `size`, pen starting at `origin` on the baseline.
  void layout(const GlyphAtlas& atlas, const std::string& utf8, double size, Point origin,
              std::vector<GlyphQuad>& out) const;
  GlyphAtlas build_atlas(int pixel_size) const;

 private:
  Font(const unsigned char* data, size_t size);
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

inline const Font& default_font() { return Font::default_font(); }

}  // namespace dice::render
