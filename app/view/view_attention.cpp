// The scorer's attention: which candidates a picked candidate's query looks at, per head and
// averaged, from DiceModel::score_with_attention (whichever scorer design the model has). The
// weights are computed once per prediction, on the UI thread (one scorer call, milliseconds).
// Drawn on the canvas (build_canvas: lines from the picked endpoint, width and opacity by
// weight) and here as a ranked list and an M × M map in score order.
#include <imgui.h>

#include <algorithm>
#include <cmath>
#include <numeric>

#include "app/view/imgui_flow.h"
#include "app/view/view.h"
#include "render/style.h"

namespace dice::view {

std::vector<float> attention_matrix(const std::vector<float>& attention, int heads, int M,
                                    int head) {
  std::vector<float> out;
  if (heads < 1 || M < 1 || head >= heads ||
      attention.size() != static_cast<size_t>(heads) * M * M)
    return out;
  const size_t MM = static_cast<size_t>(M) * M;
  out.assign(MM, 0.f);
  const int h0 = head >= 0 ? head : 0, h1 = head >= 0 ? head + 1 : heads;
  for (int h = h0; h < h1; ++h)
    for (size_t k = 0; k < MM; ++k) out[k] += attention[h * MM + k];
  if (head < 0)
    for (float& w : out) w /= static_cast<float>(heads);
  return out;
}

std::vector<float> attention_row(const std::vector<float>& attention, int heads, int M, int from,
                                 int head) {
  if (from < 0 || from >= M) return {};
  const std::vector<float> all = attention_matrix(attention, heads, M, head);
  if (all.empty()) return {};
  return std::vector<float>(all.begin() + static_cast<size_t>(from) * M,
                            all.begin() + static_cast<size_t>(from + 1) * M);
}

const std::vector<float>* View::attention() {
  // Recorded samples (a trace, a set's window) have no context for the model's scorer.
  if (!prediction_ || !model_ || prediction_->model_free) return nullptr;
  const Prediction& p = *prediction_;
  if (attention_for_ != prediction_.get()) {
    attention_for_ = prediction_.get();
    attention_.clear();
    attention_error_.clear();
    try {
      std::vector<float> scores(p.options.M);
      model_->score_with_attention(p.traj_local.data(), p.options.M, p.context.data(),
                                   p.input.x.data(), scores.data(), &attention_);
      // The prediction's scores came from the same call path: a mismatch means the model
      // changed under the prediction (another file opened), not a new scorer.
      for (int j = 0; j < p.options.M && j < static_cast<int>(p.scores.size()); ++j)
        if (scores[j] != p.scores[j]) {
          attention_.clear();
          attention_error_ = "the open model is not the one that scored this prediction";
          break;
        }
    } catch (const std::exception& e) {
      attention_.clear();
      attention_error_ = e.what();
    }
  }
  return attention_.empty() ? nullptr : &attention_;
}

AttentionOverlay View::attention_overlay() {
  AttentionOverlay o;
  if (!state_.layers.attention || state_.highlight < 0 || !prediction_) return o;
  const std::vector<float>* a = attention();
  if (!a) return o;
  o.from = state_.highlight;
  o.weights =
      attention_row(*a, model_->scorer_heads(), prediction_->options.M, o.from, state_.attention_head);
  if (o.weights.empty()) o.from = -1;
  o.head = state_.attention_head;
  return o;
}

void View::attention_section() {
  if (recorded_source() || !model_ || prediction_->model_free) {
    ImGui::TextDisabled(
        "no attention: the scorer's attention needs the model (a trace or a "
        "prediction set opened without one records no attention)");
    return;
  }
  const Prediction& p = *prediction_;
  const int M = p.options.M;
  const std::vector<float>* a = attention();
  if (!a) {
    ImGui::TextDisabled("no attention: %s",
                        attention_error_.empty() ? "no scores yet" : attention_error_.c_str());
    return;
  }
  const int heads = model_->scorer_heads();
  ImGui::Checkbox("on the canvas", &state_.layers.attention);
  ImGui::SameLine();
  ImGui::SetNextItemWidth(120 * static_cast<float>(ui_scale));
  std::string current = state_.attention_head < 0 ? "mean of heads"
                                                   : "head " + std::to_string(state_.attention_head);
  if (state_.attention_head >= heads) state_.attention_head = -1;
  if (ImGui::BeginCombo("##head", current.c_str())) {
    if (ImGui::Selectable("mean of heads", state_.attention_head < 0)) state_.attention_head = -1;
    for (int h = 0; h < heads; ++h)
      if (ImGui::Selectable(("head " + std::to_string(h)).c_str(), state_.attention_head == h))
        state_.attention_head = h;
    ImGui::EndCombo();
  }
  // One head, or the mean of all: the picked row and the map below both read it.
  const std::vector<float> mean = attention_matrix(*a, heads, M, state_.attention_head);
  const int from = state_.highlight;
  // One height whether a candidate is picked or not, so the table below never moves under the
  // pointer (a second click on the same spot picks the same row): two lines of text, three of
  // keys (a narrow column wraps them).
  const float keys_height =
      2 * ImGui::GetTextLineHeightWithSpacing() + 3 * ImGui::GetFrameHeightWithSpacing();
  ImGui::BeginChild("##attention keys", ImVec2(0, keys_height), false,
                    ImGuiWindowFlags_NoScrollbar | ImGuiWindowFlags_NoScrollWithMouse);
  if (from < 0 || from >= M || mean.empty()) {
    ImGui::TextDisabled("pick a candidate (click it, or a row below) to see what it attends to");
  } else {
    const std::vector<float> row(mean.begin() + static_cast<size_t>(from) * M,
                                 mean.begin() + static_cast<size_t>(from + 1) * M);
    std::vector<int> order(M);
    std::iota(order.begin(), order.end(), 0);
    std::stable_sort(order.begin(), order.end(), [&](int x, int y) { return row[x] > row[y]; });
    // Uniform attention is 1/M: how far from it this query is says whether it looks at all.
    double entropy = 0;
    for (float w : row)
      if (w > 0) entropy -= w * std::log(w);
    text_wrapped_at_spaces(
        "sample %d attends most to (uniform = %.3f, entropy %.2f of %.2f nats); "
        "the canvas draws these %d:",
        from, 1.0 / M, entropy, std::log(static_cast<double>(M)), std::min(M, kAttentionKeysShown));
    const int shown = std::min(M, kAttentionKeysShown);
    const auto label_of = [&](int r) {
      char label[96];
      std::snprintf(label, sizeof label, "%d%s  %.3f", order[r], order[r] == from ? " (itself)" : "",
                    row[order[r]]);
      return std::string(label);
    };
    // As many keys on a line as the column holds, so none is cut at its edge.
    const float right = ImGui::GetWindowPos().x + ImGui::GetWindowContentRegionMax().x;
    for (int r = 0; r < shown; ++r) {
      if (ImGui::SmallButton(label_of(r).c_str())) state_.highlight = order[r];
      if (r + 1 < shown) {
        const float next = ImGui::GetItemRectMax().x + ImGui::GetStyle().ItemSpacing.x +
                           ImGui::CalcTextSize(label_of(r + 1).c_str()).x +
                           2 * ImGui::GetStyle().FramePadding.x;
        if (next < right) ImGui::SameLine();
      }
    }
  }
  ImGui::EndChild();
  // The M × M map, rows and columns in score order (best first): query i (row) → key j.
  std::vector<int> by_score(M);
  std::iota(by_score.begin(), by_score.end(), 0);
  if (static_cast<int>(p.scores.size()) == M)
    std::stable_sort(by_score.begin(), by_score.end(),
                     [&](int x, int y) { return p.scores[x] > p.scores[y]; });
  // Beside its caption, and at most a seventh of the window's height, so that in a short window the
  // scatter and the candidate table below keep their room.
  const float side = std::max(
      40.f, std::min({ImGui::GetContentRegionAvail().x * 0.55f,
                      220.f * static_cast<float>(ui_scale), ImGui::GetWindowHeight() * 0.14f}));
  const ImVec2 origin = ImGui::GetCursorScreenPos();
  ImGui::InvisibleButton("##attention map", ImVec2(side, side));
  probe("scorer.attention map");
  ImDrawList* dl = ImGui::GetWindowDrawList();
  const float cell = side / M;
  if (mean.empty()) return;
  const float top = *std::max_element(mean.begin(), mean.end());
  dl->AddRectFilled(origin, ImVec2(origin.x + side, origin.y + side), IM_COL32(250, 250, 250, 255));
  for (int r = 0; r < M; ++r) {
    for (int c = 0; c < M; ++c) {
      const float v = mean[static_cast<size_t>(by_score[r]) * M + by_score[c]];
      if (top <= 0 || v < 0.02f * top) continue;
      const render::Color col = render::viridis(1.0 - v / top);  // dark = strong
      const ImVec2 lo(origin.x + c * cell, origin.y + r * cell);
      dl->AddRectFilled(lo, ImVec2(lo.x + std::max(cell, 1.f), lo.y + std::max(cell, 1.f)),
                        IM_COL32(static_cast<int>(col.r * 255), static_cast<int>(col.g * 255),
                                 static_cast<int>(col.b * 255), 255));
    }
  }
  if (from >= 0 && from < M) {
    const int r = static_cast<int>(std::find(by_score.begin(), by_score.end(), from) - by_score.begin());
    dl->AddRect(ImVec2(origin.x, origin.y + r * cell),
                ImVec2(origin.x + side, origin.y + (r + 1) * cell), IM_COL32(213, 94, 0, 255));
  }
  dl->AddRect(origin, ImVec2(origin.x + side, origin.y + side), IM_COL32(127, 127, 127, 255));
  if (ImGui::IsItemHovered()) {
    const ImVec2 m = ImGui::GetIO().MousePos;
    const int r = std::clamp(static_cast<int>((m.y - origin.y) / cell), 0, M - 1);
    const int c = std::clamp(static_cast<int>((m.x - origin.x) / cell), 0, M - 1);
    ImGui::SetTooltip("query %d → key %d: %.4f\nrows and columns by score, best first; click a "
                      "row to pick its query",
                      by_score[r], by_score[c], mean[static_cast<size_t>(by_score[r]) * M + by_score[c]]);
    if (ImGui::IsItemClicked()) state_.highlight = by_score[r];
  }
  ImGui::SameLine();
  ImGui::TextDisabled("query (row) → key\n(column), score\norder, best first;\ndark = strong");
}

}  // namespace dice::view
