#!/usr/bin/python3
"""Summaries of scripts/selection.sh's runs: for each fold's test evaluation, the eval JSON
without its per-window rows, plus paired 95 % intervals (mean ± 1.96 · sd / √n of the
per-window differences at K = 20) of every selection against random-K and against NMS, and for
folds run with several noise seeds the spread of each selection's minFDE20 over them.

usage: selection_summary.py RUNS_DIR OUT_DIR   (reads RUNS_DIR/FOLD_test*.json and
       FOLD_val.json, writes OUT_DIR/FOLD.json)
"""
import glob
import json
import math
import os
import re
import sys

runs, out = sys.argv[1:3]
os.makedirs(out, exist_ok=True)


def load(path):
    with open(path) as f:
        return json.load(f)


def spec(s):
    """The --selections spelling of an entry."""
    if s["select"] == "nms":
        return "nms:%g" % s["omega"]
    if s["select"] == "clustering":
        return "clustering:%g" % s["cluster_radius"]
    if s["select"] == "kmedoids":
        t = s["medoid_temperature"]
        return "kmedoids" if t is None else "kmedoids:%g" % t
    return "random"


def paired(j, a, b, k_index, what):
    """Mean and 95 % half-width of per-window (a − b) at K index k_index; what 0 = ADE, 1 = FDE."""
    d = [w["at"][a][k_index][what] - w["at"][b][k_index][what] for w in j["per_agent"]]
    n = len(d)
    mean = sum(d) / n
    var = sum((x - mean) ** 2 for x in d) / (n - 1) if n > 1 else 0.0
    return {"mean": mean, "half_width_95": 1.96 * math.sqrt(var / n), "n": n}


def summarise(path):
    j = load(path)
    ks = j["ks"]
    k20 = ks.index(20)
    names = [spec(s) for s in j["selections"]]
    nms = next(i for i, s in enumerate(j["selections"]) if s["select"] == "nms")
    rnd = next(i for i, s in enumerate(j["selections"]) if s["select"] == "random")
    out_j = {k: v for k, v in j.items() if k != "per_agent"}
    rows = []
    for i, name in enumerate(names):
        at = j["selections"][i]["at_k"][k20]
        fde_r = paired(j, i, rnd, k20, 1)
        rows.append({
            "selection": name, "label": j["selections"][i]["label"], "bundled": i == 0,
            "min_ade": at["min_ade"], "min_fde": at["min_fde"],
            "vs_random_fde": fde_r,
            "vs_random_fde_percent": 100 * fde_r["mean"] / j["selections"][rnd]["at_k"][k20]["min_fde"],
            "vs_random_ade": paired(j, i, rnd, k20, 0),
            "vs_nms_fde": paired(j, i, nms, k20, 1),
            "vs_nms_ade": paired(j, i, nms, k20, 0)})
    out_j["paired_k20"] = rows
    return out_j


for path in sorted(glob.glob(os.path.join(runs, "*_test.json"))):
    fold = os.path.basename(path)[: -len("_test.json")]
    s = summarise(path)
    val = os.path.join(runs, fold + "_val.json")
    if os.path.exists(val):
        v = load(val)
        s["val"] = [{"selection": spec(e), "min_fde20": e["at_k"][-1]["min_fde"],
                     "min_ade20": e["at_k"][-1]["min_ade"]} for e in v["selections"]]
        s["val_agents"] = v["agents"]
    seeds = sorted(glob.glob(os.path.join(runs, fold + "_test_seed*.json")))
    if seeds:
        per_seed = {0: {r["selection"]: r["min_fde"] for r in s["paired_k20"]}}
        for sp in seeds:
            n = int(re.search(r"seed(\d+)", sp).group(1))
            js = load(sp)
            k20 = js["ks"].index(20)
            per_seed[n] = {spec(e): e["at_k"][k20]["min_fde"] for e in js["selections"]}
        spread = {}
        for name in per_seed[0]:
            vals = [per_seed[n][name] for n in sorted(per_seed) if name in per_seed[n]]
            m = sum(vals) / len(vals)
            sd = math.sqrt(sum((x - m) ** 2 for x in vals) / (len(vals) - 1)) if len(vals) > 1 else 0
            spread[name] = {"seeds": sorted(per_seed), "min_fde20": vals, "mean": m, "sd": sd}
        s["noise_seeds"] = spread
    target = os.path.join(out, fold + ".json")
    with open(target + ".tmp", "w") as f:
        json.dump(s, f, indent=1)
        f.write("\n")
    os.replace(target + ".tmp", target)
    print(f"wrote {target}")
