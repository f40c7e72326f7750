#!/usr/bin/env python3
"""Markdown tables for docs/results.md from the JSON that scripts/results.sh and scripts/fig3.sh
wrote (docs/data/results, docs/data/fig3). Prints to stdout; nothing here computes a model quantity.

usage: python3 scripts/results_tables.py [--fig3 FOLD | --cards | --eth-transfer | --ablation]
       python3 scripts/results_tables.py --write [BLOCK ...]   (rewrites the generated blocks in
       place: the 80-epoch tables, the models before them and the comparison of the two, the
       ETH transfer table, the scorer ablation and Fig. 3 of docs/results.md, the fold tables of
       assets/models/README.md and docs/training.md; with names, only those:
       TABLES80, ABLATION, BEFORE, BEFOREAFTER, ETHTRANSFER, FIG3, SELECTION, CARDTABLE, FOLDTABLE;
       --selection prints the k-medoids tables alone)
"""
import contextlib
import functools
import io
import json
import os
import sys

FOLDS = ["eth", "hotel", "univ", "zara1", "zara2"]
# DICE Table 1 and Table 3 rows (seed paper), minADE20 / minFDE20.
PAPER_T1 = {"eth": (0.24, 0.34), "hotel": (0.18, 0.23), "univ": (0.52, 0.61),
            "zara1": (0.24, 0.37), "zara2": (0.20, 0.30)}
PAPER_T3 = {  # random, clustering (Table 3); scoring + NMS is the Table 1 row
    "eth": ((0.27, 0.42), (0.24, 0.35)), "hotel": ((0.20, 0.28), (0.19, 0.25)),
    "univ": ((0.46, 0.52), (0.45, 0.52)), "zara1": ((0.26, 0.42), (0.24, 0.37)),
    "zara2": ((0.23, 0.40), (0.22, 0.36)),
}


def load(path):
    with open(path) as f:
        return json.load(f)


def at20(sel):
    row = [r for r in sel["at_k"] if r["K"] == 20]
    return row[0] if row else sel["at_k"][-1]


def num(x, fmt=".2f"):
    """A number of the eval JSON, which writes null where it is undefined (no agents)."""
    return "–" if x is None else format(x, fmt)


def pair(a, f):
    return f"{a:.3f} / {f:.3f}"


