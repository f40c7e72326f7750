// Outputs and merges under hostile conditions, through the `dice` command line: devices, FIFOs,
// sockets and links as outputs, long names, two outputs at one path, a second training on one
// --out, shards that are not the shards of one run, paths that are not UTF-8, a recorded
// selection that would make drawing unbounded, and text from files reaching the terminal.
#include <catch2/catch.hpp>

#include <cstdint>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <string>
#include <sys/socket.h>
#include <sys/stat.h>
#include <sys/un.h>
#include <thread>
#include <unistd.h>

#include "cli_util.h"
#include "core/base/common.h"
#include "core/io/safetensors.h"

namespace fs = std::filesystem;
using nlohmann::json;

namespace {

const std::string kTiny = source_path("assets/models/tiny.safetensors");
const std::string kScene = source_path("assets/scenes/pedestrians.json");

std::string fresh_dir(const std::string& name) { return ::fresh_dir("cli_outputs", name); }

std::string predict(const std::string& out) {
  return "predict --model " + kTiny + " --scene " + kScene + " --samples 4 --steps 2 --k 2 --json " +
         out;
}

bool is_char_device(const std::string& path) {
  struct stat s {};
  return ::stat(path.c_str(), &s) == 0 && S_ISCHR(s.st_mode);
}

}  // namespace

TEST_CASE("an output that is a device or a FIFO is written through, never replaced") {
  const std::string dir = fresh_dir("devices");
  REQUIRE(is_char_device("/dev/null"));
  const CliResult r = run_dice(predict("/dev/null"));
  INFO(r.output);
  CHECK(r.status == 0);
  CHECK(is_char_device("/dev/null"));  // as root, a rename would have replaced it
  for (const auto& entry : fs::directory_iterator("/dev"))
    CHECK(entry.path().filename().string().rfind("null.tmp.", 0) != 0);

  // /dev/stdout names this process's descriptor: the trace comes out there, before the summary.
  const CliResult out = run_dice(predict("/dev/stdout"));
  INFO(out.output.substr(0, 300));
  CHECK(out.status == 0);
  CHECK(out.output.find("\"format\": \"dice-trace\"") < out.output.find("trace written to"));

  // A FIFO with no reader: one line at once, not a wait.
  const std::string fifo = dir + "/fifo";
  REQUIRE(mkfifo(fifo.c_str(), 0600) == 0);
  require_one_line_error(run_dice(predict(fifo)), {fifo, "is a FIFO with no reader"});
  struct stat s {};
  REQUIRE(::stat(fifo.c_str(), &s) == 0);
  CHECK(S_ISFIFO(s.st_mode));

  // With a reader, the whole trace comes through the FIFO.
  std::string received;
  std::thread reader([&] {
    std::ifstream in(fifo, std::ios::binary);
    received.assign(std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>());
  });
  // The reader's open blocks until a writer comes; give it a moment to be there first.
  std::this_thread::sleep_for(std::chrono::milliseconds(200));
  const CliResult through = run_dice(predict(fifo));
  reader.join();
  INFO(through.output);
  CHECK(through.status == 0);
  REQUIRE(::stat(fifo.c_str(), &s) == 0);
  CHECK(S_ISFIFO(s.st_mode));
  REQUIRE(!received.empty());
  CHECK(json::parse(received)["format"] == "dice-trace");

  // A socket is neither a file nor a device: refused, left in place.
  const std::string socket_path = dir + "/sock";
  const int fd = ::socket(AF_UNIX, SOCK_STREAM, 0);
  REQUIRE(fd >= 0);
  sockaddr_un address{};
  address.sun_family = AF_UNIX;
  std::snprintf(address.sun_path, sizeof address.sun_path, "%s", socket_path.c_str());
  REQUIRE(::bind(fd, reinterpret_cast<sockaddr*>(&address), sizeof address) == 0);
  require_one_line_error(run_dice(predict(socket_path)), {socket_path, "is a socket"});
  ::close(fd);
  REQUIRE(::stat(socket_path.c_str(), &s) == 0);
  CHECK(S_ISSOCK(s.st_mode));
  require_one_line_error(run_dice(predict(dir)), {dir, "is a directory"});

  // The training log is an output too: a FIFO there is not a wait.
  const std::string log_fifo = dir + "/m.safetensors.log.jsonl";
  REQUIRE(mkfifo(log_fifo.c_str(), 0600) == 0);
  require_one_line_error(run_dice("train --scene " + kScene + " --stage denoiser --config tiny "
                                  "--epochs 1 --out " + dir + "/m.safetensors"),
                         {log_fifo, "is a FIFO with no reader"});
}

