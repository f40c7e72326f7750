// The scene view: a render::DrawList of the current prediction (layers, camera, colour bar),
// drawn by render::GlRenderer under the UI; pan with the left or middle mouse button, zoom with
// the wheel round the cursor, hover a trajectory for its numbers, click a neighbour to make it
// the target.
#include <imgui.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <numeric>
#include <variant>

#include "app/view/view.h"
#include "render/density.h"
#include "render/font.h"
#include "render/style.h"

namespace dice::view {
namespace {

using render::Color;
using render::Point;
using Path = std::vector<Point>;

Point to_point(const Vec2& v) { return {v.x(), v.y()}; }

// Density contours: orange, a hue viridis never reaches (its dark end is the blue of low-ranked
// samples, which the earlier dark-blue contours disappeared into), nor the grey or the tan.
const Color kDensityColour = render::rgb_hex(0xE69F00);
// Attention lines: magenta, a hue neither viridis, the truth (orange) nor the history uses.
const Color kAttentionColour = render::rgb_hex(0xC2185B);

struct Scene2D {  // what the prediction shows besides the samples, in the camera's frame
  Point target;
  Path history, truth;
  std::vector<std::vector<Path>> neighbour_pieces;
  std::vector<std::pair<int64_t, Point>> neighbour_now;
  std::vector<Path> lanes;
};

Scene2D scene_in_frame(const Prediction& p, render::View frame) {
  auto in = [&](const Vec2& w) {
    return to_point(frame == render::View::agent ? p.frame.to_local(w) : w);
  };
  Scene2D g;
  g.target = in(p.frame.origin);
  for (const Vec2& w : p.sample.history) g.history.push_back(in(w));
  if (p.has_truth) {
    g.truth.push_back(g.target);
    const std::vector<float>& t = frame == render::View::agent ? p.truth_local : p.truth_world;
    for (size_t i = 0; i + 1 < t.size(); i += 2) g.truth.push_back({t[i], t[i + 1]});
  }
  for (const Neighbour& n : p.sample.neighbours) {
    std::vector<Path> pieces(1);
    for (size_t k = 0; k < n.history.size(); ++k) {
      if (k < n.valid.size() && n.valid[k])
        pieces.back().push_back(in(n.history[k]));
      else if (!pieces.back().empty())
        pieces.emplace_back();
    }
    g.neighbour_pieces.push_back(pieces);
    if (!n.history.empty() && !n.valid.empty() && n.valid.back())
      g.neighbour_now.push_back({n.id, in(n.history.back())});
  }
  for (const Lane& l : p.sample.lanes) {
    Path path;
    for (const Vec2& w : l.points) path.push_back(in(w));
    g.lanes.push_back(path);
  }
  return g;
}

std::vector<Path> paths_of(const std::vector<float>& flat, int M, int T, Point start) {
  std::vector<Path> out(M);
  for (int m = 0; m < M; ++m) {
    out[m].push_back(start);
    for (int t = 0; t < T; ++t) {
      const size_t i = (static_cast<size_t>(m) * T + t) * 2;
      if (i + 1 < flat.size()) out[m].push_back({flat[i], flat[i + 1]});
    }
  }
  return out;
}

// The top of viridis is a light yellow that vanishes on the light panel: the canvas uses the
// ramp up to here, so the best-scored lines stay the most saturated, not the faintest.
constexpr double kViridisTop = 0.85;

ColourMapping score_colours(const Prediction& p, const ViewState& s) {
  if (p.scores.empty() || static_cast<int>(p.scores.size()) != p.options.M) return {};
  return colour_mapping(p.scores, p.probs, parse_colour_scale(s.colour_scale));
}

// The density of the shown step's points, recomputed only when they change (a frame redraws
// the canvas at every mouse move; the estimate costs a few milliseconds).
const render::DensityMap& cached_density(const std::vector<Point>& points) {
  static std::vector<Point> last_points;
  static render::DensityMap last;
  static bool valid = false;
  const bool same = valid && points.size() == last_points.size() &&
                    std::equal(points.begin(), points.end(), last_points.begin(),
                               [](const Point& a, const Point& b) { return a.x == b.x && a.y == b.y; });
  if (!same) {
    last = render::density_contours(points, {0.25, 0.5, 0.75});
    last_points = points;
    valid = true;
  }
  return last;
}

// The box that holds what is known and where the final samples end, padded.
void fit_box(const Scene2D& g, const std::vector<Path>& finals, Point& lo, Point& hi) {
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
  for (const Path& path : finals)
    for (const Point& q : path) grow(q);
  const double pad = 0.08 * std::max({hi.x - lo.x, hi.y - lo.y, 2.0});
  lo = {lo.x - pad, lo.y - pad};
  hi = {hi.x + pad, hi.y + pad};
}

class Painter {
 public:
  Painter(render::DrawList& list, int panel) : list_(list), panel_(panel) {}
  const render::Transform& t() const { return list_.panels[panel_].transform; }
  Path pixels(const Path& world) const {
    Path out;
    out.reserve(world.size());
    for (const Point& w : world) out.push_back(t().to_pixel(w));
    return out;
  }
  void path(const Path& world, double width, Color colour, std::vector<double> dash = {}) {
    if (world.size() < 2) return;
    render::Polyline l;
    l.points = pixels(world);
    l.width = width;
    l.color = colour;
    l.dash = std::move(dash);
    l.clip = panel_;
    list_.add(std::move(l));
  }
  void disc(const Point& world, double size, Color fill, Color stroke = {0, 0, 0, 0},
            double stroke_width = 0) {
    list_.add(render::Marker{t().to_pixel(world), render::MarkerShape::circle, size, fill, stroke,
                             stroke_width, panel_});
  }

