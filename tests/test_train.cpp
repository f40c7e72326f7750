// Training runs end to end on a small synthetic scene with the tiny model: a resumed run ends
// with the same weights as an uninterrupted one, and training lowers the loss.
#include <catch2/catch.hpp>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <functional>
#include <string>

#include "core/base/precision.h"
#include "core/data/synthetic.h"
#include "core/io/safetensors.h"
#include "core/model/model.h"
#include "core/train/train.h"

using namespace dice;

namespace {

std::string synthetic_scene_file() {
  static const std::string path = [] {
    PedestrianSceneOptions po;
    po.seed = 3;
    po.groups = 10;
    po.steps = 120;
    const std::string p = "train_test_scene.json";
    write_scene_json(make_pedestrian_scene(po), p);
    return p;
  }();
  return path;
}

// A run's outputs from an earlier test run (weights, checkpoint, log, stage-2 candidate cache).
void remove_run_outputs(const std::string& out) {
  for (const char* suffix : {"", ".ckpt", ".log.jsonl"}) std::remove((out + suffix).c_str());
  std::filesystem::remove_all(out + ".samples");
}

TrainOptions small_run(const std::string& out) {
  TrainOptions o;
  o.stage = TrainStage::denoiser;
  o.scene = synthetic_scene_file();
  o.out = out;
  o.config = "tiny";
  o.epochs = 2;
  o.batch = 8;
  o.limit = 48;
  o.val_limit = 16;
  o.warmup = 2;
  o.lr = 2e-3;
  o.checkpoint_seconds = 1e9;
  o.seed = 5;
  remove_run_outputs(out);
  return o;
}

void require_same_tensors(const std::string& a, const std::string& b);

// Stage 2 run `run` twice: at `given_out` with the candidate cache of the earlier run
// `cache_owner` copied in, and at `fresh_out` from nothing. The cache must not be reused, so both
// end with the same weights.
void require_cache_not_reused(const std::string& cache_owner, TrainOptions run,
                              const std::string& given_out, const std::string& fresh_out) {
  run.out = given_out;
  remove_run_outputs(run.out);
  std::filesystem::copy(cache_owner + ".samples", run.out + ".samples");
  REQUIRE(train(run).finished);
  run.out = fresh_out;
  remove_run_outputs(run.out);
  REQUIRE(train(run).finished);
  require_same_tensors(given_out, fresh_out);
}

void require_same_tensors(const std::string& a, const std::string& b) {
  const TensorFile fa = read_safetensors(a), fb = read_safetensors(b);
  REQUIRE(fa.tensors.size() == fb.tensors.size());
  for (const auto& [name, t] : fa.tensors) {
    INFO(name);
    REQUIRE(fb.tensors.count(name));
    REQUIRE(t.data == fb.tensors.at(name).data);
  }
}

// A variant of the one-epoch small run (`change` applied): it trains to other weights than the
// plain run; stopped after 3 steps it refuses to resume with `clash` applied, naming `field`;
// resumed as it was, it ends with the uninterrupted variant's weights.
void require_resumable_variant(const std::string& name,
                               const std::function<void(TrainOptions&)>& change,
                               const std::function<void(TrainOptions&)>& clash,
                               const std::string& field) {
  TrainOptions plain = small_run("train_" + name + "_plain.safetensors");
  plain.epochs = 1;
  REQUIRE(train(plain).finished);
  TrainOptions full = small_run("train_" + name + "_full.safetensors");
  full.epochs = 1;
  change(full);
  REQUIRE(train(full).finished);
  const TensorFile a = read_safetensors(plain.out), b = read_safetensors(full.out);
  bool any_differs = false;
  for (const auto& [tensor, t] : a.tensors) any_differs |= t.data != b.tensors.at(tensor).data;
  CHECK(any_differs);

  TrainOptions first = small_run("train_" + name + "_split.safetensors");
  first.epochs = 1;
  change(first);
  first.stop_after_steps = 3;
  REQUIRE_FALSE(train(first).finished);
  TrainOptions other = first;
  other.resume = true;
  other.stop_after_steps = 0;
  clash(other);
  REQUIRE_THROWS_WITH(train(other), Catch::Contains(field));
  TrainOptions rest = first;
  rest.resume = true;
  rest.stop_after_steps = 0;
  REQUIRE(train(rest).finished);
  require_same_tensors(full.out, first.out);
}

}  // namespace

