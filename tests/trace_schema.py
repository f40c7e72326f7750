#!/usr/bin/python3
"""docs/trace.schema.json against the traces dice writes and the hand-written examples.

usage: trace_schema.py DICE_BINARY SOURCE_DIR WORK_DIR
- valid: `dice predict --json` traces (DDIM with a future, DDPM, clustering, bf16 where the CPU
  runs it), the hand-written open-form examples in tests/data/, the open-form fuzz seeds;
- invalid: each example with one thing broken (a field missing, an unknown field, a wrong
  type, a selector dice does not have) is refused by the schema as by dice's reader.
Exits 77 (CTest: skipped) where python3-jsonschema is not installed.
"""
import copy
import glob
import json
import os
import subprocess
import sys

try:
    from jsonschema import Draft202012Validator
except ImportError:
    print("SKIP: python3-jsonschema is not installed (Debian: apt-get install python3-jsonschema)")
    sys.exit(77)

dice, src, work = sys.argv[1:4]
sys.path.insert(0, os.path.join(src, "python", "tests"))
from checks import check, finish  # noqa: E402

os.makedirs(work, exist_ok=True)
schema = json.load(open(os.path.join(src, "docs/trace.schema.json")))
Draft202012Validator.check_schema(schema)
validator = Draft202012Validator(schema)


def valid(doc):
    return not list(validator.iter_errors(doc))


tiny = os.path.join(src, "assets/models/tiny.safetensors")
scene = os.path.join(src, "assets/scenes/pedestrians.json")
runs = {"ddim": ["--steps", "5", "--index", "40"],
        "ddpm": ["--sampler", "ddpm", "--steps", "200", "--index", "3"],
        "clustering": ["--steps", "5", "--select", "clustering", "--radius", "0.5"],
        "bf16": ["--steps", "5", "--precision", "bf16"]}
for name, extra in runs.items():
    out = os.path.join(work, name + ".json")
    r = subprocess.run([dice, "predict", "--model", tiny, "--scene", scene, "--samples", "6",
                        "--k", "3", "--json", out] + extra,
                       capture_output=True, text=True)
    if r.returncode != 0:
        check(False, f"dice predict ({name}): {r.stdout}{r.stderr}")
        continue
    check(valid(json.load(open(out))), f"dice predict --json ({name}) is valid")

examples = sorted(glob.glob(os.path.join(src, "tests/data/open_trace_*.json")) +
                  glob.glob(os.path.join(src, "tests/fuzz/corpus/open_trace/*.json")))
for path in examples:
    doc = json.load(open(path))
    check(valid(doc), f"{os.path.relpath(path, src)} is valid")
    # The same file broken one way at a time: refused by the schema and by dice.
    broken = {
        "no samples": lambda d: d.pop("samples"),
        "no history": lambda d: d["sample"].pop("history"),
        "an unknown field": lambda d: d.update({"sampels": []}),
        "dt a string": lambda d: d["sample"].update({"dt": "0.4"}),
        "a selector dice lacks": lambda d: d.update({"options": {"select": "kmeans"}}),
        "states in feet": lambda d: d.update({"states": {"kind": "feet"}}),
    }
    for what, edit in broken.items():
        d = copy.deepcopy(doc)
        edit(d)
        bad = os.path.join(work, "broken.json")
        json.dump(d, open(bad, "w"))
        r = subprocess.run([dice, "render", "--trace", bad, "--out", os.path.join(work, "b.png")],
                           capture_output=True, text=True)
        check(not valid(d) and r.returncode == 1,
              f"{os.path.basename(path)} with {what}: refused by the schema and by dice render")

finish()
print("PASS: the schema accepts what dice writes and reads, and refuses what dice refuses")
