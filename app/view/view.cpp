// The View: state, layout of the panels, the prediction worker's results, the keyboard and
// the script runner. Panels live in their own files.
#define GLFW_INCLUDE_NONE
#include "app/view/view.h"

#include <GLFW/glfw3.h>
#include <imgui.h>

#include <chrono>
#include <cstdio>
#include <sstream>

#include "app/view/frame_target.h"
#include "render/image_io.h"

namespace dice::view {

namespace {

constexpr ImGuiWindowFlags kPanelFlags =
    ImGuiWindowFlags_NoMove | ImGuiWindowFlags_NoResize | ImGuiWindowFlags_NoCollapse |
    ImGuiWindowFlags_NoSavedSettings | ImGuiWindowFlags_NoBringToFrontOnFocus;

std::vector<std::string> words(const std::string& line) {
  std::istringstream in(line);
  std::vector<std::string> out;
  for (std::string w; in >> w;) out.push_back(w);
  return out;
}

bool* layer_flag(Layers& l, const std::string& name) {
  if (name == "lanes" || name == "map") return &l.lanes;
  if (name == "neighbours" || name == "neighbors") return &l.neighbours;
  if (name == "history") return &l.history;
  if (name == "truth" || name == "gt") return &l.truth;
  if (name == "samples") return &l.samples;
  if (name == "kept") return &l.kept;
  if (name == "suppressed") return &l.suppressed;
  if (name == "omega") return &l.omega;
  if (name == "colourbar" || name == "colour_bar" || name == "colorbar") return &l.colour_bar;
  return nullptr;
}

bool* panel_flag(Panels& p, const std::string& name) {
  if (name == "open") return &p.open;
  if (name == "timeline") return &p.timeline;
  if (name == "scorer") return &p.scorer;
  if (name == "failures") return &p.failures;
  if (name == "export") return &p.export_panel;
  return nullptr;
}

double number(const std::string& text, const std::string& what) {
  try {
    size_t used = 0;
    const double v = std::stod(text, &used);
    if (used == text.size()) return v;
  } catch (const std::exception&) {
  }
  fail(what + ": '" + text + "' is not a number");
}

}  // namespace

std::vector<std::string> split_script(const std::string& text) {
  std::vector<std::string> out;
  std::string current;
  auto flush = [&] {
    const size_t a = current.find_first_not_of(" \t\r");
    const size_t b = current.find_last_not_of(" \t\r");
    if (a != std::string::npos && current[a] != '#') out.push_back(current.substr(a, b - a + 1));
    current.clear();
  };
  for (char c : text) {
    if (c == ';' || c == '\n')
      flush();
    else
      current += c;
  }
  flush();
  return out;
}

View::View(render::GlContext& context, ViewOptions options)
    : context_(context), renderer_(context), options_(std::move(options)) {
  source_ = options_.source;
  std::snprintf(model_field_, sizeof model_field_, "%s", source_.model_path.c_str());
  std::snprintf(scene_field_, sizeof scene_field_, "%s", source_.scene_path.c_str());
  std::snprintf(data_field_, sizeof data_field_, "%s", source_.data_dir.c_str());
  source_kind_ = source_.scene_path.empty() && !source_.data_dir.empty() ? 1 : 0;
  script_ = options_.script;
  if (!options_.state_path.empty()) {
    try {
      state_ = load_state(options_.state_path);
    } catch (const std::exception& e) {
      report(e.what());
    }
  }
  if (!source_.model_path.empty()) load_model(source_.model_path);
  if (!state_.compare.model.empty()) load_compare_model(state_.compare.model);
  if (model_ && (!source_.scene_path.empty() || !source_.data_dir.empty())) load_source();
}

View::~View() {
  if (eval_.thread.joinable()) eval_.thread.join();
}

void View::report(const std::string& message) {
  std::fprintf(stderr, "dice-view: %s\n", message.c_str());
  messages_.push_back(message);
}

SelectOptions View::select_options_for(const Knobs& k) {
  SelectOptions so;
  so.selector = parse_selector(k.selector);
  so.K = k.K;
  so.omega = k.omega;
  so.distance = TrajDistance::endpoint;
  so.seed = k.seed;
  return so;
}

SelectOptions View::select_options() const { return select_options_for(state_.knobs); }

PredictOptions View::predict_options_for(const Knobs& k, const DiceModel& model) const {
  PredictOptions o;
  o.M = k.M;
  o.sampler = parse_sampler(k.sampler);
  // DDPM walks every step of the schedule; S is only a DDIM knob.
  o.steps = o.sampler == SamplerKind::ddpm ? model.config().H : k.steps;
  o.seed = k.seed;
  o.threads = 1;
  o.record_trace = true;
  o.select = select_options_for(k);
  return o;
}

PredictOptions View::predict_options() const {
  if (!model_) fail("no model open");
  return predict_options_for(state_.knobs, *model_);
}

bool set_knob(Knobs& k, const std::string& knob, const std::string& value) {
  if (knob == "M")
    k.M = static_cast<int>(number(value, "M"));
  else if (knob == "steps")
    k.steps = static_cast<int>(number(value, "steps"));
  else if (knob == "seed")
    k.seed = static_cast<uint64_t>(number(value, "seed"));
  else if (knob == "sampler")
    k.sampler = value;
  else if (knob == "K")
    k.K = static_cast<int>(number(value, "K"));
  else if (knob == "omega")
    k.omega = number(value, "omega");
  else if (knob == "selector")
    k.selector = value;
  else
    fail("no knob '" + knob + "' (M, steps, seed, sampler, K, omega, selector)");
  return knob == "M" || knob == "steps" || knob == "seed" || knob == "sampler";
}

void View::apply_loaded_state(const ViewState& loaded) {
  const ViewState before = state_;
  state_ = loaded;
  auto sampler_knobs_differ = [](const Knobs& a, const Knobs& b) {
    return a.M != b.M || a.steps != b.steps || a.seed != b.seed || a.sampler != b.sampler;
  };
  if (state_.compare.model != before.compare.model) load_compare_model(state_.compare.model);
  if (sampler_knobs_differ(before.knobs, state_.knobs))
    request_prediction();  // B follows when comparing
  else {
    apply_selection();
    if (state_.compare.on && (!before.compare.on || !prediction_b_ ||
                              state_.compare.model != before.compare.model ||
                              sampler_knobs_differ(before.compare.knobs, state_.compare.knobs)))
      request_compare();
    else
      apply_compare_selection();
  }
}

void View::request_prediction() {
  if (!model_ || !have_sample_) return;
  PredictJob job;
  try {
    job.options = predict_options();
    validate_options(job.options, model_->config());
  } catch (const std::exception& e) {
    report(e.what());
    return;
  }
  job.model = model_;
  job.sample = sample_;
  job.model_source = source_.model_path;
  job.id = ++last_job_;
  worker_.submit(std::move(job));
  if (state_.compare.on) request_compare();
}

void View::poll_prediction() {
  std::optional<PredictOutcome> outcome = worker_.take();
  if (!outcome || outcome->id != last_job_) return;  // an older job: its knobs are stale
  if (!outcome->prediction) {
    report(outcome->error);
    return;
  }
  prediction_ = outcome->prediction;
  last_predict_ms_ = outcome->milliseconds;
  const int M = prediction_->options.M;
  if (state_.highlight >= M) state_.highlight = -1;
  if (state_.follow >= M) state_.follow = -1;
  if (replay_ > M) replay_ = M;
  hover_ = -1;
  // K, ω or the selector may have moved while the sampler ran.
  const SelectOptions want = select_options();
  const SelectOptions& got = prediction_->options.select;
  if (want.K != got.K || want.omega != got.omega || want.selector != got.selector)
    apply_selection();
}

void View::apply_selection() {
  if (!prediction_) return;
  const auto start = std::chrono::steady_clock::now();
  try {
    SelectOptions so = select_options();
    if (so.K > prediction_->options.M)
      fail("K = " + std::to_string(so.K) +
           " is more than the M = " + std::to_string(prediction_->options.M) + " samples");
    reselect(*prediction_, so);
  } catch (const std::exception& e) {
    report(e.what());
  }
  select_ms_ =
      std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - start).count();
}