TEST_CASE("a stage-1 run stopped and resumed ends with the same weights", "[train]") {
  const TrainReport full = train(small_run("train_full.safetensors"));
  REQUIRE(full.finished);

  TrainOptions first = small_run("train_split.safetensors");
  first.stop_after_steps = 5;  // inside the first epoch
  const TrainReport part = train(first);
  REQUIRE_FALSE(part.finished);
  REQUIRE(part.global_step == 5);
  TrainOptions rest = first;
  rest.stop_after_steps = 0;
  rest.resume = true;
  const TrainReport done = train(rest);
  REQUIRE(done.finished);
  REQUIRE(done.global_step == full.global_step);
  require_same_tensors("train_full.safetensors", "train_split.safetensors");
}

TEST_CASE("resuming with different flags is refused by name", "[train]") {
  TrainOptions o = small_run("train_flags.safetensors");
  o.stop_after_steps = 2;
  train(o);
  o.resume = true;
  o.batch = 4;
  REQUIRE_THROWS_WITH(train(o), Catch::Contains("batch"));
}

TEST_CASE("bf16 GEMMs: a run is resumable, differs from fp32, and a resume must keep them",
          "[train]") {
  TrainOptions stage2 = small_run("train_bf16_stage2.safetensors");
  stage2.stage = TrainStage::scorer;
  stage2.init = "unused.safetensors";
  stage2.precision = Precision::bf16;
  REQUIRE_THROWS_WITH(train(stage2), Catch::Contains("--precision bf16: only stage 1"));
  if (!bf16_available()) {
    WARN("this CPU has no AVX512-BF16 (or DICE_DISABLE_BF16 is set): bf16 training not tested");
    return;
  }
  // bf16 rounds every GEMM operand: other weights, the same on resuming, refused with fp32.
  require_resumable_variant(
      "bf16",
      [](TrainOptions& o) {
        o.precision = Precision::bf16;
        o.threads = 2;
      },
      [](TrainOptions& o) { o.precision = Precision::fp32; }, "precision");
}

TEST_CASE("speed augmentation: resumable, changes training, refused on resume with another range",
          "[train]") {
  // Scaled agents are other training data: the weights differ from the plain run's.
  require_resumable_variant(
      "speed",
      [](TrainOptions& o) {
        o.speed_min = 0.5;
        o.speed_max = 2.0;
      },
      [](TrainOptions& o) { o.speed_max = 3.0; }, "augment_speed");

  TrainOptions bad = small_run("train_speed_bad.safetensors");
  bad.speed_min = 2.0;
  bad.speed_max = 1.0;
  REQUIRE_THROWS_WITH(train(bad), Catch::Contains("--augment-speed"));
}

TEST_CASE("stage 1 with --init goes on from the weights, keeping their config", "[train]") {
  TrainOptions first = small_run("train_init_a.safetensors");
  first.epochs = 1;
  REQUIRE(train(first).finished);
  TrainOptions more = small_run("train_init_b.safetensors");
  more.epochs = 1;
  more.init = "train_init_a.safetensors";
  more.config = "paper";  // ignored with --init: the init model's (tiny) config stays
  REQUIRE(train(more).finished);
  const DiceModel a = DiceModel::load("train_init_a.safetensors"),
                  b = DiceModel::load("train_init_b.safetensors");
  CHECK(b.config().d_model == a.config().d_model);
  CHECK(b.config().data_scale == a.config().data_scale);
  CHECK(b.weights().tensors.at("denoiser.concat1._layer.weight").data !=
        a.weights().tensors.at("denoiser.concat1._layer.weight").data);
}

TEST_CASE("stage 1 lowers the validation loss, stage 2 trains the scorer on it", "[train]") {
  TrainOptions o = small_run("train_loss.safetensors");
  o.epochs = 6;
  const TrainReport r = train(o);
  REQUIRE(r.finished);
  // the first logged epoch against the last
  std::ifstream log("train_loss.safetensors.log.jsonl");
  std::string line, first_epoch, last_epoch;
  while (std::getline(log, line))
    if (line.find("\"event\":\"epoch\"") != std::string::npos) {
      if (first_epoch.empty()) first_epoch = line;
      last_epoch = line;
    }
  REQUIRE(!first_epoch.empty());
  auto val = [](const std::string& l) {
    const size_t at = l.find("\"val_loss\":");
    return std::stod(l.substr(at + 11));
  };
  REQUIRE(val(last_epoch) < val(first_epoch));

  TrainOptions s = small_run("train_scorer.safetensors");
  s.stage = TrainStage::scorer;
  s.init = "train_loss.safetensors";
  s.epochs = 2;
  s.samples = 8;
  s.steps = 5;
  const TrainReport sr = train(s);
  REQUIRE(sr.finished);
  REQUIRE(std::isfinite(sr.last_val_loss));
}

