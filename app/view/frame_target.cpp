#include "app/view/frame_target.h"

#include <algorithm>
#include <string>

#include "core/base/common.h"

namespace dice::view {

FrameTarget::FrameTarget(const render::GlContext& context) : gl_(render::GlApi::load(context)) {
  GLint max_samples = 0;
  gl_.GetIntegerv(GL_MAX_SAMPLES, &max_samples);
  samples_ = std::min(4, static_cast<int>(max_samples));  // Mesa: more than 4 is incomplete
}

FrameTarget::~FrameTarget() { release(); }

void FrameTarget::release() {
  if (fbo_[0]) gl_.DeleteFramebuffers(kBuffers, fbo_);
  if (colour_[0]) gl_.DeleteRenderbuffers(kBuffers, colour_);
  for (int i = 0; i < kBuffers; ++i) fbo_[i] = colour_[i] = 0;
  width_ = height_ = 0;
  canvas_valid_ = false;
}

void FrameTarget::begin(int width, int height, const render::Color& clear) {
  width = std::max(1, width);
  height = std::max(1, height);
  if (!(clear == clear_)) canvas_valid_ = false;
  clear_ = clear;
  if (width != width_ || height != height_) {
    release();
    gl_.GenFramebuffers(kBuffers, fbo_);
    gl_.GenRenderbuffers(kBuffers, colour_);
    for (int i = 0; i < kBuffers; ++i) {
      gl_.BindRenderbuffer(GL_RENDERBUFFER, colour_[i]);
      if (i == kMsaa && samples_ > 1)
        gl_.RenderbufferStorageMultisample(GL_RENDERBUFFER, samples_, GL_RGBA8, width, height);
      else
        gl_.RenderbufferStorage(GL_RENDERBUFFER, GL_RGBA8, width, height);
      gl_.BindFramebuffer(GL_FRAMEBUFFER, fbo_[i]);
      gl_.FramebufferRenderbuffer(GL_FRAMEBUFFER, GL_COLOR_ATTACHMENT0, GL_RENDERBUFFER,
                                  colour_[i]);
      if (gl_.CheckFramebufferStatus(GL_FRAMEBUFFER) != GL_FRAMEBUFFER_COMPLETE)
        fail("the viewer's frame buffer (" + std::to_string(width) + "×" + std::to_string(height) +
             ", " + std::to_string(i == kMsaa ? samples_ : 1) + " samples) is incomplete");
    }
    width_ = width;
    height_ = height;
  }
  gl_.Disable(GL_SCISSOR_TEST);
}

void FrameTarget::begin_canvas() {
  gl_.BindFramebuffer(GL_FRAMEBUFFER, fbo_[kMsaa]);
  gl_.Viewport(0, 0, width_, height_);
  gl_.Disable(GL_SCISSOR_TEST);
  gl_.ClearColor(clear_.r, clear_.g, clear_.b, clear_.a);
  gl_.Clear(GL_COLOR_BUFFER_BIT);
}

void FrameTarget::end_canvas() {
  gl_.Disable(GL_SCISSOR_TEST);
  gl_.BindFramebuffer(GL_READ_FRAMEBUFFER, fbo_[kMsaa]);
  gl_.BindFramebuffer(GL_DRAW_FRAMEBUFFER, fbo_[kCanvas]);
  gl_.BlitFramebuffer(0, 0, width_, height_, 0, 0, width_, height_, GL_COLOR_BUFFER_BIT,
                      GL_NEAREST);
  canvas_valid_ = true;
}

void FrameTarget::begin_ui() {
  gl_.Disable(GL_SCISSOR_TEST);
  if (canvas_valid_) {
    gl_.BindFramebuffer(GL_READ_FRAMEBUFFER, fbo_[kCanvas]);
    gl_.BindFramebuffer(GL_DRAW_FRAMEBUFFER, fbo_[kFrame]);
    gl_.BlitFramebuffer(0, 0, width_, height_, 0, 0, width_, height_, GL_COLOR_BUFFER_BIT,
                        GL_NEAREST);
    gl_.BindFramebuffer(GL_FRAMEBUFFER, fbo_[kFrame]);
  } else {
    gl_.BindFramebuffer(GL_FRAMEBUFFER, fbo_[kFrame]);
    gl_.ClearColor(clear_.r, clear_.g, clear_.b, clear_.a);
    gl_.Clear(GL_COLOR_BUFFER_BIT);
  }
  gl_.Viewport(0, 0, width_, height_);
}

void FrameTarget::end_and_present() {
  gl_.Disable(GL_SCISSOR_TEST);
  gl_.BindFramebuffer(GL_READ_FRAMEBUFFER, fbo_[kFrame]);
  gl_.BindFramebuffer(GL_DRAW_FRAMEBUFFER, 0);
  gl_.BlitFramebuffer(0, 0, width_, height_, 0, 0, width_, height_, GL_COLOR_BUFFER_BIT,
                      GL_NEAREST);
  gl_.BindFramebuffer(GL_FRAMEBUFFER, 0);
}

render::Image FrameTarget::read() const {
  render::Image image;
  image.width = width_;
  image.height = height_;
  const size_t row = static_cast<size_t>(width_) * 4;
  std::vector<uint8_t> bottom_up(row * height_);
  gl_.BindFramebuffer(GL_READ_FRAMEBUFFER, fbo_[kFrame]);
  gl_.PixelStorei(GL_PACK_ALIGNMENT, 1);
  gl_.ReadPixels(0, 0, width_, height_, GL_RGBA, GL_UNSIGNED_BYTE, bottom_up.data());
  gl_.BindFramebuffer(GL_READ_FRAMEBUFFER, 0);
  image.rgba.resize(bottom_up.size());
  for (int y = 0; y < height_; ++y)  // GL rows come bottom-up
    std::copy_n(&bottom_up[static_cast<size_t>(height_ - 1 - y) * row], row,
                &image.rgba[static_cast<size_t>(y) * row]);
  // The window has no alpha to speak of; a screenshot is opaque like what was on screen.
  for (size_t i = 3; i < image.rgba.size(); i += 4) image.rgba[i] = 255;
  return image;
}

}  // namespace dice::view