void View::frame(double seconds_since_last) {
  ++frames_;
  poll_prediction();
  poll_compare();
  poll_evaluation();
  keyboard();
  advance_playback(seconds_since_last);
  menu_bar();
  layout_and_draw_panels();
  messages_window();
  run_script();
}

void View::keyboard() {
  const ImGuiIO& io = ImGui::GetIO();
  if (io.WantTextInput) return;
  // ImGui 1.86 indexes io.KeysDown by the GLFW key codes the backend feeds it.
  if (ImGui::IsKeyPressed(GLFW_KEY_SPACE, false)) state_.playing = !state_.playing;
  if (ImGui::IsKeyPressed(GLFW_KEY_LEFT)) step_by(-1);
  if (ImGui::IsKeyPressed(GLFW_KEY_RIGHT)) step_by(+1);
  if (ImGui::IsKeyPressed(GLFW_KEY_HOME, false)) state_.position = 0;
  if (ImGui::IsKeyPressed(GLFW_KEY_END, false)) state_.position = -1;
  if (ImGui::IsKeyPressed(GLFW_KEY_UP) && source_.index > 0) open_window(source_.index - 1);
  if (ImGui::IsKeyPressed(GLFW_KEY_DOWN) && source_.index + 1 < static_cast<int>(windows_.size()))
    open_window(source_.index + 1);
  if (ImGui::IsKeyPressed(GLFW_KEY_X, false)) state_.x0 = !state_.x0;
  if (ImGui::IsKeyPressed(GLFW_KEY_G, false)) state_.ghost = !state_.ghost;
  if (ImGui::IsKeyPressed(GLFW_KEY_F, false)) state_.camera.fit = true;
  if (ImGui::IsKeyPressed(GLFW_KEY_E, false)) state_.edit = !state_.edit;
  if (ImGui::IsKeyPressed(GLFW_KEY_ESCAPE, false)) add_armed_ = add_dragging_ = false;
}

