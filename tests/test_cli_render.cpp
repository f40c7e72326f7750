// `dice render` end to end, with DISPLAY unset: from a saved trace and from a model run, to PNG,
// SVG and video; bad flags are one-line errors.
#include <catch2/catch.hpp>

#include <algorithm>
#include <cstdio>
#include <cstdlib>
#include <fstream>

#include "cli_util.h"
#include "core/base/common.h"

namespace {
const std::string kTinyModel = source_path("assets/models/tiny.safetensors");
const std::string kDemoScene = source_path("assets/scenes/pedestrians.json");

CliResult run_headless(const std::string& arguments) {
  return run_dice("render " + arguments);  // the test command itself runs under env -u DISPLAY
}

bool png_signature(const std::string& path) {
  const std::string bytes = dice::read_file(path);
  return bytes.size() > 8 && bytes.compare(1, 3, "PNG") == 0;
}
}  // namespace

TEST_CASE("dice render draws a trace as PNG, SVG and video without a display") {
  unsetenv("DISPLAY");
  const CliResult p = run_dice("predict --model " + kTinyModel + " --scene " + kDemoScene +
                               " --samples 24 --k 4 --json cli_render_trace.json");
  INFO(p.output);
  REQUIRE(p.status == 0);

  const CliResult steps = run_headless("--trace cli_render_trace.json --layout steps --width 1200 "
                                       "--out cli_render_steps.png");
  INFO(steps.output);
  REQUIRE(steps.status == 0);
  CHECK(steps.output.find("12 panels") != std::string::npos);  // 10 steps + scored + selected
  CHECK(png_signature("cli_render_steps.png"));

  const CliResult svg = run_headless("--trace cli_render_trace.json --layout panel --view agent "
                                     "--out cli_render_panel.svg");
  INFO(svg.output);
  REQUIRE(svg.status == 0);
  CHECK(dice::read_file("cli_render_panel.svg").find("</svg>") != std::string::npos);

  const CliResult step = run_headless("--trace cli_render_trace.json --layout panel --step 3 --x0 "
                                      "--width 640 --scale 2 --out cli_render_step.png");
  INFO(step.output);
  REQUIRE(step.status == 0);
  CHECK(step.output.find("1280×960") != std::string::npos);

  const CliResult video = run_headless("--trace cli_render_trace.json --layout video --width 480 "
                                       "--fps 4 --hold 3 --out cli_render.avi");
  INFO(video.output);
  REQUIRE(video.status == 0);
  CHECK(video.output.find("13 frames") != std::string::npos);  // 10 steps + final × 3
  CHECK(dice::read_file("cli_render.avi").size() > 1000);

  const CliResult direct = run_headless("--model " + kTinyModel + " --scene " + kDemoScene +
                                        " --samples 16 --k 3 --layout panel --out cli_render_direct.png");
  INFO(direct.output);
  REQUIRE(direct.status == 0);
  CHECK(png_signature("cli_render_direct.png"));
}

TEST_CASE("dice render draws a trace written by hand in the open form, without a model") {
  const std::string minimal = source_path("tests/data/open_trace_minimal.json");
  for (const char* layout : {"panel", "steps"}) {
    const std::string out = std::string("cli_render_open_") + layout + ".png";
    std::remove(out.c_str());
    const CliResult r = run_headless("--trace " + minimal + " --layout " + layout + " --out " + out);
    INFO(r.output);
    CHECK(r.status == 0);
    CHECK(png_signature(out));
  }
  // Steps that record no x̂₀: --x0 draws their states (no read past an empty array).
  const std::string steps = source_path("tests/data/open_trace_steps.json");
  std::string text;
  {
    std::ifstream in(steps);
    text.assign(std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>());
  }
  for (size_t at; (at = text.find("\"x0\"")) != std::string::npos;) {
    // drop `, "x0": [...]` (the value is the last field of its step)
    const size_t comma = text.rfind(',', at);
    int depth = 0;
    size_t end = text.find('[', at);
    for (; end < text.size(); ++end) {
      if (text[end] == '[') ++depth;
      if (text[end] == ']' && --depth == 0) break;
    }
    text.erase(comma, end + 1 - comma);
  }
  std::ofstream("cli_render_open_no_x0.json") << text;
  const CliResult r = run_headless("--trace cli_render_open_no_x0.json --layout steps --x0 "
                                   "--out cli_render_open_no_x0.png");
  INFO(r.output);
  CHECK(r.status == 0);
}

TEST_CASE("dice render refuses impossible requests in one line") {
  auto one_line_error = [](const CliResult& r, const std::string& needle) {
    INFO(r.output);
    CHECK(r.status == 1);
    CHECK(r.output.find(needle) != std::string::npos);
    CHECK(std::count(r.output.begin(), r.output.end(), '\n') == 1);
  };
  one_line_error(run_headless("--trace x.json --layout pie --out a.png"), "--layout");
  one_line_error(run_headless("--model " + kTinyModel + " --scene " + kDemoScene +
                              " --samples 4 --k 2 --colour-scale log --out a.png"),
                 "colour scale 'log': expected rank, probability, robust or range");
  one_line_error(run_headless("--trace x.json --layout video --out a.png"), ".avi or .mp4");
  one_line_error(run_headless("--trace /nonexistent.json --out a.png"), "/nonexistent.json");
  std::ofstream("cli_render_bad.json") << "{\"format\": \"dice-trace\", \"version\": 1}";
  // Without a model config a trace is in the open form, whose one required field is the sample.
  one_line_error(run_headless("--trace cli_render_bad.json --out a.png"), "cli_render_bad.json: sample: missing");
}

TEST_CASE("dice render names the GL it found when no 3.3 core context can be made") {
  const CliResult predicted = run_dice("predict --model " + kTinyModel + " --scene " + kDemoScene +
                                       " --samples 8 --k 2 --json cli_render_nogl_trace.json");
  INFO(predicted.output);
  REQUIRE(predicted.status == 0);
  // Mesa's own switch caps the version it offers, so the core 3.3 request really fails (no test
  // hook in dice); the child inherits the variable through popen.
  std::remove("cli_render_nogl.png");
  setenv("MESA_GL_VERSION_OVERRIDE", "3.0", 1);
  const CliResult r = run_headless("--trace cli_render_nogl_trace.json --layout panel "
                                   "--out cli_render_nogl.png");
  unsetenv("MESA_GL_VERSION_OVERRIDE");
  INFO(r.output);
  CHECK(r.status == 1);
  CHECK(std::count(r.output.begin(), r.output.end(), '\n') == 1);
  CHECK(r.output.find("could not create an OpenGL 3.3 core context") != std::string::npos);
  CHECK(r.output.find("found '3.0") != std::string::npos);  // the version, then vendor, renderer
  CHECK(r.output.find("' from ") != std::string::npos);
  std::ifstream out("cli_render_nogl.png");
  CHECK_FALSE(out.good());
}
