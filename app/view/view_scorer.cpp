// Scorer: how well Ŝ ranks the M candidates against their true quality ψ = ADE + λ·FDE.
// Summary (rank correlation, oracle vs best kept, regret), a score-vs-ψ scatter drawn with
// ImGui's draw list, an NMS replay, and a sortable table; clicking a point or a row picks that
// trajectory on the canvas. Every number is read from the Prediction (dice::agent_metrics).
#include <imgui.h>

#include <algorithm>
#include <cmath>
#include <numeric>
#include <string>

#include "app/view/imgui_flow.h"
#include "app/view/view.h"
#include "render/style.h"

namespace dice::view {
namespace {

ImU32 to_imgui(const render::Color& c) {
  return IM_COL32(static_cast<int>(c.r * 255), static_cast<int>(c.g * 255),
                  static_cast<int>(c.b * 255), static_cast<int>(c.a * 255));
}

std::string decision_text(const Prediction& p, int j) {
  if (j < 0 || j >= static_cast<int>(p.selection.decisions.size())) return "";
  const Decision& d = p.selection.decisions[j];
  char text[128];
  if (d.kept && d.filled)
    std::snprintf(text, sizeof text, "kept #%d (fill rule)", d.kept_order + 1);
  else if (d.kept)
    std::snprintf(text, sizeof text, "kept #%d", d.kept_order + 1);
  else if (d.suppressed_by >= 0 && p.options.select.selector == SelectorKind::kmedoids)
    std::snprintf(text, sizeof text, "medoid %d (%.2f m)", d.suppressed_by, d.distance);
  else if (d.suppressed_by >= 0 && p.options.select.selector == SelectorKind::clustering)
    std::snprintf(text, sizeof text, "covered by %d (%.2f m)", d.suppressed_by, d.distance);
  else if (d.suppressed_by >= 0)
    std::snprintf(text, sizeof text, "suppressed by %d (%.2f m)", d.suppressed_by, d.distance);
  else if (p.options.select.selector == SelectorKind::clustering)
    std::snprintf(text, sizeof text, "not covered by the kept");
  else
    std::snprintf(text, sizeof text, "not reached: K already kept");
  return text;
}

}  // namespace

void View::scorer_panel() {
  if (!prediction_) {
    ImGui::TextDisabled("no prediction yet");
    return;
  }
  const Prediction& p = *prediction_;
  const int M = p.options.M;
  const bool truth = p.has_truth && static_cast<int>(p.metrics.psi_all.size()) == M;
  const bool scored = static_cast<int>(p.scores.size()) == M;
  const auto& decisions = p.selection.decisions;
  // Each candidate's place in score order (0 = best; ties to the lower index, as NMS walks
  // them): the selection's own `rank` is its order of consideration, which for clustering and
  // k-medoids is the kept order.
  std::vector<int> score_rank(M, -1);
  if (scored) {
    std::vector<int> order(M);
    std::iota(order.begin(), order.end(), 0);
    std::stable_sort(order.begin(), order.end(),
                     [&](int a, int b) { return p.scores[a] > p.scores[b]; });
    for (int r = 0; r < M; ++r) score_rank[order[r]] = r;
  }

  // Summary.
  if (truth) {
    const AgentMetrics& m = p.metrics;
    const int oracle = m.oracle_index;
    // Wrapped at spaces: in a narrow column the numbers at the ends of these lines were cut off.
    text_wrapped_at_spaces(
        "rank correlation (Spearman Ŝ vs −ψ): %s",
        std::isnan(m.rank_corr) ? "undefined" : std::to_string(m.rank_corr).substr(0, 6).c_str());
    if (oracle >= 0 && oracle < M)
      text_wrapped_at_spaces("oracle best-of-M: sample %d, ADE %.2f FDE %.2f m, score rank %d",
                             oracle, m.ade_all[oracle], m.fde_all[oracle], score_rank[oracle]);
    text_wrapped_at_spaces("best kept (K = %zu): minADE %.2f minFDE %.2f m",
                           p.selection.kept.size(), m.min_ade, m.min_fde);
    text_wrapped_at_spaces("regret minFDE_K − minFDE_M: %.3f m", m.regret);
    if (oracle >= 0 && ImGui::SmallButton("pick the oracle")) state_.highlight = oracle;
  } else {
    ImGui::TextDisabled("no ground truth for this window: no ψ, ADE, FDE or regret");
  }

  // NMS replay: the decisions one at a time in score order.
  bool replaying = replay_ >= 0;
  if (ImGui::Checkbox("NMS replay", &replaying)) {
    replay_ = replaying ? 0 : -1;
    if (replaying) state_.position = selected_position(p);
  }
  if (replay_ >= 0) {
    ImGui::SameLine();
    if (ImGui::ArrowButton("##replay back", ImGuiDir_Left)) replay_ = std::max(0, replay_ - 1);
    ImGui::SameLine();
    if (ImGui::ArrowButton("##replay on", ImGuiDir_Right)) replay_ = std::min(M, replay_ + 1);
    ImGui::SameLine();
    ImGui::SetNextItemWidth(-1);
    ImGui::SliderInt("##replay", &replay_, 0, M, "%d decided");
    int last = -1;
    for (int j = 0; j < static_cast<int>(decisions.size()); ++j)
      if (decisions[j].rank == replay_ - 1) last = j;
    if (last >= 0)
      ImGui::Text("rank %d: sample %d, %s", replay_ - 1, last, decision_text(p, last).c_str());
    else
      ImGui::TextDisabled("step through the candidates in score order");
  }

  // Open at first in a tall window; in a short one (900 × 650) the candidate table needs the room.
  const ImGuiTreeNodeFlags attention_open =
      ImGui::GetMainViewport()->Size.y >= 800 * static_cast<float>(ui_scale)
          ? ImGuiTreeNodeFlags_DefaultOpen
          : ImGuiTreeNodeFlags_None;
  if (ImGui::CollapsingHeader("Attention of the picked candidate", attention_open))
    attention_section();

  // Score against ψ.
  // The table below keeps at least eight rows where the window has them.
  const float avail_y = ImGui::GetContentRegionAvail().y;
  const float table_min = 9 * ImGui::GetFrameHeightWithSpacing();
  const float plot_h = std::clamp(avail_y * 0.38f, 80.f, std::max(80.f, avail_y - table_min));
  const ImVec2 origin = ImGui::GetCursorScreenPos();
  const float plot_w = ImGui::GetContentRegionAvail().x;
  ImGui::InvisibleButton("##scatter", ImVec2(plot_w, plot_h));
  ImDrawList* dl = ImGui::GetWindowDrawList();
  // Two lines under the plot: the tick values, then the axis title (on one line they overlapped
  // in a narrow column).
  const float pad_l = 48, pad_b = 6 + 2 * ImGui::GetTextLineHeight(), pad_t = 6, pad_r = 8;
  const ImVec2 lo(origin.x + pad_l, origin.y + pad_t);
  const ImVec2 hi(origin.x + plot_w - pad_r, origin.y + plot_h - pad_b);
  dl->AddRectFilled(lo, hi, IM_COL32(250, 250, 250, 255));
  dl->AddRect(lo, hi, IM_COL32(127, 127, 127, 255));
  if (truth && scored) {
    const auto [psi_lo, psi_hi] =
        std::minmax_element(p.metrics.psi_all.begin(), p.metrics.psi_all.end());
    const auto [s_lo, s_hi] = std::minmax_element(p.scores.begin(), p.scores.end());
    const double x0 = *psi_lo, x1 = std::max(*psi_hi, *psi_lo + 1e-6);
    const double y0 = *s_lo, y1 = std::max(static_cast<double>(*s_hi), *s_lo + 1e-6);
    auto at = [&](int j) {
      return ImVec2(
          lo.x + static_cast<float>((p.metrics.psi_all[j] - x0) / (x1 - x0)) * (hi.x - lo.x),
          hi.y - static_cast<float>((p.scores[j] - y0) / (y1 - y0)) * (hi.y - lo.y));
    };
    const ImU32 grey = IM_COL32(154, 154, 154, 160);
    int nearest = -1;
    float nearest_d = 36;
    const ImVec2 mouse = ImGui::GetIO().MousePos;
    for (int j = 0; j < M; ++j) {
      const ImVec2 q = at(j);
      const bool kept = j < static_cast<int>(decisions.size()) && decisions[j].kept;
      const ImU32 colour = kept ? to_imgui(render::viridis((p.scores[j] - y0) / (y1 - y0))) : grey;
      dl->AddCircleFilled(q, kept ? 3.5f : 2.5f, colour);
      if (kept) dl->AddCircle(q, 3.5f, IM_COL32(40, 40, 40, 200));
      const float d = (q.x - mouse.x) * (q.x - mouse.x) + (q.y - mouse.y) * (q.y - mouse.y);
      if (ImGui::IsItemHovered() && d < nearest_d) nearest_d = d, nearest = j;
    }
    if (p.metrics.oracle_index >= 0)
      dl->AddCircle(at(p.metrics.oracle_index), 7, to_imgui(render::default_style().ground_truth),
                    0, 2);
    if (state_.highlight >= 0 && state_.highlight < M)
      dl->AddCircle(at(state_.highlight), 8, IM_COL32(0, 0, 0, 255), 0, 2);
    char text[64];
    std::snprintf(text, sizeof text, "%.2f", x0);
    dl->AddText(ImVec2(lo.x, hi.y + 3), IM_COL32(200, 200, 200, 255), text);
    std::snprintf(text, sizeof text, "%.2f", x1);
    dl->AddText(ImVec2(hi.x - ImGui::CalcTextSize(text).x, hi.y + 3), IM_COL32(200, 200, 200, 255),
                text);
    const char* xl = "ψ = ADE + 1.5·FDE (lower is better) →";
    if (ImGui::CalcTextSize(xl).x > hi.x - lo.x) xl = "ψ (lower is better) →";
    dl->AddText(ImVec2(0.5f * (lo.x + hi.x) - 0.5f * ImGui::CalcTextSize(xl).x,
                       hi.y + 3 + ImGui::GetTextLineHeight()),
                IM_COL32(200, 200, 200, 255), xl);
    std::snprintf(text, sizeof text, "%.2f", y1);
    dl->AddText(ImVec2(origin.x, lo.y), IM_COL32(200, 200, 200, 255), text);
    std::snprintf(text, sizeof text, "%.2f", y0);
    dl->AddText(ImVec2(origin.x, hi.y - ImGui::GetTextLineHeight()), IM_COL32(200, 200, 200, 255),
                text);
    dl->AddText(ImVec2(origin.x, 0.5f * (lo.y + hi.y) - 8), IM_COL32(200, 200, 200, 255), "Ŝ");
    if (nearest >= 0) {
      mouse_hover_ = nearest;
      ImGui::BeginTooltip();
      canvas_tooltip(*prediction_, nearest);
      ImGui::EndTooltip();
      if (ImGui::IsItemClicked()) state_.highlight = nearest;
    }
  } else {
    dl->AddText(ImVec2(lo.x + 8, lo.y + 8), IM_COL32(120, 120, 120, 255),
                scored ? "no ground truth: no ψ to plot against" : "no scores");
  }

  // The table of all M candidates.
  // Fixed widths from each header and its widest value, and a horizontal scroll: in a narrow
  // column the last columns were squeezed until their numbers were cut.
  const ImGuiTableFlags flags = ImGuiTableFlags_Sortable | ImGuiTableFlags_RowBg |
                                ImGuiTableFlags_ScrollY | ImGuiTableFlags_ScrollX |
                                ImGuiTableFlags_BordersInnerV | ImGuiTableFlags_Resizable |
                                ImGuiTableFlags_SizingFixedFit;
  if (!ImGui::BeginTable("##candidates", 9, flags, ImVec2(0, ImGui::GetContentRegionAvail().y)))
    return;
  ImGui::TableSetupScrollFreeze(1, 1);
  static const char* const kHeaders[9] = {"id",  "Ŝ",    "rank", "ψ",   "ADE",
                                          "FDE", "kept", "by",   "dist"};
  const std::string id_digits(std::to_string(std::max(1, M - 1)).size(), '0');
  const std::string widest[9] = {id_digits, "-00.0000", id_digits, "000.000", "000.000",
                                 "000.000", "fill",     id_digits, "000.00"};
  const float arrow = ImGui::GetFontSize();
  for (int c = 0; c < 9; ++c) {
    ImGuiTableColumnFlags column_flags = ImGuiTableColumnFlags_WidthFixed;
    if (c == 1) column_flags |= ImGuiTableColumnFlags_PreferSortDescending;
    if (c == 2) column_flags |= ImGuiTableColumnFlags_DefaultSort;
    ImGui::TableSetupColumn(kHeaders[c], column_flags,
                            std::max(ImGui::CalcTextSize(kHeaders[c]).x + arrow,
                                     ImGui::CalcTextSize(widest[c].c_str()).x));
  }
  ImGui::TableHeadersRow();
  std::vector<int> rows(M);
  std::iota(rows.begin(), rows.end(), 0);
  auto value = [&](int column, int j) -> double {
    const Decision* d = j < static_cast<int>(decisions.size()) ? &decisions[j] : nullptr;
    switch (column) {
      case 0:
        return j;
      case 1:
        return scored ? p.scores[j] : 0;
      case 2:
        return score_rank[j];
      case 3:
        return truth ? p.metrics.psi_all[j] : 0;
      case 4:
        return truth ? p.metrics.ade_all[j] : 0;
      case 5:
        return truth ? p.metrics.fde_all[j] : 0;
      case 6:
        return d && d->kept ? (d->filled ? 1 : 2) : 0;
      case 7:
        return d ? d->suppressed_by : -1;
      default:
        return d ? d->distance : -1;
    }
  };
  if (ImGuiTableSortSpecs* specs = ImGui::TableGetSortSpecs(); specs && specs->SpecsCount > 0) {
    const ImGuiTableColumnSortSpecs& spec = specs->Specs[0];
    const bool up = spec.SortDirection == ImGuiSortDirection_Ascending;
    std::stable_sort(rows.begin(), rows.end(), [&](int a, int b) {
      const double va = value(spec.ColumnIndex, a), vb = value(spec.ColumnIndex, b);
      return up ? va < vb : va > vb;
    });
    specs->SpecsDirty = false;
  }
  ImGuiListClipper clipper;
  clipper.Begin(M);
  while (clipper.Step()) {
    for (int r = clipper.DisplayStart; r < clipper.DisplayEnd; ++r) {
      const int j = rows[r];
      const Decision* d = j < static_cast<int>(decisions.size()) ? &decisions[j] : nullptr;
      ImGui::TableNextRow();
      ImGui::TableNextColumn();
      char id[16];
      std::snprintf(id, sizeof id, "%d", j);
      if (ImGui::Selectable(id, state_.highlight == j, ImGuiSelectableFlags_SpanAllColumns))
        state_.highlight = state_.highlight == j ? -1 : j;
      if (ImGui::IsItemHovered()) mouse_hover_ = j;
      probe("scorer.row." + std::to_string(j));
      ImGui::TableNextColumn();
      if (scored) ImGui::Text("%.4f", p.scores[j]);
      ImGui::TableNextColumn();
      if (scored) ImGui::Text("%d", score_rank[j]);
      ImGui::TableNextColumn();
      if (truth) ImGui::Text("%.3f", p.metrics.psi_all[j]);
      probe("scorer.psi." + std::to_string(j));
      ImGui::TableNextColumn();
      if (truth) ImGui::Text("%.3f", p.metrics.ade_all[j]);
      ImGui::TableNextColumn();
      if (truth) ImGui::Text("%.3f", p.metrics.fde_all[j]);
      ImGui::TableNextColumn();
      if (d && d->kept) ImGui::TextUnformatted(d->filled ? "fill" : "yes");
      ImGui::TableNextColumn();
      if (d && !d->kept && d->suppressed_by >= 0) ImGui::Text("%d", d->suppressed_by);
      ImGui::TableNextColumn();
      if (d && !d->kept && d->distance >= 0) ImGui::Text("%.2f", d->distance);
    }
  }
  ImGui::EndTable();
}

}  // namespace dice::view