void View::menu_bar() {
  if (!ImGui::BeginMainMenuBar()) return;
  if (ImGui::BeginMenu("Panels")) {
    ImGui::MenuItem("Open, knobs, layers", nullptr, &state_.panels.open);
    ImGui::MenuItem("Timeline", nullptr, &state_.panels.timeline);
    ImGui::MenuItem("Scorer", nullptr, &state_.panels.scorer);
    ImGui::MenuItem("Failure finder", nullptr, &state_.panels.failures);
    ImGui::MenuItem("Export", nullptr, &state_.panels.export_panel);
    ImGui::EndMenu();
  }
  if (ImGui::BeginMenu("View")) {
    if (ImGui::MenuItem("World frame", nullptr, state_.camera.frame == "world")) {
      state_.camera.frame = "world";
      state_.camera.fit = true;
    }
    if (ImGui::MenuItem("Agent frame", nullptr, state_.camera.frame == "agent")) {
      state_.camera.frame = "agent";
      state_.camera.fit = true;
    }
    ImGui::MenuItem("Fit to prediction", "F", &state_.camera.fit);
    ImGui::MenuItem("Colour by score", nullptr, &state_.colour_by_score);
    ImGui::EndMenu();
  }
  ImGui::Separator();
  if (prediction_) {
    ImGui::TextUnformatted(render::prediction_caption(*prediction_).c_str());
    ImGui::Separator();
    ImGui::TextUnformatted(render::metrics_caption(*prediction_).c_str());
    ImGui::Separator();
    ImGui::Text("predict %.0f ms · select %.2f ms", last_predict_ms_, select_ms_);
  } else if (!model_) {
    ImGui::TextUnformatted("no model: open one in the left panel");
  }
  if (comparing()) {
    ImGui::Separator();
    ImGui::TextUnformatted(("B: " + render::metrics_caption(*prediction_b_)).c_str());
  }
  if (worker_.busy() || worker_b_.busy()) {
    ImGui::Separator();
    ImGui::TextColored(ImVec4(0.85f, 0.37f, 0.0f, 1), "predicting…");
  }
  ImGui::EndMainMenuBar();
}

