// Regression tests for the classes of defect a fuzzing and flag-abuse pass found (issue 12),
// each through the `dice` command line: deep nesting, frame ids near ±2^63, repeated keys,
// multi-line or huge messages, sizes trusted before arrays, inconsistent traces, checkpoint
// state, content hashes, non-regular files, outputs over inputs, stale temporaries and the
// smaller flag cases. Every case must end as one line naming the file or flag, exit status 1
// (a crash shows as status >= 128), and leave the user's files as they were.
#include <catch2/catch.hpp>

#include <algorithm>
#include <chrono>
#include <cstdint>
#include <filesystem>
#include <functional>
#include <nlohmann/json.hpp>
#include <string>
#include <sys/stat.h>
#include <sys/wait.h>
#include <unistd.h>
#include <vector>

#include "cli_util.h"
#include "core/base/common.h"
#include "core/io/safetensors.h"

namespace fs = std::filesystem;
using nlohmann::json;

namespace {

const std::string kTiny = source_path("assets/models/tiny.safetensors");
const std::string kScene = source_path("assets/scenes/pedestrians.json");
const std::string kRoad = source_path("assets/scenes/road.json");

std::string fresh_dir(const std::string& name) { return ::fresh_dir("cli_hardening", name); }

std::string write(const std::string& dir, const std::string& name, const std::string& bytes) {
  const std::string path = dir + "/" + name;
  dice::write_file_atomic(path, bytes);
  return path;
}


std::string predict_scene(const std::string& scene, const std::string& model = kTiny,
                          const std::string& knobs = " --samples 4 --k 2") {
  return "predict --model " + model + " --scene " + scene + knobs;
}

std::string nested(const std::string& open, const std::string& close, int depth) {
  std::string text;
  for (int i = 0; i < depth; ++i) text += open;
  for (int i = 0; i < depth; ++i) text += close;
  return text;
}

const std::string kSceneHead = R"({"format": "dice-scene", "version": 1, "dt": 0.4, "agents": )";

// A trace of the tiny model on the bundled scene, as JSON, made by `dice predict` itself.
json bundled_trace(const std::string& dir) {
  const std::string out = dir + "/trace.json";
  const CliResult r = run_dice(predict_scene(kScene, kTiny, " --samples 6 --k 3 --steps 4 --json " + out));
  INFO(r.output);
  REQUIRE(r.status == 0);
  return json::parse(dice::read_file(out));
}

std::string render_trace(const std::string& trace_path, const std::string& dir) {
  return "render --trace " + trace_path + " --layout panel --out " + dir + "/panel.svg";
}

// A dead process id: a child that has exited and been reaped.
pid_t dead_pid() {
  const pid_t child = fork();
  if (child == 0) _exit(0);
  int status = 0;
  waitpid(child, &status, 0);
  return child;
}

std::string bytes_of(const std::string& path) { return dice::read_file(path); }

}  // namespace

TEST_CASE("deeply nested JSON is refused, never a stack overflow") {
  const std::string dir = fresh_dir("nesting");
  // 200 000 levels: the recursive dump into an error message overflowed the stack here.
  const std::string scene = write(dir, "deep_scene.json",
                                  kSceneHead + "[{\"id\": 1, \"track\": " +
                                      nested("[", "]", 200000) + "}]}");
  require_one_line_error(run_dice(predict_scene(scene)), {scene, "nesting deeper than 64 levels"});
  const std::string bare = write(dir, "deep_object.json", nested("{\"a\":", "}", 100000));
  require_one_line_error(run_dice(predict_scene(bare)), {bare, "nesting deeper than 64"});

  const std::string trace = write(dir, "deep_trace.json",
                                  "{\"format\": \"dice-trace\", \"x\": " +
                                      nested("[", "]", 200000) + "}");
  require_one_line_error(run_dice(render_trace(trace, dir)), {trace, ": x[0][0]", "nesting deeper than 64"});

  // Inside a weights file: the model config in the metadata, and the header itself.
  dice::TensorFile file = dice::read_safetensors(kTiny);
  file.metadata["dice_config"] = nested("[", "]", 200000);
  const std::string weights = dir + "/deep_config.safetensors";
  dice::write_safetensors(file, weights);
  require_one_line_error(run_dice(predict_scene(kScene, weights)),
                         {weights, "model config", "nesting deeper"});
  const std::string header = "{\"__metadata__\": {\"a\": \"b\"}, \"t\": " +
                             nested("[", "]", 200000) + "}";
  std::string raw;
  for (int i = 0; i < 8; ++i) raw.push_back(static_cast<char>((header.size() >> (8 * i)) & 0xFF));
  const std::string deep_header = write(dir, "deep_header.safetensors", raw + header);
  require_one_line_error(run_dice("model info --model " + deep_header),
                         {deep_header, "header", "nesting deeper"});
}

