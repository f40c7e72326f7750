#include "render/font.h"

#include <algorithm>
#include <cmath>
#include <stdexcept>

#define STB_TRUETYPE_IMPLEMENTATION
#define STBTT_STATIC
#include <stb/stb_truetype.h>

extern "C" const unsigned char dice_render_font_ttf[];
extern "C" const unsigned char dice_render_font_ttf_end[];

namespace dice::render {

std::vector<uint32_t> decode_utf8(const std::string& s) {
  std::vector<uint32_t> out;
  for (size_t i = 0; i < s.size();) {
    const unsigned char c = static_cast<unsigned char>(s[i]);
    int extra = c < 0x80 ? 0 : (c >> 5) == 6 ? 1 : (c >> 4) == 14 ? 2 : (c >> 3) == 30 ? 3 : -1;
    if (extra < 0 || i + extra >= s.size() + (extra == 0)) {
      out.push_back(0xFFFD);
      ++i;
      continue;
    }
    uint32_t cp = extra == 0 ? c : c & (0x3F >> extra);
    bool ok = true;
    for (int k = 1; k <= extra; ++k) {
      const unsigned char d = static_cast<unsigned char>(s[i + k]);
      if ((d >> 6) != 2) ok = false;
      cp = (cp << 6) | (d & 0x3F);
    }
    out.push_back(ok ? cp : 0xFFFD);
    i += ok ? extra + 1 : 1;
  }
  return out;
}

const GlyphAtlas::Glyph* GlyphAtlas::find(uint32_t cp) const {
  auto it = std::lower_bound(codepoints.begin(), codepoints.end(), cp);
  if (it == codepoints.end() || *it != cp) return nullptr;
  return &glyphs[it - codepoints.begin()];
}

struct Font::Impl {
  stbtt_fontinfo info;
  int ascent = 0, descent = 0, line_gap = 0, cap_height = 0, units_per_em = 1;
};

Font::Font(const unsigned char* data, size_t size) : impl_(new Impl) {
  if (size < 12 || !stbtt_InitFont(&impl_->info, data, stbtt_GetFontOffsetForIndex(data, 0)))
    throw std::runtime_error("the bundled font (assets/fonts/DejaVuSans.ttf) is not a valid TTF");
  stbtt_GetFontVMetrics(&impl_->info, &impl_->ascent, &impl_->descent, &impl_->line_gap);
  impl_->units_per_em = static_cast<int>(
      std::lround(1.0 / stbtt_ScaleForMappingEmToPixels(&impl_->info, 1.0f)));
  int x0, y0, x1, y1;  // cap height from the box of 'H'
  impl_->cap_height = stbtt_GetCodepointBox(&impl_->info, 'H', &x0, &y0, &x1, &y1)
                          ? y1
                          : static_cast<int>(0.73 * impl_->units_per_em);
}

Font::~Font() = default;

const Font& Font::default_font() {
  static const Font font(dice_render_font_ttf,
                         static_cast<size_t>(dice_render_font_ttf_end - dice_render_font_ttf));
  return font;
}

double Font::text_width(const std::string& utf8, double size) const {
  const double scale = size / impl_->units_per_em;
  double w = 0;
  for (uint32_t cp : decode_utf8(utf8)) {
    int advance, lsb;
    stbtt_GetCodepointHMetrics(&impl_->info, static_cast<int>(cp), &advance, &lsb);
    w += advance * scale;
  }
  return w;
}

double Font::ascent(double size) const { return size * impl_->ascent / impl_->units_per_em; }
double Font::descent(double size) const { return -size * impl_->descent / impl_->units_per_em; }
double Font::cap_height(double size) const {
  return size * impl_->cap_height / impl_->units_per_em;
}

Point Font::baseline_origin(const Text& t) const {
  const double w = text_width(t.text, t.size);
  double x = t.position.x, y = t.position.y;
  switch (t.anchor) {
    case Anchor::top: case Anchor::center: case Anchor::bottom: x -= 0.5 * w; break;
    case Anchor::top_right: case Anchor::right: case Anchor::bottom_right: x -= w; break;
    default: break;
  }
  // Vertical centring on the cap height looks centred for labels (digits and capitals);
  // top and bottom use the cap height and the descent so boxes hug what is drawn.
  switch (t.anchor) {
    case Anchor::top_left: case Anchor::top: case Anchor::top_right: y += cap_height(t.size); break;
    case Anchor::left: case Anchor::center: case Anchor::right: y += 0.5 * cap_height(t.size); break;
    default: y -= descent(t.size); break;
  }
  return {x, y};
}

void Font::layout(const GlyphAtlas& atlas, const std::string& utf8, double size, Point origin,
                  std::vector<GlyphQuad>& out) const {
  const double k = size / atlas.pixel_size;
  const double scale = size / impl_->units_per_em;
  double pen = origin.x;
  for (uint32_t cp : decode_utf8(utf8)) {
    const GlyphAtlas::Glyph* g = atlas.find(cp);
    if (!g) g = atlas.find('?');
    int advance, lsb;
    stbtt_GetCodepointHMetrics(&impl_->info, static_cast<int>(cp), &advance, &lsb);
    if (g && g->x1 > g->x0) {
      out.push_back({static_cast<float>(pen + k * g->x0), static_cast<float>(origin.y + k * g->y0),
                     static_cast<float>(pen + k * g->x1), static_cast<float>(origin.y + k * g->y1),
                     g->u0, g->v0, g->u1, g->v1});
    }
    pen += advance * scale;  // the same advance as text_width, so anchors match what is drawn
  }
}

namespace {

// Latin, Greek, combining accents (x̂), punctuation (′ – —), sub/superscripts, arrows, maths.
constexpr uint32_t kRanges[][2] = {{0x20, 0x7E},     {0xA0, 0x17F},    {0x300, 0x36F},
                                   {0x370, 0x3CF},   {0x2010, 0x2044}, {0x2070, 0x209C},
                                   {0x2190, 0x21FF}, {0x2200, 0x22FF}, {0xFFFD, 0xFFFD}};

}  // namespace

GlyphAtlas Font::build_atlas(int pixel_size) const {
  if (pixel_size < 1 || pixel_size > 512) throw std::runtime_error("glyph atlas size out of range");
  // One pack range listing every codepoint: stb_truetype (Debian's version) remembers the
  // index of the missing-glyph box per call but applies it inside whichever range it is in,
  // which reads past the end of a shorter range's array (ASan caught it). A single range keeps
  // that index valid.
  std::vector<int> codepoints;
  for (const auto& r : kRanges)
    for (uint32_t c = r[0]; c <= r[1]; ++c) codepoints.push_back(static_cast<int>(c));
  std::vector<stbtt_packedchar> packed(codepoints.size());
  stbtt_pack_range range{};
  range.font_size = STBTT_POINT_SIZE(static_cast<float>(pixel_size));
  range.array_of_unicode_codepoints = codepoints.data();
  range.num_chars = static_cast<int>(codepoints.size());
  range.chardata_for_range = packed.data();
  // Horizontal oversampling sharpens small text; grow the bitmap until everything fits.
  const int oversample = pixel_size < 40 ? 2 : 1;
  for (int side = 256; side <= 8192; side *= 2) {
    GlyphAtlas atlas;
    atlas.pixel_size = pixel_size;
    atlas.width = side;
    atlas.height = side;
    atlas.coverage.assign(static_cast<size_t>(side) * side, 0);
    stbtt_pack_context pc;
    if (!stbtt_PackBegin(&pc, atlas.coverage.data(), side, side, 0, 1, nullptr)) continue;
    stbtt_PackSetOversampling(&pc, oversample, 1);
    const int ok = stbtt_PackFontRanges(&pc, impl_->info.data, 0, &range, 1);
    stbtt_PackEnd(&pc);
    if (!ok) continue;
    const float iw = 1.f / side;
    for (size_t c = 0; c < packed.size(); ++c) {
      const stbtt_packedchar& p = packed[c];
      atlas.codepoints.push_back(static_cast<uint32_t>(codepoints[c]));
      atlas.glyphs.push_back({p.xoff, p.yoff, p.xoff2, p.yoff2, p.x0 * iw, p.y0 * iw, p.x1 * iw,
                              p.y1 * iw, p.xadvance});
    }
    return atlas;
  }
  throw std::runtime_error("glyph atlas does not fit 8192×8192 at " +
                           std::to_string(pixel_size) + " px");
}

}  // namespace dice::render
