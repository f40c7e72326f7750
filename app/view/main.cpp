// dice-view: open a model and a scene (or a dataset split) and inspect the reverse process,
// the scores and NMS. `--script` runs commands after the first frames (tests, screenshots).
#define GLFW_INCLUDE_NONE
#include <GLFW/glfw3.h>
#include <backends/imgui_impl_glfw.h>
#include <backends/imgui_impl_opengl3.h>
#include <imgui.h>

#include <algorithm>
#include <cfloat>
#include <chrono>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <memory>
#include <string>
#include <vector>

#include "app/view/frame_target.h"
#include "app/view/gl_context_glfw.h"
#include "app/view/view.h"
#include "core/base/common.h"
#include "core/base/version.h"
#include "core/data/scene.h"

namespace dice::view {
namespace {

const char* kUsage = R"(dice-view: the interactive inspector of dice predictions

  dice-view [--model FILE] [--scene FILE | --data DIR --fold F [--split S]] [--index I]
  dice-view --trace FILE   (a trace of any sampler, docs/trace.md; no model needed)
  dice-view --predictions SET [--index I]   (a prediction set, docs/predictions.md: FILE, A,B or
            a directory; its windows as traces, no model needed; --model opens one for side B)
            [--state FILE] [--save-state-on-exit FILE] [--script "CMD; CMD; …" | --script FILE]
            [--window-size WxH] [--ui-scale X] [--probe FILE]
  dice-view --version

With --state, the state's model, source, window and edits are reopened (unless --model, --scene
or --data say otherwise). Without --model the bundled assets/models/eth.safetensors (paper size, ETH fold) is opened, or
for a scene with lanes the bundled map model assets/models/tiny-road.safetensors; without a
source, the bundled assets/scenes/pedestrians.json.

--save-state-on-exit writes the view state (with what is open) when the window closes and on
Ctrl+S; --state reopens it. --probe writes, every frame that changes it, the screen rectangles
of the main widgets and the view state as JSON (what the real-input GUI test reads).

Keys: Space play/pause · ←/→ step · Home/End · ↑/↓ previous/next agent · X x̂0 · G ghost · D density
· F fit · E edit mode · Esc cancel "add a neighbour" / unpick · Ctrl+S save state · Ctrl+Q quit
Mouse: drag to pan, wheel to zoom, hover a trajectory for its numbers, click to pick it, click
a neighbour's ring to make it the target. Edit mode: drag a history point to move it, right-click
a neighbour to remove it, "add a neighbour" then drag from its first to its last position.

A prediction set lists its windows (scene, agent, frame) in the agent list; each opens as a trace
of it would, selected with K, the selector, ω and r (M, steps, sampler, precision, seed and
editing are disabled). The failure finder evaluates the set (dice eval --predictions) and lists
its windows by regret, by the oracle's score rank or by minFDE; a row opens that window.
Compare puts a set on side B (compare-predictions, "open B's set"): B shows the set's window of
A's scene, agent and frame (or says the set has none), locked to A's timeline.

Script commands (run one per frame once the window has settled; each waits for the prediction
or evaluation it started): step N|scored|selected|+1|-1, toggle x0|ghost|play|loop|colour|edit|LAYER,
layer NAME on|off, panel NAME, hide NAME (open, timeline, scorer, failures, export), view
world|agent, fit, zoom F, set M|steps|seed|sampler|precision|K|omega|radius|selector|medoid-temperature
VALUE, compare on|off,
compare-model FILE|same, compare-trace FILE|off, compare-predictions SET|off, compare-set KNOB VALUE
(B's knobs), colour-scale rank|probability|robust|range,
density endpoints|samples|off, edit-point I X Y (world metres),
add-neighbour X0 Y0 X1 Y1, remove-neighbour ID, reset-scene, follow J, highlight J,
hover J, replay N|off, agent I, evaluate [limit N] [stride S] [sort regret|oracle-rank|minfde],
failure-row N (the failure table's row N as sorted: opens its window), export
png|svg|panel|trace|video|state|scene FILE, save-state FILE, load-state FILE, open-trace FILE,
open-predictions SET, open-model FILE, open-scene FILE, open-data DIR FOLD [SPLIT], wait N,
screenshot FILE.png, quit.
Layers: lanes, neighbours, history, truth, samples, kept, suppressed, omega, colourbar, legend,
density, attention.)";

struct Args {
  ViewOptions view;
  int width = 1600, height = 1000;
  double ui_scale = 0;  // 0: from the monitor's content scale
};

Args parse_args(int argc, char** argv, const std::string& assets) {
  Args a;
  a.view.assets_dir = assets;
  std::string script;
  for (int i = 1; i < argc; ++i) {
    const std::string flag = argv[i];
    auto value = [&]() -> std::string {
      if (i + 1 >= argc) fail(flag + ": needs a value");
      return argv[++i];
    };
    if (flag == "--help" || flag == "-h") {
      std::puts(kUsage);
      std::exit(0);
    } else if (flag == "--version") {
      std::printf("dice-view %s\n", dice::version());
      std::exit(0);
    } else if (flag == "--trace") {
      a.view.source.trace_path = value();
    } else if (flag == "--predictions") {
      a.view.source.predictions_path = value();
      if (a.view.source.predictions_path.empty())
        fail("--predictions: needs a set file, A,B or a directory");
    } else if (flag == "--model") {
      a.view.source.model_path = value();
    } else if (flag == "--scene") {
      a.view.source.scene_path = value();
    } else if (flag == "--data") {
      a.view.source.data_dir = value();
    } else if (flag == "--fold") {
      a.view.source.fold = value();
    } else if (flag == "--split") {
      a.view.source.split = value();
    } else if (flag == "--index") {
      const std::string v = value();
      char* end = nullptr;
      const long index = std::strtol(v.c_str(), &end, 10);
      if (*end || index < 0) fail("--index: '" + v + "' is not a window index");
      a.view.source.index = static_cast<int>(index);
    } else if (flag == "--state") {
      a.view.state_path = value();
    } else if (flag == "--save-state-on-exit") {
      a.view.save_state_path = value();
    } else if (flag == "--probe") {
      a.view.probe_path = value();
    } else if (flag == "--script") {
      const std::string v = value();
      std::error_code ec;
      script = std::filesystem::is_regular_file(v, ec) ? read_file(v) : v;
    } else if (flag == "--window-size") {
      const std::string v = value();
      if (std::sscanf(v.c_str(), "%dx%d", &a.width, &a.height) != 2 || a.width < 320 ||
          a.height < 240 || a.width > 16384 || a.height > 16384)
        fail("--window-size: '" + v + "' is not WxH with W ≥ 320 and H ≥ 240");
    } else if (flag == "--ui-scale") {
      a.ui_scale = std::atof(value().c_str());
      if (!(a.ui_scale > 0.25 && a.ui_scale <= 8)) fail("--ui-scale: must be in (0.25, 8]");
    } else {
      fail("unknown flag '" + flag + "' (dice-view --help lists them)");
    }
  }
  if (!a.view.source.scene_path.empty() && !a.view.source.data_dir.empty())
    fail("--scene and --data: give one source");
  if (!a.view.source.predictions_path.empty()) {
    // A set needs no model either (--model may come along for side B, or for the next Open).
    if (!a.view.source.trace_path.empty()) fail("--predictions and --trace: give one source");
    if (!a.view.source.scene_path.empty() || !a.view.source.data_dir.empty())
      fail("--predictions: a prediction set is its own source; drop --scene / --data");
    a.view.source_given = true;
    a.view.script = split_script(script);
    return a;
  }
  if (!a.view.source.trace_path.empty()) {
    // A trace needs no model: it is shown as recorded (--model may come along for side B).
    if (!a.view.source.scene_path.empty() || !a.view.source.data_dir.empty())
      fail("--trace: a trace is its own source; drop --scene / --data");
    a.view.source_given = true;
    a.view.script = split_script(script);
    return a;
  }
  a.view.source_given = !a.view.source.model_path.empty() || !a.view.source.scene_path.empty() ||
                        !a.view.source.data_dir.empty();
  if (a.view.source.model_path.empty()) {
    a.view.source.model_path = assets + "/models/eth.safetensors";
    // A scene with lanes opens with the bundled map model, trained on synthetic roads: the ETH
    // model has no map branch and has never seen a vehicle.
    const std::string road_model = assets + "/models/tiny-road.safetensors";
    std::error_code ec;
    if (!a.view.source.scene_path.empty() && std::filesystem::is_regular_file(road_model, ec)) {
      try {
        if (!read_scene_json(a.view.source.scene_path).lanes.empty())
          a.view.source.model_path = road_model;
      } catch (const std::exception&) {
        // An unreadable scene is reported, by file and line, when the view opens it.
      }
    }
  }
  if (a.view.source.scene_path.empty() && a.view.source.data_dir.empty())
    a.view.source.scene_path = assets + "/scenes/pedestrians.json";
  a.view.script = split_script(script);
  return a;
}

// DejaVu Sans with the Greek, sub/superscript and arrow ranges the labels use (ψ, ω, η, x̂₀, →),
// rasterised at the device pixel size so text stays sharp on HiDPI screens.
void load_font(const std::string& assets, double ui_scale) {
  ImGuiIO& io = ImGui::GetIO();
  static const ImWchar ranges[] = {0x0020, 0x00FF, 0x0100, 0x017F, 0x0300, 0x036F, 0x0370,
                                   0x03FF, 0x2000, 0x206F, 0x2070, 0x209F, 0x2190, 0x21FF,
                                   0x2200, 0x22FF, 0x25A0, 0x25FF, 0};
  const std::string path = assets + "/fonts/DejaVuSans.ttf";
  std::error_code ec;
  if (std::filesystem::is_regular_file(path, ec)) {
    ImFontConfig config;
    config.OversampleH = 2;
    if (io.Fonts->AddFontFromFileTTF(path.c_str(), static_cast<float>(15.0 * ui_scale), &config,
                                     ranges))
      return;
  }
  std::fprintf(stderr, "dice-view: %s not found; using ImGui's built-in font\n", path.c_str());
  ImFontConfig config;
  config.SizePixels = static_cast<float>(13.0 * ui_scale);
  io.Fonts->AddFontDefault(&config);
}

// Input arrives through GLFW callbacks installed before ImGui's (ImGui's backend chains to them):
// keys go into the View's queue, and every event wakes the loop for a few frames.
struct Input {
  KeyQueue keys;      // the View's shortcuts
  InputTrickle text;  // what ImGui's widgets see, in order (view_logic.h)
  uint64_t events = 0;
};
Input* g_input = nullptr;

void on_key(GLFWwindow*, int key, int, int action, int mods) {
  Input& in = *g_input;
  in.keys.push(key, action, mods);
  ++in.events;
  if (action == GLFW_PRESS || action == GLFW_RELEASE) in.text.key(key, action == GLFW_PRESS);
}

void sync_modifiers(ImGuiIO& io) {  // as ImGui's GLFW backend computes them
  io.KeyCtrl = io.KeysDown[GLFW_KEY_LEFT_CONTROL] || io.KeysDown[GLFW_KEY_RIGHT_CONTROL];
  io.KeyShift = io.KeysDown[GLFW_KEY_LEFT_SHIFT] || io.KeysDown[GLFW_KEY_RIGHT_SHIFT];
  io.KeyAlt = io.KeysDown[GLFW_KEY_LEFT_ALT] || io.KeysDown[GLFW_KEY_RIGHT_ALT];
  io.KeySuper = io.KeysDown[GLFW_KEY_LEFT_SUPER] || io.KeysDown[GLFW_KEY_RIGHT_SUPER];
}

// Between glfwPollEvents and ImGui::NewFrame: ImGui's backend has applied every event of the
// batch at once; replace that with the part of the batch this frame can show in order.
void trickle_into_imgui(Input& in, ImGuiIO& io) {
  const InputTrickle::Frame frame = in.text.next_frame();
  const int n = static_cast<int>(IM_ARRAYSIZE(io.KeysDown));
  for (int key : in.text.touched_keys())
    if (key >= 0 && key < n) io.KeysDown[key] = in.text.is_down(key);
  sync_modifiers(io);
  io.InputQueueCharacters.resize(0);
  for (unsigned c : frame.characters) io.AddInputCharacter(c);
}

void on_char(GLFWwindow*, unsigned int c) {
  ++g_input->events;
  g_input->text.character(c);
}
void on_cursor(GLFWwindow*, double, double) { ++g_input->events; }
void on_button(GLFWwindow*, int, int, int) { ++g_input->events; }
void on_scroll(GLFWwindow*, double, double) { ++g_input->events; }
void on_enter(GLFWwindow*, int) { ++g_input->events; }
void on_focus(GLFWwindow*, int) { ++g_input->events; }
void on_size(GLFWwindow*, int, int) { ++g_input->events; }
void on_refresh(GLFWwindow*) { ++g_input->events; }

int run(int argc, char** argv) {
  Args args = parse_args(argc, argv, DICE_ASSETS_DIR);
  GLFWwindow* window = create_window(args.width, args.height, "dice-view");
  glfwSwapInterval(1);
  Input input;
  g_input = &input;
  glfwSetKeyCallback(window, on_key);
  glfwSetCharCallback(window, on_char);
  glfwSetCursorPosCallback(window, on_cursor);
  glfwSetMouseButtonCallback(window, on_button);
  glfwSetScrollCallback(window, on_scroll);
  glfwSetCursorEnterCallback(window, on_enter);
  glfwSetWindowFocusCallback(window, on_focus);
  glfwSetFramebufferSizeCallback(window, on_size);
  glfwSetWindowRefreshCallback(window, on_refresh);
  // A finished prediction or evaluation wakes a loop that waits for events (thread-safe).
  args.view.wake = [] { glfwPostEmptyEvent(); };
  auto context = std::make_unique<GlfwContext>(window);

  float content_x = 1, content_y = 1;
  glfwGetWindowContentScale(window, &content_x, &content_y);
  const double ui_scale = args.ui_scale > 0 ? args.ui_scale : std::max(1.0f, content_x);

  IMGUI_CHECKVERSION();
  ImGui::CreateContext();
  ImGuiIO& io = ImGui::GetIO();
  // The layout is computed every frame; nothing to remember between runs but the view state.
  io.IniFilename = nullptr;
  ImGui::StyleColorsDark();
  ImGui::GetStyle().ScaleAllSizes(static_cast<float>(ui_scale));
  load_font(args.view.assets_dir, ui_scale);
  ImGui_ImplGlfw_InitForOpenGL(window, true);
  if (!ImGui_ImplOpenGL3_Init("#version 330 core")) fail("ImGui's OpenGL 3 backend did not start");

  int exit_code = 0;
  {
    FrameTarget target(*context);
    View view(*context, args.view);
    view.ui_scale = ui_scale;
    auto last = std::chrono::steady_clock::now();
    // ImGui settles hover, layout and popups over a frame or two after each event; then the
    // loop sleeps until the next event, unless something animates or computes.
    constexpr int kSettleFrames = 3;
    int settle = kSettleFrames;
    uint64_t events_seen = input.events;
    while (!glfwWindowShouldClose(window) && !view.wants_quit()) {
      const bool hidden = glfwGetWindowAttrib(window, GLFW_ICONIFIED) ||
                          !glfwGetWindowAttrib(window, GLFW_VISIBLE);
      const double wait = view.idle_wait_seconds(hidden);
      if (settle > 0 || wait <= 0)
        glfwPollEvents();
      else
        glfwWaitEventsTimeout(wait);
      if (input.events != events_seen) {
        events_seen = input.events;
        settle = kSettleFrames;
      } else if (settle > 0) {
        --settle;
      }
      if (hidden && !view.scripted()) {
        view.background_tick();  // take finished work; nothing is drawn where nobody looks
        last = std::chrono::steady_clock::now();
        continue;
      }
      trickle_into_imgui(input, io);
      if (input.text.pending()) settle = std::max(settle, 1);  // the rest goes in the next frame
      for (const KeyEvent& e : input.keys.drain()) view.key_event(e);
      const auto now = std::chrono::steady_clock::now();
      const double dt = std::chrono::duration<double>(now - last).count();
      last = now;
      ImGui_ImplOpenGL3_NewFrame();
      ImGui_ImplGlfw_NewFrame();
      if (view.scripted()) io.MousePos = ImVec2(-FLT_MAX, -FLT_MAX);
      ImGui::NewFrame();
      view.frame(dt);
      ImGui::Render();
      int fb_w = 0, fb_h = 0, win_w = 0, win_h = 0;
      glfwGetFramebufferSize(window, &fb_w, &fb_h);
      glfwGetWindowSize(window, &win_w, &win_h);
      const double device_scale = win_w > 0 ? static_cast<double>(fb_w) / win_w : 1.0;
      target.begin(fb_w, fb_h, {0.10f, 0.10f, 0.11f, 1});
      view.draw_canvas(target, device_scale, fb_w, fb_h);
      target.begin_ui();
      ImGui_ImplOpenGL3_RenderDrawData(ImGui::GetDrawData());
      target.end_and_present();
      view.after_frame(target);
      glfwSwapBuffers(window);
      view.presented();
    }
    view.save_on_exit();
    exit_code = view.exit_code();
  }
  ImGui_ImplOpenGL3_Shutdown();
  ImGui_ImplGlfw_Shutdown();
  ImGui::DestroyContext();
  context.reset();
  glfwDestroyWindow(window);
  glfwTerminate();
  return exit_code;
}

}  // namespace
}  // namespace dice::view

int main(int argc, char** argv) {
  dice::keep_freed_memory();
  try {
    return dice::view::run(argc, argv);
  } catch (const dice::Error& e) {
    std::fprintf(stderr, "dice-view: %s\n", e.what());
    return 1;
  }
}