TEST_CASE("frame ids near ±2^63 are refused, never overflowed") {
  const std::string dir = fresh_dir("frames");
  for (const std::string frame : {"9223372036854775807", "-9223372036854775808",
                                  "1000000000001"}) {
    INFO(frame);
    const std::string scene =
        write(dir, "scene.json",
              kSceneHead + "[{\"id\": 1, \"track\": [[0, 0, 0], [" + frame + ", 1, 1]]}]}");
    require_one_line_error(run_dice(predict_scene(scene)),
                           {scene, "agents[0].track[1][0]", "outside ±1000000000000"});
  }
  // The grid check subtracts the first frame: both ends of int64 in two tracks.
  const std::string two = write(dir, "two_tracks.json",
                                kSceneHead +
                                    "[{\"id\": 1, \"track\": [[-9223372036854775807, 0, 0]]},"
                                    " {\"id\": 2, \"track\": [[9223372036854775807, 1, 1]]}]}");
  require_one_line_error(run_dice(predict_scene(two)), {two, "outside"});

  // ETH/UCY text: the same bound, the same message, with the line.
  fs::create_directories(dir + "/eth/all_data");
  const std::string text = write(dir + "/eth/all_data", "biwi_eth.txt",
                                 "-9223372036854775808 1 0 0\n9223372036854775807 1 1 1\n");
  require_one_line_error(run_dice("predict --model " + kTiny + " --data " + dir +
                                  "/eth --fold eth --split test --samples 4 --k 2"),
                         {text + ":1: frame id -9223372036854775808 is outside"});
}

TEST_CASE("a key repeated in one JSON object is refused") {
  const std::string dir = fresh_dir("duplicate_keys");
  const std::string scene =
      write(dir, "scene.json",
            R"({"format": "dice-scene", "version": 1, "dt": 0.4, "dt": 0.1, "agents": []})");
  require_one_line_error(run_dice(predict_scene(scene)),
                         {scene, "key \"dt\" appears twice in one object"});
  const std::string nested_dup =
      write(dir, "nested.json",
            kSceneHead + R"([{"id": 1, "id": 2, "track": [[0, 0, 0]]}]})");
  require_one_line_error(run_dice(predict_scene(nested_dup)),
                         {nested_dup, "agents[0]: key \"id\" appears twice"});

  // A trace: the same key twice at its top level is refused, not resolved by "last wins".
  json trace = bundled_trace(dir);
  std::string text = trace.dump();
  text.insert(1, "\"scores\": [1, 2, 3, 4, 5, 6], ");
  const std::string trace_path = write(dir, "dup_trace.json", text);
  require_one_line_error(run_dice(render_trace(trace_path, dir)),
                         {trace_path, "key \"scores\" appears twice"});
}

TEST_CASE("errors stay one line: newlines escaped, long values cut") {
  const std::string dir = fresh_dir("one_line");
  const std::string scene = write(dir, "newline_key.json",
                                  R"({"format": "dice-scene", "version": 1, "dt": 0.4, )"
                                  R"("agents": [], "bad\nkey\r\u0001": 1})");
  const std::string error = require_one_line_error(run_dice(predict_scene(scene)),
                                                   {scene, "unknown field \"bad\\nkey\\r\\x01\""});
  (void)error;

  // A 5 MB string where a format name belongs, and as an unknown key.
  const std::string huge(5 << 20, 'x');
  const std::string value = write(dir, "huge_value.json",
                                  R"({"format": ")" + huge + R"(", "version": 1, "dt": 0.4, "agents": []})");
  const std::string e1 = require_one_line_error(run_dice(predict_scene(value)), {value, "format"});
  REQUIRE(e1.size() < 1200);
  const std::string key = write(dir, "huge_key.json",
                                R"({"format": "dice-scene", ")" + huge + R"(": 1})");
  const std::string e2 = require_one_line_error(run_dice(predict_scene(key)), {key, "more bytes"});
  REQUIRE(e2.size() < 1200);

  // ETH/UCY: a 5 MB token where a number belongs.
  fs::create_directories(dir + "/eth/all_data");
  const std::string text = write(dir + "/eth/all_data", "biwi_eth.txt", "0 1 " + huge + " 0\n");
  const std::string e3 = require_one_line_error(
      run_dice("predict --model " + kTiny + " --data " + dir +
               "/eth --fold eth --split test --samples 4 --k 2"),
      {text + ":1: x: expected a number"});
  REQUIRE(e3.size() < 1200);
}

