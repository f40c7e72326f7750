#include <cmath>
#include <cstdio>

#include "app/dice/commands.h"
#include "app/dice/options.h"
#include "app/dice/progress.h"
#include "core/base/peak.h"
#include "core/train/train.h"

namespace dice::cli {

int cmd_train(const Tokens& tokens) {
  const std::vector<FlagSpec> flags = {
      {"data", true, "ETH/UCY directory (default: $DICE_DATA)"},
      {"fold", true, "eth | hotel | univ | zara1 | zara2"},
      {"scene", true, "train on a scene file instead (tests, synthetic data)", PathRole::input},
      {"scenes", true,
       "train on a scene set instead: DIR/train, DIR/val (validation) and DIR/test hold scene "
       "files (dice synth --count N --out-dir DIR)"},
      {"stage", true, "denoiser (stage 1: encoder + denoiser) | scorer (stage 2)"},
      {"out", true, "weights to write; checkpoint OUT.ckpt, log OUT.log.jsonl", PathRole::output},
      {"resume", false, "continue from OUT.ckpt when it exists"},
      {"config", true, "stage 1 model: tiny | paper | JSON file (default paper)", PathRole::input},
      {"init", true,
       "stage 2: the stage-1 weights; stage 1: weights to train further (their config is kept)",
       PathRole::input},
      {"epochs", true, "default 80 (denoiser) / 20 (scorer)"},
      {"batch", true, "agents per step (default 32)"},
      {"lr", true, "AdamW learning rate (default 5e-4)"},
      {"weight-decay", true, "decoupled weight decay (default 1e-4)"},
      {"clip", true, "gradient-norm clip, > 0 (default 1.0)"},
      {"warmup", true, "warm-up steps (default 200)"},
      {"seed", true, "seed of init, order, noise and dropout (default 0)"},
      {"threads", true, "threads (default 1)"},
      {"precision", true,
       "fp32 | bf16: bf16 runs every training GEMM with bfloat16 operands and float "
       "accumulation, about 1.3x the agents/s (default fp32; bf16 falls back to fp32 with a "
       "note where the CPU lacks AVX512-BF16)"},
      {"checkpoint-every", true, "seconds between checkpoints (default 120)"},
      {"max-minutes", true, "checkpoint and stop after this long (resume later)"},
      {"stop-after-steps", true, "checkpoint and stop after N optimiser steps"},
      {"limit", true, "only N training agents (spread over the split)"},
      {"val-limit", true, "validation agents (default 1000)"},
      {"augment-speed", true,
       "stage 1: LO:HI, scale every training agent by a log-uniform factor in [LO, HI] (the same "
       "motion at another speed; not in the paper)"},
      {"samples", true, "stage 2: M candidates per agent (default 100)"},
      {"steps", true, "stage 2: DDIM steps to draw them (default 10)"},
      {"scorer-offsets", false,
       "stage 2: also feed the scorer each candidate's offset from the mean (not in the paper)"},
      {"tau", true,
       "stage 2: target softmax(-psi/tau) temperature in metres (default: the config's, 1)"},
      {"scorer-design", true,
       "stage 2: paper (eq. 9) | residual (docs/model.md); default: the --init model's"},
      {"scorer-loss", true,
       "stage 2: ce (softmax(-psi/tau) target, the paper) | rank (pairwise RankNet); default ce"},
      {"candidates", true,
       "stage 2: train | val: draw the candidates for the training split's agents, or for the "
       "validation split's (agents stage 1 never saw; every fifth block of 20 windows held out); "
       "default train"},
      {"help", false, "this text"}};
  Args args("train", tokens, flags);
  if (args.has("help")) {
    std::puts(Args::usage("train", flags).c_str());
    return 0;
  }
  TrainOptions o;
  o.stage = parse_stage(args.required("stage"));
  o.scene = args.str("scene", "");
  o.scene_set = args.str("scenes", "");
  if (!o.scene.empty() && !o.scene_set.empty())
    fail("--scenes: give either --scene FILE or --scenes DIR, not both");
  if ((!o.scene.empty() || !o.scene_set.empty()) && (args.has("data") || args.has("fold")))
    fail("--data/--fold: not with --scene or --scenes (one source of training data)");
  if (o.scene.empty() && o.scene_set.empty()) {
    o.data_dir = resolve_data_dir(args.str("data", ""));
    if (o.data_dir.empty()) fail("--data: no ETH/UCY directory given and DICE_DATA is not set");
    o.fold = args.required("fold");
    fold_by_name(o.fold);
  }
  o.out = args.required("out");
  o.resume = args.has("resume");
  o.config = args.str("config", "paper");
  o.init = args.str("init", "");
  // Training writes beside OUT too; none of those may be one of the inputs.
  for (const std::string& derived : {o.out + ".ckpt", o.out + ".log.jsonl"})
    for (const char* input : {"init", "scene", "config"})
      if (args.has(input))
        refuse_same_file("--out", derived, std::string("--") + input, args.str(input, ""));
  // 0 stands for the config's own count inside TrainOptions; the flag starts at 1.
  o.epochs = static_cast<int>(args.integer("epochs", 0, 1, 100000));
  o.batch = static_cast<int>(args.integer("batch", 32, 1, 100000));
  o.lr = args.number("lr", 5e-4);
  if (!(o.lr > 0 && o.lr <= 1)) fail("--lr: expected a learning rate in (0, 1], got " + args.str("lr", ""));
  o.weight_decay = args.number("weight-decay", 1e-4);
  if (!(o.weight_decay >= 0 && o.weight_decay <= 1))
    fail("--weight-decay: expected a value in [0, 1], got " + args.str("weight-decay", ""));
  o.clip = args.number("clip", 1.0);
  if (!(o.clip > 0)) fail("--clip: expected a gradient-norm bound > 0, got " + args.str("clip", ""));
  o.warmup = static_cast<int>(args.integer("warmup", 200, 0, 100000000));
  o.seed = args.seed("seed", 0);
  o.threads = static_cast<int>(args.integer("threads", 1, 1, 256));
  o.precision = precision_from(args);  // the checkpoint records what runs
  o.checkpoint_seconds = args.number("checkpoint-every", 120);
  if (!(o.checkpoint_seconds > 0))
    fail("--checkpoint-every: expected seconds > 0, got " + args.str("checkpoint-every", ""));
  o.max_seconds = 60.0 * args.number("max-minutes", 0);
  if (!(o.max_seconds >= 0))
    fail("--max-minutes: expected minutes ≥ 0 (0: no limit), got " + args.str("max-minutes", ""));
  o.stop_after_steps = args.integer("stop-after-steps", 0, 0, INT64_MAX);
  o.limit = static_cast<int>(args.integer("limit", 0, 0, INT32_MAX));
  o.val_limit = static_cast<int>(args.integer("val-limit", 1000, 1, INT32_MAX));
  o.samples = static_cast<int>(args.integer("samples", 100, 1, kMaxSamples));
  o.steps = static_cast<int>(args.integer("steps", 10, 1, 100000));
  o.scorer_offsets = args.has("scorer-offsets");
  if (o.scorer_offsets && o.stage != TrainStage::scorer)
    fail("--scorer-offsets: only stage 2 (--stage scorer) trains the scorer");
  if (args.has("tau")) {
    o.tau = args.number("tau", 0);
    if (!(o.tau > 0) || !std::isfinite(o.tau)) fail("--tau: expected a temperature > 0 (metres), got " + args.str("tau", ""));
    if (o.stage != TrainStage::scorer) fail("--tau: only stage 2 (--stage scorer) uses the scorer temperature");
  }
  for (const char* stage2_only : {"scorer-design", "scorer-loss", "candidates"})
    if (args.has(stage2_only) && o.stage != TrainStage::scorer)
      fail(std::string("--") + stage2_only + ": only stage 2 (--stage scorer) trains the scorer");
  if (args.has("scorer-design")) {
    o.scorer_design = args.str("scorer-design", "");
    parse_scorer_design(o.scorer_design, "--scorer-design");
  }
  if (args.has("scorer-loss")) o.scorer_loss = parse_scorer_loss(args.str("scorer-loss", ""));
  if (args.has("candidates")) o.candidates = parse_candidate_source(args.str("candidates", ""));
  if (auto speed = args.value("augment-speed")) {
    // The range and the stage are checked by train(), which every caller goes through.
    const size_t colon = speed->find(':');
    if (colon == std::string::npos)
      fail("--augment-speed: expected LO:HI (e.g. 0.5:2), got '" + *speed + "'");
    o.speed_min = parse_finite_number(speed->substr(0, colon), "--augment-speed LO");
    o.speed_max = parse_finite_number(speed->substr(colon + 1), "--augment-speed HI");
    if (!(o.speed_max > 0)) fail("--augment-speed: expected LO:HI with 0 < LO <= HI, got '" + *speed + "'");
  }
  if (o.stage == TrainStage::denoiser && args.has("init") && args.has("config"))
    fail("--config: with --init, stage 1 goes on with the init model's config; give one of them");
  if (o.stage == TrainStage::scorer && o.init.empty())
    fail("--init: stage 2 (--stage scorer) needs the stage-1 weights file");

  // The FMA peak of this many threads, measured now (0.2 s), so the bar can say how much of
  // the machine the training uses.
  const double peak = measure_fma_peak_gflops(o.threads);
  // With bf16 GEMMs the arithmetic runs partly at the BF16 rate: both ceilings are shown.
  const double bf16_peak =
      o.precision == Precision::bf16 ? measure_bf16_peak_gflops(o.threads) : 0.0;
  Progress bar(o.stage == TrainStage::denoiser ? "denoiser" : "scorer");
  int shown_epoch = -2;
  int64_t shown_steps = -1, last_step = 0;
  const TrainReport r = train(o, [&](const TrainProgress& p) {
    // A new bar per epoch, and per candidate draw (stage 2 draws the fitted agents, then the
    // held-out ones): each bar's rate and ETA are its own.
    if (p.epoch != shown_epoch || p.steps != shown_steps || p.step < last_step) {
      shown_steps = p.steps;
      bar.finish();
      bar = Progress(p.epoch < 0 ? std::string("drawing candidates")
                                 : "epoch " + std::to_string(p.epoch + 1) + "/" +
                                       std::to_string(p.epochs));
      shown_epoch = p.epoch;
    }
    last_step = p.step;
    char extra[128];
    if (p.epoch < 0)
      std::snprintf(extra, sizeof extra, "%.1f agents/s", p.agents_per_second);
    else
      std::snprintf(extra, sizeof extra, "loss %.4f  %.1f agents/s  %.1f GFLOP/s (%.0f%% of peak)",
                    p.loss, p.agents_per_second, p.gflops_per_second,
                    peak > 0 ? 100 * p.gflops_per_second / peak : 0.0);
    bar.update(static_cast<long>(p.step), static_cast<long>(p.steps), extra);
  });
  bar.finish();
  char bf16_share[96] = "";
  if (bf16_peak > 0)
    std::snprintf(bf16_share, sizeof bf16_share,
                  "; bf16 GEMMs, %.0f%% of the %.0f GFLOP/s BF16 peak",
                  100 * r.gflops_per_second / bf16_peak, bf16_peak);
  std::printf(
      "%s: %d epochs done, %lld steps, val loss %.5f, %.1f agents/s, %.1f GFLOP/s "
      "(%.0f%% of the %.0f GFLOP/s FMA peak of %d thread%s%s), %s this run\n",
      r.finished ? "finished" : "stopped (resume with --resume)", r.epoch,
      static_cast<long long>(r.global_step), r.last_val_loss, r.agents_per_second,
      r.gflops_per_second, peak > 0 ? 100 * r.gflops_per_second / peak : 0.0, peak, o.threads,
      o.threads == 1 ? "" : "s", bf16_share, format_duration(r.seconds).c_str());
  if (r.finished) std::printf("weights written to %s\n", o.out.c_str());
  return 0;
}

}  // namespace dice::cli
