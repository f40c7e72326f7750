// `dice bench`: per-agent latency (median of repeated runs), the share of each stage, and the
// achieved GFLOP/s against the FMA peak measured in the same run.
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <ctime>
#include <memory>
#include <nlohmann/json.hpp>

#include "app/dice/commands.h"
#include "core/base/peak.h"
#include "core/base/rng.h"
#include "core/data/frames.h"
#include "core/data/synthetic.h"
#include "core/sampling/predict.h"
#include "core/train/optim.h"
#include "core/train/train_graph.h"

namespace dice::cli {
namespace {

double median(std::vector<double> v) {
  std::sort(v.begin(), v.end());
  const size_t n = v.size();
  return n % 2 ? v[n / 2] : 0.5 * (v[n / 2 - 1] + v[n / 2]);
}

// Training throughput: one optimiser step (forward, backward, clip, AdamW) on a batch of B copies
// of the bench agent, the way `dice train` runs it; median over `repeats` steps after a warm-up.
struct TrainRow {
  std::string stage;
  int batch = 0, M = 0, threads = 0;
  double median_ms = 0, agents_per_second = 0, gflops = 0;
  double quiet_ms = 0;  // median process CPU ms per step / threads
};

// Process CPU time: on a shared machine CPU-ms / threads estimates a step's wall time on an idle
// one (an upper bound: it counts OpenMP's spin at barriers), as bench/bench_denoiser does.
double process_cpu_ms() {
  timespec t{};
  clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &t);
  return t.tv_sec * 1e3 + t.tv_nsec * 1e-6;
}

TrainRow bench_train_step(const DiceModel& model, const AgentSample& sample, bool stage1, int B,
                          int M, int threads, int repeats, Precision precision) {
  const ModelConfig& c = model.config();
  ParamSet params = ParamSet::from_model(model);
  AdamWConfig ac;
  AdamW opt(ac, params.refs(stage1 ? std::vector<std::string>{"encoder.", "denoiser."}
                                   : std::vector<std::string>{"scorer."}));
  opt.set_threads(threads);
  const ModelInput input = make_model_input(sample, make_agent_frame(sample.history));
  const int T = c.T_f;
  Rng rng(7);
  DenoiserBatch dbatch;
  ScorerBatch sbatch;
  if (stage1) {
    dbatch.inputs.assign(B, &input);
    dbatch.y0.resize(static_cast<size_t>(B) * T * 2);
    for (int b = 0; b < B; ++b)
      for (int i = 0; i < T * 2; ++i)
        dbatch.y0[static_cast<size_t>(b) * T * 2 + i] =
            static_cast<float>(input.y.data()[i] / c.data_scale);
    dbatch.eta.resize(B);
    for (int b = 0; b < B; ++b) dbatch.eta[b] = 1 + (b * 37) % c.H;
    dbatch.eps.resize(dbatch.y0.size());
    normal_fill(dbatch.eps.data(), dbatch.eps.size(), 7, 0);
  } else {
    sbatch.B = B;
    sbatch.M = M;
    sbatch.context.assign(static_cast<size_t>(B) * c.d_context, 0.1f);
    sbatch.traj.resize(static_cast<size_t>(B) * M * T * 2);
    normal_fill(sbatch.traj.data(), sbatch.traj.size(), 8, 0);
    sbatch.target.assign(static_cast<size_t>(B) * M, 1.0f / M);
    // The residual scorer reads the history (its constant-velocity features).
    for (int b = 0; b < B; ++b)
      sbatch.history.insert(sbatch.history.end(), input.x.data(), input.x.data() + c.T_p * 2);
  }
  // Only the graph of the stage timed: each sizes its workspaces for the whole model.
  std::unique_ptr<DenoiserTrainGraph> dgraph;
  std::unique_ptr<ScorerTrainGraph> sgraph;
  if (stage1)
    dgraph = std::make_unique<DenoiserTrainGraph>(c, threads, precision);
  else
    sgraph = std::make_unique<ScorerTrainGraph>(c, threads);
  std::vector<double> ms, cpu;
  for (int i = 0; i <= repeats; ++i) {  // step 0 is the warm-up
    const auto start = std::chrono::steady_clock::now();
    const double cpu0 = process_cpu_ms();
    if (stage1)
      dgraph->forward_backward(params, dbatch, true, rng);
    else
      sgraph->forward_backward(params, sbatch, true, rng);
    opt.clip_step_zero(1e-4);
    const double t =
        std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - start).count();
    if (i > 0) ms.push_back(t), cpu.push_back(process_cpu_ms() - cpu0);
  }
  TrainRow r;
  r.stage = stage1 ? "denoiser" : "scorer";
  r.batch = B;
  r.M = stage1 ? 1 : M;
  r.threads = threads;
  r.median_ms = median(ms);
  r.quiet_ms = median(cpu) / threads;
  r.agents_per_second = B / (r.median_ms * 1e-3);
  const double flops = stage1 ? 3 * stage1_forward_flops(c, input) : 3 * scorer_flops(c, M);
  r.gflops = r.agents_per_second * flops * 1e-9;
  return r;
}