TEST_CASE("a trace's declared sizes are not trusted before its arrays are checked") {
  const std::string dir = fresh_dir("trace_sizes");
  json trace = bundled_trace(dir);
  trace["options"]["samples"] = 1000000000;
  const std::string path = write(dir, "huge_m.json", trace.dump());
  const auto start = std::chrono::steady_clock::now();
  require_one_line_error(run_dice(render_trace(path, dir)),
                         {path, "options.samples", "[1, 10000]"});
  // Not a wall-clock assertion on speed: a 1e9-sample allocation would have failed differently.
  (void)start;
  trace["options"]["samples"] = 9000;  // within the bound, but the arrays hold 6
  const std::string lie = write(dir, "lying_m.json", trace.dump());
  require_one_line_error(run_dice(render_trace(lie, dir)), {lie, "expected 9000 entries, found 6"});
}

TEST_CASE("inconsistent traces are refused, naming the field") {
  const std::string dir = fresh_dir("trace_consistency");
  const json good = bundled_trace(dir);
  const std::string good_path = write(dir, "good.json", good.dump());
  {
    const CliResult r = run_dice(render_trace(good_path, dir));
    INFO(r.output);
    REQUIRE(r.status == 0);
  }
  struct Case {
    const char* name;
    std::function<void(json&)> edit;
    std::string fragment;
  };
  const std::vector<Case> cases = {
      {"kept_twice",
       [](json& t) { t["selection"]["kept"][1] = t["selection"]["kept"][0]; },
       "selection.kept[1]: candidate"},
      {"steps_mismatch", [](json& t) { t["options"]["steps"] = 5; t["options"]["gamma"] = 40; },
       "steps: holds 4 steps but options.steps is 5"},
      {"gamma_mismatch", [](json& t) { t["options"]["gamma"] = 7; },
       "options.gamma: γ = 7 times S = 4 is not H = 200"},
      {"eta_sequence", [](json& t) { t["steps"][1]["eta"] = 199; }, "steps[1].eta: expected η = 150"},
      {"kept_flag",
       [](json& t) {
         const int k = t["selection"]["kept"][0].get<int>();
         t["selection"]["decisions"][k]["kept"] = false;
       },
       "but candidate"},
      {"kept_order",
       [](json& t) {
         const int k = t["selection"]["kept"][0].get<int>();
         t["selection"]["decisions"][k]["kept_order"] = 2;
       },
       "kept_order: expected 0"},
      {"suppressed_by_unkept",
       [](json& t) {
         for (auto& d : t["selection"]["decisions"])
           if (!d["kept"].get<bool>()) {
             int other = 0;
             for (auto& e : t["selection"]["decisions"])
               if (!e["kept"].get<bool>() && e["candidate"] != d["candidate"])
                 other = e["candidate"].get<int>();
             d["suppressed_by"] = other;
             d["distance"] = 0.0;
             break;
           }
       },
       "is not kept, so it suppresses nothing"},
      {"duplicate_rank",
       [](json& t) { t["selection"]["decisions"][1]["rank"] = t["selection"]["decisions"][0]["rank"]; },
       "rank: rank"},
      {"omega_negative", [](json& t) { t["options"]["omega"] = -1; }, "options.omega: expected a number in [0, 1000]"},
      {"dt_zero", [](json& t) { t["sample"]["dt"] = 0; }, "sample.dt: expected a number in [1e-9, 1e9]"},
      {"eta_ddim_huge", [](json& t) { t["options"]["eta_ddim"] = 1e308; }, "options.eta_ddim"},
  };
  for (const Case& c : cases) {
    INFO(c.name);
    json t = good;
    c.edit(t);
    const std::string path = write(dir, std::string(c.name) + ".json", t.dump());
    require_one_line_error(run_dice(render_trace(path, dir)), {path, c.fragment});
  }
}

