// The GL backend headless: the gallery (every primitive) against a committed golden image.
// DICE_UPDATE_GOLDEN=1 rewrites tests/golden/gallery.png and screenshots/gallery.png instead.
#include <catch2/catch.hpp>
#include <string>

#include "render/gallery.h"
#include "render/gl_backend.h"
#include "render_golden.h"

#include <filesystem>
#include <opencv2/videoio.hpp>

#include "core/base/common.h"

using namespace dice::render;

TEST_CASE("OSMesa gives a 3.3+ core context and names it", "[render][gl]") {
  GlContext& c = shared_context();
  int major = 0, minor = 0;
  REQUIRE(parse_gl_version(c.version(), major, minor));
  CHECK(major * 10 + minor >= 33);
  CHECK_FALSE(c.renderer().empty());
  CHECK(c.name() == "OSMesa");
  int a = 0, b = 0;
  CHECK_FALSE(parse_gl_version("OpenGL ES", a, b));
}

TEST_CASE("rendering is top-down, sized by scale, and draws the background", "[render][gl]") {
  GlRenderer renderer(shared_context());
  DrawList list;
  list.width = 40;
  list.height = 30;
  list.background = {0, 0, 1, 1};
  list.add(FilledRect{{0, 0, 40, 10}, {1, 0, 0, 1}, {}, 0, -1});  // a red band at the top
  const Image image = renderer.render(list, 2.0);
  REQUIRE(image.width == 80);
  REQUIRE(image.height == 60);
  const uint8_t* top = image.pixel(40, 5);
  const uint8_t* bottom = image.pixel(40, 55);
  CHECK(int(top[0]) == 255);
  CHECK(int(top[2]) == 0);
  CHECK(int(bottom[0]) == 0);
  CHECK(int(bottom[2]) == 255);
  CHECK(int(bottom[3]) == 255);
}

TEST_CASE("the panel clip rect bounds what is drawn in it", "[render][gl]") {
  GlRenderer renderer(shared_context());
  DrawList list;
  list.width = 100;
  list.height = 100;
  Panel p;
  p.viewport = {20, 20, 40, 40};
  const int id = list.add_panel(p);
  list.add(Polyline{{{0, 50}, {100, 50}}, 6, {0, 0, 0, 1}, {}, Cap::butt, Join::miter, false, id});
  const Image image = renderer.render(list);
  CHECK(int(image.pixel(40, 50)[0]) < 10);   // inside the panel: drawn
  CHECK(int(image.pixel(10, 50)[0]) == 255);  // outside: clipped away
  CHECK(int(image.pixel(80, 50)[0]) == 255);
}

TEST_CASE("the gallery matches its golden image", "[render][gl][golden]") {
  GlRenderer renderer(shared_context());
  const Image image = renderer.render(gallery_draw_list(), 1.0);
  check_golden(image, "gallery");
  if (updating_golden())
    write_png(renderer.render(gallery_draw_list(), 2.0),
              std::string(DICE_SCREENSHOT_DIR) + "/gallery.png");
}

TEST_CASE("videos read back with every frame (MJPG .avi)", "[render][video]") {
  GlRenderer renderer(shared_context());
  VideoWriter video("render_test_video.avi", 64, 48, 5);
  for (int f = 0; f < 3; ++f) {
    DrawList list;
    list.width = 64;
    list.height = 48;
    list.background = f == 1 ? Color{1, 0, 0, 1} : Color{0, 0, 1, 1};
    video.write(renderer.render(list));
  }
  CHECK_THROWS_WITH(video.write(Image{8, 8, std::vector<uint8_t>(256)}), Catch::Contains("8×8"));
  video.close();
  CHECK(video.frames_written() == 3);
  cv::VideoCapture capture("render_test_video.avi");
  REQUIRE(capture.isOpened());
  cv::Mat frame;
  int frames = 0;
  while (capture.read(frame)) {
    const cv::Vec3b bgr = frame.at<cv::Vec3b>(24, 32);
    if (frames == 1) CHECK(int(bgr[2]) > 200);   // red
    else CHECK(int(bgr[0]) > 200);               // blue
    ++frames;
  }
  CHECK(frames == 3);
  CHECK_THROWS_WITH(VideoWriter("x.gif", 8, 8, 5), Catch::Contains(".avi"));
}

TEST_CASE("a video replaces the old file only once it is complete", "[render][video]") {
  namespace fs = std::filesystem;
  const std::string dir = "render_test_video_atomic";
  fs::remove_all(dir);
  fs::create_directories(dir);
  const std::string path = dir + "/steps.avi";
  dice::write_file_atomic(path, "the old video");
  const auto only_the_output = [&] {
    int entries = 0;
    for (const auto& entry : fs::directory_iterator(dir)) (void)entry, ++entries;
    return entries == 1;
  };
  GlRenderer renderer(shared_context());
  DrawList list;
  list.width = 32;
  list.height = 24;
  {
    // A render that stops part way (an error, a kill): the writer goes without close().
    VideoWriter video(path, 32, 24, 5);
    video.write(renderer.render(list));
    CHECK(dice::read_file(path) == "the old video");
  }
  CHECK(dice::read_file(path) == "the old video");
  CHECK(only_the_output());
  // The frames go to a temporary that keeps the extension (OpenCV picks the container by it).
  VideoWriter video(path, 32, 24, 5);
  for (int f = 0; f < 2; ++f) video.write(renderer.render(list));
  bool temporary_is_avi = false;
  for (const auto& entry : fs::directory_iterator(dir))
    temporary_is_avi |= entry.path().filename().string().find(".tmp.") != std::string::npos &&
                        entry.path().extension() == ".avi";
  CHECK(temporary_is_avi);
  CHECK(dice::read_file(path) == "the old video");
  video.close();
  CHECK(only_the_output());
  cv::VideoCapture capture(path);
  REQUIRE(capture.isOpened());
  int frames = 0;
  while (capture.grab()) ++frames;
  CHECK(frames == 2);
}
