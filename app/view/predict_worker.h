// dice::predict on a thread of its own, so the window keeps drawing while the sampler runs.
// One job runs at a time; a job submitted while one runs replaces any job still waiting (only
// the latest knobs matter). The result waits in a mutex-protected slot until the UI takes it.
#pragma once

#include <condition_variable>
#include <cstdint>
#include <functional>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <thread>

#include "core/sampling/predict.h"

namespace dice::view {

struct PredictJob {
  std::shared_ptr<const DiceModel> model;
  AgentSample sample;
  PredictOptions options;
  std::string model_source;
  uint64_t id = 0;
};

struct PredictOutcome {
  uint64_t id = 0;
  std::shared_ptr<Prediction> prediction;  // null when it failed
  std::string error;                       // dice::Error's message
  double milliseconds = 0;
};

class PredictWorker {
 public:
  PredictWorker();
  ~PredictWorker();
  PredictWorker(const PredictWorker&) = delete;
  PredictWorker& operator=(const PredictWorker&) = delete;

  void submit(PredictJob job);
  std::optional<PredictOutcome> take();
  bool busy() const;  // a job is running or waiting
  // Called on the worker's thread after each job (the UI loop's wake-up).
  void set_on_done(std::function<void()> on_done);

 private:
  void run();
  mutable std::mutex mutex_;
  std::condition_variable wake_;
  std::optional<PredictJob> waiting_;
  std::optional<PredictOutcome> done_;
  bool running_ = false;
  bool stopping_ = false;
  std::function<void()> on_done_;
  std::thread thread_;
};

}  // namespace dice::view