// "fp32,bf16" → the precisions, in the order given.
std::vector<Precision> precision_list(const std::string& text) {
  std::vector<Precision> out;
  size_t start = 0;
  while (true) {
    const size_t comma = text.find(',', start);
    out.push_back(parse_precision(text.substr(start, comma - start)));
    if (comma == std::string::npos) break;
    start = comma + 1;
  }
  return out;
}

// ε̂ of bf16 against fp32 at every step of one fp32 DDIM run, both evaluated on that run's y_η
// (so the errors do not compound), and how far the final samples of a whole bf16 run land from
// the fp32 run's (same seed, so the same starting noise).
nlohmann::ordered_json bench_eps_error(const DiceModel& model, const AgentSample& sample, int M,
                                       int steps, int threads) {
  const ModelConfig& c = model.config();
  PredictOptions o;
  o.M = M;
  o.steps = steps;
  o.threads = threads;
  o.select.K = std::min(20, M);
  const Prediction ref = predict(model, sample, o);
  o.precision = Precision::bf16;
  o.record_trace = false;
  const Prediction low = predict(model, sample, o);
  std::printf("\nbf16 against fp32, M = %d, DDIM %d (ε̂ on the fp32 run's y_η; model units)\n", M,
              steps);
  std::printf("%4s %4s | %10s %10s %10s\n", "step", "η", "rms(ε̂)", "rel. rms Δ", "max |Δ|");
  nlohmann::ordered_json rows = nlohmann::ordered_json::array();
  std::vector<float> eps(static_cast<size_t>(M) * c.T_f * 2);
  for (size_t s = 0; s < ref.sampling.steps.size(); ++s) {
    const TraceStep& st = ref.sampling.steps[s];
    model.denoise(st.y.data(), M, st.eta, ref.context.data(), eps.data(), threads, Precision::bf16);
    double sq = 0, sq_diff = 0, max_diff = 0;
    for (size_t i = 0; i < eps.size(); ++i) {
      const double d = double(eps[i]) - st.eps[i];
      sq += double(st.eps[i]) * st.eps[i];
      sq_diff += d * d;
      max_diff = std::max(max_diff, std::abs(d));
    }
    const double rms = std::sqrt(sq / eps.size()), rel = std::sqrt(sq_diff / sq);
    std::printf("%4zu %4d | %10.4f %10.2e %10.2e\n", s, st.eta, rms, rel, max_diff);
    rows.push_back({{"step", s},
                    {"eta", st.eta},
                    {"rms_eps", rms},
                    {"relative_rms_error", rel},
                    {"max_abs_error", max_diff}});
  }
  const int T = c.T_f;
  double mean_end = 0, max_end = 0;
  for (int m = 0; m < M; ++m) {
    const size_t i = (static_cast<size_t>(m) * T + T - 1) * 2;
    const double d = std::hypot(double(low.traj_local[i]) - ref.traj_local[i],
                                double(low.traj_local[i + 1]) - ref.traj_local[i + 1]);
    mean_end += d / M;
    max_end = std::max(max_end, d);
  }
  std::printf(
      "final samples, bf16 run against fp32 run: endpoint moved %.4f m on average, %.4f m "
      "at most; minADE_%d %.4f vs %.4f, minFDE_%d %.4f vs %.4f m\n",
      mean_end, max_end, o.select.K, low.metrics.min_ade, ref.metrics.min_ade, o.select.K,
      low.metrics.min_fde, ref.metrics.min_fde);
  return {{"M", M},
          {"steps", steps},
          {"per_step", rows},
          {"endpoint_shift_mean_m", mean_end},
          {"endpoint_shift_max_m", max_end},
          {"min_ade", {{"fp32", ref.metrics.min_ade}, {"bf16", low.metrics.min_ade}}},
          {"min_fde", {{"fp32", ref.metrics.min_fde}, {"bf16", low.metrics.min_fde}}}};
}

}  // namespace

