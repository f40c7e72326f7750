#include "app/view/predict_worker.h"

#include <chrono>

namespace dice::view {

PredictWorker::PredictWorker() : thread_([this] { run(); }) {}

PredictWorker::~PredictWorker() {
  {
    std::lock_guard<std::mutex> lock(mutex_);
    stopping_ = true;
    waiting_.reset();
  }
  wake_.notify_all();
  thread_.join();
}

void PredictWorker::submit(PredictJob job) {
  {
    std::lock_guard<std::mutex> lock(mutex_);
    waiting_ = std::move(job);
  }
  wake_.notify_all();
}

std::optional<PredictOutcome> PredictWorker::take() {
  std::lock_guard<std::mutex> lock(mutex_);
  std::optional<PredictOutcome> out = std::move(done_);
  done_.reset();
  return out;
}

bool PredictWorker::busy() const {
  std::lock_guard<std::mutex> lock(mutex_);
  return running_ || waiting_.has_value();
}

void PredictWorker::run() {
  for (;;) {
    PredictJob job;
    {
      std::unique_lock<std::mutex> lock(mutex_);
      wake_.wait(lock, [&] { return stopping_ || waiting_.has_value(); });
      if (stopping_) return;
      job = std::move(*waiting_);
      waiting_.reset();
      running_ = true;
    }
    PredictOutcome outcome;
    outcome.id = job.id;
    const auto start = std::chrono::steady_clock::now();
    try {
      outcome.prediction = std::make_shared<Prediction>(
          predict(*job.model, job.sample, job.options, job.model_source));
    } catch (const std::exception& e) {
      // dice::Error for bad options or input; anything else is reported the same way rather
      // than taking the window down.
      outcome.error = e.what();
    }
    outcome.milliseconds =
        std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - start).count();
    std::function<void()> wake;
    {
      std::lock_guard<std::mutex> lock(mutex_);
      done_ = std::move(outcome);
      running_ = false;
      wake = on_done_;
    }
    if (wake) wake();
  }
}

void PredictWorker::set_on_done(std::function<void()> on_done) {
  std::lock_guard<std::mutex> lock(mutex_);
  on_done_ = std::move(on_done);
}

}  // namespace dice::view
