// Edit the scene: drag a point of the target's history, draw a new neighbour's history, remove a
// neighbour, then re-predict. The first edit copies the open window into a scene of its own
// (dice::scene_from_sample); every edit changes that scene and rebuilds the sample from it with
// dice::agent_sample, the same path `dice predict --scene` takes, so the exported scene file
// reproduces the edited view in the CLI.
#include <imgui.h>

#include <algorithm>
#include <cmath>
#include <cstdio>

#include "app/view/view.h"

namespace dice::view {

Vec2 View::canvas_to_world(const CanvasDrawing& d, const render::Point& pixel) const {
  const render::Point q = d.transform.to_world(pixel);
  const Vec2 v(q.x, q.y);
  if (state_.camera.frame == "agent" && prediction_) return prediction_->frame.to_world(v);
  return v;
}

void View::begin_edit() {
  if (edit_scene_) return;
  if (!have_sample_) fail("open a scene or a dataset window first");
  edit_scene_ = scene_from_sample(sample_);
  edit_scene_->name = sample_.scene_name + "-edited";
}

void View::rebuild_edited_sample() {
  sample_ = agent_sample(*edit_scene_, sample_.agent_id, spec_);
  replay_ = -1;
  hover_ = mouse_hover_ = -1;
  request_prediction();
}

void View::move_history_point(int index, const Vec2& world) {
  const int Tp = static_cast<int>(sample_.history.size());
  if (index < 0 || index >= Tp)
    fail("history point " + std::to_string(index) + ": the target has points 0 … " +
         std::to_string(Tp - 1));
  if (!std::isfinite(world.x()) || !std::isfinite(world.y())) fail("history point: not a finite position");
  begin_edit();
  AgentTrack& target = edit_scene_->agents.front();  // scene_from_sample puts the target first
  target.points[index].x = world.x();
  target.points[index].y = world.y();
  rebuild_edited_sample();
}

void View::add_neighbour(const Vec2& from, const Vec2& to) {
  if (!std::isfinite(from.x()) || !std::isfinite(from.y()) || !std::isfinite(to.x()) ||
      !std::isfinite(to.y()))
    fail("add neighbour: not a finite position");
  begin_edit();
  int64_t id = 0;
  for (const AgentTrack& a : edit_scene_->agents) id = std::max(id, a.id + 1);
  const int Tp = static_cast<int>(sample_.history.size());
  const int64_t first = sample_.frame - (Tp - 1);
  AgentTrack track;
  track.id = id;
  // A straight walk at constant speed from `from` (T_p − 1 steps ago) to `to` (now).
  for (int k = 0; k < Tp; ++k) {
    const double u = Tp > 1 ? static_cast<double>(k) / (Tp - 1) : 1.0;
    const Vec2 q = from + u * (to - from);
    track.points.push_back({first + k, q.x(), q.y()});
  }
  edit_scene_->agents.push_back(std::move(track));
  rebuild_edited_sample();
  const bool seen = std::any_of(sample_.neighbours.begin(), sample_.neighbours.end(),
                                [&](const Neighbour& n) { return n.id == id; });
  if (!seen) {
    char why[200];
    std::snprintf(why, sizeof why,
                  "neighbour %lld ends %.2f m from the target, outside the model's neighbour "
                  "radius of %.1f m: it is not an input",
                  static_cast<long long>(id), (to - sample_.history.back()).norm(),
                  spec_.neighbour_radius);
    report(why);
  }
}

void View::remove_neighbour(int64_t id) {
  if (id == sample_.agent_id) fail("agent " + std::to_string(id) + " is the target, not a neighbour");
  begin_edit();
  auto& agents = edit_scene_->agents;
  const auto it = std::find_if(agents.begin(), agents.end(),
                               [&](const AgentTrack& a) { return a.id == id; });
  if (it == agents.end()) fail("no neighbour " + std::to_string(id) + " in this window");
  agents.erase(it);
  rebuild_edited_sample();
}

void View::reset_edits() {
  if (!edit_scene_) return;
  edit_scene_.reset();
  drag_point_ = -1;
  add_armed_ = add_dragging_ = false;
  open_window(source_.index);
}

void View::export_scene(const std::string& path) {
  if (!have_sample_) fail("nothing to export yet");
  write_scene_json(edit_scene_ ? *edit_scene_ : scene_from_sample(sample_), path);
  last_scene_export_ = path;
}

int View::edit_mouse(const CanvasDrawing& d, const render::Point& mouse, bool hovered) {
  ImDrawList* fg = ImGui::GetForegroundDrawList();
  const ImU32 orange = IM_COL32(213, 94, 0, 255);
  auto im = [](const render::Point& p) {
    return ImVec2(static_cast<float>(p.x), static_cast<float>(p.y));
  };
  const float r = 7.f * static_cast<float>(ui_scale);
  if (drag_point_ >= 0) {
    const auto& h = d.history_pixels;
    if (drag_point_ > 0 && drag_point_ - 1 < static_cast<int>(h.size()))
      fg->AddLine(im(h[drag_point_ - 1]), im(mouse), orange, 2.f);
    if (drag_point_ + 1 < static_cast<int>(h.size()))
      fg->AddLine(im(mouse), im(h[drag_point_ + 1]), orange, 2.f);
    fg->AddCircle(im(mouse), r, orange, 0, 2.f);
    if (ImGui::IsMouseReleased(ImGuiMouseButton_Left)) {
      const int i = drag_point_;
      drag_point_ = -1;
      try {
        move_history_point(i, canvas_to_world(d, mouse));
      } catch (const std::exception& e) {
        report(e.what());
      }
    }
    return 2;
  }
  if (add_dragging_) {
    const render::Point from = add_from_pixel_;
    fg->AddLine(im(from), im(mouse), orange, 2.f);
    fg->AddCircleFilled(im(mouse), r * 0.7f, orange);
    if (ImGui::IsMouseReleased(ImGuiMouseButton_Left)) {
      add_dragging_ = add_armed_ = false;
      try {
        add_neighbour(add_from_, canvas_to_world(d, mouse));
      } catch (const std::exception& e) {
        report(e.what());
      }
    }
    return 2;
  }
  if (!hovered || !d.viewport.contains(mouse)) return 0;
  if (add_armed_) {
    ImGui::SetTooltip("drag from where the new neighbour was %d steps ago to where it is now",
                      static_cast<int>(d.history_pixels.size()) - 1);
    if (ImGui::IsMouseClicked(ImGuiMouseButton_Left)) {
      add_dragging_ = true;
      add_from_ = canvas_to_world(d, mouse);
      add_from_pixel_ = mouse;
      return 2;
    }
    return 1;
  }
  int nearest = -1;
  double best = r * 1.3;
  for (int i = 0; i < static_cast<int>(d.history_pixels.size()); ++i) {
    const double dx = d.history_pixels[i].x - mouse.x, dy = d.history_pixels[i].y - mouse.y;
    const double dist = std::sqrt(dx * dx + dy * dy);
    if (dist < best) best = dist, nearest = i;
  }
  if (nearest < 0) return 0;
  fg->AddCircle(im(d.history_pixels[nearest]), r, orange, 0, 2.f);
  const int Tp = static_cast<int>(d.history_pixels.size());
  ImGui::SetTooltip("history point %d (t − %d): drag to move it", nearest, Tp - 1 - nearest);
  if (ImGui::IsMouseClicked(ImGuiMouseButton_Left)) {
    drag_point_ = nearest;
    return 2;
  }
  return 1;
}

void View::edit_section() {
  if (recorded_source()) {
    ImGui::BeginDisabled();
    bool off = false;
    ImGui::Checkbox("edit with the mouse (E)", &off);
    ImGui::EndDisabled();
    probe("edit.disabled");
    if (ImGui::IsItemHovered(ImGuiHoveredFlags_AllowWhenDisabled))
      ImGui::SetTooltip(trace_open() ? "a trace opened without a model: an edited window would "
                                       "need the network to predict again"
                                     : "a prediction set opened without a model: an edited "
                                       "window would need the network to predict again");
    return;
  }
  if (ImGui::Checkbox("edit with the mouse (E)", &state_.edit) && !state_.edit)
    add_armed_ = add_dragging_ = false;
  ImGui::TextDisabled("drag a history point · right-click a neighbour to remove it");
  if (!state_.edit) ImGui::BeginDisabled();
  if (ImGui::Button(add_armed_ ? "drag on the canvas…" : "add a neighbour")) add_armed_ = !add_armed_;
  if (!state_.edit) ImGui::EndDisabled();
  ImGui::SameLine();
  const bool unedited = !edit_scene_;  // reset_edits() clears edit_scene_: read it once
  if (unedited) ImGui::BeginDisabled();
  if (ImGui::Button("reset to the recording")) reset_edits();
  if (unedited) ImGui::EndDisabled();
  if (edit_scene_)
    ImGui::TextColored(ImVec4(0.85f, 0.37f, 0.0f, 1), "edited: %zu neighbours in the model's input",
                       sample_.neighbours.size());
  if (!last_scene_export_.empty()) ImGui::TextDisabled("scene written to %s", last_scene_export_.c_str());
}

}  // namespace dice::view
