"""CTest (needs ETH/UCY; skipped with 77 without it): the Python data side on the real data.

usage: test_data_eth.py DICE_BINARY SOURCE_DIR WORK_DIR
- window counts of the eth fold (train 30307, val 5422, test 364: docs/scene.md);
- data_scale (RMS of the training displacements) equals the one `dice train` stored in
  assets/models/tiny-eth.safetensors, to the last bit;
- a `dice predict --data … --fold eth --split test` trace of the ETH model is reproduced
  (the split read in Python builds the same sample; C, ε̂, scores, selection, metrics).
"""
import json
import math
import os
import subprocess
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(HERE, ".."))
import torch  # noqa: E402

from dice_torch import data  # noqa: E402
from dice_torch.diffusion import Schedule, hash_key  # noqa: E402
from dice_torch.parity import check_trace  # noqa: E402
from dice_torch.weights import load_model  # noqa: E402

sys.path.insert(0, os.path.join(HERE, "..", ".."))


def find_data(source):
    for candidate in (os.environ.get("DICE_DATA", ""),
                      os.path.join(source, "..", "shared", "data", "eth_ucy")):
        if candidate and os.path.isdir(os.path.join(candidate, "all_data")):
            return candidate
    return None


def main():
    dice, source, work = sys.argv[1:4]
    torch.set_num_threads(1)
    root = find_data(source)
    if root is None:
        print("SKIP: no ETH/UCY data ($DICE_DATA or <source>/../shared/data/eth_ucy)")
        sys.exit(77)
    os.makedirs(work, exist_ok=True)
    expected = {"train": 30307, "val": 5422, "test": 364}
    splits = {}
    for split, count in expected.items():
        splits[split] = data.load_split(root, "eth", split)
        n = len(data.enumerate_windows(splits[split]))
        print(f"eth {split}: {n} windows (expected {count})")
        if n != count:
            sys.exit(f"FAILED: eth {split} has {n} windows, expected {count}")

    sys.path.insert(0, os.path.join(source, "python"))
    import train  # noqa: E402  (its data_scale and window code)

    class Args:
        scene, data, fold = None, root, "eth"
    tiny_eth = load_model(os.path.join(source, "assets", "models", "tiny-eth.safetensors"))
    inputs = train.load_agents(Args, "train", tiny_eth.config, 0)
    scale = train.rms_displacement(inputs)
    print(f"data_scale {scale!r}, stored by dice train {tiny_eth.config.data_scale!r}")
    if scale != tiny_eth.config.data_scale:
        sys.exit("FAILED: data_scale differs from the C++ trainer's")

    # The stage-1 validation loss of tiny-eth (its encoder and denoiser are the final stage-1
    # tensors) recomputed with train.py's pieces: the val windows spread to 500, y scaling,
    # the C++ draws of η and ε, q_sample, the batched encoder + denoiser, batches of 32.
    val = train.load_agents(Args, "val", tiny_eth.config, 500)
    c = tiny_eth.config
    y0 = torch.from_numpy(train.y0_model_units(val, c))
    schedule = Schedule.of(c)
    sqrt_ab = torch.tensor([math.sqrt(a) for a in schedule.alpha_bar], dtype=torch.float64)
    sqrt_1m_ab = torch.tensor([math.sqrt(1 - a) for a in schedule.alpha_bar], dtype=torch.float64)
    draws = train.DiceDraws(hash_key(1, train.VAL_SALT, 0))  # tiny-eth was trained with seed 1
    stage1 = train._Stage1(tiny_eth).eval()
    total = 0.0
    with torch.no_grad():
        for first in range(0, len(val), 32):
            idx = list(range(first, min(first + 32, len(val))))
            eta, eps = draws.take(len(idx), c)
            y_eta = train.q_sample(y0[idx], eps, eta, sqrt_ab, sqrt_1m_ab)
            eps_hat = stage1(data.collate([val[i] for i in idx], c.data_scale), y_eta, eta)
            total += float(((eps_hat - eps) ** 2).sum())
    val_loss = total / (len(val) * c.T_f * 2)
    logged = 0.12135513016923788  # assets/models/logs/tiny-eth.stage1.log.jsonl, last epoch
    print(f"tiny-eth stage-1 validation loss {val_loss!r}, dice train logged {logged!r}")
    if not abs(val_loss - logged) <= 1e-6 * logged:
        sys.exit("FAILED: the validation loss differs from the C++ trainer's")

    model = os.path.join(source, "assets", "models", "eth.safetensors")
    trace_path = os.path.join(work, "eth_test_40.json")
    r = subprocess.run([dice, "predict", "--model", model, "--data", root, "--fold", "eth",
                        "--split", "test", "--index", "40", "--samples", "20", "--steps", "10",
                        "--k", "5", "--omega", "0.5", "--json", trace_path],
                       stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    if r.returncode != 0:
        sys.exit(f"FAILED: dice predict\n{r.stdout}")
    with open(trace_path) as f:
        trace = json.load(f)
    check_trace(load_model(model), trace, index=40, scenes=splits["test"])
    print("ETH data checks passed")


if __name__ == "__main__":
    main()
