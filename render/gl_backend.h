// Draws a DrawList with OpenGL 3.3 core: every stroke, marker and disc as triangles (one
// buffer upload and few draw calls per frame, batched by clip and kind), text from glyph
// atlases of the bundled font, 4× MSAA resolved by glBlitFramebuffer, read back top-down.
#pragma once

#include <memory>

#include "render/draw_list.h"
#include "render/gl_context.h"
#include "render/image.h"

namespace dice::render {

class GlRenderer {
 public:
  // `context` must outlive the renderer; it is made current here.
  explicit GlRenderer(GlContext& context);
  ~GlRenderer();
  GlRenderer(const GlRenderer&) = delete;
  GlRenderer& operator=(const GlRenderer&) = delete;

  // Renders at round(width × scale) × round(height × scale) pixels into an offscreen MSAA
  // framebuffer and returns the resolved pixels (row 0 at the top).
  Image render(const DrawList& list, double scale = 1.0);

  // Draws into whatever framebuffer is bound (the viewer's window), `scale` device pixels per
  // logical pixel; the caller clears and presents.
  void draw(const DrawList& list, double scale, int framebuffer_width, int framebuffer_height);

  int msaa_samples() const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace dice::render