TEST_CASE("stage 2 trains the residual scorer with the rank loss on val-split candidates",
          "[train]") {
  TrainOptions o = small_run("train_stage1_for_residual.safetensors");
  o.epochs = 1;
  REQUIRE(train(o).finished);

  TrainOptions s = small_run("train_residual.safetensors");
  s.stage = TrainStage::scorer;
  s.init = "train_stage1_for_residual.safetensors";
  s.epochs = 2;
  s.samples = 8;
  s.steps = 5;
  s.limit = 0;
  s.val_limit = 100000;
  s.scorer_design = "residual";
  s.scorer_loss = ScorerLoss::rank;
  s.candidates = CandidateSource::val;
  const TrainReport full = train(s);
  REQUIRE(full.finished);
  REQUIRE(std::isfinite(full.last_val_loss));
  const DiceModel m = DiceModel::load("train_residual.safetensors");
  REQUIRE(m.config().scorer_design == ScorerDesign::residual);
  // The frozen stage-1 tensors are the init's, bit for bit.
  const TensorFile init = read_safetensors("train_stage1_for_residual.safetensors");
  for (const auto& [name, t] : m.weights().tensors)
    if (name.rfind("scorer.", 0) != 0)
      REQUIRE(t.data == init.tensors.at(name).data);
    else
      REQUIRE(!init.tensors.count(name));  // a fresh residual scorer, none of eq. 9's tensors

  // The log: every fifth block of windows held out, validation ρ recorded.
  std::ifstream log("train_residual.safetensors.log.jsonl");
  std::string line, start, epoch;
  while (std::getline(log, line)) {
    if (line.find("\"event\":\"start\"") != std::string::npos) start = line;
    if (line.find("\"event\":\"epoch\"") != std::string::npos) epoch = line;
  }
  auto number = [](const std::string& l, const std::string& key) {
    const size_t at = l.find("\"" + key + "\":");
    REQUIRE(at != std::string::npos);
    return std::stod(l.substr(at + key.size() + 3));
  };
  const double fit = number(start, "train_agents"), held = number(start, "val_agents");
  REQUIRE(held > 0);
  REQUIRE(fit >= 3 * held);
  REQUIRE(fit <= 5 * held + 4 * kHoldoutBlock);
  REQUIRE(start.find("\"scorer_loss\":\"rank\"") != std::string::npos);
  REQUIRE(number(epoch, "val_rank_corr") > -1.0);

  // Stopped and resumed with the same flags: the same weights; other flags are refused by name.
  TrainOptions part = s;
  part.out = "train_residual_split.safetensors";
  remove_run_outputs(part.out);
  part.stop_after_steps = 3;
  REQUIRE_FALSE(train(part).finished);
  TrainOptions other = part;
  other.resume = true;
  other.scorer_loss = ScorerLoss::ce;
  REQUIRE_THROWS_WITH(train(other), Catch::Contains("scorer_loss"));
  part.stop_after_steps = 0;
  part.resume = true;
  REQUIRE(train(part).finished);
  require_same_tensors("train_residual.safetensors", "train_residual_split.safetensors");

  // --scorer-design on a model whose scorer is already residual starts a fresh one: the same
  // weights as the run from the stage-1 model (a re-run on an installed model is reproducible).
  TrainOptions again = s;
  again.init = "train_residual.safetensors";
  again.out = "train_residual_again.safetensors";
  remove_run_outputs(again.out);
  REQUIRE(train(again).finished);
  require_same_tensors("train_residual.safetensors", "train_residual_again.safetensors");

  // A stage 1 retrained into the same file: the cached candidates of the old one are not reused
  // (the cache is keyed by the stage-1 tensors, not by the --init path).
  TrainOptions longer = o;
  longer.epochs = 2;
  REQUIRE(train(longer).finished);
  require_cache_not_reused("train_residual.safetensors", s, "train_residual_stale.safetensors",
                           "train_residual_fresh.safetensors");
}

TEST_CASE("stage 2: cached candidates are not reused for other agents at the same output path",
          "[train]") {
  TrainOptions o = small_run("train_stage1_for_cache.safetensors");
  o.epochs = 1;
  REQUIRE(train(o).finished);
  TrainOptions a = small_run("train_cache_a.safetensors");
  a.stage = TrainStage::scorer;
  a.init = o.out;
  a.epochs = 1;
  a.samples = 8;
  a.steps = 5;
  REQUIRE(train(a).finished);

  // Another scene with as many windows: the chunks' names and counts are the same, the agents
  // are not.
  PedestrianSceneOptions po;
  po.seed = 4;
  po.groups = 10;
  po.steps = 120;
  write_scene_json(make_pedestrian_scene(po), "train_test_scene_other.json");
  TrainOptions other = a;
  other.scene = "train_test_scene_other.json";
  require_cache_not_reused(a.out, other, "train_cache_b.safetensors", "train_cache_fresh.safetensors");
}
