#include "render/gl_backend.h"

#include <algorithm>
#include <cmath>
#include <map>
#include <string>

#include "core/base/common.h"
#include "render/font.h"
#include "render/gl_api.h"
#include "render/tessellate.h"

namespace dice::render {

GlApi GlApi::load(const GlContext& context) {
  GlApi api;
#define DICE_GL_LOAD(fn_type, fn)                                                      \
  api.fn = reinterpret_cast<fn_type>(context.proc_address("gl" #fn));                  \
  if (!api.fn)                                                                         \
    fail(context.name() + " context (" + context.vendor() + ", " + context.renderer() + \
         ", " + context.version() + ") lacks gl" #fn);
  DICE_GL_FUNCTIONS(DICE_GL_LOAD)
#undef DICE_GL_LOAD
  return api;
}

namespace {

struct SolidVertex {
  float x, y;
  float r, g, b, a;
};
struct TextVertex {
  float x, y, u, v;
  float r, g, b, a;
};

// A run of consecutive items sharing a program, a clip rect and (for text) an atlas.
struct Batch {
  bool text = false;
  int clip = -1;
  int atlas = 0;           // pixel size of the glyph atlas (text only)
  size_t first = 0, count = 0;
};

const char* kSolidVertex = R"(#version 330 core
layout(location = 0) in vec2 position;
layout(location = 1) in vec4 color;
uniform vec2 viewport;
out vec4 v_color;
void main() {
  v_color = color;
  gl_Position = vec4(position.x / viewport.x * 2.0 - 1.0, 1.0 - position.y / viewport.y * 2.0, 0, 1);
}
)";
const char* kSolidFragment = R"(#version 330 core
in vec4 v_color;
out vec4 fragment;
void main() { fragment = v_color; }
)";
const char* kTextVertex = R"(#version 330 core
layout(location = 0) in vec2 position;
layout(location = 1) in vec2 uv;
layout(location = 2) in vec4 color;
uniform vec2 viewport;
out vec2 v_uv;
out vec4 v_color;
void main() {
  v_uv = uv;
  v_color = color;
  gl_Position = vec4(position.x / viewport.x * 2.0 - 1.0, 1.0 - position.y / viewport.y * 2.0, 0, 1);
}
)";
const char* kTextFragment = R"(#version 330 core
in vec2 v_uv;
in vec4 v_color;
uniform sampler2D atlas;
out vec4 fragment;
void main() { fragment = vec4(v_color.rgb, v_color.a * texture(atlas, v_uv).r); }
)";

}  // namespace

struct GlRenderer::Impl {
  GlContext& context;
  GlApi gl;
  GLuint solid_program = 0, text_program = 0;
  GLint solid_viewport = -1, text_viewport = -1, text_sampler = -1;
  GLuint solid_vao = 0, solid_vbo = 0, text_vao = 0, text_vbo = 0;
  int samples = 4;
  struct AtlasTexture {
    GlyphAtlas atlas;
    GLuint texture = 0;
  };
  std::map<int, AtlasTexture> atlases;

  // Per-frame CPU buffers, kept to avoid re-allocating (fresh pages are slow here).
  std::vector<SolidVertex> solid;
  std::vector<TextVertex> text;
  std::vector<Batch> batches;
  std::vector<Point> scratch;
  std::vector<GlyphQuad> quads;
  std::vector<uint8_t> readback;
  double scale = 1;
  Rect bounds;  // the target in device pixels: dashes beyond it are not made
  // Offscreen targets stay allocated between frames of one size (videos, the viewer's
  // exports): a fresh multisampled buffer costs more than drawing into it.
  GLuint fbo[2] = {0, 0}, rbo[2] = {0, 0};
  int target_width = 0, target_height = 0;

  void release_targets() {
    if (fbo[0]) gl.DeleteFramebuffers(2, fbo);
    if (rbo[0]) gl.DeleteRenderbuffers(2, rbo);
    fbo[0] = fbo[1] = rbo[0] = rbo[1] = 0;
    target_width = target_height = 0;
  }

