#include "core/train/train.h"

#include "core/io/json_strict.h"

#include <algorithm>
#include <cerrno>
#include <cstdlib>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <fcntl.h>
#include <fstream>
#include <nlohmann/json.hpp>
#include <sys/stat.h>
#include <unistd.h>

#include "core/sampling/diffusion.h"
#include "core/data/frames.h"
#include "core/io/json_strict.h"
#include "core/sampling/metrics.h"
#include "core/train/optim.h"
#include "core/sampling/predict.h"
#include "core/base/rng.h"
#include "core/io/safetensors.h"
#include "core/train/train_graph.h"

namespace dice {
namespace {

using Clock = std::chrono::steady_clock;
using nlohmann::json;

double seconds_since(Clock::time_point t) {
  return std::chrono::duration<double>(Clock::now() - t).count();
}

bool file_exists(const std::string& path) {
  struct stat st;
  return ::stat(path.c_str(), &st) == 0;
}

// Every n-th window so a limited run still sees the whole split, not its first recording.
template <typename Item>
std::vector<Item> spread(const std::vector<Item>& all, int limit) {
  if (limit <= 0 || static_cast<int>(all.size()) <= limit) return all;
  std::vector<Item> out;
  const double step = double(all.size()) / limit;
  for (int i = 0; i < limit; ++i) out.push_back(all[static_cast<size_t>(i * step)]);
  return out;
}

struct AgentSet {
  std::vector<ModelInput> inputs;  // agent frame, metres, with y
};

AgentSet load_agents(const TrainOptions& o, Split split, const ModelConfig& c, int limit) {
  std::vector<Scene> scenes;
  if (!o.scene.empty()) {
    scenes.push_back(read_scene_json(o.scene));
  } else if (!o.scene_set.empty()) {
    scenes = load_scene_set(o.scene_set, split);
  } else {
    scenes = load_split(o.data_dir, o.fold, split);
  }
  WindowSpec spec;
  spec.T_p = c.T_p;
  spec.T_f = c.T_f;
  spec.neighbour_radius = c.neighbour_radius;
  spec.require_future = true;
  const std::vector<SampleRef> refs = spread(enumerate_windows(scenes, spec), limit);
  AgentSet set;
  set.inputs.reserve(refs.size());
  for (const SampleRef& r : refs) {
    const AgentSample s = build_sample(scenes, r, spec);
    set.inputs.push_back(make_model_input(s, make_agent_frame(s.history)));
  }
  if (set.inputs.empty())
    fail(std::string("no ") + split_name(split) + " windows of " + std::to_string(c.T_p + c.T_f) +
         " steps in " + (!o.scene.empty() ? o.scene : !o.scene_set.empty() ? o.scene_set : o.fold));
  return set;
}

// The fixed divisor of y: the RMS of every future displacement component in the training set,
// so the diffusion sees unit-scale data whatever the dataset's units and frame rate.
double rms_displacement(const AgentSet& set) {
  double sq = 0;
  size_t n = 0;
  for (const ModelInput& in : set.inputs) {
    for (int i = 0; i < in.y.size(); ++i) sq += double(in.y.data()[i]) * in.y.data()[i];
    n += in.y.size();
  }
  const double rms = n ? std::sqrt(sq / n) : 1.0;
  return rms > 1e-6 ? rms : 1.0;
}

json options_fingerprint(const TrainOptions& o, int epochs) {
  return {
      {"stage", o.stage == TrainStage::denoiser ? "denoiser" : "scorer"},
      {"fold", o.fold},
      {"scene", path_to_json(o.scene)},
      {"scenes", path_to_json(o.scene_set)},
      {"config", path_to_json(o.config)},
      {"init", path_to_json(o.init)},
      {"epochs", epochs},
      {"batch", o.batch},
      {"lr", o.lr},
      {"weight_decay", o.weight_decay},
      {"clip", o.clip},
      {"warmup", o.warmup},
      {"seed", o.seed},
      {"limit", o.limit},
      {"val_limit", o.val_limit},
      {"samples", o.samples},
      {"steps", o.steps},
      {"tau", o.tau},
      {"scorer_offsets", o.scorer_offsets},
      {"scorer_design", o.scorer_design},
      {"scorer_loss", scorer_loss_name(o.scorer_loss)},
      {"candidates", o.candidates == CandidateSource::val ? "val" : "train"},
      {"augment_speed", o.speed_max > 0 ? json::array({o.speed_min, o.speed_max}) : json(nullptr)},
      {"precision", precision_name(effective_precision(o.precision))}};
}

// Fingerprint fields added after checkpoints already existed, with the value an older
// checkpoint (which lacks them) was written with.
const json& fingerprint_defaults() {
  static const json d = {{"scorer_design", ""}, {"scorer_loss", "ce"},      {"candidates", "train"},
                         {"scenes", ""},        {"augment_speed", nullptr}, {"precision", "fp32"}};
  return d;
}

using RunState = TrainState;

void save_checkpoint(const std::string& path, const ParamSet& params, const AdamW& opt,
                     const RunState& s, const json& fingerprint) {
  TensorFile f = params.to_tensor_file();
  opt.save_state(f);
  f.metadata["format"] = "dice-checkpoint-v1";
  f.metadata["train_options"] = fingerprint.dump();
  f.metadata["train_state"] = json{{"epoch", s.epoch},
                                   {"step_in_epoch", s.step_in_epoch},
                                   {"global_step", s.global_step},
                                   {"data_rng", std::to_string(s.data_rng)},
                                   {"dropout_rng", std::to_string(s.dropout_rng)},
                                   {"elapsed", s.elapsed},
                                   {"last_val", s.last_val}}
                                  .dump();
  write_safetensors(f, path);
}

// The run position of a checkpoint, every field range-checked against this run: the resumed
// loop indexes the epoch's agent order with step_in_epoch, so a value out of range would read
// past it.
}  // namespace

TrainState parse_train_state(const std::string& text, const std::string& path, int epochs,
                             int64_t steps_per_epoch) {
  const std::string where = path + ": train_state";
  const json st = parse_json_strict(text, where);
  if (!st.is_object()) fail(where + ": expected a JSON object");
  const auto field = [&](const char* key) -> const json& {
    const auto it = st.find(key);
    if (it == st.end()) fail(where + "." + key + ": missing");
    return *it;
  };
  const auto integer = [&](const char* key, int64_t lo, int64_t hi) {
    return json_integer(field(key), where + "." + key, lo, hi, " for this run");
  };
  const auto seed = [&](const char* key) {
    const json& v = field(key);
    const std::string digits = v.is_string() ? v.get<std::string>() : "";
    if (digits.empty() || digits.size() > 20 ||
        digits.find_first_not_of("0123456789") != std::string::npos)
      fail(where + "." + key + ": expected a decimal 64-bit state, found " + json_snippet(v));
    errno = 0;
    const unsigned long long value = std::strtoull(digits.c_str(), nullptr, 10);
    if (errno == ERANGE) fail(where + "." + key + ": " + digits + " does not fit 64 bits");
    return static_cast<uint64_t>(value);
  };
  const auto real = [&](const char* key, double lo) {
    const json& v = field(key);
    if (!v.is_number() || !std::isfinite(v.get<double>()) || v.get<double>() < lo)
      fail(where + "." + key + ": expected a finite number ≥ " + std::to_string(lo) +
           ", found " + json_snippet(v));
    return v.get<double>();
  };
  RunState s;
  s.epoch = static_cast<int>(integer("epoch", 0, epochs));
  s.step_in_epoch = integer("step_in_epoch", 0, steps_per_epoch);
  s.global_step = integer("global_step", 0, static_cast<int64_t>(epochs) * steps_per_epoch);
  // Every checkpoint the loop writes has global_step = epoch · steps per epoch + step_in_epoch.
  if (s.global_step != static_cast<int64_t>(s.epoch) * steps_per_epoch + s.step_in_epoch ||
      (s.epoch == epochs && s.step_in_epoch != 0))
    fail(where + ": epoch " + std::to_string(s.epoch) + ", step_in_epoch " +
         std::to_string(s.step_in_epoch) + " and global_step " + std::to_string(s.global_step) +
         " contradict each other (" + std::to_string(steps_per_epoch) +
         " steps per epoch); the checkpoint was changed after dice wrote it — start without "
         "--resume");
  s.data_rng = seed("data_rng");
  s.dropout_rng = seed("dropout_rng");
  s.elapsed = real("elapsed", 0);
  s.last_val = real("last_val", -1e300);
  return s;
}

namespace {

// Restores params, optimiser and state; the flags must match the ones the checkpoint was
// written with, or the resumed run would not be the same run.
RunState load_checkpoint(const std::string& path, ParamSet& params, AdamW& opt,
                         const json& fingerprint, int epochs, int64_t steps_per_epoch) {
  const TensorFile f = read_safetensors(path);
  auto meta = [&](const std::string& key) {
    auto it = f.metadata.find(key);
    if (it == f.metadata.end()) fail(path + ": not a dice training checkpoint (no " + key + ")");
    return it->second;
  };
  if (meta("format") != "dice-checkpoint-v1")
    fail(path + ": not a dice training checkpoint (format " + meta("format") + ")");
  const json saved = parse_json_strict(meta("train_options"), path + ": train_options");
  if (!saved.is_object()) fail(path + ": train_options: expected a JSON object");
  for (auto it = fingerprint.begin(); it != fingerprint.end(); ++it) {
    const json& defaults = fingerprint_defaults();
    if (!saved.contains(it.key()) && defaults.contains(it.key()) &&
        defaults[it.key()] == it.value())
      continue;
    if (!saved.contains(it.key()) || saved[it.key()] != it.value())
      fail(path + ": was written with " + it.key() + " = " +
           (saved.contains(it.key()) ? json_snippet(saved[it.key()]) : "(none)") +
           ", this run has " + json_snippet(it.value()) +
           "; pass the same flags to resume, or start without --resume");
  }
  TensorFile weights;
  weights.metadata = f.metadata;
  for (const auto& entry : f.tensors)
    if (entry.first.rfind("adam.", 0) != 0) weights.tensors[entry.first] = entry.second;
  ParamSet restored = ParamSet::from_tensors(params.config, weights, path);
  params.values = restored.values;
  opt.load_state(f, path);
  return parse_train_state(meta("train_state"), path, epochs, steps_per_epoch);
}

// The loss log, appended to line by line. Like every output it follows links, writes through a
// character device, and takes a FIFO only when a reader is there (an ofstream would block on
// one forever); anything else that is not a regular file is refused.
class JsonLog {
 public:
  explicit JsonLog(const std::string& path) : path_(path) {
    const OutputTarget target = resolve_output(path);
    int flags = O_WRONLY | O_APPEND | O_CREAT | O_CLOEXEC | O_NOCTTY;
    if (target.kind == OutputTarget::Kind::fifo) flags |= O_NONBLOCK;
    fd_ = ::open(target.path.c_str(), flags, 0666);
    if (fd_ < 0 && errno == ENXIO)
      fail(path + ": is a FIFO with no reader; start the reader first");
    if (fd_ < 0)
      fail(path + ": cannot open the training log for appending (" + std::strerror(errno) + ")");
    if (target.kind == OutputTarget::Kind::fifo) ::fcntl(fd_, F_SETFL, O_WRONLY | O_APPEND);
  }
  ~JsonLog() {
    if (fd_ >= 0) ::close(fd_);
  }
  JsonLog(const JsonLog&) = delete;
  JsonLog& operator=(const JsonLog&) = delete;
  void write(const json& j) {
    const std::string line = j.dump(-1, ' ', false, json::error_handler_t::replace) + "\n";
    size_t done = 0;
    while (done < line.size()) {
      const ssize_t n = ::write(fd_, line.data() + done, line.size() - done);
      if (n < 0 && errno == EINTR) continue;
      if (n <= 0) fail(path_ + ": cannot append to the training log (" + std::strerror(errno) + ")");
      done += static_cast<size_t>(n);
    }
  }

