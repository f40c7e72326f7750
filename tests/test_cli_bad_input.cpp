// Bad input through the `dice` command line, reader by reader (ETH/UCY text, scene JSON,
// safetensors, flags): every case of the issue's list is one line naming the file, line or
// field and what was expected, exit status 1, never a crash (a crash shows as status >= 128).
// The unit tests of each reader check the messages in detail; these check that the CLI passes
// them through intact.
#include <catch2/catch.hpp>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "cli_util.h"
#include "core/base/common.h"
#include "core/io/safetensors.h"

namespace fs = std::filesystem;

namespace {

const std::string kTiny = source_path("assets/models/tiny.safetensors");
const std::string kScene = source_path("assets/scenes/pedestrians.json");


std::string fresh_dir(const std::string& name) { return ::fresh_dir("cli_bad_input", name); }

// ---- ETH/UCY: a data directory whose eth test file (all_data/biwi_eth.txt) is `text`.
std::string eth_dir_with(const std::string& name, const std::string& text) {
  const std::string dir = fresh_dir(name);
  fs::create_directories(fs::path(dir) / "all_data");
  dice::write_file_atomic((fs::path(dir) / "all_data" / "biwi_eth.txt").string(), text);
  return dir;
}

std::string eth_predict(const std::string& dir) {
  return "predict --model " + kTiny + " --data " + dir + " --fold eth --split test --samples 4 --k 2";
}

// ---- safetensors: the bundled tiny model's container, edited.
struct Container {
  nlohmann::json header;
  std::string data;
};

uint64_t u64_le(const std::string& b) {
  uint64_t v = 0;
  for (int i = 7; i >= 0; --i) v = (v << 8) | static_cast<unsigned char>(b[i]);
  return v;
}

std::string u64_bytes(uint64_t n) {
  std::string out;
  for (int i = 0; i < 8; ++i) out.push_back(static_cast<char>((n >> (8 * i)) & 0xFF));
  return out;
}

Container tiny_container() {
  const std::string bytes = dice::read_file(kTiny);
  const uint64_t n = u64_le(bytes);
  // Edited copies drop the content hash, or the hash check would refuse every edit before the
  // check under test sees it; such a file loads "unverified", with a note on its own line.
  nlohmann::json header = nlohmann::json::parse(bytes.substr(8, n));
  header["__metadata__"].erase(dice::kContentHashKey);
  return {header, bytes.substr(8 + n)};
}

std::string write_container(const std::string& name, const Container& c) {
  const std::string header = c.header.dump();
  const std::string path = fresh_dir("st_" + name) + "/" + name;
  dice::write_file_atomic(path, u64_bytes(header.size()) + header + c.data);
  return path;
}

// The tiny model rewritten with every tensor as 16-bit floats (`dtype` F16 or BF16), values
// rounded towards zero from F32: a file another writer might produce.
std::string tiny_as_16_bit(const std::string& dtype) {
  const dice::TensorFile f32 = dice::read_safetensors(kTiny);
  nlohmann::json header = nlohmann::json::object();
  nlohmann::json meta = nlohmann::json::object();
  for (const auto& [k, v] : f32.metadata) meta[k] = v;
  header["__metadata__"] = meta;
  std::string data;
  for (const auto& [name, t] : f32.tensors) {
    const uint64_t begin = data.size();
    for (float v : t.data) {
      uint32_t bits;
      std::memcpy(&bits, &v, 4);
      uint16_t h;
      if (dtype == "BF16") {
        h = static_cast<uint16_t>(bits >> 16);
      } else {
        // binary32 → binary16 by truncation; the tiny weights are far from the F16 range limits.
        const uint32_t sign = (bits >> 16) & 0x8000u;
        const int exponent = static_cast<int>((bits >> 23) & 0xFF) - 127 + 15;
        const uint32_t mantissa = bits & 0x7FFFFFu;
        if (exponent <= 0) {
          h = static_cast<uint16_t>(sign);  // flush tiny values to ±0
        } else {
          REQUIRE(exponent < 31);
          h = static_cast<uint16_t>(sign | (uint32_t(exponent) << 10) | (mantissa >> 13));
        }
      }
      data.push_back(static_cast<char>(h & 0xFF));
      data.push_back(static_cast<char>(h >> 8));
    }
    header[name] = {{"dtype", dtype}, {"shape", t.shape}, {"data_offsets", {begin, data.size()}}};
  }
  return write_container("tiny_" + dtype + ".safetensors", {header, data});
}

std::string predict_with_model(const std::string& model) {
  return "predict --model " + model + " --scene " + kScene + " --samples 4 --k 2";
}

}  // namespace

