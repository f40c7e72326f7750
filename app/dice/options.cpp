#include "app/dice/options.h"

#include <algorithm>
#include <cstdio>

namespace dice::cli {

const std::vector<FlagSpec> kPredictFlags = {
    {"samples", true, "M, samples drawn (default 100)"},
    {"steps", true, "S, DDIM steps; γ = H/S must be an integer (default 10; DDPM: H)"},
    {"sampler", true, "ddim | ddpm (default ddim)"},
    {"eta-ddim", true, "DDIM stochasticity η in [0, 1] (default 0)"},
    {"k", true, "K, trajectories kept (default 20, or M when M < 20; eval: --ks)"},
    {"select", true,
     "nms | random | clustering | kmedoids | first (default: the model's recorded selector, "
     "else nms)"},
    {"omega", true, "NMS threshold ω in metres (default: the model's recorded ω, else 1.0)"},
    {"distance", true,
     "NMS and k-medoids distance: endpoint | ade (default: the model's recorded one, else "
     "endpoint)"},
    {"radius", true,
     "clustering ADE radius r in metres (default: the model's recorded r, else 1.0)"},
    {"medoid-temperature", true,
     "k-medoids weights softmax(score / T), T in (0, 1000] (default: the model's recorded T, "
     "else uniform weights)"},
    {"seed", true, "noise seed (default 0)"},
    {"select-seed", true, "seed of the random selector (default: --seed)"},
    {"threads", true, "threads for the denoiser (default 1)"},
    {"precision", true,
     "fp32 | bf16: the denoiser's GEMMs in BF16 (AVX512-BF16; else fp32 with a note) (default "
     "fp32)"},
};

PredictOptions predict_options_from(const Args& args, const DiceModel& model) {
  const ModelConfig& config = model.config();
  const SelectOptions recorded = default_select_options(model);
  PredictOptions o;
  o.M = static_cast<int>(args.integer("samples", 100, 1, kMaxSamples));
  o.sampler = parse_sampler(args.str("sampler", "ddim"));
  o.steps = static_cast<int>(
      args.integer("steps", o.sampler == SamplerKind::ddim ? 10 : config.H, 1, 1000000));
  o.eta_ddim = args.number("eta-ddim", 0.0);
  o.seed = args.seed("seed", 0);
  o.threads = static_cast<int>(args.integer("threads", 1, 1, 256));
  // Without --k: 20, or all M when fewer are drawn (an explicit --k above M stays an error).
  o.select.K = static_cast<int>(args.integer("k", std::min(20, o.M), 1, kMaxSamples));
  o.select.selector =
      args.has("select") ? parse_selector(args.required("select")) : recorded.selector;
  o.select.omega = args.number("omega", recorded.omega);
  o.select.distance =
      args.has("distance") ? parse_distance(args.required("distance")) : recorded.distance;
  o.select.cluster_radius = args.number("radius", recorded.cluster_radius);
  o.select.medoid_temperature =
      args.has("medoid-temperature")
          ? checked_medoid_temperature(args.number("medoid-temperature", 0), "--medoid-temperature")
          : recorded.medoid_temperature;
  o.select.seed = args.seed("select-seed", o.seed);
  o.precision = precision_from(args);
  validate_options(o, config);
  return o;
}

Precision precision_from(const Args& args) {
  const Precision requested = parse_precision(args.str("precision", "fp32"));
  if (const std::string note = precision_fallback_note(requested); !note.empty()) notice(note);
  return effective_precision(requested);
}

}  // namespace dice::cli

namespace dice::cli {

std::string recorded_selection_note(const DiceModel& model) {
  const auto& s = model.selection_defaults();
  if (!s) return "";
  char buf[200];
  char temperature[48] = "uniform";
  if (s->medoid_temperature != 0)
    std::snprintf(temperature, sizeof temperature, "T = %.3g", s->medoid_temperature);
  std::snprintf(buf, sizeof buf, "%s (ω = %.3g m, %s distance; r = %.3g m; k-medoids weights %s)",
                selector_name(s->selector), s->omega, distance_name(s->distance), s->cluster_radius,
                temperature);
  return std::string("selection recorded in the model (flags override it): ") + buf +
         ", chosen on " + printable(s->chosen_on, 400);
}

}  // namespace dice::cli