  void ensure_targets(int w, int h) {
    if (w == target_width && h == target_height && fbo[0]) return;
    release_targets();
    // Multisampled colour target to draw into, single-sampled one to resolve into and read.
    gl.GenFramebuffers(2, fbo);
    gl.GenRenderbuffers(2, rbo);
    gl.BindRenderbuffer(GL_RENDERBUFFER, rbo[0]);
    gl.RenderbufferStorageMultisample(GL_RENDERBUFFER, samples, GL_RGBA8, w, h);
    gl.BindFramebuffer(GL_FRAMEBUFFER, fbo[0]);
    gl.FramebufferRenderbuffer(GL_FRAMEBUFFER, GL_COLOR_ATTACHMENT0, GL_RENDERBUFFER, rbo[0]);
    const GLenum status = gl.CheckFramebufferStatus(GL_FRAMEBUFFER);
    gl.BindRenderbuffer(GL_RENDERBUFFER, rbo[1]);
    gl.RenderbufferStorage(GL_RENDERBUFFER, GL_RGBA8, w, h);
    gl.BindFramebuffer(GL_FRAMEBUFFER, fbo[1]);
    gl.FramebufferRenderbuffer(GL_FRAMEBUFFER, GL_COLOR_ATTACHMENT0, GL_RENDERBUFFER, rbo[1]);
    const GLenum status_resolve = gl.CheckFramebufferStatus(GL_FRAMEBUFFER);
    gl.BindFramebuffer(GL_FRAMEBUFFER, 0);
    if (status != GL_FRAMEBUFFER_COMPLETE || status_resolve != GL_FRAMEBUFFER_COMPLETE) {
      release_targets();
      fail("offscreen framebuffer " + std::to_string(w) + "×" + std::to_string(h) + " with " +
           std::to_string(samples) + "× MSAA is incomplete on " + context.renderer());
    }
    target_width = w;
    target_height = h;
  }

  explicit Impl(GlContext& c) : context(c) {
    context.make_current();
    gl = GlApi::load(context);
    solid_program = link(kSolidVertex, kSolidFragment);
    text_program = link(kTextVertex, kTextFragment);
    solid_viewport = gl.GetUniformLocation(solid_program, "viewport");
    text_viewport = gl.GetUniformLocation(text_program, "viewport");
    text_sampler = gl.GetUniformLocation(text_program, "atlas");
    GLint max_samples = 0;
    gl.GetIntegerv(GL_MAX_SAMPLES, &max_samples);
    samples = std::clamp(static_cast<int>(max_samples), 1, 4);  // llvmpipe: 4 is the maximum

    gl.GenVertexArrays(1, &solid_vao);
    gl.GenBuffers(1, &solid_vbo);
    gl.BindVertexArray(solid_vao);
    gl.BindBuffer(GL_ARRAY_BUFFER, solid_vbo);
    gl.EnableVertexAttribArray(0);
    gl.VertexAttribPointer(0, 2, GL_FLOAT, GL_FALSE, sizeof(SolidVertex), nullptr);
    gl.EnableVertexAttribArray(1);
    gl.VertexAttribPointer(1, 4, GL_FLOAT, GL_FALSE, sizeof(SolidVertex),
                           reinterpret_cast<void*>(offsetof(SolidVertex, r)));
    gl.GenVertexArrays(1, &text_vao);
    gl.GenBuffers(1, &text_vbo);
    gl.BindVertexArray(text_vao);
    gl.BindBuffer(GL_ARRAY_BUFFER, text_vbo);
    gl.EnableVertexAttribArray(0);
    gl.VertexAttribPointer(0, 2, GL_FLOAT, GL_FALSE, sizeof(TextVertex), nullptr);
    gl.EnableVertexAttribArray(1);
    gl.VertexAttribPointer(1, 2, GL_FLOAT, GL_FALSE, sizeof(TextVertex),
                           reinterpret_cast<void*>(offsetof(TextVertex, u)));
    gl.EnableVertexAttribArray(2);
    gl.VertexAttribPointer(2, 4, GL_FLOAT, GL_FALSE, sizeof(TextVertex),
                           reinterpret_cast<void*>(offsetof(TextVertex, r)));
    gl.BindVertexArray(0);
    check("setting up the renderer");
  }

