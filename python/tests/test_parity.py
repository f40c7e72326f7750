"""CTest: the PyTorch modules reproduce `dice predict` traces of the C++ build.

usage: test_parity.py DICE_BINARY SOURCE_DIR WORK_DIR
Cases: the bundled tiny and ETH models on the bundled pedestrian scene; a residual-scorer model
(random weights) on the same scene; a map model (random weights, use_map and scorer_offsets) on
a `dice synth --kind road` scene with lanes; DDIM,
DDPM and DDIM with eta_ddim > 0; NMS, clustering, random and k-medoids (uniform, weighted)
selection.
"""
import json
import os
import subprocess
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
import torch  # noqa: E402

from dice_torch.weights import load_model  # noqa: E402
from dice_torch.parity import check_trace  # noqa: E402


def run(cmd):
    result = subprocess.run(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    if result.returncode != 0:
        sys.exit(f"FAILED: {' '.join(cmd)}\n{result.stdout}")
    return result.stdout


def main():
    dice, source, work = sys.argv[1:4]
    torch.set_num_threads(1)
    os.makedirs(work, exist_ok=True)
    models = os.path.join(source, "assets", "models")
    pedestrians = os.path.join(source, "assets", "scenes", "pedestrians.json")

    # A map model: the tiny widths with use_map and the offset scorer, random weights.
    base = json.loads(json.dumps({
        "name": "dice-map-test", "T_p": 8, "T_f": 12, "dt": 0.5, "data_scale": 0.9,
        "neighbour_radius": 10.0, "d_context": 32, "enc_heads": 2, "enc_ffn": 64,
        "enc_temporal_layers": 1, "use_map": True, "d_model": 32, "heads": 2, "ffn": 64,
        "layers": 2, "head_widths": [16, 8], "scorer_d": 32, "scorer_heads": 2, "scorer_ffn": 64,
        "scorer_scale": 5.0, "scorer_offsets": True, "H": 100, "beta_1": 1e-4, "beta_H": 0.05,
        "dropout": 0.1, "lambda": 1.5, "tau": 1.0}))
    config_path = os.path.join(work, "map_config.json")
    with open(config_path, "w") as f:
        json.dump(base, f)
    map_model = os.path.join(work, "map.safetensors")
    run([dice, "model", "init", "--config", config_path, "--seed", "7", "--out", map_model])
    # The residual scorer (scorer_design "residual"), tiny widths, random weights.
    residual_cfg = dict(base, name="dice-residual-test", use_map=False, scorer_design="residual")
    del residual_cfg["scorer_offsets"]
    residual_path = os.path.join(work, "residual_config.json")
    with open(residual_path, "w") as f:
        json.dump(residual_cfg, f)
    residual_model = os.path.join(work, "residual.safetensors")
    run([dice, "model", "init", "--config", residual_path, "--seed", "8", "--out", residual_model])
    road = os.path.join(work, "road.json")
    run([dice, "synth", "--kind", "road", "--seed", "3", "--out", road])

    cases = [
        ("tiny, DDIM 10", os.path.join(models, "tiny.safetensors"), pedestrians, 3,
         ["--samples", "20", "--steps", "10", "--k", "10", "--omega", "2.5"]),
        ("eth, DDIM 10, eta_ddim 0.5", os.path.join(models, "eth.safetensors"), pedestrians, 5,
         ["--samples", "20", "--steps", "10", "--eta-ddim", "0.5", "--k", "10", "--omega", "1.5",
          "--seed", "4"]),
        ("eth, DDPM 200", os.path.join(models, "eth.safetensors"), pedestrians, 0,
         ["--samples", "5", "--sampler", "ddpm", "--steps", "200", "--k", "3",
          "--select", "clustering", "--radius", "0.8", "--seed", "2"]),
        ("tiny-eth, DDPM 200", os.path.join(models, "tiny-eth.safetensors"), pedestrians, 9,
         ["--samples", "12", "--sampler", "ddpm", "--steps", "200", "--k", "4",
          "--select", "random", "--select-seed", "11"]),
        ("map + offsets, DDIM 20, eta_ddim 1", map_model, road, 2,
         ["--samples", "20", "--steps", "20", "--eta-ddim", "1", "--k", "8", "--omega", "2.0",
          "--distance", "ade"]),
        ("residual scorer, DDIM 10", residual_model, pedestrians, 4,
         ["--samples", "24", "--steps", "10", "--k", "8", "--omega", "1.0"]),
        ("eth, k-medoids (endpoint, uniform)", os.path.join(models, "eth.safetensors"),
         pedestrians, 7, ["--samples", "30", "--steps", "10", "--k", "6", "--select", "kmedoids"]),
        ("tiny, k-medoids (ADE, weighted T = 2)", os.path.join(models, "tiny.safetensors"),
         pedestrians, 1, ["--samples", "24", "--steps", "10", "--k", "5", "--select", "kmedoids",
                          "--distance", "ade", "--medoid-temperature", "2"]),
        ("map + offsets, DDPM 100", map_model, road, 6,
         ["--samples", "8", "--sampler", "ddpm", "--steps", "100", "--k", "3", "--omega", "1.0"]),
    ]
    worst = {}
    for n, (title, model, scene, index, flags) in enumerate(cases):
        start = time.time()
        trace_path = os.path.join(work, f"trace{n}.json")
        run([dice, "predict", "--model", model, "--scene", scene, "--index", str(index),
             "--json", trace_path] + flags)
        with open(trace_path) as f:
            trace = json.load(f)
        print(f"{title} ({os.path.basename(model)}, {os.path.basename(scene)} #{index}):")
        net = load_model(model)
        errors = check_trace(net, trace, scene_path=scene, index=index)
        for k, v in errors.items():
            k = "eps" if k.startswith("eps (") else k
            worst[k] = max(worst.get(k, 0.0), v)
        print(f"  ({time.time() - start:.1f} s)")
    print("worst over all cases: " + ", ".join(f"{k} {v:.2e}" for k, v in worst.items()))


if __name__ == "__main__":
    main()