TEST_CASE("checkpoints: range-checked state, named JSON errors, content hashes") {
  const std::string dir = fresh_dir("checkpoints");
  const std::string out = dir + "/m.safetensors";
  const std::string train = "train --scene " + kScene + " --stage denoiser --config tiny --epochs 2 --out " +
                            out + " --resume";
  {
    const CliResult r = run_dice(train + " --stop-after-steps 2");
    INFO(r.output);
    REQUIRE(r.status == 0);
  }
  const std::string ckpt = out + ".ckpt";
  const dice::TensorFile saved = dice::read_safetensors(ckpt);
  REQUIRE(saved.content_hash_verified);
  const auto with_state = [&](const std::string& key, const json& value) {
    dice::TensorFile f = saved;
    json state = json::parse(f.metadata.at("train_state"));
    state[key] = value;
    f.metadata["train_state"] = state.dump();
    dice::write_safetensors(f, ckpt);
  };
  with_state("step_in_epoch", -1);
  require_one_line_error(run_dice(train), {ckpt, "train_state.step_in_epoch", "expected an integer in [0,"});
  with_state("step_in_epoch", int64_t(1) << 40);
  require_one_line_error(run_dice(train), {ckpt, "train_state.step_in_epoch"});
  with_state("epoch", 3);
  require_one_line_error(run_dice(train), {ckpt, "train_state.epoch", "[0, 2]"});
  with_state("data_rng", "12x");
  require_one_line_error(run_dice(train), {ckpt, "train_state.data_rng"});
  // Each field in range, together impossible: global_step is epoch · steps + step_in_epoch.
  with_state("global_step", json::parse(saved.metadata.at("train_state"))["global_step"].get<int64_t>() + 1);
  require_one_line_error(run_dice(train), {ckpt, "train_state", "contradict each other"});
  {
    dice::TensorFile f = saved;
    f.metadata["train_state"] = "{\"epoch\": ";
    dice::write_safetensors(f, ckpt);
    require_one_line_error(run_dice(train), {ckpt, "train_state: invalid JSON"});
    f.metadata["train_state"] = saved.metadata.at("train_state");
    f.metadata["train_options"] = "[1, 2";
    dice::write_safetensors(f, ckpt);
    require_one_line_error(run_dice(train), {ckpt, "train_options: invalid JSON"});
    f.metadata["train_options"] = saved.metadata.at("train_options");
    f.metadata["adam_steps"] = " 5";
    dice::write_safetensors(f, ckpt);
    require_one_line_error(run_dice(train), {ckpt, "adam_steps"});
  }

  // One flipped bit in a weight: refused on resume, not trained on.
  dice::write_safetensors(saved, ckpt);
  std::string bytes = bytes_of(ckpt);
  bytes[bytes.size() - 3] ^= 0x10;
  dice::write_file_atomic(ckpt, bytes);
  require_one_line_error(run_dice(train), {ckpt, "content hash mismatch"});

  // The same in a weights file, and the resumed run still works from an intact checkpoint.
  dice::write_safetensors(saved, ckpt);
  {
    const CliResult r = run_dice(train);
    INFO(r.output);
    REQUIRE(r.status == 0);
  }
  std::string weights = bytes_of(out);
  weights[weights.size() / 2 + 5] ^= 0x01;
  const std::string flipped = write(dir, "flipped.safetensors", weights);
  require_one_line_error(run_dice(predict_scene(kScene, flipped)),
                         {flipped, "content hash mismatch"});
}