  ~Impl() {
    context.make_current();
    release_targets();
    for (auto& [size, a] : atlases) gl.DeleteTextures(1, &a.texture);
    gl.DeleteBuffers(1, &solid_vbo);
    gl.DeleteBuffers(1, &text_vbo);
    gl.DeleteVertexArrays(1, &solid_vao);
    gl.DeleteVertexArrays(1, &text_vao);
    gl.DeleteProgram(solid_program);
    gl.DeleteProgram(text_program);
  }

  void check(const char* what) {
    const GLenum e = gl.GetError();
    if (e != GL_NO_ERROR)
      fail(std::string("OpenGL error ") + std::to_string(e) + " while " + what + " (" +
           context.renderer() + ", " + context.version() + ")");
  }

  GLuint compile(GLenum kind, const char* source) {
    const GLuint s = gl.CreateShader(kind);
    gl.ShaderSource(s, 1, &source, nullptr);
    gl.CompileShader(s);
    GLint ok = 0;
    gl.GetShaderiv(s, GL_COMPILE_STATUS, &ok);
    if (!ok) {
      char log[1024] = {};
      gl.GetShaderInfoLog(s, sizeof log, nullptr, log);
      fail(std::string("GL shader does not compile on ") + context.renderer() + ": " + log);
    }
    return s;
  }

  GLuint link(const char* vs, const char* fs) {
    const GLuint v = compile(GL_VERTEX_SHADER, vs), f = compile(GL_FRAGMENT_SHADER, fs);
    const GLuint p = gl.CreateProgram();
    gl.AttachShader(p, v);
    gl.AttachShader(p, f);
    gl.LinkProgram(p);
    gl.DeleteShader(v);
    gl.DeleteShader(f);
    GLint ok = 0;
    gl.GetProgramiv(p, GL_LINK_STATUS, &ok);
    if (!ok) {
      char log[1024] = {};
      gl.GetProgramInfoLog(p, sizeof log, nullptr, log);
      fail(std::string("GL program does not link on ") + context.renderer() + ": " + log);
    }
    return p;
  }

  AtlasTexture& atlas_for(int pixel_size) {
    auto it = atlases.find(pixel_size);
    if (it != atlases.end()) return it->second;
    AtlasTexture a;
    a.atlas = default_font().build_atlas(pixel_size);
    gl.GenTextures(1, &a.texture);
    gl.BindTexture(GL_TEXTURE_2D, a.texture);
    gl.PixelStorei(GL_UNPACK_ALIGNMENT, 1);
    gl.TexImage2D(GL_TEXTURE_2D, 0, GL_R8, a.atlas.width, a.atlas.height, 0, GL_RED,
                  GL_UNSIGNED_BYTE, a.atlas.coverage.data());
    gl.TexParameteri(GL_TEXTURE_2D, GL_TEXTURE_MIN_FILTER, GL_LINEAR);
    gl.TexParameteri(GL_TEXTURE_2D, GL_TEXTURE_MAG_FILTER, GL_LINEAR);
    gl.TexParameteri(GL_TEXTURE_2D, GL_TEXTURE_WRAP_S, GL_CLAMP_TO_EDGE);
    gl.TexParameteri(GL_TEXTURE_2D, GL_TEXTURE_WRAP_T, GL_CLAMP_TO_EDGE);
    check("uploading a glyph atlas");
    return atlases.emplace(pixel_size, std::move(a)).first->second;
  }

  // ---- building the frame's vertices ----------------------------------------------------