TEST_CASE("a symbolic link as output: the target is replaced atomically, the link stays") {
  const std::string dir = fresh_dir("links");
  dice::write_file_atomic(dir + "/target.json", "old");
  fs::create_symlink("target.json", dir + "/link.json");
  const CliResult r = run_dice(predict(dir + "/link.json"));
  INFO(r.output);
  REQUIRE(r.status == 0);
  CHECK(fs::is_symlink(dir + "/link.json"));
  CHECK(json::parse(dice::read_file(dir + "/target.json"))["format"] == "dice-trace");
  // A dangling link names the file to create.
  fs::create_symlink("made.json", dir + "/dangling.json");
  REQUIRE(run_dice(predict(dir + "/dangling.json")).status == 0);
  CHECK(fs::is_symlink(dir + "/dangling.json"));
  CHECK(fs::is_regular_file(dir + "/made.json"));
  // Nothing left behind in the folder but what was asked for.
  int entries = 0;
  for (const auto& entry : fs::directory_iterator(dir)) {
    ++entries;
    CHECK(entry.path().filename().string().find(".tmp.") == std::string::npos);
  }
  CHECK(entries == 4);
}

TEST_CASE("an output name of 250 bytes is written (its temporary gets a short name)") {
  const std::string dir = fresh_dir("long_name");
  const std::string name = std::string(245, 'n') + ".json";
  REQUIRE(name.size() == 250);
  const CliResult r = run_dice(predict(dir + "/" + name));
  INFO(r.output);
  REQUIRE(r.status == 0);
  CHECK(json::parse(dice::read_file(dir + "/" + name))["format"] == "dice-trace");
  int entries = 0;
  for (const auto& entry : fs::directory_iterator(dir)) (void)entry, ++entries;
  CHECK(entries == 1);
}

TEST_CASE("two outputs of one command may not be one file") {
  const std::string dir = fresh_dir("two_outputs");
  const std::string data = data_dir_or_empty();
  // Refused before anything is read, so the data need not exist.
  const std::string out = dir + "/x.json";
  require_one_line_error(
      run_dice("eval --model " + kTiny + " --data " + dir + " --fold eth --split val "
               "--selections nms:0.5,random --write-selection " + out + " --json " + out),
      {"--write-selection", "is also the --json output"});
  require_one_line_error(
      run_dice("eval --model " + kTiny + " --data " + dir + " --fold eth --split val "
               "--selections nms:0.5,random --write-selection " + dir + "/../two_outputs/x.json --json " + out),
      {"is also the --json output"});
  CHECK(!fs::exists(out));
}

TEST_CASE("a second training on one --out is refused, naming the holder's PID") {
  const std::string dir = fresh_dir("lock");
  const std::string out = dir + "/m.safetensors";
  {
    const dice::FileLock held(out + ".lock", "--out " + out);  // as a running training holds it
    const std::string error = require_one_line_error(
        run_dice("train --scene " + kScene + " --stage denoiser --config tiny --epochs 1 --out " + out),
        {"--out " + out, "is in use by another process", "(PID " + std::to_string(::getpid()) + ")"});
    CHECK(!fs::exists(out));
    CHECK(!fs::exists(out + ".log.jsonl"));
  }
  // Released (as by a process that died): the next training runs.
  const CliResult r = run_dice("train --scene " + kScene +
                               " --stage denoiser --config tiny --epochs 1 --limit 8 --val-limit 2 --out " + out);
  INFO(r.output);
  CHECK(r.status == 0);
}

TEST_CASE("dice eval merge accepts exactly the shards of one run") {
  const std::string dir = fresh_dir("merge");
  const auto eval = [&](const std::string& model, const std::string& extra, const std::string& out) {
    const CliResult r = run_dice("eval --model " + model + " --scene " + kScene +
                                 " --samples 6 --steps 2 --ks 1,3 --threads 1 --json " + out + " " + extra);
    INFO(r.output);
    REQUIRE(r.status == 0);
    return json::parse(dice::read_file(out));
  };
  json s0 = eval(kTiny, "--shard 0/2", dir + "/s0.json");
  json s1 = eval(kTiny, "--shard 1/2", dir + "/s1.json");
  const auto merge = [&](const std::string& a, const std::string& b) {
    return run_dice("eval merge " + a + " " + b + " --json " + dir + "/m.json");
  };
  REQUIRE(merge(dir + "/s0.json", dir + "/s1.json").status == 0);
  const auto save = [&](const json& j, const std::string& name) {
    dice::write_file_atomic(dir + "/" + name, j.dump());
    return dir + "/" + name;
  };
  REQUIRE(s0["per_agent"].size() >= 2);

  // A window duplicated inside one shard (the declared count adjusted too).
  json dup = s0;
  dup["per_agent"].push_back(dup["per_agent"][0]);
  dup["agents"] = dup["per_agent"].size();
  require_one_line_error(merge(save(dup, "dup.json"), dir + "/s1.json"), {"dup.json", "windows"});
  // A window of shard 1 placed in shard 0.
  json moved = s0;
  moved["per_agent"].push_back(s1["per_agent"][0]);
  moved["agents"] = moved["per_agent"].size();
  require_one_line_error(merge(save(moved, "moved.json"), dir + "/s1.json"), {"moved.json", "windows"});
  // per_agent emptied, the declared count left as it was.
  json emptied = s0;
  emptied["per_agent"] = json::array();
  require_one_line_error(merge(save(emptied, "emptied.json"), dir + "/s1.json"),
                         {"emptied.json", "per_agent holds 0 entries", "\"agents\" says"});
  // Negative and enormous errors.
  json negative = s0;
  negative["per_agent"][0]["min_fde"][0] = -1.0;
  require_one_line_error(merge(save(negative, "negative.json"), dir + "/s1.json"),
                         {"negative.json", "per_agent[0].min_fde[0]", "metres in [0, 1e9]"});
  json huge = s0;
  huge["per_agent"][0]["oracle_ade"] = 1e308;
  require_one_line_error(merge(save(huge, "huge.json"), dir + "/s1.json"),
                         {"huge.json", "per_agent[0].oracle_ade"});
  // Shard 1 of another model, copied to the same path as the first one's.
  const std::string other = dir + "/other.safetensors";
  REQUIRE(run_dice("model init --config tiny --seed 7 --out " + other).status == 0);
  fs::copy_file(other, dir + "/model.safetensors");
  eval(dir + "/model.safetensors", "--shard 1/2", dir + "/o1.json");
  fs::remove(dir + "/model.safetensors");
  fs::copy_file(kTiny, dir + "/model.safetensors");
  eval(dir + "/model.safetensors", "--shard 0/2", dir + "/o0.json");
  require_one_line_error(merge(dir + "/o0.json", dir + "/o1.json"),
                         {"o1.json", "run.model_sha256", "another evaluation"});
  // The same model and data under other paths (another host) merge.
  fs::create_directories(dir + "/elsewhere");
  fs::copy_file(kScene, dir + "/elsewhere/scene.json");
  const CliResult r = run_dice("eval --model " + dir + "/model.safetensors --scene " + dir +
                               "/elsewhere/scene.json --samples 6 --steps 2 --ks 1,3 --threads 1 "
                               "--shard 1/2 --json " + dir + "/e1.json");
  REQUIRE(r.status == 0);
  CHECK(merge(dir + "/s0.json", dir + "/e1.json").status == 0);
}