int cmd_bench(const Tokens& tokens) {
  const std::vector<FlagSpec> flags = {
      {"model", true, "weights file (default: the paper's size with random weights)",
       PathRole::input},
      {"json", true, "write the results here", PathRole::output},
      {"threads", true, "comma-separated thread counts (default 1,2)"},
      {"samples", true, "comma-separated M for DDIM (default 20,50,100,200,500)"},
      {"steps", true, "comma-separated DDIM step counts S for those rows (default 10; γ = H/S)"},
      {"ddpm-samples", true, "comma-separated M for DDPM (default 20,100; 0 = none)"},
      {"repeats", true, "timed runs per row (default 5; DDPM rows use 3)"},
      {"neighbours", true, "neighbours of the bench agent (default 8)"},
      {"precision", true,
       "comma-separated fp32 | bf16: a row for each (default fp32,bf16; bf16 needs AVX512-BF16), "
       "then bf16's ε̂ error against fp32"},
      {"train", false,
       "also time training steps: stage 1 (batch 32) and stage 2 (32 agents x M 100)"},
      {"train-only", false, "only the training rows"},
      {"help", false, "this text"}};
  Args args("bench", tokens, flags);
  if (args.has("help")) {
    std::puts(Args::usage("bench", flags).c_str());
    return 0;
  }
  std::string model_source = "random weights, paper size";
  DiceModel model = args.has("model") ? DiceModel::load(args.required("model"))
                                      : DiceModel::random(ModelConfig::paper(), 1);
  if (args.has("model")) model_source = args.required("model");
  const ModelConfig& config = model.config();
  const auto thread_list = args.integer_list("threads", {1, 2}, 1, 256);
  const auto ddim_list = args.integer_list("samples", {20, 50, 100, 200, 500}, 1, kMaxSamples);
  const auto ddpm_list = args.integer_list("ddpm-samples", {20, 100}, 0, kMaxSamples);
  const auto steps_list = args.integer_list("steps", {10}, 1, 100000);
  for (int64_t S : steps_list)
    if (config.H % S != 0)
      fail("--steps: " + std::to_string(S) + " does not divide H = " + std::to_string(config.H) +
           " (γ = H/S must be an integer)");
  const int repeats = static_cast<int>(args.integer("repeats", 5, 1, 1000));
  const AgentSample sample = make_bench_agent(
      config.T_p, config.T_f, config.dt, static_cast<int>(args.integer("neighbours", 8, 0, 1000)));
  // Where bf16 cannot run its rows are left out with the note (fp32 rows labelled bf16 would
  // mislead).
  std::vector<Precision> precisions =
      args.has("precision") ? precision_list(args.required("precision"))
                            : std::vector<Precision>{Precision::fp32, Precision::bf16};
  const bool want_bf16 =
      std::find(precisions.begin(), precisions.end(), Precision::bf16) != precisions.end();
  if (want_bf16 && !bf16_available()) {
    notice(precision_fallback_note(Precision::bf16) + ": fp32 rows only");
    precisions.erase(std::remove(precisions.begin(), precisions.end(), Precision::bf16),
                     precisions.end());
  }
  const bool bf16 =
      std::find(precisions.begin(), precisions.end(), Precision::bf16) != precisions.end();

  struct Row {
    std::string sampler;
    int steps, M, threads;
    Precision precision;
  };
  // The precisions of one configuration side by side, so their ratio comes from one moment of
  // a machine whose load may change.
  std::vector<Row> rows;
  for (int64_t th : thread_list) {
    for (int64_t S : steps_list)
      for (int64_t M : ddim_list)
        for (Precision pr : precisions) rows.push_back({"ddim", int(S), int(M), int(th), pr});
    for (int64_t M : ddpm_list)
      if (M > 0)
        for (Precision pr : precisions) rows.push_back({"ddpm", config.H, int(M), int(th), pr});
  }

  nlohmann::ordered_json out;
  out["machine"] = {{"cpu", cpu_model_name()}};
  nlohmann::ordered_json peaks;
  std::printf("machine: %s\n", cpu_model_name().c_str());
  for (int64_t th : thread_list) {
    const double peak = measure_fma_peak_gflops(int(th));
    peaks[std::to_string(th)] = peak;
    std::printf("fp32 FMA peak, %lld thread(s): %.1f GFLOP/s\n", static_cast<long long>(th), peak);
  }
  out["machine"]["fma_peak_gflops"] = peaks;
  nlohmann::ordered_json bf16_peaks;
  if (bf16)
    for (int64_t th : thread_list) {
      const double peak = measure_bf16_peak_gflops(int(th));
      bf16_peaks[std::to_string(th)] = peak;
      std::printf("bf16 dot-product peak, %lld thread(s): %.1f GFLOP/s\n",
                  static_cast<long long>(th), peak);
    }
  if (bf16) out["machine"]["bf16_peak_gflops"] = bf16_peaks;
  out["model"] = {{"source", path_to_json(model_source)},
                  {"config", nlohmann::json::parse(config.to_json_text())}};
  std::printf("model: %s (d_model %d, %d layers, FFN %d)\n\n", model_source.c_str(), config.d_model,
              config.layers, config.ffn);
  if (args.has("train-only")) rows.clear();
  if (!rows.empty())
    std::printf("%-6s %5s %5s %3s %4s | %9s %6s | %7s %7s %7s %7s | %7s %7s %6s\n", "sampler",
                "steps", "M", "thr", "prec", "median ms", "×fp32", "enc %", "den %", "score %",
                "sel %", "GFLOP", "GFLOP/s", "peak%");
  nlohmann::ordered_json table = nlohmann::ordered_json::array();
  for (const Row& r : rows) {
    PredictOptions o;
    o.M = r.M;
    o.sampler = parse_sampler(r.sampler);
    o.steps = r.steps;
    o.threads = r.threads;
    o.precision = r.precision;
    o.record_trace = false;
    o.select.K = std::min(20, r.M);
    const int reps = r.sampler == "ddpm" ? std::min(repeats, 3) : repeats;
    predict(model, sample, o);  // warm-up: sizes the workspaces, faults in the pages
    std::vector<double> total, enc, den, sco, sel;
    for (int i = 0; i < reps; ++i) {
      o.seed = static_cast<uint64_t>(i);
      const Prediction p = predict(model, sample, o);
      total.push_back(p.timing.total_ms);
      enc.push_back(p.timing.encoder_ms);
      den.push_back(p.timing.denoiser_ms);
      sco.push_back(p.timing.scorer_ms);
      sel.push_back(p.timing.selection_ms);
    }
    const double t = median(total);
    const int n = int(sample.neighbours.size());
    const double gflop = (encoder_flops(config, n, 0) + r.steps * denoiser_flops(config, r.M) +
                          scorer_flops(config, r.M)) *
                         1e-9;
    const double gflops = gflop / (t * 1e-3);
    // A bf16 row against the bf16 ceiling (its encoder, scorer, attention and norms are fp32,
    // so it cannot reach it).
    const double peak =
        (r.precision == Precision::bf16 ? bf16_peaks : peaks)[std::to_string(r.threads)]
            .get<double>();
    auto share = [&](const std::vector<double>& v) { return 100.0 * median(v) / t; };
    // The speed-up over the fp32 row of the same configuration, when it ran just before.
    double speedup = 0;
    if (r.precision != Precision::fp32 && !table.empty()) {
      const auto& prev = table.back();
      if (prev["precision"] == "fp32" && prev["sampler"] == r.sampler && prev["M"] == r.M &&
          prev["steps"] == r.steps && prev["threads"] == r.threads)
        speedup = prev["median_ms"].get<double>() / t;
    }
    char ratio[16] = "-";
    if (speedup > 0) std::snprintf(ratio, sizeof ratio, "%.2f", speedup);
    std::printf("%-7s %5d %5d %3d %4s | %9.2f %6s | %7.1f %7.1f %7.1f %7.1f | %7.2f %7.1f %6.1f\n",
                r.sampler.c_str(), r.steps, r.M, r.threads, precision_name(r.precision), t, ratio,
                share(enc), share(den), share(sco), share(sel), gflop, gflops,
                100.0 * gflops / peak);
    table.push_back({{"sampler", r.sampler},
                     {"steps", r.steps},
                     {"M", r.M},
                     {"threads", r.threads},
                     {"precision", precision_name(r.precision)},
                     {"repeats", reps},
                     {"median_ms", t},
                     {"encoder_ms", median(enc)},
                     {"denoiser_ms", median(den)},
                     {"scorer_ms", median(sco)},
                     {"selection_ms", median(sel)},
                     {"gflop", gflop},
                     {"gflops", gflops},
                     {"fraction_of_peak", gflops / peak}});
    if (speedup > 0) table.back()["speedup_over_fp32"] = speedup;
  }
  out["rows"] = table;
  if (!args.has("train-only")) {
    // The selectors alone, on one prediction's samples at each M of the DDIM rows: reselect()
    // (distances, the selection and the kept set's metrics, as the viewer's K and ω knobs run
    // it), the median of 50 calls.
    std::printf("\n%-34s %5s | %9s\n", "selector", "M", "median ms");
    nlohmann::ordered_json selector_rows = nlohmann::ordered_json::array();
    for (int64_t M : ddim_list) {
      PredictOptions o;
      o.M = static_cast<int>(M);
      o.steps = static_cast<int>(steps_list.front());
      o.record_trace = false;
      o.select.K = std::min(20, o.M);
      Prediction p = predict(model, sample, o);
      struct Variant {
        const char* name;
        SelectorKind kind;
        TrajDistance distance;
        double temperature;
      };
      const Variant variants[] = {
          {"nms (endpoint, 1 m)", SelectorKind::nms, TrajDistance::endpoint, 0},
          {"clustering (ADE, 1 m)", SelectorKind::clustering, TrajDistance::endpoint, 0},
          {"kmedoids (endpoint, uniform)", SelectorKind::kmedoids, TrajDistance::endpoint, 0},
          {"kmedoids (endpoint, T 4)", SelectorKind::kmedoids, TrajDistance::endpoint, 4},
          {"kmedoids (ADE, uniform)", SelectorKind::kmedoids, TrajDistance::ade, 0},
          {"random", SelectorKind::random, TrajDistance::endpoint, 0}};
      for (const Variant& v : variants) {
        SelectOptions so = o.select;
        so.selector = v.kind;
        so.distance = v.distance;
        so.medoid_temperature = v.temperature;
        std::vector<double> ms;
        for (int i = 0; i < 51; ++i) {
          const auto start = std::chrono::steady_clock::now();
          reselect(p, so);
          const double t =
              std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - start)
                  .count();
          if (i > 0) ms.push_back(t);  // the first sizes the buffers
        }
        std::printf("%-34s %5lld | %9.3f\n", v.name, static_cast<long long>(M), median(ms));
        selector_rows.push_back({{"selector", v.name}, {"M", M}, {"median_ms", median(ms)}});
      }
    }
    out["selector_rows"] = selector_rows;
  }
  if (bf16 && !args.has("train-only"))
    out["bf16_error"] = bench_eps_error(model, sample, 100, static_cast<int>(steps_list.front()),
                                        static_cast<int>(thread_list.back()));
  if (args.has("train") || args.has("train-only")) {
    // Stage 1 in each precision asked for (dice train --precision), the bf16 row right after
    // the fp32 one; stage 2 trains in fp32 only. "peak%" is of the fp32 FMA peak in every row
    // (a bf16 step also runs its norms, softmax and optimiser in fp32).
    std::printf("\n%-9s %5s %4s %3s %5s | %9s | %9s %8s %6s | %8s %9s %6s\n", "training", "batch",
                "M", "thr", "prec", "median ms", "agents/s", "GFLOP/s", "peak%", "quiet ms",
                "quiet a/s", "x fp32");
    nlohmann::ordered_json train_rows = nlohmann::ordered_json::array();
    for (int64_t th : thread_list)
      for (const bool stage1 : {true, false}) {
        double fp32_ms = 0;
        for (Precision pr : precisions) {
          if (!stage1 && pr != Precision::fp32) continue;
          const TrainRow r = bench_train_step(model, sample, stage1, 32, 100, int(th), repeats, pr);
          const double peak = peaks[std::to_string(th)].get<double>();
          if (pr == Precision::fp32) fp32_ms = r.median_ms;
          const double speedup = pr != Precision::fp32 && fp32_ms > 0 ? fp32_ms / r.median_ms : 0;
          std::printf("%-9s %5d %4d %3d %5s | %9.2f | %9.1f %8.1f %6.1f | %8.2f %9.1f",
                      r.stage.c_str(), r.batch, r.M, r.threads, precision_name(pr), r.median_ms,
                      r.agents_per_second, r.gflops, 100.0 * r.gflops / peak, r.quiet_ms,
                      r.batch / (r.quiet_ms * 1e-3));
          if (speedup > 0)
            std::printf(" %6.2f\n", speedup);
          else
            std::printf("\n");
          train_rows.push_back({{"stage", r.stage},
                                {"batch", r.batch},
                                {"M", r.M},
                                {"threads", r.threads},
                                {"precision", precision_name(pr)},
                                {"repeats", repeats},
                                {"median_ms", r.median_ms},
                                {"agents_per_second", r.agents_per_second},
                                {"gflops", r.gflops},
                                {"fraction_of_peak", r.gflops / peak},
                                {"quiet_ms", r.quiet_ms}});
          if (speedup > 0) train_rows.back()["speedup_over_fp32"] = speedup;
        }
      }
    out["train_rows"] = train_rows;
  }
  if (auto path = args.value("json")) {
    write_file_atomic(*path, out.dump(2) + "\n");
    std::printf("\nwritten to %s\n", path->c_str());
  }
  return 0;
}

}  // namespace dice::cli