 private:
  std::string path_;
  int fd_ = -1;
};

// FLOPs of one training agent × 3 (forward + backward), averaged over the set: what the stage-1
// graph executes (stage1_forward_flops), which grows with each agent's valid neighbour steps.
double training_flops_per_agent(const ModelConfig& c, const AgentSet& set, bool stage1, int M) {
  if (!stage1) return 3 * scorer_flops(c, M);
  if (set.inputs.empty()) return 0;
  double sum = 0;
  for (const ModelInput& in : set.inputs) sum += stage1_forward_flops(c, in);
  return 3 * sum / static_cast<double>(set.inputs.size());
}

std::vector<int> epoch_order(size_t n, uint64_t seed, int epoch) {
  std::vector<int> order(n);
  for (size_t i = 0; i < n; ++i) order[i] = static_cast<int>(i);
  Rng rng(hash_key(seed, 0x5eed0f0e7c4ull, static_cast<uint64_t>(epoch)));
  for (size_t i = n; i > 1; --i) std::swap(order[i - 1], order[rng.below(i)]);
  return order;
}

// Fills a stage-1 batch: y0 from the inputs, η ~ U{1..H} and ε ~ N(0, I) from rng.
// speed_max > 0: each agent scaled by a log-uniform factor in [speed_min, speed_max] (the same
// motion at another speed: every coordinate of its input and its future × the factor, which the
// graph applies as it reads the input, so nothing is copied), drawn from rng before the agent's
// η and ε (so a run without augmentation draws what it always drew).
void fill_denoiser_batch(DenoiserBatch& b, const AgentSet& set, const int* idx, int n,
                         const ModelConfig& c, Rng& rng, double speed_min = 0,
                         double speed_max = 0) {
  const int T = c.T_f;
  b.inputs.resize(n);
  b.y0.resize(static_cast<size_t>(n) * T * 2);
  b.eta.resize(n);
  b.eps.resize(b.y0.size());
  const bool augment = speed_max > 0;
  b.speed.resize(augment ? n : 0);
  const float inv_scale = static_cast<float>(1.0 / c.data_scale);
  for (int i = 0; i < n; ++i) {
    const ModelInput* in = &set.inputs[idx[i]];
    float sf = 1.0f;
    if (augment) {
      const double u = rng.uniform();
      const double s = std::exp(std::log(speed_min) + u * (std::log(speed_max) - std::log(speed_min)));
      sf = static_cast<float>(s);
      b.speed[i] = sf;
    }
    b.inputs[i] = in;
    for (int k = 0; k < T * 2; ++k) b.y0[i * T * 2 + k] = (in->y.data()[k] * sf) * inv_scale;
    b.eta[i] = 1 + static_cast<int>(rng.below(static_cast<uint64_t>(c.H)));
    for (int k = 0; k < T * 2; ++k) b.eps[i * T * 2 + k] = static_cast<float>(rng.normal());
  }
}

double validation_loss_denoiser(DenoiserTrainGraph& graph, const ParamSet& params,
                                const AgentSet& val, const ModelConfig& c, uint64_t seed, int batch) {
  // Fixed η and ε (same seed every time), so epochs compare on the same draws.
  Rng rng(hash_key(seed, 0x7a1ull, 0));
  DenoiserBatch b;
  std::vector<int> idx(val.inputs.size());
  for (size_t i = 0; i < idx.size(); ++i) idx[i] = static_cast<int>(i);
  double sum = 0;
  size_t count = 0;
  for (size_t s = 0; s < idx.size(); s += batch) {
    const int n = static_cast<int>(std::min<size_t>(batch, idx.size() - s));
    fill_denoiser_batch(b, val, idx.data() + s, n, c, rng);
    sum += graph.forward(params, b) * n;
    count += n;
  }
  return count ? sum / count : 0.0;
}

// ---- stage 2: candidates drawn once from the frozen stage-1 model ----

struct CandidateSet {
  int M = 0, T = 0, dc = 0;
  std::vector<float> context;  // A×dc
  std::vector<float> traj;     // A×M×T×2 agent-frame positions
  std::vector<float> target;   // A×M
  std::vector<float> truth;    // A×T×2
  std::vector<float> psi;      // A×M ψ_j against the truth (rank loss, validation ρ)
  std::vector<float> history;  // A×T_p×2 history displacements (residual scorer's CV)
  int Tp = 0;
  size_t agents() const { return dc ? context.size() / dc : 0; }
};

// SHA-256 of what the encoder reads for agents [first, first + n) of `set`.
std::string inputs_digest(const AgentSet& set, size_t first, size_t n) {
  Sha256 h;
  auto add = [&h](const Mat& m) {
    const int64_t dims[2] = {static_cast<int64_t>(m.rows()), static_cast<int64_t>(m.cols())};
    h.update(dims, sizeof dims);
    h.update(m.data(), static_cast<size_t>(m.size()) * sizeof(*m.data()));
  };
  for (size_t a = first; a < first + n; ++a) {
    const ModelInput& in = set.inputs[a];
    add(in.x);
    add(in.nbr_disp);
    add(in.nbr_rel);
    const uint64_t valid = in.nbr_valid.size();
    h.update(&valid, sizeof valid);
    h.update(in.nbr_valid.data(), in.nbr_valid.size());
    add(in.lane_vec);
    add(in.lane_rel);
  }
  return h.hex_digest();
}

// Draws (or reads back) the candidates of `set` in chunks under `dir`, so an interrupted run
// keeps every chunk it finished.
CandidateSet draw_candidates(const DiceModel& model, const AgentSet& set, const TrainOptions& o,
                             const std::string& dir, const std::string& tag,
                             const TrainProgressFn& progress) {
  const ModelConfig& c = model.config();
  const int M = o.samples, T = c.T_f, dc = c.d_context;
  CandidateSet cs;
  cs.M = M;
  cs.T = T;
  cs.dc = dc;
  const size_t A = set.inputs.size();
  cs.context.resize(A * dc);
  cs.traj.resize(A * M * T * 2);
  // The candidates depend on the frozen stage-1 tensors, not on the --init path: a stage 1
  // retrained into the same file must not reuse candidates drawn from the old one.
  Sha256 stage1;
  for (const auto& [name, t] : model.weights().tensors)
    if (name.rfind("scorer.", 0) != 0) {
      stage1.update(name.data(), name.size() + 1);
      stage1.update(t.data.data(), t.data.size() * sizeof(float));
    }
  stage1.update(&c.data_scale, sizeof c.data_scale);
  const std::string stage1_hash = stage1.hex_digest();
  cs.truth.resize(A * T * 2);
  cs.target.resize(A * M);
  cs.psi.resize(A * M);
  cs.Tp = c.T_p;
  cs.history.resize(A * c.T_p * 2);
  ::mkdir(dir.c_str(), 0755);
  const size_t chunk = 256;
  const Schedule schedule = Schedule::linear(c.H, c.beta_1, c.beta_H);
  SamplerConfig sc;
  sc.kind = SamplerKind::ddim;
  if (c.H % o.steps != 0) fail("--steps: γ = H/S must be an integer (H = " + std::to_string(c.H) + ")");
  sc.gamma = c.H / o.steps;
  sc.M = M;
  sc.T = T;
  sc.record_trace = false;
  const auto start = Clock::now();
  for (size_t first = 0, ci = 0; first < A; first += chunk, ++ci) {
    const size_t n = std::min(chunk, A - first);
    const std::string path = dir + "/" + tag + "_" + std::to_string(ci) + ".safetensors";
    // The agents' inputs join the key: the same output path with another scene, scene set or
    // --limit must not pair cached samples with another agent's truth.
    const std::string key = json{{"stage1_sha256", stage1_hash}, {"inputs_sha256", inputs_digest(set, first, n)},
                                 {"samples", M}, {"steps", o.steps}, {"seed", o.seed},
                                 {"first", first}, {"count", n}}
                                .dump();
    bool loaded = false;
    if (file_exists(path)) {
      const TensorFile f = read_safetensors(path);
      auto it = f.metadata.find("key");
      if (it != f.metadata.end() && it->second == key) {
        std::copy(f.tensors.at("context").data.begin(), f.tensors.at("context").data.end(),
                  cs.context.begin() + first * dc);
        std::copy(f.tensors.at("traj").data.begin(), f.tensors.at("traj").data.end(),
                  cs.traj.begin() + first * M * T * 2);
        loaded = true;
      }
    }
    if (!loaded) {
      for (size_t a = first; a < first + n; ++a) {
        const ModelInput& in = set.inputs[a];
        float* ctx = cs.context.data() + a * dc;
        model.encode(in, ctx);
        sc.seed = hash_key(o.seed, 0xca4d1da7e5ull, a);
        const SampleResult r = run_sampler(schedule, sc, [&](const float* y, int m, int eta, float* eps) {
          model.denoise(y, m, eta, ctx, eps, o.threads);
        });
        const std::vector<float> local = model_units_to_local(r.y0, M, T, c.data_scale);
        std::copy(local.begin(), local.end(), cs.traj.begin() + a * M * T * 2);
      }
      TensorFile f;
      f.metadata["key"] = key;
      f.tensors["context"] = Tensor{{static_cast<int64_t>(n), dc},
                                    std::vector<float>(cs.context.begin() + first * dc,
                                                       cs.context.begin() + (first + n) * dc)};
      f.tensors["traj"] = Tensor{{static_cast<int64_t>(n), M, T, 2},
                                 std::vector<float>(cs.traj.begin() + first * M * T * 2,
                                                    cs.traj.begin() + (first + n) * M * T * 2)};
      write_safetensors(f, path);
    }
    if (progress) {
      const double rate = (first + n) / std::max(1e-9, seconds_since(start));
      TrainProgress p;
      p.step = static_cast<int64_t>(first + n);
      p.steps = static_cast<int64_t>(A);
      p.agents_per_second = rate;
      progress(p);
    }
  }
  for (size_t a = 0; a < A; ++a) {
    const std::vector<Vec2> truth = displacements_to_local_positions(set.inputs[a].y.data(), T);
    for (int t = 0; t < T; ++t) {
      cs.truth[a * T * 2 + t * 2] = static_cast<float>(truth[t].x());
      cs.truth[a * T * 2 + t * 2 + 1] = static_cast<float>(truth[t].y());
    }
    const std::vector<float> target = scorer_target(cs.traj.data() + a * M * T * 2, M, T,
                                                    cs.truth.data() + a * T * 2, c.lambda, c.tau);
    std::copy(target.begin(), target.end(), cs.target.begin() + a * M);
    for (int j = 0; j < M; ++j)
      cs.psi[a * M + j] = static_cast<float>(
          psi(cs.traj.data() + (a * M + j) * T * 2, cs.truth.data() + a * T * 2, T, c.lambda));
    std::copy_n(set.inputs[a].x.data(), c.T_p * 2, cs.history.begin() + a * c.T_p * 2);
  }
  return cs;
}

void fill_scorer_batch(ScorerBatch& b, const CandidateSet& cs, const int* idx, int n) {
  const int M = cs.M, T = cs.T, dc = cs.dc;
  b.B = n;
  b.M = M;
  b.context.resize(static_cast<size_t>(n) * dc);
  b.traj.resize(static_cast<size_t>(n) * M * T * 2);
  b.target.resize(static_cast<size_t>(n) * M);
  b.psi.resize(static_cast<size_t>(n) * M);
  const size_t H = static_cast<size_t>(cs.Tp) * 2;
  b.history.resize(n * H);
  for (int i = 0; i < n; ++i) {
    const size_t a = idx[i];
    std::copy_n(cs.context.data() + a * dc, dc, b.context.data() + i * dc);
    std::copy_n(cs.traj.data() + a * M * T * 2, M * T * 2, b.traj.data() + size_t(i) * M * T * 2);
    std::copy_n(cs.target.data() + a * M, M, b.target.data() + size_t(i) * M);
    std::copy_n(cs.psi.data() + a * M, M, b.psi.data() + size_t(i) * M);
    std::copy_n(cs.history.data() + a * H, H, b.history.data() + i * H);
  }
}

struct ScorerValidation {
  double loss = 0, rank_corr = 0;
};

ScorerValidation validate_scorer(ScorerTrainGraph& graph, const ParamSet& params,
                                 const CandidateSet& cs, int batch) {
  ScorerBatch b;
  ScorerValidation v;
  std::vector<int> idx(cs.agents());
  for (size_t i = 0; i < idx.size(); ++i) idx[i] = static_cast<int>(i);
  int corr_n = 0;
  const int M = cs.M;
  for (size_t s = 0; s < idx.size(); s += batch) {
    const int n = static_cast<int>(std::min<size_t>(batch, idx.size() - s));
    fill_scorer_batch(b, cs, idx.data() + s, n);
    v.loss += graph.forward(params, b) * n;
    const std::vector<float>& scores = graph.last_scores();
    for (int i = 0; i < n; ++i) {
      const size_t a = idx[s + i];
      std::vector<double> sc(M), neg_psi(M);
      for (int j = 0; j < M; ++j) {
        sc[j] = scores[size_t(i) * M + j];
        neg_psi[j] = -cs.psi[a * M + j];
      }
      const double r = spearman(sc, neg_psi);
      if (std::isfinite(r)) {
        v.rank_corr += r;
        ++corr_n;
      }
    }
  }
  if (!idx.empty()) v.loss /= idx.size();
  v.rank_corr = corr_n ? v.rank_corr / corr_n : NAN;
  return v;
}

ModelConfig stage1_config(const std::string& which) {
  if (which == "tiny") return ModelConfig::tiny();
  if (which == "paper") return ModelConfig::paper();
  return ModelConfig::from_json_text(read_file(which, kMaxConfigFileBytes), which);
}

}  // namespace

CandidateSource parse_candidate_source(const std::string& name) {
  if (name == "train") return CandidateSource::train;
  if (name == "val") return CandidateSource::val;
  fail("--candidates: expected train or val, got '" + printable(name, 40) + "'");
}

TrainStage parse_stage(const std::string& name) {
  if (name == "denoiser") return TrainStage::denoiser;
  if (name == "scorer") return TrainStage::scorer;
  fail("--stage: expected denoiser or scorer, got '" + name + "'");
}

TrainReport train(const TrainOptions& o, const TrainProgressFn& progress) {
  const auto start = Clock::now();
  if (o.out.empty()) fail("--out: required");
  const int sources = int(!o.scene.empty()) + int(!o.scene_set.empty()) +
                      int(!o.data_dir.empty() || !o.fold.empty());
  if (sources != 1 || (o.scene.empty() && o.scene_set.empty() && (o.data_dir.empty() || o.fold.empty())))
    fail("training data: pass one of --data DIR --fold F, --scene FILE or --scenes DIR");
  if (o.batch < 1) fail("--batch: must be at least 1");
  if (!(o.lr > 0)) fail("--lr: must be > 0");
  const bool stage1 = o.stage == TrainStage::denoiser;
  if (o.speed_max > 0 &&
      !(o.speed_min > 0 && o.speed_min <= o.speed_max && std::isfinite(o.speed_max)))
    fail("--augment-speed: expected LO:HI with 0 < LO <= HI");
  if (o.speed_max > 0 && !stage1) fail("--augment-speed: only stage 1 (--stage denoiser) trains on scaled agents");
  if (o.precision == Precision::bf16 && !stage1)
    fail(
        "--precision bf16: only stage 1 (--stage denoiser) trains with bf16 GEMMs; the scorer's "
        "gradients cancel across its candidates and bf16 rounding does not (docs/training.md)");
  const int epochs = o.epochs > 0 ? o.epochs : (stage1 ? 80 : 20);
  const std::string ckpt = o.out + ".ckpt";
  // Two trainings on one --out would overwrite each other's weights, checkpoint and log.
  const FileLock lock(o.out + ".lock", "--out " + o.out);
  JsonLog log(o.out + ".log.jsonl");

  // The model: a fresh config for stage 1, the stage-1 weights for stage 2.
  ParamSet params;
  AgentSet train_set, val_set;
  if (stage1 && !o.init.empty()) {
    // Going on from trained weights: their config (and the data scale they were trained with)
    // stays, so the result is the same model trained further.
    params = ParamSet::from_model(DiceModel::load(o.init));
    train_set = load_agents(o, Split::train, params.config, o.limit);
  } else if (stage1) {
    ModelConfig c = stage1_config(o.config);
    train_set = load_agents(o, Split::train, c, o.limit);
    c.data_scale = rms_displacement(train_set);  // deterministic, so a resumed run agrees
    if (!o.scene.empty()) c.dt = read_scene_json(o.scene).dt;
    if (!o.scene_set.empty()) c.dt = load_scene_set(o.scene_set, Split::train).front().dt;
    c.name = "dice-" +
             (!o.scene.empty() ? std::string("scene") : !o.scene_set.empty() ? std::string("scenes") : o.fold) +
             "-" + o.config;
    params = ParamSet::from_model(DiceModel::random(c, o.seed));
  } else {
    if (o.init.empty()) fail("--init: stage 2 needs the stage-1 weights (dice train --stage denoiser)");
    params = ParamSet::from_model(DiceModel::load(o.init));
    if (o.tau > 0) params.config.tau = o.tau;  // the written weights record the τ they were trained with
    ModelConfig wanted = params.config;
    if (!o.scorer_design.empty())
      wanted.scorer_design = parse_scorer_design(o.scorer_design, "--scorer-design");
    if (o.scorer_offsets && wanted.scorer_design == ScorerDesign::residual)
      fail(
          "--scorer-offsets: applies to the paper scorer only (the residual design always reads "
          "the offsets)");
    if (wanted.scorer_design == ScorerDesign::residual) wanted.scorer_offsets = false;
    if (o.scorer_offsets) wanted.scorer_offsets = true;
    // --scorer-design or --scorer-offsets asks for a fresh scorer even when the --init model's
    // is already of that kind (a re-run on an installed model must not go on training it).
    if (!o.scorer_design.empty() || o.scorer_offsets ||
        wanted.scorer_design != params.config.scorer_design ||
        wanted.scorer_offsets != params.config.scorer_offsets) {
      // A freshly initialised scorer on the frozen stage-1 tensors.
      ParamSet fresh = ParamSet::from_model(DiceModel::random(wanted, o.seed));
      for (size_t i = 0; i < fresh.specs.size(); ++i)
        if (fresh.specs[i].name.rfind("scorer.", 0) != 0)
          fresh.values[i] = params.values[params.index(fresh.specs[i].name)];
      params = std::move(fresh);
    }
    if (o.candidates == CandidateSource::train)
      train_set = load_agents(o, Split::train, params.config, o.limit);
  }
  const ModelConfig& c = params.config;
  if (!stage1 && o.candidates == CandidateSource::val) {
    // Both parts from the validation split (a scene file: its windows), block-interleaved.
    AgentSet all = load_agents(o, Split::val, c, 0);
    AgentSet fit, held;
    for (size_t i = 0; i < all.inputs.size(); ++i)
      (in_scorer_holdout(i) ? held : fit).inputs.push_back(std::move(all.inputs[i]));
    if (fit.inputs.empty() || held.inputs.empty())
      fail("--candidates val: the validation split has " + std::to_string(all.inputs.size()) +
           " windows, too few to hold out every fifth block of " + std::to_string(kHoldoutBlock));
    train_set.inputs = spread(fit.inputs, o.limit);
    val_set.inputs = spread(held.inputs, o.val_limit);
  } else {
    val_set = o.scene.empty() ? load_agents(o, Split::val, c, o.val_limit) : train_set;
    if (o.scene.empty() == false && o.val_limit > 0 &&
        static_cast<int>(val_set.inputs.size()) > o.val_limit)
      val_set.inputs.resize(o.val_limit);
  }

  AdamWConfig ac;
  ac.lr = o.lr;
  ac.weight_decay = o.weight_decay;
  ac.clip_norm = o.clip;
  AdamW opt(ac, params.refs(stage1 ? std::vector<std::string>{"encoder.", "denoiser."}
                                   : std::vector<std::string>{"scorer."}));
  opt.set_threads(o.threads);
  const json fingerprint = options_fingerprint(o, epochs);
  RunState state;
  state.data_rng = hash_key(o.seed, 0xda7aull, 0);
  state.dropout_rng = hash_key(o.seed, 0xd80900ull, 0);
  const size_t A = train_set.inputs.size();
  const int64_t steps_per_epoch = static_cast<int64_t>((A + o.batch - 1) / o.batch);
  if (o.resume && file_exists(ckpt)) {
    state = load_checkpoint(ckpt, params, opt, fingerprint, epochs, steps_per_epoch);
    log.write({{"event", "resume"}, {"epoch", state.epoch}, {"global_step", state.global_step}});
  } else {
    log.write({{"event", "start"},
               {"stage", stage1 ? "denoiser" : "scorer"},
               {"options", fingerprint},
               {"scorer_design", scorer_design_name(c.scorer_design)},
               {"train_agents", train_set.inputs.size()},
               {"val_agents", val_set.inputs.size()},
               {"data_scale", c.data_scale}});
  }

  const int64_t total_steps = steps_per_epoch * epochs;
  TrainReport report;
  auto last_ckpt = Clock::now();
  const double elapsed_before = state.elapsed;
  auto checkpoint = [&]() {
    state.elapsed = elapsed_before + seconds_since(start);
    save_checkpoint(ckpt, params, opt, state, fingerprint);
    last_ckpt = Clock::now();
  };

  std::unique_ptr<DenoiserTrainGraph> dgraph;
  std::unique_ptr<ScorerTrainGraph> sgraph;
  CandidateSet train_cands, val_cands;
  if (stage1) {
    dgraph = std::make_unique<DenoiserTrainGraph>(c, o.threads, effective_precision(o.precision));
  } else {
    const DiceModel frozen = params.to_model();
    const std::string dir = o.out + ".samples";
    // Distinct cache names per source: the chunks' keys do not say which agents they hold.
    const bool from_val = o.candidates == CandidateSource::val;
    train_cands =
        draw_candidates(frozen, train_set, o, dir, from_val ? "valfit" : "train", progress);
    val_cands = draw_candidates(frozen, val_set, o, dir, from_val ? "valheld" : "val", progress);
    sgraph = std::make_unique<ScorerTrainGraph>(c, o.threads, o.scorer_loss);
  }

  const double flops_per_agent = training_flops_per_agent(c, train_set, stage1, o.samples);
  DenoiserBatch dbatch;
  ScorerBatch sbatch;
  int64_t agents_done = 0;
  const auto loop_start = Clock::now();
  auto last_progress = Clock::now();
  bool stopped = false;
  while (state.epoch < epochs && !stopped) {
    const std::vector<int> order = epoch_order(A, o.seed, state.epoch);
    double loss_sum = 0;
    int64_t loss_n = 0;
    for (; state.step_in_epoch < steps_per_epoch; ++state.step_in_epoch) {
      const size_t first = static_cast<size_t>(state.step_in_epoch) * o.batch;
      const int n = static_cast<int>(std::min<size_t>(o.batch, A - first));
      Rng dropout(state.dropout_rng);
      double loss;
      if (stage1) {
        Rng data(state.data_rng);
        fill_denoiser_batch(dbatch, train_set, order.data() + first, n, c, data, o.speed_min,
                            o.speed_max);
        state.data_rng = data.state;
        loss = dgraph->forward_backward(params, dbatch, true, dropout);
      } else {
        fill_scorer_batch(sbatch, train_cands, order.data() + first, n);
        loss = sgraph->forward_backward(params, sbatch, true, dropout);
      }
      state.dropout_rng = dropout.state;
      if (!std::isfinite(loss))
        fail("training diverged at epoch " + std::to_string(state.epoch) + " step " +
             std::to_string(state.step_in_epoch) + " (loss " + std::to_string(loss) +
             "); lower --lr or resume from the last checkpoint");
      const double lr = scheduled_lr(o.lr, state.global_step, o.warmup, total_steps);
      const double grad_norm = opt.clip_step_zero(lr);
      ++state.global_step;
      agents_done += n;
      loss_sum += loss * n;
      loss_n += n;
      const double rate = agents_done / std::max(1e-9, seconds_since(loop_start));
      if (state.global_step % 50 == 0)
        log.write({{"epoch", state.epoch}, {"step", state.step_in_epoch}, {"global_step", state.global_step},
                   {"loss", loss}, {"lr", lr}, {"grad_norm", grad_norm}, {"agents_per_s", rate},
                   {"gflops_per_s", rate * flops_per_agent * 1e-9}});
      if (progress && seconds_since(last_progress) > 0.5) {
        TrainProgress p;
        p.epoch = state.epoch;
        p.epochs = epochs;
        p.step = state.step_in_epoch + 1;
        p.steps = steps_per_epoch;
        p.loss = loss_sum / loss_n;
        p.agents_per_second = rate;
        p.gflops_per_second = rate * flops_per_agent * 1e-9;
        progress(p);
        last_progress = Clock::now();
      }
      const bool out_of_time = o.max_seconds > 0 && seconds_since(start) > o.max_seconds;
      const bool step_limit = o.stop_after_steps > 0 && state.global_step >= o.stop_after_steps;
      if (out_of_time || step_limit) {
        ++state.step_in_epoch;
        checkpoint();
        log.write({{"event", "stop"}, {"epoch", state.epoch}, {"global_step", state.global_step}});
        stopped = true;
        break;
      }
      if (seconds_since(last_ckpt) > o.checkpoint_seconds) {
        ++state.step_in_epoch;
        checkpoint();
        --state.step_in_epoch;
      }
    }
    if (stopped && state.step_in_epoch < steps_per_epoch) break;
    // epoch done: validate, log, checkpoint at the epoch boundary
    const double train_loss = loss_n ? loss_sum / loss_n : 0.0;
    json entry = {{"event", "epoch"}, {"epoch", state.epoch}, {"train_loss", train_loss}};
    if (stage1) {
      state.last_val = validation_loss_denoiser(*dgraph, params, val_set, c, o.seed, o.batch);
      entry["val_loss"] = state.last_val;
    } else {
      const ScorerValidation v = validate_scorer(*sgraph, params, val_cands, o.batch);
      state.last_val = v.loss;
      entry["val_loss"] = v.loss;
      entry["val_rank_corr"] = std::isfinite(v.rank_corr) ? json(v.rank_corr) : json(nullptr);
    }
    entry["seconds"] = elapsed_before + seconds_since(start);
    log.write(entry);
    report.last_train_loss = train_loss;
    ++state.epoch;
    state.step_in_epoch = 0;
    checkpoint();
    if (stopped) break;
  }
  report.epoch = state.epoch;
  report.global_step = state.global_step;
  report.last_val_loss = state.last_val;
  report.seconds = seconds_since(start);
  report.agents_per_second = agents_done / std::max(1e-9, seconds_since(loop_start));
  report.gflops_per_second = report.agents_per_second * flops_per_agent * 1e-9;
  if (state.epoch >= epochs) {
    params.to_model().save(o.out);
    report.finished = true;
    log.write({{"event", "finished"}, {"epochs", epochs}, {"global_step", state.global_step},
               {"val_loss", state.last_val}, {"seconds", elapsed_before + report.seconds}});
  }
  return report;
}

}  // namespace dice