void View::layout_and_draw_panels() {
  const ImGuiIO& io = ImGui::GetIO();
  const float W = io.DisplaySize.x, H = io.DisplaySize.y;
  const float top = ImGui::GetFrameHeight();
  const Panels& p = state_.panels;
  const float left_w = p.open ? std::min(340.f * static_cast<float>(ui_scale), 0.3f * W) : 0;
  const int right_count = p.scorer + p.failures + p.export_panel;
  const float right_w = right_count ? std::min(500.f * static_cast<float>(ui_scale), 0.38f * W) : 0;
  const float bottom_h = p.timeline ? 122.f * static_cast<float>(ui_scale) : 0;
  const float middle_w = std::max(64.f, W - left_w - right_w);

  auto place = [&](float x, float y, float w, float h) {
    ImGui::SetNextWindowPos(ImVec2(x, y), ImGuiCond_Always);
    ImGui::SetNextWindowSize(ImVec2(w, h), ImGuiCond_Always);
  };
  if (p.open) {
    place(0, top, left_w, H - top);
    if (ImGui::Begin("Open", nullptr, kPanelFlags)) open_panel();
    ImGui::End();
  }
  if (p.timeline) {
    place(left_w, H - bottom_h, middle_w, bottom_h);
    if (ImGui::Begin("Timeline", nullptr, kPanelFlags)) timeline_panel();
    ImGui::End();
  }
  if (right_count) {
    const float each = (H - top) / right_count;
    float y = top;
    if (p.scorer) {
      place(W - right_w, y, right_w, each);
      if (ImGui::Begin("Scorer", nullptr, kPanelFlags)) scorer_panel();
      ImGui::End();
      y += each;
    }
    if (p.failures) {
      place(W - right_w, y, right_w, each);
      if (ImGui::Begin("Failure finder", nullptr, kPanelFlags)) failures_panel();
      ImGui::End();
      y += each;
    }
    if (p.export_panel) {
      place(W - right_w, y, right_w, each);
      if (ImGui::Begin("Export", nullptr, kPanelFlags)) export_panel();
      ImGui::End();
    }
  }
  canvas_panel({left_w, top, middle_w, std::max(64.f, H - top - bottom_h)});
}

void View::messages_window() {
  if (messages_.empty()) return;
  const ImGuiIO& io = ImGui::GetIO();
  ImGui::SetNextWindowPos(ImVec2(io.DisplaySize.x * 0.5f, io.DisplaySize.y * 0.35f),
                          ImGuiCond_Always, ImVec2(0.5f, 0.5f));
  ImGui::SetNextWindowSizeConstraints(ImVec2(360 * static_cast<float>(ui_scale), 0),
                                      ImVec2(io.DisplaySize.x * 0.8f, io.DisplaySize.y * 0.6f));
  ImGui::Begin("Problem", nullptr,
               ImGuiWindowFlags_AlwaysAutoResize | ImGuiWindowFlags_NoCollapse |
                   ImGuiWindowFlags_NoSavedSettings);
  ImGui::PushTextWrapPos(io.DisplaySize.x * 0.75f);
  // The newest first: it is the one the user just caused.
  for (auto it = messages_.rbegin(); it != messages_.rend(); ++it) {
    ImGui::TextColored(ImVec4(0.75f, 0.15f, 0.1f, 1), "•");
    ImGui::SameLine();
    ImGui::TextUnformatted(it->c_str());
  }
  ImGui::PopTextWrapPos();
  if (ImGui::Button("Dismiss")) messages_.clear();
  ImGui::End();
}

void View::draw_canvas(double device_scale, int framebuffer_width, int framebuffer_height) {
  if (!canvas_ready_) return;
  try {
    renderer_.draw(canvas_.list, device_scale, framebuffer_width, framebuffer_height);
  } catch (const std::exception& e) {
    canvas_ready_ = false;
    report(std::string("drawing the canvas: ") + e.what());
  }
}

void View::after_frame(const FrameTarget& target) {
  if (pending_screenshot_.empty()) return;
  // Tables and auto-sized windows that appeared with the last command settle over a few
  // frames; capture once they have.
  if (screenshot_countdown_-- > 0) return;
  const std::string path = pending_screenshot_;
  pending_screenshot_.clear();
  try {
    render::write_png(target.read(), path);
    std::printf("dice-view: wrote %s\n", path.c_str());
    std::fflush(stdout);
  } catch (const std::exception& e) {
    report(e.what());
    exit_code_ = 1;
    quit_ = true;
  }
}