TEST_CASE("files written before content hashes still load, with a note") {
  const std::string dir = fresh_dir("legacy");
  const std::string bytes = bytes_of(kTiny);
  uint64_t n = 0;
  for (int i = 7; i >= 0; --i) n = (n << 8) | static_cast<unsigned char>(bytes[i]);
  json header = json::parse(bytes.substr(8, n));
  REQUIRE(header["__metadata__"].contains(dice::kContentHashKey));
  header["__metadata__"].erase(dice::kContentHashKey);
  const std::string text = header.dump();
  std::string raw;
  for (int i = 0; i < 8; ++i) raw.push_back(static_cast<char>((text.size() >> (8 * i)) & 0xFF));
  const std::string legacy = write(dir, "legacy.safetensors", raw + text + bytes.substr(8 + n));
  const CliResult r = run_dice(predict_scene(kScene, legacy));
  INFO(r.output);
  REQUIRE(r.status == 0);
  REQUIRE(r.output.find("note: " + legacy + ": has no content hash") != std::string::npos);
  // Exactly once, however often the file is read in the process.
  REQUIRE(r.output.find("no content hash", r.output.find("no content hash") + 1) == std::string::npos);
  const CliResult info = run_dice("model info --model " + legacy);
  REQUIRE(info.output.find("content hash absent") != std::string::npos);
  const CliResult bundled = run_dice("model info --model " + kTiny);
  REQUIRE(bundled.output.find("content hash verified") != std::string::npos);
  // `dice model rewrite` gives an old file its hash.
  const std::string stamped = dir + "/stamped.safetensors";
  REQUIRE(run_dice("model rewrite --model " + legacy + " --out " + stamped).status == 0);
  REQUIRE(run_dice("model info --model " + stamped).output.find("content hash verified") !=
          std::string::npos);
}

TEST_CASE("non-regular files and oversized files are refused at once") {
  const std::string dir = fresh_dir("non_regular");
  for (const std::string device : {"/dev/urandom", "/dev/zero", "/dev/null"}) {
    require_one_line_error(run_dice(predict_scene(device)),
                           {device + ": is not a regular file (a character device)"});
    require_one_line_error(run_dice(render_trace(device, dir)), {device, "not a regular file"});
    require_one_line_error(run_dice("model info --model " + device), {device, "not a regular file"});
  }
  const std::string fifo = dir + "/fifo";
  REQUIRE(mkfifo(fifo.c_str(), 0600) == 0);
  require_one_line_error(run_dice(predict_scene(fifo)), {fifo + ": is not a regular file (a FIFO)"});
  require_one_line_error(run_dice(predict_scene(kScene, fifo)), {fifo, "a FIFO"});
  // A sparse 300 MB "scene" costs no disk, and is past the scene reader's 256 MiB limit.
  const std::string big = dir + "/big.json";
  dice::write_file_atomic(big, "{");
  fs::resize_file(big, 300u << 20);
  require_one_line_error(run_dice(predict_scene(big)),
                         {big + ": is 314572800 bytes, more than this reader's limit"});
}

TEST_CASE("an output that names an input is refused and the input survives") {
  const std::string dir = fresh_dir("overwrite");
  const std::string scene = write(dir, "scene.json", bytes_of(kScene));
  const std::string model = write(dir, "model.safetensors", bytes_of(kTiny));
  const std::string scene_before = bytes_of(scene), model_before = bytes_of(model);
  const std::string base = "predict --model " + model + " --scene " + scene + " --samples 4 --k 2";
  require_one_line_error(run_dice(base + " --json " + scene),
                         {"--json: " + scene + " is the --scene input"});
  require_one_line_error(run_dice(base + " --json " + model), {"--json", "is the --model input"});
  // Through a relative path and a symbolic link, too.
  fs::create_symlink(fs::absolute(scene), dir + "/link.json");
  require_one_line_error(run_dice(base + " --json " + dir + "/link.json"), {"is the --scene input"});
  require_one_line_error(run_dice(base + " --json " + dir + "/../overwrite/scene.json"),
                         {"is the --scene input"});
  require_one_line_error(run_dice("eval --model " + model + " --data " + dir +
                                  " --fold eth --samples 4 --json " + model),
                         {"is the --model input"});
  const std::string trace = dir + "/trace.json";
  REQUIRE(run_dice(base + " --json " + trace).status == 0);
  const std::string trace_before = bytes_of(trace);
  require_one_line_error(run_dice("render --trace " + trace + " --out " + trace),
                         {"--out", "is the --trace input"});
  require_one_line_error(run_dice("render --model " + model + " --scene " + scene + " --out " +
                                  scene + " --samples 4 --k 2"),
                         {"is the --scene input"});
  const std::string config = write(dir, "config.json", "{}");
  require_one_line_error(run_dice("model init --config " + config + " --out " + config),
                         {"--out", "is the --config input"});
  require_one_line_error(run_dice("train --scene " + scene + " --stage scorer --init " + model +
                                  " --out " + model),
                         {"is the --init input"});
  // What training writes beside --out counts too: OUT.ckpt over the --init file.
  const std::string stage1 = write(dir, "m2.ckpt", bytes_of(kTiny));
  require_one_line_error(run_dice("train --scene " + scene + " --stage scorer --init " + stage1 +
                                  " --out " + dir + "/m2"),
                         {"--out: " + stage1 + " is the --init input"});
  REQUIRE(bytes_of(stage1) == bytes_of(kTiny));
  REQUIRE(bytes_of(scene) == scene_before);
  REQUIRE(bytes_of(model) == model_before);
  REQUIRE(bytes_of(trace) == trace_before);
}

