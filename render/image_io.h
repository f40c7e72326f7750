// Images and videos on disk, through OpenCV (PNG by cv::imencode; video by cv::VideoWriter:
// Motion-JPEG .avi always works, H.264 .mp4 where this OpenCV's FFmpeg has an encoder).
#pragma once

#include <memory>
#include <string>

#include "render/image.h"

namespace dice::render {

void write_png(const Image& image, const std::string& path);  // atomic; throws dice::Error
Image read_png(const std::string& path);                       // throws dice::Error

class VideoWriter {
 public:
  // The container follows the extension: .avi (MJPG) or .mp4 (avc1). Throws dice::Error when
  // the codec cannot be opened, naming the alternative. Atomic like every output: the frames go
  // to a temporary, and close() reads it back, counts its frames and only then replaces `path`;
  // a writer destroyed without close() leaves `path` as it was.
  VideoWriter(const std::string& path, int width, int height, double fps);
  ~VideoWriter();
  VideoWriter(const VideoWriter&) = delete;
  VideoWriter& operator=(const VideoWriter&) = delete;
  void write(const Image& frame);
  void close();
  int frames_written() const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace dice::render