TEST_CASE("paths that are not UTF-8 are recorded with reversible escapes and never fail") {
  const std::string dir = fresh_dir("latin1");
  const std::string model = dir + "/mod\xe9le.safetensors";
  fs::copy_file(kTiny, model);
  const CliResult p = run_dice("predict --model '" + model + "' --scene " + kScene +
                               " --samples 4 --steps 2 --k 2 --json " + dir + "/t.json");
  INFO(p.output);
  REQUIRE(p.status == 0);
  const json trace = json::parse(dice::read_file(dir + "/t.json"));
  CHECK(trace["model"]["source"].get<std::string>().find("mod\\xe9le") != std::string::npos);
  CHECK(dice::path_from_json(trace["model"]["source"].get<std::string>(), "t") == model);
  const CliResult e = run_dice("eval --model '" + model + "' --scene " + kScene +
                               " --samples 4 --steps 2 --ks 1 --threads 1 --json " + dir + "/e.json");
  INFO(e.output);
  REQUIRE(e.status == 0);
  CHECK(dice::path_from_json(json::parse(dice::read_file(dir + "/e.json"))["model"].get<std::string>(),
                             "e") == model);
  // The escape is exact both ways, backslashes included.
  const std::string odd = std::string("a\\b\xff\xc3\xa9/x\\xff");
  CHECK(dice::path_from_json(dice::path_to_json(odd), "odd") == odd);
  CHECK(dice::path_to_json(odd) == "a\\\\b\\xff\xc3\xa9/x\\\\xff");
  CHECK_THROWS_WITH(dice::path_from_json("a\\q", "view state: source.model"),
                    Catch::Contains("source.model") && Catch::Contains("\\xNN"));
}

TEST_CASE("text from files reaches the terminal escaped, and sizes are checked as products") {
  const std::string dir = fresh_dir("terminal");
  const std::string model = dir + "/m.safetensors";
  REQUIRE(run_dice("model set-selection --model " + kTiny +
                   " --select nms --omega 0.5 --chosen-on \"$(printf '\\033[31mred\\007x')\" --out " + model)
              .status == 0);
  for (const std::string& command :
       {"model info --model " + model,
        "predict --model " + model + " --scene " + kScene + " --samples 4 --steps 2 --k 2"}) {
    const CliResult r = run_dice(command);
    INFO(command);
    REQUIRE(r.status == 0);
    CHECK(r.output.find('\x1b') == std::string::npos);
    CHECK(r.output.find('\a') == std::string::npos);
  }
  // Each width inside its range, the product of them 4 GB of parameters.
  json config = json::parse(run_dice("model info --model " + kTiny).output.substr(
      run_dice("model info --model " + kTiny).output.find('\n') + 1));
  config["d_model"] = 65536;
  config["ffn"] = 65536;
  config["heads"] = 1;
  config["layers"] = 1;
  const std::string path = dir + "/big.json";
  dice::write_file_atomic(path, config.dump());
  REQUIRE(config.dump().size() < 1000);
  require_one_line_error(run_dice("model init --config " + path + " --out " + dir + "/x.safetensors"),
                         {path, "parameters, more than the 268435456"});
  CHECK(!fs::exists(dir + "/x.safetensors"));
}
