// Export: the canvas as shown (PNG through the same GL backend as `dice render`, SVG through
// the same SVG backend), the panel figure exactly as `dice render --layout panel` draws it,
// the trace JSON, the view state, and the `dice render` command line that reproduces the view.
#include <imgui.h>

#include <cstdio>
#include <filesystem>
#include <memory>

#include "app/view/imgui_flow.h"
#include "app/view/view.h"
#include "render/image_io.h"
#include "render/svg_backend.h"

namespace dice::view {
namespace {

std::string quoted(const std::string& s) {
  if (s.find_first_of(" \t'\"$\\") == std::string::npos && !s.empty()) return s;
  std::string out = "'";
  for (char c : s) out += c == '\'' ? std::string("'\\''") : std::string(1, c);
  return out + "'";
}

void make_parent_dir(const std::string& path) {
  const std::filesystem::path parent = std::filesystem::path(path).parent_path();
  std::error_code ignored;
  if (!parent.empty()) std::filesystem::create_directories(parent, ignored);
}

render::FigureOptions panel_options(const Prediction& p, const ViewState& s, double w, double h) {
  render::FigureOptions o;
  o.width = w;
  o.height = h;
  o.view = render::parse_view(s.camera.frame);
  o.show_x0 = s.x0;
  o.colour_scale = render::parse_colour_scale(s.colour_scale);
  const int S = static_cast<int>(p.sampling.steps.size());
  const int position = s.position < 0 ? S + 1 : s.position;
  // The panel layout shows a trace step or the final selection; "scored" has no panel of its
  // own there, so it maps to the selection.
  o.step = position < S ? position : -1;
  return o;
}

}  // namespace

std::string dice_render_command(const Source& source, const Prediction& p, const ViewState& s,
                                const std::string& out, const std::string& layout) {
  const PredictOptions& o = p.options;
  if (!source.trace_path.empty()) {
    // The trace holds the samples and the selection shown: render draws it as it is.
    std::string c = "dice render --trace " + quoted(source.trace_path) + " --layout " + layout +
                    " --view " + s.camera.frame + " --colour-scale " + s.colour_scale;
    if (layout == "video") return c + (s.x0 ? " --x0" : "") + " --out " + quoted(out);
    const render::FigureOptions f = panel_options(p, s, 0, 0);
    if (f.step >= 0) c += " --step " + std::to_string(f.step);
    if (s.x0 && f.step >= 0) c += " --x0";
    return c + " --out " + quoted(out);
  }
  std::string c = "dice render --model " + quoted(source.model_path);
  if (!source.scene_path.empty()) {
    c += " --scene " + quoted(source.scene_path);
  } else {
    if (!source.data_dir.empty()) c += " --data " + quoted(source.data_dir);
    c += " --fold " + source.fold + " --split " + source.split;
  }
  if (source.agent >= 0) c += " --agent " + std::to_string(source.agent);
  char knobs[256];
  std::snprintf(knobs, sizeof knobs,
                " --index %d --samples %d --steps %d --sampler %s --seed %llu --k %d --select %s"
                " --omega %g",
                source.index, o.M, o.steps, sampler_name(o.sampler),
                static_cast<unsigned long long>(o.seed), o.select.K,
                selector_name(o.select.selector), o.select.omega);
  c += knobs;
  if (o.precision == Precision::bf16) c += " --precision bf16";
  if (o.select.selector == SelectorKind::clustering) {
    std::snprintf(knobs, sizeof knobs, " --radius %g", o.select.cluster_radius);
    c += knobs;
  }
  if (o.select.selector == SelectorKind::kmedoids && o.select.medoid_temperature != 0) {
    std::snprintf(knobs, sizeof knobs, " --medoid-temperature %g", o.select.medoid_temperature);
    c += knobs;
  }
  c += " --layout " + layout + " --view " + s.camera.frame + " --colour-scale " + s.colour_scale;
  if (layout == "video") {
    if (s.x0) c += " --x0";
    return c + " --out " + quoted(out);
  }
  const render::FigureOptions f = panel_options(p, s, 0, 0);
  if (f.step >= 0) c += " --step " + std::to_string(f.step);
  if (s.x0 && f.step >= 0) c += " --x0";
  return c + " --out " + quoted(out);
}

render::DrawList View::export_list() const {
  // The canvas's own size, moved to the page origin: the file shows what the window shows.
  const render::Rect area{0, 0, canvas_area_.w > 0 ? canvas_area_.w : 1000.0,
                          canvas_area_.h > 0 ? canvas_area_.h : 750.0};
  CanvasDrawing b;
  return compose_canvases(area, area.w, area.h, -1, -1, &b).list;
}

void View::export_view_png(const std::string& path) {
  if (!prediction_) fail("nothing to export yet");
  make_parent_dir(path);
  render::write_png(renderer_.render(export_list(), 1.0), path);
  last_export_ = "wrote " + path;
}

void View::export_view_svg(const std::string& path) {
  if (!prediction_) fail("nothing to export yet");
  make_parent_dir(path);
  render::write_svg(export_list(), path);
  last_export_ = "wrote " + path;
}

static std::string beside(const std::string& panel_path, const std::string& suffix) {
  const size_t dot = panel_path.find_last_of('.');
  const size_t slash = panel_path.find_last_of('/');
  const bool has_ext = dot != std::string::npos && (slash == std::string::npos || dot > slash);
  return (has_ext ? panel_path.substr(0, dot) : panel_path) + suffix;
}

static std::string edited_scene_path(const std::string& panel_path) {
  return beside(panel_path, ".scene.json");
}

Source View::command_source(const std::string& panel_path) const {
  if (recorded_source()) {
    // What is shown (the recorded samples, selected with the knobs now) is written beside the
    // figure: the command reads that file.
    Source s;
    s.trace_path = beside(panel_path, ".trace.json");
    return s;
  }
  if (!edit_scene_) return source_;
  // An edited window is not in the source: the command reads the scene written beside the figure.
  Source s = source_;
  s.scene_path = edited_scene_path(panel_path);
  s.data_dir.clear();
  s.index = 0;
  s.agent = sample_.agent_id;
  return s;
}

void View::export_panel_figure(const std::string& path) {
  if (!prediction_) fail("nothing to export yet");
  make_parent_dir(path);
  if (edit_scene_) export_scene(edited_scene_path(path));
  if (recorded_source()) write_trace(*prediction_, command_source(path).trace_path);
  const render::DrawList list =
      render::panel_figure(*prediction_, panel_options(*prediction_, state_, 1000, 750));
  const bool svg = path.size() > 4 && path.substr(path.size() - 4) == ".svg";
  if (svg)
    render::write_svg(list, path);
  else
    render::write_png(renderer_.render(list, 1.0), path);
  last_export_ = "wrote " + path + " — the same figure as: " +
                 dice_render_command(command_source(path), *prediction_, state_, path);
}

void View::export_video(const std::string& path) {
  if (!prediction_) fail("nothing to export yet");
  const std::filesystem::path target(path);
  const std::string ext = target.extension().string();
  if (ext != ".avi" && ext != ".mp4") fail(path + ": a video is .avi (MJPG) or .mp4");
  make_parent_dir(path);
  // The same frames, size and timing as `dice render --layout video` (2 fps, the selection held
  // 4 frames), so the command shown beside it makes this file again.
  render::FigureOptions o = panel_options(*prediction_, state_, 1000, 750);
  o.step = -1;
  const double fps = 2;
  const int hold = 4;
  const std::vector<render::DrawList> frames = render::video_frames(*prediction_, o);
  // VideoWriter is atomic: an old file survives a failure.
  std::unique_ptr<render::VideoWriter> video;
  for (size_t f = 0; f < frames.size(); ++f) {
    const render::Image image = renderer_.render(frames[f], 1.0);
    if (!video) video = std::make_unique<render::VideoWriter>(path, image.width, image.height, fps);
    for (int r = 0; r < (f + 1 == frames.size() ? hold : 1); ++r) video->write(image);
  }
  if (video) video->close();
  if (recorded_source()) write_trace(*prediction_, command_source(path).trace_path);
  last_export_ = "wrote " + path + " (" + std::to_string(frames.size()) + " frames) — the same as: " +
                 dice_render_command(command_source(path), *prediction_, state_, path, "video");
}

void View::export_trace(const std::string& path) {
  if (!prediction_) fail("nothing to export yet");
  make_parent_dir(path);
  write_trace(*prediction_, path);
  last_export_ = "wrote " + path;
}

void View::export_panel() {
  if (!prediction_) {
    ImGui::TextDisabled("no prediction yet");
    return;
  }
  ImGui::InputText("file stem", export_field_, sizeof export_field_);
  const std::string stem = export_field_;
  auto attempt = [&](auto&& action) {
    try {
      action();
    } catch (const std::exception& e) {
      report(e.what());
    }
  };
  // One row of buttons that wraps on a narrow panel.
  bool first = true;
  auto button = [&](const char* label) {
    if (!first) flow(button_width(label));
    first = false;
    return ImGui::Button(label);
  };
  if (button("view PNG")) attempt([&] { export_view_png(stem + ".png"); });
  if (button("view SVG")) attempt([&] { export_view_svg(stem + ".svg"); });
  if (button("panel PNG")) attempt([&] { export_panel_figure(stem + "_panel.png"); });
  if (button("panel SVG")) attempt([&] { export_panel_figure(stem + "_panel.svg"); });
  if (button("timeline video")) attempt([&] { export_video(stem + ".avi"); });
  probe("export.video");
  if (button("trace JSON")) attempt([&] { export_trace(stem + ".trace.json"); });
  if (button("scene JSON"))
    attempt([&] {
      make_parent_dir(stem + ".scene.json");
      export_scene(stem + ".scene.json");
      last_export_ = "wrote " + stem + ".scene.json (this window as a scene: dice predict --scene FILE --agent " +
                     std::to_string(sample_.agent_id) + ")";
    });
  if (button("save view state"))
    attempt([&] {
      make_parent_dir(stem + ".state.json");
      save_state(state_for_saving(), stem + ".state.json");
      last_export_ = "wrote " + stem + ".state.json";
    });
  if (button("load view state"))
    attempt([&] {
      apply_loaded_state(load_state(stem + ".state.json"));
      last_export_ = "read " + stem + ".state.json";
    });
  ImGui::TextDisabled("view: the canvas as shown; panel: exactly what this command draws:");
  std::string command =
      dice_render_command(command_source(stem + "_panel.png"), *prediction_, state_, stem + "_panel.png");
  if (edit_scene_) ImGui::TextDisabled("(edited: the panel export writes %s)", edited_scene_path(stem + "_panel.png").c_str());
  ImGui::PushTextWrapPos(0);
  ImGui::TextUnformatted(command.c_str());
  ImGui::PopTextWrapPos();
  if (ImGui::SmallButton("copy command")) ImGui::SetClipboardText(command.c_str());
  // B's command: a model's on A's scene or split; B from a trace draws that trace (with its own
  // selection). B from a set, or a model on A's recorded window, has no file to name.
  const bool b_has_command =
      !compare_set_open() && (!state_.compare.trace.empty() || !recorded_source());
  if (comparing() && !b_has_command) {
    ImGui::TextDisabled("B's panel: no command (%s)",
                        compare_set_open() ? "B is a prediction set's window"
                                           : "B is a model on a recorded window, not a scene file");
  } else if (comparing()) {
    Source b = source_;
    if (!state_.compare.model.empty()) b.model_path = state_.compare.model;
    if (!state_.compare.trace.empty()) {
      b = Source{};
      b.trace_path = state_.compare.trace;
    }
    ViewState sb = state_;
    sb.position = compare_position();
    const std::string command_b = dice_render_command(b, *prediction_b_, sb, stem + "_panel_b.png");
    ImGui::TextDisabled("B's panel:");
    ImGui::PushTextWrapPos(0);
    ImGui::TextUnformatted(command_b.c_str());
    ImGui::PopTextWrapPos();
    if (ImGui::SmallButton("copy B's command")) ImGui::SetClipboardText(command_b.c_str());
  }
  if (!last_export_.empty()) {
    ImGui::PushTextWrapPos(0);
    ImGui::TextDisabled("%s", last_export_.c_str());
    ImGui::PopTextWrapPos();
  }
}

}  // namespace dice::view
