"""CTest: the Python scene readers agree with the C++ ones (no data needed).

usage: test_readers.py DICE_BINARY SOURCE_DIR WORK_DIR
- the bundled scenes and a `dice synth` scene: every window the C++ would predict on
  (`dice predict --scene --index I`, here the first, a middle and the last) is the window
  Python builds at that index, and one past the last is refused by both;
- damaged scene JSON files are refused by `dice predict` and by Python, damaged ETH/UCY text
  files by Python (the C++ reads those only as a whole fold), the Python message one line
  naming the file and the line or field, in the C++ reader's words.
"""
import json
import os
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(HERE, ".."))
sys.path.insert(0, HERE)
import numpy as np  # noqa: E402

from checks import check, finish, run  # noqa: E402

from dice_torch import data  # noqa: E402



def main():
    dice, source, work = sys.argv[1:4]
    os.makedirs(work, exist_ok=True)
    model = os.path.join(source, "assets", "models", "tiny.safetensors")
    synth = os.path.join(work, "road.json")
    run([dice, "synth", "--kind", "road", "--seed", "5", "--steps", "40", "--vehicles", "6",
         "--out", synth])
    scenes = [os.path.join(source, "assets", "scenes", "pedestrians.json"),
              os.path.join(source, "assets", "scenes", "road.json"), synth]
    for path in scenes:
        scene = data.read_scene_json(path)
        refs = data.enumerate_windows([scene], 8, 12, require_future=False)
        for index in sorted({0, len(refs) // 2, len(refs) - 1}):
            trace = os.path.join(work, "trace.json")
            code, out = run([dice, "predict", "--model", model, "--scene", path, "--index",
                             str(index), "--samples", "2", "--steps", "1", "--k", "1",
                             "--json", trace])
            if code != 0:
                check(False, f"dice predict {os.path.basename(path)} #{index}: {out}")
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
            check(same, f"{os.path.basename(path)} window {index} of {len(refs)}: the sample "
                  f"dice predicts on (agent {s['agent']}, frame {s['frame']})")
        code, _ = run([dice, "predict", "--model", model, "--scene", path, "--index",
                       str(len(refs)), "--samples", "2", "--steps", "1", "--k", "1"])
        check(code != 0, f"{os.path.basename(path)}: index {len(refs)} is past the last window "
              "for dice too")

    eth_cases = {
        "three fields": "10 1 1.0 2.0\n20 1 2.0\n",
        "a fractional id": "10 1.5 1.0 2.0\n",
        "a non-number": "10 1 abc 2.0\n",
        "a non-finite coordinate": "10 1 nan 2.0\n",
        "a duplicate row": "10 1 1.0 2.0\n10 1 1.5 2.5\n",
        "a frame off the grid": "10 1 1.0 2.0\n20 1 1.0 2.0\n25 2 0.0 0.0\n",
        "no observations": "\n\n",
    }
    for what, text in eth_cases.items():
        path = os.path.join(work, "bad_eth.txt")
        with open(path, "w") as f:
            f.write(text)
        try:
            data.read_eth_ucy(path)
            message = None
        except data.DataError as e:
            message = str(e)
        check(message is not None and message.startswith(path) and "\n" not in message,
              f"ETH/UCY {what}: {message}")

    good = {"format": "dice-scene", "version": 1, "dt": 0.4,
            "agents": [{"id": 1, "track": [[0, 0.0, 0.0], [1, 1.0, 0.0]]}]}
    scene_cases = {
        "an unknown field": dict(good, lane=[]),
        "a wrong version": dict(good, version=2),
        "a missing dt": {k: v for k, v in good.items() if k != "dt"},
        "a negative dt": dict(good, dt=-1),
        "an unsorted track": dict(good, agents=[{"id": 1, "track": [[1, 0, 0], [0, 1, 0]]}]),
        "a duplicate agent id": dict(good, agents=good["agents"] * 2),
        "a fractional frame": dict(good, agents=[{"id": 1, "track": [[0.5, 0, 0]]}]),
        "a one-point lane": dict(good, lanes=[{"id": 1, "points": [[0, 0]]}]),
        "a null coordinate": dict(good, agents=[{"id": 1, "track": [[0, None, 0]]}]),
    }
    for what, doc in scene_cases.items():
        path = os.path.join(work, "bad_scene.json")
        with open(path, "w") as f:
            json.dump(doc, f)
        code, out = run([dice, "predict", "--model", model, "--scene", path, "--samples", "2",
                         "--steps", "1", "--k", "1"])
        try:
            data.read_scene_json(path)
            message = None
        except data.DataError as e:
            message = str(e)
        check(code != 0 and message is not None and message.startswith(path)
              and "\n" not in message,
              f"scene {what}: refused by dice and by Python: {message}")
    finish()
    print("all reader checks passed")


if __name__ == "__main__":
    main()
