// The framebuffers a viewer frame is drawn into. The canvas (render::GlRenderer) is drawn into
// a 4× MSAA buffer and resolved into a canvas layer, only when its draw list changed; every
// frame copies that layer into the frame buffer and draws the ImGui UI over it (ImGui
// anti-aliases its own shapes), then shows the frame. Screenshots read the frame buffer, so
// what is saved is exactly what was shown, the canvas with the same anti-aliasing as
// `dice render`. On a software rasteriser (llvmpipe) an unchanged canvas costs one copy
// instead of a multisampled redraw (docs/performance.md, "The viewer").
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

  // Makes the buffers for this size (re-made when it changes, which empties the canvas layer).
  void begin(int width, int height, const render::Color& clear);
  // Whether the canvas layer holds a drawing of this size.
  bool canvas_valid() const { return canvas_valid_; }
  // Binds the MSAA buffer, cleared, for the canvas to be drawn into; end_canvas resolves it into
  // the canvas layer.
  void begin_canvas();
  void end_canvas();
  // Forgets the canvas layer (nothing to show: the frame shows the clear colour).
  void clear_canvas() { canvas_valid_ = false; }
  // Starts the frame buffer from the canvas layer (or the clear colour) and binds it for the UI.
  void begin_ui();
  // Copies the frame to the window's framebuffer.
  void end_and_present();
  // The pixels of the last frame, row 0 at the top.
  render::Image read() const;

 private:
  void release();
  render::GlApi gl_;
  int width_ = 0, height_ = 0, samples_ = 0;
  render::Color clear_;
  bool canvas_valid_ = false;
  enum { kMsaa, kCanvas, kFrame, kBuffers };
  GLuint fbo_[kBuffers] = {0, 0, 0};
  GLuint colour_[kBuffers] = {0, 0, 0};
};

}  // namespace dice::view
