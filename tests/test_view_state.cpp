// dice-view's saved view state: a round trip, and the reader's refusals (a fuzz finding among
// them: a float where an integer belongs was converted with undefined behaviour).
#include <catch2/catch.hpp>

#include <nlohmann/json.hpp>

#include "app/view/view_state.h"
#include "core/io/json_strict.h"

using dice::view::ViewState;

namespace {
ViewState parse(const std::string& text) {
  return dice::view::state_from_json(dice::parse_json_strict(text, "state.json"));
}
}  // namespace

TEST_CASE("view state round trips through JSON") {
  ViewState s;
  s.camera.frame = "agent";
  s.camera.pixels_per_metre = 55.5;
  s.position = 7;
  s.follow = 3;
  s.knobs.M = 64;
  s.knobs.seed = 12345678901234ull;
  s.knobs.precision = "bf16";
  s.layers.suppressed = false;
  const ViewState back = dice::view::state_from_json(dice::view::state_to_json(s));
  CHECK(back.camera.frame == "agent");
  CHECK(back.camera.pixels_per_metre == 55.5);
  CHECK(back.position == 7);
  CHECK(back.follow == 3);
  CHECK(back.knobs.M == 64);
  CHECK(back.knobs.seed == 12345678901234ull);
  CHECK(back.knobs.precision == "bf16");
  CHECK(!back.layers.suppressed);
}

TEST_CASE("view state refuses integers out of range or written as floats, naming the field") {
  CHECK_THROWS_WITH(parse(R"({"version": 19223372036854775807})"),
                    Catch::Contains("view state: version: expected an integer in"));
  CHECK_THROWS_WITH(parse(R"({"knobs": {"M": 1e300}})"), Catch::Contains("knobs.M: expected an integer"));
  CHECK_THROWS_WITH(parse(R"({"knobs": {"precision": "fp16"}})"),
                    Catch::Contains("view state: knobs.precision: unknown precision"));
  CHECK_THROWS_WITH(parse(R"({"knobs": {"M": 2.5}})"), Catch::Contains("knobs.M"));
  CHECK_THROWS_WITH(parse(R"({"knobs": {"M": 4294967296}})"), Catch::Contains("knobs.M"));
  CHECK_THROWS_WITH(parse(R"({"knobs": {"seed": -1}})"), Catch::Contains("knobs.seed"));
  // The CLI's ranges (core: kMaxSamples, checked_omega, checked_cluster_radius): ω = 1e9 made
  // the viewer tessellate circles of 10^12 px; M = 100 000 cannot finish.
  CHECK_THROWS_WITH(parse(R"({"knobs": {"omega": 1e9}})"),
                    Catch::Contains("knobs.omega") && Catch::Contains("[0, 1000]"));
  CHECK_THROWS_WITH(parse(R"({"compare": {"knobs": {"radius": 0}}})"),
                    Catch::Contains("compare.knobs.radius"));
  CHECK_THROWS_WITH(parse(R"({"knobs": {"M": 100000}})"),
                    Catch::Contains("knobs.M") && Catch::Contains("[1, 10000]"));
  CHECK_THROWS_WITH(parse(R"({"knobs": {"K": 0}})"), Catch::Contains("knobs.K"));
  CHECK_THROWS_WITH(parse(R"({"source": {"model": "a\\q", "scene": "s.json"}})"),
                    Catch::Contains("source.model") && Catch::Contains("\\xNN"));
  CHECK_THROWS_WITH(parse(R"({"camera": {"fit": 1}})"), Catch::Contains("camera.fit: expected true or false"));
  CHECK_THROWS_WITH(parse(R"({"camera": {"frame": 3}})"), Catch::Contains("camera.frame: expected a string"));
  CHECK(parse(R"({"knobs": {"M": 3, "omega": 2}})").knobs.omega == 2.0);  // an integer is a number
}

TEST_CASE("view state keeps a prediction set on either side, and older states stay readable") {
  ViewState s;
  s.source.recorded = true;
  s.source.predictions = "/data/a.safetensors,/data/b.safetensors";
  s.source.index = 17;
  s.compare.predictions = "/data/sets";
  const ViewState back = dice::view::state_from_json(dice::view::state_to_json(s));
  CHECK(back.source.recorded);
  CHECK(back.source.predictions == "/data/a.safetensors,/data/b.safetensors");
  CHECK(back.source.index == 17);
  CHECK(back.source.trace.empty());
  CHECK(back.compare.predictions == "/data/sets");
  // A set needs no model; a state without the field (before sets) reads as before.
  CHECK(parse(R"({"source": {"predictions": "set.safetensors", "index": 2}})").source.predictions ==
        "set.safetensors");
  const ViewState old = parse(R"({"source": {"model": "m.safetensors", "scene": "s.json"},
                                  "compare": {"on": true, "trace": "t.json"}})");
  CHECK(old.source.predictions.empty());
  CHECK(old.compare.predictions.empty());
  CHECK(old.compare.trace == "t.json");
  CHECK_THROWS_WITH(parse(R"({"source": {"trace": "t.json", "predictions": "p.safetensors"}})"),
                    Catch::Contains("a trace or a prediction set, not both"));
  CHECK_THROWS_WITH(parse(R"({"source": {"predictions": 3}})"),
                    Catch::Contains("source.predictions: expected a string"));
  CHECK_THROWS_WITH(parse(R"({"compare": {"predictions": "a\\q"}})"),
                    Catch::Contains("compare.predictions"));
  CHECK_THROWS_WITH(parse(R"({"source": {"index": 1}})"), Catch::Contains("source.predictions"));
}
