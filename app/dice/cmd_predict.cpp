#include <cmath>
#include <cstdio>

#include "app/dice/commands.h"
#include "app/dice/options.h"

namespace dice::cli {

int cmd_predict(const Tokens& tokens) {
  const std::vector<FlagSpec> flags =
      std::vector<FlagSpec>{{"model", true, "weights file (.safetensors)", PathRole::input},
                            {"json", true, "write the trace here (docs/trace.md)", PathRole::output},
                            {"help", false, "this text"}} +
      kSampleFlags + kPredictFlags;
  Args args("predict", tokens, flags);
  if (args.has("help")) {
    std::puts(Args::usage("predict", flags).c_str());
    return 0;
  }
  const std::string model_path = args.required("model");
  const DiceModel model = DiceModel::load(model_path);
  const PredictOptions options = predict_options_from(args, model);
  const ChosenSample chosen = choose_sample(args, model.config());
  const Prediction p = predict(model, chosen.sample, options, model_path);
  if (auto out = args.value("json")) write_trace(p, *out);

  const SelectOptions& s = options.select;
  std::printf("%s\n", printable(chosen.description, 400).c_str());
  std::printf("model %s (%s), %d neighbours\n", printable(model_path, 400).c_str(),
              printable(model.config().name).c_str(),
              static_cast<int>(chosen.sample.neighbours.size()));
  if (const std::string note = recorded_selection_note(model); !note.empty())
    std::printf("%s\n", note.c_str());
  std::printf("sampled M = %d with %s %d steps (seed %llu), kept K = %d by %s", options.M,
              options.sampler == SamplerKind::ddim ? "DDIM" : "DDPM",
              options.sampler == SamplerKind::ddim ? options.steps : model.config().H,
              static_cast<unsigned long long>(options.seed), s.K, selector_name(s.selector));
  if (s.selector == SelectorKind::nms) std::printf(" (ω = %.3g m)", s.omega);
  if (s.selector == SelectorKind::clustering) std::printf(" (r = %.3g m)", s.cluster_radius);
  if (s.selector == SelectorKind::kmedoids && s.medoid_temperature == 0)
    std::printf(" (%s distance, uniform weights)", distance_name(s.distance));
  if (s.selector == SelectorKind::kmedoids && s.medoid_temperature != 0)
    std::printf(" (%s distance, weights softmax(score / %.3g))", distance_name(s.distance),
                s.medoid_temperature);
  std::printf("; denoiser GEMMs in %s\n", precision_name(p.options.precision));
  if (p.has_truth) {
    const AgentMetrics& m = p.metrics;
    std::printf("minADE_%d %.3f  minFDE_%d %.3f  miss %s  | oracle of %d: ADE %.3f FDE %.3f  | "
                "rank corr %s  regret %.3f m\n",
                s.K, m.min_ade, s.K, m.min_fde, m.miss ? "yes" : "no", options.M, m.oracle_ade,
                m.oracle_fde,
                std::isfinite(m.rank_corr) ? std::to_string(m.rank_corr).substr(0, 6).c_str() : "n/a",
                m.regret);
  } else {
    std::printf("no ground-truth future for this window: metrics not computed\n");
  }
  std::printf("time %.1f ms (encoder %.2f, denoiser %.1f, scorer %.2f, selection %.2f)\n",
              p.timing.total_ms, p.timing.encoder_ms, p.timing.denoiser_ms, p.timing.scorer_ms,
              p.timing.selection_ms);
  if (auto out = args.value("json")) std::printf("trace written to %s\n", out->c_str());
  return 0;
}

}  // namespace dice::cli
