// One prediction for one agent: encoder → sampler (with its trace) → scorer → selector →
// metrics. The CLI, the renderer and the viewer all call this; none of them recomputes a model
// quantity. The trace JSON (docs/trace.md) is written from a Prediction.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include "core/data/dataset.h"
#include "core/sampling/diffusion.h"
#include "core/data/frames.h"
#include "core/sampling/metrics.h"
#include "core/model/model.h"
#include "core/sampling/select.h"

namespace dice {

struct SelectOptions {
  SelectorKind selector = SelectorKind::nms;
  int K = 20;
  double omega = 1.0;             // NMS threshold, metres (tune on validation)
  TrajDistance distance = TrajDistance::endpoint;
  double cluster_radius = 1.0;    // clustering baseline ADE radius, metres
  uint64_t seed = 0;              // for the random selector
  // k-medoids weights p = softmax(Ŝ / T) from the scorer; 0 = uniform weights (no scores needed).
  double medoid_temperature = 0;
};

// "nms (ω = 0.5 m)", "clustering (r = 1 m)", "kmedoids (endpoint, uniform)",
// "kmedoids (ade, T = 4)", "random": one selection in words (eval JSON labels, figures, the
// viewer's compare labels).
std::string selection_label(const SelectOptions& select);

// SelectOptions from a model's recorded selection (DiceModel::selection_defaults), or the
// built-in SelectionSettings{} for a file without one; K and seed keep SelectOptions' defaults.
// What the CLI and the viewer start from before their flags and knobs.
SelectOptions default_select_options(const DiceModel& model);

// The most samples one prediction draws (M), for every flag, trace and view state: at M = 10 000
// a prediction with its trace takes about 23 s and 2.9 GB here (docs/limits.md); the scorer's
// attention grows as M², so far beyond this a run would not finish.
constexpr int kMaxSamples = 10000;

struct PredictOptions {
  int M = 100;                    // samples drawn
  int steps = 10;                 // DDIM steps S (γ = H / S); DDPM walks all H
  SamplerKind sampler = SamplerKind::ddim;
  double eta_ddim = 0.0;
  uint64_t seed = 0;
  int threads = 1;
  // The denoiser's GEMMs (model.h). A Prediction records the precision that ran: fp32 where
  // bf16 was asked for on a CPU without it.
  Precision precision = Precision::fp32;
  bool record_trace = true;
  SelectOptions select;
};

// Throws Error naming the flag when options do not fit the model (K > M, γ not dividing H, …).
void validate_options(const PredictOptions& options, const ModelConfig& config);

struct PredictTiming {
  double encoder_ms = 0, denoiser_ms = 0, scorer_ms = 0, selection_ms = 0, total_ms = 0;
};

// softmax(Ŝ) in double, rounded to float: Prediction::probs wherever the scores come from.
std::vector<float> score_probabilities(const std::vector<float>& scores);

struct Prediction {
  // Read from a trace in the open form (docs/trace.md): samples of some model dice did not run.
  // `config` then holds only what the arrays imply (T_p, T_f; data_scale 1), `context` and the
  // steps' ε̂ are empty, and nothing may be sampled again; reselection and metrics work.
  bool model_free = false;
  std::string model_name;         // the open form's free-form model.name
  ModelConfig config;
  std::string model_source;       // file the model came from ("random" when generated)
  PredictOptions options;
  AgentSample sample;
  AgentFrame frame;
  ModelInput input;
  std::vector<float> context;     // C, d_context values
  SampleResult sampling;          // trace in model units (displacements / data_scale)
  // Final samples as positions (M×T_f×2, metres): agent frame and world frame.
  std::vector<float> traj_local, traj_world;
  std::vector<float> scores;      // raw scorer output Ŝ
  std::vector<float> probs;       // softmax(Ŝ)
  Selection selection;
  bool has_truth = false;
  std::vector<float> truth_local, truth_world;  // T_f×2
  AgentMetrics metrics;           // only when has_truth
  PredictTiming timing;           // not part of the trace (it would break byte-identity)
};

Prediction predict(const DiceModel& model, const AgentSample& sample, const PredictOptions& options,
                   const std::string& model_source = "");

// Re-runs only the selection and the metrics (changing K, ω or the selector needs no sampling).
void reselect(Prediction& prediction, const SelectOptions& select);

// What reselect would compute again for every K and selector on the same samples: every pair's
// ADE (clustering, k-medoids) and endpoint distance (k-medoids) and, with a truth, the candidates'
// metrics. Made from the prediction as it is (after any change of units), and valid until its
// samples, scores or truth change.
struct ReselectCache {
  std::vector<double> pairwise_ade;       // M×M (metrics.h)
  std::vector<double> pairwise_endpoint;  // M×M, final points; empty unless asked for
  bool has_candidates = false;
  AgentMetrics candidates;  // candidate_metrics of the samples against the truth
};
// with_endpoint_distances: also every pair's endpoint distance (k-medoids with that distance;
// another M² doubles, so only when a selection needs it).
ReselectCache make_reselect_cache(const Prediction& prediction,
                                  bool with_endpoint_distances = false);
// reselect with the cache's values instead of computing them: the same selection and metrics.
void reselect(Prediction& prediction, const SelectOptions& select, const ReselectCache& cache);

// Model units (M×T×2 displacements / data_scale) → positions in metres, agent or world frame.
std::vector<float> model_units_to_local(const std::vector<float>& y, int M, int T, double scale);
std::vector<float> local_to_world(const std::vector<float>& local, const AgentFrame& frame);

std::string prediction_to_trace_json(const Prediction& prediction);
void write_trace(const Prediction& prediction, const std::string& path);  // atomic

}  // namespace dice
