"""The example predictor dice did not make (python/examples/flow_mlp.py; CTest:
python_flow_example): its bundled weights sample ETH test windows into a prediction set with its
Euler states, `dice eval --predictions` measures the set (its first K against numpy), and its
training resumes from the checkpoint it writes. Skipped without the ETH/UCY data."""
import os
import subprocess
import sys

import numpy as np
import pytest

from dice_torch.predictions import read_prediction_set

HERE = os.path.dirname(os.path.abspath(__file__))
EXAMPLE = os.path.join(HERE, "..", "examples", "flow_mlp.py")
WEIGHTS = os.path.join(HERE, "..", "..", "assets", "models", "flow_mlp_eth.safetensors")


def run(args):
    env = dict(os.environ)
    env["PYTHONPATH"] = os.path.join(HERE, "..") + os.pathsep + env.get("PYTHONPATH", "")
    r = subprocess.run([sys.executable, EXAMPLE] + args, stdout=subprocess.PIPE,
                       stderr=subprocess.STDOUT, text=True, env=env)
    assert r.returncode == 0, r.stdout
    return r.stdout


def test_bundled_weights_sample_a_set_that_dice_measures_as_numpy_does(eth_data, dice, work):
    out = os.path.join(work, "flow.safetensors")
    run(["sample", "--data", eth_data, "--fold", "eth", "--split", "test", "--weights", WEIGHTS,
         "--samples", "20", "--steps", "4", "--with-steps", "--limit", "6", "--out", out])
    s = read_prediction_set(out)
    assert s["samples"].shape == (6, 20, 12, 2)
    assert s["states"].shape == (6, 4, 20, 12, 2)
    assert s.model == "flow-mlp"
    result = os.path.join(work, "flow.json")
    r = subprocess.run([dice, "eval", "--predictions", out, "--selections", "first,random",
                        "--ks", "1,5", "--json", result], stdout=subprocess.PIPE,
                       stderr=subprocess.STDOUT, text=True)
    assert r.returncode == 0, r.stdout
    import json
    j = json.load(open(result))
    first = next(x for x in j["selections"] if x["select"] == "first")
    d = np.linalg.norm(s["samples"][:, :5].astype(np.float64) - s["future"][:, None], axis=-1)
    assert abs(first["at_k"][1]["min_ade"] - d.mean(axis=2).min(axis=1).mean()) < 1e-5
    assert abs(first["at_k"][1]["min_fde"] - d[:, :, -1].min(axis=1).mean()) < 1e-5


def test_training_resumes_from_its_checkpoint(eth_data, work):
    out = os.path.join(work, "tiny_flow.safetensors")
    run(["train", "--data", eth_data, "--fold", "eth", "--epochs", "1", "--out", out])
    text = run(["train", "--data", eth_data, "--fold", "eth", "--epochs", "2", "--resume",
                "--out", out])
    assert "resumed from" in text and "epoch 2/2" in text
    assert "epoch 1/2" not in text
