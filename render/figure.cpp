#include "render/figure.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <numeric>

#include "render/font.h"

namespace dice::render {

View parse_view(const std::string& name) {
  if (name == "world") return View::world;
  if (name == "agent") return View::agent;
  fail("--view: '" + name + "' is not one of world, agent");
}

namespace {

using Path = std::vector<Point>;

Point to_point(const Vec2& v) { return {v.x(), v.y()}; }

// What every cell shows besides the samples, already in the view's frame.
struct SceneGeometry {
  Path history, truth;
  Point target;
  std::vector<std::vector<Path>> neighbours;  // observed pieces of each neighbour's history
  std::vector<Point> neighbour_now;           // their positions at step t, when observed
  std::vector<Path> lanes;
};

Point in_view(const Prediction& p, View view, const Vec2& world) {
  return to_point(view == View::agent ? p.frame.to_local(world) : world);
}

SceneGeometry scene_geometry(const Prediction& p, View view) {
  SceneGeometry g;
  for (const Vec2& w : p.sample.history) g.history.push_back(in_view(p, view, w));
  g.target = view == View::agent ? Point{0, 0} : to_point(p.frame.origin);
  if (p.has_truth) {
    g.truth.push_back(g.target);
    const std::vector<float>& t = view == View::agent ? p.truth_local : p.truth_world;
    for (size_t i = 0; i + 1 < t.size(); i += 2) g.truth.push_back({t[i], t[i + 1]});
  }
  for (const Neighbour& n : p.sample.neighbours) {
    std::vector<Path> pieces(1);
    for (size_t k = 0; k < n.history.size(); ++k) {
      const bool seen = k < n.valid.size() && n.valid[k];
      if (seen) pieces.back().push_back(in_view(p, view, n.history[k]));
      else if (!pieces.back().empty()) pieces.emplace_back();
    }
    pieces.erase(std::remove_if(pieces.begin(), pieces.end(), [](const Path& q) { return q.empty(); }),
                 pieces.end());
    g.neighbours.push_back(pieces);
    if (!n.history.empty() && !n.valid.empty() && n.valid.back())
      g.neighbour_now.push_back(in_view(p, view, n.history.back()));
  }
  for (const Lane& l : p.sample.lanes) {
    Path path;
    for (const Vec2& w : l.points) path.push_back(in_view(p, view, w));
    g.lanes.push_back(path);
  }
  return g;
}

// M paths of T + 1 points: the current position, then the T predicted ones.
std::vector<Path> sample_paths(const std::vector<float>& flat, int M, int T, Point start) {
  std::vector<Path> out(M);
  for (int m = 0; m < M; ++m) {
    out[m].reserve(T + 1);
    out[m].push_back(start);
    for (int t = 0; t < T; ++t) {
      const size_t i = (static_cast<size_t>(m) * T + t) * 2;
      if (i + 1 < flat.size()) out[m].push_back({flat[i], flat[i + 1]});
    }
  }
  return out;
}

std::vector<Path> final_paths(const Prediction& p, View view, Point start) {
  return sample_paths(view == View::agent ? p.traj_local : p.traj_world, p.options.M, p.config.T_f,
                      start);
}

// The score colours of one prediction on the figure's scale (colour_scale.h).
struct ScoreScale {
  ColourMapping mapping;
  ColourScale scale = ColourScale::rank;
  bool valid = false;
};

ScoreScale score_scale(const Prediction& p, ColourScale scale) {
  ScoreScale s;
  s.scale = scale;
  if (static_cast<int>(p.scores.size()) != p.options.M || p.scores.empty()) return s;
  s.mapping = colour_mapping(p.scores, p.probs, scale);
  s.valid = s.mapping.unit.size() == p.scores.size();
  return s;
}

// Candidates from lowest to highest score, so the best end up on top.
std::vector<int> by_ascending_score(const Prediction& p, const ScoreScale& scale) {
  std::vector<int> order(p.options.M);
  std::iota(order.begin(), order.end(), 0);
  if (scale.valid)
    std::stable_sort(order.begin(), order.end(),
                     [&](int a, int b) { return p.scores[a] < p.scores[b]; });
  return order;
}

Path to_pixels(const Path& world, const Transform& t) {
  Path out;
  out.reserve(world.size());
  for (const Point& w : world) out.push_back(t.to_pixel(w));
  return out;
}

void add_path(DrawList& list, const Path& world, const Transform& t, double width, Color color,
              int clip, std::vector<double> dash = {}) {
  if (world.size() < 2) return;
  Polyline l;
  l.points = to_pixels(world, t);
  l.width = width;
  l.color = color;
  l.dash = std::move(dash);
  l.clip = clip;
  list.add(std::move(l));
}

void draw_context(DrawList& list, int panel, const SceneGeometry& g, const Style& s) {
  const Transform& t = list.panels[panel].transform;
  for (const Path& lane : g.lanes) add_path(list, lane, t, s.lane_width, s.lanes, panel);
  for (const auto& pieces : g.neighbours)
    for (const Path& piece : pieces) add_path(list, piece, t, s.neighbour_width, s.neighbours, panel);
  for (const Point& now : g.neighbour_now)
    list.add(Marker{t.to_pixel(now), MarkerShape::circle, s.marker_size * 0.7, s.neighbours,
                    Color{0, 0, 0, 0}, 0, panel});
}

void draw_agent(DrawList& list, int panel, const SceneGeometry& g, const Style& s) {
  const Transform& t = list.panels[panel].transform;
  add_path(list, g.history, t, s.history_width, s.history, panel);
  for (size_t i = 0; i + 1 < g.history.size(); ++i)
    list.add(Marker{t.to_pixel(g.history[i]), MarkerShape::circle, s.history_width * 1.8, s.history,
                    Color{0, 0, 0, 0}, 0, panel});
  add_path(list, g.truth, t, s.truth_width, s.ground_truth, panel, s.truth_dash);
  if (g.truth.size() > 1)
    list.add(Marker{t.to_pixel(g.truth.back()), MarkerShape::cross, s.marker_size, Color{},
                    s.ground_truth, 1.6, panel});
  list.add(Marker{t.to_pixel(g.target), MarkerShape::circle, s.marker_size, s.target, s.history,
                  1.0, panel});
}

Color score_color(const Prediction& p, const ScoreScale& scale, int j, const Style& s) {
  return scale.valid ? viridis(scale.mapping.unit[j]) : s.samples;
}

void draw_samples(DrawList& list, int panel, const Prediction& p, const std::vector<Path>& paths,
                  const ScoreScale& scale, const Style& s, double width) {
  const Transform& t = list.panels[panel].transform;
  for (int j : by_ascending_score(p, scale))
    add_path(list, paths[j], t, width, score_color(p, scale, j, s), panel);
}

bool draws_omega_circles(const Prediction& p) {
  return p.options.select.selector == SelectorKind::nms &&
         p.options.select.distance == TrajDistance::endpoint;
}

// Final selection: suppressed greyed and linked to their suppressor, kept by score on top.
void draw_selection(DrawList& list, int panel, const Prediction& p, const std::vector<Path>& paths,
                    const ScoreScale& scale, const Style& s, bool show_suppressed) {
  const Transform& t = list.panels[panel].transform;
  const auto& decisions = p.selection.decisions;
  const int M = static_cast<int>(paths.size());
  auto kept = [&](int j) { return j < static_cast<int>(decisions.size()) && decisions[j].kept; };
  if (show_suppressed) {
    for (int j = 0; j < M; ++j)
      if (!kept(j)) add_path(list, paths[j], t, s.suppressed_width, s.suppressed, panel);
    for (int j = 0; j < M; ++j) {
      if (kept(j) || j >= static_cast<int>(decisions.size())) continue;
      const int by = decisions[j].suppressed_by;
      if (by < 0 || by >= M || paths[j].empty() || paths[by].empty()) continue;
      add_path(list, {paths[j].back(), paths[by].back()}, t, 0.7, s.suppression_link, panel);
    }
  }
  std::vector<int> kept_order;
  for (int j : by_ascending_score(p, scale))
    if (kept(j)) kept_order.push_back(j);
  if (show_suppressed && draws_omega_circles(p)) {
    const double r = p.options.select.omega * t.pixels_per_metre;
    for (int j : kept_order)
      list.add(Circle{t.to_pixel(paths[j].back()), r, Color{0, 0, 0, 0}, s.omega_circle,
                      s.omega_width, s.omega_dash, panel});
  }
  for (int j : kept_order) {
    const Color c = scale.valid ? score_color(p, scale, j, s) : s.kept;
    add_path(list, paths[j], t, s.kept_width, c, panel);
    list.add(Marker{t.to_pixel(paths[j].back()), MarkerShape::circle, s.kept_width * 2.2, c,
                    Color{0, 0, 0, 0}, 0, panel});
  }
}

// The world box every cell of one prediction shows: what is known and where samples ended.
void view_box(const Prediction& p, View view, Point& lo, Point& hi) {
  const SceneGeometry g = scene_geometry(p, view);
  lo = {1e300, 1e300};
  hi = {-1e300, -1e300};
  auto grow = [&](const Point& q) {
    if (!std::isfinite(q.x) || !std::isfinite(q.y)) return;
    lo = {std::min(lo.x, q.x), std::min(lo.y, q.y)};
    hi = {std::max(hi.x, q.x), std::max(hi.y, q.y)};
  };
  grow(g.target);
  for (const Point& q : g.history) grow(q);
  for (const Point& q : g.truth) grow(q);
  for (const Path& path : final_paths(p, view, g.target))
    for (const Point& q : path) grow(q);
  const double span = std::max({hi.x - lo.x, hi.y - lo.y, 2.0});
  const double pad = 0.08 * span;
  const double cx = 0.5 * (lo.x + hi.x), cy = 0.5 * (lo.y + hi.y);
  const double half_x = std::max(0.5 * (hi.x - lo.x), 1.0) + pad;
  const double half_y = std::max(0.5 * (hi.y - lo.y), 1.0) + pad;
  lo = {cx - half_x, cy - half_y};
  hi = {cx + half_x, cy + half_y};
}

std::string format(const char* fmt, double a) {
  char buf[64];
  std::snprintf(buf, sizeof buf, fmt, a);
  return buf;
}

std::string subscript(int n) {
  static const char* digits[] = {"₀", "₁", "₂", "₃", "₄", "₅", "₆", "₇", "₈", "₉"};
  std::string s = std::to_string(n), out;
  for (char c : s) out += digits[c - '0'];
  return out;
}

// Legend and colour bar in the right margin, from `top`.
void draw_key(DrawList& list, const Prediction& p, double x, double top, double width,
              bool with_nms, const Style& s, ColourScale colours) {
  const ScoreScale scale = score_scale(p, colours);
  const Rect box = draw_legend(
      list,
      legend_entries(s, with_nms, scale.valid, !p.sample.lanes.empty(), draws_omega_circles(p)),
      {x, top}, s);
  if (!scale.valid) return;
  ColorBar bar;
  const double bar_top = box.y + box.h + 2.2 * s.label_size;
  bar.rect = {x + 4, bar_top, 14, std::min(160.0, std::max(60.0, list.height - bar_top - 20))};
  bar.colors = viridis_ramp(64);
  bar.low = scale.mapping.low;
  bar.high = scale.mapping.high;
  bar.label = colour_scale_label(scale.scale);
  bar.text_size = s.label_size;
  bar.text_color = s.text;
  (void)width;
  list.add(bar);
}

}  // namespace

std::vector<int> step_columns(int trace_steps, int max_columns) {
  std::vector<int> out;
  if (trace_steps <= 0) return out;
  if (max_columns < 2 || trace_steps <= max_columns) {
    for (int s = 0; s < std::min(trace_steps, std::max(max_columns, 1)); ++s) out.push_back(s);
    if (max_columns < 2 && trace_steps > 1) out = {trace_steps - 1};
    return out;
  }
  for (int c = 0; c < max_columns; ++c) {
    const int s = static_cast<int>(std::lround(double(c) * (trace_steps - 1) / (max_columns - 1)));
    if (out.empty() || out.back() != s) out.push_back(s);
  }
  return out;
}

std::vector<float> step_positions(const Prediction& p, int step, bool x0, View view) {
  const auto& steps = p.sampling.steps;
  if (step < 0 || step >= static_cast<int>(steps.size()))
    fail("--step: " + std::to_string(step) + " is not a trace step (the trace has " +
         std::to_string(steps.size()) + ")");
  const TraceStep& st = steps[step];
  // A trace of another sampler may record no x̂₀ for a step: its state is what there is.
  const bool use_x0 = x0 && !st.x0.empty();
  std::vector<float> local =
      model_units_to_local(use_x0 ? st.x0 : st.y, p.options.M, p.config.T_f, p.config.data_scale);
  return view == View::agent ? local : local_to_world(local, p.frame);
}

std::string prediction_caption(const Prediction& p) {
  // An open-form trace may name no scene; its model's name says whose samples these are.
  std::string first = p.sample.scene_name;
  if (first.empty() && p.model_free) first = p.model_name.empty() ? "trace" : p.model_name;
  return (first.empty() ? "" : first + " · ") + "agent " + std::to_string(p.sample.agent_id) +
         " · frame " + std::to_string(p.sample.frame);
}

std::string metrics_caption(const Prediction& p) {
  if (!p.has_truth) return "no ground truth";
  const std::string k = subscript(static_cast<int>(p.selection.kept.size()));
  return "minADE" + k + " " + format("%.2f", p.metrics.min_ade) + " m · minFDE" + k + " " +
         format("%.2f", p.metrics.min_fde) + " m";
}

DrawList steps_figure(const std::vector<const Prediction*>& rows, const FigureOptions& o) {
  if (rows.empty()) fail("steps figure: no prediction given");
  const Style& s = o.style;
  const int trace_steps = static_cast<int>(rows[0]->sampling.steps.size());
  for (const Prediction* p : rows)
    if (static_cast<int>(p->sampling.steps.size()) != trace_steps)
      fail("steps figure: every row needs the same number of trace steps");
  const std::vector<int> columns = step_columns(trace_steps, o.max_step_columns);
  const int C = static_cast<int>(columns.size()) + 2, R = static_cast<int>(rows.size());
  const double margin = 12, gap = 6, header = 2.2 * s.title_size, caption = 1.9 * s.label_size;
  const double key = o.legend ? 180 : 0;
  if (o.lines < 0 || o.lines > C)
    fail("--lines: must be between 1 and the " + std::to_string(C) +
         " columns (or 0 for automatic)");
  // A line holds `per_line` columns; each line is a block of its title header and every row.
  auto width_for = [&](int per_line) {
    return (o.width - 2 * margin - key - (per_line - 1) * gap) / per_line;
  };
  auto height_for = [&](int lines) {
    return (o.height - 2 * margin - lines * header - lines * R * (caption + gap)) / (lines * R);
  };
  int lines = o.lines > 0 ? o.lines : 1;
  if (o.lines == 0 && o.height > 0) {
    // A page wider than one line of cells needs (few rows at 16:9) wraps the columns onto more
    // lines while that makes the square cells larger; ties keep fewer lines.
    double best = std::min(width_for(C), height_for(1));
    for (int n = 2; n <= C; ++n) {
      const int per_line = (C + n - 1) / n;
      if ((C + per_line - 1) / per_line != n) continue;  // same split as fewer lines
      const double side = std::min(width_for(per_line), height_for(n));
      if (side > best + 0.5) {
        best = side;
        lines = n;
      }
    }
  }
  const int per_line = (C + lines - 1) / lines;
  const double cell_w = width_for(per_line);
  if (cell_w < 16) fail("--width: " + format("%.0f", o.width) + " px is too narrow for the grid");
  double cell_h = cell_w, height = o.height, grid_offset = 0;
  if (height > 0) {
    cell_h = height_for(lines);
    if (cell_h < 16) fail("--height: " + format("%.0f", height) + " px is too short for the grid");
    // Cells stay square (tall thin cells show mostly empty metres); the grid is centred
    // vertically in whatever height is left.
    if (cell_h > cell_w) {
      grid_offset = 0.5 * lines * R * (cell_h - cell_w);
      cell_h = cell_w;
    }
  } else {
    height = 2 * margin + lines * (header + R * (caption + cell_h + gap));
    if (o.legend) {  // one short row still needs room for the legend and the colour bar
      const double legend_h = 12 + 1.5 * s.label_size * legend_entries(s, false, true, true).size();
      height = std::max(height, margin + header + caption + legend_h + 2.2 * s.label_size + 80);
    }
  }
  DrawList list;
  list.width = o.width;
  list.height = height;
  list.background = s.background;
  const double block_h = header + R * (caption + cell_h + gap);

  // Another sampler's steps hold its own states (a flow's x_t, a chain's positions), not y_η.
  const char* shown = o.show_x0 ? "x̂₀" : rows[0]->model_free ? "the recorded states" : "y_η";
  for (int c = 0; c < C; ++c) {
    std::string title;
    if (c < C - 2) {
      const int eta_prime = trace_steps - columns[c];
      const Prediction& first = *rows[0];
      const std::string& label = first.sampling.steps[columns[c]].label;
      title = first.model_free ? (label.empty() ? "step " + std::to_string(columns[c]) : label)
                               : "η′ = " + std::to_string(eta_prime);
    } else {
      title = c == C - 2 ? "scored" : "selected";
    }
    const Point at{margin + (c % per_line) * (cell_w + gap) + 0.5 * cell_w,
                   grid_offset + margin + (c / per_line) * block_h + 0.5 * header};
    list.add(Text{title, at, s.title_size, Anchor::center, s.text, -1});
  }
  for (int line = 0; line < lines; ++line)
    for (int r = 0; r < R; ++r) {
      const Prediction& p = *rows[r];
      const double top =
          grid_offset + margin + line * block_h + header + r * (caption + cell_h + gap);
      list.add(Text{prediction_caption(p) + "   " + metrics_caption(p),
                    {margin, top + 0.5 * caption}, s.label_size, Anchor::left, s.text, -1});
      Point lo, hi;
      view_box(p, o.view, lo, hi);
      const SceneGeometry g = scene_geometry(p, o.view);
      const ScoreScale scale = score_scale(p, o.colour_scale);
      for (int c = line * per_line; c < std::min(C, (line + 1) * per_line); ++c) {
        Panel panel;
        panel.viewport = {margin + (c % per_line) * (cell_w + gap), top + caption, cell_w, cell_h};
        panel.transform = Transform::fit(lo, hi, panel.viewport);
        panel.axes.tick_step = nice_tick_step(std::max(hi.x - lo.x, hi.y - lo.y), 3);
        const int id = list.add_panel(panel);
        draw_panel_background(list, id, s.panel_background, s.grid);
        draw_context(list, id, g, s);
        if (c < C - 2) {
          const std::vector<float> pos = step_positions(p, columns[c], o.show_x0, o.view);
          draw_samples(list, id, p, sample_paths(pos, p.options.M, p.config.T_f, g.target), scale,
                       s, s.sample_width);
        } else if (c == C - 2) {
          draw_samples(list, id, p, final_paths(p, o.view, g.target), scale, s, s.sample_width);
        } else {
          draw_selection(list, id, p, final_paths(p, o.view, g.target), scale, s, false);
        }
        draw_agent(list, id, g, s);
        draw_panel_frame(list, id, s.frame, s.text, s.label_size * 0.85, false);
      }
    }
  if (o.legend) {
    const double x = o.width - key + 8;
    list.add(Text{std::string("steps show ") + shown, {x, margin + 0.5 * header}, s.label_size,
                  Anchor::left, s.text, -1});
    list.add(Text{"grid " + format("%g", list.panels.empty() ? 1.0 : list.panels[0].axes.tick_step) +
                      " m",
                  {x, margin + 0.5 * header + 1.5 * s.label_size}, s.label_size, Anchor::left,
                  s.text, -1});
    draw_key(list, *rows[0], x, margin + header + caption, key - 16, false, s, o.colour_scale);
  }
  return list;
}

DrawList panel_figure(const Prediction& p, const FigureOptions& o) {
  const Style& s = o.style;
  const double margin = 12, title_h = 2.6 * s.title_size, left = 44, bottom = 40;
  const double key = o.legend ? 190 : margin;
  DrawList list;
  list.width = o.width;
  list.height = o.height > 0 ? o.height : std::round(o.width * 0.75);
  list.background = s.background;
  Panel panel;
  panel.viewport = {left, margin + title_h, o.width - left - key, list.height - margin - title_h - bottom};
  if (panel.viewport.w < 32 || panel.viewport.h < 32)
    fail("--width/--height: " + format("%.0f", o.width) + "×" + format("%.0f", list.height) +
         " px leaves no room for the panel");
  Point lo, hi;
  view_box(p, o.view, lo, hi);
  panel.transform = Transform::fit(lo, hi, panel.viewport);
  const Point vis_lo = panel.transform.to_world({panel.viewport.x, panel.viewport.y + panel.viewport.h});
  const Point vis_hi = panel.transform.to_world({panel.viewport.x + panel.viewport.w, panel.viewport.y});
  panel.axes.tick_step = nice_tick_step(std::max(vis_hi.x - vis_lo.x, vis_hi.y - vis_lo.y), 6);
  if (o.view == View::agent) {
    panel.axes.x_label = "x along heading (m)";
    panel.axes.y_label = "y (m)";
  }
  const int trace_steps = static_cast<int>(p.sampling.steps.size());
  std::string what;
  if (o.step >= 0) {
    if (o.step >= trace_steps) step_positions(p, o.step, o.show_x0, o.view);  // throws the message
    const TraceStep& st = p.sampling.steps[o.step];
    if (p.model_free)
      what = (st.label.empty() ? "step " + std::to_string(o.step) : st.label) + "  " +
             (o.show_x0 ? "x̂₀" : "state");
    else
      what = "step η′ = " + std::to_string(trace_steps - o.step) + " (η = " +
             std::to_string(st.eta) + ")  " + (o.show_x0 ? "x̂₀" : "y_η");
  } else {
    const SelectOptions& so = p.options.select;
    what = "selected K = " + std::to_string(p.selection.kept.size()) + " of M = " +
           std::to_string(p.options.M) + " by " + selector_name(so.selector);
    if (so.selector == SelectorKind::nms) what += " (ω = " + format("%g", so.omega) + " m)";
    if (so.selector == SelectorKind::kmedoids)
      what += so.medoid_temperature == 0 ? std::string(" (uniform)")
                                         : " (T = " + format("%g", so.medoid_temperature) + ")";
  }
  // A narrow page cannot hold the whole title centred over the panel clear of the y-axis label:
  // the scene and agent then move up to the metrics line, on the left.
  panel.title = prediction_caption(p) + " — " + what;
  const bool split_title =
      default_font().text_width(panel.title, 1.15 * s.label_size) > panel.viewport.w - 2 * left;
  if (split_title) panel.title = what;
  const int id = list.add_panel(panel);
  draw_panel_background(list, id, s.panel_background, s.grid);
  const SceneGeometry g = scene_geometry(p, o.view);
  const ScoreScale scale = score_scale(p, o.colour_scale);
  draw_context(list, id, g, s);
  if (o.step >= 0) {
    const std::vector<float> pos = step_positions(p, o.step, o.show_x0, o.view);
    draw_samples(list, id, p, sample_paths(pos, p.options.M, p.config.T_f, g.target), scale, s,
                 s.sample_width);
  } else {
    draw_selection(list, id, p, final_paths(p, o.view, g.target), scale, s, true);
  }
  draw_agent(list, id, g, s);
  draw_panel_frame(list, id, s.frame, s.text, s.label_size, true);
  const Rect& v = panel.viewport;
  list.add(Text{metrics_caption(p), {v.x + v.w, margin + 0.2 * s.title_size}, s.label_size,
                Anchor::top_right, s.text, -1});
  if (split_title)
    list.add(Text{prediction_caption(p), {v.x, margin + 0.2 * s.title_size}, s.label_size,
                  Anchor::top_left, s.text, -1});
  list.add(Text{panel.axes.x_label, {v.x + 0.5 * v.w, v.y + v.h + 1.7 * s.label_size},
                s.label_size, Anchor::top, s.text, -1});
  list.add(Text{panel.axes.y_label, {v.x - 6, v.y - 4}, s.label_size, Anchor::bottom_left, s.text,
                -1});
  if (o.legend) draw_key(list, p, o.width - key + 12, v.y, key - 24, o.step < 0, s, o.colour_scale);
  return list;
}

std::vector<DrawList> video_frames(const Prediction& p, const FigureOptions& options) {
  FigureOptions o = options;
  std::vector<DrawList> frames;
  const int trace_steps = static_cast<int>(p.sampling.steps.size());
  for (int step = 0; step < trace_steps; ++step) {
    o.step = step;
    frames.push_back(panel_figure(p, o));
  }
  o.step = -1;
  frames.push_back(panel_figure(p, o));
  return frames;
}

}  // namespace dice::render
