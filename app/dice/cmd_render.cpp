// `dice render`: a figure of one prediction (from a saved trace, or predicted here with the same
// flags as `dice predict`) as PNG, SVG or video, headless through OSMesa.
#include <algorithm>
#include <chrono>
#include <cstdio>

#include "app/dice/commands.h"
#include "app/dice/options.h"
#include "core/io/trace_io.h"
#include "render/figure.h"
#include "render/gl_backend.h"
#include "render/image_io.h"
#include "render/svg_backend.h"

namespace dice::cli {
namespace {

using Clock = std::chrono::steady_clock;
double ms_since(Clock::time_point t) {
  return std::chrono::duration<double, std::milli>(Clock::now() - t).count();
}

std::string extension_of(const std::string& path) {
  const size_t dot = path.find_last_of('.'), slash = path.find_last_of('/');
  if (dot == std::string::npos || (slash != std::string::npos && dot < slash)) return "";
  std::string e = path.substr(dot);
  for (char& c : e) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
  return e;
}

std::vector<std::string> split_commas(const std::string& s) {
  std::vector<std::string> out;
  size_t start = 0;
  while (start <= s.size()) {
    const size_t comma = s.find(',', start);
    const std::string part = s.substr(start, comma == std::string::npos ? std::string::npos : comma - start);
    if (part.empty()) fail("--trace: empty file name in '" + s + "'");
    out.push_back(part);
    if (comma == std::string::npos) break;
    start = comma + 1;
  }
  return out;
}

// Videos need even sizes for H.264; round the logical size so the pixels come out even.
int even(double v) { return 2 * static_cast<int>(std::lround(v / 2)); }

}  // namespace

int cmd_render(const Tokens& tokens) {
  const std::vector<FlagSpec> flags =
      std::vector<FlagSpec>{
          {"trace", true, "trace file(s) from dice predict --json (comma-separated: one row each)",
           PathRole::input},
          {"model", true, "weights file, to predict here instead of reading a trace", PathRole::input},
          {"layout", true, "steps | panel | video (default steps)"},
          {"out", true, "output file: .png or .svg (steps, panel); .avi or .mp4 (video)",
           PathRole::output},
          {"width", true, "width in logical pixels (default 1600 steps, 1000 panel/video)"},
          {"height", true, "height in logical pixels (default: what the layout needs)"},
          {"scale", true, "device pixels per logical pixel (default 1)"},
          {"view", true, "world | agent (default world)"},
          {"x0", false, "show the predicted x̂0 per step instead of the noisy y_η"},
          {"colour-scale", true,
           "rank | probability | robust | range: how scores become colours (default rank, as "
           "in the viewer; docs/render.md)"},
          {"step", true, "panel: trace step index s (η′ = S − s); default: final selection"},
          {"max-columns", true, "steps: at most this many step columns (default 10)"},
          {"lines", true, "steps: wrap the columns onto this many lines (default: automatic "
                          "with --height, one without)"},
          {"no-legend", false, "leave out the legend and colour bar"},
          {"fps", true, "video frames per second (default 2)"},
          {"hold", true, "video: frames the final selection stays on screen (default 2 × fps)"},
          {"repeat", true, "steps/panel: render N times, print the median render time (default 1)"},
          {"help", false, "this text"}} +
      kSampleFlags + kPredictFlags;
  Args args("render", tokens, flags);
  if (args.has("help")) {
    std::puts(Args::usage("render", flags).c_str());
    return 0;
  }
  const std::string layout = args.str("layout", "steps");
  // Before anything is read or predicted, as every other flag check.
  const render::ColourScale colour_scale =
      render::parse_colour_scale(args.str("colour-scale", "rank"));
  if (layout != "steps" && layout != "panel" && layout != "video")
    fail("--layout: '" + layout + "' is not one of steps, panel, video");
  const std::string out = args.required("out");
  const std::string ext = extension_of(out);
  if (layout == "video" ? (ext != ".avi" && ext != ".mp4") : (ext != ".png" && ext != ".svg"))
    fail("--out: " + out + ": the " + layout + " layout writes " +
         (layout == "video" ? ".avi or .mp4" : ".png or .svg"));

  const auto start = Clock::now();
  std::vector<Prediction> predictions;
  if (auto traces = args.value("trace")) {
    if (args.has("model")) fail("--trace and --model: give one (a saved trace, or a model to run)");
    for (const std::string& path : split_commas(*traces)) predictions.push_back(read_trace(path));
  } else {
    const std::string model_path = args.required("model");
    const DiceModel model = DiceModel::load(model_path);
    PredictOptions options = predict_options_from(args, model);
    options.record_trace = true;
    const ChosenSample chosen = choose_sample(args, model.config());
    predictions.push_back(predict(model, chosen.sample, options, model_path));
    std::printf("%s\n", chosen.description.c_str());
    if (const std::string note = recorded_selection_note(model); !note.empty())
      std::printf("%s\n", note.c_str());
  }
  const double input_ms = ms_since(start);
  const Prediction& first = predictions.front();
  if (layout != "steps" && predictions.size() > 1)
    fail("--trace: the " + layout + " layout shows one prediction; give one trace");

  render::FigureOptions o;
  o.width = args.number("width", layout == "steps" ? 1600 : 1000);
  o.height = args.number("height", 0);
  if (!(o.width >= 32 && o.width <= 16384)) fail("--width: must be between 32 and 16384");
  if (!(o.height == 0 || (o.height >= 32 && o.height <= 16384)))
    fail("--height: must be between 32 and 16384 (or 0 for automatic)");
  const double scale = args.number("scale", 1.0);
  if (!(scale > 0 && scale <= 8)) fail("--scale: must be in (0, 8]");
  o.view = render::parse_view(args.str("view", "world"));
  o.show_x0 = args.has("x0");
  o.colour_scale = colour_scale;
  o.legend = !args.has("no-legend");
  o.max_step_columns = static_cast<int>(args.integer("max-columns", 10, 1, 1000));
  o.lines = static_cast<int>(args.integer("lines", 0, 0, 1000));
  const int trace_steps = static_cast<int>(first.sampling.steps.size());
  o.step = static_cast<int>(args.integer("step", -1, -1, 1000000));
  if (o.step >= trace_steps)
    fail("--step: " + std::to_string(o.step) + " is not a trace step; the trace has " +
         std::to_string(trace_steps) + " (0 … " + std::to_string(trace_steps - 1) + ")");

  std::vector<render::DrawList> frames;
  int hold = 0;
  double fps = 2;
  const auto build_start = Clock::now();
  if (layout == "steps") {
    std::vector<const Prediction*> rows;
    for (const Prediction& p : predictions) rows.push_back(&p);
    frames.push_back(render::steps_figure(rows, o));
  } else if (layout == "panel") {
    frames.push_back(render::panel_figure(first, o));
  } else {
    fps = args.number("fps", 2);
    if (!(fps > 0 && fps <= 240)) fail("--fps: must be in (0, 240]");
    hold = static_cast<int>(args.integer("hold", static_cast<int64_t>(std::lround(2 * fps)), 1, 100000));
    if (o.height == 0) o.height = std::round(o.width * 0.75);
    o.width = even(o.width * scale) / scale;
    o.height = even(o.height * scale) / scale;
    frames = render::video_frames(first, o);
  }
  const double build_ms = ms_since(build_start);

  const auto draw_start = Clock::now();
  const render::DrawList& page = frames.front();
  if (ext == ".svg") {
    render::write_svg(page, out, scale);
    std::printf("wrote %s (%s layout, %zu panels, %.0f×%.0f) in %.1f ms\n", out.c_str(),
                layout.c_str(), page.panels.size(), page.width * scale, page.height * scale,
                build_ms + ms_since(draw_start));
    return 0;
  }
  auto context = render::create_osmesa_context();
  render::GlRenderer renderer(*context);
  const double setup_ms = ms_since(draw_start);
  if (layout != "video") {
    // One render includes first-use costs (glyph atlases, shader compiles): timing runs repeat
    // it in this process and report the median.
    const int repeat = static_cast<int>(args.integer("repeat", 1, 1, 1000));
    std::vector<double> render_ms;
    render::Image image;
    for (int r = 0; r < repeat; ++r) {
      const auto render_start = Clock::now();
      image = renderer.render(page, scale);
      render_ms.push_back(ms_since(render_start));
    }
    const double first_ms = render_ms.front();
    std::sort(render_ms.begin(), render_ms.end());
    const double median_ms = render_ms[render_ms.size() / 2];
    render::write_png(image, out);
    std::printf("wrote %s (%s layout, %zu panels, %d×%d) — input %.1f ms, draw list %.1f ms, "
                "GL context %.1f ms, render and read back %.1f ms (%s)\n",
                out.c_str(), layout.c_str(), page.panels.size(), image.width, image.height,
                input_ms, build_ms, setup_ms, first_ms, context->renderer().c_str());
    if (repeat > 1)
      std::printf("render and read back, median of %d: %.1f ms (min %.1f, max %.1f)\n", repeat,
                  median_ms, render_ms.front(), render_ms.back());
    return 0;
  }
  std::unique_ptr<render::VideoWriter> video;
  int written = 0;
  for (size_t f = 0; f < frames.size(); ++f) {
    const render::Image image = renderer.render(frames[f], scale);
    if (!video) video = std::make_unique<render::VideoWriter>(out, image.width, image.height, fps);
    const int repeat = f + 1 == frames.size() ? hold : 1;
    for (int r = 0; r < repeat; ++r, ++written) video->write(image);
  }
  video->close();
  std::printf("wrote %s (%d frames at %g fps: %d steps, final held %d) in %.0f ms (%s)\n",
              out.c_str(), written, fps, trace_steps, hold, build_ms + ms_since(draw_start),
              context->renderer().c_str());
  return 0;
}

}  // namespace dice::cli