def results(out="docs/data/results", logs="assets/models/logs"):
    have = [f for f in FOLDS if os.path.exists(f"{out}/{f}_test.json")]
    t1, t3, cv, val = [], [], [], []
    targets = {"rho": [], "gain": [], "clus": []}  # issue 10's per-fold targets
    sums = [0.0, 0.0]
    val_header = None
    for f in have:
        r = load(f"{out}/{f}_test.json")
        nms, clus, rnd = r["selections"][:3]
        a, b = at20(nms), at20(clus)
        c = at20(rnd)
        stride = r.get("stride", 1)
        agents = f"{r['agents']}" + (f" (every {stride}th)" if stride > 1 else "")
        prec = "" if r.get("precision", "fp32") == "fp32" else f" ({r['precision']})"
        p = PAPER_T1[f]
        t1.append(f"| {f} | {agents}{prec} | ω = {nms['omega']:g} | **{pair(a['min_ade'], a['min_fde'])}** | "
                  f"{a['miss_rate']:.3f} | {pair(r['oracle']['min_ade'], r['oracle']['min_fde'])} | "
                  f"{p[0]:.2f} / {p[1]:.2f} |")
        sums[0] += a["min_ade"]
        sums[1] += a["min_fde"]
        cen = r.get("centrality", {})
        gain = 100 * (1 - a["min_fde"] / c["min_fde"]) if c["min_fde"] > 0 else float("nan")
        (pr, pc), pn = PAPER_T3[f], PAPER_T1[f]
        t3.append(f"| {f} | {pair(c['min_ade'], c['min_fde'])} | r = {clus['cluster_radius']:g}: "
                  f"{pair(b['min_ade'], b['min_fde'])} | ω = {nms['omega']:g}: {pair(a['min_ade'], a['min_fde'])} | "
                  f"{gain:+.1f} % | "
                  f"{pr[0]:.2f}/{pr[1]:.2f} · {pc[0]:.2f}/{pc[1]:.2f} · {pn[0]:.2f}/{pn[1]:.2f} | "
                  f"{num(r['mean_rank_corr'])} | {num(cen.get('mean_rank_corr'))} |")
        rho, crho = r["mean_rank_corr"], cen.get("mean_rank_corr")
        met = rho is not None and crho is not None and rho > crho
        targets["rho"].append((f"{num(rho)} {'>' if met else '≤'} {num(crho)}", met))
        targets["gain"].append((f"{gain:.1f} %", gain >= 10))
        met = a["min_fde"] <= b["min_fde"]
        targets["clus"].append((f"{a['min_fde']:.3f} {'≤' if met else '>'} {b['min_fde']:.3f}", met))
        k1 = [k for k in nms["at_k"] if k["K"] == 1]
        v = r.get("constant_velocity")
        if v:
            cv.append(f"| {f} | {pair(v['ade'], v['fde'])} | {pair(v['set_min_ade'], v['set_min_fde'])} | "
                      f"{pair(cen['top1_ade'], cen['top1_fde'])} | "
                      + (f"{pair(k1[0]['min_ade'], k1[0]['min_fde'])} |" if k1 else "– |"))
        sel_path = f"{logs}/{f}.selection.json"
        if os.path.exists(sel_path):
            s = load(sel_path)
            cells = [(e["label"], at20(e)) for e in s["selections"]]
            val.append(f"| {f} ({s['agents']}) | " + " | ".join(pair(k['min_ade'], k['min_fde']) for _, k in cells) + " |")
            val_header = "| fold (held-out val agents) | " + " | ".join(l for l, _ in cells) + " |"
    if have:
        n = len(have)
        pa = sum(PAPER_T1[f][0] for f in have) / n
        pf = sum(PAPER_T1[f][1] for f in have) / n
        t1.append(f"| average of {n} | | | **{pair(sums[0] / n, sums[1] / n)}** | | | {pa:.2f} / {pf:.2f} |")
    print("Table 1: scoring + NMS, K = 20, M = 100, DDIM 10 steps\n")
    print("| fold | test agents | ω (val) | minADE20 / minFDE20 | MR20 | oracle of 100 | paper DICE |")
    print("|---|---|---|---|---|---|---|")
    print("\n".join(t1))
    print("\nTable 3: selection methods on the same samples (minADE20 / minFDE20), rank correlations\n")
    print("| fold | random | clustering | scoring + NMS | NMS minFDE20 vs random | paper: random · clustering · scoring + NMS | scorer ρ | centrality ρ |")
    print("|---|---|---|---|---|---|---|---|")
    print("\n".join(t3))
    if cv:
        print("\nReferences without a learned ranking (ADE / FDE, test)\n")
        print("| fold | constant velocity (one) | CV as a fixed set of 20 (min) | most central sample (top-1) | scorer top-1 (K = 1) |")
        print("|---|---|---|---|---|")
        print("\n".join(cv))
    if have:
        print("\nIssue 10's targets, fold by fold (test)\n")
        print("| target | " + " | ".join(have) + " | met |")
        print("|---|" + "---|" * (len(have) + 1))
        for key, label in (("rho", "scorer ρ above centrality's"),
                           ("gain", "scoring + NMS minFDE20 ≥ 10 % below random-K"),
                           ("clus", "scoring + NMS no worse than clustering (minFDE20)")):
            cells = [f"**{t}**" if m else t for t, m in targets[key]]
            print(f"| {label} | " + " | ".join(cells) + f" | {sum(m for _, m in targets[key])} of {len(have)} |")
    mid = f"{out}/eth_test_x0.6.json"
    if os.path.exists(mid) and os.path.exists(f"{out}/eth_test.json"):
        print("\nETH test in two conventions (minADE20 / minFDE20)\n")
        print("| input | errors in | scoring + NMS | clustering | random | oracle of 100 |")
        print("|---|---|---|---|---|---|")
        for path, label in ((f"{out}/eth_test.json", "as recorded"), (mid, "× 0.6 (MID)")):
            r = load(path)
            scale = r.get("input_scale", 1.0)
            rows = [(at20(x)["min_ade"], at20(x)["min_fde"]) for x in r["selections"][:3]]
            rows.append((r["oracle"]["min_ade"], r["oracle"]["min_fde"]))
            units = [("the recording's metres", 1.0)] + ([("the scaled space (× 0.6)", scale)] if scale != 1.0 else [])
            for unit, k in units:
                print(f"| {label} | {unit} | " + " | ".join(pair(a * k, f * k) for a, f in rows) + " |")
    if val:
        print(f"\nSelection sweeps on the held-out val windows (minADE20 / minFDE20; {logs}/F.selection.json)\n")
        print(val_header)
        print("|" + "---|" * (len(val_header.split("|")) - 2))
        print("\n".join(val))


