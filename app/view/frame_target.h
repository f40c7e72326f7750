// The framebuffer a whole viewer frame is drawn into: the canvas through render::GlRenderer,
// then the ImGui UI, into a 4× MSAA buffer resolved into a plain one. The window shows the
// resolved buffer and screenshots read it, so what is saved is exactly what was shown, with
// the same anti-aliasing as `dice render`.
#pragma once

#include "render/draw_list.h"
#include "render/gl_api.h"
#include "render/image.h"

namespace dice::view {

class FrameTarget {
 public:
  explicit FrameTarget(const render::GlContext& context);
  ~FrameTarget();
  FrameTarget(const FrameTarget&) = delete;
  FrameTarget& operator=(const FrameTarget&) = delete;

  // Binds the MSAA buffer (re-made when the size changes) and clears it.
  void begin(int width, int height, const render::Color& clear);
  // Resolves, then copies the resolved pixels to the window's framebuffer.
  void end_and_present();
  // The resolved pixels of the last frame, row 0 at the top.
  render::Image read() const;

 private:
  void release();
  render::GlApi gl_;
  int width_ = 0, height_ = 0, samples_ = 0;
  GLuint fbo_[2] = {0, 0};  // MSAA, resolved
  GLuint colour_[2] = {0, 0};
};

}  // namespace dice::view
