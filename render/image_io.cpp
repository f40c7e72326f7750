#include "render/image_io.h"

#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <opencv2/videoio.hpp>

#include "core/base/common.h"

namespace dice::render {
namespace {

std::string extension_of(const std::string& path) {
  const size_t dot = path.find_last_of('.');
  const size_t slash = path.find_last_of('/');
  if (dot == std::string::npos || (slash != std::string::npos && dot < slash)) return "";
  std::string e = path.substr(dot);
  for (char& c : e) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
  return e;
}

cv::Mat to_bgr(const Image& image, bool keep_alpha) {
  cv::Mat rgba(image.height, image.width, CV_8UC4, const_cast<uint8_t*>(image.rgba.data()));
  cv::Mat out;
  cv::cvtColor(rgba, out, keep_alpha ? cv::COLOR_RGBA2BGRA : cv::COLOR_RGBA2BGR);
  return out;
}

}  // namespace

void write_png(const Image& image, const std::string& path) {
  if (image.width < 1 || image.height < 1) fail(path + ": refusing to write an empty image");
  std::vector<uint8_t> bytes;
  if (!cv::imencode(".png", to_bgr(image, true), bytes)) fail(path + ": PNG encoding failed");
  write_file_atomic(path, std::string(bytes.begin(), bytes.end()));
}

Image read_png(const std::string& path) {
  const cv::Mat bgra = cv::imread(path, cv::IMREAD_UNCHANGED);
  if (bgra.empty()) fail(path + ": cannot read it as an image");
  cv::Mat rgba;
  if (bgra.channels() == 4) cv::cvtColor(bgra, rgba, cv::COLOR_BGRA2RGBA);
  else if (bgra.channels() == 3) cv::cvtColor(bgra, rgba, cv::COLOR_BGR2RGBA);
  else cv::cvtColor(bgra, rgba, cv::COLOR_GRAY2RGBA);
  if (rgba.depth() != CV_8U) fail(path + ": only 8-bit images are supported");
  Image image;
  image.width = rgba.cols;
  image.height = rgba.rows;
  image.rgba.resize(static_cast<size_t>(rgba.cols) * rgba.rows * 4);
  for (int y = 0; y < rgba.rows; ++y)
    std::copy_n(rgba.ptr<uint8_t>(y), rgba.cols * 4, &image.rgba[static_cast<size_t>(y) * rgba.cols * 4]);
  return image;
}

struct VideoWriter::Impl {
  explicit Impl(const std::string& out, const std::string& ext) : temporary(out, ext) {}
  TemporaryOutput temporary;
  cv::VideoWriter writer;
  std::string path;
  int width = 0, height = 0, frames = 0;
};

namespace {
// Frames a finished video file holds, read back by the reader of its container (-1: unreadable).
int count_frames(const std::string& path, const std::string& ext) {
  cv::VideoCapture reader;
  const bool open = ext == ".avi" ? reader.open(path, cv::CAP_OPENCV_MJPEG) || reader.open(path)
                                  : reader.open(path, cv::CAP_FFMPEG);
  if (!open) return -1;
  int frames = 0;
  while (reader.grab()) ++frames;
  return frames;
}
}  // namespace

VideoWriter::VideoWriter(const std::string& path, int width, int height, double fps)
    : impl_() {
  if (!(fps > 0) || fps > 240) fail("--fps: " + std::to_string(fps) + " is not in (0, 240]");
  const std::string ext = extension_of(path);
  if (ext != ".avi" && ext != ".mp4")
    fail(path + ": video files must end in .avi (MJPG) or .mp4 (H.264)");
  // OpenCV writes the frames to a temporary with the same extension (it picks the container by
  // it); close() checks the file and only then puts it where the old one was.
  impl_ = std::make_unique<Impl>(path, ext);
  impl_->path = path;
  impl_->width = width;
  impl_->height = height;
  const std::string& file = impl_->temporary.path();
  bool ok = false;
  if (ext == ".avi") {
    // OpenCV's built-in MJPEG writer needs no FFmpeg, so .avi always works.
    ok = impl_->writer.open(file, cv::CAP_OPENCV_MJPEG, cv::VideoWriter::fourcc('M', 'J', 'P', 'G'),
                            fps, cv::Size(width, height), true);
    if (!ok)
      ok = impl_->writer.open(file, cv::VideoWriter::fourcc('M', 'J', 'P', 'G'), fps,
                              cv::Size(width, height), true);
  } else {
    ok = impl_->writer.open(file, cv::CAP_FFMPEG, cv::VideoWriter::fourcc('a', 'v', 'c', '1'), fps,
                            cv::Size(width, height), true);
    if (!ok) fail(path + ": this OpenCV cannot write H.264 (avc1) .mp4; write .avi (MJPG) instead");
  }
  if (!ok) fail(path + ": cannot open a video writer (is the folder writable?)");
}

VideoWriter::~VideoWriter() {
  if (impl_ && impl_->writer.isOpened()) impl_->writer.release();
}

void VideoWriter::write(const Image& frame) {
  if (frame.width != impl_->width || frame.height != impl_->height)
    fail(impl_->path + ": frame " + std::to_string(impl_->frames) + " is " +
         std::to_string(frame.width) + "×" + std::to_string(frame.height) + ", the video is " +
         std::to_string(impl_->width) + "×" + std::to_string(impl_->height));
  impl_->writer.write(to_bgr(frame, false));
  ++impl_->frames;
}

void VideoWriter::close() {
  if (!impl_->writer.isOpened()) return;
  impl_->writer.release();
  // OpenCV reports no write error (a full disk gave an empty .avi and no complaint): the file
  // counts only when its container reads back with every frame.
  const int found = count_frames(impl_->temporary.path(), extension_of(impl_->path));
  if (found != impl_->frames)
    fail(impl_->path + ": the video did not write completely (" +
         (found < 0 ? std::string("unreadable") : std::to_string(found) + " of " +
                                                      std::to_string(impl_->frames) + " frames") +
         " read back; is the disk full?); the old file, if any, is unchanged");
  impl_->temporary.publish();
}

int VideoWriter::frames_written() const { return impl_->frames; }

}  // namespace dice::render