  Batch& batch_for(bool is_text, int clip, int atlas) {
    if (batches.empty() || batches.back().text != is_text || batches.back().clip != clip ||
        batches.back().atlas != atlas) {
      Batch b;
      b.text = is_text;
      b.clip = clip;
      b.atlas = atlas;
      b.first = is_text ? text.size() : solid.size();
      batches.push_back(b);
    }
    return batches.back();
  }

  void emit_triangles(const std::vector<Point>& tris, Color c, int clip) {
    if (tris.empty() || c.a <= 0) return;
    Batch& b = batch_for(false, clip, 0);
    for (const Point& p : tris)
      solid.push_back({static_cast<float>(p.x), static_cast<float>(p.y), c.r, c.g, c.b, c.a});
    b.count += tris.size();
  }

  std::vector<Point> scaled(const std::vector<Point>& pts) const {
    std::vector<Point> out;
    out.reserve(pts.size());
    for (const Point& p : pts) out.push_back({p.x * scale, p.y * scale});
    return out;
  }
  Point scaled(Point p) const { return {p.x * scale, p.y * scale}; }
  std::vector<double> scaled(const std::vector<double>& dash) const {
    std::vector<double> out;
    for (double d : dash) out.push_back(d * scale);
    return out;
  }

  // Lines thinner than a device pixel fade instead of breaking up under MSAA.
  void stroke(const std::vector<Point>& device_points, double width, Color c, Join join, Cap cap,
              const std::vector<double>& dash, bool closed, int clip) {
    double w = width * scale;
    if (w <= 0 || c.a <= 0) return;
    if (w < 1) {
      c.a *= static_cast<float>(w);
      w = 1;
    }
    scratch.clear();
    tessellate_stroke(device_points, w, join, cap, scaled(dash), closed, scratch, &bounds);
    emit_triangles(scratch, c, clip);
  }

  void fill_polygon(const std::vector<Point>& device_points, Color c, int clip) {
    if (device_points.size() < 3 || c.a <= 0) return;
    scratch.clear();
    for (size_t i = 1; i + 1 < device_points.size(); ++i)  // convex shapes only: a fan
      scratch.insert(scratch.end(), {device_points[0], device_points[i], device_points[i + 1]});
    emit_triangles(scratch, c, clip);
  }

