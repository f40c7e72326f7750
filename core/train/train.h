// The two training stages of paper §III-F as resumable runs: stage 1 trains encoder + denoiser
// on the ε-MSE of eq. 11, stage 2 trains the scorer on the frozen stage 1 with M DDIM samples
// per agent drawn once and cached. Checkpoints (weights, optimiser, RNG, position in the epoch)
// are written atomically; a resumed run reaches the same weights as an uninterrupted one.
#pragma once

#include <cstdint>
#include <functional>
#include <string>
#include <vector>

#include "core/data/dataset.h"
#include "core/model/model.h"
#include "core/train/train_graph.h"

namespace dice {

enum class TrainStage { denoiser, scorer };
TrainStage parse_stage(const std::string& name);  // "denoiser" | "scorer"

// Where stage 2 draws its candidates: the agents stage 1 trained on, or the validation split's
// (agents the denoiser never saw, whose samples look like those at test time). With val, the
// split's windows are cut into blocks of kHoldoutBlock; every fifth block is held out for the
// scorer's validation and the rest train it, so the two parts share no window.
enum class CandidateSource { train, val };
CandidateSource parse_candidate_source(const std::string& name);  // "train" | "val"
constexpr int kHoldoutBlock = 20;
// Whether window i (in enumerate_windows order of the validation split) is in a held-out block.
// `dice eval --part held` evaluates exactly these, so the selection settings are chosen on
// windows the scorer did not train on.
inline bool in_scorer_holdout(size_t window_index) {
  return (window_index / kHoldoutBlock) % 5 == 4;
}

struct TrainOptions {
  TrainStage stage = TrainStage::denoiser;
  // data: an ETH/UCY fold, a scene file (tests, synthetic data; it is also the validation
  // data), or a scene set (a folder with train/, val/ and test/ scene files, core/data/dataset.h)
  std::string data_dir, fold, scene, scene_set;
  std::string out;         // final weights; the checkpoint is out + ".ckpt", the log out + ".log.jsonl"
  bool resume = false;
  std::string config = "paper";  // stage 1: tiny | paper | a JSON config file
  std::string init;              // stage 2: the stage-1 weights file; stage 1: weights to go on
                                 // training from (their config and data scale are kept)
  int epochs = 0;                // 0: the paper's 80 (stage 1) / 20 (stage 2)
  int batch = 32;
  double lr = 5e-4, weight_decay = 1e-4, clip = 1.0;
  int warmup = 200;              // optimiser steps of linear warm-up
  uint64_t seed = 0;
  int threads = 1;
  // bf16: the graphs' GEMMs in bfloat16 with float accumulation (DenoiserTrainGraph); where the
  // CPU lacks AVX512-BF16, train() runs fp32 (the CLI says so). A checkpoint records the
  // precision that ran, and a resume must run the same.
  Precision precision = Precision::fp32;
  double checkpoint_seconds = 120;
  double max_seconds = 0;        // > 0: checkpoint and stop after this long (resume later)
  int64_t stop_after_steps = 0;  // > 0: checkpoint and stop after this many optimiser steps
  int limit = 0;                 // use only the first N training agents (evenly spread)
  int val_limit = 1000;          // validation agents (evenly spread)
  // stage 1: speed augmentation. When speed_max > 0, every training agent of every step is
  // scaled (history, future, neighbours, lanes) by s drawn log-uniform in [speed_min, speed_max]:
  // a scene 2× faster is the same scene with 2× the coordinates per step. Validation is not scaled.
  double speed_min = 0, speed_max = 0;
  // stage 2
  int samples = 100;             // M candidates per agent
  int steps = 10;                // DDIM steps used to draw them
  double tau = 0;                // > 0: scorer target temperature τ in metres (else the config's)
  bool scorer_offsets = false;   // stage 2: give the scorer the candidates' offsets from their mean
  std::string scorer_design;     // stage 2: "paper" | "residual"; empty = the --init model's
  ScorerLoss scorer_loss = ScorerLoss::ce;
  CandidateSource candidates = CandidateSource::train;
};

struct TrainReport {
  bool finished = false;   // all epochs done and the final weights written
  int epoch = 0;           // epochs completed
  int64_t global_step = 0;
  double last_train_loss = 0, last_val_loss = 0;
  double seconds = 0;      // wall time of this invocation
  double agents_per_second = 0;
  double gflops_per_second = 0;  // model arithmetic of forward + backward (TrainProgress)
};

// About twice a second, so the CLI can draw a progress bar.
struct TrainProgress {
  int epoch = -1, epochs = 0;   // epoch < 0: drawing the stage-2 candidates
  int64_t step = 0, steps = 0;  // in this epoch (or candidates drawn of all)
  double loss = 0;              // mean over the epoch so far
  double agents_per_second = 0;
  // Arithmetic per second: agents/s × the forward FLOPs of one agent (encoder with its own
  // neighbours and lanes + one denoiser pass; stage 2: the scorer on M candidates) × 3, the
  // usual estimate of forward + backward. Comparable with the FMA peak (dice bench).
  double gflops_per_second = 0;
};
using TrainProgressFn = std::function<void(const TrainProgress&)>;

TrainReport train(const TrainOptions& options, const TrainProgressFn& progress = {});

// Where a run stands, as a checkpoint's "train_state" metadata records it.
struct TrainState {
  int epoch = 0;
  int64_t step_in_epoch = 0;
  int64_t global_step = 0;
  uint64_t data_rng = 0, dropout_rng = 0;
  double elapsed = 0;
  double last_val = 0;
};

// Parses "train_state" strictly, each field range-checked against the run that resumes it
// (epoch ≤ epochs, step_in_epoch ≤ steps_per_epoch, ...); errors name `source` and the field.
TrainState parse_train_state(const std::string& text, const std::string& source, int epochs,
                             int64_t steps_per_epoch);

}  // namespace dice