def fig3(fold, out="docs/data/fig3"):
    def bench_ms(path, key):
        if not os.path.exists(path):
            return {}
        b = load(path)
        rows = b.get("rows", b.get("table", []))
        return {r[key]: r.get("median_ms", r.get("ms")) for r in rows if r.get("sampler") == "ddim"}

    steps_ms = bench_ms(f"{out}/{fold}_bench_steps.json", "steps")
    samples_ms = bench_ms(f"{out}/{fold}_bench_samples.json", "M")
    def rows(label, values, path_of, ms_of, oracle):
        print(f"| {label} | scoring + NMS | random |{' oracle of M |' if oracle else ''} ms / agent (bench) |")
        print("|---|---|---|" + ("---|" if oracle else "") + "---|")
        for v in values:
            p = path_of(v)
            if not os.path.exists(p):
                continue
            r = load(p)
            a, b = at20(r["selections"][0]), at20(r["selections"][1])
            ms = ms_of.get(v)
            o = f" {pair(r['oracle']['min_ade'], r['oracle']['min_fde'])} |" if oracle else ""
            print(f"| {v} | {pair(a['min_ade'], a['min_fde'])} | {pair(b['min_ade'], b['min_fde'])} |{o} "
                  f"{'' if ms is None else f'{ms:.1f}'} |")

    print(f"Fig. 3 ({fold}): DDIM steps at M = 100\n")
    rows("steps S", [2, 5, 10, 20, 50, 100, 200], lambda s: f"{out}/{fold}_steps_{s}.json", steps_ms, False)
    print(f"\nFig. 3 ({fold}): samples M at 10 DDIM steps\n")
    rows("samples M", [20, 50, 100, 200, 500],
         lambda m: f"{out}/{fold}_samples_{m}.json" if m != 100 else f"{out}/{fold}_steps_10.json",
         samples_ms, True)


def selection_of(model):
    """The selection entry the weights file records (its safetensors metadata)."""
    import struct
    with open(model, "rb") as f:
        n = struct.unpack("<Q", f.read(8))[0]
        meta = json.loads(f.read(n)).get("__metadata__", {})
    s = json.loads(meta["dice_selection"]) if "dice_selection" in meta else None
    if not s:
        return "–"
    t = s.get("medoid_temperature")
    medoid = "" if s["selector"] != "kmedoids" else (", uniform" if t is None else f", T = {t:g}")
    return f"{s['selector']}{medoid}, ω = {s['omega']:g}, r = {s['cluster_radius']:g}"