void View::run_script() {
  if (script_next_ >= script_.size()) return;
  // ImGui windows measure themselves on their first frame: start once the layout is settled.
  if (frames_ < 3) return;
  if (settle_frames_ > 0) {
    --settle_frames_;
    return;
  }
  if (!pending_screenshot_.empty()) return;
  if (worker_.busy() || worker_b_.busy() || evaluating()) {
    script_wait_seconds_ += ImGui::GetIO().DeltaTime;
    if (script_wait_seconds_ > 600) {
      report("script: gave up waiting for the prediction or evaluation after 600 s");
      exit_code_ = 3;
      quit_ = true;
    }
    return;
  }
  script_wait_seconds_ = 0;
  const std::string line = script_[script_next_++];
  std::printf("dice-view: script: %s\n", line.c_str());
  std::fflush(stdout);
  try {
    script_command(line);
  } catch (const std::exception& e) {
    report("script: '" + line + "': " + e.what());
    exit_code_ = 2;
    quit_ = true;
  }
  // Two frames after every command, so what it changed has been laid out before the next.
  settle_frames_ = std::max(settle_frames_, 2);
}

bool View::script_command(const std::string& line) {
  const std::vector<std::string> w = words(line);
  if (w.empty()) return true;
  const std::string& cmd = w[0];
  auto arg = [&](size_t i) -> const std::string& {
    if (i >= w.size()) fail("missing argument " + std::to_string(i));
    return w[i];
  };
  if (cmd == "quit" || cmd == "exit") {
    quit_ = true;
  } else if (cmd == "screenshot") {
    pending_screenshot_ = arg(1);
    screenshot_countdown_ = 3;
  } else if (cmd == "step") {
    const std::string& s = arg(1);
    if (!prediction_) fail("no prediction yet");
    if (s == "scored")
      state_.position = scored_position(*prediction_);
    else if (s == "selected" || s == "end")
      state_.position = selected_position(*prediction_);
    else if (s == "home")
      state_.position = 0;
    else if (s[0] == '+' || s[0] == '-')
      step_by(static_cast<int>(number(s, "step")));
    else {
      const int v = static_cast<int>(number(s, "step"));
      if (v < 0 || v >= timeline_length(*prediction_))
        fail("step " + s + " is outside 0 … " + std::to_string(timeline_length(*prediction_) - 1));
      state_.position = v;
    }
    state_.playing = false;
  } else if (cmd == "toggle") {
    const std::string& what = arg(1);
    if (what == "x0")
      state_.x0 = !state_.x0;
    else if (what == "ghost")
      state_.ghost = !state_.ghost;
    else if (what == "play")
      state_.playing = !state_.playing;
    else if (what == "loop")
      state_.loop = !state_.loop;
    else if (what == "edit")
      state_.edit = !state_.edit;
    else if (what == "colour" || what == "color")
      state_.colour_by_score = !state_.colour_by_score;
    else if (bool* layer = layer_flag(state_.layers, what))
      *layer = !*layer;
    else if (bool* panel = panel_flag(state_.panels, what))
      *panel = !*panel;
    else
      fail("nothing called '" + what + "' to toggle");
  } else if (cmd == "layer") {
    bool* layer = layer_flag(state_.layers, arg(1));
    if (!layer) fail("no layer '" + arg(1) + "'");
    *layer = arg(2) == "on";
  } else if (cmd == "panel" || cmd == "hide") {
    bool* panel = panel_flag(state_.panels, arg(1));
    if (!panel) fail("no panel '" + arg(1) + "' (open, timeline, scorer, failures, export)");
    *panel = cmd == "panel";
  } else if (cmd == "view") {
    if (arg(1) != "world" && arg(1) != "agent") fail("view world | agent");
    state_.camera.frame = arg(1);
    state_.camera.fit = true;
  } else if (cmd == "fit") {
    state_.camera.fit = true;
  } else if (cmd == "zoom") {
    state_.camera.centre_x = canvas_.fitted_centre.x;
    state_.camera.centre_y = canvas_.fitted_centre.y;
    if (state_.camera.fit) state_.camera.pixels_per_metre = canvas_.fitted_pixels_per_metre;
    state_.camera.fit = false;
    state_.camera.pixels_per_metre *= number(arg(1), "zoom");
  } else if (cmd == "set") {
    if (set_knob(state_.knobs, arg(1), arg(2)))
      request_prediction();
    else
      apply_selection();
  } else if (cmd == "edit-point") {
    move_history_point(static_cast<int>(number(arg(1), "edit-point")),
                       Vec2(number(arg(2), "x"), number(arg(3), "y")));
  } else if (cmd == "add-neighbour" || cmd == "add-neighbor") {
    add_neighbour(Vec2(number(arg(1), "x0"), number(arg(2), "y0")),
                  Vec2(number(arg(3), "x1"), number(arg(4), "y1")));
  } else if (cmd == "remove-neighbour" || cmd == "remove-neighbor") {
    remove_neighbour(static_cast<int64_t>(number(arg(1), "remove-neighbour")));
  } else if (cmd == "reset-scene") {
    reset_edits();
  } else if (cmd == "compare") {
    if (arg(1) != "on" && arg(1) != "off") fail("compare on | off");
    state_.compare.on = arg(1) == "on";
    if (state_.compare.on) request_compare();
  } else if (cmd == "compare-model") {
    state_.compare.model = arg(1) == "same" ? "" : arg(1);
    load_compare_model(state_.compare.model);
    if (state_.compare.on) request_compare();
  } else if (cmd == "compare-set") {
    if (set_knob(state_.compare.knobs, arg(1), arg(2)))
      request_compare();
    else
      apply_compare_selection();
  } else if (cmd == "follow" || cmd == "highlight" || cmd == "hover") {
    const int j = w.size() > 1 && w[1] != "off" ? static_cast<int>(number(w[1], cmd)) : -1;
    if (prediction_ && j >= prediction_->options.M) fail("no sample " + w[1]);
    if (cmd == "follow")
      state_.follow = j;
    else if (cmd == "highlight")
      state_.highlight = j;
    else
      hover_ = j;
  } else if (cmd == "replay") {
    replay_ = arg(1) == "off" ? -1 : static_cast<int>(number(arg(1), "replay"));
    if (prediction_) {
      replay_ = std::min(replay_, prediction_->options.M);
      state_.position = selected_position(*prediction_);
    }
  } else if (cmd == "agent") {
    const int i = static_cast<int>(number(arg(1), "agent"));
    if (i < 0 || i >= static_cast<int>(windows_.size()))
      fail("no sample " + arg(1) + " (" + std::to_string(windows_.size()) + " windows)");
    open_window(i);
  } else if (cmd == "evaluate") {
    for (size_t i = 1; i + 1 < w.size(); i += 2) {
      if (w[i] == "limit")
        eval_limit_ = static_cast<int>(number(w[i + 1], "limit"));
      else if (w[i] == "stride")
        eval_stride_ = static_cast<int>(number(w[i + 1], "stride"));
      else
        fail("evaluate [limit N] [stride S]");
    }
    state_.panels.failures = true;
    start_evaluation();
  } else if (cmd == "export") {
    const std::string& kind = arg(1);
    const std::string& path = arg(2);
    if (kind == "png")
      export_view_png(path);
    else if (kind == "svg")
      export_view_svg(path);
    else if (kind == "panel")
      export_panel_figure(path);
    else if (kind == "trace")
      export_trace(path);
    else if (kind == "state")
      save_state(state_, path);
    else if (kind == "scene")
      export_scene(path);
    else
      fail("export png | svg | panel | trace | state | scene FILE");
  } else if (cmd == "save-state") {
    save_state(state_, arg(1));
  } else if (cmd == "load-state") {
    apply_loaded_state(load_state(arg(1)));
  } else if (cmd == "open-model") {
    load_model(arg(1));
    if (model_) load_source();
  } else if (cmd == "open-scene") {
    source_.scene_path = arg(1);
    source_.data_dir.clear();
    source_.index = 0;
    load_source();
  } else if (cmd == "open-data") {
    source_.scene_path.clear();
    source_.data_dir = arg(1);
    source_.fold = arg(2);
    source_.split = w.size() > 3 ? w[3] : "test";
    source_.index = 0;
    load_source();
  } else if (cmd == "wait") {
    settle_frames_ = static_cast<int>(number(arg(1), "wait"));
    return false;
  } else {
    fail(
        "unknown command (quit, screenshot, step, toggle, layer, panel, hide, view, fit, zoom, "
        "set, edit-point, add-neighbour, remove-neighbour, reset-scene, compare, compare-model, "
        "compare-set, follow, highlight, hover, replay, agent, "
        "evaluate, export, save-state, load-state, open-model, open-scene, open-data, wait)");
  }
  return true;
}

}  // namespace dice::view