 private:
  render::DrawList& list_;
  int panel_;
};

}  // namespace

CanvasDrawing build_canvas(const Prediction& p, const ViewState& s, const render::Rect& area,
                           double page_w, double page_h, int replay, int hover,
                           const std::string& label, const AttentionOverlay& attention) {
  const render::Style& st = render::default_style();
  const render::View frame = render::parse_view(s.camera.frame);
  CanvasDrawing out;
  render::DrawList& list = out.list;
  list.width = page_w;
  list.height = page_h;
  list.background = st.background;
  list.add(render::FilledRect{area, st.background, {0, 0, 0, 0}, 0, -1});

  const Scene2D g = scene_in_frame(p, frame);
  const int M = p.options.M, T = p.config.T_f;
  const std::vector<Path> finals =
      paths_of(frame == render::View::agent ? p.traj_local : p.traj_world, M, T, g.target);
  const ColourMapping colours = score_colours(p, s);
  const bool by_score = s.colour_by_score && !colours.unit.empty();
  const bool bar = s.layers.colour_bar && by_score;

  const double left = 46, bottom = 34, top = 30, right = bar ? 78 : 12;
  render::Panel panel;
  panel.viewport = {area.x + left, area.y + top, std::max(16.0, area.w - left - right),
                    std::max(16.0, area.h - top - bottom)};
  const render::Rect& v = panel.viewport;
  Point lo, hi;
  fit_box(g, finals, lo, hi);
  const render::Transform fitted = render::Transform::fit(lo, hi, v);
  out.fitted_pixels_per_metre = fitted.pixels_per_metre;
  out.fitted_centre = fitted.to_world({v.x + 0.5 * v.w, v.y + 0.5 * v.h});
  if (s.camera.fit) {
    panel.transform = fitted;
  } else {
    const double ppm = s.camera.pixels_per_metre;
    panel.transform.pixels_per_metre = ppm;
    panel.transform.origin_x = v.x + 0.5 * v.w - ppm * s.camera.centre_x;
    panel.transform.origin_y = v.y + 0.5 * v.h + ppm * s.camera.centre_y;
  }
  const Point vis_lo = panel.transform.to_world({v.x, v.y + v.h});
  const Point vis_hi = panel.transform.to_world({v.x + v.w, v.y});
  panel.axes.tick_step =
      render::nice_tick_step(std::max(vis_hi.x - vis_lo.x, vis_hi.y - vis_lo.y), 7);
  if (frame == render::View::agent) panel.axes.x_label = "x along heading (m)";

  const int S = static_cast<int>(p.sampling.steps.size());
  const int position = s.position < 0 ? S + 1 : std::min(s.position, S + 1);
  panel.title = (label.empty() ? render::prediction_caption(p) : label) + " — " +
                position_name(p, position);
  if (position < S) panel.title += s.x0 ? "  x̂₀" : p.model_free ? "  state" : "  y_η";
  if (position == S + 1 && replay >= 0)
    panel.title += "  NMS replay " + std::to_string(replay) + "/" + std::to_string(M);
  // A narrow canvas keeps the part that changes with the timeline (the menu bar has the rest),
  // and of a compare label as many of its leading parts as fit (side, selection, minFDE first).
  if (render::default_font().text_width(panel.title, st.title_size) > v.w) {
    std::string suffix = " — " + position_name(p, position);
    if (position < S) suffix += s.x0 ? "  x̂₀" : p.model_free ? "  state" : "  y_η";
    std::string kept = label;
    for (;;) {
      panel.title = kept + suffix;
      const size_t cut = kept.rfind(" · ");
      if (kept.empty() || cut == std::string::npos ||
          render::default_font().text_width(panel.title, st.title_size) <= v.w)
        break;
      kept = kept.substr(0, cut);
    }
    if (label.empty()) panel.title = suffix.substr(std::string(" — ").size());
  }
  const int id = list.add_panel(panel);
  out.transform = panel.transform;
  out.viewport = v;
  Painter paint(list, id);
  render::draw_panel_background(list, id, st.panel_background, st.grid);

  if (s.layers.lanes)
    for (const Path& lane : g.lanes) paint.path(lane, st.lane_width, st.lanes);
  if (s.layers.neighbours) {
    for (const auto& pieces : g.neighbour_pieces)
      for (const Path& piece : pieces) paint.path(piece, st.neighbour_width, st.neighbours);
    for (const auto& [nid, now] : g.neighbour_now) {
      paint.disc(now, st.marker_size * 0.9, st.neighbours);
      out.neighbours.push_back({nid, paint.t().to_pixel(now)});
    }
  }

  auto colour_of = [&](int j) {
    return by_score ? render::viridis(kViridisTop * colours.unit[j]) : st.samples;
  };
  // Lowest score first, so the best are drawn on top.
  std::vector<int> order(M);
  std::iota(order.begin(), order.end(), 0);
  if (static_cast<int>(p.scores.size()) == M)
    std::stable_sort(order.begin(), order.end(),
                     [&](int a, int b) { return p.scores[a] < p.scores[b]; });

  std::vector<Path> shown;  // the trajectories the mouse can hit at this position
  const auto& decisions = p.selection.decisions;
  auto decided = [&](int j) {
    return replay < 0 || (j < static_cast<int>(decisions.size()) && decisions[j].rank < replay);
  };
  auto is_kept = [&](int j) { return j < static_cast<int>(decisions.size()) && decisions[j].kept; };
  if (position < S) {
    shown = paths_of(render::step_positions(p, position, s.x0, frame), M, T, g.target);
    if (s.ghost && position > 0) {
      const std::vector<Path> before =
          paths_of(render::step_positions(p, position - 1, s.x0, frame), M, T, g.target);
      for (const Path& q : before) paint.path(q, 0.8, render::rgb_hex(0x9A9A9A, 0.25f));
    }
    if (s.layers.samples)
      for (int j : order) paint.path(shown[j], st.sample_width, colour_of(j));
  } else if (position == S) {
    shown = finals;
    if (s.layers.samples)
      for (int j : order) paint.path(shown[j], st.sample_width, colour_of(j));
  } else {
    shown = finals;
    if (s.layers.suppressed) {
      for (int j = 0; j < M; ++j) {
        if (is_kept(j) && decided(j)) continue;
        const Color c = decided(j) ? st.suppressed : render::rgb_hex(0x9A9A9A, 0.15f);
        paint.path(shown[j], st.suppressed_width, c);
      }
      for (int j = 0; j < M && j < static_cast<int>(decisions.size()); ++j) {
        const int by = decisions[j].suppressed_by;
        if (is_kept(j) || !decided(j) || by < 0 || by >= M) continue;
        paint.path({shown[j].back(), shown[by].back()}, 0.7, st.suppression_link);
      }
    }
    const bool circles = p.options.select.selector == SelectorKind::nms &&
                         p.options.select.distance == TrajDistance::endpoint;
    if (s.layers.omega && circles) {
      const double r = p.options.select.omega * paint.t().pixels_per_metre;
      for (int j : order)
        if (is_kept(j) && decided(j))
          list.add(render::Circle{paint.t().to_pixel(shown[j].back()),
                                  r,
                                  {0, 0, 0, 0},
                                  st.omega_circle,
                                  st.omega_width,
                                  st.omega_dash,
                                  id});
    }
    if (s.layers.kept) {
      for (int j : order) {
        if (!is_kept(j) || !decided(j)) continue;
        const Color c = by_score ? colour_of(j) : st.kept;
        paint.path(shown[j], st.kept_width, c);
        paint.disc(shown[j].back(), st.kept_width * 2.2, c);
      }
    }
    if (replay >= 0 && replay < M) {
      // The candidate NMS looks at next: thick, orange.
      for (int j = 0; j < static_cast<int>(decisions.size()); ++j)
        if (decisions[j].rank == replay) paint.path(shown[j], 3.0, st.target);
    }
  }

  // Density of the shown points: the highest-density regions holding 25, 50 and 75 %.
  double density_bandwidth = 0;
  if (s.layers.density && M >= 2) {
    std::vector<Point> points;
    for (const Path& path : shown) {
      if (s.density_of == "samples") {
        for (size_t t = 1; t < path.size(); ++t) points.push_back(path[t]);
      } else if (!path.empty()) {
        points.push_back(path.back());
      }
    }
    const render::DensityMap& map = cached_density(points);
    density_bandwidth = map.bandwidth;
    for (size_t k = 0; k < map.levels.size(); ++k) {
      const double width = 1.0 + 0.5 * (map.levels.size() - 1 - k);  // innermost thickest
      for (const Path& line : map.levels[k].lines)
        paint.path(line, width, kDensityColour.with_alpha(static_cast<float>(0.95 - 0.2 * k)));
    }
  }

  // One sample across the steps: its endpoint at every step up to this one.
  if (s.follow >= 0 && s.follow < M && S > 0) {
    Path trail;
    const int last = std::min(position, S - 1);
    for (int k = 0; k <= last; ++k) {
      const std::vector<float> pos = render::step_positions(p, k, s.x0, frame);
      const size_t e = (static_cast<size_t>(s.follow) * T + (T - 1)) * 2;
      trail.push_back({pos[e], pos[e + 1]});
    }
    if (position >= S) trail.push_back(finals[s.follow].back());
    paint.path(trail, 1.2, st.text, {4, 3});
    for (const Point& q : trail) paint.disc(q, 4, st.text);
    paint.path(shown[s.follow], 3.2, render::rgb_hex(0x000000));
    paint.path(shown[s.follow], 2.0, colour_of(s.follow));
  }

  if (s.layers.truth && g.truth.size() > 1) {
    paint.path(g.truth, st.truth_width, st.ground_truth, st.truth_dash);
    list.add(render::Marker{paint.t().to_pixel(g.truth.back()),
                            render::MarkerShape::cross,
                            st.marker_size,
                            {},
                            st.ground_truth,
                            1.6,
                            id});
  }
  if (s.layers.history) {
    paint.path(g.history, st.history_width, st.history);
    for (size_t i = 0; i + 1 < g.history.size(); ++i)
      paint.disc(g.history[i], st.history_width * 1.8, st.history);
  }
  paint.disc(g.target, st.marker_size, st.target, st.history, 1.0);

  // The picked candidate's attention: a line from its endpoint to each candidate it attends to,
  // width and opacity by weight relative to the strongest, and a ring on each key.
  const bool show_attention = attention.from >= 0 && attention.from < M &&
                              static_cast<int>(attention.weights.size()) == M && position >= S;
  if (show_attention) {
    // The strongest keys only: a near-uniform query (the paper's scorer at init) would
    // otherwise draw M lines of one width. Width and opacity relative to the strongest.
    std::vector<int> keys(M);
    std::iota(keys.begin(), keys.end(), 0);
    std::stable_sort(keys.begin(), keys.end(), [&](int a, int b) {
      return attention.weights[a] > attention.weights[b];
    });
    keys.resize(std::min(M, kAttentionKeysShown));
    const float top = attention.weights[keys.front()];
    const Point from = shown[attention.from].back();
    for (auto it = keys.rbegin(); it != keys.rend(); ++it) {  // strongest drawn last, on top
      const int j = *it;
      const double w = top > 0 ? attention.weights[j] / top : 0;
      const Point to = shown[j].back();
      const Color c = kAttentionColour.with_alpha(static_cast<float>(0.3 + 0.65 * w));
      if (j != attention.from) paint.path({from, to}, 0.6 + 2.6 * w, c);
      paint.disc(to, 3 + 7 * w, {0, 0, 0, 0}, c, 1.4);
    }
  }

  // Picked and hovered trajectories go on top with a dark outline so they read on any colour.
  for (int j : {s.highlight, hover}) {
    if (j < 0 || j >= M) continue;
    paint.path(shown[j], 4.0, render::rgb_hex(0x000000, 0.85f));
    paint.path(shown[j], 2.4, colour_of(j).with_alpha(1.f));
  }

  render::draw_panel_frame(list, id, st.frame, st.text, st.label_size, true);
  list.add(render::Text{panel.axes.x_label,
                        {v.x + 0.5 * v.w, v.y + v.h + 1.6 * st.label_size},
                        st.label_size,
                        render::Anchor::top,
                        st.text,
                        -1});
  list.add(render::Text{panel.axes.y_label,
                        {v.x - 6, v.y - 3},
                        st.label_size,
                        render::Anchor::bottom_right,
                        st.text,
                        -1});
  if (bar) {
    render::ColorBar cb;
    cb.rect = {v.x + v.w + 14, v.y + 18, 14, std::min(260.0, std::max(60.0, v.h - 40))};
    for (int i = 0; i < 64; ++i) cb.colors.push_back(render::viridis(kViridisTop * i / 63.0));
    cb.low = colours.low;
    cb.high = colours.high;
    cb.label = colour_scale_label(parse_colour_scale(s.colour_scale));
    cb.text_size = st.label_size;
    cb.text_color = st.text;
    list.add(cb);
  }

  if (s.layers.legend) {
    std::vector<render::LegendEntry> entries = render::legend_entries(
        st, position == S + 1, by_score, s.layers.lanes && !p.sample.lanes.empty(),
        s.layers.omega && p.options.select.selector == SelectorKind::nms &&
            p.options.select.distance == TrajDistance::endpoint);
    if (by_score)  // the legend's sample swatch in the canvas's ramp
      for (render::LegendEntry& e : entries)
        if (e.label.find("by score") != std::string::npos)
          e.color = render::viridis(kViridisTop * (position == S + 1 ? 0.9 : 0.6));
    if (density_bandwidth > 0) {
      char label[96];
      std::snprintf(label, sizeof label, "density 25/50/75 %% (h %.2f m)", density_bandwidth);
      entries.push_back({render::LegendEntry::Kind::line, kDensityColour, label});
    }
    if (show_attention) {
      const std::string head =
          attention.head < 0 ? "mean of heads" : "head " + std::to_string(attention.head);
      entries.push_back({render::LegendEntry::Kind::ring, kAttentionColour,
                         "attention of " + std::to_string(attention.from) + ": top 8 (" + head + ")"});
    }
    // A small canvas gets a smaller legend: at 900 × 650 the full one covered most of the
    // plot. Its text shrinks until the box fits in 40 % of the height and 45 % of the width;
    // below 7 px it is not drawn (the layer stays on, for a larger window).
    render::Style legend_style = st;
    const auto box_size = [&](double size) {
      double text_w = 0;
      for (const render::LegendEntry& e : entries)
        text_w = std::max(text_w, render::default_font().text_width(e.label, size));
      return std::make_pair(18 + 22 + text_w, 12 + 1.5 * size * entries.size());
    };
    for (;;) {
      const auto [w, h] = box_size(legend_style.label_size);
      if ((w <= 0.45 * v.w && h <= 0.4 * v.h) || legend_style.label_size < 7) break;
      legend_style.label_size *= 0.9;
      legend_style.marker_size *= 0.9;
    }
    if (legend_style.label_size >= 7)
      render::draw_legend(list, entries, {v.x + 8, v.y + 8}, legend_style, id);
  }

  for (int j = 0; j < M; ++j) out.hits.push_back({j, paint.pixels(shown[j])});
  out.history_pixels = paint.pixels(g.history);
  return out;
}

void append_draw_list(render::DrawList& into, const render::DrawList& from) {
  const int offset = static_cast<int>(into.panels.size());
  for (const render::Panel& panel : from.panels) into.panels.push_back(panel);
  for (render::Item item : from.items) {
    std::visit([&](auto& i) { i.clip = i.clip < 0 ? -1 : i.clip + offset; }, item);
    into.items.push_back(std::move(item));
  }
}

namespace {

// "A · nms (ω = 1 m) · minFDE 0.52 m · tiny-eth · DDIM 10 · M 100 · K 20 · seed 0": what may
// differ between the two sides, and what it gave (the same samples under two selections compare
// by their minFDE), the selection and its result first so a narrow title keeps them.
std::string compare_label(const char* side, const std::string& model_path, const Prediction& p) {
  const PredictOptions& o = p.options;
  char knobs[200];
  std::string result;
  if (p.has_truth) {
    char text[48];
    std::snprintf(text, sizeof text, " · minFDE %.2f m", p.metrics.min_fde);
    result = text;
  }
  const std::string selection = selection_label(o.select);
  if (p.model_free)  // another sampler's recorded samples: no dice sampler, steps or seed
    return std::string(side) + " · " + selection + result + " · " +
           (p.model_name.empty() ? "trace" : p.model_name) + " · M " + std::to_string(o.M) +
           " · K " + std::to_string(o.select.K);
  const char* sampler = o.sampler == SamplerKind::ddim ? "DDIM" : "DDPM";
  std::snprintf(knobs, sizeof knobs, "%s %d · M %d · K %d · seed %llu", sampler, o.steps, o.M,
                o.select.K, static_cast<unsigned long long>(o.seed));
  const std::string stem = std::filesystem::path(model_path).stem().string();
  return std::string(side) + " · " + selection + result + " · " + stem + " · " + knobs;
}

}  // namespace

CanvasDrawing View::compose_canvases(const render::Rect& area, double page_w, double page_h,
                                     int hover_a, int hover_b, CanvasDrawing* b) const {
  const int replay = state_.panels.scorer ? replay_ : -1;
  if (!comparing() || !b)
    return build_canvas(*prediction_, state_, area, page_w, page_h, replay, hover_a, "",
                        attention_overlay_);
  const double half = std::floor(area.w / 2);
  const render::Rect left{area.x, area.y, half, area.h};
  const render::Rect right{area.x + half, area.y, area.w - half, area.h};
  ViewState sa = state_, sb = state_;
  sb.position = compare_position();
  sb.follow = sb.highlight = -1;  // sample ids of A mean nothing in B
  const std::string label_a = compare_label("A", source_.model_path, *prediction_);
  const std::string label_b = compare_label(
      "B", state_.compare.model.empty() ? source_.model_path : state_.compare.model, *prediction_b_);
  double centre_x = state_.camera.centre_x, centre_y = state_.camera.centre_y;
  double ppm = state_.camera.pixels_per_metre;
  if (state_.camera.fit) {
    // One camera for both: the fit of the union of what each side's own fit shows.
    const CanvasDrawing fa = build_canvas(*prediction_, sa, left, page_w, page_h, -1, -1, label_a);
    const CanvasDrawing fb = build_canvas(*prediction_b_, sb, right, page_w, page_h, -1, -1, label_b);
    render::Point lo{1e300, 1e300}, hi{-1e300, -1e300};
    for (const CanvasDrawing* d : {&fa, &fb}) {
      const render::Rect& v = d->viewport;
      for (const render::Point& corner : {d->transform.to_world({v.x, v.y + v.h}),
                                          d->transform.to_world({v.x + v.w, v.y})}) {
        lo = {std::min(lo.x, corner.x), std::min(lo.y, corner.y)};
        hi = {std::max(hi.x, corner.x), std::max(hi.y, corner.y)};
      }
    }
    const render::Transform joint = render::Transform::fit(lo, hi, fa.viewport);
    ppm = joint.pixels_per_metre;
    const render::Rect& v = fa.viewport;
    const render::Point c = joint.to_world({v.x + 0.5 * v.w, v.y + 0.5 * v.h});
    centre_x = c.x;
    centre_y = c.y;
  }
  for (ViewState* s : {&sa, &sb}) {
    s->camera.fit = false;
    s->camera.centre_x = centre_x;
    s->camera.centre_y = centre_y;
    s->camera.pixels_per_metre = ppm;
  }
  CanvasDrawing a =
      build_canvas(*prediction_, sa, left, page_w, page_h, replay, hover_a, label_a, attention_overlay_);
  *b = build_canvas(*prediction_b_, sb, right, page_w, page_h, -1, hover_b, label_b);
  a.fitted_centre = b->fitted_centre = {centre_x, centre_y};
  a.fitted_pixels_per_metre = b->fitted_pixels_per_metre = ppm;
  append_draw_list(a.list, b->list);
  return a;
}

namespace {

double distance_to_path(const Point& q, const Path& path) {
  double best = 1e300;
  for (size_t i = 0; i + 1 < path.size(); ++i) {
    const Point& a = path[i];
    const Point& b = path[i + 1];
    const double dx = b.x - a.x, dy = b.y - a.y;
    const double len2 = dx * dx + dy * dy;
    double t = len2 > 0 ? ((q.x - a.x) * dx + (q.y - a.y) * dy) / len2 : 0;
    t = std::clamp(t, 0.0, 1.0);
    const double ex = a.x + t * dx - q.x, ey = a.y + t * dy - q.y;
    best = std::min(best, ex * ex + ey * ey);
  }
  return std::sqrt(best);
}

}  // namespace

void View::canvas_tooltip(const Prediction& p, int j) {
  ImGui::Text("sample %d", j);
  if (j < static_cast<int>(p.scores.size()))
    ImGui::Text("score Ŝ %.4f   p %.4f", p.scores[j],
                j < static_cast<int>(p.probs.size()) ? p.probs[j] : 0.f);
  if (j < static_cast<int>(p.selection.decisions.size())) {
    const Decision& d = p.selection.decisions[j];
    ImGui::Text("rank %d of %d", d.rank, p.options.M);
    if (d.kept && d.filled)
      ImGui::Text("kept #%d by the fill rule", d.kept_order + 1);
    else if (d.kept)
      ImGui::Text("kept #%d", d.kept_order + 1);
    else if (d.suppressed_by >= 0 && p.options.select.selector == SelectorKind::kmedoids)
      ImGui::Text("its medoid is %d, at %.2f m", d.suppressed_by, d.distance);
    else if (d.suppressed_by >= 0 && p.options.select.selector == SelectorKind::clustering)
      ImGui::Text("covered by %d at %.2f m", d.suppressed_by, d.distance);
    else if (d.suppressed_by >= 0)
      ImGui::Text("suppressed by %d at %.2f m", d.suppressed_by, d.distance);
    else
      ImGui::TextUnformatted("not kept (K were kept before its turn)");
  }
  if (p.has_truth && j < static_cast<int>(p.metrics.psi_all.size())) {
    ImGui::Text("ψ %.3f   ADE %.3f m   FDE %.3f m", p.metrics.psi_all[j], p.metrics.ade_all[j],
                p.metrics.fde_all[j]);
    if (j == p.metrics.oracle_index) ImGui::TextUnformatted("the oracle (best ψ of all M)");
  } else {
    ImGui::TextDisabled("no ground truth: no ψ, ADE, FDE");
  }
}

void View::canvas_panel(const render::Rect& area) {
  ImGui::SetNextWindowPos(ImVec2(static_cast<float>(area.x), static_cast<float>(area.y)),
                          ImGuiCond_Always);
  ImGui::SetNextWindowSize(ImVec2(static_cast<float>(area.w), static_cast<float>(area.h)),
                           ImGuiCond_Always);
  ImGui::PushStyleVar(ImGuiStyleVar_WindowPadding, ImVec2(0, 0));
  ImGui::Begin("##canvas", nullptr,
               ImGuiWindowFlags_NoDecoration | ImGuiWindowFlags_NoBackground |
                   ImGuiWindowFlags_NoSavedSettings | ImGuiWindowFlags_NoBringToFrontOnFocus |
                   ImGuiWindowFlags_NoMove | ImGuiWindowFlags_NoScrollWithMouse);
  ImGui::PopStyleVar();
  canvas_ready_ = false;
  canvas_area_ = area;
  if (!prediction_) {
    const char* what = !model_         ? "Open a model and a scene (left panel)."
                       : !have_sample_ ? "Open a scene or a dataset split (left panel)."
                                       : "Predicting…";
    ImGui::SetCursorPos(ImVec2(20, 20));
    ImGui::TextUnformatted(what);
    ImGui::End();
    return;
  }
  const ImGuiIO& io = ImGui::GetIO();
  try {
    canvas_b_ = CanvasDrawing{};
    attention_overlay_ = attention_overlay();
    canvas_ = compose_canvases(area, io.DisplaySize.x, io.DisplaySize.y,
                               hover_ >= 0 ? hover_ : mouse_hover_, mouse_hover_b_, &canvas_b_);
    canvas_ready_ = true;
  } catch (const std::exception& e) {
    report(std::string("canvas: ") + e.what());
    ImGui::End();
    return;
  }
  probe_rect("canvas", area.x, area.y, area.x + area.w, area.y + area.h);
  for (const auto& n : canvas_.neighbours)
    probe_rect("canvas.neighbour." + std::to_string(n.id), n.pixel.x, n.pixel.y, n.pixel.x,
               n.pixel.y);
  ImGui::SetCursorScreenPos(ImVec2(static_cast<float>(area.x), static_cast<float>(area.y)));
  ImGui::InvisibleButton("##scene", ImVec2(static_cast<float>(area.w), static_cast<float>(area.h)),
                         ImGuiButtonFlags_MouseButtonLeft | ImGuiButtonFlags_MouseButtonMiddle);
  const bool hovered = ImGui::IsItemHovered();
  Camera& cam = state_.camera;
  auto unfit = [&] {
    if (!cam.fit) return;
    cam.fit = false;
    cam.centre_x = canvas_.fitted_centre.x;
    cam.centre_y = canvas_.fitted_centre.y;
    cam.pixels_per_metre = canvas_.fitted_pixels_per_metre;
  };
  const render::Point mouse_now{io.MousePos.x, io.MousePos.y};
  const int editing = state_.edit && !scripted() ? edit_mouse(canvas_, mouse_now, hovered) : 0;
  if (ImGui::IsItemActive() &&
      ((editing < 2 && ImGui::IsMouseDragging(ImGuiMouseButton_Left)) ||
       ImGui::IsMouseDragging(ImGuiMouseButton_Middle))) {
    unfit();
    cam.centre_x -= io.MouseDelta.x / cam.pixels_per_metre;
    cam.centre_y += io.MouseDelta.y / cam.pixels_per_metre;
  }
  if (hovered && io.MouseWheel != 0) {
    unfit();
    // Zoom round the cursor: the world point under it stays under it.
    const bool over_b = comparing() && canvas_b_.viewport.contains({io.MousePos.x, io.MousePos.y});
    const CanvasDrawing& d = over_b ? canvas_b_ : canvas_;
    const render::Point under = d.transform.to_world({io.MousePos.x, io.MousePos.y});
    const double factor = std::pow(1.15, io.MouseWheel);
    cam.pixels_per_metre = std::clamp(cam.pixels_per_metre * factor, 0.5, 5000.0);
    const render::Rect& v = d.viewport;
    cam.centre_x = under.x - (io.MousePos.x - (v.x + 0.5 * v.w)) / cam.pixels_per_metre;
    cam.centre_y = under.y + (io.MousePos.y - (v.y + 0.5 * v.h)) / cam.pixels_per_metre;
  }
  const render::Point mouse{io.MousePos.x, io.MousePos.y};
  int under_mouse = -1;
  mouse_hover_ = mouse_hover_b_ = -1;
  const bool in_b = comparing() && canvas_b_.viewport.contains(mouse);
  const CanvasDrawing& drawing = in_b ? canvas_b_ : canvas_;
  if (hovered && editing == 0 && drawing.viewport.contains(mouse) &&
      !ImGui::IsMouseDragging(ImGuiMouseButton_Left)) {
    double best = 6.0 * ui_scale;
    for (const CanvasHit& h : drawing.hits) {
      const double d = distance_to_path(mouse, h.pixels);
      if (d < best) best = d, under_mouse = h.sample;
    }
    int64_t neighbour = -1;
    for (const auto& n : drawing.neighbours) {
      const double dx = n.pixel.x - mouse.x, dy = n.pixel.y - mouse.y;
      if (std::sqrt(dx * dx + dy * dy) < 7.0 * ui_scale) neighbour = n.id;
    }
    if (neighbour >= 0 && state_.edit) {
      ImGui::SetTooltip("agent %lld — right-click to remove it", static_cast<long long>(neighbour));
      if (ImGui::IsMouseReleased(ImGuiMouseButton_Right)) {
        try {
          remove_neighbour(neighbour);
        } catch (const std::exception& e) {
          report(e.what());
        }
      }
    } else if (neighbour >= 0) {
      // Only a neighbour with a complete history window at this frame can be the target: in a
      // set, one the set holds a window of (scene, that agent, this frame); in a trace, none.
      int window = -1;
      if (set_open() && prediction_) {
        window =
            set_lookup_.find(prediction_->sample.scene_name, neighbour, prediction_->sample.frame);
      } else if (!trace_open() && source_.index >= 0 &&
                 source_.index < static_cast<int>(windows_.size())) {
        const SampleRef here = windows_[source_.index];
        for (int i = 0; i < static_cast<int>(windows_.size()) && window < 0; ++i) {
          const SampleRef& r = windows_[i];
          if (r.scene == here.scene && r.frame == here.frame &&
              scenes_[r.scene].agents[r.agent].id == neighbour)
            window = i;
        }
      }
      if (trace_open()) {
        ImGui::SetTooltip("agent %lld (a trace is one window)", static_cast<long long>(neighbour));
      } else if (set_open() && window < 0) {
        ImGui::SetTooltip("agent %lld — the set has no window of it at this frame",
                          static_cast<long long>(neighbour));
      } else if (edit_scene_ || window < 0) {
        ImGui::SetTooltip(edit_scene_ ? "agent %lld (an edited window: reset the scene to browse)"
                                      : "agent %lld — no complete %d-step history at this frame, "
                                        "so it cannot be the target",
                          static_cast<long long>(neighbour), spec_.T_p);
      } else {
        ImGui::SetTooltip("agent %lld — click to make it the target",
                          static_cast<long long>(neighbour));
        if (ImGui::IsMouseReleased(ImGuiMouseButton_Left) && io.MouseDragMaxDistanceSqr[0] < 16)
          open_window(window);
      }
    } else if (under_mouse >= 0 && in_b) {
      mouse_hover_b_ = under_mouse;
      ImGui::BeginTooltip();
      ImGui::TextDisabled("B");
      canvas_tooltip(*prediction_b_, under_mouse);
      ImGui::EndTooltip();
    } else if (under_mouse >= 0) {
      mouse_hover_ = under_mouse;
      ImGui::BeginTooltip();
      canvas_tooltip(*prediction_, under_mouse);
      ImGui::EndTooltip();
      if (ImGui::IsMouseReleased(ImGuiMouseButton_Left) && io.MouseDragMaxDistanceSqr[0] < 16 &&
          !state_.edit)
        state_.highlight = state_.highlight == under_mouse ? -1 : under_mouse;
    }
  }
  // A hover set by a script has no mouse: show its tooltip at the trajectory's end.
  if (under_mouse < 0 && hover_ >= 0 && hover_ < static_cast<int>(canvas_.hits.size()) &&
      !canvas_.hits[hover_].pixels.empty()) {
    const render::Point end = canvas_.hits[hover_].pixels.back();
    ImGui::SetNextWindowPos(ImVec2(static_cast<float>(end.x) + 14, static_cast<float>(end.y) + 14));
    ImGui::Begin("##scripted hover", nullptr,
                 ImGuiWindowFlags_Tooltip | ImGuiWindowFlags_NoDecoration |
                     ImGuiWindowFlags_AlwaysAutoResize | ImGuiWindowFlags_NoInputs |
                     ImGuiWindowFlags_NoSavedSettings);
    canvas_tooltip(*prediction_, hover_);
    ImGui::End();
  }
  ImGui::End();
}

}  // namespace dice::view