TEST_CASE("ETH/UCY text through dice predict and dice data: one line naming file and line") {
  const std::string ok = "0 1 0 0\n10 1 0.5 0\n";
  struct Case {
    const char* name;
    std::string text;
    std::string fragment;
  };
  const std::vector<Case> cases = {
      {"non_numeric_x", ok + "20 1 abc 0\n", ":3: x: expected a number, found 'abc'"},
      {"non_numeric_frame", ok + "twenty 1 1 0\n", ":3: frame id: expected an integer"},
      {"non_numeric_agent", ok + "20 one 1 0\n", ":3: agent id: expected an integer"},
      {"nan_x", ok + "20 1 nan 0\n", ":3: x: expected a finite number, found 'nan'"},
      {"inf_y", ok + "20 1 1.0 inf\n", ":3: y: expected a finite number, found 'inf'"},
      {"neg_inf_y", ok + "20 1 1.0 -Infinity\n", ":3: y: expected a finite number"},
      {"duplicate_row", ok + "20 1 1 0\n10 1 0.7 0\n",
       ":4: duplicate row for agent 1 at frame 10 (first at line 2)"},
      {"truncated_last_line", ok + "20 1 1.0", ":3: expected 4 fields `frame agent x y`, found 3"},
      {"truncated_mid_line", ok + "2", ":3: expected 4 fields `frame agent x y`, found 1"},
      {"empty", "", "no observations"},
  };
  for (const Case& c : cases) {
    INFO(c.name);
    const std::string dir = eth_dir_with(c.name, c.text);
    const std::string file = dir + "/all_data/biwi_eth.txt";
    require_one_line_error(run_dice(eth_predict(dir)), {file, c.fragment});
  }
  // `dice data` reads the train files first: the first one of fold eth is biwi_hotel's.
  const std::string dir = fresh_dir("data_train");
  fs::create_directories(fs::path(dir) / "train");
  const std::string file = dir + "/train/biwi_hotel_train.txt";
  dice::write_file_atomic(file, ok + "20 1 0.5 NaN\n");
  require_one_line_error(run_dice("data --data " + dir + " --fold eth --json"),
                         {file + ":3: y: expected a finite number, found 'NaN'"});
  require_one_line_error(run_dice("data --data " + dir + " --fold hotel --json"),
                         {dir + "/train/biwi_eth_train.txt", "not found"});
  require_one_line_error(run_dice("data --data " + dir + "/absent --fold eth"),
                         {dir + "/absent", "not found"});
}

