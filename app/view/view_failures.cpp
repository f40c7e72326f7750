// Failure finder: dice::evaluate over every window of the open source (scene or split), or
// dice::evaluate_set over a prediction set's windows, on a thread of its own, with a progress
// bar; then the agents sorted by regret, by the score rank of their oracle sample or by minFDE.
// Clicking one opens it with the seed its draw (or its random selection) used.
#include <imgui.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <map>
#include <string>
#include <tuple>

#include "app/view/imgui_flow.h"
#include "app/view/view.h"

namespace dice::view {

bool View::evaluating() const { return eval_.running.load(); }

int View::failure_window(const AgentEval& a) const {
  if (eval_on_set_) return a.index < window_count() ? a.index : -1;
  return a.index < static_cast<int>(eval_windows_.size()) ? eval_windows_[a.index] : -1;
}

void View::open_failure_row(const AgentEval& a) {
  const int window = failure_window(a);
  if (window < 0) return;
  if (!split_seed_) split_seed_ = state_.knobs.seed;
  // A model's row: the seed of its draw (its samples and random selection); a set's: the seed
  // its random selection used (the samples are recorded).
  state_.knobs.seed = eval_on_set_ ? a.select_seed : a.seed;
  row_window_ = window;
  open_window(window);
}

void View::refresh_failure_order() {
  if (!eval_result_) {
    failure_shown_.clear();
    return;
  }
  failure_shown_ =
      failure_order(eval_result_->per_agent, failure_sort_column(failures_sort_), false);
}

void View::start_evaluation() {
  if (evaluating()) return;
  if (set_open()) {
    start_set_evaluation();
    return;
  }
  if (!model_ || windows_.empty()) {
    report("the failure finder needs a model and an open scene or split");
    return;
  }
  if (eval_.thread.joinable()) eval_.thread.join();
  EvalOptions options;
  try {
    options.predict = predict_options();
    validate_options(options.predict, model_->config());
  } catch (const std::exception& e) {
    report(e.what());
    return;
  }
  options.predict.record_trace = false;  // a whole split: keep only what the table needs
  // Not the seed of a window a failure row opened: the split's.
  options.predict.seed = split_seed_.value_or(state_.knobs.seed);
  options.Ks = {state_.knobs.K};
  options.limit = std::max(0, eval_limit_);
  options.stride = std::max(1, eval_stride_);
  options.threads = 0;  // every core; the numbers do not depend on it (dice::evaluate)
  // Only windows with a complete future can be scored against the truth; keep the way back to
  // the browse list so a click opens the same window.
  WindowSpec with_future = spec_;
  with_future.require_future = true;
  const std::vector<SampleRef> scored = enumerate_windows(scenes_, with_future);
  eval_windows_.clear();
  // univ has 24 334 windows: a lookup, not a search per window.
  std::map<std::tuple<int, int, int>, int> browse_index;
  for (int i = 0; i < static_cast<int>(windows_.size()); ++i) {
    const SampleRef& w = windows_[i];
    browse_index.emplace(std::make_tuple(w.scene, w.agent, w.current), i);
  }
  for (const SampleRef& r : scored) {
    const auto at = browse_index.find(std::make_tuple(r.scene, r.agent, r.current));
    if (at != browse_index.end()) eval_windows_.push_back(at->second);
  }
  if (scored.empty() || eval_windows_.size() != scored.size()) {
    eval_.result.reset();
    eval_.error.clear();
    eval_note_.clear();
    report("the failure finder found no window with a complete future to evaluate");
    return;
  }
  launch_evaluation(state_.knobs.K, options.predict.seed, false, scored.size(),
                    [model = model_, scenes = scenes_, windows = scored, options](
                        const ProgressFn& progress, const std::atomic<bool>* cancel) {
                      return evaluate(*model, scenes, windows, options, progress, cancel);
                    });
}

// The shared bookkeeping of both evaluations: their knobs, a fresh progress and result, and
// `job` on the evaluation thread (it gets its own copies: the user may open another source while
// it runs). A cancelled run reports how many of `known_total` windows it finished (0: the
// progress's total).
void View::launch_evaluation(
    int K, uint64_t seed, bool on_set, size_t known_total,
    std::function<EvalResult(const ProgressFn&, const std::atomic<bool>*)> job) {
  eval_.cancel = false;
  eval_.started = std::chrono::steady_clock::now();
  eval_.done = 0;
  eval_.total = 0;
  eval_.running = true;
  eval_.K = K;
  eval_.seed = seed;
  eval_.on_set = on_set;
  eval_.generation = source_generation_;
  eval_.error.clear();
  eval_.result.reset();
  eval_note_.clear();
  eval_.thread = std::thread([this, known_total, job = std::move(job)] {
    std::optional<EvalResult> result;
    std::string error;
    try {
      result = job(
          [this](int done, int total) {
            eval_.done = done;
            eval_.total = total;
          },
          &eval_.cancel);
      if (eval_.cancel.load() && result) {
        const size_t total =
            known_total ? known_total
                        : static_cast<size_t>(std::max(eval_.total.load(), result->agents));
        error = "cancelled after " + std::to_string(result->agents) + " of " +
                std::to_string(total) + " windows";
      }
    } catch (const std::exception& e) {
      error = e.what();
    }
    std::lock_guard<std::mutex> lock(eval_.mutex);
    eval_.result = std::move(result);
    eval_.error = error;
    eval_.running = false;
    if (options_.wake) options_.wake();
  });
}

void View::start_set_evaluation() {
  if (eval_.thread.joinable()) eval_.thread.join();
  const int M = set_->samples();
  EvalOptions options;
  // Only the selection: the samples are recorded. K > M keeps all M, as on the canvas.
  options.predict.select = select_options();
  options.predict.select.K = std::min(state_.knobs.K, M);
  options.predict.select.seed = split_seed_.value_or(state_.knobs.seed);
  options.predict.M = M;
  options.Ks = {options.predict.select.K};
  options.limit = std::max(0, eval_limit_);
  options.stride = std::max(1, eval_stride_);
  options.threads = 0;
  if (!set_->has_future()) {
    report("the failure finder needs the ground truth: this prediction set has no \"future\"");
    return;
  }
  if (!set_->has_scores() && (options.predict.select.selector == SelectorKind::nms ||
                              (options.predict.select.selector == SelectorKind::kmedoids &&
                               options.predict.select.medoid_temperature != 0))) {
    report(
        "this prediction set has no scores: NMS and weighted k-medoids need them; pick "
        "clustering, random or uniform k-medoids");
    return;
  }
  // The set is shared, read-only: opening another source while this runs keeps it mapped.
  launch_evaluation(
      options.predict.select.K, options.predict.select.seed, true, 0,
      [set = set_, options](const ProgressFn& progress, const std::atomic<bool>* cancel) {
        return evaluate_set(*set, options, progress, cancel);
      });
}

void View::poll_evaluation() {
  if (evaluating() || !eval_.thread.joinable()) return;
  eval_.thread.join();
  std::lock_guard<std::mutex> lock(eval_.mutex);
  if (!eval_.error.empty()) {
    if (eval_.cancel.load())
      eval_note_ = eval_.error;  // the user asked for it: a note, not a problem
    else
      report("failure finder: " + eval_.error);
  }
  const bool cancelled = eval_.cancel.load();
  ++evaluations_finished_;
  if (eval_.result && eval_.generation != source_generation_) {
    // Another source was opened meanwhile: these rows would open the wrong windows.
    eval_note_ = "the evaluation finished after another source was opened: evaluate again";
  } else if (eval_.result && cancelled && eval_result_ && !eval_partial_) {
    // A complete result is worth more than part of a new one: it stays.
    eval_note_ += "; the list still shows the last complete evaluation";
  } else if (eval_.result) {
    eval_result_ = std::move(eval_.result);
    eval_agent_chars_ = eval_frame_chars_ = 1;
    for (const AgentEval& a : eval_result_->per_agent) {
      eval_agent_chars_ = std::max(eval_agent_chars_, std::to_string(a.agent).size());
      eval_frame_chars_ = std::max(eval_frame_chars_, std::to_string(a.frame).size());
    }
    eval_K_ = eval_.K;
    eval_seed_ = eval_.seed;
    eval_on_set_ = eval_.on_set;
    eval_partial_ = cancelled;
    if (cancelled)
      eval_note_ = "partial: " + std::to_string(eval_result_->agents) + " of " +
                   std::to_string(eval_.total.load() > 0 ? eval_.total.load()
                                                          : eval_result_->agents) +
                   " windows (cancelled)";
    failures_table_fresh_ = true;
    failures_header_sort_ = false;
    refresh_failure_order();
  }
  eval_.result.reset();
}

void View::failures_panel() {
  if (trace_open()) {
    ImGui::TextWrapped(
        "A trace is one window: the failure finder evaluates a split with a "
        "model, or a prediction set. Open a model and a dataset split, or a set, "
        "to use it.");
    return;
  }
  if (set_open()) {
    // Whose samples these are: the set's model (free text), its size and what it carries.
    const PredictionSet& set = *set_;
    text_wrapped_at_spaces("prediction set: %s · %lld windows · M %d%s%s",
                           set.model_name().empty() ? "(no model name)" : set.model_name().c_str(),
                           static_cast<long long>(set.windows()), set.samples(),
                           set.has_scores() ? "" : " · no scores",
                           set.has_future() ? "" : " · no ground truth");
    probe("failures.set");
  }
  ImGui::SetNextItemWidth(100 * static_cast<float>(ui_scale));
  ImGui::InputInt("limit (0 = all)", &eval_limit_);
  probe("failures.limit");
  ImGui::SameLine();
  ImGui::SetNextItemWidth(100 * static_cast<float>(ui_scale));
  ImGui::InputInt("stride", &eval_stride_);
  eval_limit_ = std::max(0, eval_limit_);
  eval_stride_ = std::max(1, eval_stride_);
  // Read once: start_evaluation() flips evaluating(), and Begin/EndDisabled must pair up.
  const bool busy = evaluating();
  if (busy) ImGui::BeginDisabled();
  if (ImGui::Button(set_open() ? "Evaluate the set" : "Evaluate the split")) start_evaluation();
  probe("failures.evaluate");
  if (busy) ImGui::EndDisabled();
  ImGui::SameLine();
  if (set_open())
    ImGui::TextDisabled("with the selection knobs, K = %d",
                        std::min(state_.knobs.K, set_->samples()));
  else
    ImGui::TextDisabled("with the current knobs, K = %d", state_.knobs.K);
  if (evaluating()) {
    const int total = std::max(1, eval_.total.load());
    const int done = eval_.done.load();
    const double elapsed =
        std::chrono::duration<double>(std::chrono::steady_clock::now() - eval_.started).count();
    const double eta = eta_seconds(done, total, elapsed);
    char text[128];
    if (eta >= 0)
      std::snprintf(text, sizeof text, "%d / %d agents · %.1f agents/s · %s left", done, total,
                    done / std::max(1e-9, elapsed), format_duration(eta).c_str());
    else
      std::snprintf(text, sizeof text, "%d / %d agents", done, total);
    const float cancel_w = ImGui::CalcTextSize("Cancel").x + 2 * ImGui::GetStyle().FramePadding.x;
    ImGui::ProgressBar(static_cast<float>(done) / total,
                       ImVec2(-cancel_w - ImGui::GetStyle().ItemSpacing.x, 0), text);
    ImGui::SameLine();
    if (ImGui::Button("Cancel")) eval_.cancel = true;
    probe("failures.cancel");
  } else if (!eval_note_.empty()) {
    ImGui::TextDisabled("%s", eval_note_.c_str());
  }
  if (!eval_result_) {
    ImGui::TextDisabled("evaluate to list the agents by regret");
    return;
  }
  const EvalResult& r = *eval_result_;
  if (!r.at_k.empty()) {
    // Each figure whole, wrapping only between them (ImGui's own wrap also breaks after a '.',
    // which cut "ρ 0.33" into "ρ 0." and "33").
    char parts[6][48];
    std::snprintf(parts[0], sizeof parts[0], "%d agents", r.agents);
    std::snprintf(parts[1], sizeof parts[1], "· minADE_%d %.2f", eval_K_, r.at_k[0].min_ade);
    std::snprintf(parts[2], sizeof parts[2], "· minFDE_%d %.2f", eval_K_, r.at_k[0].min_fde);
    std::snprintf(parts[3], sizeof parts[3], "· regret %.2f m", r.at_k[0].regret);
    std::snprintf(parts[4], sizeof parts[4], "· ρ %.2f", r.mean_rank_corr);
    std::snprintf(parts[5], sizeof parts[5], "· %.1f s", r.wall_seconds);
    for (int i = 0; i < 6; ++i) {
      if (i > 0) flow(ImGui::CalcTextSize(parts[i]).x);
      ImGui::TextUnformatted(parts[i]);
    }
  }
  // Each window drew its own noise (dice::window_seed): a row sets the seed knob to that draw's,
  // so the opened window shows what was measured.
  ImGui::PushStyleColor(ImGuiCol_Text, ImGui::GetStyleColorVec4(ImGuiCol_TextDisabled));
  if (eval_on_set_)
    text_wrapped_at_spaces(
        "the set's samples, selected with seed %llu (random selection); a "
        "row opens its window from the set",
        static_cast<unsigned long long>(eval_seed_));
  else
    text_wrapped_at_spaces("evaluated with seed %llu; a row opens its window with its own seed",
                           static_cast<unsigned long long>(eval_seed_));
  ImGui::PopStyleColor();
  // Worst first by each: regret, the oracle's score rank, minFDE_K.
  bool resort = false;
  for (int sort = 0; sort < 3; ++sort) {
    const std::string label = std::string("by ") + failure_sort_name(sort);
    if (sort > 0) flow(checkbox_width(label.c_str()));
    // Without scores no oracle has a score rank: nothing to sort by.
    const bool no_rank = sort == 1 && eval_on_set_ && set_ && !set_->has_scores();
    if (no_rank) ImGui::BeginDisabled();
    if (ImGui::RadioButton(label.c_str(), &failures_sort_, sort)) {
      failures_header_sort_ = false;
      resort = true;
    }
    if (no_rank) ImGui::EndDisabled();
    probe("failures.sort." + std::string(failure_sort_name(sort)));
  }
  // Fixed widths from the headers and the widest value, set before the first row is drawn: a
  // table sized from its content showed one-character columns on its first frames. ScrollX
  // keeps every column readable in a narrow window.
  const ImGuiTableFlags flags = ImGuiTableFlags_Sortable | ImGuiTableFlags_RowBg |
                                ImGuiTableFlags_ScrollY | ImGuiTableFlags_ScrollX |
                                ImGuiTableFlags_BordersInnerV | ImGuiTableFlags_SizingFixedFit;
  if (!ImGui::BeginTable("##agents by failure", 8, flags,
                         ImVec2(0, ImGui::GetContentRegionAvail().y)))
    return;
  ImGui::TableSetupScrollFreeze(1, 1);
  static const char* const kHeaders[kFailureColumns] = {
      "window", "agent", "frame", "minFDE_K", "oracle FDE", "regret", "oracle rank", "ρ"};
  // The widest value each column holds (sort arrows need room beside the header too): window,
  // agent and frame from this result's own numbers (frames may reach 10¹², ETH's have 5 digits).
  const std::string widest[8] = {std::string(std::to_string(window_count()).size(), '0'),
                                 std::string(eval_agent_chars_, '0'),
                                 std::string(eval_frame_chars_, '0'),
                                 "00.00",
                                 "00.00",
                                 "00.00",
                                 "0000",
                                 "-0.00"};
  const float arrow = ImGui::GetFontSize();
  for (int c = 0; c < 8; ++c) {
    ImGuiTableColumnFlags column_flags = ImGuiTableColumnFlags_WidthFixed;
    if (c == 5)
      column_flags |= ImGuiTableColumnFlags_PreferSortDescending | ImGuiTableColumnFlags_DefaultSort;
    if (c == 6) column_flags |= ImGuiTableColumnFlags_PreferSortDescending;
    const float width = std::max(ImGui::CalcTextSize(kHeaders[c]).x + arrow,
                                 ImGui::CalcTextSize(widest[c].c_str()).x);
    ImGui::TableSetupColumn(kHeaders[c], column_flags, width);
  }
  ImGui::TableNextRow(ImGuiTableRowFlags_Headers);
  for (int c = 0; c < 8; ++c) {
    if (!ImGui::TableSetColumnIndex(c)) continue;
    ImGui::TableHeader(kHeaders[c]);
    probe(std::string("failures.header.") + kHeaders[c]);
  }
  // The radio buttons pick the failure ordering; a click on a header overrides it. The order is
  // sorted again only when it changes (univ's 24 334 rows are not sorted every frame).
  if (ImGuiTableSortSpecs* specs = ImGui::TableGetSortSpecs(); specs && specs->SpecsCount > 0) {
    // A new table reports its default order as "dirty" once; only a real header click counts.
    if (specs->SpecsDirty && !failures_table_fresh_) {
      failures_header_sort_ = true;
      failure_shown_ = failure_order(r.per_agent, specs->Specs[0].ColumnIndex,
                                     specs->Specs[0].SortDirection == ImGuiSortDirection_Ascending);
    }
    failures_table_fresh_ = false;
    specs->SpecsDirty = false;
  }
  if (resort || failure_shown_.size() != r.per_agent.size()) {
    if (!failures_header_sort_) refresh_failure_order();
  }
  const std::vector<int>& rows = failure_shown_;
  // univ's test split has 24 334 windows: only the visible rows are laid out.
  ImGuiListClipper clipper;
  clipper.Begin(static_cast<int>(rows.size()));
  while (clipper.Step()) {
    for (int shown = clipper.DisplayStart; shown < clipper.DisplayEnd; ++shown) {
      const int i = rows[shown];
      const AgentEval& a = r.per_agent[i];
      ImGui::TableNextRow();
      ImGui::TableNextColumn();
      char label[32];
      const int window = failure_window(a);
      std::snprintf(label, sizeof label, "%d", window);
      if (ImGui::Selectable(label, window == source_.index, ImGuiSelectableFlags_SpanAllColumns))
        open_failure_row(a);
      if (shown < 20 && ImGui::IsItemVisible())
        probe("failures.row." + std::to_string(shown) + ".window." + std::to_string(window));
      ImGui::TableNextColumn();
      ImGui::Text("%lld", static_cast<long long>(a.agent));
      ImGui::TableNextColumn();
      ImGui::Text("%lld", static_cast<long long>(a.frame));
      ImGui::TableNextColumn();
      ImGui::Text("%.2f", a.min_fde.empty() ? 0.0 : a.min_fde[0]);
      ImGui::TableNextColumn();
      ImGui::Text("%.2f", a.oracle_fde);
      ImGui::TableNextColumn();
      ImGui::Text("%.2f", failure_value(a, 5));
      ImGui::TableNextColumn();
      ImGui::Text("%d", a.oracle_rank);
      ImGui::TableNextColumn();
      if (std::isnan(a.rank_corr))
        ImGui::TextDisabled("–");
      else
        ImGui::Text("%.2f", a.rank_corr);
    }
  }
  ImGui::EndTable();
}

}  // namespace dice::view
