#!/usr/bin/env python3
"""The change in minADE_K / minFDE_K between two `dice eval --per-agent --json` results of the
same run (for example --precision fp32 and bf16): per selection at every K, and per agent at the
largest K (mean and largest absolute change). Prints markdown; computes no model quantity.

usage: python3 scripts/eval_diff.py A.json B.json
"""
import json
import sys


def main():
    if len(sys.argv) != 3:
        sys.exit("usage: eval_diff.py A.json B.json")
    a, b = (json.load(open(p)) for p in sys.argv[1:])
    for key in ("ks", "samples", "steps", "seed", "agents"):
        if a.get(key) != b.get(key):
            sys.exit(f"eval_diff: the runs differ in {key}: {a.get(key)} vs {b.get(key)}")
    if [s["label"] for s in a["selections"]] != [s["label"] for s in b["selections"]]:
        sys.exit("eval_diff: the runs differ in their selections")
    print(f"A: {sys.argv[1]} ({a.get('precision', '?')}), B: {sys.argv[2]} "
          f"({b.get('precision', '?')}), {a['agents']} agents\n")
    print("| selection | K | A minADE / minFDE | B minADE / minFDE | B − A |")
    print("|---|---|---|---|---|")
    for sa, sb in zip(a["selections"], b["selections"]):
        for ka, kb in zip(sa["at_k"], sb["at_k"]):
            print(f"| {sa['label']} | {ka['K']} | {ka['min_ade']:.4f} / {ka['min_fde']:.4f} | "
                  f"{kb['min_ade']:.4f} / {kb['min_fde']:.4f} | "
                  f"{kb['min_ade'] - ka['min_ade']:+.4f} / {kb['min_fde'] - ka['min_fde']:+.4f} |")
    print(f"| oracle of {a['samples']} | | {a['oracle']['min_ade']:.4f} / {a['oracle']['min_fde']:.4f}"
          f" | {b['oracle']['min_ade']:.4f} / {b['oracle']['min_fde']:.4f} | "
          f"{b['oracle']['min_ade'] - a['oracle']['min_ade']:+.4f} / "
          f"{b['oracle']['min_fde'] - a['oracle']['min_fde']:+.4f} |")
    if "per_agent" in a and "per_agent" in b:
        k = a["ks"].index(max(a["ks"]))
        for s, sel in enumerate(a["selections"]):
            dade = [abs(y["at"][s][k][0] - x["at"][s][k][0]) for x, y in zip(a["per_agent"], b["per_agent"])]
            dfde = [abs(y["at"][s][k][1] - x["at"][s][k][1]) for x, y in zip(a["per_agent"], b["per_agent"])]
            moved = sum(1 for d in dade if d > 1e-9)
            print(f"\nper agent, {sel['label']}, K = {max(a['ks'])}: |Δ minADE| mean {sum(dade) / len(dade):.4f} "
                  f"max {max(dade):.4f}, |Δ minFDE| mean {sum(dfde) / len(dfde):.4f} max {max(dfde):.4f} m; "
                  f"{moved} of {len(dade)} agents changed")


if __name__ == "__main__":
    main()