TEST_CASE("scene JSON through dice predict: one line naming the file and the field") {
  const std::string head = R"({"format": "dice-scene", "version": 1, "dt": 0.4, "agents": )";
  const std::string track = R"([[0, 0, 0], [1, 0.4, 0], [2, 0.8, 0], [3, 1.2, 0], [4, 1.6, 0],)"
                            R"( [5, 2.0, 0], [6, 2.4, 0], [7, 2.8, 0]])";
  struct Case {
    const char* name;
    std::string text;
    std::string fragment;
  };
  const std::vector<Case> cases = {
      {"string_coordinate", head + R"([{"id": 1, "track": [[0, "1.5", 2]]}]})",
       "agents[0].track[0]: expected [frame, x, y] numbers"},
      {"string_frame", head + R"([{"id": 1, "track": [["0", 1.5, 2]]}]})", "agents[0].track[0]"},
      {"string_id", head + R"([{"id": "one", "track": )" + track + "}]}", "agents[0].id"},
      {"string_dt", R"({"format": "dice-scene", "version": 1, "dt": "0.4", "agents": []})",
       "dt: expected a finite number, found string"},
      // JSON has no NaN or Infinity; Python's json.dump writes them anyway.
      {"nan_literal", head + R"([{"id": 1, "track": [[0, NaN, 2]]}]})", "invalid JSON"},
      {"infinity_literal", head + R"([{"id": 1, "track": [[0, 1, -Infinity]]}]})", "invalid JSON"},
      {"overflowing_number", head + R"([{"id": 1, "track": [[0, 1e400, 2]]}]})", "scene"},
      {"duplicate_frame", head + R"([{"id": 1, "track": [[0, 1, 2], [1, 1, 2], [1, 3, 4]]}]})",
       "agents[0].track[2]: duplicate frame 1"},
      {"duplicate_agent",
       head + R"([{"id": 4, "track": )" + track + R"(}, {"id": 4, "track": )" + track + "}]}",
       "agents[1].id: duplicate agent id 4"},
      {"truncated", (head + R"([{"id": 1, "track": )" + track + "}]}").substr(0, 120),
       "invalid JSON"},
      {"missing_agents", R"({"format": "dice-scene", "version": 1, "dt": 0.4})",
       "missing field \"agents\""},
      {"wrong_version", R"({"format": "dice-scene", "version": 9, "dt": 0.4, "agents": []})",
       "version: unsupported version 9"},
  };
  for (const Case& c : cases) {
    INFO(c.name);
    const std::string path = fresh_dir(std::string("scene_") + c.name) + "/" + c.name + ".json";
    dice::write_file_atomic(path, c.text);
    require_one_line_error(
        run_dice("predict --model " + kTiny + " --scene " + path + " --samples 4 --k 2"),
        {path + ": ", c.fragment});
  }
  require_one_line_error(run_dice("predict --model " + kTiny + " --scene /nonexistent/s.json"),
                         {"/nonexistent/s.json"});
}