TEST_CASE("atomic writes leave no temporary behind and clear stale ones") {
  const std::string dir = fresh_dir("temps");
  const std::string out = dir + "/trace.json";
  const std::string stale = out + ".tmp." + std::to_string(dead_pid()) + ".0";
  const std::string live = out + ".tmp." + std::to_string(getppid()) + ".0";  // a live process
  dice::write_file_atomic(stale, "left by a killed run");
  dice::write_file_atomic(live, "being written by another process");
  const CliResult r = run_dice(predict_scene(kScene, kTiny, " --samples 4 --k 2 --json " + out));
  INFO(r.output);
  REQUIRE(r.status == 0);
  REQUIRE(!fs::exists(stale));
  REQUIRE(fs::exists(live));
  std::vector<std::string> names;
  for (const auto& entry : fs::directory_iterator(dir)) names.push_back(entry.path().filename());
  std::sort(names.begin(), names.end());
  REQUIRE(names == std::vector<std::string>{"trace.json", fs::path(live).filename().string()});
}

TEST_CASE("a model with no keys for an attention block predicts (lanes absent, no neighbours)") {
  // The tiny model has no map branch, and the road scene's vehicles can be alone in range:
  // the encoder's agent-agent block then has an empty key set (clang's UBSan saw null + offset).
  const CliResult r = run_dice("predict --model " + kTiny + " --scene " + kRoad + " --samples 4 --k 2");
  INFO(r.output);
  REQUIRE(r.status == 0);
  const std::string dir = fresh_dir("map_model");
  const std::string map_config = write(dir, "map.json", [] {
    json c = json::parse(run_dice("model info --model " + kTiny).output.substr(
        run_dice("model info --model " + kTiny).output.find('\n') + 1));
    c["use_map"] = true;
    return c.dump();
  }());
  const std::string map_model = dir + "/map.safetensors";
  REQUIRE(run_dice("model init --config " + map_config + " --out " + map_model).status == 0);
  const std::string no_lanes = write(dir, "no_lanes.json", bytes_of(kScene));
  const CliResult m = run_dice("predict --model " + map_model + " --scene " + no_lanes + " --samples 4 --k 2");
  INFO(m.output);
  REQUIRE(m.status == 0);
}

TEST_CASE("flags: the smaller cases of the flag-abuse pass") {
  const std::string base = predict_scene(kScene, kTiny, " --k 2");
  require_one_line_error(run_dice(base + " --eta-ddim 1e308"), {"--eta-ddim", "must be in [0, 1]"});
  require_one_line_error(run_dice(base + " --eta-ddim 1.5"), {"--eta-ddim"});
  require_one_line_error(run_dice(base + " --json ''"), {"--json: expected a value, found an empty string"});
  require_one_line_error(run_dice(base + " --json="), {"--json: expected a value"});
  require_one_line_error(run_dice(base + " --samples ' 5'"), {"--samples: expected an integer, got ' 5'"});
  require_one_line_error(run_dice(base + " --samples +5"), {"--samples: expected an integer, got '+5'"});
  require_one_line_error(run_dice(base + " --seed +1"), {"--seed: expected a non-negative integer"});
  require_one_line_error(run_dice(base + " --omega ' 1'"), {"--omega: expected a finite number"});
  for (const std::string verb : {"init", "info", "rewrite"}) {
    const CliResult help = run_dice("model " + verb + " --help");
    INFO(help.output);
    REQUIRE(help.status == 0);
    REQUIRE(help.output.find("usage: dice model " + verb) != std::string::npos);
  }
  const CliResult init_help = run_dice("model init --help");
  REQUIRE(init_help.output.find("JSON model config file") != std::string::npos);
  const CliResult model_help = run_dice("model --help");
  REQUIRE(model_help.status == 0);
  REQUIRE(model_help.output.find("FILE.json") != std::string::npos);
}