def cards(logs="assets/models/logs"):
    """One row per fold model from its training logs (the model cards' table)."""
    print("| fold | train agents | data_scale | stage 1 epochs | val ε-MSE first → last | "
          "stage 1 wall | stage 2 scorer, loss, candidates | stage 2 agents × M | val ρ first → last | val loss last | stage 2 wall | selection (chosen on val) |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for f in FOLDS:
        cells = [f]
        for stage in (1, 2):
            path = f"{logs}/{f}.stage{stage}.log.jsonl"
            # A fold retrained at 80 epochs keeps its stage-1 log beside its weights
            # (scripts/stage1_80.sh); its older log is renamed F.stage1-eN.log.jsonl.
            kept80 = f"assets/models/stage1/{f}80.log.jsonl"
            if stage == 1 and not os.path.exists(path) and os.path.exists(kept80):
                path = kept80
            if not os.path.exists(path):
                cells += ["–"] * (5 if stage == 1 else 6)
                continue
            ev = [json.loads(line) for line in open(path)]
            start = [e for e in ev if e.get("event") == "start"][0]
            ep = [e for e in ev if e.get("event") == "epoch"]
            done = any(e.get("event") == "finished" for e in ev)
            wall = f"{ep[-1]['seconds'] / 60:.0f} min" + ("" if done else " (not finished)")
            if stage == 1:
                cells += [str(start["train_agents"]), f"{start['data_scale']:.4f}", str(len(ep)),
                          f"{ep[0]['val_loss']:.4f} → {ep[-1]['val_loss']:.4f}", wall]
            else:
                m = start["options"]["samples"]
                opt = start["options"]
                cells += [f"{start.get('scorer_design', 'paper') or 'paper'}, {opt.get('scorer_loss', 'ce')}, "
                          f"{opt.get('candidates', 'train')}-split",
                          f"{start['train_agents']} × {m}",
                          f"{num(ep[0]['val_rank_corr'], '.3f')} → {num(ep[-1]['val_rank_corr'], '.3f')}",
                          f"{ep[-1]['val_loss']:.4f}", wall]
        sel = f"{logs}/{f}.selection.json"
        if os.path.exists(sel):
            model = f"assets/models/{f}.safetensors"
            cells.append(selection_of(model))
        else:
            cells.append("–")
        print("| " + " | ".join(cells) + " |")


def eth_transfer(out="docs/data/eth_transfer", logs="assets/models/logs"):
    """ETH stage 1 as bundled before, trained 8 more epochs without and with speed augmentation:
    the selections that need no scorer, on the fold's val split and on ETH test."""
    print("| ETH stage 1 | val ε-MSE (1000 val windows) | val: random · clustering r 0.3 · oracle of 100 | "
          "test: random · clustering r 0.3 · oracle of 100 |")
    print("|---|---|---|---|")
    val_loss = {"base": None, "ctl": None, "aug": None, "e80": None}
    for name, path in (("base", f"{logs}/eth.stage1-e40.log.jsonl"), ("ctl", f"{logs}/eth.stage1-control.log.jsonl"),
                       ("aug", f"{logs}/eth.stage1-augment.log.jsonl"),
                       ("e80", "assets/models/stage1/eth80.log.jsonl")):
        if os.path.exists(path):
            ep = [json.loads(line) for line in open(path)]
            ep = [e for e in ep if e.get("event") == "epoch"]
            if ep:
                val_loss[name] = ep[-1]["val_loss"]
    labels = {"base": "bundled before (40 epochs)", "ctl": "+ 8 epochs, lr 2e-4",
              "aug": "+ 8 epochs, lr 2e-4, speed × [0.5, 2]",
              "e80": "80 epochs from scratch, speed × [0.5, 2] throughout (scripts/stage1_80.sh)"}
    for name in ("base", "ctl", "aug", "e80"):
        cells = []
        for split in ("val", "test"):
            path = f"{out}/{name}_{split}.json"
            if not os.path.exists(path):
                cells.append("–")
                continue
            r = load(path)
            rows = [at20(x) for x in r["selections"][:2]]
            cells.append(" · ".join(pair(k["min_ade"], k["min_fde"]) for k in rows) + " · " +
                         pair(r["oracle"]["min_ade"], r["oracle"]["min_fde"]) + f" ({r['agents']})")
        loss = "–" if val_loss[name] is None else f"{val_loss[name]:.4f}"
        print(f"| {labels[name]} | {loss} | {cells[0]} | {cells[1]} |")


def ablation(out="docs/data/ablation"):
    """zara1 scorers on the same samples (every 4th test window)."""
    print("| scorer | test ρ | centrality ρ | top-1 (K = 1) ADE / FDE | NMS ω 0.5 | NMS ω 1 | clustering r 0.3 | random |")
    print("|---|---|---|---|---|---|---|---|")
    labels = {"paper": "paper (eq. 9), CE, training-split candidates (the paper's recipe)",
              "paper-val": "paper (eq. 9), CE, val-split candidates",
              "ce": "residual, CE, val-split candidates",
              "rank": "residual, rank, val-split candidates (bundled)",
              "train": "residual, rank, training-split candidates (as many agents)"}
    for name in labels:
        path = f"{out}/zara1_{name}.json"
        if not os.path.exists(path):
            continue
        r = load(path)
        k1 = [k for k in r["selections"][0]["at_k"] if k["K"] == 1][0]
        cells = [pair(at20(x)["min_ade"], at20(x)["min_fde"]) for x in r["selections"][:4]]
        print(f"| {labels[name]} | {num(r['mean_rank_corr'])} | {num(r['centrality']['mean_rank_corr'])} | "
              f"{pair(k1['min_ade'], k1['min_fde'])} | " + " | ".join(cells) + " |")


def before_after(before="docs/data/before", now="docs/data/results", logs="assets/models/logs"):
    """The models bundled before the 80-epoch ones against these, on the same test windows and
    the same held-out val windows (minADE20 / minFDE20, before → 80 epochs)."""
    def arrow(x, y):
        return f"{pair(x[0], x[1])} → {pair(y[0], y[1])}"

    def test_rows(r):
        sel = [at20(x) for x in r["selections"][:3]]
        return [(x["min_ade"], x["min_fde"]) for x in sel] + [(r["oracle"]["min_ade"], r["oracle"]["min_fde"])]

    def chosen(s):
        """The sweep's best entry by minFDE20 (what --write-selection records): label, numbers.
        The JSON's model_selection is the input file's, from before the sweep."""
        e = min(s["selections"], key=lambda e: at20(e)["min_fde"])
        return e["label"], (at20(e)["min_ade"], at20(e)["min_fde"])

    rows, sums = [], []
    for f in FOLDS:
        paths = [f"{before}/{f}_test.json", f"{now}/{f}_test.json", f"{before}/{f}.selection.json",
                 f"{logs}/{f}.selection.json"]
        if not all(os.path.exists(p) for p in paths):
            continue
        b, a, sb, sa = (load(p) for p in paths)
        if b["agents"] != a["agents"] or b.get("stride", 1) != a.get("stride", 1):
            sys.exit(f"results_tables: {f}: the two test runs have different windows")
        rows_b, rows_a = test_rows(b), test_rows(a)
        cells = [arrow(x, y) for x, y in zip(rows_b, rows_a)]
        rho = f"{num(b['mean_rank_corr'])} → {num(a['mean_rank_corr'])}"
        (lb, vb), (la, va) = chosen(sb), chosen(sa)
        pick_80 = va[1] <= vb[1]
        rows.append(f"| {f} ({a['agents']}) | " + " | ".join(cells) + f" | {rho} | "
                    f"{lb}: {pair(*vb)} → {la}: {pair(*va)} | {'80' if pick_80 else 'before'} |")
        sums.append((rows_b[0], rows_a[0], rows_a[0] if pick_80 else rows_b[0]))
    print("Before → 80 epochs, test (minADE20 / minFDE20, the same windows and seeds) and the "
          "held-out val windows (the best of each sweep, which the file records)\n")
    print("| fold (test agents) | scoring + NMS | clustering | random | oracle of 100 | scorer ρ | held-out val, best of the sweep | val picks |")
    print("|---|---|---|---|---|---|---|---|")
    print("\n".join(rows))
    if sums:
        n = len(sums)
        mean = [tuple(sum(x[i][j] for x in sums) / n for j in range(2)) for i in range(3)]
        print(f"\nAverage of {n} folds, scoring + NMS at each file's recorded ω (test): before "
              f"{pair(*mean[0])}, 80 epochs {pair(*mean[1])}, the model held-out val picks per fold "
              f"{pair(*mean[2])}")


def selection(out="docs/data/selection"):
    """Issue 28: every selector on the same test samples, the bundled (val-chosen) selection
    first, with paired 95 % intervals of the per-window minFDE20 differences
    (scripts/selection.sh, scripts/selection_summary.py)."""
    have = [f for f in FOLDS if os.path.exists(f"{out}/{f}.json")]
    if not have:
        print("(no docs/data/selection/*.json yet: scripts/selection.sh writes them)")
        return

    def find(rows, name):
        return next((r for r in rows if r["selection"] == name), None)

    def iv(x):
        return f"{x['mean']:+.3f} ± {x['half_width_95']:.3f}"

    print("Selectors on the same samples, test (minADE20 / minFDE20; K = 20, M = 100, DDIM 10)\n")
    print("| fold (test agents) | val-chosen (bundled) | random | scoring + NMS | clustering | "
          "k-medoids, uniform | k-medoids, weighted | oracle of 100 |")
    print("|---|---|---|---|---|---|---|---|")
    sums = {}
    for f in have:
        j = load(f"{out}/{f}.json")
        rows = j["paired_k20"]
        bundled = rows[0]
        cells = {"bundled": bundled, "random": find(rows, "random"),
                 "nms": next(r for r in rows if r["selection"].startswith("nms")),
                 "clustering": next(r for r in rows if r["selection"].startswith("clustering")),
                 "uniform": find(rows, "kmedoids"),
                 "weighted": next((r for r in rows if r["selection"].startswith("kmedoids:")), None)}
        for k, r in cells.items():
            if r:
                a = sums.setdefault(k, [0.0, 0.0, 0])
                a[0] += r["min_ade"]
                a[1] += r["min_fde"]
                a[2] += 1
        prec = ", bf16" if j.get("precision") == "bf16" else ""

        def c(r, label=False):
            if not r:
                return "–"
            name = f"{r['selection']}: " if label else ""
            return name + pair(r["min_ade"], r["min_fde"])
        w = cells["weighted"]
        print(f"| {f} ({j['agents']}{prec}) | **{c(bundled, True)}** | {c(cells['random'])} | "
              f"{c(cells['nms'], True)} | {c(cells['clustering'], True)} | {c(cells['uniform'])} | "
              f"{c(w, True)} | {pair(j['oracle']['min_ade'], j['oracle']['min_fde'])} |")
        o = sums.setdefault("oracle", [0.0, 0.0, 0])
        o[0] += j["oracle"]["min_ade"]
        o[1] += j["oracle"]["min_fde"]
        o[2] += 1
    if len(have) == len(FOLDS):
        avg = {k: pair(v[0] / v[2], v[1] / v[2]) for k, v in sums.items()}
        print(f"| average of 5 | **{avg['bundled']}** | {avg['random']} | {avg['nms']} | "
              f"{avg['clustering']} | {avg['uniform']} | {avg.get('weighted', '–')} | {avg['oracle']} |")

    print("\nPaired 95 % intervals of the per-window minFDE20 difference (mean ± 1.96 · sd / √n, "
          "metres; negative = better)\n")
    print("| fold | selection | vs random-K | vs random-K, % | vs scoring + NMS |")
    print("|---|---|---|---|---|")
    for f in have:
        j = load(f"{out}/{f}.json")
        for r in j["paired_k20"]:
            if r["selection"] == "random":
                continue
            mark = " (bundled)" if r["bundled"] else ""
            print(f"| {f} | {r['selection']}{mark} | {iv(r['vs_random_fde'])} | "
                  f"{r['vs_random_fde_percent']:+.1f} % | {iv(r['vs_nms_fde'])} |")

    seeded = [f for f in have if "noise_seeds" in load(f"{out}/{f}.json")]
    if seeded:
        print("\nThe same test windows under three noise seeds (minFDE20 at seeds 0, 1, 2; mean ± sd)\n")
        print("| fold | selection | seed 0 · 1 · 2 | mean ± sd |")
        print("|---|---|---|---|")
        for f in seeded:
            j = load(f"{out}/{f}.json")
            for name, v in j["noise_seeds"].items():
                vals = " · ".join(f"{x:.3f}" for x in v["min_fde20"])
                print(f"| {f} | {name} | {vals} | {v['mean']:.3f} ± {v['sd']:.3f} |")

    print("\nThe val sweeps the bundled selection was chosen from (held-out val windows, minFDE20)\n")
    first = load(f"{out}/{have[0]}.json")
    names = [e["selection"] for e in first.get("val", [])]
    print("| fold (val agents) | " + " | ".join(names) + " |")
    print("|---|" + "---|" * len(names))
    for f in have:
        j = load(f"{out}/{f}.json")
        if "val" not in j:
            continue
        best = min(e["min_fde20"] for e in j["val"])
        cells = [(f"**{e['min_fde20']:.3f}**" if e["min_fde20"] == best else f"{e['min_fde20']:.3f}")
                 for e in j["val"]]
        print(f"| {f} ({j['val_agents']}) | " + " | ".join(cells) + " |")


def printed(fn):
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        fn()
    return buf.getvalue()


def flow(out="docs/data/flow"):
    """Issue 27: the example non-DICE predictor (python/examples/flow_mlp.py) measured from its
    prediction set by `dice eval --predictions`, beside DICE's bundled ETH model on the same
    windows (docs/data/selection/eth.json; the windows' identity digest must match)."""
    path, dice_path = f"{out}/eth_test.json", "docs/data/selection/eth.json"
    if not os.path.exists(path):
        print("(no docs/data/flow/eth_test.json yet: scripts/flow_example.sh writes it)")
        return
    setrun, dice = load(path), load(dice_path)
    if setrun["windows_sha256"] != dice["windows_sha256"]:
        sys.exit(f"results_tables: {path} and {dice_path} are not the same windows")

    def k20(sel):
        row = next(r for r in sel["at_k"] if r["K"] == 20)
        return f"{row['min_ade']:.3f} / {row['min_fde']:.3f}", f"{row['miss_rate']:.3f}"

    print(f"ETH test, the same {setrun['agents']} windows (minADE20 / minFDE20, MR20; M = 100)\n")
    print("| predictor | selection | minADE20 / minFDE20 | MR20 |")
    print("|---|---|---|---|")
    for sel in setrun["selections"]:
        e, mr = k20(sel)
        print(f"| {setrun['model']} (flow matching, 10 Euler steps) | {sel['label']} | {e} | {mr} |")
    o = setrun["oracle"]
    print(f"| {setrun['model']} | oracle of 100 | {o['min_ade']:.3f} / {o['min_fde']:.3f} | |")
    for sel in dice["selections"]:
        if sel["select"] in ("nms", "random") or sel is dice["selections"][0]:
            e, mr = k20(sel)
            tag = " (bundled)" if sel is dice["selections"][0] else ""
            print(f"| DICE, assets/models/eth.safetensors | {sel['label']}{tag} | {e} | {mr} |")
    o = dice["oracle"]
    print(f"| DICE | oracle of 100 | {o['min_ade']:.3f} / {o['min_fde']:.3f} | |")
    cv = setrun["constant_velocity"]
    print(f"| constant velocity, a fixed set of 20 | | {cv['set_min_ade']:.3f} / {cv['set_min_fde']:.3f} | |")


def write_blocks(only=()):
    """Each block sits between <!-- NAME --> and <!-- /NAME --> lines; the file is replaced by a
    rename so an error leaves it as it was. With names, only those blocks (for example while a
    Fig. 3 run has not written its JSON yet)."""
    fig3_eth = functools.partial(fig3, "eth")
    before = functools.partial(results, "docs/data/before", "docs/data/before")
    blocks = (("docs/results.md", "TABLES80", results), ("docs/results.md", "ABLATION", ablation),
              ("docs/results.md", "BEFORE", before), ("docs/results.md", "BEFOREAFTER", before_after),
              ("docs/results.md", "ETHTRANSFER", eth_transfer),
              ("docs/results.md", "FIG3", fig3_eth),
              ("docs/results.md", "SELECTION", selection),
              ("docs/results.md", "FLOW", flow),
              ("assets/models/README.md", "CARDTABLE", cards), ("docs/training.md", "FOLDTABLE", cards))
    unknown = set(only) - {name for _, name, _ in blocks}
    if unknown:
        sys.exit(f"results_tables: no block named {', '.join(sorted(unknown))}")
    blocks = [b for b in blocks if not only or b[1] in only]
    tables = {fn: printed(fn) for fn in {fn for _, _, fn in blocks}}  # the cards serve two files
    for path, name, fn in blocks:
        text = open(path).read()
        begin, end = f"<!-- {name} -->\n", f"<!-- /{name} -->"
        if begin not in text or end not in text:
            sys.exit(f"results_tables: {path} has no {begin.strip()} … {end} block")
        a = text.index(begin) + len(begin)
        b = text.index(end)
        with open(path + ".tmp", "w") as f:
            f.write(text[:a] + tables[fn] + text[b:])
        os.replace(path + ".tmp", path)
        print(f"results_tables: rewrote {name} in {path}")


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "--write":
        write_blocks(sys.argv[2:])
    elif len(sys.argv) > 1 and sys.argv[1] == "--cards":
        cards()
    elif len(sys.argv) > 1 and sys.argv[1] == "--eth-transfer":
        eth_transfer()
    elif len(sys.argv) > 1 and sys.argv[1] == "--selection":
        selection()
    elif len(sys.argv) > 1 and sys.argv[1] == "--ablation":
        ablation()
    elif len(sys.argv) > 2 and sys.argv[1] == "--fig3":
        fig3(sys.argv[2])
    else:
        results()