TEST_CASE("safetensors through dice predict: one line naming the file and the tensor") {
  const std::string bytes = dice::read_file(kTiny);
  const uint64_t header_len = u64_le(bytes);
  {
    INFO("header length past the end of the file");
    const std::string path = fresh_dir("st_header_len") + "/header_len.safetensors";
    dice::write_file_atomic(path, u64_bytes(bytes.size()) + bytes.substr(8));
    require_one_line_error(run_dice(predict_with_model(path)),
                           {path, "header length", "past the end of the file"});
  }
  {
    INFO("header cut short");
    const std::string path = fresh_dir("st_header_cut") + "/header_cut.safetensors";
    dice::write_file_atomic(path, bytes.substr(0, 8 + header_len / 2));
    require_one_line_error(run_dice(predict_with_model(path)), {path, "past the end of the file"});
  }
  {
    INFO("data cut short");
    const std::string path = fresh_dir("st_data_cut") + "/data_cut.safetensors";
    dice::write_file_atomic(path, bytes.substr(0, bytes.size() - 6));
    require_one_line_error(run_dice(predict_with_model(path)), {path, "past the data buffer"});
  }
  {
    INFO("only the length");
    const std::string path = fresh_dir("st_stub") + "/stub.safetensors";
    dice::write_file_atomic(path, bytes.substr(0, 5));
    require_one_line_error(run_dice(predict_with_model(path)), {path, "shorter than the 8-byte"});
  }
  {
    INFO("a tensor's offsets past the data buffer");
    Container c = tiny_container();
    std::string last;
    uint64_t end = 0;
    for (const auto& [name, v] : c.header.items())
      if (name != "__metadata__" && v["data_offsets"][1].get<uint64_t>() > end) {
        end = v["data_offsets"][1].get<uint64_t>();
        last = name;
      }
    REQUIRE(end == c.data.size());
    c.header[last]["data_offsets"][1] = end + 4;
    const std::string path = write_container("offsets.safetensors", c);
    require_one_line_error(run_dice(predict_with_model(path)),
                           {path, "'" + last + "'", "past the data buffer"});
  }
  {
    INFO("overlapping offsets");
    Container c = tiny_container();
    auto& w = c.header["scorer.down.bias"]["data_offsets"];
    w[0] = w[0].get<uint64_t>() - 4;
    w[1] = w[1].get<uint64_t>() - 4;
    const std::string path = write_container("overlap.safetensors", c);
    require_one_line_error(run_dice(predict_with_model(path)), {path, "cover the data buffer"});
  }
  {
    INFO("unsupported dtype");
    Container c = tiny_container();
    c.header["scorer.down.bias"]["dtype"] = "I32";
    const std::string path = write_container("dtype.safetensors", c);
    require_one_line_error(run_dice(predict_with_model(path)),
                           {path, "'scorer.down.bias'", "dtype \"I32\" is not supported"});
  }
  {
    INFO("a 2-byte dtype over 4-byte data");
    Container c = tiny_container();
    c.header["scorer.down.bias"]["dtype"] = "F16";
    const std::string path = write_container("dtype_size.safetensors", c);
    require_one_line_error(run_dice(predict_with_model(path)),
                           {path, "'scorer.down.bias'", "does not match shape"});
  }
  {
    INFO("shape the config does not expect (same byte size)");
    Container c = tiny_container();
    auto& shape = c.header["denoiser.concat1._layer.weight"]["shape"];
    std::reverse(shape.begin(), shape.end());
    const std::string path = write_container("shape.safetensors", c);
    require_one_line_error(run_dice(predict_with_model(path)),
                           {path, "denoiser.concat1._layer.weight", "config expects"});
  }
  {
    INFO("shape that does not match the byte size");
    Container c = tiny_container();
    c.header["scorer.down.bias"]["shape"] = {2};
    const std::string path = write_container("shape_size.safetensors", c);
    require_one_line_error(run_dice(predict_with_model(path)),
                           {path, "'scorer.down.bias'", "does not match shape"});
  }
  {
    INFO("a missing tensor (the rest of the file valid)");
    dice::TensorFile f = dice::read_safetensors(kTiny);
    REQUIRE(f.tensors.erase("encoder.temporal_norm.bias") == 1);
    const std::string path = fresh_dir("st_missing") + "/missing.safetensors";
    dice::write_safetensors(f, path);
    require_one_line_error(run_dice(predict_with_model(path)),
                           {path, "encoder.temporal_norm.bias is missing"});
  }
  {
    INFO("a NaN weight");
    Container c = tiny_container();
    const uint64_t at = c.header["scorer.down.bias"]["data_offsets"][0].get<uint64_t>();
    const float nan = std::nanf("");
    std::memcpy(&c.data[at], &nan, 4);  // the host is little-endian, as the format
    const std::string path = write_container("nan.safetensors", c);
    require_one_line_error(run_dice(predict_with_model(path)),
                           {path, "'scorer.down.bias'", "NaN"});
  }
  {
    INFO("no model config in the metadata");
    Container c = tiny_container();
    c.header["__metadata__"].erase("dice_config");
    const std::string path = write_container("noconfig.safetensors", c);
    require_one_line_error(run_dice(predict_with_model(path)), {path, "dice_config"});
  }
  {
    INFO("a config field out of range");
    Container c = tiny_container();
    auto config = nlohmann::json::parse(c.header["__metadata__"]["dice_config"].get<std::string>());
    config["H"] = -3;
    c.header["__metadata__"]["dice_config"] = config.dump();
    const std::string path = write_container("badconfig.safetensors", c);
    require_one_line_error(run_dice(predict_with_model(path)), {path, "H"});
  }
  {
    INFO("not JSON in the header");
    const std::string path = fresh_dir("st_garbage") + "/garbage.safetensors";
    dice::write_file_atomic(path, u64_bytes(4) + "{\"a\"");
    require_one_line_error(run_dice(predict_with_model(path)), {path, "header: invalid JSON"});
  }
  const std::string folder = fresh_dir("st_folder");
  require_one_line_error(run_dice(predict_with_model(folder)), {folder + ": is a directory"});
}