  void add(const Polyline& l) {
    stroke(scaled(l.points), l.width, l.color, l.join, l.cap, l.dash, l.closed, l.clip);
  }
  void add(const Marker& m) {
    switch (m.shape) {
      case MarkerShape::circle:
        scratch.clear();
        tessellate_disc(scaled(m.center), 0.5 * m.size * scale, scratch);
        emit_triangles(scratch, m.fill, m.clip);
        if (m.stroke_width > 0)
          stroke(circle_points(scaled(m.center), 0.5 * m.size * scale), m.stroke_width, m.stroke,
                 Join::miter, Cap::butt, {}, true, m.clip);
        break;
      case MarkerShape::square:
      case MarkerShape::triangle: {
        const std::vector<Point> outline = scaled(marker_outline(m));
        fill_polygon(outline, m.fill, m.clip);
        if (m.stroke_width > 0)
          stroke(outline, m.stroke_width, m.stroke, Join::miter, Cap::butt, {}, true, m.clip);
        break;
      }
      case MarkerShape::cross:
        for (const auto& s : cross_strokes(m))
          stroke(scaled(s), std::max(m.stroke_width, 1.0), m.stroke, Join::miter, Cap::butt, {},
                 false, m.clip);
        break;
    }
  }
  void add(const Arrow& a) {
    const ArrowGeometry g = arrow_geometry(a);
    stroke(scaled(std::vector<Point>{a.from, g.shaft_end}), a.width, a.color, Join::miter,
           Cap::butt, {}, false, a.clip);
    fill_polygon(scaled(std::vector<Point>{g.head[0], g.head[1], g.head[2]}), a.color, a.clip);
  }
  void add(const Circle& c) {
    if (c.fill.a > 0) {
      scratch.clear();
      tessellate_disc(scaled(c.center), c.radius * scale, scratch);
      emit_triangles(scratch, c.fill, c.clip);
    }
    if (c.stroke_width > 0)
      stroke(circle_points(scaled(c.center), c.radius * scale), c.stroke_width, c.stroke,
             Join::miter, Cap::butt, c.dash, true, c.clip);
  }
  void add(const FilledRect& r) {
    const Rect& q = r.rect;
    const std::vector<Point> corners =
        scaled(std::vector<Point>{{q.x, q.y}, {q.x + q.w, q.y}, {q.x + q.w, q.y + q.h}, {q.x, q.y + q.h}});
    fill_polygon(corners, r.fill, r.clip);
    if (r.stroke_width > 0)
      stroke(corners, r.stroke_width, r.stroke, Join::miter, Cap::butt, {}, true, r.clip);
  }
  void add(const Text& t) {
    if (t.text.empty() || t.color.a <= 0) return;
    const double device_size = t.size * scale;
    const int pixel_size = std::clamp(static_cast<int>(std::lround(device_size)), 4, 256);
    AtlasTexture& a = atlas_for(pixel_size);
    quads.clear();
    default_font().layout(a.atlas, t.text, device_size, scaled(default_font().baseline_origin(t)),
                          quads);
    Batch& b = batch_for(true, t.clip, pixel_size);
    const Color c = t.color;
    for (const GlyphQuad& q : quads) {
      const TextVertex v00{q.x0, q.y0, q.u0, q.v0, c.r, c.g, c.b, c.a};
      const TextVertex v10{q.x1, q.y0, q.u1, q.v0, c.r, c.g, c.b, c.a};
      const TextVertex v11{q.x1, q.y1, q.u1, q.v1, c.r, c.g, c.b, c.a};
      const TextVertex v01{q.x0, q.y1, q.u0, q.v1, c.r, c.g, c.b, c.a};
      text.insert(text.end(), {v00, v10, v11, v00, v11, v01});
    }
    b.count += quads.size() * 6;
  }
  void add(const ColorBar& bar) {
    for (const Item& i : expand_color_bar(bar)) add_item(i);
  }
  void add_item(const Item& item) {
    std::visit([&](const auto& v) { add(v); }, item);
  }

  void build(const DrawList& list, double s) {
    scale = s;
    bounds = Rect{0, 0, list.width * s, list.height * s};
    solid.clear();
    text.clear();
    batches.clear();
    for (const Item& item : list.items) add_item(item);
  }

  void draw_batches(const DrawList& list, int fb_width, int fb_height) {
    gl.Viewport(0, 0, fb_width, fb_height);
    gl.Enable(GL_BLEND);
    gl.BlendFuncSeparate(GL_SRC_ALPHA, GL_ONE_MINUS_SRC_ALPHA, GL_ONE, GL_ONE_MINUS_SRC_ALPHA);
    gl.BindBuffer(GL_ARRAY_BUFFER, solid_vbo);
    gl.BufferData(GL_ARRAY_BUFFER, static_cast<GLsizeiptr>(solid.size() * sizeof(SolidVertex)),
                  solid.data(), GL_STREAM_DRAW);
    gl.BindBuffer(GL_ARRAY_BUFFER, text_vbo);
    gl.BufferData(GL_ARRAY_BUFFER, static_cast<GLsizeiptr>(text.size() * sizeof(TextVertex)),
                  text.data(), GL_STREAM_DRAW);
    gl.UseProgram(solid_program);
    gl.Uniform2f(solid_viewport, static_cast<float>(fb_width), static_cast<float>(fb_height));
    gl.UseProgram(text_program);
    gl.Uniform2f(text_viewport, static_cast<float>(fb_width), static_cast<float>(fb_height));
    gl.Uniform1i(text_sampler, 0);
    gl.ActiveTexture(GL_TEXTURE0);
    for (const Batch& b : batches) {
      if (b.count == 0) continue;
      if (b.clip >= 0 && b.clip < static_cast<int>(list.panels.size())) {
        // GL's scissor origin is the bottom-left corner; ours is the top-left.
        const Rect& v = list.panels[b.clip].viewport;
        const int x0 = static_cast<int>(std::floor(v.x * scale));
        const int x1 = static_cast<int>(std::ceil((v.x + v.w) * scale));
        const int y0 = static_cast<int>(std::floor(v.y * scale));
        const int y1 = static_cast<int>(std::ceil((v.y + v.h) * scale));
        gl.Enable(GL_SCISSOR_TEST);
        gl.Scissor(x0, fb_height - y1, x1 - x0, y1 - y0);
      } else {
        gl.Disable(GL_SCISSOR_TEST);
      }
      if (b.text) {
        gl.UseProgram(text_program);
        gl.BindVertexArray(text_vao);
        gl.BindTexture(GL_TEXTURE_2D, atlas_for(b.atlas).texture);
      } else {
        gl.UseProgram(solid_program);
        gl.BindVertexArray(solid_vao);
      }
      gl.DrawArrays(GL_TRIANGLES, static_cast<GLint>(b.first), static_cast<GLsizei>(b.count));
    }
    gl.Disable(GL_SCISSOR_TEST);
    gl.BindVertexArray(0);
    gl.UseProgram(0);
    check("drawing");
  }
};

