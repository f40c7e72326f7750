// Every layout through the GL backend against a committed golden image, from a fixed input: a
// saved trace of the trained tiny model (tiny-eth) on the bundled pedestrians scene, so the
// references depend on neither the model file nor float noise in the sampler. Made with
//   dice predict --model assets/models/tiny-eth.safetensors --scene assets/scenes/pedestrians.json
//     --index 40 --samples 16 --steps 10 --k 4 --select nms --omega 0.5 --seed 3
//     --json tests/golden/eth_pedestrians_trace.json
// DICE_UPDATE_GOLDEN=1 rewrites tests/golden/{steps,panel,video_frame}.png instead.
#include <catch2/catch.hpp>
#include <string>
#include <vector>

#include "core/io/trace_io.h"
#include "render/figure.h"
#include "render/gl_backend.h"
#include "render_golden.h"

using namespace dice::render;

namespace {

const dice::Prediction& golden_prediction() {
  static const dice::Prediction p =
      dice::read_trace(std::string(DICE_GOLDEN_DIR) + "/eth_pedestrians_trace.json");
  return p;
}

FigureOptions small_page() {
  FigureOptions o;
  o.width = 640;
  o.height = 360;
  return o;
}

// Two renders of one draw list give the same pixels, so the references are reproducible.
Image render_twice(GlRenderer& renderer, const DrawList& list) {
  const Image first = renderer.render(list, 1.0);
  const Image second = renderer.render(list, 1.0);
  const ImageDiff same = compare_images(first, second, 0);
  REQUIRE(same.same_size);
  CHECK(same.max_channel_difference == 0);
  return first;
}

}  // namespace

TEST_CASE("the golden trace is a walking agent with neighbours, kept by NMS", "[render][golden]") {
  const dice::Prediction& p = golden_prediction();
  CHECK(p.options.M == 16);
  CHECK(p.sampling.steps.size() == 10);
  CHECK(p.selection.kept.size() == 4);
  CHECK(p.sample.neighbours.size() >= 2);
  CHECK((p.sample.history.back() - p.sample.history.front()).norm() > 1.0);
  CHECK(p.has_truth);
}

TEST_CASE("the steps layout matches its golden image", "[render][gl][golden]") {
  GlRenderer renderer(shared_context());
  const DrawList list = steps_figure({&golden_prediction()}, small_page());
  REQUIRE(list.panels.size() == 12);
  check_golden(render_twice(renderer, list), "steps");
}

TEST_CASE("the panel layout (final selection, NMS drawn) matches its golden image",
          "[render][gl][golden]") {
  GlRenderer renderer(shared_context());
  const DrawList list = panel_figure(golden_prediction(), small_page());
  check_golden(render_twice(renderer, list), "panel");
}

TEST_CASE("a video frame matches its golden image", "[render][gl][golden][video]") {
  GlRenderer renderer(shared_context());
  const std::vector<DrawList> frames = video_frames(golden_prediction(), small_page());
  REQUIRE(frames.size() == 11);  // ten trace steps, then the final selection
  check_golden(render_twice(renderer, frames[6]), "video_frame");  // η′ = 4
}