TEST_CASE("F16 and BF16 copies of the tiny model load and predict through the CLI") {
  for (const std::string dtype : {"F16", "BF16"}) {
    INFO(dtype);
    const std::string path = tiny_as_16_bit(dtype);
    const CliResult info = run_dice("model info --model " + path);
    INFO(info.output);
    REQUIRE(info.status == 0);
    const CliResult r = run_dice(predict_with_model(path) + " --json " + path + ".trace.json");
    INFO(r.output);
    REQUIRE(r.status == 0);
    const auto trace = nlohmann::json::parse(dice::read_file(path + ".trace.json"));
    REQUIRE(trace["samples"]["world"].size() == 4);
  }
}

TEST_CASE("flags: impossible values are one-line errors naming the flag") {
  const std::string base = "predict --model " + kTiny + " --scene " + kScene;
  struct Case {
    std::string args;
    std::string fragment;
  };
  const std::vector<Case> cases = {
      {base + " --samples 10 --k 11", "--k: K = 11 exceeds M = 10"},
      {base + " --samples 1 --k 2", "exceeds M = 1"},
      {base + " --steps 3", "γ must divide H"},
      {base + " --steps 7", "γ must divide H"},
      {base + " --steps 400", "--steps"},
      {base + " --steps 0", "--steps"},
      {base + " --sampler ddpm --steps 100", "DDPM"},
      {base + " --sampler ddim2", "ddim2"},
      {base + " --samples 0", "--samples"},
      {base + " --samples -5", "--samples"},
      {base + " --samples 1e3", "--samples: expected an integer, got '1e3'"},
      {base + " --samples 99999999999999999999", "--samples"},
      {base + " --k x", "--k: expected an integer"},
      {base + " --k 0", "--k"},
      {base + " --omega -1", "--omega"},
      {base + " --omega inf", "--omega"},
      {base + " --omega 1m", "--omega: expected a finite number, got '1m'"},
      {base + " --radius 0 --select clustering", "--radius"},
      {base + " --eta-ddim -0.5", "--eta-ddim"},
      {base + " --eta-ddim nan", "--eta-ddim"},
      {base + " --seed -1", "--seed: expected a non-negative integer"},
      {base + " --seed 12abc", "--seed"},
      {base + " --threads 0", "--threads"},
      {base + " --index -1", "--index"},
      {base + " --index 99999", "--index: 99999 is past the last sample"},
      {base + " --agent x", "--agent"},
      {base + " --select nmx", "nmx"},
      {base + " --distance far", "far"},
      {base + " --samples", "--samples: expected a value"},
      {base + " --samples 5 --samples 6", "--samples given twice"},
      {base + " stray", "unexpected argument 'stray'"},
      {base + " --data /tmp", "either --scene FILE or --data"},
      {"predict --scene " + kScene, "--model is required"},
      // with DICE_DATA set the complaint is the missing --fold instead
      {"predict --model " + kTiny, std::getenv("DICE_DATA") ? "--fold" : "no input"},
      {"predict --model " + kTiny + " --data /tmp --fold atlantis", "unknown fold 'atlantis'"},
      {"predict --model " + kTiny + " --data /tmp --fold eth --split testing",
       "unknown split 'testing'"},
      {"data --data /tmp --fold Eth", "unknown fold 'Eth'"},
      {"data --data /tmp", "--fold is required"},
      {"data --fold eth --data /nonexistent/eth_ucy", "/nonexistent/eth_ucy"},
      {"bench --model " + kTiny + " --samples 20,x", "--samples: expected an integer, got 'x'"},
      {"bench --model " + kTiny + " --samples 0", "--samples"},
      {"bench --model " + kTiny + " --threads 0", "--threads"},
      {"bench --model " + kTiny + " --repeats 0", "--repeats"},
      {"bench --model " + kTiny + " --steps 10,7", "--steps: 7 does not divide H = 200"},
      {"bench --model /nonexistent/m.safetensors", "/nonexistent/m.safetensors"},
      {"eval --model " + kTiny + " --data /tmp --fold eth --selections nms:x",
       "--selections: 'nms:x': expected a finite number, got 'x'"},
      {"eval --model " + kTiny + " --data /tmp --fold eth --selections nms:0x10",
       "--selections: 'nms:0x10': expected a finite number, got '0x10'"},
      {"eval --model " + kTiny + " --data /tmp --fold eth --selections clustering:1e9",
       "--selections: 'clustering:1e9': r = 1e+09 is not a distance in (0, 1000] metres"},
      {"predict --model " + kTiny + " --scene " + kScene + " --omega 0x10",
       "--omega: expected a finite number, got '0x10'"},
      {"predict --model " + kTiny + " --scene " + kScene + " --omega 1e10",
       "--omega: ω = 1e+10 is not a distance in [0, 1000] metres"},
      {"predict --model " + kTiny + " --scene " + kScene + " --samples 100000",
       "--samples: 100000 is out of range [1, 10000]"},
      {"train --scene " + kScene + " --stage denoiser --out /tmp/dice_x.safetensors --epochs 0",
       "--epochs: 0 is out of range [1, 100000]"},
      {"train --scene " + kScene + " --stage denoiser --out /tmp/dice_x.safetensors --clip -1",
       "--clip: expected a gradient-norm bound > 0, got -1"},
      {"eval --model " + kTiny + " --data /tmp --fold eth --selections nms,greedy",
       "--selections: 'greedy' is not nms"},
      {"eval --model " + kTiny + " --data /tmp --fold eth --selections random:1",
       "random takes no parameter"},
      {"eval --model " + kTiny + " --data /tmp --fold eth --selections nms:0.5 --omega 1",
       "--selections replaces --omega"},
      {"eval --model " + kTiny + " --data /tmp --fold eth --selections nms:-1", "--selections"},
      {"eval --model " + kTiny + " --data /tmp --fold eth --input-scale 0", "--input-scale"},
      {"eval --model " + kTiny + " --data /tmp --fold eth --input-scale nan", "--input-scale"},
      {"train --data /tmp --fold eth --stage scorer --init " + kTiny +
           " --out /tmp/x.safetensors --tau 0",
       "--tau"},
      {"train --data /tmp --fold eth --stage denoiser --out /tmp/x.safetensors --tau 0.1",
       "--tau: only stage 2"},
      {"train --data /tmp --fold eth --stage scorer --init " + kTiny +
           " --out /tmp/x.safetensors --scorer-design resnet",
       "--scorer-design: expected \"paper\" or \"residual\""},
      {"train --data /tmp --fold eth --stage scorer --init " + kTiny +
           " --out /tmp/x.safetensors --scorer-loss hinge",
       "--scorer-loss: expected ce or rank"},
      {"train --data /tmp --fold eth --stage scorer --init " + kTiny +
           " --out /tmp/x.safetensors --candidates test",
       "--candidates: expected train or val"},
      {"train --data /tmp --fold eth --stage denoiser --out /tmp/x.safetensors --scorer-loss rank",
       "--scorer-loss: only stage 2"},
      {"train --data /tmp --fold eth --stage denoiser --out /tmp/x.safetensors --candidates val",
       "--candidates: only stage 2"},
  };
  for (const Case& c : cases) {
    INFO(c.args);
    require_one_line_error(run_dice(c.args), {c.fragment});
  }
}