GlRenderer::GlRenderer(GlContext& context) : impl_(std::make_unique<Impl>(context)) {}
GlRenderer::~GlRenderer() = default;

int GlRenderer::msaa_samples() const { return impl_->samples; }

void GlRenderer::draw(const DrawList& list, double scale, int fb_width, int fb_height) {
  impl_->build(list, scale);
  impl_->draw_batches(list, fb_width, fb_height);
}

Image GlRenderer::render(const DrawList& list, double scale) {
  Impl& r = *impl_;
  GlApi& gl = r.gl;
  r.context.make_current();
  const int w = static_cast<int>(std::lround(list.width * scale));
  const int h = static_cast<int>(std::lround(list.height * scale));
  GLint max_size = 0;
  gl.GetIntegerv(GL_MAX_RENDERBUFFER_SIZE, &max_size);
  if (w < 1 || h < 1 || w > max_size || h > max_size)
    fail("image size " + std::to_string(w) + "×" + std::to_string(h) + " is outside 1…" +
         std::to_string(max_size) + " pixels (" + r.context.renderer() + ")");
  r.build(list, scale);

  r.ensure_targets(w, h);
  gl.BindFramebuffer(GL_FRAMEBUFFER, r.fbo[0]);
  const Color& bg = list.background;
  gl.ClearColor(bg.r, bg.g, bg.b, bg.a);
  gl.Clear(GL_COLOR_BUFFER_BIT);
  r.draw_batches(list, w, h);

  gl.BindFramebuffer(GL_READ_FRAMEBUFFER, r.fbo[0]);
  gl.BindFramebuffer(GL_DRAW_FRAMEBUFFER, r.fbo[1]);
  gl.BlitFramebuffer(0, 0, w, h, 0, 0, w, h, GL_COLOR_BUFFER_BIT, GL_NEAREST);
  gl.BindFramebuffer(GL_READ_FRAMEBUFFER, r.fbo[1]);
  Image image;
  image.width = w;
  image.height = h;
  image.rgba.resize(static_cast<size_t>(w) * h * 4);
  std::vector<uint8_t>& bottom_up = r.readback;
  bottom_up.resize(image.rgba.size());
  gl.PixelStorei(GL_PACK_ALIGNMENT, 1);
  gl.ReadPixels(0, 0, w, h, GL_RGBA, GL_UNSIGNED_BYTE, bottom_up.data());
  gl.BindFramebuffer(GL_FRAMEBUFFER, 0);
  r.check("reading back the image");
  const size_t row = static_cast<size_t>(w) * 4;  // GL rows come bottom-up: flip
  for (int y = 0; y < h; ++y)
    std::copy_n(&bottom_up[static_cast<size_t>(h - 1 - y) * row], row, &image.rgba[y * row]);
  return image;
}

}  // namespace dice::render
