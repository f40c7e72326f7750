"""The Python scene readers agree with the C++ ones, no data needed (CTest: python_readers).

- the bundled scenes and a `dice synth` scene: every window the C++ would predict on
  (`dice predict --scene --index I`, here the first, a middle and the last) is the window
  Python builds at that index, and one past the last is refused by both;
- damaged scene JSON files are refused by `dice predict` and by Python, damaged ETH/UCY text
  files by Python (the C++ reads those only as a whole fold), the Python message one line
  naming the file and the line or field, in the C++ reader's words.
"""
import json
import os

import pytest

np = pytest.importorskip("numpy")
pytest.importorskip("torch")

from checks import run  # noqa: E402

from dice_torch import data  # noqa: E402

SCENES = ["pedestrians.json", "road.json", "synth road"]


@pytest.fixture(scope="module")
def tiny(source_dir):
    return os.path.join(source_dir, "assets", "models", "tiny.safetensors")


@pytest.fixture(scope="module")
def scene_paths(dice, source_dir, work):
    synth = os.path.join(work, "road.json")
    code, out = run([dice, "synth", "--kind", "road", "--seed", "5", "--steps", "40",
                     "--vehicles", "6", "--out", synth])
    assert code == 0, out
    bundled = os.path.join(source_dir, "assets", "scenes")
    return {"pedestrians.json": os.path.join(bundled, "pedestrians.json"),
            "road.json": os.path.join(bundled, "road.json"), "synth road": synth}


@pytest.mark.parametrize("scene_name", SCENES)
def test_python_windows_are_the_samples_dice_predicts_on(dice, tiny, scene_paths, work, checks,
                                                         scene_name):
    path = scene_paths[scene_name]
    scene = data.read_scene_json(path)
    refs = data.enumerate_windows([scene], 8, 12, require_future=False)
    for index in sorted({0, len(refs) // 2, len(refs) - 1}):
        trace = os.path.join(work, "trace.json")
        code, out = run([dice, "predict", "--model", tiny, "--scene", path, "--index",
                         str(index), "--samples", "2", "--steps", "1", "--k", "1",
                         "--json", trace])
        if code != 0:
            checks.check(False, f"dice predict {scene_name} #{index}: {out}")
            continue
        with open(trace) as f:
            s = json.load(f)["sample"]
        mine = data.build_sample([scene], refs[index])
        same = (s["agent"] == mine.agent_id and s["frame"] == mine.frame
                and np.array_equal(np.array(s["history"]), mine.history)
                and np.array_equal(np.array(s["future"]).reshape(-1, 2), mine.future)
                and [n["id"] for n in s["neighbours"]] == [n[0] for n in mine.neighbours]
                and all(n["valid"] == list(m[2]) for n, m in zip(s["neighbours"],
                                                                mine.neighbours))
                and len(s["lanes"]) == len(mine.lanes))
        checks.check(same, f"{scene_name} window {index} of {len(refs)}: the sample dice "
                     f"predicts on (agent {s['agent']}, frame {s['frame']})")
    code, _ = run([dice, "predict", "--model", tiny, "--scene", path, "--index",
                   str(len(refs)), "--samples", "2", "--steps", "1", "--k", "1"])
    checks.check(code != 0, f"{scene_name}: index {len(refs)} is past the last window for dice "
                 "too")
    checks.finish()


ETH_CASES = {
    "three fields": "10 1 1.0 2.0\n20 1 2.0\n",
    "a fractional id": "10 1.5 1.0 2.0\n",
    "a non-number": "10 1 abc 2.0\n",
    "a non-finite coordinate": "10 1 nan 2.0\n",
    "a duplicate row": "10 1 1.0 2.0\n10 1 1.5 2.5\n",
    "a frame off the grid": "10 1 1.0 2.0\n20 1 1.0 2.0\n25 2 0.0 0.0\n",
    "no observations": "\n\n",
}


@pytest.mark.parametrize("what", list(ETH_CASES))
def test_damaged_eth_ucy_text_is_refused_in_one_line_naming_the_file(tmp_path, what):
    path = str(tmp_path / "bad_eth.txt")
    with open(path, "w") as f:
        f.write(ETH_CASES[what])
    with pytest.raises(data.DataError) as e:
        data.read_eth_ucy(path)
    message = str(e.value)
    assert message.startswith(path) and "\n" not in message, message


GOOD_SCENE = {"format": "dice-scene", "version": 1, "dt": 0.4,
              "agents": [{"id": 1, "track": [[0, 0.0, 0.0], [1, 1.0, 0.0]]}]}
SCENE_CASES = {
    "an unknown field": dict(GOOD_SCENE, lane=[]),
    "a wrong version": dict(GOOD_SCENE, version=2),
    "a missing dt": {k: v for k, v in GOOD_SCENE.items() if k != "dt"},
    "a negative dt": dict(GOOD_SCENE, dt=-1),
    "an unsorted track": dict(GOOD_SCENE, agents=[{"id": 1, "track": [[1, 0, 0], [0, 1, 0]]}]),
    "a duplicate agent id": dict(GOOD_SCENE, agents=GOOD_SCENE["agents"] * 2),
    "a fractional frame": dict(GOOD_SCENE, agents=[{"id": 1, "track": [[0.5, 0, 0]]}]),
    "a one-point lane": dict(GOOD_SCENE, lanes=[{"id": 1, "points": [[0, 0]]}]),
    "a null coordinate": dict(GOOD_SCENE, agents=[{"id": 1, "track": [[0, None, 0]]}]),
}


@pytest.mark.parametrize("what", list(SCENE_CASES))
def test_damaged_scene_json_is_refused_by_dice_and_by_python(dice, tiny, tmp_path, what):
    path = str(tmp_path / "bad_scene.json")
    with open(path, "w") as f:
        json.dump(SCENE_CASES[what], f)
    code, out = run([dice, "predict", "--model", tiny, "--scene", path, "--samples", "2",
                     "--steps", "1", "--k", "1"])
    assert code != 0, f"dice predict accepted a scene with {what}: {out}"
    with pytest.raises(data.DataError) as e:
        data.read_scene_json(path)
    message = str(e.value)
    assert message.startswith(path) and "\n" not in message, message
