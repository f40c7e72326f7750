// How a score becomes a colour, the same in `dice render`, the viewer's canvas and its exports.
// Min–max lets one outlier decide the colours (two samples scored −5 against 2.5 for the best
// turned every other sample one colour); rank spreads the M samples evenly and is the default;
// probability uses the softmax p_j on [0, max p]; robust maps the 5th–95th percentile range and
// clamps the rest. Plain arithmetic: no GL, so the view state reader and the tests use it too.
#pragma once

#include <string>
#include <vector>

namespace dice::render {

enum class ColourScale { rank, probability, robust, range };
ColourScale parse_colour_scale(const std::string& name);  // throws dice::Error
const char* colour_scale_name(ColourScale scale);
const char* colour_scale_label(ColourScale scale);  // for the colour bar: what 0 and 1 mean

struct ColourMapping {
  std::vector<double> unit;  // per sample, in [0, 1]; empty when the scores are unusable
  double low = 0, high = 1;  // what 0 and 1 stand for, in the scale's own quantity
  std::string quantity;      // "score rank", "p", "score Ŝ"
};
ColourMapping colour_mapping(const std::vector<float>& scores, const std::vector<float>& probs,
                             ColourScale scale);

}  // namespace dice::render
