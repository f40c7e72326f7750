"""The PyTorch modules reproduce `dice predict` traces of the C++ build (CTest: python_parity).

Cases: the bundled tiny and ETH models on the bundled pedestrian scene; a residual-scorer model
(random weights) on the same scene; a map model (random weights, use_map and scorer_offsets) on
a `dice synth --kind road` scene with lanes; DDIM, DDPM and DDIM with eta_ddim > 0; NMS,
clustering, random and k-medoids (uniform, weighted) selection. Each case: the Python reader
builds the trace's sample, then C, ε̂ at every step, each sampler update, a free-running
sampler, scores, every selection decision and the metrics agree (parity.check_trace).
"""
import json
import os
import re

import pytest

pytest.importorskip("torch")

from checks import run  # noqa: E402

from dice_torch.parity import check_trace  # noqa: E402
from dice_torch.weights import load_model  # noqa: E402


def dice_ok(cmd):
    code, out = run(cmd)
    assert code == 0, f"{' '.join(cmd)}\n{out}"
    return out


@pytest.fixture(scope="module")
def inputs(dice, source_dir, work):
    """The bundled models and scene, and the random map and residual-scorer models and the road
    scene made here by dice."""
    models = os.path.join(source_dir, "assets", "models")
    base = {
        "name": "dice-map-test", "T_p": 8, "T_f": 12, "dt": 0.5, "data_scale": 0.9,
        "neighbour_radius": 10.0, "d_context": 32, "enc_heads": 2, "enc_ffn": 64,
        "enc_temporal_layers": 1, "use_map": True, "d_model": 32, "heads": 2, "ffn": 64,
        "layers": 2, "head_widths": [16, 8], "scorer_d": 32, "scorer_heads": 2, "scorer_ffn": 64,
        "scorer_scale": 5.0, "scorer_offsets": True, "H": 100, "beta_1": 1e-4, "beta_H": 0.05,
        "dropout": 0.1, "lambda": 1.5, "tau": 1.0}
    config_path = os.path.join(work, "map_config.json")
    with open(config_path, "w") as f:
        json.dump(base, f)
    map_model = os.path.join(work, "map.safetensors")
    dice_ok([dice, "model", "init", "--config", config_path, "--seed", "7", "--out", map_model])
    residual_cfg = dict(base, name="dice-residual-test", use_map=False, scorer_design="residual")
    del residual_cfg["scorer_offsets"]
    residual_path = os.path.join(work, "residual_config.json")
    with open(residual_path, "w") as f:
        json.dump(residual_cfg, f)
    residual_model = os.path.join(work, "residual.safetensors")
    dice_ok([dice, "model", "init", "--config", residual_path, "--seed", "8", "--out",
             residual_model])
    road = os.path.join(work, "road.json")
    dice_ok([dice, "synth", "--kind", "road", "--seed", "3", "--out", road])
    return {"tiny": os.path.join(models, "tiny.safetensors"),
            "eth": os.path.join(models, "eth.safetensors"),
            "tiny-eth": os.path.join(models, "tiny-eth.safetensors"),
            "map": map_model, "residual": residual_model,
            "pedestrians": os.path.join(source_dir, "assets", "scenes", "pedestrians.json"),
            "road": road}


# (title, model, scene, window index, dice predict flags)
CASES = [
    ("tiny, DDIM 10", "tiny", "pedestrians", 3,
     ["--samples", "20", "--steps", "10", "--k", "10", "--omega", "2.5"]),
    ("eth, DDIM 10, eta_ddim 0.5", "eth", "pedestrians", 5,
     ["--samples", "20", "--steps", "10", "--eta-ddim", "0.5", "--k", "10", "--omega", "1.5",
      "--seed", "4"]),
    ("eth, DDPM 200, clustering", "eth", "pedestrians", 0,
     ["--samples", "5", "--sampler", "ddpm", "--steps", "200", "--k", "3",
      "--select", "clustering", "--radius", "0.8", "--seed", "2"]),
    ("tiny-eth, DDPM 200, random", "tiny-eth", "pedestrians", 9,
     ["--samples", "12", "--sampler", "ddpm", "--steps", "200", "--k", "4",
      "--select", "random", "--select-seed", "11"]),
    ("map + offsets, DDIM 20, eta_ddim 1", "map", "road", 2,
     ["--samples", "20", "--steps", "20", "--eta-ddim", "1", "--k", "8", "--omega", "2.0",
      "--distance", "ade"]),
    ("residual scorer, DDIM 10", "residual", "pedestrians", 4,
     ["--samples", "24", "--steps", "10", "--k", "8", "--omega", "1.0"]),
    ("eth, k-medoids (endpoint, uniform)", "eth", "pedestrians", 7,
     ["--samples", "30", "--steps", "10", "--k", "6", "--select", "kmedoids"]),
    ("tiny, k-medoids (ADE, weighted T = 2)", "tiny", "pedestrians", 1,
     ["--samples", "24", "--steps", "10", "--k", "5", "--select", "kmedoids",
      "--distance", "ade", "--medoid-temperature", "2"]),
    ("map + offsets, DDPM 100", "map", "road", 6,
     ["--samples", "8", "--sampler", "ddpm", "--steps", "100", "--k", "3", "--omega", "1.0"]),
]


@pytest.mark.parametrize("title, model, scene, index, flags", CASES,
                         ids=[case[0] for case in CASES])
def test_torch_modules_reproduce_dice_predict_trace(inputs, dice, work, title, model, scene,
                                                    index, flags):
    model, scene = inputs[model], inputs[scene]
    trace_path = os.path.join(work, "trace_" + re.sub(r"\W+", "_", title) + ".json")
    dice_ok([dice, "predict", "--model", model, "--scene", scene, "--index", str(index),
             "--json", trace_path] + flags)
    with open(trace_path) as f:
        trace = json.load(f)
    print(f"{title} ({os.path.basename(model)}, {os.path.basename(scene)} #{index}):")
    # Raises ParityError naming the first quantity past its bound.
    check_trace(load_model(model), trace, scene_path=scene, index=index)
