// Prediction sets (docs/predictions.md): N windows × M samples of any predictor in safetensors
// files, read by mapping them. Every file is checked whole when it is opened (metadata, shapes
// against the declared sizes before any data is read, every value), so a window read later
// cannot fail.
#pragma once

#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include "core/base/mapped_file.h"
#include "core/io/safetensors.h"
#include "core/sampling/predict.h"

namespace dice {

constexpr int64_t kMaxSetWindows = 10'000'000;
constexpr int64_t kMaxSetScenes = 1'000'000;
constexpr int64_t kMaxSetSteps = 100'000;
constexpr uint64_t kMaxSetFileBytes = uint64_t(4) << 30;

// "a.safetensors,b.safetensors" → those files; a directory → its *.safetensors in name order.
std::vector<std::string> prediction_set_paths(const std::string& spec);

class PredictionSet {
 public:
  static PredictionSet open(const std::vector<std::string>& paths);
  // One file's bytes already in memory (tests, the fuzz target), named `name` in errors.
  static PredictionSet from_bytes(std::string bytes, const std::string& name);

  int64_t windows() const { return windows_; }
  int samples() const { return M_; }
  int history_steps() const { return T_p_; }
  int future_steps() const { return T_f_; }
  double dt() const { return dt_; }
  int steps() const { return steps_; }  // 0 without per-step states
  bool has_scores() const { return has_scores_; }
  bool has_future() const { return has_future_; }
  bool has_neighbours() const { return has_neighbours_; }
  const std::string& model_name() const { return model_; }
  const std::string& source() const { return source_; }
  const std::vector<std::string>& paths() const { return paths_; }
  // The set's identity (docs/predictions.md, "Identity"), 64 hex digits.
  const std::string& content_hash() const { return hash_; }

  // Window i's identity and data, i in [0, windows()).
  std::string scene(int64_t i) const;
  int64_t agent(int64_t i) const;
  int64_t frame(int64_t i) const;
  AgentSample sample(int64_t i) const;  // history, future, dt, neighbours (no lanes)
  // The window as a model-free Prediction, as an open-form trace of it would read: its samples,
  // scores, truth and per-step states, selected by `select` (K ≤ M; NMS and weighted k-medoids
  // need scores).
  Prediction prediction(int64_t i, const SelectOptions& select) const;
  // The window without a selection or metrics yet (evaluation selects it many times).
  Prediction unselected_prediction(int64_t i, bool with_steps) const;

  struct File;  // one mapped file and its checked layout

 private:
  static PredictionSet assemble(std::vector<std::shared_ptr<const File>> files);
  const File& file_of(int64_t i, int64_t& local) const;
  std::vector<std::shared_ptr<const File>> files_;
  std::vector<int64_t> first_;  // window index of each file's first window
  std::vector<std::string> paths_;
  int64_t windows_ = 0;
  int M_ = 0, T_p_ = 0, T_f_ = 0, steps_ = 0;
  double dt_ = 0;
  bool has_scores_ = false, has_future_ = false, has_neighbours_ = false;
  std::string model_, source_, hash_;
};

// One window for the writer: the identity, the observed sample, the final samples (world
// metres, M×T_f×2) and, optionally, their scores.
struct SetWindow {
  int M = 0;  // samples
  AgentSample sample;
  std::vector<float> samples_world;
  std::vector<float> scores;
};

struct SetWriteOptions {
  std::string model, source;
  int64_t windows_per_file = 0;  // 0: one file
};

// Writes `windows` as a set: one file at `path`, or with windows_per_file, files named
// `path` with `.part-0000`, `.part-0001`, … before its extension. Atomic per file; the files
// written, in order, are returned.
std::vector<std::string> write_prediction_set(const std::vector<SetWindow>& windows,
                                              const std::string& path,
                                              const SetWriteOptions& options);
// The bytes of one set file (tests, the fuzz corpus).
std::string serialize_prediction_set(const std::vector<SetWindow>& windows,
                                     const SetWriteOptions& options);

}  // namespace dice
