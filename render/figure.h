// Figures of one or more predictions as draw lists. Every position comes from core
// (Prediction's samples, dice::model_units_to_local and dice::local_to_world for the trace
// steps, AgentFrame for the history); nothing here recomputes a model quantity.
#pragma once

#include <string>
#include <vector>

#include "core/sampling/predict.h"
#include "render/colour_scale.h"
#include "render/draw_list.h"
#include "render/style.h"

namespace dice::render {

enum class View { world, agent };  // agent: the frame of paper §III-C, heading along +x
View parse_view(const std::string& name);  // "world" | "agent", throws dice::Error otherwise

struct FigureOptions {
  double width = 1600;      // logical pixels
  double height = 0;        // 0: as tall as the layout needs for square cells
  View view = View::world;
  bool show_x0 = false;     // per-step columns show x̂0 instead of y_η
  int step = -1;            // panel: trace step index s (η′ = S − s); −1 = final selection
  int max_step_columns = 10;  // steps: long traces (DDPM) show this many evenly spaced steps
  int lines = 0;            // steps: lines the columns wrap onto; 0 = the fewest that give the
                            // largest cells when `height` is fixed (one line when it is not)
  bool legend = true;
  // How scores become colours (render/colour_scale.h); the viewer's default too.
  ColourScale colour_scale = ColourScale::rank;
  Style style = default_style();
};

// The paper's Fig. 2: one row per prediction; one column per DDIM step η′ = S … 1, then
// "scored" (all M by score, lighter = higher) and "selected" (the K kept). With more than one
// line the columns wrap like a table: each line repeats every row for its share of the columns.
DrawList steps_figure(const std::vector<const Prediction*>& rows, const FigureOptions& options);

// One view: trace step `options.step`, or the final selection with NMS drawn (kept by score,
// suppressed greyed with a link to their suppressor's endpoint, ω circles round kept endpoints).
DrawList panel_figure(const Prediction& prediction, const FigureOptions& options);

// The video layout: the panel at every trace step in order, then the final selection (the caller
// holds that last frame on screen).
std::vector<DrawList> video_frames(const Prediction& prediction, const FigureOptions& options);

// The trace step indices the steps layout shows (all of them when they fit).
std::vector<int> step_columns(int trace_steps, int max_columns);

// Positions (M×T×2, metres) of trace step s in the chosen view: y_η or x̂0.
std::vector<float> step_positions(const Prediction& p, int step, bool x0, View view);

// "biwi_eth · agent 12 · frame 780", and "minADE₂₀ 0.41 m · minFDE₂₀ 0.80 m" when known.
std::string prediction_caption(const Prediction& p);
std::string metrics_caption(const Prediction& p);

}  // namespace dice::render
